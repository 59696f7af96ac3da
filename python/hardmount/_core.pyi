"""Type stubs of the Rust extension (crates/hardmount-py)."""
import numpy as np
from numpy.typing import ArrayLike

__version__: str

def ss_filter(
    a: ArrayLike, b: ArrayLike, c: ArrayLike, d: ArrayLike, u: ArrayLike, *, x0: ArrayLike | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """x[k+1] = A x[k] + B u[k], y[k] = C x[k] + D u[k]; u (n_inputs, N) -> (y (n_outputs, N), x_final (n_states,))."""

def sos_filter(sos: ArrayLike, x: ArrayLike, *, zi: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]:
    """scipy.signal.sosfilt(sos, x, axis=-1, zi=zi) for 2-D x; returns (y, zf), zf (n_sections, n_channels, 2)."""
