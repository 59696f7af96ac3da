"""Offline tuning from a recording: the closed-form generalized FIR estimate.

From a recording made with the feedforward off (feedback may be on), the filtered
error of zero weights is e0 = F a1 (eq. 31) and the filtered regressor is
phi = N psi(a0) (eq. 34). Switching the feedforward on with weights W adds
F S P2 H (W psi) = N (W psi) = W phi to e (P2hat = P2, N scalar), so the weights that
minimize sum_k |e0(k) + W phi(k)|^2 are the least-squares solution

    W = -(sum_k e0 phi^T) (sum_k phi phi^T)^-1,

the point the online update (34) converges to on the same data. All filtering runs in
the Rust core.

A design for a P2hat (hardmount.design of a plant file: a SelfTuningDesign without a model, the
generalized FIR or the tapped-delay basis) has the same structure, e = e0 + sum_ji W_ji
r_ji with every filter taken from the design: FeLMS r_ji = N psi_i on row j (as above);
FxLMS and mfxrls e0 = a1, r_ji = S[:, j] psi_i with S = P2cl Hout the design's
secondary-path sections; the hybrid e0 = N Hout^-1 Po^-1 a1, r_ji = Pi[:, j] N psi_i. The
weights solve the normal equations of sum_k |e0(k) + R(k) w|^2, the fixed point of the
updates on the same data (FeLMS's and the hybrid's of their filtered error).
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


def offline_weights(recording: Recording, design, *, skip_s: float = 1.0) -> OfflineEstimate:
    """Least-squares weights from ``recording`` (feedforward off); the first ``skip_s`` seconds
    are left out while the filters settle. ``design`` a SelfTuningDesign (of a model, or of a P2hat)
    with the generalized FIR basis."""
    if abs(recording.fs - design.fs) > 1e-9 * design.fs:
        raise ValueError(f"the recording is sampled at {recording.fs:g} Hz but the design at {design.fs:g} Hz")
    if recording.a0.shape[0] != design.n_ref or recording.a1.shape[0] != design.n_sens:
        raise ValueError(
            f"the recording has {recording.a0.shape[0]} floor and {recording.a1.shape[0]} platform channels; "
            f"the design expects {design.n_ref} and {design.n_sens}"
        )
    if design.model is None:  # a design of a P2hat
        return _general_weights(recording, design, skip_s)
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


def _regressor(design, a0: np.ndarray) -> np.ndarray:
    """psi of the design's basis from a0: [a0; beta H a0] (generalized FIR) or a0's last
    fir_taps samples, psi[r L + i] = a0_r(k - i) (tapped delay)."""
    if design.basis == "generalized_fir":
        h, _ = sosfilt(design.h_sos, a0)
        return np.vstack([a0, design.beta * np.asarray(h)])
    if design.basis == "tapped_delay":
        L = int(design.basis_entries["fir_taps"])
        psi = np.zeros((a0.shape[0] * L, a0.shape[1]))
        for r in range(a0.shape[0]):
            for i in range(L):
                psi[r * L + i, i:] = a0[r, :a0.shape[1] - i]
        return psi
    raise ValueError(f"offline weights take the generalized FIR or the tapped-delay basis; this design has "
                     f"basis={design.basis!r}: give basis='tapped_delay' or 'generalized_fir'")


def _general_weights(recording: Recording, design, skip_s: float) -> OfflineEstimate:
    """The least-squares weights of a design of a P2hat (module doc), normal equations over time."""
    a0, a1 = recording.a0, recording.a1
    psi = _regressor(design, a0)
    n_act, n_reg = design.n_act, psi.shape[0]
    if design.update in ("felms", "hybrid"):
        v = np.vstack(banks_filter(design.deriv_sos, design.deriv_taps, a1)) if design.deriv_sos is not None \
            else np.asarray(sosfilt(design.nh_sos, a1)[0])
        e0 = np.asarray(lsim_discrete(design.mixing, v)[0])
        phi = np.asarray(sosfilt(design.n_sos, psi)[0])
    else:
        e0, phi = np.asarray(a1, dtype=float), psi
    k0 = int(round(skip_s * design.fs))
    n = e0.shape[1] - k0
    n_w = n_act * n_reg
    if n < 10 * n_w:
        raise ValueError(f"the recording is too short: {e0.shape[1]} sample(s), need well over {k0 + 10 * n_w} "
                         f"({skip_s:g} s to settle, then 10 per weight)")
    G, g = np.zeros((n_w, n_w)), np.zeros(n_w)
    if design.update == "felms":  # r_ji = N psi_i on row j: one block per actuator
        P = phi[:, k0:]
        R = P @ P.T
        for j in range(n_act):
            G[j * n_reg:(j + 1) * n_reg, j * n_reg:(j + 1) * n_reg] = R
            g[j * n_reg:(j + 1) * n_reg] = P @ e0[j, k0:]
    else:
        for s_ in range(design.sec_sos.shape[0]):
            Rs = np.vstack([np.asarray(sosfilt(design.sec_sos[s_, j], phi)[0])[:, k0:] for j in range(n_act)])
            G += Rs @ Rs.T
            g += Rs @ e0[s_, k0:]
    cond = float(np.linalg.cond(G))
    if not np.isfinite(cond) or cond > 1e12:
        raise ValueError(f"the floor signals do not excite every regressor direction (condition number {cond:.3g}); "
                         "shake more floor axes or fewer channels")
    w = -np.linalg.solve(G, g)
    e_tail = e0[:, k0:]
    initial = float(np.mean(np.sum(e_tail ** 2, axis=0)))
    residual = initial + float(2 * w @ g + w @ G @ w) / n
    return OfflineEstimate(w, residual, initial, cond, n)
