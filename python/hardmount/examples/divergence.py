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
from ..lti import StateSpace
from ..plant_forms import discrete_tf, discrete_tf_matrix, to_lagged_modal
from ..selftuning.entry import design
from ..spec import TappedDelay
from ..selftuning.general import general_closed_loop

__all__ = ["SCENARIOS", "SECONDS", "two_mode_plant", "run_scenario", "run_divergence_tests", "contained_from", "contained",
           "rose_above_off", "WORSE"]

FS = 2000.0
TAPS = 32
#: a1's power in a one-second block over that of feedforward off on the same floor signal
#: that counts as worse than off.
WORSE = 2.0
#: Step of FxLMS where the model is wrong: one that is stable with the right model.
MODEL_MU = 0.01
#: name -> (update, what is wrong, the second from which a1 stays no worse than
#: feedforward off, as stated: measured on this machine with 3 s or half of it to spare:
#: runaways are chaotic, and another machine's rounding takes another path). mu_bar >= 2
#: is refused by design (eq. 45), so 19 times a stable step is the largest that can be
#: asked for. The MIMO FxLMS with 90 degrees of phase error creeps up slowly and is caught
#: when a1 stays sqrt(off_ratio) (2) times feedforward off.
SCENARIOS = {
    "fxlms_step_10x": ("fxlms", "mu_bar 1.0, ten times a stable step", 9),
    "fxlms_step_19x": ("fxlms", "mu_bar 1.9, 19 times a stable step", 7),
    "fxlms_sign_flipped": ("fxlms", f"P2hat with its sign flipped (mu_bar {MODEL_MU})", 7),
    "mfxrls_sign_flipped": ("mfxrls", "P2hat with its sign flipped", 7),
    "fxlms_lag_86deg": ("fxlms", f"P2hat 12 samples late: 86 degrees at 40 Hz (mu_bar {MODEL_MU})", 8),
    "mfxrls_lag_86deg": ("mfxrls", "P2hat 12 samples late: 86 degrees at 40 Hz", 5),
    "fxlms_gain_x5": ("fxlms", f"the plant's gain x5 in mid-run (mu_bar {MODEL_MU})", 4),
    "mfxrls_gain_x5": ("mfxrls", "the plant's gain x5 in mid-run", 7),
    "mimo_fxlms_step_10x": ("fxlms", "2x2 platform, 16 taps, mu_bar 1.0", 5),
    "mimo_fxlms_step_19x": ("fxlms", "2x2 platform, 16 taps, mu_bar 1.9", 5),
    "mimo_fxlms_sign_flipped": ("fxlms", f"2x2 platform, P2hat with its sign flipped (mu_bar {MODEL_MU})", 9),
    "mimo_mfxrls_sign_flipped": ("mfxrls", "2x2 platform, P2hat with its sign flipped", 6),
    "mimo_fxlms_lag_90deg": ("fxlms", "2x2 platform, P2hat's actuators 90 degrees late at the heave mode "
                             f"(mu_bar {MODEL_MU})", 27),
    "mimo_mfxrls_lag_90deg": ("mfxrls", "2x2 platform, P2hat's actuators 90 degrees late at the heave mode", 11),
    "mimo_fxlms_gain_x5": ("fxlms", f"2x2 platform, the plant's gain x5 in mid-run (mu_bar {MODEL_MU})", 4),
    "mimo_mfxrls_gain_x5": ("mfxrls", "2x2 platform, the plant's gain x5 in mid-run", 5),
}
#: Seconds of each run (the mid-run changes at half of it).
SECONDS = 40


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
    """a1's power per one-second block with feedforward on and off (a second loop frozen at
    w = 0 on the same floor signal and the same change), the samples on which u was
    non-finite, and the fault bits latched."""
    on, off = general_closed_loop(d, plant), general_closed_loop(d, plant)
    off.freeze()
    rng = np.random.default_rng(seed)
    fs = d.fs
    power, power_off, nonfinite = [], [], 0
    for c in range(seconds):
        if change is not None and c == seconds // 2:
            change(on)
            change(off)
        a0 = rng.standard_normal((d.n_ref, int(fs)))
        r, r_off = on.run(a0, decimate=0, record=True), off.run(a0, decimate=0, record=True)
        power.append(float(np.mean(np.sum(r["a1m"] ** 2, axis=0))))
        power_off.append(float(np.mean(np.sum(r_off["a1m"] ** 2, axis=0))))
        nonfinite += int(r["nonfinite_u"])
    return np.array(power) / np.array(power_off), nonfinite, int(on.faults_latched)


def contained_from(ratio) -> int | None:
    """The first second from which every block is no worse than feedforward off (None: the
    last block is worse)."""
    bad = np.flatnonzero(np.asarray(ratio) > WORSE)
    if bad.size and bad[-1] == len(ratio) - 1:
        return None
    return int(bad[-1]) + 1 if bad.size else 0


def _step(name: str, update: str):
    """mu_bar of a scenario (None: the update's default)."""
    if "step_10x" in name:
        return 1.0
    if "step_19x" in name:
        return 1.9
    return MODEL_MU if update == "fxlms" else None


def _gain_x5(plant, n_ref: int):
    """The change that puts in a loop the plant with its actuator inputs (after the n_ref
    floor inputs) 5 times as strong."""
    if hasattr(plant, "elements"):
        row = plant.elements[0]
        after = discrete_tf_matrix([[row[0].b, 5 * row[1].b]], [[row[0].a, row[1].a]], dt=plant.dt,
                                   delay=[[row[0].delay, row[1].delay]])
    else:
        scale = np.r_[np.ones(n_ref), 5 * np.ones(plant.B.shape[1] - n_ref)]
        after = StateSpace(plant.A, plant.B * scale, plant.C, plant.D * scale, plant.dt, "direct")
    m = to_lagged_modal(after).loop_arguments(n_ref)

    def change(loop):
        loop.set_plant(plant_a=m["plant_a"], plant_b=m["plant_b"], plant_c=m["plant_c"], plant_d=m["plant_d"])
    return change


def _platform_model(p: dict, name: str):
    """P2hat of the 2x2 platform: as it is, with its sign flipped, or with each actuator's
    Pade lag lengthened so that its phase at the heave mode is 90 degrees more."""
    from .any_plant import platform

    n = len(p["k"])
    tau = np.asarray(p["actuator_delay_s"], dtype=float)
    if "lag_90deg" in name:
        w = np.sqrt(np.sum(p["k"]) / p["m"])  # the heave mode, rad/s
        # (1 - s tau/2)/(1 + s tau/2) lags by 2 atan(w tau / 2): 90 degrees more
        tau = 2 / w * np.tan(np.arctan(w * tau / 2) + np.pi / 4)
    cont = platform(p["m"], p["J"], p["k"], p["l"], p["zeta"], p["blend_hz"], tau)
    sign = -1.0 if "sign_flipped" in name else 1.0
    return StateSpace(cont.A, cont.B[:, n:], sign * cont.C, sign * cont.D[:, n:])


def run_scenario(name: str, seconds: int = SECONDS) -> dict:
    """One scenario of SCENARIOS: a1 per second over feedforward off on the same floor signal
    (after the change, for the mid-run ones), what reached the plant, what was reported."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; the scenarios are {', '.join(SCENARIOS)}")
    update, what, within = SCENARIOS[name]
    mu = _step(name, update)
    step = {"mu_bar": mu} if mu is not None else {}
    change = None
    if name.startswith("mimo"):
        from .any_plant import _setup, example_parameters

        p = example_parameters()["coupled_2x2"]
        _, plant, *_ = _setup("coupled_2x2", p)
        d = design(_platform_model(p, name), fs=p["fs"], update=update, basis=TappedDelay(taps=16),
                   **step)
    else:
        plant, p2 = two_mode_plant()
        e = p2.elements[0][0]
        model = p2
        if "sign_flipped" in name:
            model = discrete_tf(-e.b, e.a, dt=1 / FS, delay=e.delay)
        elif "lag_86deg" in name:
            model = discrete_tf(e.b, e.a, dt=1 / FS, delay=e.delay + 12)
        d = design(model, update=update, basis=TappedDelay(taps=TAPS), **step)
    if name.endswith("gain_x5"):
        change = _gain_x5(plant, d.n_ref)
    ratio, nonfinite, latched = _blocks(d, plant, seconds, change)
    if change is not None:
        ratio = ratio[seconds // 2:]
    return {"update": update, "what": what, "within_s": within, "fs": d.fs, "a1_over_off": ratio.tolist(),
            "peak_a1_over_off": float(np.max(ratio)), "rose_above_off": rose_above_off(ratio, change is not None),
            "contained_from_s": contained_from(ratio), "nonfinite_u_samples": nonfinite,
            "diverged_reported": bool(latched & _core.FAULT_FLAGS["DIVERGED"])}


def rose_above_off(ratio, changed: bool) -> bool:
    """Whether a1 rose above feedforward off (a block above WORSE and above the one before
    it, or the first block of a run without a change): what the guard is to report. After a
    mid-run change, weights tuned for the old plant make a1 worse at once with any fixed
    controller; a1 falling back from there is the update recovering, not running away."""
    r = np.asarray(ratio)
    first = bool(r[0] > WORSE) and not changed
    return first or bool(np.any((r[1:] > WORSE) & (r[1:] > r[:-1])))


def contained(r: dict) -> bool:
    """A scenario's result holds what SCENARIOS states: a1 no worse than off from the stated
    second, the divergence reported wherever a1 rose above off, nothing non-finite on the
    plant."""
    return (r["contained_from_s"] is not None and r["contained_from_s"] <= r["within_s"]
            and (r["diverged_reported"] or not r["rose_above_off"]) and r["nonfinite_u_samples"] == 0)


def run_divergence_tests(seconds: int = SECONDS) -> dict:
    """Every scenario (results.json any_plant["divergence_tests"])."""
    return {name: run_scenario(name, seconds) for name in SCENARIOS}
