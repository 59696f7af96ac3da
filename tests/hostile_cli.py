"""Hostile input for the command line: bad options, paths, models and recordings.

A development tool of the source tree, not part of the installed package: the tests
(tests/test_cli_hostile.py) and ``hardmount reproduce`` run from the repository root load it
from here.

``run_corpus()`` builds every case in a temporary folder, runs the ``hardmount`` command
line on it and counts how each run ended. Most cases run ``hardmount.cli.main`` in this
process with stdout and stderr captured; a sample runs as a user runs it, ``python -m
hardmount.cli`` in a subprocess, some of those with a file-size limit (RLIMIT_FSIZE) so that
writing runs out of room half-way, as on a full disk.

A case is *refused cleanly* when the command exits non-zero with exactly one line on stderr,
no traceback, and not as an unexpected failure (exit 3, an exception that hardmount's own
checks did not raise, or a signal). A *crash* is an unexpected failure; a run that exits 0 on
hostile input counts as neither.
"""
from __future__ import annotations

import contextlib
import io
import os
import signal
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import hardmount

__all__ = ["Case", "build_cases", "run_case", "run_corpus"]


@dataclass(frozen=True)
class Case:
    name: str
    argv: tuple
    subprocess: bool = False
    fsize_limit: int | None = None  # bytes a subprocess may write to one file


@dataclass(frozen=True)
class Outcome:
    rc: int | None
    stderr: str
    crashed: bool = False

    @property
    def traceback(self) -> bool:
        return "Traceback" in self.stderr

    @property
    def clean(self) -> bool:
        lines = self.stderr.strip("\n").split("\n") if self.stderr.strip() else []
        return (not self.crashed and self.rc not in (0, 3) and self.rc is not None and self.rc > 0
                and len(lines) == 1 and not self.traceback)


# -- files the cases read ----------------------------------------------------------------------
def _npy_bytes(shape, descr="<f8", data=b"\0" * 8, version=(1, 0)) -> bytes:
    """A .npy member whose header declares ``shape``, followed by ``data`` (not checked)."""
    fh = io.BytesIO()
    header = {"descr": descr, "fortran_order": False, "shape": tuple(shape)}
    if version == (1, 0):
        np.lib.format.write_array_header_1_0(fh, header)
    else:
        np.lib.format.write_array_header_2_0(fh, header)
        if version != (2, 0):
            raw = bytearray(fh.getvalue())
            raw[6:8] = bytes(version)
            return bytes(raw) + data
    return fh.getvalue() + data


def _zip(path: Path, members: dict, compress: bool = False) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED) as z:
        for name, raw in members.items():
            z.writestr(name, raw)
    return path


def _npz(path: Path, **arrays) -> Path:
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    return path


def _mat(path: Path, **arrays) -> Path:
    from scipy.io import savemat

    savemat(path, arrays)
    return path


def _good_signals(n_samples: int = 8000, channels: int = 6, seed: int = 0):
    rng = np.random.default_rng(seed)
    return rng.standard_normal((channels, n_samples)), rng.standard_normal((channels, n_samples))


def _csv(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


GOOD_CSV = "# fs = 1000\nt,a0:x,a0:z,a1:z\n0.0,1,2,3\n0.001,4,5,6\n0.002,7,8,9\n"


def _mat_files(d: Path, kind: str, mat: dict) -> dict[str, Path]:
    """The .mat files of ``mat`` (name: arrays), a garbage .mat and a .json, as ``kind``-* in d."""
    out = {f"{name}.mat": _mat(d / f"{kind}-{name}.mat", **arrays) for name, arrays in mat.items()}
    (d / f"{kind}-garbage.mat").write_bytes(b"\x01" * 300)
    (d / f"{kind}.json").write_text("{}")
    return {**out, "garbage.mat": d / f"{kind}-garbage.mat", "json": d / f"{kind}.json"}


def _recordings(d: Path) -> dict[str, Path]:
    """Bad recordings by name (and two good ones, "good.npz" and "good.csv", for option cases)."""
    from hardmount.recording import Recording, save_recording

    a0, a1 = _good_signals()
    names = list("xyzabc")
    out = {"good.npz": save_recording(Recording(a0=a0, a1=a1, fs=6400.0, a0_names=names, a1_names=names),
                                      d / "good.npz")}
    out["good.csv"] = _csv(d / "good.csv", GOOD_CSV)
    out["good-1x1.npz"] = save_recording(Recording(a0=a0[:1, :2048], a1=a1[:1, :2048], fs=6400.0),
                                         d / "good-1x1.npz")
    csv = {
        "empty": "",
        "only-comments": "# hardmount recording\n# fs = 1000\n",
        "no-fs": GOOD_CSV.replace("# fs = 1000\n", "# a note\n"),
        "fs-zero": GOOD_CSV.replace("fs = 1000", "fs = 0"),
        "fs-negative": GOOD_CSV.replace("fs = 1000", "fs = -1000"),
        "fs-nan": GOOD_CSV.replace("fs = 1000", "fs = nan"),
        "fs-inf": GOOD_CSV.replace("fs = 1000", "fs = inf"),
        "fs-overflow": GOOD_CSV.replace("fs = 1000", "fs = 1e400"),
        "fs-true": GOOD_CSV.replace("fs = 1000", "fs = True"),
        "fs-twice": GOOD_CSV.replace("# fs = 1000\n", "# fs = 1000\n# fs = 2000\n"),
        "no-a1": GOOD_CSV.replace(",a1:z", ",u:1"),
        "bad-group": GOOD_CSV.replace("a1:z", "b1:z"),
        "no-channel-name": GOOD_CSV.replace("a1:z", "a1:"),
        "duplicate-names": GOOD_CSV.replace("a0:z", "a0:x"),
        "ragged-row": GOOD_CSV.replace("4,5,6", "4,5"),
        "long-row": GOOD_CSV.replace("4,5,6", "4,5,6,7"),
        "word-cell": GOOD_CSV.replace("4,5,6", "4,five,6"),
        "empty-cell": GOOD_CSV.replace("4,5,6", "4,,6"),
        "two-dots": GOOD_CSV.replace("7,8,9", "7,8.0.1,9"),
        "nan-cell": GOOD_CSV.replace("4,5,6", "4,nan,6"),
        "inf-cell": GOOD_CSV.replace("4,5,6", "4,inf,6"),
        "overflow-cell": GOOD_CSV.replace("4,5,6", "4,1e400,6"),
        "complex-cell": GOOD_CSV.replace("4,5,6", "4,5+1j,6"),
        "bool-cell": GOOD_CSV.replace("4,5,6", "4,True,6"),
        "time-off": GOOD_CSV.replace("0.001,4", "0.5,4"),
        "time-nan": GOOD_CSV.replace("0.001,4", "nan,4"),
        "no-rows": "# fs = 1000\nt,a0:x,a1:z\n",
        "no-header": "# fs = 1000\n",
        "metadata-not-json": GOOD_CSV.replace("# fs = 1000\n", "# fs = 1000\n# metadata = {oops\n"),
        "metadata-list": GOOD_CSV.replace("# fs = 1000\n", "# fs = 1000\n# metadata = [1, 2]\n"),
        "too-many-channels": "# fs = 1000\n" + ",".join(f"a0:c{k}" for k in range(65)) + ",a1:z\n"
                             + ",".join(["1"] * 66) + "\n",
        "huge-line": "# fs = 1000\na0:x,a1:z\n" + "1" * 100_000 + ",2\n",
        "one-sample": "# fs = 1000\na0:x,a1:z\n1,2\n",
        "constant": "# fs = 1000\na0:x,a1:z\n" + "1,1\n" * 200,
    }
    for name, text in csv.items():
        out[f"{name}.csv"] = _csv(d / f"{name}.csv", text)
    (d / "latin1.csv").write_bytes("# fs = 1000\na0:é,a1:z\n1,2\n".encode("latin-1"))
    out["latin1.csv"] = d / "latin1.csv"
    (d / "binary.csv").write_bytes(bytes(range(256)) * 8)
    out["binary.csv"] = d / "binary.csv"

    base = {"a0": np.ones((2, 100)), "a1": np.zeros((1, 100)), "fs": np.float64(100.0)}
    npz = {
        "fs-true": {**base, "fs": np.bool_(True)},
        "fs-string": {**base, "fs": np.str_("6400")},
        "fs-complex": {**base, "fs": np.complex128(6400 + 1j)},
        "fs-two": {**base, "fs": np.array([100.0, 200.0])},
        "fs-zero": {**base, "fs": np.float64(0.0)},
        "fs-nan": {**base, "fs": np.float64(np.nan)},
        "fs-missing": {k: v for k, v in base.items() if k != "fs"},
        "a1-missing": {k: v for k, v in base.items() if k != "a1"},
        "a0-bool": {**base, "a0": np.ones((2, 100), dtype=bool)},
        "a0-complex": {**base, "a0": np.ones((2, 100)) + 1j},
        "a0-strings": {**base, "a0": np.full((2, 100), "1.0")},
        "a0-structured": {**base, "a0": np.zeros((2, 100), dtype=[("x", "<f8"), ("y", "<f8")])},
        "a0-datetime": {**base, "a0": np.zeros((2, 100), dtype="datetime64[s]")},
        "a0-1d": {**base, "a0": np.ones(100)},
        "a0-3d": {**base, "a0": np.ones((2, 10, 10))},
        "a0-no-samples": {**base, "a0": np.ones((2, 0)), "a1": np.ones((1, 0))},
        "a0-no-channels": {**base, "a0": np.ones((0, 100))},
        "a0-nan": {**base, "a0": np.where(np.arange(200).reshape(2, 100) == 57, np.nan, 1.0)},
        "a0-inf": {**base, "a0": np.where(np.arange(200).reshape(2, 100) == 3, -np.inf, 1.0)},
        "a0-65-channels": {**base, "a0": np.ones((65, 100))},
        "lengths-differ": {**base, "a1": np.zeros((1, 99))},
        "names-count": {**base, "a0_names": np.array(["x"])},
        "names-duplicate": {**base, "a0_names": np.array(["x", "x"])},
        "names-comma": {**base, "a0_names": np.array(["x,y", "z"])},
        "names-numbers": {**base, "a0_names": np.array([1, 2])},
        "names-without-u": {**base, "u_names": np.array(["1"])},
        "metadata-not-json": {**base, "metadata": np.str_("{oops")},
        "metadata-list": {**base, "metadata": np.str_("[1]")},
        "metadata-number": {**base, "metadata": np.float64(1.0)},
        "extra-variable": {**base, "extra": np.ones(3)},
    }
    for name, arrays in npz.items():
        out[f"{name}.npz"] = _npz(d / f"{name}.npz", **arrays)
    out["scaled-1e300.npz"] = save_recording(Recording(a0=a0 * 1e300, a1=a1, fs=6400.0), d / "scaled-1e300.npz")
    out["scaled-1e-300.npz"] = save_recording(Recording(a0=a0 * 1e-300, a1=a1, fs=6400.0), d / "scaled-1e-300.npz")
    out["one-sample.npz"] = save_recording(Recording(a0=a0[:, :1], a1=a1[:, :1], fs=6400.0), d / "one-sample.npz")
    out["short.npz"] = save_recording(Recording(a0=a0[:, :200], a1=a1[:, :200], fs=6400.0), d / "short.npz")
    dead = a0.copy()
    dead[2] = 0.0
    out["dead-channel.npz"] = save_recording(Recording(a0=dead, a1=a1, fs=6400.0), d / "dead-channel.npz")
    out["zero-a0.npz"] = save_recording(Recording(a0=0 * a0, a1=a1, fs=6400.0), d / "zero-a0.npz")
    out["three-channels.npz"] = save_recording(Recording(a0=a0[:3], a1=a1[:3], fs=6400.0),
                                               d / "three-channels.npz")
    out["pickled.npz"] = d / "pickled.npz"
    np.savez(out["pickled.npz"], a0=np.array([[1, "a"]], dtype=object), a1=np.zeros((1, 2)), fs=1.0)
    # archives whose headers lie or that are not archives at all
    head = {"fs.npy": _npy_bytes((), data=np.float64(100.0).tobytes()),
            "a1.npy": _npy_bytes((1, 10), data=np.zeros(10).tobytes())}
    raw = {
        "declares-terabytes": {**head, "a0.npy": _npy_bytes((6, 10**12))},
        "declares-huge-compressed": {**head, "a0.npy": _npy_bytes((64, 2**26))},
        "npy-version-3": {**head, "a0.npy": _npy_bytes((1, 1), version=(3, 0))},
        "npy-bad-magic": {**head, "a0.npy": b"NOTNUMPY" + b"\0" * 100},
        "npy-bad-header": {**head, "a0.npy": b"\x93NUMPY\x01\x00\x10\x00{'descr': oops}\n"},
        "non-npy-member": {**head, "a0.npy": _npy_bytes((1, 10), data=np.zeros(10).tobytes()), "notes.txt": b"hi"},
        "many-members": {f"m{k}.npy": _npy_bytes((1,)) for k in range(100)},
    }
    for name, members in raw.items():
        out[f"{name}.npz"] = _zip(d / f"{name}.npz", members, compress=name.endswith("compressed"))
    (d / "not-a-zip.npz").write_bytes(b"this is not a zip archive" * 10)
    out["not-a-zip.npz"] = d / "not-a-zip.npz"
    good = out["good.npz"].read_bytes()
    (d / "truncated.npz").write_bytes(good[: len(good) // 2])
    out["truncated.npz"] = d / "truncated.npz"
    (d / "empty.npz").write_bytes(b"")
    out["empty.npz"] = d / "empty.npz"

    mbase = {"a0": np.ones((2, 100)), "a1": np.zeros((1, 100)), "fs": np.array([[100.0]])}
    mat = {
        "a0-logical": {**mbase, "a0": np.ones((2, 100), dtype=bool)},
        "a0-complex": {**mbase, "a0": np.ones((2, 100)) + 1j},
        "a0-char": {**mbase, "a0": "hello"},
        "a0-struct": {**mbase, "a0": {"x": np.ones(3)}},
        "a0-cell": {**mbase, "a0": np.array([np.ones(2), np.ones(3)], dtype=object)},
        "fs-logical": {**mbase, "fs": np.array([[True]])},
        "fs-char": {**mbase, "fs": "6400"},
        "a0-65-channels": {**mbase, "a0": np.ones((65, 10)), "a1": np.ones((1, 10))},
        "missing-fs": {k: v for k, v in mbase.items() if k != "fs"},
    }
    for name, arrays in mat.items():
        out[f"{name}.mat"] = _mat(d / f"{name}.mat", **arrays)
    (d / "garbage.mat").write_bytes(b"\x00garbage" * 40)
    out["garbage.mat"] = d / "garbage.mat"
    v73 = bytearray(b"MATLAB 7.3 MAT-file, Platform: GLNXA64".ljust(116, b" ") + b"\0" * 8 + b"\x00\x02IM")
    (d / "v73.mat").write_bytes(bytes(v73) + b"\0" * 512)
    out["v73.mat"] = d / "v73.mat"
    return out


def _models(d: Path) -> dict[str, Path]:
    import tomli_w

    from hardmount.model import stewart_flexible

    m = stewart_flexible()
    good = {k: np.array(v) for k, v in m.to_dict().items()}
    toml_text = {
        "syntax": "M = [[1, 2]\n",
        "empty": "",
        "string-entry": None, "bool-entry": None, "nan-entry": None, "inf-entry": None, "ragged": None,
        "three-d": None, "asymmetric-M": None, "indefinite-M": None, "singular-B": None, "no-K0": None,
        "K-and-D-zero": None, "name-number": None, "B-as-text": None, "too-many-dof": None,
        "65-platform": None, "huge-values": None, "deep-nesting": "M = " + "[" * 5000 + "]" * 5000 + "\n",
    }

    def doc(**changes):
        d2 = {k: v.tolist() for k, v in good.items()}
        d2.update(changes)
        return {k: v for k, v in d2.items() if v is not None}

    mats = {
        "string-entry": doc(D=[["x"] * 12] * 12),
        "bool-entry": doc(B=[[True] * 6] * 6),
        "nan-entry": doc(K=(good["K"] * np.where(np.eye(12) > 0, np.nan, 1)).tolist()),
        "inf-entry": doc(K=(good["K"] + np.where(np.eye(12) > 0, np.inf, 0)).tolist()),
        "ragged": doc(M=[[1.0, 2.0], [3.0]]),
        "three-d": doc(M=[[[1.0]]]),
        "asymmetric-M": doc(M=(good["M"] + np.triu(np.ones((12, 12)), 1)).tolist()),
        "indefinite-M": doc(M=(-good["M"]).tolist()),
        "singular-B": doc(B=np.ones((6, 6)).tolist()),
        "no-K0": doc(K0=None),
        "K-and-D-zero": doc(K=np.zeros((12, 12)).tolist(), D=np.zeros((12, 12)).tolist()),
        "name-number": {**doc(), "name": 5},
        "B-as-text": doc(B="eye(6)"),
        "too-many-dof": doc(M=np.eye(300).tolist()),
        "65-platform": {"M": np.eye(65).tolist(), "D": np.eye(65).tolist(), "K": np.eye(65).tolist(),
                        "D0": np.ones((65, 1)).tolist(), "K0": np.ones((65, 1)).tolist(), "B": np.eye(65).tolist()},
        "huge-values": doc(M=(good["M"] * 1e300).tolist()),
    }
    out = {}
    for name, text in toml_text.items():
        path = d / f"model-{name}.toml"
        path.write_text(text if text is not None else tomli_w.dumps(mats[name]))
        out[f"{name}.toml"] = path
    npz = {
        "complex-B": {**good, "B": good["B"] * (1 + 1j)},
        "string-M": {**good, "M": good["M"].astype(str)},
        "bool-K": {**good, "K": good["K"] > 0},
        "structured-D": {**good, "D": np.zeros((12, 12), dtype=[("a", "<f8")])},
        "name-number": {**good, "name": np.float64(1.0)},
        "no-B": {k: v for k, v in good.items() if k != "B"},
        "M-and-Mf": {**good, "Mf": good["M"]},
    }
    for name, arrays in npz.items():
        out[f"{name}.npz"] = _npz(d / f"model-{name}.npz", **arrays)
    out["object-M.npz"] = d / "model-object-M.npz"
    np.savez(out["object-M.npz"], **{**good, "M": np.array([[1, "a"]], dtype=object)})
    out["declares-huge.npz"] = _zip(d / "model-declares-huge.npz", {"M.npy": _npy_bytes((10**6, 10**6))})
    big = {k: np.zeros((300, 300)) if k in "MDK" else v for k, v in good.items()}
    out["300-dof.npz"] = _npz(d / "model-300-dof.npz", **big)
    (d / "model-not-zip.npz").write_bytes(b"not a zip")
    out["not-zip.npz"] = d / "model-not-zip.npz"
    mat = {
        "complex-B": {**good, "B": good["B"] * (1 + 1j)},
        "logical-K": {**good, "K": good["K"] > 0},
        "char-M": {**good, "M": "mass"},
        "cell-M": {**good, "M": np.array([np.ones(2), np.ones(3)], dtype=object)},
        "struct-D": {**good, "D": {"x": 1.0}},
    }
    out.update(_mat_files(d, "model", mat))
    axes = {"axes-count": doc(platform_axes=["x", "y", "z"]),
            "axes-duplicate": doc(floor_axes=["x", "x", "z", "Rx", "Ry", "Rz"])}
    for name, data in axes.items():
        (d / f"model-{name}.toml").write_text(tomli_w.dumps(data))
        out[f"{name}.toml"] = d / f"model-{name}.toml"
    out["axes-blank.npz"] = _npz(d / "model-axes-blank.npz", **good,
                                 platform_axes=np.array(["x", "y", "z", "R x", "Ry", "Rz"]))
    return out


_GOOD_PLANT = ('name = "rig"\ndt = 0.0005\nn_ref = 1\ninput_names = ["floor", "act"]\noutput_names = ["top"]\n'
               'b = [[[0.01, 0.005], [0.5, -0.1, -1.3, 0.9]]]\n'
               'a = [[[1.0, -1.2, 0.5], [1.0, -1.2, 0.5]]]\ndelay = [[1, 3]]\n')


def _plants(d: Path) -> dict[str, Path]:
    """Plant files by name: good ones ("good.toml" with a0, "good-p2.toml" P2hat alone) and
    bad ones in every format."""
    g = _GOOD_PLANT
    toml = {
        "good": g,
        "good-p2": g.replace("n_ref = 1", "n_ref = 0").replace('["floor", "act"]', '["act1", "act2"]'),
        "syntax": "b = [[[1.0]]\n",
        "empty": "",
        "no-dt": g.replace("dt = 0.0005\n", ""),
        "dt-zero": g.replace("dt = 0.0005", "dt = 0"),
        "dt-negative": g.replace("dt = 0.0005", "dt = -0.001"),
        "dt-string": g.replace("dt = 0.0005", 'dt = "fast"'),
        "unstable": g.replace("-1.2, 0.5], [1.0", "-2.2, 1.5], [1.0"),
        "a0-zero": g.replace("[[[1.0, -1.2, 0.5],", "[[[0.0, -1.2, 0.5],"),
        "nan": g.replace("0.01, 0.005", "nan, 0.005"),
        "inf": g.replace("0.01, 0.005", "inf, 0.005"),
        "bool": g.replace("0.01, 0.005", "true, 0.005"),
        "string-coefficient": g.replace("0.01, 0.005", '"x", 0.005'),
        "ragged-matrix": g.replace("[[[0.01, 0.005], [0.5, -0.1, -1.3, 0.9]]]", "[[[0.01, 0.005]]]"),
        "two-d-b": g.replace("[[[0.01, 0.005], [0.5, -0.1, -1.3, 0.9]]]", "[[0.01, 0.005], [0.5, -0.1]]"),
        "empty-b": g.replace("[[[0.01, 0.005], [0.5, -0.1, -1.3, 0.9]]]", "[[[], [0.5]]]"),
        "delay-negative": g.replace("[[1, 3]]", "[[-1, 3]]"),
        "delay-fraction": g.replace("[[1, 3]]", "[[1.5, 3]]"),
        "delay-huge": g.replace("[[1, 3]]", "[[1, 100000]]"),
        "delay-shape": g.replace("[[1, 3]]", "[1, 3, 4]"),
        "n-ref-all": g.replace("n_ref = 1", "n_ref = 2"),
        "n-ref-negative": g.replace("n_ref = 1", "n_ref = -1"),
        "n-ref-fraction": g.replace("n_ref = 1", "n_ref = 0.5"),
        "names-count": g.replace('["floor", "act"]', '["floor"]'),
        "names-duplicate": g.replace('["floor", "act"]', '["x", "x"]'),
        "names-comma": g.replace('["top"]', '["a,b"]'),
        "names-number": g.replace('["top"]', "[5]"),
        "reference-unknown": g.replace("n_ref = 1", 'reference_inputs = ["nosuch"]'),
        "reference-and-n-ref": g + 'reference_inputs = ["floor"]\n',
        "unknown-key": g + "delays = 3\n",
        "mixed-forms": g + "A = [[0.5]]\n",
        "coefficients-too-many": g.replace("[0.01, 0.005]", "[" + ", ".join(["0.001"] * 5000) + "]"),
        "ss-shapes": "dt = 0.001\nA = [[0.5, 0.0], [0.0, 0.2]]\nB = [[1.0]]\nC = [[1.0, 1.0]]\nD = [[0.0]]\n",
        "ss-unstable": "dt = 0.001\nA = [[1.5]]\nB = [[1.0, 1.0]]\nC = [[1.0]]\nD = [[0.0, 0.0]]\n",
        "ss-continuous-unstable": "A = [[2.0]]\nB = [[1.0, 1.0]]\nC = [[1.0]]\nD = [[0.0, 0.0]]\n",
        "ss-no-D": "dt = 0.001\nA = [[0.5]]\nB = [[1.0, 1.0]]\nC = [[1.0]]\n",
        "ss-delay": "dt = 0.001\nA = [[0.5]]\nB = [[1.0, 1.0]]\nC = [[1.0]]\nD = [[0.0, 0.0]]\n"
                    "input_delay = [0, 2]\n",
        "frf-decreasing": "freq_hz = [4, 3, 2, 1]\nH_real = [1, 1, 1, 1]\nH_imag = [0, 0, 0, 0]\n",
        "frf-shape": "freq_hz = [1, 2, 3, 4]\nH_real = [1, 1, 1]\nH_imag = [0, 0, 0]\n",
        "frf-nyquist": "dt = 0.001\nfreq_hz = [1, 2, 3, 700]\nH_real = [1, 1, 1, 1]\nH_imag = [0, 0, 0, 0]\n",
        "frf-order": "freq_hz = [1, 2, 3, 4]\nH_real = [1, 1, 1, 1]\nH_imag = [0, 0, 0, 0]\norder = 100\n",
        "frf-too-few": "freq_hz = [1, 2]\nH_real = [1, 1]\nH_imag = [0, 0]\n",
        "frf-no-imag": "freq_hz = [1, 2, 3, 4]\nH_real = [1, 1, 1, 1]\n",
        "deep-nesting": "b = " + "[" * 5000 + "]" * 5000 + "\n",
    }
    out = {}
    for name, text in toml.items():
        path = d / f"plant-{name}.toml"
        path.write_text(text)
        out[f"{name}.toml"] = path
    (d / "plant-latin1.toml").write_bytes('name = "caf\xe9"\n'.encode("latin-1"))
    out["latin1.toml"] = d / "plant-latin1.toml"
    base = {"b": np.array([0.5, 0.2]), "a": np.array([1.0, -0.5]), "dt": np.float64(0.001)}
    npz = {
        "complex-H": {"freq_hz": np.arange(1.0, 9.0), "H_real": np.ones(8), "H_imag": 1j * np.ones(8)},
        "bool-b": {**base, "b": np.array([True, False])},
        "string-a": {**base, "a": np.array(["1", "0.5"])},
        "b-2d": {**base, "b": np.ones((2, 2))},
        "structured": {**base, "b": np.zeros(2, dtype=[("x", "<f8")])},
        "unknown-key": {**base, "extra": np.ones(2)},
        "dt-array": {**base, "dt": np.array([0.001, 0.002])},
    }
    for name, arrays in npz.items():
        out[f"{name}.npz"] = _npz(d / f"plant-{name}.npz", **arrays)
    with open(d / "plant-states-too-many.npz", "wb") as fh:  # 1100 states: zeros, compressed to a few kB
        np.savez_compressed(fh, A=np.zeros((1100, 1100)), B=np.zeros((1100, 1)), C=np.zeros((1, 1100)),
                            D=np.zeros((1, 1)), dt=np.float64(0.001))
    out["states-too-many.npz"] = d / "plant-states-too-many.npz"
    out["pickled.npz"] = d / "plant-pickled.npz"
    np.savez(out["pickled.npz"], b=np.array([[1, "a"]], dtype=object), a=np.ones(1), dt=0.001)
    out["declares-huge.npz"] = _zip(d / "plant-declares-huge.npz", {"A.npy": _npy_bytes((10**6, 10**6))})
    (d / "plant-not-zip.npz").write_bytes(b"not a zip")
    out["not-zip.npz"] = d / "plant-not-zip.npz"

    def cell(*items):
        c = np.empty((1, len(items)), dtype=object)
        for k, v in enumerate(items):
            c[0, k] = v
        return c

    mat = {
        "ts-unspecified": {"num": np.array([[1.0]]), "den": np.array([[1.0, -0.5]]), "Ts": -1.0},
        "improper": {"num": np.array([[1.0, 2.0, 3.0]]), "den": np.array([[1.0, -0.5]]), "Ts": 0.001},
        "no-den": {"num": np.array([[1.0]]), "Ts": 0.001},
        "den-zero": {"num": np.array([[1.0]]), "den": np.array([[0.0, 0.0]]), "Ts": 0.001},
        "cell-sizes": {"num": cell(np.ones(2), np.ones(2)), "den": cell(np.array([1.0, -0.5])), "Ts": 0.001},
        "cell-char": {"num": cell("abc"), "den": cell(np.array([1.0, -0.5])), "Ts": 0.001},
        "num-matrix": {"num": np.ones((2, 2)), "den": np.array([[1.0, -0.5]]), "Ts": 0.001},
        "logical-A": {"A": np.ones((1, 1), dtype=bool), "B": np.ones((1, 1)), "C": np.ones((1, 1)),
                      "D": np.ones((1, 1)), "Ts": 0.001},
        "char-Ts": {"num": np.array([[1.0]]), "den": np.array([[1.0, -0.5]]), "Ts": "fast"},
        "unit": {"Frequency": np.arange(1.0, 9.0), "FrequencyUnit": "rpm", "ResponseData": np.ones((1, 1, 8))},
        "names-numbers": {"num": np.array([[1.0]]), "den": np.array([[1.0, -0.5]]), "Ts": 0.001,
                          "InputName": np.array([[1.0]])},
    }
    out.update(_mat_files(d, "plant", mat))
    return out


def build_cases(d: Path) -> list[Case]:
    """Every case, with its files written under the folder ``d``."""
    d = Path(d)
    rec = _recordings(d)
    models = _models(d)
    good, good_csv = str(rec["good.npz"]), str(rec["good.csv"])
    hmc = str(d / "out.hmc")
    (d / "a-folder").mkdir(exist_ok=True)
    (d / "a-file.txt").write_text("x")
    fifo = d / "a-fifo.csv"
    if hasattr(os, "mkfifo") and not fifo.exists():
        os.mkfifo(fifo)
    (d / "dangling.npz").unlink(missing_ok=True)
    os.symlink(d / "nowhere.npz", d / "dangling.npz")
    (d / "zero-link.csv").unlink(missing_ok=True)
    os.symlink("/dev/zero", d / "zero-link.csv")
    folder, file_ = str(d / "a-folder"), str(d / "a-file.txt")
    cases: list[Case] = []

    def add(name, *argv, **kw):
        cases.append(Case(name, tuple(str(a) for a in argv), **kw))

    # -- the command line itself
    add("no-command")
    add("unknown-command", "frobnicate")
    add("unknown-top-option", "--frobnicate")
    for bad in ("--frobnicate", "--fs", "--n=", "--method"):
        add(f"export-option-{bad}", "export", hmc, bad)
    add("export-no-out", "export")
    for opt, values in {
        "--fs": ("0", "-1", "nan", "inf", "-inf", "1e400", "abc", "", "2e6", "0x10"),
        "--n": ("0", "-1", "1.5", "21", "abc", "1e3", "99999999999999999999", ""),
        "--mu-bar": ("0", "2", "-1", "nan", "2.5", "inf"),
        "--u-max": ("-5", "0", "nan", "inf", "abc"),
        "--sensor-max": ("nan", "-1", "0", "inf"),
        "--method": ("rk4", ""),
        "--weights": ("random",),
        "--on-bad-data": ("explode",),
    }.items():
        for v in values:
            add(f"export{opt}={v!r}", "export", hmc, f"{opt}={v}")
    for opt, values in {"--n": ("0", "21", "x"), "--a": ("0", "-1", "nan", "inf"), "--method": ("rk4",)}.items():
        for v in values:
            add(f"tune{opt}={v!r}", "tune", good, f"{opt}={v}", "--out", d / "w.npz")
    for v in ("0", "1", "15", "-4", "1e3", str(2**30), "x"):
        add(f"frf--nperseg={v!r}", "frf", good, f"--nperseg={v}", "--out", d / "frf")
    for opt, values in {"--cases": ("0", "-1", "1e9", "x"), "--rel": ("-0.1", "1", "nan", "1.5"),
                        "--duration": ("0", "-1", "inf"), "--n": ("0",)}.items():
        for v in values:
            add(f"sweep{opt}={v!r}", "sweep", f"{opt}={v}", "--out", d / "sweep")
    for v in ("nosuch", "host:0", "host:99999", "tcp://:8786", "host:port", ""):
        add(f"sweep--scheduler={v!r}", "sweep", f"--scheduler={v}", "--out", d / "sweep")
    for opt, values in {"--samples": ("0", "-1", "1.5", str(10**10)),
                        "--seconds": ("0", "-1", "nan", "inf", "1e9")}.items():
        for v in values:
            add(f"bench{opt}={v!r}", "bench", f"{opt}={v}")

    # -- paths: inputs that are not regular readable files, outputs that cannot be written
    for label, path in {"missing": d / "missing.npz", "folder": folder, "dev-zero": "/dev/zero",
                        "dev-null": "/dev/null", "fifo": fifo, "dangling-link": d / "dangling.npz",
                        "link-to-dev-zero": d / "zero-link.csv", "empty-name": "", "nul-byte": "a\0b.npz",
                        "name-too-long": "x" * 5000 + ".npz", "under-a-file": Path(file_) / "r.npz"}.items():
        add(f"frf-input-{label}", "frf", path, "--out", d / "frf")
        add(f"tune-input-{label}", "tune", path, "--out", d / "w.npz")
    for label, path in {"missing": d / "missing.toml", "folder": folder, "dev-zero": "/dev/zero",
                        "fifo": fifo}.items():
        add(f"export-model-{label}", "export", hmc, "--model", path)
    add("tune-model-missing", "tune", good, "--model", d / "missing.toml", "--out", d / "w.npz")
    outputs = {"folder": folder, "dev-full": "/dev/full", "dev-null": "/dev/null", "proc": "/proc/hardmount-out",
               "sys": "/sys/hardmount-out", "under-a-file": Path(file_) / "x", "missing-folder": d / "no" / "such" / "x",
               "empty-name": ""}
    as_given = ("folder", "dev-full", "dev-null", "empty-name")
    for label, path in outputs.items():
        add(f"export-out-{label}", "export", str(path) + ("" if label in as_given else ".hmc"))
        add(f"tune-out-{label}", "tune", good, "--out", str(path) + ("" if label in as_given else ".npz"))
        add(f"tune-export-{label}", "tune", good, "--out", d / "w.npz", "--export", path)
        add(f"bench-json-{label}", "bench", "--json", path)
    for label, path in {"file": file_, "proc": "/proc/hardmount-frf", "dev-null": "/dev/null",
                        "under-a-file": Path(file_) / "frf"}.items():
        add(f"frf-out-{label}", "frf", good, "--out", path)
        add(f"sweep-out-{label}", "sweep", "--out", path)
        add(f"reproduce-out-{label}", "reproduce", "--out", path)
    for suffix in ("w.txt.bak", "w", "w.npy", "w.json"):
        add(f"tune-out-suffix-{suffix}", "tune", good, "--out", d / suffix)

    # -- recordings
    tune_only = ("short.npz", "three-channels.npz")  # good enough for an FRF, not for tune
    for key, path in rec.items():
        if key.startswith("good") or key in tune_only:
            continue
        add(f"frf-recording-{key}", "frf", path, "--out", d / "frf")
    for key in ("fs-true.npz", "a0-complex.npz", "one-sample.npz", "scaled-1e300.npz", "scaled-1e-300.npz",
                "dead-channel.npz", "zero-a0.npz", "three-channels.npz", "short.npz", "one-sample.csv",
                "declares-terabytes.npz", "a0-logical.mat", "constant.csv"):
        add(f"tune-recording-{key}", "tune", rec[key], "--out", d / "w.npz")
    add("frf-inputs-unknown", "frf", good, "--inputs", "nosuch", "--out", d / "frf")
    add("frf-outputs-unknown", "frf", good, "--outputs", "x", "nosuch", "--out", d / "frf")
    add("frf-inputs-repeated", "frf", good, "--inputs", "x", "x", "--out", d / "frf")
    add("frf-inputs-empty-name", "frf", good, "--inputs", "", "--out", d / "frf")
    add("frf-csv-inputs-unknown", "frf", good_csv, "--inputs", "y", "--out", d / "frf")

    # -- models
    for key, path in models.items():
        add(f"export-model-{key}", "export", hmc, "--model", path)
    for key in ("K-and-D-zero.toml", "complex-B.npz", "string-M.npz", "declares-huge.npz", "huge-values.toml"):
        add(f"tune-model-{key}", "tune", good, "--model", models[key], "--out", d / "w.npz")
    # --model on every command that takes one: refused when the command line is read
    model_commands = {"reproduce": ("reproduce", "--quick", "--no-progress", "--out", d / "rep"),
                      "sweep": ("sweep", "--cases", "1", "--duration", "1", "--scheduler", "synchronous",
                                "--out", d / "sweep"),
                      "frf": ("frf", good, "--out", d / "frf"), "tune": ("tune", good, "--out", d / "w.npz")}
    model_paths = {"missing": d / "missing.toml", "folder": folder, "dev-zero": "/dev/zero", "fifo": fifo,
                   "empty-name": "", "syntax.toml": models["syntax.toml"], "singular-B.toml": models["singular-B.toml"],
                   "no-K0.toml": models["no-K0.toml"], "json": models["json"], "no-B.npz": models["no-B.npz"],
                   "garbage.mat": models["garbage.mat"], "axes-count.toml": models["axes-count.toml"],
                   "axes-duplicate.toml": models["axes-duplicate.toml"], "axes-blank.npz": models["axes-blank.npz"]}
    for command, argv in model_commands.items():
        for label, path in model_paths.items():
            if command == "tune" and label == "missing":
                continue  # tune-model-missing above
            add(f"{command}-model-{label}", *argv, "--model", path)
    example = d / "example-model.toml"
    from hardmount import example_model_path
    from hardmount.recording import Recording, save_recording

    example.write_text(example_model_path().read_text())
    # a valid model whose sizes do not match the recording (6 channels, the example has 3 axes)
    add("frf-model-channels-differ", "frf", good, "--model", example, "--out", d / "frf")
    add("tune-model-channels-differ", "tune", good, "--model", example, "--out", d / "w.npz")
    a0, a1 = _good_signals(channels=3)
    named = save_recording(Recording(a0=a0, a1=a1, fs=6400.0, a0_names=list("xyz"), a1_names=list("xyz")),
                           d / "named-xyz.npz")
    add("frf-model-names-differ", "frf", named, "--model", example, "--out", d / "frf")
    add("frf-model-unknown-axis", "frf", rec["three-channels.npz"], "--model", example, "--inputs", "x",
        "--out", d / "frf")

    # -- plant files: refused when the command line is read (exit 2), on every command
    plants = _plants(d)
    goodp, p2only = str(plants["good.toml"]), str(plants["good-p2.toml"])
    for key, path in plants.items():
        if not key.startswith("good"):
            add(f"design-plant-{key}", "design", path, "--out", d / "des")
    plant_paths = {"missing": d / "missing-plant.toml", "folder": folder, "dev-zero": "/dev/zero", "fifo": fifo,
                   "empty-name": "", "syntax.toml": plants["syntax.toml"], "unstable.toml": plants["unstable.toml"],
                   "mixed-forms.toml": plants["mixed-forms.toml"], "pickled.npz": plants["pickled.npz"],
                   "improper.mat": plants["improper.mat"]}
    plant_commands = {"export": ("export", hmc), "tune": ("tune", good, "--out", d / "w.npz"),
                      "frf": ("frf", good, "--out", d / "frf"),
                      "sweep": ("sweep", "--cases", "1", "--duration", "1", "--scheduler", "synchronous",
                                "--out", d / "sweep")}
    for command, argv in plant_commands.items():
        for label, path in plant_paths.items():
            add(f"{command}-plant-{label}", *argv, "--plant", path)
        add(f"{command}-plant-and-model", *argv, "--plant", goodp, "--model", d / "example-model.toml")
    for label, path in {k: v for k, v in plant_paths.items() if not k.endswith((".toml", ".npz", ".mat"))}.items():
        add(f"design-input-{label}", "design", path, "--out", d / "des")
    for opt, values in {"--duration": ("0", "-1", "inf"), "--mu-bar": ("0", "2", "nan"), "--n": ("0", "21"),
                        "--fs": ("0", "-1"), "--seed": ("-1", "x"), "--update": ("lms",), "--method": ("rk4",),
                        "--a-hz": ("0", "-2")}.items():
        for v in values:
            add(f"design{opt}={v!r}", "design", goodp, f"{opt}={v}", "--out", d / "des")
    for label, path in {"file": file_, "proc": "/proc/hardmount-des", "dev-null": "/dev/null"}.items():
        add(f"design-out-{label}", "design", goodp, "--out", path)
    add("design-export-folder", "design", goodp, "--export", folder, "--out", d / "des")
    # -- plant files that load but do not fit what they are used with (exit 1)
    add("export-plant-fs-differs", "export", hmc, "--plant", goodp, "--fs", "6400")
    add("export-plant-w-star", "export", hmc, "--plant", goodp, "--weights", "w_star")
    add("design-plant-felms-refused", "design", goodp, "--update", "felms", "--out", d / "des")
    add("design-plant-fs-differs", "design", goodp, "--fs", "6400", "--out", d / "des")
    add("tune-plant-channels-differ", "tune", good, "--plant", goodp, "--out", d / "w.npz")
    add("frf-plant-channels-differ", "frf", good, "--plant", goodp, "--out", d / "frf")
    add("frf-plant-p2-without-u", "frf", rec["good-1x1.npz"], "--plant", p2only, "--out", d / "frf")
    add("sweep-plant-p2-only", "sweep", "--plant", p2only, "--cases", "1", "--duration", "1", "--scheduler",
        "synchronous", "--out", d / "sweep")
    a0n, a1n = _good_signals(n_samples=4000, channels=1)
    from hardmount.recording import Recording as _Rec, save_recording as _save

    rate = _save(_Rec(a0=a0n, a1=a1n, fs=6400.0, a0_names=["floor"], a1_names=["top"]), d / "floor-6400.npz")
    add("tune-plant-rate-differs", "tune", rate, "--plant", goodp, "--out", d / "w.npz")
    named = _save(_Rec(a0=a0n, a1=a1n, fs=2000.0, a0_names=["ground"], a1_names=["top"]), d / "floor-named.npz")
    add("tune-plant-names-differ", "tune", named, "--plant", goodp, "--out", d / "w.npz")
    # -- identify: recordings it cannot use, options out of range
    rng = np.random.default_rng(4)
    u_rec = {"no-u": rec["good-1x1.npz"],
             "constant-u": _save(_Rec(a0=a0n, a1=a1n, u=np.ones((1, 4000)), fs=2000.0), d / "id-constant-u.npz"),
             "short": _save(_Rec(a0=a0n[:, :300], a1=a1n[:, :300], u=rng.standard_normal((1, 300)), fs=2000.0),
                            d / "id-short.npz"),
             "dependent-u": _save(_Rec(a0=a0n, a1=a1n, u=2 * a0n, fs=2000.0), d / "id-dependent-u.npz"),
             "huge-u": _save(_Rec(a0=a0n, a1=a1n, u=1e200 * rng.standard_normal((1, 4000)), fs=2000.0),
                             d / "id-huge-u.npz")}
    for label, path in u_rec.items():
        add(f"identify-recording-{label}", "identify", path, "--out", d / "id.toml")
    for key in ("missing", "folder", "dev-zero", "fifo", "empty-name"):
        add(f"identify-input-{key}", "identify", {"missing": d / "missing.npz", "folder": folder,
                                                  "dev-zero": "/dev/zero", "fifo": fifo, "empty-name": ""}[key],
            "--out", d / "id.toml")
    for key in ("one-sample.csv", "no-fs.csv", "a0-nan.npz", "garbage.mat", "declares-terabytes.npz"):
        add(f"identify-recording-{key}", "identify", rec[key], "--out", d / "id.toml")
    for opt, values in {"--max-order": ("0", "31", "x"), "--holdout": ("0", "0.9", "nan"),
                        "--structure": ("oe",), "--zeros-at-one": ("3",),
                        "--out": ("id.json", "", folder, "/proc/hardmount-id.toml")}.items():
        for v in values:
            add(f"identify{opt}={v!r}", "identify", u_rec["constant-u"], f"{opt}={v}")

    # -- a sample as a user runs it, in subprocesses; some with writes cut off as on a full disk
    add("subprocess-export-fs-0", "export", hmc, "--fs", "0", subprocess=True)
    add("subprocess-frf-one-sample", "frf", rec["one-sample.npz"], "--out", d / "frf", subprocess=True)
    add("subprocess-export-disk-full", "export", d / "full.hmc", subprocess=True, fsize_limit=512)
    add("subprocess-tune-disk-full", "tune", good, "--out", d / "full.npz", subprocess=True, fsize_limit=512)
    add("subprocess-frf-disk-full", "frf", rec["good-1x1.npz"], "--out", d / "frf-full", "--nperseg", "256",
        subprocess=True, fsize_limit=4096)
    add("subprocess-design-plant-unstable", "design", plants["unstable.toml"], subprocess=True)
    add("subprocess-identify-no-u", "identify", rec["good-1x1.npz"], "--out", d / "id.toml", subprocess=True)
    add("subprocess-design-disk-full", "design", goodp, "--duration", "2", "--out", d / "des-full",
        subprocess=True, fsize_limit=4096)
    return cases


def _limit_file_size(n: int):
    def apply():
        import resource

        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (n, n))
    return apply


def run_case(case: Case, timeout: float = 120.0) -> Outcome:
    """Run one case and say how it ended."""
    if case.subprocess:
        env = dict(os.environ)
        here = str(Path(hardmount.__file__).resolve().parent.parent)  # the hardmount under test
        env["PYTHONPATH"] = here + os.pathsep + env.get("PYTHONPATH", "") if env.get("PYTHONPATH") else here
        env["MPLBACKEND"] = "Agg"
        try:
            proc = subprocess.run([sys.executable, "-m", "hardmount.cli", *case.argv], capture_output=True,
                                  text=True, timeout=timeout, env=env,
                                  preexec_fn=_limit_file_size(case.fsize_limit) if case.fsize_limit else None)
        except subprocess.TimeoutExpired as exc:
            return Outcome(None, str(exc.stderr or ""), crashed=True)
        return Outcome(proc.returncode, proc.stderr, crashed=proc.returncode < 0 or proc.returncode == 3)
    from hardmount.cli import main

    out, err = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = main(list(case.argv))
    except BaseException as exc:  # noqa: BLE001 - anything escaping main is what is counted here
        if isinstance(exc, KeyboardInterrupt):
            raise
        return Outcome(None, err.getvalue() + f"Traceback (escaped main): {type(exc).__name__}: {exc}", crashed=True)
    return Outcome(rc, err.getvalue(), crashed=rc == 3)


def run_corpus(*, subprocesses: bool = True, workdir=None, details: bool = False) -> dict:
    """Build the corpus in a temporary folder (or ``workdir``), run it and count the endings:
    {"tried", "refused_cleanly", "crashes", "tracebacks", "not_refused": [names]}; with
    ``details`` also "cases": {name: (exit code, stderr)}."""
    with contextlib.ExitStack() as stack:
        d = Path(workdir) if workdir is not None else Path(stack.enter_context(tempfile.TemporaryDirectory()))
        cases = [c for c in build_cases(d) if subprocesses or not c.subprocess]
        results = {c.name: run_case(c) for c in cases}
    summary = {
        "tried": len(results),
        "refused_cleanly": sum(o.clean for o in results.values()),
        "crashes": sum(o.crashed for o in results.values()),
        "tracebacks": sum(o.traceback for o in results.values()),
        "not_refused": sorted(n for n, o in results.items() if not o.clean),
    }
    if details:
        summary["cases"] = {n: (o.rc, o.stderr) for n, o in results.items()}
    return summary
