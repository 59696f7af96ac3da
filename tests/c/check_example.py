"""examples/c/step_controller against Python, for tests/c/test_install.sh.

Exports the paper's controller with the installed package's command line (`hardmount export`,
as examples/c/README.md does), records closed-loop measurements of that controller on the
paper's plant, runs each given build of the example on them and compares its outputs with
Python's (`hardmount.export.controller_from_file(...).run`) for the same inputs; then the
same for the shipped identified example (hardmount.examples.identified_rig, quick: a 4000 Hz
plant identified from its recording, designed, tuned and exported), its controller file
stepped on closed-loop measurements of the true rig; then checks that every error of the
example is one line on stderr with a non-zero exit status.

Usage: check_example.py WORKDIR PC_VERSION EXE [EXE ...]
"""
import subprocess
import sys
from pathlib import Path

import numpy as np

import hardmount as hm
from hardmount import _core, export
from hardmount.examples.identified_rig import FS as RIG_FS, STEP_RTOL, tuned_controller_file
from hardmount.selftuning.design import design_self_tuning
from hardmount.selftuning.simulate import build_closed_loop

N = 4000  # 0.6 s at 6400 Hz: the weights move visibly (checked below)
# The export's options, and the same design in Python to record the closed loop's a1.
CLI = ["--n", "5", "--fs", "6400", "--method", "bilinear", "--mu-bar", "0.05", "--weights", "w_star"]
DESIGN = dict(n=5, fs=6400.0, method="bilinear", mu_bar=0.05)
# The example and Python run the same Rust core on the same kernel path (checked below: both
# dispatch at run time on this CPU), and %.17g reads back as the same double, so the outputs
# agree bit for bit when the wheel and the library are built from one source (this check
# measures 0). The bound is tests/c/test_controller.c's for the same comparison; different
# kernel paths differ by up to 8e-12 of max |u| (docs/kernel.md), which is why the path is
# required to match rather than the bound widened.
RTOL = 1e-12
assert STEP_RTOL == RTOL  # the identified example states the same bound for its file against memory


def fail(msg):
    print(f"check_example: FAIL {msg}", file=sys.stderr)
    sys.exit(1)


def run(exe, args, stdin=""):
    return subprocess.run([str(exe), *args], input=stdin, capture_output=True, text=True, timeout=120)


def one_error_line(proc, what, status, needle):
    lines = proc.stderr.splitlines()
    if proc.returncode != status or len(lines) != 1 or needle not in lines[0]:
        fail(f"{what}: want exit {status} and one stderr line with {needle!r}, got exit "
             f"{proc.returncode}, stderr {proc.stderr!r}")


def frames_text(a0, a1, comment):
    return comment + "\n\n" + "".join(",".join(f"{v:.17g}" for v in row) + "\n" for row in np.vstack([a0, a1]).T)


def compare(exes, path, frames, want, pc_version, dims, what, latched=0):
    """Each build of the example on ``frames`` against Python's ``want`` (N, n_act): its
    summary line (with the fault bits ``latched``), and u to RTOL of max |u|."""
    n = want.shape[0]
    for exe in exes:
        proc = run(exe, [str(path)], frames)
        if proc.returncode != 0:
            fail(f"{what}{exe}: exit {proc.returncode}: {proc.stderr.strip()}")
        got = np.loadtxt(proc.stdout.splitlines(), delimiter=",", ndmin=2)
        if got.shape != want.shape:
            fail(f"{what}{exe}: {got.shape[0]} x {got.shape[1]} outputs, want {want.shape[0]} x {want.shape[1]}")
        err = np.max(np.abs(got - want)) / np.max(np.abs(want))
        summary = proc.stderr.strip()
        expect = (f"hardmount {pc_version}, {_core.kernel_path()} kernels, {dims}: "
                  f"{n} samples, 0 bad, 0 saturated, 0 rollbacks, faults latched {latched:#x}")
        if summary.splitlines() != [f"step_controller: {expect}"]:
            fail(f"{what}{exe}: summary {summary!r}, want {expect!r}")
        if not err <= RTOL:
            fail(f"{what}{exe}: u differs from Python by {err:.3g} of max |u| (bound {RTOL:g})")
        print(f"{what}{Path(exe).name}: {n} samples match Python to {err:.3g} of max |u| = "
              f"{np.max(np.abs(want)):.3g} (bound {RTOL:g}, {_core.kernel_path()} kernels)")


def main():
    work, pc_version, exes = Path(sys.argv[1]), sys.argv[2], sys.argv[3:]
    path = work / "paper.hmc"
    subprocess.run([sys.executable, "-m", "hardmount.cli", "export", str(path), *CLI], check=True)

    design = design_self_tuning(hm.stewart_flexible(), **DESIGN)
    w0 = design.w_star()
    a0 = np.random.default_rng(3).standard_normal((design.n_ref, N))
    a1 = np.asarray(build_closed_loop(design, w0=w0).run(a0, decimate=0, record=True)["a1m"])
    ctrl = export.controller_from_file(path)
    if (ctrl.n_ref, ctrl.n_sens) != (a0.shape[0], a1.shape[0]):
        fail(f"controller file is {ctrl.n_ref} x {ctrl.n_sens}, the inputs {a0.shape[0]} x {a1.shape[0]}")
    want = np.asarray(ctrl.run(a0, a1)["u"]).T
    moved = np.max(np.abs(ctrl.weights - w0)) / np.max(np.abs(w0))
    if ctrl.faults_latched or moved < 1e-4:
        fail(f"the reference run is not a plain adapting one: faults {ctrl.faults_latched:#x}, "
             f"weights moved {moved:.2g} of max |w0|")

    frames = frames_text(a0, a1, "# a0[0..5], a1[0..5], one sample a line")
    compare(exes, path, frames, want, pc_version, "6 a0 + 6 a1 -> 6 u at 6400 Hz", "")

    # The identified example's controller file (about 5 s: the identification of 8 s of recording).
    rig = work / "identified_rig.hmc"
    got = tuned_controller_file(rig, quick=True)
    ra0, ra1 = got["frames"]
    want_rig = np.asarray(export.controller_from_file(rig).run(ra0, ra1)["u"]).T
    if not np.all(np.isfinite(want_rig)) or np.max(np.abs(want_rig)) == 0:
        fail(f"identified_rig: Python's u is not a plain run (max |u| = {np.max(np.abs(want_rig)):.3g})")
    # RECOVERING: the guard holds the filtered-reference update while it measures the level
    # without feedforward (docs/guard-rails.md, the floor test), nothing else
    compare(exes, rig, frames_text(ra0, ra1, "# a0 floor, a1 top"), want_rig, pc_version,
            f"1 a0 + 1 a1 -> 1 u at {RIG_FS:g} Hz", "identified_rig ", latched=_core.FAULT_FLAGS["RECOVERING"])

    exe = exes[0]
    one_error_line(run(exe, []), "no arguments", 2, "usage: step_controller CONTROLLER_FILE")
    one_error_line(run(exe, [str(work / "missing.hmc")]), "missing file", 1, "cannot load controller file")
    bad = bytearray(path.read_bytes())
    bad[150] ^= 0x20
    (work / "corrupt.hmc").write_bytes(bytes(bad))
    one_error_line(run(exe, [str(work / "corrupt.hmc")]), "corrupt file", 1, "checksum mismatch")
    first = frames.splitlines()[2]
    one_error_line(run(exe, [str(path)], f"{first}\n1,2,3\n"), "short line", 1,
                   "line 2: expected 12 comma-separated values, found 3")
    one_error_line(run(exe, [str(path)], f"{first},7\n"), "long line", 1, "line 1: expected 12")
    one_error_line(run(exe, [str(path)], first.replace(",", ",x", 1) + "\n"), "not a number", 1,
                   "line 1: value 2 of 12 is missing or not a number")
    print(f"{Path(exe).name}: usage, missing and corrupt file, bad lines: one-line errors, exit 1 or 2")


if __name__ == "__main__":
    main()
