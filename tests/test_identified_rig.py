"""The shipped identified example (hardmount.examples.identified_rig), quick: a 4000 Hz rig
with the accelerometer's zeros at z = 1, a 4-sample actuator delay and a zero outside the
unit circle is identified from its recording, designed with every default, tuned on the
true plant, exported, and the controller file steps like the in-memory controller."""
import numpy as np
import pytest

from hardmount.examples.identified_rig import FS, STEP_RTOL, make_recording, run_identified_example, true_plant


@pytest.fixture(scope="module")
def result():
    return run_identified_example(quick=True)


def test_the_rig_has_the_features_the_example_is_for():
    p2 = true_plant().elements[0][1]
    z = p2.zeros()
    assert FS != 6400.0 and p2.delay >= 3
    assert np.sum(np.abs(z - 1) < 1e-6) == 2 and np.any(np.abs(z) > 1.0)
    rec = make_recording(0, 1.0)
    assert rec.fs == FS and rec.a0.shape == rec.u.shape == rec.a1.shape == (1, 4000)


def test_identification_finds_the_structure_and_fits_to_the_noise_floor(result):
    r = result
    assert r["orders"]["delay"][1] == 4 and r["orders"]["zeros_at_one"] == [0, 2]
    # 5 % sensor noise: no model fits the held-out tail better than the floor (95.0 %)
    # (a held-out tail may come out a little above it by chance: the full run's 30 s gives 95.14 %)
    assert r["fit_percent"] == pytest.approx(r["fit_noise_floor_percent"], abs=0.3)
    # P2hat against the true P2 over 1 Hz .. 0.95 fs/2: within 0.2 dB and 1 degree
    assert r["p2_frf_error_db"] < 0.2 and r["p2_frf_phase_error_deg"] < 1.0


def test_tuned_with_the_identified_p2hat_within_1_db_of_the_true(result):
    r = result
    assert (r["update"], r["basis"]) == (r["true_update"], r["true_basis"]) == ("mfxrls", "generalized_fir")
    assert r["a1_attenuation_true_p2_db"] > 10.0
    assert abs(r["identified_vs_true_db"]) < 1.0, r
    # and within 1 dB of the causal Wiener optimum of a1 for the structure, reached quickly
    assert r["a1_attenuation_db"] <= r["a1_wiener_db"] + 1e-9
    assert r["a1_wiener_db"] - r["a1_attenuation_db"] < 1.0
    # counted after the guard's measuring phase (docs/guard-rails.md, the floor test)
    assert 0 < r["guard_held_samples"] < r["samples_to_3db_a1"]
    assert r["samples_to_3db_a1"] - r["guard_held_samples"] <= 0.1 * r["tune_s"] * FS


def test_the_exported_file_steps_like_the_in_memory_controller(result):
    r = result
    assert r["step_rtol"] == STEP_RTOL and r["step_matches"] and r["step_max_rel_diff"] <= STEP_RTOL
    assert r["weights_moved"]  # the file's controller adapted while it was stepped: a real run
