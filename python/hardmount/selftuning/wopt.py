"""w_opt: the discrete optimum of the paper's loop, the minimizer of E[e^T e] (Sec. 5).

The paper's W* (``SelfTuningDesign.w_star``, eq. 33) is model based: the continuous
optimum the weak integrator is built to reach. What the sampled loop converges to is the
optimum of the FeLMS cost for the discrete filters that run: with the weights frozen the
loop is linear time-invariant, so for stationary white excitation (a0 variance
sigma_a0^2 per channel, input-sensor noise n0 and output-sensor noise n1 white with their
own variances, all uncorrelated)

    e = F S (P1 a0 + n1) + G W Psi (a0 + n0),   G = F S P2 H,   Psi = [I; beta H I]

with S = (I + P2 C_FB)^-1 and every factor the *discrete* filter that runs. That is the
causal Wiener optimum of the structure (selftuning.wiener, module doc) for the cost E = F
(cost="felms"), the closed-loop paths S P1 and S P2 and white densities; this module
builds those paths for a SelfTuningDesign on a MechanicalModel and hands them to
hardmount.wiener_weights, which assembles and solves the normal equations for any basis,
cost and density. With input-sensor noise, w_opt shrinks by s_a^2/(s_a^2 + s_n^2):
exactly the first term of the bias (47).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..discrete import modal_freqresp
from ..model import MechanicalModel
from .design import SelfTuningDesign, discrete_plant
from .wiener import wiener_weights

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


@lru_cache(maxsize=4)
def _design_response(design: SelfTuningDesign, n_freq: int):
    """What depends on the design alone (a sweep evaluates many plants against one design):
    the midpoint frequencies, the feedback C_FB and the kernel's arguments."""
    f = (np.arange(n_freq) + 0.5) / n_freq * (0.5 / design.dt)  # midpoint rule on (0, fs/2)
    C = np.moveaxis(design.feedback_freqresp(f), -1, 0)
    for a in (f, C):
        a.setflags(write=False)
    return f, C, design.kernel_arguments()


def optimal_weights(design: SelfTuningDesign, plant: MechanicalModel | None = None, *,
                    sigma_a0: float = 1.0, sigma_n0: float = 0.0, sigma_n1: float = 0.0,
                    n_freq: int = 2**15) -> OptimalWeights:
    """w_opt for ``design`` running on ``plant`` (default: the design's own model, P2hat = P2):
    hardmount.wiener_weights of the FeLMS cost on the loop closed by the design's feedback."""
    plant = plant or design.model
    p, nr = design.n_sens, design.n_ref
    f, C, kw = _design_response(design, int(n_freq))
    P = np.moveaxis(modal_freqresp(discrete_plant(plant, design.fs, design.method), f), -1, 0)
    S = np.linalg.inv(np.eye(p) + P[:, :, nr:] @ C)  # (I + P2 C_FB)^-1
    closed = np.moveaxis(S @ P, 0, -1)
    opt = wiener_weights(kw, P1=closed[:, :nr], S=closed[:, nr:], dt=design.dt, freq_hz=f, cost="felms",
                         Phi_a0=sigma_a0**2, Phi_n0=sigma_n0**2, Phi_n1=sigma_n1**2, Sn=np.moveaxis(S, 0, -1))
    return OptimalWeights(opt.w, opt.A, opt.b, opt.c, f.size)
