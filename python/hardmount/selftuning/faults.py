"""Fault-injection runs of the guarded controller in closed loop (docs/guard-rails.md).

``run_fault_scenarios(quick)`` returns the "reliability" section of results.json: for each
scenario ``{"nonfinite_outputs", "max_abs_u", "fault_flags", "weights_recovered",
"final_bias"}``. Every run is the paper's design (flexible Stewart platform, n = 5,
bilinear, 6400 Hz, skyhook feedback) in the Rust closed loop with the default guard rails
unless a scenario says otherwise; faults are injected in the *measured* signals
(``ClosedLoop.run``: NaN in n0/n1, overrides of a0m/a1m) or in the plant.

Scenarios (durations: quick / full):

- ``nan_burst``: from w*, adapting; NaN bursts in a1 (64 and 10 samples) and +inf in a0
  (100 samples). Recovered: final weights within 1 % (2-norm) of a fault-free twin run
  (same signals) and adaptation running again at the end.
- ``stuck_sensor``: platform sensor 2 frozen at its last value for 0.5 s, with stuck
  detection enabled (``stuck_after`` = 64 samples, 10 ms). Recovered: as nan_burst.
- ``saturation``: actuator limits at 1.2 x the peak |u| of a normal run; a 0.5 s burst of
  the floor motion at 4x drives the actuators into them. Recovered: as nan_burst, the twin
  running without limits.
- ``sensor_outage``: every platform sensor NaN for 2 s (quick: 1 s), so that the default
  ``ramp_to_zero`` takes the output to zero, then good data again. Besides the recovery test
  of nan_burst it measures the bumpless resume (docs/guard-rails.md): ``resume`` holds the
  largest per-sample change of u in the samples after the outage (``max_step``), the 99th
  percentile of the per-sample change of a normal run before it (``normal_p99_step``),
  their ratio (at most 10 passes), and the largest step of the same run with the resume
  switched off (``resume_samples = 0``: the jump the blend removes).
- ``plant_step_change``: converged on the nominal plant, the plant's floor coupling D0, K0
  steps by +20 % (``ClosedLoop.set_plant``: states, weights and guard carry on).
  Recovered: the weights converge to the new plant's W* (final bias against it < 5 %).
- ``p2hat_30pct_off``: the controller is designed from a model whose mass matrix M is
  30 % too large (P2hat and the error filter off) and runs on the true plant from w = 0.
  Recovered: no rollback, and the weights converge towards the true W* (final bias below a
  quarter of the initial 1.0).

``final_bias`` is the average relative bias (Fig. 9) of the weights averaged over the last
10 % of the run against the scenario's reference W* (the new plant's for the step change,
the true model's otherwise). ``fault_flags`` are the flags latched during the run.
"""
from __future__ import annotations

import time

import numpy as np

from .. import _core
from ..model import stewart_flexible
from .analysis import average_relative_bias
from .design import design_self_tuning, discrete_plant

__all__ = ["run_fault_scenarios", "SCENARIOS"]

SCENARIOS = ("nan_burst", "stuck_sensor", "sensor_outage", "saturation", "plant_step_change", "p2hat_30pct_off")
#: The largest per-sample change of u on resume, relative to the normal 99th percentile.
RESUME_STEP_LIMIT = 10.0
DECIMATE = 64


def _loop(design, plant_model, *, w0=None, guard=None):
    kw = design.kernel_arguments()
    if w0 is not None:
        kw["w0"] = np.asarray(w0, dtype=float)
    if guard:
        kw["guard"] = dict(guard)
    P = discrete_plant(plant_model, design.fs, design.method)
    return _core.ClosedLoop(controller=_core.SelfTuningController(**kw), plant_a=P.A, plant_b=P.B,
                            plant_c=P.C, plant_d=P.D)


class _Run:
    """Chunks of one closed-loop run, with the statistics the report needs."""

    def __init__(self, loop):
        self.loop = loop
        self.w_hist: list[np.ndarray] = []
        self.nonfinite = 0
        self.peak = 0.0

    def run(self, a0, **kw):
        out = self.loop.run(a0, decimate=DECIMATE, **kw)
        self.w_hist.append(np.asarray(out["w_hist"]))
        self.nonfinite += int(out["nonfinite_u"])
        self.peak = max(self.peak, float(np.max(out["u_max_abs"])))
        return out

    def tail_weights(self) -> np.ndarray:
        w = np.concatenate(self.w_hist)
        k = max(1, len(w) // 10)
        return w[-k:].mean(axis=0)

    def result(self, w_ref, recovered: bool) -> dict:
        return {
            "nonfinite_outputs": int(self.nonfinite),
            "max_abs_u": float(self.peak),
            "fault_flags": list(_core.fault_names(self.loop.faults_latched)),
            "weights_recovered": bool(recovered),
            "final_bias": float(average_relative_bias(self.tail_weights(), w_ref)),
        }


def _relative(w, ref) -> float:
    return float(np.linalg.norm(np.asarray(w) - ref) / np.linalg.norm(ref))


def _adapting_again(loop) -> bool:
    return loop.adapting and not (loop.faults & _core.FAULT_FLAGS["RECOVERING"])


def _twin_compare(design, model, segments, *, guard=None, twin_guard=None) -> tuple[_Run, np.ndarray]:
    """The faulted run and its fault-free twin on the same signals (``twin_guard``: the
    twin's guard, default the same); ``segments`` is a list of (a0, faults) with faults a
    dict of ClosedLoop.run keywords."""
    faulted = _Run(_loop(design, model, w0=design.w_star(), guard=guard))
    clean = _loop(design, model, w0=design.w_star(), guard=guard if twin_guard is None else twin_guard)
    for a0, faults in segments:
        faulted.run(a0, **faults)
        clean.run(a0, decimate=DECIMATE)
    return faulted, np.asarray(clean.weights)


def _segments(rng, n_ref, fs, durations):
    return [rng.standard_normal((n_ref, int(round(d * fs)))) for d in durations]


def _nan_burst(design, model, rng, quick):
    pre, fault, post = _segments(rng, design.n_ref, design.fs, (1.0, 0.5, 4.0) if quick else (5.0, 1.0, 10.0))
    n = fault.shape[1]
    n0, n1 = np.zeros((design.n_ref, n)), np.zeros((design.n_sens, n))
    n1[0, n // 4:n // 4 + 64] = np.nan
    n1[3, n // 2:n // 2 + 10] = np.nan
    n0[2, 3 * n // 4:3 * n // 4 + 100] = np.inf
    run, w_twin = _twin_compare(design, model, [(pre, {}), (fault, {"n0": n0, "n1": n1}), (post, {})])
    ok = _relative(run.loop.weights, w_twin) < 0.01 and _adapting_again(run.loop)
    return run.result(design.w_star(), ok)


def _stuck_sensor(design, model, rng, quick):
    pre, fault, post = _segments(rng, design.n_ref, design.fs, (1.0, 0.5, 4.0) if quick else (5.0, 0.5, 10.0))
    guard = {"stuck_after": 64}
    loop = _Run(_loop(design, model, w0=design.w_star(), guard=guard))
    clean = _loop(design, model, w0=design.w_star(), guard=guard)
    last = loop.run(pre, record=True)["a1m"][2, -1]
    clean.run(pre, decimate=DECIMATE)
    override = np.full((design.n_sens, fault.shape[1]), np.nan)
    override[2] = last
    for a0, kw in ((fault, {"a1_override": override}), (post, {})):
        loop.run(a0, **kw)
        clean.run(a0, decimate=DECIMATE)
    ok = _relative(loop.loop.weights, clean.weights) < 0.01 and _adapting_again(loop.loop)
    return loop.result(design.w_star(), ok)


def _steps(u) -> np.ndarray:
    """Largest per-sample change over the actuators, |u(k) - u(k-1)|, for each k >= 1."""
    return np.max(np.abs(np.diff(np.asarray(u), axis=1)), axis=0)


def _sensor_outage(design, model, rng, quick):
    pre, out_, post = _segments(rng, design.n_ref, design.fs, (1.0, 1.0, 4.0) if quick else (5.0, 2.0, 10.0))
    n1 = np.full((design.n_sens, out_.shape[1]), np.nan)
    runs = {}
    for name, guard in (("blend", None), ("no_blend", {"resume_samples": 0})):
        run = _Run(_loop(design, model, w0=design.w_star(), guard=guard))
        u_pre = run.run(pre, record=True)["u"]
        run.run(out_, n1=n1)
        u_post = run.run(post, record=True)["u"]
        runs[name] = (run, u_pre, u_post)
    run, u_pre, u_post = runs["blend"]
    clean = _loop(design, model, w0=design.w_star())
    for a0 in (pre, out_, post):
        clean.run(a0, decimate=DECIMATE)
    held_u = np.zeros((design.n_act, 1))  # the ramp has ended at zero: the output resumes from 0
    window = int(run.loop.guard["resume_samples"]) + 64
    max_step = float(np.max(_steps(np.hstack([held_u, u_post[:, :window]]))))
    normal = float(np.percentile(_steps(u_pre), 99))
    jump = float(np.max(_steps(np.hstack([held_u, runs["no_blend"][2][:, :window]]))))
    ok = _relative(run.loop.weights, np.asarray(clean.weights)) < 0.01 and _adapting_again(run.loop)
    out = run.result(design.w_star(), ok)
    out["resume"] = {"max_step": max_step, "normal_p99_step": normal, "ratio": max_step / normal,
                     "without_blend_max_step": jump, "resume_samples": int(run.loop.guard["resume_samples"])}
    out["weights_recovered"] = bool(ok and max_step / normal <= RESUME_STEP_LIMIT)
    return out


def _saturation(design, model, rng, quick):
    pre, burst, post = _segments(rng, design.n_ref, design.fs, (1.0, 0.5, 4.0) if quick else (5.0, 0.5, 10.0))
    probe = _loop(design, model, w0=design.w_star())
    u_peak = float(np.max(probe.run(pre, decimate=DECIMATE)["u_max_abs"]))
    # The twin: the same signals without actuator limits.
    run, w_twin = _twin_compare(design, model, [(pre, {}), (4.0 * burst, {}), (post, {})],
                                guard={"u_max": 1.2 * u_peak}, twin_guard={})
    ok = _relative(run.loop.weights, w_twin) < 0.01 and _adapting_again(run.loop)
    return run.result(design.w_star(), ok)


def _plant_step_change(design, model, rng, quick):
    pre, post = (2.0, 20.0) if quick else (5.0, 40.0)
    changed = model.with_matrices(D0=1.2 * model.D0, K0=1.2 * model.K0)
    w_ref = design_self_tuning(changed, n=design.weak_integrator.n, a_hz=design.weak_integrator.a_hz, fs=design.fs,
                               method=design.method).w_star()
    run = _Run(_loop(design, model, w0=design.w_star()))
    for a0 in _segments(rng, design.n_ref, design.fs, (pre,)):
        run.run(a0)
    P = discrete_plant(changed, design.fs, design.method)
    run.loop.set_plant(plant_a=P.A, plant_b=P.B, plant_c=P.C, plant_d=P.D)
    chunks = int(post // 5)
    for a0 in _segments(rng, design.n_ref, design.fs, (post / chunks,) * chunks):
        run.run(a0)
    out = run.result(w_ref, False)
    out["weights_recovered"] = bool(out["final_bias"] < 0.05)
    return out


def _p2hat_off(design, model, rng, quick):
    duration = 10.0 if quick else 40.0
    wrong = model.with_matrices(M=1.3 * model.M)
    d_wrong = design_self_tuning(wrong, n=design.weak_integrator.n, a_hz=design.weak_integrator.a_hz, fs=design.fs,
                                 method=design.method, mu_bar=design.mu_bar, eps=design.eps)
    run = _Run(_loop(d_wrong, model))
    chunks = int(duration // 5)
    for a0 in _segments(rng, design.n_ref, design.fs, (duration / chunks,) * chunks):
        run.run(a0)
    out = run.result(design.w_star(), False)
    rolled = run.loop.fault_counts["ROLLED_BACK"] > 0
    out["weights_recovered"] = bool(not rolled and out["final_bias"] < 0.25)
    return out


_RUNNERS = {
    "nan_burst": _nan_burst,
    "stuck_sensor": _stuck_sensor,
    "sensor_outage": _sensor_outage,
    "saturation": _saturation,
    "plant_step_change": _plant_step_change,
    "p2hat_30pct_off": _p2hat_off,
}


def run_fault_scenarios(quick: bool = False, *, seed: int = 0, scenarios=SCENARIOS, timings: dict | None = None) -> dict:
    """The "reliability" section of results.json: {scenario: {"nonfinite_outputs": int,
    "max_abs_u": float, "fault_flags": [str], "weights_recovered": bool, "final_bias": float}}.

    ``quick`` shortens every run (about 1 s of wall time in all); ``timings``, if a dict, gets
    the wall seconds of each scenario.
    """
    unknown = set(scenarios) - set(_RUNNERS)
    if unknown:
        raise ValueError(f"unknown scenario(s) {sorted(unknown)}; expected some of {list(SCENARIOS)}")
    model = stewart_flexible()
    design = design_self_tuning(model, n=5, method="bilinear")
    out = {}
    for i, name in enumerate(scenarios):
        t0 = time.perf_counter()
        out[name] = _RUNNERS[name](design, model, np.random.default_rng([seed, i]), quick)
        if timings is not None:
            timings[name] = time.perf_counter() - t0
    return out
