"""Design-time checks, run before anything is simulated or exported.

``check_design(design, plant=None, *, frf=None)`` looks at three things:

- stability of the skyhook feedback loop u = -C_FB a1 around P2, eq. (5): continuous
  (P2hat with C_FB(s)) and discrete (the design's discrete P2hat with the discrete feedback
  sections, the loop the core runs, its algebraic loop through the feedthroughs included);
  with a true ``plant`` the same two loops around it;
- the SPR condition (43) of P2hat^-1 P2 (process sensitivities when feedback is closed,
  footnote 2) against a true ``plant`` or a measured FRF (Remark 2);
- minimum phase of P2hat: zeros of the secondary path in the closed right half plane (on or
  outside the unit circle). P2 = s^2 G B has two zeros at s = 0 (z = 1) per platform
  coordinate, the acceleration output's s^2; the error filter's psi, s psi, s^2 psi
  structure (31) takes them, so they are not counted.

A pole is stable when Re p < -1e-9 max(|p|, 1 rad/s), or |z| < 1 - 1e-12: a pole on the
boundary (a free rigid-body mode, an undamped coordinate) is reported as failing.
"""
from __future__ import annotations

import warnings
import weakref
from dataclasses import dataclass, field

import numpy as np

from ..analysis import log_frequencies
from ..discrete import sos_to_ss
from ..lti import StateSpace, siso_bank
from ..model import MechanicalModel
from ..plant import secondary_path_ss
from ..plant_forms import as_state_space
from .analysis import SprResult, SprWarning, spr_check
from .design import SelfTuningDesign, discrete_plant

__all__ = ["DesignCheckError", "DesignCheck", "LoopCheck", "check_design", "check_nominal"]

_CONT_TOL, _DISC_TOL = 1e-9, 1e-12
_LISTED = 4  # poles or zeros written out in one message


class DesignCheckError(ValueError):
    """A design fails a design-time check; the message names the cause and what would work."""


def _unstable_continuous(p: np.ndarray) -> np.ndarray:
    return p[p.real >= -_CONT_TOL * np.maximum(np.abs(p), 1.0)]


def _unstable_discrete(z: np.ndarray) -> np.ndarray:
    return z[np.abs(z) >= 1.0 - _DISC_TOL]


def _hz(root: complex, dt: float) -> float:
    """Natural frequency in Hz of a pole or zero (s, or z with s = ln z / dt)."""
    s = np.log(complex(root)) / dt if dt else complex(root)
    return abs(s) / (2 * np.pi)


def _upper(r: np.ndarray, dt: float) -> np.ndarray:
    """One root of each complex pair (Im >= 0), the least stable first (largest Re s or |z|)."""
    r = r[r.imag >= -1e-12 * np.maximum(np.abs(r), 1.0)]
    return r[np.argsort(-(np.abs(r) if dt else r.real))] if r.size else r


def _roots_text(r: np.ndarray, dt: float) -> str:
    r = _upper(np.asarray(r, dtype=complex), dt)
    items = []
    for x in r[:_LISTED]:
        value = f"{x.real:.4g}{x.imag:+.4g}j" if abs(x.imag) > 0 else f"{x.real:.4g}"
        if dt:
            items.append(f"z = {value} (|z| = {abs(x):.6g}, {_hz(x, dt):.4g} Hz)")
        else:
            items.append(f"s = {value} rad/s ({_hz(x, dt):.4g} Hz)")
    more = f" and {r.size - _LISTED} more" if r.size > _LISTED else ""
    return ", ".join(items) + more


def feedback_loop_poles(P2: StateSpace, C: StateSpace | None) -> np.ndarray:
    """Poles of u = -C y, y = P2 u (continuous or discrete), solving the algebraic loop
    through D_C D_P2 exactly as the core does."""
    if C is None:
        return P2.poles()
    E = np.eye(C.n_outputs) + C.D @ P2.D
    if np.linalg.cond(E) > 1e12:
        raise DesignCheckError("the feedback loop is ill-posed: I + D_C D_P2 is singular; lower the feedback gain")
    Fp = -np.linalg.solve(E, C.D @ P2.C)  # u = Fp x_p + Fc x_c
    Fc = -np.linalg.solve(E, C.C)
    A = np.block([[P2.A + P2.B @ Fp, P2.B @ Fc],
                  [C.B @ (P2.C + P2.D @ Fp), C.A + C.B @ P2.D @ Fc]])
    return np.linalg.eigvals(A) if A.size else np.empty(0, dtype=complex)


@dataclass(frozen=True, eq=False)
class LoopCheck:
    """Poles of one feedback loop and those that fail (``dt = 0``: continuous)."""

    name: str
    dt: float
    poles: np.ndarray
    unstable: np.ndarray

    @property
    def ok(self) -> bool:
        return self.unstable.size == 0

    def __repr__(self) -> str:
        kind = "continuous" if not self.dt else f"discrete dt={self.dt:g}"
        verdict = "stable" if self.ok else f"{self.unstable.size} unstable poles"
        return f"LoopCheck({self.name}, {kind}: {verdict}, {self.poles.size} poles)"


@dataclass(frozen=True, eq=False)
class DesignCheck:
    """What :func:`check_design` found: ``problems`` holds one line per failed check."""

    loops: tuple
    zeros: np.ndarray            # continuous zeros of P2hat, the structural s = 0 ones left out
    zeros_discrete: np.ndarray   # likewise z = 1
    nonminimum_phase: np.ndarray
    nonminimum_phase_discrete: np.ndarray
    spr: SprResult | None
    problems: tuple = field(default=())

    @property
    def ok(self) -> bool:
        return not self.problems

    def raise_if_failed(self) -> "DesignCheck":
        if self.problems:
            raise DesignCheckError("; ".join(self.problems))
        return self

    def __repr__(self) -> str:
        loops = ", ".join(f"{c.name} {'continuous' if not c.dt else 'discrete'} "
                          f"{'stable' if c.ok else 'UNSTABLE'}" for c in self.loops)
        mp = "minimum phase" if not (self.nonminimum_phase.size or self.nonminimum_phase_discrete.size) \
            else "NOT minimum phase"
        spr = "SPR (43) not checked" if self.spr is None else \
            ("SPR (43) satisfied" if self.spr.satisfied else f"SPR (43) fails at {self.spr.describe_bands()}")
        verdict = "ok" if self.ok else f"{len(self.problems)} problem{'s' * (len(self.problems) > 1)}"
        return f"DesignCheck({verdict}: {loops}; P2hat {mp}; {spr})"


# -- the systems checked ------------------------------------------------------------------
def _discrete_feedback(design: SelfTuningDesign) -> StateSpace | None:
    if design.fb_sos is None:
        return None
    bank = siso_bank(sos_to_ss(design.fb_sos, design.dt, design.method), design.n_sens)
    return design.fb_gain * bank  # u = -fb_gain bank(a1), as the core runs it


def _u_columns(P: StateSpace, n_act: int) -> StateSpace:
    k = P.n_inputs - n_act
    return StateSpace(P.A, P.B[:, k:], P.C, P.D[:, k:], P.dt, P.method)


def _zeros(P: StateSpace) -> np.ndarray:
    """Transmission zeros of a square P with invertible D: eig(A - B D^-1 C); else from the
    Rosenbrock pencil (finite generalized eigenvalues)."""
    if P.n_states == 0:
        return np.empty(0, dtype=complex)
    if P.n_inputs == P.n_outputs and np.linalg.cond(P.D) < 1e12:
        return np.linalg.eigvals(P.A - P.B @ np.linalg.solve(P.D, P.C))
    import scipy.linalg

    n = P.n_states
    pencil = np.block([[P.A, P.B], [P.C, P.D]])
    E = np.zeros_like(pencil)
    E[:n, :n] = np.eye(n)
    lam = scipy.linalg.eigvals(pencil, E)
    return lam[np.isfinite(lam)]


def _drop_structural(z: np.ndarray, at: complex, count: int) -> np.ndarray:
    """z without the ``count`` zeros nearest ``at`` (the s^2 of the acceleration output)."""
    if count <= 0 or z.size == 0:
        return z
    order = np.argsort(np.abs(z - at))
    return z[np.sort(order[count:])]


def _nominal(design: SelfTuningDesign):
    model = design.model
    P2c = secondary_path_ss(model)
    P2d = _u_columns(discrete_plant(model, design.fs, design.method), design.n_act)
    Cc = design.feedback.ss() if design.feedback is not None else None
    Cd = _discrete_feedback(design)
    return P2c, P2d, Cc, Cd


def _loop(name: str, P2: StateSpace, C: StateSpace | None) -> LoopCheck:
    p = feedback_loop_poles(P2, C)
    bad = _unstable_discrete(p) if P2.is_discrete else _unstable_continuous(p)
    return LoopCheck(name, P2.dt, p, bad)


def _loop_problems(loops: list, design: SelfTuningDesign, P2c, P2d, nominal: bool) -> list[str]:
    """One line per system whose continuous or discrete loop fails: the poles, the cause, a remedy."""
    failing = [c for c in loops if not c.ok]
    if not failing:
        return []
    what = "the skyhook feedback loop" if design.feedback is not None else "the plant (no feedback)"
    where = " and ".join(
        f"{_roots_text(c.unstable, c.dt)} ("
        + ("continuous" if not c.dt else f"discrete, {design.method}, fs = {design.fs:g} Hz") + ")"
        for c in failing)
    text = f"{what} with {failing[0].name} is unstable: poles at {where}"
    if design.feedback is None:
        return [text + "; give a model whose damping D makes every mode decay"]
    return [text + "; " + _remedy(design, P2c, P2d, nominal)]


def _stable_with(design: SelfTuningDesign, feedback, P2c, P2d) -> bool:
    """Whether the continuous (if any) and discrete loops around P2 are stable with another
    SkyhookFeedback."""
    from .design import skyhook_sos

    sos, gain = skyhook_sos(feedback, design.dt, design.method)
    Cd = gain * siso_bank(sos_to_ss(sos, design.dt, design.method), design.n_sens)
    return ((P2c is None or _unstable_continuous(feedback_loop_poles(P2c, feedback.ss())).size == 0)
            and _unstable_discrete(feedback_loop_poles(P2d, Cd)).size == 0)


def _remedy(design: SelfTuningDesign, P2c, P2d, nominal: bool) -> str:
    """The likely cause and what would work, each alternative tried on the nominal loop."""
    from ..controllers import SkyhookFeedback

    fb, B = design.feedback, design.model.B
    BG = B @ fb.gain_matrix
    sym = 0.5 * (BG + BG.T)
    collocated = (np.max(np.abs(BG - BG.T)) <= 1e-9 * np.max(np.abs(BG))
                  and np.linalg.eigvalsh(sym)[0] > 0)
    parts = []
    if not collocated:
        parts.append("the skyhook gain R1^-1 is not collocated with B (B R1^-1 is not symmetric positive "
                     "definite: sensors and actuators at different places, or R1 left at its default, the identity)")
    fixes = []
    if not collocated and _stable_with(design, SkyhookFeedback(np.linalg.inv(B.T), fb.kv, fb.wi_hz), P2c, P2d):
        fixes.append("give R1 so that R1^-1 = B^T (sensors at the actuators: R1 = inv(B.T) makes this loop stable)")
    elif not collocated:
        fixes.append("give the R1 that maps the sensor signals to x1 (x1 = R1 s) with sensors at the actuators")
    for k in range(1, 7):
        kv = fb.kv * 10.0**-k
        if _stable_with(design, SkyhookFeedback(fb.R1, kv, fb.wi_hz), P2c, P2d):
            fixes.append(f"lower kv (kv = {kv:g} N s/m instead of {fb.kv:g} gives a stable loop)")
            break
    else:
        fixes.append(f"lower kv (no kv down to {fb.kv * 1e-6:g} N s/m stabilizes it)")
    fixes.append("design with feedback=None")
    if not nominal:
        fixes.append("or design from a model closer to this plant")
    return "; ".join(parts + ["what would work: " + ", or ".join(fixes)])


# -- the checks -----------------------------------------------------------------------------
def _plant_p2(design: SelfTuningDesign, plant) -> tuple[StateSpace, StateSpace]:
    """P2 of a true plant, continuous (or None) and discrete as the core would run it."""
    if isinstance(plant, MechanicalModel):
        if (plant.n_platform, plant.n_actuators) != (design.n_sens, design.n_act):
            raise ValueError(f"plant has {plant.n_platform} sensors and {plant.n_actuators} actuators; "
                             f"the design expects {design.n_sens} and {design.n_act}")
        return secondary_path_ss(plant), _u_columns(discrete_plant(plant, design.fs, design.method), design.n_act)
    P = as_state_space(plant)
    if P.n_outputs != design.n_sens or P.n_inputs not in (design.n_act, design.n_ref + design.n_act):
        raise ValueError(f"plant must map [a0 ({design.n_ref}); u ({design.n_act})] or u ({design.n_act}) to "
                         f"a1 ({design.n_sens}); got {P.n_inputs} inputs and {P.n_outputs} outputs")
    P2 = _u_columns(P, design.n_act)
    if P2.is_discrete:
        if abs(P2.dt - design.dt) > 1e-15 * design.dt:
            raise ValueError(f"plant must be discrete with dt = {design.dt:g} s (or continuous), got dt = {P2.dt:g}")
        return None, P2
    return P2, P2.discretize(design.dt, design.method)


class _Frf:
    """A measured response as a system for spr_check (continuous: measured on the rig)."""

    dt = 0.0

    def __init__(self, H):
        self.H = H

    def freqresp(self, freq_hz):
        return self.H


def _frf_response(design: SelfTuningDesign, frf):
    try:
        f, H = frf
    except (TypeError, ValueError):
        raise ValueError("frf must be a pair (freq_hz, H) with H of shape (n_sens, n_act, n_freq)") from None
    f = np.asarray(f, dtype=float)
    H = np.asarray(H, dtype=complex)
    want = (design.n_sens, design.n_act, f.size)
    if H.ndim == 3 and H.shape == (design.n_sens, design.n_ref + design.n_act, f.size):
        H = H[:, design.n_ref:]
    if H.shape != want:
        raise ValueError(f"frf's H must have shape (n_sens, n_act, n_freq) = {want} (or [P1 P2] with "
                         f"{design.n_ref + design.n_act} columns), got {H.shape}")
    if not np.all(np.isfinite(H)):
        raise ValueError("frf's H contains non-finite values; leave those frequencies out")
    return f, _Frf(H)


def _spr(design, P2hat, P2, C, f) -> SprResult:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SprWarning)  # the result carries the failing bands
        return spr_check(P2hat, P2, f, feedback=C)


_NOMINAL = weakref.WeakKeyDictionary()


def check_nominal(design: SelfTuningDesign) -> DesignCheck:
    """:func:`check_design` without a plant, computed once per design (simulate and export
    call it on every run)."""
    try:
        return _NOMINAL[design]
    except KeyError:
        result = _NOMINAL[design] = check_design(design)
        return result


def check_design(design: SelfTuningDesign, plant=None, *, frf=None, freq_hz=None) -> DesignCheck:
    """The design-time checks of ``design`` (module docstring); nothing is simulated.

    ``plant``: the true plant, a MechanicalModel or a system ``hm.as_state_space`` takes,
    [a0; u] -> a1 or u -> a1 (continuous, or discrete with the design's dt): its feedback
    loops are checked, and the SPR condition (43) of P2hat^-1 P2 on ``freq_hz`` (default
    400 log-spaced points from 0.1 Hz to the Nyquist frequency). ``frf=(freq_hz, H)``: a
    measured P2, H of shape (n_sens, n_act, n_freq), for (43) on its own grid (Remark 2).
    """
    if design.model is None:
        raise TypeError("design must be one of a MechanicalModel (hm.design_self_tuning, or hm.design of a model); "
                        "this one is of a P2hat, whose filters were checked against their pieces when designed")
    P2c, P2d, Cc, Cd = _nominal(design)
    loops = [_loop("P2hat", P2c, Cc), _loop("P2hat", P2d, Cd)]
    problems = _loop_problems(loops, design, P2c, P2d, True)

    structural = 2 * design.n_sens
    zc = _drop_structural(_zeros(P2c), 0.0, structural)
    zd = _drop_structural(_zeros(P2d), 1.0, structural)
    nmp_c, nmp_d = _unstable_continuous(zc), _unstable_discrete(zd)
    if nmp_c.size or nmp_d.size:
        where = ", ".join(filter(None, [
            f"{_roots_text(nmp_c, 0.0)} (continuous)" if nmp_c.size else "",
            f"{_roots_text(nmp_d, design.dt)} (discrete)" if nmp_d.size else ""]))
        problems.append(f"P2hat is not minimum phase: zeros at {where}, which the error filter F (31) would "
                        "invert into unstable poles; give a model whose internal coordinates are damped (D > 0 "
                        "on them) or design for a minimum-phase P2hat")

    spr = None
    if plant is not None:
        Pc, Pd = _plant_p2(design, plant)
        plant_loops = ([_loop("the plant", Pc, Cc)] if Pc is not None else []) + [_loop("the plant", Pd, Cd)]
        loops += plant_loops
        problems += _loop_problems(plant_loops, design, Pc, Pd, False)
        f = np.asarray(freq_hz, dtype=float) if freq_hz is not None else log_frequencies(0.1, design.fs / 2, 400)
        spr = _spr(design, P2c, Pc, Cc, f) if Pc is not None else _spr(design, P2d, Pd, Cd, f)
    if frf is not None:
        if spr is not None:
            raise ValueError("give a plant or an frf for the SPR check (43), not both")
        f, H = _frf_response(design, frf)
        spr = _spr(design, P2c, H, Cc, f)
    if spr is not None and not spr.satisfied:
        source = "the measured FRF" if frf is not None else "the plant"
        problems.append(f"the SPR condition (43) of P2hat^-1 P2 against {source} fails at {spr.describe_bands()}: "
                        "convergence in the mean is not guaranteed there; let N suppress those frequencies "
                        "(Remark 2) or design from a model closer to the plant")
    return DesignCheck(tuple(loops), zc, zd, nmp_c, nmp_d, spr, tuple(problems))
