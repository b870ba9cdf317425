#!/usr/bin/env python3
"""The quatpose benchmark harness (``bash run.sh bench``; ``quatpose bench`` with another default folder).

A thin script: the harness is ``quatpose.bench`` (method in bench/README.md), the
kernel-only adapters are bench/native.py.  This script is the checkout's own
benchmark, so its results go to the checkout's bench/results/ unless ``--out``
says otherwise (``quatpose bench`` writes into the current folder); result files
that exist are kept unless ``--force``.

    python bench/run_bench.py                  # the default run (~10 min on 2 cores)
    python bench/run_bench.py --tiny --out /tmp/b   # seconds: proves the harness works
    python bench/run_bench.py --ops slerp --dtypes float32 --sizes 1e6,8e6
    python bench/run_bench.py --gpu            # CUDA devices, device-to-device copy roofline
    python bench/run_bench.py --force          # replace this machine's committed results
"""
import sys
from pathlib import Path

from quatpose.bench import main

RESULTS = Path(__file__).resolve().parent / "results"

if __name__ == "__main__":
    sys.exit(main(default_out=RESULTS))
