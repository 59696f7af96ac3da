"""Hostile sizes on the Rust-facing surfaces (Lanes, Excitation): each case that once
crashed or aborted the process is now a one-line ValueError naming the argument, its value
and the limit. The cases run in one subprocess, so that a regression (a panic, an abort, an
allocation of gigabytes) fails these tests instead of killing pytest; nothing is allocated
beyond the limits, so the child stays small and fast."""
import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from hardmount import _core, export

# name: (expression run in the child, text the one-line ValueError must contain)
CASES = {
    "run-2^61": ("lanes.run(2**61)", "n_samples is 2305843009213693952, more than the limit of"),
    "run-1e9": ("lanes.run(10**9)", "n_samples is 1000000000, more than the limit of"),
    "run-wraps": ("lanes.run(2**64 // 3 + 2)", "Limits::max_samples"),
    "run-values": ("lanes.run(2**24, decimate=1)", "Limits::max_values"),
    "run-negative": ("lanes.run(-1)", "n_samples must be an integer from 0 to 2**64 - 1, got -1"),
    "run-2^64": ("lanes.run(2**64)", "n_samples must be an integer from 0 to 2**64 - 1"),
    "decimate-huge": ("lanes.run(64, decimate=2**40)", "decimate is 1099511627776"),
    "decimate-negative": ("lanes.run(64, decimate=-1)", "decimate must be an integer from 0"),
    "lanes-1e6": ("make_lanes(10**6)", "K (plant_a.shape[0]) is 1000000, more than the limit of"),
    "seed-negative": ("make_lanes(2, seeds=[3, -1])", "seeds[1] must be an integer from 0 to 2**64 - 1, got -1"),
    "excitation-1e10": ("_core.Excitation(n_channels=6).next(10**10)", "n_samples is 10000000000"),
    "excitation-values": ("_core.Excitation(n_channels=64).next(2**24)", "Limits::max_values"),
    "excitation-channels": ("_core.Excitation(n_channels=10**10)", "n_channels is 10000000000"),
    "excitation-stream": ("_core.Excitation(n_channels=1, stream=2**32)", "stream is 4294967296"),
    "excitation-seed": ("_core.Excitation(n_channels=1, seed=-5)", "seed must be an integer from 0"),
}

CHILD = textwrap.dedent("""
    import json, sys
    import numpy as np
    from hardmount import _core
    ctl = _core.controller_from_file(sys.argv[1])
    plant = np.load(sys.argv[2])
    def make_lanes(k, seeds=None):
        # Zero-stride views: K plants without K copies; the lanes count is refused first.
        st = lambda n: np.broadcast_to(plant[n], (k,) + plant[n].shape)
        return _core.Lanes(controller=ctl, plant_a=st("A"), plant_b=st("B"), plant_c=st("C"),
                           plant_d=st("D"), seeds=list(range(k)) if seeds is None else seeds)
    lanes = make_lanes(2)
    out = {}
    for name, expr in json.loads(sys.argv[3]).items():
        try:
            eval(expr)
            out[name] = ["no error", ""]
        except Exception as e:
            out[name] = [type(e).__name__, str(e)]
    out["after"] = [str(lanes.run(128, decimate=64)["w_hist"].shape), ""]
    print(json.dumps(out))
""")


@pytest.fixture(scope="module")
def results(tmp_path_factory, design_n5_exported):
    hmc, npz = design_n5_exported
    cases = {name: expr for name, (expr, _) in CASES.items()}
    proc = subprocess.run([sys.executable, "-c", CHILD, str(hmc), str(npz), json.dumps(cases)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, f"the child died ({proc.returncode}): {proc.stderr[-2000:]}"
    return json.loads(proc.stdout)


@pytest.fixture(scope="module")
def design_n5_exported(tmp_path_factory, flexible12):
    from hardmount.selftuning.design import design_self_tuning, discrete_plant

    d = design_self_tuning(flexible12, n=5, method="bilinear")
    work = tmp_path_factory.mktemp("hostile-sizes")
    hmc = export.export_controller(d, work / "paper.hmc")
    P = discrete_plant(flexible12, d.fs, d.method)
    np.savez(work / "plant.npz", **{k: np.asarray(getattr(P, k), dtype=float) for k in "ABCD"})
    return hmc, work / "plant.npz"


@pytest.mark.parametrize("name", sorted(CASES))
def test_hostile_size_is_a_one_line_value_error(results, name):
    kind, message = results[name]
    assert kind == "ValueError", (name, kind, message)
    assert CASES[name][1] in message, (name, message)
    assert "\n" not in message


def test_lanes_still_run_after_the_refusals(results):
    # 128 samples at decimate 64: two snapshots of the 72 weights of each of the 2 lanes.
    assert results["after"][0] == "(2, 2, 72)"


def test_limits_named_in_the_messages_are_the_cores():
    """The limits are the core's table's (Limits::DEFAULT), not the binding's."""
    e = _core.Excitation(n_channels=1)
    assert e.next(0).shape == (1, 0)
    with pytest.raises(ValueError, match=r"Limits::max_samples") as err:
        e.next(2**40)
    limit = int(str(err.value).split("limit of ")[1].split(" ")[0])
    assert e.next(limit // 2**10).shape == (1, limit // 2**10)  # well within it runs
    with pytest.raises(ValueError, match="Limits::max_samples"):
        e.next(limit + 1)
