"""What the command line says, in one style: messages on stdout and stderr, and the usage error (exit 2)."""
from __future__ import annotations

import sys

PROG = "quatpose"


class _UsageError(Exception):
    """Bad command-line usage (exit 2)."""


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def _err(message: str) -> None:
    try:
        sys.stderr.write(f"{PROG}: {message}\n")
        sys.stderr.flush()
    except (OSError, ValueError):
        pass


def _out(message: str = "") -> None:
    sys.stdout.write(message + "\n")
    sys.stdout.flush()


def _rate(count: int, seconds: float) -> str:
    if seconds <= 0:
        return "n/a"
    r = count / seconds
    if r >= 1e6:
        return f"{r / 1e6:.1f} M"
    if r >= 1e3:
        return f"{r / 1e3:.1f} k"
    return f"{r:.0f} "
