"""The command line on hostile input: one line on stderr, a non-zero exit, no traceback."""
import argparse
import subprocess
import sys

import numpy as np
import pytest

import hostile_cli as hostile
from hardmount import cli
from hardmount.recording import Recording, save_recording


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    work = tmp_path_factory.mktemp("hostile")
    return hostile.run_corpus(workdir=work, details=True), work


def test_corpus_is_refused_cleanly(corpus):
    summary, _ = corpus
    assert summary["tried"] >= 150
    bad = {n: summary["cases"][n] for n in summary["not_refused"]}
    assert not bad, f"not refused cleanly: {bad}"
    assert summary["refused_cleanly"] == summary["tried"]
    assert summary["crashes"] == 0 and summary["tracebacks"] == 0


def test_every_case_says_which_command_and_exits_by_kind(corpus):
    summary, _ = corpus
    for name, (rc, err) in summary["cases"].items():
        assert err.startswith("hardmount"), (name, err)
        assert rc in (1, 2), (name, rc, err)  # 2: a bad command line, 1: input refused at run time


def test_full_disk_leaves_no_partial_or_temporary_files(corpus):
    summary, work = corpus
    for name in ("subprocess-export-disk-full", "subprocess-tune-disk-full", "subprocess-frf-disk-full",
                 "subprocess-design-disk-full"):
        assert "File too large" in summary["cases"][name][1], summary["cases"][name]
    leftovers = sorted(p.name for p in work.rglob("*") if p.name.startswith(("full", ".full", "frf.", ".frf")))
    assert leftovers == []


def test_corpus_covers_the_named_cases(corpus):
    names = set(corpus[0]["cases"])
    for expected in ("export--fs='0'", "export--n='0'", "export--mu-bar='2'", "export--u-max='-5'",
                     "export--sensor-max='nan'", "bench--samples='0'", "bench--seconds='0'",
                     "frf-recording-one-sample.npz", "frf-inputs-unknown", "export-model-K-and-D-zero.toml",
                     "tune-recording-scaled-1e300.npz", "frf-recording-fs-true.npz", "tune-model-complex-B.npz",
                     "export-out-folder", "export-out-dev-full", "export-out-proc",
                     "design-plant-unstable.toml", "design-plant-improper.mat", "design-plant-pickled.npz",
                     "export-plant-and-model", "tune-plant-rate-differs", "frf-plant-channels-differ",
                     "sweep-plant-p2-only", "identify-recording-no-u", "identify-recording-dependent-u",
                     "subprocess-design-disk-full"):
        assert expected in names


def _run(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.parametrize("argv, message", [
    (["export", "x.hmc", "--fs", "0"], "--fs: must be a finite number in (0, 1e+06], got '0'"),
    (["design", "/nonexistent/plant.toml"], "argument FILE: file '/nonexistent/plant.toml' does not exist"),
    (["identify", "/dev/zero"], "'/dev/zero' is not a regular file; give a regular file"),
    (["export", "x.hmc", "--mu-bar", "2"], "--mu-bar: must be a finite number in (0, 2), got '2'"),
    (["bench", "--samples", "0"], "--samples: must be a whole number from 1 to 1000000000, got '0'"),
    (["frf", "/dev/zero"], "'/dev/zero' is not a regular file; give a regular file"),
    (["tune", "/nonexistent/r.npz"], "does not exist"),
])
def test_parse_errors_are_one_line_with_exit_2(capsys, argv, message):
    rc, _, err = _run(capsys, *argv)
    assert rc == 2 and message in err and err.count("\n") == 1


def test_debug_shows_the_traceback(tmp_path, capsys):
    rec = tmp_path / "one.npz"
    save_recording(Recording(a0=np.ones((1, 1)), a1=np.ones((1, 1)), fs=100.0), rec)
    rc, _, err = _run(capsys, "frf", rec, "--out", tmp_path / "frf")
    assert rc == 1 and "needs at least 64" in err and err.count("\n") == 1
    with pytest.raises(ValueError, match="needs at least 64"):
        cli.main(["frf", str(rec), "--out", str(tmp_path / "frf"), "--debug"])
    with pytest.raises(ValueError, match="needs at least 64"):
        cli.main(["--debug", "frf", str(rec), "--out", str(tmp_path / "frf")])


def test_unexpected_failure_is_one_line_with_exit_3(monkeypatch, capsys, tmp_path):
    def broken(args):
        return {}["no such key"]

    monkeypatch.setattr(cli, "_export", broken)
    rc, _, err = _run(capsys, "export", tmp_path / "x.hmc")
    assert rc == 3 and "unexpected KeyError" in err and "--debug" in err and err.count("\n") == 1


def test_value_error_from_a_library_is_not_counted_as_a_refusal():
    def raise_in_numpy():
        np.zeros(3).reshape(7)

    with pytest.raises(ValueError) as info:
        raise_in_numpy()
    assert not cli._refused_by_hardmount(info.value)
    with pytest.raises(ValueError) as info:
        Recording(a0=np.ones((1, 2)), a1=np.ones((1, 2)), fs=-1.0)
    assert cli._refused_by_hardmount(info.value)


def test_every_numeric_option_is_checked_when_parsed():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for command, p in sub.choices.items():
        for action in p._actions:
            assert action.type not in (int, float), (command, action.dest)


@pytest.mark.parametrize("text", ["0", "-3", "1.5", "x", "", "1e3"])
def test_positive_int_refuses(text):
    with pytest.raises(argparse.ArgumentTypeError, match="whole number"):
        cli.positive_int(text)


@pytest.mark.parametrize("text", ["nan", "inf", "-inf", "1e400", "0", "-1", "one"])
def test_positive_float_refuses(text):
    with pytest.raises(argparse.ArgumentTypeError, match="finite number"):
        cli.positive_float(text)


def test_range_types_accept_their_range():
    assert cli.int_range(1, 20)(" 20 ") == 20
    assert cli.float_range(0.0, 2.0, hi_open=True)("1.999") == 1.999
    assert cli.float_range(0.0, 1.0, lo_open=False, hi_open=True)("0") == 0.0


def test_tune_out_writes_exactly_the_path_given(tmp_path):
    """--out w.txt writes w.txt (text, W row by row), not w.txt.npz."""
    from hardmount.cli import _save_weights

    w = np.arange(24.0)
    _save_weights(str(tmp_path / "w.txt"), w=w, n_act=2, n=5, method="bilinear")
    _save_weights(str(tmp_path / "w.csv"), w=w, n_act=2, n=5, method="bilinear")
    _save_weights(str(tmp_path / "w.npz"), w=w, n_act=2, n=5, method="bilinear")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w.csv", "w.npz", "w.txt"]
    np.testing.assert_array_equal(np.loadtxt(tmp_path / "w.txt"), w.reshape(2, 12))
    np.testing.assert_array_equal(np.loadtxt(tmp_path / "w.csv", delimiter=","), w.reshape(2, 12))
    np.testing.assert_array_equal(np.load(tmp_path / "w.npz")["w"], w)


def test_subprocess_errors_are_one_line(tmp_path):
    """As a user runs it: the installed entry point's module, a fresh interpreter."""
    for argv in (["export", str(tmp_path / "x.hmc"), "--n", "0"], ["bench", "--seconds", "0"],
                 ["frf", str(tmp_path)]):
        proc = subprocess.run([sys.executable, "-m", "hardmount.cli", *argv], capture_output=True, text=True,
                              timeout=120)
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
