"""Every discrete filter of the self-tuning controller (Sec. 5), built from a model.

``design_self_tuning`` turns a nominal model (P2hat) and the tuning choices into the
coefficient arrays the Rust core runs (docs/kernel.md); ``discrete_plant`` does the
same for the plant that a simulation closes the loop around.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..controllers import SkyhookFeedback, WeakIntegrator, WienerFeedforward, noise_shaping_filter
from ..discrete import discretize_modal, modal_form, series_modal, sos_freqresp, sos_to_ss, zpk_to_sos
from ..error_filter import ErrorFilter, error_filter
from ..lti import DISCRETIZATION_METHODS, StateSpace, Zpk, siso_bank
from ..model import MechanicalModel
from ..plant import paths_ss
from .banks import bank_sections, derivative_banks

__all__ = ["SelfTuningDesign", "WeakIntegratorBasis", "design_self_tuning", "discrete_plant", "skyhook_sos",
           "weak_integrator_basis"]


class WeakIntegratorDesign:
    """What every design of the generalized FIR basis shares (needs the attributes ``fs``,
    ``h_sos``, ``n_sos``, ``fb_sos``, ``fb_gain``, ``n_ref``, ``n_sens``, ``n_act``)."""

    @property
    def dt(self) -> float:
        return 1.0 / self.fs

    @property
    def n_weights(self) -> int:
        return self.n_act * 2 * self.n_ref

    def h_freqresp(self, freq_hz) -> np.ndarray:
        return sos_freqresp(self.h_sos, freq_hz, self.dt)

    def n_freqresp(self, freq_hz) -> np.ndarray:
        return sos_freqresp(self.n_sos, freq_hz, self.dt)

    @property
    def spec(self):
        """The controller's whole specification, typed (hardmount.spec.ControllerSpec):
        every entry of kernel_arguments() under its basis and update."""
        from ..spec import ControllerSpec

        return ControllerSpec.from_entries(self.kernel_arguments())

    def feedback_freqresp(self, freq_hz) -> np.ndarray:
        """C_FB(e^jw), u_FB = C_FB a1; (n_act, n_sens, n_freq)."""
        f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
        if self.fb_gain is None:
            return np.zeros((self.n_act, self.n_sens, f.size), dtype=complex)
        scalar = sos_freqresp(self.fb_sos, f, self.dt) if self.fb_sos is not None else np.ones(f.size)
        return scalar * self.fb_gain[:, :, None]


@dataclass(frozen=True, eq=False)
class SelfTuningDesign(WeakIntegratorDesign):
    """The configured controller: coefficients (discrete), tuning and the model they came from."""

    model: MechanicalModel
    weak_integrator: WeakIntegrator
    noise_shaping: Zpk
    feedback: SkyhookFeedback | None
    fs: float
    method: str
    mu_bar: float
    eps: float
    h_sos: np.ndarray
    beta: float
    n_sos: np.ndarray
    error_filter: ErrorFilter  # discrete, mixing in modal form
    deriv_sos: tuple  # the error filter's banks (selftuning.banks): one for bilinear, psi, s psi, s^2 psi for zoh
    fb_sos: np.ndarray | None
    fb_gain: np.ndarray | None
    picked: str = ""  # why this design (hardmount.design says it)
    deriv_taps: np.ndarray | None = None  # bilinear: v, v', v'' from the one bank's differences

    update = "felms"  # the update algorithm, as GeneralDesign.update
    basis = "generalized_fir"

    def __repr__(self) -> str:
        w = self.weak_integrator
        fb = "skyhook" if self.feedback is not None else "no feedback"
        label = f" for {self.model.name!r}" if self.model.name else ""
        return (f"SelfTuningDesign{label}(n={w.n}, a_hz={w.a_hz:g}, fs={self.fs:g} Hz, {self.method}, "
                f"{self.n_act}x{2 * self.n_ref} weights, mu_bar={self.mu_bar:g}, {fb})")

    @property
    def n_ref(self) -> int:
        return self.model.n_floor

    @property
    def n_act(self) -> int:
        return self.model.n_actuators

    @property
    def n_sens(self) -> int:
        return self.model.n_platform

    def w_star(self, model: MechanicalModel | None = None) -> np.ndarray:
        """Model-based weights: W* = [-Dbar, -Kbar / beta] row by row (eqs. 25-27), of the
        design's model, or of ``model`` with this design's basis (beta depends on the basis
        alone, so this is the w* of ``model``'s own design with the same basis: what a sweep
        compares the tuned weights of each perturbed plant against)."""
        wiener = WienerFeedforward.for_model(self.model if model is None else model)
        return np.hstack([-wiener.Dbar, -wiener.Kbar / self.beta]).ravel()

    def weights_matrix(self, w) -> np.ndarray:
        return np.asarray(w, dtype=float).reshape(self.n_act, 2 * self.n_ref)

    def kernel_arguments(self) -> dict:
        """Keyword arguments of hardmount._core.SelfTuningController."""
        mix = self.error_filter.mixing
        return dict(
            n_ref=self.n_ref, n_sens=self.n_sens, n_act=self.n_act,
            h_sos=self.h_sos, beta=self.beta, n_sos=self.n_sos,
            deriv_sos=list(self.deriv_sos), deriv_taps=self.deriv_taps,
            mix_a=mix.A, mix_b=mix.B, mix_c=mix.C, mix_d=mix.D,
            fb_sos=self.fb_sos, fb_gain=self.fb_gain, mu_bar=self.mu_bar, eps=self.eps,
        )

    # -- frequency responses of the discrete filters (for w_opt and checks) --------------


class WeakIntegratorBasis(NamedTuple):
    """The generalized FIR basis's filters, discrete: H (16)-(17), beta (46) and N (48)."""

    weak_integrator: WeakIntegrator
    noise_shaping: Zpk
    h_sos: np.ndarray
    beta: float
    n_sos: np.ndarray


def check_tuning(fs: float, method: str, mu_bar: float, eps: float) -> None:
    """The sample rate, discretization method and normalized step (45) every design takes."""
    if method not in DISCRETIZATION_METHODS:
        raise ValueError(f"method must be one of {DISCRETIZATION_METHODS}, got {method!r}")
    if not (np.isfinite(fs) and fs > 0):
        raise ValueError(f"fs must be a positive sample rate in Hz, got {fs}")
    if not (0 < mu_bar < 2):
        raise ValueError(f"mu_bar must lie in (0, 2) (eq. 45), got {mu_bar}")
    if not (np.isfinite(eps) and eps > 0):
        raise ValueError(f"eps must be positive, got {eps}")


def weak_integrator_basis(a_hz: float, n: int, noise_shaping: Zpk | None, dt: float,
                          method: str) -> WeakIntegratorBasis:
    """H (16)-(17) and N (48, the default for ``a_hz`` when ``noise_shaping`` is None) as
    sections, and beta = 1 / ||H(q)||_2 (46), for any plant."""
    w = WeakIntegrator(a_hz, n)
    if w.a_hz >= 0.5 / dt:  # a corner the sampled H cannot have (bilinear would fold it below Nyquist)
        raise ValueError(f"a_hz = {w.a_hz:g} Hz must lie below the Nyquist frequency {0.5 / dt:g} Hz of fs = "
                         f"{1 / dt:g} Hz")
    N = noise_shaping if noise_shaping is not None else noise_shaping_filter(a_hz)
    h_sos = zpk_to_sos(w.H_zpk(), dt, method)
    beta = 1.0 / sos_to_ss(h_sos, dt, method).h2norm()  # eq. (46)
    return WeakIntegratorBasis(w, N, h_sos, beta, zpk_to_sos(N, dt, method))


def skyhook_sos(feedback: SkyhookFeedback, dt: float, method: str) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (5) as one first-order section per sensor channel, then the gain R1^-1."""
    return zpk_to_sos(feedback.scalar(), dt, method), feedback.gain_matrix


def design_self_tuning(model: MechanicalModel, *, a_hz: float = 2.0, n: int = 5,
                       fs: float = 6400.0, method: str = "bilinear",
                       noise_shaping: Zpk | None = None,
                       feedback: SkyhookFeedback | None | str = "skyhook",
                       mu_bar: float = 1e-3, eps: float = 1e-3, a: float | None = None,
                       banks: str = "three") -> SelfTuningDesign:
    """Discretize H (16)-(17), N (48), the error filter F (31) and the skyhook feedback (5).

    ``model`` is the nominal model P2hat comes from. ``a_hz`` is the weak integrator's
    corner in Hz (the paper's 2 Hz), ``fs`` the sample rate in Hz. ``feedback="skyhook"``
    builds eq. (5) with kv = 2000 N s/m, wi = 1 rad/s for the model's R1; pass a
    SkyhookFeedback to choose, or None. ``method`` ("bilinear" or "zoh") is used for every
    filter. ``a`` (rad/s) is the former name of the corner, kept for old callers.
    ``banks`` realizes the error filter's psi, s psi, s^2 psi: "three" cascades (the paper's
    form, exact at low frequency), or "one" cascade and its differences (bilinear only: a
    third of the banks' multiply-adds, with more rounding noise below a few Hz;
    hardmount.selftuning.banks says how much).
    """
    if a is not None:
        warnings.warn("design_self_tuning(a=...) in rad/s is deprecated: pass a_hz= in Hz "
                      f"(a_hz={a / (2 * np.pi):g} for a={a:g} rad/s)", DeprecationWarning, stacklevel=2)
        a_hz = a / (2 * np.pi)
    check_tuning(fs, method, mu_bar, eps)
    if isinstance(feedback, str):
        if feedback != "skyhook":
            raise ValueError(f"feedback must be 'skyhook', a SkyhookFeedback or None, got {feedback!r}")
        feedback = SkyhookFeedback.for_model(model)
    dt = 1.0 / fs
    basis = weak_integrator_basis(a_hz, n, noise_shaping, dt, method)
    w, N = basis.weak_integrator, basis.noise_shaping
    F = error_filter(model, w, N, feedback)
    mixing = discretize_modal(modal_form(F.mixing), dt, method)
    deriv_sos, deriv_taps = derivative_banks(F.psi, dt, method, banks=banks)
    F_d = ErrorFilter(F.psi, tuple(sos_to_ss(sos, dt, method) for sos in bank_sections(deriv_sos, deriv_taps)),
                      mixing, F.n_channels)
    fb_sos, fb_gain = skyhook_sos(feedback, dt, method) if feedback is not None else (None, None)
    return SelfTuningDesign(model, w, N, feedback, float(fs), method, float(mu_bar), float(eps),
                            basis.h_sos, basis.beta, basis.n_sos, F_d, deriv_sos, fb_sos, fb_gain,
                            deriv_taps=deriv_taps)


def discrete_plant(model: MechanicalModel, fs: float, method: str, sensor_filter: Zpk | None = None) -> StateSpace:
    """P1 and P2 (eq. 7) of ``model`` as one system [a0; u] -> a1 with shared states
    (hardmount.plant.paths_ss), real modal form, discretized; with ``sensor_filter`` the
    outputs are what the platform accelerometers report (kept block diagonal)."""
    P = modal_form(paths_ss(model))
    if sensor_filter is not None:
        P = series_modal(P, siso_bank(modal_form(sensor_filter.ss()), model.n_platform))
    return discretize_modal(P, 1.0 / fs, method)
