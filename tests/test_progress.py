import io

import pytest

from hardmount.progress import DaskProgress, Progress


def test_plain_lines_when_not_a_terminal_and_the_bar_reaches_its_end():
    out = io.StringIO()
    with Progress(3, "study", stream=out) as p:
        for what in ("one", "two", "three"):
            p.step(what)
    text = out.getvalue()
    assert "\r" not in text and "\x1b" not in text
    lines = text.splitlines()
    assert [ln.split(" [")[0] for ln in lines] == ["study: 0/3", "study: 1/3", "study: 2/3", "study: 3/3"]
    assert lines[0].endswith("one") and lines[1].endswith("two") and lines[-1].endswith("done")


def test_an_error_leaves_the_bar_where_it_stopped():
    out = io.StringIO()
    with pytest.raises(RuntimeError):
        with Progress(4, "study", stream=out) as p:
            p.step("one")
            p.step("two")
            raise RuntimeError("boom")
    assert out.getvalue().splitlines()[-1].startswith("study: 1/4")


def test_disabled_writes_nothing():
    out = io.StringIO()
    with Progress(2, "study", stream=out, enabled=False) as p:
        p.step("one")
    assert out.getvalue() == ""


def test_dask_progress_counts_the_named_tasks(capsys):
    import dask

    def work(x):
        return x * x

    tasks = [dask.delayed(work)(i) for i in range(5)]
    with DaskProgress(5, "squares", "work"):
        assert dask.compute(*tasks, scheduler="synchronous") == (0, 1, 4, 9, 16)
    lines = capsys.readouterr().err.splitlines()
    assert "\r" not in "".join(lines)
    assert [ln.split(" [")[0] for ln in lines] == [f"squares: {k}/5" for k in range(1, 6)] + ["squares: 5/5"]
    assert lines[-1].endswith("done")
