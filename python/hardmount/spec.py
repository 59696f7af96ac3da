"""Typed controller specifications, made at import from the core's own table.

The core describes every entry of a controller (``hardmount._core.SPEC_FIELDS``: owner,
name, kind, shape, what absence means, doc) and registers its bases and updates
(``_core.BASES``, ``_core.UPDATES``). This module turns that table into one frozen
dataclass per basis and per update, and ``ControllerSpec``, which joins them with the
controller's own entries; nothing here lists a field by hand, so a basis or an update
added in the core appears here, and as ``hm.<Name>``, with no Python edit.

Rules, applied to every owner alike:

- **Class names**: the core's name in CamelCase, each word between underscores
  capitalized: ``tapped_delay`` -> ``TappedDelay``, ``generalized_fir`` ->
  ``GeneralizedFir``, ``laguerre`` -> ``Laguerre``, ``kautz`` -> ``Kautz``; ``felms`` ->
  ``Felms``, ``fxlms`` -> ``Fxlms``, ``hybrid`` -> ``Hybrid``, ``mfxrls`` -> ``Mfxrls``.
- **Field names**: the core's entry names, except that the prefix before an entry's
  first underscore is dropped where every entry of that owner carries it and no other
  owner's entries do (the prefix then only says whose entry it is, which the class
  says): ``TappedDelay(taps=200)`` for ``fir_taps``, ``Laguerre(pole=0.9, order=40)``
  for ``laguerre_pole`` and ``laguerre_order``, ``Kautz(poles=...)`` for
  ``kautz_poles``; ``sec_sos`` (fxlms, hybrid and mfxrls all have it), ``h_sos``,
  ``rls_forgetting`` and the rest keep their names.
- **Fields left None**: every field of a basis or update defaults to None, "not given":
  the entries a user chooses (``TappedDelay(taps=...)``, ``Mfxrls(rls_forgetting=...)``)
  are given, the ones a design computes from a model (the generalized FIR's ``h_sos``
  and ``beta`` from its corner and order, an update's filters) are left None and filled
  by it. An instance with every entry given is the complete specification a design
  holds (``design.spec``).
- **Types**: a count is an int, a scalar a float, an array a read-only float ndarray,
  an array list a tuple of those, text a str. The objects convert, and refuse what
  cannot be converted (a bool, a complex number, a string for a number) in one line;
  every other check is the core's, made by ``ControllerSpec.validate()`` (which builds
  ``hardmount._core.SelfTuningController`` from the entries).

``.entries()`` gives an object's controller-file entries under the core's names (None
left out), ``from_entries`` builds one back from them.
"""
from __future__ import annotations

import dataclasses
import keyword

import numpy as np

from . import _core

__all__ = ["BASES", "UPDATES", "BASIS_SPECS", "UPDATE_SPECS", "BasisSpec", "UpdateSpec", "ControllerSpec",
           "basis_spec", "update_spec"]

#: The core's registered bases and updates, the first of each its default.
BASES: tuple[str, ...] = tuple(_core.BASES)
UPDATES: tuple[str, ...] = tuple(_core.UPDATES)

_TYPES = {"count": "int", "scalar": "float", "array": "numpy.ndarray", "array list": "tuple[numpy.ndarray, ...]",
          "text": "str"}


def _class_name(core_name: str) -> str:
    return "".join(w.capitalize() for w in core_name.split("_"))


def _convert(where: str, kind: str, value):
    """``value`` as the Python type of ``kind`` (module doc), or a one-line ValueError."""
    if value is None:
        return None
    if kind == "text":
        if not isinstance(value, str):
            raise ValueError(f"{where} must be text, got {value!r}")
        return value
    if kind in ("count", "scalar"):
        bad = isinstance(value, (bool, np.bool_, str, bytes)) or np.ndim(value) != 0 or np.iscomplexobj(value)
        try:
            number = None if bad else float(value)
        except (TypeError, ValueError):
            number = None
        if number is None:
            what = "a whole number" if kind == "count" else "a real number"
            raise ValueError(f"{where} must be {what}, got {value!r}")
        if kind == "scalar":
            return number
        if not (np.isfinite(number) and number == int(number)):
            raise ValueError(f"{where} must be a whole number, got {value!r}")
        return int(number)
    if kind == "array list":
        if isinstance(value, (str, bytes)) or np.ndim(value) == 0 and not isinstance(value, (list, tuple)):
            raise ValueError(f"{where} must be a list of arrays, got {value!r}")
        return tuple(_convert(f"{where}[{i}]", "array", v) for i, v in enumerate(value))
    try:
        a = np.asarray(value)
    except (TypeError, ValueError):
        a = None
    if a is None or np.iscomplexobj(a) or a.dtype.kind not in "biuf" or a.dtype.kind == "b":
        raise ValueError(f"{where} must be an array of real numbers, got {value!r}")
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _same(a, b) -> bool:
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.shape == b.shape and \
            bool(np.array_equal(a, b))
    return a == b


class _Spec:
    """What every generated spec shares; ``FIELDS`` maps field name -> the core's row."""

    FIELDS: dict = {}

    def __post_init__(self):
        for name, row in self.FIELDS.items():
            where = f"{type(self).__name__} {name}" + ("" if name == row["name"] else f" (entry {row['name']})")
            object.__setattr__(self, name, _convert(where, row["kind"], getattr(self, name)))

    def entries(self) -> dict:
        """The controller-file entries this object gives, under the core's names (None left out)."""
        return {row["name"]: getattr(self, name) for name, row in self.FIELDS.items()
                if getattr(self, name) is not None}

    @classmethod
    def entry_names(cls) -> tuple[str, ...]:
        """The core's names of this owner's entries, in the table's order."""
        return tuple(row["name"] for row in cls.FIELDS.values())

    @classmethod
    def from_entries(cls, entries: dict):
        """The object from controller-file entries under the core's names; the entries of
        other owners are ignored."""
        return cls(**{name: entries[row["name"]] for name, row in cls.FIELDS.items() if row["name"] in entries})

    def __eq__(self, other):
        if type(other) is not type(self):
            return NotImplemented
        return all(_same(getattr(self, n), getattr(other, n)) for n in self.FIELDS)

    __hash__ = None


class BasisSpec(_Spec):
    """A feedforward basis of the core (hardmount.spec); ``name`` is the core's."""

    name: str = ""
    family = "basis"


class UpdateSpec(_Spec):
    """An update algorithm of the core (hardmount.spec); ``name`` is the core's."""

    name: str = ""
    family = "update"


def _owner_rows(owner: str) -> list[dict]:
    return [f for f in _core.SPEC_FIELDS if f["owner"] == owner]


def _field_names(owner: str) -> dict:
    """field name -> row for one owner, by the module's rule on prefixes."""
    rows = _owner_rows(owner)
    prefixes = {r["name"].split("_", 1)[0] for r in rows if "_" in r["name"]}
    names = [r["name"] for r in rows]
    if len(prefixes) == 1 and all("_" in n for n in names):
        prefix = prefixes.pop() + "_"
        others = any(f["name"].startswith(prefix) for f in _core.SPEC_FIELDS if f["owner"] != owner)
        short = [n[len(prefix):] for n in names]
        if not others and len(set(short)) == len(short) and all(s.isidentifier() and not keyword.iskeyword(s)
                                                                  for s in short):
            names = short
    return dict(zip(names, rows))


def _doc(head: str, fields: dict) -> str:
    lines = [head, ""]
    for name, row in fields.items():
        core = "" if name == row["name"] else f", entry {row['name']}"
        absent = f"; absent: {row['optional']}" if row.get("optional") else ""
        lines.append(f"- ``{name}`` ({row['kind']} {row['shape']}{core}): {row['doc']}{absent}")
    return "\n".join(lines)


def _make(family: str, core_name: str, base: type) -> type:
    owner = f"{family}={core_name}"
    fields = _field_names(owner)
    cls = dataclasses.make_dataclass(
        _class_name(core_name),
        [(name, f"{_TYPES[row['kind']]} | None", dataclasses.field(default=None)) for name, row in fields.items()],
        bases=(base,), frozen=True, eq=False, kw_only=True,
        namespace={"FIELDS": fields, "name": core_name, "__module__": __name__})
    given = "every field None by default: given, it is chosen; left None, the design computes it (hardmount.spec)"
    cls.__doc__ = _doc(f"The core's {family} {core_name!r} ({owner}); {given}.", fields)
    return cls


BASIS_SPECS: dict[str, type] = {b: _make("basis", b, BasisSpec) for b in BASES}
UPDATE_SPECS: dict[str, type] = {u: _make("update", u, UpdateSpec) for u in UPDATES}
_CLASS_NAMES = [c.__name__ for c in (*BASIS_SPECS.values(), *UPDATE_SPECS.values())]
assert len(set(_CLASS_NAMES)) == len(_CLASS_NAMES), f"two of the core's names share a class name: {_CLASS_NAMES}"
globals().update({c.__name__: c for c in (*BASIS_SPECS.values(), *UPDATE_SPECS.values())})
__all__ += _CLASS_NAMES


def _coerce(family: str, value, specs: dict, base: type, default, none: str):
    if value is None and default is not None:
        return default()
    if isinstance(value, base):
        return value
    if isinstance(value, type) and issubclass(value, base) and value is not base:
        return value()
    if isinstance(value, str) and value in specs:
        return specs[value]()
    classes = ", ".join(f"hm.{c.__name__}(...)" for c in specs.values())
    also = f" or None ({none})" if none else ""
    raise ValueError(f"{family} must be one of {tuple(specs)} or {classes}{also}, got {value!r}")


def basis_spec(value, *, default: bool = False, none: str = "") -> BasisSpec:
    """``value`` as a BasisSpec instance: an instance as it is, a class or the core's name as
    that basis with nothing given (None with ``default``: the core's default basis); anything
    else a one-line ValueError (``none``: what None means where the caller takes it)."""
    return _coerce("basis", value, BASIS_SPECS, BasisSpec, BASIS_SPECS[BASES[0]] if default else None, none)


def update_spec(value, *, default: bool = False, none: str = "") -> UpdateSpec:
    """``value`` as an UpdateSpec instance, as basis_spec."""
    return _coerce("update", value, UPDATE_SPECS, UpdateSpec, UPDATE_SPECS[UPDATES[0]] if default else None, none)


# -- the whole controller -------------------------------------------------------------------
_CONTROLLER = {f["name"]: f for f in _owner_rows("controller")}
_FAMILIES = {"basis": basis_spec, "update": update_spec}


def _controller_post_init(self):
    for name, row in _CONTROLLER.items():
        if name in _FAMILIES:
            object.__setattr__(self, name, _FAMILIES[name](getattr(self, name), default=True))
        else:
            object.__setattr__(self, name, _convert(f"ControllerSpec {name}", row["kind"], getattr(self, name)))


def _controller_entries(self) -> dict:
    """Every controller-file entry under the core's names: the controller's own (None left
    out), the basis's and the update's names and entries."""
    out = {}
    for name in _CONTROLLER:
        v = getattr(self, name)
        if name in _FAMILIES:
            out[name] = v.name
            out.update(v.entries())
        elif v is not None:
            out[name] = v
    return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}


def _controller(self, **extra):
    """The core's controller from these entries, ``extra`` (w0, guard, fs) besides: the
    core's validation, its one-line ValueError naming the entry."""
    return _core.SelfTuningController(**self.entries(), **extra)


def _validate(self):
    """The core's checks of the whole set of entries (ControllerSpec.controller); self."""
    self.controller()
    return self


def _n_regressor(self) -> int:
    """The core's regressor length n_regressor (per actuator: n_weights / n_act)."""
    return int(self.controller().n_regressor)


def _from_entries(cls, entries: dict):
    """The ControllerSpec of controller-file entries under the core's names (a design's
    kernel_arguments(), a file's entries); entries of another owner are refused by the core
    when validated, not here."""
    entries = dict(entries)
    b = BASIS_SPECS.get(entries.get("basis", BASES[0]))
    u = UPDATE_SPECS.get(entries.get("update", UPDATES[0]))
    if b is None or u is None:
        raise ValueError(f"basis must be one of {BASES} and update one of {UPDATES}, got "
                         f"{entries.get('basis')!r} and {entries.get('update')!r}")
    own = {k: entries[k] for k in _CONTROLLER if k in entries and k not in _FAMILIES}
    return cls(**own, basis=b.from_entries(entries), update=u.from_entries(entries))


def _controller_eq(self, other):
    if type(other) is not type(self):
        return NotImplemented
    return all(_same(getattr(self, n), getattr(other, n)) for n in _CONTROLLER)


def _controller_field(name: str, row: dict):
    if name in _FAMILIES:
        base = BasisSpec if name == "basis" else UpdateSpec
        return name, base, dataclasses.field(default=None)
    typ = _TYPES[row["kind"]]
    if row.get("optional"):
        return name, f"{typ} | None", dataclasses.field(default=None)
    return name, typ


ControllerSpec = dataclasses.make_dataclass(
    "ControllerSpec", [_controller_field(n, r) for n, r in _CONTROLLER.items()], frozen=True, eq=False,
    kw_only=True, namespace={
        "__module__": __name__, "__post_init__": _controller_post_init, "entries": _controller_entries,
        "controller": _controller, "validate": _validate, "n_regressor": property(_n_regressor),
        "from_entries": classmethod(_from_entries), "__eq__": _controller_eq, "__hash__": None})
ControllerSpec.__doc__ = _doc(
    "A whole controller: the core's controller-level entries, ``basis`` a BasisSpec and ``update`` an UpdateSpec "
    "(an instance, a class, or the core's name; absent: the core's default), each complete for .validate() and "
    ".controller() (hardmount.spec).", _CONTROLLER)
