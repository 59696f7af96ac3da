"""Inner-outer factorization of a stable square discrete system, G = Po Pi (Remark 1).

Po is outer: minimum phase, D invertible, so that Po^-1 is stable; Pi is inner (all-pass,
Pi Pi^~ = I on the unit circle) and carries G's zeros outside the unit circle and its
delays. The factorization is the innovations form of the Kalman filter for y = G w with w
white: with P the stabilizing solution of the filter Riccati equation

    P = A P A^T + B B^T - (A P C^T + B D^T) Re^-1 (A P C^T + B D^T)^T,  Re = C P C^T + D D^T,
    K = (A P C^T + B D^T) Re^-1,

the spectral factor of G G^~ is Po = (I + C (zI - A)^-1 K) Re^(1/2), and the whitening
filter Po^-1 = Re^(-1/2) (I - C (zI - (A - K C))^-1 K) applied to G leaves

    Pi = Po^-1 G = Re^(-1/2) (D + C (zI - (A - K C))^-1 (B - K D)),

with the error state x - x_hat of the filter as its state. Po on the left is the order
the hybrid update needs: Po^-1 G = Pi without any commuting, for MIMO as for SISO. For a
SISO G it reflects each zero outside the unit circle into 1/conj(z) (and a delay stays in
Pi): the check in tests/test_hybrid.py.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.linalg

from ..lti import StateSpace

__all__ = ["InnerOuter", "inner_outer", "minimal"]


class InnerOuter(NamedTuple):
    """G = outer inner; ``outer_inverse`` = outer^-1 (stable), all discrete, minimal."""

    outer: StateSpace
    inner: StateSpace
    outer_inverse: StateSpace


def minimal(sys: StateSpace, rtol: float = 1e-10) -> StateSpace:
    """A balanced minimal realization of a stable discrete system: the states whose Hankel
    singular values are below ``rtol`` times the largest are cut (square-root balanced
    truncation). Uncontrollable or unobservable modes (a delay's states at z = 0 that a
    factor cannot see, cancelled pole-zero pairs) go."""
    n = sys.n_states
    if n == 0:
        return sys
    Wc = scipy.linalg.solve_discrete_lyapunov(sys.A, sys.B @ sys.B.T)
    Wo = scipy.linalg.solve_discrete_lyapunov(sys.A.T, sys.C.T @ sys.C)
    Lc = _psd_sqrt(Wc)
    Lo = _psd_sqrt(Wo)
    U, s, Vt = np.linalg.svd(Lo.T @ Lc)
    keep = int(np.sum(s > rtol * max(s[0], 1e-300))) if s.size else 0
    if keep == 0:
        return StateSpace(np.zeros((0, 0)), np.zeros((0, sys.n_inputs)), np.zeros((sys.n_outputs, 0)), sys.D,
                          sys.dt, "direct")
    S = np.diag(s[:keep] ** -0.5)
    T = Lc @ Vt[:keep].T @ S  # x = T xb
    Ti = S @ U[:, :keep].T @ Lo.T
    return StateSpace(Ti @ sys.A @ T, Ti @ sys.B, sys.C @ T, sys.D, sys.dt, "direct")


def _psd_sqrt(W: np.ndarray) -> np.ndarray:
    """L with L L^T = W for a symmetric positive semidefinite W (eigenvalues below zero from
    rounding set to zero)."""
    lam, V = np.linalg.eigh(0.5 * (W + W.T))
    return V * np.sqrt(np.clip(lam, 0.0, None))


def inner_outer(G: StateSpace, rtol: float = 1e-10) -> InnerOuter:
    """G = Po Pi for a stable, square, discrete G without zeros on the unit circle (module
    doc); refused with the reason otherwise."""
    if not G.is_discrete:
        raise ValueError("inner_outer needs a discrete system; discretize it first")
    q, p = G.n_outputs, G.n_inputs
    if q != p:
        raise ValueError(f"inner_outer needs a square system; it is {q} x {p}")
    if not G.is_stable():
        raise ValueError("inner_outer needs a stable system")
    A, B, C, D = G.A, G.B, G.C, G.D
    n = A.shape[0]
    if n == 0:
        Re = D @ D.T
        K = np.zeros((0, q))
    else:
        try:
            P = scipy.linalg.solve_discrete_are(A.T, C.T, B @ B.T, D @ D.T, s=B @ D.T)
        except (np.linalg.LinAlgError, ValueError) as err:
            raise ValueError(f"no inner-outer factorization: the filter Riccati equation has no stabilizing "
                             f"solution ({err}); a zero on the unit circle (z = 1 of an accelerometer on a "
                             "hard-mounted machine) cannot be factored out") from None
        Re = C @ P @ C.T + D @ D.T
        K = (A @ P @ C.T + B @ D.T) @ np.linalg.inv(Re)
    s = np.linalg.svd(Re, compute_uv=False)
    if s[-1] <= 1e-12 * max(s[0], 1e-300):
        raise ValueError("no inner-outer factorization: the innovations covariance is singular (G has a zero "
                         "on the unit circle or a rank-deficient gain)")
    lam, V = np.linalg.eigh(0.5 * (Re + Re.T))
    R_half = (V * np.sqrt(lam)) @ V.T
    R_ihalf = (V / np.sqrt(lam)) @ V.T
    Af = A - K @ C
    if n and np.max(np.abs(np.linalg.eigvals(Af))) >= 1.0 - 1e-9:
        raise ValueError("no inner-outer factorization: G has a zero on the unit circle, which neither factor "
                         "can hold (the outer one would not be stably invertible)")
    dt = G.dt
    outer = minimal(StateSpace(A, K @ R_half, C, R_half, dt, "direct"), rtol)
    outer_inverse = minimal(StateSpace(Af, K, -R_ihalf @ C, R_ihalf, dt, "direct"), rtol)
    inner = minimal(StateSpace(Af, B - K @ D, R_ihalf @ C, R_ihalf @ D, dt, "direct"), rtol)
    return InnerOuter(outer, inner, outer_inverse)
