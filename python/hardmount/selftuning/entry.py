"""One entry point for every plant: ``hardmount.design(plant, ...)``.

It takes a MechanicalModel or a secondary path P2hat in any form hardmount.as_state_space
accepts and picks the design that works:

- a MechanicalModel: the paper's (design_self_tuning: the generalized FIR basis, FeLMS with
  the error filter of eq. (31), whose derivative banks cancel the double zero at z = 1 of
  an accelerometer on a hard-mounted machine);
- a P2hat whose closed-loop P2cl is square, biproper and minimum phase: FeLMS with
  F = N Hout^-1 P2cl^-1 (design_general);
- a square P2cl with zeros outside the unit circle or a delay: the hybrid Fx-Fe-LMS
  (P2cl = Po Pi, docs/kernel.md);
- anything else that is stable (non-square, zeros on the unit circle): FxLMS.

It says what it picked and why in ``design.picked`` and on the ``hardmount`` logger (INFO).
``algorithm=`` and ``basis=`` choose instead; a combination that cannot work is refused
with a one-line ValueError naming the offending zeros and what would work.
"""
from __future__ import annotations

import dataclasses
import logging

from ..controllers import SkyhookFeedback
from ..lti import Zpk
from ..model import MechanicalModel
from ..plant import secondary_path_ss
from .design import design_self_tuning
from .general import BASES, UPDATES, design_general

__all__ = ["design"]

log = logging.getLogger("hardmount")
_DEFAULT_FS = 6400.0  # the paper's sample rate


def _general(p2hat, algorithm, **kw):
    try:
        return design_general(p2hat, update=algorithm, **kw)
    except ValueError as err:
        raise ValueError(str(err).replace("update=", "algorithm=")) from None


def _first_clause(err: Exception) -> str:
    return str(err).split(": use ")[0]


def design(plant, *, algorithm: str | None = None, basis: str | None = None, fs: float | None = None,
           a_hz: float = 2.0, n: int = 5, method: str = "bilinear", noise_shaping: Zpk | None = None,
           feedback="default", n_ref: int | None = None, mu_bar: float | None = None, eps: float = 1e-3,
           fir_taps: int | None = None, laguerre_pole: float | None = None, laguerre_order: int | None = None,
           kautz_poles=None, rls_forgetting: float | None = None, rls_p0: float | None = None):
    """The self-tuning controller for ``plant``: a MechanicalModel or a P2hat (u -> a1), with
    the algorithm that works picked unless ``algorithm`` ("felms", "fxlms", "hybrid") or
    ``basis`` ("generalized_fir", "tapped_delay" with ``fir_taps``, "laguerre" with
    ``laguerre_pole`` and ``laguerre_order``, "kautz" with ``kautz_poles``) say otherwise.

    ``fs`` (Hz) defaults to the paper's 6400 Hz for a MechanicalModel and to 1/dt for a
    discrete P2hat (a continuous one needs it). ``feedback``: "default" is the paper's
    skyhook for a MechanicalModel and none for a P2hat; None, a SkyhookFeedback or the
    forms design_general takes. The rest are design_self_tuning's and design_general's.
    Returns a SelfTuningDesign (the paper's path) or a GeneralDesign, either with
    ``algorithm``, ``basis`` and ``picked`` (why); hardmount.simulate (with plant= for a
    P2hat) and hardmount.export.export_controller take it.
    """
    if algorithm is not None and algorithm not in UPDATES:
        raise ValueError(f"algorithm must be one of {UPDATES} or None (picked for the plant), got {algorithm!r}")
    if basis is not None and basis not in BASES:
        raise ValueError(f"basis must be one of {BASES} or None (generalized_fir), got {basis!r}")
    entries = dict(fir_taps=fir_taps, laguerre_pole=laguerre_pole, laguerre_order=laguerre_order,
                   kautz_poles=kautz_poles)
    common = dict(a_hz=a_hz, n=n, method=method, noise_shaping=noise_shaping, mu_bar=mu_bar, eps=eps)
    if isinstance(plant, MechanicalModel):
        common["mu_bar"] = 1e-3 if mu_bar is None else mu_bar  # the paper's (Sec. 5.4)
        fb = "skyhook" if isinstance(feedback, str) and feedback == "default" else feedback
        if algorithm in (None, "felms") and basis in (None, "generalized_fir") and \
                not any(v is not None for v in entries.values()) and n_ref in (None, plant.n_floor):
            d = design_self_tuning(plant, fs=fs or _DEFAULT_FS, feedback=fb, **common)
            why = ("felms with the generalized FIR basis: the paper's design for a MechanicalModel (its error "
                   "filter's derivative banks cancel P2hat's double zero at z = 1)")
            return _said(d, why)
        fb = SkyhookFeedback.for_model(plant) if isinstance(fb, str) and fb == "skyhook" else fb
        algorithm = algorithm or "felms"
        try:
            d = _general(secondary_path_ss(plant), algorithm, basis=basis or "generalized_fir",
                         fs=fs or _DEFAULT_FS, feedback=fb, n_ref=n_ref or plant.n_floor, **common, **entries)
        except ValueError as err:
            raise ValueError(f"{err}; for a MechanicalModel, algorithm='felms' with basis='generalized_fir' is the "
                             "paper's path, whose derivative banks cancel the double zero at z = 1") from None
        return _said(d, f"{algorithm} with the {d.basis} basis, as asked, on the model's P2hat")
    from ..plant_forms import as_state_space

    P = as_state_space(plant)
    if fs is None:
        if not P.is_discrete:
            raise ValueError("a continuous P2hat needs fs= (Hz), the rate the controller runs at")
        fs = 1.0 / P.dt
    fb = None if isinstance(feedback, str) and feedback == "default" else feedback
    kw = dict(basis=basis or "generalized_fir", fs=fs, feedback=fb, n_ref=n_ref, **common, **entries)
    if algorithm is not None:
        rls = {k: v for k, v in dict(rls_forgetting=rls_forgetting, rls_p0=rls_p0).items() if v is not None}
        d = _general(P, algorithm, **kw, **rls)
        return _said(d, f"{algorithm} with the {d.basis} basis, as asked")
    try:
        d = design_general(P, update="felms", **kw)
        return _said(d, "felms: P2cl is square, biproper and minimum phase, so the error filter inverts it"
                     if d.deriv_sos is None else
                     "felms: P2hat has a double zero at s = 0 per channel (accelerometers on a hard-mounted machine) "
                     "and is otherwise minimum phase: the paper's error filter psi, s psi, s^2 psi takes it (eq. 31)")
    except ValueError as felms_err:
        refused = _first_clause(felms_err)
    try:
        d = design_general(P, update="hybrid", **kw)
        return _said(d, f"hybrid: felms was refused ({refused}); P2cl = Po Pi, Po^-1 in the error filter, the "
                        "inner factor Pi on the regressor")
    except ValueError as hybrid_err:
        refused_h = _first_clause(hybrid_err)
    d = _general(P, "fxlms", **kw)
    return _said(d, f"fxlms: felms was refused ({refused}) and so was hybrid ({refused_h})")


def _said(d, why: str):
    d = dataclasses.replace(d, picked=why)
    log.info("hardmount.design: %s", why)
    return d
