"""Controller files and checkpoints: Python writes, the Rust parser (shared with the C ABI)
reads; corrupt, truncated and unknown files are refused; checkpoints survive a crash."""
import os
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

from hardmount import _core, cli, export
from hardmount.selftuning.design import design_self_tuning
from hardmount.selftuning.simulate import build_controller


@pytest.fixture(scope="module")
def design_n5(flexible12):
    return design_self_tuning(flexible12, n=5, method="bilinear")


@pytest.fixture(scope="module")
def paper_bytes(design_n5):
    return export.controller_bytes(design_n5, weights=0.5 * design_n5.w_star())


def _signals(n=1500, seed=0):
    rng = np.random.default_rng(seed)
    return rng.standard_normal((6, n)), 0.1 * rng.standard_normal((6, n))


def _reseal(data: bytes) -> bytes:
    """The same bytes with the CRC recomputed (to get past the checksum)."""
    body = data[:-4]
    return body + struct.pack("<I", zlib.crc32(body))


def test_round_trip_gives_the_design_controller(design_n5, tmp_path):
    """Python writes, Rust loads: the same outputs and weights as the controller built from
    the design's arrays with the same guard, bit for bit."""
    w0 = 0.5 * design_n5.w_star()
    path = export.export_controller(design_n5, tmp_path / "paper.hmc", weights=w0, guard={"u_max": 30.0})
    loaded = export.controller_from_file(path)
    direct = _core.SelfTuningController(**design_n5.kernel_arguments(), w0=w0, guard={"u_max": 30.0})
    a0, a1 = _signals()
    out_file, out_direct = loaded.run(a0, a1), direct.run(a0, a1)
    assert np.array_equal(np.asarray(out_file["u"]), np.asarray(out_direct["u"]))
    assert np.max(np.abs(out_file["u"])) == 30.0  # the limit was in the file and is active
    assert np.array_equal(np.asarray(loaded.weights), np.asarray(direct.weights))
    assert loaded.guard["u_max"] == [30.0] * 6
    assert loaded.fs == design_n5.fs and loaded.file_crc != 0


def test_round_trip_bit_identical_with_default_guard(design_n5, paper_bytes):
    ctrl = export.controller_from_bytes(paper_bytes)
    direct = build_controller(design_n5, 0.5 * design_n5.w_star())
    a0, a1 = _signals(seed=1)
    assert np.array_equal(np.asarray(ctrl.run(a0, a1)["u"]), np.asarray(direct.run(a0, a1)["u"]))
    assert np.array_equal(np.asarray(ctrl.weights), np.asarray(direct.weights))
    assert ctrl.guard == {**_core.guard_defaults(), "u_max": [float("inf")] * 6}


def test_file_holds_everything_the_kernel_needs(design_n5, paper_bytes, tmp_path):
    path = tmp_path / "c.hmc"
    path.write_bytes(paper_bytes)
    entries = export.load_controller_file(path)
    kw = design_n5.kernel_arguments()
    for name in ("h_sos", "n_sos", "mix_a", "mix_b", "mix_c", "mix_d", "fb_sos", "fb_gain"):
        assert np.array_equal(entries[name], kw[name]), name
    for k in range(3):
        assert np.array_equal(entries[f"deriv_sos.{k}"], kw["deriv_sos"][k])
    assert "deriv_taps" not in entries
    for name in ("beta", "mu_bar", "eps", "n_ref", "n_sens", "n_act"):
        assert entries[name] == kw[name], name
    assert entries["fs"] == 6400.0
    assert entries["meta.method"] == "bilinear" and entries["meta.n"] == 5
    assert entries["meta.a_hz"] == design_n5.weak_integrator.a_hz
    assert "Stewart" in entries["meta.model"]
    assert np.array_equal(entries["w"].ravel(), 0.5 * design_n5.w_star())
    assert np.array_equal(entries["meta.w_star"].ravel(), design_n5.w_star())
    assert entries["guard.a0_max"] == 1e6 and np.all(np.isinf(entries["guard.u_max"]))
    assert entries["file_crc"] == zlib.crc32(paper_bytes[:-4])


@pytest.mark.parametrize("where", [40, 500, 5000, -10])
def test_corrupt_byte_is_refused(paper_bytes, where):
    bad = bytearray(paper_bytes)
    bad[where] ^= 0x01
    with pytest.raises(ValueError, match="checksum mismatch"):
        export.controller_from_bytes(bytes(bad))


def test_unknown_version_is_refused(paper_bytes, tmp_path):
    bad = bytearray(paper_bytes)
    bad[8:12] = struct.pack("<I", 2)
    path = tmp_path / "v2.hmc"
    path.write_bytes(_reseal(bytes(bad)))
    with pytest.raises(ValueError, match="unsupported file format version 2: this build reads version 1"):
        export.controller_from_file(path)
    with pytest.raises(ValueError, match="version 2"):
        export.load_controller_file(path)


@pytest.mark.parametrize("keep", [0, 10, 35, 1000, -1])
def test_truncated_file_is_refused(paper_bytes, keep):
    data = paper_bytes[:keep] if keep >= 0 else paper_bytes[:-1]
    with pytest.raises(ValueError, match="truncated|not a hardmount file"):
        export.controller_from_bytes(data)


def test_foreign_and_malformed_files_are_refused(paper_bytes, tmp_path):
    with pytest.raises(ValueError, match="not a hardmount file"):
        export.controller_from_bytes(b"PK\x03\x04" + bytes(100))
    # A valid container whose entries do not make a controller: named in the error.
    bad = bytearray(paper_bytes)
    i = paper_bytes.index(b"mu_bar") + len("mu_bar")  # an f64 scalar right after its name
    bad[i:i + 8] = struct.pack("<d", 5.0)
    with pytest.raises(ValueError, match="mu_bar"):
        export.controller_from_bytes(_reseal(bytes(bad)))
    ck = export.save_weights_checkpoint(tmp_path / "w.hmw", np.ones((6, 12)))
    with pytest.raises(ValueError, match="wrong kind"):
        export.controller_from_file(ck)


def test_export_refuses_bad_arguments(design_n5, tmp_path):
    with pytest.raises(ValueError, match="unknown guard"):
        export.controller_bytes(design_n5, guard={"u_limit": 1.0})
    with pytest.raises(ValueError, match="weights"):
        export.controller_bytes(design_n5, weights=np.zeros(5))
    with pytest.raises(ValueError, match="u_max"):
        export.controller_bytes(design_n5, guard={"u_max": -1.0})
    assert not list(tmp_path.iterdir())


def test_checkpoint_round_trip(tmp_path, paper_bytes):
    ctrl = export.controller_from_bytes(paper_bytes)
    a0, a1 = _signals(300)
    ctrl.run(a0, a1)
    path = export.save_controller_checkpoint(tmp_path / "w.hmw", ctrl)
    cp = export.load_weights_checkpoint(path)
    assert np.array_equal(cp["w"].ravel(), np.asarray(ctrl.weights))
    assert cp["samples"] == 300 and cp["controller_crc"] == ctrl.file_crc
    flat = export.save_weights_checkpoint(tmp_path / "f.hmw", np.arange(24.0), n_ref=2)
    assert export.load_weights_checkpoint(flat)["w"].shape == (6, 4)
    with pytest.raises(ValueError, match="n_ref"):
        export.save_weights_checkpoint(tmp_path / "g.hmw", np.arange(24.0))
    with pytest.raises(ValueError, match="finite"):
        export.save_weights_checkpoint(tmp_path / "g.hmw", np.full((2, 4), np.nan))


def test_failed_checkpoint_write_keeps_the_old_file(tmp_path):
    """The writer is the core's (its crash and kill tests are in fsio/tests.rs); from Python:
    a write that cannot finish leaves the previous checkpoint, and a crashed writer's
    half-written temporary is ignored by readers and cleaned up by the next writer."""
    path = tmp_path / "w.hmw"
    old = np.ones((6, 12))
    export.save_weights_checkpoint(path, old)
    with pytest.raises(OSError):
        export.save_weights_checkpoint(tmp_path / "no" / "such" / "dir.hmw", old)
    (tmp_path / "dir.hmw").mkdir()
    with pytest.raises(OSError, match="refusing to replace a directory"):
        export.save_weights_checkpoint(tmp_path / "dir.hmw", old)
    assert (tmp_path / "dir.hmw").is_dir(), "what is not a regular file is never replaced"
    # A half-written temporary left by a killed process (pid 2**22 + 1 does not exist).
    data = _core.checkpoint_bytes(3 * old)
    stale = tmp_path / f".w.hmw.hm-tmp.{2**22 + 1}.1.0.0000000000000000"
    stale.write_bytes(data[: len(data) // 2])
    assert np.array_equal(export.load_weights_checkpoint(path)["w"], old)
    export.save_weights_checkpoint(path, 3 * old)
    assert np.array_equal(export.load_weights_checkpoint(path)["w"], 3 * old)
    assert not stale.exists(), "the stale temporary is cleaned up"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dir.hmw", "w.hmw"]


@pytest.mark.parametrize("w, match", [
    (np.full((2, 3), np.nan), r"w\[0\] \(row-major\) is not finite"),
    (np.array([[1.0, 2.0], [3.0, np.inf]]), r"w\[3\] \(row-major\) is not finite"),
    (np.zeros((0, 3)), "n_act must be at least 1"),
    (np.zeros((2, 0)), "n_regressor must be at least 1"),
    (np.zeros(6), r"w must have shape \(n_act, n_regressor\), got \(6,\)"),
])
def test_a_checkpoint_of_bad_weights_is_refused_by_the_core(w, match):
    with pytest.raises(ValueError, match=match):
        _core.checkpoint_bytes(w)


def test_half_written_checkpoint_is_refused(tmp_path):
    data = _core.checkpoint_bytes(np.ones((6, 12)))
    for cut in (10, len(data) // 2, len(data) - 1):
        p = tmp_path / f"cut{cut}.hmw"
        p.write_bytes(data[:cut])
        with pytest.raises(ValueError, match="truncated|not a hardmount file"):
            export.load_weights_checkpoint(p)


def test_cli_writes_a_loadable_file(tmp_path, capsys):
    out = tmp_path / "cli.hmc"
    assert cli.main(["export", str(out), "--weights", "w_star", "--u-max", "800", "--on-bad-data", "hold"]) == 0
    assert "format version 1" in capsys.readouterr().out
    ctrl = export.controller_from_file(out)
    assert ctrl.guard["on_bad_data"] == "hold" and ctrl.guard["u_max"] == [800.0] * 6


@pytest.mark.parametrize("option, value, message", [
    ("--fs", "0", "--fs: must be a finite number in (0, 1e+06]"),
    ("--n", "0", "--n: must be a whole number from 1 to 20"),
    ("--mu-bar", "2", "--mu-bar: must be a finite number in (0, 2)"),
    ("--u-max", "-5", "--u-max: must be a finite number in (0, 1e+12]"),
    ("--sensor-max", "nan", "--sensor-max: must be a finite number in (0, 1e+12]"),
])
def test_cli_refuses_bad_options_when_parsed(tmp_path, capsys, option, value, message):
    out = tmp_path / "x.hmc"
    assert cli.main(["export", str(out), option, value]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not out.exists()


def test_cli_refuses_to_write_onto_a_device_or_folder(tmp_path, capsys):
    """Run as root, a rename onto /dev/null would replace the device node with a regular file."""
    assert cli.main(["export", "/dev/null"]) == 2
    assert "not a regular file" in capsys.readouterr().err
    assert os.path.exists("/dev/null") and not os.path.isfile("/dev/null")
    assert cli.main(["export", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err


def _kernel_arguments_of(entries: dict) -> dict:
    """The constructor's keyword arguments from a controller file's entries (its own numbers)."""
    kw = {k: entries[k] for k in ("h_sos", "n_sos", "mix_a", "mix_b", "mix_c", "mix_d", "fb_sos", "fb_gain")}
    kw.update({k: int(entries[k]) for k in ("n_ref", "n_sens", "n_act")})
    kw.update({k: float(entries[k]) for k in ("beta", "mu_bar", "eps")})
    kw["deriv_sos"] = [entries[f"deriv_sos.{k}"] for k in range(3)]
    return kw


def _steps(controllers, n=300, seed=0):
    """u (n, k, 6) and J (n, k) of the controllers stepped side by side on the same samples."""
    rng = np.random.default_rng(seed)
    us, js = [], []
    for _ in range(n):
        a0, a1 = rng.standard_normal(6), 1e-3 * rng.standard_normal(6)
        out = [c.step(a0, a1) for c in controllers]
        us.append([u for u, _ in out])
        js.append([j for _, j in out])
    return np.array(us), np.array(js)


def _rel(x, ref):
    return float(np.max(np.abs(np.asarray(x) - ref)) / np.max(np.abs(ref)))


def test_files_of_the_first_writer_still_load(tmp_path):
    """tests/data/controller_format1_v0.1.hmc was written by hardmount 0.1.0 before the
    controller's entries were described by the core's field tables (w_star at the top level,
    no guard.resume_samples, no basis or update entry, the Python writer), on another machine:
    it still loads, with the defaults for what it lacks, and steps bit for bit like the
    controller built today from its own numbers. Today's design of the same controller, on
    this machine, is the same to the rounding of the machines' BLAS/LAPACK and kernels: its
    numbers and its steps agree with the file's within tolerances derived below, in the
    three-bank form and in the one-bank form (banks="one")."""
    import hardmount as hm
    from hardmount.discrete import sos_to_ss

    path = Path(__file__).parent / "data" / "controller_format1_v0.1.hmc"
    old = export.controller_from_file(path)
    entries = export.load_controller_file(path)
    assert "w_star" in entries and "guard.resume_samples" not in entries and "update" not in entries
    assert (old.basis, old.update, old.fs) == ("generalized_fir", "felms", 6400.0)
    assert old.guard["resume_samples"] == _core.guard_defaults()["resume_samples"]
    assert old.guard["on_bad_data"] == "hold" and old.guard["u_max"] == [800.0] * 6
    assert all(f"deriv_sos.{k}" in entries for k in range(3)) and "deriv_taps" not in entries
    guard = {"u_max": 800.0, "on_bad_data": "hold"}
    # Bit for bit where it holds: the file's own numbers and weights, this machine, this
    # kernel path, the same samples.
    own = _core.SelfTuningController(**_kernel_arguments_of(entries), w0=entries["w"].ravel(), fs=6400.0,
                                     guard=guard)
    u, j = _steps([old, own])
    assert np.array_equal(u[:, 0], u[:, 1]) and np.array_equal(j[:, 0], j[:, 1])

    model = hm.stewart_flexible()
    d = design_self_tuning(model, n=3)
    one = design_self_tuning(model, n=3, banks="one")
    eps = np.finfo(float).eps
    # beta = 1 / ||H||_2 (46) through the discrete Lyapunov solve A P A^T - P + B B^T = 0, whose
    # operator I - A (x) A has condition kappa_L (7e8: H's triple pole at z = 0.998): a backward-
    # stable solve puts P within about kappa_L eps of the exact one on each machine, and beta,
    # P's -1/2 power, within half that; two machines differ by at most kappa_L eps.
    A = sos_to_ss(d.h_sos, 1.0 / d.fs, d.method).A
    kappa_l = np.linalg.cond(np.eye(A.size) - np.kron(A, A))
    assert abs(d.beta - entries["beta"]) <= kappa_l * eps * d.beta
    # w* = [-Dbar, -Kbar / beta] with Dbar, Kbar = B^-1 [D0, K0]: an LU solve of a 6 x 6 B is
    # within n kappa(B) eps (n = 6) of the exact one; the Kbar / beta half adds beta's error.
    w_file, w_now = entries["w_star"], d.w_star().reshape(6, 12)
    model_tol = 6 * np.linalg.cond(model.B) * eps
    assert _rel(w_file[:, :6], w_now[:, :6]) <= model_tol
    assert _rel(w_file[:, 6:] * entries["beta"], w_now[:, 6:] * d.beta) <= model_tol
    assert _rel(w_file[:, 6:], w_now[:, 6:]) <= model_tol + kappa_l * eps

    run = {"w0": 0.5 * d.w_star(), "fs": d.fs, "guard": guard}
    same = _core.SelfTuningController(**d.kernel_arguments(), **run)
    new = _core.SelfTuningController(**one.kernel_arguments(), **run)
    u, j = _steps([export.controller_from_file(path), same, new])  # a fresh copy of the file's
    # The steps of today's designs against the file's. u = W psi meets beta twice: the Kbar / beta
    # weights multiply the regressor's beta H a0, so beta's error cancels and u carries the
    # model's (model_tol) and the kernels'. J = e^T e is a small difference of large error-
    # filter signals: one ulp on a0 alone moves it by 1.5e-12 of max J on one path, and the
    # kernel paths (FMA or not) differ by as much (docs/kernel.md, "Kernel paths"), so the
    # kernels are held to 1e-11 of max J and 5e-11 of max |u| there, as across paths on one
    # machine (tests/test_kernel_paths.py, tests/c). The mixing realization (modal form:
    # eigenvectors from LAPACK) and the one-bank form's differences of one bank (deriv_taps)
    # are other roundings of the same filter, at the same floor.
    for k in (1, 2):
        assert _rel(u[:, k], u[:, 0]) <= 5e-11 + model_tol, k
        assert _rel(j[:, k], j[:, 0]) <= 1e-11, k
    # Saved again, it is a file of today's writer that reads back as the same controller.
    again = tmp_path / "again.hmc"
    old.save(str(again))
    assert np.array_equal(export.controller_from_file(again).initial_weights, old.initial_weights)


def _with_weights(paper_bytes, w_old, w_new) -> bytes:
    """paper_bytes with its weights w_old (the file's w, stored row by row) replaced by w_new."""
    old = np.ascontiguousarray(w_old, dtype="<f8").tobytes()
    i = paper_bytes.index(old)
    return _reseal(paper_bytes[:i] + np.ascontiguousarray(w_new, dtype="<f8").tobytes()
                   + paper_bytes[i + len(old):])


def test_absurd_finite_weights_are_refused_on_load(design_n5, paper_bytes):
    """Finite weights of 1e300 (they drove u to 1e305 without a fault) from a controller file
    or a checkpoint: refused with one line naming the bound, nothing changed."""
    w0 = 0.5 * design_n5.w_star()
    absurd = _with_weights(paper_bytes, w0, 1e300 * w0)
    with pytest.raises(ValueError, match=r"Limits::max_w_norm") as e:
        export.controller_from_bytes(absurd)
    assert "\n" not in str(e.value) and "||w||_2 = " in str(e.value)
    ctrl = export.controller_from_bytes(paper_bytes)
    before = np.array(ctrl.weights)
    data = _core.checkpoint_bytes(np.reshape(1e300 * w0, (6, 12)))
    with pytest.raises(ValueError, match=r"Limits::max_w_norm"):
        ctrl.restore(data)
    with pytest.raises(ValueError, match=r"Limits::max_w_norm"):
        _core.checkpoint_from_bytes(data)
    assert np.array_equal(ctrl.weights, before)
    with pytest.raises(ValueError, match=r"Limits::max_w_norm"):
        export.controller_bytes(design_n5, weights=1e300 * w0)
    # ... and given directly, as a file's weights are
    with pytest.raises(ValueError, match=r"Limits::max_w_norm"):
        ctrl.weights = 1e300 * w0
    assert np.array_equal(ctrl.weights, before)
    # Sane weights of the same file load as before.
    ctrl.restore(_core.checkpoint_bytes(np.reshape(2 * w0, (6, 12))))
    assert np.array_equal(ctrl.weights, 2 * w0)


def test_loaded_weights_must_be_within_the_guards_w_norm_max(design_n5):
    """The guard's bound on adapted weights also holds for loaded ones: the file's w, w0 and
    a checkpoint beyond w_norm_max are refused, at the bound they load."""
    w0 = 0.5 * design_n5.w_star()
    norm = float(np.linalg.norm(w0))
    with pytest.raises(ValueError, match="w_norm_max"):
        export.controller_bytes(design_n5, weights=w0, guard={"w_norm_max": 0.5 * norm})
    tight = export.controller_from_bytes(export.controller_bytes(design_n5, guard={"w_norm_max": 0.5 * norm}))
    with pytest.raises(ValueError, match="the guard's w_norm_max"):
        tight.restore(_core.checkpoint_bytes(np.reshape(w0, (6, 12))))
    assert np.array_equal(tight.weights, np.zeros_like(w0))
    ok = export.controller_from_bytes(export.controller_bytes(design_n5, weights=w0,
                                                              guard={"w_norm_max": 1.01 * norm}))
    assert np.array_equal(ok.weights, w0)
