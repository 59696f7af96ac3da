"""Closed-loop frequency-domain analysis, eqs. (9)-(11) and (19)-(20).

    S_FB = (I + P2 C_FB)^-1                      (11)
    T    = S_FB (P1 + P2 C_FF)                   (10) transmissibility a0 -> a1
    T0   = S_FB P2 C_FF,  T1 = -S_FB P2 C_FB     (10) noise sensitivities to n0, n1

Systems are anything with ``.freqresp(freq_hz)`` returning (n_out, n_in, n_freq):
hardmount StateSpace, the controllers, or python-control systems.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "FrequencyResponse",
    "frequency_response",
    "sensitivity",
    "process_sensitivity",
    "transmissibility",
    "model_based_transmissibility",
    "noise_sensitivities",
    "log_frequencies",
]


def log_frequencies(f_min: float = 0.1, f_max: float = 3000.0, n: int = 400) -> np.ndarray:
    """Log-spaced frequencies in Hz (the paper's plots span 0.1-3000 Hz)."""
    if not (0 < f_min < f_max) or n < 2:
        raise ValueError(f"need 0 < f_min < f_max and n >= 2, got {f_min}, {f_max}, {n}")
    return np.logspace(np.log10(f_min), np.log10(f_max), int(n))


@dataclass(frozen=True, eq=False)
class FrequencyResponse:
    """A MIMO frequency response: ``response`` has shape (n_outputs, n_inputs, n_freq)."""

    freq_hz: np.ndarray
    response: np.ndarray
    name: str = ""

    def __post_init__(self):
        f = np.atleast_1d(np.asarray(self.freq_hz, dtype=float))
        r = np.asarray(self.response, dtype=complex)
        if r.ndim != 3 or r.shape[-1] != f.size:
            raise ValueError(f"response must have shape (n_outputs, n_inputs, {f.size}), got {r.shape}")
        object.__setattr__(self, "freq_hz", f)
        object.__setattr__(self, "response", r)

    def singular_values(self) -> np.ndarray:
        """Singular values per frequency, descending: shape (min(n_out, n_in), n_freq)."""
        return np.linalg.svd(np.moveaxis(self.response, -1, 0), compute_uv=False).T

    def max_singular_value_db(self) -> np.ndarray:
        """20 log10 of the largest singular value (how the paper draws Figs. 3, 5, 6)."""
        return 20 * np.log10(self.singular_values()[0])

    def magnitude_db(self) -> np.ndarray:
        return 20 * np.log10(np.abs(self.response))

    def __repr__(self) -> str:
        n_out, n_in, n_f = self.response.shape
        label = f" {self.name!r}" if self.name else ""
        span = f"{self.freq_hz[0]:.3g}-{self.freq_hz[-1]:.3g} Hz" if n_f else "no frequencies"
        return f"FrequencyResponse{label}({n_out}x{n_in}, {n_f} frequencies, {span})"

    def plot(self, ax=None, label: str | None = None, **kwargs):
        """Largest singular value in dB (Figs. 3, 5, 6). ``label`` names the curve (default:
        the response's name); ``title=``, ``ylim=``, ``legend=`` and matplotlib line keywords
        (``color=``, ``lw=``, ...) pass on. Returns (fig, ax)."""
        from .plots import plot_max_singular_value

        return plot_max_singular_value([self], ax=ax, label=label, **kwargs)


def frequency_response(sys, freq_hz) -> np.ndarray:
    """(n_out, n_in, n_freq) response of anything LTI-like at ``freq_hz``."""
    if hasattr(sys, "freqresp") and not hasattr(sys, "frequency_response"):
        return np.asarray(sys.freqresp(freq_hz))
    if hasattr(sys, "frequency_response"):  # python-control
        w = 2 * np.pi * np.asarray(freq_hz, dtype=float)
        resp = sys.frequency_response(w)
        return np.asarray(resp.complex).reshape(sys.noutputs, sys.ninputs, w.size)
    raise TypeError(f"{type(sys).__name__} has no frequency response")


def _mm(X, Y):
    return np.einsum("ijf,jkf->ikf", X, Y)


def _inv(X):
    return np.moveaxis(np.linalg.inv(np.moveaxis(X, -1, 0)), 0, -1)


def _eye_like(X):
    return np.broadcast_to(np.eye(X.shape[0])[:, :, None], X.shape).astype(complex)


def sensitivity(P2, C_FB, freq_hz) -> FrequencyResponse:
    """S_FB = (I + P2 C_FB)^-1, eq. (11)."""
    L = _mm(frequency_response(P2, freq_hz), frequency_response(C_FB, freq_hz))
    return FrequencyResponse(freq_hz, _inv(_eye_like(L) + L), "S_FB")


def process_sensitivity(P2, C_FB, freq_hz) -> FrequencyResponse:
    """(I + P2 C_FB)^-1 P2: the secondary path with feedback closed (footnote 2)."""
    S = sensitivity(P2, C_FB, freq_hz).response
    return FrequencyResponse(freq_hz, _mm(S, frequency_response(P2, freq_hz)), "S_FB P2")


def _loop_name(C_FB, C_FF) -> str:
    closed = [n for n, c in (("feedback", C_FB), ("feedforward", C_FF)) if c is not None]
    return "T, " + (" + ".join(closed) if closed else "passive")


def transmissibility(P1, P2, freq_hz, C_FB=None, C_FF=None, name: str | None = None) -> FrequencyResponse:
    """T = S_FB (P1 + P2 C_FF), eq. (10); T = P1 without control.

    ``name`` defaults to what is closed: "T, passive", "T, feedback", "T, feedback + feedforward".
    """
    name = _loop_name(C_FB, C_FF) if name is None else name
    T = frequency_response(P1, freq_hz)
    P2f = frequency_response(P2, freq_hz) if (C_FF is not None or C_FB is not None) else None
    if C_FF is not None:
        T = T + _mm(P2f, frequency_response(C_FF, freq_hz))
    if C_FB is not None:
        L = _mm(P2f, frequency_response(C_FB, freq_hz))
        T = np.linalg.solve(np.moveaxis(_eye_like(L) + L, -1, 0), np.moveaxis(T, -1, 0))
        T = np.moveaxis(T, 0, -1)
    return FrequencyResponse(freq_hz, T, name)


def model_based_transmissibility(P1, P2, feedforward, freq_hz, C_FB=None,
                                 name: str | None = None) -> FrequencyResponse:
    """T = (1 - (1 + e)(1 - L)^2) S_FB P1, eqs. (19)-(20), for the approximate feedforward (15)
    built from the same plant as P1, P2 (parameter error e = feedforward.rel_error).

    Equal to ``transmissibility(P1, P2, f, C_FB, feedforward)``, but without subtracting
    P2 C_FF from P1 in floating point: that form bottoms out near 1e-13 |P1|, which the
    n = 5 curve reaches above about 1 kHz.
    """
    name = _loop_name(C_FB, feedforward) if name is None else name
    T = transmissibility(P1, P2, freq_hz, C_FB=C_FB).response
    return FrequencyResponse(freq_hz, T * feedforward.residual_factor(freq_hz), name)


def noise_sensitivities(P2, C_FB, C_FF, freq_hz) -> tuple[FrequencyResponse, FrequencyResponse]:
    """T0 = S_FB P2 C_FF (input-sensor noise n0) and T1 = -S_FB P2 C_FB (n1), eq. (10)."""
    S = sensitivity(P2, C_FB, freq_hz).response
    SP2 = _mm(S, frequency_response(P2, freq_hz))
    T0 = _mm(SP2, frequency_response(C_FF, freq_hz))
    T1 = -_mm(SP2, frequency_response(C_FB, freq_hz))
    return FrequencyResponse(freq_hz, T0, "T0"), FrequencyResponse(freq_hz, T1, "T1")
