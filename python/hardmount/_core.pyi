"""Type stubs of the Rust extension (crates/hardmount-py)."""
from typing import Any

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

def controller_from_bytes(data: bytes) -> "SelfTuningController":
    """A controller from the bytes of a controller file, through the Rust parser the C ABI uses;
    ValueError for corrupt, truncated or unknown-version files or invalid contents."""

def read_container(data: bytes) -> dict[str, Any]:
    """Every entry of a hardmount file, verified: dict(kind=int, entries={name: value})."""

def checkpoint_from_bytes(data: bytes) -> dict[str, Any]:
    """A weight checkpoint: dict(w=(n_act, 2 n_ref), samples, faults_latched, controller_crc)."""

def ss_filter(
    a: ArrayLike, b: ArrayLike, c: ArrayLike, d: ArrayLike, u: ArrayLike, *, x0: ArrayLike | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """x[k+1] = A x[k] + B u[k], y[k] = C x[k] + D u[k]; u (n_inputs, N) -> (y (n_outputs, N), x_final (n_states,))."""

def sos_filter(sos: ArrayLike, x: ArrayLike, *, zi: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
    """scipy.signal.sosfilt(sos, x, axis=-1, zi=zi) for 2-D x; returns (y, zf), zf (n_sections, n_channels, 2)."""

class SelfTuningController:
    """Self-tuning feedforward (generalized FIR + filtered-error LMS, Sec. 5) with optional
    skyhook feedback; the per-sample kernel of docs/kernel.md, in Rust.

    Second-order sections are scipy's (n_sections, 6) with a0 = 1. ``deriv_sos`` is the list
    [psi, s psi, s^2 psi] of the error filter; ``mix_a`` (n_mix, n_mix, block diagonal in 1x1
    and 2x2 blocks), ``mix_b`` (n_mix, 3 n_sens), ``mix_c`` (n_act, n_mix), ``mix_d``
    (n_act, 3 n_sens) map their channels to the filtered error e. u_FB = fb_gain @
    sosfilt(fb_sos, a1): fb_gain (n_act, n_sens) defaults to the identity when only fb_sos
    is given, fb_sos to no cascade when only fb_gain is given; both None: no feedback.
    ``w0`` (n_act * 2 n_ref,) initial weights, W row by row (zero if None). ``guard`` sets
    guard-rail parameters (keys of ``guard_defaults()``; docs/guard-rails.md), the rest keep
    their defaults; the guard is always on. Raises ValueError naming the argument for wrong
    shapes, non-finite coefficients, unstable sections or blocks, mu_bar outside (0, 2),
    eps <= 0, guard parameters out of range. Non-finite or out-of-range *measurements* are
    not errors: the guard handles them (see ``faults``).
    """

    def __init__(
        self,
        *,
        n_ref: int,
        n_sens: int,
        n_act: int,
        h_sos: ArrayLike,
        beta: float,
        n_sos: ArrayLike,
        deriv_sos: list[ArrayLike],
        mix_a: ArrayLike,
        mix_b: ArrayLike,
        mix_c: ArrayLike,
        mix_d: ArrayLike,
        fb_sos: ArrayLike | None = None,
        fb_gain: ArrayLike | None = None,
        mu_bar: float,
        eps: float,
        w0: ArrayLike | None = None,
        guard: dict[str, Any] | None = None,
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
        """Zero all filter states and set w back to w0; the adapt flag is kept."""
    def macs_per_sample(self) -> int:
        """Multiply-adds per step of the implemented structure."""
    @property
    def n_ref(self) -> int: ...
    @property
    def n_sens(self) -> int: ...
    @property
    def n_act(self) -> int: ...
    @property
    def n_weights(self) -> int:
        """n_act * 2 n_ref."""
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
        """CRC-32 of the controller file it was loaded from (0 when built from arrays)."""
    @property
    def fs(self) -> float | None:
        """Sample rate recorded in the controller file (None when built from arrays)."""

class ClosedLoop:
    """Controller plus plant [a0 (n_floor); u (n_act)] -> a1 (n_sens) (plant_a block diagonal
    in 1x1 and 2x2 blocks, stable), with the algebraic loop through D_u and the feedback's
    direct gain solved exactly. Copies the controller's configuration, current weights and
    adapt flag; states start at zero. n_floor must equal the controller's n_ref."""

    def __init__(
        self,
        *,
        controller: SelfTuningController,
        plant_a: ArrayLike,
        plant_b: ArrayLike,
        plant_c: ArrayLike,
        plant_d: ArrayLike,
        n_floor: int,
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
        """Simulate a0 (n_floor, N) with sensor noises n0 (n_ref, N), n1 (n_sens, N) ->
        dict(J=(N,), w_hist=(N // decimate, n_w), w_final=(n_w,), u_max_abs=(n_act,),
        nonfinite_u=int, fault_counts={flag: samples}, faults=int, faults_latched=int), plus
        u=(n_act, N), a1m=(n_sens, N), fault_mask=(N,) uint32 when record=True; w_hist[s] is
        w after sample (s + 1) * decimate - 1 of this call. Chunked calls continue from the
        state. Fault injection: NaN/inf in n0/n1 make that measurement non-finite;
        a0_override (n_ref, N) / a1_override (n_sens, N) replace the measured value where
        finite (NaN: no override), e.g. a stuck sensor. a0 itself must be finite."""
    def set_plant(self, *, plant_a: ArrayLike, plant_b: ArrayLike, plant_c: ArrayLike, plant_d: ArrayLike) -> None:
        """Swap the plant for one with as many states (a step change of its parameters); the
        controller, guard and all states carry on."""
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

def bench_controller_step(controller: SelfTuningController, n_samples: int, *, seed: int = 0) -> np.ndarray:
    """Nanoseconds of each of n_samples steps (n_samples,), timed one by one in Rust on a copy of
    the controller's state with deterministic noise inputs; the median cost of an empty
    Instant pair is subtracted (single entries may be slightly negative)."""

def bench_closed_loop(closed_loop: ClosedLoop, a0: ArrayLike, *, repeats: int = 3) -> float:
    """Best wall seconds of closed_loop.run(a0) (decimate=64) over repeats, each on a copy of
    the state (the object is unchanged)."""
