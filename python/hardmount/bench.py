"""``hardmount bench``: speed of the real-time controller and the closed-loop simulation.

Everything is measured side by side in one run on this machine, one core:
- the controller step (feedforward + error filter + adaptation, 6x6, n = 5), timed per
  sample inside Rust (median and 99.9th percentile);
- the closed-loop simulation of the paper's plant, as a real-time factor at 6400 Hz;
- the same closed loop written per sample in numba (tests/numba_kernel.py, when numba is
  installed), timed alternately with the Rust one on the same input after its compile, as
  the ratio of their ns per sample;
- the same closed loop in the plain NumPy reference (hardmount.selftuning.reference),
  timed on a shorter span, as a speed ratio;
- multiply-adds per sample of the implemented structure beside a lower bound;
- the kernel path the core dispatched to (avx512, avx2, scalar) and the machine's FMA peak on
  it, with the closed loop's time per sample as a multiple of its multiply-adds at that peak;
- the closed loop on every kernel path the machine has, each forced in turn (what the
  register width buys);
- for each missed target, what these numbers say about it (``limits``).
"""
from __future__ import annotations

import importlib.util
import json
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import _core
from .model import stewart_flexible
from .selftuning.design import design_self_tuning, discrete_plant
from .selftuning.reference import ReferenceClosedLoop, ReferenceController
from .selftuning.simulate import build_closed_loop, build_controller

__all__ = ["run_bench", "minimum_macs", "numba_kernel", "format_table", "any_plant_speed", "rls_speed", "anc_speed"]


def machine() -> dict:
    """What a timing depends on: the processor, the cores this process may run on, the
    kernel path the core dispatched to, and the versions."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return {"processor": platform.processor() or platform.machine(), "cores": cores,
            "kernel_path": _core.kernel_path(), "python": platform.python_version(), "hardmount": _core.__version__}


def machine_words(m: dict) -> str:
    """The machine in words: 'x86_64, 2 cores, avx512 kernels'."""
    return f"{m['processor']}, {m['cores']} core{'s' if m['cores'] != 1 else ''}, {m['kernel_path']} kernels"


def minimum_macs(design) -> dict:
    """A lower bound on multiply-adds per controller sample for the same algorithm.

    Each filter at its minimal order in direct form (2 per pole, 1 per zero, 1 gain), the
    error filter at its McMillan degree (one psi cascade per channel instead of three;
    mixing as 12 clamped-mechanics and 6 skyhook states driven by 6 inputs), W psi and the
    update once each.
    """
    n = design.weak_integrator.n
    p, nr, na = design.n_sens, design.n_ref, design.n_act
    psi = design.error_filter.psi
    iir = lambda poles, zeros: 2 * poles + zeros + 1  # noqa: E731
    h = iir(n, n - 1)
    N = iir(design.noise_shaping.poles.size, design.noise_shaping.zeros.size)
    psi_cost = iir(psi.poles.size, psi.zeros.size)
    mech = 2 * design.model.n_internal
    mixing = (mech + p) * (1 + p) + na * (mech + p + 3 * p)
    parts = {
        "weak integrator on a0": nr * h,
        "W psi": na * 2 * nr,
        "weak integrator on output": na * h,
        "noise shaping of the regressor": 2 * nr * N,
        "error filter": p * psi_cost + mixing,
        "normalized update": 2 * nr + na * 2 * nr + na,
        "skyhook": p * 3 + na * p,
    }
    return {"total": int(sum(parts.values())), "parts": parts}


@dataclass
class _Run:
    """What every measurement of one bench run shares."""

    model: object
    design: object
    a0: np.ndarray  # the closed loop's floor motion, (n_ref, sim_seconds * fs)
    controller_samples: int
    reference_seconds: float
    seed: int


def numba_kernel():
    """The numba closed loop the bench compares against (tests/numba_kernel.py of the source
    tree, or of the working directory: a comparison, not part of the package), or None when
    numba is not importable or the file is not there."""
    if importlib.util.find_spec("numba") is None:
        return None
    for root in (Path(__file__).resolve().parents[2], Path.cwd()):
        path = root / "tests" / "numba_kernel.py"
        if path.is_file():
            spec = importlib.util.spec_from_file_location("hardmount_bench_numba_kernel", path)
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
            return module
    return None


def _controller_step(b: _Run) -> dict:
    ctrl = build_controller(b.design)
    inputs = np.random.default_rng(b.seed).uniform(-1.0, 1.0, (b.controller_samples, ctrl.n_ref + ctrl.n_sens))
    ns = np.asarray(_core.bench_controller_step(ctrl, inputs))
    return {
        "controller_step_ns_median": float(np.median(ns)),
        "controller_step_ns_p999": float(np.percentile(ns, 99.9)),
        "controller_step_ns_mean": float(np.mean(ns)),
        "controller_samples": int(b.controller_samples),
        "macs_per_sample": int(ctrl.macs_per_sample()),
    }


def _closed_loop(b: _Run, repeats: int = 3) -> dict:
    """The Rust closed loop, and the numba one where available, timed alternately on the same
    a0 (best of `repeats` each, numba's compile time excluded)."""
    loop = build_closed_loop(b.design, b.model)
    n_sim = b.a0.shape[1]
    kernel = numba_kernel()
    # The controller's work on a0 alone, alternated with the loop: what a block form could
    # move out of the per-sample loop.
    floor_wall = np.inf
    if kernel is None:
        sim_wall = np.inf
        for _ in range(repeats):
            sim_wall = min(sim_wall, float(_core.bench_closed_loop(loop, b.a0, repeats=1)))
            floor_wall = min(floor_wall, float(_core.bench_floor_driven(loop, b.a0, repeats=1)))
        numba_wall = None
    else:
        plant = discrete_plant(b.model, b.design.fs, b.design.method)
        nb = kernel.NumbaClosedLoop(b.design.kernel_arguments(), plant_a=plant.A, plant_b=plant.B,
                                    plant_c=plant.C, plant_d=plant.D)
        compile_s = nb.compile()
        sim_wall = numba_wall = np.inf
        for _ in range(repeats):
            sim_wall = min(sim_wall, float(_core.bench_closed_loop(loop, b.a0, repeats=1)))
            floor_wall = min(floor_wall, float(_core.bench_floor_driven(loop, b.a0, repeats=1)))
            numba_wall = min(numba_wall, nb.time_run(b.a0))
    n_states = discrete_plant(b.model, b.design.fs, b.design.method).A.shape[0]
    macs = int(loop.macs_per_sample())
    # The plant's a0 columns (B and D): counted, at the loop's mean time per multiply-add.
    plant_floor_macs = b.design.n_ref * (n_states + b.design.n_sens)
    floor_ns = floor_wall / n_sim * 1e9 + plant_floor_macs * (sim_wall / n_sim * 1e9) / macs
    out = {
        "sim_seconds_simulated": n_sim / b.design.fs,
        "sim_wall_seconds": sim_wall,
        "sim_realtime_factor": (n_sim / b.design.fs) / sim_wall,
        "sim_ns_per_sample": sim_wall / n_sim * 1e9,
        "macs_per_sample_closed_loop": macs,
        "floor_driven_controller_ns_per_sample": floor_wall / n_sim * 1e9,
        "floor_driven_plant_macs_per_sample": plant_floor_macs,
        "floor_driven_ns_per_sample": floor_ns,
        # If the work on a0 alone cost nothing: the most a block form can speed the loop up.
        "block_form_speedup_bound": (sim_wall / n_sim * 1e9) / max(sim_wall / n_sim * 1e9 - floor_ns, 1e-9),
    }
    if numba_wall is not None:
        import numba

        out.update({
            "numba_ns_per_sample": numba_wall / n_sim * 1e9,
            "numba_speed_ratio": numba_wall / sim_wall,
            "numba_compile_seconds": compile_s,
            "numba_version": numba.__version__,
        })
    return out


def _by_path(b: _Run, repeats: int = 3) -> dict:
    """The closed loop on every kernel path this machine has (avx512, avx2, scalar), each forced
    in turn and alternated, best of `repeats`: what the register width buys. A path the CPU
    lacks is left out. The path that ran before (forced or automatic) is restored."""
    loop = build_closed_loop(b.design, b.model)
    n_sim = b.a0.shape[1]
    before = _core.kernel_path()
    _core.set_kernel_path("auto")
    restore = "auto" if _core.kernel_path() == before else before
    try:
        paths = []
        for p in ("avx512", "avx2", "scalar"):
            _core.set_kernel_path(p)
            if _core.kernel_path() == p:
                paths.append(p)
        best = dict.fromkeys(paths, np.inf)
        for _ in range(repeats):
            for p in paths:
                _core.set_kernel_path(p)
                best[p] = min(best[p], float(_core.bench_closed_loop(loop, b.a0, repeats=1)))
    finally:
        _core.set_kernel_path(restore)
    return {"sim_ns_per_sample_by_path": {p: t / n_sim * 1e9 for p, t in best.items()}}


def any_plant_speed(samples: int = 20_000, seed: int = 0) -> dict:
    """The controller step of the shipped examples beyond the paper (hardmount.examples.
    any_plant: nmp_beam, the hybrid with a 200-tap delay line; coupled_2x2, the hybrid with
    the generalized FIR): ns per sample (median, timed inside Rust), multiply-adds per
    sample and a lower bound for the same algorithm: W psi and the gradient once each, the
    error filter N Hout^-1 Po^-1 as one state space of its McMillan degree in modal form,
    each column of the inner factor Pi at its degree (as one state space with n_sens
    outputs) on each entry of N psi that is filtered (on a tapped delay line each channel's
    newest: the older entries are its earlier values), the basis's own filters at their
    order."""
    from .examples.any_plant import NON_MINIMUM_PHASE, _setup, example_parameters
    from .selftuning.entry import design as pick
    from .spec import TappedDelay

    out = {}
    for name in NON_MINIMUM_PHASE:
        p = example_parameters()[name]
        p2hat, *_, opts = _setup(name, p)
        d = pick(p2hat, fs=p["fs"], update="hybrid", mu_bar=p["mu_bar"], **opts)
        ctrl = _core.SelfTuningController(**d.kernel_arguments())
        x = np.random.default_rng(seed).uniform(-1.0, 1.0, (samples, ctrl.n_ref + ctrl.n_sens))
        ns = np.asarray(_core.bench_controller_step(ctrl, x))
        nr, na, nsn, n_reg = d.n_ref, d.n_act, d.n_sens, ctrl.n_regressor
        n_f = d.mixing.n_states + (d.nh_sos.shape[0] * 2 if np.any(d.nh_sos[:, 1:3] != 0) else 0)
        n_pi = d.factors.inner.n_states
        basis = 0 if d.basis != "generalized_fir" else (nr + na) * (2 * d.weak_integrator.n + d.weak_integrator.n)
        filtered = nr if d.basis == "tapped_delay" else n_reg
        parts = {
            "basis filters": basis,
            "W psi": na * n_reg,
            "error filter (modal, McMillan degree)": 2 * n_f + n_f * nsn + na * n_f + na * nsn,
            "inner factor on N psi": filtered * na * (2 * n_pi + n_pi + nsn * n_pi + nsn),
            "gradient and step": na * n_reg * nsn + na * n_reg + 1,
        }
        out[name] = {"update": d.update, "basis": d.basis, "n_weights": int(d.n_weights),
                     "controller_step_ns_median": float(np.median(ns)), "macs_per_sample": int(ctrl.macs_per_sample()),
                     "macs_per_sample_minimum": int(sum(parts.values())), "macs_minimum_parts": parts}
    return out


def _any_plant(b: _Run) -> dict:
    return {"any_plant": any_plant_speed(max(1000, b.controller_samples // 10), b.seed)}


def rls_speed(samples: int = 5_000, seed: int = 0) -> dict:
    """The delay-compensated filtered-reference RLS (mfxrls) where its N^2 cost is largest in
    what hardmount.design picks it for: 200 taps SISO (the nmp_beam example's P2hat) and
    the paper's 6x6 structure (72 weights, 6 sensors; its P2hat as a plain state space),
    each run at 6400 Hz: ns per controller step (median, timed inside Rust), multiply-adds
    per sample and the real-time load at 6400 Hz (1 = one core's whole time)."""
    from .examples.any_plant import _setup, example_parameters
    from .model import stewart_flexible
    from .plant import secondary_path_ss
    from .selftuning.entry import design as pick
    from .spec import TappedDelay

    fs = 6400.0
    p = example_parameters()["nmp_beam"]
    beam = _setup("nmp_beam", {**p, "fs": fs})[0]
    cases = {
        "siso_200_taps": pick(beam, fs=fs, update="mfxrls", basis=TappedDelay(taps=200)),
        "paper_6x6": pick(secondary_path_ss(stewart_flexible()), fs=fs, update="mfxrls", n=5),
    }
    out = {}
    for name, d in cases.items():
        ctrl = _core.SelfTuningController(**d.kernel_arguments())
        x = np.random.default_rng(seed).uniform(-1.0, 1.0, (samples, ctrl.n_ref + ctrl.n_sens))
        ns = float(np.median(np.asarray(_core.bench_controller_step(ctrl, x))))
        out[name] = {"n_weights": int(d.n_weights), "n_sens": int(d.n_sens), "controller_step_ns_median": ns,
                     "macs_per_sample": int(ctrl.macs_per_sample()), "realtime_load_at_6400_hz": ns * 1e-9 * fs}
    return out


def anc_speed(seconds: float = 2.0, seed: int = 0, repeats: int = 3) -> dict:
    """The common active-noise case: SISO, a 200-tap tapped-delay basis, tuned by FxLMS and by
    mfxrls (the delay-compensated filtered-reference RLS), around the nmp_beam example's
    plant (hardmount.examples.any_plant, its delay on the plant's delay lines) at 800 Hz and
    2 kHz: the closed loop's ns per sample (timed inside Rust, best of ``repeats``) and its
    multiply-adds per sample, keyed "fxlms_800_hz" and so on. run_bench adds the time those
    multiply-adds take at the machine's FMA peak and the ratio of the two."""
    from .examples.any_plant import _setup, example_parameters
    from .selftuning.entry import design as pick
    from .spec import TappedDelay

    out = {}
    for fs in (800.0, 2000.0):
        p = example_parameters()["nmp_beam"]
        p2hat, plant, *_ = _setup("nmp_beam", {**p, "fs": fs})
        for update in ("fxlms", "mfxrls"):
            d = pick(p2hat, fs=fs, update=update, basis=TappedDelay(taps=200))
            loop = build_closed_loop(d, plant)
            a0 = np.random.default_rng(seed).standard_normal((d.n_ref, int(round(seconds * fs))))
            wall = min(float(_core.bench_closed_loop(loop, a0, repeats=1)) for _ in range(max(1, repeats)))
            out[f"{update}_{fs:.0f}_hz"] = {
                "update": update, "fs": fs, "taps": 200, "n_weights": int(d.n_weights),
                "sim_ns_per_sample": wall / a0.shape[1] * 1e9,
                "macs_per_sample_closed_loop": int(loop.macs_per_sample()),
                "realtime_factor": (a0.shape[1] / fs) / wall,
            }
    return out


def _anc(b: _Run) -> dict:
    return {"anc": anc_speed(seconds=min(2.0, max(0.25, b.controller_samples / 1e5)), seed=b.seed)}


def _rls(b: _Run) -> dict:
    return {"rls": rls_speed(max(1000, b.controller_samples // 40), b.seed)}


def _lanes(b: _Run) -> dict:
    """K perturbed plants per kernel call (hardmount.sweep's lanes), plant-seconds per second of CPU."""
    from .sweep import lanes_realtime_factor_per_core

    r = lanes_realtime_factor_per_core()
    return {"lanes_realtime_factor_per_core": r["lanes_realtime_factor_per_core"],
            "lanes_form": r["lanes_form"],
            "lanes_per_lane_realtime_factor_per_core": r["lanes_per_lane_realtime_factor_per_core"], "lanes": r}


def _kernel(b: _Run) -> dict:
    """The path the core dispatched to, the machine's FMA peak on it, and the closed loop's
    time per sample as a multiple of its multiply-adds at that peak (1 = at peak)."""
    # The best of five: the first 512-bit FMAs after idle run below the steady rate.
    fma_peak = max(float(_core.bench_fma_peak()) for _ in range(5))
    return {"kernel_path": _core.kernel_path(), "fma_peak_macs_per_ns": fma_peak}


def _numpy_reference(b: _Run) -> dict:
    """The plain NumPy loop on the first `reference_seconds` of a0 (it is slow)."""
    ctrl = ReferenceController(**b.design.kernel_arguments())
    plant = discrete_plant(b.model, b.design.fs, b.design.method)
    loop = ReferenceClosedLoop(controller=ctrl, plant_a=plant.A, plant_b=plant.B, plant_c=plant.C,
                               plant_d=plant.D)
    n = max(64, int(round(b.reference_seconds * b.design.fs)))
    t0 = time.perf_counter()
    loop.run(b.a0[:, :n], decimate=64)
    return {"numpy_reference_ns_per_sample": (time.perf_counter() - t0) / n * 1e9, "numpy_reference_samples": n}


def _one_bank(b: _Run, repeats: int = 3) -> dict:
    """The same design with its error filter as one bank and its differences (banks="one",
    hardmount.selftuning.banks), against the paper's three banks: the controller step and the
    closed loop of each, timed alternately in this run (best of `repeats`)."""
    one = design_self_tuning(b.model, n=b.design.weak_integrator.n, method=b.design.method, banks="one")
    loops = {k: build_closed_loop(d, b.model) for k, d in (("three", b.design), ("one", one))}
    ctrls = {k: build_controller(d) for k, d in (("three", b.design), ("one", one))}
    n = max(1000, b.controller_samples // 4)
    x = np.random.default_rng(b.seed).uniform(-1.0, 1.0, (n, ctrls["one"].n_ref + ctrls["one"].n_sens))
    wall = {k: np.inf for k in loops}
    step = {k: np.inf for k in loops}
    for _ in range(repeats):
        for k in loops:
            wall[k] = min(wall[k], float(_core.bench_closed_loop(loops[k], b.a0, repeats=1)))
            step[k] = min(step[k], float(np.median(_core.bench_controller_step(ctrls[k], x))))
    n_sim = b.a0.shape[1]
    return {"one_bank": {
        "controller_step_ns_median": step["one"], "three_banks_controller_step_ns_median": step["three"],
        "sim_ns_per_sample": wall["one"] / n_sim * 1e9, "three_banks_sim_ns_per_sample": wall["three"] / n_sim * 1e9,
        "sim_realtime_factor": (n_sim / one.fs) / wall["one"],
        "macs_per_sample": int(ctrls["one"].macs_per_sample()),
        "macs_per_sample_closed_loop": int(loops["one"].macs_per_sample()),
        "speed_ratio": wall["three"] / wall["one"],
    }}


def sweep_scaling(n_cases: int = 64, *, duration_s: float = 60.0, workers: tuple = (1, 2),
                  repeats: int = 2) -> dict:
    """``hardmount.sweep.run_sweep`` of ``n_cases`` cases of ``duration_s`` on local worker
    processes, each count of ``workers`` timed in turn, best of ``repeats`` (wall seconds of
    the call: the design work and the lanes, the pool's start included); ``speedup`` is the
    first count's time over each other's."""
    from .sweep import make_cases, run_sweep

    cases = make_cases(int(n_cases), duration_s=duration_s)
    best = {int(w): np.inf for w in workers}
    for _ in range(max(1, int(repeats))):
        for w in best:
            r = run_sweep(cases, workers=w, progress=False)
            best[w] = min(best[w], r.meta["seconds"])
    first = next(iter(best))
    return {"sweep": {"cases": int(n_cases), "duration_s": float(duration_s), "repeats": max(1, int(repeats)),
                      "seconds": {str(w): t for w, t in best.items()},
                      "speedup": {str(w): best[first] / t for w, t in best.items()}}}


def _macs_minimum(b: _Run) -> dict:
    lower = minimum_macs(b.design)
    return {"macs_per_sample_minimum": lower["total"], "macs_minimum_parts": lower["parts"]}


# Each measurement adds its keys to the result, in this order.
# The FMA peak last: measured first, 512-bit FMAs after idle ran at 40 % of the steady rate.
MEASUREMENTS = (_controller_step, _closed_loop, _by_path, _one_bank, _lanes, _numpy_reference, _macs_minimum,
                _any_plant, _rls, _anc, _kernel)


def run_bench(*, controller_samples: int = 200_000, sim_seconds: float = 40.0,
              reference_seconds: float = 0.25, seed: int = 0) -> dict:
    model = stewart_flexible()
    design = design_self_tuning(model, n=5, method="bilinear")
    a0 = np.random.default_rng(seed).standard_normal((design.n_ref, int(round(sim_seconds * design.fs))))
    b = _Run(model=model, design=design, a0=a0, controller_samples=controller_samples,
             reference_seconds=reference_seconds, seed=seed)
    r = {
        "machine": machine(),
        "controller": "6x6, n = 5, bilinear, fs = 6400 Hz",
    }
    for measure in MEASUREMENTS:
        r.update(measure(b))
    r["numpy_reference_speed_ratio"] = r["numpy_reference_ns_per_sample"] / r["sim_ns_per_sample"]
    r["sim_peak_ratio"] = r["sim_ns_per_sample"] / (r["macs_per_sample_closed_loop"] / r["fma_peak_macs_per_ns"])
    # What no kernel of this multiply-add count can beat on this machine: one closed-loop
    # sample (a lane's, too) at the FMA peak, as a real-time factor.
    r["realtime_factor_at_fma_peak"] = (r["fma_peak_macs_per_ns"] * 1e9 / r["macs_per_sample_closed_loop"]) / design.fs
    # The lanes run this loop per lane: their fraction of what the FMA peak allows it.
    r["lanes_peak_fraction"] = r["lanes_realtime_factor_per_core"] / r["realtime_factor_at_fma_peak"]
    for e in r.get("anc", {}).values():
        e["peak_ns_per_sample"] = e["macs_per_sample_closed_loop"] / r["fma_peak_macs_per_ns"]
        e["peak_ratio"] = e["sim_ns_per_sample"] / e["peak_ns_per_sample"]
    r["targets"] = {"controller_step_ns_median_max": 150.0, "sim_realtime_factor_min": 800.0,
                    "sim_realtime_factor_stretch": 2000.0, "numba_speed_ratio_min": 4.0,
                    "lanes_realtime_factor_per_core_min": 4000.0, "sim_peak_ratio_max": 4.0,
                    "lanes_peak_fraction_min": 0.5}
    return r


# The table: (key, label, value, note), value and note formatted with the result's keys; a
# row whose key is absent (numba not installed) is left out.
ROWS = (
    ("controller_step_ns_median", "controller step, median", "{controller_step_ns_median:.0f} ns", "target <= 150 ns"),
    ("controller_step_ns_p999", "controller step, 99.9th percentile", "{controller_step_ns_p999:.0f} ns", ""),
    ("macs_per_sample", "multiply-adds per controller sample", "{macs_per_sample}",
     "lower bound {macs_per_sample_minimum}"),
    ("sim_ns_per_sample", "closed loop, ns per sample", "{sim_ns_per_sample:.0f} ns",
     "{macs_per_sample_closed_loop} multiply-adds"),
    ("sim_realtime_factor", "closed loop, real-time factor at 6400 Hz", "{sim_realtime_factor:.0f}x",
     "target >= 800x (stretch 2000x)"),
    ("sim_peak_ratio", "closed loop / FMA peak", "{sim_peak_ratio:.1f}x",
     "peak {fma_peak_macs_per_ns:.1f} multiply-adds per ns; target <= 4x"),
    ("floor_driven_ns_per_sample", "closed loop, its work on a0 alone", "{floor_driven_ns_per_sample:.0f} ns",
     "controller {floor_driven_controller_ns_per_sample:.0f} ns timed, plant's a0 columns "
     "{floor_driven_plant_macs_per_sample} multiply-adds at the loop's mean rate; a block form of it: at most "
     "{block_form_speedup_bound:.2f}x (target 2x)"),
    ("numba_ns_per_sample", "numba closed loop, ns per sample", "{numba_ns_per_sample:.0f} ns",
     "numba {numba_version}, compile {numba_compile_seconds:.1f} s excluded"),
    ("numba_speed_ratio", "numba / Rust closed loop, ns per sample", "{numba_speed_ratio:.2f}x",
     "same run, alternated (above 1: Rust is faster); target >= 4x"),
    ("lanes_realtime_factor_per_core", "lanes (16 perturbed plants per call), real time per core",
     "{lanes_realtime_factor_per_core:.0f}x",
     "{lanes_form} form; plant-seconds per CPU second; target >= 4000x; at the FMA peak "
     "{realtime_factor_at_fma_peak:.0f}x"),
    ("lanes_peak_fraction", "lanes / their FMA peak bound", "{lanes_peak_fraction:.2f}",
     "fraction of the real time a lane of these multiply-adds reaches at the peak; target >= 0.5"),
    ("lanes_per_lane_realtime_factor_per_core", "the same lanes, each lane's controller on its own",
     "{lanes_per_lane_realtime_factor_per_core:.0f}x", "per_lane form (any controller), same run"),
    ("numpy_reference_ns_per_sample", "NumPy reference, ns per sample", "{numpy_reference_ns_per_sample:.0f} ns", ""),
    ("numpy_reference_speed_ratio", "Rust / NumPy speed ratio", "{numpy_reference_speed_ratio:.0f}x", "same run"),
)


def format_table(r: dict) -> str:
    rows = [(label, value.format(**r), note.format(**r)) for key, label, value, note in ROWS if key in r]
    if "one_bank" in r:
        o = r["one_bank"]
        rows.append(("one-bank error filter, controller step median", f"{o['controller_step_ns_median']:.0f} ns",
                     f"{o['macs_per_sample']} multiply-adds; three banks {o['three_banks_controller_step_ns_median']:.0f} ns"))
        rows.append(("one-bank error filter, closed loop", f"{o['sim_ns_per_sample']:.0f} ns",
                     f"{o['sim_realtime_factor']:.0f}x real time, {o['speed_ratio']:.2f}x the three banks' "
                     f"{o['three_banks_sim_ns_per_sample']:.0f} ns (same run)"))
    for p, ns in r.get("sim_ns_per_sample_by_path", {}).items():
        rows.append((f"closed loop on the {p} path", f"{ns:.0f} ns", "forced, the paths alternated in this run"))
    if "sweep" in r:
        sw = r["sweep"]
        first = next(iter(sw["seconds"]))
        for w, t in sw["seconds"].items():
            note = (f"run_sweep, best of {sw.get('repeats', 1)}, alternated" if w == first else
                    f"{sw['speedup'][w]:.2f}x faster than {first}" + ("; target >= 1.8x for 64 cases" if w == "2" else ""))
            rows.append((f"sweep of {sw['cases']} cases of {sw['duration_s']:g} s, {w} worker(s)", f"{t:.1f} s", note))
    for name, e in r.get("any_plant", {}).items():
        rows.append((f"{name} ({e['update']}, {e['basis']}), step median", f"{e['controller_step_ns_median']:.0f} ns",
                     f"{e['macs_per_sample']} multiply-adds, lower bound {e['macs_per_sample_minimum']}"))
    for name, e in r.get("anc", {}).items():
        rows.append((f"SISO {e['update']} 200 taps at {e['fs']:.0f} Hz, closed loop", f"{e['sim_ns_per_sample']:.0f} ns",
                     f"{e['macs_per_sample_closed_loop']} multiply-adds, {e['peak_ns_per_sample']:.0f} ns at the FMA "
                     f"peak ({e['peak_ratio']:.1f}x from it), {e['realtime_factor']:.0f}x real time"))
    for name, e in r.get("rls", {}).items():
        rows.append((f"mfxrls {name.replace('_', ' ')} ({e['n_weights']} weights), step median",
                     f"{e['controller_step_ns_median']:.0f} ns",
                     f"{e['macs_per_sample']} multiply-adds, {100 * e['realtime_load_at_6400_hz']:.0f} % of a core at 6400 Hz"))
    w = max(len(a) for a, _, _ in rows)
    m = r["machine"]
    where = machine_words(m) if "cores" in m else f"{m['processor']}; kernels {r['kernel_path']}"
    lines = [f"hardmount bench ({r['controller']}; {where})"]
    lines += [f"  {a:<{w}}  {b:>12}  {c}" for a, b, c in rows]
    missed = missed_targets(r)
    if missed:
        lines.append(f"  not met: {', '.join(missed)}")
        lines += [f"    {line}" for line in limits(r, missed)]
    return "\n".join(lines)


def limits(r: dict, missed: list[str]) -> list[str]:
    """What this run's own numbers say about the missed targets, and where the profiles are."""
    out = []
    t = r.get("targets", {})
    if "lanes" in missed and r.get("realtime_factor_at_fma_peak", np.inf) < t["lanes_realtime_factor_per_core_min"]:
        peak = r["realtime_factor_at_fma_peak"]
        out.append(f"lanes: the target is above this machine's FMA peak, at most {peak:.0f}x "
                   f"for {r['macs_per_sample_closed_loop']} multiply-adds per sample")
    by_path = r.get("sim_ns_per_sample_by_path", {})
    if set(missed) - {"lanes"} and {"avx512", "avx2"} <= set(by_path):
        wide, narrow = by_path["avx512"], by_path["avx2"]
        out.append(f"closed loop: {narrow:.0f} ns per sample on the avx2 path, {wide:.0f} ns on avx512 "
                   f"(avx2 / avx512 {narrow / wide:.2f}x): what the register width buys")
    if set(missed) & {"closed loop real time", "distance from the FMA peak"} and "block_form_speedup_bound" in r:
        out.append(f"closed loop: its work on a0 alone (the regressor, the update's filters on it, the plant's a0 "
                   f"columns) is {r['floor_driven_ns_per_sample']:.0f} of {r['sim_ns_per_sample']:.0f} ns: doing it "
                   f"in blocks could make the loop at most {r['block_form_speedup_bound']:.2f}x faster")
    out.append("what limits them, measured (instruction counts, profiles): docs/kernel.md "
               "(\"Kernel paths\", \"Many plants per call: lanes\")")
    return out


def missed_targets(r: dict) -> list[str]:
    """The targets (``r["targets"]``) the result ``r`` misses, by name."""
    t = r.get("targets", {})
    checks = (("controller step", "controller_step_ns_median", lambda v: v <= t["controller_step_ns_median_max"]),
              ("closed loop real time", "sim_realtime_factor", lambda v: v >= t["sim_realtime_factor_min"]),
              ("distance from the FMA peak", "sim_peak_ratio", lambda v: v <= t["sim_peak_ratio_max"]),
              ("numba ratio", "numba_speed_ratio", lambda v: v >= t["numba_speed_ratio_min"]),
              ("lanes", "lanes_realtime_factor_per_core", lambda v: v >= t["lanes_realtime_factor_per_core_min"]),
              ("lanes' peak fraction", "lanes_peak_fraction", lambda v: v >= t.get("lanes_peak_fraction_min", 0.0)))
    return [name for name, key, ok in checks if t and key in r and not ok(r[key])]


def main(args) -> int:
    r = run_bench(controller_samples=args.samples, sim_seconds=args.seconds)
    if getattr(args, "sweep", None):
        r.update(sweep_scaling(args.sweep))
    print(format_table(r))
    if args.json:
        from ._files import write_atomic

        write_atomic(args.json, json.dumps(r, indent=1).encode())
        print(f"wrote {args.json}")
    return 0
