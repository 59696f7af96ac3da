"""Look before loading: what a model or recording file declares, read from its headers only.

A corrupt or hostile file can declare arrays far larger than its bytes (a compressed .npz,
a .mat with a false dimension) and make a plain ``np.load`` or ``loadmat`` allocate them.
The readers here return each variable's declared shape and type without reading its data,
so that the model and recording loaders can check sizes against their limits first.
Every problem raises ``ValueError`` with a message that can follow the file's name.
"""
from __future__ import annotations

import math
import os
import stat
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["Declared", "check_regular_file", "npz_declared", "mat_declared", "mat_check_sizes",
           "write_atomic", "save_figure"]

_MAX_MEMBERS = 64


@dataclass(frozen=True)
class Declared:
    """One variable as its header declares it: shape, numpy dtype kind and item size
    (for .mat the MATLAB class name in ``mclass``; kind is "" there)."""

    shape: tuple
    kind: str = ""
    itemsize: int = 8
    mclass: str = ""

    @property
    def size(self) -> int:
        return math.prod(self.shape)


def _show(path) -> str:
    """The path for a message, quoted, shortened in the middle past 160 characters."""
    text = str(path)
    return repr(text if len(text) <= 160 else text[:80] + "..." + text[-60:])


def check_regular_file(path: Path, what: str, max_bytes: int) -> int:
    """The size of ``path`` in bytes; FileNotFoundError if it does not exist, ValueError unless
    it is a regular file of at most ``max_bytes`` (device nodes, folders and FIFOs are refused
    before they are opened)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise FileNotFoundError(f"{what} {_show(path)} does not exist") from None
    except OSError as exc:
        raise ValueError(f"cannot read {what} {_show(path)}: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        kind = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file"
        raise ValueError(f"{what} {_show(path)} is {kind}; give a regular file")
    if st.st_size > max_bytes:
        raise ValueError(f"{what} {_show(path)} has {st.st_size} bytes, more than the limit of {max_bytes}")
    if not os.access(path, os.R_OK):
        raise ValueError(f"{what} {_show(path)} is not readable (permission denied)")
    return st.st_size


def npz_declared(path: Path) -> dict[str, Declared]:
    """{name: Declared} of every array in an .npz archive, from the .npy headers alone.

    Refuses members that are not .npy arrays, object (pickled) and structured dtypes, format
    versions other than 1.0 and 2.0, and arrays whose declared size exceeds their bytes.
    """
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise ValueError(f"not an NPZ archive (numpy.savez writes one): {exc}") from None
    out = {}
    with zf:
        infos = zf.infolist()
        if len(infos) > _MAX_MEMBERS:
            raise ValueError(f"the archive holds {len(infos)} members, more than {_MAX_MEMBERS}")
        for info in infos:
            if not info.filename.endswith(".npy"):
                raise ValueError(f"member {info.filename!r} is not a .npy array")
            name = info.filename[:-4]
            try:
                with zf.open(info) as fh:
                    version = np.lib.format.read_magic(fh)
                    if version == (1, 0):
                        shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
                    elif version == (2, 0):
                        shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
                    else:
                        raise ValueError(f"npy format version {version[0]}.{version[1]}; expected 1.0 or 2.0")
                    header = fh.tell()
            except (ValueError, zipfile.BadZipFile, OSError, EOFError, NotImplementedError) as exc:
                raise ValueError(f"member {name!r} has no readable .npy header ({exc})") from None
            if dtype.hasobject or dtype.fields is not None or dtype.subdtype is not None:
                raise ValueError(f"{name} has dtype {dtype}: object and structured arrays are refused; "
                                 "store plain numeric or string arrays")
            d = Declared(tuple(int(s) for s in shape), dtype.kind, dtype.itemsize)
            need = d.size * dtype.itemsize
            if need > info.file_size - header:
                raise ValueError(f"{name} declares shape {d.shape} ({need} bytes) but holds only "
                                 f"{max(info.file_size - header, 0)} bytes: the archive is corrupt")
            out[name] = d
    return out


# MATLAB classes and the numpy kind each loads as (logical loads as uint8: refused by class).
_MAT_KINDS = {"double": "f", "single": "f", "int8": "i", "int16": "i", "int32": "i", "int64": "i",
              "uint8": "u", "uint16": "u", "uint32": "u", "uint64": "u", "char": "U", "cell": "O"}


_MI_MATRIX, _MI_COMPRESSED = 14, 15
_MAX_DEPTH = 16
#: What a .mat file's compressed variables may unpack to in all, by default: the largest
#: recording the recording limits allow (2**28 float64 values) and 1 MiB.
MAX_UNPACKED = 8 * 2**28 + 2**20
# MATLAB v4 precisions (the P of the MOPT header word) and their bytes per value
_V4_BYTES = {0: 8, 1: 4, 2: 4, 3: 2, 4: 2, 5: 1}


def _walk_v5(read, start: int, end: int, order: str, depth: int, budget: list) -> None:
    """Every element tag in [start, end) declares at most the bytes left in its parent;
    miMATRIX elements are walked into, miCOMPRESSED ones unpacked (within ``budget``) and
    walked. So no read that scipy.io.loadmat makes is larger than the file's data."""
    import struct

    if depth > _MAX_DEPTH:
        raise ValueError(f"variables are nested more than {_MAX_DEPTH} deep")
    p = start
    while p < end:
        if end - p < 8:
            if depth == 0 or not any(read(p, end - p)):
                return  # padding after the last element
            raise ValueError(f"a truncated element tag at byte {p}")
        w0, w1 = struct.unpack(order + "II", read(p, 8))
        if w0 >> 16:  # the small data element format: up to 4 bytes in the tag itself
            if w0 >> 16 > 4:
                raise ValueError(f"a small element at byte {p} declares {w0 >> 16} bytes, more than 4")
            p += 8
            continue
        if w1 > end - p - 8:
            raise ValueError(f"an element at byte {p} declares {w1} bytes but only {end - p - 8} follow: "
                             "the file is truncated or corrupt")
        if w0 == _MI_MATRIX:
            _walk_v5(read, p + 8, p + 8 + w1, order, depth + 1, budget)
        elif w0 == _MI_COMPRESSED:
            if depth:
                raise ValueError(f"a compressed element inside a variable at byte {p}")
            data = _unpack(read(p + 8, w1), budget)
            _walk_v5(lambda q, n: data[q:q + n], 0, len(data), order, depth + 1, budget)
        p += 8 + w1 + (-w1 % 8 if depth else 0)


def _unpack(packed: bytes, budget: list) -> bytes:
    """zlib data unpacked to at most ``budget[0]`` bytes, what is left of ``budget[1]`` (the
    limit, for the message); the rest is kept in budget[0]."""
    import zlib

    z = zlib.decompressobj()
    try:
        data = z.decompress(packed, budget[0] + 1)
    except zlib.error as exc:
        raise ValueError(f"a compressed variable does not unpack ({exc})") from None
    if len(data) > budget[0]:
        raise ValueError(f"its compressed variables unpack to more than {budget[1]} bytes")
    budget[0] -= len(data)
    return data


def _walk_v4(read, size: int) -> None:
    """Each v4 matrix's header (20 bytes: MOPT, rows, columns, imaginary flag, name length)
    declares at most the bytes that follow it."""
    import struct

    p = 0
    while p < size:
        if size - p < 20:
            raise ValueError(f"a truncated matrix header at byte {p}")
        head = read(p, 20)
        for order in "<>":
            mopt, rows, cols, imag, namlen = struct.unpack(order + "5I", head)
            if mopt < 5000 and mopt // 1000 == (order == ">") and (mopt // 10) % 10 in _V4_BYTES:
                break
        else:
            raise ValueError(f"no MATLAB v4 matrix header at byte {p}")
        need = namlen + rows * cols * _V4_BYTES[(mopt // 10) % 10] * (2 if imag else 1)
        if need > size - p - 20:
            raise ValueError(f"a matrix at byte {p} declares {rows} x {cols} ({need} bytes with its name) but "
                             f"only {size - p - 20} follow: the file is truncated or corrupt")
        p += 20 + need


def mat_check_sizes(path: Path, max_unpacked: int = MAX_UNPACKED) -> None:
    """Refuse a MATLAB v4/v5 file whose element tags declare more bytes than the file holds
    (scipy.io.loadmat allocates what a tag declares before it reads: a 5 kB file can ask for
    gigabytes) or whose compressed variables unpack to more than ``max_unpacked`` bytes;
    the controller-file reader of the core checks its sizes the same way."""
    size = os.stat(path).st_size
    with open(path, "rb") as fh:
        def read(q: int, n: int) -> bytes:
            fh.seek(q)
            return fh.read(n)

        head = read(0, 128)
        if len(head) == 128 and head[126:128] in (b"IM", b"MI"):
            if head[124:126] in (b"\x00\x01", b"\x01\x00"):  # v5; v7.3 (HDF5) is whosmat's to refuse
                _walk_v5(read, 128, size, "<" if head[126:128] == b"IM" else ">", 0, [int(max_unpacked)] * 2)
        else:
            _walk_v4(read, size)


def mat_declared(path: Path, max_unpacked: int = MAX_UNPACKED) -> dict[str, Declared]:
    """{name: Declared} of every variable in a MATLAB v4/v5 file, from scipy.io.whosmat, after
    :func:`mat_check_sizes`."""
    from scipy.io import whosmat

    try:
        mat_check_sizes(path, max_unpacked)
    except ValueError as exc:
        raise ValueError(f"not a readable MATLAB file: {exc}") from None
    try:
        listing = whosmat(path)
    except NotImplementedError:
        raise ValueError("a MATLAB v7.3 (HDF5) file; save with -v7 or older") from None
    except Exception as exc:  # scipy raises several types for corrupt files
        raise ValueError(f"not a readable MATLAB file ({type(exc).__name__}: {exc})") from None
    if len(listing) > _MAX_MEMBERS:
        raise ValueError(f"the file holds {len(listing)} variables, more than {_MAX_MEMBERS}")
    out = {}
    for name, shape, mclass in listing:
        out[name] = Declared(tuple(int(s) for s in shape), _MAT_KINDS.get(mclass, ""), 8, mclass)
    return out


# -- writing: whole or not at all -----------------------------------------------------------------


def write_atomic(path, data: bytes) -> Path:
    """Write ``data`` to exactly ``path`` so that a crash or a kill at any moment leaves the
    old file or the new one, never a part (the core's writer: a temporary name unique to this
    write, fsync, rename, fsync of the folder); a path that is not a regular file is refused
    (OSError naming the path). Every file a command writes goes through here."""
    from . import _core

    try:
        _core.write_atomic(str(path), bytes(data))
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(path)) from None
    return Path(path)


def save_figure(fig, path, **kwargs) -> Path:
    """``fig.savefig`` into memory first, then :func:`write_atomic`: a failed or killed
    rendering leaves no half-written image. The format is the path's suffix's unless given."""
    import io

    buf = io.BytesIO()
    kwargs.setdefault("format", Path(path).suffix.lstrip(".").lower() or "png")
    fig.savefig(buf, **kwargs)
    return write_atomic(path, buf.getvalue())
