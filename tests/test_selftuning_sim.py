"""The Rust kernel against the NumPy reference, and the closed loop against the analysis."""
import numpy as np
import pytest

import hardmount as hm
from hardmount import _core
from hardmount.selftuning.design import design_self_tuning, discrete_plant
from hardmount.selftuning.reference import ReferenceClosedLoop, ReferenceController
from hardmount.selftuning.simulate import build_closed_loop, build_controller, simulate
from hardmount.selftuning.wopt import optimal_weights


@pytest.fixture(scope="module")
def design_n5(flexible12):
    return design_self_tuning(flexible12, n=5, method="bilinear")


def _relative(x, ref):
    return float(np.max(np.abs(x - ref)) / np.max(np.abs(ref)))


@pytest.mark.parametrize("method, seconds", [("bilinear", 1.0), ("zoh", 0.25)])
def test_rust_matches_numpy_reference(flexible12, method, seconds):
    """w(k) of the Rust closed loop equals the plain NumPy per-sample loop to 1e-9 relative."""
    d = design_self_tuning(flexible12, n=5, method=method, mu_bar=0.05)  # large step: w moves a lot
    P = discrete_plant(flexible12, d.fs, d.method)
    rng = np.random.default_rng(3)
    N = int(seconds * d.fs)
    a0, n0, n1 = rng.standard_normal((6, N)), 0.1 * rng.standard_normal((6, N)), 1e-3 * rng.standard_normal((6, N))
    ref = ReferenceClosedLoop(controller=ReferenceController(**d.kernel_arguments()), plant_a=P.A, plant_b=P.B,
                              plant_c=P.C, plant_d=P.D).run(a0, n0=n0, n1=n1, decimate=32)
    rust = build_closed_loop(d).run(a0, n0=n0, n1=n1, decimate=32)
    assert np.max(np.abs(ref["w_final"])) > 1.0  # the weights did adapt
    assert _relative(np.asarray(rust["w_hist"]), ref["w_hist"]) < 1e-9
    assert _relative(np.asarray(rust["J"]), ref["J"]) < 1e-9


def test_open_loop_controller_matches_reference(design_n5):
    rng = np.random.default_rng(4)
    a0, a1 = rng.standard_normal((6, 800)), rng.standard_normal((6, 800))
    ctrl = build_controller(design_n5)
    out = ctrl.run(a0, a1, decimate=8)
    ref = ReferenceController(**design_n5.kernel_arguments())
    u_ref, J_ref = zip(*(ref.step(a0[:, k], a1[:, k]) for k in range(800)))
    assert _relative(np.asarray(out["u"]), np.array(u_ref).T) < 1e-9
    assert _relative(np.asarray(out["J"]), np.array(J_ref)) < 1e-9
    assert _relative(np.asarray(ctrl.weights), ref.weights) < 1e-9


def test_per_sample_equals_block(design_n5):
    rng = np.random.default_rng(5)
    a0, a1 = rng.standard_normal((6, 300)), rng.standard_normal((6, 300))
    block, single = build_controller(design_n5), build_controller(design_n5)
    out = block.run(a0, a1)
    steps = [single.step(a0[:, k], a1[:, k]) for k in range(300)]
    assert np.array_equal(np.asarray(out["u"]), np.array([np.asarray(u) for u, _ in steps]).T)
    assert np.array_equal(np.asarray(block.weights), np.asarray(single.weights))


def test_chunked_closed_loop_equals_one_run(design_n5):
    rng = np.random.default_rng(6)
    a0 = rng.standard_normal((6, 1280))
    one = build_closed_loop(design_n5).run(a0, decimate=64)
    loop = build_closed_loop(design_n5)
    parts = [loop.run(a0[:, i:i + 320], decimate=64) for i in range(0, 1280, 320)]
    assert np.array_equal(np.concatenate([np.asarray(p["J"]) for p in parts]), np.asarray(one["J"]))
    assert np.array_equal(np.concatenate([np.asarray(p["w_hist"]) for p in parts]), np.asarray(one["w_hist"]))


def test_freeze_keeps_weights_and_resume_adapts(design_n5):
    rng = np.random.default_rng(7)
    loop = build_closed_loop(design_n5, w0=design_n5.w_star())
    loop.freeze()
    assert not loop.adapting
    loop.run(rng.standard_normal((6, 640)))
    assert np.array_equal(np.asarray(loop.weights), design_n5.w_star())
    loop.resume()
    loop.run(rng.standard_normal((6, 640)))
    assert not np.array_equal(np.asarray(loop.weights), design_n5.w_star())
    w = np.asarray(loop.weights) * 0.5
    loop.weights = w
    assert np.array_equal(np.asarray(loop.weights), w)


def test_converges_to_the_discrete_optimum(flexible12):
    """n = 3, 40 s: the tail cost equals the frequency-domain J(w_opt) and w approaches w_opt."""
    d = design_self_tuning(flexible12, n=3)
    o = optimal_weights(d, n_freq=2**13)
    r = simulate(d, 40.0, seed=2)
    r.w_opt = o.w_opt
    tail = r.J[-len(r.J) // 4:].mean()
    assert tail == pytest.approx(o.cost_min, rel=0.15)
    assert r.bias("w_opt") < 5e-3 < r.bias("w_opt") * 1e3
    assert r.J[:10].mean() > 1e3 * tail


def test_small_siso_plant_converges_to_wiener():
    """Any plant, not only the paper's: a 1-DOF isolator tunes to its analytic Wiener weights."""
    m = hm.MechanicalModel([[2.0]], [[8.0]], [[4e4]], [[8.0]], [[4e4]], [[1.0]], name="1-DOF")
    d = design_self_tuning(m, n=5, feedback=hm.SkyhookFeedback([[1.0]], kv=60.0), mu_bar=5e-3)
    r = simulate(d, 30.0, seed=0)
    w_star = d.w_star()
    assert np.allclose(r.w_mean_tail, w_star, rtol=1e-3)
    assert r.bias() < 1e-3


def test_simulation_result_object(design_n5):
    r = simulate(design_n5, 1.0, seed=0, decimate=32)
    assert set(r.tail_drift()) == {"damping", "stiffness"}
    assert simulate(design_n5, 0.2, seed=0, compute_w_opt=True).w_opt.shape == (72,)
    assert r.method == "bilinear" and r.fs == 6400.0 and r.duration_s == 1.0
    assert r.w_hist.shape == (200, 72) and r.J.shape == (200,)
    fig, ax = r.plot()
    assert ax.get_yscale() == "log"
    with pytest.raises(ValueError, match="w_opt"):
        r.bias("w_opt")
    with pytest.raises(ValueError, match="half"):
        r.bias(half="both")


def _kw(design, **changes):
    kw = design.kernel_arguments()
    kw.update(changes)
    return kw


@pytest.mark.parametrize("changes, match", [
    ({"mu_bar": 0.0}, "mu_bar"),
    ({"mu_bar": 2.5}, "mu_bar"),
    ({"eps": -1.0}, "eps"),
    ({"beta": float("nan")}, "beta"),
    ({"n_sos": np.array([[1.0, 0, 0, 1.0, -2.5, 1.5]])}, "unit circle"),
    ({"h_sos": np.array([[1.0, 0, 0, 2.0, 0.1, 0.0]])}, "a0|normal"),
    ({"fb_gain": np.eye(5)}, "fb_gain"),
    ({"n_act": 5}, "size|shape|n_act"),
])
def test_kernel_refuses_bad_configuration(design_n5, changes, match):
    with pytest.raises(ValueError, match=match):
        _core.SelfTuningController(**_kw(design_n5, **changes))


def test_kernel_refuses_unstable_mixing(design_n5):
    mix_a = np.array(design_n5.error_filter.mixing.A)
    mix_a[0, 0] = 1.5
    mix_a[0, 1] = mix_a[1, 0] = 0.0
    mix_a[1, 1] = 0.5
    with pytest.raises(ValueError, match="unit circle"):
        _core.SelfTuningController(**_kw(design_n5, mix_a=mix_a))


def test_design_refuses_mismatched_plant(design_n5):
    small = hm.MechanicalModel([[2.0]], [[8.0]], [[4e4]], [[8.0]], [[4e4]], [[1.0]])
    with pytest.raises(ValueError, match="floor inputs"):
        build_closed_loop(design_n5, small)
