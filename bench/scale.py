"""The 10⁹-pose job past one process: 31.25M pairs × 32 steps, float32 slerp grid with positions, zarr in and out.

    python bench/scale.py [--pairs N] [--steps M] [--dir DIR] [--workers 1 2] [--skip-cli] [--json OUT]

1. Writes the input pairs (q0, q1, p0, p1; float32) once as a zarr store and
   once as an uncompressed ``.npz``, in blocks (bounded memory).
2. Runs the job with :func:`quatpose.scale.interpolate_store` on a
   ``LocalCluster`` of 1 and of 2 single-threaded worker processes, and the
   same job through the local streaming command line
   (``quatpose interpolate IN.npz -o OUT.npz --steps M``).  Each run is a
   fresh process; it reports the wall time of the job (cluster start-up
   apart), poses/s, the CPU time of all its processes (on a shared machine
   the steadier figure) and the peak RSS of every process (client and
   workers, ``getrusage``).  The output (28 GB at the full size) is deleted after each
   run; a sample of its blocks is first compared with the in-memory API.
3. The overhead of the Dask path against the plain API on one in-memory
   array of 8M: slerp of 8M pairs and the 262,144 × 32 slerp grid, NumPy in
   and out, Dask's threaded scheduler, medians of alternating runs.

Needs about 31 GB free under DIR at the full size (checked first).
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

import quatpose as qp
from quatpose import io as qio
from quatpose import scale, zarr_io
from quatpose.interpolation import interpolate

BLOCK = 1 << 20  # pairs written per input block
GB = 1e9


def make_inputs(folder: str, n: int) -> tuple[str, str]:
    """pairs.zarr and pairs.npz with the same n float32 pairs (unit quaternions, positions)."""
    store, npz = os.path.join(folder, "pairs.zarr"), os.path.join(folder, "pairs.npz")
    shapes = {"q0": (4,), "q1": (4,), "p0": (3,), "p1": (3,)}
    rows = scale.BLOCK_POSES // 32  # the job's blocks at 32 steps

    def block(key: str, start: int) -> np.ndarray:
        count = min(BLOCK, n - start)
        seed = (list(shapes).index(key), start)
        if key.startswith("q"):
            return qp.random((count,), np.float32, seed=seed)
        return np.random.default_rng(seed).normal(scale=10.0, size=(count, 3)).astype(np.float32)

    with zarr_io.output_store(store, force=True) as out:
        for key, tail in shapes.items():
            target = out.array(key, (n,) + tail, (rows,) + tail, np.float32)
            for start in range(0, n, BLOCK):
                target[start:start + BLOCK] = block(key, start)
    members = {key: (np.float32, (n,) + tail) for key, tail in shapes.items()}
    with qio.atomic_output(npz, force=True) as f, qio.NpzBlockWriter(npz, members) as writer:
        for key in shapes:
            for start in range(0, n, BLOCK):
                writer.write(key, (start,), block(key, start))
        writer.finish(f)
    return store, npz


def peak_rss() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def cpu_seconds() -> float:
    """User + system CPU time of this process so far (all its threads: the kernels' too)."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def check_sample(store: str, output: str, steps: int, backend: str) -> None:
    """Three blocks of pairs of the output store against the in-memory API on the same backend."""
    import zarr

    pairs, out = zarr.open_group(store, mode="r"), zarr.open_group(output, mode="r")
    n = pairs["q0"].shape[0]
    for start in (0, n // 2, max(0, n - 1000)):
        sl = slice(start, min(n, start + 1000))
        want = interpolate(*(pairs[k][sl] for k in ("q0", "q1")), steps, p0=pairs["p0"][sl], p1=pairs["p1"][sl],
                           backend=backend)
        if not (np.array_equal(out["q"][sl], want.q) and np.array_equal(out["p"][sl], want.p)):
            raise SystemExit(f"bench/scale.py: the output differs from the in-memory API at pairs {sl}")


def run_dask(store: str, output: str, steps: int, workers: int) -> dict:
    """One job on a fresh LocalCluster of ``workers`` processes; the peak RSS of the client and each worker."""
    started = time.perf_counter()
    with scale.client(f"local:{workers}") as client:
        up = time.perf_counter() - started
        job = scale.interpolate_store(store, output, steps=steps, client=client)
        rss = sorted(client.run(peak_rss).values())
        cpu = sum(client.run(cpu_seconds).values())
        backend = sorted(set(client.run(auto_backend).values()))
    check_sample(store, output, steps, "auto")
    return {"run": f"dask, {workers} worker{'s' if workers > 1 else ''}", "seconds": job.seconds, "startup": up,
            "poses": job.poses, "client_rss": peak_rss(), "worker_rss": rss, "backend": backend,
            "cpu": cpu + cpu_seconds()}


def auto_backend() -> str:
    """What ``backend="auto"`` runs a block of the job on, in this process."""
    from quatpose import _backends

    module, device = _backends.resolve("auto", np.dtype(np.float32), scale.BLOCK_POSES)
    return module.describe(device)


def run_cli(npz: str, output: str, steps: int) -> dict:
    """``quatpose interpolate`` on the .npz as a child process; its wall time and peak RSS."""
    command = [os.path.join(os.path.dirname(sys.executable), "quatpose"), "interpolate", npz, "-o", output,
               "--steps", str(steps), "--force"]
    started = time.perf_counter()
    child = subprocess.Popen(command, stdout=subprocess.PIPE, text=True)
    _, status, usage = os.wait4(child.pid, 0)
    seconds = time.perf_counter() - started
    line = child.stdout.read().strip()
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"bench/scale.py: {' '.join(command)} failed: {line}")
    return {"run": "local streaming CLI (.npz)", "seconds": seconds, "cli_rss": usage.ru_maxrss * 1024,
            "cpu": usage.ru_utime + usage.ru_stime, "summary": line}


def dask_path(blocks: int) -> str:
    return f"Dask, {blocks} block{'s' if blocks > 1 else ''}"


def overhead(repeats: int = 5) -> list[dict]:
    """Plain API vs the Dask path (threads) on one in-memory array: 8M slerp pairs, the 262,144 × 32 grid."""
    import dask.array as da

    q0, q1 = qp.random((8 << 20,), np.float32, seed=0), qp.random((8 << 20,), np.float32, seed=1)
    t = np.linspace(0, 1, 32, dtype=np.float32)
    g0, g1 = q0[: 1 << 18, None], q1[: 1 << 18, None]

    def blocks(a, count):  # the Dask array a user would hold (made once: from_array hashes the data)
        return da.from_array(a, chunks=(len(a) // count,) + a.shape[1:])

    d0, d1, dg = ({c: blocks(a, c) for c in (1, 8)} for a in (q0, q1, g0))
    cases = {
        "slerp, 8M pairs": (lambda: qp.slerp(q0, q1, 0.5),
                            {dask_path(c): (lambda c=c: qp.slerp(d0[c], d1[c], 0.5)) for c in (1, 8)}),
        "slerp grid, 262,144 × 32": (lambda: qp.slerp(g0, g1, t),
                                     {dask_path(c): (lambda c=c: qp.slerp(dg[c], g1, t)) for c in (1, 8)}),
    }
    rows = []
    for name, (plain, lazy) in cases.items():
        plain()
        for label, build in lazy.items():
            build().compute(scheduler="threads")
        times = {"plain": [], **{label: [] for label in lazy}}
        for _ in range(repeats):
            t0 = time.perf_counter()
            plain()
            times["plain"].append(time.perf_counter() - t0)
            for label, build in lazy.items():
                t0 = time.perf_counter()
                build().compute(scheduler="threads")
                times[label].append(time.perf_counter() - t0)
        base = statistics.median(times["plain"])
        for label, values in times.items():
            rows.append({"case": name, "path": label, "ms": 1e3 * statistics.median(values),
                         "ratio": statistics.median(values) / base})
    return rows


def table(runs: list[dict], n: int, steps: int) -> str:
    lines = [f"{n:,} pairs × {steps} steps = {n * steps:,} poses, float32, slerp with positions:", "",
             "| run | wall time (s) | poses/s | CPU time (s), all processes | peak RSS per process |",
             "|---|---:|---:|---:|---|"]
    for r in runs:
        if "worker_rss" in r:
            memory = ", ".join(f"{b / 2**20:,.0f} MiB" for b in r["worker_rss"]) + \
                     f" (workers); client {r['client_rss'] / 2**20:,.0f} MiB"
        else:
            memory = f"{r['cli_rss'] / 2**20:,.0f} MiB"
        cpu = f"{r['cpu']:,.0f}" if "cpu" in r else "–"
        rate = n * steps / r["seconds"] / 1e6
        lines.append(f"| {r['run']} | {r['seconds']:,.1f} | {rate:,.1f} M | {cpu} | {memory} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pairs", type=int, default=31_250_000)
    parser.add_argument("--steps", type=int, default=32)
    parser.add_argument("--dir", default=None, help="where the stores go (default: a new folder in /tmp)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--skip-cli", action="store_true")
    parser.add_argument("--skip-overhead", action="store_true")
    parser.add_argument("--json", default=None, help="write the figures there")
    parser.add_argument("--run", nargs=3, metavar=("WORKERS", "STORE", "OUTPUT"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.run:  # one Dask run in this fresh process
        print(json.dumps(run_dask(args.run[1], args.run[2], args.steps, int(args.run[0]))))
        return 0
    folder = tempfile.mkdtemp(prefix="quatpose-scale-", dir=args.dir or "/tmp")
    n, m = args.pairs, args.steps
    need = n * 14 * 4 * 2 + n * m * 7 * 4 + 5 * GB
    free = shutil.disk_usage(folder).free
    if free < need:
        shutil.rmtree(folder)
        raise SystemExit(f"bench/scale.py: {free / GB:.0f} GB free in {folder}, the job needs {need / GB:.0f} GB")
    runs = []
    try:
        t0 = time.perf_counter()
        store, npz = make_inputs(folder, n)
        print(f"inputs written in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
        for workers in args.workers:
            output = os.path.join(folder, "out.zarr")
            child = subprocess.run([sys.executable, __file__, "--steps", str(m), "--run", str(workers), store, output],
                                   capture_output=True, text=True)
            if child.returncode:
                raise SystemExit(f"bench/scale.py: the {workers}-worker run failed:\n{child.stderr[-3000:]}")
            runs.append(json.loads(child.stdout.strip().splitlines()[-1]))
            shutil.rmtree(output)
            print(runs[-1], file=sys.stderr)
        if not args.skip_cli:
            output = os.path.join(folder, "out.npz")
            runs.append(run_cli(npz, output, m))
            os.unlink(output)
            print(runs[-1], file=sys.stderr)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    figures = {"pairs": n, "steps": m, "backends": qp.backends(), "runs": runs}
    print(table(runs, n, m))
    if not args.skip_overhead:
        figures["overhead"] = overhead()
        print("\n| op | path | median (ms) | ÷ plain |\n|---|---|---:|---:|")
        for row in figures["overhead"]:
            print(f"| {row['case']} | {row['path']} | {row['ms']:,.1f} | {row['ratio']:.2f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(figures, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
