"""A minimal progress line on stderr (only when stderr is a terminal)."""

from __future__ import annotations

import sys
import time


class Progress:
    """``with Progress(total, "sweep") as p: ... p.update(n)``; silent unless enabled.

    Enabled by default only when stderr is a TTY; ``quiet=True`` silences it.
    """

    def __init__(self, total: int, desc: str = "", *, quiet: bool = False, enabled=None):
        self.total, self.desc, self.n = max(int(total), 1), desc, 0
        self.enabled = (sys.stderr.isatty() and not quiet) if enabled is None else enabled
        self.t0 = time.perf_counter()
        self._last = 0.0

    def update(self, n: int = 1, info: str = "") -> None:
        self.n += n
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self._last < 0.1 and self.n < self.total:
            return
        self._last = now
        frac = min(self.n / self.total, 1.0)
        bar = "#" * int(30 * frac)
        el = now - self.t0
        eta = el / frac - el if frac > 0 else 0.0
        sys.stderr.write(
            f"\r{self.desc} [{bar:<30}] {self.n}/{self.total} {el:5.1f}s eta {eta:5.1f}s {info}"
        )
        sys.stderr.flush()

    def message(self, text: str) -> None:
        if self.enabled:
            sys.stderr.write(f"\r{self.desc} {text}\x1b[K")
            sys.stderr.flush()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()
        return False
