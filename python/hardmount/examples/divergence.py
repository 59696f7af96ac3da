"""Runaways judged by what the user measures: a1 against feedforward off (docs/guard-rails.md,
"Worse than feedforward off"). Each scenario runs the core's closed loop in one-second
blocks on a plant that the controller's step or model does not fit, and returns a1's power
per block relative to feedforward off, whether anything non-finite reached the plant, and
whether the divergence was reported (DIVERGED latched).

The plant is the plain two-mode one of a new user: modes at 40 Hz (zeta 2 %) and 230 Hz
(1 %), the actuator 2 samples late, the floor path with the same modes and 1 sample of lag,
2 kHz, a tapped-delay basis of 32; and the 2x2 platform of the shipped examples.
"""
from __future__ import annotations

import numpy as np

from .. import _core
from ..plant_forms import discrete_tf, discrete_tf_matrix, to_lagged_modal
from ..selftuning.entry import design
from ..selftuning.general import general_closed_loop

__all__ = ["SCENARIOS", "two_mode_plant", "run_scenario", "run_divergence_tests", "contained_from", "WORSE"]

FS = 2000.0
TAPS = 32
#: One-second block means of a1^2 scatter by tens of percent: "no worse than off" is 2x.
WORSE = 2.0
#: name -> (update, what is wrong, whether the guard contains it)
SCENARIOS = {
    "fxlms_step_10x": ("fxlms", "mu_bar 1.0, ten times a stable step", True),
    "fxlms_step_19x": ("fxlms", "mu_bar 1.9, 19 times a stable step", True),
    "mfxrls_sign_flipped": ("mfxrls", "P2hat with its sign flipped", True),
    "mfxrls_gain_x5": ("mfxrls", "the plant's gain x5 in mid-run", True),
    "fxlms_gain_x5": ("fxlms", "the plant's gain x5 in mid-run (mu_bar 0.01)", False),
    "mimo_fxlms_step_19x": ("fxlms", "2x2 platform, 16 taps, mu_bar 1.9", True),
    "fxlms_sign_flipped": ("fxlms", "P2hat with its sign flipped (mu_bar 0.01)", False),
    "fxlms_lag_86deg": ("fxlms", "P2hat 12 samples late: 86 degrees at 40 Hz (mu_bar 0.01)", False),
    "mfxrls_lag_86deg": ("mfxrls", "P2hat 12 samples late: 86 degrees at 40 Hz", False),
}


def _modes(*pairs):
    poles = []
    for f, z in pairs:
        s = -z * 2 * np.pi * f + 1j * 2 * np.pi * f * np.sqrt(1 - z * z)
        poles += [np.exp(s / FS), np.exp(np.conj(s) / FS)]
    return np.poly(poles).real


def two_mode_plant():
    """(plant [a0; u] -> a1, P2hat) of the two-mode SISO plant, DiscreteTf both."""
    a = _modes((40.0, 0.02), (230.0, 0.01))
    b2, b1 = np.array([0.02, 0.03, -0.01, 0.005]), np.array([0.01, -0.004, 0.006])
    plant = discrete_tf_matrix([[b1, b2]], [[a, a]], dt=1 / FS, delay=[[1, 2]])
    return plant, discrete_tf(b2, a, dt=1 / FS, delay=2)


def _blocks(d, plant, seconds, change=None, seed=0):
    loop = general_closed_loop(d, plant)
    rng = np.random.default_rng(seed)
    fs = d.fs
    power, nonfinite = [], 0
    for c in range(seconds):
        if change is not None and c == seconds // 2:
            change(loop)
        r = loop.run(rng.standard_normal((d.n_ref, int(fs))), decimate=0, record=True)
        power.append(float(np.mean(np.sum(r["a1m"] ** 2, axis=0))))
        nonfinite += int(r["nonfinite_u"])
    return np.array(power), nonfinite, int(loop.faults_latched)


def _off(d, plant, seed=0):
    loop = general_closed_loop(d, plant)
    loop.freeze()
    a0 = np.random.default_rng(seed).standard_normal((d.n_ref, 10 * int(d.fs)))
    return float(np.mean(np.sum(loop.run(a0, decimate=0, record=True)["a1m"] ** 2, axis=0)))


def contained_from(ratio) -> int | None:
    """The first second from which every block is no worse than feedforward off (None: the
    last block is worse)."""
    bad = np.flatnonzero(np.asarray(ratio) > WORSE)
    if bad.size and bad[-1] == len(ratio) - 1:
        return None
    return int(bad[-1]) + 1 if bad.size else 0


def run_scenario(name: str, seconds: int = 20) -> dict:
    """One scenario of SCENARIOS: a1 per second over feedforward off (after the change, for
    the mid-run ones), what reached the plant, what was reported."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; the scenarios are {', '.join(SCENARIOS)}")
    update, what, contained = SCENARIOS[name]
    change, plant_after = None, None
    if name.startswith("mimo"):
        from .any_plant import _setup, example_parameters

        p = example_parameters()["coupled_2x2"]
        p2hat, plant, *_ = _setup("coupled_2x2", p)
        d = design(p2hat, fs=p["fs"], algorithm=update, basis="tapped_delay", fir_taps=16, mu_bar=1.9)
        seconds = min(seconds, 12)
    else:
        plant, p2 = two_mode_plant()
        e = p2.elements[0][0]
        model = p2
        if "sign_flipped" in name:
            model = discrete_tf(-e.b, e.a, dt=1 / FS, delay=e.delay)
        elif "lag_86deg" in name:
            model = discrete_tf(e.b, e.a, dt=1 / FS, delay=e.delay + 12)
        mu = {"fxlms_step_10x": 1.0, "fxlms_step_19x": 1.9}.get(name, 0.01 if update == "fxlms" else None)
        d = design(model, algorithm=update, basis="tapped_delay", fir_taps=TAPS,
                   **({"mu_bar": mu} if mu is not None else {}))
        if name.endswith("gain_x5"):
            b1, b2 = plant.elements[0][0], plant.elements[0][1]
            plant_after = discrete_tf_matrix([[b1.b, 5 * b2.b]], [[b1.a, b2.a]], dt=1 / FS,
                                             delay=[[b1.delay, b2.delay]])
            m = to_lagged_modal(plant_after).loop_arguments(1)

            def change(loop):
                loop.set_plant(plant_a=m["plant_a"], plant_b=m["plant_b"], plant_c=m["plant_c"], plant_d=m["plant_d"])
    power, nonfinite, latched = _blocks(d, plant, seconds, change)
    if plant_after is not None:
        ratio = power[seconds // 2:] / _off(d, plant_after)
    else:
        ratio = power / _off(d, plant)
    return {"update": update, "what": what, "contained_by_design": contained, "a1_over_off": ratio.tolist(),
            "contained_from_s": contained_from(ratio), "nonfinite_u_samples": nonfinite,
            "diverged_reported": bool(latched & _core.FAULT_FLAGS["DIVERGED"])}


def run_divergence_tests(seconds: int = 20) -> dict:
    """Every scenario (results.json any_plant["divergence_tests"])."""
    return {name: run_scenario(name, seconds) for name in SCENARIOS}
