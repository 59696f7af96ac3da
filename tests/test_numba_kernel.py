"""The numba closed loop (tests/numba_kernel.py, the comparison `hardmount bench` times) runs
the same algorithm as the Rust one: J, the weights and a1 agree to 1e-9 relative to their
scale over a few thousand samples of the paper's loop, through the guard's warm-up and first
snapshot, from zero weights and from w* / 2, and across two calls. (Not from w* itself: there
e is what is left of a cancellation and J carries its rounding, 3e-9 relative between the
NumPy reference and Rust as well.)"""
import numpy as np
import pytest

pytest.importorskip("numba")

from numba_kernel import NumbaClosedLoop  # noqa: E402

from hardmount import _core  # noqa: E402
from hardmount.selftuning.design import design_self_tuning, discrete_plant  # noqa: E402
from hardmount.selftuning.reference import FLAGS  # noqa: E402

TOL = 1e-9
N = 5000  # past the guard's warm-up (1024) and its first snapshot (4096)


@pytest.fixture(scope="module")
def design(flexible12):
    return design_self_tuning(flexible12, n=5, method="bilinear")  # skyhook and D_u: algebraic loop


@pytest.fixture(scope="module")
def plant(design):
    return discrete_plant(design.model, design.fs, design.method)


def _loops(design, plant, w0=None, guard=None):
    kw = {**design.kernel_arguments(), "guard": guard}
    matrices = dict(plant_a=plant.A, plant_b=plant.B, plant_c=plant.C, plant_d=plant.D)
    rust = _core.ClosedLoop(controller=_core.SelfTuningController(**kw, w0=w0), **matrices)
    return rust, NumbaClosedLoop(kw, w0=w0, **matrices)


def _relative(x, ref):
    x, ref = np.asarray(x, dtype=float), np.asarray(ref, dtype=float)
    assert x.shape == ref.shape
    return float(np.max(np.abs(x - ref)) / np.max(np.abs(ref)))


def _assert_agree(rust, nb):
    for key in ("J", "w_hist", "w_final", "a1m"):
        assert _relative(nb[key], rust[key]) < TOL, key


@pytest.mark.parametrize("start", ["zero", "half_w_star"])
def test_numba_loop_matches_rust(design, plant, start):
    w0 = 0.5 * design.w_star() if start == "half_w_star" else None
    rust, nb = _loops(design, plant, w0)
    a0 = np.random.default_rng(3).standard_normal((design.n_ref, N))
    r = rust.run(a0, decimate=64, record=True)
    n = nb.run(a0, decimate=64)
    _assert_agree(r, n)
    # The weights moved (the update ran) and the loop did something to a1.
    assert _relative(r["w_final"], r["w_hist"][0]) > 1e-3
    assert np.all(np.isfinite(n["a1m"])) and np.std(n["a1m"]) > 0


def test_numba_loop_matches_rust_n3_zoh(flexible12):
    """Other section counts, and no algebraic loop (zoh: the feedback has no direct gain)."""
    design = design_self_tuning(flexible12, n=3, method="zoh")
    plant = discrete_plant(design.model, design.fs, design.method)
    assert np.prod(np.asarray(design.kernel_arguments()["fb_sos"])[:, 0]) == 0.0
    rust, nb = _loops(design, plant)
    a0 = np.random.default_rng(7).standard_normal((design.n_ref, 3000))
    _assert_agree(rust.run(a0, decimate=64, record=True), nb.run(a0, decimate=64))


def test_cost_guard_gates_the_update_alike(design, plant):
    """The guard's cost test on healthy samples: with a tight cost_ratio the averaged cost goes
    above its reference and the update is skipped (Rust flags those samples RECOVERING); with
    cost_min_drift large the weights
    never count as moved from w0 = w* / 2, so no rollback is due."""
    guard = {"cost_ratio": 1.05, "cost_window": 16, "cost_min_drift": 1e6, "cost_settle": 200,
             "snapshot_every": 256}
    rust, nb = _loops(design, plant, 0.5 * design.w_star(), guard=guard)
    a0 = np.random.default_rng(8).standard_normal((design.n_ref, 4000))
    r = rust.run(a0, decimate=64, record=True)
    _assert_agree(r, nb.run(a0, decimate=64))
    skipped = (np.asarray(r["fault_mask"]) & FLAGS["RECOVERING"]) != 0
    assert 0 < np.count_nonzero(skipped) < skipped.size
    assert r["fault_counts"]["ROLLED_BACK"] == 0


def test_numba_loop_state_carries_over(design, plant):
    rust, nb = _loops(design, plant)
    a0 = np.random.default_rng(4).standard_normal((design.n_ref, 2 * 1600))
    for half in (a0[:, :1600], a0[:, 1600:]):
        _assert_agree(rust.run(half, decimate=64, record=True), nb.run(half, decimate=64))


def test_timed_run_leaves_the_state(design, plant):
    """time_run and compile start from a fresh state and leave the object as it was."""
    a0 = np.random.default_rng(5).standard_normal((design.n_ref, 1000))
    _, nb = _loops(design, plant)
    nb.compile()
    first = nb.run(a0[:, :500])
    assert nb.time_run(a0) > 0
    nb.compile()
    second = nb.run(a0[:, 500:])
    _, fresh = _loops(design, plant)
    whole = fresh.run(a0)
    assert np.array_equal(np.concatenate([first["J"], second["J"]]), whole["J"])


def test_guard_fault_stops_the_run(design, plant):
    """A fault the guard would answer (here a non-finite a0) stops the comparison kernel with
    the sample named, rather than running on without the guard's response."""
    _, nb = _loops(design, plant)
    a0 = np.random.default_rng(6).standard_normal((design.n_ref, 200))
    a0[2, 150] = np.nan
    with pytest.raises(RuntimeError, match="stopped at sample 150: a0 not finite"):
        nb.run(a0)


def test_refuses_what_it_does_not_run(design, plant):
    matrices = dict(plant_a=plant.A, plant_b=plant.B, plant_c=plant.C, plant_d=plant.D)
    kw = design.kernel_arguments()
    with pytest.raises(ValueError, match="u_max must be None"):
        NumbaClosedLoop({**kw, "guard": {"u_max": 1.0}}, **matrices)
    with pytest.raises(ValueError, match="needs the skyhook feedback"):
        NumbaClosedLoop({**kw, "fb_sos": None, "fb_gain": None}, **matrices)


def test_numba_loop_matches_rust_with_one_bank(design, plant, flexible12):
    """The error filter as one bank and its taps (banks="one"): the same agreement."""
    one = design_self_tuning(flexible12, n=5, method="bilinear", banks="one")
    rust, nb = _loops(one, plant)
    a0 = np.random.default_rng(4).standard_normal((one.n_ref, N))
    _assert_agree(rust.run(a0, decimate=64, record=True), nb.run(a0, decimate=64))
