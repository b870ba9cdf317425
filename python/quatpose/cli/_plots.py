"""The pictures of demo and compare, drawn with matplotlib (optional: ``pip install 'quatpose[plot]'``)."""
from __future__ import annotations

import math
import sys

import numpy as np

from .. import io as qio
from ..io import InputError
from ._library import _interpolation
from ._metrics import SPEED_RATIO, _demo_cases, _frame_change, _metric_text, _step_angles

METHOD_COLORS = {"slerp": "tab:blue", "nlerp": "tab:orange", "frame-lerp": "tab:red", "euler-lerp": "tab:purple"}


def _matplotlib():
    """(Figure, FigureCanvasAgg) without touching pyplot's global state; InputError if not installed."""
    try:
        import matplotlib

        matplotlib.use("Agg", force=False) if "matplotlib.pyplot" not in sys.modules else None
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise InputError("the pictures need matplotlib: pip install 'quatpose[plot]' (or pip install matplotlib)") from None
    return Figure, FigureCanvasAgg


def _save_png(fig, canvas_cls, path: str, force: bool) -> None:
    canvas_cls(fig)
    with qio.atomic_output(path, force=force) as f:
        fig.savefig(f, format="png", dpi=110)


def _projector(azim_deg: float, elev_deg: float) -> np.ndarray:
    """(2, 3) orthographic projection for a camera at azimuth/elevation (matplotlib's convention)."""
    a, e = np.deg2rad(azim_deg), np.deg2rad(elev_deg)
    right = np.array([-np.sin(a), np.cos(a), 0.0])
    up = np.array([-np.sin(e) * np.cos(a), -np.sin(e) * np.sin(a), np.cos(e)])
    return np.stack([right, up])


def _draw_frames_png(path: str, force: bool) -> None:
    Figure, Canvas = _matplotlib()
    ip = _interpolation()
    methods = ("slerp", "frame-lerp", "euler-lerp")
    verdicts = {"slerp": "orthonormal, constant speed, on the geodesic", "frame-lerp": "the axes shrink and shear",
                "euler-lerp": "orthonormal, but uneven speed and off the geodesic"}
    cases = _demo_cases()
    views = [(-115.0, 15.0), (-120.0, 20.0)]  # per case: camera azimuth, elevation (degrees)
    steps = 7
    spacing = 2.4
    colors = ("tab:red", "tab:green", "tab:blue")
    fig = Figure(figsize=(17, 8))
    fig.suptitle("Interpolated frames from G (t = 0) to H (t = 1) drawn as axis triads: x red, y green, z blue "
                 "(orthographic view; unit axes have length 1)", fontsize=13)
    for col, ((title, q0, q1), view) in enumerate(zip(cases, views)):
        proj = _projector(*view)
        for row, method in enumerate(methods):
            poses = ip.interpolate(q0, q1, steps, method=method, backend="numpy")
            axes = poses.axes()[0]  # (M, 3, 3), row k = k-th axis vector in F's coordinates
            ortho = float(np.max(ip.orthonormality_error(poses)[0]))
            ratio = float(ip.angular_speed_uniformity(poses)[0])
            geo = float(np.rad2deg(ip.geodesic_deviation(poses, q0, q1)[0]))
            ax = fig.add_subplot(len(methods), len(cases), row * len(cases) + col + 1)
            ax.plot([0, spacing * (steps - 1)], [0, 0], color="0.75", linestyle="--", linewidth=1, zorder=0)
            for j in range(steps):
                ox = spacing * j
                order = np.argsort([-(np.cross(proj[0], proj[1]) @ axes[j, k]) for k in range(3)])
                for k in order:  # farthest first, so nearer axes are drawn on top
                    d = proj @ axes[j, k]
                    ax.annotate("", xy=(ox + d[0], d[1]), xytext=(ox, 0),
                                arrowprops=dict(arrowstyle="-|>", color=colors[k], lw=2.2, mutation_scale=12,
                                                shrinkA=0, shrinkB=0))
                lengths = np.linalg.norm(axes[j], axis=1)
                label = f"t={poses.t[j]:.2f}"
                if method == "frame-lerp":
                    label += f"\n|x|={lengths[0]:.2f} |z|={lengths[2]:.2f}"
                ax.text(ox, -1.25, label, ha="center", va="top", fontsize=8, color="0.25")
            ax.set_xlim(-1.3, spacing * (steps - 1) + 1.3)
            ax.set_ylim(-1.75, 1.25)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            for spine in ax.spines.values():
                spine.set_color("0.85")
            verdict = verdicts[method]
            if method == "euler-lerp" and geo < 1e-6 and ratio < 1 + 1e-9:
                verdict = "here the same as slerp (a rotation about one axis of F)"
            ax.set_title(f"{method}: {verdict}\nmax orthonormality error {ortho:.2g}, "
                         f"speed max/min {ratio:.3g}, max off-geodesic {geo:.1f}°", fontsize=10)
        fig.text(0.255 + 0.49 * col, 0.905, title, ha="center", fontsize=12, weight="bold")
    fig.subplots_adjust(left=0.01, right=0.99, top=0.83, bottom=0.01, wspace=0.04, hspace=0.42)
    _save_png(fig, Canvas, path, force)


def _draw_metrics_png(path: str, force: bool) -> None:
    Figure, Canvas = _matplotlib()
    ip = _interpolation()
    title, q0, q1 = _demo_cases()[1]
    steps = 33
    fig = Figure(figsize=(13, 9))
    fig.suptitle(f"Quality of the four methods, {steps} samples, {title}", fontsize=12)
    ax_speed = fig.add_subplot(2, 2, 1)
    ax_ortho = fig.add_subplot(2, 2, 2)
    ax_geo = fig.add_subplot(2, 2, 3)
    ax_dep = fig.add_subplot(2, 2, 4)
    deps = {}
    for method in ip.METHODS:
        poses = ip.interpolate(q0, q1, steps, method=method, backend="numpy")
        color = METHOD_COLORS[method]
        step = np.rad2deg(_step_angles(poses.q[0]))
        ax_speed.plot(np.arange(1, steps), step, marker=".", color=color, label=method)
        ortho = np.maximum(ip.orthonormality_error(poses)[0], 1e-17)
        ax_ortho.semilogy(poses.t, ortho, marker=".", color=color, label=method)
        geo = ip.geodesic_deviation(poses.q[0][:, None, :], q0, q1)
        ax_geo.plot(poses.t, np.rad2deg(geo), marker=".", color=color, label=method)
        deps[method] = float(np.rad2deg(ip.frame_dependence(method, q0, q1, steps, _frame_change(), backend="numpy")[0]))
    ax_speed.set_title("angular step between consecutive samples (constant = uniform speed)")
    ax_speed.set_xlabel("sample index")
    ax_speed.set_ylabel("step angle (degrees)")
    ax_ortho.set_title("orthonormality error of the frames, max |F Fᵀ − I|")
    ax_ortho.set_xlabel("t")
    ax_ortho.set_ylabel("error (log scale; 1e-17 = exact)")
    ax_geo.set_title("distance from the geodesic G → H")
    ax_geo.text(0.5, 0.1, "slerp, nlerp and frame-lerp stay on the geodesic (0°)", transform=ax_geo.transAxes,
                ha="center", fontsize=9, color="0.3", bbox=dict(facecolor="white", edgecolor="none", alpha=0.8))
    ax_geo.set_xlabel("t")
    ax_geo.set_ylabel("degrees")
    names = list(deps)
    values = [max(deps[n], 1e-16) for n in names]
    bars = ax_dep.bar(names, values, color=[METHOD_COLORS[n] for n in names])
    ax_dep.set_yscale("log")
    ax_dep.set_ylim(1e-16, 1e3)
    for bar, n in zip(bars, names):
        ax_dep.text(bar.get_x() + bar.get_width() / 2, bar.get_height() * 2, f"{deps[n]:.2g}°", ha="center", fontsize=9)
    ax_dep.set_title("dependence on the reference frame F (F rotated 70°): max angle")
    ax_dep.set_ylabel("degrees (log scale)")
    for ax in (ax_speed, ax_ortho, ax_geo):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.subplots_adjust(left=0.07, right=0.98, top=0.91, bottom=0.07, wspace=0.22, hspace=0.32)
    _save_png(fig, Canvas, path, force)


def _draw_compare_png(path: str, force: bool, metrics: dict[str, dict[str, float]], label: str,
                      shown: tuple[str, np.ndarray, np.ndarray], steps: int, seq: str, backend: str) -> None:
    """The four metrics as bars (log scale) and the angular steps of the pair ``shown`` = (name, q0, q1)."""
    Figure, Canvas = _matplotlib()
    from matplotlib.ticker import ScalarFormatter

    ip = _interpolation()
    fig = Figure(figsize=(15, 8))
    fig.suptitle(f"quatpose compare: {label}", fontsize=12)
    cols = list(next(iter(metrics.values())))
    methods = list(metrics)
    for i, c in enumerate(cols):
        ax = fig.add_subplot(2, 3, i + 1 if i < 2 else i + 2)
        values = [metrics[m][c] for m in methods]
        # A speed ratio is drawn as its excess over 1: on a log axis from 1, ratios of 1 + 1e-7 and 1.03
        # would both be invisible bars.  Exact zeros sit on a floor of 1e-17.
        excess = c == SPEED_RATIO
        heights = [min(max(v - 1 if excess else v, 1e-17), 1e300) if math.isfinite(v) else 1e300 for v in values]
        bars = ax.bar(methods, heights, color=[METHOD_COLORS[m] for m in methods])
        ax.set_yscale("log")
        ax.set_ylim(min(heights) / 3, max(heights) * 30)  # room for the labels; at least two decades
        for bar, v in zip(bars, values):
            ax.text(bar.get_x() + bar.get_width() / 2, bar.get_height(), _metric_text(c, v), ha="center",
                    va="bottom", fontsize=8)
        ax.set_title((f"{c} − 1 (0 = uniform speed)" if excess else c) + ", max over pairs", fontsize=10)
        ax.tick_params(axis="x", labelsize=8)
    ax = fig.add_subplot(1, 3, 3)
    name, q0, q1 = shown
    lo, hi = math.inf, 0.0
    for method in methods:
        poses = ip.interpolate(q0, q1, steps, method=method, seq=seq, backend=backend)
        step = np.rad2deg(_step_angles(poses.q[0]))
        lo, hi = min(lo, float(step.min())), max(hi, float(step.max()))
        wide = method == "slerp"
        ax.plot(np.arange(1, steps), step, marker=".", color=METHOD_COLORS[method],
                label=method, linewidth=4 if wide else 1.5, alpha=0.6 if wide else 1.0, zorder=1 if wide else 2)
    spread = 1.0 if hi == 0 else (math.inf if lo == 0 else hi / lo)
    ax.set_title(f"{name}: angular step per sample\n"
                 f"flat = uniform speed; largest / smallest step: {_metric_text(SPEED_RATIO, spread)}", fontsize=10)
    # Small steps vary in their 7th digit: the tick labels are the values themselves (no offset, no
    # "1e-3" factor), with as many digits as tell the ticks apart.
    formatter = ScalarFormatter(useOffset=False)
    formatter.set_scientific(False)
    ax.yaxis.set_major_formatter(formatter)
    ax.set_xlabel("sample index")
    ax.set_ylabel("step angle (degrees)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.subplots_adjust(left=0.06, right=0.98, top=0.88, bottom=0.08, wspace=0.45, hspace=0.35)
    _save_png(fig, Canvas, path, force)
