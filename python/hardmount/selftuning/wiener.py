"""The causal Wiener optimum of a feedforward structure: any basis, any update cost.

This is the one solver of the frozen-weight optimum. hardmount.optimal_weights
(selftuning/wopt.py) is its case for the paper's design on a MechanicalModel: it closes that
loop and asks wiener_weights with the FeLMS cost and white densities. The paper's W*
(eq. 33, SelfTuningDesign.w_star) is a different quantity, the model-based continuous
optimum, against which both are reported.

A controller's weights W (n_act x n_regressor) act through its basis (docs/kernel.md,
"Feedforward bases"): psi = Psi(z) a0 and u_FF = Hout(z) W psi, with Hout = H I for the
paper's generalized FIR (eq. 27) and I for the others. On a plant whose loop is closed by
the feedback (a1 = P1 a0 + S u_FF, both closed-loop paths) the error an update minimizes
is e = E a1 (E = I for FxLMS, the error filter F of eq. (31) for FeLMS), so for frozen
weights

    e = (D + G W Psi) a0,   D = E P1,   G = E S Hout,

and with Phi the two-sided spectral density of a0 (per sample: white noise of variance
sigma^2 has Phi = sigma^2 I), the cost E[e^T e] is quadratic in w (W row by row):

    J(w) = c + 2 b^T w + w^T A w,
    A = <Re kron(G^T conj(G), Psi Phi Psi^H)>,
    b = <Re vec(G^H D Phi Psi^H)>,          (vec row by row, as the core stores W)
    c = <tr(D Phi D^H)>,

where <X> = (2 / fs) integral_0^{fs/2} X(f) df (the mean over (0, fs/2); the integrand of a
real system at -f is the conjugate of that at f). The optimum of the structure is the
solution of the normal equations A w = -b, at which J = c + b^T w; J(0) = c.

Sensor noise (Sec. 5.4; what the noise-shaping filter N of eq. (48) is designed against):
the controller measures a0m = a0 + n0 and a1m = a1 + n1, independent of a0 and of each
other, with densities Phi_n0 and Phi_n1. The regressor is built from a0m, so
psi = Psi (a0 + n0), and the update's error is e = E a1m, with n1 reaching a1m through
Sn = (I + P2 C_FB)^-1 (the identity without feedback: the noise is fed back too):

    e = (D + G W Psi) a0 + G W Psi n0 + E Sn n1,
    A = <Re kron(G^T conj(G), Psi (Phi + Phi_n0) Psi^H)>,  b as above,
    c = <tr(D Phi D^H)> + <tr(E Sn Phi_n1 Sn^H E^H)>.

Reference noise regularizes the optimum (it is noise the weights pass on); error-sensor
noise is a floor no weights remove.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..discrete import block_sizes, modal_freqresp, sos_freqresp
from ..lti import StateSpace
from .banks import banks_freqresp

__all__ = ["BasisResponse", "WienerWeights", "basis_freqresp", "felms_error_freqresp", "wiener_weights"]


class BasisResponse(NamedTuple):
    """psi (n_regressor, n_ref, n_freq): each regressor entry's response to each reference
    channel; output (n_freq,): Hout, the scalar filter every actuator channel of W psi
    passes before it is u_FF (H for generalized_fir, 1 for the others)."""

    psi: np.ndarray
    output: np.ndarray


def basis_freqresp(kernel_arguments: dict, freq_hz, dt: float) -> BasisResponse:
    """The basis of ``kernel_arguments`` (the keyword arguments of
    hardmount._core.SelfTuningController: n_ref, basis and its entries) at ``freq_hz``."""
    kw = kernel_arguments
    f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
    zi = np.exp(-2j * np.pi * f * dt)  # z^-1
    nr = int(kw["n_ref"])
    basis = kw.get("basis", "generalized_fir")
    ones = np.ones(f.size, dtype=complex)
    eye = np.eye(nr)[:, :, None]
    if basis == "generalized_fir":
        H = sos_freqresp(np.asarray(kw["h_sos"], dtype=float), f, dt)
        psi = np.concatenate([eye * ones, float(kw["beta"]) * eye * H], axis=0)  # eq. (25)
        return BasisResponse(psi, H)
    if basis == "tapped_delay":
        funcs = [zi**k for k in range(int(kw["fir_taps"]))]
    elif basis == "laguerre":
        p = float(kw["laguerre_pole"])
        funcs = [np.sqrt(1 - p * p) / (1 - p * zi)]
        for _ in range(int(kw["laguerre_order"]) - 1):
            funcs.append(funcs[-1] * (zi - p) / (1 - p * zi))
    elif basis == "kautz":
        x, funcs = ones, []
        for re, im in np.asarray(kw["kautz_poles"], dtype=float).reshape(-1, 2):
            r2 = re * re + im * im
            b, c = 2 * re / (1 + r2), -r2
            D = 1 - 2 * re * zi + r2 * zi**2
            funcs += [np.sqrt(1 - c * c) * (1 - b * zi) / D * x, np.sqrt((1 - c * c) * (1 - b * b)) * zi / D * x]
            x = x * (r2 - 2 * re * zi + zi**2) / D
    else:
        raise ValueError(f"unknown basis {basis!r}; known: generalized_fir, tapped_delay, laguerre, kautz")
    m = len(funcs)
    psi = np.zeros((nr * m, nr, f.size), dtype=complex)
    for r in range(nr):
        psi[r * m:(r + 1) * m, r] = funcs  # psi[r m + f]
    return BasisResponse(psi, ones)


def felms_error_freqresp(kernel_arguments: dict, freq_hz, dt: float) -> np.ndarray:
    """The filtered error FeLMS minimizes, e = mixing([bank_0 a1; ...; bank_{K-1} a1])
    (eq. 31), as a frequency response E (n_act, n_sens, n_freq) from the felms entries."""
    kw = kernel_arguments
    f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
    ns = int(kw["n_sens"])
    mix = StateSpace(kw["mix_a"], kw["mix_b"], kw["mix_c"], kw["mix_d"], dt, "direct")
    try:
        block_sizes(mix.A)
        M = modal_freqresp(mix, f)
    except ValueError:
        M = mix.freqresp(f)
    banks = banks_freqresp(kw["deriv_sos"], kw.get("deriv_taps"), f, dt)
    return sum(M[:, k * ns:(k + 1) * ns] * h for k, h in enumerate(banks))


@dataclass(frozen=True, eq=False)
class WienerWeights:
    """The optimum of a structure: w (W row by row), the quadratic J(w) = c + 2 b^T w +
    w^T A w it minimizes, J at w (``cost_min``) and at w = 0 (``J0``)."""

    w: np.ndarray
    A: np.ndarray
    b: np.ndarray
    c: float
    cost_min: float  # J(w), integrated from the residual itself (no cancellation in c + b^T w)
    freq_hz: np.ndarray

    def cost(self, w) -> float:
        """Predicted E[e^T e] per sample for frozen weights w."""
        w = np.asarray(w, dtype=float).ravel()
        return float(self.c + 2 * self.b @ w + w @ self.A @ w)

    @property
    def J0(self) -> float:
        return float(self.c)

    @property
    def attenuation_db(self) -> float:
        """10 log10(J0 / J(w)): what the optimum of the structure removes."""
        return float(10 * np.log10(self.J0 / self.cost_min))

    def __repr__(self) -> str:
        return (f"WienerWeights({self.w.size} weights, J(w) {self.cost_min:.4g}, J0 {self.J0:.4g}, "
                f"{self.attenuation_db:.2f} dB, {self.freq_hz.size} frequencies)")


def _grid_weights(f: np.ndarray, fs: float) -> np.ndarray:
    """Quadrature weights of (2 / fs) integral over (0, fs/2): each point's cell runs between
    the midpoints to its neighbours, the outer cells to 0 and fs/2 (on the midpoint grid,
    the midpoint rule)."""
    if f.ndim != 1 or f.size < 2 or not np.all(np.diff(f) > 0) or f[0] <= 0 or f[-1] > fs / 2:
        raise ValueError(f"freq_hz must be increasing, at least 2 points inside (0, fs/2 = {fs / 2:g}] Hz")
    edges = np.concatenate([[0.0], 0.5 * (f[1:] + f[:-1]), [fs / 2]])
    return np.diff(edges) / (fs / 2)


def _evaluate(X, f: np.ndarray) -> np.ndarray:
    if hasattr(X, "freqresp"):
        X = X.freqresp(f)
    elif callable(X):
        X = X(f)
    return np.asarray(X, dtype=complex)


def _response(name: str, X, f: np.ndarray, shape: tuple) -> np.ndarray:
    """A frequency response given as an array on the grid, a callable of freq_hz or a
    system with freqresp(freq_hz); checked against (rows, cols, n_freq)."""
    X = _evaluate(X, f)
    if X.ndim == 1 and shape[:2] == (1, 1):
        X = X[None, None]
    if X.shape != shape:
        raise ValueError(f"{name} must be a frequency response of shape {shape} (rows, cols, n_freq), "
                         f"got {X.shape}")
    return X


def _density(name: str, Phi, f: np.ndarray, n_channels: int, default: float) -> np.ndarray:
    """A two-sided density per sample: None (``default`` sigma^2, white), a scalar sigma^2
    (white), or (n_channels, n_channels, n_freq) on the grid, a callable or a system."""
    if Phi is None or (not callable(Phi) and not hasattr(Phi, "freqresp") and np.ndim(Phi) == 0):
        s2 = default if Phi is None else float(Phi)
        if not (np.isfinite(s2) and s2 >= 0):
            raise ValueError(f"{name} as a scalar is a variance sigma^2 >= 0, got {s2}")
        return np.broadcast_to((s2 * np.eye(n_channels))[:, :, None], (n_channels, n_channels, f.size))
    return _response(name, Phi, f, (n_channels, n_channels, f.size))


def wiener_weights(kernel_arguments: dict, *, P1, S, Phi_a0=None, dt: float, freq_hz=None,
                   cost="plant", n_freq: int = 2**15, Phi_n0=None, Phi_n1=None, Sn=None) -> WienerWeights:
    """The causal Wiener optimum of the structure in ``kernel_arguments`` (its basis and
    sizes) on a plant: the w that minimizes E[|E (P1 a0 + S Hout W psi)|^2] (module doc).

    ``P1`` (n_sens, n_ref) is the path from a0 to a1 and ``S`` (n_sens, n_act) the one from
    u to a1, both with the feedback loop closed (S = (I + P2 C_FB)^-1 P2, P1 likewise) and
    discrete as they run; each an array on the grid, a callable of freq_hz or a system
    with ``freqresp``. ``Phi_a0``: None (white, unit variance), a scalar sigma^2 (white) or
    the two-sided density per sample (n_ref, n_ref, n_freq). ``cost``: "plant" (E = I, the
    FxLMS cost a1^T a1), "felms" (E the filtered error of the felms entries of
    ``kernel_arguments``, eq. 31) or E itself (n_e, n_sens). ``freq_hz`` defaults to the
    midpoint grid of ``n_freq`` points on (0, fs/2).

    Sensor noise (module doc): ``Phi_n0`` on the reference sensors (n_ref, n_ref, n_freq)
    and ``Phi_n1`` on the error sensors (n_sens, n_sens, n_freq), each None (none), a scalar
    sigma^2 (white) or a density as ``Phi_a0``; ``Sn`` the path from n1 to the measured a1,
    (I + P2 C_FB)^-1 with feedback (default the identity), in the forms of ``S``.
    """
    kw = kernel_arguments
    fs = 1.0 / dt
    f = ((np.arange(n_freq) + 0.5) / n_freq * (fs / 2)) if freq_hz is None else np.asarray(freq_hz, dtype=float)
    q = _grid_weights(f, fs)
    nf, nr, na, ns = f.size, int(kw["n_ref"]), int(kw["n_act"]), int(kw["n_sens"])
    Psi, Hout = basis_freqresp(kw, f, dt)
    P1 = _response("P1", P1, f, (ns, nr, nf))
    S = _response("S", S, f, (ns, na, nf))
    if isinstance(cost, str) and cost == "plant":
        E = np.broadcast_to(np.eye(ns)[:, :, None], (ns, ns, nf))
    elif isinstance(cost, str) and cost == "felms":
        E = felms_error_freqresp(kw, f, dt)
    elif isinstance(cost, str):
        raise ValueError(f"cost must be 'plant', 'felms' or a filter E (n_e, n_sens), got {cost!r}")
    else:
        E = _evaluate(cost, f)
        if E.ndim == 2:  # a constant weighting of the sensors
            E = np.broadcast_to(E[:, :, None], (*E.shape, nf))
        E = _response("cost", E, f, (E.shape[0] if E.ndim == 3 else 1, ns, nf))
    Phi = _density("Phi_a0", Phi_a0, f, nr, 1.0)
    Phi0 = _density("Phi_n0", Phi_n0, f, nr, 0.0)
    Phi1 = _density("Phi_n1", Phi_n1, f, ns, 0.0)
    Sn = np.broadcast_to(np.eye(ns)[:, :, None], (ns, ns, nf)) if Sn is None else _response("Sn", Sn, f, (ns, ns, nf))
    # frequency first for the products
    E, P1, S, Psi, Phi, Phi0, Phi1, Sn = (np.moveaxis(x, -1, 0) for x in (E, P1, S, Psi, Phi, Phi0, Phi1, Sn))
    D = E @ P1
    G = (E @ S) * Hout[:, None, None]
    n_reg = Psi.shape[1]
    # A[(i, j), (k, l)] = sum_f q_f Re[(G_f^T conj(G_f))_ik (Y_f Y_f^H)_jl], Y_f = Psi_f L_f with
    # L_f L_f^H = (Phi + Phi_n0)_f: over a block of frequencies, one real matrix product of
    # the na^2 and n_reg^2 entries (BLAS), the blocks sized to bound the memory of a long basis
    lam, V = np.linalg.eigh(0.5 * (Phi + Phi0 + np.conj(np.swapaxes(Phi + Phi0, 1, 2))))
    L = V * np.sqrt(np.clip(lam, 0.0, None))[:, None, :]
    A4 = np.zeros((na * na, n_reg * n_reg))
    step = max(1, 2**22 // (na * na + n_reg * n_reg))
    for k in range(0, nf, step):
        sl = slice(k, k + step)
        X = (q[sl, None, None] * (np.swapaxes(G[sl], 1, 2) @ np.conj(G[sl]))).reshape(-1, na * na)
        Y = Psi[sl] @ L[sl]
        Y = (Y @ np.conj(np.swapaxes(Y, 1, 2))).reshape(-1, n_reg * n_reg)
        A4 += X.real.T @ Y.real - X.imag.T @ Y.imag
    A = A4.reshape(na, na, n_reg, n_reg).transpose(0, 2, 1, 3).reshape(na * n_reg, na * n_reg)
    A = 0.5 * (A + A.T)
    Bm = np.conj(np.swapaxes(G, 1, 2)) @ D @ Phi @ np.conj(np.swapaxes(Psi, 1, 2))
    b = np.einsum("f,fij->ij", q, Bm).real.ravel()
    Dn = E @ Sn
    floor = float(np.einsum("f,fii->", q, Dn @ Phi1 @ np.conj(np.swapaxes(Dn, 1, 2))).real)
    c = float(np.einsum("f,fii->", q, D @ Phi @ np.conj(np.swapaxes(D, 1, 2))).real) + floor
    w = -np.linalg.solve(A, b)
    GW = G @ w.reshape(na, n_reg) @ Psi
    T = D + GW  # the residual e / a0 at the optimum
    j_min = float(np.einsum("f,fii->", q, T @ Phi @ np.conj(np.swapaxes(T, 1, 2))).real) + floor + float(
        np.einsum("f,fii->", q, GW @ Phi0 @ np.conj(np.swapaxes(GW, 1, 2))).real)
    return WienerWeights(w, A, b, c, j_min, f)
