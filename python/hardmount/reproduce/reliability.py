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
    hostile, cli_missing = run_corpus("cli", subprocesses=not quick)  # bad options, paths, models, recordings
    api, api_missing = run_corpus("api")
    cli = hostile if cli_missing else {k: hostile[k] for k in HOSTILE_KEYS}
    api = api if api_missing else {k: api[k] for k in API_KEYS}
    study = ReliabilityStudy(scenarios, timings, hostile_inputs={**cli, "api": api})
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
        "the source tree's tests/hostile_cli.py) with one line on stderr and a non-zero exit (a robustness "
        "requirement, not a claim of the paper).",
        cli if not cli_missing else {}, "every case refused cleanly, 0 crashes, 0 tracebacks",
        bool(not cli_missing and hostile["refused_cleanly"] == hostile["tried"] and hostile["crashes"] == 0
             and hostile["tracebacks"] == 0),
        "reliability", "Not refused: " + (", ".join(hostile.get("not_refused", [])) or "none") + ".",
        not_applicable=cli_missing))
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


#: The corpora of hostile input: development tools of the source tree's tests/, not part of the
#: installed package (so that reproduce does not ship a fuzz corpus nor import the command line).
CORPORA = {"cli": "hostile_cli.py", "api": "hostile_api.py"}


def find_corpus(which: str) -> Path | None:
    """The source tree's tests/<CORPORA[which]>: in $HARDMOUNT_TESTS, else in tests/ of the
    working folder, else next to this package in a source checkout (an installed package has
    no tests/)."""
    name = CORPORA[which]
    given = os.environ.get("HARDMOUNT_TESTS")
    roots = [Path(given)] if given else [Path.cwd() / "tests", Path(__file__).resolve().parents[3] / "tests"]
    return next((root / name for root in roots if (root / name).is_file()), None)


def run_corpus(which: str, **kwargs) -> tuple[dict, str]:
    """The summary of one corpus and, where it is not found, why it was not run ("" where it
    ran; the summary is then {"not_run": why})."""
    path = find_corpus(which)
    if path is None:
        why = (f"the {which.upper()} corpus is the source tree's tests/{CORPORA[which]}, not part of the installed "
               "package: run from the repository root or set HARDMOUNT_TESTS to the tests folder")
        return {"not_run": why}, why
    spec = importlib.util.spec_from_file_location(f"hardmount_hostile_{which}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    try:
        spec.loader.exec_module(module)
        return module.run_corpus(**kwargs), ""
    finally:
        del sys.modules[spec.name]


HOSTILE_KEYS = ("tried", "refused_cleanly", "crashes", "tracebacks")
API_KEYS = ("tried", "by_class", "not_clean_or_ok", "known_failures", "skipped")


assert set(DESCRIPTIONS) == set(SCENARIOS)
