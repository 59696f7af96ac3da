"""Sections 2-4 of the paper in the frequency domain: Figs. 3, 4, 5, 6 and their claims."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..analysis import log_frequencies, model_based_transmissibility, transmissibility
from ..controllers import (
    ApproximateFeedforward,
    SkyhookFeedback,
    WeakIntegrator,
    WienerFeedforward,
    sensor_conditioning_filter,
)
from ..lti import siso_bank
from ..model import MechanicalModel, stewart_flexible
from ..plant import primary_path_ss, secondary_path_ss
from ..plots import plot_bode_siso, plot_max_singular_value
from .claims import Claim

__all__ = ["FrequencyStudy", "run_frequency_study"]

ORDERS = (1, 3, 5)
PASSIVE = {"color": "tab:blue", "linestyle": "--"}
FEEDBACK = {"color": "tab:blue"}
FF_STYLES = {1: {"color": "k", "linestyle": ":"}, 3: {"color": "k", "linestyle": "-."},
             5: {"color": "k"}}


@dataclass
class FrequencyStudy:
    """Computed curves (dB of the largest singular value of T) and the claims they support."""

    freq_hz: np.ndarray
    curves: dict
    fig4: dict
    claims: list = field(default_factory=list)
    figures: dict = field(default_factory=dict)

    def results(self) -> dict:
        c, f = self.curves, self.freq_hz.tolist()
        return {
            "fig3": {"freq_hz": f, "passive_db": c["passive"].tolist(), "feedback_db": c["feedback"].tolist(),
                     **{f"ff_n{n}_db": c[f"ff_n{n}"].tolist() for n in ORDERS}},
            "fig4": {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.fig4.items()},
            "fig5": {"freq_hz": f, "ff_n5_sensor_filter_db": c["ff_n5_sensor_filter"].tolist()},
            "fig6": {"freq_hz": f, "ff_n5_err1_db": c["ff_n5_err1"].tolist(),
                     "ff_n5_err10_db": c["ff_n5_err10"].tolist()},
        }


def _band(f, lo, hi):
    return (f >= lo) & (f <= hi)


def run_frequency_study(model: MechanicalModel | None = None, a_hz: float = 2.0,
                        kv: float = 2000.0, wi_hz: float = 1 / (2 * np.pi), n_freq: int = 400,
                        progress=None) -> FrequencyStudy:
    """Transmissibilities of Figs. 3, 5, 6, the controller Bode plot of Fig. 4, and the claims."""
    model = model or stewart_flexible()
    step = progress.step if progress is not None else (lambda _: None)
    f = log_frequencies(0.1, 3000.0, n_freq)
    P1, P2 = primary_path_ss(model), secondary_path_ss(model)
    fb = SkyhookFeedback.for_model(model, kv, wi_hz)

    def sv_db(P2_, C_FB=None, C_FF=None):
        return transmissibility(P1, P2_, f, C_FB=C_FB, C_FF=C_FF).max_singular_value_db()

    step("Fig. 3: transmissibility, passive / feedback / feedforward n = 1, 3, 5")
    curves = {"passive": sv_db(P2), "feedback": sv_db(P2, fb)}
    ffs = {n: ApproximateFeedforward.for_model(model, a_hz, n) for n in ORDERS}
    def model_based_db(ff):
        return model_based_transmissibility(P1, P2, ff, f, C_FB=fb).max_singular_value_db()

    for n in ORDERS:
        curves[f"ff_n{n}"] = model_based_db(ffs[n])

    step("Fig. 4: Bode plots of C_FF,n(1,1) and the Wiener controller")
    wiener = WienerFeedforward.for_model(model)
    fig4 = {"freq_hz": f, "wiener": wiener.freqresp(f)[0, 0]}
    for n in ORDERS:
        fig4[f"ff_n{n}"] = ffs[n].freqresp(f)[0, 0]

    step("Fig. 5: sensor conditioning filters in P2")
    sensor = siso_bank(sensor_conditioning_filter().ss(), model.n_platform)
    P2_filtered = sensor * P2
    curves["ff_n5_sensor_filter"] = sv_db(P2_filtered, fb, ffs[5])

    step("Fig. 6: 1 % and 10 % parameter errors")
    curves["ff_n5_err1"] = model_based_db(ApproximateFeedforward.for_model(model, a_hz, 5, rel_error=-0.01))
    curves["ff_n5_err10"] = model_based_db(ApproximateFeedforward.for_model(model, a_hz, 5, rel_error=-0.1))

    fig4_json = {"freq_hz": f}
    for k in ("wiener", *(f"ff_n{n}" for n in ORDERS)):
        fig4_json[f"{k}_mag_db"] = 20 * np.log10(np.abs(fig4[k]))
        fig4_json[f"{k}_phase_deg"] = np.degrees(np.unwrap(np.angle(fig4[k])))
    study = FrequencyStudy(f, curves, fig4_json)
    study.claims = _claims(model, f, curves, ffs, a_hz)
    study.figures = _figures(f, curves, fig4)
    return study


def _claims(model, f, c, ffs, a_hz) -> list[Claim]:
    claims = []
    modes = model.natural_frequencies_hz()[: model.n_platform]
    claims.append(Claim(
        "suspension_modes", "The six suspension modes lie between 15 and 45 Hz (Sec. 2).",
        [round(float(modes.min()), 2), round(float(modes.max()), 2)], "15 Hz <= modes <= 45 Hz",
        bool(modes.min() >= 15 and modes.max() <= 45), "Sec. 2",
        "Undamped natural frequencies of the flexible model, sqrt(eig(Kf, Mf)).", unit="Hz", paper_only=True,
    ))
    band = _band(f, 10 * a_hz, 100 * a_hz)
    for n in ORDERS:
        slope = np.polyfit(np.log10(f[band]), (c[f"ff_n{n}"] - c["feedback"])[band], 1)[0]
        claims.append(Claim(
            f"rolloff_n{n}",
            f"With feedforward (n = {n}) T rolls off n x 20 = {20 * n} dB/decade faster than feedback only beyond a (Fig. 3, eq. 20).",
            round(float(slope), 2), f"{-20 * n} dB/decade +- 5 %",
            bool(abs(slope + 20 * n) <= 0.05 * 20 * n), "Sec. 4.1",
            "Least-squares slope of sigma_max(T_FF) - sigma_max(T_FB) in dB over log10 f, 10a to 100a (20-200 Hz).",
            unit="dB/decade",
        ))
    errs = []
    for n in ORDERS:
        ff = ffs[n]
        from_realization = ff.ss().dcgain()
        errs.append(np.max(np.abs(from_realization - ff.static_gain())) / np.max(np.abs(ff.static_gain())))
        w = WeakIntegrator(a_hz, n)
        h0 = w.H_ss().dcgain()[0, 0]
        errs.append(abs(h0 - n / w.a) / (n / w.a))
    claims.append(Claim(
        "static_gain", "Static gains C_FF,n(0) = -(n/a)^2 Kbar (21) and H(0) = n/a (22), n = 1, 3, 5.",
        float(f"{max(errs):.3g}"), "relative error < 1e-9", bool(max(errs) < 1e-9), "Sec. 4.1",
        "DC gain of the state-space realizations against the closed forms (largest relative error).",
    ))
    low = f < a_hz
    worse = [float((c[f"ff_n{n}"] - c["passive"])[low].max()) for n in ORDERS]
    claims.append(Claim(
        "low_frequency_deterioration",
        "Below a (2 Hz) the feedforward makes T slightly worse than passive (Fig. 3).",
        [round(w, 2) for w in worse], "0 < excess over passive < 6 dB for n = 1, 3, 5",
        bool(all(0 < w < 6 for w in worse)), "Sec. 4.1",
        "Largest excess of sigma_max(T_FF,n) over sigma_max(T_passive) below 2 Hz, for n = 1, 3, 5.", unit="dB",
    ))
    band = _band(f, 10.0, 300.0)
    for key, level in (("ff_n5_err1", -40.0), ("ff_n5_err10", -20.0)):
        rel = float(np.median((c[key] - c["feedback"])[band]))
        pct = 1 if key.endswith("err1") else 10
        claims.append(Claim(
            f"parameter_error_{pct}pct",
            f"A {pct} % error in Dbar, Kbar limits the reduction to about {level:.0f} dB relative to feedback only (Fig. 6).",
            round(rel, 2), f"{level:.0f} dB +- 2 dB", bool(abs(rel - level) <= 2), "Sec. 4.2.3",
            "Median over 10-300 Hz of sigma_max(T) with the scaled parameters minus feedback only, n = 5.",
            unit="dB",
        ))
    dev = c["ff_n5_sensor_filter"] - c["ff_n5"]
    above = (dev > 3) & (f > a_hz)
    onset = float(f[np.argmax(above)]) if above.any() else float("nan")
    claims.append(Claim(
        "sensor_filter_onset",
        "Sensor filtering limits the reduction beyond about 4 Hz (Fig. 5).",
        round(onset, 2), "onset between 2 and 8 Hz", bool(2 <= onset <= 8), "Sec. 4.2.2",
        "First frequency above a where the filtered n = 5 curve lies 3 dB above the unfiltered one.", unit="Hz",
    ))
    band = _band(f, 4.0, 300.0)
    floor = float(np.median((c["ff_n5_sensor_filter"] - c["feedback"])[band]))
    claims.append(Claim(
        "sensor_filter_floor",
        "With sensor filtering the reduction saturates near 40 dB relative to feedback only (Sec. 6, Fig. 5).",
        round(floor, 2), "median -40 dB +- 10 dB over 4-300 Hz", bool(abs(floor + 40) <= 10), "Sec. 4.2.2 / 6",
        "The residual 1 - F_hp F_lp has a notch at sqrt(f_hp f_lp) = 17 Hz, where the two filter phase "
        "errors cancel, so the floor is not flat; the median over the band is reported.", unit="dB",
    ))
    peak_p, peak_fb = float(c["passive"].max()), float(c["feedback"].max())
    claims.append(Claim(
        "skyhook_damps_suspension",
        "Skyhook feedback (5) damps the suspension modes (Sec. 2.2).",
        {"passive_peak_db": round(peak_p, 2), "feedback_peak_db": round(peak_fb, 2)},
        "feedback peak at least 20 dB below the passive peak", bool(peak_p - peak_fb >= 20), "Sec. 2.2",
        "Peaks of sigma_max(T) over 0.1-3000 Hz.",
    ))
    return claims


def _ylim(*curves, top: float = 40.0) -> tuple[float, float]:
    """From 10 dB below the lowest curve's floor (rounded to 20 dB) to ``top``: every curve,
    the n = 5 one included, stays visible down to its floor."""
    low = min(float(np.min(c)) for c in curves)
    return (20.0 * np.floor((low - 10.0) / 20.0), top)


def _figures(f, c, fig4) -> dict:
    base = [(f, c["passive"], "passive", PASSIVE), (f, c["feedback"], "feedback (5)", FEEDBACK)]
    ff = [(f, c[f"ff_n{n}"], f"FB + FF (15), n = {n}", FF_STYLES[n]) for n in ORDERS]
    figs = {}
    fig, _ = plot_max_singular_value(base + ff, title="Fig. 3: transmissibility",
                                     ylim=_ylim(*(x[1] for x in base + ff)))
    figs["fig3"] = (fig, "Largest singular value of T, a = 2 Hz. Feedforward adds n x 20 dB/decade "
                         "of roll-off beyond a.")
    styles = [{"color": "tab:red", "linestyle": "--"}] + [FF_STYLES[n] for n in ORDERS]
    fig, _ = plot_bode_siso(fig4["freq_hz"], [fig4["wiener"]] + [fig4[f"ff_n{n}"] for n in ORDERS],
                            ["Wiener C_FF,opt (13)"] + [f"C_FF,{n} (15)" for n in ORDERS], styles,
                            title="Fig. 4: (1,1) element of the feedforward controllers")
    figs["fig4"] = (fig, "Larger n follows the Wiener phase more closely beyond a but has a larger static "
                         "gain (n/a)^2 Kbar.")
    fig, _ = plot_max_singular_value(
        base + [ff[-1], (f, c["ff_n5_sensor_filter"], "n = 5 with sensor filtering", {"color": "m", "linestyle": ":"})],
        title="Fig. 5: effect of sensor filtering", ylim=_ylim(*(x[1] for x in base + ff[-1:]),
                                                              c["ff_n5_sensor_filter"]))
    figs["fig5"] = (fig, "0.1 Hz high-pass and 3 kHz low-pass (2nd order, damping 0.7) in P2 limit the "
                         "reduction beyond about 4 Hz.")
    fig, _ = plot_max_singular_value(
        base + ff + [(f, c["ff_n5_err1"], "n = 5, 1 % parameter error", {"color": "tab:red"}),
                     (f, c["ff_n5_err10"], "n = 5, 10 % parameter error", {"color": "tab:red", "linestyle": "--"})],
        title="Fig. 6: effect of parameter errors",
        ylim=_ylim(*(x[1] for x in base + ff), c["ff_n5_err1"], c["ff_n5_err10"]))
    figs["fig6"] = (fig, "Dbar, Kbar scaled by 0.99 and 0.9: the reduction relative to feedback only "
                         "saturates at the parameter error, -40 and -20 dB.")
    return figs
