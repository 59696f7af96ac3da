"""Time-domain filtering of discrete systems, run sample by sample in the Rust core."""
from __future__ import annotations

import numpy as np

from . import _core
from .lti import StateSpace

__all__ = ["lsim_discrete", "sosfilt"]


def lsim_discrete(sys: StateSpace, u, x0=None) -> tuple[np.ndarray, np.ndarray]:
    """Simulate a discrete StateSpace: u (n_inputs, n_samples) -> y (n_outputs, n_samples), x_final."""
    if not sys.is_discrete:
        raise ValueError("lsim_discrete needs a discrete system: call sys.discretize(dt, method) first")
    u = np.asarray(u, dtype=float)
    if u.ndim == 1 and sys.n_inputs == 1:
        u = u[None, :]
    if u.ndim != 2 or u.shape[0] != sys.n_inputs:
        raise ValueError(f"u must have shape (n_inputs, n_samples) = ({sys.n_inputs}, N), got {u.shape}")
    return _core.ss_filter(sys.A, sys.B, sys.C, sys.D, np.ascontiguousarray(u), x0=x0)


def sosfilt(sos, x, zi=None) -> tuple[np.ndarray, np.ndarray]:
    """The same second-order sections on every row of x (n_channels, n_samples); scipy's zi layout."""
    x = np.atleast_2d(np.asarray(x, dtype=float))
    return _core.sos_filter(np.asarray(sos, dtype=float), np.ascontiguousarray(x), zi=zi)
