"""Robustness sweeps on Dask: the self-tuning controller against many perturbed plants.

Each case draws a true plant from the nominal model (``perturbed_model``: mounts and mass
off nominal by up to ``rel``), designs the controller from the nominal model (P2hat wrong,
as on a real machine), tunes it in closed loop on the true plant (white floor motion,
Sec. 5.4) and reports: the bias against the true plant's w* and against its discrete
optimum w_opt, the tail cost, whether the run stayed finite, and the transmissibility
reduction of the frozen controller against feedback only on the true plant, and what the
guard did: ``faults`` (the flags latched during the tuning, by name), ``held_samples`` and
``nonfinite_output_samples`` (samples with HOLDING and NONFINITE_OUTPUT, counted by the
guard of the single loop or of each lane). A case whose outputs were held on more than
simulate's MAX_HELD_FRACTION (1 %) of its samples is not ``judged``: its self-tuned bias
and reduction are NaN, as for a run that did not stay finite (SimulationResult.problem).

The nominal model is the paper's Appendix E model unless a case carries another
(``make_cases(..., model=...)``, ``hardmount sweep --model FILE``).

A case may carry a plant file's plant instead (``make_cases(..., plant=...)``, ``hardmount
sweep --plant FILE``): the true plant moves the nominal one's poles and zeros
(``perturbed_plant``: natural frequencies and damping ratios by up to ``rel``, real roots'
radii and every element's gain likewise; zeros at z = 1 and delays stay), the controller is
hardmount.design of the nominal P2hat and is tuned in the core's closed loop on the true
plant (one loop per case, delays on its delay lines). The lanes have delay lines too
(``Lanes(..., plant_lags=...)``) and run every update, but what hardmount.design picks for a
plant file's P2hat with a delay is not FeLMS (mfxrls or fxlms: FeLMS needs a biproper P2hat,
so no delay on u), and the lanes run such a controller lane by lane, no faster than one loop
per case (docs/kernel.md, "Many plants per call: lanes"). With no model there is no w*: the
biases are against the causal Wiener optimum of the design's basis on the true plant (of a1
for ``bias_vs_true_wstar``, of the update's own cost for ``bias_vs_wopt``), the
reductions are of the a1 power with white a0 (the tuned weights, and the "model-based"
optimum of the nominal plant frozen on the true one), predicted by the Wiener quadratic.

Cases run in batches (``batch`` per task): the nominal design is done once per worker
process, the per-plant work (the true plant's w* with the design's basis, its w_opt and
response) once per plant, and the batch's closed loops are tuned together in the core's
lanes (hardmount._core.Lanes: one kernel call runs every plant of the batch, each lane the
run ``simulate`` would give for that plant and seed, to rounding). Batches run on Dask:
local processes by default (one BLAS thread each), or a Dask scheduler address for a cluster
(``scheduler="tcp://host:8786"``); "threads" and "synchronous" are there for tests and
debugging. Every case is independent and seeded, so results depend neither on the scheduler
nor on the batching.
"""
from __future__ import annotations

import csv
import os
import time
from dataclasses import dataclass, field, fields
from functools import lru_cache
from pathlib import Path

import numpy as np

from .plant_forms import _whole

__all__ = ["SweepCase", "SweepResult", "evaluate_case", "evaluate_batch", "run_sweep", "make_cases", "batches",
           "tune_lanes", "lanes_realtime_factor_per_core", "perturbed_plant"]


@dataclass(frozen=True)
class SweepCase:
    seed: int
    rel: float = 0.1
    n: int = 5
    duration_s: float = 60.0
    mu_bar: float = 1e-3
    method: str = "bilinear"
    model: object = field(default=None, compare=False)  # nominal MechanicalModel; None: the paper's
    plant: object = field(default=None, compare=False)  # nominal plant-file Plant instead of a model

    def row(self) -> dict:
        """The case's settings as a result row: the model (or plant) by its name."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("model", "plant")}
        out["model"] = (self.plant.name or "plant file") if self.plant is not None else self.nominal().name
        return out

    def nominal(self):
        from .model import stewart_flexible

        return self.model if self.model is not None else stewart_flexible()


MAX_CASES = 100_000  # as the command line's --cases


def make_cases(n_cases: int, *, rel: float = 0.1, n: int = 5, duration_s: float = 60.0,
               mu_bar: float = 1e-3, method: str = "bilinear", first_seed: int = 0, model=None,
               plant=None) -> list[SweepCase]:
    """``n_cases`` seeded cases around the nominal ``model`` (default: the paper's) or the
    nominal ``plant`` (a hardmount.Plant of a plant file; not both)."""
    n_cases = _whole("n_cases", n_cases, 1, MAX_CASES, "cases", "MAX_CASES; run more in several sweeps")
    if not (0 <= rel < 1):
        raise ValueError(f"rel must be in [0, 1), got {rel}")
    if not (np.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s must be positive, got {duration_s}")
    if mu_bar is not None and not (0 < mu_bar < 2):  # refused here, not in every worker (None: the design's)
        raise ValueError(f"mu_bar must lie in (0, 2) (eq. 45), got {mu_bar}")
    if model is not None and plant is not None:
        raise ValueError("give a nominal model or a nominal plant, not both")
    if plant is not None and plant.n_ref == 0:
        raise ValueError("a sweep tunes against the floor's path a0 -> a1, and the plant file holds P2hat alone "
                         "(n_ref = 0): give a plant with its reference inputs (hardmount identify writes one)")
    return [SweepCase(first_seed + i, rel, n, duration_s, mu_bar, method, model, plant) for i in range(n_cases)]


def _moved_root(z: complex, rel: float, rng, dt: float, pole: bool) -> complex:
    """z with its natural frequency and damping ratio (a pair) or its radius (a real root)
    scaled by factors drawn from [1 - rel, 1 + rel]; a pole stays stable."""
    u1, u2 = rng.uniform(-rel, rel, 2)
    if dt == 0:  # continuous: s itself
        s = complex(z)
    elif abs(z.imag) <= 1e-12 * max(abs(z), 1.0):
        r = abs(z.real) * (1 + u1)
        if pole:
            r = min(r, 1 - 0.5 * (1 - abs(z.real)))  # halfway to the unit circle at most
        return complex(np.copysign(r, z.real))
    else:
        s = complex(np.log(z)) / dt
    if abs(s.imag) <= 1e-12 * max(abs(s), 1.0):
        out = s.real * (1 + u1)
        return complex(out if dt == 0 else np.exp(out * dt))
    wn = abs(s)
    zeta = -s.real / wn
    wn, zeta = wn * (1 + u1), float(np.clip(zeta * (1 + u2), -0.999, 0.999))
    s2 = complex(-zeta * wn, np.sign(s.imag) * wn * np.sqrt(1 - zeta ** 2))
    if dt and abs(s2.imag) * dt >= np.pi:  # the pair stays below the Nyquist frequency
        s2 = complex(s2.real, np.sign(s.imag) * 0.999 * np.pi / dt)
    return s2 if dt == 0 else complex(np.exp(s2 * dt))


def _moved_block(Ab: np.ndarray, move) -> np.ndarray:
    """A 1x1 or 2x2 block of a real modal form with its eigenvalues moved, in the block's own
    basis (A [vr, vi] = [vr, vi] [[s, w], [-w, s]] for a pair); a defective block (two
    samples of delay) is kept."""
    if Ab.shape == (1, 1):
        return np.array([[move(complex(Ab[0, 0]), True).real]])
    lam, V = np.linalg.eig(Ab)
    if abs(lam[0].imag) > 0:
        i = int(np.argmax(lam.imag))
        T = np.column_stack([V[:, i].real, V[:, i].imag])
        z = move(complex(lam[i].real, abs(lam[i].imag)), True)
        L = np.array([[z.real, abs(z.imag)], [-abs(z.imag), z.real]])
        return T @ L @ np.linalg.inv(T)
    if np.linalg.cond(V) > 1e8:
        return Ab
    return (V @ np.diag([move(complex(x.real), True).real for x in lam]) @ np.linalg.inv(V)).real


def perturbed_plant(plant, rel: float, seed: int):
    """A plant drawn around ``plant`` (a hardmount.Plant; module doc): every distinct pole
    and zero moved once (a shared mode moves alike in every element, a pair stays a pair),
    zeros at z = 1 and z = 0 kept, every element's gain (state space: every input row of B)
    scaled by 1 + U(-rel, rel). Seeded: the same seed gives the same plant."""
    from .lti import StateSpace
    from .plant_file import Plant
    from .plant_forms import DiscreteTf, discrete_tf_matrix, to_modal

    if not 0 <= rel < 1:
        raise ValueError(f"rel must be in [0, 1), got {rel}")
    rng = np.random.default_rng([int(seed), 20180301])
    sysn, dt = plant.system, plant.dt
    moved: dict = {}

    def move(z: complex, pole: bool) -> complex:
        if not pole and abs(z - 1) < 1e-6:  # a double zero at 1 comes out of np.roots 1e-8 off: made exact
            return 1.0 + 0j
        if not pole and abs(z) < 1e-12:
            return z
        key = (pole, round(z.real, 9), round(abs(z.imag), 9))
        if key not in moved:
            moved[key] = _moved_root(complex(z.real, abs(z.imag)), rel, rng, dt, pole)
        m = moved[key]
        return m if z.imag >= 0 else m.conjugate()

    if isinstance(sysn, DiscreteTf):
        B, A = [], []
        for row in sysn.elements:
            B.append([])
            A.append([])
            for e in row:
                zs = [move(complex(z), False) for z in e.zeros()]
                ps = [move(complex(z), True) for z in e.poles()]
                B[-1].append(list(e.b[0] * (1 + rng.uniform(-rel, rel)) * np.real(np.poly(zs)) if zs else
                                  e.b * (1 + rng.uniform(-rel, rel))))
                A[-1].append(list(np.real(np.poly(ps))) if ps else [1.0])
        system = discrete_tf_matrix(B, A, dt=dt, delay=sysn.delay, input_names=plant.input_names,
                                    output_names=plant.output_names)
    else:
        from scipy.sparse.csgraph import connected_components

        from .plant_forms import diagonal_block_sizes

        # state by state group: a chain at z = 0 (a delay) stays, the others in modal form, moved
        A2, B2, C2 = sysn.A.copy(), sysn.B.copy(), sysn.C.copy()
        n_groups, label = connected_components((sysn.A != 0) | (sysn.A != 0).T, directed=False)
        for g in range(n_groups):
            idx = np.flatnonzero(label == g)
            Ag = sysn.A[np.ix_(idx, idx)]
            if dt and not np.any(np.linalg.matrix_power(Ag, idx.size)):
                continue
            M = to_modal(StateSpace(Ag, sysn.B[idx], sysn.C[:, idx], np.zeros_like(sysn.D), sysn.dt, sysn.method))
            Am, Bm = M.A.copy(), M.B.copy()
            k = 0
            # the core's form: 1x1 and 2x2 diagonal blocks, chained one way where poles repeat
            # or a register feeds a mode; the blocks carry the poles, the chain links stay
            for size in diagonal_block_sizes(M.A):
                sl = slice(k, k + size)
                Am[sl, sl] = _moved_block(M.A[sl, sl], move)
                Bm[sl] *= 1 + rng.uniform(-rel, rel)
                k += size
            A2[np.ix_(idx, idx)], B2[idx], C2[:, idx] = Am, Bm, M.C
        system = StateSpace(A2, B2, C2, sysn.D, sysn.dt, sysn.method)
    return Plant(system, plant.n_ref, plant.input_names, plant.output_names, plant.name)


#: Frequencies of the transmissibility comparison (10-100 Hz).
REDUCTION_HZ = np.logspace(1, 2, 60)


def _reduction_db(design, P, w) -> float:
    """Median over 10-100 Hz of |T_FB| / |T_FF| (largest singular values, dB), frozen w, the
    true plant's response ``P`` (``modal_freqresp`` of its discrete plant at REDUCTION_HZ)."""
    from .experiment.protocol import frozen_controller

    f = REDUCTION_HZ
    nr = design.n_ref
    P1, P2 = P[:, :nr], P[:, nr:]
    K = frozen_controller(design, w).freqresp(f)
    C_ff, C_fb = K[:, :nr], -K[:, nr:]

    def mm(X, Y):
        return np.einsum("ijf,jkf->ikf", X, Y)

    S = np.moveaxis(np.linalg.inv(np.moveaxis(np.eye(design.n_sens)[:, :, None] + mm(P2, C_fb), -1, 0)), 0, -1)
    sv = lambda T: np.linalg.svd(np.moveaxis(T, -1, 0), compute_uv=False)[:, 0]  # noqa: E731
    return float(np.median(20 * np.log10(sv(mm(S, P1)) / sv(mm(S, P1 + mm(P2, C_ff))))))


#: Cases per task: a multiple of the kernel's lane group (8), small enough that 64 cases
#: give every one of a few workers several tasks.
BATCH = 8
#: Environment of worker processes: one BLAS/OpenMP thread each (a worker per core).
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _design(nominal, n: int, mu_bar: float, method: str):
    """Design work shared by every case of one nominal model and tuning: the controller
    designed from the nominal model, checked (hardmount.check_design), and its real-time
    controller."""
    from .selftuning.checks import check_nominal
    from .selftuning.design import design_self_tuning
    from .selftuning.simulate import build_controller

    design = design_self_tuning(nominal, n=n, mu_bar=mu_bar, method=method)
    check_nominal(design).raise_if_failed()
    return nominal, design, build_controller(design)


@lru_cache(maxsize=8)
def _shared(n: int, mu_bar: float, method: str):
    """:func:`_design` for the paper's model, once per worker process."""
    from .model import stewart_flexible

    return _design(stewart_flexible(), n, mu_bar, method)


def _tuning(c: SweepCase) -> tuple:
    """What cases must share to be tuned together: the nominal model or plant (the same
    object: cases of one task unpickle to one) and the tuning."""
    nominal = c.plant if c.plant is not None else c.model
    return (None if nominal is None else id(nominal), c.n, c.mu_bar, c.method, c.duration_s)


def _held(counts: dict, n_samples: int) -> bool:
    """Whether the guard held a run's outputs on more than simulate's MAX_HELD_FRACTION of
    its samples (HOLDING or NONFINITE_OUTPUT): such a run is not judged, as in simulate."""
    from .selftuning.simulate import MAX_HELD_FRACTION

    return any(counts.get(f, 0) > MAX_HELD_FRACTION * n_samples for f in ("HOLDING", "NONFINITE_OUTPUT"))


def _fault_columns(latched: int, counts: dict) -> dict:
    """A row's record of the guard (module doc)."""
    from . import _core

    return dict(faults=" ".join(_core.fault_names(int(latched))), held_samples=int(counts.get("HOLDING", 0)),
                nonfinite_output_samples=int(counts.get("NONFINITE_OUTPUT", 0)))


def _plant_optima(design, plant) -> tuple:
    """The Wiener optima of the design's basis on ``plant`` with white a0: of a1, and of the
    update's own cost (a1 for FxLMS and mfxrls, the filtered error F a1 otherwise)."""
    from .selftuning.general import lagged_plant
    from .selftuning.wiener import wiener_weights

    L = lagged_plant(plant.system, design.dt, design.method)
    nr = design.n_ref
    kw = dict(P1=lambda f: L.freqresp(f)[:, :nr], S=lambda f: L.freqresp(f)[:, nr:], dt=design.dt, n_freq=2**12)
    a1 = wiener_weights(design.kernel_arguments(), **kw)
    own = a1 if design.update in ("fxlms", "mfxrls") else wiener_weights(design.kernel_arguments(),
                                                             cost=design.error_filter_freqresp, **kw)
    return a1, own


def _evaluate_plant_group(group: list) -> dict:
    """Cases around one nominal plant (module doc), each tuned in its own closed loop: the
    design's update is not one the lanes run faster than that (module doc)."""
    from .plant_file import plant_design
    from .selftuning.analysis import average_relative_bias
    from .selftuning.simulate import simulate

    c0 = group[0]
    nominal = c0.plant
    design = plant_design(nominal, n=c0.n, mu_bar=c0.mu_bar, method=c0.method)
    _, nominal_own = _plant_optima(design, nominal)
    w_nominal = nominal_own.w  # the "model-based" weights: the nominal plant's optimum
    rows = {}
    for case in group:
        true = perturbed_plant(nominal, case.rel, case.seed)
        # the row judges a1 from the weights against the true plant's optimum, so the frozen
        # loop that simulate runs beside it for a1 without feedforward is not needed
        res = simulate(design, case.duration_s, plant=true.system, seed=case.seed, compare_off=False)
        finite = bool(np.all(np.isfinite(res.J)) and np.all(np.isfinite(res.w_final)))
        ok = finite and res.problem is None
        w = res.w_mean_tail if ok else None
        a1, own = _plant_optima(design, true)
        out = case.row()
        out.update(
            finite=finite,
            judged=ok,
            **_fault_columns(res.faults_latched, res.fault_counts),
            bias_vs_true_wstar=average_relative_bias(w, a1.w) if ok else float("nan"),
            bias_vs_wopt=average_relative_bias(w, own.w) if ok else float("nan"),
            nominal_error=average_relative_bias(w_nominal, own.w),
            J_tail=float(np.mean(res.J[-max(1, res.J.size // 10):])),
            reduction_db_selftuned=10 * np.log10(a1.J0 / a1.cost(w)) if ok else float("nan"),
            reduction_db_model_based=10 * np.log10(a1.J0 / a1.cost(w_nominal)),
        )
        rows[id(case)] = out
    return rows


def _plant_work(design, nominal, case: SweepCase) -> dict:
    """Design work once per plant: the true plant's own w* (with the design's basis, as its
    own design would give), its discrete modal form (what the lanes run) and that form's
    response at REDUCTION_HZ, and the discrete optimum w_opt of the nominal design on it."""
    from .discrete import modal_freqresp
    from .experiment.rig import perturbed_model
    from .selftuning.design import discrete_plant
    from .selftuning.wopt import optimal_weights

    true = perturbed_model(nominal, case.rel, case.seed)
    P = discrete_plant(true, design.fs, design.method)
    return {
        "w_star_true": design.w_star(true),
        "P": P,
        "P_response": modal_freqresp(P, REDUCTION_HZ),
        "w_opt": optimal_weights(design, true, n_freq=2**13).w_opt,
    }


def tune_lanes(design, controller, plants, seeds, duration_s: float, *, decimate: int = 64,
               chunk_s: float = 5.0):
    """Tune ``controller`` on every plant of ``plants`` (discrete modal StateSpace, the
    design's dt) at once in the core's lanes (hardmount._core.Lanes), lane i driven by the
    white floor motion of ``seeds[i]``: the same runs as ``simulate(design, duration_s,
    plant=..., seed=seeds[i])``, chunk for chunk. Returns (J, w_hist, w_final): J (K,
    n_blocks) e^T e averaged over each ``decimate`` block, w_hist (K, n_blocks, n_w),
    w_final (K, n_w), faults_latched (K,) the fault bits each lane raised, fault_counts (K
    dicts, {flag: samples})."""
    from . import _core

    stack = lambda name: np.stack([np.asarray(getattr(P, name), dtype=float) for P in plants])  # noqa: E731
    lanes = _core.Lanes(controller=controller, plant_a=stack("A"), plant_b=stack("B"), plant_c=stack("C"),
                        plant_d=stack("D"), seeds=[int(s) for s in seeds])
    n_total = int(round(duration_s * design.fs))
    chunk = max(decimate, int(round(chunk_s * design.fs)) // decimate * decimate)
    J_blocks, w_blocks, done = [], [], 0
    while done < n_total:
        m = min(chunk, n_total - done)
        out = lanes.run(m, decimate=decimate)
        J = out["J"]
        usable = J.shape[1] // decimate * decimate
        J_blocks.append(J[:, :usable].reshape(J.shape[0], -1, decimate).mean(axis=2))
        w_blocks.append(out["w_hist"])
        done += m
    return (np.concatenate(J_blocks, axis=1), np.concatenate(w_blocks, axis=1), lanes.weights,
            np.asarray(lanes.faults_latched, dtype=np.int64), lanes.fault_counts)


def evaluate_batch(cases) -> list[dict]:
    """Cases from their seeds alone (so a batch can run on any worker): the shared design
    once per process, the per-plant work once per plant, and every case of equal tuning
    (n, mu_bar, method, duration) tuned together in the lanes."""
    from .selftuning.analysis import average_relative_bias

    cases = list(cases)
    rows = {}
    groups: dict[tuple, list[SweepCase]] = {}
    for c in cases:
        groups.setdefault(_tuning(c), []).append(c)
    for (_, n, mu_bar, method, duration_s), group in groups.items():
        if group[0].plant is not None:
            rows.update(_evaluate_plant_group(group))
            continue
        model = group[0].model
        nominal, design, controller = (_shared(n, mu_bar, method) if model is None
                                       else _design(model, n, mu_bar, method))
        work = [_plant_work(design, nominal, c) for c in group]
        J, w_hist, w_final, latched, counts = tune_lanes(design, controller, [p["P"] for p in work],
                                                         [c.seed for c in group], duration_s)
        n_samples = int(round(duration_s * design.fs))
        w_star = design.w_star()
        for i, (case, p) in enumerate(zip(group, work)):
            finite = bool(np.all(np.isfinite(J[i])) and np.all(np.isfinite(w_final[i])))
            held = _held(counts[i], n_samples)
            ok = finite and not held
            k = max(1, int(round(0.1 * w_hist.shape[1])))
            w = w_hist[i, -k:].mean(axis=0)  # SimulationResult.w_mean_tail
            out = case.row()
            out.update(
                finite=finite,
                judged=ok,
                **_fault_columns(int(latched[i]), counts[i]),
                bias_vs_true_wstar=average_relative_bias(w, p["w_star_true"]) if ok else float("nan"),
                bias_vs_wopt=average_relative_bias(w, p["w_opt"]) if ok else float("nan"),
                nominal_error=average_relative_bias(w_star, p["w_star_true"]),
                J_tail=float(np.mean(J[i, -max(1, J.shape[1] // 10):])),
                reduction_db_selftuned=_reduction_db(design, p["P_response"], w) if ok else float("nan"),
                reduction_db_model_based=_reduction_db(design, p["P_response"], w_star),
            )
            rows[id(case)] = out
    return [rows[id(c)] for c in cases]


def evaluate_case(case: SweepCase) -> dict:
    """One case, from its seed alone (a batch of one)."""
    return evaluate_batch([case])[0]


def batches(cases, size: int = BATCH) -> list[list[SweepCase]]:
    """``cases`` in tasks of ``size``, cases of equal tuning together (they share lanes)."""
    if int(size) != size or size < 1:
        raise ValueError(f"batch size must be a positive integer, got {size!r}")
    key = _tuning
    order = sorted(cases, key=lambda c: (str(key(c)), c.seed))
    out, cur = [], []
    for c in order:
        if cur and (len(cur) == size or key(cur[0]) != key(c)):
            out.append(cur)
            cur = []
        cur.append(c)
    return out + [cur] if cur else out


@dataclass
class SweepResult:
    rows: list
    scheduler: str
    meta: dict = field(default_factory=dict)

    def __repr__(self) -> str:
        finite = sum(bool(r["finite"]) for r in self.rows)
        return f"SweepResult({len(self.rows)} cases, {finite} finite, scheduler {self.scheduler!r})"

    def column(self, name: str) -> np.ndarray:
        return np.array([r[name] for r in self.rows], dtype=float)

    def summary(self) -> dict:
        out = {"cases": len(self.rows), "finite": int(sum(r["finite"] for r in self.rows)),
               "judged": int(sum(r["judged"] for r in self.rows))}
        for k in ("bias_vs_true_wstar", "bias_vs_wopt", "reduction_db_selftuned", "reduction_db_model_based"):
            x = self.column(k)
            out[k] = {"median": float(np.nanmedian(x)), "worst": float(np.nanmax(x) if "bias" in k else np.nanmin(x))}
        return out

    def to_csv(self, path) -> Path:
        """One row per case, written whole or not at all (hardmount._files.write_atomic)."""
        import io

        from ._files import write_atomic

        fh = io.StringIO(newline="")
        w = csv.DictWriter(fh, fieldnames=list(self.rows[0]))
        w.writeheader()
        w.writerows(self.rows)
        return write_atomic(path, fh.getvalue().encode("utf-8"))

    def plot(self, label: str = "perturbed plants", **kwargs):
        """Histogram of the bias and self-tuned against model-based reduction, one point per
        case; ``label`` names the points, keywords go to the scatter call. Returns (fig, (ax_bias, ax_db))."""
        from .plots import legend_outside, new_figure

        fig, (a, b) = new_figure(1, 2, figsize=(9.0, 3.8))
        a.hist(self.column("bias_vs_true_wstar"), bins=max(5, len(self.rows) // 3), color="0.3")
        a.set_xlabel("average relative bias vs the true w*")
        a.set_ylabel("cases")
        b.scatter(self.column("reduction_db_model_based"), self.column("reduction_db_selftuned"),
                  **{"s": 12, "color": "k", "label": label, **kwargs})
        lo = float(np.nanmin([self.column("reduction_db_model_based").min(), 0.0]))
        hi = float(np.nanmax(self.column("reduction_db_selftuned")))
        b.plot([lo, hi], [lo, hi], color="0.6", lw=0.8, label="equal reduction")
        b.set_xlabel("reduction, model-based (nominal) [dB]")
        b.set_ylabel("reduction, self-tuned [dB]")
        for ax in (a, b):
            ax.grid(True, alpha=0.3)
        legend_outside(b, where="below")
        fig.suptitle(f"Robustness sweep: {len(self.rows)} perturbed plants (median 10-100 Hz vs feedback only)")
        return fig, (a, b)


def run_sweep(cases, *, scheduler: str = "processes", progress: bool = True, workers: int | None = None,
              batch: int = BATCH) -> SweepResult:
    """Evaluate ``cases`` on Dask, ``batch`` cases per task (:func:`evaluate_batch`).
    ``scheduler``: "processes" (local, default; ``workers`` processes, default one per core,
    each with one BLAS thread), "threads", "synchronous", or the address of a Dask scheduler
    (e.g. "tcp://10.0.0.5:8786"; start its workers with OMP_NUM_THREADS=1)."""
    cases = list(cases)
    if not cases:
        raise ValueError("no cases to run")
    if workers is not None and (int(workers) != workers or workers < 1):
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    tasks = batches(cases, batch)
    start = time.perf_counter()
    if scheduler in ("processes", "threads", "synchronous"):
        import dask

        from .progress import DaskProgress

        delayed = [dask.delayed(evaluate_batch)(t) for t in tasks]
        saved = {k: os.environ.get(k) for k in WORKER_ENV}
        if scheduler == "processes":
            os.environ.update(WORKER_ENV)  # inherited by the worker processes dask starts
        try:
            # counts finished tasks (one line each in a log), not Dask's 0.1 s redraws
            with DaskProgress(len(tasks), f"hardmount sweep ({len(cases)} cases)", "evaluate_batch",
                              enabled=progress):
                # chunksize=1: dask's process pool otherwise hands out tasks six at a time, so
                # with a few tasks one worker gets most of them
                extra = {"chunksize": 1} if scheduler == "processes" else {}
                parts = dask.compute(*delayed, scheduler=scheduler, num_workers=workers, **extra)
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
    elif ":" in scheduler:
        from distributed import Client, as_completed

        from .progress import Progress

        with Client(scheduler) as client:
            futures = client.map(evaluate_batch, tasks, pure=False)
            with Progress(len(tasks), f"hardmount sweep ({len(cases)} cases)", enabled=progress) as bar:
                n_done = 0
                for fut in as_completed(futures):
                    n_done += len(tasks[futures.index(fut)])
                    bar.advance(f"{n_done} of {len(cases)} cases done")
            parts = client.gather(futures)
    else:
        raise ValueError(f"scheduler must be processes, threads, synchronous or a scheduler address "
                         f"(host:port), got {scheduler!r}")
    rows = [r for part in parts for r in part]
    rows.sort(key=lambda r: r["seed"])
    seconds = time.perf_counter() - start
    plant_s = float(sum(c.duration_s for c in cases))
    return SweepResult(rows, scheduler, meta={"tasks": len(tasks), "batch": batch, "workers": workers,
                                              "seconds": seconds, "plant_seconds": plant_s})


def lanes_realtime_factor_per_core(*, n_lanes: int = 16, seconds: float = 2.0, n: int = 5,
                                   rel: float = 0.1, repeats: int = 3) -> dict:
    """Throughput of the core's lanes for the paper's plant (6x6, weak integrator of order
    ``n``, fs 6400 Hz): ``n_lanes`` perturbed plants tuned for ``seconds`` each in one
    hardmount._core.Lanes call (one thread), best of ``repeats``, in plant-seconds per
    second of that thread's CPU time (``lanes_realtime_factor_per_core``; on an idle core
    the same as per wall second, which ``lanes_realtime_factor_wall`` gives), with the
    single closed loop's (``ClosedLoop.run`` of one of the plants) timed alternately in the
    same run for comparison."""
    import time

    from . import _core
    from .experiment.rig import perturbed_model
    from .selftuning.design import discrete_plant
    from .selftuning.simulate import build_closed_loop, white_excitation

    if int(n_lanes) != n_lanes or n_lanes < 1:
        raise ValueError(f"n_lanes must be a positive integer, got {n_lanes!r}")
    if not (np.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds must be positive, got {seconds}")
    nominal, design, controller = _shared(n, 1e-3, "bilinear")
    models = [perturbed_model(nominal, rel, s) for s in range(n_lanes)]
    plants = [discrete_plant(m, design.fs, design.method) for m in models]
    m = int(round(seconds * design.fs))
    stack = lambda name: np.stack([np.asarray(getattr(P, name), dtype=float) for P in plants])  # noqa: E731
    a0, _, _ = white_excitation(design, seed=0)(m)

    def timed(f):
        t, c = time.perf_counter(), time.thread_time()
        f()
        return time.thread_time() - c, time.perf_counter() - t

    lanes_t, per_lane_t, single_t = [], [], []
    for _ in range(max(1, int(repeats))):
        for form, times in ((None, lanes_t), ("per_lane", per_lane_t)):
            lanes = _core.Lanes(controller=controller, plant_a=stack("A"), plant_b=stack("B"), plant_c=stack("C"),
                                plant_d=stack("D"), seeds=list(range(n_lanes)), form=form)
            times.append(timed(lambda: lanes.run(m, decimate=64)))
        loop = build_closed_loop(design, models[0])
        single_t.append(timed(lambda: loop.run(a0, decimate=64)))
    plant_s = n_lanes * m / design.fs
    best = _core.Lanes(controller=controller, plant_a=stack("A"), plant_b=stack("B"), plant_c=stack("C"),
                       plant_d=stack("D"), seeds=list(range(n_lanes))).form
    return {
        "lanes_realtime_factor_per_core": plant_s / min(t[0] for t in lanes_t),
        "lanes_realtime_factor_wall": plant_s / min(t[1] for t in lanes_t),
        "lanes_form": best,
        "lanes_per_lane_realtime_factor_per_core": plant_s / min(t[0] for t in per_lane_t),
        "single_loop_realtime_factor_per_core": (m / design.fs) / min(t[0] for t in single_t),
        "n_lanes": int(n_lanes),
        "group_lanes": int(lanes.group_lanes),
        "seconds": m / design.fs,
        "macs_per_lane_sample": int(loop.macs_per_sample()),
    }
