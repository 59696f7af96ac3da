"""End to end: the `hardmount reproduce` command, shortened, as a user runs it."""
import json
import re
import subprocess
import sys

import numpy as np
import pytest

FIG_KEYS = {
    "fig3": {"freq_hz", "passive_db", "feedback_db", "ff_n1_db", "ff_n3_db", "ff_n5_db"},
    "fig5": {"freq_hz", "ff_n5_sensor_filter_db"},
    "fig6": {"freq_hz", "ff_n5_err1_db", "ff_n5_err10_db"},
}
FIG8_KEYS = {"t_s", "J_n1", "J_n3", "J_n5", "J_model_based_n5"}
FIG9_KEYS = {"discretization", "duration_s", "bias_n1", "bias_n3", "bias_n5", "bias_n5_noise", "bias_vs_wopt_n5"}


@pytest.fixture(scope="module")
def report(quick_report):
    """The shortened study, run once for the session (tests/conftest.py)."""
    return quick_report


def test_writes_report_figures_and_results(report):
    out, proc = report
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 10  # self-contained: figures embedded
    assert "src='http" not in html and 'src="http' not in html
    for name in ("fig3", "fig4", "fig5", "fig6", "fig8", "fig9", "spr", "fig10", "fig11", "any_plant"):
        png = (out / "figures" / f"{name}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert "report.html" in proc.stdout
    lines = proc.stderr.splitlines()  # not a terminal: one plain line per step
    assert "\r" not in proc.stderr and "done" in lines[-1]
    # the bar ends at n/n: every announced step was taken (one per example beyond the paper among
    # them, the identified rig and the divergence tests two of them)
    ends = re.match(r"hardmount reproduce: (\d+)/(\d+) ", lines[-1])
    assert ends and ends[1] == ends[2] and sum("beyond the paper" in line for line in lines) == 5, lines


def test_results_schema(report):
    out, _ = report
    results = json.loads((out / "results.json").read_text())
    assert results["schema_version"] == 2
    for fig, keys in FIG_KEYS.items():
        assert keys <= set(results[fig])
        n = len(results[fig]["freq_hz"])
        assert n >= 200
        assert all(len(results[fig][k]) == n for k in keys)
    f = results["fig3"]["freq_hz"]
    assert f[0] == pytest.approx(0.1) and f[-1] == pytest.approx(3000.0)
    assert FIG8_KEYS <= set(results["fig8"])
    assert all(len(results["fig8"][k]) == len(results["fig8"]["t_s"]) for k in FIG8_KEYS)
    assert FIG9_KEYS <= set(results["fig9"]) and results["fig9"]["discretization"] == "bilinear"
    assert all(results["fig9"][k] > 0 for k in FIG9_KEYS if k.startswith("bias"))
    fig10 = {"freq_hz", "passive_db", "feedback_db", "ff_n1_db", "ff_n3_db", "ff_n5_db", "model_based_nominal_db"}
    assert fig10 <= set(results["fig10"])
    assert results["fig11"]["axes"] == ["z", "Rx", "Ry"]
    n = len(results["fig11"]["freq_hz"])
    for k in ("passive_db", "feedback_db", "ff_n5_db"):
        assert np.shape(results["fig11"][k]) == (3, 3, n)
    rel = results["reliability"]
    assert {"nan_burst", "stuck_sensor", "saturation", "plant_step_change", "p2hat_30pct_off"} <= set(rel)
    for r in rel.values():
        assert {"nonfinite_outputs", "max_abs_u", "fault_flags", "weights_recovered", "final_bias"} <= set(r)
        assert r["nonfinite_outputs"] == 0
    for claim in results["claims"]:
        assert {"id", "statement", "measured", "target", "pass"} <= set(claim)
    cli = results["hostile_inputs"]  # run from the source tree: both corpora are found
    assert cli["tried"] == cli["refused_cleanly"] >= 100 and cli["crashes"] == cli["tracebacks"] == 0
    assert next(c for c in results["claims"] if c["id"] == "hostile_inputs")["pass"] is True
    api = results["hostile_inputs"]["api"]
    assert set(api["by_class"]) == {"clean", "ok", "traceback", "crash", "timeout", "memory", "wrong"}
    assert api["tried"] == sum(api["by_class"].values()) >= 60
    assert {k: v for k, v in api["by_class"].items() if k not in ("clean", "ok")} == dict.fromkeys(
        ("traceback", "crash", "timeout", "memory", "wrong"), 0), api["not_clean_or_ok"]
    assert next(c for c in results["claims"] if c["id"] == "hostile_api")["pass"] is True
    beyond = dict(results["any_plant"])
    assert set(beyond) == {"nmp_beam", "coupled_2x2", "paper_state_space", "identified_rig", "divergence_tests"}
    rig = beyond.pop("identified_rig")
    div = beyond.pop("divergence_tests")
    assert all(r["nonfinite_u_samples"] == 0 for r in div.values()) and {
        "update", "what", "within_s", "a1_over_off", "peak_a1_over_off", "contained_from_s", "diverged_reported"} <= set(
        div["fxlms_step_19x"])
    assert {"fs", "fit_percent", "fit_noise_floor_percent", "orders", "p2_frf_error_db", "update", "basis",
            "a1_attenuation_db", "a1_attenuation_true_p2_db", "identified_vs_true_db", "a1_wiener_db",
            "samples_to_3db_a1", "step_max_rel_diff", "step_rtol", "step_matches"} <= set(rig)
    assert rig["fs"] != 6400 and rig["orders"]["delay"][1] >= 3 and rig["orders"]["zeros_at_one"][1] == 2
    assert rig["a1_attenuation_db"] <= rig["a1_wiener_db"] + 1e-9 and rig["step_matches"]
    for name, r in beyond.items():
        assert {"update", "basis", "n_weights", "attenuation_db", "wiener_db", "fxlms_attenuation_db",
                "samples_to_3db", "fxlms_samples_to_3db", "a1_attenuation_db", "a1_wiener_db", "samples_to_3db_a1",
                "default_vs_best_step_samples_ratio"} <= set(r)
        assert r["update"] == ("felms" if name == "paper_state_space" else "mfxrls")
        assert r["attenuation_db"] <= r["wiener_db"] + 1e-9
        assert r["a1_attenuation_db"] <= r["a1_wiener_db"] + 1e-9


def test_claims_of_sections_2_to_4_hold(report):
    out, _ = report
    claims = {c["id"]: c for c in json.loads((out / "results.json").read_text())["claims"]}
    expected = {"suspension_modes", "rolloff_n1", "rolloff_n3", "rolloff_n5", "static_gain",
                "parameter_error_1pct", "parameter_error_10pct", "sensor_filter_onset"}
    assert expected <= set(claims)
    failed = [k for k in expected if not claims[k]["pass"]]
    assert not failed, failed


# What takes the full run's durations to happen: converged weights and the time to converge
# (Sec. 5.4: runs of 200 s, the noise run 2000 s; --quick runs 6 s), the depth the rig's tuning
# reaches and the few H1 bins below 2 Hz (Sec. 6: 200 s tuning, 60 s measurement; --quick 10 s
# and 8 s), and the example whose FeLMS converges in tens of seconds (--quick runs it 10 s).
NEEDS_FULL_RUN = {"bias_decreases_with_n", "bias_n5_below_1e-4", "bias_n5_noise", "n5_reaches_model_based",
                  "n5_converges_in_20s", "larger_n_lower_cost", "exp_reduction_up_to_40db",
                  "exp_low_frequency_worse_than_passive", "any_plant_paper_state_space_wiener",
                  "any_plant_paper_state_space_faster"}


def test_the_shortened_run_holds_every_claim_it_judges(report):
    """--quick judges the claims its durations can show, and holds every one of them; those
    that need the full run's durations are measured and reported as not judged, in
    results.json, on the command line and in the report (n/a, with the reason)."""
    out, proc = report
    claims = json.loads((out / "results.json").read_text())["claims"]
    not_judged = [c["id"] for c in claims if c["pass"] is None]
    assert set(not_judged) == NEEDS_FULL_RUN
    for c in claims:
        if c["pass"] is None:
            assert c["needs_full_run"] is True and c["measured"] is not None, c["id"]
            assert c["not_applicable"].startswith("not judged by the shortened run (--quick): "), c["id"]
        else:
            assert "needs_full_run" not in c and "not_applicable" not in c, c["id"]
    judged = [c for c in claims if c["pass"] is not None]
    assert [c["id"] for c in judged if not c["pass"]] == []
    # judged as in the full run: the frequency domain, the frozen loop's cost, the rig's
    # comparisons over 2-300 Hz, the guard rails and the examples that converge in the run
    assert {"cost_prediction", "exp_self_tuned_beats_model_based", "exp_higher_n_more_rolloff",
            "reliability_nan_burst", "any_plant_nmp_beam_faster", "any_plant_coupled_2x2_wiener",
            "any_plant_identified_rig_p2hat", "any_plant_identified_rig_file", "any_plant_divergence_contained"} <= {
        c["id"] for c in judged}
    lines = proc.stdout.splitlines()
    assert lines[0].endswith(f"({len(judged)} of {len(judged)} claims and checks hold)"), lines
    assert lines[1] == ("not judged by the shortened run: " + ", ".join(not_judged)
                        + " (they need the full run's durations: run without --quick)"), lines
    assert re.fullmatch(r"study time: \d+ s on this machine \(.+, \d+ cores?, (avx512|avx2|scalar) kernels; .+\)",
                        lines[2]), lines  # the time of this run on this machine, from the run, with what it depends on
    assert len(lines) == 3  # nothing "not holding", nothing "not applying"
    meta = json.loads((out / "results.json").read_text())["meta"]
    assert meta["seconds"] > 0 and meta["machine"]["cores"] >= 1 and meta["machine"]["kernel_path"]
    html = (out / "report.html").read_text()
    assert html.count(">n/a</td>") == len(not_judged)
    assert f"This is a shortened run (--quick): {len(not_judged)} claims about what takes" in html
    assert html.count("Not judged by the shortened run (--quick): ") == len(not_judged)


def test_feedforward_orders_are_ordered(report):
    """Physics, not golden numbers: at 20 Hz a higher order n transmits less."""
    out, _ = report
    r = json.loads((out / "results.json").read_text())["fig3"]
    i = min(range(len(r["freq_hz"])), key=lambda k: abs(r["freq_hz"][k] - 20.0))
    assert r["passive_db"][i] > r["feedback_db"][i] > r["ff_n1_db"][i] > r["ff_n3_db"][i] > r["ff_n5_db"][i]


def test_cli_errors_cleanly():
    proc = subprocess.run([sys.executable, "-m", "hardmount.cli", "frobnicate"], capture_output=True, text=True)
    assert proc.returncode == 2 and "invalid choice" in proc.stderr


def test_results_json_is_small_and_the_npz_holds_full_resolution(report):
    out, _ = report
    assert (out / "results.json").stat().st_size < 1_000_000
    results = json.loads((out / "results.json").read_text())
    with np.load(out / "results.npz") as z:
        full_f = z["fig10/freq_hz"]
        assert z["fig11/ff_n5_db"].shape == (3, 3, full_f.size)
        np.testing.assert_array_equal(z["fig3/passive_db"], results["fig3"]["passive_db"])
    f = np.array(results["fig10"]["freq_hz"])
    assert 100 <= f.size <= 300 < full_f.size
    # a log grid: the decimated frequencies are bins of the full estimate, spread over decades
    assert np.all(np.isin(f, full_f)) and np.all(np.diff(f) > 0)
    assert np.median(np.diff(np.log10(f[f > 10]))) < 2 * np.log10(f[-1] / f[0]) / f.size


def test_claims_table_gives_units(report):
    out, _ = report
    html = (out / "report.html").read_text()
    assert "{&quot;" not in html and '{"' not in html.split("<table")[1]  # no raw JSON in the table
    assert "passive peak: " in html and "&nbsp;dB" in html and "&nbsp;Hz" in html


def test_the_corpora_are_not_shipped_and_say_why_when_missing(tmp_path, monkeypatch):
    """The hostile-input corpora live with the tests: the package holds none, and reproduce run
    where they are not found marks their claims n/a with the reason."""
    import importlib.util

    from hardmount.reproduce import reliability

    assert importlib.util.find_spec("hardmount.hostile") is None
    assert reliability.find_corpus("cli").name == "hostile_cli.py"  # found from the source tree
    monkeypatch.setenv("HARDMOUNT_TESTS", str(tmp_path))
    for which in ("cli", "api"):
        summary, why = reliability.run_corpus(which)
        assert summary == {"not_run": why} and "HARDMOUNT_TESTS" in why and reliability.CORPORA[which] in why
