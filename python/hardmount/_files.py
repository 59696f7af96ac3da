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

__all__ = ["Declared", "check_regular_file", "npz_declared", "mat_declared"]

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


def mat_declared(path: Path) -> dict[str, Declared]:
    """{name: Declared} of every variable in a MATLAB v4/v5 file, from scipy.io.whosmat."""
    from scipy.io import whosmat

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
