"""The shipped examples beyond the paper (hardmount.examples.any_plant), in their quick
length: hardmount.design picks, with its defaults, an update whose fixed point is the a1
optimum (mfxrls) for both non-minimum-phase plants and says why, FeLMS is refused naming the
zeros or the delay, the tuned result lies within 1 dB of the causal Wiener optimum of a1 for
its structure (an independent frequency-domain computation), gets within 3 dB of it sooner
than FxLMS on the same plant and basis, and its default step is the best of a sweep."""
import numpy as np
import pytest

from hardmount.examples.any_plant import NON_MINIMUM_PHASE as EXAMPLES, beam_paths, example_parameters, run_example
from hardmount.selftuning.general import transmission_zeros
from hardmount.plant_forms import as_state_space


@pytest.fixture(scope="module", params=EXAMPLES)
def result(request):
    return run_example(request.param, quick=True)


def test_an_a1_optimal_update_is_picked_and_felms_refused_with_the_reason(result):
    r = result.summary
    assert r["update"] == "mfxrls" and "a1 optimum" in r["picked"]
    if result.name == "nmp_beam":
        assert "singular" in r["refusal"] and "delay" in r["refusal"] and r["basis"] == "tapped_delay"
        assert r["n_weights"] == 200
    else:
        assert "|z| = 3" in r["refusal"] and "|z| = 2" in r["refusal"]
    assert r["refused_update"] == "felms" and "update='hybrid'" in r["refusal"]


def test_the_default_reaches_the_a1_optimum_sooner_than_fxlms(result):
    r = result.summary
    assert r["a1_wiener_db"] - r["a1_attenuation_db"] <= 1.0, r
    assert r["samples_to_3db_a1"] is not None
    fx = r["fxlms_samples_to_3db_a1"]
    # counted after the guard's measuring phase, which holds both updates alike at the start
    assert 0 < r["guard_held_samples"] == r["fxlms_guard_held_samples"] < r["samples_to_3db_a1"]
    held = r["guard_held_samples"]
    assert fx is None or fx - held >= 10 * (r["samples_to_3db_a1"] - held), r
    # the default step against steps a factor 3 either way: none reaches 3 dB sooner
    assert r["default_vs_best_step_samples_ratio"] == pytest.approx(1.0), r["samples_to_3db_a1_by_mu_bar"]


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
        assert b["update"] == "hybrid" and b["controller_step_ns_median"] > 0  # the bench times the hybrid
        assert b["macs_per_sample"] >= b["macs_per_sample_minimum"] > 0


def test_the_summary_reports_what_the_guard_did(result):
    r = result.summary
    for prefix in ("", "fxlms_"):
        counts = r[f"{prefix}guard_fault_counts"]
        assert counts["HOLDING"] == counts["NONFINITE_OUTPUT"] == 0 and r[f"{prefix}guard_held_fraction"] == 0.0
        # the measuring phase at the start is the guard's RECOVERING, counted like every flag
        assert counts["RECOVERING"] >= r[f"{prefix}guard_held_samples"] > 0
        assert "RECOVERING" in r[f"{prefix}guard_faults"] and "HOLDING" not in r[f"{prefix}guard_faults"]
