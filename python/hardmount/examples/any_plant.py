"""Shipped examples beyond the paper: plants that are not a MechanicalModel.

Parameters: python/hardmount/data/any_plant_examples.toml. Each example builds its plant
here, lets hardmount.design pick the update with its defaults (the delay-compensated
filtered-reference RLS for the two non-minimum-phase P2hat, the paper's FeLMS for the
paper's plant), records the one-line refusal of the update that cannot handle the plant
(FeLMS, or the hybrid for the paper's), tunes the picked design and FxLMS on the same plant
and basis in the core's closed loop (white a0, unit variance), and compares each with the
causal Wiener optimum of the cost it minimizes (hardmount.wiener_weights: a1 itself for
mfxrls and FxLMS, the filtered error for FeLMS) and the picked one also with the a1
optimum of its structure, from the a1 it leaves (recorded). Its step is swept around the
default (x 1/3, x 3) to say how far the default is from the best step.

- ``nmp_beam`` (SISO): a non-collocated beam, a zero pair in the right half-plane, an
  actuator delay of 2 samples, a tapped-delay basis of L = 200;
- ``coupled_2x2`` (MIMO): a platform whose two actuators lag by Pade delays, the paper's
  generalized FIR basis;
- ``paper_state_space`` (6x6): the paper's plant given as a plain state space, for which
  the design finds the double zero at s = 0 and builds the paper's FeLMS (the hybrid is
  refused: it cannot factor zeros on the unit circle).

Convergence is counted as the samples until a block mean of the learning curve J (the
update's own cost) first lies within 3 dB of that cost's Wiener optimum, and for a1 as
the samples until a block mean of a1^T a1 lies within 3 dB of its optimum; attenuations
are those of the final weights, frozen, predicted exactly by the Wiener quadratic.
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from importlib import resources

import numpy as np
import scipy.signal

from .. import _core
from ..lti import StateSpace
from ..plant_forms import as_state_space, discrete_tf_matrix, to_modal
from ..selftuning.entry import design
from ..spec import BASIS_SPECS, TappedDelay
from ..selftuning.general import general_closed_loop
from ..selftuning.simulate import MAX_HELD_FRACTION
from ..selftuning.wiener import wiener_weights

__all__ = ["EXAMPLES", "NON_MINIMUM_PHASE", "ExampleResult", "example_parameters", "run_example", "beam_paths", "platform"]

EXAMPLES = ("nmp_beam", "coupled_2x2", "paper_state_space")
# The two non-minimum-phase plants, for which mfxrls is picked (and the bench's entries:
# the paper's plant is benched as hardmount bench's main controller).
NON_MINIMUM_PHASE = EXAMPLES[:2]
N_FREQ = 2**12  # Wiener grid: 0.24 Hz at 2 kHz, against the beam modes 1.8 Hz wide


def example_parameters() -> dict:
    """The parameters of every example (data/any_plant_examples.toml)."""
    text = resources.files("hardmount").joinpath("data/any_plant_examples.toml").read_text()
    return tomllib.loads(text)


# -- the plants ---------------------------------------------------------------------------
def _beam_tf(p: dict, x_in: float):
    """Continuous (b, a) from a force at x_in to the blended sensor signal at x_sensor."""
    wb = 2 * np.pi * p["blend_hz"]
    num, den = np.zeros(1), np.ones(1)
    for i in range(1, p["n_modes"] + 1):
        wi = 2 * np.pi * p["f1_hz"] * i * i
        gain = np.sin(i * np.pi * x_in) * np.sin(i * np.pi * p["x_sensor"])  # modal mass 1 kg
        d = np.array([1.0, 2 * p["zeta"] * wi, wi * wi])
        num, den = np.polyadd(np.polymul(num, d), gain * den), np.polymul(den, d)
    return np.polymul([1.0, 2 * p["blend_zeta"] * wb, wb * wb], num), den


def beam_paths(p: dict):
    """(P1, P2) of the beam, discrete (bilinear), each delayed by ``delay_samples``: P1 from
    the disturbance force at x_disturbance, P2 from the actuator force; DiscreteTf 1 x 1."""
    fs, out = p["fs"], []
    for x in (p["x_disturbance"], p["x_actuator"]):
        b, a = scipy.signal.bilinear(*_beam_tf(p, x), fs)
        out.append(discrete_tf_matrix([[list(b / a[0])]], [[list(a / a[0])]], dt=1 / fs, delay=p["delay_samples"]))
    return tuple(out)


def platform(m, J, k, l, zeta, blend_hz, actuator_delay_s=None) -> StateSpace:
    """[a0 (n); u (n)] -> a1 (n), continuous, q = x - x0, n = len(k): heave and pitch of a
    platform on mounts at l, a1 = q'' + a0 + 2 0.7 w_b q' + w_b^2 q (biproper); each
    actuator's force lags by a first-order Pade delay of actuator_delay_s[j]."""
    n = len(k)
    T = np.vstack([np.ones(n), l]) if n == 2 else np.ones((1, 1))
    M = np.diag([m, J]) if n == 2 else np.array([[m]])
    K = T @ np.diag(k) @ T.T
    C = 2 * zeta / (2 * np.pi * 50.0) * K  # stiffness-proportional damping, zeta at 50 Hz
    Mi = np.linalg.inv(M)
    wb = 2 * np.pi * np.asarray(blend_hz[:n])
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Mi @ K, -Mi @ C]])
    B = np.hstack([np.vstack([np.zeros((n, n)), -np.eye(n)]), np.vstack([np.zeros((n, n)), Mi @ T])])
    Cy = np.hstack([-Mi @ K + np.diag(wb**2), -Mi @ C + np.diag(2 * 0.7 * wb)])
    D = np.hstack([np.zeros((n, n)), Mi @ T])
    sys = StateSpace(A, B, Cy, D)
    if actuator_delay_s is not None:
        p = 2.0 / np.asarray(actuator_delay_s, dtype=float)  # (p - s)/(p + s) = -1 + 2p/(s + p)
        Z = np.zeros((n, n))
        inputs = StateSpace(-np.diag(p), np.hstack([Z, np.eye(n)]), np.vstack([Z, np.diag(2 * p)]),
                            np.block([[np.eye(n), Z], [Z, -np.eye(n)]]))
        sys = sys * inputs
    return sys


# -- running an example --------------------------------------------------------------------
@dataclass(eq=False)
class ExampleResult:
    """What the report shows: the results.json entry and the two learning curves."""

    name: str
    summary: dict
    t_samples: np.ndarray  # block ends
    J: dict = field(default_factory=dict)  # update -> block means / its Wiener optimum


def _blocks(J: np.ndarray, block: int) -> np.ndarray:
    return J[: J.size // block * block].reshape(-1, block).mean(axis=1)


def held_at_start(run) -> int:
    """Samples at the start of a recorded closed-loop run on which the guard held the update
    (RECOVERING: the floor test's measuring phase, docs/guard-rails.md; the same for every
    filtered-reference update, none for FeLMS and the hybrid)."""
    mask = np.asarray(run["fault_mask"])
    free = np.flatnonzero((mask & _core.FAULT_FLAGS["RECOVERING"]) == 0)
    return int(free[0]) if free.size else int(mask.size)


def held_fraction(run) -> float:
    """The share of a closed-loop run's samples whose outputs the guard held (HOLDING) or
    found non-finite (NONFINITE_OUTPUT): beyond MAX_HELD_FRACTION the run's a1 and J are the
    bad-data policy's, and no convergence is read from them (SimulationResult.problem)."""
    counts, n = run["fault_counts"], max(1, np.asarray(run["J"]).size)
    return max(int(counts.get("HOLDING", 0)), int(counts.get("NONFINITE_OUTPUT", 0))) / n


def _samples_to_3db(blocks: np.ndarray, j_opt: float, block: int):
    hit = np.flatnonzero(blocks <= 10**0.3 * j_opt)
    return int((hit[0] + 1) * block) if hit.size else None


def _setup(name: str, p: dict):
    """(p2hat, plant for the closed loop, P1 and S responses, lookahead, design options)."""
    fs = p["fs"]
    if name == "nmp_beam":
        p1, p2 = beam_paths(p)
        la = int(p["lookahead_samples"])
        plant = to_modal(as_state_space(discrete_tf_matrix(
            [[p1.elements[0][0].b.tolist(), p2.elements[0][0].b.tolist()]],
            [[p1.elements[0][0].a.tolist(), p2.elements[0][0].a.tolist()]], dt=1 / fs, delay=p["delay_samples"])))

        def P1(f):
            return p1.freqresp(f) * np.exp(-2j * np.pi * np.asarray(f) / fs * la)

        return p2, plant, P1, p2.freqresp, la, dict(basis=TappedDelay(taps=int(p["fir_taps"])))
    if name == "paper_state_space":
        from ..controllers import SkyhookFeedback
        from ..model import stewart_flexible
        from ..plant import secondary_path_ss
        from ..selftuning.design import discrete_plant

        model = stewart_flexible()
        fb = SkyhookFeedback.for_model(model)
        plant = discrete_plant(model, fs, "bilinear")
        nr = model.n_floor
        opts = dict(a_hz=p["a_hz"], n=int(p["n"]), feedback=fb, n_ref=nr)
        probe = design(secondary_path_ss(model), fs=fs, **opts)
        P1o = StateSpace(plant.A, plant.B[:, :nr], plant.C, plant.D[:, :nr], plant.dt, "direct")
        P2o = StateSpace(plant.A, plant.B[:, nr:], plant.C, plant.D[:, nr:], plant.dt, "direct")

        def closed(X):
            def response(f):
                P2f, Cf = np.moveaxis(P2o.freqresp(f), -1, 0), np.moveaxis(probe.feedback_freqresp(f), -1, 0)
                Xf = np.moveaxis(X.freqresp(f), -1, 0)
                return np.moveaxis(np.linalg.solve(np.eye(P2f.shape[1]) + P2f @ Cf, Xf), 0, -1)
            return response

        return secondary_path_ss(model), plant, closed(P1o), closed(P2o), 0, opts
    cont = platform(p["m"], p["J"], p["k"], p["l"], p["zeta"], p["blend_hz"], p["actuator_delay_s"])
    n = len(p["k"])
    plant = to_modal(cont.discretize(1 / fs, "bilinear"))
    p2 = StateSpace(cont.A, cont.B[:, n:], cont.C, cont.D[:, n:])
    P1 = StateSpace(plant.A, plant.B[:, :n], plant.C, plant.D[:, :n], plant.dt, "direct")
    S = StateSpace(plant.A, plant.B[:, n:], plant.C, plant.D[:, n:], plant.dt, "direct")
    # P1 known: hardmount.design picks the basis from the a1 Wiener attenuation it allows.
    return p2, plant, P1.freqresp, S.freqresp, 0, dict(a_hz=p["a_hz"], n=int(p["n"]), disturbance=P1)


def run_example(name: str, quick: bool = False, seed: int = 0) -> ExampleResult:
    """Design, refusal, tuning and optimum of example ``name`` (one of EXAMPLES)."""
    if name not in EXAMPLES:
        raise ValueError(f"unknown example {name!r}; the examples are {EXAMPLES}")
    p = example_parameters()[name]
    fs, block = p["fs"], int(p["block"])
    p2hat, plant, P1, S, la, opts = _setup(name, p)
    picked = design(p2hat, fs=fs, **opts)
    # The others on the structure picked.
    fixed = {k: v for k, v in opts.items() if k != "disturbance"}
    fixed.update(basis=BASIS_SPECS[picked.basis].from_entries(picked.basis_entries or {}))
    refused = "hybrid" if picked.update == "felms" else "felms"
    try:
        design(p2hat, fs=fs, update=refused, **fixed)
        refusal = None
    except ValueError as err:
        refusal = str(err)
    n = int(p["quick_samples"] if quick else p["samples"])
    # FxLMS may run shorter where its filtered reference is expensive (the paper's plant)
    n_fx = int(p.get("fxlms_quick_samples" if quick else "fxlms_samples", n))
    x = np.random.default_rng(seed).standard_normal((picked.n_ref, max(n, n_fx) + la))
    out, curves = {}, {}
    # a1's own blocks a tenth as long: fast convergence shows within the first few (a block
    # mean of 200 samples of white-driven a1 scatters by some 10 %, well inside 3 dB)
    a1_block = max(block // 10, 100)
    plant_opt = wiener_weights(picked.kernel_arguments(), P1=P1, S=S, dt=1 / fs, cost="plant", n_freq=N_FREQ)

    def tune(d, m):
        a0_plant, a0_meas = (x[:, :m], x[:, la:la + m]) if la else (x[:, :m], None)
        run = general_closed_loop(d, plant).run(a0_plant, a0_override=a0_meas, decimate=0, record=True)
        if held_fraction(run) > MAX_HELD_FRACTION:
            return run, None  # the outputs were held: a1 says nothing of the tuning
        a1 = np.sum(np.asarray(run["a1m"]) ** 2, axis=0)
        return run, _samples_to_3db(_blocks(a1, a1_block), plant_opt.cost_min, a1_block)


    # FxLMS, the comparison, at the best step of a sweep: the first within 3 dB of the a1
    # optimum, else the one that took most off a1.
    fx_sweep, fx, best = {}, None, None
    for mu in p["fxlms_mu_bars"]:
        d = design(p2hat, fs=fs, update="fxlms", mu_bar=mu, **fixed)
        run, hit = tune(d, n_fx)
        att = float(10 * np.log10(plant_opt.J0 / plant_opt.cost(np.asarray(run["w_final"]))))
        fx_sweep[f"{mu:.4g}"] = dict(samples_to_3db_a1=hit, a1_attenuation_db=att)
        key = (hit if hit is not None else np.inf, -att)
        if best is None or key < best:
            best, fx = key, d
    for d, cost, m in ((picked, "plant" if picked.update in ("fxlms", "mfxrls") else "felms", n),
                       (fx, "plant", n_fx)):
        kw = d.kernel_arguments()
        opt = wiener_weights(kw, P1=P1, S=S, dt=1 / fs, cost=cost, n_freq=N_FREQ)
        run, to_3db_a1 = tune(d, m)
        blocks = _blocks(np.asarray(run["J"]), block)
        w = np.asarray(run["w_final"])
        judged = held_fraction(run) <= MAX_HELD_FRACTION
        out[d.update] = dict(opt=opt, w=w, to_3db=_samples_to_3db(blocks, opt.cost_min, block) if judged else None,
                                att=float(10 * np.log10(opt.J0 / opt.cost(w))), to_3db_a1=to_3db_a1,
                                held=held_at_start(run), faults=list(_core.fault_names(int(run["faults_latched"]))),
                                counts={k: int(v) for k, v in run["fault_counts"].items()},
                                held_fraction=held_fraction(run))
        curves[d.update] = blocks / opt.J0
    a, b = out[picked.update], out["fxlms"]
    # The default step against steps a factor 3 either way (mu_bar < 2 for every update).
    swept = {}
    for factor in (1 / 3, 3.0):
        mu = picked.mu_bar * factor
        if mu < 2.0:
            swept[f"{mu:.4g}"] = tune(design(p2hat, fs=fs, update=picked.update, mu_bar=mu, **fixed), n)[1]
    swept[f"{picked.mu_bar:.4g}"] = a["to_3db_a1"]
    reached = [v for v in swept.values() if v is not None]
    ratio = (a["to_3db_a1"] / min(reached)) if reached and a["to_3db_a1"] is not None else None
    summary = {
        "update": picked.update,
        "basis": picked.basis,
        "n_weights": int(picked.n_weights),
        "attenuation_db": a["att"],
        "wiener_db": a["opt"].attenuation_db,
        "fxlms_attenuation_db": b["att"],
        "fxlms_wiener_db": b["opt"].attenuation_db,
        "samples_to_3db": a["to_3db"],
        "fxlms_samples_to_3db": b["to_3db"],
        "samples_run": n,
        "fxlms_samples_run": n_fx,
        "plant_attenuation_db": float(10 * np.log10(plant_opt.J0 / plant_opt.cost(a["w"]))),
        "a1_attenuation_db": float(10 * np.log10(plant_opt.J0 / plant_opt.cost(a["w"]))),
        "a1_wiener_db": plant_opt.attenuation_db,
        "samples_to_3db_a1": a["to_3db_a1"],
        "fxlms_samples_to_3db_a1": b["to_3db_a1"],
        "guard_held_samples": a["held"],
        "fxlms_guard_held_samples": b["held"],
        "guard_faults": a["faults"],
        "guard_fault_counts": a["counts"],
        "guard_held_fraction": a["held_fraction"],
        "fxlms_guard_faults": b["faults"],
        "fxlms_guard_fault_counts": b["counts"],
        "fxlms_guard_held_fraction": b["held_fraction"],
        "fxlms_mu_bar": float(fx.mu_bar),
        "fxlms_sweep": fx_sweep,
        "mu_bar": float(picked.mu_bar),
        "samples_to_3db_a1_by_mu_bar": swept,
        "default_vs_best_step_samples_ratio": ratio,
        "picked": picked.picked,
        "refused_update": refused,
        "refusal": refusal,
        "macs_per_sample": int(_core_macs(picked)),
        "fxlms_macs_per_sample": int(_core_macs(fx)),
    }
    t = (np.arange(curves[picked.update].size) + 1) * block
    return ExampleResult(name, summary, t, curves)


def _core_macs(d) -> int:

    return _core.SelfTuningController(**d.kernel_arguments()).macs_per_sample()
