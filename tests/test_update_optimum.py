"""What the update algorithms converge to, against the a1 optimum computed another way.

The optimum here comes from the normal equations of impulse responses (scipy.signal.lfilter
of the plant's elements), not from hardmount's frequency-domain solver: with white a0 of
unit variance, a1 = t + sum_i w_i r_i as impulse responses (t of P1, r_i of P2 z^-i for a
tapped-delay basis), so E[a1^2] = ||t + R w||^2 and the optimum solves R^T R w = -R^T t.
The core's mfxrls is also checked step by step against its NumPy version (reference.py).
"""
import numpy as np
import pytest
from scipy import signal

import hardmount as hm
from hardmount import _core
from hardmount.selftuning.reference import ReferenceClosedLoop, ReferenceController

FS = 2000.0
DT = 1 / FS
TAPS = 24


def _modes(*pairs):
    """A denominator in z^-1 with lightly damped pairs (f Hz, zeta)."""
    poles = []
    for f, z in pairs:
        s = -z * 2 * np.pi * f + 1j * 2 * np.pi * f * np.sqrt(1 - z * z)
        poles += [np.exp(s * DT), np.exp(np.conj(s) * DT)]
    return np.poly(poles).real


@pytest.fixture(scope="module")
def two_modes():
    """The plain two-mode plant of a new user: modes at 40 Hz (zeta 2 %) and 230 Hz (1 %),
    the actuator 2 samples late, the floor path with the same modes and 1 sample of lag."""
    a = _modes((40.0, 0.02), (230.0, 0.01))
    b2 = np.array([0.02, 0.03, -0.01, 0.005])
    b1 = np.array([0.01, -0.004, 0.006])
    plant = hm.discrete_tf_matrix([[b1, b2]], [[a, a]], dt=DT, delay=[[1, 2]])
    p2 = hm.discrete_tf(b2, a, dt=DT, delay=2)
    return plant, p2


def _impulse(tf_element, n):
    x = np.zeros(n)
    x[0] = 1.0
    return signal.lfilter(np.r_[np.zeros(tf_element.delay), tf_element.b], tf_element.a, x)


def _normal_equations(plant, taps, n=12000):
    t = _impulse(plant.elements[0][0], n)
    p2 = _impulse(plant.elements[0][1], n)
    R = np.stack([np.r_[np.zeros(i), p2[: n - i]] for i in range(taps)], axis=1)
    w = np.linalg.solve(R.T @ R, -R.T @ t)
    cost = lambda v: float(np.sum((t + R @ v) ** 2))  # noqa: E731
    return w, cost


def _run(design, plant, seconds, seed=0):
    return hm.simulate(design, seconds, plant=plant, seed=seed, decimate=256)


def test_mfxrls_and_fxlms_converge_to_the_a1_optimum(two_modes):
    plant, p2 = two_modes
    w_opt, cost = _normal_equations(plant, TAPS)
    off = cost(np.zeros(TAPS))
    limit_db = 10 * np.log10(cost(w_opt) / off)
    assert limit_db < -10  # a structure worth tuning
    rls = hm.design(p2, update=hm.Mfxrls(rls_forgetting=1 - 1 / 40000), basis=hm.TappedDelay(taps=TAPS))
    r = _run(rls, plant, 40.0)
    got_db = 10 * np.log10(cost(r.w_final) / off)
    # The weights' noise after a memory of 40 000 samples leaves a1 within 0.1 dB. (The
    # weights themselves differ along the flat directions of R^T R, which a1 does not see.)
    assert abs(got_db - limit_db) < 0.1, (got_db, limit_db)
    # FxLMS gets there too slowly to show in a test (mu_bar 0.01: -27.9 dB after 200 s);
    # its fixed point is shown below from the optimum itself.


def test_fixed_points_started_at_the_a1_optimum(two_modes):
    """Started at the a1 optimum and adapting, FxLMS stays there (it is its fixed point),
    while the hybrid's fixed point is its own weighted cost's and it walks away from it, to
    a1 several dB worse (what design must not pick by default for a P2hat)."""
    plant, p2 = two_modes
    w_opt, cost = _normal_equations(plant, TAPS)
    off = cost(np.zeros(TAPS))
    limit_db = 10 * np.log10(cost(w_opt) / off)
    # (mu_bar 0.001: a step ten times larger wanders up to 9 dB off in the weak directions)
    fx = hm.design(p2, update="fxlms", basis=hm.TappedDelay(taps=TAPS), mu_bar=0.001)
    f = hm.simulate(fx, 40.0, plant=plant, w0=w_opt, decimate=256)
    assert abs(10 * np.log10(cost(f.w_final) / off) - limit_db) < 0.1
    hy = hm.design(p2, update="hybrid", basis=hm.TappedDelay(taps=TAPS), mu_bar=0.05)
    h = hm.simulate(hy, 40.0, plant=plant, w0=w_opt, decimate=256)
    assert 10 * np.log10(cost(h.w_final) / off) > limit_db + 3


def _kwargs(p2, taps=6):
    d = hm.design(p2, update=hm.Mfxrls(rls_forgetting=0.999), basis=hm.TappedDelay(taps=taps))
    return d.kernel_arguments()


def test_core_mfxrls_is_the_numpy_update(two_modes):
    plant, p2 = two_modes
    kw = _kwargs(p2)
    rust, ref = _core.SelfTuningController(**kw), ReferenceController(**kw)
    rng = np.random.default_rng(1)
    a0, a1 = rng.standard_normal((1, 2000)), rng.standard_normal((1, 2000))
    a1[0, 700:705] = np.nan  # a burst of bad data: hold, then the bumpless resume
    eps = np.finfo(float).eps
    for k in range(a0.shape[1]):
        u_r, j_r = rust.step(a0[:, k], a1[:, k])
        u_n, j_n = ref.step(a0[:, k], a1[:, k])
        # Both round differently (the core's sums in four partial sums, fused multiply-adds);
        # RLS carries each rounding on in P, amplified by its conditioning (1e6 here after
        # 2000 samples of a random a1): the outputs agree to a few eps times cond(P).
        tol = 16 * eps * np.linalg.cond(ref.lms.P)
        assert np.max(np.abs(u_r - u_n)) <= tol * max(np.max(np.abs(u_n)), 1.0), k
        assert j_r == pytest.approx(j_n, rel=1e-12), k  # J = a1^2 is the measurement
        assert rust.faults == ref.faults, k
    scale = np.max(np.abs(ref.weights))
    assert np.max(np.abs(rust.weights - ref.weights)) <= tol * scale and scale > 0


def test_closed_loop_mfxrls_is_the_numpy_loop(two_modes):
    plant, p2 = two_modes
    kw = _kwargs(p2)
    L = hm.to_lagged_modal(plant)
    rust = _core.ClosedLoop(controller=_core.SelfTuningController(**kw), **L.loop_arguments(1))
    dense = hm.to_modal(hm.as_state_space(hm.discrete_tf_matrix(
        [[plant.elements[0][0].b, plant.elements[0][1].b]], [[plant.elements[0][0].a] * 2], dt=DT, delay=[[1, 2]])))
    ref = ReferenceClosedLoop(controller=ReferenceController(**kw), plant_a=dense.A, plant_b=dense.B,
                              plant_c=dense.C, plant_d=dense.D)
    a0 = np.random.default_rng(2).standard_normal((1, 3000))
    got, want = rust.run(a0, record=True, decimate=100), ref.run(a0, record=True, decimate=100)
    # As above: rounding carried on in P, amplified by its conditioning.
    tol = 16 * np.finfo(float).eps * np.linalg.cond(ref.controller.lms.P)
    for key in ("u", "J", "w_hist"):
        assert np.max(np.abs(got[key] - want[key])) <= tol * np.max(np.abs(want[key])), key


def test_rls_constants_are_checked(two_modes):
    _, p2 = two_modes
    for update, words in [(hm.Mfxrls(rls_forgetting=1.5), "rls_forgetting must be in"),
                          (hm.Mfxrls(rls_p0=-1.0), "rls_p0 must be finite"),
                          (hm.Fxlms(sec_sos=np.ones((1, 1, 1, 6))), r"gives sec_sos, which the design computes")]:
        with pytest.raises(ValueError, match=words):
            hm.design(p2, basis=hm.TappedDelay(taps=4), update=update)
    with pytest.raises(TypeError, match="rls_p0"):  # the RLS constants belong to mfxrls alone
        hm.Fxlms(rls_p0=1.0)
    kw = _kwargs(p2)
    for key, bad in [("rls_forgetting", 0.0), ("rls_p0", np.inf)]:
        with pytest.raises(ValueError, match=key):
            _core.SelfTuningController(**{**kw, key: bad})
