"""w_opt: the exact minimizer of E[e^T e] for the configured discrete system (Sec. 5).

With the weights frozen the loop is linear time-invariant, so for stationary white
excitation (a0 variance sigma_a0^2 per channel, input-sensor noise n0 and output-sensor
noise n1 white with their own variances, all uncorrelated)

    e = F S (P1 a0 + n1-terms) + G W Psi (a0 + n0),   G = F S P2 H,   Psi = [I; beta H I]

with S = (I + P2 C_FB)^-1 and every factor the *discrete* filter that runs. The cost is
quadratic in w:  J(w) = c + 2 b^T w + w^T A w, with frequency-domain integrals over
(0, pi/T) evaluated by the midpoint rule:

    A[ij, kl] = (s_a^2 + s_n^2) mean Re[(G^H G)_ik (conj(Psi) Psi^T)_jl]
    b[ij]     =  s_a^2          mean Re[(G^H E0 Psi^H)_ij],   E0 = F S P1

so w_opt = -A^-1 b. With input-sensor noise, w_opt shrinks by s_a^2/(s_a^2 + s_n^2):
exactly the first term of the bias (47).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..discrete import modal_freqresp, sos_freqresp
from ..model import MechanicalModel
from .banks import banks_freqresp
from .design import SelfTuningDesign, discrete_plant

__all__ = ["OptimalWeights", "optimal_weights"]


@dataclass(frozen=True, eq=False)
class OptimalWeights:
    w_opt: np.ndarray
    A: np.ndarray
    b: np.ndarray
    c: float
    n_freq: int

    def cost(self, w) -> float:
        """Predicted E[e^T e] per sample for frozen weights w."""
        w = np.asarray(w, dtype=float)
        return float(self.c + 2 * self.b @ w + w @ self.A @ w)

    @property
    def cost_min(self) -> float:
        return self.cost(self.w_opt)

    def __repr__(self) -> str:
        return (f"OptimalWeights({self.w_opt.size} weights, predicted J(w_opt) {self.cost_min:.4g}, "
                f"J(0) {self.c:.4g}, {self.n_freq} frequencies)")


def _mm(X, Y):
    return np.matmul(X, Y)


@lru_cache(maxsize=4)
def _design_response(design: SelfTuningDesign, n_freq: int):
    """What depends on the design alone (a sweep evaluates many plants against one design):
    the midpoint frequencies, the feedback C, the error filter F, H, Psi and conj(Psi) Psi^T."""
    dt, p, nr = design.dt, design.n_sens, design.n_ref
    f = (np.arange(n_freq) + 0.5) / n_freq * (0.5 / dt)  # midpoint rule on (0, fs/2)
    C = np.moveaxis(design.feedback_freqresp(f), -1, 0)
    mix = np.moveaxis(modal_freqresp(design.error_filter.mixing, f), -1, 0)
    derivs = banks_freqresp(design.deriv_sos, design.deriv_taps, f, dt)
    F = sum(mix[:, :, k * p:(k + 1) * p] * d[:, None, None] for k, d in enumerate(derivs))
    H = design.h_freqresp(f)
    eye = np.eye(nr)
    Psi = np.concatenate([np.broadcast_to(eye, (n_freq, nr, nr)), design.beta * H[:, None, None] * eye], axis=1)
    Pm = _mm(np.conj(Psi), np.swapaxes(Psi, 1, 2))  # conj(Psi) Psi^T
    for a in (f, C, F, H, Psi, Pm):
        a.setflags(write=False)
    return f, C, F, H, Psi, Pm


def optimal_weights(design: SelfTuningDesign, plant: MechanicalModel | None = None, *,
                    sigma_a0: float = 1.0, sigma_n0: float = 0.0, sigma_n1: float = 0.0,
                    n_freq: int = 2**15) -> OptimalWeights:
    """w_opt for ``design`` running on ``plant`` (default: the design's own model, P2hat = P2)."""
    plant = plant or design.model
    p, nr = design.n_sens, design.n_ref
    f, C, F, H, Psi, Pm = _design_response(design, int(n_freq))
    P = np.moveaxis(modal_freqresp(discrete_plant(plant, design.fs, design.method), f), -1, 0)
    P1, P2 = P[:, :, :nr], P[:, :, nr:]
    S = np.linalg.inv(np.eye(p) + _mm(P2, C))
    FS = _mm(F, S)
    G = _mm(FS, P2) * H[:, None, None]
    E0 = _mm(FS, P1)
    sa2, sn2, s12 = sigma_a0**2, sigma_n0**2, sigma_n1**2
    Q = _mm(np.conj(np.swapaxes(G, 1, 2)), G)  # G^H G
    n_act, nq = G.shape[2], 2 * nr
    # sum over f of Q[f, i, k] Pm[f, j, l]: one matrix product over f, then axes (i, j, k, l)
    QP = (Q.reshape(n_freq, -1).T @ Pm.reshape(n_freq, -1)).real.reshape(n_act, n_act, nq, nq)
    A = (sa2 + sn2) * QP.transpose(0, 2, 1, 3).reshape(n_act * nq, n_act * nq) / n_freq
    Bm = _mm(_mm(np.conj(np.swapaxes(G, 1, 2)), E0), np.conj(np.swapaxes(Psi, 1, 2)))
    b = sa2 * Bm.real.mean(axis=0).ravel()
    c = sa2 * float(np.mean(np.sum(np.abs(E0) ** 2, axis=(1, 2))))
    if s12:
        c += s12 * float(np.mean(np.sum(np.abs(FS) ** 2, axis=(1, 2))))
    A = 0.5 * (A + A.T)
    w_opt = -np.linalg.solve(A, b)
    return OptimalWeights(w_opt, A, b, c, n_freq)
