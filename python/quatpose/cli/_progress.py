"""The progress bar of the long commands, and its clean-up when a command is interrupted."""
from __future__ import annotations

import contextlib
import sys
import time


_active_progress: list["_Progress"] = []


def _progress_clear() -> None:
    for p in list(_active_progress):
        p.close()


class _Progress:
    """A one-line progress bar on stderr, drawn only on a terminal, at most 10 times a second."""

    def __init__(self, total: int, enabled: bool, label: str = "poses"):
        self.total = max(1, int(total))
        self.label = label
        self.done = 0
        self.start = time.perf_counter()
        self.last = 0.0
        self.drawn = False
        self.enabled = bool(enabled)
        if self.enabled:
            _active_progress.append(self)

    def update(self, n: int) -> None:
        if not self.enabled:
            return
        self.done += int(n)
        now = time.perf_counter()
        if now - self.last < 0.1 and self.done < self.total:
            return
        self.last = now
        frac = min(1.0, self.done / self.total)
        width = 30
        bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
        elapsed = now - self.start
        eta = elapsed / frac - elapsed if frac > 0 else 0.0
        line = f"\r[{bar}] {frac * 100:5.1f}%  {self.done:,}/{self.total:,} {self.label}  {elapsed:5.1f} s  eta {eta:5.1f} s"
        with contextlib.suppress(OSError, ValueError):
            sys.stderr.write(line)
            sys.stderr.flush()
            self.drawn = True

    def __enter__(self) -> "_Progress":
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def close(self) -> None:
        if self in _active_progress:
            _active_progress.remove(self)
        if self.drawn:
            with contextlib.suppress(OSError, ValueError):
                sys.stderr.write("\r\033[K")
                sys.stderr.flush()
            self.drawn = False


def _progress_enabled(args) -> bool:
    if getattr(args, "quiet", False):
        return False
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False
