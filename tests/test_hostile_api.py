"""The Python API on hostile input (tests/hostile_api.py): every case refused cleanly or
accepted with a result that passes its check; the known failures, and only those, are not."""
import sys

import pytest

import hostile_api


@pytest.fixture(scope="module")
def summary():
    return hostile_api.run_corpus()


def test_every_case_is_clean_or_ok_but_the_known_failures(summary):
    bad = {n: summary["cases"][n] for n in summary["not_clean_or_ok"] if n not in hostile_api.KNOWN}
    assert not bad, f"not clean or ok: {bad}"
    fixed = sorted(set(hostile_api.KNOWN) - set(summary["not_clean_or_ok"]))
    assert not fixed, f"clean or ok now, remove from KNOWN: {fixed}"


def test_totals_by_class(summary):
    by = summary["by_class"]
    assert set(by) == set(hostile_api.CLASSES)
    assert summary["tried"] == len(hostile_api.CASES) - len(summary["skipped"]) == sum(by.values())
    assert by["ok"] == sum(c.accept for c in hostile_api.CASES) - sum(
        hostile_api.BY_NAME[n].accept for n in hostile_api.KNOWN)
    assert by["clean"] + by["ok"] == summary["tried"] - len(hostile_api.KNOWN)
    assert 60 <= summary["tried"] and by["ok"] >= 10


def test_corpus_covers_each_surface():
    prefixes = {c.name.split("-")[0] for c in hostile_api.CASES}
    assert {"tf", "tfm", "ss", "lagged", "modal", "fit", "design", "lanes", "excitation", "simulate", "sweep",
            "model", "plant"} <= prefixes
    assert any(c.alone for c in hostile_api.CASES)


@pytest.mark.parametrize("code, check, kind, want", [
    ("raise ValueError('one line')", "", "ValueError", "clean"),
    ("raise ValueError('two\\nlines')", "", "ValueError", "traceback"),
    ("raise TypeError('a type')", "", "ValueError", "traceback"),
    ("[][1]", "", "ValueError", "traceback"),
    ("x = 1", "", "ValueError", "wrong"),  # accepted where a refusal was due
    ("x = 1", "x == 2", "ValueError", "wrong"),  # a result that fails its check
    ("x = 1", "x == 1", "ValueError", "ok"),
    ("import numpy as np; np.linspace(0.0, 1.0, -1)", "", "ValueError", "traceback"),  # numpy's, not hardmount's
    ("raise MemoryError()", "", "ValueError", "memory"),
])
def test_classes_in_the_child(code, check, kind, want):
    case = hostile_api.Case("probe", code, check=check, kind=kind)
    assert hostile_api._classify(case, {})[0] == want


def test_a_crash_a_hang_and_the_address_space_limit_are_classified():
    """Through the real parent and child: each ending gets its class and the cases after it
    still run (in a new child)."""
    probes = [hostile_api.refuse("probe-abort", "import os; os.abort()"),
              hostile_api.refuse("probe-hang", "import time; time.sleep(60)"),
              hostile_api.refuse("probe-memory", "b = bytearray(4 << 30)"),
              hostile_api.refuse("probe-after", "hm.discrete_tf([1.0], [0.0], dt=DT)", "a[0] must be nonzero")]
    assert _run_probes(probes) == {"probe-abort": "crash", "probe-hang": "timeout", "probe-memory": "memory",
                                   "probe-after": "clean"}


def _run_probes(probes):
    """A copy of hostile_api whose cases are ``probes`` (the child reads its cases from its own file)."""
    import importlib.util
    import pathlib
    import tempfile

    src = pathlib.Path(hostile_api.__file__).read_text()
    with tempfile.TemporaryDirectory() as tmp:
        path = pathlib.Path(tmp) / "probe_api.py"
        cases = "[" + ", ".join(f"Case({c.name!r}, {c.code!r}, says={c.says!r})" for c in probes) + "]"
        main = 'if __name__ == "__main__":'
        path.write_text(src.replace(main, f"CASES = {cases}\nBY_NAME = {{c.name: c for c in CASES}}\nKNOWN = {{}}\n\n"
                                          f"{main}"))
        spec = importlib.util.spec_from_file_location("probe_api", path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules["probe_api"] = mod
        try:
            spec.loader.exec_module(mod)
            summary = mod.run_corpus(timeout_s=3.0)
        finally:
            del sys.modules["probe_api"]
    return {n: cls for n, (cls, _) in summary["cases"].items()}
