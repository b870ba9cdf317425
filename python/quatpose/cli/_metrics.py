"""The example pairs and the quality metrics that demo and compare show."""
from __future__ import annotations

import math

import numpy as np

from ._console import _out
from ._library import _interpolation


def _demo_cases() -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(title, q0, q1) of the lecture's example and of a general pair: the two cases of the frames picture."""
    import quatpose

    g = np.array([0.0, 0.0, 0.0, 1.0])
    h1 = quatpose.from_axis_angle(np.array([0.0, 1.0, 0.0]), -np.pi / 2, backend="numpy")
    g2 = quatpose.from_euler("xyz", np.deg2rad([20.0, 10.0, 0.0]), backend="numpy")
    h2 = quatpose.from_euler("xyz", np.deg2rad([150.0, 60.0, 120.0]), backend="numpy")
    return [
        ("lecture example: G = F, H = -90° about y", g, h1),
        ("a general pair: G = xyz(20°, 10°, 0°), H = xyz(150°, 60°, 120°)", g2, h2),
    ]


def _step_angles(q: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) between consecutive samples, (..., M-1), sign-blind."""
    return _interpolation()._rotation_angle(q[..., 1:, :], q[..., :-1, :])


# A fixed rotation of the reference frame for frame_dependence: 70 degrees about (1, 2, 3)/|.|.
def _frame_change(dtype=np.float64) -> np.ndarray:
    import quatpose

    return quatpose.from_axis_angle(np.array([1.0, 2.0, 3.0]), np.deg2rad(70.0), backend="numpy").astype(dtype)


SPEED_RATIO = "speed max/min"


def _method_metrics(q0: np.ndarray, q1: np.ndarray, steps: int, seq: str, backend: str) -> dict[str, dict[str, float]]:
    """Per method: max orthonormality error, worst speed ratio, max geodesic deviation (deg), max frame dependence (deg)."""
    ip = _interpolation()
    out = {}
    for method in ip.METHODS:
        poses = ip.interpolate(q0, q1, steps, method=method, seq=seq, backend=backend)
        ortho = float(np.max(ip.orthonormality_error(poses)))
        ratio = ip.angular_speed_uniformity(poses)
        geo = ip.geodesic_deviation(poses, q0, q1)
        dep = ip.frame_dependence(method, q0, q1, steps, _frame_change(q0.dtype), seq=seq, backend=backend)
        out[method] = {
            "orthonormality error": ortho,
            SPEED_RATIO: float(np.max(ratio)),
            "geodesic deviation (deg)": float(np.rad2deg(np.max(geo))),
            "frame dependence (deg)": float(np.rad2deg(np.max(dep))),
        }
    return out


def _metric_text(column: str, value: float) -> str:
    """A metric as the table and the picture show it; a speed ratio near 1 as ``1 + 2.1e-07``, so that
    a nearly uniform method is told apart from a uniform one (and 1.026 from 1)."""
    if not math.isfinite(value):
        return str(value)
    if column == SPEED_RATIO:
        return f"1 + {value - 1:.2g}" if 1 < value < 1.001 else f"{value:.4g}"
    return f"{value:.3g}"


def _print_metric_table(metrics: dict[str, dict[str, float]]) -> None:
    methods = list(metrics)
    cols = list(next(iter(metrics.values())))
    widths = [len(c) + 3 for c in cols]
    _out("method".ljust(12) + "".join(c.rjust(w) for c, w in zip(cols, widths)))
    for method in methods:
        _out(method.ljust(12) + "".join(_metric_text(c, metrics[method][c]).rjust(w) for c, w in zip(cols, widths)))
