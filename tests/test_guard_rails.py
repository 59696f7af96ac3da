"""Guard rails of the real-time controller (docs/guard-rails.md) in the paper's closed loop:
every fault-injection scenario keeps the outputs finite and bounded, raises and clears its
flags, and leaves the weights recovered; divergence is rolled back."""
import re

import numpy as np
import pytest

from hardmount import _core
from hardmount.selftuning.design import design_self_tuning, discrete_plant
from hardmount.selftuning.faults import SCENARIOS, run_fault_scenarios
from hardmount.selftuning.simulate import build_closed_loop, build_controller

FLAGS = _core.FAULT_FLAGS


@pytest.fixture(scope="module")
def design_n5(flexible12):
    return design_self_tuning(flexible12, n=5, method="bilinear")


@pytest.fixture(scope="module")
def reliability():
    timings = {}
    r = run_fault_scenarios(quick=True, timings=timings)
    r["_timings"] = timings
    return r


def _loop(design, plant=None, w0=None, guard=None):
    kw = design.kernel_arguments()
    if w0 is not None:
        kw["w0"] = w0
    if guard is not None:
        kw["guard"] = guard
    P = discrete_plant(plant or design.model, design.fs, design.method)
    return _core.ClosedLoop(controller=_core.SelfTuningController(**kw), plant_a=P.A, plant_b=P.B,
                            plant_c=P.C, plant_d=P.D)


def test_reliability_has_the_results_json_shape(reliability):
    assert set(reliability) - {"_timings"} == set(SCENARIOS)
    for name in SCENARIOS:
        r = reliability[name]
        extra = {"resume"} if name == "sensor_outage" else set()
        assert set(r) == {"nonfinite_outputs", "max_abs_u", "fault_flags", "weights_recovered", "final_bias"} | extra
        assert isinstance(r["nonfinite_outputs"], int) and isinstance(r["weights_recovered"], bool)
        assert all(f in FLAGS for f in r["fault_flags"])
    assert set(reliability["_timings"]) == set(SCENARIOS)


def test_resume_after_an_outage_is_bumpless(reliability):
    """The output returns to the control law over resume_samples: its largest per-sample
    change stays within 10x of a normal run's 99th percentile, while without the blend the
    first good sample jumps by orders of magnitude more."""
    r = reliability["sensor_outage"]["resume"]
    assert r["ratio"] == pytest.approx(r["max_step"] / r["normal_p99_step"])
    assert r["ratio"] <= 10.0, r
    assert r["without_blend_max_step"] > 50 * r["max_step"], r


@pytest.mark.parametrize("name", SCENARIOS)
def test_scenario_is_bounded_finite_and_recovers(reliability, name):
    r = reliability[name]
    assert r["nonfinite_outputs"] == 0
    assert np.isfinite(r["max_abs_u"]) and r["max_abs_u"] < 2000.0  # peaks of a normal run are ~500 N
    assert r["weights_recovered"], r
    assert np.isfinite(r["final_bias"])


def test_scenarios_raise_their_flags(reliability):
    assert {"NONFINITE_INPUT", "HOLDING"} <= set(reliability["nan_burst"]["fault_flags"])
    assert {"STUCK_INPUT", "HOLDING"} <= set(reliability["stuck_sensor"]["fault_flags"])
    assert "SATURATED" in reliability["saturation"]["fault_flags"]
    assert "DIVERGED" not in reliability["p2hat_30pct_off"]["fault_flags"]
    for r in reliability.values():
        if isinstance(r, dict) and "fault_flags" in r:
            assert "NONFINITE_OUTPUT" not in r["fault_flags"]


def test_nan_measurements_hold_then_clear(design_n5):
    """NaN/inf in n1 and n0 are faults of the measurement: u stays finite, the flags are
    raised while they last and cleared after, and the weights are not touched by them."""
    rng = np.random.default_rng(0)
    loop = build_closed_loop(design_n5, w0=design_n5.w_star())
    loop.run(rng.standard_normal((6, 3200)))
    w_before = np.asarray(loop.weights)
    n1 = np.zeros((6, 640))
    n1[1, 100:140] = np.nan
    n0 = np.zeros((6, 640))
    n0[4, 300:310] = -np.inf
    out = loop.run(rng.standard_normal((6, 640)), n0=n0, n1=n1, record=True)
    assert out["nonfinite_u"] == 0 and np.all(np.isfinite(out["u"]))
    mask = np.asarray(out["fault_mask"])
    bad = np.zeros(640, bool)
    bad[100:140] = bad[300:310] = True
    assert np.all((mask[bad] & FLAGS["NONFINITE_INPUT"]) != 0)
    assert np.all((mask[~bad] & FLAGS["NONFINITE_INPUT"]) == 0)
    assert out["fault_counts"]["HOLDING"] == 50
    # Ramp to zero (the default) from the last good output.
    u = np.asarray(out["u"])
    assert np.allclose(u[:, 101], u[:, 99] * (1 - 2 / 1024), rtol=1e-12)
    assert np.linalg.norm(np.asarray(loop.weights) - w_before) / np.linalg.norm(w_before) < 1e-3
    loop.run(rng.standard_normal((6, 64000)))
    assert loop.faults == 0 and loop.faults_latched & FLAGS["NONFINITE_INPUT"]
    loop.clear_faults()
    assert loop.faults_latched == 0


def test_a_nan_in_the_true_floor_motion_is_refused_before_the_run(design_n5):
    """The true a0 drives the plant, which no guard protects: a NaN there is refused by the core
    before the run, naming its channel and sample, and the loop is left as it was. The same
    fault in a measurement (n0) is the guard's to handle, above."""
    loop = build_closed_loop(design_n5)
    a0 = np.random.default_rng(1).standard_normal((6, 200))
    a0[4, 17] = np.nan
    w_before = np.asarray(loop.weights).copy()
    with pytest.raises(ValueError, match=re.escape("a0[4, 17] is not finite: the true floor motion")):
        loop.run(a0)
    assert np.array_equal(loop.weights, w_before) and sum(loop.fault_counts.values()) == 0
    with pytest.raises(ValueError, match=re.escape("a0[4, 17] is not finite")):
        _core.bench_floor_driven(loop, a0)


def test_open_loop_step_accepts_bad_samples(design_n5):
    ctrl = build_controller(design_n5, design_n5.w_star())
    u, _ = ctrl.step(np.ones(6), np.ones(6))
    u_nan, j = ctrl.step(np.full(6, np.nan), np.ones(6))
    assert np.all(np.isfinite(u_nan)) and np.isfinite(j)
    assert ctrl.faults & FLAGS["NONFINITE_INPUT"]
    ctrl.step(np.ones(6), np.full(6, 2e6))
    assert ctrl.faults & FLAGS["OUT_OF_RANGE"]
    assert _core.fault_names(ctrl.faults_latched) == ["NONFINITE_INPUT", "OUT_OF_RANGE", "HOLDING", "RECOVERING"]
    assert ctrl.fault_counts["HOLDING"] == 2
    ctrl.reset()
    assert ctrl.faults_latched == 0 and ctrl.samples == 0


def test_actuator_limits_clamp_the_closed_loop(design_n5):
    rng = np.random.default_rng(1)
    loop = _loop(design_n5, w0=design_n5.w_star(), guard={"u_max": 200.0})
    out = loop.run(rng.standard_normal((6, 6400)), record=True)
    u = np.asarray(out["u"])
    assert np.max(np.abs(u)) <= 200.0 and np.max(out["u_max_abs"]) == 200.0
    assert out["fault_counts"]["SATURATED"] > 0
    assert loop.guard["u_max"] == [200.0] * 6


def test_stuck_sensor_override_is_detected(design_n5):
    rng = np.random.default_rng(2)
    loop = _loop(design_n5, w0=design_n5.w_star(), guard={"stuck_after": 32})
    loop.run(rng.standard_normal((6, 3200)))
    ov = np.full((6, 1000), np.nan)
    ov[0, 200:600] = 0.01
    out = loop.run(rng.standard_normal((6, 1000)), a1_override=ov, record=True)
    a1m = np.asarray(out["a1m"])
    assert np.all(a1m[0, 200:600] == 0.01)
    mask = np.asarray(out["fault_mask"])
    stuck = (mask & FLAGS["STUCK_INPUT"]) != 0
    assert not stuck[:232].any() and stuck[232:600].all() and not stuck[600:].any()
    assert out["nonfinite_u"] == 0


def test_divergence_is_rolled_back(design_n5):
    """An error filter of the wrong sign (SPR violated) with a large step: without the cost
    test the weights run away; with it they are rolled back and stay bounded."""
    kw = design_n5.kernel_arguments()
    kw["mix_c"], kw["mix_d"] = -kw["mix_c"], -kw["mix_d"]
    kw["mu_bar"] = 0.05
    P = discrete_plant(design_n5.model, design_n5.fs, design_n5.method)
    rng = np.random.default_rng(3)
    a0 = rng.standard_normal((6, 6400 * 4))

    def run(guard):
        c = _core.SelfTuningController(**kw, w0=design_n5.w_star(), guard=guard)
        loop = _core.ClosedLoop(controller=c, plant_a=P.A, plant_b=P.B, plant_c=P.C, plant_d=P.D)
        out = loop.run(a0, decimate=64)
        w = np.asarray(out["w_hist"])
        return loop, out, np.max(np.linalg.norm(w - design_n5.w_star(), axis=1)) / np.linalg.norm(design_n5.w_star())

    _, _, drift_off = run({"cost_ratio": float("inf")})
    loop, out, drift_on = run({"snapshot_every": 1024})
    assert out["fault_counts"]["ROLLED_BACK"] > 0 and out["fault_counts"]["DIVERGED"] > 0
    assert drift_off > 5 * drift_on, (drift_off, drift_on)
    assert out["nonfinite_u"] == 0
    assert np.all(np.isfinite(out["w_final"]))


def test_a1_driven_out_of_range_by_a_felms_runaway_is_rolled_back(design_n5):
    """FeLMS has no estimate of a1 without feedforward, so an a1 it drives out of range
    (mu_bar 1.9, the top of eq. 45's range, on the paper's plant: the weights reach 1e10
    within the cost test's warm-up) was held as bad data forever, the ruined weights kept. Out
    of range for cost_window / 4 samples in a row while a0 is in range, it is a runaway:
    DIVERGED, rolled back, the held output zeroed, adaptation stopped after repeated strikes
    at the trusted weights; and once the plant has rung down, a1 is back in range. The NumPy
    guard does the same, sample for sample."""
    kw = {**design_n5.kernel_arguments(), "mu_bar": 1.9}
    P = discrete_plant(design_n5.model, design_n5.fs, design_n5.method)
    a0 = np.random.default_rng(5).standard_normal((6, 6400))
    c = _core.SelfTuningController(**kw)
    loop = _core.ClosedLoop(controller=c, plant_a=P.A, plant_b=P.B, plant_c=P.C, plant_d=P.D)
    out = loop.run(a0, decimate=64, record=True)
    counts, mask = out["fault_counts"], np.asarray(out["fault_mask"])
    assert counts["DIVERGED"] > 0 and counts["OUT_OF_RANGE"] > 0 and out["nonfinite_u"] == 0
    assert np.all(np.asarray(out["w_final"]) == 0)  # the trusted weights of a new controller
    # the first rollback ends a run of cost_window / 4 out-of-range frames
    k = int(np.flatnonzero(mask & _core.FAULT_FLAGS["DIVERGED"])[0])
    assert np.all(mask[k - 63:k + 1] & _core.FAULT_FLAGS["OUT_OF_RANGE"])
    from hardmount.selftuning.reference import ReferenceClosedLoop, ReferenceController
    ref = ReferenceClosedLoop(controller=ReferenceController(**kw), plant_a=P.A, plant_b=P.B, plant_c=P.C,
                              plant_d=P.D)
    want = ref.run(a0[:, :2000], decimate=64, record=True)
    got = _core.ClosedLoop(controller=_core.SelfTuningController(**kw), plant_a=P.A, plant_b=P.B, plant_c=P.C,
                           plant_d=P.D).run(a0[:, :2000], decimate=64, record=True)
    assert np.array_equal(np.asarray(got["fault_mask"]), np.asarray(want["fault_mask"]))


def test_weight_norm_bound(design_n5):
    bound = 1.05 * np.linalg.norm(design_n5.w_star())
    loop = _loop(design_n5, w0=design_n5.w_star(), guard={"w_norm_max": bound, "snapshot_every": 256})
    rng = np.random.default_rng(4)
    out = loop.run(rng.standard_normal((6, 6400)), n1=0.5 * rng.standard_normal((6, 6400)))
    assert np.all(np.linalg.norm(np.asarray(out["w_hist"]), axis=1) <= bound)


def test_plant_swap_keeps_the_controller(design_n5, flexible12):
    loop = build_closed_loop(design_n5, w0=design_n5.w_star())
    rng = np.random.default_rng(5)
    loop.run(rng.standard_normal((6, 640)))
    P = discrete_plant(flexible12.with_matrices(K0=1.2 * flexible12.K0), design_n5.fs, design_n5.method)
    loop.set_plant(plant_a=P.A, plant_b=P.B, plant_c=P.C, plant_d=P.D)
    out = loop.run(rng.standard_normal((6, 640)))
    assert out["nonfinite_u"] == 0
    with pytest.raises(ValueError, match="plant_a"):
        loop.set_plant(plant_a=P.A[:2, :2], plant_b=P.B[:2], plant_c=P.C[:, :2], plant_d=P.D)


@pytest.mark.parametrize("guard, match", [
    ({"u_max": -1.0}, "u_max"),
    ({"u_max": [1.0, 2.0]}, "u_max"),
    ({"cost_ratio": 0.5}, "cost_ratio"),
    ({"on_bad_data": "explode"}, "on_bad_data"),
    ({"ramp_samples": 0}, "ramp_samples"),
    ({"recover": 3}, "unknown guard parameter"),
    ({"stuck_after": -1}, "stuck_after"),
])
def test_guard_parameters_are_checked(design_n5, guard, match):
    with pytest.raises(ValueError, match=match):
        _core.SelfTuningController(**design_n5.kernel_arguments(), guard=guard)


def test_guard_defaults_are_documented():
    g = _core.guard_defaults()
    assert g["a0_max"] == g["a1_max"] == 1e6 and g["u_max"] is None
    assert g["on_bad_data"] == "ramp_to_zero" and g["ramp_samples"] == 1024
    assert g["w_norm_max"] == float("inf") and g["cost_ratio"] == 100.0
    assert g["stuck_after"] == 0 and g["recover_after"] == 64
