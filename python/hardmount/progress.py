"""A dependency-free progress display for long runs (stderr; a bar on a terminal, lines otherwise)."""
from __future__ import annotations

import sys
import time

__all__ = ["Progress"]


class Progress:
    """Steps of a known total: ``with Progress(5, "reproduce") as p: p.step("Fig. 3")``."""

    def __init__(self, total: int, label: str = "", stream=None, enabled: bool = True):
        self.total = max(int(total), 1)
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.done = 0
        self._t0 = time.perf_counter()
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def __enter__(self) -> "Progress":
        self._t0 = time.perf_counter()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self.enabled and exc_type is None:
            self._write(f"{self.label}: done in {time.perf_counter() - self._t0:.1f} s", final=True)

    def step(self, what: str) -> None:
        """Announce the step about to run."""
        self.done += 1
        if not self.enabled:
            return
        width = 24
        filled = int(width * (self.done - 1) / self.total)
        bar = "#" * filled + "-" * (width - filled)
        elapsed = time.perf_counter() - self._t0
        self._write(f"{self.label} [{bar}] {self.done}/{self.total} {what} ({elapsed:.1f} s)")

    def _write(self, text: str, final: bool = False) -> None:
        if self._tty:
            self.stream.write("\r\x1b[2K" + text + ("\n" if final else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()
