"""Beyond the paper: the shipped examples for plants that are not a MechanicalModel
(python/hardmount/examples/any_plant.py) and the identified rig
(python/hardmount/examples/identified_rig.py), as a report section and results.json
"any_plant"."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..examples.any_plant import EXAMPLES, example_parameters, run_example
from ..examples.divergence import SECONDS, contained, run_divergence_tests
from ..examples.identified_rig import run_identified_example
from .claims import Claim

__all__ = ["AnyPlantStudy", "run_any_plant_study", "INTRO", "IDENTIFIED_INTRO", "DIVERGENCE_INTRO", "N_STEPS"]

DIVERGENCE_INTRO = (
    "Runaways, judged by a1 against feedforward off on the same floor signal (hardmount.examples.divergence; "
    "docs/guard-rails.md, 'Worse than feedforward off'): a two-mode SISO plant (40 and 230 Hz, 2 samples of "
    f"actuator delay, 2 kHz, 32 taps) and the 2x2 platform (16 taps), {SECONDS} s each in one-second blocks, the "
    "guard's defaults.")

# progress steps of the study: one per example, one for the identified rig
N_STEPS = len(EXAMPLES) + 2

TITLES = {
    "nmp_beam": "SISO beam, non-collocated (a zero pair in the right half-plane), 2-sample actuator delay",
    "coupled_2x2": "2x2 coupled platform, actuators lagging by Pade delays (zeros at z = 3 and 2)",
    "paper_state_space": "the paper's 6x6 plant given as a plain continuous state space",
}

INTRO = (
    "Plants that are not a MechanicalModel, built in code from python/hardmount/data/any_plant_examples.toml, "
    "each designed by hardmount.design with every default. For a P2hat it picks an update whose fixed point is "
    "the causal Wiener optimum of a1 itself: the delay-compensated filtered-reference RLS (mfxrls: the "
    "feedforward's modelled part taken out of a1 and the current weights' put back, so that the full RLS step "
    "applies whatever the delay; docs/kernel.md, 'Update algorithms and their fixed points'). FeLMS and the "
    "hybrid minimize a filtered error whose optimum on a finite structure is not a1's. The beam keeps the "
    "tapped-delay line of 200 its parameters give; the 2x2 platform's basis is picked from its P1: the shortest "
    "tapped-delay line within 0.5 dB of the best a1 Wiener attenuation tried. FxLMS tunes the same basis on the "
    "same plant for comparison, at the best step of a sweep. White a0 of unit variance; 'a1 dB' is what the "
    "final weights take off a1 against the causal Wiener optimum of a1 for the structure (an independent "
    "frequency-domain computation); convergence is counted as the samples until a block mean of a1^T a1 first "
    "lies within 3 dB of that optimum; the default step is compared with steps a factor 3 either way. The "
    "beam's reference sensor measures the disturbance 10 samples before it reaches the beam. The paper's own "
    "plant given as a plain state space gets the paper's FeLMS with its three banks, the same error filter, "
    "weights and bias as the MechanicalModel path (tests/test_paper_state_space.py). Its fixed point is its filtered cost's, "
    "which on this structure is not exactly a1's: the table shows how far the tuned FeLMS lands from the a1 "
    "optimum of the same structure (the flexible plant's internal modes are not held by the weak-integrator "
    "structure, so the weighting moves the optimum). The hybrid is refused for it (the "
    "accelerometers' zeros at z = 1 have no outer factor) and its FxLMS, at 40 000 multiply-adds a sample, runs "
    "two thirds of FeLMS's span."
)

IDENTIFIED_INTRO = (
    "Your identified plant, end to end (python/hardmount/examples/identified_rig.py): a rig at 4000 Hz whose "
    "actuator path has the accelerometer's two zeros at z = 1, a delay of 4 samples and a zero at z = 5/3, "
    "outside the unit circle. Its recording (feedforward off: white floor motion, a random binary excitation on "
    "the actuator, 5 % sensor noise on a1) is identified by hardmount.identify (fit on the held-out last 30 %, "
    "against the 95.0 % the noise allows), P2hat compared with the true P2 over 1 Hz to 0.95 fs/2; "
    "hardmount.design(P2hat, disturbance=P1hat) with every other default, tuned on the TRUE plant, beside the "
    "same with the design of the true P2; attenuations of a1 from the final weights, frozen, on the true plant. "
    "The tuned controller is exported, the file loaded back and stepped beside the in-memory controller "
    "(tests/c/check_example.py steps the same file from C)."
)

# The examples whose shortened run (quick_samples) ends before the picked update converges,
# so that --quick cannot judge their claims (within 1 dB of the optimum, faster than FxLMS):
# the paper's own plant and FeLMS, whose damping half of W converges last (Sec. 5.4, Fig. 8).
# The other examples' shortened runs converge and are judged.
SLOW = {"paper_state_space": "the paper's FeLMS takes tens of seconds to converge on its own plant (Sec. 5.4, Fig. 8)"}


def _needs_full_run(name: str) -> str:
    if name not in SLOW:
        return ""
    p = example_parameters()[name]
    return (f"its shortened run is {p['quick_samples'] / p['fs']:g} s ({int(p['quick_samples'])} samples), "
            f"the full one {p['samples'] / p['fs']:g} s, and {SLOW[name]}")


@dataclass
class AnyPlantStudy:
    examples: dict
    figures: dict = field(default_factory=dict)
    claims: list = field(default_factory=list)
    identified: dict | None = None
    divergence: dict | None = None

    def results(self) -> dict:
        extra = {"identified_rig": self.identified} if self.identified is not None else {}
        if self.divergence is not None:
            extra["divergence_tests"] = self.divergence
        return {"any_plant": {**self.examples, **extra}}

    def divergence_table(self):
        head = ["scenario", "update", "what is wrong", "peak a1 / off (one-second block)", "a1 / off, last second",
                "no worse than off from [s] (stated)", "DIVERGED reported", "non-finite u"]
        rows = [[name, r["update"], r["what"], f"{r['peak_a1_over_off']:.3g}", f"{r['a1_over_off'][-1]:.3g}",
                 ("never" if r["contained_from_s"] is None else str(r["contained_from_s"])) + f" ({r['within_s']})",
                 "yes" if r["diverged_reported"] else ("no" if r["rose_above_off"] else "no (a1 never rose above off)"),
                 str(r["nonfinite_u_samples"])]
                for name, r in self.divergence.items()]
        return head, rows

    def identified_table(self):
        r = self.identified
        head = ["example", "held-out fit [%] (noise floor)", "delays, zeros at z = 1 found (P2)",
                "P2hat vs P2 [dB, deg]", "picked", "a1 [dB]: identified P2hat / true P2 / Wiener",
                "samples to 3 dB of a1", "controller file stepped vs in memory"]
        rows = [[f"identified_rig: {r['fs']:g} Hz, {r['record_s']:g} s recording",
                 f"{r['fit_percent']:.2f} ({r['fit_noise_floor_percent']:.2f})",
                 f"{r['orders']['delay'][1]} (true {r['true_delay'][1]}), {r['orders']['zeros_at_one'][1]}",
                 f"{r['p2_frf_error_db']:.3f}, {r['p2_frf_phase_error_deg']:.2f}",
                 f"{r['update']}, {r['basis']}, {r['n_weights']}",
                 f"{r['a1_attenuation_db']:.2f} / {r['a1_attenuation_true_p2_db']:.2f} / {r['a1_wiener_db']:.2f}",
                 f"{r['samples_to_3db_a1']}",
                 f"{r['step_samples']} samples, max diff {r['step_max_rel_diff']:.3g} of max |u|"]]
        return head, rows

    def table(self):
        head = ["example", "picked", "basis, weights", "a1 / a1 Wiener [dB]", "FxLMS a1 [dB] (best step)",
                "samples to 3 dB of a1: picked, FxLMS (of them held by the guard at the start)",
                "default step / best swept [samples]", "refused"]
        rows = []
        for name, r in self.examples.items():
            fx = r["fxlms_samples_to_3db_a1"]
            fx_text = (f"{fx}" if fx is not None else f"not within {r['fxlms_samples_run']}") + \
                f" ({r['guard_held_samples']}, {r['fxlms_guard_held_samples']})"
            ratio = r["default_vs_best_step_samples_ratio"]
            rows.append([f"{name}: {TITLES[name]}", r["update"], f"{r['basis']}, {r['n_weights']}",
                         f"{r['a1_attenuation_db']:.1f} / {r['a1_wiener_db']:.1f}",
                         f"{r['fxlms_attenuation_db']:.1f} (mu_bar {r['fxlms_mu_bar']:g})",
                         f"{r['samples_to_3db_a1']}, {fx_text}",
                         f"{ratio:.2f}" if ratio is not None else "n/a", r["refusal"] or "no"])
        return head, rows


def _ratio(r: dict):
    """FxLMS's samples of adaptation to 3 dB of the a1 optimum over the picked update's,
    or its lower bound when FxLMS did not get there. Samples of adaptation: after the
    guard's measuring phase, which holds every filtered-reference update for the same
    samples at the start (`guard_held_samples`; docs/guard-rails.md, the floor test)."""
    if r["samples_to_3db_a1"] is None:
        return None, None
    own = max(r["samples_to_3db_a1"] - r["guard_held_samples"], 1)
    if r["fxlms_samples_to_3db_a1"] is not None:
        return (r["fxlms_samples_to_3db_a1"] - r["fxlms_guard_held_samples"]) / own, None
    return None, (r["fxlms_samples_run"] - r["fxlms_guard_held_samples"]) / own


def run_any_plant_study(quick: bool = False, progress=None) -> AnyPlantStudy:
    from ..plots import new_figure

    examples, curves = {}, {}
    for name in EXAMPLES:
        if progress is not None:
            progress.step(f"beyond the paper: {name}")
        res = run_example(name, quick=quick)
        r = dict(res.summary)
        r["fxlms_ratio"], r["fxlms_ratio_lower_bound"] = _ratio(r)
        examples[name] = r
        curves[name] = res
    if progress is not None:
        progress.step("beyond the paper: identified_rig")
    ident = run_identified_example(quick=quick)
    if progress is not None:
        progress.step("beyond the paper: divergence tests")
    divergence = run_divergence_tests()
    fig, axes = new_figure(ncols=len(EXAMPLES), figsize=(13, 3.6))
    for ax, name in zip(np.atleast_1d(axes), EXAMPLES):
        res, r = curves[name], examples[name]
        for alg, style in ((r["update"], dict(color="C0")), ("fxlms", dict(color="C3"))):
            J = res.J[alg]  # FxLMS may run shorter: its own sample axis, same block
            ax.semilogx(res.t_samples[0] * (np.arange(J.size) + 1), 10 * np.log10(J), label=alg, **style)
            opt = r["wiener_db"] if alg == r["update"] else r["fxlms_wiener_db"]
            ax.axhline(-opt, ls="--", lw=0.8, **style)
        ax.set_title(name, fontsize="small")
        ax.set_xlabel("samples")
        ax.set_ylabel("J / J(0) [dB] (own cost)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize="small")
    caption = ("Learning curves (block means of each update's own cost, a1 itself for mfxrls and FxLMS, relative "
               "to its untuned value) of the picked update and of FxLMS (at the best step of its sweep) on the same "
               "plant and basis; dashed: the causal Wiener optimum of each cost.")
    claims = []
    for name, r in examples.items():
        # An update whose fixed point is a1's is judged on a1; the paper's FeLMS on its own
        # cost (its fixed point; the table gives what it leaves of a1's optimum).
        own = r["update"] not in ("mfxrls", "fxlms")
        gap = (r["wiener_db"] - r["attenuation_db"]) if own else (r["a1_wiener_db"] - r["a1_attenuation_db"])
        of = "of its own cost" if own else "of a1 for the structure picked"
        claims.append(Claim(f"any_plant_{name}_wiener", f"{name}: with every default, the tuned {r['update']} "
                            f"lies within 1 dB of the causal Wiener optimum {of}", {"gap_db": gap}, "gap_db <= 1",
                            bool(gap <= 1.0), "Beyond the paper", needs_full_run=_needs_full_run(name)))
        # The fast update is to be ten times sooner; the paper's FeLMS, sooner.
        times = 10 if r["update"] == "mfxrls" else 1
        ratio, bound = r["fxlms_ratio"], r["fxlms_ratio_lower_bound"]
        if ratio is not None:
            faster = ratio >= times if times > 1 else ratio > 1
        else:
            faster = bound is not None and bound >= times
        sooner = "at least 10 times sooner" if times > 1 else "sooner"
        claims.append(Claim(f"any_plant_{name}_faster", f"{name}: the {r['update']} gets within 3 dB of the a1 "
                            f"optimum {sooner} than FxLMS at the best step of a sweep", {
                                "samples_to_3db_a1": r["samples_to_3db_a1"],
                                "fxlms_samples_to_3db_a1": r["fxlms_samples_to_3db_a1"],
                                "fxlms_samples_run": r["fxlms_samples_run"],
                                "guard_held_samples": r["guard_held_samples"],
                                "fxlms_guard_held_samples": r["fxlms_guard_held_samples"]},
                            f"fxlms_samples_to_3db_a1 {'>= 10' if times > 1 else '>'} samples_to_3db_a1, each counted "
                            "after the guard's measuring phase (guard_held_samples) (FxLMS none within a run of at "
                            f"least {'10 ' if times > 1 else ''}samples_to_3db_a1 counts as more)",
                            bool(faster), "Beyond the paper", unit="samples", needs_full_run=_needs_full_run(name)))
    claims += [
        Claim("any_plant_identified_rig_p2hat", "identified_rig: tuned with the P2hat hardmount.identify finds in the "
              "rig's recording, a1 lies within 1 dB of tuned with the true P2 (both on the true plant)",
              {"a1_attenuation_db": ident["a1_attenuation_db"],
               "a1_attenuation_true_p2_db": ident["a1_attenuation_true_p2_db"]},
              "|a1_attenuation_true_p2_db - a1_attenuation_db| <= 1",
              bool(abs(ident["identified_vs_true_db"]) <= 1.0), "Beyond the paper"),
        Claim("any_plant_identified_rig_file", "identified_rig: the exported controller file, loaded back, steps "
              f"like the in-memory controller (to {ident['step_rtol']:g} of max |u|)",
              {"step_max_rel_diff": ident["step_max_rel_diff"]}, f"step_max_rel_diff <= {ident['step_rtol']:g}",
              bool(ident["step_matches"]), "Beyond the paper", unit="of max |u|"),
    ]
    bad = [n for n, r in divergence.items() if not contained(r)]
    nonfinite = sum(r["nonfinite_u_samples"] for r in divergence.values())
    claims.append(Claim(
        "any_plant_divergence_contained", "Check (not a claim of the paper): every runaway scenario, SISO and MIMO, "
        "FxLMS and mfxrls (a step 10 and 19 times a stable one; P2hat with its sign flipped; P2hat with about 90 "
        "degrees of phase error at the dominant mode; the plant's gain x5 in mid-run) leaves a1 no worse than "
        "feedforward off from the second stated for it on, is reported where a1 was worse, and puts nothing "
        "non-finite on the plant",
        {"not_contained": bad, "nonfinite_u_samples": nonfinite}, "not_contained empty, nonfinite_u_samples == 0",
        bool(not bad and nonfinite == 0), "Beyond the paper",
        "hardmount.examples.divergence; the table gives each scenario's peak, and docs/guard-rails.md the tests "
        "that catch each (the off test, the floor test)."))
    return AnyPlantStudy(examples, {"any_plant": (fig, caption)}, claims, ident, divergence)
