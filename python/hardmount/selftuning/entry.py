"""One entry point for every plant: ``hardmount.design(plant, ...)``.

It takes a MechanicalModel or a secondary path P2hat in any form hardmount.as_state_space
accepts and picks the design that works:

- a MechanicalModel: the paper's (design_self_tuning: the generalized FIR basis, FeLMS with
  the error filter of eq. (31), whose derivative banks cancel the double zero at z = 1 of
  an accelerometer on a hard-mounted machine);
- a continuous P2hat with the accelerometers' double zero at s = 0 per channel (the
  paper's plant as a plain state space): the paper's FeLMS with its three banks, whose
  structure holds the rigid plant's ideal feedforward w*, so that its fixed point (its
  filtered cost's) lies near the a1 optimum (not at it where the plant is flexible: the
  report's "Beyond the paper" measures how near);
- any other stable P2hat: an update whose fixed point is the causal Wiener optimum of a1
  itself (docs/kernel.md, "Update algorithms and their fixed points"): the
  delay-compensated filtered-reference RLS (mfxrls) where its N^2 cost fits the real-time
  budget at fs, else FxLMS with its step from the bound of its delay and length. The basis
  and its length come from the plant: with ``disturbance=`` (P1, a0 -> a1) the shortest
  tapped-delay line within 0.5 dB of the best a1 Wiener attenuation tried (and the
  generalized FIR), else a tapped-delay line as long as P2hat's impulse response.

FeLMS and the hybrid minimize a filtered error whose optimum, on a finite structure, is
not a1's (tens of dB off on a lightly damped plant): they are there when asked for.

It says what it picked and why in ``design.picked`` and on the ``hardmount`` logger (INFO).
``update=`` and ``basis=`` choose instead; a combination that cannot work is refused
with a one-line ValueError naming the offending zeros and what would work.
"""
from __future__ import annotations

import dataclasses
import logging

import numpy as np

from .. import _core
from ..controllers import SkyhookFeedback
from ..lti import Zpk
from ..model import MechanicalModel
from ..plant import secondary_path_ss
from .design import design_self_tuning
from ..spec import Felms, GeneralizedFir, TappedDelay, basis_spec, update_spec
from .general import _design_delay, _discrete_p2, check_integrator_order, design_general

__all__ = ["design"]

log = logging.getLogger("hardmount")
_DEFAULT_FS = 6400.0  # the paper's sample rate
#: Multiply-adds per second of the update that one core sustains with room to spare: 40 % of
#: the 2.6e9 the core's mfxrls step ran at for 64 and 200 taps (about 2.4 of it is needed by
#: 200 taps SISO at 6400 Hz: 85 000 multiply-adds a sample, 33 us).
RT_BUDGET_MACS_PER_S = 1e9
#: The tapped-delay lengths tried, and how close to the best one the pick must come (dB).
LENGTHS = (8, 16, 32, 64, 128, 256, 512)
WITHIN_DB = 0.5
#: The most weights a tried structure may have (the Wiener solve is N^2 per frequency).
MAX_TRIED_WEIGHTS = 512


def _first_clause(err: Exception) -> str:
    return str(err).split(": use ")[0]


def design(plant, *, update=None, basis=None, fs: float | None = None, a_hz: float = 2.0, n: int = 5,
           method: str = "bilinear", noise_shaping: Zpk | None = None, feedback="default", n_ref: int | None = None,
           mu_bar: float | None = None, eps: float = 1e-3, disturbance=None):
    """The self-tuning controller for ``plant``: a MechanicalModel or a P2hat (u -> a1), with
    the update that works picked unless ``update`` or ``basis`` say otherwise.

    ``update``: None (picked for the plant), a name ("felms", "fxlms", "hybrid", "mfxrls")
    or the typed object of hardmount.spec (hm.Felms, hm.Fxlms, hm.Hybrid, hm.Mfxrls, a class
    or an instance: hm.Mfxrls(rls_forgetting=..., rls_p0=...) gives the RLS constants, the
    design computes the rest). ``basis``: None (generalized_fir for a MechanicalModel,
    picked for a P2hat), "generalized_fir" or hm.GeneralizedFir() (its H from ``a_hz`` and
    ``n``), or a basis object with its entries: hm.TappedDelay(taps=...),
    hm.Laguerre(pole=..., order=...), hm.Kautz(poles=...).

    ``fs`` (Hz) defaults to the paper's 6400 Hz for a MechanicalModel and to 1/dt for a
    discrete P2hat (a continuous one needs it). ``feedback``: "default" is the paper's
    skyhook for a MechanicalModel and none for a P2hat; None, a SkyhookFeedback or the
    forms design_general takes. ``disturbance``: the path P1 from a0 to a1 (n_sens x
    n_ref: a system with ``freqresp``, any form hardmount.as_state_space takes, or a
    function of freq_hz giving (n_sens, n_ref, n_freq)), for
    picking the basis from the a1 Wiener attenuation it allows (white a0). The rest are
    design_self_tuning's and design_general's.
    Returns a SelfTuningDesign (of the model, the paper's path, or of the P2hat) with
    ``update``, ``basis`` and ``picked`` (why); hardmount.simulate (with plant= for a
    P2hat) and hardmount.export.export_controller take it.
    """
    update = None if update is None else update_spec(update, none="picked for the plant")
    basis = None if basis is None else basis_spec(basis, none="generalized_fir, or picked for a P2hat")
    n = check_integrator_order(n)
    if fs is not None and (isinstance(fs, bool) or not np.isreal(fs) or not np.isfinite(np.real(fs)) or fs <= 0):
        raise ValueError(f"fs must be the sample rate in Hz, a positive number, got {fs!r}")
    common = dict(a_hz=a_hz, n=n, method=method, noise_shaping=noise_shaping, mu_bar=mu_bar, eps=eps)
    if isinstance(plant, MechanicalModel):
        common["mu_bar"] = 1e-3 if mu_bar is None else mu_bar  # the paper's (Sec. 5.4)
        fb = "skyhook" if isinstance(feedback, str) and feedback == "default" else feedback
        if (update is None or update == Felms()) and (basis is None or basis == GeneralizedFir()) and \
                n_ref in (None, plant.n_floor):
            d = design_self_tuning(plant, fs=fs or _DEFAULT_FS, feedback=fb, **common)
            why = ("felms with the generalized FIR basis: the paper's design for a MechanicalModel (its error "
                   "filter's derivative banks cancel P2hat's double zero at z = 1)")
            return _said(d, why)
        fb = SkyhookFeedback.for_model(plant) if isinstance(fb, str) and fb == "skyhook" else fb
        update = update or Felms()
        try:
            d = design_general(secondary_path_ss(plant), update=update, basis=basis or GeneralizedFir(),
                               fs=fs or _DEFAULT_FS, feedback=fb, n_ref=n_ref or plant.n_floor, **common)
        except ValueError as err:
            raise ValueError(f"{err}; for a MechanicalModel, update='felms' with basis='generalized_fir' is the "
                             "paper's path, whose derivative banks cancel the double zero at z = 1") from None
        return _said(d, f"{update.name} with the {d.basis} basis, as asked, on the model's P2hat")
    from ..plant_forms import as_state_space

    _design_delay(plant, None if fs is None else 1.0 / fs)  # before its delay is built as states
    P = as_state_space(plant, None if fs is None else 1.0 / fs)  # fs gives a dt=True system its sample time
    if fs is None:
        if not P.is_discrete:
            raise ValueError("a continuous P2hat needs fs= (Hz), the rate the controller runs at")
        fs = 1.0 / P.dt
    fb = None if isinstance(feedback, str) and feedback == "default" else feedback
    kw = dict(basis=basis or GeneralizedFir(), fs=fs, feedback=fb, n_ref=n_ref, **common)
    if update is None:
        return _a1_optimal(P, kw, basis, disturbance)
    d = design_general(P, update=update, **kw)
    return _said(d, f"{update.name} with the {d.basis} basis, as asked")


def _paper_felms(P, kw):
    """The paper's FeLMS where P2hat carries the accelerometers' double zero at s = 0 per
    channel (its three banks); None elsewhere."""
    if kw["basis"] != GeneralizedFir():
        return None
    try:
        d = design_general(P, update="felms", **kw)
    except ValueError:
        return None
    return d if d.deriv_sos is not None else None


def _rls_fits(n_weights: int, n_sens: int, fs: float) -> bool:
    return n_sens * (2 * n_weights**2 + 3 * n_weights) * fs <= RT_BUDGET_MACS_PER_S


def _impulse_spans(P, limit: int = 65536, chunk: int = 8192) -> tuple[int, int]:
    """(delay, length) of a discrete P2hat's impulse response over all elements: the first and
    the last sample above 1 % of its peak (the length counted from sample 0, so with the
    delay), up to ``limit`` samples, ended 64 samples after the response fell below 1e-6 of
    its peak. The responses run in the core (``_core.ss_filter``), ``chunk`` samples at a
    time: a lightly damped mode rings for tens of thousands of samples."""
    n_in = P.B.shape[1]
    if P.A.shape[0] == 0 or n_in == 0:
        return 0, 1
    x = np.zeros((n_in, P.A.shape[0]))
    peaks = []
    for start in range(0, limit, chunk):
        m = min(chunk, limit - start)
        h = np.zeros(m)
        for j in range(n_in):
            u = np.zeros((n_in, m))
            if start == 0:
                u[j, 0] = 1.0
            y, x[j] = _core.ss_filter(P.A, P.B, P.C, P.D, u, x0=x[j])
            h = np.maximum(h, np.max(np.abs(y), axis=0))
        peaks.append(h)
        h = np.concatenate(peaks)
        if h.size > 64:  # the first sample k >= 64 whose last 64 lie below 1e-6 of the peak so far
            recent = np.lib.stride_tricks.sliding_window_view(h, 64).max(axis=1)[1:]  # samples 64, 65, ...
            quiet = np.flatnonzero(recent < 1e-6 * np.maximum.accumulate(h)[64:])
            if quiet.size:
                h = h[: 64 + quiet[0] + 1]
                break
    above = np.flatnonzero(h > 0.01 * np.max(h)) if np.max(h) > 0 else np.array([0])
    return int(above[0]), int(above[-1]) + 1


def _disturbance_response(disturbance, design):
    """P1 with the feedback loop closed, as wiener_weights takes it: a callable of freq_hz."""
    from ..plant_forms import as_state_space

    if callable(disturbance) and not hasattr(disturbance, "freqresp"):
        D = disturbance  # a function of freq_hz, as wiener_weights takes it
    else:
        D = (disturbance if hasattr(disturbance, "freqresp") else as_state_space(disturbance)).freqresp

    def response(f):
        P1 = D(f)
        if design.fb_gain is None:
            return P1
        P2 = np.moveaxis(design.p2hat.freqresp(f), -1, 0)
        C = np.moveaxis(design.feedback_freqresp(f), -1, 0)
        return np.moveaxis(np.linalg.solve(np.eye(P2.shape[1]) + P2 @ C, np.moveaxis(P1, -1, 0)), 0, -1)
    return response


def _a1_attenuation(design, P1) -> float:
    from .wiener import wiener_weights

    opt = wiener_weights(design.kernel_arguments(), P1=P1, S=design.p2cl_freqresp, dt=design.dt,
                         cost="plant", n_freq=2**12)
    return opt.attenuation_db if opt.J0 > 0 else 0.0  # no disturbance: nothing to take off


def _a1_optimal(P, kw, basis, disturbance):
    """The default for a P2hat (module doc): an update with the a1 optimum as its fixed point,
    on a basis picked from the plant."""
    paper = _paper_felms(P, kw) if basis is None else None
    if paper is not None:
        return _said(paper, "felms: P2hat has a double zero at s = 0 per channel (accelerometers on a "
                     "hard-mounted machine) and is otherwise minimum phase: the paper's error filter psi, s psi, "
                     "s^2 psi takes it (eq. 31); its structure holds the rigid plant's ideal feedforward w*, so its "
                     "fixed point, its filtered cost's, lies near the a1 optimum, not at it where the plant is "
                     "flexible")
    fs, ns = kw["fs"], P.n_outputs
    delay, span = _impulse_spans(_discrete_p2(P, 1.0 / fs, kw["method"]))
    if basis is not None:
        candidates = [{}]
        how = f"the {basis.name} basis, as asked"
    elif disturbance is None:
        # Without P1 the length the optimum needs is unknown (P2hat's own impulse response
        # says little: a 1 % mode rings for thousands of samples while the controller, which
        # cancels P1 against it, may need ten taps): 32 taps past P2hat's delay.
        taps = int(min(2 ** int(np.ceil(np.log2(delay + 32))), 256))
        candidates = [dict(basis=TappedDelay(taps=taps))]
        how = (f"a tapped-delay line of {taps} taps (32 past P2hat's delay of {delay} samples; its impulse response "
               f"lasts {span}); give disturbance= (P1) to pick the basis from the a1 Wiener attenuation")
    else:
        # The lengths whose RLS fits the real-time budget at fs (and the Wiener solve's size).
        n_ref = kw.get("n_ref") or ns
        fits = [L for L in LENGTHS if L * n_ref * P.n_inputs <= MAX_TRIED_WEIGHTS
                and _rls_fits(L * n_ref * P.n_inputs, ns, fs)]
        candidates = [dict(basis=TappedDelay(taps=L)) for L in fits] + [dict(basis=GeneralizedFir())]
        how = None
    tried = []
    for c in candidates:
        ckw = {**kw, **c}
        try:
            d = design_general(P, update="mfxrls", **ckw)
            if not _rls_fits(d.n_weights, ns, fs):
                # FxLMS at eq. (45)'s default step: no bound on its step from the delay holds
                # for MIMO (a tenth of the SISO one, 0.2, diverged on a 2x2 platform).
                d = design_general(P, update="fxlms", **ckw)
        except ValueError as err:
            tried.append((c, None, str(err)))
            continue
        att = _a1_attenuation(d, _disturbance_response(disturbance, d)) if disturbance is not None else None
        tried.append((c, d, att))
    ok = [(c, d, att) for c, d, att in tried if d is not None]
    if not ok:
        raise ValueError(f"no default design works for this P2hat: {tried[0][2]}")
    if disturbance is not None:
        best = max(att for _, _, att in ok)
        if best < WITHIN_DB:
            raise ValueError(f"no structure tried takes even {WITHIN_DB} dB off a1 (best {best:.2f} dB): the reference "
                             "sensors do not see the disturbance early enough for feedforward; check which sensors "
                             "lead, or give basis= to try another")
        pick = next((c, d, att) for c, d, att in ok if att >= best - WITHIN_DB)
        listed = ", ".join(f"{_label(c)} {att:.1f} dB" for c, _, att in ok)
        how = (f"{_label(pick[0])}: the shortest within {WITHIN_DB} dB of the best a1 Wiener attenuation tried "
               f"({listed})")
        d = dataclasses.replace(pick[1], a1_wiener_db=float(pick[2]))
    else:
        d = ok[0][1]
    why = ("mfxrls (delay-compensated filtered-reference RLS): its fixed point is the a1 optimum and it gets there "
           "in a few times N samples whatever the delay" if d.update == "mfxrls" else
           f"fxlms (its fixed point is the a1 optimum; RLS's N^2 = {d.n_weights ** 2} would not fit the real-time "
           f"budget at {fs:g} Hz) with mu_bar {d.mu_bar:g}, eq. (45)'s default: slow, raise it with care")
    return _said(d, f"{why}; basis: {how}")


def _label(c: dict) -> str:
    return f"{c['basis'].taps} taps" if isinstance(c["basis"], TappedDelay) else c["basis"].name


def _said(d, why: str):
    d = dataclasses.replace(d, picked=why)
    log.info("hardmount.design: %s", why)
    return d
