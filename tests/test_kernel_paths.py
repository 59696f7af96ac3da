"""Runtime CPU dispatch seen from Python: the path, forcing the scalar one, and the closed loop on
both paths agreeing to rounding (FMA rounds once where the scalar path rounds twice)."""
import os

import numpy as np
import pytest

from hardmount import _core
from hardmount.model import stewart_flexible
from hardmount.selftuning.design import design_self_tuning
from hardmount.selftuning.simulate import build_closed_loop


# tests/conftest.py puts the session's path (HARDMOUNT_TEST_KERNEL_PATH) back after each test.


def test_path_names_and_forcing():
    _core.set_kernel_path("auto")
    best = _core.kernel_path()
    assert best in ("avx512", "avx2", "scalar")
    _core.set_kernel_path("scalar")
    assert _core.kernel_path() == "scalar"
    _core.set_kernel_path("auto")
    assert _core.kernel_path() == best
    with pytest.raises(ValueError, match='"auto", "scalar", "avx2" or "avx512", got "sse"'):
        _core.set_kernel_path("sse")


def test_fma_peak_is_higher_on_the_dispatched_path():
    _core.set_kernel_path("auto")
    if _core.kernel_path() == "scalar":
        pytest.skip("this CPU has no AVX2/FMA: only the scalar path")
    fused = max(_core.bench_fma_peak() for _ in range(3))
    _core.set_kernel_path("scalar")
    plain = max(_core.bench_fma_peak() for _ in range(3))
    # Four or eight lanes per FMA against a multiply and an add on SSE2 pairs: the timings of a
    # shared machine are noisy, but not by that much (13.5 against 3.9 unloaded here).
    assert fused > plain > 0
    with pytest.raises(ValueError, match="at least 1"):
        _core.bench_fma_peak(iterations=0)


def test_closed_loop_agrees_across_paths():
    model = stewart_flexible()
    design = design_self_tuning(model, n=5, method="bilinear")
    a0 = np.random.default_rng(3).standard_normal((design.n_ref, 6400))

    def run():
        loop = build_closed_loop(design, model)
        out = loop.run(a0, decimate=64)
        return out, _core.kernel_path()

    fast, path = run()
    session = os.environ.get("HARDMOUNT_TEST_KERNEL_PATH", "auto") or "auto"
    assert session == "auto" or path == session  # the forced path, back after the tests before
    again, _ = run()
    _core.set_kernel_path("scalar")
    plain, plain_path = run()
    assert plain_path == "scalar"
    # W to 1e-12 of its scale. J = e^T e is a small difference of large error-filter signals
    # (the s^2 of P2hat^-1 cancels between the banks and the mixing): perturbing a0 by one ulp
    # alone moves J by 1.4e-12 of max J on one path, as much as the paths differ (1.4e-12),
    # so J is compared at 1e-11 (docs/kernel.md, "Kernel paths").
    for key, tol in (("w_hist", 1e-12), ("J", 1e-11)):
        a, b = np.asarray(fast[key]), np.asarray(plain[key])
        np.testing.assert_array_equal(a, np.asarray(again[key]))  # bitwise within a path
        scale = np.max(np.abs(b))
        assert scale > 0
        assert np.max(np.abs(a - b)) <= tol * scale, (key, path)
    if path != "scalar":
        assert not np.array_equal(fast["J"], plain["J"]), "the two paths ran the same arithmetic"
