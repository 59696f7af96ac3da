"""The guard against runaways, judged by what the user measures: a1 against feedforward off
(hardmount.examples.divergence; docs/guard-rails.md, "Worse than feedforward off").

Every scenario: nothing non-finite reaches the plant. Those the guard contains: the
divergence is reported (DIVERGED latched) and a1 is no worse than feedforward off (within
the scatter of one-second block means, a factor 2) from the stated second on. Those it does
not (a model wrong by a flipped sign under FxLMS, or by 86 degrees at the dominant mode;
the plant's gain x5 under FxLMS, which is not reported as a divergence and climbs back
only slowly): a1 does rise above feedforward off, as the docs say.
"""
import numpy as np
import pytest

from hardmount.examples.divergence import SCENARIOS, WORSE, run_scenario

# measured: the second from which a1 stays no worse than off (the run is 20 s; the mid-run
# changes count from the change)
WITHIN_S = {"fxlms_step_10x": 3, "fxlms_step_19x": 3, "mfxrls_sign_flipped": 5, "mfxrls_gain_x5": 4,
            "mimo_fxlms_step_19x": 4}


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_scenario(name):
    r = run_scenario(name)
    ratio = np.asarray(r["a1_over_off"])
    assert r["nonfinite_u_samples"] == 0 and np.all(np.isfinite(ratio))
    if r["contained_by_design"]:
        assert r["contained_from_s"] is not None and r["contained_from_s"] <= WITHIN_S[name], ratio
        assert r["diverged_reported"]
    else:
        assert np.max(ratio[len(ratio) // 2:]) > WORSE  # not contained, as stated


def test_unknown_scenario_is_refused():
    with pytest.raises(ValueError, match="unknown scenario 'x'; the scenarios are fxlms_step_10x"):
        run_scenario("x")
