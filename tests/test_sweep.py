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
    sync = run_sweep(two_cases, scheduler="synchronous", progress=False)
    # Not bit for bit: the workers run BLAS on one thread (sweep.WORKER_ENV) and on the kernel
    # path they detect, this process on its default thread count and on the path it runs (a
    # forced one in `make test-kernel-paths`). A threaded BLAS reduction sums in another order
    # (rounding, relative n eps), and the closed loop carries rounding on at the floor
    # docs/kernel.md measures: one ulp on a0 moves J by 1.5e-12 of max J, the kernel paths
    # differ by 1e-12 of W. 1e-9 relative is that floor with a margin of 1000; a case that
    # ran with another seed or model differs in the first digits.
    assert len(procs.rows) == len(sync.rows) == len(two_cases)
    for got, want in zip(procs.rows, sync.rows):
        assert got.keys() == want.keys()
        for key, v in want.items():
            if isinstance(v, float):
                assert got[key] == pytest.approx(v, rel=1e-9, abs=0), key
            else:
                assert got[key] == v, key
    meta = dict(procs.meta)
    assert meta.pop("seconds") > 0
    assert meta == {"tasks": 2, "batch": 1, "workers": 2, "plant_seconds": sum(c.duration_s for c in two_cases)}
    with pytest.raises(ValueError, match="workers"):
        run_sweep(two_cases, workers=0)


def _failing_savefig(self, fname, *args, **kwargs):
    """Fails midway: some bytes of the image are out, then the rendering dies."""
    fname.write(b"\x89PNG\r\n\x1a\n half an image")
    raise RuntimeError("rendering died midway")


def test_a_plot_that_fails_midway_leaves_the_old_file(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    from hardmount._files import save_figure
    from hardmount.plots import new_figure

    path = tmp_path / "sweep.png"
    fig, ax = new_figure()
    ax.plot([0, 1], [0, 1])
    save_figure(fig, path, dpi=50)
    old = path.read_bytes()
    assert old.startswith(b"\x89PNG") and len(old) > 1000
    monkeypatch.setattr(Figure, "savefig", _failing_savefig)
    with pytest.raises(RuntimeError, match="midway"):
        save_figure(fig, path, dpi=50)
    assert path.read_bytes() == old
    with pytest.raises(RuntimeError, match="midway"):
        save_figure(fig, tmp_path / "new.png")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sweep.png"]  # no new file, no temporary


def test_the_sweep_command_writes_whole_files_or_none(tmp_path, monkeypatch, capsys):
    from matplotlib.figure import Figure

    from hardmount import cli

    monkeypatch.setattr(Figure, "savefig", _failing_savefig)
    rc = cli.main(["sweep", "--cases", "1", "--duration", "0.5", "--scheduler", "synchronous", "--out",
                   str(tmp_path)])
    last = capsys.readouterr().err.splitlines()[-1]  # after the progress lines
    assert rc == 3 and last.startswith("hardmount sweep: unexpected RuntimeError: rendering died midway"), last
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sweep.csv"]  # no 0-byte sweep.png beside it
    assert (tmp_path / "sweep.csv").read_text().count("\n") == 2


def test_a_csv_that_fails_midway_leaves_the_old_file(tmp_path):
    from hardmount.sweep import SweepResult

    class Unprintable:
        def __str__(self):
            raise RuntimeError("a value that cannot be written")

    path = SweepResult([{"seed": 0, "finite": True}], "synchronous").to_csv(tmp_path / "sweep.csv")
    old = path.read_bytes()
    with pytest.raises(RuntimeError, match="cannot be written"):
        SweepResult([{"seed": 1, "finite": True}, {"seed": 2, "finite": Unprintable()}], "s").to_csv(path)
    assert path.read_bytes() == old == b"seed,finite\r\n0,True\r\n"  # csv's own line ends, as before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sweep.csv"]


def _two_mode_plant(gain):
    from test_update_optimum import DT, _modes

    from hardmount import discrete_tf_matrix
    from hardmount.plant_file import Plant

    a = _modes((40.0, 0.02), (230.0, 0.01))
    b2, b1 = np.array([0.02, 0.03, -0.01, 0.005]), np.array([0.01, -0.004, 0.006])
    return Plant(discrete_tf_matrix([[b1 * gain, b2 * gain]], [[a, a]], dt=DT, delay=[[1, 2]]), 1,
                 ("floor", "act"), ("top",), "two modes")


def test_rows_report_the_guard_and_a_held_run_is_not_judged(monkeypatch):
    """A true plant 1e100 times the nominal one puts a1 beyond a1_max from the first sample:
    every output is held and J stays 0. The row says so and judges nothing from it."""
    import hardmount.sweep as sweep

    case = make_cases(1, duration_s=1.0, plant=_two_mode_plant(1.0))[0]
    good = evaluate_case(case)
    assert good["judged"] and good["held_samples"] == good["nonfinite_output_samples"] == 0
    assert "HOLDING" not in good["faults"].split() and np.isfinite(good["bias_vs_true_wstar"])
    monkeypatch.setattr(sweep, "perturbed_plant", lambda plant, rel, seed: _two_mode_plant(1e100))
    held = evaluate_case(case)
    assert held["finite"] and not held["judged"]  # finite numbers, none of them the controller's
    assert held["held_samples"] > 0.99 * 2000 and {"HOLDING", "OUT_OF_RANGE"} <= set(held["faults"].split())
    assert held["J_tail"] == 0.0
    for key in ("bias_vs_true_wstar", "bias_vs_wopt", "reduction_db_selftuned"):
        assert np.isnan(held[key]), key
    assert held.keys() == good.keys()


def test_lane_rows_name_the_latched_flags(two_cases):
    row = evaluate_case(two_cases[0])
    assert row["judged"] and row["held_samples"] == 0 and row["nonfinite_output_samples"] == 0  # counted per lane
    assert "HOLDING" not in row["faults"].split() and "NONFINITE_OUTPUT" not in row["faults"].split()
