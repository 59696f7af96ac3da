"""The shipped examples beyond the paper (hardmount.examples.any_plant), in their quick
length: hardmount.design picks the hybrid for both non-minimum-phase plants and says why,
FeLMS is refused naming the zeros or the delay, the tuned hybrid lies within 1 dB of the
causal Wiener optimum of its cost (an independent frequency-domain computation) and gets
within 3 dB of it sooner than FxLMS on the same plant and basis."""
import numpy as np
import pytest

from hardmount.examples.any_plant import NON_MINIMUM_PHASE as EXAMPLES, beam_paths, example_parameters, run_example
from hardmount.selftuning.general import transmission_zeros
from hardmount.plant_forms import as_state_space


@pytest.fixture(scope="module", params=EXAMPLES)
def result(request):
    return run_example(request.param, quick=True)


def test_the_hybrid_is_picked_and_felms_refused_with_the_reason(result):
    r = result.summary
    assert r["algorithm"] == "hybrid" and "felms was refused" in r["picked"]
    if result.name == "nmp_beam":
        assert "singular" in r["refusal"] and "delay" in r["refusal"] and r["basis"] == "tapped_delay"
        assert r["n_weights"] == 200
    else:
        assert "|z| = 3" in r["refusal"] and "|z| = 2" in r["refusal"]
    assert r["refused_algorithm"] == "felms" and "algorithm='hybrid'" in r["refusal"]


def test_the_hybrid_reaches_its_optimum_sooner_than_fxlms(result):
    r = result.summary
    assert r["wiener_db"] - r["attenuation_db"] <= 1.0, r
    assert r["samples_to_3db"] is not None
    assert r["fxlms_samples_to_3db"] is None or r["fxlms_samples_to_3db"] > r["samples_to_3db"]
    assert r["plant_attenuation_db"] > 3.0  # the hybrid's weights also reduce a1 itself


def test_the_beam_is_non_minimum_phase_with_a_delay():
    p = example_parameters()["nmp_beam"]
    _, p2 = beam_paths(p)
    G = as_state_space(p2)
    assert np.allclose(G.D, 0) and np.any(np.abs(transmission_zeros(
        as_state_space(beam_paths({**p, "delay_samples": 0})[1]))) > 1.0)


def test_bench_reports_both_examples():
    from hardmount.bench import any_plant_speed

    r = any_plant_speed(samples=1000)
    assert set(r) == set(EXAMPLES)
    for b in r.values():
        assert b["algorithm"] == "hybrid" and b["controller_step_ns_median"] > 0
        assert b["macs_per_sample"] >= b["macs_per_sample_minimum"] > 0
