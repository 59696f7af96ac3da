"""hm.minreal and hm.balred against independent forms: each element's b(x) / a(x) by
numpy.polyval, C (xI - A)^-1 B + D solved point by point (no scaling, no StateSpace
method), the McMillan degree from the ranks of the residue matrices, the Lyapunov
equations of the result, and python-control's slycot routines where slycot is installed.
The refusals of to_modal and design_general name these functions; the tests follow that
advice and show that it works."""
import numpy as np
import pytest
import scipy.linalg
import scipy.signal

import hardmount as hm
from hardmount.discrete import block_sizes
from hardmount.lti import _balancing
from hardmount.selftuning.general import design_general
from test_general_design import A_HZ, FS, PLATFORM, platform, secondary

DT = 1 / 6400
W = 2 * np.pi * np.array([120.0, 700.0])  # two lightly damped pairs shared by every element
ZETA = np.array([0.02, 0.05])
F = np.geomspace(0.5, 3199.0, 500)


def _poles(dt):
    s = -ZETA * W + 1j * W * np.sqrt(1 - ZETA ** 2)
    p = np.exp(s * dt) if dt else s
    return np.concatenate([p, p.conj()])


def _transfer_matrix(dt, rank_one):
    """A 2x2 G = N(x) / a(x) with a common denominator of two pairs. ``rank_one``: N = u v^T
    (polynomial vectors), so every residue matrix has rank 1 and the McMillan degree is 4;
    otherwise the residues have rank 2 and it is 8."""
    den = np.real(np.poly(_poles(dt)))
    x = 1.0 if dt else 2 * np.pi * 300.0  # a zero scale for each form
    if rank_one:
        u, v = [[1.0, 0.3 * x], [0.5, -0.7 * x]], [[1.0, 0.2 * x], [-0.4, 0.9 * x]]
        num = [[np.polymul(u[i], v[j]) for j in range(2)] for i in range(2)]
    else:
        num = [[[1.0, 0.3 * x, 0.1 * x ** 2], [0.5, -0.2 * x]],
               [[0.2, 0.4 * x, -0.3 * x ** 2], [1.0, 0.6 * x, 0.2 * x ** 2]]]
    gain = 1e-3 if dt else W[0] ** 2 * W[1] ** 2 / x ** 2  # |G| near 1 at its peaks
    return [[gain * np.asarray(n, dtype=float) for n in row] for row in num], den


def _element_by_element(num, den, dt):
    """Each element its own controllable canonical form (scipy.signal.tf2ss): 16 states, every
    pole four times, block diagonal."""
    blocks, B, C, D, k = [], np.zeros((16, 2)), np.zeros((2, 16)), np.zeros((2, 2)), 0
    for i in range(2):
        for j in range(2):
            a, b, c, d = scipy.signal.tf2ss(num[i][j], den)
            blocks.append(a)
            B[k:k + 4, j], C[i, k:k + 4], D[i, j] = b[:, 0], c[0], d[0, 0]
            k += 4
    return hm.StateSpace(scipy.linalg.block_diag(*blocks), B, C, D, dt, "direct" if dt else None)


def _mixed(sys, seed=0):
    """The same system in dense coordinates: scaled, then an orthogonal similarity, as a tool
    that realizes it its own way would give it."""
    t = _balancing(sys.A)
    A, B, C = sys.A * (t[None, :] / t[:, None]), sys.B / t[:, None], sys.C * t[None, :]
    Q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal(A.shape))
    return hm.StateSpace(Q.T @ A @ Q, Q.T @ B, C @ Q, sys.D, sys.dt, sys.method)


def _points(dt, f=F):
    return np.exp(2j * np.pi * f * dt) if dt else 2j * np.pi * f


def _polyval(num, den, dt, f=F):
    x = _points(dt, f)
    return np.array([[np.polyval(n, x) / np.polyval(den, x) for n in row] for row in num])


def _direct(sys, dt, f=F):
    """C (xI - A)^-1 B + D by one plain solve per point."""
    n = sys.n_states
    return np.stack([sys.C @ np.linalg.solve(x * np.eye(n) - sys.A, sys.B) + sys.D if n else sys.D
                     for x in _points(dt, f)], axis=-1)


def _rel(x, ref):
    return float(np.max(np.abs(x - ref)) / np.max(np.abs(ref)))


def _sigma_max(H):
    """Largest singular value of a (q, p, n_freq) response at each frequency."""
    return np.linalg.svd(np.moveaxis(H, -1, 0), compute_uv=False)[:, 0]


def _mcmillan(num, den, dt):
    """Sum over the (simple) poles of the rank of the residue N(p) / a'(p)."""
    total = 0
    for p in _poles(dt):
        R = np.array([[np.polyval(n, p) for n in row] for row in num]) / np.polyval(np.polyder(den), p)
        total += np.linalg.matrix_rank(R, tol=1e-8 * np.max(np.abs(R)))
    return total


FORMS = [(0.0, True), (0.0, False), (DT, True), (DT, False)]
IDS = ["continuous degree 4", "continuous degree 8", "discrete degree 4", "discrete degree 8"]


# -- minreal ---------------------------------------------------------------------------
@pytest.mark.parametrize("dt, rank_one", FORMS, ids=IDS)
def test_minreal_reduces_element_by_element_to_the_mcmillan_degree(dt, rank_one):
    num, den = _transfer_matrix(dt, rank_one)
    H = _polyval(num, den, dt)
    degree = _mcmillan(num, den, dt)
    assert degree == (4 if rank_one else 8)
    for S in (_element_by_element(num, den, dt), _mixed(_element_by_element(num, den, dt))):
        assert S.n_states == 16 and _rel(_direct(S, dt), H) < 1e-10
        M = hm.minreal(S)
        assert M.n_states == degree
        assert (M.dt, M.method) == (S.dt, S.method)
        assert _rel(_direct(M, dt), H) < 1e-10  # exact removal: the same response to rounding
        assert hm.minreal(M).n_states == degree  # already minimal: nothing more to remove


def test_minreal_keeps_a_minimal_system_and_handles_no_states(rigid6, flexible12):
    for P in (hm.secondary_path_ss(rigid6), hm.primary_path_ss(flexible12)):
        for S in (P, P.discretize(DT, "zoh")):
            M = hm.minreal(S)
            assert M.n_states == S.n_states
            assert _rel(_direct(M, S.dt), _direct(S, S.dt)) < 1e-10
    D_only = hm.StateSpace(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((3, 0)), np.arange(6.0).reshape(3, 2))
    assert hm.minreal(D_only) is D_only
    # inputs that reach no state, and states that reach no output: only D is left
    A = np.diag([-1.0, -2.0])
    for B, C in ((np.zeros((2, 1)), np.ones((1, 2))), (np.ones((2, 1)), np.zeros((1, 2)))):
        M = hm.minreal(hm.StateSpace(A, B, C, [[0.5]]))
        assert M.n_states == 0 and M.D.tolist() == [[0.5]]
    with pytest.raises(ValueError, match="tol must be a relative threshold"):
        hm.minreal(D_only, tol=0.0)


def test_minreal_of_an_unstable_system():
    """The staircase needs no Gramian: an unstable pole kept, its uncontrollable copy removed."""
    A = np.array([[0.5, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, -3.0]])
    S = hm.StateSpace(A, [[1.0], [0.0], [1.0]], [[1.0, 2.0, 1.0]], [[0.0]])
    M = hm.minreal(S)
    assert M.n_states == 2 and not M.is_stable()
    s = 2j * np.pi * F
    assert _rel(_direct(M, 0.0)[0, 0], 1 / (s - 0.5) + 1 / (s + 3.0)) < 1e-12


def test_minreal_accepts_python_control_systems():
    control = pytest.importorskip("control")
    num, den = _transfer_matrix(DT, True)
    S = _element_by_element(num, den, DT)
    M = hm.minreal(S.to_control())
    assert M.n_states == 4 and _rel(_direct(M, DT), _polyval(num, den, DT)) < 1e-10
    assert isinstance(S.to_control(), control.StateSpace)


# -- balred ----------------------------------------------------------------------------
@pytest.mark.parametrize("dt", [0.0, DT], ids=["continuous", "discrete"])
def test_balred_error_within_twice_the_discarded_hankel_singular_values(flexible12, dt):
    P = hm.primary_path_ss(flexible12)
    P = P.discretize(dt, "zoh") if dt else P
    full = _direct(P, dt)
    b = hm.balred(P)
    assert b.sys.n_states == P.n_states and b.bound == 0.0  # nothing below 1e-10 of the largest
    assert np.all(np.diff(b.hsv) <= 0) and b.hsv[-1] > 0
    assert _rel(_direct(b.sys, dt), full) < 1e-10
    for order in (20, 12, 6):
        r = hm.balred(P, order=order)
        assert r.sys.n_states == order and r.bound == pytest.approx(2 * np.sum(b.hsv[order:]), rel=1e-9)
        err = np.max(_sigma_max(_direct(r.sys, dt) - full))
        assert err <= r.bound * (1 + 1e-6)
        assert err >= 0.5 * b.hsv[order]  # no approximation of that order does better than hsv[order]
        assert r.sys.is_stable()


@pytest.mark.parametrize("dt", [0.0, DT], ids=["continuous", "discrete"])
def test_balred_result_is_balanced(rigid6, dt):
    """Both Gramians of the result equal diag(hsv), from scipy's Lyapunov solvers: at full
    order, and truncated in continuous time (a truncated discrete balanced realization is
    not balanced: its Gramians keep terms of the discarded states)."""
    P = hm.secondary_path_ss(rigid6)
    P = P.discretize(dt, "bilinear") if dt else P
    for order in (12, 8) if not dt else (12,):
        b = hm.balred(P, order=order)
        A, B, C = b.sys.A, b.sys.B, b.sys.C
        if dt:
            Pc = scipy.linalg.solve_discrete_lyapunov(A, B @ B.T, method="bilinear")
            Po = scipy.linalg.solve_discrete_lyapunov(A.T, C.T @ C, method="bilinear")
        else:
            Pc = scipy.linalg.solve_continuous_lyapunov(A, -B @ B.T)
            Po = scipy.linalg.solve_continuous_lyapunov(A.T, -C.T @ C)
        want = np.diag(b.hsv[:order])
        assert np.max(np.abs(Pc - want)) < 1e-8 * b.hsv[0]
        assert np.max(np.abs(Po - want)) < 1e-8 * b.hsv[0]


@pytest.mark.parametrize("dt, rank_one", FORMS, ids=IDS)
def test_balred_of_redundant_states_is_balanced_minimal(dt, rank_one):
    num, den = _transfer_matrix(dt, rank_one)
    S = _mixed(_element_by_element(num, den, dt))
    degree = _mcmillan(num, den, dt)
    b = hm.balred(S)
    assert b.sys.n_states == degree and b.hsv.size == 16
    assert np.all(b.hsv[degree:] == 0) and np.all(b.hsv[:degree] > 0) and b.bound == 0.0
    assert _rel(_direct(b.sys, dt), _polyval(num, den, dt)) < 1e-10
    with pytest.raises(ValueError, match=f"order 10 is above the McMillan degree {degree}"):
        hm.balred(S, order=10)


def test_balred_marginal_cases_and_refusals():
    D_only = hm.StateSpace(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[2.0]], DT, "zoh")
    b = hm.balred(D_only)
    assert b.sys is D_only and b.hsv.size == 0 and b.bound == 0.0
    nothing = hm.balred(hm.StateSpace(np.diag([-1.0, -2.0]), np.zeros((2, 1)), np.ones((1, 2)), [[0.5]]))
    assert nothing.sys.n_states == 0 and nothing.hsv.tolist() == [0.0, 0.0]
    unstable = hm.StateSpace(np.diag([0.5, -3.0]), np.ones((2, 1)), np.ones((1, 2)), [[0.0]])
    with pytest.raises(ValueError, match=r"balred needs a stable system .*poles in the closed right half-plane: "
                                         r"0\.5.*hm\.minreal\(sys\)"):
        hm.balred(unstable)
    assert hm.minreal(unstable).n_states == 2  # what the refusal names works
    with pytest.raises(ValueError, match="on or outside the unit circle: 1"):
        hm.balred(hm.StateSpace(np.diag([1.0, 0.5]), np.ones((2, 1)), np.ones((1, 2)), [[0.0]], DT, "direct"))
    with pytest.raises(ValueError, match="order must be a whole number of states from 0 to 2"):
        hm.balred(unstable, order=3)


def test_against_python_control_with_slycot(flexible12):
    control = pytest.importorskip("control")
    pytest.importorskip("slycot")
    num, den = _transfer_matrix(DT, False)
    S = _mixed(_element_by_element(num, den, DT))
    theirs = control.minreal(S.to_control(), verbose=False)
    ours = hm.minreal(S)
    assert ours.n_states == theirs.nstates
    assert _rel(_direct(ours, DT), _direct(hm.StateSpace.from_control(theirs), DT)) < 1e-9
    P = hm.primary_path_ss(flexible12)
    ours, theirs = hm.balred(P).hsv, control.hsvd(P.to_control())  # theirs: eig of Wo Wc, no square roots
    assert np.max(np.abs(ours - theirs)) < 1e-6 * ours[0]
    theirs = hm.StateSpace.from_control(control.balred(P.to_control(), 12))
    assert _rel(_direct(hm.balred(P, order=12).sys, 0.0), _direct(theirs, 0.0)) < 1e-6


# -- the refusals that name them, followed ------------------------------------------------
def test_to_modal_refusal_of_a_redundant_realization_names_minreal():
    num, den = _transfer_matrix(0.0, False)
    S = _element_by_element(num, den, 0.0)
    with pytest.raises(ValueError, match=r"modal basis condition number .*the realization is not minimal, 8 of its "
                                         r"16 states .*hm\.to_modal\(hm\.minreal\(sys\)\) works"):
        hm.to_modal(S)
    M = hm.to_modal(hm.minreal(S))
    block_sizes(M.A)
    assert M.n_states == 8 and _rel(_direct(M, 0.0), _polyval(num, den, 0.0)) < 1e-10


def test_to_modal_refusal_of_a_companion_form_names_balred():
    num, den = _transfer_matrix(0.0, True)
    a, b, c, d = scipy.signal.tf2ss(num[0][0], den)  # minimal, in ill-conditioned coordinates
    S = hm.StateSpace(a, b, c, d)
    with pytest.raises(ValueError, match=r"nearly dependent .*hm\.to_modal\(hm\.balred\(sys\)\.sys\) works"):
        hm.to_modal(S)
    M = hm.to_modal(hm.balred(S).sys)
    block_sizes(M.A)
    assert _rel(_direct(M, 0.0)[0, 0], _polyval(num, den, 0.0)[0, 0]) < 1e-10


def _platform_p2(copies: bool, seed: int = 0):
    """The 2x2 platform's P2hat at FS, bilinear, scaled; ``copies``: realized element by
    element (16 states, every pole four times) in dense coordinates."""
    P = secondary(platform(**PLATFORM), 2).discretize(1 / FS, "bilinear")
    t = _balancing(P.A)
    P = hm.StateSpace(P.A * (t[None, :] / t[:, None]), P.B / t[:, None], P.C * t[None, :], P.D, P.dt, P.method)
    if not copies:
        return P
    n = P.n_states
    B, C = np.zeros((4 * n, 2)), np.zeros((2, 4 * n))
    for e, (i, j) in enumerate([(0, 0), (0, 1), (1, 0), (1, 1)]):
        B[e * n:(e + 1) * n, j], C[i, e * n:(e + 1) * n] = P.B[:, j], P.C[i]
    R = hm.StateSpace(np.kron(np.eye(4), P.A), B, C, P.D, P.dt, P.method)
    Q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((4 * n, 4 * n)))
    return hm.StateSpace(Q.T @ R.A @ Q, Q.T @ R.B, R.C @ Q, R.D, R.dt, R.method), P


@pytest.mark.parametrize("update, refusal", [
    ("felms", r"A's repeated eigenvalues .*chain realization .*, in P2cl\^-1: p2hat is not a minimal realization "
              r"\(12 of its 16 states .*give hm\.minreal\(p2hat\)"),
    ("fxlms", r"the realized filters are inaccurate: S misses P2cl Hout by .*: p2hat is not a minimal realization "
              r"\(12 of its 16 states .*give hm\.minreal\(p2hat\)"),
    ("mfxrls", r"the realized filters are inaccurate: S misses P2cl Hout by .*: p2hat is not a minimal realization "
               r"\(12 of its 16 states .*give hm\.minreal\(p2hat\)"),
])
def test_design_refusal_of_a_redundant_p2hat_names_minreal(update, refusal):
    P16, P = _platform_p2(copies=True)
    f = np.geomspace(0.1, FS / 2 - 1, 300)
    assert _rel(_direct(P16, 1 / FS, f), _direct(P, 1 / FS, f)) < 1e-12
    with pytest.raises(ValueError, match=refusal):
        design_general(P16, update=update, fs=FS, a_hz=A_HZ)
    M = hm.minreal(P16)
    assert M.n_states == 4 and _rel(_direct(M, 1 / FS, f), _direct(P, 1 / FS, f)) < 1e-10
    assert design_general(M, update=update, fs=FS, a_hz=A_HZ).check_frequency() < 1e-8


def test_design_refusal_of_minimal_p2hat_in_poor_coordinates_names_balred():
    """A minimal P2hat in coordinates of condition number 1e4."""
    P = _platform_p2(copies=False)
    rng = np.random.default_rng(0)
    U, _ = np.linalg.qr(rng.standard_normal((4, 4)))
    V, _ = np.linalg.qr(rng.standard_normal((4, 4)))
    T = U @ np.diag(np.geomspace(1.0, 1e4, 4)) @ V.T  # condition number 1e4
    Ti = np.linalg.inv(T)
    Pt = hm.StateSpace(Ti @ P.A @ T, Ti @ P.B, P.C @ T, P.D, P.dt, P.method)
    # FxLMS's secondary path from the pencil's zeros is lost in these coordinates: refused,
    # with the advice that works
    with pytest.raises(ValueError, match=r"the realized filters are inaccurate: .*give p2hat in balanced "
                                         r"coordinates, hm\.balred\(p2hat\)\.sys"):
        design_general(Pt, update="fxlms", fs=FS, a_hz=A_HZ)
    # FeLMS's error filter misses by some 1e-5, within what these coordinates know of P2cl
    # themselves (check_floor: their response against their modal form's): accepted
    import hardmount.selftuning.general as general

    d = design_general(Pt, update="felms", fs=FS, a_hz=A_HZ)
    assert 1e-6 < d.check_floor() and general.CHECK_TOLERANCE < d.check_frequency() <= general.FLOOR_FACTOR * d.check_floor()
    for update in ("felms", "fxlms"):
        assert design_general(hm.balred(Pt).sys, update=update, fs=FS, a_hz=A_HZ).check_frequency() < 1e-8
