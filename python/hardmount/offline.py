"""Offline tuning from a recording: the closed-form generalized FIR estimate.

From a recording made with the feedforward off (feedback may be on), the filtered
error of zero weights is e0 = F a1 (eq. 31) and the filtered regressor is
phi = N psi(a0) (eq. 34). Switching the feedforward on with weights W adds
F S P2 H (W psi) = N (W psi) = W phi to e (P2hat = P2, N scalar), so the weights that
minimize sum_k |e0(k) + W phi(k)|^2 are the least-squares solution

    W = -(sum_k e0 phi^T) (sum_k phi phi^T)^-1,

the point the online update (34) converges to on the same data. All filtering runs in
the Rust core.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .filtering import lsim_discrete, sosfilt
from .recording import Recording
from .selftuning.banks import banks_filter
from .selftuning.design import SelfTuningDesign

__all__ = ["OfflineEstimate", "offline_weights", "filtered_signals"]


@dataclass(frozen=True, eq=False)
class OfflineEstimate:
    w: np.ndarray
    residual_cost: float   # mean e^T e with the estimated weights (predicted)
    initial_cost: float    # mean e0^T e0 (feedforward off)
    condition: float       # of sum phi phi^T
    n_samples: int


def filtered_signals(design: SelfTuningDesign, a0: np.ndarray, a1: np.ndarray):
    """(phi, e0): the N-filtered regressor (2 n_ref, N) and the filtered error (n_act, N)."""
    h, _ = sosfilt(design.h_sos, a0)
    psi = np.vstack([a0, design.beta * h])
    phi, _ = sosfilt(design.n_sos, psi)
    v = np.vstack(banks_filter(design.deriv_sos, design.deriv_taps, a1))
    e0, _ = lsim_discrete(design.error_filter.mixing, v)
    return np.asarray(phi), np.asarray(e0)


def offline_weights(recording: Recording, design: SelfTuningDesign, *, skip_s: float = 1.0) -> OfflineEstimate:
    """Least-squares weights from ``recording`` (feedforward off); the first ``skip_s`` seconds
    are left out while the filters settle."""
    if abs(recording.fs - design.fs) > 1e-9 * design.fs:
        raise ValueError(f"the recording is sampled at {recording.fs:g} Hz but the design at {design.fs:g} Hz")
    if recording.a0.shape[0] != design.n_ref or recording.a1.shape[0] != design.n_sens:
        raise ValueError(
            f"the recording has {recording.a0.shape[0]} floor and {recording.a1.shape[0]} platform channels; "
            f"the design expects {design.n_ref} and {design.n_sens}"
        )
    phi, e0 = filtered_signals(design, recording.a0, recording.a1)
    k0 = int(round(skip_s * design.fs))
    if phi.shape[1] - k0 < 10 * phi.shape[0]:
        raise ValueError(f"the recording is too short: {phi.shape[1]} sample(s), need well over "
                         f"{k0 + 10 * phi.shape[0]} ({skip_s:g} s to settle, then 10 per regressor)")
    phi, e0 = phi[:, k0:], e0[:, k0:]
    R = phi @ phi.T
    cond = float(np.linalg.cond(R))
    if not np.isfinite(cond) or cond > 1e12:
        raise ValueError(
            f"the floor signals do not excite every regressor direction (condition number {cond:.3g}); "
            "shake more floor axes or fewer channels"
        )
    W = -np.linalg.solve(R, phi @ e0.T).T
    n = phi.shape[1]
    e = e0 + W @ phi
    return OfflineEstimate(W.ravel(), float(np.mean(np.sum(e**2, axis=0))),
                           float(np.mean(np.sum(e0**2, axis=0))), cond, n)
