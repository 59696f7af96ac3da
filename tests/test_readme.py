"""Every code block of README.md runs as written, in a fresh folder, as a new user would."""
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

import hardmount

# the subprocesses run in a fresh folder; they import the same hardmount as this test
ENV = {**os.environ, "MPLBACKEND": "Agg",
       "PYTHONPATH": os.pathsep.join([str(Path(hardmount.__file__).resolve().parents[1]),
                                      os.environ.get("PYTHONPATH", "")])}
README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"^```(\w+)\n(.*?)^```", README.read_text(), flags=re.S | re.M)
PYTHON = [code for lang, code in BLOCKS if lang == "python"]
SHELL = [line.split("#")[0].strip() for lang, code in BLOCKS if lang == "sh" for line in code.splitlines()]
SHELL = [line for line in SHELL if line]

# Shell lines this test does not run: they build the package, run the whole suite, or run
# for minutes or against a cluster. Their options are still checked against the parser.
NOT_RUN = {
    "pip install . && hardmount reproduce": "builds the Rust core; tests/test_reproduce.py runs the study (--quick)",
    "make test": "the whole test suite, this test included",
    "make install-c": "installs into /usr/local; tests/c/test_install.sh runs it into a temporary prefix",
    "hardmount sweep --cases 64 --rel 0.1": "minutes of Dask work; tests/test_sweep.py runs a small sweep",
    "hardmount sweep --cases 1000 --scheduler tcp://host:8786": "needs a Dask cluster",
    "hardmount reproduce --model my.toml --out my-report": "the full study; "
                                                           "tests/test_cli_model.py runs it --quick on a model",
}


def test_readme_has_the_blocks_this_test_expects():
    assert len(PYTHON) >= 3
    assert set(NOT_RUN) <= set(SHELL), set(NOT_RUN) - set(SHELL)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("readme")


@pytest.mark.parametrize("index", range(len(PYTHON)))
def test_python_block_runs(index, workdir):
    code = PYTHON[index]
    proc = subprocess.run([sys.executable, "-c", code], cwd=workdir, capture_output=True, text=True,
                          timeout=300, env=ENV)
    assert proc.returncode == 0, f"README python block {index + 1} failed:\n{code}\n{proc.stderr}"


def test_shell_lines_run(workdir, monkeypatch):
    """After the Python blocks (which write recording.csv and my.toml), the commands run."""
    monkeypatch.chdir(workdir)  # the lines not run are still parsed, and --model reads its file then
    if not (workdir / "recording.csv").exists():
        for code in PYTHON:
            subprocess.run([sys.executable, "-c", code], cwd=workdir, check=True, capture_output=True, env=ENV)
    from hardmount.cli import build_parser

    ran = 0
    for line in SHELL:
        if line in NOT_RUN:
            for part in line.split("&&"):
                argv = shlex.split(part)
                if argv[0] == "hardmount":
                    build_parser().parse_args(argv[1:])  # the options exist
            continue
        argv = shlex.split(line)
        assert argv[0] == "hardmount", f"README shell line {line!r} is neither run nor listed in NOT_RUN"
        proc = subprocess.run([sys.executable, "-m", "hardmount.cli", *argv[1:]], cwd=workdir,
                              capture_output=True, text=True, timeout=300, env=ENV)
        assert proc.returncode == 0, f"{line}\n{proc.stderr}"
        ran += 1
    assert ran >= 2
    assert (workdir / "frf" / "frf.png").stat().st_size > 10_000
    assert (workdir / "weights.npz").exists()
