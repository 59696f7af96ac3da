"""What a simulation shows of a1, the error the user measures: with and without feedforward,
over time and over frequency, each checked another way (the feedforward-off run against a
frozen run of its own, the spectra against the block powers by Parseval, the tuned level
against the a1 Wiener optimum from impulse responses)."""
import numpy as np
import pytest

import hardmount as hm
from hardmount.selftuning.general import general_closed_loop
from hardmount.selftuning.simulate import white_excitation
from test_update_optimum import FS, TAPS, _normal_equations, two_modes  # noqa: F401 (fixture)


def test_a1_with_and_without_feedforward(two_modes):
    plant, p2 = two_modes
    d = hm.design(p2, update="mfxrls", basis=hm.TappedDelay(taps=TAPS))
    r = hm.simulate(d, 20.0, plant=plant, decimate=200, seed=3)
    # without feedforward: the same loop frozen at w = 0 on the same floor signal, run alone
    off = general_closed_loop(d, plant, np.zeros(d.n_weights))
    off.freeze()
    a0 = white_excitation(d, seed=3)(int(20 * FS))[0]
    a1 = np.sum(np.asarray(off.run(a0, decimate=0, record=True)["a1m"]) ** 2, axis=0)
    assert np.allclose(r.a1_off_power, a1.reshape(-1, 200).mean(axis=1), rtol=1e-12)
    # the tuned level against the optimum of a1 for this structure (normal equations). The
    # measured one is a ratio of two 2 s means of a lightly damped response, whose power
    # scatters by some 20 % from seed to seed (0.8 to 1.2 of the model's at w = 0): 1.5 dB.
    w_opt, cost = _normal_equations(plant, TAPS)
    limit = 10 * np.log10(cost(np.zeros(TAPS)) / cost(w_opt))
    assert abs(r.a1_attenuation_db - limit) < 1.5, (r.a1_attenuation_db, limit)
    assert r.attenuation_db[0] < r.a1_attenuation_db - 10  # it tunes: the first block is far from the end
    # Parseval: the one-sided spectra integrate to the power of the last quarter
    df = r.psd_freq_hz[1] - r.psd_freq_hz[0]
    quarter = r.a1_off_power[-r.a1_off_power.size // 4:].mean()
    assert abs(np.sum(r.a1_off_psd) * df / quarter - 1) < 0.1
    assert np.max(r.attenuation_spectrum_db) > limit
    assert "below feedforward off" in repr(r)
    fig, axes = r.plot_attenuation()
    assert len(axes) == 2 and axes[0].get_ylabel().startswith("PSD")
    fig, ax = r.plot_weights()
    assert len(ax.lines) == d.n_weights



def test_the_attenuation_comes_with_its_scatter(two_modes):
    """a1_attenuation_db is a ratio of two means of a lightly damped response: its stated
    standard deviation is checked against the scatter over 16 floor signals, and each run's
    estimate against the a1 optimum from the normal equations, within 4 of its deviations."""
    plant, p2 = two_modes
    d = hm.design(p2, update="mfxrls", basis=hm.TappedDelay(taps=TAPS))
    w_opt, cost = _normal_equations(plant, TAPS)
    limit = 10 * np.log10(cost(np.zeros(TAPS)) / cost(w_opt))
    spread = {}
    for seconds in (10.0, 40.0):
        runs = [hm.simulate(d, seconds, plant=plant, decimate=64, seed=s) for s in range(16)]
        att = np.array([r.a1_attenuation_db for r in runs])
        sd = np.array([r.a1_attenuation_sd_db for r in runs])
        assert 0.6 < np.std(att, ddof=1) / np.mean(sd) < 1.6, (np.std(att, ddof=1), np.mean(sd))
        spread[seconds] = np.mean(sd)
        if seconds == 40.0:  # tuned: the estimates scatter about the optimum
            assert np.all(np.abs(att - limit) < 4 * sd), (att, sd, limit)
            assert "+-" in repr(runs[0])
    assert spread[40.0] < 0.7 * spread[10.0]  # a longer window, a tighter estimate

def test_the_papers_study_keeps_its_own_references():
    d = hm.design_self_tuning(hm.stewart_flexible(), n=1)
    r = hm.simulate(d, 0.2)
    assert r.a1_power is None
    try:
        r.attenuation_db
    except ValueError as err:
        assert "compare_off=True" in str(err)
    else:
        raise AssertionError("no comparison was run")


def test_a_run_whose_outputs_were_held_is_not_judged(two_modes):
    """A plant of gain 1e300 overflows a1 at once: the guard holds every output and J stays
    at its last good value (0), which must not read as a perfect cancellation."""
    plant, p2 = two_modes
    d = hm.design(p2, update="mfxrls", basis=hm.TappedDelay(taps=TAPS))
    huge = hm.discrete_tf_matrix([[e.b * 1e300 for e in plant.elements[0]]], [[e.a for e in plant.elements[0]]],
                                 dt=plant.dt, delay=[[e.delay for e in plant.elements[0]]])
    r = hm.simulate(d, 1.0, plant=huge, decimate=200)
    assert r.samples == int(FS)
    held = r.fault_counts["HOLDING"]
    assert held > 0.99 * r.samples and "HOLDING" in r.fault_names
    assert r.off_fault_counts["HOLDING"] > 0.99 * r.samples
    assert np.all(r.J == 0)  # what the guard reports for held samples: the last good J
    reason = rf"the guard raised HOLDING on {held} of {r.samples} samples \(.* %, more than 1 %\)"
    for name in ("attenuation_db", "a1_attenuation_db", "attenuation_spectrum_db", "w_mean_tail"):
        with pytest.raises(ValueError, match=reason):
            getattr(r, name)
    with pytest.raises(ValueError, match=reason):
        r.tail_drift()
    assert "not judged: the guard raised HOLDING" in repr(r) and "\n" not in r.problem


def test_a_healthy_run_counts_no_held_outputs(two_modes):
    plant, p2 = two_modes
    d = hm.design(p2, update="mfxrls", basis=hm.TappedDelay(taps=TAPS))
    r = hm.simulate(d, 2.0, plant=plant, decimate=200)
    assert r.problem is None
    assert r.fault_counts["HOLDING"] == r.fault_counts["NONFINITE_OUTPUT"] == 0
    # the floor test's measuring phase at the start (docs/guard-rails.md) is counted, not judged
    assert 0 < r.fault_counts["RECOVERING"] < r.samples and "RECOVERING" in r.fault_names
    assert np.isfinite(r.a1_attenuation_db)


def test_duration_is_bounded_before_anything_runs(two_modes):
    plant, p2 = two_modes
    d = hm.design(p2, update="mfxrls", basis=hm.TappedDelay(taps=TAPS))
    limit = hm.selftuning.simulate.MAX_SAMPLES
    with pytest.raises(ValueError, match=rf"^duration_s = 1e\+09 s at fs = 2000 Hz is 2e\+12 samples, more than "
                                         rf"the limit of {limit} \(MAX_SAMPLES\): simulate at most 50000 s$"):
        hm.simulate(d, 1e9, plant=plant)
