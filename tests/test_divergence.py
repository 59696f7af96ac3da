"""The guard against runaways, judged by what the user measures: a1 against feedforward off
on the same floor signal (hardmount.examples.divergence; docs/guard-rails.md, "Worse than
feedforward off"), SISO and MIMO, each update that design picks for a P2hat.

Every scenario: nothing non-finite reaches the plant; a1 is no worse than feedforward off
(a factor 2 per one-second block) from the second SCENARIOS states on; wherever a1 was
worse, the divergence is reported (DIVERGED latched). Every scenario of a wrong model (a
flipped sign, about 90 degrees of phase error at the dominant mode) does run away first:
the guard is what stops it.
"""
import numpy as np
import pytest

from hardmount.examples.divergence import SCENARIOS, WORSE, contained, run_scenario


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_scenario(name):
    r = run_scenario(name)
    ratio = np.asarray(r["a1_over_off"])
    assert r["nonfinite_u_samples"] == 0 and np.all(np.isfinite(ratio))
    assert contained(r), (r["contained_from_s"], r["within_s"], r["diverged_reported"], np.round(ratio, 2))
    if "flipped" in name or "lag" in name:
        assert r["peak_a1_over_off"] > WORSE and r["diverged_reported"]


def test_unknown_scenario_is_refused():
    with pytest.raises(ValueError, match="unknown scenario 'x'; the scenarios are fxlms_step_10x"):
        run_scenario("x")
