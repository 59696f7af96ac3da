"""Every option of the command line shows its default in --help; frequencies are given in Hz."""
import argparse
import subprocess
import sys

import pytest

from hardmount.cli import build_parser


def _subparsers():
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices


@pytest.mark.parametrize("command", sorted(_subparsers()))
def test_every_option_with_a_default_shows_it(command):
    sub = _subparsers()[command]
    text = sub.format_help()
    for action in sub._actions:
        if not action.option_strings or action.default in (None, False, argparse.SUPPRESS):
            continue
        help_text = sub._get_formatter()._expand_help(action)
        assert "default" in help_text, (command, action.option_strings, help_text)
    assert "rad/s" not in text


def test_tune_takes_the_corner_in_hz(tmp_path):
    tune = _subparsers()["tune"]
    assert "--a-hz" in tune.format_help() and "--a " not in tune.format_help()
    rec = tmp_path / "rec.csv"
    rec.write_text("t,a0\n")  # options are checked when parsed: the file must exist
    assert build_parser().parse_args(["tune", str(rec), "--a-hz", "4"]).a_hz == 4.0
    assert build_parser().parse_args(["tune", str(rec)]).a_hz == 2.0


@pytest.mark.parametrize("bad", ["-1", "0", "fast", "inf"])
def test_a_bad_corner_is_one_line(bad, tmp_path):
    rec = tmp_path / "rec.csv"
    rec.write_text("t,a0\n")
    p = subprocess.run([sys.executable, "-m", "hardmount.cli", "tune", str(rec), f"--a-hz={bad}"],
                       capture_output=True, text=True)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert "--a-hz: must be a positive frequency in Hz" in p.stderr.splitlines()[-1]
