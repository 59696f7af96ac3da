"""Section 6 of the paper on the virtual rig: Figs. 10 and 11 and their claims, for the paper's
model or any other: the rig shakes and measures the axes the model has (hardmount.experiment)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.ndimage

from ..experiment import VirtualRig, run_experiment
from ..model import stewart_flexible
from ..plots import legend_outside, new_figure
from .claims import Claim, count_word, is_paper_model

__all__ = ["ExperimentStudy", "run_experiment_study"]

ORDERS = (1, 3, 5)
CONFIGS = ("passive", "feedback", "ff_n1", "ff_n3", "ff_n5", "model_based_nominal")
LABELS = {"passive": "passive", "feedback": "feedback (5)", "ff_n1": "FB + self-tuned FF, n = 1",
          "ff_n3": "FB + self-tuned FF, n = 3", "ff_n5": "FB + self-tuned FF, n = 5",
          "model_based_nominal": "FB + model-based FF (nominal), n = 5"}
STYLES = {"passive": {"color": "tab:blue", "linestyle": "--"}, "feedback": {"color": "tab:blue"},
          "ff_n1": {"color": "k", "linestyle": ":"}, "ff_n3": {"color": "k", "linestyle": "-."},
          "ff_n5": {"color": "k"}, "model_based_nominal": {"color": "tab:red", "linestyle": "--"}}
F_PLOT = (0.5, 3000.0)
COHERENCE_MIN = 0.8  # H1 estimates with a lower multiple coherence are drawn faint, not as data
N_LOG_GRID = 300  # results.json keeps the curves at about this many log-spaced frequencies
# (tuning, measurement) in seconds of the full study and of the shortened one (--quick)
FULL_DURATIONS = (200.0, 60.0)
QUICK_DURATIONS = (10.0, 8.0)


def log_grid_indices(f: np.ndarray, n: int = N_LOG_GRID) -> np.ndarray:
    """Indices of the bins nearest to ``n`` log-spaced frequencies over f[0]..f[-1] (each once)."""
    grid = np.geomspace(f[0], f[-1], n)
    idx = np.searchsorted(f, grid).clip(1, f.size - 1)
    idx = np.where(np.abs(f[idx - 1] - grid) < np.abs(f[idx] - grid), idx - 1, idx)
    return np.unique(idx)


@dataclass
class ExperimentStudy:
    result: object
    rig: VirtualRig
    claims: list = field(default_factory=list)
    figures: dict = field(default_factory=dict)
    durations: tuple = FULL_DURATIONS  # (tuning, measurement) in seconds

    def _f(self):
        f = self.result.frf["passive"].freq_hz
        return (f >= F_PLOT[0]) & (f <= F_PLOT[1])

    def pairs(self) -> list[tuple[int, int]]:
        """(output, input) index pairs of the transmissibility from an axis to the same axis
        (the diagonal of Fig. 11); every pair where no measured axis is also an excited one."""
        axes, outs = tuple(self.result.axes), tuple(self.result.outputs)
        same = [(outs.index(a), j) for j, a in enumerate(axes) if a in outs]
        return same or [(i, j) for i in range(len(outs)) for j in range(len(axes))]

    def pair_names(self) -> list[str]:
        return [f"{self.result.outputs[i]}/{self.result.axes[j]}" if self.result.outputs[i] != self.result.axes[j]
                else self.result.axes[j] for i, j in self.pairs()]

    def results(self, decimate: bool = True) -> dict:
        """Figs. 10 and 11 as lists; with ``decimate`` on a log grid of about N_LOG_GRID
        frequencies (results.json), else at every FFT bin (results.npz)."""
        frf = self.result.frf
        keep = np.flatnonzero(self._f())
        if decimate:
            keep = keep[log_grid_indices(frf["passive"].freq_hz[keep])]
        f = frf["passive"].freq_hz[keep]

        def db(name):
            return 20 * np.log10(np.abs(frf[name].H[:, :, keep]))

        o, i = self.pairs()[0]
        fig10 = {"freq_hz": f.tolist()}
        for c in self.configs():
            fig10[f"{c}_db"] = db(c)[o, i].tolist()
            fig10[f"coherence_{c}"] = frf[c].coherence[o, keep].tolist()
        fig11 = {"freq_hz": f.tolist(), "axes": list(self.result.axes), "outputs": list(self.result.outputs)}
        for c in ("passive", "feedback", "ff_n5"):
            fig11[f"{c}_db"] = db(c).tolist()
            fig11[f"coherence_{c}"] = frf[c].coherence[:, keep].tolist()
        meta = dict(self.result.meta)
        full = frf["passive"].freq_hz
        meta.update({"perturbation": self.rig.true.name, "n_averages": float(frf["passive"].n_averages),
                     "resolution_hz": float(full[1] - full[0]), "coherence_min": COHERENCE_MIN})
        return {"fig10": fig10, "fig11": fig11, "experiment": meta}

    def configs(self) -> tuple:
        return tuple(c for c in CONFIGS if c in self.result.frf)


def _db(est, i, j):
    return 20 * np.log10(np.abs(est.H[i, j]))


def _smooth(x, bins=9):
    """Running median over ``bins`` frequency bins: H1 estimates scatter from bin to bin."""
    return scipy.ndimage.median_filter(x, size=bins, mode="nearest")


def run_experiment_study(quick: bool = False, progress=None, model=None) -> ExperimentStudy:
    """Sec. 6 on the virtual rig of ``model`` (default: the paper's Appendix E model)."""
    model = model or stewart_flexible()
    rig = VirtualRig.paper(model)
    tune_s, measure_s = QUICK_DURATIONS if quick else FULL_DURATIONS
    res = run_experiment(rig, orders=ORDERS, tune_s=tune_s, measure_s=measure_s, progress=progress)
    study = ExperimentStudy(res, rig, durations=(tune_s, measure_s))
    study.claims = _claims(study, quick)
    study.figures = _figures(study)
    return study


def _claims(s: ExperimentStudy, quick: bool) -> list[Claim]:
    frf = s.result.frf
    f = frf["passive"].freq_hz
    band = (f >= 2) & (f <= 300)
    note_q = " (quick run: short tuning and measurement)" if quick else ""
    tune_s, measure_s = s.durations
    pairs, names = s.pairs(), s.pair_names()
    reduction, median = [], []
    for i, j in pairs:
        red = _db(frf["feedback"], i, j) - _db(frf["ff_n5"], i, j)
        reduction.append(float(_smooth(red)[band].max()))
        median.append(float(np.median(red[band])))
    outs = s.result.outputs
    poor = {outs[i]: float(np.mean(frf["ff_n5"].coherence[i, band] < COHERENCE_MIN))
            for i in sorted({i for i, _ in pairs})}
    poor_text = ", ".join(f"{k} {100 * v:.0f} %" for k, v in poor.items())
    claims = [Claim(
        "exp_reduction_up_to_40db",
        f"On the diagonal ({', '.join(names)}) the transmissibility drops up to 40 dB below feedback only between 2 "
        "and 300 Hz, a limit attributed to sensor filtering (Figs. 5, 10-11).",
        {"largest": dict(zip(names, [round(r, 1) for r in reduction])),
         "median": dict(zip(names, [round(m, 1) for m in median]))},
        "largest reduction 40 dB +- 8 dB on each axis", bool(all(abs(r - 40) <= 8 for r in reduction)), "Sec. 6",
        "Largest 9-bin running median of |T_FB| / |T_FF,n=5| in dB over 2-300 Hz, and the plain median, from H1 "
        "estimates of measured (filtered, noisy) a0 and a1. Where the virtual rig goes deeper than 40 dB, the "
        "self-tuned weights have absorbed part of the sensor filters' phase in the band N weights (10-160 Hz): "
        "both sensor sets carry the same filters, and with sensor noise 60 dB below the floor motion nothing "
        "else limits the cancellation there. Fig. 5's floor (filters in P2 only, model-based weights) is not "
        "a hard limit for a tuned controller; the real rig's 40 dB must then include effects this rig leaves "
        "out (noisier sensors, unmodeled dynamics, nonlinearity). Share of the 2-300 Hz bins where the n = 5 "
        f"estimate's multiple coherence is below {COHERENCE_MIN:g} (drawn faint in Figs. 10-11): {poor_text}; "
        "there the output is mostly sensor noise and a single bin says little, hence the running median."
        + note_q, unit="dB", paper_only=True,
        needs_full_run=f"the depth of the cancellation grows with the tuning time and has not levelled off after "
                       f"{tune_s:g} s (the full run tunes for {FULL_DURATIONS[0]:g} s)")]
    low = f < 2.0
    excess = [float(np.max(_db(frf["ff_n5"], i, j)[low] - _db(frf["passive"], i, j)[low])) for i, j in pairs]
    claims.append(Claim(
        "exp_low_frequency_worse_than_passive",
        "Below 2 Hz the controlled system is slightly worse than passive (weak integrators, Sec. 6).",
        dict(zip(names, [round(e, 2) for e in excess])), "0 < largest excess over passive below 2 Hz < 6 dB",
        bool(all(0 < e < 6 for e in excess)), "Sec. 6",
        f"Largest excess over the H1 bins below 2 Hz (resolution {f[1] - f[0]:.2f} Hz), n = 5; the same statistic "
        "as the model-based claim of Fig. 3, which peaks near 0.7 Hz and turns negative above about 1.3 Hz."
        + note_q, unit="dB",
        needs_full_run=f"below 2 Hz the {measure_s:g} s measurement has {int(np.sum(low))} H1 bins and the weights' "
                       f"slow damping half has not converged in {tune_s:g} s of tuning (the full run: "
                       f"{FULL_DURATIONS[0]:g} s tuning, {FULL_DURATIONS[1]:g} s measurement)"))
    better = [float(np.median((_db(frf["ff_n5"], i, j) - _db(frf["model_based_nominal"], i, j))[band]))
              for i, j in pairs]
    claims.append(Claim(
        "exp_self_tuned_beats_model_based",
        "Self-tuned feedforward outperforms model-based feedforward built from the nominal parameters (Sec. 6).",
        dict(zip(names, [round(b, 1) for b in better])), "median of |T_ST| - |T_MB| over 2-300 Hz < 0 dB",
        bool(all(b < 0 for b in better)), "Sec. 6",
        f"True plant: {s.rig.true.name}; the model-based controller uses the nominal "
        + ("Appendix E values." if is_paper_model(s.rig.nominal) else f"values of {s.rig.nominal.name}.")
        + note_q, unit="dB"))
    mid = (f >= 3) & (f <= 10)
    o, i = pairs[0]
    T1 = f"T_{s.result.outputs[o]}{s.result.axes[i]}"
    level = {n: float(np.median(_db(frf[f"ff_n{n}"], o, i)[mid])) for n in ORDERS}
    claims.append(Claim(
        "exp_higher_n_more_rolloff", "Higher-order weak integrators give stronger roll-off beyond a = 2 Hz (Fig. 10).",
        {f"n{n}": round(v, 1) for n, v in level.items()}, f"|{T1}| over 3-10 Hz: n = 1 > n = 3 > n = 5",
        bool(level[1] > level[3] > level[5]), "Sec. 6", f"Median of |{T1}| in dB over 3-10 Hz." + note_q,
        unit="dB"))
    return claims


def _masked(db: np.ndarray, coherence: np.ndarray):
    """(good, poor): the curve where the coherence reaches COHERENCE_MIN and where it does not
    (NaN elsewhere); the poor piece extends one bin into the good one so that the two join."""
    def widen(m):
        return m | np.r_[m[1:], False] | np.r_[False, m[:-1]]

    ok = coherence >= COHERENCE_MIN
    return np.where(ok, db, np.nan), np.where(widen(~ok), db, np.nan)


def _draw(ax, f, db, coherence, label, style):
    good, poor = _masked(db, coherence)
    ax.semilogx(f, good, label=label, **style)
    ax.semilogx(f, poor, **{**style, "alpha": 0.2, "lw": 0.8})


def _figures(s: ExperimentStudy) -> dict:
    frf = s.result.frf
    keep = s._f()
    f = frf["passive"].freq_hz[keep]
    (o, i), first = s.pairs()[0], s.pair_names()[0]
    fig, (ax, axc) = new_figure(2, 1, figsize=(8.0, 6.0), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    for c in CONFIGS:
        _draw(ax, f, _db(frf[c], o, i)[keep], frf[c].coherence[o, keep], LABELS[c], STYLES[c])
        axc.semilogx(f, frf[c].coherence[o, keep], **STYLES[c])
    axc.axhline(COHERENCE_MIN, color="tab:red", lw=0.8, label=f"threshold {COHERENCE_MIN:g}")
    ax.set_ylabel(rf"$|T_{{{s.result.outputs[o]}{s.result.axes[i]}}}|$ [dB]")
    ax.set_title(f"Fig. 10: measured transmissibility in {first} (virtual rig)")
    legend_outside(ax)
    axc.set_ylabel(r"coherence $\gamma^2$")
    axc.set_xlabel("frequency [Hz]")
    axc.set_ylim(0, 1.05)
    legend_outside(axc)
    for a in (ax, axc):
        a.grid(True, which="both", alpha=0.3)
    m = s.result.meta
    figs = {"fig10": (fig, f"H1 estimates (Welch, {frf['passive'].n_averages:.0f} averages, "
                           f"{f[1] - f[0]:.2f} Hz resolution) from measured a0 to measured a1, "
                           f"{count_word(len(s.result.axes))} uncorrelated PRBS on {', '.join(s.result.axes)}, sensor "
                           f"filters and white sensor noise (std {m['sigma_n0']:g}); "
                           f"tuned {m['tune_s']:g} s, then frozen. Where the multiple coherence of "
                           f"{s.result.outputs[o]} is below "
                           f"{COHERENCE_MIN:g} the estimate is drawn faint: it is not a measurement there. "
                           "Lower panel: that coherence.")}
    names, outs = s.result.axes, s.result.outputs
    n_out, n_in = len(outs), len(names)
    dbs = {c: np.stack([[_db(frf[c], i, j)[keep] for j in range(n_in)] for i in range(n_out)])
           for c in ("passive", "feedback", "ff_n5")}
    good = np.concatenate([_masked(dbs[c][i, j], frf[c].coherence[i, keep])[0]
                           for c in dbs for i in range(n_out) for j in range(n_in)])
    lo, hi = np.nanpercentile(good, 0.5), np.nanmax(good)
    fig, axes = new_figure(n_out, n_in, figsize=(max(10.0 * n_in / 3, 6.0), max(8.0 * n_out / 3, 4.5)), sharex=True,
                           sharey=True, squeeze=False)
    for i in range(n_out):
        for j in range(n_in):
            a = axes[i, j]
            for c in ("passive", "feedback", "ff_n5"):
                _draw(a, f, dbs[c][i, j], frf[c].coherence[i, keep], LABELS[c], STYLES[c])
            a.set_title(f"{outs[i]} / {names[j]}")
            a.grid(True, which="both", alpha=0.3)
            if j == 0:
                a.set_ylabel(f"|T| to {outs[i]} [dB]")
            if i == n_out - 1:
                a.set_xlabel("frequency [Hz]")
    axes[0, 0].set_ylim(10 * np.floor(lo / 10) - 10, 10 * np.ceil(hi / 10) + 10)
    legend_outside(fig, where="below")
    fig.suptitle(f"Fig. 11: measured {n_out}x{n_in} transmissibility (output / input), n = 5")
    figs["fig11"] = (fig, "Rows are the measured platform axes, columns the floor axes; dB of the H1 estimate, "
                          "one y-range for all panels. Off-diagonal terms mix units (m vs rad). Where the "
                          f"output's multiple coherence is below {COHERENCE_MIN:g} the estimate is drawn faint.")
    return figs


