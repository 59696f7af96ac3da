import numpy as np
import pytest

import hardmount as hm


@pytest.fixture(scope="session")
def flexible12():
    return hm.stewart_flexible()


@pytest.fixture(scope="session")
def rigid6():
    return hm.stewart_rigid()


@pytest.fixture(scope="session")
def freq_0p1_3k():
    """400 log-spaced frequencies over the paper's plotting range."""
    return hm.log_frequencies(0.1, 3000.0, 400)


A_HZ = 2.0  # the paper's weak-integrator corner a = 2 Hz
A_PAPER = 2 * np.pi * A_HZ  # the same in rad/s, for the formulas


def rel_err(x, ref):
    """Largest error per frequency relative to the largest |ref| entry at that frequency."""
    x, ref = np.asarray(x), np.asarray(ref)
    if ref.ndim == 3:
        return float(np.max(np.abs(x - ref).max(axis=(0, 1)) / np.abs(ref).max(axis=(0, 1))))
    return float(np.max(np.abs(x - ref) / np.abs(ref)))
