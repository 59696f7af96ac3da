"""Controller files and weight checkpoints for the real-time controller (docs/export-format.md).

A controller file holds everything the real-time controller needs: every discrete filter
coefficient (``SelfTuningDesign.kernel_arguments()``), the weights, the guard-rail limits
(docs/guard-rails.md), the sample rate and metadata (method, n, a, model name). It is a
little-endian binary container with a format version and a CRC-32 over the whole file.

The writer here is plain Python; reading goes through the Rust parser
(``hardmount._core.read_container`` / ``controller_from_bytes``), the same code the C ABI
(``hm_controller_create_from_file``) runs, so Python and C load a file identically, and
refuse unknown versions and corrupt or truncated files with the same message.

Checkpoints are written atomically (temporary file in the same folder, fsync, rename, fsync
of the folder): a crash at any moment leaves the previous checkpoint loadable.
"""
from __future__ import annotations

import argparse
import os
import struct
import sys
import zlib
from pathlib import Path

import numpy as np

from . import _core

__all__ = [
    "FORMAT_VERSION",
    "export_controller",
    "controller_bytes",
    "load_controller_file",
    "controller_from_file",
    "controller_from_bytes",
    "save_weights_checkpoint",
    "save_controller_checkpoint",
    "load_weights_checkpoint",
    "atomic_write",
    "main",
]

MAGIC = b"HRDMOUNT"
FORMAT_VERSION = 1
KIND_CONTROLLER = 1
KIND_WEIGHTS = 2
_F64, _I64, _TEXT = 1, 2, 3
_GUARD_INTS = ("cost_window", "cost_settle", "cost_drift", "snapshot_every", "recover_after", "stuck_after")


class _Writer:
    """Entries of one file; ``finish`` writes the header's length and count and the CRC."""

    def __init__(self, kind: int):
        self.kind = kind
        self.parts: list[bytes] = []

    def _head(self, name: str, dtype: int, shape: tuple[int, ...]) -> None:
        raw = name.encode("ascii")
        self.parts.append(struct.pack("<HBB", len(raw), dtype, len(shape)) + raw
                          + struct.pack(f"<{len(shape)}Q", *shape))

    def f64(self, name: str, value) -> None:
        a = np.array(value, dtype="<f8", order="C")
        if a.ndim > 4:
            raise ValueError(f"{name}: at most 4 dimensions, got shape {a.shape}")
        self._head(name, _F64, a.shape)
        self.parts.append(a.tobytes())

    def i64(self, name: str, value: int) -> None:
        self._head(name, _I64, ())
        self.parts.append(struct.pack("<q", int(value)))

    def text(self, name: str, value: str) -> None:
        raw = str(value).encode("utf-8")
        self._head(name, _TEXT, (len(raw),))
        self.parts.append(raw)

    def finish(self) -> bytes:
        body = b"".join(self.parts)
        length = 32 + len(body) + 4
        head = MAGIC + struct.pack("<IIQII", FORMAT_VERSION, self.kind, length, len(self.parts) // 2, 0)
        data = head + body
        return data + struct.pack("<I", zlib.crc32(data))


def _guard_dict(guard: dict | None, n_act: int) -> dict:
    """The defaults of ``_core.guard_defaults()`` with ``guard``'s keys replaced, u_max per actuator."""
    g = dict(_core.guard_defaults())
    unknown = set(guard or {}) - set(g)
    if unknown:
        raise ValueError(f"unknown guard parameter(s) {sorted(unknown)}; expected some of {sorted(g)}")
    g.update(guard or {})
    u = g["u_max"]
    g["u_max"] = np.full(n_act, np.inf) if u is None else np.broadcast_to(np.asarray(u, dtype=float), (n_act,))
    if g["on_bad_data"] not in ("hold", "ramp_to_zero"):
        raise ValueError(f"guard on_bad_data must be 'hold' or 'ramp_to_zero', got {g['on_bad_data']!r}")
    if g["on_bad_data"] == "ramp_to_zero" and g["ramp_samples"] is None:
        g["ramp_samples"] = 1024
    return g


def controller_bytes(design, *, weights=None, guard: dict | None = None) -> bytes:
    """The bytes of the controller file of ``design`` (a SelfTuningDesign).

    ``weights`` (n_w,) or (n_act, 2 n_ref) are the initial weights (zeros by default);
    ``guard`` overrides guard-rail parameters (keys of ``hardmount._core.guard_defaults()``).
    The file is checked by loading it with the Rust parser before it is returned.
    """
    kw = design.kernel_arguments()
    n_ref, n_sens, n_act = kw["n_ref"], kw["n_sens"], kw["n_act"]
    w = np.zeros((n_act, 2 * n_ref)) if weights is None else np.asarray(weights, dtype=float)
    if w.size != n_act * 2 * n_ref:
        raise ValueError(f"weights must have n_act * 2 n_ref = {n_act * 2 * n_ref} values, got shape {w.shape}")
    g = _guard_dict(guard, n_act)
    f = _Writer(KIND_CONTROLLER)
    f.i64("n_ref", n_ref)
    f.i64("n_sens", n_sens)
    f.i64("n_act", n_act)
    f.f64("fs", design.fs)
    f.f64("beta", kw["beta"])
    f.f64("mu_bar", kw["mu_bar"])
    f.f64("eps", kw["eps"])
    f.f64("h_sos", kw["h_sos"])
    f.f64("n_sos", kw["n_sos"])
    for k, sos in enumerate(kw["deriv_sos"]):
        f.f64(f"deriv_sos.{k}", sos)
    for name in ("mix_a", "mix_b", "mix_c", "mix_d"):
        f.f64(name, kw[name])
    if kw["fb_sos"] is not None:
        f.f64("fb_sos", kw["fb_sos"])
    if kw["fb_gain"] is not None:
        f.f64("fb_gain", kw["fb_gain"])
    f.f64("w", w.reshape(n_act, 2 * n_ref))
    f.f64("guard.a0_max", g["a0_max"])
    f.f64("guard.a1_max", g["a1_max"])
    f.f64("guard.u_max", g["u_max"])
    f.i64("guard.on_bad_data", 0 if g["on_bad_data"] == "hold" else 1)
    f.i64("guard.ramp_samples", g["ramp_samples"] or 0)
    f.f64("guard.w_norm_max", g["w_norm_max"])
    f.f64("guard.cost_ratio", g["cost_ratio"])
    f.f64("guard.cost_min_drift", g["cost_min_drift"])
    for k in _GUARD_INTS:
        f.i64(f"guard.{k}", g[k])
    f.text("meta.method", design.method)
    f.i64("meta.n", design.weak_integrator.n)
    f.f64("meta.a", design.weak_integrator.a)
    f.text("meta.model", design.model.name or "unnamed")
    f.text("meta.hardmount_version", _core.__version__)
    f.f64("w_star", design.w_star().reshape(n_act, 2 * n_ref))
    data = f.finish()
    _core.controller_from_bytes(data)  # refuse to write what the real-time side would refuse
    return data


def atomic_write(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` so that a crash leaves the old file or the new one, never a
    mix: a temporary file in the same folder, fsync, ``os.replace``, fsync of the folder."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    try:
        fd = os.open(path.parent, os.O_RDONLY)
    except OSError:  # not every platform opens folders
        return path
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
    return path


def export_controller(design, path, *, weights=None, guard: dict | None = None) -> Path:
    """Write the controller file of ``design`` to ``path`` (atomically); returns the path.

    See :func:`controller_bytes` for ``weights`` and ``guard``.
    """
    return atomic_write(path, controller_bytes(design, weights=weights, guard=guard))


def _read(path) -> bytes:
    with open(path, "rb") as fh:
        return fh.read()


def load_controller_file(path) -> dict:
    """Every entry of a controller file, verified by the Rust parser (checksum, version,
    shapes, and that it builds a valid controller): {name: ndarray | float | int | str},
    plus "file_crc". Raises ValueError saying what is wrong."""
    data = _read(path)
    parsed = _core.read_container(data)
    if parsed["kind"] != KIND_CONTROLLER:
        raise ValueError(f"{path}: wrong kind of file: expected a controller file (kind 1), got kind {parsed['kind']}")
    ctrl = _core.controller_from_bytes(data)
    out = dict(parsed["entries"])
    out["file_crc"] = ctrl.file_crc
    return out


def controller_from_bytes(data: bytes):
    """hardmount._core.SelfTuningController from the bytes of a controller file."""
    return _core.controller_from_bytes(bytes(data))


def controller_from_file(path):
    """hardmount._core.SelfTuningController from a controller file (the C ABI's loader)."""
    try:
        return _core.controller_from_bytes(_read(path))
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


def _checkpoint_bytes(w, *, n_ref=None, samples=0, faults_latched=0, controller_crc=0) -> bytes:
    w = np.asarray(w, dtype=float)
    if w.ndim == 1:
        if n_ref is None:
            raise ValueError("a flat w needs n_ref (W is n_act x 2 n_ref); or pass w with shape (n_act, 2 n_ref)")
        if w.size % (2 * n_ref):
            raise ValueError(f"w has {w.size} values, not a multiple of 2 n_ref = {2 * n_ref}")
        w = w.reshape(-1, 2 * n_ref)
    if w.ndim != 2 or w.shape[1] % 2 or 0 in w.shape:
        raise ValueError(f"w must have shape (n_act, 2 n_ref), got {w.shape}")
    if not np.all(np.isfinite(w)):
        raise ValueError("w must be finite")
    f = _Writer(KIND_WEIGHTS)
    f.f64("w", w)
    f.i64("samples", samples)
    f.i64("faults_latched", faults_latched)
    f.i64("controller_crc", controller_crc)
    return f.finish()


def save_weights_checkpoint(path, w, *, n_ref: int | None = None, samples: int = 0, faults_latched: int = 0,
                            controller_crc: int = 0) -> Path:
    """Save weights ``w`` ((n_act, 2 n_ref), or flat with ``n_ref``) as a checkpoint, atomically."""
    return atomic_write(path, _checkpoint_bytes(w, n_ref=n_ref, samples=samples, faults_latched=faults_latched,
                                                controller_crc=controller_crc))


def save_controller_checkpoint(path, controller) -> Path:
    """Checkpoint of a SelfTuningController's current weights, tied to its controller file."""
    c = controller
    return save_weights_checkpoint(path, np.asarray(c.weights).reshape(c.n_act, 2 * c.n_ref),
                                   samples=c.samples, faults_latched=c.faults_latched,
                                   controller_crc=c.file_crc)


def load_weights_checkpoint(path) -> dict:
    """A checkpoint, verified by the Rust parser: dict(w=(n_act, 2 n_ref), samples, faults_latched,
    controller_crc). Raises ValueError for corrupt, truncated or foreign files."""
    try:
        return dict(_core.checkpoint_from_bytes(_read(path)))
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


# -- command line: `hardmount export` ---------------------------------------------------------
def add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    from .cli import float_range, input_file, int_range, output_file

    p.add_argument("out", type=output_file, help="controller file to write (e.g. paper.hmc)")
    p.add_argument("--model", type=input_file,
                   help="model file (.toml/.npz/.mat); default: the paper's flexible Stewart platform")
    p.add_argument("--n", type=int_range(1, 20), default=5, help="order n of the weak integrator (default 5)")
    p.add_argument("--fs", type=float_range(0.0, 1e6), default=6400.0, help="sample rate in Hz (default 6400)")
    p.add_argument("--method", default="bilinear", choices=["bilinear", "zoh"], help="discretization")
    p.add_argument("--mu-bar", type=float_range(0.0, 2.0, hi_open=True), default=1e-3,
                   help="normalized step (45), in (0, 2) (default 1e-3)")
    p.add_argument("--weights", choices=["zero", "w_star"], default="zero",
                   help="initial weights: zeros (self-tune from scratch) or the model-based W*")
    p.add_argument("--u-max", type=float_range(0.0, 1e12),
                   help="actuator limit |u_i| <= U_MAX for every actuator (default: none)")
    p.add_argument("--sensor-max", type=float_range(0.0, 1e12),
                   help="sensor range |a0|, |a1| <= SENSOR_MAX (default 1e6)")
    p.add_argument("--on-bad-data", choices=["hold", "ramp_to_zero"], help="output policy on bad sensor data")
    return p


def run(args) -> int:
    from .model import load_model, stewart_flexible
    from .selftuning.design import design_self_tuning

    model = load_model(args.model) if args.model else stewart_flexible()
    design = design_self_tuning(model, n=args.n, fs=args.fs, method=args.method, mu_bar=args.mu_bar)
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
          f"{design.n_act}x{2 * design.n_ref} weights, fs = {design.fs:g} Hz)")
    return 0


def main(argv=None) -> int:
    """``hardmount export``, with the command line's one-line errors."""
    from .cli import main as cli_main

    return cli_main(["export", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
