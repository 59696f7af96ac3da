"""Controllers of Sections 2.2 and 4: skyhook feedback, weak integrators, model-based feedforward.

Every controller is an LTI object with ``.freqresp(freq_hz)`` evaluated from its
formula and ``.ss()`` giving a continuous state-space realization; tests check
that the two agree.

Frequencies that a user passes are in Hz (``a_hz``, ``wi_hz``, ``lowpass_hz``); the
rad/s values the formulas use are read-only properties (``a``, ``wi``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .lti import StateSpace, Zpk, siso_bank
from .model import MechanicalModel

__all__ = [
    "SkyhookFeedback",
    "WeakIntegrator",
    "WienerFeedforward",
    "ApproximateFeedforward",
    "sensor_conditioning_filter",
    "noise_shaping_filter",
]


def _s(freq_hz) -> np.ndarray:
    return 2j * np.pi * np.atleast_1d(np.asarray(freq_hz, dtype=float))


TWO_PI = 2 * np.pi


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value}")
    return value


WI_HZ_PAPER = 1.0 / TWO_PI  # the paper's wi = 1 rad/s


@dataclass(frozen=True)
class SkyhookFeedback:
    """C_FB(s) = kv wi/(s + wi) R1^-1, eq. (5); acts on a1 (platform acceleration), u = -C_FB a1.

    ``kv`` in N s/m; ``wi_hz`` is the integrator's corner in Hz (default 1/(2 pi) Hz, the
    paper's wi = 1 rad/s); ``wi`` gives it in rad/s.
    """

    R1: np.ndarray
    kv: float = 2000.0
    wi_hz: float = WI_HZ_PAPER

    def __post_init__(self):
        _positive("kv", self.kv)
        _positive("wi_hz", self.wi_hz)
        R1 = np.atleast_2d(np.asarray(self.R1, dtype=float))
        if R1.shape[0] != R1.shape[1]:
            raise ValueError(f"R1 must be square, got shape {R1.shape}")
        object.__setattr__(self, "R1", R1)

    @property
    def wi(self) -> float:
        """The corner in rad/s, as eq. (5) writes it."""
        return TWO_PI * self.wi_hz

    def __repr__(self) -> str:
        return f"SkyhookFeedback(kv={self.kv:g}, wi_hz={self.wi_hz:.4g}, {self.R1.shape[0]} sensors)"

    @classmethod
    def for_model(cls, model: MechanicalModel, kv: float = 2000.0,
                  wi_hz: float = WI_HZ_PAPER) -> "SkyhookFeedback":
        return cls(model.R1, kv, wi_hz)

    @property
    def gain_matrix(self) -> np.ndarray:
        return np.linalg.inv(self.R1)

    def scalar(self) -> Zpk:
        """kv wi/(s + wi): the per-sensor weak integrator (acceleration -> velocity-like force)."""
        return Zpk([], [-self.wi], self.kv * self.wi)

    def freqresp(self, freq_hz) -> np.ndarray:
        return self.scalar().freqresp(freq_hz)[0, 0] * self.gain_matrix[:, :, None]

    def ss(self) -> StateSpace:
        return siso_bank(self.scalar().ss(), self.R1.shape[0]) * self.gain_matrix


@dataclass(frozen=True)
class WeakIntegrator:
    """L(a, n) = (a/(s + a))^n and H(a, n) = (1 - L)/s, eqs. (16)-(17).

    ``a_hz`` is the corner in Hz (the paper's a = 2 Hz is ``WeakIntegrator(2.0, n)``);
    ``a`` gives it in rad/s, the unit of the formulas.
    H = 1/(s + a) * sum_{k<n} (a/(s + a))^k, so both share one chain of n
    first-order lags and H(0) = n/a (eq. 22) holds without cancelling s = 0.
    """

    a_hz: float
    n: int

    def __post_init__(self):
        _positive("a_hz", self.a_hz)
        if isinstance(self.n, bool) or int(self.n) != self.n or self.n < 1:
            raise ValueError(f"n must be an integer >= 1, got {self.n!r}")
        object.__setattr__(self, "a_hz", float(self.a_hz))
        object.__setattr__(self, "n", int(self.n))

    @property
    def a(self) -> float:
        """The corner in rad/s."""
        return TWO_PI * self.a_hz

    @property
    def static_gain(self) -> float:
        """H(0) = n/a, eq. (22)."""
        return self.n / self.a

    def L(self, s) -> np.ndarray:
        return (self.a / (np.asarray(s) + self.a)) ** self.n

    def H(self, s) -> np.ndarray:
        s = np.asarray(s, dtype=complex)
        lag = self.a / (s + self.a)
        return sum(lag**k for k in range(self.n)) / (s + self.a)

    def H_inverse_poles(self) -> np.ndarray:
        """Zeros of H = poles of H^-1: s = a (exp(2 pi i k / n) - 1), k = 1..n-1 (all stable)."""
        upper = self.a * (np.exp(2j * np.pi * np.arange(1, (self.n + 1) // 2) / self.n) - 1)
        real = [-2.0 * self.a] if self.n % 2 == 0 else []
        return np.concatenate([upper, upper.conj(), real]).astype(complex)

    def H_zpk(self) -> Zpk:
        return Zpk(self.H_inverse_poles(), np.full(self.n, -self.a), 1.0)

    def H_inverse_zpk(self) -> Zpk:
        """H^-1 = (s + a)^n / prod(s - z_k): improper by one, so only usable in products."""
        return Zpk(np.full(self.n, -self.a), self.H_inverse_poles(), 1.0)

    def _chain(self) -> tuple[np.ndarray, np.ndarray]:
        A = -self.a * np.eye(self.n) + self.a * np.eye(self.n, k=-1)
        B = np.zeros((self.n, 1))
        B[0, 0] = 1.0
        return A, B

    def L_ss(self) -> StateSpace:
        A, B = self._chain()
        C = np.zeros((1, self.n))
        C[0, -1] = self.a
        return StateSpace(A, B, C, [[0.0]], name=f"L(a={self.a_hz:g} Hz, n={self.n})")

    def H_ss(self) -> StateSpace:
        A, B = self._chain()
        return StateSpace(A, B, np.ones((1, self.n)), [[0.0]], name=f"H(a={self.a_hz:g} Hz, n={self.n})")


@dataclass(frozen=True)
class WienerFeedforward:
    """C_FF,opt = -P2^-1 P1 = -(Dbar s + Kbar)/s^2, Dbar = B^-1 D0, Kbar = B^-1 K0, eqs. (12)-(14)."""

    Dbar: np.ndarray
    Kbar: np.ndarray

    @classmethod
    def for_model(cls, model: MechanicalModel) -> "WienerFeedforward":
        Binv = np.linalg.inv(model.B)
        return cls(Binv @ model.D0, Binv @ model.K0)

    def freqresp(self, freq_hz) -> np.ndarray:
        s = _s(freq_hz)
        return -(self.Dbar[:, :, None] * s + self.Kbar[:, :, None]) / s**2


@dataclass(frozen=True)
class ApproximateFeedforward:
    """C_FF,n = -H(a,n)^2 (Dbar s + Kbar), eq. (15), with Dbar, Kbar from eq. (14).

    ``rel_error`` scales both parameter matrices by (1 + rel_error): the parameter
    errors of Sec. 4.2.3 are rel_error = -0.01 and -0.1.
    """

    Dbar: np.ndarray
    Kbar: np.ndarray
    weak_integrator: WeakIntegrator
    rel_error: float = 0.0

    @classmethod
    def for_model(cls, model: MechanicalModel, a_hz: float, n: int, rel_error: float = 0.0):
        """Eq. (15) for ``model`` with the weak integrator H(a, n), corner ``a_hz`` in Hz."""
        w = WienerFeedforward.for_model(model)
        if not np.isfinite(rel_error) or rel_error <= -1:
            raise ValueError(f"rel_error must be a finite number > -1, got {rel_error}")
        return cls(w.Dbar, w.Kbar, WeakIntegrator(a_hz, n), float(rel_error))

    def __repr__(self) -> str:
        w = self.weak_integrator
        return (f"ApproximateFeedforward(n={w.n}, a_hz={w.a_hz:g}, rel_error={self.rel_error:g}, "
                f"{self.Dbar.shape[0]}x{self.Dbar.shape[1]})")

    @property
    def scale(self) -> float:
        return 1.0 + self.rel_error

    def static_gain(self) -> np.ndarray:
        """C_FF,n(0) = -(n/a)^2 Kbar, eq. (21)."""
        return -self.scale * self.weak_integrator.static_gain**2 * self.Kbar

    def residual_factor(self, freq_hz) -> np.ndarray:
        """1 - (1 + rel_error) (1 - L)^2: T = this x S_FB P1 when P1, P2 are the plant the
        parameters came from (eqs. 19-20). Written as -rel_error + (1 + rel_error) L (2 - L), so it
        keeps full relative precision where L is tiny and P1 + P2 C_FF would cancel."""
        L = self.weak_integrator.L(_s(freq_hz))
        return -self.rel_error + self.scale * L * (2 - L)

    def freqresp(self, freq_hz) -> np.ndarray:
        s = _s(freq_hz)
        H2 = self.weak_integrator.H(s) ** 2
        return -self.scale * H2 * (self.Dbar[:, :, None] * s + self.Kbar[:, :, None])

    def ss(self) -> StateSpace:
        H = self.weak_integrator.H_ss()
        H2 = H * H  # strictly proper, so s H^2 = C A x + C B u exactly
        n_in = self.Dbar.shape[1]
        bank = siso_bank(StateSpace(H2.A, H2.B, np.vstack([H2.C, H2.C @ H2.A]),
                                    np.vstack([H2.D, H2.C @ H2.B])), n_in)
        # bank outputs interleave [H^2 a0_j, s H^2 a0_j] per channel j
        mix = np.zeros((self.Dbar.shape[0], 2 * n_in))
        mix[:, 0::2] = -self.scale * self.Kbar
        mix[:, 1::2] = -self.scale * self.Dbar
        return mix * bank


def sensor_conditioning_filter(f_highpass: float = 0.1, f_lowpass: float = 3000.0,
                               zeta: float = 0.7) -> Zpk:
    """Second-order high-pass times second-order low-pass of the sensor conditioners, Sec. 4.2.2."""
    w1 = 2 * np.pi * _positive("f_highpass", f_highpass)
    w2 = 2 * np.pi * _positive("f_lowpass", f_lowpass)
    _positive("zeta", zeta)
    if w1 >= w2:
        raise ValueError(f"f_highpass ({f_highpass}) must be below f_lowpass ({f_lowpass})")

    def pair(w):
        return np.roots([1.0, 2 * zeta * w, w * w])

    return Zpk([0.0, 0.0], np.concatenate([pair(w1), pair(w2)]), w2 * w2)


LOWPASS_HZ_PAPER = 1000.0 / TWO_PI  # eq. (48)'s low-pass pole at 1000 rad/s


def noise_shaping_filter(a_hz: float, highpass_factor: float = 5.0, highpass_order: int = 5,
                         lowpass_hz: float = LOWPASS_HZ_PAPER, lowpass_order: int = 2) -> Zpk:
    """N(s) = (s/(s + 5a))^5 (1000/(s + 1000))^2, eq. (48) (scalar; N = this times I).

    ``a_hz``: the weak integrator's corner in Hz; ``lowpass_hz``: the low-pass pole in Hz
    (default 1000/(2 pi) Hz, the paper's 1000 rad/s).
    """
    a = TWO_PI * _positive("a_hz", a_hz)
    wh = _positive("highpass_factor", highpass_factor) * a
    wl = TWO_PI * _positive("lowpass_hz", lowpass_hz)
    for name, order in (("highpass_order", highpass_order), ("lowpass_order", lowpass_order)):
        if int(order) != order or order < 0:
            raise ValueError(f"{name} must be a non-negative integer, got {order}")
    return Zpk(np.zeros(highpass_order), np.concatenate([np.full(highpass_order, -wh),
                                                         np.full(lowpass_order, -wl)]),
               wl**lowpass_order)
