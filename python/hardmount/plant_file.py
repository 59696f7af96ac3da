"""Plant files: a plant [a0; u] -> a1 on disk, as identified or as another tool gives it
(docs/plant-format.md).

A plant file holds one of three forms:

- ``tf``: discrete transfer functions b(z^-1) z^-delay / a(z^-1), a q x p matrix of them
  (hardmount.discrete_tf_matrix), with delays per element, per input and per output;
- ``ss``: a state space A, B, C, D with sample time dt (0: continuous);
- ``frf``: a measured frequency response (frequencies, H), fitted when the file is read
  (hardmount.fit_frf, the order given or chosen on held-out frequencies).

The first ``n_ref`` inputs are the reference a0 (the floor), the others the actuators u
(``reference_inputs`` names them instead); the outputs are the error sensors a1. A file
with ``n_ref = 0`` holds P2hat alone (u -> a1).

``KEYS`` is the one description of every key: the reader, the writer and the key table of
docs/plant-format.md (a test compares them) use it. TOML and NPZ files use the names of
the first column, MAT files MATLAB's own names where MATLAB has one (num, den, Ts,
InputDelay, OutputDelay, IODelay, InputName, OutputName; A, B, C, D; Frequency,
FrequencyUnit, ResponseData), so that the data of a MATLAB tf, ss or frd saved with
``save`` loads as it is. In a MAT file num and den are MATLAB's: descending powers of z
(equal lengths, as MATLAB stores them, read the same in ascending powers of z^-1).

Files are bounded (``PlantLimits``) and checked from their headers before any array is
read (NPZ, MAT), then in full: every problem raises ``PlantError`` (a ValueError), one
line naming the file, the key and what would be right.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

from .lti import StateSpace
from .plant_forms import DiscreteTf, _Element, as_state_space, discrete_tf_matrix

__all__ = ["KEYS", "Plant", "PlantError", "PlantKey", "PlantLimits", "load_plant", "make_plant", "plant_design",
           "save_plant"]

FORMS = ("tf", "ss", "frf")
_EXTENSIONS = (".toml", ".npz", ".mat")


class PlantError(ValueError):
    """A plant or plant file is invalid; the message says which key and why."""


@dataclass(frozen=True)
class PlantKey:
    """One key of a plant file: its name in TOML and NPZ files, in MAT files (MATLAB's where
    MATLAB has one; "" where the key exists in one kind of file only), the form it belongs
    to ("any", "tf", "ss", "frf"), its shape, meaning and default ("required" if none)."""

    name: str
    mat: str
    form: str
    shape: str
    meaning: str
    default: str


KEYS = (
    PlantKey("name", "name", "any", "string", "shown in reprs and reports", "the file name without its extension"),
    PlantKey("dt", "Ts", "any", "number (s)", "sample time; 0 is continuous time (ss, and frf: the model fitted)",
             "required for tf; 0 for ss and frf"),
    PlantKey("n_ref", "n_ref", "any", "whole number", "how many inputs, the first ones, are the reference a0 "
             "(floor signals); the others are the actuators u", "0: the file holds P2hat alone (u -> a1)"),
    PlantKey("reference_inputs", "reference_inputs", "any", "list of input names",
             "instead of n_ref: the inputs that are a0, by name (needs input_names); they are moved first, in "
             "this order", "none"),
    PlantKey("input_names", "InputName", "any", "p strings", "names of the inputs (channels a0, then u)",
             "a0_1, a0_2, ... then u_1, u_2, ..."),
    PlantKey("output_names", "OutputName", "any", "q strings", "names of the outputs (the sensors a1)",
             "a1_1, a1_2, ..."),
    PlantKey("b", "num", "tf", "q x p coefficient lists", "numerators in ascending powers of z^-1 (MAT: MATLAB's "
             "cell array of row vectors, descending powers of z)", "required"),
    PlantKey("a", "den", "tf", "q x p coefficient lists", "denominators, as b; a[i][j][0] nonzero", "required"),
    PlantKey("delay", "IODelay", "tf", "whole number or q x p", "delay of each element in samples", "0"),
    PlantKey("input_delay", "InputDelay", "tf", "p whole numbers", "delay of each input in samples", "0"),
    PlantKey("output_delay", "OutputDelay", "tf", "q whole numbers", "delay of each output in samples", "0"),
    PlantKey("A", "A", "ss", "n x n", "state matrix", "required"),
    PlantKey("B", "B", "ss", "n x p", "input matrix", "required"),
    PlantKey("C", "C", "ss", "q x n", "output matrix", "required"),
    PlantKey("D", "D", "ss", "q x p", "feedthrough matrix", "required"),
    PlantKey("freq_hz", "Frequency", "frf", "n_freq numbers", "frequencies of the measurement, increasing, > 0 "
             "(MAT: in FrequencyUnit)", "required"),
    PlantKey("", "FrequencyUnit", "frf", "string", "unit of Frequency: 'rad/s' (MATLAB's frd default) or 'Hz'",
             "rad/s"),
    PlantKey("H_real", "", "frf", "q x p x n_freq", "real part of the measured response", "required"),
    PlantKey("H_imag", "", "frf", "q x p x n_freq", "imaginary part of the measured response", "required"),
    PlantKey("", "ResponseData", "frf", "q x p x n_freq complex", "the measured response (MATLAB's frd)",
             "required"),
    PlantKey("order", "order", "frf", "whole number", "poles of the model fitted to the response (fit_frf)",
             "the order of 2 to 40 that best predicts every other frequency from the rest"),
    PlantKey("zeros_at_one", "zeros_at_one", "frf", "whole number", "zeros at z = 1 of every actuator path (2 for "
             "accelerometers on a hard-mounted machine): divided out before the fit and kept exact in the model, "
             "then transfer functions (a discrete fit only)", "0"),
)

_NAMES = {k.name for k in KEYS if k.name}
_MAT_NAMES = {k.mat for k in KEYS if k.mat}
_TEXT = {"name", "reference_inputs", "input_names", "output_names", "InputName", "OutputName", "FrequencyUnit"}


@dataclass(frozen=True)
class PlantLimits:
    """What ``load_plant`` accepts, checked before the arrays are read."""

    max_channels: int = 64
    max_states: int = 1024
    max_coefficients: int = 4096    # per numerator or denominator
    max_delay: int = 65536          # samples, the core's longest delay line
    max_frequencies: int = 65536
    max_order: int = 64             # poles fitted to an FRF
    max_file_bytes: int = 64 * 2**20
    max_toml_bytes: int = 16 * 2**20


DEFAULT_LIMITS = PlantLimits()


# -- the plant ----------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Plant:
    """A plant [a0 (n_ref); u (n_act)] -> a1 (n_sens): ``system`` a DiscreteTf or a
    StateSpace, the first ``n_ref`` inputs the reference. ``frf`` (freq_hz, H) and
    ``fit_error`` are the measurement and the misfit of a plant fitted to an FRF."""

    system: object
    n_ref: int
    input_names: tuple
    output_names: tuple
    name: str = ""
    frf: tuple | None = None
    order: int | None = None
    fit_error: float | None = None
    zeros_at_one: int = 0

    @property
    def form(self) -> str:
        return "frf" if self.frf is not None else "tf" if isinstance(self.system, DiscreteTf) else "ss"

    @property
    def n_inputs(self) -> int:
        return self.system.n_inputs

    @property
    def n_sens(self) -> int:
        return self.system.n_outputs

    @property
    def n_act(self) -> int:
        return self.n_inputs - self.n_ref

    @property
    def dt(self) -> float:
        return float(self.system.dt)

    @property
    def is_discrete(self) -> bool:
        return self.dt > 0

    @property
    def a0_names(self) -> tuple:
        return self.input_names[:self.n_ref]

    @property
    def u_names(self) -> tuple:
        return self.input_names[self.n_ref:]

    def columns(self, start: int, stop: int):
        """The system from inputs start:stop to every output, in the system's own form."""
        s = self.system
        if isinstance(s, DiscreteTf):
            return DiscreteTf(tuple(tuple(row[start:stop]) for row in s.elements), s.dt,
                              self.input_names[start:stop], self.output_names)
        # states of blocks of A that these inputs do not reach (another input's copy of the modes,
        # as fit_frf and DiscreteTf.to_state_space give) are left out: exactly, by the zero pattern
        from scipy.sparse.csgraph import connected_components

        _, label = connected_components((s.A != 0) | (s.A != 0).T, directed=False) if s.n_states else (0, [])
        reached = {g for g, row in zip(label, s.B[:, start:stop]) if np.any(row != 0)}
        keep = np.array([k for k, g in enumerate(label) if g in reached], dtype=int)
        return StateSpace(s.A[np.ix_(keep, keep)], s.B[keep, start:stop], s.C[:, keep], s.D[:, start:stop], s.dt,
                          s.method, s.name)

    @property
    def p2hat(self):
        """The secondary path u -> a1 (what hardmount.design takes)."""
        return self.columns(self.n_ref, self.n_inputs)

    @property
    def p1(self):
        """The primary path a0 -> a1, or None for a file that holds P2hat alone."""
        return self.columns(0, self.n_ref) if self.n_ref else None

    def freqresp(self, freq_hz) -> np.ndarray:
        """(n_sens, n_inputs, n_freq) at ``freq_hz``."""
        return self.system.freqresp(freq_hz)

    def poles(self) -> np.ndarray:
        s = self.system
        if isinstance(s, DiscreteTf):
            return np.concatenate([np.ravel(p) for row in s.poles() for p in row] or [np.empty(0)])
        return s.poles()

    def __repr__(self) -> str:
        label = f" {self.name!r}" if self.name else ""
        kind = f"dt={self.dt:g}" if self.is_discrete else "continuous"
        return (f"Plant{label}({self.form}, {self.n_sens} outputs, {self.n_ref} reference + {self.n_act} actuator "
                f"inputs, {kind})")


# -- small checked conversions --------------------------------------------------------------
def _problem(value) -> str | None:
    from .model import _entry_problem

    return _entry_problem(value)


def _fail(where: str, msg: str):
    raise PlantError(f"{where}: {msg}" if where else msg)


def _real(where: str, key: str, value, what: str) -> np.ndarray:
    problem = _problem(value)
    if problem:
        _fail(where, f"{key} must be {what}, got {problem}; give real numbers")
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        _fail(where, f"{key} must be {what} (rows of equal length)")
    if not np.all(np.isfinite(arr)):
        _fail(where, f"{key} contains NaN or Inf; give finite numbers")
    return arr


def _scalar(where: str, key: str, value, *, integer: bool = False) -> float | int:
    what = "a whole number" if integer else "a number"
    arr = _real(where, key, value, what)
    if arr.size != 1:
        _fail(where, f"{key} must be {what}, got an array of shape {arr.shape}")
    x = float(arr.reshape(()))
    if integer:
        if x != int(x):
            _fail(where, f"{key} must be a whole number, got {x:g}")
        return int(x)
    return x


def _matrix(where: str, key: str, value) -> np.ndarray:
    arr = _real(where, key, value, "a matrix of real numbers")
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim != 2:
        _fail(where, f"{key} must be a 2-D matrix, got shape {arr.shape}")
    return arr


def _whole(where: str, key: str, value, lim: PlantLimits) -> np.ndarray:
    arr = _real(where, key, value, "whole numbers of samples")
    if np.any(arr != np.round(arr)) or np.any(arr < 0) or np.any(arr > lim.max_delay):
        _fail(where, f"{key} must be whole numbers of samples from 0 to {lim.max_delay}, got "
                     f"{np.array2string(arr.ravel()[:6], precision=4)}")
    return arr.astype(int)


def _text(where: str, key: str, value) -> str:
    if isinstance(value, str):
        return value
    arr = np.asarray(value)
    if arr.dtype.kind == "U" and arr.size <= 1:
        return str(arr.reshape(-1)[0]) if arr.size else ""
    _fail(where, f"{key} must be a string, got {arr.dtype} of shape {arr.shape}")


def _name_list(where: str, key: str, value) -> list:
    """Names from a list of strings, a string array, a MATLAB char matrix or cell array."""
    if isinstance(value, (list, tuple)):
        items = list(value)
    else:
        arr = np.asarray(value)
        if arr.dtype.kind == "U":
            items = [str(s).rstrip() for s in arr.reshape(-1)]
        elif arr.dtype == object:
            items = []
            for it in arr.reshape(-1):
                a = np.asarray(it)
                if a.dtype.kind != "U" or a.size > 1:
                    _fail(where, f"{key} must hold strings, got {a.dtype} of shape {a.shape}")
                items.append(str(a.reshape(-1)[0]).rstrip() if a.size else "")
        else:
            _fail(where, f"{key} must be a list of names (strings), got {arr.dtype} of shape {arr.shape}")
    for s in items:
        if not isinstance(s, str):
            _fail(where, f"{key} must be a list of names (strings), got {s!r:.40}")
    return items


def _check_names(where: str, key: str, names: list, n: int, default: list) -> tuple:
    if len(names) != n:
        _fail(where, f"{key} must have {n} names, one per {'input' if 'input' in key.lower() else 'output'}, "
                     f"got {len(names)}")
    names = [d if s == "" else s for s, d in zip(names, default)]  # MATLAB leaves unnamed channels ''
    for s in names:
        if s != s.strip() or len(s) > 256 or any(c in s for c in ",\"'\n\r") or not s.isprintable():
            _fail(where, f"{key}: {s!r:.40} is not a channel name; give 1 to 256 printable characters without "
                         "surrounding blanks, commas or quotes")
    dup = sorted({s for s in names if names.count(s) > 1})
    if dup:
        _fail(where, f"{key} names {dup[0]!r} twice; give each channel its own name")
    return tuple(names)


def default_input_names(n_ref: int, n_act: int) -> tuple:
    return tuple(f"a0_{k + 1}" for k in range(n_ref)) + tuple(f"u_{k + 1}" for k in range(n_act))


def default_output_names(n: int) -> tuple:
    return tuple(f"a1_{k + 1}" for k in range(n))


def _polys(where: str, key: str, value, lim: PlantLimits) -> list:
    """A q x p matrix of coefficient lists: a list (SISO) or rows of lists of lists (TOML),
    a 1-D or 3-D padded array (NPZ)."""
    shape_help = f"{key} must be one coefficient list (SISO) or q rows of p coefficient lists, e.g. [[[1.0, 0.5]]]"
    if isinstance(value, np.ndarray):
        arr = _real(where, key, value, "coefficient arrays")
        if arr.ndim == 1:
            rows = [[arr]]
        elif arr.ndim == 3:
            rows = [[arr[i, j] for j in range(arr.shape[1])] for i in range(arr.shape[0])]
        else:
            _fail(where, f"{key} must be a 1-D array (SISO) or a 3-D array (q, p, n_coefficients), got shape "
                         f"{arr.shape}")
    elif isinstance(value, (list, tuple)) and value and all(not isinstance(v, (list, tuple)) for v in value):
        rows = [[_real(where, key, value, "a list of coefficients")]]
    elif isinstance(value, (list, tuple)) and value and all(
            isinstance(r, (list, tuple)) and r and all(isinstance(c, (list, tuple, np.ndarray)) for c in r)
            for r in value):
        rows = [[_real(where, f"{key}[{i}][{j}]", c, "a list of coefficients") for j, c in enumerate(r)]
                for i, r in enumerate(value)]
    else:
        _fail(where, shape_help)
    for i, r in enumerate(rows):
        for j, c in enumerate(r):
            if c.ndim != 1 or c.size == 0:
                _fail(where, f"{key}[{i}][{j}] must be a non-empty list of numbers, got shape {c.shape}")
            if c.size > lim.max_coefficients:
                _fail(where, f"{key}[{i}][{j}] has {c.size} coefficients, more than the limit of "
                             f"{lim.max_coefficients}")
    return rows


def _complex3(where: str, key: str, value) -> np.ndarray:
    if isinstance(value, np.ndarray) and value.dtype.kind == "c":
        arr = np.asarray(value, dtype=complex)
        if not np.all(np.isfinite(arr)):
            _fail(where, f"{key} contains NaN or Inf; give finite numbers")
    else:
        arr = _real(where, key, value, "an array of numbers")
    if arr.ndim == 1:
        arr = arr[None, None, :]
    if arr.ndim != 3:
        _fail(where, f"{key} must have shape (q, p, n_freq) (or (n_freq,) for one input and output), got "
                     f"{arr.shape}")
    return arr


# -- reading each format into the keys of the first column ------------------------------------
def _from_toml(path: Path, where: str, lim: PlantLimits) -> dict:
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        _fail(where, f"not UTF-8 text ({exc})")
    except tomllib.TOMLDecodeError as exc:
        _fail(where, f"not valid TOML: {exc}")
    except RecursionError:
        _fail(where, "not valid TOML: nested too deeply")
    unknown = sorted(set(data) - _NAMES)
    if unknown:
        _fail(where, f"unknown key {unknown[0]!r}; a plant file's keys are {', '.join(sorted(_NAMES))} "
                     "(docs/plant-format.md)")
    return data


def _declared_bounds(where: str, declared: dict, lim: PlantLimits, known: set) -> None:
    from .model import _KIND_WORDS

    big = max(lim.max_states, lim.max_frequencies, lim.max_coefficients)
    for key, d in declared.items():
        got = "true/false entries" if d.mclass == "logical" or d.kind == "b" else (
            d.mclass or _KIND_WORDS.get(d.kind, f"dtype kind {d.kind!r}"))
        if key in _TEXT:
            if d.kind not in ("U", "O") or d.size > lim.max_channels * 256:
                _fail(where, f"{key} must be a string or a list of at most {lim.max_channels} names (a cell array "
                             f"of char or a char matrix in MAT files), got {got} of shape {d.shape}")
            continue
        if key in known and d.kind not in ("i", "u", "f", "c", "O") or d.mclass == "logical":
            _fail(where, f"{key} must hold numbers, got {got}")
        if any(s > big for s in d.shape) or d.size > 2**24:
            _fail(where, f"{key} declares shape {d.shape}, more than the limits allow (PlantLimits)")


def _from_npz(path: Path, where: str, lim: PlantLimits) -> dict:
    from ._files import npz_declared

    try:
        declared = npz_declared(path)
    except ValueError as exc:
        _fail(where, f"not an NPZ archive numpy.load can read without pickles: {exc}")
    unknown = sorted(set(declared) - _NAMES)
    if unknown:
        _fail(where, f"unknown key {unknown[0]!r}; a plant file's keys are {', '.join(sorted(_NAMES))} "
                     "(docs/plant-format.md)")
    for key, d in declared.items():
        if d.kind == "c":
            _fail(where, f"{key} holds complex numbers; an NPZ plant file stores H as H_real and H_imag")
    _declared_bounds(where, declared, lim, _NAMES)
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in declared}
    except Exception as exc:  # a corrupt member: zlib, EOF, ValueError
        _fail(where, f"cannot read the NPZ archive ({type(exc).__name__}: {exc})")


def _mat_polys(where: str, key: str, value, lim: PlantLimits) -> list:
    """MATLAB's num or den: a cell array q x p of row vectors, or one row vector (SISO)."""
    arr = np.asarray(value)
    if arr.dtype == object:
        rows = []
        for i in range(arr.shape[0]):
            row = []
            for j in range(arr.shape[1] if arr.ndim > 1 else 1):
                c = _real(where, f"{key}{{{i + 1},{j + 1}}}", arr[i, j] if arr.ndim > 1 else arr[i], "a row vector")
                if c.ndim > 2 or (c.ndim == 2 and min(c.shape) > 1):
                    _fail(where, f"{key}{{{i + 1},{j + 1}}} must be a row vector, got shape {c.shape}")
                row.append(c.reshape(-1))
            rows.append(row)
    else:
        c = _real(where, key, value, "a row vector or a cell array of row vectors")
        if c.ndim > 2 or (c.ndim == 2 and min(c.shape) > 1):
            _fail(where, f"{key} must be a row vector (SISO) or a cell array of row vectors, got shape {c.shape}")
        rows = [[c.reshape(-1)]]
    for i, r in enumerate(rows):
        for j, c in enumerate(r):
            if c.size == 0 or c.size > lim.max_coefficients:
                _fail(where, f"{key}{{{i + 1},{j + 1}}} must hold 1 to {lim.max_coefficients} coefficients, "
                             f"got {c.size}")
    return rows


def _from_mat(path: Path, where: str, lim: PlantLimits) -> dict:
    import scipy.io

    from ._files import mat_declared

    try:
        declared = mat_declared(path)
    except ValueError as exc:
        _fail(where, f"cannot read the MAT file: {exc}")
    known = {k: d for k, d in declared.items() if k in _MAT_NAMES}
    _declared_bounds(where, known, lim, _MAT_NAMES)
    try:
        data = {k: v for k, v in scipy.io.loadmat(path, variable_names=list(known)).items() if not k.startswith("__")}
    except Exception as exc:  # scipy raises several types for corrupt files
        _fail(where, f"cannot read the MAT file ({type(exc).__name__}: {exc})")
    out = {}
    by_mat = {k.mat: k.name for k in KEYS if k.mat and k.name}
    for k, v in data.items():
        if k in ("num", "den", "FrequencyUnit", "Frequency", "ResponseData"):
            continue
        out[by_mat[k]] = v
    if "Ts" in data and _scalar(where, "Ts", data["Ts"]) == -1:
        _fail(where, "Ts = -1 (MATLAB's unspecified sample time); give the sample time in seconds")
    if "num" in data or "den" in data:
        if "num" not in data or "den" not in data:
            _fail(where, f"{'den' if 'num' in data else 'num'} is missing; a transfer function needs num and den")
        num, den = _mat_polys(where, "num", data["num"], lim), _mat_polys(where, "den", data["den"], lim)
        if [len(r) for r in num] != [len(r) for r in den]:
            _fail(where, f"num is {len(num)} x {len(num[0])} and den {len(den)} x {len(den[0])}; give both q x p")
        b, a, extra = [], [], np.zeros((len(num), len(num[0])), dtype=int)
        for i, (nr, dr) in enumerate(zip(num, den)):
            b.append([])
            a.append([])
            for j, (n, d) in enumerate(zip(nr, dr)):
                n, d = np.trim_zeros(n, "f"), np.trim_zeros(d, "f")
                if d.size == 0:
                    _fail(where, f"den{{{i + 1},{j + 1}}} is zero; a denominator needs a nonzero coefficient")
                if n.size == 0:
                    n = np.zeros(1)
                elif n.size > d.size:
                    _fail(where, f"num{{{i + 1},{j + 1}}} has a higher degree in z than den{{{i + 1},{j + 1}}} "
                                 "(an improper, non-causal element); MATLAB's num and den are in descending "
                                 "powers of z")
                else:
                    extra[i, j] = d.size - n.size
                b[-1].append(n)
                a[-1].append(d)
        out["b"], out["a"] = b, a
        io = _whole(where, "IODelay", out.get("delay", 0), lim)
        out["delay"] = extra + io
    if "ResponseData" in data:
        out["H"] = _complex3(where, "ResponseData", data["ResponseData"])
    if "Frequency" in data:
        f = _real(where, "Frequency", data["Frequency"], "a vector of frequencies").reshape(-1)
        unit = _text(where, "FrequencyUnit", data["FrequencyUnit"]) if "FrequencyUnit" in data else "rad/s"
        units = {"rad/s": 1 / (2 * np.pi), "rad/TimeUnit": 1 / (2 * np.pi), "Hz": 1.0, "cycles/TimeUnit": 1.0}
        if unit not in units:
            _fail(where, f"FrequencyUnit {unit!r} is not known; give 'rad/s' or 'Hz'")
        out["freq_hz"] = f * units[unit]
    elif "FrequencyUnit" in data:
        _fail(where, "FrequencyUnit without Frequency; a measured response needs Frequency and ResponseData")
    return out


# -- the keys to a Plant ----------------------------------------------------------------------
_MAIN = {"tf": {"b", "a"}, "ss": {"A", "B", "C", "D"},
         "frf": {"freq_hz", "H_real", "H_imag", "H", "order", "zeros_at_one"}}
_DELAYS = ("delay", "input_delay", "output_delay")


def _form(where: str, data: dict) -> str:
    present = {f for f in FORMS if _MAIN[f] & set(data)}
    if len(present) > 1:
        one, two = sorted(present)[:2]
        _fail(where, f"it mixes the {one} and {two} forms ({', '.join(sorted(_MAIN[one] & set(data)))} and "
                     f"{', '.join(sorted(_MAIN[two] & set(data)))}); give one: transfer functions (b, a), a "
                     "state space (A, B, C, D) or a measured response (freq_hz, H_real, H_imag)")
    if not present:
        _fail(where, "no plant in it: give transfer functions (b and a; MAT: num and den), a state space (A, B, C, "
                     "D) or a measured response (freq_hz, H_real, H_imag; MAT: Frequency, ResponseData)")
    form = present.pop()
    if form != "tf":
        for k in _DELAYS:
            if k in data and np.any(_real(where, k, data[k], "whole numbers of samples") != 0):
                _fail(where, f"{k} is given for a {'state space' if form == 'ss' else 'measured response'}; "
                             "delays belong to transfer functions: give the plant as num/den with its delays "
                             "(MATLAB: tf(sys)), or with the delays in the response measured")
    return form


def _build(data: dict, where: str, lim: PlantLimits, default_name: str = "") -> Plant:
    """A Plant from the keys of the first column (KEYS), every check applied."""
    form = _form(where, data)
    name = _text(where, "name", data["name"]) if "name" in data else default_name
    if len(name) > 1024:
        _fail(where, "name must be at most 1024 characters")
    dt = _scalar(where, "dt", data["dt"]) if "dt" in data else None
    if dt is not None and dt < 0:
        _fail(where, f"dt must be the sample time in seconds (> 0; 0 for continuous time), got {dt:g}")
    frf = order = fit_error = None
    zeros = 0
    if form == "tf":
        if dt is None or dt == 0:
            _fail(where, "a transfer function in z^-1 needs its sample time: give dt (MAT: Ts) in seconds, > 0")
        B, A = _polys(where, "b", data["b"], lim), _polys(where, "a", data["a"], lim)
        q, p = len(B), len(B[0])
        if any(len(r) != p for r in B) or len(A) != q or any(len(r) != p for r in A):
            _fail(where, f"b and a must both be q x p matrices of coefficient lists, got rows of "
                         f"{[len(r) for r in B]} and {[len(r) for r in A]}")
        delay = _whole(where, "delay", data.get("delay", 0), lim)
        if delay.ndim == 0 or delay.size == 1:
            delay = np.full((q, p), int(delay.reshape(-1)[0]))
        if delay.shape != (q, p):
            _fail(where, f"delay must be one number or a {q} x {p} matrix, got shape {delay.shape}")
        for key, n, axis in (("input_delay", p, 0), ("output_delay", q, 1)):
            if key in data:
                v = _whole(where, key, data[key], lim).reshape(-1)
                if v.size != n:
                    _fail(where, f"{key} must have {n} entries, one per {key.split('_')[0]}, got {v.size}")
                delay = delay + (v[None, :] if axis == 0 else v[:, None])
        if np.any(delay > lim.max_delay):
            _fail(where, f"delays add up to {int(delay.max())} samples, more than the limit of {lim.max_delay}")
        if q > lim.max_channels or p > lim.max_channels:
            _fail(where, f"{q} outputs and {p} inputs; the limit is {lim.max_channels} each")
        for i in range(q):
            for j in range(p):
                if A[i][j][0] == 0:
                    _fail(where, f"a[{i}][{j}][0] must be nonzero (a causal denominator a0 + a1 z^-1 + ...), got "
                                 f"{A[i][j].tolist()[:6]}")
                el = _Element.make(B[i][j], A[i][j], int(delay[i, j]), f"[{i}][{j}]")
                bad = el.poles()[np.abs(el.poles()) >= 1]
                if bad.size:
                    _fail(where, f"element [{i}][{j}] is unstable (poles {', '.join(f'{z:.6g}' for z in bad[:4])} on "
                                 "or outside the unit circle); hardmount needs a stable plant: identify the loop "
                                 "closed with a stabilizing feedback")
        system = discrete_tf_matrix([list(r) for r in B], [list(r) for r in A], dt=dt, delay=delay)
    elif form == "ss":
        mats = {}
        for k in ("A", "B", "C", "D"):
            if k not in data:
                _fail(where, f"{k} is missing; a state space needs A, B, C and D")
            mats[k] = _matrix(where, k, data[k])
        n = mats["A"].shape[0]
        if mats["A"].shape != (n, n):
            _fail(where, f"A must be square, got shape {mats['A'].shape}")
        p, q = mats["B"].shape[1], mats["C"].shape[0]
        if n == 0:  # a static gain: B, C empty
            p, q = mats["D"].shape[1], mats["D"].shape[0]
        for k, want in (("B", (n, p)), ("C", (q, n)), ("D", (q, p))):
            if mats[k].shape != want and not (n == 0 and k in "BC"):
                _fail(where, f"{k} must have shape {want} (A is {n} x {n}, B has {p} columns, C {q} rows), got "
                             f"{mats[k].shape}")
        if n > lim.max_states or q > lim.max_channels or p > lim.max_channels:
            _fail(where, f"{n} states, {q} outputs, {p} inputs; the limits are {lim.max_states} states and "
                         f"{lim.max_channels} channels")
        dt = 0.0 if dt is None else dt
        system = StateSpace(mats["A"].reshape(n, n), mats["B"].reshape(n, p), mats["C"].reshape(q, n), mats["D"],
                            dt, "direct" if dt > 0 else None)
        _check_stable(where, system)
    else:
        f = _real(where, "freq_hz", data["freq_hz"], "a list of frequencies") if "freq_hz" in data else None
        if f is None:
            _fail(where, "freq_hz (MAT: Frequency) is missing; a measured response needs its frequencies")
        f = f.reshape(-1)
        if "H" in data:
            H = data["H"]
        else:
            for k in ("H_real", "H_imag"):
                if k not in data:
                    _fail(where, f"{k} is missing; a measured response needs H_real and H_imag (MAT: ResponseData)")
            re, im = _complex3(where, "H_real", data["H_real"]), _complex3(where, "H_imag", data["H_imag"])
            if re.shape != im.shape:
                _fail(where, f"H_real and H_imag must have the same shape, got {re.shape} and {im.shape}")
            H = re + 1j * im
        if f.size > lim.max_frequencies or f.size < 4:
            _fail(where, f"freq_hz has {f.size} frequencies; give 4 to {lim.max_frequencies}")
        if not (np.all(f > 0) and np.all(np.diff(f) > 0)):
            _fail(where, "freq_hz must be positive and strictly increasing (Hz; MAT: Frequency in FrequencyUnit)")
        if H.shape[2] != f.size:
            _fail(where, f"H must have one response per frequency: shape (q, p, {f.size}), got {H.shape}")
        q, p = H.shape[:2]
        if q > lim.max_channels or p > lim.max_channels:
            _fail(where, f"{q} outputs and {p} inputs; the limit is {lim.max_channels} each")
        dt = 0.0 if dt is None else dt
        if dt > 0 and f[-1] >= 0.5 / dt:
            _fail(where, f"freq_hz reaches {f[-1]:g} Hz, at or above the Nyquist frequency {0.5 / dt:g} Hz of dt = "
                         f"{dt:g} s; give frequencies below it, or dt = 0 for a continuous fit")
        if "order" in data:
            order = _scalar(where, "order", data["order"], integer=True)
            if not 1 <= order <= lim.max_order:
                _fail(where, f"order must be a whole number of poles from 1 to {lim.max_order}, got {order}")
        zeros = _scalar(where, "zeros_at_one", data["zeros_at_one"], integer=True) if "zeros_at_one" in data else 0
        if not 0 <= zeros <= 4:
            _fail(where, f"zeros_at_one must be a whole number from 0 to 4, got {zeros}")
        if zeros and dt == 0:
            _fail(where, "zeros_at_one needs a discrete fit (dt > 0): a continuous model times s^2 is not proper")
        frf = (f, H)
        system = None  # fitted below, with the inputs in their order
    if frf is None:
        p, q = system.n_inputs, system.n_outputs
    else:
        q, p = frf[1].shape[:2]
    n_ref, names_in, order_in = _inputs(where, data, p)
    if order_in is not None:
        system = None if system is None else _reorder(system, order_in)
        frf = None if frf is None else (frf[0], frf[1][:, order_in, :])
    if frf is not None:
        system, order, fit_error = _fit(where, frf[0], frf[1], order, dt, zeros, n_ref)
    names_out = _check_names(where, "output_names", _name_list(where, "output_names", data["output_names"]), q,
                             list(default_output_names(q))) if "output_names" in data else default_output_names(q)
    if isinstance(system, DiscreteTf):
        system = DiscreteTf(system.elements, system.dt, names_in, names_out)
    return Plant(system, n_ref, names_in, names_out, name, frf, order, fit_error, zeros)


def _inputs(where: str, data: dict, p: int):
    """(n_ref, input names with the reference first, the order of the given inputs that puts
    them there or None)."""
    if "n_ref" in data and "reference_inputs" in data:
        _fail(where, "both n_ref and reference_inputs given; give one")
    if "reference_inputs" in data:
        if "input_names" not in data:
            _fail(where, "reference_inputs names inputs, so input_names must name them all")
        names = list(_check_names(where, "input_names", _name_list(where, "input_names", data["input_names"]), p,
                                  list(default_input_names(0, p))))
        refs = _name_list(where, "reference_inputs", data["reference_inputs"])
        for r in refs:
            if r not in names:
                _fail(where, f"reference_inputs names {r!r}, which is not an input; the inputs are {', '.join(names)}")
        if len(set(refs)) != len(refs):
            _fail(where, "reference_inputs names an input twice; name each once")
        n_ref = len(refs)
        order = [names.index(r) for r in refs] + [k for k, s in enumerate(names) if s not in refs]
        names = [names[k] for k in order]
    else:
        order = None
        n_ref = _scalar(where, "n_ref", data["n_ref"], integer=True) if "n_ref" in data else 0
        default = list(default_input_names(min(max(n_ref, 0), p), p - min(max(n_ref, 0), p)))
        names = (list(_check_names(where, "input_names", _name_list(where, "input_names", data["input_names"]), p,
                                   default)) if "input_names" in data else default)
    if not 0 <= n_ref < p:
        _fail(where, f"n_ref = {n_ref} reference inputs of {p}: at least one input must be an actuator "
                     f"(0 <= n_ref <= {p - 1})")
    return n_ref, tuple(names), order


def _reorder(system, order: list):
    if isinstance(system, DiscreteTf):
        return DiscreteTf(tuple(tuple(row[k] for k in order) for row in system.elements), system.dt)
    return StateSpace(system.A, system.B[:, order], system.C, system.D[:, order], system.dt, system.method)


def _check_stable(where: str, system: StateSpace) -> None:
    p = system.poles()
    bad = p[np.abs(p) >= 1] if system.is_discrete else p[p.real >= 0]
    if bad.size:
        side = "on or outside the unit circle" if system.is_discrete else "in the closed right half-plane"
        _fail(where, f"the plant is unstable (poles {', '.join(f'{z:.6g}' for z in bad[:4])} {side}); hardmount "
                     "needs a stable plant: identify the loop closed with a stabilizing feedback")


def _fit(where: str, f: np.ndarray, H: np.ndarray, order, dt: float, zeros: int = 0, n_ref: int = 0):
    """fit_frf at ``order``, or the even order of 2..40 that best predicts the odd-numbered
    frequencies from a fit to the even-numbered ones (2 % better than a lower order to
    count; the search ends three orders after the best, or at a miss below 1e-9). With
    ``zeros`` > 0 the actuator columns (from ``n_ref`` on) are divided by (1 - z^-1)^zeros
    before the fit, and the model, transfer functions then, has them again exactly."""
    from .plant_forms import fit_frf

    kw = dict(dt=dt or None)
    factor = (1 - np.exp(-2j * np.pi * f * dt)) ** zeros if zeros else None
    Hf = H.copy()
    if factor is not None:
        Hf[:, n_ref:, :] = H[:, n_ref:, :] / factor
    try:
        if order is None:
            best = None
            top = min(40, (f.size // 2 - 1) // (1 + 1.0 / max(1, H.shape[0] * H.shape[1])))
            for k in range(2, int(top) + 1, 2):
                fit = fit_frf(f[::2], Hf[:, :, ::2], order=k, **kw)
                miss = _relative_miss(fit.sys.freqresp(f[1::2]), Hf[:, :, 1::2])
                if best is None or miss < best[0] * 0.98:
                    best = (miss, k)
                if best[0] < 1e-9 or k >= best[1] + 6:  # exact, or three orders without a gain
                    break
            if best is None:
                _fail(where, f"{f.size} frequencies are too few to fit a model; give at least 8 or an order")
            order = best[1]
        fit = fit_frf(f, Hf, order=order, **kw)
    except ValueError as exc:
        _fail(where, f"cannot fit the measured response: {exc}")
    _check_stable(where, fit.sys)
    if not zeros:
        return fit.sys, int(order), float(fit.error)
    tf = _with_zeros_at_one(fit.sys, zeros, n_ref)
    return tf, int(order), _relative_miss(tf.freqresp(f), H)


def _cleaned(c: np.ndarray) -> np.ndarray:
    """Coefficients from ss2tf with its rounding (1e-14 where a delay has exact zeros) set to 0:
    a leading 1e-14 would be a zero at 1e14."""
    return np.where(np.abs(c) <= 1e-10 * np.max(np.abs(c)), 0.0, c) if np.any(c) else c


def _with_zeros_at_one(sys: StateSpace, zeros: int, n_ref: int) -> DiscreteTf:
    """The fitted state space as transfer functions, the actuator columns times
    (1 - z^-1)^zeros exactly: each column from the block of states it reaches (fit_frf's
    realization keeps one copy of the poles per input)."""
    import scipy.signal
    from scipy.sparse.csgraph import connected_components

    q, p = sys.n_outputs, sys.n_inputs
    _, label = connected_components((sys.A != 0) | (sys.A != 0).T, directed=False)
    F = np.real(np.poly(np.ones(zeros)))
    B, A = [[None] * p for _ in range(q)], [[None] * p for _ in range(q)]
    for j in range(p):
        reach = {g for g, v in zip(label, sys.B[:, j]) if v != 0}
        idx = np.array([k for k, g in enumerate(label) if g in reach], dtype=int)
        if idx.size:
            num, den = scipy.signal.ss2tf(sys.A[np.ix_(idx, idx)], sys.B[idx, j:j + 1], sys.C[:, idx],
                                          sys.D[:, j:j + 1])
        else:
            num, den = sys.D[:, j:j + 1], np.ones(1)
        den = _cleaned(np.asarray(den, dtype=float))
        for i in range(q):
            b = _cleaned(np.asarray(num[i], dtype=float))  # descending powers of z, as long as den: z^-1 too
            B[i][j] = list(np.convolve(b, F) if j >= n_ref else b)
            A[i][j] = list(den)
    return discrete_tf_matrix(B, A, dt=sys.dt)


def _relative_miss(got, want) -> float:
    w = 1 / np.maximum(np.abs(want).max(axis=(0, 1)), 1e-300)
    return float(np.sqrt(np.sum(np.abs(w * (got - want)) ** 2) / np.sum(np.abs(w * want) ** 2)))


# -- public entry points ------------------------------------------------------------------------
def plant_design(plant: Plant, *, fs: float | None = None, fs_from: str = "--fs", **kw):
    """hardmount.design for the P2hat of ``plant``: at 1/dt for a discrete plant (``fs``, where
    given, must agree; ``fs_from`` says where it came from), at ``fs`` (default 6400 Hz) for
    a continuous one; the reference channels are the plant's a0 inputs, and its P1 the
    ``disturbance`` the basis is picked for (P2hat alone: one reference per sensor, the
    basis from P2hat). Keywords go to hardmount.design (None: its default)."""
    from .selftuning.entry import design

    if plant.is_discrete:
        if fs is not None and abs(fs * plant.dt - 1.0) > 1e-9:
            raise ValueError(f"{fs_from} {fs:g} Hz disagrees with the plant file's sample time dt = {plant.dt:g} s "
                             f"({1 / plant.dt:g} Hz): the plant runs at its own rate")
        fs = 1.0 / plant.dt
    kw = {k: v for k, v in kw.items() if v is not None}
    if plant.n_ref and "disturbance" not in kw:
        kw["disturbance"] = plant.p1
    return design(plant.p2hat, fs=fs or 6400.0, n_ref=plant.n_ref or None, **kw)


def make_plant(system, *, n_ref: int = 0, input_names=None, output_names=None, name: str = "") -> Plant:
    """A checked Plant from ``system`` (a DiscreteTf, or any system hardmount.as_state_space
    takes), the first ``n_ref`` inputs the reference a0: the checks a plant file gets."""
    if isinstance(system, Plant):
        return system
    data = _keys_of(system)
    data["n_ref"] = n_ref
    names_in = input_names if input_names is not None else getattr(system, "input_names", None)
    names_out = output_names if output_names is not None else getattr(system, "output_names", None)
    if names_in is not None:
        data["input_names"] = list(names_in)
    if names_out is not None:
        data["output_names"] = list(names_out)
    if name:
        data["name"] = name
    return _build(data, "", DEFAULT_LIMITS)


def _keys_of(system) -> dict:
    if isinstance(system, DiscreteTf):
        els = system.elements
        return {"dt": system.dt, "b": [[e.b.tolist() for e in row] for row in els],
                "a": [[e.a.tolist() for e in row] for row in els], "delay": system.delay.tolist()}
    s = as_state_space(system)
    return {"dt": s.dt, "A": s.A, "B": s.B, "C": s.C, "D": s.D}


def load_plant(path: str | os.PathLike, *, limits: PlantLimits | None = None) -> Plant:
    """Read a plant file (.toml, .npz or .mat; docs/plant-format.md), checked in full;
    ``limits`` (default ``PlantLimits()``) bounds it, from the headers before the arrays
    are read. Every problem raises PlantError, one line."""
    from ._files import check_regular_file

    path = Path(path)
    ext = path.suffix.lower()
    lim = DEFAULT_LIMITS if limits is None else limits
    where = f"plant file {_show(path)}"
    if ext not in _EXTENSIONS:
        raise PlantError(f"{where}: unknown plant file type {ext or '(none)'!r}: use .toml, .npz or .mat")
    try:
        check_regular_file(path, "plant file", lim.max_toml_bytes if ext == ".toml" else lim.max_file_bytes)
    except (FileNotFoundError, ValueError) as exc:
        raise PlantError(str(exc)) from None
    reader = {".toml": _from_toml, ".npz": _from_npz, ".mat": _from_mat}[ext]
    data = reader(path, where, lim)
    try:
        return _build(data, where, lim, default_name=path.stem)
    except PlantError:
        raise
    except (ValueError, TypeError, np.linalg.LinAlgError) as exc:  # a check of discrete_tf_matrix or StateSpace
        raise PlantError(f"{where}: {' '.join(str(exc).split())}") from None


def _show(path: Path) -> str:
    text = str(path)
    return repr(text if len(text) <= 160 else text[:80] + "..." + text[-60:])


def save_plant(path: str | os.PathLike, plant, *, n_ref: int = 0, input_names=None, output_names=None,
               name: str = "") -> Path:
    """Write ``plant`` (a Plant, a DiscreteTf or any system hardmount.as_state_space takes,
    the first ``n_ref`` inputs the reference) to .toml, .npz or .mat, chosen by the
    extension, in the keys of ``KEYS``; hardmount.load_plant reads it back exactly."""
    plant = plant if isinstance(plant, Plant) else make_plant(plant, n_ref=n_ref, input_names=input_names,
                                                            output_names=output_names, name=name)
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in _EXTENSIONS:
        raise PlantError(f"unknown plant file type {ext or '(none)'!r} for {path}: use .toml, .npz or .mat")
    data = {"name": plant.name, "dt": plant.dt, "n_ref": plant.n_ref, "input_names": list(plant.input_names),
            "output_names": list(plant.output_names)}
    if plant.form == "frf":
        f, H = plant.frf
        data.update(freq_hz=f, H_real=H.real, H_imag=H.imag, order=plant.order, zeros_at_one=plant.zeros_at_one)
    else:
        data.update({k: v for k, v in _keys_of(plant.system).items() if k != "dt"})
    if ext == ".toml":
        text = _toml(data)
    elif ext == ".npz":
        import io

        buf = io.BytesIO()
        np.savez(buf, **_npz(data))
        text = buf.getvalue()
    else:
        import io

        import scipy.io

        buf = io.BytesIO()
        scipy.io.savemat(buf, _mat(data))
        text = buf.getvalue()
    from .export import atomic_write

    return atomic_write(path, text.encode("utf-8") if isinstance(text, str) else text)


def _toml(data: dict) -> str:
    import tomli_w

    def num(x) -> str:
        return repr(float(x)) if not isinstance(x, (int, np.integer)) else str(int(x))

    def nested(v) -> str:
        if isinstance(v, (list, tuple, np.ndarray)):
            return "[" + ", ".join(nested(x) for x in v) + "]"
        return num(v)

    head = {k: data[k] for k in ("name", "dt", "n_ref", "input_names", "output_names") if k in data}
    head["dt"] = float(head["dt"])
    lines = [tomli_w.dumps(head)]
    for k, v in data.items():
        if k in head:
            continue
        if k in ("order", "zeros_at_one"):
            lines.append(f"{k} = {int(v)}\n")
        elif k == "delay":
            lines.append(f"delay = {nested(np.asarray(v, dtype=int).tolist())}\n")
        elif k in ("b", "a"):
            rows = ",\n".join("  [" + ", ".join(nested(c) for c in r) + "]" for r in v)
            lines.append(f"{k} = [\n{rows},\n]\n")
        else:
            arr = np.asarray(v, dtype=float)
            if arr.ndim == 2:
                rows = ",\n".join("  " + nested(r) for r in arr)
                lines.append(f"{k} = [\n{rows},\n]\n" if arr.shape[0] else f"{k} = []\n")
            else:
                lines.append(f"{k} = {nested(arr.tolist())}\n")
    return "\n".join(lines)


def _padded(polys: list) -> np.ndarray:
    q, p = len(polys), len(polys[0])
    n = max(len(c) for r in polys for c in r)
    out = np.zeros((q, p, n))
    for i, r in enumerate(polys):
        for j, c in enumerate(r):
            out[i, j, :len(c)] = c
    return out


def _npz(data: dict) -> dict:
    out = {"name": np.str_(data["name"]), "dt": np.float64(data["dt"]), "n_ref": np.int64(data["n_ref"]),
           "input_names": np.array(data["input_names"], dtype=str),
           "output_names": np.array(data["output_names"], dtype=str)}
    for k, v in data.items():
        if k in out:
            continue
        if k in ("b", "a"):
            out[k] = _padded(v)
        elif k in ("delay", "order", "zeros_at_one"):
            out[k] = np.asarray(v, dtype=np.int64)
        else:
            out[k] = np.asarray(v, dtype=float)
    return out


def _cell(items) -> np.ndarray:
    c = np.empty((len(items), 1), dtype=object)
    for k, s in enumerate(items):
        c[k, 0] = s
    return c


def _mat(data: dict) -> dict:
    """MATLAB's names and conventions: num and den of equal length (descending powers of z
    and ascending powers of z^-1 alike), names as cell columns, Frequency in Hz."""
    out = {"name": data["name"], "Ts": float(data["dt"]), "n_ref": float(data["n_ref"]),
           "InputName": _cell(data["input_names"]), "OutputName": _cell(data["output_names"])}
    if "b" in data:
        q, p = len(data["b"]), len(data["b"][0])
        num, den = np.empty((q, p), dtype=object), np.empty((q, p), dtype=object)
        for i in range(q):
            for j in range(p):
                b, a = np.asarray(data["b"][i][j], float), np.asarray(data["a"][i][j], float)
                n = max(b.size, a.size)
                num[i, j], den[i, j] = np.r_[b, np.zeros(n - b.size)], np.r_[a, np.zeros(n - a.size)]
        out.update(num=num, den=den, IODelay=np.asarray(data["delay"], dtype=float))
    elif "A" in data:
        out.update({k: np.asarray(data[k], dtype=float) for k in "ABCD"})
    else:
        out.update(Frequency=np.asarray(data["freq_hz"], dtype=float)[:, None], FrequencyUnit="Hz",
                   ResponseData=np.asarray(data["H_real"]) + 1j * np.asarray(data["H_imag"]),
                   order=float(data["order"]), zeros_at_one=float(data["zeros_at_one"]))
    return out
