"""Messages that name the row of an input file that the library refuses (or could not repair)."""
from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from .. import io as qio
from ..io import InputError
from ._library import _interpolation


def _format_values(a: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:.6g}" for x in np.asarray(a, dtype=np.float64).reshape(-1)) + "]"


@np.errstate(invalid="ignore", over="ignore")  # non-finite or huge frames: NaN or inf deviations, refused
def _bad_row_error(src_name: str, named: Sequence[tuple[str, np.ndarray]], kind: str, label: Callable[[str, int], str],
                   dtype: np.dtype, scalar_first: bool) -> InputError | None:
    """The message for the first row that ``kind`` refuses in ``named`` ((member, (n, ...) rows)), else None.

    ``kind`` is "quaternions" or "frames" (rows the library refused: this only
    finds the row, to name it in the file) or "positions" (which the library
    does not check: they are data).  The first row is the smallest index, then
    the first member, as the kernels report it; ``label(member, row)`` names it
    (``q1 at pair 3 (line 5)``, ``q[1, 2]``).
    """
    ip = _interpolation()
    from .._validation import ORTHONORMAL_TOL
    from ..reference import matrix_is_bad

    tol = ORTHONORMAL_TOL[np.dtype(dtype)]

    def refused(rows: np.ndarray) -> np.ndarray:
        if kind == "quaternions":
            return ip._bad_quaternions(rows)
        if kind == "frames":  # the rotation matrix of a frame is its transpose
            return matrix_is_bad(np.swapaxes(rows, -1, -2), tol)
        return ~np.isfinite(rows).all(axis=-1)

    hits = [(int(np.argmax(bad)), k) for k, bad in enumerate(refused(rows) for _, rows in named) if bad.any()]
    if not hits:
        return None
    i, k = min(hits)
    member, row = named[k][0], named[k][1][i]
    where = label(member, i)
    if not np.isfinite(row).all():
        why = "is non-finite (NaN or inf)"
    elif kind == "quaternions":
        why = "is zero"
    else:
        deviation = float(ip.orthonormality_error(row))
        if deviation > tol:
            why = f"is not orthonormal (max |F F^T - I| = {deviation:.3g} > {tol:g}; --orthonormalize accepts it)"
        else:
            why = f"is left-handed (det = {np.linalg.det(row.astype(np.float64)):.3g}), not a rotation"
    if kind == "frames":
        return InputError(f"{src_name}: {where} {why}")
    shown = qio.to_scalar_first(row) if kind == "quaternions" and scalar_first else row
    suffix = "; rotations need finite, nonzero quaternions" if kind == "quaternions" else ""
    return InputError(f"{src_name}: {where} {why}: {_format_values(shown)}{suffix}")


def _repaired_frames(src_name: str, named: Sequence[tuple[str, np.ndarray]],
                     label: Callable[[str, int], str]) -> list[np.ndarray]:
    """The nearest rotation of every frame of each member (--orthonormalize); the first frame it
    cannot repair (smallest row, then the first member) as an InputError naming it in the file."""
    from .._validation import nearest_rotation

    repaired = [nearest_rotation(rows, check=False) for _, rows in named]  # NaN where not repairable
    hits = [(int(np.argmax(bad)), k) for k, bad in enumerate(~np.isfinite(r).all(axis=(-2, -1)) for r in repaired)
            if bad.any()]
    if hits:
        i, k = min(hits)
        member, row = named[k][0], named[k][1][i]
        why = ("is non-finite (NaN or inf)" if not np.isfinite(row).all() else
               "has no unique nearest rotation (rank < 2, or a reflection whose two smallest singular values are equal)")
        raise InputError(f"{src_name}: {label(member, i)} {why}; --orthonormalize cannot repair it")
    return repaired
