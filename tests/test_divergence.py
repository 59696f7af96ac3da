"""The guard against runaways, judged by what the user measures: a1 against feedforward off.

Each case runs the core's closed loop in one-second blocks on a plant that the controller's
step or model does not fit, and checks that nothing non-finite reaches the plant, that the
divergence is reported (DIVERGED latched), and where the guard can contain it, that a1 is no
worse than feedforward off (within the scatter of one-second block means, a factor 2) from a
stated second on. docs/guard-rails.md ("Worse than feedforward off") says what is contained
and what is not: a wrong model of the secondary path makes the guard's estimate of a1
without feedforward as wrong as the gradient.
"""
import numpy as np
import pytest

import hardmount as hm
from hardmount import _core
from hardmount.plant_forms import to_lagged_modal
from hardmount.selftuning.general import general_closed_loop
from test_update_optimum import FS, two_modes  # noqa: F401 (fixture)

TAPS = 32
SECONDS = 20
WORSE = 2.0  # one-second block means of a1^2 scatter by tens of percent


def _blocks(design, plant, *, seconds=SECONDS, change=None, seed=0):
    loop = general_closed_loop(design, plant)
    rng = np.random.default_rng(seed)
    n_ref = design.n_ref
    power, nonfinite = [], 0
    for c in range(seconds):
        if change is not None and c == seconds // 2:
            change(loop)
        r = loop.run(rng.standard_normal((n_ref, int(FS))), decimate=0, record=True)
        power.append(float(np.mean(np.sum(r["a1m"] ** 2, axis=0))))
        nonfinite += r["nonfinite_u"]
    return np.array(power), nonfinite, loop.faults_latched


def _off(design, plant, seed=0):
    loop = general_closed_loop(design, plant)
    loop.freeze()
    r = loop.run(np.random.default_rng(seed).standard_normal((design.n_ref, 10 * int(FS))), decimate=0, record=True)
    return float(np.mean(np.sum(r["a1m"] ** 2, axis=0)))


def _contained_from(ratio):
    """The first second from which every block is no worse than feedforward off."""
    bad = np.flatnonzero(ratio > WORSE)
    return int(bad[-1]) + 1 if bad.size else 0


def _siso(p2, algorithm, **kw):
    return hm.design(p2, algorithm=algorithm, basis="tapped_delay", fir_taps=TAPS, **kw)


@pytest.mark.parametrize("mu_bar", [1.0, 1.9])
def test_a_step_far_above_the_bound_is_contained(two_modes, mu_bar):
    """FxLMS on the two-mode plant is stable at mu_bar 0.01 and wanders at 0.1: 1.0 and 1.9
    are 10 and 19 times the stable step (100x would be above eq. (45)'s bound of 2)."""
    plant, p2 = two_modes
    d = _siso(p2, "fxlms", mu_bar=mu_bar)
    power, nonfinite, latched = _blocks(d, plant)
    ratio = power / _off(d, plant)
    assert nonfinite == 0 and latched & _core.FAULT_FLAGS["DIVERGED"]
    assert _contained_from(ratio) <= 3, ratio  # within 3 s (6000 samples) at 2 kHz


def test_a_flipped_model_under_mfxrls_is_contained(two_modes):
    plant, p2 = two_modes
    e = p2.elements[0][0]
    flipped = hm.discrete_tf(-e.b, e.a, dt=1 / FS, delay=e.delay)
    d = _siso(flipped, "mfxrls")
    power, nonfinite, latched = _blocks(d, plant)
    ratio = power / _off(d, plant)
    assert nonfinite == 0 and latched & _core.FAULT_FLAGS["DIVERGED"]
    assert _contained_from(ratio) <= 5, ratio  # measured: from the 4th second on


def _flipped(p2):
    e = p2.elements[0][0]
    return hm.discrete_tf(-e.b, e.a, dt=1 / FS, delay=e.delay)


def _lagging(p2):
    """P2hat 12 samples later than the plant: 86 degrees of phase error at the 40 Hz mode."""
    e = p2.elements[0][0]
    return hm.discrete_tf(e.b, e.a, dt=1 / FS, delay=e.delay + 12)


@pytest.mark.parametrize("case", ["fxlms flipped", "fxlms lagging", "mfxrls lagging"])
def test_model_errors_the_guard_does_not_contain(two_modes, case):
    """What the guard does not catch (docs/guard-rails.md): a model wrong by a flipped sign
    (FxLMS climbs slowly; the cost test rolls it back again and again) or by 86 degrees at
    the dominant mode (both updates run away: mfxrls to some 1e4 times feedforward off),
    because the estimate of a1 without feedforward is the wrong model's too. Nothing
    non-finite reaches the plant; a1 is not kept below feedforward off."""
    plant, p2 = two_modes
    algorithm, error = case.split()
    model = _flipped(p2) if error == "flipped" else _lagging(p2)
    d = _siso(model, algorithm, **(dict(mu_bar=0.01) if algorithm == "fxlms" else {}))
    power, nonfinite, _ = _blocks(d, plant)
    assert nonfinite == 0 and np.all(np.isfinite(power))
    assert np.max(power[SECONDS // 2:]) / _off(d, plant) > WORSE  # not contained, as stated


@pytest.mark.parametrize("algorithm", ["fxlms", "mfxrls"])
def test_the_plant_gain_five_times_in_mid_run_is_contained(two_modes, algorithm):
    plant, p2 = two_modes
    b1, b2 = plant.elements[0][0], plant.elements[0][1]
    five = hm.discrete_tf_matrix([[b1.b, 5 * b2.b]], [[b1.a, b2.a]], dt=1 / FS, delay=[[b1.delay, b2.delay]])
    m = to_lagged_modal(five).loop_arguments(1)
    kw = dict(mu_bar=0.01) if algorithm == "fxlms" else {}
    d = _siso(p2, algorithm, **kw)
    power, nonfinite, latched = _blocks(d, plant, change=lambda loop: loop.set_plant(
        plant_a=m["plant_a"], plant_b=m["plant_b"], plant_c=m["plant_c"], plant_d=m["plant_d"]))
    off5 = _off(d, five)
    assert nonfinite == 0
    after = power[SECONDS // 2:] / off5
    if algorithm == "mfxrls":  # the RLS step, 5 times too large, runs away: caught
        assert latched & _core.FAULT_FLAGS["DIVERGED"] and _contained_from(after) <= 4, after
    else:  # FxLMS's small step stays stable with the gain error, and keeps tuning
        assert after[-1] < 1.0, after


def test_mimo_step_far_above_the_bound_is_contained():
    """The 2x2 platform of the shipped examples with FxLMS at mu_bar 1.9 on 16 taps."""
    from hardmount.examples.any_plant import _setup, example_parameters

    p = example_parameters()["coupled_2x2"]
    p2hat, plant, *_ = _setup("coupled_2x2", p)
    d = hm.design(p2hat, fs=p["fs"], algorithm="fxlms", basis="tapped_delay", fir_taps=16, mu_bar=1.9)
    power, nonfinite, latched = _blocks(d, plant, seconds=12)
    ratio = power / _off(d, plant)
    assert nonfinite == 0 and latched & _core.FAULT_FLAGS["DIVERGED"]
    assert _contained_from(ratio) <= 4, ratio
