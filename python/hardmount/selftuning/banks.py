"""The error filter's derivative banks as the core runs them (``deriv_sos``, ``deriv_taps``
of crates/hardmount-core/src/selftuning/felms.rs).

The paper's error filter needs ``v = psi a1``, ``v' = s psi a1`` and ``v'' = s^2 psi a1`` per
channel. Three cascades give them at 3 x 5 multiply-adds per section and channel: the paper's
form and the default (``banks="three"``). With the bilinear map ``s = c (1 - q^-1) / (1 +
q^-1)`` (``c = 2 fs``) they can share one cascade (``banks="one"``):

    s^k psi = c^k D^k (2 - D)^(K-1-k) u,   D = 1 - q^-1,   u = psi (1 + q^-1)^-(K-1) a1

(``1 + q^-1 = 2 - D``), and ``psi``'s relative degree of at least 3 leaves ``K - 1 = 2``
factors ``1 + q^-1`` to take out of its sections. The core runs the cascade for ``u``, its
backward differences ``D u``, ``D^2 u`` (one subtraction of consecutive samples each) and the
taps ``[[4, -4, 1], [0, 2c, -c], [0, 0, c^2]]``: a third of the banks' multiply-adds.

Its coefficients are the same filter (to 1e-9 of psi, s psi, s^2 psi evaluated directly, down
to 1 mHz, where the three cascades' coefficients drift to 1e-7), but not its rounding: the
differences come after the cascade's poles, so the rounding noise of ``u`` (white, and 4e-9 of
``u`` here, whose sections span ten decades of signal level at 1 Hz) is multiplied by
``c^2 |1 - e^-jw|^2``, up to ``4 c^2`` at Nyquist, while ``v''`` itself is ``(w T)^2`` smaller
than ``c^2 u`` at low frequency. In the three cascades the ``s = 0`` zeros come first, on the
exact input, and the noise is not differenced after. Measured on the paper's design
(tests/test_error_filter_banks.py): e from the core against its exact value at 1, 3, 10 Hz is
1.8e-8, 1.3e-10, 1.3e-12 with three cascades and 2.8e-7, 3.6e-8, 2.1e-10 with one, and a
rounding unit in ``a0`` moves the adapting loop's J 30x more. Far below a sensor's noise, but a
loss at low frequency, so the paper's design keeps three cascades unless asked.

The zero-order hold has no such identity (its ``s psi`` is not ``psi`` times a fixed
factor), so "zoh" designs keep the three cascades.
"""
from __future__ import annotations

import numpy as np

from ..discrete import sos_freqresp, zpk_to_sos
from ..lti import Zpk, _pair_sections

__all__ = ["derivative_banks", "bank_sections", "banks_freqresp", "banks_filter"]

_P = np.polynomial.polynomial


def _bilinear_section(num: np.ndarray, den: np.ndarray, c: float, drop: int) -> np.ndarray:
    """One continuous section num(s) / den(s) (deg num <= deg den <= 2) under s = c (1 - q^-1)
    / (1 + q^-1), with ``drop`` of its (1 + q^-1) numerator factors left out: a row
    ``[b0, b1, b2, 1, a1, a2]``. Each factor is expanded from (1 - q^-1)^i (1 + q^-1)^j with
    exact integer coefficients, so zeros at s = 0 land exactly on q = 1."""
    num, den = np.trim_zeros(np.atleast_1d(num), "f"), np.atleast_1d(den)
    m, r = len(den) - 1, len(num) - 1
    if not 0 <= drop <= m - r:
        raise ValueError(f"a section of {m} poles and {r} zeros has {m - r} factors (1 + q^-1), not {drop}")

    def expand(coef: np.ndarray, order: int) -> np.ndarray:
        # coef highest power first: sum_i coef[deg - i] c^i (1 - q^-1)^i (1 + q^-1)^(order - i)
        deg = len(coef) - 1
        out = np.zeros(3)
        for i in range(deg + 1):
            term = coef[deg - i] * c ** i * _P.polymul(_P.polypow([1.0, -1.0], i), _P.polypow([1.0, 1.0], order - i))
            out[:term.size] += term
        return out

    b, a = expand(num, m - drop), expand(den, m)
    return np.concatenate([b / a[0], a / a[0]])


def derivative_banks(psi: Zpk, dt: float, method: str, k: int = 3,
                     banks: str = "three") -> tuple[tuple[np.ndarray, ...], np.ndarray | None]:
    """``psi``, ``s psi``, ..., ``s^(k-1) psi`` discretized as the core runs them: ``k``
    cascades and ``None`` (``banks="three"``), or, with ``banks="one"`` and "bilinear", one
    cascade and the ``(k, k)`` taps on its differences. Returns ``(deriv_sos, deriv_taps)``."""
    if banks not in ("three", "one"):
        raise ValueError(f"banks must be 'three' (psi, s psi, s^2 psi each a cascade) or 'one' (one cascade "
                         f"and its differences), got {banks!r}")
    if banks == "one" and method != "bilinear":
        raise ValueError("banks='one' needs method='bilinear': s psi is psi times c (1 - q^-1) / (1 + q^-1) only "
                         "under the bilinear map; use banks='three' with 'zoh'")
    if banks == "three":
        return tuple(zpk_to_sos(psi * Zpk(np.zeros(j), [], 1.0), dt, method) for j in range(k)), None
    if psi.relative_degree < k - 1:
        raise ValueError(f"banks='one' needs psi of relative degree >= {k - 1}, got {psi.relative_degree}")
    c = 2.0 / dt
    sections = _pair_sections(psi.zeros, psi.poles)
    deficit = [len(d) - len(np.trim_zeros(n, "f")) for n, d in sections]
    drop = [0] * len(sections)
    left = k - 1
    for i in sorted(range(len(sections)), key=lambda i: -deficit[i]):  # the most factors first
        take = min(deficit[i], left)
        drop[i], left = take, left - take
    q = np.array([_bilinear_section(n, d, c, dr) for (n, d), dr in zip(sections, drop)])
    q[0, :3] *= psi.gain
    taps = np.zeros((k, k))
    for j in range(k):
        row = c ** j * _P.polymul(_P.polypow([0.0, 1.0], j), _P.polypow([2.0, -1.0], k - 1 - j))
        taps[j, :row.size] = row
    return (q,), taps


def _banks(deriv_sos, deriv_taps) -> list[np.ndarray]:
    """The banks as (n_sections, 6) arrays; with taps there must be exactly one."""
    banks = [np.asarray(s, dtype=float).reshape(-1, 6) for s in deriv_sos]
    if deriv_taps is not None and len(banks) != 1:
        raise ValueError(f"deriv_taps take exactly one bank deriv_sos, got {len(banks)}")
    return banks


def _tap_sections(deriv_taps: np.ndarray) -> list[np.ndarray]:
    """Each row of taps as one FIR section sum_j t_j (1 - q^-1)^j (its order at most 2)."""
    taps = np.atleast_2d(np.asarray(deriv_taps, dtype=float))
    rows = []
    for t in taps:
        b = np.zeros(max(3, t.size))
        for j, tj in enumerate(t):
            p = tj * _P.polypow([1.0, -1.0], j)
            b[:p.size] += p
        if np.any(b[3:] != 0):
            raise ValueError("bank_sections writes taps of at most two differences as one section")
        rows.append(np.array([b[0], b[1], b[2], 1.0, 0.0, 0.0]))
    return rows


def bank_sections(deriv_sos, deriv_taps=None) -> list[np.ndarray]:
    """The filter from a1 to each error-filter output as one cascade: the banks themselves,
    or the one bank followed by each row of the taps written out (for frequency responses;
    ``banks_filter`` keeps the exact differences in time)."""
    banks = _banks(deriv_sos, deriv_taps)
    if deriv_taps is None:
        return banks
    return [np.vstack([banks[0], fir[None]]) for fir in _tap_sections(deriv_taps)]


def banks_freqresp(deriv_sos, deriv_taps, freq_hz, dt: float) -> np.ndarray:
    """Each output's response, ``(K, n_freq)``: a bank's cascade, or with taps the one bank's
    response times ``sum_j taps[k, j] (1 - e^-jw)^j`` evaluated directly."""
    banks = _banks(deriv_sos, deriv_taps)
    if deriv_taps is None:
        return np.array([sos_freqresp(b, freq_hz, dt) for b in banks])
    taps = np.atleast_2d(np.asarray(deriv_taps, dtype=float))
    w = 2 * np.pi * np.atleast_1d(np.asarray(freq_hz, dtype=float)) * dt
    d = -np.expm1(-1j * w)  # 1 - e^-jw without cancellation at low frequency
    return sos_freqresp(banks[0], freq_hz, dt)[None] * (taps @ d[None] ** np.arange(taps.shape[1])[:, None])


def banks_filter(deriv_sos, deriv_taps, x) -> np.ndarray:
    """The outputs for signals ``x`` (n_channels, n_samples) from rest, ``(K, n_channels,
    n_samples)``: the cascades in the core, the differences taken as the core takes them."""
    from ..filtering import sosfilt

    x = np.atleast_2d(np.asarray(x, dtype=float))
    banks = _banks(deriv_sos, deriv_taps)
    if deriv_taps is None:
        return np.array([sosfilt(b, x)[0] for b in banks])
    taps = np.atleast_2d(np.asarray(deriv_taps, dtype=float))
    diffs = [np.asarray(sosfilt(banks[0], x)[0])]
    for _ in range(1, taps.shape[1]):
        diffs.append(np.diff(diffs[-1], axis=-1, prepend=0.0))
    return np.tensordot(taps, np.array(diffs), axes=(1, 0))
