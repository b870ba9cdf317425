"""``quatpose compare``: every method on the same pairs, as a table of quality metrics and a picture."""
from __future__ import annotations

import os

import numpy as np

from .. import io as qio
from ..io import InputError
from ._console import _out
from ._library import _check_backend_name, _interpolation
from ._metrics import _demo_cases, _method_metrics, _print_metric_table
from ._plots import _draw_compare_png, _matplotlib


def cmd_compare(args) -> int:
    import quatpose

    ip = _interpolation()
    _check_backend_name(args.backend)
    from .._validation import euler_sequence

    euler_sequence(args.seq)
    qio.check_output_path(args.png, force=args.force, inputs=[args.input] if args.input else [])
    _matplotlib()
    if args.input:
        src = qio.open_pairs(args.input, scalar_first=args.scalar_first)
        if src.n == 0:
            raise InputError(f"{os.path.basename(args.input)} holds no pose pairs")
        chunk = next(iter(src.chunks(args.limit, np.float64)))
        q0, q1 = chunk.r0, chunk.r1
        if src.kind == "frames":
            q0 = ip.from_frames(q0, backend=args.backend)
            q1 = ip.from_frames(q1, backend=args.backend)
        label = f"{len(q0):,} pairs of {os.path.basename(args.input)}"
        if len(q0) < src.n:
            label += f" (first {len(q0):,} of {src.n:,})"
        shown, name = 0, f"{chunk.where(0)} of {os.path.basename(args.input)}"
    else:
        cases = _demo_cases()
        rnd0 = quatpose.random(200, seed=7)
        rnd1 = quatpose.random(200, seed=8)
        q0 = np.concatenate([np.stack([c[1] for c in cases]), rnd0])
        q1 = np.concatenate([np.stack([c[2] for c in cases]), rnd1])
        label = "embedded data: the lecture's example (pair 0), a general pair (pair 1) and 200 random pairs (2..201)"
        # the general pair: in the lecture's example euler-lerp is slerp
        shown, name = 1, "pair 1 (the general pair)"
    label += f", {args.steps} samples each"
    metrics = _method_metrics(q0, q1, args.steps, args.seq, args.backend)
    _out(f"Methods compared on {label} (max over pairs):")
    _print_metric_table(metrics)
    _draw_compare_png(args.png, args.force, metrics, label, (name, q0[shown:shown + 1], q1[shown:shown + 1]),
                      args.steps, args.seq, args.backend)
    _out(f"Wrote {os.path.abspath(args.png)}")
    return 0
