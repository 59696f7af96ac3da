"""Section 5.4 of the paper in the time domain: Figs. 8 and 9 and their claims."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model import stewart_flexible
from ..plots import legend_outside, new_figure
from ..selftuning.analysis import bias_prediction
from ..selftuning.design import design_self_tuning
from ..selftuning.simulate import simulate
from ..selftuning.wopt import optimal_weights
from .claims import Claim, count_word

__all__ = ["SimulationStudy", "run_simulation_study"]

ORDERS = (1, 3, 5)
SIGMA_N0 = 0.1  # input-sensor noise of variance 0.01 (the fourth study of Sec. 5.4)


@dataclass
class SimulationStudy:
    runs: dict
    w_opt: dict
    predicted_cost: dict
    duration_s: float
    method: str
    zoh: dict
    noise_duration_s: float
    slowest_time_constant_s: float
    spr: dict = field(default_factory=dict)
    # bias of n = 5 (no noise) for other realizations of a0 (seed: bias), full runs only
    bias_n5_other_seeds: dict = field(default_factory=dict)
    claims: list = field(default_factory=list)
    figures: dict = field(default_factory=dict)

    def results(self) -> dict:
        r = self.runs
        t, _ = _block_mean(r["n5"], 0.1)
        fig8 = {"t_s": t.tolist(), "block_s": 0.1}
        for n in ORDERS:
            fig8[f"J_n{n}"] = _block_mean(r[f"n{n}"], 0.1)[1].tolist()
        fig8["J_model_based_n5"] = _block_mean(r["model_based_n5"], 0.1)[1].tolist()
        fig9 = {
            "discretization": self.method,
            "duration_s": self.duration_s,
            "duration_noise_s": self.noise_duration_s,
            **{f"bias_n{n}": r[f"n{n}"].bias("w_star") for n in ORDERS},
            "bias_n5_noise": r["n5_noise"].bias("w_star"),
            "bias_vs_wopt_n5": r["n5"].bias("w_opt"),
            "bias_vs_wopt": {k: r[k].bias("w_opt") for k in ("n1", "n3", "n5", "n5_noise")},
            "bias_halves_n5": {h: r["n5"].bias("w_star", half=h) for h in ("damping", "stiffness")},
            "bias_wopt_vs_wstar": {k: float(np.mean(np.abs(v - r[k].w_star) / np.abs(r[k].w_star)))
                                   for k, v in self.w_opt.items()},
            "cost_predicted": self.predicted_cost,
            "cost_simulated_tail": {k: float(np.mean(v.J[-max(1, len(v.J) // 10):])) for k, v in r.items()},
            "zoh": self.zoh,
            "slowest_time_constant_s_n5": self.slowest_time_constant_s,
            "bias_n5_other_seeds": {str(k): v for k, v in self.bias_n5_other_seeds.items()},
            "tail_drift": {k: r[k].tail_drift() for k in ("n1", "n3", "n5", "n5_noise")},
        }
        spr = {"freq_hz": next(iter(self.spr.values())).freq_hz.tolist(), "closed_loop": True, "cases": {
            name: {"min_eigenvalue": res.min_eigenvalue.tolist(), "satisfied": res.satisfied,
                   "violating_bands_hz": [list(b) for b in res.bands]} for name, res in self.spr.items()}}
        return {"fig8": fig8, "fig9": fig9, "spr": spr}


def _durations(quick: bool):
    """(run length, noise-run length, chunk) in seconds. The damping half of W converges last.
    Under input-sensor noise the weights jitter by about 7 % (std) around
    their mean, so the mean over the last 10 % needs a long run to settle at its bias."""
    return (6.0, 6.0, 1.0) if quick else (200.0, 2000.0, 10.0)


def run_simulation_study(quick: bool = False, progress=None, method: str = "bilinear",
                         seed: int = 1, model=None) -> SimulationStudy:
    """Fig. 8 learning curves (n = 1, 3, 5 and the model-based n = 5), Fig. 9 biases, for
    ``model`` (default: the paper's Appendix E model)."""
    model = model or stewart_flexible()
    step = progress.step if progress is not None else (lambda _: None)
    duration, noise_duration, chunk = _durations(quick)
    runs, w_opt, cost = {}, {}, {}
    n_freq = 2**12 if quick else 2**15
    designs = {n: design_self_tuning(model, n=n, method=method) for n in ORDERS}
    for n in ORDERS:
        step(f"Fig. 8: self-tuning n = {n}, {duration:g} s at 6400 Hz")
        o = optimal_weights(designs[n], n_freq=n_freq)
        w_opt[f"n{n}"], cost[f"n{n}"] = o.w_opt, o.cost_min
        runs[f"n{n}"] = simulate(designs[n], duration, seed=seed, chunk_s=chunk)
        runs[f"n{n}"].w_opt = o.w_opt
        if n == 5:
            cost["model_based_n5"] = o.cost(designs[5].w_star())
    step("Fig. 8: model-based reference n = 5 (w = w*, frozen)")
    runs["model_based_n5"] = simulate(designs[5], duration, seed=seed, w0=designs[5].w_star(), adapt=False,
                                      chunk_s=chunk)
    runs["model_based_n5"].w_opt = w_opt["n5"]
    step(f"Fig. 9: n = 5 with input-sensor noise (variance 0.01), {noise_duration:g} s")
    o = optimal_weights(designs[5], sigma_n0=SIGMA_N0, n_freq=n_freq)
    w_opt["n5_noise"], cost["n5_noise"] = o.w_opt, o.cost_min
    runs["n5_noise"] = simulate(designs[5], noise_duration, seed=seed, sigma_n0=SIGMA_N0, chunk_s=chunk)
    runs["n5_noise"].w_opt = o.w_opt
    step("zero-order hold: n = 5 with zoh plant and controller")
    zoh = _zoh_comparison(model, duration, chunk, seed, n_freq)
    spr = _spr_cases(model)
    study = SimulationStudy(runs, w_opt, cost, float(duration), method, zoh, float(noise_duration),
                            _slowest_time_constant(designs[5]))
    study.spr = spr
    if not quick:
        # the n = 5 bias is mostly the weights' jitter around w_opt averaged over the run's
        # tail, so it depends on the realization of a0: the same run for five other seeds
        study.bias_n5_other_seeds = {s: simulate(designs[5], duration, seed=s, chunk_s=chunk).bias("w_star")
                                     for s in range(seed + 1, seed + 6)}
    study.claims = _claims(study, quick)
    study.figures = _figures(study)
    return study


def _spr_cases(model) -> dict:
    """SPR (43) with feedback closed (footnote 2) for P2hat = P2 and two wrong models."""
    import warnings

    from ..analysis import log_frequencies
    from ..controllers import SkyhookFeedback
    from ..plant import secondary_path_ss
    from ..selftuning.analysis import spr_check

    f = log_frequencies(0.1, 3000.0, 600)
    fb = SkyhookFeedback.for_model(model)
    P2 = secondary_path_ss(model)
    heavier = model.with_matrices(M=model.M * 1.1)
    cases = {"P2hat = P2": P2, "P2hat rigid (eq. 1)": secondary_path_ss(model.rigid()),
             "P2hat with 10 % more mass": secondary_path_ss(heavier)}
    out = {}
    for name, P2hat in cases.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out[name] = spr_check(P2hat, P2, f, feedback=fb)
    return out


def _zoh_comparison(model, duration, chunk, seed, n_freq) -> dict:
    d = design_self_tuning(model, n=5, method="zoh")
    o = optimal_weights(d, n_freq=n_freq)
    run = simulate(d, duration, seed=seed, chunk_s=chunk)
    run.w_opt = o.w_opt
    return {
        "bias_vs_wstar": run.bias("w_star"), "bias_vs_wopt": run.bias("w_opt"),
        "wopt_vs_wstar": float(np.mean(np.abs(o.w_opt - d.w_star()) / np.abs(d.w_star()))),
        "bias_halves_vs_wstar": {h: run.bias("w_star", half=h) for h in ("damping", "stiffness")},
    }


def _slowest_time_constant(design) -> float:
    """1 / (mu_bar lambda_min / tr R) in seconds, R = E[phi phi^T] of the N-filtered regressor for
    white a0: the slowest mode of the normalized mean update (41), (45) with P2hat = P2."""
    import warnings

    from ..discrete import sos_to_ss
    from ..selftuning.analysis import regressor_correlation_white

    H = sos_to_ss(design.h_sos, design.dt, design.method)
    N = sos_to_ss(design.n_sos, design.dt, design.method)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        R = regressor_correlation_white(H, design.beta, 1.0, noise_shaping=N, n_channels=design.n_ref)
    lam = np.linalg.eigvalsh(R)
    return float(np.trace(R) / (design.mu_bar * lam[0]) / design.fs)


def _block_mean(result, seconds: float):
    """J averaged over blocks of ``seconds`` (t at the block ends)."""
    k = max(1, int(round(seconds / (result.t_s[1] - result.t_s[0]))))
    m = result.J.size // k * k
    return result.t_s[k - 1:m:k], result.J[:m].reshape(-1, k).mean(axis=1)


def _tail(J, frac=0.1):
    return float(np.mean(J[-max(1, int(len(J) * frac)):]))


def _convergence_time(result, level: float, factor=2.0):
    """First time the 1 s block mean of J falls below ``factor`` times ``level``, a cost
    computed another way (not the run's own tail, which a run too short to converge would
    reach at once)."""
    t, J = _block_mean(result, 1.0)
    below = np.flatnonzero(J < factor * level)
    return float(t[below[0]]) if below.size else float("inf")


def _other_seeds(s: SimulationStudy) -> str:
    b = s.bias_n5_other_seeds
    if not b:
        return ""
    held = sum(v < 1e-4 for v in b.values())
    return (f" The same run with {len(b)} other seeds of a0: {min(b.values()):.2g} to {max(b.values()):.2g} "
            f"(below 1e-4 in {held} of {len(b)}).")


def _claims(s: SimulationStudy, quick: bool) -> list[Claim]:
    r = s.runs
    bias = {n: r[f"n{n}"].bias("w_star") for n in ORDERS}
    note_q = " (quick run: too short to converge; see the full report)" if quick else ""
    full, full_noise, _ = _durations(False)
    # what a shortened run cannot show: the converged state and the time it takes to reach it
    converged = (f"the {s.duration_s:g} s runs end before the weights converge: J settles after tens of "
                 f"seconds (Fig. 8 of the full run, whose runs last {full:g} s)")
    settled_noise = (f"the {s.noise_duration_s:g} s noise run cannot average the weights' jitter down to their bias "
                     f"(the full run's lasts {full_noise:g} s)")
    timed = (f"the time to converge is the time to reach the model-based controller's cost, which a "
             f"{s.duration_s:g} s run ends before")
    claims = [
        Claim("bias_decreases_with_n", "The average relative bias decreases as n grows (Fig. 9).",
              [float(f"{bias[n]:.3g}") for n in ORDERS], "bias(n=1) > bias(n=3) > bias(n=5)",
              bool(bias[1] > bias[3] > bias[5]), "Sec. 5.4",
              f"Mean |w - w*|/|w*| over the {r['n1'].w_final.size} weights, w averaged over the last 10 % of the "
              "run." + note_q, needs_full_run=converged),
        Claim("bias_n5_below_1e-4", "For n = 5 the average relative bias is below 0.01 % (Fig. 9).",
              float(f"{bias[5]:.3g}"), "< 1e-4", bool(bias[5] < 1e-4), "Sec. 5.4",
              f"bilinear discretization of plant and controller; w_opt itself lies "
              f"{np.mean(np.abs(s.w_opt['n5'] - r['n5'].w_star) / np.abs(r['n5'].w_star)):.2g} from w*, and the "
              f"tuned weights {r['n5'].bias('w_opt'):.2g} from w_opt (their jitter around it, averaged over the "
              "last 10 % of the run, so the value depends on the realization of a0)." + _other_seeds(s) + note_q,
              paper_only=True, needs_full_run=converged),
    ]
    b_noise = r["n5_noise"].bias("w_star")
    predicted = bias_prediction(1.0, SIGMA_N0**2)
    claims.append(Claim(
        "bias_n5_noise", "With input-sensor noise of variance 0.01 the bias rises to about 1e-2 (Fig. 9, eq. 47).",
        float(f"{b_noise:.3g}"), f"between 5e-3 and 2e-2 (eq. 47 predicts {predicted:.4f})",
        bool(5e-3 <= b_noise <= 2e-2), "Sec. 5.4",
        f"n = 5, {count_word(r['n5'].n_ref)} white n0 channels of variance 0.01 added to a0, {s.noise_duration_s:g} s run (mean w over "
        f"the last 10 %); the discrete optimum with this noise lies "
        f"{np.mean(np.abs(s.w_opt['n5_noise'] - r['n5'].w_star) / np.abs(r['n5'].w_star)):.4f} from w*." + note_q,
        needs_full_run=settled_noise))
    J_st, J_mb = _tail(r["n5"].J), _tail(r["model_based_n5"].J)
    claims.append(Claim(
        "n5_reaches_model_based", "For n = 5 the self-tuned cost reaches the cost of the model-based controller (Fig. 8).",
        {"self_tuned": float(f"{J_st:.4g}"), "model_based": float(f"{J_mb:.4g}")},
        "self-tuned tail cost within 10 % of the model-based one", bool(abs(J_st - J_mb) <= 0.1 * J_mb), "Sec. 5.4",
        "Mean of J over the last 10 % of the run; both runs see the same floor signal (same seed)." + note_q,
        needs_full_run=converged))
    t_conv = _convergence_time(r["n5"], s.predicted_cost["model_based_n5"])
    tau = s.slowest_time_constant_s
    claims.append(Claim(
        "n5_converges_in_20s", "Even for n = 5 the algorithm needs only about 20 s to converge (Sec. 5.4).",
        {"time_s": round(t_conv, 1) if np.isfinite(t_conv) else None, "run_s": s.duration_s}, "time_s <= 30 s",
        bool(t_conv <= 30), "Sec. 5.4", unit="s", note=
        "First time the 1 s mean of J falls below twice the model-based controller's cost (the frequency-domain "
        f"cost of the loop frozen at w*, {s.predicted_cost['model_based_n5']:.3g}; time_s none: not within the run "
        "of run_s). "
        f"The mean update (41) with the N-filtered regressor of this design has its slowest weight time constant "
        f"at {tau:.1f} s (J decays twice as fast), so the {np.log10(r['n5'].J[:10].mean() / _tail(r['n5'].J)):.1f} "
        "decades of Fig. 8 take about "
        f"{0.5 * tau * np.log(r['n5'].J[:10].mean() / _tail(r['n5'].J)):.0f} s: the simulation follows the "
        "analysis, and the paper's 20 s would need a regressor with half the eigenvalue spread." + note_q,
        paper_only=True, needs_full_run=timed))
    j1, j3, j5 = (_tail(r[f"n{n}"].J) for n in ORDERS)
    claims.append(Claim(
        "larger_n_lower_cost", "Larger n converges to a lower cost (Fig. 8).",
        [float(f"{j:.3g}") for j in (j1, j3, j5)], "J(n=1) > J(n=3) > J(n=5)", bool(j1 > j3 > j5), "Sec. 5.4",
        "Mean of J over the last 10 % of each run." + note_q, needs_full_run=converged))
    pred, sim = s.predicted_cost["model_based_n5"], J_mb
    claims.append(Claim(
        "cost_prediction", "Check (not a claim of the paper): the frequency-domain cost of the frozen loop "
        "matches the simulated one.", {"predicted": float(f"{pred:.4g}"), "simulated": float(f"{sim:.4g}")},
        "within 10 %", bool(abs(pred - sim) <= 0.1 * pred), "validation",
        "Model-based n = 5: J(w*) from the normal equations of w_opt against the time-domain mean." + note_q))
    return claims


def _figures(s: SimulationStudy) -> dict:
    r = s.runs
    fig, ax = new_figure()
    styles = {1: {"color": "k", "linestyle": ":"}, 3: {"color": "k", "linestyle": "-."}, 5: {"color": "k"}}
    for key, label, style in [(f"n{n}", f"self-tuned, n = {n}", styles[n]) for n in ORDERS] + [
            ("model_based_n5", "model-based (w = w*), n = 5", {"color": "tab:red", "linestyle": "--"})]:
        t, J = _block_mean(r[key], 0.25)
        ax.semilogy(t, J, label=label, **style)
    ax.set_xlim(0, min(80.0, s.duration_s))
    ax.set_xlabel("time [s]")
    ax.set_ylabel(r"$J = e^T e$ (0.25 s means)")
    ax.grid(True, which="both", alpha=0.3)
    legend_outside(ax)
    ax.set_title("Fig. 8: learning curves")
    figs = {"fig8": (fig, f"J = e^T e averaged over 0.25 s, bilinear discretization, white a0 of variance 1, "
                          f"mu_bar = 1e-3, w(0) = 0; the first 80 s of {s.duration_s:g} s runs.")}
    fig, ax = new_figure()
    labels = ["n = 1", "n = 3", "n = 5", "n = 5, noise"]
    keys = ["n1", "n3", "n5", "n5_noise"]
    x = np.arange(len(keys))
    ax.bar(x - 0.2, [r[k].bias("w_star") for k in keys], 0.4, label="vs w* (model-based)", color="0.3")
    ax.bar(x + 0.2, [r[k].bias("w_opt") for k in keys], 0.4, label="vs w_opt (discrete optimum)", color="tab:blue")
    ax.axhline(1e-4, color="tab:red", linestyle="--", linewidth=1, label="0.01 %")
    ax.set_yscale("log")
    ax.set_xticks(x, labels)
    ax.set_ylabel("average relative bias")
    ax.set_title("Fig. 9: average relative bias after convergence")
    legend_outside(ax)
    figs["fig9"] = (fig, f"Mean over the {r['n1'].w_final.size} weights of |w - w_ref|/|w_ref|, w averaged over "
                         "the last 10 % of the run.")
    fig, ax = new_figure()
    for (name, res), style in zip(s.spr.items(), ({"color": "k"}, {"color": "tab:red"}, {"color": "tab:blue", "linestyle": "--"})):
        ax.semilogx(res.freq_hz, res.min_eigenvalue, label=name, **style)
    ax.axhline(0.0, color="0.5", lw=0.8)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("smallest eigenvalue of He(P2hat^-1 P2) / max sv")
    ax.set_ylim(-1.05, 1.05)
    ax.grid(True, which="both", alpha=0.3)
    legend_outside(ax, where="below")
    ax.set_title("SPR condition (43), feedback closed")
    bands = "; ".join(f"{name}: fails at {res.describe_bands()}" for name, res in s.spr.items() if not res.satisfied)
    figs["spr"] = (fig, "Below zero the sufficient condition (43) for convergence fails. " + (bands or "It holds for all cases."))
    return figs
