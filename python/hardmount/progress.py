"""Progress of long runs, on tqdm: a bar on a terminal, one plain line per step otherwise.

In a log file a live bar is noise (a carriage-return update every few milliseconds on one
endless line), so when the stream is not a terminal each step is written as its own line.
So it is on a terminal whose width is unknown or 0 (a pseudo-terminal nobody sized, as
under some CI runners and `script`): tqdm fits its bar into 0 columns, which prints
nothing until the run ends.
"""
from __future__ import annotations

import io
import os
import sys
import time

from tqdm import tqdm

__all__ = ["Progress", "DaskProgress"]


class _Lines(io.TextIOBase):
    """A file for tqdm that turns its carriage-return redraws into separate lines."""

    def __init__(self, stream):
        self.stream = stream
        self.last = None
        self.mute = False

    def write(self, text: str) -> int:
        if self.mute:
            return len(text)
        for part in text.replace("\x1b[A", "").split("\r"):
            part = part.strip("\n").rstrip()
            if part.strip() and part != self.last:  # a redraw of the same state is not news
                self.stream.write(part + "\n")
                self.last = part
        return len(text)

    def flush(self) -> None:
        self.stream.flush()


def _terminal_width(stream) -> int:
    """Columns of the terminal ``stream`` writes to; 0 where it is not a terminal or where its
    width is unknown or 0."""
    try:
        if not stream.isatty():
            return 0
        return max(os.get_terminal_size(stream.fileno()).columns, 0)
    except (AttributeError, OSError, ValueError):  # no isatty or fileno, closed, not a file
        return 0


class Progress:
    """Steps of a known total: ``with Progress(5, "reproduce") as p: p.step("Fig. 3")``.

    ``step(what)`` marks the previous step done and shows ``what`` as running; leaving the
    ``with`` block without an error completes the bar (n = total).
    """

    def __init__(self, total: int, label: str = "", stream=None, enabled: bool = True):
        self.total = max(int(total), 1)
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.done = 0  # steps announced
        self._bar = None
        self._t0 = time.time()

    def _open(self, what: str, initial: int):
        """The tqdm bar, made at the first step so that its first line already says what runs."""
        tty = _terminal_width(self.stream) > 0
        kw = {} if tty else {"bar_format": "{desc}: {n_fmt}/{total_fmt} [{elapsed}]{postfix}",
                             "mininterval": 0.0}
        out = self.stream if tty else _Lines(self.stream)
        if not tty:
            out.mute = True  # tqdm draws once when made; the first line waits for the real start time
        self._bar = tqdm(total=self.total, desc=self.label, initial=initial, postfix=what,
                         file=out, dynamic_ncols=tty, leave=True, **kw)
        self._bar.start_t = self._t0  # elapsed time counts from the start of the work, not the first step
        if not tty:
            out.mute = False
        self._bar.refresh()

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(complete=exc_type is None)

    def step(self, what: str) -> None:
        """Announce the step about to run (the previous one is done)."""
        self.done += 1
        if not self.enabled:
            return
        if self._bar is None:
            self._open(what, 0)
            return
        self._bar.set_postfix_str(what, refresh=False)
        self._bar.update(1)

    def advance(self, what: str = "") -> None:
        """Count one unit of work as done (for totals counted in finished items)."""
        self.done += 1
        if not self.enabled:
            return
        if self._bar is None:
            self._open(what, 1)
            return
        self._bar.set_postfix_str(what, refresh=False)
        self._bar.update(1)

    def close(self, complete: bool = True) -> None:
        if self._bar is None:
            return
        if complete:
            self._bar.set_postfix_str("done", refresh=False)
            self._bar.n = self.total  # close() draws the last line once
        self._bar.close()
        self._bar = None


class DaskProgress:
    """A dask.diagnostics callback that counts finished tasks whose key starts with
    ``prefix`` on a Progress: ``with DaskProgress(n, "sweep", "evaluate_case"): dask.compute(...)``."""

    def __init__(self, total: int, label: str, prefix: str, enabled: bool = True):
        from dask.callbacks import Callback

        progress = Progress(total, label, enabled=enabled)
        self.progress = progress

        class _Count(Callback):
            def _posttask(self, key, result, dsk, state, worker_id):
                name = key[0] if isinstance(key, tuple) else key
                if str(name).startswith(prefix):
                    progress.advance(f"{progress.done + 1} of {progress.total} done")

        self._callback = _Count()

    def __enter__(self) -> "DaskProgress":
        self._callback.__enter__()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self._callback.__exit__(exc_type, exc, tb)
        self.progress.close(complete=exc_type is None)
