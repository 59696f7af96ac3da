"""Minimal and balanced realizations, with numpy and scipy only (no slycot).

- ``minreal``: the controllable and observable part of any realization, continuous or
  discrete, stable or not. Two orthogonal staircase reductions (the controllability
  staircase of (A, B), then the same on the dual (A^T, C^T)), as in Van Dooren, "The
  generalized eigenstructure problem in linear system theory", IEEE Trans. Autom. Control
  26(1), 1981, 111-129, and Varga, "Computation of irreducible generalized state-space
  realizations", Kybernetika 26(2), 1990, 89-106. States that are exactly uncontrollable or
  unobservable (the copies of a pole) go and the frequency response stays the same to
  rounding; states that are only nearly so (couplings below ``tol`` relative to the
  system's norm) go too, and the response changes by what those couplings carried.
- ``balred``: square-root balanced truncation of a stable system (Moore, IEEE Trans. Autom.
  Control 26(1), 1981, 17-32; Laub, Heath, Paige and Ward, IEEE Trans. Autom. Control
  32(2), 1987, 115-122): the Gramians from scipy's Lyapunov solvers, their symmetric square
  roots, one SVD. Returns the Hankel singular values and the bound on what truncation
  changes, max over frequency of the largest singular value of G - Gr <= 2 sum of the
  discarded Hankel singular values (Enns 1984; Glover 1984; for discrete time Al-Saggaf and
  Franklin 1987).

The modal form the core's closed loop runs (``hm.to_modal``) needs a well-conditioned
eigenvector basis: a realization with one copy of a pole per element (a transfer matrix
realized element by element) repeats every shared pole, and ``minreal`` removes the
copies; coordinates such as a companion form's make the basis ill-conditioned, and
``balred``'s balanced coordinates do not.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.linalg

from .lti import StateSpace, _balancing

__all__ = ["Balanced", "balred", "minreal"]

SQRT_EPS = float(np.sqrt(np.finfo(float).eps))  # 1.5e-8, the default rank threshold (as MATLAB's minreal)


def _as_ss(sys) -> StateSpace:
    from .plant_forms import as_state_space  # plant_forms imports this module for its refusals

    return as_state_space(sys)


def _scaled(sys: StateSpace):
    """A, B, C under the diagonal similarity that equalizes A's row and column norms."""
    if sys.n_states == 0:
        return sys.A, sys.B, sys.C
    t = _balancing(sys.A)
    return sys.A * (t[None, :] / t[:, None]), sys.B / t[:, None], sys.C * t[None, :]


def _staircase(A: np.ndarray, B: np.ndarray, C: np.ndarray, tol: float):
    """Controllable part of (A, B, C) by the orthogonal controllability staircase: each
    step takes the rank r of the block through which the states found so far (or the
    inputs) reach the others, rotates those r directions to the front, and goes on from
    them; it stops when that block is below the threshold (the rest is not reached)."""
    A, B, C = A.copy(), B.copy(), C.copy()
    n = A.shape[0]
    # the inputs' scale does not change what they reach: the first step against B's norm,
    # the others against A's
    thresh_b, thresh_a = tol * np.linalg.norm(B), tol * np.linalg.norm(A)
    k, prev = 0, None  # states found controllable; columns of the last block found
    while k < n:
        Z = B[k:] if prev is None else A[k:, prev]
        if Z.size == 0:
            break
        U, s, _ = np.linalg.svd(Z, full_matrices=True)
        r = int(np.sum(s > (thresh_b if prev is None else thresh_a)))
        if r == 0:
            break
        A[k:, :] = U.T @ A[k:, :]
        A[:, k:] = A[:, k:] @ U
        B[k:] = U.T @ B[k:]
        C[:, k:] = C[:, k:] @ U
        prev = slice(k, k + r)
        k += r
    return A[:k, :k], B[:k], C[:, :k]


def minreal(sys, tol: float = SQRT_EPS) -> StateSpace:
    """A minimal realization of ``sys`` (any form hardmount.as_state_space takes, continuous
    or discrete, stable or not): its controllable and observable part, same dt, method and
    frequency response. Its number of states is the McMillan degree. ``tol`` is the rank
    threshold of the staircase steps, relative to the norm of B (of C) for the first and of
    A for the others, after a diagonal scaling of the states; the default sqrt(eps) = 1.5e-8
    is MATLAB's. Couplings below it are taken for rounding: a realization whose copies of a
    pole are exact loses them with its response unchanged to rounding (1e-10 relative and
    better in tests/test_realization.py); for one that is only nearly non-minimal,
    hm.balred's ``bound`` accounts for what a truncation changes.

    A system with no states, or one that is already minimal, comes back with the same
    number of states (in new coordinates if it has any); one whose inputs reach no output
    comes back as its D alone.
    """
    sys = _as_ss(sys)
    if not (np.isfinite(tol) and 0 < tol < 1):
        raise ValueError(f"tol must be a relative threshold between 0 and 1, got {tol}")
    if sys.n_states == 0:
        return sys
    A, B, C = _scaled(sys)
    A, B, C = _staircase(A, B, C, tol)
    At, Ct, Bt = _staircase(A.T, C.T, B.T, tol)
    return StateSpace(At.T, Bt.T, Ct.T, sys.D, sys.dt, sys.method, sys.name)


class Balanced(NamedTuple):
    """A balanced truncation: the reduced system ``sys``; ``hsv``, the Hankel singular values
    of the system given, all n of them, descending (0 for the states hm.minreal removes);
    ``bound`` = 2 sum(hsv[order:]), which the largest singular value of the frequency
    response error G - Gr stays below at every frequency."""

    sys: StateSpace
    hsv: np.ndarray
    bound: float


def _unstable_refusal(sys: StateSpace) -> str:
    p = sys.poles()
    bad = p[np.abs(p) >= 1] if sys.is_discrete else p[p.real >= 0]
    where = "on or outside the unit circle" if sys.is_discrete else "in the closed right half-plane"
    listed = ", ".join(f"{x:.6g}" for x in bad[:4]) + (f" and {bad.size - 4} more" if bad.size > 4 else "")
    return (f"balred needs a stable system (its Gramians are infinite otherwise); poles {where}: {listed}: "
            "hm.minreal(sys) removes uncontrollable and unobservable states of any system")


def _sqrt_factor(P: np.ndarray) -> np.ndarray:
    """L with L L^T = P for a symmetric positive semidefinite P, rounding's negative
    eigenvalues set to zero (where Cholesky would stop on a Gramian near singular)."""
    w, V = np.linalg.eigh((P + P.T) / 2)
    return V * np.sqrt(np.maximum(w, 0.0))[None, :]


def balred(sys, order: int | None = None, tol: float = 1e-10) -> Balanced:
    """Balanced truncation of a stable ``sys`` (continuous or discrete; any form
    hardmount.as_state_space takes), same D, dt and method: the leading states of its
    balanced realization, whose two Gramians are equal and diagonal with the Hankel
    singular values on the diagonal (so is the truncation's in continuous time; a truncated
    discrete one keeps terms of the discarded states). hm.minreal goes first, so that the
    Gramians of what is balanced are definite: the Hankel singular values of the states it
    removes are 0, and computed from the semidefinite Gramians they would be rounding's
    1e-8 to 1e-5 of the largest instead.

    ``order`` states are kept if given (at most the McMillan degree); otherwise those whose
    Hankel singular value is above ``tol`` times the largest, so that the default is a
    balanced minimal realization. ``bound`` says what the truncation may change: the
    largest singular value of G - Gr is at most 2 sum of the discarded values at every
    frequency. An unstable system is refused (hm.minreal works for any system).
    """
    sys = _as_ss(sys)
    n = sys.n_states
    if order is not None and (int(order) != order or not 0 <= order <= n):
        raise ValueError(f"order must be a whole number of states from 0 to {n}, got {order}")
    if not (np.isfinite(tol) and 0 <= tol < 1):
        raise ValueError(f"tol must be a relative threshold from 0 to 1, got {tol}")
    if n == 0:
        return Balanced(sys, np.empty(0), 0.0)
    if not sys.is_stable():
        raise ValueError(_unstable_refusal(sys))
    m = minreal(sys)
    k = m.n_states
    if order is not None and order > k:
        raise ValueError(f"order {order} is above the McMillan degree {k} of this system: {n - k} of its {n} states "
                         f"are uncontrollable or unobservable (Hankel singular value 0); give order <= {k}")
    hsv = np.zeros(n)
    if k == 0:
        return Balanced(m, hsv, 0.0)
    A, B, C = m.A, m.B, m.C
    if sys.is_discrete:  # "bilinear": scipy's default below 10 states is a Kronecker solve, ill-conditioned
        P = scipy.linalg.solve_discrete_lyapunov(A, B @ B.T, method="bilinear")
        Q = scipy.linalg.solve_discrete_lyapunov(A.T, C.T @ C, method="bilinear")
    else:
        P = scipy.linalg.solve_continuous_lyapunov(A, -B @ B.T)
        Q = scipy.linalg.solve_continuous_lyapunov(A.T, -C.T @ C)
    Lc, Lo = _sqrt_factor(P), _sqrt_factor(Q)
    U, s, Vt = np.linalg.svd(Lo.T @ Lc)
    hsv[:k] = s
    r = int(np.sum(s > tol * s[0])) if order is None else int(order)
    if r and not s[r - 1] > 0:
        raise ValueError(f"order {r} keeps a Hankel singular value that rounding leaves at 0: give order <= "
                         f"{int(np.sum(s > 0))}")
    w = 1.0 / np.sqrt(s[:r])
    T = (Lc @ Vt[:r].T) * w[None, :]  # x = T xb
    Ti = w[:, None] * (U[:, :r].T @ Lo.T)  # xb = Ti x, Ti T = I
    red = StateSpace(Ti @ A @ T, Ti @ B, C @ T, sys.D, sys.dt, sys.method, sys.name)
    return Balanced(red, hsv, float(2 * np.sum(hsv[r:])))
