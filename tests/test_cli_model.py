"""--model FILE on reproduce, sweep, tune, frf and export: checked when the command line is read
(a bad file is one line on stderr with exit code 2), and a good one used by the command."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import hardmount as hm
from hardmount import cli
from hardmount.experiment import VirtualRig, close_loop, frozen_controller
from hardmount.recording import Recording, save_recording

DATA = Path(__file__).parent / "data"
FOUR = DATA / "four_mount_table.toml"
COMMANDS = {
    "reproduce": lambda d: ["reproduce", "--quick", "--no-progress", "--out", d / "rep"],
    "sweep": lambda d: ["sweep", "--cases", "1", "--duration", "1", "--scheduler", "synchronous", "--out", d / "sw"],
    "tune": lambda d: ["tune", d / "rec.npz", "--out", d / "w.npz"],
    "frf": lambda d: ["frf", d / "rec.npz", "--out", d / "frf"],
    "export": lambda d: ["export", d / "c.hmc"],
}


def _run(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture
def folder(tmp_path):
    save_recording(Recording(a0=np.ones((6, 100)), a1=np.ones((6, 100)), fs=6400.0), tmp_path / "rec.npz")
    return tmp_path


@pytest.mark.parametrize("command", sorted(COMMANDS))
@pytest.mark.parametrize("model, message", [
    ("missing.toml", r"argument --model: file '.*missing\.toml' does not exist"),
    ("m.json", r"argument --model: unknown model file type '\.json': use \.toml, \.npz or \.mat"),
    ("bad.toml", r"argument --model: cannot read model file '.*bad\.toml'"),
    ("no-b.toml", r"argument --model: matrix B is missing in no-b\.toml"),
    ("axes.toml", r"argument --model: floor_axes in axes\.toml must name 3 coordinates"),
    ("typo.toml", r"argument --model: typo\.toml has an unknown key 'KO'; did you mean 'K0'\?"),
])
def test_a_bad_model_is_one_line_with_exit_2(capsys, folder, command, model, message):
    (folder / "m.json").write_text("{}")
    (folder / "bad.toml").write_text("M = [[1, 2]\n")
    text = hm.example_model_path().read_text()
    (folder / "no-b.toml").write_text(text[: text.index("\nB = [")] + "\n")
    (folder / "axes.toml").write_text(text.replace('floor_axes = ["z", "Rx", "Ry"]', 'floor_axes = ["z"]'))
    (folder / "typo.toml").write_text(text.replace("\nK0 = [", "\nKO = ["))
    rc, out, err = _run(capsys, *COMMANDS[command](folder), "--model", folder / model)
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith(f"hardmount {command}: error: ")
    import re
    assert re.search(message, err), err
    assert not (folder / "rep").exists() and not (folder / "sw").exists()  # nothing ran


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_documents_the_option(command):
    sub = next(a for a in cli.build_parser()._actions if hasattr(a, "choices") and a.choices)
    text = " ".join(sub.choices[command].format_help().split())
    assert "--model FILE" in text and ".toml" in text


def test_the_parsed_value_is_the_checked_model():
    args = cli.build_parser().parse_args(["sweep", "--model", str(FOUR)])
    assert isinstance(args.model, hm.MechanicalModel) and args.model.platform_axes == ("z", "Rx", "Ry", "tw")
    assert cli.build_parser().parse_args(["sweep"]).model is None


def test_subprocess_bad_model_is_one_line():
    p = subprocess.run([sys.executable, "-m", "hardmount.cli", "reproduce", "--model", "/nonexistent/m.toml"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "does not exist" in p.stderr


@pytest.fixture(scope="module")
def four_recording(tmp_path_factory):
    """Feedback on, feedforward off, white floor motion on the four-mount table's three floor axes."""
    m = hm.load_model(FOUR)
    rig = VirtualRig(m, m, sensor_filter=None, sigma_n0=0.0, sigma_n1=0.0)
    d = hm.design_self_tuning(m, n=3)
    loop = close_loop(rig.plant(), frozen_controller(d, feedforward=False), m.n_floor)
    n = int(6 * rig.fs)
    a0 = np.random.default_rng(0).standard_normal((m.n_floor, n))
    y, _ = hm.lsim_discrete(loop, np.vstack([a0, np.zeros((loop.n_inputs - m.n_floor, n))]))
    y = np.asarray(y)
    path = tmp_path_factory.mktemp("four") / "rec.npz"
    save_recording(Recording(a0=y[:3], a1=y[3:], fs=rig.fs), path)
    return path, m, d


def test_frf_names_the_channels_by_the_model(capsys, tmp_path, four_recording):
    rec, m, _ = four_recording
    rc, out, err = _run(capsys, "frf", rec, "--model", FOUR, "--out", tmp_path, "--nperseg", "2048",
                        "--outputs", "tw", "z")
    assert rc == 0, err
    z = np.load(tmp_path / "frf.npz")
    assert list(z["inputs"]) == ["z", "Rx", "Ry"] and list(z["outputs"]) == ["tw", "z"]
    assert z["H"].shape[:2] == (2, 3) and "2x3 transmissibility" in out
    rc, _, err = _run(capsys, "frf", rec, "--model", FOUR, "--out", tmp_path, "--inputs", "x")
    assert rc == 1 and "no a0 channel 'x' in the recording; it has z, Rx, Ry" in err
    rc, _, err = _run(capsys, "frf", rec, "--model", hm.example_model_path(), "--out", tmp_path)
    assert rc == 1 and "has 4 a1 channel(s) but model 'three-mount table with payload (example)' has 3" in err


def test_tune_designs_from_the_model(capsys, tmp_path, four_recording):
    """The weights from the recording are the least-squares optimum of the design --model gives."""
    from hardmount.offline import offline_weights

    rec, m, d = four_recording
    rc, out, err = _run(capsys, "tune", rec, "--model", FOUR, "--n", "3", "--out", tmp_path / "w.npz")
    assert rc == 0, err
    w = np.load(tmp_path / "w.npz")
    assert w["w"].shape == (m.n_actuators * 2 * m.n_floor,) and str(w["model"]) == m.name
    np.testing.assert_array_equal(w["w"], offline_weights(hm.load_recording(rec), d).w)
    rc, _, err = _run(capsys, "tune", rec, "--out", tmp_path / "w.npz")  # the paper's 6x6 model
    assert rc == 1 and "the design expects 6 and 6" in err


def test_sweep_draws_around_the_model(capsys, tmp_path):
    from hardmount.sweep import evaluate_case, make_cases

    two = DATA / "two_mount_beam.toml"
    rc, out, err = _run(capsys, "sweep", "--model", two, "--cases", "1", "--duration", "2", "--scheduler",
                        "synchronous", "--out", tmp_path)
    assert rc == 0, err
    rows = (tmp_path / "sweep.csv").read_text().splitlines()
    head, row = rows[0].split(","), dict(zip(rows[0].split(","), rows[1].split(",")))
    assert row["model"] == "two-mount beam" and row["finite"] == "True"
    ref = evaluate_case(make_cases(1, duration_s=2.0, model=hm.load_model(two))[0])
    assert float(row["bias_vs_true_wstar"]) == ref["bias_vs_true_wstar"] and "model" in head


def test_reproduce_on_a_four_mount_model(tmp_path):
    """The whole study on a model whose floor has three axes and its platform four: it runs,
    measures 4x3 transmissibilities, and reports the claims that compare with the paper's
    own plant as not applying instead of failing them."""
    p = subprocess.run([sys.executable, "-m", "hardmount.cli", "reproduce", "--quick", "--no-progress",
                        "--model", str(FOUR), "--out", str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    r = json.loads((tmp_path / "results.json").read_text())
    assert r["meta"]["model"] == "four-mount table with twist"
    assert r["fig11"]["axes"] == ["z", "Rx", "Ry"] and r["fig11"]["outputs"] == ["z", "Rx", "Ry", "tw"]
    assert np.shape(r["fig11"]["ff_n5_db"])[:2] == (4, 3)
    claims = {c["id"]: c for c in r["claims"]}
    na = {k for k, c in claims.items() if c["pass"] is None and not c.get("needs_full_run")}
    short = {k for k, c in claims.items() if c["pass"] is None and c.get("needs_full_run")}
    assert {"suspension_modes", "bias_n5_below_1e-4", "n5_converges_in_20s", "exp_reduction_up_to_40db"} == na
    assert all(claims[k]["not_applicable"] for k in na)
    # the shortened run does not judge what needs the full durations; a claim that does not
    # apply to this model is reported as such, whatever the run's length
    assert {"bias_decreases_with_n", "larger_n_lower_cost", "any_plant_paper_state_space_wiener"} <= short
    assert not short & na and all(claims[k]["not_applicable"].startswith("not judged by the shortened") for k in short)
    assert all(isinstance(c["pass"], bool) and "not_applicable" not in c for k, c in claims.items()
               if k not in na | short)
    assert claims["static_gain"]["pass"] and claims["rolloff_n5"]["pass"]  # what eqs. (20)-(22) say holds here too
    html = (tmp_path / "report.html").read_text()
    assert html.count(">n/a</td>") == len(na) + len(short) and "do not apply to this model" in html
    assert f"{len(na)} of the paper&#x27;s claims do not apply" in html
    assert f"run (--quick): {len(short)} claims" in html
    assert "on four-mount table with twist" in html
    assert f"not applying to four-mount table with twist: {', '.join(k for k in claims if k in na)}" in p.stdout
    assert f"not judged by the shortened run: {', '.join(k for k in claims if k in short)}" in p.stdout
