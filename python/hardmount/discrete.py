"""Discrete-time forms the real-time core runs: second-order sections and real modal state space.

- ``zpk_to_sos``: a continuous SISO Zpk, section by section, into scipy ``sos`` rows.
  Bilinear per section equals bilinear of the whole filter (the map preserves
  products); "zoh" holds each section separately (the zero-order-hold equivalent of
  every first- or second-order section), which differs from a ZOH of the whole filter
  by O(dt) and keeps zeros at s = 0 exactly at z = 1. (The whole-filter ZOH, with zeros
  from the Rosenbrock pencil, gives the same w_opt bias for the paper's design, 38 % on
  the damping half for n = 5, but its sampling zeros come out of an ill-conditioned
  eigenproblem when poles repeat; the section form is exact.)
- ``discretize_modal``: a continuous system with block-diagonal A (1x1 and 2x2 real blocks,
  hardmount.to_modal's form), discretized block by block so that the zero pattern the
  core relies on is exact.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.signal

from .lti import DISCRETIZATION_METHODS, StateSpace, Zpk, _pair_sections, _section_ss

__all__ = ["zpk_to_sos", "sos_freqresp", "sos_to_ss", "discretize_modal", "block_sizes",
           "modal_freqresp", "series_modal"]


def _check_method(method: str) -> None:
    if method not in DISCRETIZATION_METHODS:
        raise ValueError(f"method must be one of {DISCRETIZATION_METHODS}, got {method!r}")


def _section_to_z(num: np.ndarray, den: np.ndarray, dt: float, method: str):
    """One section (order 1 or 2) to [b0, b1, b2], [1, a1, a2]."""
    if method == "bilinear":
        b, a = scipy.signal.bilinear(num, den, fs=1.0 / dt)
        b, a = b / a[0], a / a[0]
        return np.pad(b, (0, 3 - len(b))), np.pad(a, (0, 3 - len(a)))
    # zoh: exact discretization of the section's state space, written back as a ratio
    sec = _section_ss(num, den).discretize(dt, "zoh")
    A, B, C, D = sec.A, sec.B[:, 0], sec.C[0], sec.D[0, 0]
    if A.shape[0] == 1:
        a1 = -A[0, 0]
        return np.array([D, C[0] * B[0] + D * a1, 0.0]), np.array([1.0, a1, 0.0])
    a1, a2 = -np.trace(A), np.linalg.det(A)
    adj_const = np.array([[-A[1, 1], A[0, 1]], [A[1, 0], -A[0, 0]]])
    b = np.array([D, C @ B + D * a1, C @ adj_const @ B + D * a2])
    return b, np.array([1.0, a1, a2])


def zpk_to_sos(zpk: Zpk, dt: float, method: str = "bilinear") -> np.ndarray:
    """Discretize a continuous Zpk into (n_sections, 6) second-order sections, a0 = 1."""
    _check_method(method)
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive sample time, got {dt}")
    if zpk.relative_degree < 0:
        raise ValueError("an improper transfer function cannot be discretized")
    sections = _pair_sections(zpk.zeros, zpk.poles)
    if not sections:
        return np.array([[zpk.gain, 0.0, 0.0, 1.0, 0.0, 0.0]])
    rows = []
    for num, den in sections:
        b, a = _section_to_z(np.atleast_1d(num), den, dt, method)
        rows.append(np.concatenate([b, a]))
    sos = np.array(rows)
    sos[0, :3] *= zpk.gain
    return sos


def sos_freqresp(sos: np.ndarray, freq_hz, dt: float) -> np.ndarray:
    """H(exp(j w dt)) of a cascade, shape (n_freq,)."""
    w = 2 * np.pi * np.atleast_1d(np.asarray(freq_hz, dtype=float)) * dt
    _, h = scipy.signal.sosfreqz(sos, worN=w)
    return h


def sos_to_ss(sos: np.ndarray, dt: float, method: str) -> StateSpace:
    """The cascade as a discrete SISO StateSpace (sections in series)."""
    sys = StateSpace(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[1.0]], dt, method)
    for row in np.atleast_2d(sos):
        b, a = row[:3], row[3:]
        d = b[0]
        r = b - d * a  # strictly proper remainder, r[0] == 0
        if a[2] == 0 and b[2] == 0:  # first-order section
            sec = StateSpace([[-a[1]]], [[1.0]], [[r[1]]], [[d]], dt, method)
        else:
            sec = StateSpace([[-a[1], -a[2]], [1.0, 0.0]], [[1.0], [0.0]], [r[1:]], [[d]], dt, method)
        sys = sec * sys
    return sys


def block_sizes(A: np.ndarray) -> list[int]:
    """Sizes of the 1x1 / 2x2 diagonal blocks of a block-diagonal A (exact zero pattern)."""
    n_states = A.shape[0]
    sizes, i = [], 0
    while i < n_states:
        size = 2 if i + 1 < n_states and (A[i, i + 1] != 0 or A[i + 1, i] != 0) else 1
        sizes.append(size)
        i += size
    mask = scipy.linalg.block_diag(*(np.ones((s, s)) for s in sizes)) if sizes else np.zeros((0, 0))
    if np.any(A[mask == 0] != 0):
        raise ValueError("A is not block diagonal with 1x1 and 2x2 blocks")
    return sizes


def discretize_modal(sys: StateSpace, dt: float, method: str) -> StateSpace:
    """Discretize a block-diagonal continuous system block by block (exact zeros off the blocks).

    zoh: Ad = expm(A dt), Bd = int_0^dt expm(A t) dt B. bilinear: Ad = (I - A dt/2)^-1 (I + A dt/2),
    Bd = (I - A dt/2)^-1 B dt, Cd = C (I - A dt/2)^-1, Dd = D + C (I - A dt/2)^-1 B dt/2 (the
    scipy.signal.cont2discrete gbt form with alpha = 1/2).
    """
    _check_method(method)
    sizes = block_sizes(sys.A)
    n_states, p = sys.n_states, sys.n_inputs
    Ad, Bd, Cd = np.zeros((n_states, n_states)), np.zeros((n_states, p)), np.zeros_like(sys.C)
    Dd = sys.D.copy()
    i = 0
    for s in sizes:
        sl = slice(i, i + s)
        A, B, C = sys.A[sl, sl], sys.B[sl], sys.C[:, sl]
        if method == "zoh":
            M = np.zeros((s + p, s + p))
            M[:s, :s], M[:s, s:] = A, B
            E = scipy.linalg.expm(M * dt)
            Ad[sl, sl], Bd[sl] = E[:s, :s], E[:s, s:]
            Cd[:, sl] = C
        else:
            Q = np.linalg.inv(np.eye(s) - A * dt / 2)
            Ad[sl, sl] = Q @ (np.eye(s) + A * dt / 2)
            Bd[sl] = Q @ B * dt
            Cd[:, sl] = C @ Q
            Dd += C @ Q @ B * (dt / 2)
        i += s
    return StateSpace(Ad, Bd, Cd, Dd, dt, method, sys.name)


def modal_freqresp(sys: StateSpace, freq_hz) -> np.ndarray:
    """Frequency response of a block-diagonal (modal) system, block by block: O(n) per
    frequency instead of a dense solve; shape (n_outputs, n_inputs, n_freq).

    A block's resolvent ``(zI - A_b)^-1`` is its scalars ``r_jk(z)`` (``1 / (z - a)``, or
    the adjugate over the determinant of a 2x2 block), so ``C_b (zI - A_b)^-1 B_b`` is
    ``sum_jk r_jk(z) C_b[:, j] B_b[k, :]``: every block's terms are one product of the
    ``(n_freq, terms)`` scalars with the real ``(terms, n_outputs n_inputs)`` outer
    products, a real matrix product on the real and imaginary parts."""
    f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
    z = np.exp(2j * np.pi * f * sys.dt) if sys.is_discrete else 2j * np.pi * f
    A, B, C = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C))
    scalars, outer = [], []
    i = 0
    for s in block_sizes(A):
        if s == 1:
            scalars.append(1.0 / (z - A[i, i]))
            outer.append(np.outer(C[:, i], B[i]))
        else:
            d11, d12, d21, d22 = z - A[i, i], -A[i, i + 1], -A[i + 1, i], z - A[i + 1, i + 1]
            det = d11 * d22 - d12 * d21
            for (j, k), r in zip(((0, 0), (0, 1), (1, 0), (1, 1)), (d22, -d12, -d21, d11)):
                scalars.append(r / det)
                outer.append(np.outer(C[:, i + j], B[i + k]))
        i += s
    q, p = sys.n_outputs, sys.n_inputs
    if not scalars:
        return np.broadcast_to(np.asarray(sys.D, dtype=complex)[:, :, None], (q, p, f.size)).copy()
    R = np.stack(scalars)  # (terms, n_freq)
    M = np.stack(outer).reshape(len(outer), q * p)
    Y = np.empty((f.size, q * p), dtype=complex)
    Y.real, Y.imag = R.real.T @ M, R.imag.T @ M
    Y = Y.reshape(f.size, q, p) + np.asarray(sys.D)[None]
    return np.moveaxis(Y, 0, -1)


def series_modal(first: StateSpace, second: StateSpace) -> StateSpace:
    """``second * first`` (first acts first) for two continuous systems in modal form, kept
    block diagonal: the coupling B2 C1 is removed by z = x2 + X x1 with A2 X - X A1 = B2 C1
    (a Sylvester equation, solvable when the two spectra are disjoint)."""
    if first.is_discrete or second.is_discrete:
        raise ValueError("series_modal takes continuous systems; discretize the result")
    if first.n_outputs != second.n_inputs:
        raise ValueError(f"first has {first.n_outputs} outputs but second has {second.n_inputs} inputs")
    block_sizes(first.A), block_sizes(second.A)
    X = scipy.linalg.solve_sylvester(second.A, -first.A, second.B @ first.C)
    A = scipy.linalg.block_diag(first.A, second.A)
    B = np.vstack([first.B, second.B @ first.D + X @ first.B])
    C = np.hstack([second.D @ first.C - second.C @ X, second.C])
    return StateSpace(A, B, C, second.D @ first.D, name=f"{second.name} * {first.name}".strip(" *"))
