"""A claim of the paper next to what this code measured."""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

__all__ = ["Claim", "count_word", "is_paper_model"]


def count_word(n: int) -> str:
    """A small count as a word (the report's sentences), larger ones as digits."""
    return {1: "one", 2: "two", 3: "three", 4: "four", 5: "five", 6: "six"}.get(n, str(n))


def is_paper_model(model) -> bool:
    """Whether ``model`` has the matrices of the paper's Appendix E model (whatever its name)."""
    from ..model import stewart_flexible

    paper = stewart_flexible()
    return all(np.shape(getattr(model, k)) == np.shape(getattr(paper, k))
               and np.array_equal(getattr(model, k), getattr(paper, k)) for k in ("M", "D", "K", "D0", "K0", "B", "R1"))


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
    # the target is a number of the paper's own plant (its modes, levels, times): it says
    # nothing about another model, where the claim is measured but reported as not applying
    paper_only: bool = False
    not_applicable: str = ""  # why the claim is not judged in this run; "" where it is judged
    # why a shortened run (--quick) cannot judge the claim: it is about what takes the full run's
    # durations to happen (converged weights, a convergence time, a long measurement); "" where
    # the shortened run judges it as the full one does
    needs_full_run: str = ""
    shortened: bool = False  # not judged because this run was shortened (not_applicable says why)

    @property
    def applies(self) -> bool:
        """Whether this run judges the claim (it applies to the model and the run is long enough)."""
        return not self.not_applicable

    def for_model(self, model_name: str, paper: bool) -> "Claim":
        """This claim for a run on ``model_name``: a paper-only claim does not apply to another model."""
        if paper or not self.paper_only:
            return self
        return replace(self, not_applicable=f"the target is a number of the paper's Stewart platform; "
                                            f"{model_name} is another plant, so the value is reported, not judged")

    def for_run(self, quick: bool) -> "Claim":
        """This claim for a shortened run (``quick``): one that needs the full run's durations is
        measured and reported, not judged. A claim that does not apply to the model stays so."""
        if not quick or not self.needs_full_run or not self.applies:
            return self
        return replace(self, not_applicable=f"not judged by the shortened run (--quick): {self.needs_full_run}",
                       shortened=True)

    def to_json(self) -> dict:
        d = asdict(self)
        passed = bool(d.pop("passed"))
        d.pop("paper_only")
        d.pop("needs_full_run")
        d["pass"] = passed if self.applies else None
        if self.applies:
            d.pop("not_applicable")
        if self.shortened:
            d["needs_full_run"] = True
        d.pop("shortened")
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
