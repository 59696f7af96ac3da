"""Controller files and weight checkpoints for the real-time controller (docs/export-format.md).

A controller file holds everything the real-time controller needs: every discrete filter
coefficient (``SelfTuningDesign.kernel_arguments()``), the weights, the guard-rail limits
(docs/guard-rails.md), the sample rate and metadata (method, n, a, model name). It is a
little-endian binary container with a format version and a CRC-32 over the whole file.

Reading and writing both go through the Rust core (``hardmount._core``): the same parser and
the same writer the C ABI (``hm_controller_create_from_file``, ``hm_checkpoint_save``) runs,
so Python and C load and save a file identically, refuse unknown versions and corrupt or
truncated files with the same message, and write atomically (a temporary file unique to the
write, fsync, rename, fsync of the folder): a crash at any moment leaves the previous file
loadable.
"""
from __future__ import annotations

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
]

FORMAT_VERSION = _core.FORMAT_VERSION
KIND_CONTROLLER = 1
KIND_WEIGHTS = 2


def controller_bytes(design, *, weights=None, guard: dict | None = None) -> bytes:
    """The bytes of the controller file of ``design`` (a SelfTuningDesign: of a model, or of a P2hat
    by hardmount.design / design_general).

    ``weights`` (n_w,) or (n_act, 2 n_ref) are the initial weights (zeros by default);
    ``guard`` overrides guard-rail parameters (keys of ``hardmount._core.guard_defaults()``).
    The controller is built by the Rust core, which writes the file. A design that fails
    its design-time checks (hardmount.check_design: an unstable skyhook loop around P2hat,
    a non-minimum-phase P2hat) is refused with DesignCheckError before anything is written.
    """
    from .selftuning.checks import check_nominal

    if not design.checked:  # a design of a P2hat was checked when it was designed
        check_nominal(design).raise_if_failed()
    kw = design.kernel_arguments()
    n_w = design.n_weights
    w = None if weights is None else np.asarray(weights, dtype=float)
    if w is not None and w.size != n_w:
        raise ValueError(f"weights must have n_act * n_regressor = {n_w} values, got shape {w.shape}")
    ctrl = _core.SelfTuningController(**kw, guard=guard, fs=design.fs)
    wi = design.weak_integrator
    meta = {"method": design.method, "model": "p2hat" if design.model is None else design.model.name or "unnamed",
            "hardmount_version": _core.__version__}
    if wi is not None:
        meta.update(n=int(wi.n), a_hz=float(wi.a_hz))
    w_star = design.w_star()
    if w_star is not None:
        meta["w_star"] = w_star.reshape(design.n_act, 2 * design.n_ref)
    return bytes(ctrl.to_bytes(weights=None if w is None else w.ravel(), meta=meta))


def atomic_write(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` so that a crash leaves the old file or the new one, never a
    mix (the core's writer: a temporary name unique to this write, fsync, rename, fsync of
    the folder); a path that is not a regular file is refused. Returns the path."""
    _core.write_atomic(str(path), bytes(data))
    return Path(path)


def export_controller(design, path, *, weights=None, guard: dict | None = None) -> Path:
    """Write the controller file of ``design`` to ``path`` (atomically); returns the path.

    See :func:`controller_bytes` for ``weights`` and ``guard``.
    """
    return atomic_write(path, controller_bytes(design, weights=weights, guard=guard))


def load_controller_file(path) -> dict:
    """Every entry of a controller file, verified by the Rust parser (checksum, version,
    shapes, and that it builds a valid controller): {name: ndarray | float | int | str},
    plus "file_crc". Raises ValueError saying what is wrong."""
    data = _core.read_file(str(path))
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
    return _core.controller_from_file(str(path))


def save_weights_checkpoint(path, w, *, n_ref: int | None = None, samples: int = 0, faults_latched: int = 0,
                            controller_crc: int = 0) -> Path:
    """Save weights ``w`` ((n_act, n_regressor), or flat with ``n_ref`` for the paper's
    2 n_ref regressor) as a checkpoint, atomically."""
    w = np.asarray(w, dtype=float)
    if w.ndim == 1:
        if n_ref is None:
            raise ValueError("a flat w needs n_ref (W is n_act x 2 n_ref); or pass w with shape (n_act, 2 n_ref)")
        if w.size % (2 * n_ref):
            raise ValueError(f"w has {w.size} values, not a multiple of 2 n_ref = {2 * n_ref}")
        w = w.reshape(-1, 2 * n_ref)
    data = _core.checkpoint_bytes(w, samples=samples, faults_latched=faults_latched, controller_crc=controller_crc)
    return atomic_write(path, data)


def save_controller_checkpoint(path, controller) -> Path:
    """Checkpoint of a SelfTuningController's current weights, tied to its identity."""
    controller.save_checkpoint(str(path))
    return Path(path)


def load_weights_checkpoint(path) -> dict:
    """A checkpoint, verified by the Rust parser: dict(w=(n_act, n_regressor), samples,
    faults_latched, controller_crc). Raises ValueError for corrupt, truncated or foreign files."""
    data = _core.read_file(str(path))
    try:
        return dict(_core.checkpoint_from_bytes(data))
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
