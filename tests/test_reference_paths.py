"""Every path of the Rust kernel against the plain NumPy reference (reference.py): the guard
rails, the actuator clamp with the algebraic loop, the measured-signal overrides, rollback and
a frozen controller. Signals agree to 1e-9 relative to their scale; fault masks and counts
agree exactly. Each test also checks that its path was taken."""
import numpy as np
import pytest

from hardmount import _core
from hardmount.selftuning.banks import bank_sections
from hardmount.selftuning.design import design_self_tuning, discrete_plant
from hardmount.selftuning.reference import FLAGS, ReferenceClosedLoop, ReferenceController

TOL = 1e-9
N = 3200


@pytest.fixture(scope="module")
def design(flexible12):
    return design_self_tuning(flexible12, n=5, method="bilinear")  # skyhook and D_u: algebraic loop


@pytest.fixture(scope="module")
def plant(design):
    return discrete_plant(design.model, design.fs, design.method)


def _loops(design, plant, *, w0=None, guard=None, frozen=False, **changes):
    """The Rust closed loop and the reference one, built from the same arguments."""
    kw = {**design.kernel_arguments(), **changes, "w0": w0, "guard": guard}
    matrices = dict(plant_a=plant.A, plant_b=plant.B, plant_c=plant.C, plant_d=plant.D)
    rust = _core.ClosedLoop(controller=_core.SelfTuningController(**kw), **matrices)
    ref = ReferenceClosedLoop(controller=ReferenceController(**kw), **matrices)
    if frozen:
        rust.freeze()
        ref.freeze()
    return rust, ref


def _relative(x, ref):
    """Largest difference relative to the largest |ref|; non-finite entries (a measured a1m
    during a NaN burst) must sit in the same places with the same values."""
    x, ref = np.asarray(x, dtype=float), np.asarray(ref, dtype=float)
    assert x.shape == ref.shape
    finite = np.isfinite(ref)
    assert np.array_equal(np.isfinite(x), finite)
    assert np.array_equal(x[~finite], ref[~finite], equal_nan=True)
    x, ref = x[finite], ref[finite]
    scale = np.max(np.abs(ref)) if ref.size else 0.0
    if scale == 0.0:
        return float(np.max(np.abs(x), initial=0.0))
    return float(np.max(np.abs(x - ref)) / scale)


def _assert_agree(rust, ref):
    for key in ("u", "a1m", "J", "w_hist", "w_final", "u_max_abs"):
        assert _relative(rust[key], ref[key]) < TOL, key
    assert np.array_equal(np.asarray(rust["fault_mask"]), ref["fault_mask"])
    assert dict(rust["fault_counts"]) == ref["fault_counts"]
    for key in ("faults", "faults_latched", "nonfinite_u"):
        assert rust[key] == ref[key], key


def _joined(parts):
    """The results of consecutive run() calls as one run's."""
    out = {k: np.concatenate([np.asarray(p[k]) for p in parts], axis=-1) for k in ("u", "a1m", "J", "fault_mask")}
    out["w_hist"] = np.concatenate([np.asarray(p["w_hist"]) for p in parts])
    out["w_final"], out["faults"], out["faults_latched"] = (parts[-1][k] for k in ("w_final", "faults", "faults_latched"))
    out["u_max_abs"] = np.max([np.asarray(p["u_max_abs"]) for p in parts], axis=0)
    out["nonfinite_u"] = sum(p["nonfinite_u"] for p in parts)
    out["fault_counts"] = {k: sum(p["fault_counts"][k] for p in parts) for k in parts[0]["fault_counts"]}
    return out


def _run(rust, ref, a0, chunk=320, **injection):
    """Both loops over `a0` in chunks (the state carries over); the last good weights are
    compared after each chunk, the signals over the whole run. Returns the Rust result."""
    got, expected = [], []
    for start in range(0, a0.shape[1], chunk):
        part = slice(start, start + chunk)
        inj = {k: v[:, part] for k, v in injection.items()}
        got.append(rust.run(a0[:, part], record=True, decimate=32, **inj))
        expected.append(ref.run(a0[:, part], record=True, decimate=32, **inj))
        assert _relative(rust.last_good_weights, ref.controller.last_good_weights) < TOL, start
    out = _joined(got)
    _assert_agree(out, _joined(expected))
    return out


def _has(mask, name):
    return (np.asarray(mask) & FLAGS[name]) != 0


def test_flags_and_result_keys_are_the_cores(design, plant):
    assert FLAGS == dict(_core.FAULT_FLAGS)
    rust, ref = _loops(design, plant)
    a0 = np.random.default_rng(12).standard_normal((6, 64))
    for record in (False, True):
        assert set(rust.run(a0, record=record)) == set(ref.run(a0, record=record))


@pytest.mark.parametrize("variant", ["bilinear", "zoh", "no_feedback"])
def test_plain_adaptation(flexible12, design, plant, variant):
    """The loop solved with its inverse (bilinear), no direct feedback path (zoh), no feedback
    at all (with the design's own step: the undamped plant does not take mu_bar = 0.05)."""
    changes = {"mu_bar": 0.05}
    if variant == "zoh":
        design = design_self_tuning(flexible12, n=5, method="zoh")
        plant = discrete_plant(flexible12, design.fs, "zoh")
    if variant == "no_feedback":
        changes = {"fb_sos": None, "fb_gain": None}
    rng = np.random.default_rng(0)
    rust, ref = _loops(design, plant, **changes)
    out = _run(rust, ref, rng.standard_normal((6, N)), n0=0.1 * rng.standard_normal((6, N)),
               n1=1e-3 * rng.standard_normal((6, N)))
    assert (ref.loop_inv is not None) == (variant == "bilinear")
    assert not np.any(out["fault_mask"])
    assert np.max(np.abs(out["w_final"])) > 0.1  # the weights did adapt


@pytest.mark.parametrize("policy", ["hold", "ramp_to_zero"])
def test_nan_in_a0_and_a1(design, plant, policy):
    """A NaN burst in the floor sensors (skipped before the feedforward) and a longer inf
    burst in the platform sensors (after it); the ramp reaches zero within the second. The
    transient after each burst suspends adaptation on the cost test, and a short cost_settle
    renews the reference."""
    guard = {"on_bad_data": policy, "snapshot_every": 256, "cost_settle": 200}
    if policy == "ramp_to_zero":
        guard["ramp_samples"] = 40
    rng = np.random.default_rng(1)
    rust, ref = _loops(design, plant, w0=0.8 * design.w_star(), guard=guard)
    n0, n1 = np.zeros((6, N)), np.zeros((6, N))
    n0[2, 1400:1420] = -np.inf  # a0m infinite: beyond a0_max too, but only NONFINITE_INPUT
    n1[4, 2200:2300] = np.nan
    out = _run(rust, ref, rng.standard_normal((6, N)), n0=n0, n1=n1)
    bad = np.zeros(N, bool)
    bad[1400:1420] = bad[2200:2300] = True
    assert np.array_equal(_has(out["fault_mask"], "NONFINITE_INPUT"), bad)
    assert np.array_equal(_has(out["fault_mask"], "HOLDING"), bad)
    assert not _has(out["fault_mask"], "OUT_OF_RANGE").any()
    assert out["fault_counts"]["RECOVERING"] > 2 * bad.sum()
    u = np.asarray(out["u"])
    if policy == "hold":
        assert np.all(u[:, 2200:2300] == u[:, [2199]])
    else:
        assert np.all(u[:, 2240:2300] == 0.0) and np.any(u[:, 2210] != 0.0)


def test_out_of_range(design, plant):
    rng = np.random.default_rng(2)
    rust, ref = _loops(design, plant, w0=design.w_star(), guard={"a0_max": 3.0, "snapshot_every": 256})
    a0 = rng.standard_normal((6, N))
    n1 = np.zeros((6, N))
    n1[1, 1700:1705] = 2e6  # beyond the default a1_max = 1e6
    out = _run(rust, ref, a0, n1=n1)
    over = _has(out["fault_mask"], "OUT_OF_RANGE")
    assert np.all(over[np.any(np.abs(a0) > 3.0, axis=0)]) and np.all(over[1700:1705])
    assert over.sum() > 50


def test_stuck_sensor(design, plant):
    rng = np.random.default_rng(3)
    rust, ref = _loops(design, plant, w0=design.w_star(), guard={"stuck_after": 32, "snapshot_every": 256})
    o0, o1 = np.full((6, N), np.nan), np.full((6, N), np.nan)
    o0[1, 1200:1500] = 0.2
    o1[3, 2200:2600] = -0.01
    out = _run(rust, ref, rng.standard_normal((6, N)), a0_override=o0, a1_override=o1)
    stuck = np.zeros(N, bool)
    stuck[1232:1500] = stuck[2232:2600] = True
    assert np.array_equal(_has(out["fault_mask"], "STUCK_INPUT"), stuck)
    assert np.all(np.asarray(out["a1m"])[3, 2200:2600] == -0.01)


@pytest.mark.parametrize("u_max", [100.0, [100.0, 80.0, 150.0, np.inf, 100.0, 120.0]])
def test_actuator_limits_clamp(design, plant, u_max):
    """Limits well inside the control law's range, with the algebraic loop of the bilinear
    plant and skyhook: the clamp iteration solves the loop with the clamped channels fixed."""
    rng = np.random.default_rng(4)
    rust, ref = _loops(design, plant, w0=design.w_star(), guard={"u_max": u_max, "snapshot_every": 256})
    out = _run(rust, ref, rng.standard_normal((6, N)), n1=1e-3 * rng.standard_normal((6, N)))
    assert ref.loop_inv is not None
    limits = np.broadcast_to(np.asarray(u_max, dtype=float), (6,))
    assert np.all(np.abs(np.asarray(out["u"])) <= limits[:, None])
    assert 0.1 * N < out["fault_counts"]["SATURATED"] < 0.9 * N
    assert not np.array_equal(out["w_final"], design.w_star())  # adapted on the unsaturated samples


@pytest.mark.parametrize("u_max", [None, 100.0])
def test_overrides_wrong_and_stuck_sensors(design, plant, u_max):
    """A floor sensor reading another signal, a platform sensor stuck (undetected: stuck_after
    is off) and one of the wrong sign: the loop is solved with the overridden a1m fixed, with
    and without clamped actuators."""
    rng = np.random.default_rng(5)
    a0 = rng.standard_normal((6, N))
    clean = _core.ClosedLoop(controller=_core.SelfTuningController(**design.kernel_arguments(), w0=design.w_star()),
                             plant_a=plant.A, plant_b=plant.B, plant_c=plant.C, plant_d=plant.D)
    a1m = np.asarray(clean.run(a0, record=True)["a1m"])
    o0, o1 = np.full((6, N), np.nan), np.full((6, N), np.nan)
    o0[0, 800:2400] = rng.standard_normal(1600)
    o1[2, 1500:2000] = 0.01
    o1[5, 1800:2800] = -a1m[5, 1800:2800]
    guard = {"snapshot_every": 256} | ({} if u_max is None else {"u_max": u_max})
    rust, ref = _loops(design, plant, w0=design.w_star(), guard=guard)
    out = _run(rust, ref, a0, a0_override=o0, a1_override=o1)
    got = np.asarray(out["a1m"])
    assert np.all(got[2, 1500:2000] == 0.01) and np.array_equal(got[5, 1800:2800], o1[5, 1800:2800])
    assert not _has(out["fault_mask"], "STUCK_INPUT").any()
    if u_max is not None:
        assert _has(out["fault_mask"], "SATURATED")[1800:2800].any()


def test_weight_norm_divergence_is_rolled_back(design, plant):
    bound = 1.001 * np.linalg.norm(design.w_star())
    rng = np.random.default_rng(6)
    rust, ref = _loops(design, plant, w0=design.w_star(), mu_bar=0.05,
                       guard={"w_norm_max": bound, "snapshot_every": 256})
    out = _run(rust, ref, rng.standard_normal((6, N)), n1=0.5 * rng.standard_normal((6, N)))
    assert out["fault_counts"]["DIVERGED"] > 0 and out["fault_counts"]["ROLLED_BACK"] > 0
    assert np.all(np.linalg.norm(np.asarray(out["w_hist"]), axis=1) <= bound)


@pytest.mark.parametrize("sign, mu_bar, noise, start", [
    (-1.0, 0.05, 0.0, 0), (1.0, 1.9, 0.0, 0), (1.0, 0.5, 0.5, 1500), (1.0, 0.05, 0.5, 2000)])
def test_cost_divergence_is_rolled_back(design, plant, sign, mu_bar, noise, start):
    """The cost test: an error filter of the wrong sign, a step near the stability limit, or
    platform sensor noise switched on at `start` (a changed disturbance: the cost stays high
    with the last good and with the trusted weights, and the reference is renewed; started
    late, after clean snapshots, the last good weights differ from the trusted ones).
    Rollbacks without DIVERGED are the probation's."""
    kw = design.kernel_arguments()
    guard = {"snapshot_every": 256, "cost_window": 32, "cost_ratio": 4.0, "cost_min_drift": 0.005}
    rust, ref = _loops(design, plant, w0=0.5 * design.w_star(), guard=guard, mu_bar=mu_bar,
                       mix_c=sign * kw["mix_c"], mix_d=sign * kw["mix_d"])
    rng = np.random.default_rng(7)
    a0, n1 = rng.standard_normal((6, N)), np.zeros((6, N))
    n1[:, start:] = noise * rng.standard_normal((6, N - start))
    out = _run(rust, ref, a0, n1=n1)
    c = out["fault_counts"]
    assert c["DIVERGED"] > 0 and c["ROLLED_BACK"] > c["DIVERGED"]


def test_frozen_controller(design, plant):
    """Frozen: W kept bit for bit through a burst of bad data and clamped outputs, no
    RECOVERING (the guard is not what stops the update)."""
    rng = np.random.default_rng(8)
    rust, ref = _loops(design, plant, w0=design.w_star(), guard={"u_max": 120.0}, frozen=True)
    n1 = np.zeros((6, N))
    n1[0, 1000:1030] = np.nan
    out = _run(rust, ref, rng.standard_normal((6, N)), n1=n1)
    assert np.array_equal(out["w_final"], design.w_star()) and np.array_equal(ref.weights, design.w_star())
    assert out["fault_counts"]["SATURATED"] > 0 and out["fault_counts"]["HOLDING"] == 30
    assert not _has(out["fault_mask"], "RECOVERING")[1030:].any()


def test_nonfinite_output_falls_back(design, plant):
    """With the range checks off, a finite but huge floor reading overflows u_FF; every
    platform sensor overridden keeps a1m finite, so the output check itself trips: filters
    reset, weights rolled back, the policy's output held."""
    rng = np.random.default_rng(9)
    rust, ref = _loops(design, plant, w0=design.w_star(), guard={"a0_max": np.inf, "a1_max": np.inf})
    o0, o1 = np.full((6, N), np.nan), np.full((6, N), np.nan)
    o0[:, 2000:2003] = 1e308
    o1[:, 1990:2010] = 0.0
    out = _run(rust, ref, rng.standard_normal((6, N)), a0_override=o0, a1_override=o1)
    assert np.all(_has(out["fault_mask"], "NONFINITE_OUTPUT")[2000:2003])
    assert out["fault_counts"]["NONFINITE_OUTPUT"] == 3 and out["nonfinite_u"] == 0


def test_open_loop_controller_paths(design):
    """`SelfTuningConfig::step` (feedback bank advanced in the step): NaN, out of range, a
    clamp and an overflowing output."""
    rng = np.random.default_rng(10)
    n = 2000
    a0, a1 = rng.standard_normal((6, n)), 0.05 * rng.standard_normal((6, n))
    a0[1, 300:310] = np.nan
    a1[2, 600:640] = 5.0
    a0[:, 1500] = 1e308
    guard = {"a0_max": np.inf, "a1_max": 1.0, "u_max": 150.0, "snapshot_every": 128, "ramp_samples": 16}
    kw = {**design.kernel_arguments(), "w0": design.w_star(), "guard": guard}
    rust, ref = _core.SelfTuningController(**kw), ReferenceController(**kw)
    masks = []
    for k in range(n):
        u, j = rust.step(a0[:, k], a1[:, k])
        u_ref, j_ref = ref.step(a0[:, k], a1[:, k])
        assert np.max(np.abs(np.asarray(u) - u_ref)) <= TOL * max(1.0, np.max(np.abs(u_ref))), k
        assert abs(j - j_ref) <= TOL * max(1.0, abs(j_ref)), k
        assert rust.faults == ref.faults, k
        masks.append(ref.faults)
    assert _relative(rust.weights, ref.weights) < TOL
    assert dict(rust.fault_counts) == ref.fault_counts and rust.faults_latched == ref.faults_latched
    assert _relative(rust.last_good_weights, ref.last_good_weights) < TOL
    for name in ("NONFINITE_INPUT", "OUT_OF_RANGE", "SATURATED", "NONFINITE_OUTPUT", "HOLDING"):
        assert ref.fault_counts[name] > 0, name
    for c in (rust, ref):
        c.clear_faults()
        c.reset()
        c.freeze()
    out, expected = rust.run(a0[:, :400], a1[:, :400], decimate=40), ref.run(a0[:, :400], a1[:, :400], decimate=40)
    for key in ("u", "J", "w_hist"):
        assert _relative(out[key], expected[key]) < TOL, key
    assert rust.samples == ref.samples == 400 and rust.faults_latched == ref.faults_latched
    assert np.array_equal(ref.weights, design.w_star())


def test_any_number_of_error_filter_banks(design):
    """The update takes K banks of deriv_sos: the core's one bank with its taps against the
    taps written out as three cascades (each the bank and one FIR section), plus a fourth bank
    with zero mixing columns, which changes nothing."""
    rng = np.random.default_rng(11)
    a0, a1 = rng.standard_normal((6, 500)), rng.standard_normal((6, 500))
    kw = design_self_tuning(design.model, n=design.weak_integrator.n, banks="one").kernel_arguments()
    assert len(kw["deriv_sos"]) == 1 and kw["deriv_taps"].shape == (3, 3)
    out = _core.SelfTuningController(**kw).run(a0, a1, decimate=25)
    extra = np.array([[0.5, 0.2, 0.0, 1.0, -0.3, 0.0]])
    kw4 = {**kw, "deriv_sos": bank_sections(kw["deriv_sos"], kw["deriv_taps"]) + [extra], "deriv_taps": None,
           "mix_b": np.hstack([kw["mix_b"], np.zeros((kw["mix_b"].shape[0], 6))]),
           "mix_d": np.hstack([kw["mix_d"], np.zeros((kw["mix_d"].shape[0], 6))])}
    ref = ReferenceController(**kw4).run(a0, a1, decimate=25)
    for key in ("u", "J", "w_hist"):
        assert _relative(out[key], ref[key]) < TOL, key
    with pytest.raises(ValueError, match="mix_b"):
        ReferenceController(**{**kw4, "mix_b": kw["mix_b"]})


@pytest.mark.parametrize("guard, match", [
    ({"u_max": -1.0}, "u_max"),
    ({"u_max": [1.0, 2.0]}, "u_max"),
    ({"cost_ratio": 0.5}, "cost_ratio"),
    ({"on_bad_data": "explode"}, "on_bad_data"),
    ({"ramp_samples": 0}, "ramp_samples"),
    ({"recover": 3}, "unknown guard parameter"),
    ({"stuck_after": -1}, "stuck_after"),
])
def test_guard_parameters_are_refused_alike(design, guard, match):
    for build in (_core.SelfTuningController, ReferenceController):
        with pytest.raises(ValueError, match=match):
            build(**design.kernel_arguments(), guard=guard)


def test_guard_parameters_are_read_alike(design):
    guard = {"u_max": 50.0, "on_bad_data": "hold", "cost_window": 16}
    rust = _core.SelfTuningController(**design.kernel_arguments(), guard=guard)
    ref = ReferenceController(**design.kernel_arguments(), guard=guard)
    for key, value in rust.guard.items():
        assert np.array_equal(ref.guard.config[key], value) if key == "u_max" else ref.guard.config[key] == value, key
