"""`hardmount bench` runs and reports every key (a smoke test: timings are not asserted)."""
import json
import subprocess
import sys

KEYS = {"controller_step_ns_median", "controller_step_ns_p999", "sim_realtime_factor",
        "numpy_reference_speed_ratio", "macs_per_sample", "macs_per_sample_minimum",
        "kernel_path", "fma_peak_macs_per_ns", "sim_peak_ratio"}


def test_bench_writes_json(tmp_path):
    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, "-m", "hardmount.cli", "bench", "--samples", "2000", "--seconds", "0.5",
                           "--json", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    r = json.loads(out.read_text())
    assert KEYS <= set(r)
    assert r["macs_per_sample"] >= r["macs_per_sample_minimum"] > 0
    assert "real-time factor" in proc.stdout
    assert r["kernel_path"] in ("avx512", "avx2", "scalar")
    assert f"kernels {r['kernel_path']}" in proc.stdout.splitlines()[0]
    # The loop cannot beat the machine's peak for its own multiply-adds.
    assert r["fma_peak_macs_per_ns"] > 0 and r["sim_peak_ratio"] > 1.0
