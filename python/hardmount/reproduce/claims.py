"""A claim of the paper next to what this code measured."""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["Claim"]


@dataclass(frozen=True)
class Claim:
    id: str
    statement: str
    measured: object
    target: str
    passed: bool
    section: str = ""
    note: str = ""
    unit: str = ""  # of every number in ``measured``; dict keys ending in _db, _hz, _s carry their own

    def to_json(self) -> dict:
        d = asdict(self)
        d["pass"] = bool(d.pop("passed"))
        d["measured"] = _plain(self.measured)
        return d


def _plain(x):
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (np.floating, float)):
        return float(x)
    if isinstance(x, (np.integer, int)) and not isinstance(x, bool):
        return int(x)
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    return x
