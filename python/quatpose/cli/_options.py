"""The values of the command-line options: their types (argparse ``type=``) and defaults."""
from __future__ import annotations

import argparse
import math
from typing import Sequence

import numpy as np

from ._console import _UsageError

DEFAULT_STEPS = 16


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _steps_int(text: str) -> int:
    value = _positive_int(text)
    if value < 2:
        raise argparse.ArgumentTypeError(f"expected at least 2 steps (both ends are included), got {value}")
    return value


def _finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _times_list(values: Sequence[str]) -> np.ndarray:
    """``--times 0 0.5,1`` -> array([0, 0.5, 1]) (spaces or commas); _UsageError for anything else."""
    out = []
    for value in values:
        for part in str(value).split(","):
            if part.strip():
                try:
                    out.append(_finite_float(part.strip()))
                except argparse.ArgumentTypeError as exc:
                    raise _UsageError(f"argument --times: {exc}") from None
    if not out:
        raise _UsageError("argument --times: needs at least one time")
    return np.array(out, dtype=np.float64)
