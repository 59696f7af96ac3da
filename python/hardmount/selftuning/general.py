"""Self-tuning feedforward for a plant that is not a MechanicalModel (Sec. 5, any P2hat).

``design_general`` takes the secondary path P2hat (u -> a1, n_sens x n_act) in any form
hardmount.as_state_space accepts, continuous or discrete, and fills the core's
generalized FIR basis (H (16)-(17), beta (46), as design_self_tuning computes them) with
one of three update algorithms (and the generalized FIR or any other basis of the core,
``basis=``; Hout below is H for the generalized FIR, 1 for the others):

- ``"felms"``: the error filter F = N H^-1 P2cl^-1 of eq. (31), P2cl = (I + P2hat C_FB)^-1
  P2hat the closed-loop secondary path, so that F P2cl = N H^-1 I. The scalar N H^-1 is
  the core's one bank (K = 1, applied to every a1 channel) and P2cl^-1 = P2hat^-1 + C_FB
  the mixing system in real modal form. Inverting P2cl needs it square, biproper
  (invertible D) and minimum phase (Remark 1).
- ``"fxlms"``: the secondary path S = P2cl Hout, one cascade per element, for any P2hat
  (non-minimum phase and delays included).
- ``"mfxrls"``: FxLMS's S, delay-compensated (the feedforward's modelled part taken out of
  a1 and the current weights' put back), with the RLS update: its fixed point is the a1
  Wiener optimum of the basis, reached in a few times N samples whatever the delay and
  the reference's colour.
- ``"hybrid"``: P2cl = Po Pi (selftuning/inner_outer.py), the error filter
  F = N Hout^-1 Po^-1 (bank N Hout^-1, mixing Po^-1) and the inner factor Pi on the
  regressor N psi, one cascade per element: square P2cl without zeros on the unit circle,
  non-minimum phase and delays included (Remark 1).

It returns a SelfTuningDesign (selftuning/design.py), the one design type, whose
provenance is ``p2hat``. ``general_closed_loop`` closes the core's loop around a true
plant [a0; u] -> a1.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import scipy.linalg
import scipy.signal

from .. import _core
from ..controllers import SkyhookFeedback
from ..discrete import discretize_modal, sos_to_ss, zpk_to_sos
from ..lti import StateSpace, Zpk, siso_bank
from ..lti import control_dt
from ..plant_forms import DiscreteTf, LaggedModal, _NoModalBasis, _whole, as_state_space, to_lagged_modal, to_modal
from ..realization import minreal
from ..spec import BasisSpec, UpdateSpec, basis_spec, update_spec
from .banks import derivative_banks
from .design import (FILTERED_REFERENCE, SelfTuningDesign, check_tuning, skyhook_sos, transmission_zeros,
                     weak_integrator_basis)
from .inner_outer import InnerOuter, inner_outer
from .wiener import basis_freqresp

__all__ = ["design_general", "general_closed_loop", "transmission_zeros"]

IDENTITY_SECTION = np.array([1.0, 0.0, 0.0, 1.0, 0.0, 0.0])
CHECK_TOLERANCE = 1e-8  # relative, F P2cl against N H^-1 and S against P2cl H
#: Where P2cl itself is known less accurately than CHECK_TOLERANCE in double precision
#: (SelfTuningDesign.check_floor: poles near z = 1 given as a polynomial), the filters
#: realized from it are accepted within this factor of that floor instead: they come from
#: eigenvalues of P2cl's pencil, which carry its modal form's rounding, to within an order
#: of magnitude. A realization error (a lost section, a wrong gain) misses by far more.
FLOOR_FACTOR = 10.0
INNER_TOLERANCE = 1e-4  # hybrid: |Pi Pi^H - I|, which only sets how close its cost is to FeLMS's
#: The longest pure delay of a P2hat the design takes, in samples. The design realizes a
#: delay as a chain of states at z = 0 and takes its filters from that realization's zeros
#: and responses, which a chain of d states perturbs by about eps^(1/d): at 25 samples the
#: filters miss their pieces by more than CHECK_TOLERANCE (measured: 2.6e-8), and the cost
#: grows as states^3 per frequency (a hybrid with 400 did not finish in minutes). The closed
#: loop itself runs delays up to hardmount.MAX_LAG on delay lines.
MAX_DESIGN_DELAY = 24
#: The most states of P2hat a hybrid design takes: its inner-outer factorization evaluates
#: the factors at 2560 frequencies, one dense solve each, for every order it tries (n^3
#: each: 300 states took 80 s, 128 take a few).
MAX_HYBRID_STATES = 128
#: The weak integrator's highest order n: H's n cascaded lags, discretized, stay accurate to
#: about n = 90 (at 100 their H2 norm, eq. 46, no longer converges); 64 leaves room.
MAX_INTEGRATOR_ORDER = 64
#: The most regressors a basis may have per reference (fir_taps, laguerre_order, twice the
#: Kautz pairs): the design evaluates each on 2048 frequencies and mfxrls keeps N^2 values.
MAX_BASIS_LENGTH = 1024


def _design_delay(p2hat, dt: float):
    """Refuse a P2hat whose pure delay the design cannot realize (MAX_DESIGN_DELAY), before
    the states that hold it are built; python-control's transfer functions are read as a
    DiscreteTf (their delay is their degree difference)."""
    tf = p2hat
    if type(p2hat).__module__.split(".")[0] == "control" and hasattr(p2hat, "num") and control_dt(p2hat.dt, dt):
        from ..plant_forms import _control_tf_to_discrete_tf

        tf = _control_tf_to_discrete_tf(p2hat, dt)
    if isinstance(tf, DiscreteTf):
        d = int(tf.delay.max())
        if d > MAX_DESIGN_DELAY:
            raise ValueError(f"p2hat's delay of {d} samples is above the limit of {MAX_DESIGN_DELAY} the design takes: "
                             "it realizes a delay as states at z = 0, whose zeros lose the design's 1e-8 accuracy "
                             "beyond that: identify P2hat at a lower rate, where its delay is fewer samples")


def _discrete_p2(p2hat, dt: float, method: str) -> StateSpace:
    _design_delay(p2hat, dt)
    P = as_state_space(p2hat, dt)
    if P.n_inputs == 0 or P.n_outputs == 0:
        raise ValueError(f"p2hat is {P.n_outputs} x {P.n_inputs}: it needs at least one sensor and one actuator")
    if P.is_discrete:
        if abs(P.dt - dt) > 1e-12 * dt:
            raise ValueError(f"p2hat is discrete with dt = {P.dt:g} s; the design runs at dt = 1/fs = {dt:g} s: "
                             "give fs = 1/p2hat.dt or a continuous p2hat")
        return P
    return discretize_modal(to_modal(P), dt, method)


def _feedback(feedback, dt: float, method: str, n_sens: int, n_act: int):
    """(fb_sos, fb_gain) of u_FB = fb_gain bank(fb_sos)(a1), the form the core runs."""
    if feedback is None:
        return None, None
    if isinstance(feedback, SkyhookFeedback):
        fb_sos, fb_gain = skyhook_sos(feedback, dt, method)
    elif isinstance(feedback, tuple) and len(feedback) == 2:
        scalar, fb_gain = feedback
        fb_sos = zpk_to_sos(scalar, dt, method) if isinstance(scalar, Zpk) else np.atleast_2d(
            np.asarray(scalar, dtype=float))
        fb_gain = np.atleast_2d(np.asarray(fb_gain, dtype=float))
    else:
        sys = as_state_space(feedback)
        if sys.n_states:
            raise ValueError("the core runs feedback as one SISO cascade on every sensor channel times a gain: give "
                             "feedback as a SkyhookFeedback, a tuple (Zpk or discrete sos, gain n_act x n_sens), or a "
                             f"static gain; got a state space with {sys.n_states} states")
        fb_sos, fb_gain = None, sys.D
    if fb_gain.shape != (n_act, n_sens):
        raise ValueError(f"the feedback gain must be n_act x n_sens = {n_act} x {n_sens}, got {fb_gain.shape}")
    if fb_sos is not None and (fb_sos.ndim != 2 or fb_sos.shape[1] != 6):
        raise ValueError(f"the feedback cascade must be (n_sections, 6) sections, got shape {fb_sos.shape}")
    return fb_sos, fb_gain


def _feedback_ss(fb_sos, fb_gain, dt: float, n_sens: int) -> StateSpace:
    bank = siso_bank(sos_to_ss(fb_sos, dt, "direct"), n_sens) if fb_sos is not None else StateSpace(
        np.zeros((0, 0)), np.zeros((0, n_sens)), np.zeros((n_sens, 0)), np.eye(n_sens), dt, "direct")
    return fb_gain * bank


def _closed_loop_p2(P: StateSpace, C: StateSpace) -> StateSpace:
    """(I + P C)^-1 P with the algebraic loop through D_P D_C solved: u -> a1."""
    E = np.linalg.inv(np.eye(P.n_outputs) + P.D @ C.D)
    Cy = E @ np.hstack([P.C, -P.D @ C.C])  # a1 = Cy x + Dy u
    Dy = E @ P.D
    Cw = np.hstack([np.zeros((C.n_outputs, P.n_states)), -C.C]) - C.D @ Cy  # plant input u - u_FB
    Dw = np.eye(P.n_inputs) - C.D @ Dy
    A = np.block([[P.A, np.zeros((P.n_states, C.n_states))], [np.zeros((C.n_states, P.n_states)), C.A]])
    A = A + np.vstack([P.B @ Cw, C.B @ Cy])
    B = np.vstack([P.B @ Dw, C.B @ Dy])
    return StateSpace(A, B, Cy, Dy, P.dt, "direct")


def _zeros_outside(points: np.ndarray, listed: int = 4) -> str:
    """Roots as text, those equal to 6 digits once with their multiplicity, at most ``listed``."""
    groups: list[list] = []
    for z in points:
        z = complex(np.round(z.real, 6) + 1j * np.round(z.imag, 6)) + 0j
        for g in groups:
            if abs(g[0] - z) <= 1e-6 * max(abs(z), 1.0):
                g[1] += 1
                break
        else:
            groups.append([z, 1])
    text = [f"z = {_num(z)} (|z| = {abs(z):.6g})" + (f" x{k}" if k > 1 else "") for z, k in groups[:listed]]
    more = len(groups) - listed
    return ", ".join(text) + (f" and {more} more" if more > 0 else "")


def _num(z: complex) -> str:
    return f"{z.real:.6g}" if z.imag == 0 else f"{z:.6g}"


def _inverse_p2cl(P: StateSpace, C: StateSpace | None) -> StateSpace:
    """P2cl^-1 = P2hat^-1 + C_FB in real modal form; refused unless square, biproper and
    minimum phase."""
    q, p = P.n_outputs, P.n_inputs
    if q != p:
        raise ValueError(f"update='felms' inverts P2hat and needs it square; it is {q} x {p} (sensors x actuators): "
                         "use update='fxlms'")
    s = np.linalg.svd(P.D, compute_uv=False)
    if s[-1] <= 1e-12 * max(s[0], 1e-300):
        raise ValueError("update='felms' needs a biproper discrete P2hat (invertible D), but its D is singular "
                         f"(singular values {np.array2string(s, precision=3)}, a delay): discretize a biproper "
                         "continuous P2hat (acceleration outputs) with method='bilinear', or use update='hybrid' "
                         "(which keeps a delay in its inner factor) or update='fxlms'")
    Dinv = np.linalg.inv(P.D)
    inv = StateSpace(P.A - P.B @ Dinv @ P.C, P.B @ Dinv, -Dinv @ P.C, Dinv, P.dt, "direct")
    if C is not None:
        inv = inv + C
    zeros = inv.poles()
    bad = zeros[np.abs(zeros) >= 1.0]
    if bad.size:
        on = bad[np.abs(np.abs(bad) - 1.0) < 1e-6]
        works = "update='fxlms'" if on.size else "update='hybrid' (inner-outer factorization) or update='fxlms'"
        raise ValueError("update='felms' inverts P2cl and needs it minimum phase (Remark 1), but it has zeros on or "
                         f"outside the unit circle at {_zeros_outside(bad)}: use {works}")
    return _modal(inv, P, "P2cl^-1")


def _delay_sections(d: int) -> list:
    rows = [np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0])] * (d // 2)
    return rows + ([np.array([0.0, 1.0, 0.0, 1.0, 0.0, 0.0])] if d % 2 else [])


def _element_zpk_sos(A: np.ndarray, b: np.ndarray, c: np.ndarray, d: float):
    """One element c (zI - A)^-1 b + d as sections (z^-1, monic numerators), its delay and
    gain: H = gain z^-delay prod(sections). Zeros from the Rosenbrock pencil, which keeps
    zeros near z = 1 accurate where the expanded polynomials of ss2tf lose them."""
    n = A.shape[0]
    if n:  # a diagonal similarity that equalizes row and column norms: accurate roots near z = 1
        _, (t, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
        A, b, c = A * (t[None, :] / t[:, None]), b / t, c * t
    poles = np.linalg.eigvals(A) if n else np.empty(0, complex)
    if n == 0 or (d == 0 and not np.any(c) and not np.any(b)):
        zeros = np.empty(0, complex)
    else:
        M = np.block([[A, b[:, None]], [c[None, :], np.array([[d]])]])
        E = np.zeros((n + 1, n + 1))
        E[:n, :n] = np.eye(n)
        lam = scipy.linalg.eigvals(M, E)
        zeros = lam[np.isfinite(lam) & (np.abs(lam) < 1e8)]
    zeros = zeros[np.argsort(np.abs(zeros))]
    zeros = _conjugate_closed(zeros)
    delay = poles.size - zeros.size
    sec = scipy.signal.zpk2sos(zeros, poles, 1.0) if poles.size else IDENTITY_SECTION[None, :].copy()
    z0 = np.exp(1j * np.linspace(0.3, 2.8, 7))  # points on the unit circle for the gain
    h = np.array([c @ np.linalg.solve(z * np.eye(n) - A, b) + d if n else d for z in z0])
    _, g = scipy.signal.sosfreqz(sec, worN=np.angle(z0))
    g = g * z0 ** -delay
    gain = float(np.real(np.vdot(g, h)) / np.real(np.vdot(g, g)))
    return sec, delay, gain


def _conjugate_closed(z: np.ndarray) -> np.ndarray:
    """Zeros of a real system, their pairs made exact conjugates (rounding leaves them close)."""
    real = z[np.abs(z.imag) <= 1e-9 * np.maximum(np.abs(z), 1.0)].real
    upper = z[z.imag > 1e-9 * np.maximum(np.abs(z), 1.0)]
    return np.concatenate([real, upper, upper.conj()])


def _element_sos(A, b, c, d, h_sos: np.ndarray) -> list:
    """gain z^-delay prod(sections) of one element, times H; the gain and the delay kept."""
    sec, delay, gain = _element_zpk_sos(A, b, c, d)
    rows = [r.copy() for r in sec] + _delay_sections(delay) + [r for r in np.atleast_2d(h_sos)]
    rows[0][:3] *= gain
    return rows


def _secondary_sos(P2cl: StateSpace, h_sos: np.ndarray) -> np.ndarray:
    """S = P2cl H element by element as (n_sens, n_act, n_sections, 6), padded with identities."""
    q, p = P2cl.n_outputs, P2cl.n_inputs
    rows = [[_element_sos(P2cl.A, P2cl.B[:, j], P2cl.C[i], P2cl.D[i, j], h_sos) for j in range(p)]
            for i in range(q)]
    k = max(len(s) for row in rows for s in row)
    sec = np.tile(IDENTITY_SECTION, (q, p, k, 1))
    for i, row in enumerate(rows):
        for j, s in enumerate(row):
            sec[i, j, :len(s)] = s
    return sec


def _rls_constants(design: SelfTuningDesign, forgetting, p0) -> dict:
    """mfxrls's lambda and P(0) (design_general's defaults, or checked as given)."""
    n = design.n_weights
    if forgetting is None:
        # A memory of 100 N samples or 10 s: a shorter one winds P up in the directions
        # the reference hardly excites, until rounding makes it indefinite (a 2x2 plant
        # with 128 weights and 2000 samples of memory diverged after 40 000 samples).
        forgetting = 1.0 - 1.0 / max(100.0 * n, 10.0 * design.fs)
    if p0 is None:
        f = np.linspace(0.0, design.fs / 2, 2049)[1:]
        S = design.secondary_path_freqresp(f)  # (n_sens, n_act, n_freq)
        psi = basis_freqresp(design._basis_kw(), f, design.dt).psi  # (n_regressor, n_ref, n_freq)
        # r[s, j, i] = S[s, j] psi_i for unit white a0 on every reference: E r^2 is the mean
        # of |S psi_i|^2 over [0, fs/2], summed over the references; summed over the sensors,
        # the diagonal of the information matrix per sample.
        power = np.mean(np.abs(S[:, :, None, None, :] * psi[None, None]) ** 2) * design.n_ref * design.n_sens
        p0 = 100.0 / (design.eps + float(power))
    if not (0.0 < forgetting <= 1.0):
        raise ValueError(f"rls_forgetting must be in (0, 1] (1 - 1 / memory in samples), got {forgetting}")
    if not (np.isfinite(p0) and p0 > 0):
        raise ValueError(f"rls_p0 must be finite and > 0, got {p0}")
    return dict(rls_forgetting=float(forgetting), rls_p0=float(p0))


def _basis_entries(basis: BasisSpec) -> dict:
    """The entries the design takes from ``basis`` (under the core's names): the
    generalized FIR's are designed (from a_hz and n), every other basis's are the user's,
    each needed; lengths above MAX_BASIS_LENGTH and poles outside the unit circle refused
    before anything of their size is built."""
    cls = type(basis)
    if basis.name == "generalized_fir":
        if basis.entries():
            raise ValueError(f"basis=hm.{cls.__name__}(...) is designed (h_sos and beta from a_hz and n): give "
                             f"hm.{cls.__name__}() or {basis.name!r}, with a_hz= and n=")
        return {}
    missing = [row["name"] for f, row in cls.FIELDS.items() if getattr(basis, f) is None]
    if missing:
        give = ", ".join(f"{f}=..." for f in cls.FIELDS)
        raise ValueError(f"basis={basis.name!r} needs {', '.join(cls.entry_names())}: give hm.{cls.__name__}({give})")
    out = basis.entries()
    for k, v in out.items():
        if k in ("fir_taps", "laguerre_order"):
            out[k] = _whole(k, v, 1, MAX_BASIS_LENGTH, "regressors", "MAX_BASIS_LENGTH per reference")
            continue
        if k not in ("laguerre_pole", "kautz_poles"):
            continue  # a basis the design knows no limits of: the core checks its entries
        v = np.asarray(v, dtype=float)
        if not np.all(np.isfinite(v)):
            what = "one real number" if k == "laguerre_pole" else "rows [s, w] of real numbers (a pair s +- j w)"
            raise ValueError(f"{k} must be {what}, got {out[k]!r}")
        if k == "kautz_poles":
            if v.size == 0 or v.size % 2:
                raise ValueError(f"kautz_poles must be rows [s, w] (a pair s +- j w each), at least one, got shape "
                                 f"{v.shape}")
            if v.size > MAX_BASIS_LENGTH:  # two regressors per pair
                raise ValueError(f"kautz_poles has {v.size // 2} pairs, {v.size} regressors, above the limit of "
                                 f"{MAX_BASIS_LENGTH} (MAX_BASIS_LENGTH per reference)")
        if k == "laguerre_pole" and not (v.ndim == 0 and abs(float(v)) < 1):
            raise ValueError(f"laguerre_pole must be one real number inside the unit circle, -1 < p < 1 "
                             f"(a discrete pole), got {out[k]!r}")
        if k == "kautz_poles" and not np.all(np.hypot(*v.reshape(-1, 2).T) < 1):
            raise ValueError(f"kautz_poles must be discrete pole pairs [s, w] inside the unit circle (radius "
                             f"sqrt(s^2 + w^2) below 1), got radii {np.round(np.hypot(*v.reshape(-1, 2).T), 6).tolist()}")
        out[k] = float(v) if v.ndim == 0 else v.reshape(-1, 2)
    return out


#: The entries of an update that its user chooses; every other one the design computes.
UPDATE_CHOICES = {"mfxrls": ("rls_forgetting", "rls_p0")}


def _update_choices(update: UpdateSpec) -> dict:
    """The entries the design takes from ``update`` (UPDATE_CHOICES), refusing the ones it computes."""
    given = update.entries()
    computed = [k for k in given if k not in UPDATE_CHOICES.get(update.name, ())]
    if computed:
        cls = type(update).__name__
        raise ValueError(f"update=hm.{cls}(...) gives {', '.join(computed)}, which the design computes from p2hat: "
                         f"give hm.{cls}() or {update.name!r}" + (
                             f" (it takes {', '.join(UPDATE_CHOICES[update.name])})" if update.name in UPDATE_CHOICES
                             else ""))
    return given


def check_integrator_order(n) -> int:
    """The weak integrator's order n (eqs. 16-17) as a whole number up to MAX_INTEGRATOR_ORDER,
    refused before H's sections are built."""
    return _whole("n", n, 1, MAX_INTEGRATOR_ORDER, "lags (the weak integrator's order)",
                  "H's cascaded lags lose accuracy beyond it (MAX_INTEGRATOR_ORDER)")


def design_general(p2hat, *, update: str | UpdateSpec = "felms", basis: str | BasisSpec = "generalized_fir",
                   a_hz: float = 2.0, n: int = 5, fs: float, method: str = "bilinear",
                   noise_shaping: Zpk | None = None, feedback=None, n_ref: int | None = None,
                   mu_bar: float | None = None, eps: float = 1e-3) -> SelfTuningDesign:
    """The self-tuning controller for the secondary path ``p2hat`` (u -> a1, n_sens x n_act;
    any form hardmount.as_state_space accepts, continuous: discretized with ``method``, or
    discrete with dt = 1/fs).

    ``update`` (a name or the typed object of hardmount.spec: hm.Felms, hm.Fxlms, ...)
    "felms" (error filter F = N Hout^-1 P2cl^-1, eq. 31: P2cl square, biproper, minimum
    phase), "fxlms" (S = P2cl Hout, any P2cl), "mfxrls" (the same S, delay-compensated, RLS:
    the a1 optimum, fast) or "hybrid" (P2cl = Po Pi, F = N Hout^-1 Po^-1 and Pi on N psi:
    square P2cl without zeros on the unit circle); the design computes every entry of an
    update but mfxrls's ``rls_forgetting`` and ``rls_p0``, which hm.Mfxrls(...) may give
    (UPDATE_CHOICES). ``mu_bar`` defaults to 1e-3 for the LMS updates (eq. 45) and to 1 (the
    full RLS step) for mfxrls; ``rls_forgetting`` defaults to a memory of 100 N samples or
    ten seconds, whichever is longer, and ``rls_p0`` to 100 over the filtered reference's
    power per weight for a0 of unit variance (scale it by 1 / var(a0) for another level).
    ``basis``: "generalized_fir" or hm.GeneralizedFir() (H and N from ``a_hz``, ``n``,
    ``noise_shaping``, Hout = H: its entries h_sos and beta are designed, so the object gives
    none), or a basis object with its entries, hm.TappedDelay(taps=...),
    hm.Laguerre(pole=..., order=...), hm.Kautz(poles=...), for which Hout = 1 and N =
    ``noise_shaping`` (default 1).
    ``feedback`` None, a SkyhookFeedback, a tuple (scalar Zpk or discrete sos, gain n_act x
    n_sens) or a static gain: u = u_FF - C_FB a1, C_FB = gain * scalar on every sensor
    channel. ``n_ref`` reference channels (default n_sens). The design checks its filters
    against the pieces' frequency responses (SelfTuningDesign.check_frequency) and refuses a
    miss above 1e-8.
    """
    choices = _update_choices(update_spec(update))
    update = update_spec(update).name
    entries = _basis_entries(basis_spec(basis))
    basis = basis_spec(basis).name
    if basis == "generalized_fir":
        n = check_integrator_order(n)
    mu_bar = (1.0 if update == "mfxrls" else 1e-3) if mu_bar is None else mu_bar
    check_tuning(fs, method, mu_bar, eps)
    dt = 1.0 / fs
    P = _discrete_p2(p2hat, dt, method)
    if not P.is_stable():
        raise ValueError("p2hat must be stable: stabilize the plant with feedback first and give the stable loop")
    if update == "hybrid" and P.n_states > MAX_HYBRID_STATES:
        raise ValueError(f"p2hat has {P.n_states} states, above the limit of {MAX_HYBRID_STATES} a hybrid design takes "
                         "(its inner-outer factorization costs states^3 per frequency): give hm.balred(p2hat, order=...)"
                         ".sys or use update='fxlms'")
    n_ref = P.n_outputs if n_ref is None else n_ref
    n_ref = _whole("n_ref", n_ref, 1, 1024, "reference channels")
    fb_sos, fb_gain = _feedback(feedback, dt, method, P.n_outputs, P.n_inputs)
    C = _feedback_ss(fb_sos, fb_gain, dt, P.n_outputs) if fb_gain is not None else None
    common = dict(p2hat=P, n_sens=P.n_outputs, n_act=P.n_inputs, update=update, n_ref=int(n_ref), fs=float(fs), method=method, mu_bar=float(mu_bar),
                  eps=float(eps), fb_sos=fb_sos, fb_gain=fb_gain, basis=basis, basis_entries=entries)
    no_sections = np.zeros((0, 6))
    if basis == "generalized_fir":
        wb = weak_integrator_basis(a_hz, n, noise_shaping, dt, method)
        common.update(weak_integrator=wb.weak_integrator, noise_shaping=wb.noise_shaping, h_sos=wb.h_sos,
                      beta=wb.beta, n_sos=wb.n_sos)
        hout_sos = wb.h_sos
        nh = zpk_to_sos(wb.weak_integrator.H_inverse_zpk() * wb.noise_shaping, dt, method)
    else:
        n_sos = zpk_to_sos(noise_shaping, dt, method) if noise_shaping is not None else IDENTITY_SECTION[None].copy()
        common.update(weak_integrator=None, noise_shaping=noise_shaping, h_sos=None, beta=None, n_sos=n_sos)
        hout_sos, nh = no_sections, n_sos
    P2cl = _closed_loop_p2(P, C) if C is not None else P
    bad = P2cl.poles()[np.abs(P2cl.poles()) >= 1.0]
    if bad.size:
        raise ValueError(f"the feedback loop around P2hat is unstable (poles {_zeros_outside(bad)}): "
                         "lower the feedback gain or give feedback=None")
    banks = _double_zero_banks(p2hat, basis, feedback, common, wb if basis == "generalized_fir" else None, dt, method) \
        if update == "felms" else None
    if banks is not None:
        design = SelfTuningDesign(**common, nh_sos=nh, deriv_sos=banks[0], deriv_taps=banks[1], mixing=banks[2])
    elif update == "felms":
        design = SelfTuningDesign(**common, nh_sos=nh, mixing=_inverse_p2cl(P, C))
    elif update == "fxlms":
        design = SelfTuningDesign(**common, sec_sos=_secondary_sos(P2cl, hout_sos))
    elif update == "mfxrls":
        design = SelfTuningDesign(**common, sec_sos=_secondary_sos(P2cl, hout_sos))
        design = dataclasses.replace(design, **_rls_constants(design, choices.get("rls_forgetting"),
                                                              choices.get("rls_p0")))
    else:
        io = _factor(P2cl)
        design = SelfTuningDesign(**common, nh_sos=nh, mixing=_modal(io.outer_inverse, P, "Po^-1"),
                               sec_sos=_secondary_sos(io.inner, no_sections), factors=io)
    if update == "hybrid" and not design.inner_deviation() <= INNER_TOLERANCE:
        raise ValueError(f"the inner factor of P2cl is not all-pass: |Pi Pi^H - I| reaches {design.inner_deviation():.3g} "
                         "(zeros too close to the unit circle for the Riccati equation): use update='fxlms'")
    miss = design.check_frequency()
    floor = design.check_floor() if not miss <= CHECK_TOLERANCE else 0.0
    if not miss <= max(CHECK_TOLERANCE, FLOOR_FACTOR * floor):
        what = {"felms": "F P2cl misses N Hout^-1", "fxlms": "S misses P2cl Hout", "mfxrls": "S misses P2cl Hout",
                "hybrid": "F P2cl misses N Hout^-1 Pi"}[update]
        raise ValueError(f"the realized filters are inaccurate: {what} by {miss:.3g} (relative) between 0.1 Hz and "
                         f"fs/2, above {CHECK_TOLERANCE:g} and {FLOOR_FACTOR:g} times P2cl's rounding floor "
                         f"{floor:.2g}: {_not_minimal(P) or 'give p2hat in balanced coordinates, hm.balred(p2hat).sys'}")
    return design


def _not_minimal(P: StateSpace) -> str | None:
    """What to do about a P2hat that is not a minimal realization, or None if it is one."""
    k = minreal(P).n_states
    if k == P.n_states:
        return None
    return (f"p2hat is not a minimal realization ({P.n_states - k} of its {P.n_states} states are uncontrollable or "
            "unobservable, as the copies of a shared pole that a transfer matrix realized element by element "
            "keeps): give hm.minreal(p2hat)")


def _modal(sys: StateSpace, P: StateSpace, what: str) -> StateSpace:
    """to_modal(sys) of a system built from P2hat; where it has no modal basis because P2hat is
    not minimal, the refusal says so and names hm.minreal(p2hat)."""
    try:
        return to_modal(sys)
    except _NoModalBasis as err:
        hint = _not_minimal(P)
        if hint is None:
            raise
        raise ValueError(f"{err.head}, in {what}: {hint}") from None


def _double_zero_banks(p2hat, basis, feedback, common, wb, dt, method):
    """FeLMS for a continuous P2hat with a double zero at s = 0 per channel (accelerometers on
    a hard-mounted machine, P2hat = s^2 G B): the error filter of eq. (31) as the paper builds
    it, three banks psi, s psi, s^2 psi with psi = N H^-1 / s^2 and the mixing system
    [L2, L1, R + C_FB] from the Laurent expansion P2hat^-1 = L2 / s^2 + L1 / s + R(s) (R
    stable: the other zeros), so that F = psi L2 + s psi L1 + s^2 psi (R + C_FB) = N H^-1
    P2cl^-1 with nothing unstable left to cancel. None where it does not apply (a discrete
    or non-square P2hat, no double zero at s = 0, another basis)."""
    P = as_state_space(p2hat, dt)
    if P.is_discrete or basis != "generalized_fir" or P.n_outputs != P.n_inputs or P.n_states == 0:
        return None
    q = P.n_outputs
    if np.linalg.matrix_rank(P.D) < q:
        return None
    Dinv = np.linalg.inv(P.D)
    Ai, Bi, Ci = P.A - P.B @ Dinv @ P.C, P.B @ Dinv, -Dinv @ P.C
    lam = np.linalg.eigvals(Ai)
    scale = max(float(np.max(np.abs(lam))), 1e-300)
    small = np.abs(lam) < 1e-6 * scale
    if int(np.sum(small)) != 2 * q:
        return None
    # Ai block-diagonalized: the zeros at s = 0 (first), the rest (stable where minimum phase).
    # The double zeros make Ai defective at 0, whose Schur vectors are sensitive (1e-8); the
    # kernel and the range of Ai^2 (index 2) are a well-conditioned SVD instead.
    n0 = 2 * q
    U, sv, Vt = np.linalg.svd(Ai @ Ai)
    n = Ai.shape[0]
    if not sv[n - n0 - 1] > 1e6 * max(sv[n - n0], 1e-300):
        return None
    Zs = np.hstack([Vt[n - n0:].T, U[:, :n - n0]])  # x = Zs xi: [ker Ai^2, range Ai^2]
    Zsi = np.linalg.inv(Zs)
    A11 = (Zsi @ Ai @ Zs)[n0:, n0:]
    B_, C_ = Zsi @ Bi, Ci @ Zs
    Bs, Cs = B_[n0:], C_[:, n0:]
    # The principal part C0 (sI - A00)^-1 B0 = L2 / s^2 + L1 / s from P2hat's own moments,
    # P2hat = T2 s^2 + T3 s^3 + ..., T_k = -C A^-(k+1) B: A00 is nilpotent only to rounding
    # (its eigenvalues 1e-6 rad/s would leave 1e-6 of error at 0.1 Hz).
    Ainv = np.linalg.inv(P.A)
    AiB = Ainv @ Ainv @ Ainv @ P.B
    T2, T3 = -P.C @ AiB, -P.C @ Ainv @ AiB
    L2 = np.linalg.inv(T2)
    L1 = -L2 @ T3 @ L2
    if np.any(np.linalg.eigvals(A11).real >= 0):
        return None  # non-minimum phase besides the double zero: felms's usual refusal says so
    R = StateSpace(A11, Bs, Cs, Dinv)
    if feedback is not None:
        if isinstance(feedback, SkyhookFeedback):
            Cc = feedback.ss()
        elif isinstance(feedback, tuple) and len(feedback) == 2 and isinstance(feedback[0], Zpk):
            Cc = siso_bank(feedback[0].ss(), q) * np.atleast_2d(np.asarray(feedback[1], dtype=float))
        else:
            return None
        R = R + Cc
    Z2 = np.zeros((R.n_states, q))
    mixing_c = StateSpace(R.A, np.hstack([Z2, Z2, R.B]), R.C, np.hstack([L2, L1, R.D]))
    from ..plant_forms import to_modal as modal_form

    mixing = discretize_modal(modal_form(mixing_c), dt, method)
    psi = (wb.weak_integrator.H_inverse_zpk() * wb.noise_shaping).divide_by_s(2)
    return (*derivative_banks(psi, dt, method), mixing)


def _factor(P2cl: StateSpace) -> InnerOuter:
    """P2cl = Po Pi for the hybrid; refused, naming the zeros, where it cannot be."""
    q, p = P2cl.n_outputs, P2cl.n_inputs
    if q != p:
        raise ValueError(f"update='hybrid' factors P2cl and needs it square; it is {q} x {p} (sensors x actuators): "
                         "use update='fxlms'")
    try:
        return inner_outer(P2cl)
    except ValueError as err:
        z = transmission_zeros(P2cl)
        on = z[np.abs(np.abs(z) - 1.0) < 1e-6]
        where = f" at {_zeros_outside(on)}" if on.size else ""
        why = f"it has zeros on the unit circle{where}" if on.size else str(err)
        raise ValueError(f"update='hybrid' cannot factor P2cl into outer and inner parts: {why}: "
                         "use update='fxlms'") from None


def general_closed_loop(design: SelfTuningDesign, plant, w0=None):
    """The core's ClosedLoop of ``design`` around ``plant`` [a0 (n_ref); u (n_act)] -> a1 (n_sens),
    any stable system hardmount.as_state_space takes: a continuous one is discretized with
    the design's method, either brought to the closed loop's form (hardmount.to_lagged_modal:
    modal states, delays and FIR tails on delay lines)."""
    P = lagged_plant(plant, design.dt, design.method)
    want = (design.n_ref + design.n_act, design.n_sens)
    if (P.n_inputs, P.n_outputs) != want:
        raise ValueError(f"plant must map [a0 ({design.n_ref}); u ({design.n_act})] to a1 ({design.n_sens}): "
                         f"{want[0]} inputs and {want[1]} outputs, got {P.n_inputs} and {P.n_outputs}")
    kw = design.kernel_arguments()
    if w0 is not None:
        kw["w0"] = np.asarray(w0, dtype=float)
    controller = _core.SelfTuningController(**kw, fs=design.fs)
    return _core.ClosedLoop(controller=controller, **P.loop_arguments(design.n_ref))


def lagged_plant(plant, dt: float, method: str) -> LaggedModal:
    """``plant`` in the closed loop's form at sample time ``dt``: a discrete one (a DiscreteTf
    from identification keeps its delays on delay lines) must have that dt, a continuous one
    is discretized with ``method``."""
    pdt = plant.dt if isinstance(plant, DiscreteTf) else getattr(plant, "dt", 0)
    if type(plant).__module__.split(".")[0] == "control":
        pdt = control_dt(pdt, dt)
    if pdt:
        pdt = float(pdt)
        if abs(pdt - dt) > 1e-12 * dt:
            raise ValueError(f"the plant is discrete with dt = {pdt:g} s; the design runs at dt = 1/fs = {dt:g} s: "
                             "give a plant at the design's rate, or a continuous one")
        return to_lagged_modal(plant, dt)
    return to_lagged_modal(discretize_modal(to_modal(as_state_space(plant, dt)), dt, method))
