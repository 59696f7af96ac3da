"""Robustness sweeps on Dask: the self-tuning controller against many perturbed plants.

Each case draws a true plant from the nominal model (``perturbed_model``: mounts and mass
off nominal by up to ``rel``), designs the controller from the nominal model (P2hat wrong,
as on a real machine), tunes it in closed loop on the true plant (white floor motion,
Sec. 5.4) and reports: the bias against the true plant's w* and against its discrete
optimum w_opt, the tail cost, whether the run stayed finite, and the transmissibility
reduction of the frozen controller against feedback only on the true plant.

The nominal model is the paper's Appendix E model unless a case carries another
(``make_cases(..., model=...)``, ``hardmount sweep --model FILE``).

Cases run on Dask: local processes by default, or a Dask scheduler address for a cluster
(``scheduler="tcp://host:8786"``); "threads" and "synchronous" are there for tests and
debugging. Every case is independent and seeded, so results do not depend on the scheduler.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

__all__ = ["SweepCase", "SweepResult", "evaluate_case", "run_sweep", "make_cases"]


@dataclass(frozen=True)
class SweepCase:
    seed: int
    rel: float = 0.1
    n: int = 5
    duration_s: float = 60.0
    mu_bar: float = 1e-3
    method: str = "bilinear"
    model: object = field(default=None, compare=False)  # nominal MechanicalModel; None: the paper's

    def row(self) -> dict:
        """The case's settings as a result row: the model by its name."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "model"}
        out["model"] = self.nominal().name
        return out

    def nominal(self):
        from .model import stewart_flexible

        return self.model if self.model is not None else stewart_flexible()


def make_cases(n_cases: int, *, rel: float = 0.1, n: int = 5, duration_s: float = 60.0,
               mu_bar: float = 1e-3, method: str = "bilinear", first_seed: int = 0, model=None) -> list[SweepCase]:
    """``n_cases`` seeded cases around the nominal ``model`` (default: the paper's)."""
    if n_cases < 1:
        raise ValueError(f"n_cases must be >= 1, got {n_cases}")
    return [SweepCase(first_seed + i, rel, n, duration_s, mu_bar, method, model) for i in range(n_cases)]


def _reduction_db(design, true_model, w) -> float:
    """Median over 10-100 Hz of |T_FB| / |T_FF| (largest singular values, dB), frozen w, true plant."""
    from .discrete import modal_freqresp
    from .experiment.protocol import frozen_controller
    from .selftuning.design import discrete_plant

    f = np.logspace(1, 2, 60)
    P = modal_freqresp(discrete_plant(true_model, design.fs, design.method), f)
    nr = design.n_ref
    P1, P2 = P[:, :nr], P[:, nr:]
    K = frozen_controller(design, w).freqresp(f)
    C_ff, C_fb = K[:, :nr], -K[:, nr:]

    def mm(X, Y):
        return np.einsum("ijf,jkf->ikf", X, Y)

    S = np.moveaxis(np.linalg.inv(np.moveaxis(np.eye(design.n_sens)[:, :, None] + mm(P2, C_fb), -1, 0)), 0, -1)
    sv = lambda T: np.linalg.svd(np.moveaxis(T, -1, 0), compute_uv=False)[:, 0]  # noqa: E731
    return float(np.median(20 * np.log10(sv(mm(S, P1)) / sv(mm(S, P1 + mm(P2, C_ff))))))


def evaluate_case(case: SweepCase) -> dict:
    """One case, from its seed alone (so it can run on any worker)."""
    from .experiment.rig import perturbed_model
    from .selftuning.analysis import average_relative_bias
    from .selftuning.design import design_self_tuning
    from .selftuning.simulate import simulate
    from .selftuning.wopt import optimal_weights

    nominal = case.nominal()
    true = perturbed_model(nominal, case.rel, case.seed)
    design = design_self_tuning(nominal, n=case.n, mu_bar=case.mu_bar, method=case.method)
    true_design = design_self_tuning(true, n=case.n, mu_bar=case.mu_bar, method=case.method)
    run = simulate(design, case.duration_s, plant=true, seed=case.seed)
    finite = bool(np.all(np.isfinite(run.J)) and np.all(np.isfinite(run.w_final)))
    w = run.w_mean_tail
    w_opt = optimal_weights(design, true, n_freq=2**13).w_opt
    out = case.row()
    out.update(
        finite=finite,
        bias_vs_true_wstar=average_relative_bias(w, true_design.w_star()) if finite else float("nan"),
        bias_vs_wopt=average_relative_bias(w, w_opt) if finite else float("nan"),
        nominal_error=average_relative_bias(design.w_star(), true_design.w_star()),
        J_tail=float(np.mean(run.J[-max(1, len(run.J) // 10):])),
        reduction_db_selftuned=_reduction_db(design, true, w) if finite else float("nan"),
        reduction_db_model_based=_reduction_db(design, true, design.w_star()),
    )
    return out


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
        out = {"cases": len(self.rows), "finite": int(sum(r["finite"] for r in self.rows))}
        for k in ("bias_vs_true_wstar", "bias_vs_wopt", "reduction_db_selftuned", "reduction_db_model_based"):
            x = self.column(k)
            out[k] = {"median": float(np.nanmedian(x)), "worst": float(np.nanmax(x) if "bias" in k else np.nanmin(x))}
        return out

    def to_csv(self, path) -> Path:
        path = Path(path)
        with path.open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(self.rows[0]))
            w.writeheader()
            w.writerows(self.rows)
        return path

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


def run_sweep(cases, *, scheduler: str = "processes", progress: bool = True) -> SweepResult:
    """Evaluate ``cases`` on Dask. ``scheduler``: "processes" (local, default), "threads",
    "synchronous", or the address of a Dask scheduler (e.g. "tcp://10.0.0.5:8786")."""
    cases = list(cases)
    if not cases:
        raise ValueError("no cases to run")
    if scheduler in ("processes", "threads", "synchronous"):
        import dask

        from .progress import DaskProgress

        tasks = [dask.delayed(evaluate_case)(c) for c in cases]
        # counts finished cases (one line each in a log), not Dask's 0.1 s redraws
        with DaskProgress(len(cases), "hardmount sweep", "evaluate_case", enabled=progress):
            rows = list(dask.compute(*tasks, scheduler=scheduler))
    elif ":" in scheduler:
        from distributed import Client, as_completed

        from .progress import Progress

        with Client(scheduler) as client:
            futures = client.map(evaluate_case, cases, pure=False)
            with Progress(len(cases), "hardmount sweep", enabled=progress) as bar:
                for n_done, _ in enumerate(as_completed(futures), 1):
                    bar.advance(f"{n_done} of {len(cases)} done")
            rows = client.gather(futures)
    else:
        raise ValueError(f"scheduler must be processes, threads, synchronous or a scheduler address "
                         f"(host:port), got {scheduler!r}")
    rows.sort(key=lambda r: r["seed"])
    return SweepResult(rows, scheduler)
