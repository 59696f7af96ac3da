"""Every discrete filter of the self-tuning controller (Sec. 5), built from a model.

``SelfTuningDesign`` is the one design type: the discrete filters the Rust core runs
(docs/kernel.md) and where they came from, a MechanicalModel or a P2hat
(selftuning/general.py). ``design_self_tuning`` builds it from a nominal model (P2hat) and
the tuning choices; ``discrete_plant`` discretizes the plant that a simulation closes the
loop around.
"""
from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.linalg

from .. import _core
from ..controllers import SkyhookFeedback, WeakIntegrator, WienerFeedforward, noise_shaping_filter
from ..discrete import discretize_modal, series_modal, sos_freqresp, sos_to_ss, zpk_to_sos
from ..plant_forms import to_modal as modal_form
from ..error_filter import ErrorFilter, error_filter
from ..lti import DISCRETIZATION_METHODS, StateSpace, Zpk, siso_bank
from ..model import MechanicalModel
from ..plant import paths_ss
from .banks import bank_sections, banks_freqresp, derivative_banks
from .inner_outer import InnerOuter

__all__ = ["SelfTuningDesign", "WeakIntegratorBasis", "design_self_tuning", "discrete_plant", "skyhook_sos",
           "weak_integrator_basis"]


@dataclass(frozen=True, eq=False, kw_only=True)
class SelfTuningDesign:
    """A configured self-tuning controller: its specification (the discrete filters the core
    runs, ``spec``) and where it came from.

    Every design has this type, whatever its plant, basis and update: design_self_tuning
    (the paper's, from a MechanicalModel: ``model``, ``feedback``, ``error_filter`` say how
    it was built) and design_general (any P2hat: ``p2hat``, ``factors``), both through
    hardmount.design, which says in ``picked`` why. What depends on the provenance is the
    design's own: ``w_star()`` (the model-based weights, None without a model),
    ``checked`` (whether its design-time checks are made: a P2hat's when designed, a
    model's by check_design), ``kernel_arguments()``; the per-P2hat frequency responses
    (``p2cl_freqresp``, ``check_frequency``, ...) need ``p2hat``.
    """

    fs: float
    method: str
    mu_bar: float
    eps: float
    n_ref: int
    n_sens: int
    n_act: int
    update: str = "felms"
    basis: str = "generalized_fir"
    basis_entries: dict | None = None  # the basis's kernel entries (fir_taps, ...) other than h_sos, beta
    weak_integrator: WeakIntegrator | None = None  # generalized_fir's H; None for the other bases
    noise_shaping: Zpk | None = None  # None: N = 1 (a basis other than generalized_fir)
    h_sos: np.ndarray | None = None  # generalized_fir: H; None for the other bases
    beta: float | None = None
    n_sos: np.ndarray | None = None
    fb_sos: np.ndarray | None = None
    fb_gain: np.ndarray | None = None
    deriv_sos: tuple | None = None  # the error filter's banks (selftuning.banks): psi, s psi, s^2 psi, or one
    deriv_taps: np.ndarray | None = None  # with one bank (bilinear): the outputs from its differences
    nh_sos: np.ndarray | None = None  # felms, hybrid of a P2hat: N Hout^-1, the one bank
    mixing: StateSpace | None = None  # felms: P2cl^-1 (or its Laurent form), hybrid: Po^-1, in real modal form
    sec_sos: np.ndarray | None = None  # fxlms, mfxrls: P2cl Hout, hybrid: Pi; (n_sens, n_act, n_sections, 6)
    rls_forgetting: float | None = None  # mfxrls: lambda
    rls_p0: float | None = None  # mfxrls: P(0) = rls_p0 I
    # -- provenance ------------------------------------------------------------------------
    model: MechanicalModel | None = None  # the model P2hat came from (design_self_tuning)
    feedback: SkyhookFeedback | None = None  # the model's skyhook (eq. 5), continuous
    error_filter: ErrorFilter | None = None  # the model's error filter F (31), discrete, mixing in modal form
    p2hat: StateSpace | None = None  # design_general: the discrete P2hat, dt = 1 / fs
    factors: InnerOuter | None = None  # hybrid: P2cl = Po Pi
    picked: str = ""  # why this design (hardmount.design says it)
    a1_wiener_db: float | None = None  # hardmount.design with disturbance=: the a1 optimum of this structure

    def __repr__(self) -> str:
        w = self.weak_integrator
        if self.model is not None:
            fb = "skyhook" if self.feedback is not None else "no feedback"
            label = f" for {self.model.name!r}" if self.model.name else ""
            return (f"SelfTuningDesign{label}(n={w.n}, a_hz={w.a_hz:g}, fs={self.fs:g} Hz, {self.method}, "
                    f"{self.n_act}x{2 * self.n_ref} weights, mu_bar={self.mu_bar:g}, {fb})")
        fb = "feedback" if self.fb_gain is not None else "no feedback"
        b = f"n={w.n}, a_hz={w.a_hz:g}" if self.basis == "generalized_fir" else \
            ", ".join(f"{k}={np.asarray(v).tolist()}" for k, v in self.basis_entries.items())
        return (f"SelfTuningDesign({self.update}, {self.basis} {b}, {self.n_sens}x{self.n_act} P2hat, "
                f"n_ref={self.n_ref}, {self.n_weights} weights, fs={self.fs:g} Hz, {self.method}, "
                f"mu_bar={self.mu_bar:g}, {fb})")

    @property
    def dt(self) -> float:
        return 1.0 / self.fs

    @functools.cached_property
    def n_regressor(self) -> int:
        """The core's regressor length for this basis: that of a controller of the basis
        alone (one sensor and actuator, FxLMS through a unit secondary path), built once."""
        probe = _core.SelfTuningController(**{**self._basis_kw(), "n_sens": 1, "n_act": 1, "update": "fxlms",
                                              "sec_sos": _UNIT_SECTION[None, None, None], "mu_bar": 0.5,
                                              "eps": 1.0})
        return int(probe.n_regressor)

    @property
    def n_weights(self) -> int:
        return self.n_act * self.n_regressor

    @property
    def spec(self):
        """The controller's whole specification, typed (hardmount.spec.ControllerSpec):
        every entry of kernel_arguments() under its basis and update."""
        from ..spec import ControllerSpec

        return ControllerSpec.from_entries(self.kernel_arguments())

    def _basis_kw(self) -> dict:
        kw = dict(n_ref=self.n_ref, basis=self.basis)
        if self.basis == "generalized_fir":
            kw.update(h_sos=self.h_sos, beta=self.beta)
        else:
            kw.update(self.basis_entries)
        return kw

    def kernel_arguments(self) -> dict:
        """Keyword arguments of hardmount._core.SelfTuningController. A design of a model
        leaves basis and update to the core's defaults (the paper's), as its files always
        have; a design of a P2hat names them."""
        kw = dict(n_sens=self.n_sens, n_act=self.n_act, **self._basis_kw(), update=self.update,
                  fb_sos=self.fb_sos, fb_gain=self.fb_gain, mu_bar=self.mu_bar, eps=self.eps)
        if self.model is not None:
            del kw["basis"], kw["update"]
        if self.update in ("felms", "hybrid"):
            m = self.error_filter.mixing if self.error_filter is not None else self.mixing
            banks = list(self.deriv_sos) if self.deriv_sos is not None else [self.nh_sos]
            kw.update(n_sos=self.n_sos, deriv_sos=banks, mix_a=m.A, mix_b=m.B, mix_c=m.C, mix_d=m.D)
            if self.deriv_taps is not None or self.model is not None:
                kw.update(deriv_taps=self.deriv_taps)
        if self.update in ("fxlms", "hybrid", "mfxrls"):
            kw.update(sec_sos=self.sec_sos)
        if self.update == "mfxrls":
            kw.update(rls_forgetting=self.rls_forgetting, rls_p0=self.rls_p0)
        return kw

    def w_star(self, model: MechanicalModel | None = None) -> np.ndarray | None:
        """Model-based weights: W* = [-Dbar, -Kbar / beta] row by row (eqs. 25-27), of the
        design's model, or of ``model`` with this design's basis (beta depends on the basis
        alone, so this is the w* of ``model``'s own design with the same basis: what a sweep
        compares the tuned weights of each perturbed plant against). None for a design of a
        P2hat, which has no model (and no W*)."""
        if self.model is None:
            return None
        wiener = WienerFeedforward.for_model(self.model if model is None else model)
        return np.hstack([-wiener.Dbar, -wiener.Kbar / self.beta]).ravel()

    def weights_matrix(self, w) -> np.ndarray:
        return np.asarray(w, dtype=float).reshape(self.n_act, self.n_regressor)

    @property
    def checked(self) -> bool:
        """Whether every design-time check of this design has been made: a design of a P2hat
        had its filters checked against their pieces when designed (check_frequency, within
        1e-8); one of a model has its checks in hardmount.check_design (check_nominal: an
        unstable skyhook loop around P2hat, a non-minimum-phase P2hat), which export and
        simulation run first."""
        return self.model is None

    # -- frequency responses of the discrete filters (for w_opt and checks) --------------
    def h_freqresp(self, freq_hz) -> np.ndarray:
        return sos_freqresp(self.h_sos, freq_hz, self.dt)

    def n_freqresp(self, freq_hz) -> np.ndarray:
        return sos_freqresp(self.n_sos, freq_hz, self.dt)

    def feedback_freqresp(self, freq_hz) -> np.ndarray:
        """C_FB(e^jw), u_FB = C_FB a1; (n_act, n_sens, n_freq)."""
        f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
        if self.fb_gain is None:
            return np.zeros((self.n_act, self.n_sens, f.size), dtype=complex)
        scalar = sos_freqresp(self.fb_sos, f, self.dt) if self.fb_sos is not None else np.ones(f.size)
        return scalar * self.fb_gain[:, :, None]

    def hout_freqresp(self, freq_hz) -> np.ndarray:
        """Hout, the filter after W psi: H for generalized_fir, 1 for the other bases."""
        f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
        return self.h_freqresp(f) if self.basis == "generalized_fir" else np.ones(f.size, dtype=complex)

    # -- a design of a P2hat: frequency responses, each from its own pieces -------------
    def p2cl_freqresp(self, freq_hz, p2hat=None) -> np.ndarray:
        """(I + P2hat C_FB)^-1 P2hat, evaluated pointwise; (n_sens, n_act, n_freq).
        ``p2hat``: another realization of P2hat to evaluate it from (default the design's)."""
        P = np.moveaxis((self.p2hat if p2hat is None else p2hat).freqresp(freq_hz), -1, 0)
        C = np.moveaxis(self.feedback_freqresp(freq_hz), -1, 0)
        eye = np.eye(self.n_sens)
        return np.moveaxis(np.linalg.solve(eye + P @ C, P), 0, -1)

    def error_filter_freqresp(self, freq_hz) -> np.ndarray:
        """F(e^jw) as the core runs it: the mixing system after the bank N Hout^-1."""
        if self.update not in ("felms", "hybrid"):
            raise ValueError("only update='felms' has an error filter; this design filters the reference (fxlms)")
        if self.deriv_sos is None:
            return self.mixing.freqresp(freq_hz) * sos_freqresp(self.nh_sos, freq_hz, self.dt)
        M, p = self.mixing.freqresp(freq_hz), self.n_sens
        banks = banks_freqresp(self.deriv_sos, self.deriv_taps, freq_hz, self.dt)
        return sum(M[:, k * p:(k + 1) * p] * b for k, b in enumerate(banks))

    def secondary_path_freqresp(self, freq_hz) -> np.ndarray:
        """S(e^jw) (fxlms) or Pi(e^jw) (hybrid) from sec_sos, element by element."""
        if self.update not in ("fxlms", "hybrid", "mfxrls"):
            raise ValueError("only update='fxlms' has secondary-path filters; this design filters the error (felms)")
        return np.array([[sos_freqresp(sec, freq_hz, self.dt) for sec in row] for row in self.sec_sos])

    def check_frequency(self, freq_hz=None) -> float:
        """Largest relative error, per frequency against the largest element, of F P2cl
        against N Hout^-1 I (felms), of S against P2cl Hout (fxlms), or of F P2cl against
        N Hout^-1 Pi (hybrid: the gradient is exact when it holds); 0.1 Hz (1 Hz for a P2hat
        with zeros at z = 1) to fs/2 by default."""
        f = np.geomspace(self._check_from_hz(), self.fs / 2, 400) if freq_hz is None else np.atleast_1d(freq_hz)
        P2cl, H = self.p2cl_freqresp(f), self.hout_freqresp(f)
        nh = sos_freqresp(self.n_sos, f, self.dt) / H
        if self.update == "felms":
            got = np.einsum("ijf,jkf->ikf", self.error_filter_freqresp(f), P2cl)
            want = nh * np.eye(self.n_act)[:, :, None]
        elif self.update in FILTERED_REFERENCE:
            got, want = self.secondary_path_freqresp(f), P2cl * H
        else:
            got = np.einsum("ijf,jkf->ikf", self.error_filter_freqresp(f), P2cl)
            want = nh * self.secondary_path_freqresp(f)
        return _miss(got, want)

    def check_floor(self, freq_hz=None) -> float:
        """The rounding floor of check_frequency: how far P2cl's response from P2hat's state
        space and from its modal form (hardmount.to_modal: the same system in other
        coordinates) differ, relative per frequency to the largest element, on the same
        frequencies. Both are exact up to rounding, so their difference is what double
        precision knows of P2cl: a filter realized from it cannot be checked closer. It grows
        as P2cl's poles near z = 1: 1e-11 for modes at 37 and 120 Hz sampled at 2 kHz, 1e-7
        for the same modes sampled at 20 kHz and given as a polynomial, where every
        realization of the polynomial loses that much. 0 where no modal form is found."""
        f = np.geomspace(self._check_from_hz(), self.fs / 2, 400) if freq_hz is None else np.atleast_1d(freq_hz)
        if self.p2hat is None:
            return 0.0
        try:
            alt = modal_form(self.p2hat)
        except ValueError:
            return 0.0
        return _miss(self.p2cl_freqresp(f, alt), self.p2cl_freqresp(f))

    def _check_from_hz(self) -> float:
        """0.1 Hz, or 1 Hz for a P2hat with zeros at z = 1 (accelerometers on a hard-mounted
        machine), whose pointwise response near DC is a difference of large numbers: its
        relative rounding grows as (f_max / f)^2 and reaches 1e-8 at 0.1 Hz."""
        if self.deriv_sos is not None:
            return 1.0
        z = transmission_zeros(self.p2hat) if self.p2hat.n_inputs == self.p2hat.n_outputs else np.empty(0)
        return 1.0 if np.any(np.abs(z - 1.0) < 1e-6) else 0.1

    def inner_deviation(self, freq_hz=None) -> float:
        """Hybrid: the largest |Pi Pi^H - I| of the realized inner factor, 0.1 Hz to fs/2. It
        sets how closely the hybrid's cost |N Hout^-1 Po^-1 a1|^2 is FeLMS's; zeros near the
        unit circle make the Riccati solution, and so this, less accurate than 1e-8."""
        f = np.geomspace(0.1, self.fs / 2, 400) if freq_hz is None else np.atleast_1d(freq_hz)
        Pi = self.secondary_path_freqresp(f)
        return float(np.max(np.abs(np.einsum("ijf,kjf->ikf", Pi, Pi.conj()) - np.eye(self.n_sens)[:, :, None])))




_UNIT_SECTION = np.array([1.0, 0.0, 0.0, 1.0, 0.0, 0.0])
#: The updates that filter the reference by S = P2cl Hout (sec_sos).
FILTERED_REFERENCE = ("fxlms", "mfxrls")


def _miss(got: np.ndarray, want: np.ndarray) -> float:
    scale = np.max(np.abs(want), axis=(0, 1))
    return float(np.max(np.max(np.abs(got - want), axis=(0, 1)) / scale))


def transmission_zeros(P: StateSpace) -> np.ndarray:
    """Finite transmission zeros of a square system from its Rosenbrock pencil."""
    n, m = P.n_states, P.n_inputs
    M = np.block([[P.A, P.B], [P.C, P.D]])
    E = np.zeros_like(M)
    E[:n, :n] = np.eye(n)
    lam = scipy.linalg.eigvals(M, E)
    return lam[np.isfinite(lam) & (np.abs(lam) < 1e8)]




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
    return SelfTuningDesign(model=model, weak_integrator=w, noise_shaping=N, feedback=feedback, fs=float(fs),
                            method=method, mu_bar=float(mu_bar), eps=float(eps), n_ref=model.n_floor,
                            n_sens=model.n_platform, n_act=model.n_actuators, h_sos=basis.h_sos, beta=basis.beta,
                            n_sos=basis.n_sos, error_filter=F_d, deriv_sos=deriv_sos, fb_sos=fb_sos, fb_gain=fb_gain,
                            deriv_taps=deriv_taps)


def discrete_plant(model: MechanicalModel, fs: float, method: str, sensor_filter: Zpk | None = None) -> StateSpace:
    """P1 and P2 (eq. 7) of ``model`` as one system [a0; u] -> a1 with shared states
    (hardmount.plant.paths_ss), real modal form, discretized; with ``sensor_filter`` the
    outputs are what the platform accelerometers report (kept block diagonal)."""
    P = modal_form(paths_ss(model))
    if sensor_filter is not None:
        P = series_modal(P, siso_bank(modal_form(sensor_filter.ss()), model.n_platform))
    return discretize_modal(P, 1.0 / fs, method)
