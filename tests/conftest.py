import os
import subprocess
import sys

import numpy as np
import pytest

import hardmount as hm
from hardmount import _core

# The kernel path every test starts on: HARDMOUNT_TEST_KERNEL_PATH=avx512|avx2|scalar forces
# one for the whole session (`make test-kernel-paths` runs the kernels' tests on each path the
# machine has); unset or "auto", the best this CPU has. Forcing is per process: what a test
# runs in a subprocess or a worker process detects its own path.
KERNEL_PATH = os.environ.get("HARDMOUNT_TEST_KERNEL_PATH", "auto") or "auto"


def pytest_configure(config):
    try:
        _core.set_kernel_path(KERNEL_PATH)
    except ValueError as exc:
        raise pytest.UsageError(f"HARDMOUNT_TEST_KERNEL_PATH: {exc}") from None
    if KERNEL_PATH != "auto" and _core.kernel_path() != KERNEL_PATH:
        raise pytest.UsageError(f"HARDMOUNT_TEST_KERNEL_PATH={KERNEL_PATH}: this CPU has no {KERNEL_PATH} path "
                                f"(the best it forces to is {_core.kernel_path()})")


def pytest_report_header(config):
    return f"hardmount kernel path: {_core.kernel_path()}" + ("" if KERNEL_PATH == "auto" else " (forced)")


@pytest.fixture(autouse=True)
def _session_kernel_path():
    """A test that forces a path (or goes back to "auto") leaves the session's path behind it."""
    yield
    _core.set_kernel_path(KERNEL_PATH)


@pytest.fixture(scope="session")
def quick_report(tmp_path_factory):
    """`hardmount reproduce --quick` as a user runs it (a subprocess; stderr is not a terminal,
    so its progress is one line per step), run once for the session: (report folder, the
    finished process). The tests read the folder; a test that adds files copies it first."""
    out = tmp_path_factory.mktemp("quick-report")
    proc = subprocess.run([sys.executable, "-m", "hardmount.cli", "reproduce", "--quick", "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return out, proc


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
