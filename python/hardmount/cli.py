"""The ``hardmount`` command line."""
from __future__ import annotations

import argparse
import sys

__all__ = ["main"]


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows every option's default once: appended unless the help text already states one."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or action.default in (None, False, argparse.SUPPRESS):
            return text
        return super()._get_help_string(action)


def _hz_as_rad_s(text: str) -> float:
    """A corner frequency given in Hz on the command line, as the rad/s the design takes."""
    try:
        hz = float(text)
    except ValueError:
        hz = float("nan")
    if not (hz > 0 and hz != float("inf")):
        raise argparse.ArgumentTypeError(f"must be a positive frequency in Hz, e.g. 2.0; got {text!r}")
    return 2 * 3.141592653589793 * hz


def _reproduce(args) -> int:
    from .reproduce import reproduce

    results = reproduce(args.out, quick=args.quick, show_progress=not args.no_progress)
    failed = [c["id"] for c in results["claims"] if not c["pass"]]
    n = len(results["claims"])
    print(f"report: {args.out}/report.html ({n - len(failed)} of {n} claims and checks hold)")
    if failed:
        print("not holding: " + ", ".join(failed) + " (the report says why)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(
        prog="hardmount",
        description="Self-tuning MIMO disturbance feedforward for hard-mounted vibration isolators. "
                    "Frequencies are in Hz.",
        formatter_class=_HelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"hardmount {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("reproduce", help="run the paper's study and write the report", formatter_class=_HelpFormatter)
    p.add_argument("--out", default="hardmount-report", help="output folder (default: ./hardmount-report)")
    p.add_argument("--quick", action="store_true", help="a shortened run (for tests)")
    p.add_argument("--no-progress", action="store_true", help="no progress display")
    p.set_defaults(func=_reproduce)
    f = sub.add_parser("frf", help="estimate transmissibility FRFs (H1) from a recording", formatter_class=_HelpFormatter)
    f.add_argument("file", help="recording (.csv, .npz or .mat) with a0, a1 and fs")
    f.add_argument("--out", default="hardmount-frf", help="output folder (default: ./hardmount-frf)")
    f.add_argument("--nperseg", type=int, default=2**14, help="Welch segment length (default 16384)")
    f.add_argument("--inputs", nargs="+", metavar="NAME", help="a0 channels to use (default: all)")
    f.add_argument("--outputs", nargs="+", metavar="NAME", help="a1 channels to use (default: all)")
    f.set_defaults(func=_frf)
    t = sub.add_parser("tune", help="least-squares weights from a recording made with feedforward off",
                       formatter_class=_HelpFormatter)
    t.add_argument("file", help="recording (.csv, .npz or .mat) with a0, a1 and fs")
    t.add_argument("--model", help="model file of the plant (P2hat); default: the paper's Appendix E model")
    t.add_argument("--n", type=int, default=5, help="weak-integrator order (default 5)")
    # --a-hz is read in Hz and handed on in rad/s (args.a), the unit the design's formulas use
    t.add_argument("--a-hz", dest="a", type=_hz_as_rad_s, default="2.0", metavar="HZ",
                   help="weak-integrator corner a in Hz (default 2.0, the paper's)")
    t.add_argument("--method", choices=("bilinear", "zoh"), default="bilinear", help="discretization of every filter")
    t.add_argument("--out", default="weights.npz", help="where to write the weights (default weights.npz)")
    t.add_argument("--export", metavar="FILE", help="also write a controller file with these weights (hardmount export format)")
    t.set_defaults(func=_tune)
    x = sub.add_parser("export", help="write the real-time controller (coefficients, weights, limits) to one file",
                       formatter_class=_HelpFormatter)
    from .export import add_arguments as export_arguments

    export_arguments(x)
    for action in x._actions:
        if action.dest == "on_bad_data":  # None leaves the guard rails' default (docs/guard-rails.md)
            action.help = "output policy on bad sensor data (default: ramp_to_zero, over 1024 samples)"
    x.set_defaults(func=_export)
    w = sub.add_parser("sweep", help="robustness sweep over perturbed plants, on Dask", formatter_class=_HelpFormatter)
    w.add_argument("--cases", type=int, default=16, help="number of perturbed plants (default 16)")
    w.add_argument("--rel", type=float, default=0.1, help="largest relative mount/mass error (default 0.1)")
    w.add_argument("--n", type=int, default=5, help="weak-integrator order (default 5)")
    w.add_argument("--duration", type=float, default=60.0, help="tuning time per case in s (default 60)")
    w.add_argument("--scheduler", default="processes",
                   help="processes (default), threads, synchronous, or a Dask scheduler address host:port")
    w.add_argument("--out", default="hardmount-sweep", help="output folder (default ./hardmount-sweep)")
    w.set_defaults(func=_sweep)
    b = sub.add_parser("bench", help="time the controller step and the closed-loop simulation",
                       formatter_class=_HelpFormatter)
    b.add_argument("--json", metavar="FILE", help="also write the measurements as JSON")
    b.add_argument("--samples", type=int, default=200_000, help="controller steps to time (default 200000)")
    b.add_argument("--seconds", type=float, default=40.0, help="simulated seconds of the closed loop (default 40)")
    b.set_defaults(func=_bench)
    return parser


def _frf(args) -> int:
    from pathlib import Path

    import numpy as np

    from .frf import estimate_frf
    from .recording import load_recording

    rec = load_recording(args.file)
    names0, names1 = list(rec.a0_names), list(rec.a1_names)
    ins = [names0.index(c) for c in args.inputs] if args.inputs else list(range(len(names0)))
    outs = [names1.index(c) for c in args.outputs] if args.outputs else list(range(len(names1)))
    nperseg = min(args.nperseg, rec.a0.shape[1] // 4)
    est = estimate_frf(rec.a0[ins], rec.a1[outs], rec.fs, nperseg=nperseg, noverlap=nperseg // 2,
                       input_names=[names0[i] for i in ins], output_names=[names1[i] for i in outs])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig, _ = est.plot()
    fig.savefig(out / "frf.png", dpi=110)
    np.savez(out / "frf.npz", freq_hz=est.freq_hz, H=est.H, coherence=est.coherence, bound=est.bound,
             inputs=np.array(est.input_names), outputs=np.array(est.output_names))
    print(f"{len(outs)}x{len(ins)} transmissibility from {args.file}: {est.n_averages:.0f} averages, "
          f"{est.freq_hz[1] - est.freq_hz[0]:.3g} Hz resolution, median coherence {np.median(est.coherence):.3f}")
    print(f"wrote {out / 'frf.png'} and {out / 'frf.npz'}")
    return 0


def _tune(args) -> int:
    import numpy as np

    from .model import load_model, stewart_flexible
    from .offline import offline_weights
    from .recording import load_recording
    from .selftuning.design import design_self_tuning

    rec = load_recording(args.file)
    model = load_model(args.model) if args.model else stewart_flexible()
    design = design_self_tuning(model, a=args.a, n=args.n, fs=rec.fs, method=args.method)
    est = offline_weights(rec, design)
    np.savez(args.out, w=est.w, w_star=design.w_star(), n_act=design.n_act, n_ref=design.n_ref, n=args.n,
             a=args.a, fs=rec.fs, method=args.method, model=model.name)
    reduction = 10 * np.log10(est.initial_cost / est.residual_cost)
    print(f"least-squares weights from {est.n_samples} samples: filtered-error power down {reduction:.1f} dB")
    print(f"wrote {args.out} (w, row by row: W is {design.n_act} x {2 * design.n_ref})")
    if args.export:
        from .export import export_controller

        path = export_controller(design, args.export, weights=est.w)
        print(f"wrote {path}: load it with hm_controller_create_from_file or hardmount.export.controller_from_file")
    return 0


def _export(args) -> int:
    from .export import run

    return run(args)


def _sweep(args) -> int:
    import json
    from pathlib import Path

    from .sweep import make_cases, run_sweep

    result = run_sweep(make_cases(args.cases, rel=args.rel, n=args.n, duration_s=args.duration),
                       scheduler=args.scheduler)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result.to_csv(out / "sweep.csv")
    fig, _ = result.plot()
    fig.savefig(out / "sweep.png", dpi=110)
    summary = result.summary()
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"{summary['finite']} of {summary['cases']} cases stayed finite; median bias vs the true w* "
          f"{summary['bias_vs_true_wstar']['median']:.3g} (worst {summary['bias_vs_true_wstar']['worst']:.3g}); "
          f"median reduction self-tuned {summary['reduction_db_selftuned']['median']:.1f} dB vs model-based "
          f"{summary['reduction_db_model_based']['median']:.1f} dB")
    print(f"wrote {out / 'sweep.csv'}, {out / 'sweep.png'}, {out / 'summary.json'}")
    return 0


def _bench(args) -> int:
    from .bench import main as bench_main

    return bench_main(args)


def main(argv=None) -> int:
    from .model import ModelError
    from .recording import RecordingError

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ModelError, RecordingError, FileNotFoundError) as exc:
        print(f"hardmount {args.command}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
