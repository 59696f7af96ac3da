"""The plant-file commands as a user runs them: identify -> design -> export, tune --plant,
frf --plant and sweep --plant on a simulated 2 kHz rig (tests/test_identify.py's), each
output checked against an independent form (the true plant's Wiener optimum, the controller
file read back, the recording's own FRF), and the sweep's perturbed plants against their
definition."""
import json

import numpy as np
import pytest
import scipy.signal as sig

import hardmount as hm
from hardmount import cli
from hardmount.plant_file import plant_design
from hardmount.selftuning.wiener import wiener_weights
from hardmount.sweep import perturbed_plant
from test_identify import DT, FS, _recording, _true


def _run(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    d = tmp_path_factory.mktemp("rig")
    rec, *_ = _recording()
    hm.save_recording(rec, d / "rec.csv")
    tf, _ = _true()
    hm.save_plant(d / "true.toml", tf, n_ref=1, input_names=["floor", "act"], output_names=["top"], name="true rig")
    # a recording with the feedforward off: a1 = P1 a0, no u
    rng = np.random.default_rng(11)
    a0 = rng.standard_normal((1, int(60 * FS)))
    e = tf.elements[0][0]
    a1 = sig.lfilter(np.r_[np.zeros(e.delay), e.b], e.a, a0[0])[None]
    hm.save_recording(hm.Recording(a0=a0, a1=a1, fs=FS, a0_names=["floor"], a1_names=["top"]), d / "off.npz")
    return d, tf


def _optimum(design, tf, cost="plant"):
    """The causal Wiener optimum of the design's basis on the true plant tf, white a0: from the
    transfer functions evaluated directly (DiscreteTf.freqresp), not from the closed loop."""
    kw = dict(P1=lambda f: tf.freqresp(f)[:, :1], S=lambda f: tf.freqresp(f)[:, 1:], dt=DT, n_freq=2**12)
    return wiener_weights(design.kernel_arguments(), cost=cost, **kw)


def test_identify_design_export(rig, capsys, tmp_path):
    d, tf = rig
    rc, out, err = _run(capsys, "identify", d / "rec.csv", "--out", tmp_path / "id.toml")
    assert rc == 0, err
    assert "top: fit 95." in out and "na = 3, nb = 2; delays floor: 1, act: 3; zeros at z = 1 act: 2" in out
    plant = hm.load_plant(tmp_path / "id.toml")
    assert plant.input_names == ("floor", "act") and plant.n_ref == 1
    rc, out, err = _run(capsys, "design", tmp_path / "id.toml", "--duration", "40",
                        "--out", tmp_path / "des", "--export", tmp_path / "c.hmc")
    assert rc == 0, err
    d = plant_design(plant)
    assert f"design: {d.update} with the {d.basis} basis" in out and f"why: {d.picked}" in out
    assert "fixed point is the a1 optimum" in d.picked  # what the default picks for a P2hat
    got = float(out.split("predicted a1 attenuation: ")[1].split(" dB")[0])
    best = float(out.split("the best this basis reaches: ")[1].split(" dB")[0])
    # independently: the optimum of this basis on the TRUE plant; 40 s of tuning gets within 0.5 dB of it
    truth = _optimum(d, tf)
    assert best == pytest.approx(truth.attenuation_db, abs=0.1)
    assert truth.attenuation_db - 0.5 < got <= truth.attenuation_db + 0.1
    summary = json.loads((tmp_path / "des" / "design.json").read_text())
    assert summary["update"] == d.update and len(summary["w_final"]) == d.n_weights
    for png in ("learning_curve.png", "attenuation.png"):
        assert (tmp_path / "des" / png).stat().st_size > 10_000
    # the controller file: read back by the core, what was designed
    from hardmount import export

    c = export.controller_from_file(tmp_path / "c.hmc")
    assert (c.update, c.fs, c.n_regressor) == (d.update, FS, d.n_regressor)


def test_design_of_p2hat_alone_says_there_is_no_attenuation(rig, capsys, tmp_path):
    d, tf = rig
    p2 = tf.elements[0][1]
    hm.save_plant(tmp_path / "p2.npz", hm.discrete_tf(p2.b, p2.a, dt=DT, delay=p2.delay))
    rc, out, err = _run(capsys, "design", tmp_path / "p2.npz", "--out", tmp_path / "des")
    assert rc == 0, err
    assert "no attenuation predicted" in out and (tmp_path / "des" / "design.json").exists()
    assert not (tmp_path / "des" / "learning_curve.png").exists()


def test_tune_with_a_plant_file_reaches_the_optimum(rig, capsys, tmp_path):
    """Least squares on 60 s with the feedforward off: the weights of the Wiener optimum of the
    design's own cost (a1 for FxLMS) on the true plant, to 2 %."""
    d, tf = rig
    rc, out, err = _run(capsys, "tune", d / "off.npz", "--plant", d / "true.toml", "--out", tmp_path / "w.npz",
                        "--export", tmp_path / "t.hmc")
    assert rc == 0, err
    w = np.load(tmp_path / "w.npz")["w"]
    opt = _optimum(plant_design(hm.load_plant(d / "true.toml")), tf)
    assert np.linalg.norm(w - opt.w) <= 0.02 * np.linalg.norm(opt.w), (w, opt.w)
    from hardmount import export

    assert np.allclose(export.controller_from_file(tmp_path / "t.hmc").weights, w)


def test_tune_with_p2hat_alone_on_a_tapped_delay_line(rig, capsys, tmp_path):
    """A file with P2hat alone: the design's basis is a tapped-delay line (no P1 to pick one
    from); the least-squares weights are that structure's Wiener optimum on the true plant."""
    d, tf = rig
    p2 = tf.elements[0][1]
    hm.save_plant(tmp_path / "p2.mat", hm.discrete_tf(p2.b, p2.a, dt=DT, delay=p2.delay), output_names=["top"])
    rc, out, err = _run(capsys, "tune", d / "off.npz", "--plant", tmp_path / "p2.mat", "--out", tmp_path / "w.npz")
    assert rc == 0, err
    design = plant_design(hm.load_plant(tmp_path / "p2.mat"))
    assert design.basis == "tapped_delay"
    w = np.load(tmp_path / "w.npz")["w"]
    opt = _optimum(design, tf)
    assert w.size == design.n_weights and np.linalg.norm(w - opt.w) <= 0.02 * np.linalg.norm(opt.w)


def test_frf_with_a_plant_file_compares_it(rig, capsys, tmp_path):
    d, _ = rig
    rc, out, err = _run(capsys, "frf", d / "rec.csv", "--plant", d / "true.toml", "--nperseg", "1024",
                        "--out", tmp_path / "frf")
    assert rc == 0, err
    assert "1x2 response from" in out and "(floor, act to top)" in out
    inside = float(out.split("confidence bound at ")[1].split(" %")[0])
    assert inside >= 90.0  # the true plant: inside the 95 % bound almost everywhere
    z = np.load(tmp_path / "frf" / "frf.npz")
    assert z["H"].shape == z["H_plant"].shape == (1, 2, 513)


def test_sweep_around_a_plant_file(rig, capsys, tmp_path):
    d, _ = rig
    rc, out, err = _run(capsys, "sweep", "--plant", d / "true.toml", "--cases", "2", "--duration", "5",
                        "--scheduler", "synchronous", "--out", tmp_path / "sw")
    assert rc == 0, err
    assert "2 of 2 cases stayed finite" in out
    rows = (tmp_path / "sw" / "sweep.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[1].split(",")[6] == "true rig"


def test_perturbed_plants_move_poles_and_zeros_within_rel(rig):
    _, tf = rig
    plant = hm.make_plant(tf, n_ref=1)
    rel = 0.1
    a = perturbed_plant(plant, rel, 3)
    assert np.array_equal(a.freqresp([10.0, 100.0]), perturbed_plant(plant, rel, 3).freqresp([10.0, 100.0]))
    e0, e1 = a.system.elements[0]
    np.testing.assert_array_equal(e0.a, e1.a)  # the shared modes moved alike
    assert np.array_equal(a.system.delay, tf.delay)
    z = e1.zeros()
    # the accelerometer's zeros stay: (1 - z^-1)^2 divides the numerator (np.roots finds a double
    # root only to sqrt(eps))
    assert np.sum(np.abs(z - 1) < 1e-6) == 2
    _, rem = np.polydiv(e1.b, [1.0, -2.0, 1.0])
    assert np.max(np.abs(rem)) <= 1e-14 * np.max(np.abs(e1.b))
    # every root within its bound: the pair's natural frequency and damping, the real roots' radii
    s_old = np.log(tf.elements[0][0].poles()) / DT
    s_new = np.log(e0.poles()) / DT
    pair_old, pair_new = s_old[np.abs(s_old.imag) > 0][0], s_new[np.abs(s_new.imag) > 0][0]
    assert abs(abs(pair_new) / abs(pair_old) - 1) <= rel
    zeta = lambda s: -s.real / abs(s)  # noqa: E731
    assert abs(zeta(pair_new) / zeta(pair_old) - 1) <= rel + 1e-12
    real_old = tf.elements[0][0].poles()[np.abs(tf.elements[0][0].poles().imag) == 0].real
    real_new = e0.poles()[np.abs(e0.poles().imag) == 0].real
    assert np.all(np.abs(np.abs(real_new) / np.abs(real_old) - 1) <= rel)
    outside = z[np.abs(z) > 1.2]
    assert outside.size == 1 and abs(abs(outside[0]) / 1.8 - 1) <= rel
    assert not np.allclose(a.freqresp([60.0]), tf.freqresp([60.0]))
    # a state space: its modes move the same way, and it stays stable
    # a state space (delays on shift registers): the registers stay, the modes move and stay stable
    orig = tf.to_state_space()
    ss = perturbed_plant(hm.make_plant(orig, n_ref=1), rel, 4)
    p_old, p_new = orig.poles(), ss.system.poles()
    assert ss.form == "ss" and ss.system.is_stable()
    assert np.sum(np.abs(p_new) < 1e-12) == np.sum(np.abs(p_old) < 1e-12) >= 3
    pair = lambda p: np.sort(np.abs(np.log(p[p.imag > 1e-9]) / DT))  # noqa: E731
    assert np.all(np.abs(pair(p_new) / pair(p_old) - 1) <= rel) and not np.allclose(pair(p_new), pair(p_old))


def test_usage_errors_are_one_line(rig, capsys, tmp_path):
    d, _ = rig
    model = tmp_path / "m.toml"
    model.write_text(hm.example_model_path().read_text())
    for argv, code, words in [
        (["export", tmp_path / "x.hmc", "--plant", d / "true.toml", "--model", model], 2, "not allowed with"),
        (["export", tmp_path / "x.hmc", "--plant", d / "true.toml", "--fs", "6400"], 1, "disagrees with"),
        (["export", tmp_path / "x.hmc", "--plant", d / "true.toml", "--weights", "w_star"], 1, "has none"),
        (["tune", d / "rec.csv", "--plant", d / "true.toml", "--model", model], 2, "not allowed with"),
    ]:
        rc, _, err = _run(capsys, *argv)
        assert rc == code and words in err and err.count("\n") == 1, (argv, rc, err)
