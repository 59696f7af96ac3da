"""Convergence and bias analysis of the self-tuning feedforward, Sec. 5.2-5.3 and App. B-D.

Notation: w (n_w = n_act n_psi) holds W (n_act x n_psi) row by row, so
Psi~(k) w = W psi~(k) with Psi~(k) = blockdiag(psi~^T(k), ..., psi~^T(k)) (n_act x n_w).
Psi_N = N(q) Psi~ is the N-filtered regressor; N = n(q) I is scalar per channel,
so it commutes with everything. Time series have time on the last axis.

The equations as reconstructed from the (scrambled) paper text:

    (35) dw(k+1) = dw(k) - mu(k) Psi_N^T(k) e(k),                 dw = w - w*
    (38) e = N P2hat^-1 P2 Psi~ dw + N P2hat^-1 P2 (Psi~ - Psi) w*
             + H^-1 N P2hat^-1 (eps0 + n1)
    (39) dw(k+1) = (I - mu G1) dw(k) + mu G2 + mu G3
    (40) G1 = Psi_N^T [N P2hat^-1 P2 Psi~]
         G2 = Psi_N^T [N P2hat^-1 P2 (Psi - Psi~)] w*
         G3 = -Psi_N^T [H^-1 N P2hat^-1 (eps0 + n1)]
    (41) E[dw(k+1)] = E[I - mu G1] E[dw(k)] + mu E[G2] + mu E[G3]   (slow adaptation)
    (42) E[G1] = E[Psi_N^T P2hat^-1 P2 Psi_N]
    (43) P2hat^-1 P2 + (P2hat^-1 P2)^H > 0 (positive definite) at every frequency (SPR)
    (44) 0 < mu(k) < 2 / ||N(q) Psi~(k)||_2^2        (P2hat = P2; lambda_max(G1) <= ||G1||_2)
    (45) mu(k) = mubar / (eps + ||N(q) Psi~(k)||_2^2),  mubar in (0, 2)
    (46) beta = 1 / ||H(q)||_2
    (47) E[dw(inf)] = -sigma_n0^2/(sigma_a0^2 + sigma_n0^2) w*
                      - 1/(sigma_a0^2 + sigma_n0^2) E[Psi~^T H^-1 P2hat^-1 eps0]

The extracted (40) reads (Psi~ - Psi) in G2; (D.3) and the "+ mu G2" of (39), which
follows from (35) and (38), need (Psi - Psi~): that sign is used here. Since
Psi_N(k) is block diagonal with rows psi_N^T(k), ||N(q) Psi~(k)||_2 = ||psi_N(k)||.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from ..analysis import frequency_response
from ..lti import StateSpace

__all__ = [
    "beta_scaling",
    "SprWarning",
    "SprResult",
    "spr_check",
    "regressor_correlation",
    "regressor_correlation_white",
    "g1_mean",
    "StepSizeBound",
    "step_size_bound",
    "instantaneous_step_bound",
    "bias_prediction",
    "bias_prediction_from_regressor",
    "average_relative_bias",
    "weights_from_w",
    "w_from_weights",
]


# -- scaling, eq. (46) ------------------------------------------------------------

def beta_scaling(H_discrete: StateSpace) -> float:
    """beta = 1 / ||H(q)||_2, eq. (46), with the discrete H2 norm of the scalar weak integrator.

    ||H(q)||_2^2 = sum_k h_k^2 over the impulse response (App. C: it makes
    E[(beta H a0)(beta H a0)^T] = E[a0 a0^T] for white a0). Refuses continuous systems
    (their H2 norm is a different quantity, off by about sqrt(dt)) and banks kron(I, H)
    (whose norm is sqrt(channels) larger).
    """
    if not isinstance(H_discrete, StateSpace):
        raise TypeError(f"H_discrete must be a hardmount StateSpace, got {type(H_discrete).__name__}")
    if not H_discrete.is_discrete:
        raise ValueError(
            "beta = 1/||H(q)||_2 (eq. 46) needs the discrete-time weak integrator; got a continuous "
            "system: discretize it first, e.g. WeakIntegrator(a, n).H_ss().discretize(1/6400, 'bilinear')"
        )
    if (H_discrete.n_outputs, H_discrete.n_inputs) != (1, 1):
        raise ValueError(
            "beta uses the scalar weak integrator H(q) (1x1); got "
            f"{H_discrete.n_outputs}x{H_discrete.n_inputs} (a bank kron(I, H) has a norm sqrt(channels) larger)"
        )
    norm = H_discrete.h2norm()
    if not norm > 0:
        raise ValueError("H(q) has a zero H2 norm; beta = 1/||H||_2 is undefined")
    return 1.0 / norm


# -- SPR condition, eq. (43) --------------------------------------------------------

class SprWarning(UserWarning):
    """The SPR condition (43) fails somewhere: convergence in the mean is not guaranteed."""


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [i0, i1] (inclusive) of consecutive True entries."""
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(idx) > 1)
    starts = np.concatenate([[idx[0]], idx[breaks + 1]])
    ends = np.concatenate([idx[breaks], [idx[-1]]])
    return list(zip(starts.tolist(), ends.tolist()))


@dataclass(frozen=True, eq=False)
class SprResult:
    """The SPR test (43) on a frequency grid.

    ``min_eigenvalue`` (n_freq,) is lambda_min((X + X^H)/2) / sigma_max(X) with
    X = P2hat^-1 P2 (process sensitivities if feedback was closed): scale-free and in
    [-1, 1]; 1 for X = c I with c > 0, cos(w tau) for X = exp(j w tau) I. ``scale`` is
    sigma_max(X), so ``min_eigenvalue * scale`` is the raw smallest eigenvalue.
    """

    freq_hz: np.ndarray
    min_eigenvalue: np.ndarray
    scale: np.ndarray
    closed_loop: bool = False
    satisfied: bool = field(init=False)
    violating_freq_hz: np.ndarray = field(init=False)

    def __post_init__(self):
        f = np.asarray(self.freq_hz, dtype=float)
        lam = np.asarray(self.min_eigenvalue, dtype=float)
        if lam.shape != f.shape:
            raise ValueError(f"min_eigenvalue must have shape {f.shape}, got {lam.shape}")
        object.__setattr__(self, "freq_hz", f)
        object.__setattr__(self, "min_eigenvalue", lam)
        object.__setattr__(self, "scale", np.asarray(self.scale, dtype=float))
        object.__setattr__(self, "satisfied", bool(np.all(lam > 0)))
        object.__setattr__(self, "violating_freq_hz", f[lam <= 0])

    @property
    def bands(self) -> tuple[tuple[float, float], ...]:
        """(first, last) grid frequency of each run of violating frequencies."""
        return tuple((float(self.freq_hz[i]), float(self.freq_hz[j])) for i, j in _runs(self.min_eigenvalue <= 0))

    def describe_bands(self) -> str:
        return ", ".join(f"{lo:.4g} Hz" if lo == hi else f"{lo:.4g}-{hi:.4g} Hz" for lo, hi in self.bands)

    def __repr__(self) -> str:
        f = self.freq_hz
        verdict = "satisfied" if self.satisfied else f"fails at {self.describe_bands()}"
        loop = ", feedback closed" if self.closed_loop else ""
        return (f"SprResult({verdict}; min {self.min_eigenvalue.min():.3g} over {f.size} frequencies, "
                f"{f[0]:.3g}-{f[-1]:.3g} Hz{loop})")

    def plot(self, ax=None, label: str | None = None, **kwargs):
        """Normalized smallest eigenvalue against log frequency; violating bands shaded.
        ``label`` names the curve; matplotlib line keywords pass on. Returns (fig, ax)."""
        from ..plots import new_figure

        if ax is None:
            fig, ax = new_figure()
        else:
            fig = ax.figure
        f = self.freq_hz
        if label is None:
            label = "SPR (43), closed loop" if self.closed_loop else "SPR (43)"
        ax.semilogx(f, self.min_eigenvalue, label=label, **kwargs)
        ax.axhline(0.0, color="k", lw=0.8)
        for i, j in _runs(self.min_eigenvalue <= 0):
            # shade to the geometric midpoints with the neighbouring (satisfied) grid points
            lo = np.sqrt(f[i - 1] * f[i]) if i > 0 else f[i]
            hi = np.sqrt(f[j] * f[j + 1]) if j + 1 < f.size else f[j]
            ax.axvspan(lo, hi, color="tab:red", alpha=0.2, lw=0)
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel(r"$\lambda_{\min}(\mathrm{He}\,\hat P_2^{-1}P_2)\,/\,\bar\sigma$")
        ax.set_ylim(-1.05, 1.05)
        ax.grid(True, which="both", alpha=0.3)
        return fig, ax


def _dt(sys) -> float:
    dt = getattr(sys, "dt", 0.0)
    return float(dt) if dt else 0.0


def _square_response(sys, freq_hz, name: str, n: int | None) -> np.ndarray:
    r = np.asarray(frequency_response(sys, freq_hz), dtype=complex)
    if r.ndim != 3 or r.shape[0] != r.shape[1] or r.shape[-1] != freq_hz.size:
        raise ValueError(f"{name} must have a square response (n, n, {freq_hz.size}), got shape {r.shape}")
    if n is not None and r.shape[0] != n:
        raise ValueError(f"{name} must be {n}x{n} like P2hat, got {r.shape[0]}x{r.shape[1]}")
    return r


def _solve(A: np.ndarray, B: np.ndarray, freq_hz: np.ndarray, what: str) -> np.ndarray:
    """A^-1 B per frequency; A, B (n, n, n_freq)."""
    Af, Bf = np.moveaxis(A, -1, 0), np.moveaxis(B, -1, 0)
    try:
        return np.moveaxis(np.linalg.solve(Af, Bf), 0, -1)
    except np.linalg.LinAlgError:
        bad = freq_hz[np.linalg.cond(Af) > 1e15]
        raise ValueError(f"{what} is singular at {bad} Hz; evaluate the SPR test away from those frequencies") from None


def spr_check(P2hat, P2, freq_hz, *, feedback=None) -> SprResult:
    """The SPR condition (43): He(P2hat^-1 P2) = (X + X^H)/2 positive definite at every frequency.

    ``P2hat`` and ``P2`` are square systems with ``.freqresp(freq_hz)`` in the same
    domain (both continuous: s = j w; both discrete: z = e^{j w dt}). With ``feedback``
    (C_FB, u = -C_FB a1) both are replaced by their process sensitivities
    (I + P C_FB)^-1 P (footnote 2). (43) is sufficient, not necessary, for convergence
    in the mean (App. B); N can suppress the failing band (Remark 2). Emits an
    ``SprWarning`` naming the failing frequencies.
    """
    f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
    if f.ndim != 1 or f.size == 0 or not np.all(np.isfinite(f)):
        raise ValueError(f"freq_hz must be a non-empty 1-D array of finite frequencies, got shape {f.shape}")
    if np.any(f <= 0):
        raise ValueError("freq_hz must be > 0: P2 has a double zero at s = 0, so P2hat^-1 P2 is undefined there")
    if f.size > 1 and np.any(np.diff(f) <= 0):
        raise ValueError("freq_hz must be strictly increasing")
    systems = {"P2hat": P2hat, "P2": P2} | ({"feedback": feedback} if feedback is not None else {})
    dts = {name: _dt(s) for name, s in systems.items()}
    if len(set(dts.values())) > 1:
        raise ValueError(
            f"P2hat, P2 (and feedback) must all be continuous or all discrete with one dt, got dt = {dts}; "
            "(43) compares P2hat^-1(e^jw) P2(e^jw) on one grid"
        )
    dt = dts["P2"]
    if dt > 0 and f[-1] > 0.5 / dt * (1 + 1e-12):
        raise ValueError(f"freq_hz must not exceed the Nyquist frequency {0.5 / dt:g} Hz of the discrete systems")
    Ph = _square_response(P2hat, f, "P2hat", None)
    n = Ph.shape[0]
    P = _square_response(P2, f, "P2", n)
    if feedback is not None:
        C = _square_response(feedback, f, "feedback", n)
        eye = np.eye(n)[:, :, None]
        Ph = _solve(eye + np.einsum("ijf,jkf->ikf", Ph, C), Ph, f, "I + P2hat C_FB")
        P = _solve(eye + np.einsum("ijf,jkf->ikf", P, C), P, f, "I + P2 C_FB")
    X = np.moveaxis(_solve(Ph, P, f, "P2hat"), -1, 0)  # (n_freq, n, n)
    herm = 0.5 * (X + np.conj(np.swapaxes(X, -1, -2)))
    lam = np.linalg.eigvalsh(herm)[:, 0]
    scale = np.linalg.svd(X, compute_uv=False)[:, 0]
    result = SprResult(f, lam / scale, scale, closed_loop=feedback is not None)
    if not result.satisfied:
        warnings.warn(
            f"SPR condition (43) fails at {result.violating_freq_hz.size} of {f.size} frequencies: "
            f"{result.describe_bands()}; convergence in the mean is not guaranteed there "
            "(a sufficient condition only; N can suppress these frequencies, Remark 2)",
            SprWarning, stacklevel=2,
        )
    return result


# -- regressor statistics and the step-size bound, eqs. (41)-(45) -------------------

def _time_series(name: str, x, rows: int | None = None) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim != 2 or x.shape[1] == 0:
        raise ValueError(f"{name} must have shape (n_signals, n_samples) with time last, got {x.shape}")
    if rows is not None and x.shape[0] != rows:
        raise ValueError(f"{name} must have {rows} rows, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} contains non-finite values")
    return x


def _sample_weights(psi_n: np.ndarray, eps: float | None) -> np.ndarray:
    """1/n_samples, or the normalized step of eq. (45) per sample divided by mubar and n_samples."""
    N = psi_n.shape[1]
    if eps is None:
        return np.full(N, 1.0 / N)
    if not (np.isfinite(eps) and eps > 0):
        raise ValueError(f"eps must be a positive regularization constant (eq. 45), got {eps}")
    return 1.0 / ((eps + np.sum(psi_n**2, axis=0)) * N)


def regressor_correlation(psi_n, *, eps: float | None = None) -> np.ndarray:
    """R = E[psi_N psi_N^T] (n_psi, n_psi) as the time average of a recorded psi_N (n_psi, n_samples).

    With ``eps``: E[psi_N psi_N^T / (eps + ||psi_N||^2)], the mean step matrix of the
    normalized update (45) per unit mubar.
    """
    psi_n = _time_series("psi_n", psi_n)
    return (psi_n * _sample_weights(psi_n, eps)) @ psi_n.T


def regressor_correlation_white(H_discrete: StateSpace, beta: float, variance: float = 1.0, *,
                                noise_shaping: StateSpace | None = None, n_channels: int = 6) -> np.ndarray:
    """Exact R = E[psi_N psi_N^T] for psi_N = N(q) [a; beta H(q) a], a white with E[a a^T] = variance I.

    Per channel psi is the 2-output system [1; beta H] (times N); its Gram matrix
    G = C P C^T + D D^T (P from the discrete Lyapunov equation) gives
    R = variance kron(G, I_channels), ordered [a (channels); beta H a (channels)] as in (26).
    With N = I and a strictly proper H (ZOH) this is variance I (App. C, (C.6)); a bilinear
    H has a direct feedthrough h_0, which adds beta h_0 variance off the diagonal.
    """
    if not (isinstance(H_discrete, StateSpace) and H_discrete.is_discrete):
        raise ValueError("H_discrete must be a discrete hardmount StateSpace (discretize H first)")
    if (H_discrete.n_outputs, H_discrete.n_inputs) != (1, 1):
        raise ValueError(f"H_discrete must be SISO (1x1), got {H_discrete.n_outputs}x{H_discrete.n_inputs}")
    if not (np.isfinite(variance) and variance >= 0):
        raise ValueError(f"variance must be >= 0, got {variance}")
    if int(n_channels) != n_channels or n_channels < 1:
        raise ValueError(f"n_channels must be a positive integer, got {n_channels}")
    H = H_discrete
    phi = StateSpace(H.A, H.B, np.vstack([np.zeros((1, H.n_states)), beta * H.C]),
                     np.vstack([[1.0], beta * H.D[0]]), H.dt, H.method)
    if noise_shaping is not None:
        if not (isinstance(noise_shaping, StateSpace) and noise_shaping.dt == H.dt):
            raise ValueError(f"noise_shaping must be a discrete SISO StateSpace with dt = {H.dt} like H")
        if (noise_shaping.n_outputs, noise_shaping.n_inputs) != (1, 1):
            raise ValueError(f"noise_shaping must be the scalar n(q) (1x1) of N = n(q) I, got "
                             f"{noise_shaping.n_outputs}x{noise_shaping.n_inputs}")
        phi = phi * noise_shaping
    if not phi.is_stable():
        raise ValueError("H and N must be stable for the regressor to have a finite variance")
    P = scipy.linalg.solve_discrete_lyapunov(phi.A, phi.B @ phi.B.T) if phi.n_states else np.zeros((0, 0))
    gram = phi.C @ P @ phi.C.T + phi.D @ phi.D.T
    return variance * np.kron(gram, np.eye(int(n_channels)))


def g1_mean(psi_n, *, n_act: int, filtered=None, eps: float | None = None) -> np.ndarray:
    """E[G1] (n_w, n_w), eq. (42), as a time average; n_w = n_act n_psi, w ordered as W row by row.

    - ``filtered`` None (P2hat = P2, N = n(q) I): G1(k) = Psi_N^T Psi_N, so
      E[G1] = kron(I_n_act, R) with R from :func:`regressor_correlation`.
    - ``filtered`` (n_act, n_w, n_samples): samples of X(k) = N P2hat^-1 P2 Psi~(k), the
      regressor matrix filtered by the plant mismatch (column (r, c) of X is column r of
      N P2hat^-1 P2 applied to psi~_c). Then
      E[G1]_{(r,c),j} = mean_k psi_N,c(k) X(k)_{r,j}: non-symmetric when P2hat != P2.
    - ``eps``: E[G1(k) / (eps + ||psi_N(k)||^2)], the mean step matrix of the normalized
      update (45) per unit mubar; its bound from :func:`step_size_bound` is then on mubar.
    """
    psi_n = _time_series("psi_n", psi_n)
    if int(n_act) != n_act or n_act < 1:
        raise ValueError(f"n_act must be a positive integer, got {n_act}")
    n_act = int(n_act)
    n_psi, n_samples = psi_n.shape
    weights = _sample_weights(psi_n, eps)
    if filtered is None:
        return np.kron(np.eye(n_act), (psi_n * weights) @ psi_n.T)
    X = np.asarray(filtered, dtype=float)
    want = (n_act, n_act * n_psi, n_samples)
    if X.shape != want:
        raise ValueError(f"filtered must have shape (n_act, n_w, n_samples) = {want}, got {X.shape}")
    return np.einsum("ck,rjk->rcj", psi_n * weights, X).reshape(n_act * n_psi, n_act * n_psi)


@dataclass(frozen=True, eq=False)
class StepSizeBound:
    """Stability in the mean of (41): |1 - mu lambda_i| < 1 for every eigenvalue lambda_i of E[G1].

    |1 - mu lambda|^2 < 1  <=>  mu (mu |lambda|^2 - 2 Re lambda) < 0, so for mu > 0 the
    recursion is stable exactly on 0 < mu < ``mu_max`` = min_i 2 Re(lambda_i)/|lambda_i|^2
    (0 if some Re(lambda_i) <= 0: no positive step converges). For symmetric E[G1]
    (P2hat = P2) this is 2/lambda_max. ``uniformity`` = lambda_min/lambda_max of |lambda|
    (1: uniform convergence speed, Sec. 5.3.2).
    """

    eigenvalues: np.ndarray
    mu_max: float
    uniformity: float

    def is_stable(self, mu: float) -> bool:
        """Directly: spectral radius of I - mu E[G1] below 1."""
        return bool(np.max(np.abs(1.0 - mu * self.eigenvalues)) < 1.0)

    def spectral_radius(self, mu: float) -> float:
        return float(np.max(np.abs(1.0 - mu * self.eigenvalues)))


def step_size_bound(g1) -> StepSizeBound:
    """The step-size bound for stability in the mean, from (41)-(44).

    ``g1`` is E[G1] (from :func:`g1_mean`, or R itself when P2hat = P2: kron(I, R) has
    R's eigenvalues) and the bound is on mu; or the normalized mean step matrix
    (``g1_mean(..., eps=eps)``) and the bound is on mubar of (45). The paper's (44),
    0 < mu(k) < 2/||N Psi~(k)||^2, is the per-sample version (:func:`instantaneous_step_bound`);
    for the normalized step the mean bound on mubar is at least 2 when P2hat = P2.
    Assumes slow adaptation (w(k) independent of Psi~(k)), as (41) does.
    """
    G = np.asarray(g1, dtype=float)
    if G.ndim != 2 or G.shape[0] != G.shape[1] or G.size == 0:
        raise ValueError(f"g1 must be a square matrix E[G1] (n_w, n_w), got shape {G.shape}")
    if not np.all(np.isfinite(G)):
        raise ValueError("g1 contains non-finite values")
    lam = np.linalg.eigvalsh(G).astype(complex) if np.allclose(G, G.T, rtol=0, atol=1e-12 * np.abs(G).max()) \
        else np.linalg.eigvals(G)
    mag = np.abs(lam)
    if np.any(lam.real <= 0):
        mu_max = 0.0
    else:
        mu_max = float(np.min(2.0 * lam.real / mag**2))
    uniformity = float(mag.min() / mag.max()) if mag.max() > 0 else 0.0
    return StepSizeBound(lam, mu_max, uniformity)


def instantaneous_step_bound(psi_n) -> np.ndarray:
    """2/||psi_N(k)||^2 per sample (n_samples,), eq. (44) (P2hat = P2; ||N Psi~(k)||_2 = ||psi_N(k)||)."""
    psi_n = _time_series("psi_n", psi_n)
    with np.errstate(divide="ignore"):
        return 2.0 / np.sum(psi_n**2, axis=0)


# -- bias, eq. (47) and (D.1) -------------------------------------------------------

def _variance(name: str, value: float) -> float:
    value = float(value)
    if not (np.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be a finite variance >= 0, got {value}")
    return value


def bias_prediction(sigma_a0_sq: float, sigma_n0_sq: float, eps0_term=0.0) -> float:
    """Average relative bias predicted by (47) (N = I, P2hat = P2, white a0, n0, beta of (46)).

    Per weight dw_i / w*_i = -(s + t_i / (sigma_a0^2 + sigma_n0^2)) with
    s = sigma_n0^2 / (sigma_a0^2 + sigma_n0^2) and t_i = E[Psi~^T H^-1 P2hat^-1 eps0]_i / w*_i.
    ``eps0_term`` is t (a scalar for all weights, or one value per weight, signed); the
    result is the mean of |s + t_i / (sigma_a0^2 + sigma_n0^2)|. With eps0_term = 0 it is
    s: 0.0099 for sigma_a0^2 = 1, sigma_n0^2 = 0.01 (Sec. 5.4).
    """
    sa, sn = _variance("sigma_a0_sq", sigma_a0_sq), _variance("sigma_n0_sq", sigma_n0_sq)
    total = sa + sn
    if total == 0:
        raise ValueError("sigma_a0_sq + sigma_n0_sq must be > 0: without any input the bias is undefined")
    t = np.asarray(eps0_term, dtype=float)
    if not np.all(np.isfinite(t)):
        raise ValueError("eps0_term contains non-finite values")
    return float(np.mean(np.abs(sn / total + t / total)))


def bias_prediction_from_regressor(R_a, R_n, w_ref, *, g3=None) -> np.ndarray:
    """E[dw(inf)] = E[G1]^-1 (E[G2] + E[G3]), (D.1), in matrix form; shape of ``w_ref``.

    For P2hat = P2, N = n(q) I and a0, n0 uncorrelated: with R_a = E[psi_N,a psi_N,a^T] and
    R_n = E[psi_N,n psi_N,n^T] the N-filtered regressors built from a0 alone and n0 alone
    (n_psi, n_psi), E[G1] = kron(I, R_a + R_n) and E[G2] = -kron(I, R_n) w*, so per row of W
        dW = -W* R_n (R_a + R_n)^-1 (+ the E[G3] part).
    With R_a = sigma_a0^2 I, R_n = sigma_n0^2 I this is the first term of (47); with a0 and n0
    of one spectrum it is -sigma_n0^2/(sigma_a0^2+sigma_n0^2) w* for any N and beta.
    ``g3`` (n_w,): E[G3] = -E[Psi_N^T H^-1 N P2hat^-1 eps0] if known (n1 does not contribute).
    """
    Ra, Rn = np.asarray(R_a, dtype=float), np.asarray(R_n, dtype=float)
    if Ra.ndim != 2 or Ra.shape[0] != Ra.shape[1] or Rn.shape != Ra.shape:
        raise ValueError(f"R_a and R_n must be square (n_psi, n_psi) of one shape, got {Ra.shape} and {Rn.shape}")
    w = np.asarray(w_ref, dtype=float)
    n_psi = Ra.shape[0]
    if w.size % n_psi:
        raise ValueError(f"w_ref must hold n_act x {n_psi} weights (W row by row), got {w.size}")
    W = w.reshape(-1, n_psi)
    Rt = Ra + Rn
    dW = -np.linalg.solve(Rt, Rn @ W.T).T  # R symmetric: (R_t^-1 R_n W^T)^T = W R_n R_t^-1
    if g3 is not None:
        g = np.asarray(g3, dtype=float)
        if g.size != w.size:
            raise ValueError(f"g3 must have {w.size} entries like w_ref, got {g.size}")
        dW = dW + np.linalg.solve(Rt, g.reshape(-1, n_psi).T).T
    return dW.reshape(w.shape)


# -- average relative bias (Fig. 9) and the w <-> W layout ------------------

def average_relative_bias(w, w_ref) -> float:
    """mean_i |w_i - w_ref_i| / |w_ref_i| over all weights (Fig. 9)."""
    w, ref = np.asarray(w, dtype=float), np.asarray(w_ref, dtype=float)
    if w.shape != ref.shape:
        raise ValueError(f"w and w_ref must have one shape, got {w.shape} and {ref.shape}")
    if w.size == 0:
        raise ValueError("w and w_ref are empty")
    if not (np.all(np.isfinite(w)) and np.all(np.isfinite(ref))):
        raise ValueError("w and w_ref must be finite")
    zero = np.argwhere(ref == 0)
    if zero.size:
        where = [tuple(int(i) for i in z) if ref.ndim > 1 else int(z[0]) for z in zero]
        raise ValueError(f"w_ref is exactly zero at indices {where}: the relative bias is undefined there")
    return float(np.mean(np.abs(w - ref) / np.abs(ref)))


def weights_from_w(w, n_act: int, n_reg: int) -> np.ndarray:
    """W (n_act, n_reg) from w stored row by row (w = [W(1,:)^T; ...; W(n_act,:)^T], eq. (26))."""
    w = np.asarray(w, dtype=float)
    if w.ndim != 1 or w.size != n_act * n_reg:
        raise ValueError(f"w must be a 1-D array of n_act * n_reg = {n_act * n_reg} weights, got shape {w.shape}")
    return w.reshape(n_act, n_reg).copy()


def w_from_weights(W) -> np.ndarray:
    """w (n_act n_reg,) from W (n_act, n_reg), row by row: the inverse of :func:`weights_from_w`."""
    W = np.asarray(W, dtype=float)
    if W.ndim != 2:
        raise ValueError(f"W must be a 2-D array (n_act, n_reg), got shape {W.shape}")
    return W.reshape(-1).copy()
