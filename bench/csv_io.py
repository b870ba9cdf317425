"""Rows per second of the CSV reader and writer that the CLI uses.

    python bench/csv_io.py                          # read 2M pairs, write 16M rows (float64 and float32)
    python bench/csv_io.py --pairs 200000 --rows 1600000 --positions --dir /scratch

Read: a pose-pair file of ``--pairs`` unit-quaternion pairs (``q0_x..q1_w``, with
``--positions`` also ``p0_x..p1_z``), every number written with Python's ``repr``
(shortest round-trip digits, as a Python tool would write them), is opened with
``quatpose.io.open_pairs`` and read in chunks of ``--chunk`` pairs; the time
covers opening (header and line count) and every chunk.  Write: ``--rows``
output lines ``pair,step,t,q_x..q_w[,p_x..p_z]`` (16 steps per pair) go through
``quatpose.io.CsvPoseWriter`` into ``quatpose.io.atomic_output``, from pose
arrays prepared beforehand; the time covers formatting, writing and the rename.

Files go to a scratch folder under ``--dir`` (default: the system's temporary
folder) that is removed at the end.  Each case runs ``--repeats`` times.
Printed: the median, best and worst wall-clock rate, the load average, and the
rate per CPU-second of this process (all its threads together), which the
other processes of a shared machine move much less than the wall clock: with
two idle cores the wall-clock rate is at least the CPU-second rate.
"""
from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
import time

import numpy as np

from quatpose import io as qio

STEPS = 16


def _unit_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def write_pairs_file(path: str, pairs: int, positions: bool, seed: int = 0) -> None:
    """The read benchmark's input, written independently of quatpose's CSV writer."""
    rng = np.random.default_rng(seed)
    columns = list(qio.CSV_QUATERNION_COLUMNS) + (list(qio.CSV_POSITION_COLUMNS) if positions else [])
    block = 100_000
    with open(path, "w") as f:
        f.write(",".join(columns) + "\n")
        for start in range(0, pairs, block):
            k = min(block, pairs - start)
            parts = [_unit_quaternions(rng, k), _unit_quaternions(rng, k)]
            if positions:
                parts.append(rng.normal(size=(k, 6)))
            values = np.concatenate(parts, axis=1)
            line = ",".join(["%r"] * values.shape[1]) + "\n"
            f.write((line * k) % tuple(values.ravel().tolist()))


class _Clock:
    """Wall-clock and CPU seconds (of every thread of this process) of a ``with`` block."""

    def __enter__(self) -> "_Clock":
        self._wall, self._cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc) -> None:
        self.wall = time.perf_counter() - self._wall
        self.cpu = time.process_time() - self._cpu


def time_read(path: str, chunk: int) -> tuple[_Clock, int]:
    with _Clock() as clock:
        src = qio.open_pairs(path)
        rows = sum(len(c) for c in src.chunks(chunk))
    return clock, rows


def time_write(path: str, rows: int, dtype: np.dtype, positions: bool, chunk_pairs: int) -> _Clock:
    rng = np.random.default_rng(1)
    pairs = rows // STEPS
    q = _unit_quaternions(rng, chunk_pairs * STEPS).reshape(chunk_pairs, STEPS, 4).astype(dtype)
    p = rng.normal(size=(chunk_pairs, STEPS, 3)).astype(dtype) if positions else None
    t = np.linspace(0.0, 1.0, STEPS).astype(dtype)
    columns = qio.csv_output_columns(positions=positions, matrices=False, scalar_first=False)
    with _Clock() as clock, qio.atomic_output(path, force=True) as f:
        writer = qio.CsvPoseWriter(f, columns, dtype)
        for first in range(0, pairs, chunk_pairs):
            k = min(chunk_pairs, pairs - first)
            writer.write(first, t, q[:k], *([p[:k]] if positions else []))
        writer.close()
    return clock


def _report(label: str, count: int, clocks: list[_Clock], nbytes: int) -> None:
    rates = sorted(count / c.wall for c in clocks)
    cpu = statistics.median(count / c.cpu for c in clocks)
    print(f"{label}: {count:,} rows, {nbytes / 1e6:,.0f} MB: median {statistics.median(rates) / 1e6:.2f} M rows/s "
          f"(best {rates[-1] / 1e6:.2f}, worst {rates[0] / 1e6:.2f}; {min(c.wall for c in clocks):.2f}-"
          f"{max(c.wall for c in clocks):.2f} s), load average {os.getloadavg()[0]:.1f}; "
          f"{cpu / 1e6:.2f} M rows per CPU-second", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pairs", type=float, default=2e6, help="pairs in the read benchmark's file (default 2e6)")
    ap.add_argument("--rows", type=float, default=16e6, help="lines the write benchmark writes (default 16e6)")
    ap.add_argument("--positions", action="store_true", help="with position columns (read and write)")
    ap.add_argument("--chunk", type=int, default=65536, help="pairs per read chunk (default 65536)")
    ap.add_argument("--write-chunk", type=int, default=65536, help="pairs per writer call (default 65536)")
    ap.add_argument("--dtypes", default="float64,float32", help="output dtypes of the write benchmark")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--dir", default=None, help="where the scratch folder goes (default: the temporary folder)")
    ap.add_argument("--skip-read", action="store_true")
    ap.add_argument("--skip-write", action="store_true")
    args = ap.parse_args(argv)
    pairs, rows = int(args.pairs), int(args.rows)
    scratch = tempfile.mkdtemp(prefix="quatpose-csv-bench-", dir=args.dir)
    print(f"scratch folder {scratch}; load average before {os.getloadavg()[0]:.1f}; {os.cpu_count()} CPUs", flush=True)
    try:
        if not args.skip_read:
            source = os.path.join(scratch, "pairs.csv")
            write_pairs_file(source, pairs, args.positions)
            runs = [time_read(source, args.chunk) for _ in range(args.repeats)]
            assert all(n == pairs for _, n in runs), "the reader lost rows"
            _report(f"read {'q+p' if args.positions else 'q'}", pairs, [c for c, _ in runs], os.path.getsize(source))
            os.unlink(source)
        if not args.skip_write:
            target = os.path.join(scratch, "out.csv")
            for name in args.dtypes.split(","):
                dtype = np.dtype(name)
                clocks = [time_write(target, rows, dtype, args.positions, args.write_chunk) for _ in range(args.repeats)]
                _report(f"write {name} {'q+p' if args.positions else 'q'}", rows // STEPS * STEPS, clocks,
                        os.path.getsize(target))
                os.unlink(target)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
