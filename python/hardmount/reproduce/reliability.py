"""Fault injection on the guarded controller: the reliability section of the report."""
from __future__ import annotations

import importlib.util
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

from ..selftuning.faults import RESUME_STEP_LIMIT, SCENARIOS, run_fault_scenarios
from .claims import Claim

__all__ = ["ReliabilityStudy", "run_reliability_study"]

DESCRIPTIONS = {
    "nan_burst": "NaN bursts on the platform sensors and +inf on the floor sensors",
    "stuck_sensor": "a platform sensor stuck at its last value for 0.5 s",
    "sensor_outage": "every platform sensor NaN for 1-2 s (the output ramps to zero), then good data",
    "saturation": "floor motion at 4x for 0.5 s against actuator limits",
    "plant_step_change": "hard-mount stiffness and damping step by +20 % mid-run",
    "p2hat_30pct_off": "P2hat (and the error filter) from a model with 30 % too much mass",
}


@dataclass
class ReliabilityStudy:
    scenarios: dict
    timings: dict
    claims: list = field(default_factory=list)
    hostile_inputs: dict = field(default_factory=dict)

    def results(self) -> dict:
        return {"reliability": self.scenarios, "hostile_inputs": self.hostile_inputs}

    def table(self):
        head = ["scenario", "fault", "non-finite outputs", "max |u| [N]", "flags raised", "weights recovered",
                "final bias"]
        rows = []
        for name, r in self.scenarios.items():
            rows.append([name, DESCRIPTIONS.get(name, ""), str(r["nonfinite_outputs"]), f"{r['max_abs_u']:.3g}",
                         ", ".join(r["fault_flags"]) or "none", "yes" if r["weights_recovered"] else "NO",
                         f"{r['final_bias']:.3g}"])
        return head, rows


def run_reliability_study(quick: bool = False, progress=None) -> ReliabilityStudy:
    if progress is not None:
        progress.step("reliability: fault injection on the guarded controller")
    timings: dict = {}
    scenarios = run_fault_scenarios(quick, timings=timings)
    from ..hostile import run_corpus  # the command line on bad options, paths, models, recordings

    hostile = run_corpus(subprocesses=not quick)
    api, api_missing = run_api_corpus()
    study = ReliabilityStudy(scenarios, timings, hostile_inputs={**{k: hostile[k] for k in HOSTILE_KEYS}, "api": api})
    study.claims = [Claim(
        f"reliability_{name}",
        f"Guard rails: {DESCRIPTIONS.get(name, name)}; no NaN or Inf reaches the actuators and the weights "
        "recover (a robustness requirement, not a claim of the paper).",
        {"nonfinite_outputs": r["nonfinite_outputs"], "max_abs_u": float(f"{r['max_abs_u']:.4g}"),
         "weights_recovered": r["weights_recovered"]},
        "0 non-finite outputs, weights recovered", bool(r["nonfinite_outputs"] == 0 and r["weights_recovered"]),
        "reliability", "hardmount.selftuning.faults documents each scenario and its recovery test.")
        for name, r in scenarios.items()]
    resume = scenarios.get("sensor_outage", {}).get("resume")
    if resume is not None:
        study.claims.append(Claim(
            "bumpless_resume", "After bad data the output returns to the control law gradually: the largest "
            "per-sample change of u on resume stays within 10x of the normal 99th-percentile change "
            "(a robustness requirement, not a claim of the paper).",
            {"max_step": float(f"{resume['max_step']:.4g}"), "normal_p99_step": float(f"{resume['normal_p99_step']:.4g}"),
             "ratio": float(f"{resume['ratio']:.3g}"), "without_blend_max_step": float(f"{resume['without_blend_max_step']:.4g}")},
            f"ratio <= {RESUME_STEP_LIMIT:g}", bool(resume["ratio"] <= RESUME_STEP_LIMIT), "reliability",
            f"Scenario sensor_outage: the blend runs over resume_samples = {resume['resume_samples']} samples; "
            "without it (resume_samples = 0) the first good sample jumps by without_blend_max_step."))
    study.claims.append(Claim(
        "hostile_inputs", "The command line refuses hostile input (bad options, paths, models, recordings; "
        "hardmount.hostile) with one line on stderr and a non-zero exit (a robustness requirement, not a claim of the paper).",
        study.hostile_inputs, "every case refused cleanly, 0 crashes, 0 tracebacks",
        bool(hostile["refused_cleanly"] == hostile["tried"] and hostile["crashes"] == 0 and hostile["tracebacks"] == 0),
        "reliability", "Not refused: " + (", ".join(hostile["not_refused"]) or "none") + "."))
    faults = {k: v for k, v in api.get("by_class", {}).items() if k not in ("clean", "ok")}
    study.claims.append(Claim(
        "hostile_api", "The Python API refuses hostile input (plant forms, design parameters, the core's Lanes and "
        "Excitation, simulate, sweeps, model and plant files; the source tree's tests/hostile_api.py) with one "
        "ValueError of one line, and accepts the valid edge cases with a result that passes its check (a robustness "
        "requirement, not a claim of the paper).",
        {k: api[k] for k in ("tried", "by_class")} if not api_missing else {},
        "every case clean or ok: 0 traceback, crash, timeout, memory, wrong",
        bool(not api_missing and not any(faults.values())), "reliability",
        "Not clean or ok: " + (", ".join(api.get("not_clean_or_ok", [])) or "none") + ".",
        not_applicable=api_missing))
    return study


def find_api_corpus() -> Path | None:
    """The API corpus of the source tree: $HARDMOUNT_HOSTILE_API, else tests/hostile_api.py in
    the working folder, else next to this package in a source checkout (an installed package
    has no tests/)."""
    given = os.environ.get("HARDMOUNT_HOSTILE_API")
    if given:
        return Path(given) if Path(given).is_file() else None
    for root in (Path.cwd(), Path(__file__).resolve().parents[3]):
        path = root / "tests" / "hostile_api.py"
        if path.is_file():
            return path
    return None


def run_api_corpus() -> tuple[dict, str]:
    """hostile_inputs["api"] and, where the corpus is not found, why it was not run ("" where it ran)."""
    path = find_api_corpus()
    if path is None:
        why = ("the API corpus is the source tree's tests/hostile_api.py, not part of the installed package: "
               "run from the repository root or set HARDMOUNT_HOSTILE_API to the file")
        return {"not_run": why}, why
    spec = importlib.util.spec_from_file_location("hardmount_hostile_api", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    try:
        spec.loader.exec_module(module)
        summary = module.run_corpus()
    finally:
        del sys.modules[spec.name]
    return {k: summary[k] for k in API_KEYS}, ""


HOSTILE_KEYS = ("tried", "refused_cleanly", "crashes", "tracebacks")
API_KEYS = ("tried", "by_class", "not_clean_or_ok", "known_failures", "skipped")


assert set(DESCRIPTIONS) == set(SCENARIOS)
