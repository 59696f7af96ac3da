"""``hardmount bench``: speed of the real-time controller and the closed-loop simulation.

Everything is measured side by side in one run on this machine, one core:
- the controller step (feedforward + error filter + adaptation, 6x6, n = 5), timed per
  sample inside Rust (median and 99.9th percentile);
- the closed-loop simulation of the paper's plant, as a real-time factor at 6400 Hz;
- the same closed loop in the plain NumPy reference (hardmount.selftuning.reference),
  timed on a shorter span, as a speed ratio;
- multiply-adds per sample of the implemented structure beside a lower bound;
- the kernel path the core dispatched to (avx512, avx2, scalar) and the machine's FMA peak on
  it, with the closed loop's time per sample as a multiple of its multiply-adds at that peak.
"""
from __future__ import annotations

import json
import platform
import time

import numpy as np

from . import _core
from .model import stewart_flexible
from .selftuning.design import design_self_tuning, discrete_plant
from .selftuning.reference import ReferenceClosedLoop, ReferenceController
from .selftuning.simulate import build_closed_loop, build_controller

__all__ = ["run_bench", "minimum_macs"]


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


def _reference_time_per_sample(design, plant, a0) -> float:
    ctrl = ReferenceController(**design.kernel_arguments())
    loop = ReferenceClosedLoop(controller=ctrl, plant_a=plant.A, plant_b=plant.B, plant_c=plant.C,
                               plant_d=plant.D)
    t0 = time.perf_counter()
    loop.run(a0, decimate=64)
    return (time.perf_counter() - t0) / a0.shape[1]


def run_bench(*, controller_samples: int = 200_000, sim_seconds: float = 40.0,
              reference_seconds: float = 0.25, seed: int = 0) -> dict:
    model = stewart_flexible()
    design = design_self_tuning(model, n=5, method="bilinear")
    ctrl = build_controller(design)
    inputs = np.random.default_rng(seed).uniform(-1.0, 1.0, (controller_samples, ctrl.n_ref + ctrl.n_sens))
    ns = np.asarray(_core.bench_controller_step(ctrl, inputs))
    loop = build_closed_loop(design, model)
    rng = np.random.default_rng(seed)
    n_sim = int(round(sim_seconds * design.fs))
    a0 = rng.standard_normal((design.n_ref, n_sim))
    sim_wall = float(_core.bench_closed_loop(loop, a0, repeats=3))
    rust_per_sample = sim_wall / n_sim
    plant = discrete_plant(model, design.fs, design.method)
    n_ref_samples = max(64, int(round(reference_seconds * design.fs)))
    numpy_per_sample = _reference_time_per_sample(design, plant, a0[:, :n_ref_samples])
    lower = minimum_macs(design)
    # The best of three: the first 512-bit FMAs after idle run below the steady rate.
    fma_peak = max(float(_core.bench_fma_peak()) for _ in range(3))
    loop_macs = int(loop.macs_per_sample())
    return {
        "machine": {"processor": platform.processor() or platform.machine(), "python": platform.python_version(),
                    "hardmount": _core.__version__},
        "controller": "6x6, n = 5, bilinear, fs = 6400 Hz",
        "kernel_path": _core.kernel_path(),
        "fma_peak_macs_per_ns": fma_peak,
        # Closed-loop time per sample over its multiply-adds at the FMA peak (1 = at peak).
        "sim_peak_ratio": rust_per_sample * 1e9 / (loop_macs / fma_peak),
        "controller_step_ns_median": float(np.median(ns)),
        "controller_step_ns_p999": float(np.percentile(ns, 99.9)),
        "controller_step_ns_mean": float(np.mean(ns)),
        "controller_samples": int(controller_samples),
        "sim_seconds_simulated": n_sim / design.fs,
        "sim_wall_seconds": sim_wall,
        "sim_realtime_factor": (n_sim / design.fs) / sim_wall,
        "sim_ns_per_sample": rust_per_sample * 1e9,
        "numpy_reference_ns_per_sample": numpy_per_sample * 1e9,
        "numpy_reference_samples": n_ref_samples,
        "numpy_reference_speed_ratio": numpy_per_sample / rust_per_sample,
        "macs_per_sample": int(ctrl.macs_per_sample()),
        "macs_per_sample_closed_loop": loop_macs,
        "macs_per_sample_minimum": lower["total"],
        "macs_minimum_parts": lower["parts"],
        "targets": {"controller_step_ns_median_max": 500.0, "sim_realtime_factor_min": 200.0,
                    "sim_realtime_factor_stretch": 500.0},
    }


def format_table(r: dict) -> str:
    rows = [
        ("controller step, median", f"{r['controller_step_ns_median']:.0f} ns", "<= 500 ns"),
        ("controller step, 99.9th percentile", f"{r['controller_step_ns_p999']:.0f} ns", ""),
        ("multiply-adds per controller sample", f"{r['macs_per_sample']}",
         f"lower bound {r['macs_per_sample_minimum']}"),
        ("closed loop, ns per sample", f"{r['sim_ns_per_sample']:.0f} ns",
         f"{r['macs_per_sample_closed_loop']} multiply-adds"),
        ("closed loop, real-time factor at 6400 Hz", f"{r['sim_realtime_factor']:.0f}x", ">= 200x (stretch 500x)"),
        ("closed loop / FMA peak", f"{r['sim_peak_ratio']:.1f}x",
         f"peak {r['fma_peak_macs_per_ns']:.1f} multiply-adds per ns"),
        ("NumPy reference, ns per sample", f"{r['numpy_reference_ns_per_sample']:.0f} ns", ""),
        ("Rust / NumPy speed ratio", f"{r['numpy_reference_speed_ratio']:.0f}x", "same run"),
    ]
    w = max(len(a) for a, _, _ in rows)
    lines = [f"hardmount bench ({r['controller']}; {r['machine']['processor']}; kernels {r['kernel_path']})"]
    lines += [f"  {a:<{w}}  {b:>12}  {c}" for a, b, c in rows]
    return "\n".join(lines)


def main(args) -> int:
    r = run_bench(controller_samples=args.samples, sim_seconds=args.seconds)
    print(format_table(r))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(r, fh, indent=1)
        print(f"wrote {args.json}")
    return 0
