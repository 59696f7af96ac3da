"""The ``hardmount`` command line.

Every error is one line on stderr, ``hardmount <command>: <what was wrong and what would be
right>``, with exit code 2 for a bad command line (options are checked when parsed), 1 for
input refused at run time (a file, a model, a recording) and 3 for an unexpected failure.
``--debug`` shows the traceback instead.
"""
from __future__ import annotations

import argparse
import errno
import io
import math
import os
import sys
from pathlib import Path

__all__ = ["main", "positive_int", "int_range", "float_range", "input_file", "model_file", "output_file",
           "output_dir"]


# -- option types: each checks its value when the command line is parsed ----------------------
def _named(fn, name: str):
    fn.__name__ = name
    return fn


def int_range(lo: int, hi: int):
    """An argparse type: an integer in [lo, hi]."""
    span = f"a whole number >= {lo}" if hi == 2**31 - 1 else f"a whole number from {lo} to {hi}"

    def parse(text: str) -> int:
        try:
            value = int(text.strip(), 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {span}, got {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must be {span}, got {text!r}")
        return value
    return _named(parse, f"int in [{lo}, {hi}]")


positive_int = int_range(1, 2**31 - 1)


def float_range(lo: float, hi: float, *, lo_open: bool = True, hi_open: bool = False):
    """An argparse type: a finite number between lo and hi (open or closed ends)."""
    left, right = "(" if lo_open else "[", ")" if hi_open else "]"
    span = f"a finite number in {left}{lo:g}, {hi:g}{right}"
    if hi == sys.float_info.max:
        span = f"a finite number {'>' if lo_open else '>='} {lo:g}"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {span}, got {text!r}") from None
        inside = (value > lo if lo_open else value >= lo) and (value < hi if hi_open else value <= hi)
        if not (math.isfinite(value) and inside):
            raise argparse.ArgumentTypeError(f"must be {span}, got {text!r}")
        return value
    return _named(parse, span)


positive_float = float_range(0.0, sys.float_info.max)


def input_file(text: str) -> str:
    """An argparse type: an existing, readable regular file."""
    from ._files import check_regular_file

    if not text.strip():
        raise argparse.ArgumentTypeError("must be a file name, got an empty string")
    try:
        check_regular_file(Path(text), "file", 2**62)
    except (OSError, ValueError) as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def model_file(text: str):
    """An argparse type: a model file (.toml, .npz, .mat) that loads and passes every check of
    hardmount.load_model; the parsed value is the MechanicalModel. A missing, unreadable or
    invalid file is a usage error (exit 2) before anything runs."""
    from .model import ModelError, load_model

    input_file(text)
    try:
        return load_model(text)
    except ModelError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


MODEL_HELP = ("model file (.toml, .npz or .mat; docs/model-format.md), checked when the command line is read; "
              "default: the paper's flexible Stewart platform (Appendix E)")


def the_model(value):
    """The MechanicalModel of a --model option: as parsed, loaded from a path, or the paper's."""
    from .model import MechanicalModel, load_model, stewart_flexible

    if value is None:
        return stewart_flexible()
    return value if isinstance(value, MechanicalModel) else load_model(value)


def _writable_folder(folder: Path, text: str) -> None:
    """The nearest existing ancestor of ``folder`` must be a writable folder."""
    probe = folder
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise argparse.ArgumentTypeError(f"cannot write {text!r}: {str(probe)!r} is not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"cannot write {text!r}: the folder {str(probe)!r} is not writable")
    try:
        fs = os.statvfs(probe)
    except OSError:  # not every platform has statvfs
        return
    if fs.f_flag & os.ST_RDONLY:
        raise argparse.ArgumentTypeError(f"cannot write {text!r}: {str(probe)!r} is on a read-only file system")
    if fs.f_blocks == 0:  # /proc, /sys: files there are the kernel's, not storage
        raise argparse.ArgumentTypeError(f"cannot write {text!r}: {str(probe)!r} is on a virtual file system "
                                         "with no storage (such as /proc or /sys)")


def output_file(text: str) -> str:
    """An argparse type: a file that can be written, or replaced if it is a regular file."""
    if not text.strip():
        raise argparse.ArgumentTypeError("must be a file name, got an empty string")
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a folder; give a file name")
    if path.exists() and not path.is_file():
        raise argparse.ArgumentTypeError(f"{text!r} exists and is not a regular file (a device, FIFO or "
                                         "socket); give a file name")
    if path.exists() and not os.access(path, os.W_OK):
        raise argparse.ArgumentTypeError(f"{text!r} is read-only; give a writable file")
    if not path.parent.is_dir():
        raise argparse.ArgumentTypeError(f"cannot write {text!r}: the folder {str(path.parent)!r} does not exist")
    _writable_folder(path.parent, text)
    return text


def output_dir(text: str) -> str:
    """An argparse type: a folder that exists or can be made, and written into."""
    if not text.strip():
        raise argparse.ArgumentTypeError("must be a folder name, got an empty string")
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} exists and is not a folder; give a folder name")
    _writable_folder(path, text)
    return text


_WEIGHT_SUFFIXES = (".npz", ".txt", ".csv")


def weights_file(text: str) -> str:
    """An argparse type: an output file for weights, the format named by its suffix."""
    output_file(text)
    if Path(text).suffix.lower() not in _WEIGHT_SUFFIXES:
        raise argparse.ArgumentTypeError(f"{text!r}: the suffix must name the format, one of "
                                         f"{', '.join(_WEIGHT_SUFFIXES)}")
    return text


def scheduler(text: str) -> str:
    """An argparse type: processes, threads, synchronous, or a Dask scheduler address host:port."""
    if text in ("processes", "threads", "synchronous"):
        return text
    host, sep, port = text.rpartition(":")
    host = host.split("://", 1)[-1]
    if not (sep and host and port.isdigit() and 1 <= int(port) <= 65535):
        raise argparse.ArgumentTypeError(f"must be processes, threads, synchronous or a scheduler address "
                                         f"host:port (port 1-65535, e.g. tcp://10.0.0.5:8786), got {text!r}")
    return text


class _Parser(argparse.ArgumentParser):
    """argparse whose errors are one line: the command, what was wrong, where to look."""

    def error(self, message):  # noqa: D102 - argparse API
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)\n")


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows every option's default once: appended unless the help text already states one."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or action.default in (None, False, argparse.SUPPRESS):
            return text
        return super()._get_help_string(action)


def _positive_hz(text: str) -> float:
    """A corner frequency in Hz: finite and > 0."""
    try:
        hz = float(text)
    except ValueError:
        hz = float("nan")
    if not (hz > 0 and hz != float("inf")):
        raise argparse.ArgumentTypeError(f"must be a positive frequency in Hz, e.g. 2.0; got {text!r}")
    return hz


def _reproduce(args) -> int:
    from .reproduce import reproduce

    results = reproduce(args.out, quick=args.quick, show_progress=not args.no_progress, model=the_model(args.model))
    judged = [c for c in results["claims"] if c["pass"] is not None]
    failed = [c["id"] for c in judged if not c["pass"]]
    short = [c["id"] for c in results["claims"] if c["pass"] is None and c.get("needs_full_run")]
    na = [c["id"] for c in results["claims"] if c["pass"] is None and not c.get("needs_full_run")]
    n = len(judged)
    print(f"report: {args.out}/report.html ({n - len(failed)} of {n} claims and checks hold)")
    if short:
        print("not judged by the shortened run: " + ", ".join(short)
              + " (they need the full run's durations: run without --quick)")
    if na:
        print(f"not applying to {results['meta']['model']}: " + ", ".join(na)
              + " (they compare with the paper's numbers for its own plant)")
    if failed:
        print("not holding: " + ", ".join(failed) + " (the report says why)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = _Parser(
        prog="hardmount",
        description="Self-tuning MIMO disturbance feedforward for hard-mounted vibration isolators. "
                    "Frequencies are in Hz.",
        formatter_class=_HelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"hardmount {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("reproduce", help="run the paper's study and write the report", formatter_class=_HelpFormatter)
    p.add_argument("--out", default="hardmount-report", help="output folder (default: ./hardmount-report)")
    p.add_argument("--quick", action="store_true", help="a shortened run (for tests); the claims that need the "
                   "full run's durations are reported as not judged")
    p.add_argument("--no-progress", action="store_true", help="no progress display")
    p.add_argument("--model", metavar="FILE", help=MODEL_HELP + "; with another model the claims that compare with "
                   "the paper's numbers are reported as not applying")
    p.set_defaults(func=_reproduce)
    f = sub.add_parser("frf", help="estimate transmissibility FRFs (H1) from a recording", formatter_class=_HelpFormatter)
    f.add_argument("file", help="recording (.csv, .npz or .mat) with a0, a1 and fs")
    f.add_argument("--out", default="hardmount-frf", help="output folder (default: ./hardmount-frf)")
    f.add_argument("--nperseg", type=int, default=2**14, help="Welch segment length (default 16384)")
    f.add_argument("--inputs", nargs="+", metavar="NAME", help="a0 channels to use (default: all)")
    f.add_argument("--outputs", nargs="+", metavar="NAME", help="a1 channels to use (default: all)")
    f.add_argument("--model", metavar="FILE", help="model file (.toml, .npz or .mat) of the isolator recorded, checked "
                   "when the command line is read: the recording must have one a0 channel per floor axis and one a1 "
                   "channel per platform axis, and the channels are named by the model's axes")
    f.set_defaults(func=_frf)
    t = sub.add_parser("tune", help="least-squares weights from a recording made with feedforward off",
                       formatter_class=_HelpFormatter)
    t.add_argument("file", help="recording (.csv, .npz or .mat) with a0, a1 and fs")
    t.add_argument("--model", metavar="FILE", help=MODEL_HELP + "; the design's P2hat comes from it")
    t.add_argument("--n", type=int, default=5, help="weak-integrator order (default 5)")
    t.add_argument("--a-hz", type=_positive_hz, default="2.0", metavar="HZ",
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
    w.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: one per core; --scheduler processes only)")
    w.add_argument("--batch", type=int, default=8,
                   help="cases per task, tuned together in the core's lanes (default 8)")
    w.add_argument("--out", default="hardmount-sweep", help="output folder (default ./hardmount-sweep)")
    w.add_argument("--model", metavar="FILE", help=MODEL_HELP + "; the nominal model the plants are drawn around")
    w.set_defaults(func=_sweep)
    b = sub.add_parser("bench", help="time the controller step and the closed-loop simulation",
                       formatter_class=_HelpFormatter)
    b.add_argument("--json", metavar="FILE", help="also write the measurements as JSON")
    b.add_argument("--samples", type=int, default=200_000, help="controller steps to time (default 200000)")
    b.add_argument("--seconds", type=float, default=40.0, help="simulated seconds of the closed loop (default 40)")
    b.add_argument("--sweep", type=int, default=None, metavar="CASES",
                   help="also time a sweep of CASES cases of 60 s (hardmount.sweep.run_sweep) with one local "
                        "worker and with two, alternately, best of two each (64: about a minute here)")
    b.set_defaults(func=_bench)
    _check_when_parsed(parser, sub)
    return parser


# Options whose values have a range of their own; every other int option must be a positive
# integer, every other float option a finite positive number.
_OPTION_TYPES = {
    ("frf", "file"): input_file, ("frf", "out"): output_dir, ("frf", "nperseg"): int_range(16, 2**24),
    ("tune", "file"): input_file, ("tune", "model"): model_file, ("tune", "out"): weights_file,
    ("reproduce", "model"): model_file, ("sweep", "model"): model_file, ("frf", "model"): model_file,
    ("export", "model"): model_file,
    ("tune", "export"): output_file, ("tune", "n"): int_range(1, 20),
    ("sweep", "cases"): int_range(1, 100_000), ("sweep", "n"): int_range(1, 20),
    ("sweep", "rel"): float_range(0.0, 1.0, lo_open=False, hi_open=True),
    ("sweep", "duration"): float_range(0.0, 86_400.0), ("sweep", "workers"): int_range(1, 4096),
    ("sweep", "batch"): int_range(1, 4096), ("sweep", "out"): output_dir, ("sweep", "scheduler"): scheduler,
    ("bench", "json"): output_file, ("bench", "samples"): int_range(1, 10**9),
    ("bench", "seconds"): float_range(0.0, 3600.0), ("bench", "sweep"): int_range(1, 100_000),
    ("reproduce", "out"): output_dir,
}


def _check_when_parsed(parser: argparse.ArgumentParser, sub) -> None:
    """Give every option of every command its checking type (``_OPTION_TYPES``) and --debug."""
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    unused = set(_OPTION_TYPES)
    for command, p in sub.choices.items():
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show the traceback of an error")
        for action in p._actions:
            key = (command, action.dest)
            if key in _OPTION_TYPES:
                action.type = _OPTION_TYPES[key]
                unused.discard(key)
            elif action.type is int:
                action.type = positive_int
            elif action.type is float:
                action.type = positive_float
    assert not unused, f"_OPTION_TYPES names options that do not exist: {sorted(unused)}"


def _frf(args) -> int:
    from pathlib import Path

    import numpy as np

    from .frf import estimate_frf
    from .recording import load_recording

    rec = load_recording(args.file)
    _check_scale(rec)
    names0, names1 = list(rec.a0_names), list(rec.a1_names)
    if args.model is not None:
        names0, names1 = _model_channels(args.file, rec, the_model(args.model))
    ins = _channels("--inputs", "a0", args.inputs, names0)
    outs = _channels("--outputs", "a1", args.outputs, names1)
    if rec.n_samples < 64:
        raise ValueError(f"{args.file} has {rec.n_samples} sample(s); an FRF needs at least 64 (4 segments of 16)")
    nperseg = min(args.nperseg, rec.a0.shape[1] // 4)
    est = estimate_frf(rec.a0[ins], rec.a1[outs], rec.fs, nperseg=nperseg, noverlap=nperseg // 2,
                       input_names=[names0[i] for i in ins], output_names=[names1[i] for i in outs])
    if not (np.all(np.isfinite(est.H)) and np.all(np.isfinite(est.coherence))):
        raise ValueError(f"the FRF of {args.file} is not finite: a0 does not excite every input channel "
                         "(a constant or dependent channel); drop it with --inputs")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig, _ = est.plot()
    png, arrays = io.BytesIO(), io.BytesIO()
    fig.savefig(png, format="png", dpi=110)
    np.savez(arrays, freq_hz=est.freq_hz, H=est.H, coherence=est.coherence, bound=est.bound,
             inputs=np.array(est.input_names), outputs=np.array(est.output_names))
    _write(out / "frf.png", png.getvalue())
    _write(out / "frf.npz", arrays.getvalue())
    print(f"{len(outs)}x{len(ins)} transmissibility from {args.file}: {est.n_averages:.0f} averages, "
          f"{est.freq_hz[1] - est.freq_hz[0]:.3g} Hz resolution, median coherence {np.median(est.coherence):.3f}")
    print(f"wrote {out / 'frf.png'} and {out / 'frf.npz'}")
    return 0


def _model_channels(file: str, rec, model) -> tuple[list, list]:
    """The recording's channels named by the model's axes: a0 by the floor axes, a1 by the
    platform axes, in order. Channels the recording names itself must carry those names."""
    from .recording import _default_names

    label = f"model {model.name!r}" if model.name else "the model"
    out = []
    for g, axes, side in (("a0", model.floor_axes, "floor"), ("a1", model.platform_axes, "platform")):
        names = tuple(rec.names(g))
        if len(names) != len(axes):
            raise ValueError(f"{file} has {len(names)} {g} channel(s) but {label} has {len(axes)} {side} axes "
                             f"({', '.join(axes)}); record one {g} channel per {side} axis, in that order")
        if names not in (tuple(axes), _default_names(len(names))):
            raise ValueError(f"{file} names its {g} channels {', '.join(names)} but the {side} axes of {label} are "
                             f"{', '.join(axes)}; name them so (or ch0, ch1, ...), in that order")
        out.append(list(axes))
    return out[0], out[1]


def _tune(args) -> int:
    import numpy as np

    from .offline import offline_weights
    from .recording import load_recording
    from .selftuning.design import design_self_tuning

    rec = load_recording(args.file)
    _check_scale(rec)
    model = the_model(args.model)
    design = design_self_tuning(model, a_hz=args.a_hz, n=args.n, fs=rec.fs, method=args.method)
    est = offline_weights(rec, design)
    _save_weights(args.out, w=est.w, w_star=design.w_star(), n_act=design.n_act, n_ref=design.n_ref, n=args.n,
             a_hz=args.a_hz, fs=rec.fs, method=args.method, model=model.name)
    reduction = 10 * np.log10(est.initial_cost / est.residual_cost)
    print(f"least-squares weights from {est.n_samples} samples: filtered-error power down {reduction:.1f} dB")
    print(f"wrote {args.out} (w, row by row: W is {design.n_act} x {2 * design.n_ref})")
    if args.export:
        from .export import export_controller

        path = export_controller(design, args.export, weights=est.w)
        print(f"wrote {path}: load it with hm_controller_create_from_file or hardmount.export.controller_from_file")
    return 0


def _channels(option: str, group: str, chosen, names: list) -> list:
    """Row indices of the ``chosen`` channel names (all by default)."""
    if not chosen:
        return list(range(len(names)))
    unknown = [c for c in chosen if c not in names]
    if unknown:
        raise ValueError(f"{option}: no {group} channel {unknown[0]!r} in the recording; it has {', '.join(names)}")
    if len(set(chosen)) != len(chosen):
        raise ValueError(f"{option}: a channel is named twice ({' '.join(chosen)}); name each once")
    return [names.index(c) for c in chosen]


# Products and sums of squares of a recording must stay finite in float64.
_MAX_ABS_SIGNAL = 1e100


def _check_scale(rec) -> None:
    import numpy as np

    for g in ("a0", "a1"):
        peak = float(np.max(np.abs(getattr(rec, g))))
        if peak > _MAX_ABS_SIGNAL:
            raise ValueError(f"{g} reaches {peak:.3g}: too large for sums of squares in float64; record in units "
                             f"that keep |{g}| below {_MAX_ABS_SIGNAL:g}")
        if peak == 0.0:
            raise ValueError(f"{g} is zero everywhere: nothing to estimate from; check the recording")


def _write(path, data: bytes) -> None:
    """Write ``data`` to exactly ``path``, whole or not at all (a failed write leaves no partial
    file), an OSError naming ``path``."""
    from .export import atomic_write

    try:
        atomic_write(path, data)
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(path)) from None


def _save_weights(path: str, **arrays) -> None:
    """Write the weights to exactly ``path``, in the format its suffix names (.npz, .txt, .csv)."""
    import numpy as np

    buf = io.BytesIO()
    if Path(path).suffix.lower() == ".npz":
        np.savez(buf, **arrays)  # to a file object: numpy appends no .npz to the name
    else:
        W = np.asarray(arrays["w"]).reshape(int(arrays["n_act"]), -1)
        about = ", ".join(f"{k} = {v}" for k, v in arrays.items() if k != "n_act" and np.ndim(v) == 0)
        np.savetxt(buf, W, delimiter="," if path.lower().endswith(".csv") else " ", fmt="%s",
                   header=f"hardmount weights W ({W.shape[0]} x {W.shape[1]}), row by row; {about}")
    _write(path, buf.getvalue())


def _export(args) -> int:
    from .export import run

    return run(args)


def _sweep(args) -> int:
    import json
    from pathlib import Path

    from .sweep import make_cases, run_sweep

    result = run_sweep(make_cases(args.cases, rel=args.rel, n=args.n, duration_s=args.duration,
                                  model=the_model(args.model) if args.model is not None else None),
                       scheduler=args.scheduler, workers=args.workers, batch=args.batch)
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
    meta = result.meta
    print(f"{summary['cases']} cases ({meta['plant_seconds']:.0f} plant-seconds tuned, with their design work) in "
          f"{meta['seconds']:.1f} s: {meta['plant_seconds'] / meta['seconds']:.0f}x real time")
    print(f"wrote {out / 'sweep.csv'}, {out / 'sweep.png'}, {out / 'summary.json'}")
    return 0


def _bench(args) -> int:
    from .bench import main as bench_main

    return bench_main(args)


def _one_line(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        where = f"{exc.filename}: " if exc.filename else ""
        hint = {errno.ENOSPC: "free some space or write elsewhere", errno.EFBIG: "free some space or write elsewhere",
                errno.EISDIR: "give a file name, not a folder",
                errno.ENOENT: "check the path", errno.EACCES: "choose a writable location",
                errno.EROFS: "choose a writable location", errno.EPERM: "choose a writable location"}
        text = f"{where}{exc.strerror}" + (f"; {hint[exc.errno]}" if exc.errno in hint else "")
    else:
        text = str(exc) or type(exc).__name__
    return " ".join(text.split())


def _refused_by_hardmount(exc: BaseException) -> bool:
    """A refusal is an OSError, or a ValueError raised by hardmount's own checks (the last
    frame of its traceback is in this package); anything else is an unexpected failure."""
    if isinstance(exc, OSError):
        return True
    if not isinstance(exc, ValueError):
        return False
    tb = exc.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    here = os.path.dirname(os.path.abspath(__file__))
    return tb is not None and os.path.abspath(tb.tb_frame.f_code.co_filename).startswith(here + os.sep)


def main(argv=None) -> int:
    """Run the command line; returns the exit code (0 done, 1 refused, 2 bad usage, 3 failed)."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # --help, --version and usage errors: argparse has printed them
        return exc.code if isinstance(exc.code, int) else 0 if exc.code is None else 2
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print(f"hardmount {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if args.debug:
            raise
        if _refused_by_hardmount(exc):
            print(f"hardmount {args.command}: {_one_line(exc)}", file=sys.stderr)
            return 1
        print(f"hardmount {args.command}: unexpected {type(exc).__name__}: {_one_line(exc)} "
              "(run again with --debug for the traceback, and please report it)", file=sys.stderr)
        return 3


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
