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


def _pty_progress(columns: int) -> str:
    """What Progress writes, three steps, to a real pseudo-terminal ``columns`` wide (0: a
    terminal nobody sized, as a fresh pty is)."""
    fcntl = pytest.importorskip("fcntl")
    pty = pytest.importorskip("pty")
    import os
    import struct
    import termios
    import tty

    master, slave = pty.openpty()
    try:
        tty.setraw(slave)  # no "\n" -> "\r\n": the carriage returns read back are the writer's
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24 if columns else 0, columns, 0, 0))
        with open(slave, "w", closefd=False) as stream:
            assert stream.isatty()
            with Progress(3, "study", stream=stream) as p:
                for what in ("one", "two", "three"):
                    p.step(what)
                    stream.flush()
        os.set_blocking(master, False)
        data = b""
        while True:
            try:
                chunk = os.read(master, 65536)
            except BlockingIOError:
                break
            if not chunk:
                break
            data += chunk
        return data.decode()
    finally:
        os.close(slave)
        os.close(master)


def test_a_terminal_of_unknown_width_gets_a_line_per_step():
    """On a pseudo-terminal with 0 columns tqdm's bar would print nothing until the end: every
    step is a line of its own there, as in a log."""
    text = _pty_progress(0)
    assert "\r" not in text and "\x1b" not in text
    lines = text.splitlines()
    assert [ln.split(" [")[0] for ln in lines] == ["study: 0/3", "study: 1/3", "study: 2/3", "study: 3/3"]
    assert lines[0].endswith("one") and lines[2].endswith("three") and lines[-1].endswith("done")


def test_a_sized_terminal_gets_the_bar():
    text = _pty_progress(80)
    assert "\r" in text  # redrawn in place
    last = text.split("\r")[-1]
    assert "3/3" in last and "done" in last and len(last.rstrip("\n")) <= 80
