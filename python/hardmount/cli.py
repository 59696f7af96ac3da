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


def _loaded(text: str, load, error):
    """``load(text)`` of a readable input file, its ``error`` as an argparse usage error."""
    input_file(text)
    try:
        return load(text)
    except error as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def model_file(text: str):
    """An argparse type: a model file (.toml, .npz, .mat) that loads and passes every check of
    hardmount.load_model; the parsed value is the MechanicalModel. A missing, unreadable or
    invalid file is a usage error (exit 2) before anything runs."""
    from .model import ModelError, load_model

    return _loaded(text, load_model, ModelError)


MODEL_HELP = ("model file (.toml, .npz or .mat; docs/model-format.md), checked when the command line is read; "
              "default: the paper's flexible Stewart platform (Appendix E)")


def the_model(value):
    """The MechanicalModel of a --model option: as parsed, loaded from a path, or the paper's."""
    from .model import MechanicalModel, load_model, stewart_flexible

    if value is None:
        return stewart_flexible()
    return value if isinstance(value, MechanicalModel) else load_model(value)


def plant_file(text: str):
    """An argparse type: a plant file (.toml, .npz, .mat) that loads and passes every check
    of hardmount.load_plant; the parsed value is the Plant. A missing, unreadable or
    invalid file is a usage error (exit 2) before anything runs."""
    from .plant_file import PlantError, load_plant

    return _loaded(text, load_plant, PlantError)


PLANT_HELP = ("plant file (.toml, .npz or .mat; docs/plant-format.md: transfer functions, a state space or a "
              "measured FRF, the first n_ref inputs a0, the others u), checked when the command line is read")


def plant_design(plant, *, fs=None, **kw):
    """hardmount.plant_file.plant_design (kept here for the commands)."""
    from .plant_file import plant_design as design

    return design(plant, fs=fs, **kw)


def the_plant(value):
    """The Plant of a --plant option: as parsed, or loaded from a path."""
    from .plant_file import Plant, load_plant

    return value if isinstance(value, Plant) else load_plant(value)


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
_PLANT_SUFFIXES = (".toml", ".npz", ".mat")


def _suffixed_output(text: str, suffixes: tuple) -> str:
    """An output file whose suffix names its format, one of ``suffixes``."""
    output_file(text)
    if Path(text).suffix.lower() not in suffixes:
        raise argparse.ArgumentTypeError(f"{text!r}: the suffix must name the format, one of {', '.join(suffixes)}")
    return text


def plant_out_file(text: str) -> str:
    """An argparse type: an output file for a plant, the format named by its suffix."""
    return _suffixed_output(text, _PLANT_SUFFIXES)


def weights_file(text: str) -> str:
    """An argparse type: an output file for weights, the format named by its suffix."""
    return _suffixed_output(text, _WEIGHT_SUFFIXES)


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
    unjudged = [c for c in results["claims"] if c["pass"] is None and not c.get("needs_full_run")]
    paper_only = "the target is a number of the paper's"  # Claim.for_model's reason
    na = [c["id"] for c in unjudged if c.get("not_applicable", "").startswith(paper_only)]
    not_run = [c for c in unjudged if not c.get("not_applicable", "").startswith(paper_only)]
    n = len(judged)
    print(f"report: {args.out}/report.html ({n - len(failed)} of {n} claims and checks hold)")
    if short:
        print("not judged by the shortened run: " + ", ".join(short)
              + " (they need the full run's durations: run without --quick)")
    if na:
        print(f"not applying to {results['meta']['model']}: " + ", ".join(na)
              + " (they compare with the paper's numbers for its own plant)")
    for c in not_run:
        print(f"not judged: {c['id']} ({c.get('not_applicable', '')})")
    if failed:
        print("not holding: " + ", ".join(failed) + " (the report says why)")
    from .bench import machine_words

    meta = results["meta"]
    print(f"study time: {meta['seconds']:.0f} s on this machine ({machine_words(meta['machine'])}; "
          "it depends on the cores, the kernel path and what else runs)")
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
    fsrc = f.add_mutually_exclusive_group()
    fsrc.add_argument("--model", metavar="FILE", help="model file (.toml, .npz or .mat) of the isolator recorded, "
                      "checked when the command line is read: the recording must have one a0 channel per floor axis "
                      "and one a1 channel per platform axis, and the channels are named by the model's axes")
    fsrc.add_argument("--plant", metavar="FILE", help=PLANT_HELP + "; the channels are the plant's (a0 in, a1 out, "
                      "and u in where the recording has them), named as it names them, and its response is drawn "
                      "over the estimate and compared with it")
    f.set_defaults(func=_frf)
    t = sub.add_parser("tune", help="least-squares weights from a recording made with feedforward off",
                       formatter_class=_HelpFormatter)
    t.add_argument("file", help="recording (.csv, .npz or .mat) with a0, a1 and fs")
    tsrc = t.add_mutually_exclusive_group()
    tsrc.add_argument("--model", metavar="FILE", help=MODEL_HELP + "; the design's P2hat comes from it")
    tsrc.add_argument("--plant", metavar="FILE", help=PLANT_HELP + "; the design is hardmount.design of its P2hat, "
                      "at the recording's rate")
    t.add_argument("--n", type=int, default=5, help="weak-integrator order (default 5)")
    t.add_argument("--a-hz", type=_positive_hz, default="2.0", metavar="HZ",
                   help="weak-integrator corner a in Hz (default 2.0, the paper's)")
    t.add_argument("--method", choices=("bilinear", "zoh"), default="bilinear", help="discretization of every filter")
    t.add_argument("--out", default="weights.npz", help="where to write the weights (default weights.npz)")
    t.add_argument("--export", metavar="FILE", help="also write a controller file with these weights (hardmount export format)")
    t.set_defaults(func=_tune)
    x = sub.add_parser("export", help="write the real-time controller (coefficients, weights, limits) to one file",
                       formatter_class=_HelpFormatter)
    _export_arguments(x)
    for action in x._actions:
        if action.dest == "on_bad_data":  # None leaves the guard rails' default (docs/guard-rails.md)
            action.help = "output policy on bad sensor data (default: ramp_to_zero, over 1024 samples)"
    x.set_defaults(func=_export)
    w = sub.add_parser("sweep", help="robustness sweep over perturbed plants, on Dask", formatter_class=_HelpFormatter)
    w.add_argument("--cases", type=int, default=16, help="number of perturbed plants (default 16)")
    w.add_argument("--rel", type=float, default=0.1, help="largest relative mount/mass error (default 0.1)")
    w.add_argument("--n", type=int, default=5, help="weak-integrator order (default 5)")
    w.add_argument("--duration", type=float, default=60.0, help="tuning time per case in s (default 60)")
    w.add_argument("--mu-bar", type=float, default=None, help="normalized step (45), in (0, 2) (default 1e-3 for a "
                   "model; the design's for a --plant)")
    w.add_argument("--scheduler", default="processes",
                   help="processes (default), threads, synchronous, or a Dask scheduler address host:port")
    w.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: one per core; --scheduler processes only)")
    w.add_argument("--batch", type=int, default=8,
                   help="cases per task, tuned together in the core's lanes (default 8)")
    w.add_argument("--out", default="hardmount-sweep", help="output folder (default ./hardmount-sweep)")
    wsrc = w.add_mutually_exclusive_group()
    wsrc.add_argument("--model", metavar="FILE", help=MODEL_HELP + "; the nominal model the plants are drawn around")
    wsrc.add_argument("--plant", metavar="FILE", help=PLANT_HELP + "; the nominal plant: each case moves its poles "
                      "and zeros by up to --rel (hardmount.sweep.perturbed_plant), the controller is designed for "
                      "the nominal P2hat and tuned on the moved plant")
    w.set_defaults(func=_sweep)
    g = sub.add_parser("design", help="design the controller for a plant file, say what was picked and why, and "
                       "predict the a1 attenuation", formatter_class=_HelpFormatter)
    g.add_argument("plant", metavar="FILE", help=PLANT_HELP)
    g.add_argument("--out", default="hardmount-design", help="folder for learning_curve.png, attenuation.png and "
                   "design.json (default ./hardmount-design)")
    g.add_argument("--duration", type=float, default=60.0, help="tuning time simulated, in s (default 60)")
    g.add_argument("--n", type=int, default=5, help="weak-integrator order (default 5)")
    g.add_argument("--a-hz", type=_positive_hz, default="2.0", metavar="HZ",
                   help="weak-integrator corner a in Hz (default 2.0, the paper's)")
    g.add_argument("--mu-bar", type=float, default=None, help="normalized step, in (0, 2) (default: the design's, "
                   "1e-3 for the LMS updates (45) and 1 for mfxrls)")
    g.add_argument("--update", choices=("felms", "fxlms", "hybrid", "mfxrls"), help="the update (default: the one "
                   "hardmount.design picks for the plant)")
    g.add_argument("--method", choices=("bilinear", "zoh"), default="bilinear", help="discretization of every filter")
    g.add_argument("--fs", type=float, default=None, help="sample rate in Hz for a continuous plant (default 6400; "
                   "a discrete plant runs at 1/dt)")
    g.add_argument("--seed", type=int, default=0, help="seed of the white floor motion simulated (default 0)")
    g.add_argument("--export", metavar="FILE", help="also write the controller file (hardmount export format), "
                   "weights zero")
    g.set_defaults(func=_design)
    d = sub.add_parser("identify", help="identify P1 (a0 -> a1) and P2hat (u -> a1) from a recording with excitation "
                       "on u, and write a plant file", formatter_class=_HelpFormatter)
    d.add_argument("file", help="recording (.csv, .npz or .mat) with a0, a1, u and fs (docs/plant-format.md)")
    d.add_argument("--out", default="plant.toml", help="plant file to write, .toml, .npz or .mat (default plant.toml)")
    d.add_argument("--structure", choices=("arx", "fir", "frf"), default="arx",
                   help="arx (a denominator per output, Steiglitz-McBride), fir, or frf (the H1 estimate fitted by "
                   "vector fitting)")
    d.add_argument("--nperseg", type=int, default=None, help="frf: segment length of the H1 estimate, fs / nperseg "
                   "its resolution (default: the longest power of two to 4096 with 8 averages per input)")
    d.add_argument("--max-order", type=int, default=8, help="largest na and nb tried (fir: 8 times as many taps) "
                   "(default 8)")
    d.add_argument("--holdout", type=float, default=0.3, help="fraction at the end held out to report the fit "
                   "(default 0.3)")
    d.add_argument("--zeros-at-one", choices=("auto", "0", "1", "2"), default="auto",
                   help="zeros at z = 1 of the actuator paths (2: accelerometers on a hard-mounted machine)")
    d.set_defaults(func=_identify)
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
    ("sweep", "mu_bar"): float_range(0.0, 2.0, hi_open=True),
    ("bench", "json"): output_file, ("bench", "samples"): int_range(1, 10**9),
    ("bench", "seconds"): float_range(0.0, 3600.0), ("bench", "sweep"): int_range(1, 100_000),
    ("reproduce", "out"): output_dir,
    ("frf", "plant"): plant_file, ("tune", "plant"): plant_file, ("sweep", "plant"): plant_file,
    ("design", "plant"): plant_file, ("design", "out"): output_dir, ("design", "duration"): float_range(0.0, 86_400.0),
    ("design", "n"): int_range(1, 20), ("design", "mu_bar"): float_range(0.0, 2.0, hi_open=True),
    ("design", "fs"): float_range(0.0, 1e6), ("design", "seed"): int_range(0, 2**31 - 1),
    ("design", "export"): output_file,
    ("identify", "file"): input_file, ("identify", "out"): plant_out_file, ("identify", "max_order"): int_range(1, 30),
    ("identify", "nperseg"): int_range(16, 2**24),
    ("identify", "holdout"): float_range(0.05, 0.5, lo_open=False),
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
    if args.plant is not None:
        return _frf_plant(args, rec, the_plant(args.plant))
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


def _plant_channels(file: str, rec, plant) -> tuple[list, list]:
    """The recording's rows [a0; u] and a1 as the plant's inputs and outputs: (input rows,
    each (group, row); output names). a0 must have one channel per reference input of the
    plant and a1 one per output; u, where recorded, one per actuator. Channels the
    recording names itself must carry the plant's names."""
    from .plant_file import default_input_names, default_output_names
    from .recording import _default_names

    label = f"plant {plant.name!r}" if plant.name else "the plant"
    rows = []
    defaults_in = default_input_names(plant.n_ref, plant.n_act)
    sides = [("a0", plant.a0_names, defaults_in[:plant.n_ref], "reference input")]
    if rec.u is not None:
        sides.append(("u", plant.u_names, defaults_in[plant.n_ref:], "actuator input"))
    sides.append(("a1", plant.output_names, default_output_names(plant.n_sens), "output"))
    for g, names, defaults, side in sides:
        got = tuple(rec.names(g))
        if g == "a0" and plant.n_ref == 0:
            continue
        if len(got) != len(names):
            raise ValueError(f"{file} has {len(got)} {g} channel(s) but {label} has {len(names)} {side}s "
                             f"({', '.join(names)}); record one {g} channel per {side}, in that order")
        bare = tuple(n[len(g) + 1:] if n.startswith(f"{g}:") else n for n in names)  # identify's a0:x, u:x
        if got not in (tuple(names), bare, _default_names(len(got))) and tuple(names) != tuple(defaults):
            raise ValueError(f"{file} names its {g} channels {', '.join(got)} but the {side}s of {label} are "
                             f"{', '.join(names)}; name them so (or ch0, ch1, ...), in that order")
        if g != "a1":
            rows += [(g, k) for k in range(len(names))]
    return rows, list(plant.output_names)


def _frf_plant(args, rec, plant) -> int:
    import numpy as np

    from .frf import estimate_frf

    rows, names1 = _plant_channels(args.file, rec, plant)
    if not rows:
        label = f"plant {plant.name!r}" if plant.name else "the plant"
        raise ValueError(f"{label} holds P2hat alone (n_ref = 0) and {args.file} has no u channels: nothing to "
                         "estimate its response from; record the actuator signals as u:<name> columns")
    names0 = [plant.input_names[k if g == "a0" else plant.n_ref + k] for g, k in rows]
    cols = [plant.input_names.index(n) for n in names0]
    ins = _channels("--inputs", "input", args.inputs, names0)
    outs = _channels("--outputs", "a1", args.outputs, names1)
    if rec.n_samples < 64:
        raise ValueError(f"{args.file} has {rec.n_samples} sample(s); an FRF needs at least 64 (4 segments of 16)")
    x = np.vstack([getattr(rec, g)[k] for g, k in rows])
    nperseg = min(args.nperseg, rec.n_samples // 4)
    est = estimate_frf(x[ins], rec.a1[outs], rec.fs, nperseg=nperseg, noverlap=nperseg // 2,
                       input_names=[names0[i] for i in ins], output_names=[names1[i] for i in outs])
    if not (np.all(np.isfinite(est.H)) and np.all(np.isfinite(est.coherence))):
        raise ValueError(f"the FRF of {args.file} is not finite: an input channel is not excited; drop it with "
                         "--inputs")
    keep = est.freq_hz > 0
    f = est.freq_hz[keep]
    Hp = plant.freqresp(f)[np.ix_(outs, [cols[i] for i in ins])]
    He = est.H[:, :, keep]
    r = est.bound[:, :, keep]
    with np.errstate(divide="ignore", invalid="ignore"):
        miss = np.abs(20 * np.log10(np.abs(He) / np.abs(Hp)))
    precise = r < 0.1 * np.abs(He)  # the estimate within +-0.8 dB at the bound's confidence
    inside = float(np.mean(np.abs(He - Hp) <= r))
    judged = [(float(np.median(miss[o, i][precise[o, i]])), o, i) for o in range(len(outs)) for i in range(len(ins))
              if np.any(precise[o, i]) and np.all(np.isfinite(miss[o, i][precise[o, i]]))]
    from .plots import new_figure

    n_out, n_in = est.shape
    fig, axes = new_figure(n_out, n_in, figsize=(2.8 * n_in + 1.0, 2.2 * n_out + 0.6), sharex=True, squeeze=False)
    for o in range(n_out):
        for i in range(n_in):
            axes[o, i].semilogx(f, 20 * np.log10(np.maximum(np.abs(Hp[o, i]), 1e-300)), color="k", lw=0.9, ls="--",
                                label=f"plant file {plant.name or ''}".strip())
    est.plot(axes=axes)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    png, arrays = io.BytesIO(), io.BytesIO()
    fig.savefig(png, format="png", dpi=110)
    np.savez(arrays, freq_hz=est.freq_hz, H=est.H, coherence=est.coherence, bound=est.bound,
             inputs=np.array(est.input_names), outputs=np.array(est.output_names),
             H_plant=plant.freqresp(est.freq_hz)[np.ix_(outs, [cols[i] for i in ins])])
    _write(out / "frf.png", png.getvalue())
    _write(out / "frf.npz", arrays.getvalue())
    print(f"{len(outs)}x{len(ins)} response from {args.file} ({', '.join(est.input_names)} to "
          f"{', '.join(est.output_names)}): {est.n_averages:.0f} averages, {f[1] - f[0]:.3g} Hz resolution, "
          f"median coherence {np.median(est.coherence):.3f}")
    print(f"against the plant file: its response lies inside the estimate's {est.confidence:.0%} confidence bound "
          f"at {100 * inside:.1f} % of the frequencies and elements")
    if judged:
        worst = max(judged)
        print(f"median |dB difference| where the estimate's bound is within 10 % of it: "
              f"{np.median([j[0] for j in judged]):.2f} dB (largest, {est.output_names[worst[1]]} / "
              f"{est.input_names[worst[2]]}: {worst[0]:.2f} dB)")
    else:
        print("no frequency where the estimate's bound is within 10 % of it: record longer to compare in dB")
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
    if args.plant is not None:
        plant = the_plant(args.plant)
        _plant_channels(args.file, rec, plant)
        if plant.n_ref == 0 and rec.a0.shape[0] != plant.n_sens:
            raise ValueError(f"{args.file} has {rec.a0.shape[0]} a0 channel(s); the plant file holds P2hat alone "
                             f"(n_ref = 0), whose design takes one a0 channel per sensor ({plant.n_sens})")
        design = plant_design(plant, fs=rec.fs, fs_from="the recording's rate", a_hz=args.a_hz, n=args.n,
                              method=args.method)
        print(f"picked {design.update}: {design.picked}")
        est = offline_weights(rec, design)
        _save_weights(args.out, w=est.w, n_act=design.n_act, n_ref=design.n_ref, n=args.n, a_hz=args.a_hz, fs=rec.fs,
                      method=args.method, update=design.update, plant=plant.name)
    else:
        model = the_model(args.model)
        design = design_self_tuning(model, a_hz=args.a_hz, n=args.n, fs=rec.fs, method=args.method)
        est = offline_weights(rec, design)
        _save_weights(args.out, w=est.w, w_star=design.w_star(), n_act=design.n_act, n_ref=design.n_ref, n=args.n,
                      a_hz=args.a_hz, fs=rec.fs, method=args.method, model=model.name)
    reduction = 10 * np.log10(est.initial_cost / est.residual_cost)
    print(f"least-squares weights from {est.n_samples} samples: filtered-error power down {reduction:.1f} dB")
    print(f"wrote {args.out} (w, row by row: W is {design.n_act} x {design.n_weights // design.n_act})")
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


def _check_scale(rec, groups=("a0", "a1")) -> None:
    import numpy as np

    for g in groups:
        peak = float(np.max(np.abs(getattr(rec, g))))
        if peak > _MAX_ABS_SIGNAL:
            raise ValueError(f"{g} reaches {peak:.3g}: too large for sums of squares in float64; record in units "
                             f"that keep |{g}| below {_MAX_ABS_SIGNAL:g}")
        if peak == 0.0:
            raise ValueError(f"{g} is zero everywhere: nothing to estimate from; check the recording")


def _write(path, data: bytes) -> None:
    """Write ``data`` to exactly ``path``, whole or not at all (a failed write leaves no partial
    file), an OSError naming ``path`` (hardmount._files.write_atomic)."""
    from ._files import write_atomic

    write_atomic(path, data)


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


def _export_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The options of ``hardmount export``."""
    p.add_argument("out", type=output_file, help="controller file to write (e.g. paper.hmc)")
    source = p.add_mutually_exclusive_group()
    source.add_argument("--model", type=model_file, metavar="FILE", help=MODEL_HELP)
    source.add_argument("--plant", type=plant_file, metavar="FILE", help=PLANT_HELP + "; the controller is "
                        "designed for its P2hat by hardmount.design, which picks the update")
    p.add_argument("--n", type=int_range(1, 20), default=5, help="order n of the weak integrator (default 5)")
    p.add_argument("--fs", type=float_range(0.0, 1e6), default=None,
                   help="sample rate in Hz (default 6400, or 1/dt of a discrete --plant)")
    p.add_argument("--method", default="bilinear", choices=["bilinear", "zoh"], help="discretization")
    p.add_argument("--mu-bar", type=float_range(0.0, 2.0, hi_open=True), default=None,
                   help="normalized step (45), in (0, 2) (default 1e-3; for a --plant the design's)")
    p.add_argument("--weights", choices=["zero", "w_star"], default="zero",
                   help="initial weights: zeros (self-tune from scratch) or the model-based W*")
    p.add_argument("--u-max", type=float_range(0.0, 1e12),
                   help="actuator limit |u_i| <= U_MAX for every actuator (default: none)")
    p.add_argument("--sensor-max", type=float_range(0.0, 1e12),
                   help="sensor range |a0|, |a1| <= SENSOR_MAX (default 1e6)")
    p.add_argument("--on-bad-data", choices=["hold", "ramp_to_zero"], help="output policy on bad sensor data")
    return p


def _export(args) -> int:
    from .export import FORMAT_VERSION, export_controller
    from .selftuning.design import design_self_tuning

    if args.plant is not None:
        if args.weights == "w_star":
            raise ValueError("--weights w_star is the model-based W* of a model file; a plant file has none: "
                             "export zeros (the controller tunes itself) or tune offline first "
                             "(hardmount tune REC --plant FILE --export OUT)")
        design = plant_design(args.plant, fs=args.fs, n=args.n, method=args.method, mu_bar=args.mu_bar)
        print(f"picked {design.update}: {design.picked}")
    else:
        model = the_model(args.model)
        design = design_self_tuning(model, n=args.n, fs=args.fs or 6400.0, method=args.method,
                                    mu_bar=1e-3 if args.mu_bar is None else args.mu_bar)
    guard = {}
    if args.u_max is not None:
        guard["u_max"] = args.u_max
    if args.sensor_max is not None:
        guard["a0_max"] = guard["a1_max"] = args.sensor_max
    if args.on_bad_data is not None:
        guard["on_bad_data"] = args.on_bad_data
    w = design.w_star() if args.weights == "w_star" else None
    try:
        path = export_controller(design, args.out, weights=w, guard=guard)
    except OSError as exc:  # a failed write names the temporary file, or none: name the target
        raise OSError(exc.errno, exc.strerror, str(args.out)) from None
    print(f"wrote {path} ({path.stat().st_size} bytes, format version {FORMAT_VERSION}, "
          f"{design.n_act}x{design.n_weights // design.n_act} weights, fs = {design.fs:g} Hz)")
    return 0


def _sweep(args) -> int:
    import json
    from pathlib import Path

    from ._files import save_figure
    from .sweep import make_cases, run_sweep

    mu_bar = args.mu_bar if args.mu_bar is not None or args.plant is not None else 1e-3
    result = run_sweep(make_cases(args.cases, rel=args.rel, n=args.n, duration_s=args.duration, mu_bar=mu_bar,
                                  model=the_model(args.model) if args.model is not None else None,
                                  plant=the_plant(args.plant) if args.plant is not None else None),
                       scheduler=args.scheduler, workers=args.workers, batch=args.batch)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result.to_csv(out / "sweep.csv")
    fig, _ = result.plot()
    save_figure(fig, out / "sweep.png", dpi=110)
    summary = result.summary()
    _write(out / "summary.json", json.dumps(summary, indent=1).encode())
    versus = "the true plant's Wiener optimum" if args.plant is not None else "the true w*"
    print(f"{summary['finite']} of {summary['cases']} cases stayed finite, {summary['judged']} judged (outputs not "
          f"held by the guard: sweep.csv's faults, held_samples); median bias vs {versus} "
          f"{summary['bias_vs_true_wstar']['median']:.3g} (worst {summary['bias_vs_true_wstar']['worst']:.3g}); "
          f"median reduction self-tuned {summary['reduction_db_selftuned']['median']:.1f} dB vs model-based "
          f"{summary['reduction_db_model_based']['median']:.1f} dB")
    meta = result.meta
    print(f"{summary['cases']} cases ({meta['plant_seconds']:.0f} plant-seconds tuned, with their design work) in "
          f"{meta['seconds']:.1f} s: {meta['plant_seconds'] / meta['seconds']:.0f}x real time")
    print(f"wrote {out / 'sweep.csv'}, {out / 'sweep.png'}, {out / 'summary.json'}")
    return 0


def _design(args) -> int:
    import json

    import numpy as np

    from .selftuning.simulate import simulate

    plant = the_plant(args.plant)
    d = plant_design(plant, fs=args.fs, n=args.n, a_hz=args.a_hz, mu_bar=args.mu_bar, method=args.method,
                     update=args.update)
    label = f"{plant.name!r}" if plant.name else args.plant if isinstance(args.plant, str) else "the plant"
    print(f"plant {label}: {plant.n_sens} sensor(s), {plant.n_act} actuator(s), {plant.n_ref} floor input(s), "
          f"{'dt = %g s' % plant.dt if plant.is_discrete else 'continuous'} ({plant.form})")
    entries = (f"n = {args.n}, a = {args.a_hz:g} Hz" if d.basis == "generalized_fir" else
               ", ".join(f"{k} = {np.asarray(v).tolist()}" for k, v in (d.basis_entries or {}).items()))
    print(f"design: {d.update} with the {d.basis} basis ({entries}), {d.n_weights} weights, fs = {d.fs:g} Hz, "
          f"mu_bar = {d.mu_bar:g}")
    print(f"why: {d.picked}")
    out = Path(args.out)
    summary = {"plant": plant.name, "update": d.update, "basis": d.basis,
               "basis_entries": {k: np.asarray(v).tolist() for k, v in (d.basis_entries or {}).items()},
               "picked": d.picked, "fs": d.fs, "n": args.n, "a_hz": args.a_hz, "mu_bar": d.mu_bar,
               "n_weights": d.n_weights}
    if plant.n_ref == 0:
        print("no attenuation predicted: the file holds P2hat alone (n_ref = 0), and the a1 attenuation needs the "
              "floor's path a0 -> a1 too (hardmount identify writes both)")
        written = []
    else:
        res = simulate(d, args.duration, plant=plant.system, seed=args.seed)
        pred = _predicted_attenuation(d, plant, res, args.seed)
        summary.update({k: v for k, v in pred.items() if not k.startswith("_")}, duration_s=res.duration_s,
                       w_final=res.w_final.tolist())
        print(f"predicted a1 attenuation: {pred['attenuation_db']:.1f} dB after {res.duration_s:g} s of tuning on "
              f"the file's plant (E[a1^T a1] with the feedforward off over that with the weights of the last 10 % "
              f"of the run, frozen; white a0 of unit variance); {pred['simulated_db']:.1f} dB measured in a "
              f"simulation of them; the best this basis reaches: {pred['best_db']:.1f} dB (the causal Wiener "
              "optimum of a1)")
        own_a1 = d.update in ("fxlms", "mfxrls")
        if not own_a1:
            print(f"{d.update} minimizes its filtered error, not a1: its optimum attenuates a1 by "
                  f"{pred['own_optimum_db']:.1f} dB")
        if pred["still_falling_db"] > 0.5 or pred["short_db"] > 1.0:
            print(f"not converged: its own cost ({'a1' if own_a1 else 'the filtered error'}) is "
                  f"{pred['short_db']:.1f} dB above its optimum with the weights of the last 10 % of the run, "
                  f"{pred['still_falling_db']:.1f} dB below that of the 10 % before; simulate longer (--duration) or "
                  "step faster (--mu-bar)")
        out.mkdir(parents=True, exist_ok=True)
        figs = _design_figures(d, res, pred, plant)
        written = []
        for name, fig in figs.items():
            png = io.BytesIO()
            fig.savefig(png, format="png", dpi=110)
            _write(out / name, png.getvalue())
            written.append(str(out / name))
    out.mkdir(parents=True, exist_ok=True)
    _write(out / "design.json", json.dumps(summary, indent=1).encode())
    written.append(str(out / "design.json"))
    print(f"wrote {', '.join(written)}")
    if args.export:
        from .export import export_controller

        path = export_controller(d, args.export)
        print(f"wrote {path}: load it with hm_controller_create_from_file or hardmount.export.controller_from_file")
    return 0


def _predicted_attenuation(d, plant, res, seed: int) -> dict:
    """The tuned run's a1 attenuation against the feedforward off (the same white a0, weights
    zero), the drift of its tail, the Wiener optimum of the basis on the plant, and the a1
    spectra off and with the final weights frozen."""
    import numpy as np
    import scipy.signal

    from .selftuning.simulate import build_closed_loop, white_excitation

    m = min(int(round(res.duration_s * d.fs)), 2**18)
    a0, _, _ = white_excitation(d, seed=seed + 1)(m)
    runs = {}
    for key, w in (("off", None), ("on", res.w_mean_tail)):
        loop = build_closed_loop(d, plant.system, w0=w)
        loop.freeze()
        runs[key] = np.asarray(loop.run(a0, record=True, decimate=64)["a1m"])
    k0 = min(m // 10, int(d.fs))  # the loop starting from rest
    J_off = float(np.mean(np.sum(runs["off"][:, k0:] ** 2, axis=0)))
    k = max(1, int(round(0.1 * len(res.w_hist))))
    w_before = res.w_hist[-2 * k:-k].mean(axis=0) if len(res.w_hist) >= 2 * k else np.zeros_like(res.w_final)
    from .sweep import _plant_optima

    opt, own = _plant_optima(d, plant)  # of a1, and of the update's own cost
    nper = min(4096, max(64, (m - k0) // 8))
    f, P_off = scipy.signal.welch(runs["off"][:, k0:], d.fs, nperseg=nper)
    _, P_on = scipy.signal.welch(runs["on"][:, k0:], d.fs, nperseg=nper)
    J_on = float(np.mean(np.sum(runs["on"][:, k0:] ** 2, axis=0)))
    return {"attenuation_db": 10 * np.log10(opt.J0 / opt.cost(res.w_mean_tail)),
            "simulated_db": 10 * np.log10(J_off / J_on), "best_db": float(opt.attenuation_db),
            "own_optimum_db": 10 * np.log10(opt.J0 / opt.cost(own.w)),
            "J_off": opt.J0, "J_best": float(opt.cost_min),
            "still_falling_db": 10 * np.log10(own.cost(w_before) / own.cost(res.w_mean_tail)),
            "short_db": 10 * np.log10(own.cost(res.w_mean_tail) / own.cost_min),
            "_f": f, "_P_off": P_off, "_P_on": P_on}


def _design_figures(d, res, pred, plant) -> dict:
    import numpy as np

    from .plots import legend_outside, new_figure

    fig, ax = new_figure()
    res.plot(ax=ax, label=f"{d.update}, tuning", color="k", lw=0.9)
    ax.axhline(pred["J_off"], color="C3", lw=0.9, ls="--", label="feedforward off")
    ax.axhline(pred["J_best"], color="C0", lw=0.9, ls=":", label="the basis's best (Wiener)")
    ax.set_title(f"Learning curve: {pred['attenuation_db']:.1f} dB at the end (best {pred['best_db']:.1f} dB)",
                 fontsize="medium")
    legend_outside(ax)
    fig2, (a, b) = new_figure(2, 1, figsize=(7.0, 6.0), sharex=True)
    f, Poff, Pon = pred["_f"], pred["_P_off"], pred["_P_on"]
    keep = f > 0
    for i, name in enumerate(plant.output_names):
        a.semilogx(f[keep], 10 * np.log10(Poff[i, keep]), color=f"C{i}", lw=0.8, ls="--", label=f"{name}, off")
        a.semilogx(f[keep], 10 * np.log10(Pon[i, keep]), color=f"C{i}", lw=0.9, label=f"{name}, tuned")
        b.semilogx(f[keep], 10 * np.log10(Poff[i, keep] / Pon[i, keep]), color=f"C{i}", lw=0.9, label=name)
    a.set_ylabel("a1 PSD [dB re 1/Hz]")
    b.set_ylabel("attenuation [dB]")
    b.set_xlabel("frequency [Hz]")
    b.axhline(0.0, color="0.5", lw=0.6)
    for x in (a, b):
        x.grid(True, which="both", alpha=0.3)
    legend_outside(a)
    legend_outside(b)
    fig2.suptitle("a1 spectrum, feedforward off and with the tuned weights frozen")
    return {"learning_curve.png": fig, "attenuation.png": fig2}


def _identify(args) -> int:
    from .identify import identify
    from .recording import load_recording

    rec = load_recording(args.file)
    _check_scale(rec, ("a0", "a1", "u") if rec.u is not None else ("a0", "a1"))
    zeros = args.zeros_at_one if args.zeros_at_one == "auto" else int(args.zeros_at_one)
    result = identify(rec, structure=args.structure, max_order=args.max_order, holdout=args.holdout,
                      zeros_at_one=zeros, nperseg=args.nperseg)
    print(result.report())
    path = result.save(args.out)
    p = result.plant
    print(f"wrote {path}: {p.n_sens} output(s) from {p.n_ref} floor input(s) ({', '.join(p.a0_names)}) and "
          f"{p.n_act} actuator input(s) ({', '.join(p.u_names)}), dt = {p.dt:g} s; "
          f"hardmount design {path} designs for it")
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
