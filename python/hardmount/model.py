"""Linear second-order MIMO mechanical models of hard-mounted isolators, eq. (1) and (3).

    M q'' + D q' + K q = [D0 x0' + K0 x0 + B u; 0],   x1 = R1 q1

q holds ``n_platform`` platform coordinates x1 first, then any internal
coordinates (the paper's leaf-spring deformations). Floor motion x0 and actuator
forces u act on x1 only.

The coordinates are named: ``platform_axes`` (one name per platform coordinate, the
sensor channels a1 and the actuator-side coordinates x1) and ``floor_axes`` (one per floor
coordinate x0), given in the file or derived (``x1_1, x1_2, ...`` and ``x0_1, ...``; the floor
takes the platform's names when it has as many coordinates and only one side is named).

Model files are bounded (``ModelLimits``: 256 degrees of freedom, 64 platform, floor and
actuator channels, 64 MiB, TOML 8 MiB) and checked from their headers before any matrix is
read (a .mat file's element sizes against its bytes as well). Matrices must hold real
numbers: booleans, strings, complex, masked, structured and empty arrays are refused, not
converted. A key the loader does not know is refused with the nearest known one (a
misspelt ``K0`` is not left out silently).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "MechanicalModel",
    "ModelError",
    "ModelLimits",
    "stewart_flexible",
    "stewart_rigid",
    "load_model",
]

MATRIX_NAMES = ("M", "D", "K", "D0", "K0", "B", "R1")
AXIS_KEYS = ("platform_axes", "floor_axes")
_MAX_AXIS_NAME = 32
# Names accepted on load: the paper writes Mf (flexible) and Mr (rigid).
_ALIASES = {"M": ("M", "Mf", "Mr"), "D": ("D", "Df", "Dr"), "K": ("K", "Kf", "Kr")}


class ModelError(ValueError):
    """A mechanical model or model file is invalid; the message says which matrix and why."""


@dataclass(frozen=True)
class ModelLimits:
    """What ``load_model`` accepts, checked before the matrices are read."""

    max_dof: int = 256
    max_channels: int = 64            # platform coordinates, floor inputs, actuators
    max_file_bytes: int = 64 * 2**20  # also what a .mat file's compressed variables unpack to
    # The largest model the other limits allow, as save writes it (256 DOF, 17 digits a
    # number), is 4.5 MiB of TOML; tomllib parses some 1 MiB/s on a busy core, so a file of
    # the limit is refused or read within seconds (parsed TOML takes some 30 bytes a number).
    max_toml_bytes: int = 8 * 2**20


DEFAULT_LIMITS = ModelLimits()

_KIND_WORDS = {"b": "true/false entries", "c": "complex entries", "U": "strings", "S": "strings",
               "O": "objects", "V": "structured records", "M": "dates", "m": "time spans"}


def _entry_problem(value) -> str | None:
    """What is not a real number in ``value`` (a scalar, a list of rows or an array), or None."""
    if isinstance(value, np.ma.MaskedArray):
        return "a masked array (the mask would be ignored)"
    if isinstance(value, np.ndarray):
        return None if value.dtype.kind in "iuf" else _KIND_WORDS.get(value.dtype.kind, f"dtype {value.dtype}")
    if isinstance(value, (list, tuple)):
        for v in value:
            problem = _entry_problem(v)
            if problem:
                return problem
        return None
    if isinstance(value, (bool, np.bool_)):
        return "true/false entries"
    if isinstance(value, (int, float, np.integer, np.floating)):
        return None
    if isinstance(value, (complex, np.complexfloating)):
        return "complex entries"
    if isinstance(value, (str, bytes)):
        return "strings"
    return f"entries of type {type(value).__name__}"


def _matrix(name: str, value) -> np.ndarray:
    problem = _entry_problem(value)
    if problem:
        raise ModelError(f"{name} must be a numeric matrix, got {problem}; give real numbers")
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{name} must be a numeric matrix (rows of equal length): {exc}") from None
    if arr.ndim != 2:
        raise ModelError(f"{name} must be a 2-D matrix, got shape {arr.shape}")
    if arr.size == 0:
        raise ModelError(f"{name} is empty (shape {arr.shape}); a model has at least one coordinate, floor input "
                         "and actuator")
    if not np.all(np.isfinite(arr)):
        raise ModelError(f"{name} contains NaN or Inf")
    return arr


def _axis_names(key: str, value, n: int, where: str = "") -> tuple[str, ...]:
    """``value`` as ``n`` unique axis names (short words without blanks, commas or quotes)."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind != "U" or value.ndim > 1:
            raise ModelError(f"{key}{where} must be a list of {n} names (strings), got an array of "
                             f"{_KIND_WORDS.get(value.dtype.kind, value.dtype)} with shape {value.shape}")
        value = [str(v).rstrip() for v in np.atleast_1d(value)]  # MAT pads char rows with blanks
    if isinstance(value, str) or not isinstance(value, (list, tuple)):
        raise ModelError(f"{key}{where} must be a list of {n} names such as [\"z\", \"Rx\"], got {value!r:.60}")
    names = tuple(value)
    if len(names) != n:
        raise ModelError(f"{key}{where} must name {n} coordinates (one per {'row of B' if key == 'platform_axes' else 'column of D0'}), "
                         f"got {len(names)}")
    for v in names:
        if not isinstance(v, str) or not v or len(v) > _MAX_AXIS_NAME or any(c in v for c in " \t\r\n,'\"") \
                or not v.isprintable():
            raise ModelError(f"{key}{where}: {v!r:.40} is not an axis name; give a word of 1 to {_MAX_AXIS_NAME} "
                             "characters without blanks, commas or quotes, e.g. \"Rx\"")
    dup = sorted({v for v in names if names.count(v) > 1})
    if dup:
        raise ModelError(f"{key}{where} names {dup[0]!r} twice; give each coordinate its own name")
    return names


def _check_symmetric(name: str, X: np.ndarray) -> None:
    if X.shape[0] != X.shape[1]:
        raise ModelError(f"{name} must be square, got shape {X.shape}")
    scale = max(np.max(np.abs(X)), np.finfo(float).tiny)
    asym = np.max(np.abs(X - X.T)) / scale
    if asym > 1e-9:
        i, j = np.unravel_index(np.argmax(np.abs(X - X.T)), X.shape)
        raise ModelError(
            f"{name} must be symmetric: {name}[{i},{j}] = {X[i, j]:g} but {name}[{j},{i}] = {X[j, i]:g}"
        )


def _check_definite(name: str, X: np.ndarray, strict: bool) -> None:
    eig = np.linalg.eigvalsh(X)
    tol = 1e-12 * max(np.max(np.abs(eig)), np.finfo(float).tiny)
    if strict and eig[0] <= tol:
        raise ModelError(f"{name} must be positive definite; its smallest eigenvalue is {eig[0]:.6g}")
    if not strict and eig[0] < -tol:
        raise ModelError(f"{name} must be positive semi-definite; its smallest eigenvalue is {eig[0]:.6g}")


def _check_invertible(name: str, X: np.ndarray, role: str) -> None:
    if X.shape[0] != X.shape[1]:
        raise ModelError(f"{name} must be square ({role}), got shape {X.shape}")
    cond = np.linalg.cond(X)
    if not np.isfinite(cond) or cond > 1e12:
        raise ModelError(f"{name} must be invertible ({role}); its condition number is {cond:.3g}")


@dataclass(frozen=True, eq=False)
class MechanicalModel:
    """M, D, K (n_dof x n_dof); D0, K0 (n_platform x n_floor); B, R1 (n_platform x n_platform).

    Validated when built: symmetric M (positive definite), D and K (positive
    semi-definite), invertible B (needed by the Wiener feedforward, eq. (13))
    and invertible R1. Nothing half-built escapes: a bad matrix raises ModelError.
    ``platform_axes`` and ``floor_axes`` name the coordinates (module docstring); left
    out, they are derived.
    """

    M: np.ndarray
    D: np.ndarray
    K: np.ndarray
    D0: np.ndarray
    K0: np.ndarray
    B: np.ndarray
    R1: np.ndarray | None = None
    name: str = field(default="", compare=False)
    platform_axes: tuple | None = field(default=None, compare=False)
    floor_axes: tuple | None = field(default=None, compare=False)

    def __post_init__(self):
        mats = {k: _matrix(k, getattr(self, k)) for k in ("M", "D", "K", "D0", "K0", "B")}
        n_p = mats["B"].shape[0]
        R1 = np.eye(n_p) if self.R1 is None else self.R1
        mats["R1"] = _matrix("R1", R1)
        n = mats["M"].shape[0]
        for k in ("M", "D", "K"):
            _check_symmetric(k, mats[k])
            if mats[k].shape != (n, n):
                raise ModelError(f"{k} must have shape ({n}, {n}) like M, got {mats[k].shape}")
        if n_p > n:
            raise ModelError(f"B has {n_p} rows (platform coordinates) but M has only {n} degrees of freedom")
        _check_definite("M", mats["M"], strict=True)
        _check_definite("D", mats["D"], strict=False)
        _check_definite("K", mats["K"], strict=False)
        for k in ("D0", "K0"):
            if mats[k].shape[0] != n_p:
                raise ModelError(
                    f"{k} must have {n_p} rows (one per platform coordinate, like B), got shape {mats[k].shape}"
                )
        if mats["D0"].shape != mats["K0"].shape:
            raise ModelError(f"D0 and K0 must have the same shape, got {mats['D0'].shape} and {mats['K0'].shape}")
        _check_invertible("B", mats["B"], "one actuator per platform coordinate")
        if mats["R1"].shape != (n_p, n_p):
            raise ModelError(f"R1 must have shape ({n_p}, {n_p}), got {mats['R1'].shape}")
        _check_invertible("R1", mats["R1"], "sensor coordinates must determine x1")
        for k, v in mats.items():
            v.setflags(write=False)
            object.__setattr__(self, k, v)
        n_f = mats["D0"].shape[1]
        given = {k: getattr(self, k) for k in AXIS_KEYS}
        p_axes = (_axis_names("platform_axes", given["platform_axes"], n_p)
                  if given["platform_axes"] is not None else None)
        f_axes = _axis_names("floor_axes", given["floor_axes"], n_f) if given["floor_axes"] is not None else None
        if p_axes is None:
            p_axes = f_axes if f_axes is not None and n_f == n_p else tuple(f"x1_{k + 1}" for k in range(n_p))
        if f_axes is None:
            f_axes = p_axes if n_f == n_p else tuple(f"x0_{k + 1}" for k in range(n_f))
        object.__setattr__(self, "platform_axes", p_axes)
        object.__setattr__(self, "floor_axes", f_axes)

    # -- sizes -----------------------------------------------------------------
    @property
    def n_dof(self) -> int:
        return self.M.shape[0]

    @property
    def n_platform(self) -> int:
        return self.B.shape[0]

    @property
    def n_internal(self) -> int:
        return self.n_dof - self.n_platform

    @property
    def n_floor(self) -> int:
        return self.D0.shape[1]

    @property
    def n_actuators(self) -> int:
        return self.B.shape[1]

    def __repr__(self) -> str:
        label = f" {self.name!r}" if self.name else ""
        return (
            f"MechanicalModel{label}(n_dof={self.n_dof}, n_platform={self.n_platform}, "
            f"n_floor={self.n_floor}, n_actuators={self.n_actuators})"
        )

    # -- derived ---------------------------------------------------------------
    def rigid(self, name: str | None = None) -> "MechanicalModel":
        """The rigid-body version, eq. (1): internal coordinates clamped (top-left blocks)."""
        p = self.n_platform
        return MechanicalModel(
            self.M[:p, :p], self.D[:p, :p], self.K[:p, :p], self.D0, self.K0, self.B, self.R1,
            name=name if name is not None else f"{self.name} (rigid)",
            platform_axes=self.platform_axes, floor_axes=self.floor_axes,
        )

    def natural_frequencies_hz(self) -> np.ndarray:
        """Undamped natural frequencies (Hz), ascending: sqrt(eig(K, M)) / 2 pi."""
        import scipy.linalg

        lam = scipy.linalg.eigh(self.K, self.M, eigvals_only=True)
        return np.sqrt(np.clip(lam, 0, None)) / (2 * np.pi)

    def with_matrices(self, **changes) -> "MechanicalModel":
        """A copy with some matrices replaced (validated again)."""
        kw = {k: getattr(self, k) for k in MATRIX_NAMES + AXIS_KEYS}
        kw.update(changes)
        return MechanicalModel(**kw, name=self.name)

    def axis_index(self, side: str, names) -> list[int]:
        """Indices of the named ``side`` ("platform" or "floor") coordinates; an unknown name
        is a one-line ModelError that lists the axes the model has."""
        if side not in ("platform", "floor"):
            raise ModelError(f"side must be 'platform' or 'floor', got {side!r}")
        axes = self.platform_axes if side == "platform" else self.floor_axes
        out = []
        for a in names:
            if a not in axes:
                label = f" {self.name!r}" if self.name else ""
                raise ModelError(f"model{label} has no {side} axis {a!r}; its {side} axes are {', '.join(axes)}")
            out.append(axes.index(a))
        if len(set(out)) != len(out):
            raise ModelError(f"{side} axes {', '.join(names)}: an axis is named twice; name each once")
        return out

    # -- files -----------------------------------------------------------------
    def to_dict(self) -> dict:
        """The matrices by key (the axis names are ``platform_axes`` and ``floor_axes``)."""
        return {k: np.array(getattr(self, k)) for k in MATRIX_NAMES}

    def save(self, path: str | os.PathLike) -> Path:
        """Write to .toml, .npz or .mat (chosen by the extension), whole or not at all
        (hardmount._files.write_atomic: a crash leaves the old file or the new one)."""
        import io

        from ._files import write_atomic

        path = Path(path)
        ext = path.suffix.lower()
        data = self.to_dict()
        axes = {k: np.array(getattr(self, k)) for k in AXIS_KEYS}
        buf = io.BytesIO()
        if ext == ".toml":
            buf.write(self._toml(data).encode("utf-8"))
        elif ext == ".npz":
            np.savez(buf, name=np.array(self.name), **data, **axes)
        elif ext == ".mat":
            import scipy.io

            scipy.io.savemat(buf, {"name": self.name, **data, **axes})
        else:
            raise ModelError(f"unknown model file type {ext!r}: use .toml, .npz or .mat")
        return write_atomic(path, buf.getvalue())

    def _toml(self, data: dict) -> str:
        """TOML text: one array per matrix row, numbers in repr form (a reload is exact)."""
        import tomli_w

        parts = [tomli_w.dumps({"name": self.name})] if self.name else []
        parts.append(tomli_w.dumps({k: list(getattr(self, k)) for k in AXIS_KEYS}))
        for k, v in data.items():
            rows = ",\n".join("  [" + ", ".join(repr(float(x)) for x in row) + "]" for row in v)
            parts.append(f"# {v.shape[0]}x{v.shape[1]}\n{k} = [\n{rows},\n]\n")
        return "\n".join(parts)

    @classmethod
    def from_dict(cls, data: dict, name: str = "", source: str = "") -> "MechanicalModel":
        where = f" in {source}" if source else ""
        kw = {}
        for key in MATRIX_NAMES:
            names = _ALIASES.get(key, (key,))
            found = [n for n in names if n in data]
            if len(found) > 1:
                raise ModelError(f"both {found[0]} and {found[1]} given{where}: give one")
            if not found:
                if key == "R1":
                    continue
                raise ModelError(f"matrix {key} (or {' / '.join(names[1:])}) is missing{where}" if len(names) > 1
                                 else f"matrix {key} is missing{where}")
            kw[key] = _matrix(found[0] + where, data[found[0]])
        model = cls(**kw, name=name)  # the matrices first: their shapes say how many names
        axes = {k: _axis_names(k, data[k], getattr(model, "n_platform" if k == "platform_axes" else "n_floor"),
                               where) for k in AXIS_KEYS if k in data}
        return model.with_matrices(**axes) if axes else model


_LOAD_NAMES = {n for key in MATRIX_NAMES for n in _ALIASES.get(key, (key,))}
_TEXT_KEYS = {"name", *AXIS_KEYS}


def _known_keys_words() -> str:
    return ", ".join(" / ".join(_ALIASES.get(k, (k,))) for k in MATRIX_NAMES) + ", name, " + ", ".join(AXIS_KEYS)


def _check_keys(where: str, keys) -> None:
    """Every key is one the loader reads: an unknown one is a misspelling or a wrong file,
    refused with the nearest known key the file does not give already (``KO`` beside ``K``
    is a misspelt ``K0``)."""
    import difflib

    keys = list(keys)
    given = {k for k in keys if k in _LOAD_NAMES or k in _TEXT_KEYS}
    taken = {n for names in (_ALIASES.get(k, (k,)) for k in MATRIX_NAMES) if given & set(names) for n in names}
    free = sorted((_LOAD_NAMES | _TEXT_KEYS) - taken - given)
    for key in keys:
        if key in given:
            continue
        near = difflib.get_close_matches(str(key), free, n=1, cutoff=0.5)
        hint = f"did you mean {near[0]!r}? " if near else ""
        raise ModelError(f"{where} has an unknown key {str(key)[:40]!r}; {hint}the keys are {_known_keys_words()}")


def _check_declared(where: str, declared: dict, lim: ModelLimits) -> None:
    """Shapes and types of a .npz or .mat model from its headers, before anything is read."""
    _check_keys(where, declared)
    for key, d in declared.items():
        if key == "name":
            if d.kind != "U" or d.size > 1 or d.itemsize > 4 * 1024:
                raise ModelError(f"name in {where} must be one string of at most 1024 characters")
            continue
        if key in AXIS_KEYS:
            if d.kind != "U" or len(d.shape) > 2 or d.size > lim.max_channels * _MAX_AXIS_NAME \
                    or d.itemsize > 4 * _MAX_AXIS_NAME:
                raise ModelError(f"{key} in {where} must be a list of at most {lim.max_channels} names of at most "
                                 f"{_MAX_AXIS_NAME} characters")
            continue
        if not d.kind or d.kind not in "iuf":
            got = "true/false entries" if d.mclass == "logical" else (
                d.mclass or _KIND_WORDS.get(d.kind, f"dtype kind {d.kind!r}"))
            raise ModelError(f"{key} in {where} must be a numeric matrix, got {got}; give real numbers")
        if len(d.shape) != 2:
            raise ModelError(f"{key} in {where} must be a 2-D matrix, got shape {d.shape}")
    for key, d in declared.items():
        if key in _LOAD_NAMES and any(s > lim.max_dof for s in d.shape):
            raise ModelError(f"{key} in {where} declares shape {d.shape}; the limit is {lim.max_dof} "
                             f"per dimension (ModelLimits.max_dof)")


def _check_toml_sizes(where: str, data: dict, lim: ModelLimits) -> None:
    for key, v in data.items():
        if isinstance(v, list) and (len(v) > lim.max_dof
                                    or any(isinstance(r, list) and len(r) > lim.max_dof for r in v)):
            raise ModelError(f"{key} in {where} has more than {lim.max_dof} rows or columns "
                             "(ModelLimits.max_dof)")


def load_model(path: str | os.PathLike, *, limits: ModelLimits | None = None) -> MechanicalModel:
    """Load a model from .toml, .npz or .mat; keys M/Mf/Mr, D/Df/Dr, K/Kf/Kr, D0, K0, B, R1.

    ``limits`` (default ``ModelLimits()``) bounds the file and the matrix sizes; they are
    checked from the file's headers before the matrices are read.
    """
    from ._files import check_regular_file, mat_declared, npz_declared

    path = Path(path)
    ext = path.suffix.lower()
    lim = DEFAULT_LIMITS if limits is None else limits
    if ext not in (".toml", ".npz", ".mat"):
        raise ModelError(f"unknown model file type {ext!r}: use .toml, .npz or .mat")
    try:
        check_regular_file(path, "model file", lim.max_toml_bytes if ext == ".toml" else lim.max_file_bytes)
    except (FileNotFoundError, ValueError) as exc:
        raise ModelError(str(exc)) from None
    try:
        if ext == ".toml":
            data = tomllib.loads(path.read_text(encoding="utf-8"))
            _check_keys(path.name, data)
            _check_toml_sizes(path.name, data, lim)
        elif ext == ".npz":
            try:
                declared = npz_declared(path)
            except ValueError as exc:
                raise ModelError(f"model file {str(path)!r} is not an NPZ archive numpy.load can read "
                                 f"without pickles: {exc}") from None
            _check_declared(path.name, declared, lim)
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in declared if k in _LOAD_NAMES or k in _TEXT_KEYS}
        else:
            import scipy.io

            try:
                declared = mat_declared(path, max_unpacked=lim.max_file_bytes)
            except ValueError as exc:
                raise ModelError(f"cannot read model file {str(path)!r}: {exc}") from None
            _check_declared(path.name, declared, lim)
            data = {k: v for k, v in scipy.io.loadmat(path).items() if not k.startswith("__")}
    except ModelError:
        raise
    except Exception as exc:  # parse errors of three formats; re-raised with the file name
        raise ModelError(f"cannot read model file {str(path)!r}: {exc}") from None
    name = data.pop("name", path.stem)
    if not isinstance(name, str):  # .npz and .mat store strings as arrays; "" as an empty one
        arr = np.asarray(name)
        if arr.dtype.kind != "U" or arr.size > 1:
            raise ModelError(f"name in {path.name} must be a string, got {arr.dtype} of shape {arr.shape}")
        name = str(arr.squeeze()) if arr.size else ""
    model = MechanicalModel.from_dict(data, name=name, source=path.name)
    n = max(model.n_platform, model.n_floor, model.n_actuators)
    if n > lim.max_channels:
        raise ModelError(f"{path.name} has {n} platform coordinates, floor inputs or actuators; the limit is "
                         f"{lim.max_channels} (ModelLimits.max_channels)")
    return model


def stewart_flexible() -> MechanicalModel:
    """The paper's 12-DOF flexible Stewart platform (Appendix E)."""
    text = resources.files("hardmount").joinpath("data/appendix_e.toml").read_text()
    data = tomllib.loads(text)
    return MechanicalModel.from_dict(data, name="Stewart platform, flexible (Appendix E)")


def stewart_rigid() -> MechanicalModel:
    """The paper's rigid 6-DOF Stewart platform, eq. (1)."""
    return stewart_flexible().rigid(name="Stewart platform, rigid (eq. 1)")
