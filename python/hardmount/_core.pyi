"""Type stubs of the Rust extension (crates/hardmount-py)."""
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

__version__: str
FORMAT_VERSION: int
"""Version of the controller-file / checkpoint format (docs/export-format.md) this build reads."""
FAULT_FLAGS: dict[str, int]
"""Guard fault bits by name (docs/guard-rails.md): NONFINITE_INPUT, OUT_OF_RANGE, STUCK_INPUT,
SATURATED, DIVERGED, ROLLED_BACK, NONFINITE_OUTPUT, HOLDING, RECOVERING."""

def fault_names(mask: int) -> list[str]:
    """Names of the bits set in mask, in bit order."""

def guard_defaults() -> dict[str, Any]:
    """The guard parameters used when none are given (u_max None: no actuator limits)."""

GUARD_FIELDS: list[dict[str, Any]]
"""The guard parameters, described once in the core (GuardConfig::FIELDS): dicts of name,
kind and doc, in documentation order: a0_max, a1_max, u_max, on_bad_data, ramp_samples,
w_norm_max, cost_ratio, cost_window, cost_min_drift, cost_settle, cost_drift,
snapshot_every, recover_after, stuck_after, resume_samples, off_ratio."""
SPEC_FIELDS: list[dict[str, Any]]
"""Every entry of a controller's specification, described once in the core: dicts of name,
kind (count, scalar, array, array list, text), shape, optional (what absence means, or
None), doc and owner ("controller", "basis=<name>", "update=<name>"). The controller-level
ones: n_ref, n_sens, n_act, basis, update, fb_sos, fb_gain, mu_bar, eps; basis
generalized_fir: h_sos, beta; basis tapped_delay: fir_taps; basis laguerre: laguerre_pole,
laguerre_order; basis kautz: kautz_poles; update felms: n_sos, deriv_sos, deriv_taps, mix_a, mix_b,
mix_c, mix_d; update fxlms: sec_sos; update hybrid: n_sos, deriv_sos, mix_a, mix_b, mix_c, mix_d,
sec_sos; update mfxrls: sec_sos, rls_forgetting, rls_p0."""
BASES: list[str]
"""Registered feedforward bases; the first is the default."""
UPDATES: list[str]
"""Registered update algorithms; the first is the default."""
MAX_FILE_BYTES: int
"""Largest controller file or checkpoint the readers accept (Limits::max_file_bytes)."""

def controller_from_bytes(data: bytes) -> "SelfTuningController":
    """A controller from the bytes of a controller file, through the Rust parser the C ABI uses;
    ValueError for corrupt, truncated or unknown-version files or invalid contents."""

def controller_from_file(path: str) -> "SelfTuningController":
    """A controller from a controller file (a regular file of at most MAX_FILE_BYTES);
    OSError if it cannot be read, ValueError if it is refused."""

def read_file(path: str) -> bytes:
    """The bytes of a regular file of at most MAX_FILE_BYTES (OSError otherwise)."""

def write_atomic(path: str, data: bytes) -> None:
    """Write data to path atomically (unique temporary, fsync, rename, fsync of the folder);
    a path that exists and is not a regular file is refused (OSError)."""

def checkpoint_bytes(w: ArrayLike, *, samples: int = 0, faults_latched: int = 0, controller_crc: int = 0) -> bytes:
    """The bytes of a weight checkpoint of w (n_act, n_regressor), finite."""

def read_container(data: bytes) -> dict[str, Any]:
    """Every entry of a hardmount file, verified: dict(kind=int, entries={name: value})."""

def checkpoint_from_bytes(data: bytes) -> dict[str, Any]:
    """A weight checkpoint: dict(w=(n_act, n_regressor), samples, faults_latched, controller_crc)."""

def ss_filter(
    a: ArrayLike, b: ArrayLike, c: ArrayLike, d: ArrayLike, u: ArrayLike, *, x0: ArrayLike | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """x[k+1] = A x[k] + B u[k], y[k] = C x[k] + D u[k]; u (n_inputs, N) -> (y (n_outputs, N), x_final (n_states,))."""

def sos_filter(sos: ArrayLike, x: ArrayLike, *, zi: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
    """scipy.signal.sosfilt(sos, x, axis=-1, zi=zi) for 2-D x; returns (y, zf), zf (n_sections, n_channels, 2)."""

class SelfTuningController:
    """The core's deployable controller (crates/hardmount-core/src/selftuning/controller.rs):
    a feedforward basis whose weights an update algorithm tunes with the normalized step
    (45), optional skyhook feedback and the guard rails; docs/kernel.md gives the sample.

    All arguments are keyword-only and are the entries of a controller file
    (docs/export-format.md; the table is SPEC_FIELDS): n_ref, n_sens, n_act; basis
    ("generalized_fir": h_sos, beta; "tapped_delay": fir_taps; "laguerre": laguerre_pole,
    laguerre_order; "kautz": kautz_poles; docs/kernel.md) and update ("felms": n_sos, deriv_sos as a list of K
    sos arrays, deriv_taps (optional: one bank's K outputs from its differences), mix_a, mix_b, mix_c, mix_d; "fxlms": sec_sos; "hybrid": the felms entries for N, N Hout^-1
    and Po^-1, and sec_sos for the inner factor Pi; "mfxrls": sec_sos, rls_forgetting,
    rls_p0); fb_sos, fb_gain (optional;
    fb_gain defaults to the identity when only fb_sos is given, fb_sos to no cascade when only
    fb_gain is; both absent: no feedback); mu_bar, eps. Second-order sections are scipy's
    (n_sections, 6) with a0 = 1. Besides them: ``w0`` (n_act * n_regressor,) initial weights,
    W row by row (zeros if omitted), ``guard`` (dict of GUARD_FIELDS; the rest keep their
    defaults; u_max one number, one per actuator or None) and ``fs`` (Hz). Raises ValueError
    naming the argument for unknown names, an argument of another algorithm, booleans,
    strings, complex or masked arrays, wrong shapes, non-finite coefficients, unstable
    sections or blocks, mu_bar outside (0, 2), eps <= 0, guard parameters out of range.
    Non-finite or out-of-range *measurements* are not errors: the guard handles them.
    """

    def __init__(
        self,
        *,
        n_ref: int,
        n_sens: int,
        n_act: int,
        mu_bar: float,
        eps: float,
        basis: str = "generalized_fir",
        update: str = "felms",
        h_sos: ArrayLike = ...,
        beta: float = ...,
        fir_taps: int = ...,
        laguerre_pole: float = ...,
        laguerre_order: int = ...,
        kautz_poles: ArrayLike = ...,
        n_sos: ArrayLike = ...,
        deriv_sos: list[ArrayLike] = ...,
        deriv_taps: ArrayLike | None = None,
        mix_a: ArrayLike = ...,
        mix_b: ArrayLike = ...,
        mix_c: ArrayLike = ...,
        mix_d: ArrayLike = ...,
        sec_sos: ArrayLike = ...,
        rls_forgetting: float = ...,
        rls_p0: float = ...,
        fb_sos: ArrayLike | None = None,
        fb_gain: ArrayLike | None = None,
        w0: ArrayLike | None = None,
        guard: dict[str, Any] | None = None,
        fs: float | None = None,
    ) -> None: ...
    def step(self, a0: ArrayLike, a1: ArrayLike) -> tuple[np.ndarray, float]:
        """One sample: a0 (n_ref,), a1 (n_sens,) measured -> (u (n_act,), J = e^T e); u is
        always finite (a bad sample gives the bad-data policy's output and the last good J)."""
    def run(self, a0: ArrayLike, a1: ArrayLike, *, decimate: int = 0) -> dict[str, np.ndarray]:
        """Open loop over recorded a0 (n_ref, N), a1 (n_sens, N) -> dict(u=(n_act, N), J=(N,),
        w_hist=(N // decimate, n_w)); w_hist[s] is w after sample (s + 1) * decimate - 1 of this
        call (no rows when decimate = 0). The state carries over between calls."""
    @property
    def weights(self) -> np.ndarray:
        """Copy of w (n_w,), W row by row; assigning checks length and finiteness."""
    @weights.setter
    def weights(self, w: ArrayLike) -> None: ...
    def freeze(self) -> None:
        """Stop adapting: W stays bit-identical while the filters keep running."""
    def resume(self) -> None:
        """Adapt again from the current W."""
    @property
    def adapting(self) -> bool:
        """Whether W is being adapted."""
    def reset(self) -> None:
        """Back to how it was built or loaded: every filter state and the guard zeroed, w back
        to the initial weights; the adapt flag is kept (the same meaning in C)."""
    def macs_per_sample(self) -> int:
        """Multiply-adds per step of the implemented structure."""
    def to_bytes(self, *, weights: ArrayLike | None = None, meta: dict[str, Any] | None = None) -> bytes:
        """The controller file (its initial weights, or ``weights``), with ``meta`` entries
        {name: str | int | float | array} written as meta.<name>."""
    def save(self, path: str) -> None:
        """Write the controller file atomically (OSError for a path that is not a regular file)."""
    def checkpoint(self) -> bytes:
        """A checkpoint of the current weights, tied to this controller's identity."""
    def restore(self, data: bytes) -> None:
        """Load a checkpoint's weights; ValueError for a corrupt one or one of another controller."""
    def save_checkpoint(self, path: str) -> None:
        """Save a checkpoint of the current weights atomically."""
    def load_checkpoint(self, path: str) -> None:
        """Load the checkpoint file at path (see restore)."""
    @property
    def basis(self) -> str:
        """The feedforward basis's name."""
    @property
    def update(self) -> str:
        """The update algorithm's name."""
    @property
    def n_regressor(self) -> int:
        """Length of the regressor psi."""
    @property
    def initial_weights(self) -> np.ndarray:
        """The initial weights: what reset() returns to."""
    @property
    def n_ref(self) -> int: ...
    @property
    def n_sens(self) -> int: ...
    @property
    def n_act(self) -> int: ...
    @property
    def n_weights(self) -> int:
        """n_act * n_regressor."""
    @property
    def guard(self) -> dict[str, Any]:
        """The guard parameters (u_max per actuator, inf where none)."""
    @property
    def faults(self) -> int:
        """Fault bits of the last sample (FAULT_FLAGS)."""
    @property
    def faults_latched(self) -> int:
        """Fault bits raised since the last clear_faults()."""
    def clear_faults(self) -> None:
        """Clear the latched fault bits."""
    @property
    def fault_counts(self) -> dict[str, int]:
        """Samples on which each flag was raised since construction or reset."""
    @property
    def last_good_weights(self) -> np.ndarray:
        """The weights a rollback would restore (n_w,)."""
    @property
    def samples(self) -> int:
        """Samples stepped since construction or reset."""
    @property
    def file_crc(self) -> int:
        """The identity: CRC-32 of the controller file it was loaded from, or of its own file
        (to_bytes()) when built from arrays; checkpoints carry it."""
    @property
    def fs(self) -> float | None:
        """Sample rate the filters were designed for, Hz (None when not given)."""

class ClosedLoop:
    """Controller plus plant [a0 (n_ref); u (n_act)] -> a1 (n_sens) (plant_a block diagonal
    in 1x1 and 2x2 blocks, stable), driven by the floor motion the controller measures, with
    the algebraic loop through D_u and the feedback's direct gain solved exactly. Copies the
    controller's configuration, current weights and adapt flag; states start at zero.

    ``plant_lags`` (n_taps, 2) of [input, lag]: delay lines on the plant's inputs. The
    plant's state-space inputs are then [a0 (n_ref); taps (n_taps); u (n_act)], tap m
    reading input plant_lags[m, 0] of [a0; u] plant_lags[m, 1] (1 to 65536) samples ago:
    pure delays and FIR tails of any length without states (hardmount.to_lagged_modal)."""

    def __init__(
        self,
        *,
        controller: SelfTuningController,
        plant_a: ArrayLike,
        plant_b: ArrayLike,
        plant_c: ArrayLike,
        plant_d: ArrayLike,
        plant_lags: ArrayLike | None = None,
    ) -> None: ...
    def run(
        self,
        a0: ArrayLike,
        *,
        n0: ArrayLike | None = None,
        n1: ArrayLike | None = None,
        a0_override: ArrayLike | None = None,
        a1_override: ArrayLike | None = None,
        decimate: int = 64,
        record: bool = False,
    ) -> dict[str, Any]:
        """Simulate a0 (n_ref, N) with sensor noises n0 (n_ref, N), n1 (n_sens, N) ->
        dict(J=(N,), w_hist=(N // decimate, n_w), w_final=(n_w,), u_max_abs=(n_act,),
        nonfinite_u=int, fault_counts={flag: samples}, faults=int, faults_latched=int), plus
        u=(n_act, N), a1m=(n_sens, N), fault_mask=(N,) uint32 when record=True; w_hist[s] is
        w after sample (s + 1) * decimate - 1 of this call. Chunked calls continue from the
        state. Fault injection: NaN/inf in n0/n1 make that measurement non-finite;
        a0_override (n_ref, N) / a1_override (n_sens, N) replace the measured value where
        finite (NaN: no override), e.g. a stuck sensor. a0 itself must be finite."""
    def set_plant(self, *, plant_a: ArrayLike, plant_b: ArrayLike, plant_c: ArrayLike, plant_d: ArrayLike) -> None:
        """Swap the plant for one with as many states and the same taps (a step change of its
        parameters); the controller, guard and all states carry on."""
    @property
    def guard(self) -> dict[str, Any]:
        """The controller's guard parameters."""
    @property
    def faults(self) -> int:
        """Fault bits of the last sample."""
    @property
    def faults_latched(self) -> int:
        """Fault bits raised since the last clear_faults()."""
    def clear_faults(self) -> None:
        """Clear the latched fault bits."""
    @property
    def fault_counts(self) -> dict[str, int]:
        """Samples on which each flag was raised since construction or reset."""
    @property
    def last_good_weights(self) -> np.ndarray:
        """The weights a rollback would restore (n_w,)."""
    @property
    def weights(self) -> np.ndarray:
        """Copy of the controller's w (n_w,); assigning checks length and finiteness."""
    @weights.setter
    def weights(self, w: ArrayLike) -> None: ...
    def freeze(self) -> None:
        """Stop adapting (W bit-identical; plant and filters keep running)."""
    def resume(self) -> None:
        """Adapt again from the current W."""
    @property
    def adapting(self) -> bool:
        """Whether W is being adapted."""
    def reset(self) -> None:
        """Zero plant and filter states, w back to the weights copied at construction."""
    def macs_per_sample(self) -> int:
        """Multiply-adds per closed-loop sample (controller, plant, loop solve)."""

class Excitation:
    """Seeded Gaussian noise of standard deviation sigma on n_channels channels, from stream
    `stream` of `seed` (xoshiro256++, ziggurat; hardmount-core excitation.rs), optionally
    shaped by shape_sos (n_sections, 6) on every channel. Sample k of channel c is draw
    k * n_channels + c of the stream, so chunks of any length concatenate to one signal."""

    def __init__(
        self, *, n_channels: int, sigma: float = 1.0, seed: int = 0, stream: int = 0,
        shape_sos: ArrayLike | None = None,
    ) -> None: ...
    def next(self, n_samples: int) -> np.ndarray:
        """The next n_samples samples, (n_channels, n_samples); at most the core's
        Limits::max_samples and max_values, else ValueError."""
    @property
    def n_channels(self) -> int: ...

class Lanes:
    """K closed loops sharing one controller (design, guard rails, weights, adapt flag)
    around K plants of the same sizes, stacked on the first axis: plant_a (K, n_plant,
    n_plant), plant_b (K, n_plant, n_ref + n_act), plant_c (K, n_sens, n_plant), plant_d
    (K, n_sens, n_ref + n_act), each block diagonal and stable. Lane i is driven by the
    signals of seeds[i] generated in the core (streams 0, 1, 2 of Excitation: a0 with
    sigma_a0, optionally shaped by shape_sos, n0 with sigma_n0, n1 with sigma_n1); per lane
    the result is ClosedLoop's with that plant and those signals. ``plant_lags`` (n_taps, 2)
    of [input, lag]: delay lines on every plant's inputs, as ClosedLoop's (one structure for
    all lanes, each lane its own history); plant_b and plant_d then have n_ref + n_taps +
    n_act columns, [a0; taps; u]. Runs the lanes in groups
    of group_lanes (8: one AVX-512 register, two AVX2 ones; a lane's numbers do not depend
    on it), the lane index innermost (SIMD). Any controller runs, actuator limits included;
    ``form`` ("vector": the controller's step on lane vectors, the paper's controller
    without actuator limits only; "per_lane": each lane's controller on its own, any
    controller; default the fastest that runs it) picks the kernel's form, which ``form``
    then says."""

    group_lanes: int

    def __init__(
        self,
        *,
        controller: SelfTuningController,
        plant_a: ArrayLike,
        plant_b: ArrayLike,
        plant_c: ArrayLike,
        plant_d: ArrayLike,
        seeds: list[int],
        sigma_a0: float = 1.0,
        sigma_n0: float = 0.0,
        sigma_n1: float = 0.0,
        shape_sos: ArrayLike | None = None,
        plant_lags: ArrayLike | None = None,
        form: str | None = None,
    ) -> None: ...
    @property
    def form(self) -> str:
        """The kernel's form that runs the lanes: "vector" or "per_lane"."""
    def run(self, n_samples: int, *, decimate: int = 64) -> dict[str, np.ndarray]:
        """Every lane n_samples on: dict(J=(K, N), w_hist=(K, N // decimate, n_w)); w_hist[i, s]
        is lane i's w after sample (s + 1) * decimate - 1 of this call. Chunked calls continue."""
    @property
    def weights(self) -> np.ndarray:
        """Every lane's weights now, (K, n_w)."""
    @property
    def faults_latched(self) -> list[int]:
        """Fault bits raised on each lane since it started (K,)."""
    @property
    def fault_counts(self) -> list[dict[str, int]]:
        """Samples on which each fault flag was raised, per lane since it started (K dicts)."""
    @property
    def n_lanes(self) -> int: ...

def bench_controller_step(controller: SelfTuningController, inputs: ArrayLike) -> np.ndarray:
    """Nanoseconds of each step over inputs (n_samples, n_ref + n_sens), row k = [a0(k), a1(k)],
    timed one by one in Rust on a copy of the controller's state; the median cost of an empty
    Instant pair is subtracted (single entries may be slightly negative)."""

def bench_closed_loop(closed_loop: ClosedLoop, a0: ArrayLike, *, repeats: int = 3) -> float:
    """Best wall seconds of closed_loop.run(a0) (decimate=64) over repeats, each on a copy of
    the state (the object is unchanged)."""

def bench_floor_driven(closed_loop: ClosedLoop, a0: ArrayLike, *, repeats: int = 3) -> float:
    """Best wall seconds over repeats of the closed loop's controller work that depends on a0
    alone (the basis's regressor and the update's filters on it, sample by sample, on a copy
    of the state): what a block form could move out of the per-sample loop."""

def kernel_path() -> Literal["avx512", "avx2", "scalar"]:
    """The instruction set the core's kernels run with now (runtime CPU dispatch, docs/kernel.md)."""

def set_kernel_path(path: Literal["auto", "scalar", "avx2", "avx512"]) -> None:
    """Force the kernels onto a path for every later call in this process ("auto": the best the CPU
    has; a path the CPU lacks gives the best below it). For tests and benchmarks."""

def bench_fma_peak(*, iterations: int = 20_000, repeats: int = 200) -> float:
    """The machine's multiply-add peak on the current kernel path, multiply-adds per ns: independent
    FMA chains over full SIMD registers, best of repeats timings of iterations steps."""
