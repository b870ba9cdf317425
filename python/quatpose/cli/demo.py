"""``quatpose demo``: the lecture's example, a benchmark checked against the reference, pictures."""
from __future__ import annotations

import os
import time

import numpy as np

from .. import io as qio
from ..io import InputError
from ._console import _out, _rate
from ._help import DEMO_FRAMES_PNG, DEMO_METRICS_PNG
from ._library import _backend_info, _check_backend_name, _interpolation
from ._metrics import _demo_cases, _frame_change
from ._plots import _draw_frames_png, _draw_metrics_png, _matplotlib
from ._progress import _Progress, _progress_enabled


def cmd_demo(args) -> int:
    import quatpose

    ip = _interpolation()
    small = args.small or os.environ.get("QUATPOSE_DEMO_SMALL", "").strip().lower() not in ("", "0", "false", "no")
    _check_backend_name(args.backend)
    frames_png = os.path.join(args.out, DEMO_FRAMES_PNG)
    metrics_png = os.path.join(args.out, DEMO_METRICS_PNG)
    try:
        _matplotlib()
        plots = True
    except InputError as exc:
        plots = False
        plot_reason = str(exc)
    if plots:
        for png in (frames_png, metrics_png):
            qio.check_output_path(png, force=args.force)

    # 1. the lecture's example
    title, q0, q1 = _demo_cases()[0]
    _out("1. The lecture's example: G = F (the identity), H = -90° about y; slerp in 5 steps:")
    poses = ip.interpolate(q0, q1, 5, method="slerp", backend="numpy")
    x_axes = quatpose.rotate(poses.q[0], np.array([1.0, 0.0, 0.0]), backend="numpy")
    _out("     t    quaternion (x, y, z, w)               rotated x axis")
    for j in range(5):
        qv = poses.q[0, j]
        xv = x_axes[j]
        _out(f"  {poses.t[j]:5.2f}   ({qv[0]:+.4f}, {qv[1]:+.4f}, {qv[2]:+.4f}, {qv[3]:+.4f})   "
             f"({xv[0]:+.4f}, {xv[1]:+.4f}, {xv[2]:+.4f})")
    fl = ip.interpolate(q0, q1, 5, method="frame-lerp", backend="numpy")
    mid = fl.frames[0, 2, 0]
    _out(f"   frame-lerp at t = 0.5 gives the x axis ({mid[0]:+.4f}, {mid[1]:+.4f}, {mid[2]:+.4f}) of length "
         f"{np.linalg.norm(mid):.4f}: not a rotation (orthonormality error "
         f"{np.max(ip.orthonormality_error(fl)):.3f}).")
    _, g2, h2 = _demo_cases()[1]
    el = ip.interpolate(g2, h2, 33, method="euler-lerp", backend="numpy")
    sl = ip.interpolate(g2, h2, 33, method="slerp", backend="numpy")
    dep = ip.frame_dependence("euler-lerp", g2, h2, 33, _frame_change(), backend="numpy")[0]
    _out(f"   euler-lerp on a general pair: {np.rad2deg(ip.geodesic_deviation(el, g2, h2)[0]):.1f}° off the geodesic, "
         f"speed max/min {ip.angular_speed_uniformity(el)[0]:.2f} (slerp: "
         f"{ip.angular_speed_uniformity(sl)[0]:.6f}), and {np.rad2deg(dep):.1f}° different when F is rotated.")

    # 2. throughput
    n = 10_000 if small else 1_000_000
    m = 32
    dtype = np.dtype(np.float32)
    rng = np.random.default_rng(2024)
    _out("")
    _out(f"2. {n:,} random pose pairs x {m} steps (rotations and positions, {dtype.name}), backend {args.backend!r}:")
    a = quatpose.random(n, dtype=dtype, seed=rng)
    b = quatpose.random(n, dtype=dtype, seed=rng)
    pa = rng.uniform(-1, 1, (n, 3)).astype(dtype)
    pb = rng.uniform(-1, 1, (n, 3)).astype(dtype)
    chunk = min(n, 1 << 16)
    name, desc = _backend_info(args.backend, dtype, chunk * m)
    sample = np.sort(rng.choice(n, size=min(1000, n), replace=False))
    ip.interpolate(a[:chunk], b[:chunk], m, p0=pa[:chunk], p1=pb[:chunk], backend=args.backend)  # warm-up (kernel build)
    got_q = np.empty((len(sample), m, 4), dtype)
    got_p = np.empty((len(sample), m, 3), dtype)
    elapsed = 0.0
    with _Progress(n * m, _progress_enabled(args)) as progress:
        for start in range(0, n, chunk):
            stop = min(n, start + chunk)
            t0 = time.perf_counter()
            res = ip.interpolate(a[start:stop], b[start:stop], m, p0=pa[start:stop], p1=pb[start:stop],
                                 backend=args.backend)
            elapsed += time.perf_counter() - t0
            sel = (sample >= start) & (sample < stop)
            got_q[sel] = res.q[sample[sel] - start]
            got_p[sel] = res.p[sample[sel] - start]
            progress.update((stop - start) * m)
    ref = ip.interpolate(a[sample].astype(np.float64), b[sample].astype(np.float64), m,
                         p0=pa[sample].astype(np.float64), p1=pb[sample].astype(np.float64), backend="numpy")
    err_q = float(np.max(np.abs(got_q.astype(np.float64) - ref.q)))
    err_p = float(np.max(np.abs(got_p.astype(np.float64) - ref.p)))
    _out(f"   {n * m:,} poses in {elapsed:.3f} s: {_rate(n * m, elapsed)}poses/s on {name} ({desc}); "
         f"chunks of {chunk:,} pairs, after one warm-up call")
    _out(f"   checked against the NumPy reference (float64) on {len(sample):,} sampled pairs: "
         f"max |dq| = {err_q:.2e}, max |dp| = {err_p:.2e}")
    if not (err_q <= 1e-5 and err_p <= 1e-5):
        raise RuntimeError(f"the {name} backend disagrees with the reference: max |dq| = {err_q:.3g}")

    # 3. pictures
    _out("")
    if not plots:
        _out(f"3. Pictures skipped: {plot_reason}")
        return 0
    _draw_frames_png(frames_png, force=args.force)
    _draw_metrics_png(metrics_png, force=args.force)
    _out(f"3. Wrote {os.path.abspath(frames_png)} (frames along the path: slerp, frame-lerp, euler-lerp)")
    _out(f"   and {os.path.abspath(metrics_png)} (angular step, orthonormality, geodesic distance, frame dependence)")
    return 0
