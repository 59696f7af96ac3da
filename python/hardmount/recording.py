"""Recorded time series of the isolator experiment (Sec. 6) and their file formats.

A ``Recording`` holds the floor accelerations a0 (n_floor, N), the payload
accelerations a1 (n_sens, N), optionally the actuator signals u (n_act, N), all
sampled at fs Hz with time on the last axis, plus channel names and metadata.

File formats, chosen by the extension:

.csv  UTF-8 text::

          # hardmount recording
          # fs = 6400.0
          # metadata = {"operator": "BB"}
          t,a0:x,a0:z,a1:x,a1:z,u:1,u:2
          0.0,1.25e-05,...

      Comment lines come first and start with "#". ``# fs = <Hz>`` is required;
      ``# metadata = <JSON object>`` is optional; other comment lines are free text.
      Then one header line of comma-separated column names: an optional leading ``t``
      (seconds), then ``<group>:<channel name>`` with group a0, a1 or u; each group's
      columns in channel order (the groups may interleave). At least one a0 and one a1
      column are required; no u column means u = None. One data row per sample.
      Values are written with ``repr`` (shortest round-trip form), so a write/read
      cycle is exact. A time column, if present, must equal k / fs to 1e-9 relative:
      |t_k - k/fs| <= 1e-9 max(k, 1) / fs (so it starts at 0).
.npz  numpy archive (no pickles): float arrays a0, a1 and optionally u, shape
      (n_channels, N); fs (scalar); a0_names, a1_names, u_names (string arrays);
      metadata (JSON string). Names are optional on load (defaults ch0, ch1, ...).
.mat  MATLAB v5 file (scipy.io) with the same variables; names as char matrices
      (padded rows, trailing blanks stripped on load) or cell arrays of strings,
      fs as a 1 x 1 matrix. Arrays are (n_channels, N) here too: a MATLAB user who
      stores time down the columns must transpose before saving.

Every problem with a file raises ``RecordingError`` (a ValueError) naming the file,
what was wrong and where; nothing is returned until the whole file has checked out.

Limits (``RecordingLimits``, passed to ``load_recording``): at most 64 channels per group,
2**26 samples per channel (2.9 h at 6400 Hz) and 2**28 values in all (2 GiB as float64).
Sizes are checked before the data is read: .npz from the .npy headers, .mat from
``scipy.io.whosmat``, CSV from the header line, the line count and the longest line. Only
regular files are read; booleans, strings, complex, masked and structured arrays are
refused, not converted.
"""
from __future__ import annotations

import json
import math
import types
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._files import check_regular_file, mat_declared, npz_declared

__all__ = ["Recording", "RecordingError", "RecordingLimits", "save_recording", "load_recording", "GROUPS"]

GROUPS = ("a0", "a1", "u")
_FORBIDDEN = set(',"\n\r')
_T_RTOL = 1e-9


class RecordingError(ValueError):
    """A recording or recording file is malformed; the message says what and where."""


@dataclass(frozen=True)
class RecordingLimits:
    """What ``load_recording`` accepts, checked before the data is read."""

    max_channels: int = 64          # per group (a0, a1, u)
    max_samples: int = 2**26        # per channel: 2.9 h at 6400 Hz
    max_values: int = 2**28         # all groups together: 2 GiB as float64
    max_name_chars: int = 256       # one channel name
    max_metadata_chars: int = 2**20

    @property
    def max_file_bytes(self) -> int:
        """Largest file read at all: every value as 32 characters of text, plus 1 MiB."""
        return 32 * self.max_values + 2**20


DEFAULT_LIMITS = RecordingLimits()


def _default_names(n: int) -> tuple[str, ...]:
    return tuple(f"ch{k}" for k in range(n))


@dataclass(frozen=True, eq=False)
class Recording:
    """Synchronously sampled a0 (n_floor, N), a1 (n_sens, N) and optionally u (n_act, N).

    Arrays are stored as read-only float64 copies; ``metadata`` as a read-only mapping.
    Names default to ch0, ch1, ...; they must be unique within a group, non-empty, free
    of surrounding blanks, commas, quotes and line breaks.
    """

    a0: np.ndarray
    a1: np.ndarray
    fs: float
    u: np.ndarray | None = None
    a0_names: tuple = None
    a1_names: tuple = None
    u_names: tuple = None
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        fs = self.fs
        if isinstance(fs, (bool, np.bool_)) or not isinstance(fs, (int, float, np.integer, np.floating)):
            raise RecordingError(f"fs must be a number in Hz, got {fs!r}")
        if not (math.isfinite(fs) and fs > 0):
            raise RecordingError(f"fs must be finite and > 0 Hz, got {fs!r}")
        object.__setattr__(self, "fs", float(fs))
        n_samples = None
        for g in GROUPS:
            x = getattr(self, g)
            if x is None:
                if g != "u":
                    raise RecordingError(f"{g} is required: an array of shape (n_channels, n_samples)")
                if self.u_names is not None and len(self.u_names) > 0:
                    raise RecordingError(f"u_names given ({list(self.u_names)}) but u is None")
                object.__setattr__(self, "u_names", None)
                continue
            x = _signal_array(g, x)
            if n_samples is None:
                n_samples = x.shape[1]
            elif x.shape[1] != n_samples:
                raise RecordingError(f"all signals must have the same number of samples: a0 has "
                                     f"{n_samples}, {g} has {x.shape[1]}")
            names = getattr(self, f"{g}_names")
            names = _default_names(x.shape[0]) if names is None else _check_names(g, names, x.shape[0])
            bad = ~np.isfinite(x)
            if bad.any():
                ch, k = np.argwhere(bad)[0]
                raise RecordingError(f"{g} channel {names[ch]!r} (row {ch}) has a non-finite value "
                                     f"({x[ch, k]}) at sample {k} (t = {k / self.fs:.6g} s); "
                                     f"{int(bad.sum())} non-finite values in {g} in all")
            x.setflags(write=False)
            object.__setattr__(self, g, x)
            object.__setattr__(self, f"{g}_names", names)
        if not isinstance(self.metadata, (dict, types.MappingProxyType)):
            raise RecordingError(f"metadata must be a dict, got {type(self.metadata).__name__}")
        object.__setattr__(self, "metadata", types.MappingProxyType(dict(self.metadata)))

    @property
    def n_samples(self) -> int:
        return self.a0.shape[1]

    @property
    def t(self) -> np.ndarray:
        """Sample times k / fs in seconds, shape (N,)."""
        return np.arange(self.n_samples) / self.fs

    @property
    def duration_s(self) -> float:
        """N / fs: the span of N sample periods."""
        return self.n_samples / self.fs

    def names(self, group: str) -> tuple | None:
        if group not in GROUPS:
            raise RecordingError(f"group must be one of {GROUPS}, got {group!r}")
        return getattr(self, f"{group}_names")


def _signal_array(g: str, x) -> np.ndarray:
    if isinstance(x, np.ma.MaskedArray):
        raise RecordingError(f"{g} is a masked array; give a plain array (a mask would be ignored)")
    a = np.asarray(x)
    if a.dtype.kind not in "iuf":
        raise RecordingError(f"{g} must be a real numeric array (n_channels, n_samples), got dtype {a.dtype}")
    if a.ndim != 2:
        raise RecordingError(f"{g} must be 2-D (n_channels, n_samples) with time on the last axis, "
                             f"got shape {a.shape}")
    if a.shape[0] < 1 or a.shape[1] < 1:
        raise RecordingError(f"{g} must have at least one channel and one sample, got shape {a.shape}")
    return np.array(a, dtype=np.float64, copy=True)


def _check_names(g: str, names, n: int) -> tuple[str, ...]:
    if isinstance(names, str):
        raise RecordingError(f"{g}_names must be a sequence of {n} strings, got the single string {names!r}")
    names = tuple(names)
    if len(names) != n:
        raise RecordingError(f"{g}_names must have one name per row of {g} ({n}), got {len(names)}: "
                             f"{list(names)}")
    for s in names:
        if not isinstance(s, str) or not s or s != s.strip() or _FORBIDDEN & set(s):
            raise RecordingError(f"{g} channel name {s!r} must be a non-empty string without surrounding "
                                 "blanks, commas, quotes or line breaks")
    dup = sorted({s for s in names if names.count(s) > 1})
    if dup:
        raise RecordingError(f"duplicate {g} channel names {dup}; names must be unique within a group")
    return names


# --- dispatch ---------------------------------------------------------------------------

def _format(path: Path) -> str:
    ext = path.suffix.lower()
    if ext not in (".csv", ".npz", ".mat"):
        raise RecordingError(f"unknown recording format {ext or '(no extension)'!r} for {path}; "
                             "use .csv, .npz or .mat")
    return ext


def save_recording(rec: Recording, path, *, time_column: bool = True) -> Path:
    """Write ``rec`` to ``path`` in the format its extension names (module docstring).
    ``time_column`` applies to CSV only. Returns the path."""
    if not isinstance(rec, Recording):
        raise TypeError(f"rec must be a Recording, got {type(rec).__name__}")
    path = Path(path)
    ext = _format(path)
    try:
        meta = json.dumps(dict(rec.metadata))
    except (TypeError, ValueError) as exc:
        raise RecordingError(f"metadata must be JSON-serializable to be saved: {exc}") from None
    groups = [g for g in GROUPS if getattr(rec, g) is not None]
    if ext == ".csv":
        cols = (["t"] if time_column else []) + [f"{g}:{n}" for g in groups for n in rec.names(g)]
        data = np.vstack(([rec.t] if time_column else []) + [getattr(rec, g) for g in groups]).T
        with open(path, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(f"# hardmount recording\n# fs = {rec.fs!r}\n")
            if rec.metadata:
                fh.write(f"# metadata = {meta}\n")
            fh.write(",".join(cols) + "\n")
            # "%s" of a float64 is its shortest round-trip form (repr), so reading back is exact
            np.savetxt(fh, data, fmt="%s", delimiter=",")
        return path
    arrays = {"fs": np.float64(rec.fs), "metadata": np.str_(meta)}
    for g in groups:
        arrays[g] = getattr(rec, g)
        arrays[f"{g}_names"] = np.array(rec.names(g), dtype=str)
    if ext == ".npz":
        with open(path, "wb") as fh:
            np.savez(fh, **arrays)
    else:
        from scipy.io import savemat

        arrays["fs"] = np.array([[rec.fs]])
        savemat(path, arrays, do_compression=False)
    return path


def load_recording(path, *, limits: RecordingLimits | None = None) -> Recording:
    """Read a recording written by ``save_recording`` (or by hand in the same format).

    ``limits`` (default ``RecordingLimits()``) bounds channels and samples; they are checked
    from the file's headers before its data is read. A missing file raises FileNotFoundError,
    everything else RecordingError.
    """
    path = Path(path)
    ext = _format(path)
    lim = DEFAULT_LIMITS if limits is None else limits
    try:
        check_regular_file(path, "recording file", lim.max_file_bytes)
    except FileNotFoundError:
        raise FileNotFoundError(f"no recording file at {path}") from None
    except ValueError as exc:
        raise RecordingError(str(exc)) from None
    parts = {".csv": _read_csv, ".npz": _read_npz, ".mat": _read_mat}[ext](path, lim)
    try:
        return Recording(**parts)
    except RecordingError as exc:
        raise RecordingError(f"{path}: {exc}") from None


# --- CSV --------------------------------------------------------------------------------

_CHARS_PER_VALUE = 40  # a float in repr form takes at most 24, plus the comma and blanks


def _scan_lines(fh, chunk: int = 1 << 24) -> tuple[int, int, int]:
    """(lines, longest line in bytes, its index) of the rest of ``fh``, in bounded memory."""
    n = longest = at = carry = 0
    while True:
        buf = fh.read(chunk)
        if not buf:
            break
        nl = np.flatnonzero(np.frombuffer(buf, np.uint8) == 10)
        if nl.size == 0:
            carry += len(buf)
            continue
        lengths = np.diff(nl, prepend=-1)
        lengths[0] += carry
        k = int(np.argmax(lengths))
        if lengths[k] > longest:
            longest, at = int(lengths[k]), n + k
        n += nl.size
        carry = len(buf) - int(nl[-1]) - 1
    if carry:
        if carry > longest:
            longest, at = carry, n
        n += 1
    return n, longest, at


def _read_csv(path: Path, lim: RecordingLimits) -> dict:
    def fail(msg):
        raise RecordingError(f"{path}: {msg}")

    max_head = 4 * lim.max_metadata_chars + 1024
    head = []  # the comment lines and the header line
    with open(path, "rb") as fh:
        while True:
            raw = fh.readline(max_head + 1)
            if not raw:
                break
            if len(raw) > max_head:
                fail(f"line {len(head) + 1} is longer than {max_head} bytes: not a recording header")
            try:
                line = raw.decode("utf-8")
            except UnicodeDecodeError as exc:
                fail(f"not UTF-8 text ({exc})")
            head.append(line.rstrip("\r\n"))
            if not line.lstrip().startswith("#"):
                break
        n_lines, longest, longest_at = _scan_lines(fh)
    fs = meta = None
    for i, line in enumerate(head[:-1] if head and not head[-1].lstrip().startswith("#") else head):
        body = line.lstrip()[1:].strip()
        key, sep, value = body.partition("=")
        key = key.strip()
        if sep and key in ("fs", "metadata"):
            if (fs if key == "fs" else meta) is not None:
                fail(f"line {i + 1}: '{key}' is given twice")
            if key == "fs":
                try:
                    fs = float(value)
                except ValueError:
                    fail(f"line {i + 1}: cannot parse fs {value.strip()!r} as a number in Hz")
            else:
                try:
                    meta = json.loads(value)
                except json.JSONDecodeError as exc:
                    fail(f"line {i + 1}: metadata is not valid JSON ({exc})")
                if not isinstance(meta, dict):
                    fail(f"line {i + 1}: metadata must be a JSON object, got {type(meta).__name__}")
    if fs is None:
        fail("missing sampling frequency: expected a comment line '# fs = <Hz>' before the header")
    if not (math.isfinite(fs) and fs > 0):
        fail(f"fs must be finite and > 0 Hz, got {fs!r}")
    if not head or head[-1].lstrip().startswith("#"):
        fail("no header line: expected column names such as 't,a0:z,a1:z' after the comments")
    header_line = len(head)
    cols = [c.strip() for c in head[-1].split(",")]

    has_t = cols[0] == "t"
    names = {g: [] for g in GROUPS}
    col_of = {g: [] for g in GROUPS}
    for c, name in enumerate(cols[1:] if has_t else cols, start=int(has_t)):
        g, sep, ch = name.partition(":")
        if not sep or g not in GROUPS or not ch:
            fail(f"line {header_line}: column {c + 1} is named {name!r}; expected 't' first or "
                 "'<group>:<channel>' with group a0, a1 or u")
        names[g].append(ch)
        col_of[g].append(c)
    for g in ("a0", "a1"):
        if not names[g]:
            fail(f"no {g} channels: the header needs at least one '{g}:<name>' column "
                 f"(found {cols})")
    for g in GROUPS:
        dup = sorted({s for s in names[g] if names[g].count(s) > 1})
        if dup:
            fail(f"line {header_line}: duplicate {g} channel names {dup}")
        if len(names[g]) > lim.max_channels:
            fail(f"line {header_line}: {len(names[g])} {g} columns, more than the limit of {lim.max_channels}")
    # sizes before parsing: rows from the line count, row length from the longest line
    if n_lines > lim.max_samples:
        fail(f"{n_lines} data lines, more than the limit of {lim.max_samples} samples")
    if n_lines * len(cols) > lim.max_values:
        fail(f"{n_lines} data lines of {len(cols)} columns, more than the limit of {lim.max_values} values")
    if longest > _CHARS_PER_VALUE * len(cols) + 64:
        fail(f"line {header_line + 1 + longest_at} has {longest} bytes, too long for {len(cols)} numbers")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data": refused below
            data = np.loadtxt(path, dtype=np.float64, delimiter=",", comments=None, skiprows=header_line,
                              ndmin=2, encoding="utf-8")
    except UnicodeDecodeError as exc:
        fail(f"not UTF-8 text ({exc})")
    except ValueError:
        data = None
    if data is not None and data.size == 0:
        fail("no data rows after the header")
    if data is None or data.shape[1] != len(cols):
        _locate_bad_cell(path, header_line, cols, fail)
        fail("could not parse the data rows as numbers")  # pragma: no cover - numpy/float disagree
    data = data.T
    if has_t:
        t = data[0]
        if not np.all(np.isfinite(t)):
            fail(f"the time column has a non-finite value at row {int(np.argmin(np.isfinite(t)))}")
        k = np.arange(t.size)
        err = np.abs(t - k / fs)
        tol = _T_RTOL * np.maximum(k, 1) / fs
        if np.any(err > tol):
            j = int(np.argmax(err > tol))
            fail(f"the time column disagrees with fs = {fs:g} Hz at data row {j} (line "
                 f"{header_line + 1 + j}): t = {float(t[j])!r} s, expected k/fs = {j / fs!r} s to "
                 f"{_T_RTOL:g} relative; fix fs or the time column")
    out = {"fs": fs, "metadata": meta or {}}
    for g in GROUPS:
        if names[g]:
            out[g] = data[col_of[g]]
            out[f"{g}_names"] = names[g]
    return out


def _locate_bad_cell(path: Path, header_line: int, cols: list, fail) -> None:
    """After numpy refused the data rows: find the first bad row or cell, for the message."""
    with open(path, encoding="utf-8") as fh:
        for _ in range(header_line):
            fh.readline()
        for k, line in enumerate(fh):
            if not line.strip():
                continue
            fl = line.rstrip("\r\n").split(",")
            if len(fl) != len(cols):
                fail(f"line {header_line + 1 + k}: {len(fl)} values, but the header has {len(cols)} "
                     "columns (every row must hold one value per column)")
            for c, s in enumerate(fl):
                try:
                    if "_" in s:
                        raise ValueError(s)
                    float(s)
                except ValueError:
                    fail(f"line {header_line + 1 + k}, column {cols[c]!r}: cannot parse {s.strip()!r} "
                         "as a number")


# --- npz and mat ------------------------------------------------------------------------

_KEYS = {"a0", "a1", "u", "fs", "a0_names", "a1_names", "u_names", "metadata"}
_KIND_WORDS = {"b": "booleans", "c": "complex numbers", "U": "strings", "S": "bytes", "M": "dates",
               "m": "time spans", "O": "objects", "V": "structured records"}


def _check_declared(path: Path, declared: dict, lim: RecordingLimits) -> None:
    """Refuse by the headers alone: unknown variables, non-numeric signals, sizes over ``lim``."""
    def fail(msg):
        raise RecordingError(f"{path}: {msg}")

    extra = sorted(set(declared) - _KEYS)
    if extra:
        fail(f"unexpected variables {extra}; a recording holds {sorted(_KEYS)}")
    total = 0
    for key, d in declared.items():
        what = d.mclass or _KIND_WORDS.get(d.kind, f"dtype kind {d.kind!r}")
        if key in GROUPS or key == "fs":
            if d.kind not in "iuf" or not d.kind:
                got = "booleans" if d.kind == "b" or d.mclass == "logical" else what
                fail(f"fs must be one number in Hz, got {got}" if key == "fs"
                     else f"{key} must be a real numeric array, got {got}")
        if key == "fs" and d.size != 1:
            fail(f"fs must be one number in Hz, got an array of shape {d.shape}")
        if key in GROUPS:
            if len(d.shape) == 2:
                if d.shape[0] > lim.max_channels:
                    fail(f"{key} declares {d.shape[0]} channels, more than the limit of {lim.max_channels}")
                if d.shape[1] > lim.max_samples:
                    fail(f"{key} declares {d.shape[1]} samples, more than the limit of {lim.max_samples}")
            total += d.size
            if total > lim.max_values:
                fail(f"the signals declare {total} values in all, more than the limit of {lim.max_values} values")
        elif key.endswith("_names"):
            if d.size > lim.max_channels or (d.kind == "U" and d.itemsize > 4 * lim.max_name_chars):
                fail(f"{key} declares shape {d.shape}: more than {lim.max_channels} names or names longer "
                     f"than {lim.max_name_chars} characters")
        elif key == "metadata" and d.size * d.itemsize > 4 * lim.max_metadata_chars:
            fail(f"metadata declares more than {lim.max_metadata_chars} characters")


def _collect(path: Path, get, keys) -> dict:
    """Shared checks of the npz/mat variables; ``get(key)`` returns the stored array."""
    def fail(msg):
        raise RecordingError(f"{path}: {msg}")

    extra = sorted(set(keys) - _KEYS)
    if extra:
        fail(f"unexpected variables {extra}; a recording holds {sorted(_KEYS)}")
    for g in ("a0", "a1"):
        if g not in keys:
            fail(f"missing {g}: no variable '{g}' of shape (n_channels, n_samples) in the file")
    if "fs" not in keys:
        fail("missing sampling frequency: no variable 'fs'")
    fs_arr = np.asarray(get("fs"))
    if fs_arr.size != 1 or fs_arr.dtype.kind not in "iuf":
        fail(f"fs must be one number in Hz, got {fs_arr.dtype} array of shape {fs_arr.shape}")
    fs = float(fs_arr.reshape(()))
    if not (math.isfinite(fs) and fs > 0):
        fail(f"fs must be finite and > 0 Hz, got {fs!r}")
    out = {"fs": fs}
    for g in GROUPS:
        if g not in keys:
            if f"{g}_names" in keys:
                fail(f"{g}_names present without {g}")
            continue
        a = np.asarray(get(g))
        if a.dtype.kind not in "iuf":
            fail(f"{g} must be a real numeric array, got dtype {a.dtype}")
        if a.ndim != 2:
            fail(f"{g} must be 2-D (n_channels, n_samples), got shape {a.shape}")
        out[g] = a
        if f"{g}_names" in keys:
            out[f"{g}_names"] = _names_from(path, g, get(f"{g}_names"))
    if "metadata" in keys:
        text = _string_from(get("metadata"))
        if text is None:
            fail("metadata must be a JSON string")
        try:
            meta = json.loads(text) if text.strip() else {}
        except json.JSONDecodeError as exc:
            fail(f"metadata is not valid JSON ({exc})")
        if not isinstance(meta, dict):
            fail(f"metadata must be a JSON object, got {type(meta).__name__}")
        out["metadata"] = meta
    return out


def _string_from(x) -> str | None:
    a = np.asarray(x)
    if a.dtype.kind == "U":
        if a.size == 0:
            return ""
        if a.size == 1:
            return str(a.reshape(()))
    return None


def _names_from(path: Path, g: str, x) -> list[str]:
    a = np.asarray(x)
    if a.dtype.kind == "U":  # npz string array, or MATLAB char matrix (rows padded with blanks)
        return [str(s).rstrip() for s in a.reshape(-1)]
    if a.dtype == object:  # MATLAB cell array of char rows
        names = []
        for item in a.reshape(-1):
            s = _string_from(item)
            if s is None:
                raise RecordingError(f"{path}: {g}_names must hold strings, got {item!r}")
            names.append(s.rstrip())
        return names
    raise RecordingError(f"{path}: {g}_names must be strings (string array, char matrix or cell "
                         f"array), got dtype {a.dtype}")


def _read_npz(path: Path, lim: RecordingLimits) -> dict:
    try:
        declared = npz_declared(path)
    except ValueError as exc:
        raise RecordingError(f"{path}: not a readable .npz archive without pickles ({exc})") from None
    _check_declared(path, declared, lim)
    try:
        with np.load(path, allow_pickle=False) as z:
            store = {k: z[k] for k in declared}
    except (OSError, ValueError, EOFError, KeyError) as exc:
        raise RecordingError(f"{path}: not a readable .npz archive without pickles ({exc})") from None
    return _collect(path, store.__getitem__, list(store))


def _read_mat(path: Path, lim: RecordingLimits) -> dict:
    from scipy.io import loadmat

    try:
        declared = mat_declared(path)
    except ValueError as exc:
        raise RecordingError(f"{path}: {exc}") from None
    _check_declared(path, declared, lim)
    try:
        store = loadmat(path, squeeze_me=False, chars_as_strings=True)
    except Exception as exc:  # scipy raises several types for corrupt files
        raise RecordingError(f"{path}: not a readable MATLAB file ({type(exc).__name__}: {exc})") from None
    keys = [k for k in store if not k.startswith("__")]
    return _collect(path, store.__getitem__, keys)
