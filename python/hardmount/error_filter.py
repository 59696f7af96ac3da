"""The error filter of the self-tuning controller, eq. (31) with footnote 2:

    F = H^-1 N (P2hat^-1 + C_FB),   e(k) = F(q) a1(k)

P2hat^-1 = B^-1 G^-1 / s^2 has a double pole at s = 0 that must cancel against
zeros of N. Instead of inverting a realization of P2hat (which leaves poles near
s = 0 that drift), s^2 is cancelled symbolically: with the scalar
psi = H^-1 N / s^2 (strictly proper, relative degree >= 3)

    F a1 = B^-1 G^-1 (psi a1) + C_FB (s^2 psi a1)

and G^-1 acting on v = psi a1 needs only v, v', v'' (outputs C x, C A x, C A^2 x
of psi's realization) and the clamped internal mechanics
    M22 y'' + D22 y' + K22 y = -(M21 v'' + D21 v' + K21 v),
    f = M11 v'' + D11 v' + K11 v + M12 y'' + D12 y' + K12 y.
No pole of F lies at s = 0.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .controllers import SkyhookFeedback, WeakIntegrator, noise_shaping_filter
from .lti import StateSpace, Zpk, siso_bank
from .plant_forms import as_state_space
from .model import MechanicalModel

__all__ = ["ErrorFilter", "error_filter", "error_filter_scalar", "RemarkOneError"]


class RemarkOneError(ValueError):
    """The plant is outside what the filtered-error update can invert stably (Remark 1)."""


def error_filter_scalar(weak_integrator: WeakIntegrator, noise_shaping: Zpk) -> Zpk:
    """psi = H^-1 N / s^2 as zeros, poles and gain (the s^2 cancelled exactly)."""
    if noise_shaping.zeros_at_origin() < 2:
        raise ValueError(
            "the noise shaping filter N must have at least two zeros at s = 0 to cancel the double "
            f"zero of P2 at s = 0 (eq. 48 has five); this N has {noise_shaping.zeros_at_origin()}"
        )
    psi = (weak_integrator.H_inverse_zpk() * noise_shaping).divide_by_s(2)
    if psi.relative_degree < 3:
        raise ValueError(
            "H^-1 N P2hat^-1 must be strictly proper (Remark 1): N needs a relative degree of at least 2 "
            f"(eq. 48 has two low-pass poles); this N has relative degree {noise_shaping.relative_degree}"
        )
    return psi


def _clamped_mechanics(model: MechanicalModel) -> StateSpace:
    """G^-1 as a system from [v; v'; v''] (3p inputs) to the force f = G^-1 v (p outputs)."""
    p = model.n_platform
    M, D, K = model.M, model.D, model.K
    if model.n_internal == 0:
        return StateSpace(np.zeros((0, 0)), np.zeros((0, 3 * p)), np.zeros((p, 0)),
                          np.hstack([K, D, M]))
    ni = model.n_internal
    M22inv = np.linalg.inv(M[p:, p:])
    X = M[:p, p:] @ M22inv  # M12 M22^-1 eliminates y'' from f
    A = np.block([[np.zeros((ni, ni)), np.eye(ni)],
                  [-M22inv @ K[p:, p:], -M22inv @ D[p:, p:]]])
    B = np.vstack([np.zeros((ni, 3 * p)),
                   -M22inv @ np.hstack([K[p:, :p], D[p:, :p], M[p:, :p]])])
    C = np.hstack([K[:p, p:] - X @ K[p:, p:], D[:p, p:] - X @ D[p:, p:]])
    Dm = np.hstack([K[:p, :p] - X @ K[p:, :p], D[:p, :p] - X @ D[p:, :p], M[:p, :p] - X @ M[p:, :p]])
    return StateSpace(A, B, C, Dm)


@dataclass(frozen=True, eq=False)
class ErrorFilter:
    """F = W(s) [psi; s psi; s^2 psi] (x) I, kept in this structured form.

    ``derivative_filters`` are SISO realizations of psi, s psi and s^2 psi, each
    applied to every platform channel; ``mixing`` (W) maps [v; v'; v''] (3p) to e
    (the clamped mechanics times B^-1, plus C_FB on v''). Frequency responses are
    evaluated block by block: a dense solve on the assembled realization (``ss()``)
    loses relative accuracy at low frequency where psi's states span many decades.
    """

    psi: Zpk
    derivative_filters: tuple
    mixing: StateSpace
    n_channels: int

    @property
    def dt(self) -> float:
        return self.mixing.dt

    @property
    def method(self) -> str | None:
        return self.mixing.method

    @property
    def n_states(self) -> int:
        return self.n_channels * sum(q.n_states for q in self.derivative_filters) + self.mixing.n_states

    def __repr__(self) -> str:
        kind = "continuous" if self.dt == 0 else f"discrete dt={self.dt:g} ({self.method})"
        return (f"ErrorFilter(channels={self.n_channels}, outputs={self.mixing.n_outputs}, "
                f"states={self.n_states}, {kind})")

    def _derivatives_response(self, freq_hz) -> np.ndarray:
        if self.dt == 0:
            s = 2j * np.pi * np.atleast_1d(np.asarray(freq_hz, dtype=float))
            scalars = [self.psi.evaluate(s) * s**k for k in range(3)]
        else:
            scalars = [q.freqresp(freq_hz)[0, 0] for q in self.derivative_filters]
        eye = np.eye(self.n_channels)[:, :, None]
        return np.concatenate([g[None, None, :] * eye for g in scalars], axis=0)

    def freqresp(self, freq_hz) -> np.ndarray:
        return np.einsum("ijf,jkf->ikf", self.mixing.freqresp(freq_hz), self._derivatives_response(freq_hz))

    def derivatives_ss(self) -> StateSpace:
        """a1 (p) -> [v; v'; v''] (3p) as one block-diagonal realization."""
        parts = self.derivative_filters
        one = StateSpace(
            scipy.linalg.block_diag(*(q.A for q in parts)), np.vstack([q.B for q in parts]),
            scipy.linalg.block_diag(*(q.C for q in parts)), np.vstack([q.D for q in parts]),
            self.dt, self.method,
        )
        p = self.n_channels
        order = np.arange(3 * p).reshape(p, 3).T.ravel()  # [v_0, v'_0, v''_0, v_1, ...] -> [v; v'; v'']
        return np.eye(3 * p)[order] * siso_bank(one, p)

    def ss(self) -> StateSpace:
        """The assembled realization a1 -> e (dense; for interop and small systems)."""
        F = self.mixing * self.derivatives_ss()
        return StateSpace(F.A, F.B, F.C, F.D, F.dt, F.method, name="F")

    def poles(self) -> np.ndarray:
        return np.concatenate([q.poles() for q in self.derivative_filters] + [self.mixing.poles()])

    def is_stable(self) -> bool:
        return all(q.is_stable() for q in self.derivative_filters) and self.mixing.is_stable()

    def apply(self, a1) -> np.ndarray:
        """Filter a recording a1 (p, n_samples) from rest: e = F(q) a1, in the Rust core."""
        from .filtering import lsim_discrete

        if self.dt == 0:
            raise ValueError("apply needs a discrete error filter: call .discretize(dt, method) first")
        a1 = np.asarray(a1, dtype=float)
        if a1.ndim != 2 or a1.shape[0] != self.n_channels:
            raise ValueError(f"a1 must have shape (n_channels, n_samples) = ({self.n_channels}, N), got {a1.shape}")
        v = [lsim_discrete(q, a1[j:j + 1])[0][0] for q in self.derivative_filters for j in range(self.n_channels)]
        return lsim_discrete(self.mixing, np.vstack(v))[0]

    def discretize(self, dt: float, method: str = "zoh") -> "ErrorFilter":
        """Each block discretized with ``method``. With "bilinear" this equals discretizing F
        as a whole (the bilinear map preserves products); with "zoh" the blocks are held
        separately, which differs from a ZOH of the assembled F by O(dt)."""
        return ErrorFilter(self.psi, tuple(q.discretize(dt, method) for q in self.derivative_filters),
                           self.mixing.discretize(dt, method), self.n_channels)


def error_filter(model: MechanicalModel, weak_integrator: WeakIntegrator,
                 noise_shaping: Zpk | None = None,
                 feedback: SkyhookFeedback | StateSpace | None = None) -> ErrorFilter:
    """Continuous-time F = H^-1 N (P2hat^-1 + C_FB) for P2hat from ``model`` (eq. 31, footnote 2).

    ``noise_shaping`` defaults to eq. (48) for the weak integrator's a. ``feedback``
    is the C_FB closed around the plant (None: open loop). Discretize the result
    with ``.discretize(dt, method)``.
    """
    if not isinstance(model, MechanicalModel):
        raise TypeError(
            "error_filter needs P2hat as a MechanicalModel (M, D, K, B), whose s^2 can be cancelled "
            f"exactly; got {type(model).__name__}. Fit a mechanical model to an identified plant first."
        )
    if noise_shaping is None:
        noise_shaping = noise_shaping_filter(weak_integrator.a_hz)
    psi = error_filter_scalar(weak_integrator, noise_shaping)
    # v, v', v'' from three strictly proper cascades psi, s psi, s^2 psi. Taking C A x and
    # C A^2 x of one cascade instead cancels catastrophically at low frequency.
    derivative_filters = tuple((psi * Zpk(np.zeros(k), [], 1.0)).ss() for k in range(3))
    p = model.n_platform
    W = np.linalg.inv(model.B) * _clamped_mechanics(model)
    if feedback is not None:
        C_FB = feedback.ss() if isinstance(feedback, SkyhookFeedback) else as_state_space(feedback)
        if (C_FB.n_inputs, C_FB.n_outputs) != (p, model.n_actuators):
            raise ValueError(
                f"feedback must map {p} platform accelerations to {model.n_actuators} actuator forces, "
                f"got {C_FB.n_outputs}x{C_FB.n_inputs}"
            )
        W = W + C_FB * np.hstack([np.zeros((p, 2 * p)), np.eye(p)])  # C_FB acts on v'' = s^2 psi a1
    F = ErrorFilter(psi, derivative_filters, W, p)
    poles = F.poles()
    unstable = poles[poles.real >= 0]
    if unstable.size:
        raise RemarkOneError(
            "H^-1 N P2hat^-1 is unstable: P2hat has zeros at "
            f"{np.round(unstable, 6)} (undamped or non-minimum-phase clamped internal modes). "
            "Plain inversion (FeLMS) needs a minimum-phase P2hat (Remark 1); add damping to the internal "
            "modes of the model, or use Fx-Fe-LMS / hybrid FeLMS, which are not implemented here."
        )
    return F
