"""The virtual rig and the Sec. 6 protocol on any model: the paper's 6x6 platform, the shipped
three-mount example, a two-mount beam and a four-mount table whose floor has fewer axes than
its platform. Every estimate is checked against the closed loop evaluated directly from the
model's matrices, not against numbers."""
from pathlib import Path

import numpy as np
import pytest

import hardmount as hm
from hardmount.controllers import WeakIntegrator
from hardmount.experiment import (VirtualRig, default_excited_axes, frozen_controller, measure_transmissibility,
                                  perturbed_model, run_experiment)
from hardmount.plant import primary_path_direct, secondary_path_direct
from hardmount.signals import prbs_channels

DATA = Path(__file__).parent / "data"
MODELS = {
    "paper": hm.stewart_flexible,
    "three-mount": lambda: hm.load_model(hm.example_model_path()),
    "two-mount": lambda: hm.load_model(DATA / "two_mount_beam.toml"),
    "four-mount": lambda: hm.load_model(DATA / "four_mount_table.toml"),
}


@pytest.fixture(scope="module", params=sorted(MODELS))
def model(request):
    return MODELS[request.param]()


def exact_transmissibility(rig, design, w, f, *, feedforward=True, feedback=True):
    """Measured a0 -> measured a1 of the frozen loop, from the true model's matrices at the
    bilinear map's warped frequencies: (I + F P2 C_FB)^-1 (P1 + P2 C_FF F), F the sensor filter
    both sensor sets see, C_FB = kv wi/(s + wi) R1^-1 (5), C_FF = H (W_d + beta W_k H)."""
    fw = np.tan(np.pi * f * rig.dt) / (np.pi * rig.dt)
    s = 2j * np.pi * fw
    m = rig.true
    P1 = np.moveaxis(primary_path_direct(m, fw), -1, 0)
    P2 = np.moveaxis(secondary_path_direct(m, fw), -1, 0)
    F = (rig.sensor_filter.evaluate(s) if rig.sensor_filter is not None else np.ones_like(s))[:, None, None]
    nr, ns = m.n_floor, m.n_platform
    C_fb = np.zeros((f.size, m.n_actuators, ns), complex)
    if feedback:
        fb = design.feedback
        C_fb = (fb.kv * fb.wi / (s + fb.wi))[:, None, None] * np.linalg.inv(m.R1)
    C_ff = np.zeros((f.size, m.n_actuators, nr), complex)
    if feedforward:
        wi = design.weak_integrator
        H = WeakIntegrator(wi.a_hz, wi.n).H_zpk().evaluate(s)[:, None, None]
        W = np.asarray(w).reshape(m.n_actuators, 2 * nr)
        C_ff = H * (W[:, :nr] + design.beta * H * W[:, nr:])
    T = np.moveaxis(np.linalg.solve(np.eye(ns) + F * (P2 @ C_fb), P1 + F * (P2 @ C_ff)), 0, -1)
    return T[np.ix_(m.axis_index("platform", rig.measured), m.axis_index("floor", rig.excited))]


def _within_bounds(est, T, f_lo=3.0, f_hi=300.0, coherence=0.99):
    """(share of the coherent bins where |H1 - T| <= 3 x the 95 % bound, share of bins coherent)."""
    keep = (est.freq_hz > f_lo) & (est.freq_hz < f_hi)
    H, r = est.H[..., keep], est.bound[..., keep]
    good = np.broadcast_to(est.coherence[:, None, keep] > coherence, H.shape)
    return float(np.mean(np.abs(H - T)[good] <= 3 * r[good])), float(good.mean())


CONFIGS = {"passive": dict(feedforward=False, feedback=False), "feedback": dict(feedforward=False),
           "model-based": {}}


@pytest.mark.parametrize("config", sorted(CONFIGS))
def test_measured_transmissibility_matches_the_model(model, config):
    rig = VirtualRig.paper(model)
    d = hm.design_self_tuning(model, n=3)
    kw = CONFIGS[config]
    w = d.w_star() if kw.get("feedforward", True) else None
    est = measure_transmissibility(rig, frozen_controller(d, w, **kw), 8.0, nperseg=2**12)
    assert est.H.shape[:2] == (len(rig.measured), len(rig.excited))
    assert est.input_names == rig.excited and est.output_names == rig.measured
    T = exact_transmissibility(rig, d, w, est.freq_hz[(est.freq_hz > 3) & (est.freq_hz < 300)], **kw)
    inside, coherent = _within_bounds(est, T)
    assert inside >= 0.95, (config, inside)
    assert coherent > (0.3 if config != "model-based" else 0.03)  # there are bins to compare
    if config == "passive":  # the check tells the loops apart: not the feedback loop's T
        T_fb = exact_transmissibility(rig, d, None, est.freq_hz[(est.freq_hz > 3) & (est.freq_hz < 300)],
                                      feedforward=False)
        assert _within_bounds(est, T_fb)[0] < 0.5


def test_default_axes_follow_the_model():
    paper, three, two, four = (MODELS[k]() for k in ("paper", "three-mount", "two-mount", "four-mount"))
    assert VirtualRig(paper, paper).excited == ("z", "Rx", "Ry") == VirtualRig(paper, paper).measured
    assert VirtualRig(three, three).excited == ("z", "Rx", "Ry")
    assert VirtualRig(two, two).excited == ("z", "Ry") == VirtualRig(two, two).measured
    rig4 = VirtualRig(four, four)  # the floor has no twist: all three floor axes to all four platform axes
    assert rig4.excited == ("z", "Rx", "Ry") and rig4.measured == ("z", "Rx", "Ry", "tw")
    assert default_excited_axes(paper) == ("z", "Rx", "Ry")
    assert VirtualRig(paper, paper, excited=("x", "Rz")).measured == ("x", "Rz")


def test_paper_excitation_is_unchanged(flexible12):
    """The paper's rig shakes z, Rx, Ry with three shifted copies of one m-sequence, the
    other floor axes still: the signal of Sec. 6, sample for sample."""
    a0, _, _ = VirtualRig.paper(flexible12).prbs_excitation(seed=4)(5000)
    np.testing.assert_array_equal(a0[2:5], prbs_channels(3, 23, 1 << 16, seed=1)[:, :5000])
    assert not a0[[0, 1, 5]].any()


def test_an_axis_the_model_lacks_is_one_line_naming_its_axes():
    two = MODELS["two-mount"]()
    with pytest.raises(ValueError, match=r"has no floor axis 'Rx'; its floor axes are z, Ry$"):
        VirtualRig(two, two, excited=("z", "Rx"))
    rig = VirtualRig(two, two)
    with pytest.raises(ValueError, match=r"has no floor axis 'x'; its floor axes are z, Ry$"):
        rig.prbs_excitation(axes=("x",))
    d = hm.design_self_tuning(two, n=1)
    with pytest.raises(ValueError, match=r"has no platform axis 'tw'; its platform axes are z, Ry$"):
        measure_transmissibility(rig, frozen_controller(d, feedforward=False), 1.0, outputs=("tw",), nperseg=512)
    with pytest.raises(ValueError, match="non-empty list of axis names"):
        VirtualRig(two, two, measured="z")
    four = MODELS["four-mount"]()
    with pytest.raises(ValueError, match="3 floor axes, 4 sensors"):
        VirtualRig(two, four)


def test_perturbed_model_of_a_non_square_floor_is_valid_and_seeded():
    four = MODELS["four-mount"]()
    a, b = perturbed_model(four, 0.1, 3), perturbed_model(four, 0.1, 3)
    assert np.array_equal(a.K0, b.K0) and not np.array_equal(a.K0, four.K0)
    col = np.argmax(np.abs(four.K0), axis=1)  # a non-zero entry of each row
    rows = (a.K0[np.arange(4), col] / four.K0[np.arange(4), col]) ** 2 - 1  # row i scaled by sqrt(1 + d_i)
    assert np.all(np.abs(rows) <= 0.1) and np.any(np.abs(rows) > 0.01)
    np.testing.assert_allclose(a.K0, np.sqrt(1 + rows)[:, None] * four.K0, rtol=1e-12, atol=0)
    assert a.platform_axes == four.platform_axes and a.floor_axes == four.floor_axes
    assert np.all(np.linalg.eigvalsh(a.K) > -1e-9 * np.abs(a.K).max())


@pytest.mark.parametrize("key", ["two-mount", "four-mount"])
def test_the_protocol_tunes_and_measures_any_model(key):
    """Sec. 6 end to end: each configuration is estimated on the model's axes, and the
    self-tuned one agrees with the closed loop of the weights it was frozen at."""
    m = MODELS[key]()
    rig = VirtualRig.paper(m)
    res = run_experiment(rig, orders=(1,), tune_s=4.0, measure_s=8.0, nperseg=2**12)
    assert res.axes == rig.excited and res.outputs == rig.measured
    assert set(res.frf) == {"passive", "feedback", "ff_n1", "model_based_nominal"}
    for est in res.frf.values():
        assert est.H.shape[:2] == (len(rig.measured), len(rig.excited))
    est, d = res.frf["ff_n1"], res.designs[1]
    f = est.freq_hz[(est.freq_hz > 3) & (est.freq_hz < 300)]
    T = exact_transmissibility(rig, d, res.tuning["ff_n1"].w_mean_tail, f)
    inside, _ = _within_bounds(est, T, coherence=0.95)
    assert inside >= 0.95
    assert key in repr(res) or "ExperimentResult" in repr(res)
