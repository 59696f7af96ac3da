"""Closed-loop simulation of the self-tuning controller (Sec. 5.4), run in the Rust core."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.signal

from .. import _core
from ..model import MechanicalModel
from ..plant_forms import as_state_space, to_lagged_modal
from ..progress import Progress
from .analysis import average_relative_bias
from .checks import check_nominal
from .design import SelfTuningDesign, discrete_plant
from .general import general_closed_loop, lagged_plant

__all__ = ["SimulationResult", "simulate", "white_excitation", "build_controller", "build_closed_loop",
           "MAX_SAMPLES", "MAX_HELD_FRACTION"]

#: The longest run simulate takes, in samples (duration_s * fs): 4.3 hours at the paper's
#: 6.4 kHz, some forty times the longest study of the report, and a minute or two of run
#: time; the histories it keeps stay within some hundreds of MB. Longer runs are refused
#: before anything is built.
MAX_SAMPLES = 100_000_000
#: A run whose outputs the guard held (HOLDING) or found non-finite (NONFINITE_OUTPUT) on
#: more than this fraction of its samples is not judged: the outputs were the bad-data
#: policy's, not the controller's, so no attenuation, bias or convergence is read from it.
MAX_HELD_FRACTION = 0.01


def build_controller(design: SelfTuningDesign, w0=None):
    """The real-time controller of ``design`` (hardmount._core.SelfTuningController)."""
    kw = design.kernel_arguments()
    if w0 is not None:
        kw["w0"] = np.asarray(w0, dtype=float)
    return _core.SelfTuningController(**kw, fs=design.fs)


def build_closed_loop(design: SelfTuningDesign, plant=None, w0=None):
    """Controller of ``design`` around ``plant`` [a0; u] -> a1: a MechanicalModel (discretized
    here like the design, default: the design's own model), or any stable system
    hardmount.as_state_space takes (hardmount or python-control state space or transfer
    function, a DiscreteTf from identification): a continuous one is discretized with the
    design's method, a discrete one must have the design's dt, and either is brought to
    the form the core runs (hardmount.to_lagged_modal: real modal states, with delays and
    FIR tails on delay lines).

    A design not yet ``checked`` (one of a model) is checked first (hardmount.check_design,
    once per design): an unstable skyhook loop around P2hat or a non-minimum-phase P2hat
    raises DesignCheckError. A design of a P2hat has no model: it needs ``plant``."""
    if design.model is None:
        if plant is None:
            raise ValueError("a design for a P2hat (hardmount.design of a state space or transfer function) has no "
                             "model to simulate: give plant=, the true [a0; u] -> a1")
        if isinstance(plant, MechanicalModel):
            plant = discrete_plant(plant, design.fs, design.method)
        return general_closed_loop(design, plant, w0)
    if not design.checked:
        check_nominal(design).raise_if_failed()
    plant = plant if plant is not None else design.model
    if isinstance(plant, MechanicalModel):
        dims = (plant.n_floor, plant.n_platform, plant.n_actuators)
        P = None
    else:
        P = as_state_space(plant)
        if P.is_discrete and abs(P.dt - design.dt) > 1e-15 * design.dt:
            raise ValueError(f"plant must be discrete with dt = {design.dt:g} s (or continuous), got dt = {P.dt:g}")
        dims = (P.n_inputs - design.n_act, P.n_outputs, design.n_act)
    if dims != (design.n_ref, design.n_sens, design.n_act):
        raise ValueError(
            f"plant has {dims[0]} floor inputs, {dims[1]} sensors, {dims[2]} actuators; "
            f"the design expects {design.n_ref}, {design.n_sens}, {design.n_act}"
        )
    if P is None:
        P = to_lagged_modal(discrete_plant(plant, design.fs, design.method))
    else:
        P = lagged_plant(plant, design.dt, design.method)
    return _core.ClosedLoop(controller=build_controller(design, w0), **P.loop_arguments(design.n_ref))


@dataclass(eq=False)
class SimulationResult:
    """Learning curve and weights of one run. ``J`` is the update's own cost (e^T e of its
    error: a1^T a1 for FxLMS and mfxrls, the filtered error for FeLMS) averaged over each
    ``decimate`` block; ``w_hist[i]`` is w after sample (i + 1) * decimate - 1.

    What the user measures, where the run compared it (``simulate(..., compare_off=True)``,
    the default for a design of a P2hat): ``a1_power`` and ``a1_off_power``, a1^T a1 per
    block with the feedforward tuning and with it off (w = 0, frozen, the same floor
    signal), ``attenuation_db`` over time, and the power spectra of a1 both ways over the
    last quarter of the run (``psd_freq_hz``, ``a1_psd``, ``a1_off_psd``, summed over the
    sensors, one-sided per Hz).

    What the guard did (docs/guard-rails.md): ``fault_counts`` {flag: samples} and
    ``faults_latched`` (bits; ``fault_names`` spells them) of the run, and of the run with
    the feedforward off where there was one (``off_fault_counts``), over ``samples`` samples.
    A run whose outputs were held (HOLDING) or non-finite (NONFINITE_OUTPUT) on more than
    MAX_HELD_FRACTION of its samples, or whose a1 was not finite, is not judged: the
    attenuations, ``bias``, ``w_mean_tail`` and ``tail_drift`` raise ValueError with the
    reason (``problem`` gives it, None for a run that can be judged). Such a run's J is the
    last good J repeated (often 0): it is no sign of cancellation."""

    t_s: np.ndarray
    J: np.ndarray
    w_hist: np.ndarray
    w_final: np.ndarray
    w_star: np.ndarray | None  # None for a design without a MechanicalModel
    method: str
    fs: float
    duration_s: float
    n: int
    n_ref: int
    adapting: bool
    w_opt: np.ndarray | None = None
    meta: dict = field(default_factory=dict)
    a1_power: np.ndarray | None = None
    a1_off_power: np.ndarray | None = None
    psd_freq_hz: np.ndarray | None = None
    a1_psd: np.ndarray | None = None
    a1_off_psd: np.ndarray | None = None
    samples: int = 0
    fault_counts: dict = field(default_factory=dict)
    faults_latched: int = 0
    off_fault_counts: dict | None = None

    @property
    def fault_names(self) -> list[str]:
        """The latched fault flags by name."""
        return list(_core.fault_names(int(self.faults_latched)))

    @property
    def problem(self) -> str | None:
        """Why this run is not judged (class docstring), or None."""
        runs = [("", self.fault_counts)]
        if self.off_fault_counts is not None:
            runs.append((" with feedforward off", self.off_fault_counts))
        for where, counts in runs:
            for flag in ("NONFINITE_OUTPUT", "HOLDING"):
                k = int(counts.get(flag, 0))
                if self.samples and k > MAX_HELD_FRACTION * self.samples:
                    return (f"the guard raised {flag} on {k} of {self.samples} samples{where} "
                            f"({100 * k / self.samples:.3g} %, more than {100 * MAX_HELD_FRACTION:g} %): "
                            "its outputs were held, not the controller's; nothing is judged from this run "
                            "(result.fault_counts)")
        for name in ("a1_power", "a1_off_power"):
            x = getattr(self, name)
            if x is not None and not np.all(np.isfinite(x)):
                return (f"{name} is not finite on {int(np.sum(~np.isfinite(x)))} of {x.size} blocks: the plant's "
                        "response overflowed; nothing is judged from this run")
        return None

    def _judged(self):
        reason = self.problem
        if reason is not None:
            raise ValueError(reason)

    def _compared(self):
        if self.a1_power is None:
            raise ValueError("this run did not compare a1 with feedforward off: simulate(..., compare_off=True)")
        self._judged()

    @property
    def attenuation_db(self) -> np.ndarray:
        """What the feedforward takes off a1 per block, 10 log10(a1_off / a1) (positive: less)."""
        self._compared()
        return 10 * np.log10(self.a1_off_power / self.a1_power)

    @property
    def a1_attenuation_db(self) -> float:
        """The same over the last 10 % of the run."""
        self._compared()
        k = max(1, self.a1_power.size // 10)
        return float(10 * np.log10(np.mean(self.a1_off_power[-k:]) / np.mean(self.a1_power[-k:])))

    @property
    def a1_attenuation_sd_db(self) -> float:
        """The standard deviation of a1_attenuation_db as an estimate of the attenuation the
        tuned controller gives (its expectation over floor signals): a mean over a window
        of a lightly damped response scatters from run to run, by a few dB where the window
        holds few of its correlation times. From the delta method on the two means, each
        mean's variance the block powers' variance times their integrated autocorrelation
        time (Sokal's window), the off run's taken from its whole stationary part (after
        its first 10 %, the plant's start from rest), the tuned run's from the window
        itself (conservative: the two means' covariance, positive where the residual
        follows the disturbance, is left out)."""
        self._compared()
        k = max(1, self.a1_power.size // 10)
        on, off = self.a1_power[-k:], self.a1_off_power[self.a1_off_power.size // 10:]
        rel_var = (_mean_variance(on, k) / np.mean(on) ** 2
                   + _mean_variance(off, k) / np.mean(off) ** 2)
        return float(10 / np.log(10) * np.sqrt(rel_var))

    @property
    def attenuation_spectrum_db(self) -> np.ndarray:
        """10 log10(a1_off_psd / a1_psd) over the last quarter of the run, per frequency."""
        self._compared()
        return 10 * np.log10(self.a1_off_psd / self.a1_psd)

    def plot_attenuation(self, ax=None):
        """The power spectra of a1 with and without feedforward (last quarter of the run) and
        the attenuation between them; returns (fig, axes)."""
        from ..plots import new_figure

        self._compared()
        if ax is None:
            fig, axes = new_figure(nrows=2, figsize=(7, 6), sharex=True)
        else:
            axes, fig = ax, ax[0].figure
        f = self.psd_freq_hz
        axes[0].loglog(f[1:], self.a1_off_psd[1:], label="feedforward off", color="C3")
        axes[0].loglog(f[1:], self.a1_psd[1:], label="feedforward on", color="C0")
        axes[0].set_ylabel("PSD of a1 [(m/s^2)^2/Hz]")
        axes[0].legend(fontsize="small")
        axes[1].semilogx(f[1:], self.attenuation_spectrum_db[1:], color="k")
        axes[1].axhline(0.0, color="0.5", lw=0.8)
        axes[1].set_ylabel("attenuation [dB]")
        axes[1].set_xlabel("frequency [Hz]")
        for a in axes:
            a.grid(True, which="both", alpha=0.3)
        return fig, axes

    def plot_weights(self, ax=None):
        """Every weight against time; returns (fig, ax)."""
        from ..plots import new_figure

        fig, ax = new_figure() if ax is None else (ax.figure, ax)
        ax.plot(self.t_s[:len(self.w_hist)], self.w_hist, lw=0.8)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("weights w")
        ax.grid(True, alpha=0.3)
        return fig, ax

    def __repr__(self) -> str:
        head = (f"SimulationResult({self.duration_s:g} s at {self.fs:g} Hz, n={self.n}, {self.method}, "
                f"{self.w_final.size} weights, adapting={self.adapting}, ")
        if self.problem is not None:
            return head + f"not judged: {self.problem})"
        tail = float(np.mean(self.J[-max(1, self.J.size // 10):])) if self.J.size else float("nan")
        a1 = (f"a1 {self.a1_attenuation_db:.1f} +- {self.a1_attenuation_sd_db:.1f} dB below feedforward off, "
              if self.a1_power is not None else "")
        return (head + f"{a1}J tail mean {tail:.3g}, "
                + (f"bias vs w* {self.bias('w_star'):.3g}" if self.w_star is not None else "no w*")
                + f"{'' if self.w_opt is None else ', w_opt known'})")

    @property
    def w_mean_tail(self) -> np.ndarray:
        """w averaged over the last 10 % of the run."""
        self._judged()
        k = max(1, int(round(0.1 * len(self.w_hist))))
        return self.w_hist[-k:].mean(axis=0)

    def bias(self, reference: str = "w_star", half: str | None = None) -> float:
        """Average relative bias of w_mean_tail against w* or w_opt; ``half`` "damping"/"stiffness"."""
        ref = self.w_star if reference == "w_star" else self.w_opt
        if ref is None:
            raise ValueError("w_opt was not computed for this run")
        w = self.w_mean_tail
        if half is not None:
            if half not in ("damping", "stiffness"):
                raise ValueError(f"half must be 'damping' or 'stiffness', got {half!r}")
            cols = np.arange(w.size) % (2 * self.n_ref)  # W is n_act x 2 n_ref, row by row
            keep = cols < self.n_ref if half == "damping" else cols >= self.n_ref
            w, ref = w[keep], ref[keep]
        return average_relative_bias(w, ref)

    def tail_drift(self) -> dict:
        """Relative change of the mean weights between the last two 10 % windows, per half of W
        (damping: the a0 columns, stiffness: the H a0 columns). Small means converged; the
        damping half settles last."""
        self._judged()
        k = max(1, int(round(0.1 * len(self.w_hist))))
        last, prev = self.w_hist[-k:].mean(axis=0), self.w_hist[-2 * k:-k].mean(axis=0)
        cols = np.arange(last.size) % (2 * self.n_ref)
        out = {}
        for name, keep in (("damping", cols < self.n_ref), ("stiffness", cols >= self.n_ref)):
            out[name] = float(np.mean(np.abs(last[keep] - prev[keep])) / np.mean(np.abs(last[keep])))
        return out

    def plot(self, ax=None, label: str | None = None, **style):
        from ..plots import new_figure

        if ax is None:
            fig, ax = new_figure()
        else:
            fig = ax.figure
        ax.semilogy(self.t_s, self.J, label=label or f"S-T, n = {self.n}", **style)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(r"$J = e^T e$ (the update's own cost)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize="small")
        return fig, ax


def _mean_variance(x: np.ndarray, m: int) -> float:
    """The variance of a mean of ``m`` consecutive values of the stationary series of which
    ``x`` is a sample: var(x) tau / m with tau the integrated autocorrelation time
    1 + 2 sum rho_j, summed up to the first lag j >= 5 tau (Sokal's window), and the
    variance of m values at most (tau <= m, a single block at least)."""
    x = np.asarray(x, dtype=float)
    if x.size < 2:
        return float("inf")
    y = x - x.mean()
    var = float(np.mean(y * y))
    if var == 0:
        return 0.0
    n = y.size
    spec = np.fft.rfft(y, 2 * n)
    rho = np.fft.irfft(spec * np.conj(spec))[:n] / (var * np.arange(n, 0, -1))
    tau = 1.0
    for j in range(1, n):
        tau += 2 * rho[j]
        if j >= 5 * tau:
            break
    return var * min(max(tau, 1.0), m) / m


def _add_counts(total: dict, chunk: dict) -> None:
    """Sum a chunk's {flag: samples} into ``total`` (the core counts per run call)."""
    for k, v in chunk.items():
        total[k] = total.get(k, 0) + int(v)


def white_excitation(design: SelfTuningDesign, sigma_a0: float = 1.0, sigma_n0: float = 0.0,
                     sigma_n1: float = 0.0, seed: int = 0):
    """The white signals of Sec. 5.4 as an ``excitation`` for :func:`simulate`, generated in
    the core (``hardmount._core.Excitation``): a0, n0 and n1 are streams 0, 1 and 2 of
    ``seed``, the same signals ``hardmount._core.Lanes`` draws for a lane of that seed."""
    if int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    for name, v in (("sigma_a0", sigma_a0), ("sigma_n0", sigma_n0), ("sigma_n1", sigma_n1)):
        if not (np.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be finite and >= 0, got {v}")

    def stream(n: int, sigma: float, k: int):
        return _core.Excitation(n_channels=n, sigma=float(sigma), seed=int(seed), stream=k) if sigma else None

    a0s, n0s, n1s = stream(design.n_ref, sigma_a0 or 0.0, 0), stream(design.n_ref, sigma_n0, 1), \
        stream(design.n_sens, sigma_n1, 2)

    def next_chunk(m: int):
        a0 = a0s.next(m) if a0s is not None else np.zeros((design.n_ref, m))
        return a0, None if n0s is None else n0s.next(m), None if n1s is None else n1s.next(m)

    return next_chunk


def _seconds(name: str, value) -> float:
    """A positive, finite time in seconds; anything else (a string, NaN, True) refused in one line."""
    try:
        good = not isinstance(value, (bool, np.bool_)) and bool(np.isfinite(value) and value > 0)
    except TypeError:
        good = False
    if not good:
        raise ValueError(f"{name} must be positive, a finite number of seconds, got {value!r}")
    return float(value)


def simulate(design: SelfTuningDesign, duration_s: float = 40.0, *, plant=None,
             sigma_a0: float = 1.0, sigma_n0: float = 0.0, sigma_n1: float = 0.0, seed: int = 0,
             w0=None, adapt: bool = True, decimate: int = 64, chunk_s: float = 5.0,
             excitation=None, compute_w_opt: bool = False, progress: bool | Progress = False,
             label: str = "simulate", compare_off: bool | None = None) -> SimulationResult:
    """Sec. 5.4: white floor accelerations (six uncorrelated channels, variance sigma_a0^2),
    optional white sensor noises n0, n1, w(0) = w0 (zeros by default); ``adapt=False`` freezes
    the weights (e.g. w0 = w* for the model-based reference of Fig. 8).

    ``excitation(m) -> (a0, n0, n1)`` replaces the white signals: called once per chunk
    with the chunk length, it returns the next m samples of each (n0, n1 may be None).
    ``compute_w_opt`` fills ``result.w_opt`` (white signals and a MechanicalModel plant only).
    ``compare_off`` (default: for a design of a P2hat, not for the paper's
    SelfTuningDesign, whose study has its own references) runs the same loop with the
    feedforward off beside it and fills the result's a1 comparison (SimulationResult)."""
    duration_s, chunk_s = _seconds("duration_s", duration_s), _seconds("chunk_s", chunk_s)
    if int(decimate) != decimate or decimate < 1:
        raise ValueError(f"decimate must be a positive integer, got {decimate}")
    if duration_s * design.fs > MAX_SAMPLES:
        raise ValueError(f"duration_s = {duration_s:g} s at fs = {design.fs:g} Hz is {duration_s * design.fs:.3g} "
                         f"samples, more than the limit of {MAX_SAMPLES} (MAX_SAMPLES): simulate at most "
                         f"{MAX_SAMPLES / design.fs:.6g} s")
    loop = build_closed_loop(design, plant, w0)
    if not adapt:
        loop.freeze()
    if compare_off is None:
        compare_off = design.model is None
    off = None
    if compare_off:
        off = build_closed_loop(design, plant, np.zeros(design.n_weights))
        off.freeze()
    a1_on, a1_off, tail_on, tail_off = [], [], [], []
    excitation_given = excitation is not None
    if excitation is None:
        excitation = white_excitation(design, sigma_a0, sigma_n0, sigma_n1, seed)
    n_total = int(round(duration_s * design.fs))
    chunk = max(decimate, int(round(chunk_s * design.fs)) // decimate * decimate)
    J_blocks, w_blocks = [], []
    counts, off_counts, latched = {}, {}, 0
    n_chunks = -(-n_total // chunk)
    bar = progress if isinstance(progress, Progress) else Progress(n_chunks, label, enabled=bool(progress))
    done = 0
    while done < n_total:
        m = min(chunk, n_total - done)
        if isinstance(progress, Progress) or progress:
            bar.step(f"{done / design.fs:.0f}-{(done + m) / design.fs:.0f} s")
        a0, n0, n1 = excitation(m)
        out = loop.run(a0, n0=n0, n1=n1, decimate=decimate, record=off is not None)
        _add_counts(counts, out["fault_counts"])
        latched |= int(out["faults_latched"])
        J = np.asarray(out["J"])
        usable = J.size // decimate * decimate
        J_blocks.append(J[:usable].reshape(-1, decimate).mean(axis=1))
        w_blocks.append(np.asarray(out["w_hist"]))
        if off is not None:
            ref = off.run(a0, n0=n0, n1=n1, decimate=0, record=True)
            _add_counts(off_counts, ref["fault_counts"])
            for rec, blocks, tail in ((out, a1_on, tail_on), (ref, a1_off, tail_off)):
                a1 = np.asarray(rec["a1m"])
                with np.errstate(over="ignore"):  # an overflowing plant: SimulationResult.problem says so
                    blocks.append(np.sum(a1[:, :usable] ** 2, axis=0).reshape(-1, decimate).mean(axis=1))
                keep = max(0, done + m - (3 * n_total) // 4) - max(0, done - (3 * n_total) // 4)
                if keep > 0:  # the last quarter of the run, for the spectra
                    tail.append(a1[:, m - keep:])
        done += m
    if not isinstance(progress, Progress):
        bar.close()  # the run's own bar ends at n/n; a caller's bar is the caller's to close
    J = np.concatenate(J_blocks)
    w_hist = np.concatenate(w_blocks, axis=0)
    t = (np.arange(J.size) + 1) * decimate / design.fs
    w_opt = None
    if compute_w_opt:
        if excitation_given or not (plant is None or isinstance(plant, MechanicalModel)):
            raise ValueError("compute_w_opt needs the white excitation and a MechanicalModel plant")
        from .wopt import optimal_weights

        w_opt = optimal_weights(design, plant, sigma_a0=sigma_a0, sigma_n0=sigma_n0, sigma_n1=sigma_n1).w_opt
    compared = {}
    if off is not None:
        compared = dict(a1_power=np.concatenate(a1_on), a1_off_power=np.concatenate(a1_off))
        on_t, off_t = np.concatenate(tail_on, axis=1), np.concatenate(tail_off, axis=1)
        nper = int(min(4096, on_t.shape[1]))
        with np.errstate(over="ignore", invalid="ignore"):
            f, p_on = scipy.signal.welch(on_t, fs=design.fs, nperseg=nper, axis=-1)
            _, p_off = scipy.signal.welch(off_t, fs=design.fs, nperseg=nper, axis=-1)
        compared.update(psd_freq_hz=f, a1_psd=p_on.sum(axis=0), a1_off_psd=p_off.sum(axis=0))
    return SimulationResult(
        **compared,
        t_s=t, J=J, w_hist=w_hist, w_opt=w_opt, w_final=np.asarray(loop.weights),
        w_star=design.w_star(),
        method=design.method, fs=design.fs, duration_s=n_total / design.fs,
        n=design.weak_integrator.n if design.weak_integrator is not None else 0,
        n_ref=design.n_ref, adapting=adapt,
        samples=n_total, fault_counts=counts, faults_latched=latched,
        off_fault_counts=off_counts if off is not None else None,
        meta={"sigma_a0": sigma_a0, "sigma_n0": sigma_n0, "sigma_n1": sigma_n1, "seed": seed,
              "mu_bar": design.mu_bar, "eps": design.eps, "decimate": decimate},
    )
