"""``hardmount reproduce``: run the paper's study and write report.html, figures/*.png, results.json
(curves on a log grid, under 1 MB) and results.npz (the same curves at full resolution).

With another model than the paper's the same study runs on that model (Secs. 2-6); the
claims whose targets are numbers of the paper's own plant are measured and reported as not
applying. The reliability section always runs the paper's controller."""
from __future__ import annotations

import datetime as _dt
import io
import json
import platform
import time
from pathlib import Path

import numpy as np

from .._files import write_atomic
from ..bench import machine, machine_words
from ..model import MechanicalModel, stewart_flexible
from ..progress import Progress
from .any_plant import DIVERGENCE_INTRO, IDENTIFIED_INTRO, INTRO as ANY_PLANT_INTRO, N_STEPS as ANY_PLANT_STEPS, run_any_plant_study
from .claims import Claim, count_word, is_paper_model
from .frequency import run_frequency_study
from .reliability import run_reliability_study
from .experiment import ORDERS as EXPERIMENT_ORDERS, run_experiment_study
from .simulation import run_simulation_study
from .report import figure_png, render_html

__all__ = ["reproduce", "Claim", "SCHEMA_VERSION", "is_paper_model"]

# results.json schema version; docs/results-schema.md describes every key.
SCHEMA_VERSION = 2


def _simulation_intro(fig9: dict, model: MechanicalModel, paper: bool) -> str:
    z = fig9["zoh"]
    which = "the flexible model" if paper else f"{model.name} (a {model.n_dof}-DOF model)"
    return (
        f"Closed loop of {which} (P2hat = P2), skyhook feedback closed, "
        f"{count_word(model.n_floor)} white floor "
        f"accelerations of variance 1, mu_bar = 1e-3, eps = 1e-3, fs = 6400 Hz, w(0) = 0, "
        f"{fig9['duration_s']:g} s per run, run in the Rust core. Plant and controller are discretized with "
        f"the bilinear map, which preserves products of transfer functions, so the discrete optimum w_opt "
        f"equals the paper's w* up to the weak-integrator residual. Biases are given against w* (the paper's "
        f"measure) and against w_opt (what FeLMS can reach). With zero-order hold on plant and controller "
        f"instead, the feedforward acts late and the optimum itself moves: w_opt lies "
        f"{z['wopt_vs_wstar']:.3g} from w* (damping half {z['bias_halves_vs_wstar']['damping']:.3g}, "
        f"stiffness half {z['bias_halves_vs_wstar']['stiffness']:.3g} for the run), and the run reaches "
        f"{z['bias_vs_wopt']:.3g} from w_opt: the right answer for a sampled machine, not the paper's Fig. 9."
    )


def _arrays(results: dict) -> dict:
    """Every numeric list of the figures' sections as an array named "section/key" (NPZ)."""
    out = {}
    for section, value in results.items():
        if section in ("meta", "claims") or not isinstance(value, dict):
            continue
        for key, v in value.items():
            if isinstance(v, list) and v and not isinstance(v[0], str):
                arr = np.asarray(v)
                if arr.dtype.kind in "fiu":
                    out[f"{section}/{key}"] = arr
    return out


def reproduce(out_dir: str | Path = "hardmount-report", quick: bool = False, show_progress: bool = True,
              model: MechanicalModel | None = None) -> dict:
    """Run the study, write the report into ``out_dir`` and return the results dict.

    ``quick`` shortens the run for tests (fewer frequency points, runs of seconds instead of
    minutes); the pipeline is the same, and the claims about what takes the full durations to
    happen (converged weights, convergence times, long measurements) are measured and reported
    as not judged. ``model`` (default: the paper's Appendix E model) is the plant of Secs. 2-6;
    for another model the claims that compare with the paper's numbers are reported as not
    applying.
    """
    from .. import __version__

    t0 = time.perf_counter()
    model = model if model is not None else stewart_flexible()
    paper = is_paper_model(model)

    out = Path(out_dir)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    n_freq = 200 if quick else 400
    # steps: 4 frequency-domain figures, 6 simulation runs, the rig (passive and feedback,
    # then one per order), fault injection, writing the report
    n_steps = 4 + 6 + 1 + len(EXPERIMENT_ORDERS) + 1 + ANY_PLANT_STEPS + 1
    with Progress(n_steps, "hardmount reproduce", enabled=show_progress) as progress:
        freq = run_frequency_study(model, n_freq=n_freq, progress=progress)
        sim = run_simulation_study(quick=quick, progress=progress, model=model)
        exp = run_experiment_study(quick=quick, progress=progress, model=model)
        rel = run_reliability_study(quick=quick, progress=progress)
        anyp = run_any_plant_study(quick=quick, progress=progress)
        progress.step("writing report")
        figures = {}
        for name, (fig, caption) in {**freq.figures, **sim.figures, **exp.figures, **anyp.figures}.items():
            png = figure_png(fig)
            write_atomic(out / "figures" / f"{name}.png", png)
            figures[name] = (png, caption)
        # the shipped examples are plants of their own: their claims hold whatever the model;
        # a shortened run judges only the claims its durations can show
        claims = [c.for_model(model.name or "this model", paper)
                  for c in freq.claims + sim.claims + exp.claims + rel.claims] + anyp.claims
        claims = [c.for_run(quick) for c in claims]
        seconds = time.perf_counter() - t0  # the study, up to writing its files
        results = {
            "schema_version": SCHEMA_VERSION,
            "meta": {
                "hardmount_version": __version__,
                "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                "python": platform.python_version(),
                "quick": quick,
                "model": "Stewart platform, flexible (Appendix E)" if paper else model.name,
                "a_hz": 2.0,
                "feedback": {"kv": 2000.0, "wi_hz": 1 / (2 * np.pi)},
                "n_freq": n_freq,
                "seconds": round(seconds, 1),
                "machine": machine(),
            },
            **freq.results(),
            **sim.results(),
            **exp.results(),
            **rel.results(),
            **anyp.results(),
            "claims": [c.to_json() for c in claims],
        }
        write_atomic(out / "results.json", json.dumps(results, indent=1, allow_nan=False).encode())
        full = {**results, **exp.results(decimate=False)}
        packed = io.BytesIO()
        np.savez_compressed(packed, **_arrays(full))
        write_atomic(out / "results.npz", packed.getvalue())
        meta = {"hardmount": __version__, "created (UTC)": results["meta"]["created_utc"],
                "model": results["meta"]["model"], "a": "2 Hz", "kv": "2000 N s/m", "wi": "1 rad/s (0.159 Hz)",
                "mode": "quick" if quick else "full",
                "study time": f"{seconds:.0f} s on this machine ({machine_words(results['meta']['machine'])})"}
        which = "flexible 12-DOF model" if paper else f"{model.n_dof}-DOF model {model.name}"
        sections = [(
            "Sections 2-4: model-based feedforward in the frequency domain",
            f"Largest singular value of the {model.n_platform}x{model.n_floor} transmissibility "
            f"T = S_FB (P1 + P2 C_FF) (eq. 10) of the {which}, skyhook feedback (5) closed with kv = 2000 N s/m "
            "and wi = 1 rad/s.",
            [(name, figures[name][0], figures[name][1]) for name in ("fig3", "fig4", "fig5", "fig6")],
        ), (
            "Section 5.4: self-tuning feedforward in simulation",
            _simulation_intro(results["fig9"], model, paper),
            [(name, figures[name][0], figures[name][1]) for name in ("fig8", "fig9", "spr")],
        ), (
            "Section 6: the experiment on a virtual rig",
            f"The true plant is {'the Appendix E model' if paper else model.name} with hard-mount stiffness and "
            f"damping and the moving mass off nominal ({exp.rig.true.name}; hardmount.experiment.perturbed_model "
            "documents the draw); the "
            "controller knows only the nominal model (P2hat and the model-based feedforward come from it). Both "
            "sensor sets have the conditioning filters of Sec. 4.2.2 and white noise. The protocol is the paper's: "
            "tune until converged, freeze (mu_bar = 0), then measure the transmissibility as frequency response "
            "functions with a MIMO H1 estimator. "
            + ("The bilinear map puts the payload's 4 kHz internal modes at about 2.2 kHz, which is where all "
               "curves rise near the top of the plots." if paper else
               f"The rig shakes the floor axes {', '.join(exp.result.axes)} and measures the platform axes "
               f"{', '.join(exp.result.outputs)} (hardmount.experiment.VirtualRig)."),
            [(name, figures[name][0], figures[name][1]) for name in ("fig10", "fig11")],
        ), (
            "Reliability: fault injection on the guarded controller",
            "The paper's controller (n = 5, bilinear) with the default guard rails of docs/guard-rails.md in the "
            "Rust closed loop; faults are injected into the measured signals or the plant. Each run checks that "
            "no non-finite value reaches the actuators and that the weights recover."
            + ("" if paper else " These runs use the paper's model whatever the model of the other sections: "
                                "they check the controller's guard rails, not a plant."),
            [], rel.table(),
        ), (
            "Beyond the paper: any plant, non-minimum phase",
            ANY_PLANT_INTRO,
            [("any_plant", figures["any_plant"][0], figures["any_plant"][1])], anyp.table(),
            [(IDENTIFIED_INTRO, anyp.identified_table()), (DIVERGENCE_INTRO, anyp.divergence_table())],
        )]
        title = ("hardmount: reproduction of Beijen et al. (2018)" if paper
                 else f"hardmount: the study of Beijen et al. (2018) on {model.name}")
        html_text = render_html(title, meta, claims, sections)
        write_atomic(out / "report.html", html_text.encode("utf-8"))
    return results
