"""`hardmount bench` runs and reports every key (a smoke test: timings are not asserted), and
the numba comparison is defined as documented: numba's ns per sample over Rust's, both from
the same run; absent, with its table rows, when numba is not importable."""
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from hardmount import _core, bench
from hardmount.model import stewart_flexible
from hardmount.selftuning.design import design_self_tuning, discrete_plant

KEYS = {"controller_step_ns_median", "controller_step_ns_p999", "sim_realtime_factor", "sim_ns_per_sample",
        "numpy_reference_speed_ratio", "macs_per_sample", "macs_per_sample_minimum",
        "lanes_realtime_factor_per_core", "any_plant", "kernel_path", "fma_peak_macs_per_ns", "sim_peak_ratio",
        "realtime_factor_at_fma_peak", "sim_ns_per_sample_by_path", "rls"}
NUMBA_KEYS = {"numba_ns_per_sample", "numba_speed_ratio", "numba_compile_seconds", "numba_version"}
HAVE_NUMBA = importlib.util.find_spec("numba") is not None
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def short_bench_after_scalar():
    """One short in-process bench run with the scalar path forced before it (each run compiles
    numba's kernel anew: seconds), shared by the tests that need one: (result, the path that
    runs after it). The path that ran before the fixture is put back."""
    before = _core.kernel_path()
    _core.set_kernel_path("auto")
    restore = "auto" if _core.kernel_path() == before else before
    try:
        _core.set_kernel_path("scalar")
        r = bench.run_bench(controller_samples=200, sim_seconds=0.05, reference_seconds=0.01)
        return r, _core.kernel_path()
    finally:
        _core.set_kernel_path(restore)


def test_bench_writes_json(tmp_path):
    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, "-m", "hardmount.cli", "bench", "--samples", "2000", "--seconds", "0.5",
                           "--json", str(out)], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    r = json.loads(out.read_text())
    assert KEYS <= set(r)
    assert r["macs_per_sample"] >= r["macs_per_sample_minimum"] > 0
    assert "real-time factor" in proc.stdout
    lanes = r["lanes"]
    plant_seconds = lanes["n_lanes"] * lanes["seconds"]
    assert r["lanes_realtime_factor_per_core"] == lanes["lanes_realtime_factor_per_core"]
    assert plant_seconds / r["lanes_realtime_factor_per_core"] > 0  # CPU seconds of the call
    assert r["lanes_form"] == "vector" and r["lanes_per_lane_realtime_factor_per_core"] > 0
    # no loop beats the FMA peak for its multiply-adds
    assert 0 < r["lanes_peak_fraction"] < 1
    assert set(r["anc"]) == {f"{u}_{f}_hz" for u in ("fxlms", "mfxrls") for f in (800, 2000)}
    for name, e in r["anc"].items():
        assert e["taps"] == 200 and e["n_weights"] == 200, name
        assert e["peak_ratio"] > 1 and e["macs_per_sample_closed_loop"] > 2 * 200, name
        assert e["sim_ns_per_sample"] == pytest.approx(e["peak_ratio"] * e["peak_ns_per_sample"], rel=1e-12)
        assert f"SISO {e['update']} 200 taps at {e['fs']:.0f} Hz" in proc.stdout
    assert "each lane's controller on its own" in proc.stdout
    for name, e in r["any_plant"].items():
        assert e["macs_per_sample"] >= e["macs_per_sample_minimum"] > 0, name
        assert f"{name} ({e['update']}" in proc.stdout
    # mfxrls where its N^2 is largest: the step and its load at 6400 Hz, as timed
    assert set(r["rls"]) == {"siso_200_taps", "paper_6x6"}
    for name, e in r["rls"].items():
        assert e["realtime_load_at_6400_hz"] == pytest.approx(e["controller_step_ns_median"] * 6400e-9, rel=1e-12)
        assert e["macs_per_sample"] > e["n_sens"] * 2 * e["n_weights"] ** 2
        assert f"mfxrls {name.replace('_', ' ')}" in proc.stdout
    o = r["one_bank"]  # the one-bank error filter, timed beside the three banks
    assert o["macs_per_sample"] < r["macs_per_sample"] and o["macs_per_sample_closed_loop"] < r["macs_per_sample_closed_loop"]
    assert o["speed_ratio"] == pytest.approx(o["three_banks_sim_ns_per_sample"] / o["sim_ns_per_sample"], rel=1e-12)
    assert "one-bank error filter, closed loop" in proc.stdout
    assert r["kernel_path"] in ("avx512", "avx2", "scalar")
    assert f"{r['kernel_path']} kernels" in proc.stdout.splitlines()[0]
    # Every path the machine has, the default one among them, timed on its own.
    by_path = r["sim_ns_per_sample_by_path"]
    assert r["kernel_path"] in by_path and "scalar" in by_path
    assert set(by_path) <= {"avx512", "avx2", "scalar"} and all(ns > 0 for ns in by_path.values())
    for p, ns in by_path.items():
        assert f"closed loop on the {p} path" in proc.stdout
    # The loop cannot beat the machine's peak for its own multiply-adds.
    assert r["fma_peak_macs_per_ns"] > 0 and r["sim_peak_ratio"] > 1.0
    assert r["sim_peak_ratio"] == pytest.approx(
        r["sim_ns_per_sample"] * r["fma_peak_macs_per_ns"] / r["macs_per_sample_closed_loop"], rel=1e-12)
    # The real-time factor no kernel of this multiply-add count can beat here, and every loop
    # (single, lanes) below it: 6400 samples per second of the plant.
    peak_rt = r["fma_peak_macs_per_ns"] * 1e9 / r["macs_per_sample_closed_loop"] / 6400
    assert r["realtime_factor_at_fma_peak"] == pytest.approx(peak_rt, rel=1e-12)
    assert r["sim_realtime_factor"] < peak_rt and r["lanes_realtime_factor_per_core"] < peak_rt
    assert f"at the FMA peak {peak_rt:.0f}x" in proc.stdout
    n_sim = round(r["sim_seconds_simulated"] * 6400)
    assert r["sim_ns_per_sample"] == pytest.approx(r["sim_wall_seconds"] / n_sim * 1e9, rel=1e-12)
    # The work on a0 alone: the controller's part timed (a part of the loop's sample), the
    # plant's a0 columns counted from the discrete plant, and the block form's bound from both.
    model = stewart_flexible()
    d = design_self_tuning(model, n=5, method="bilinear")
    n_states = discrete_plant(model, d.fs, d.method).A.shape[0]
    assert r["floor_driven_plant_macs_per_sample"] == d.n_ref * (n_states + d.n_sens)
    assert 0 < r["floor_driven_controller_ns_per_sample"] < r["floor_driven_ns_per_sample"] < r["sim_ns_per_sample"]
    assert r["floor_driven_ns_per_sample"] == pytest.approx(
        r["floor_driven_controller_ns_per_sample"]
        + r["floor_driven_plant_macs_per_sample"] * r["sim_ns_per_sample"] / r["macs_per_sample_closed_loop"], rel=1e-9)
    assert r["block_form_speedup_bound"] == pytest.approx(
        r["sim_ns_per_sample"] / (r["sim_ns_per_sample"] - r["floor_driven_ns_per_sample"]), rel=1e-9)
    assert "its work on a0 alone" in proc.stdout
    if HAVE_NUMBA:
        assert NUMBA_KEYS <= set(r)
        assert r["numba_speed_ratio"] == pytest.approx(r["numba_ns_per_sample"] / r["sim_ns_per_sample"], rel=1e-12)
        assert r["numba_compile_seconds"] > 0
        assert "numba / Rust closed loop" in proc.stdout
    else:
        assert not NUMBA_KEYS & set(r)


def test_without_numba_the_comparison_is_absent(monkeypatch):
    monkeypatch.setitem(sys.modules, "numba", None)  # as if not installed
    assert bench.numba_kernel() is None
    before = _core.kernel_path()
    r = bench.run_bench(controller_samples=200, sim_seconds=0.05, reference_seconds=0.01)
    assert _core.kernel_path() == before  # the paths timed one by one, the default one back
    assert KEYS <= set(r) and not NUMBA_KEYS & set(r)
    table = bench.format_table(r)
    assert "closed loop, ns per sample" in table and "numba" not in table
    # what the timings depend on, printed with them
    m = r["machine"]
    assert m["cores"] >= 1 and m["kernel_path"] == r["kernel_path"]
    assert f"{m['cores']} core" in table.splitlines()[0] and f"{m['kernel_path']} kernels" in table.splitlines()[0]


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba is not installed")
def test_numba_kernel_is_the_tests_one():
    kernel = bench.numba_kernel()
    assert Path(kernel.__file__).resolve() == ROOT / "tests" / "numba_kernel.py"


def test_sweep_scaling_is_run_sweep_timed(short_bench_after_scalar):
    """`hardmount bench --sweep`: run_sweep's own wall time per worker count, the speedup
    their ratio, and the table rows."""
    r = bench.sweep_scaling(4, duration_s=0.5, workers=(1, 2), repeats=1)["sweep"]
    assert r["cases"] == 4 and set(r["seconds"]) == {"1", "2"}
    assert all(t > 0 for t in r["seconds"].values())
    assert r["speedup"]["1"] == 1.0
    assert r["speedup"]["2"] == pytest.approx(r["seconds"]["1"] / r["seconds"]["2"], rel=1e-12)
    table = bench.format_table({**short_bench_after_scalar[0], "sweep": r})
    assert "sweep of 4 cases of 0.5 s, 2 worker(s)" in table


def test_bench_sweep_option_is_checked():
    proc = subprocess.run([sys.executable, "-m", "hardmount.cli", "bench", "--sweep", "0"], capture_output=True,
                          text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 2 and "--sweep" in proc.stderr and "Traceback" not in proc.stderr


def test_missed_targets_are_named():
    r = {"targets": {"controller_step_ns_median_max": 150.0, "sim_realtime_factor_min": 800.0,
                     "sim_peak_ratio_max": 4.0, "numba_speed_ratio_min": 4.0,
                     "lanes_realtime_factor_per_core_min": 4000.0},
         "controller_step_ns_median": 149.0, "sim_realtime_factor": 799.0, "sim_peak_ratio": 4.0,
         "lanes_realtime_factor_per_core": 4001.0}
    assert bench.missed_targets(r) == ["closed loop real time"]  # numba absent: not judged
    r["numba_speed_ratio"] = 1.5
    assert bench.missed_targets(r) == ["closed loop real time", "numba ratio"]
    assert bench.missed_targets({}) == []


def test_forced_path_survives_the_bench(short_bench_after_scalar):
    """A path forced before the bench is forced again after it."""
    r, after = short_bench_after_scalar
    assert after == "scalar" and r["kernel_path"] == "scalar"


def test_limits_say_what_the_run_measured():
    r = {"targets": {"lanes_realtime_factor_per_core_min": 4000.0}, "realtime_factor_at_fma_peak": 3675.0,
         "macs_per_sample_closed_loop": 2306, "sim_ns_per_sample_by_path": {"avx512": 430.0, "avx2": 440.0}}
    lines = bench.limits(r, ["closed loop real time", "lanes"])
    assert "above this machine's FMA peak, at most 3675x for 2306 multiply-adds" in lines[0]
    assert "440 ns per sample on the avx2 path, 430 ns on avx512 (avx2 / avx512 1.02x)" in lines[1]
    assert "docs/kernel.md" in lines[-1]
    # A lanes target below the peak is not called unreachable; without both SIMD paths no ratio.
    r["realtime_factor_at_fma_peak"] = 5000.0
    r["sim_ns_per_sample_by_path"] = {"scalar": 600.0}
    assert len(bench.limits(r, ["closed loop real time", "lanes"])) == 1
    # With the work on a0 alone measured: what a block form of it could give at most.
    r.update(floor_driven_ns_per_sample=65.0, sim_ns_per_sample=346.0, block_form_speedup_bound=346 / 281)
    line = bench.limits(r, ["closed loop real time"])[-2]
    assert "65 of 346 ns" in line and "at most 1.23x faster" in line
