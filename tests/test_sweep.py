"""Robustness sweeps: cases are seeded and independent, so any scheduler gives the same rows."""
import re
import subprocess
import sys

import numpy as np
import pytest

from hardmount.sweep import evaluate_case, make_cases, run_sweep


@pytest.fixture(scope="module")
def two_cases():
    return make_cases(2, rel=0.1, duration_s=3.0)


def test_case_is_reproducible(two_cases):
    a, b = evaluate_case(two_cases[0]), evaluate_case(two_cases[0])
    assert a == b
    assert a["finite"] and a["nominal_error"] > 0.005  # the true plant is really off nominal


def test_schedulers_agree(two_cases):
    sync = run_sweep(two_cases, scheduler="synchronous", progress=False)
    threads = run_sweep(two_cases, scheduler="threads", progress=False)
    assert sync.rows == threads.rows
    s = sync.summary()
    assert s["cases"] == 2 and s["finite"] == 2
    fig, (_, ax) = sync.plot(label="two cases", color="tab:red")
    points = ax.collections[0]
    assert points.get_label() == "two cases" and len(points.get_offsets()) == 2
    assert repr(sync) == "SweepResult(2 cases, 2 finite, scheduler 'synchronous')"


def test_refuses_unknown_scheduler(two_cases):
    with pytest.raises(ValueError, match="scheduler"):
        run_sweep(two_cases, scheduler="gpu")
    with pytest.raises(ValueError, match="n_cases"):
        make_cases(0)


def test_longer_tuning_beats_model_based():
    """After 60 s on a plant 10 % off nominal, self-tuning transmits less than the nominal model-based."""
    r = evaluate_case(make_cases(1, rel=0.1, duration_s=60.0, first_seed=3)[0])
    assert r["reduction_db_selftuned"] > r["reduction_db_model_based"] + 3
    assert r["bias_vs_true_wstar"] < 0.5 * r["nominal_error"]


def test_sweep_command(tmp_path):
    p = subprocess.run([sys.executable, "-m", "hardmount.cli", "sweep", "--cases", "2", "--duration", "2",
                        "--scheduler", "synchronous", "--out", str(tmp_path)], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "sweep.csv").read_text().count("\n") == 3
    assert "cases stayed finite" in p.stdout
    # the throughput line: 2 cases of 2 s each tuned
    assert re.search(r"^2 cases \(4 plant-seconds tuned, with their design work\) in [0-9.]+ s: [0-9]+x real time$",
                     p.stdout, re.M), p.stdout


def test_scheduler_address(two_cases):
    """The cluster path: a Dask scheduler address (here a local in-process cluster)."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        remote = run_sweep(two_cases, scheduler=cluster.scheduler_address, progress=False)
    assert remote.rows == run_sweep(two_cases, scheduler="synchronous", progress=False).rows


def test_local_processes_and_batches_agree(two_cases):
    """Two worker processes, one case per task: the rows of the synchronous run."""
    procs = run_sweep(two_cases, scheduler="processes", workers=2, batch=1, progress=False)
    assert procs.rows == run_sweep(two_cases, scheduler="synchronous", progress=False).rows
    meta = dict(procs.meta)
    assert meta.pop("seconds") > 0
    assert meta == {"tasks": 2, "batch": 1, "workers": 2, "plant_seconds": sum(c.duration_s for c in two_cases)}
    with pytest.raises(ValueError, match="workers"):
        run_sweep(two_cases, workers=0)
