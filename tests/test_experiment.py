"""The virtual rig, the frozen closed loop, offline tuning and the frf/tune commands."""
import subprocess
import sys

import numpy as np
import pytest

import hardmount as hm
from hardmount.discrete import modal_freqresp
from hardmount.experiment import VirtualRig, close_loop, frozen_controller, measure_transmissibility, perturbed_model
from hardmount.offline import offline_weights
from hardmount.recording import Recording, save_recording
from hardmount.selftuning.design import design_self_tuning, discrete_plant
from hardmount.selftuning.wopt import optimal_weights


def test_perturbed_model_is_valid_and_seeded(flexible12):
    a, b, c = perturbed_model(flexible12, 0.05, 1), perturbed_model(flexible12, 0.05, 1), perturbed_model(flexible12, 0.05, 2)
    assert np.array_equal(a.K0, b.K0) and not np.array_equal(a.K0, c.K0)
    ratio = np.diag(a.K0) / np.diag(flexible12.K0)
    assert np.all(np.abs(ratio - 1) <= 0.05) and np.any(np.abs(ratio - 1) > 0.005)
    assert np.allclose(a.K[:6, :6] - a.K0, flexible12.K[:6, :6] - flexible12.K0)  # mounts in both
    assert np.array_equal(a.K[6:, 6:], flexible12.K[6:, 6:])  # leaf springs untouched
    with pytest.raises(ValueError, match="rel"):
        perturbed_model(flexible12, 1.5)


def test_rig_plant_includes_sensor_filter(flexible12):
    rig = VirtualRig(flexible12, flexible12)
    f = np.array([0.2, 5.0, 50.0, 2000.0])
    P = modal_freqresp(rig.plant(), f)
    bare = modal_freqresp(discrete_plant(flexible12, rig.fs, rig.method), f)
    T = rig.dt
    warped = np.tan(np.pi * f * T) / (np.pi * T)
    sf = rig.sensor_filter.evaluate(2j * np.pi * warped)
    assert np.allclose(P, bare * sf, rtol=1e-6, atol=1e-12 * np.abs(bare).max())


def test_frozen_loop_matches_frequency_domain(flexible12):
    """close_loop: a0 -> a1m of the assembled loop equals T = S (P1 + P2 C_FF) of the parts."""
    rig = VirtualRig(flexible12, flexible12, sensor_filter=None)
    d = design_self_tuning(flexible12, n=3)
    cl = close_loop(rig.plant(), frozen_controller(d, d.w_star()), 6)
    f = hm.log_frequencies(1.0, 1000.0, 30)
    T_loop = cl.freqresp(f)[6:, :6]
    P = modal_freqresp(rig.plant(), f)
    P1, P2 = P[:, :6], P[:, 6:]
    K = frozen_controller(d, d.w_star()).freqresp(f)
    C_ff, C_fb = K[:, :6], -K[:, 6:]
    mm = lambda X, Y: np.einsum("ijf,jkf->ikf", X, Y)  # noqa: E731
    S = np.moveaxis(np.linalg.inv(np.moveaxis(np.eye(6)[:, :, None] + mm(P2, C_fb), -1, 0)), 0, -1)
    T = mm(S, P1 + mm(P2, C_ff))
    # a wrong interconnection is off by O(1); a dense solve on the 138-state loop near z = 1
    # keeps about 7 digits
    assert np.all(np.abs(T_loop - T).max(axis=(0, 1)) < 1e-6 * np.abs(T).max(axis=(0, 1)))


def test_measured_passive_transmissibility(flexible12):
    """H1 from filtered, noisy measurements recovers the discrete P1 where coherence is high."""
    rig = VirtualRig(flexible12, flexible12)
    d = design_self_tuning(flexible12, n=1)
    est = measure_transmissibility(rig, frozen_controller(d, feedforward=False, feedback=False), 8.0,
                                   nperseg=2**12)
    f = est.freq_hz
    keep = (f > 3) & (f < 200)
    true = modal_freqresp(discrete_plant(flexible12, rig.fs, rig.method), f)[2:5, 2:5][:, :, keep]
    err = np.abs(est.H[:, :, keep] - true)
    good = est.coherence[:, keep] > 0.99
    assert np.mean(err[np.arange(3), np.arange(3)][good] <= 3 * est.bound[np.arange(3), np.arange(3)][:, keep][good]) > 0.9
    assert est.H.shape[:2] == (3, 3)


def _feedback_only_recording(model, seconds, seed=0):
    """a0 white on all axes, feedback on, feedforward off: what `hardmount tune` expects."""
    rig = VirtualRig(model, model, sensor_filter=None, sigma_n0=0.0, sigma_n1=0.0)
    d = design_self_tuning(model, n=3)
    cl = close_loop(rig.plant(), frozen_controller(d, feedforward=False), 6)
    N = int(seconds * rig.fs)
    a0 = np.random.default_rng(seed).standard_normal((6, N))
    y, _ = hm.lsim_discrete(cl, np.vstack([a0, np.zeros((12, N))]))
    return Recording(a0=np.asarray(y)[:6], a1=np.asarray(y)[6:], fs=rig.fs), d


def test_offline_weights_equal_discrete_optimum(flexible12):
    rec, d = _feedback_only_recording(flexible12, 30.0)
    est = offline_weights(rec, d)
    w_opt = optimal_weights(d, n_freq=2**13).w_opt
    assert np.mean(np.abs(est.w - w_opt) / np.abs(w_opt)) < 2e-2
    assert est.residual_cost < 1e-3 * est.initial_cost


def test_offline_refuses_mismatch(flexible12):
    rec, d = _feedback_only_recording(flexible12, 2.0)
    with pytest.raises(ValueError, match="sampled at"):
        offline_weights(rec, design_self_tuning(flexible12, n=3, fs=3200.0))
    with pytest.raises(ValueError, match="too short"):
        offline_weights(Recording(a0=rec.a0[:, :100], a1=rec.a1[:, :100], fs=rec.fs), d)


def test_frf_and_tune_commands(tmp_path, flexible12):
    rec, _ = _feedback_only_recording(flexible12, 6.0)
    path = save_recording(rec, tmp_path / "rec.npz")
    run = lambda *a: subprocess.run([sys.executable, "-m", "hardmount.cli", *a], capture_output=True, text=True)  # noqa: E731
    p = run("frf", str(path), "--out", str(tmp_path / "frf"), "--nperseg", "4096")
    assert p.returncode == 0, p.stderr
    z = np.load(tmp_path / "frf" / "frf.npz")
    assert z["H"].shape[:2] == (6, 6) and (tmp_path / "frf" / "frf.png").stat().st_size > 10_000
    p = run("tune", str(path), "--n", "3", "--out", str(tmp_path / "w.npz"), "--export", str(tmp_path / "c.hmc"))
    assert p.returncode == 0, p.stderr
    w = np.load(tmp_path / "w.npz")
    assert w["w"].shape == (72,) and "filtered-error power down" in p.stdout
    from hardmount.export import controller_from_file

    assert np.array_equal(np.asarray(controller_from_file(tmp_path / "c.hmc").weights), w["w"])
    (tmp_path / "bad.csv").write_text("t,a0:x\n0,1\n")
    p = run("tune", str(tmp_path / "bad.csv"))
    assert p.returncode == 1 and "hardmount tune:" in p.stderr and "Traceback" not in p.stderr


def test_coloured_sensor_noise(flexible12):
    """noise_shape colours both sensor noises, continuing the filter state across chunks."""
    shape = hm.Zpk([], [-2 * np.pi * 50.0], 2 * np.pi * 50.0)  # 50 Hz low-pass
    rig = VirtualRig(flexible12, flexible12, sensor_filter=None, sigma_n0=1.0, sigma_n1=1.0, noise_shape=shape)
    ex = rig.prbs_excitation(seed=3)
    parts = [ex(4096) for _ in range(4)]
    n1 = np.hstack([p[2] for p in parts])
    spec = np.abs(np.fft.rfft(n1[0])) ** 2
    f = np.fft.rfftfreq(n1.shape[1], rig.dt)
    assert spec[(f > 5) & (f < 20)].mean() > 30 * spec[(f > 1000) & (f < 2000)].mean()
    # filter state carried across chunks: no jump at the boundaries beyond the sample-to-sample spread
    steps = np.abs(np.diff(n1[0]))
    assert np.max(steps[[4095, 8191, 12287]]) < 6 * np.std(steps)
