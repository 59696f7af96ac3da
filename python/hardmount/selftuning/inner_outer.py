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

__all__ = ["InnerOuter", "column_delays", "inner_outer", "minimal"]


class InnerOuter(NamedTuple):
    """G = outer inner; ``outer_inverse`` = outer^-1 (stable), all discrete, minimal."""

    outer: StateSpace
    inner: StateSpace
    outer_inverse: StateSpace


def minimal(sys: StateSpace, tol: float = 1e-9) -> StateSpace:
    """A balanced minimal realization of a stable discrete system: square-root balanced
    truncation of the states with small Hankel singular values (uncontrollable or
    unobservable modes: a delay's states that a factor cannot see, cancelled pole-zero
    pairs). Rounding in the Gramians of lightly damped systems leaves such modes at 1e-6
    of the largest value rather than 1e-16, so the order is the smallest whose frequency
    response stays within ``tol`` of the full realization's, relative at each frequency
    (2048 linear and 512 logarithmic points of the unit circle); the full one if none does."""
    n = sys.n_states
    if n == 0:
        return sys
    Wc = scipy.linalg.solve_discrete_lyapunov(sys.A, sys.B @ sys.B.T)
    Wo = scipy.linalg.solve_discrete_lyapunov(sys.A.T, sys.C.T @ sys.C)
    Lc, Lo = _psd_sqrt(Wc), _psd_sqrt(Wo)
    U, s, Vt = np.linalg.svd(Lo.T @ Lc)
    w = np.unique(np.concatenate([np.pi * (np.arange(2048) + 0.5) / 2048, np.geomspace(1e-6, np.pi, 512)]))
    z = np.exp(1j * w)
    full = sys.evaluate(z)
    # per frequency: an inverse filter's error matters where its response is small
    scale = np.maximum(np.max(np.abs(full), axis=(0, 1)), 1e-300)
    for rtol in (1e-4, 1e-6, 1e-8, 1e-10, 1e-12):
        keep = int(np.sum(s > rtol * max(s[0], 1e-300)))
        if keep == n:
            break
        red = _truncate(sys, Lc, Lo, U, s, Vt, keep)
        if np.max(np.max(np.abs(red.evaluate(z) - full), axis=(0, 1)) / scale) <= tol:
            return red
    return sys


def _truncate(sys, Lc, Lo, U, s, Vt, keep: int) -> StateSpace:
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


def column_delays(G: StateSpace, rtol: float = 1e-10) -> np.ndarray:
    """Per input j, the number of leading Markov parameters of column j that are zero (its
    delay in samples): D, C B, C A B, ... below ``rtol`` times the column's largest of the
    first n + 1."""
    n, p = G.n_states, G.n_inputs
    M = [G.D]
    X = G.B
    for _ in range(n):
        M.append(G.C @ X)
        X = G.A @ X
    norms = np.array([[np.linalg.norm(Mk[:, j]) for j in range(p)] for Mk in M])  # (n + 1, p)
    d = np.zeros(p, dtype=int)
    for j in range(p):
        big = norms[:, j] > rtol * max(norms[:, j].max(), 1e-300)
        d[j] = int(np.argmax(big)) if big.any() else 0
    return d


def _advance(G: StateSpace, d: np.ndarray) -> StateSpace:
    """G diag(z^d_j): column j's realization C (zI - A)^-1 A^d_j b_j + C A^(d_j - 1) b_j."""
    B0, D0 = G.B.copy(), G.D.copy()
    for j, dj in enumerate(d):
        if dj:
            Ad = np.linalg.matrix_power(G.A, dj - 1)
            D0[:, j] = G.C @ Ad @ G.B[:, j]
            B0[:, j] = G.A @ Ad @ G.B[:, j]
    return StateSpace(G.A, B0, G.C, D0, G.dt, "direct")


def _delayed(P: StateSpace, d: np.ndarray) -> StateSpace:
    """P diag(z^-d_j): each input through a shift register of d_j states first."""
    if not np.any(d):
        return P
    p, n = P.n_inputs, P.n_states
    nd = int(np.sum(d))
    A = np.zeros((n + nd, n + nd))
    B = np.zeros((n + nd, p))
    C = np.hstack([P.C, np.zeros((P.n_outputs, nd))])
    D = np.zeros_like(P.D)
    A[:n, :n] = P.A
    k = n
    for j, dj in enumerate(d):
        if dj == 0:
            B[:n, j] += P.B[:, j]
            D[:, j] = P.D[:, j]
            continue
        B[k, j] = 1.0  # x_k = u_j delayed by one, then down the chain
        for i in range(1, dj):
            A[k + i, k + i - 1] = 1.0
        last = k + dj - 1
        A[:n, last] = P.B[:, j]  # the factor's state sees u_j(k - d_j)
        C[:, last] = P.D[:, j]
        k += dj
    return StateSpace(A, B, C, D, P.dt, "direct")


def _refine(A, B, C, D, P, steps: int = 8):
    """Newton steps (Hewer's iteration: one Lyapunov equation of the closed loop each) on the
    filter Riccati equation from scipy's solution; zeros near the unit circle (a sensor blend
    at 0.2 Hz of a 2 kHz loop) leave the latter 1e-5 from all-pass."""
    def residual(X):
        M = A @ X @ C.T + B @ D.T
        return A @ X @ A.T + B @ B.T - M @ np.linalg.solve(C @ X @ C.T + D @ D.T, M.T) - X

    best, r_best = P, np.linalg.norm(residual(P))
    for _ in range(steps):
        K = (A @ P @ C.T + B @ D.T) @ np.linalg.inv(C @ P @ C.T + D @ D.T)
        Ak, Bk = A - K @ C, B - K @ D
        if np.max(np.abs(np.linalg.eigvals(Ak))) >= 1.0:
            break
        P = scipy.linalg.solve_discrete_lyapunov(Ak, Bk @ Bk.T)
        P = 0.5 * (P + P.T)
        r = np.linalg.norm(residual(P))
        if not r < r_best:
            break
        best, r_best = P, r
    return best


def inner_outer(G: StateSpace, tol: float = 1e-9) -> InnerOuter:
    """G = Po Pi for a stable, square, discrete G without zeros on the unit circle (module
    doc); refused with the reason otherwise."""
    if not G.is_discrete:
        raise ValueError("inner_outer needs a discrete system; discretize it first")
    q, p = G.n_outputs, G.n_inputs
    if q != p:
        raise ValueError(f"inner_outer needs a square system; it is {q} x {p}")
    if not G.is_stable():
        raise ValueError("inner_outer needs a stable system")
    # Delays are inner: take them out first (per input), so that the Riccati equation sees a
    # biproper system and the outer factor holds no delay states.
    d = column_delays(G)
    G0 = minimal(_advance(G, d), tol) if np.any(d) else G
    if np.linalg.matrix_rank(G0.D) < q:
        G0, d = G, np.zeros(p, dtype=int)
    A, B, C, D = G0.A, G0.B, G0.C, G0.D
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
        P = _refine(A, B, C, D, P)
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
    outer = minimal(StateSpace(A, K @ R_half, C, R_half, dt, "direct"), tol)
    outer_inverse = minimal(StateSpace(Af, K, -R_ihalf @ C, R_ihalf, dt, "direct"), tol)
    inner = _delayed(minimal(StateSpace(Af, B - K @ D, R_ihalf @ C, R_ihalf @ D, dt, "direct"), tol), d)
    return InnerOuter(outer, inner, outer_inverse)
