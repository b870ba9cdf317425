"""Trajectory files: how fast quatpose.io.read_trajectory reads, and a resampling run checked against SciPy.

    python bench/trajectory_io.py                        # read 10^7 lines of TUM, EuRoC and KITTI
    python bench/trajectory_io.py --lines 1000000 --formats tum --baseline
    python bench/trajectory_io.py --resample             # the closing note of issue 13, below

Read: a synthetic file of ``--lines`` poses is written per format (a smooth random walk; TUM with
epoch timestamps to the µs, positions to 0.1 mm and quaternions to 4 decimals as the TUM RGB-D
files; EuRoC with int64 nanoseconds and 6 decimals; KITTI with the 12 numbers in ``%e``, as the
odometry ground truth), then read with ``quatpose.io.read_trajectory`` ``--repeats`` times.  With
``--baseline`` the same file is also read with one ``np.loadtxt`` call (float64, whole file).
Printed per run: the wall-clock seconds, the CPU seconds of this process (all its threads) and the
load average; on a shared machine the CPU seconds move much less than the wall clock, and on an idle
one the wall clock is about the CPU seconds (the reader runs on one thread).

Resample (``--resample``): a TUM, a KITTI (with a times file) and a EuRoC file of
``--resample-poses`` poses at 30 Hz are read, resampled to 200 Hz with ``quatpose resample``
(slerp, linear positions) and read back; the result is compared with SciPy's ``Slerp`` and
``np.interp`` on the poses as read (largest rotation angle between the two, largest position
distance), and the EuRoC output's timestamps with ns0 + round(k * 1e9 / 200).

Files go to a scratch folder under ``--dir`` (default: the system's temporary folder), removed at
the end.
"""
from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time

import numpy as np

from quatpose import io as qio
from quatpose.cli import main as quatpose_main

T0 = 1403636579.758555  # an epoch time like the datasets'


def motion(n: int, rate: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times, q (x, y, z, w), p): a smooth random walk at ``rate`` Hz, built in blocks (bounded memory)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    times = T0 + np.arange(n) / rate
    p = np.cumsum(rng.normal(scale=0.01, size=(n, 3)), axis=0)
    q = np.empty((n, 4))
    start = np.zeros(3)
    for a in range(0, n, 1 << 20):
        b = min(n, a + (1 << 20))
        rotvec = start + np.cumsum(rng.normal(scale=0.01, size=(b - a, 3)), axis=0)
        q[a:b] = Rotation.from_rotvec(rotvec).as_quat()
        start = rotvec[-1]
    return times, q, p


def write_file(path: str, fmt: str, times: np.ndarray, q: np.ndarray, p: np.ndarray) -> None:
    """The dataset's own way of printing, written here independently of quatpose's writers."""
    from scipy.spatial.transform import Rotation

    block = 1 << 18
    with open(path, "w") as f:
        if fmt == "tum":
            f.write("# timestamp tx ty tz qx qy qz qw\n")
            line = "%.6f" + " %.4f" * 7 + "\n"
        elif fmt == "euroc":
            f.write("#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []\n")
            line = "%d" + ",%.6f" * 7 + "\n"
        else:
            line = " ".join(["%e"] * 12) + "\n"
        for a in range(0, len(times), block):
            s = slice(a, a + block)
            if fmt == "tum":
                table = np.column_stack([times[s], p[s], q[s]]).astype(object)
            elif fmt == "euroc":
                table = np.column_stack([times[s], p[s], q[s][:, [3, 0, 1, 2]]]).astype(object)
                table[:, 0] = np.rint(times[s] * 1e9).astype(np.int64).tolist()
            else:
                r = Rotation.from_quat(q[s]).as_matrix()
                table = np.concatenate([r, p[s][:, :, None]], axis=2).reshape(-1, 12).astype(object)
            f.write((line * len(table)) % tuple(table.ravel().tolist()))


def timed(fn) -> tuple[float, float, object]:
    wall, cpu = time.perf_counter(), time.process_time()
    result = fn()
    return time.perf_counter() - wall, time.process_time() - cpu, result


def bench_read(args, folder: str) -> None:
    times, q, p = motion(args.lines, 200.0)
    print(f"{args.lines:,} poses per file; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    for fmt in args.formats:
        path = os.path.join(folder, {"tum": "gt.tum", "euroc": "data.csv", "kitti": "00.txt"}[fmt])
        wall, cpu, _ = timed(lambda: write_file(path, fmt, times, q, p))
        size = os.path.getsize(path)
        print(f"{fmt}: {size / 1e6:,.0f} MB written in {wall:.1f} s")
        for repeat in range(args.repeats):
            wall, cpu, got = timed(lambda: qio.read_trajectory(path))
            assert len(got.times) == args.lines
            print(f"  read_trajectory: wall {wall:6.2f} s  cpu {cpu:6.2f} s  ({args.lines / cpu / 1e6:.2f} M lines "
                  f"per CPU-second)  load {os.getloadavg()[0]:.1f}")
            del got
        if args.baseline:
            delimiter = "," if fmt == "euroc" else None
            wall, cpu, _ = timed(lambda: np.loadtxt(path, delimiter=delimiter, comments="#"))
            print(f"  np.loadtxt:      wall {wall:6.2f} s  cpu {cpu:6.2f} s  ({args.lines / cpu / 1e6:.2f} M lines "
                  f"per CPU-second)  load {os.getloadavg()[0]:.1f}")
        os.unlink(path)


def bench_resample(args, folder: str) -> None:
    from scipy.spatial.transform import Rotation, Slerp

    n = args.resample_poses
    times, q, p = motion(n, 30.0, seed=1)
    files = {"tum": "gt.tum", "kitti": "00.txt", "euroc": "data.csv"}
    for fmt, name in files.items():
        path = os.path.join(folder, name)
        write_file(path, fmt, times, q, p)
        extra = []
        if fmt == "kitti":
            with open(os.path.join(folder, "times.txt"), "w") as f:
                f.write("".join(f"{t - T0:.6f}\n" for t in times))
            extra = ["--kitti-times", os.path.join(folder, "times.txt"), "--to", "kitti", "--out-times",
                     os.path.join(folder, "out_times.txt")]
        out = os.path.join(folder, "out_" + name)
        wall, cpu, rc = timed(lambda: quatpose_main(["resample", path, "-o", out, "--rate", "200", "--quiet",
                                                     "--force", *extra]))
        assert rc == 0
        read = qio.read_trajectory(path, times=os.path.join(folder, "times.txt") if fmt == "kitti" else None)
        got = qio.read_trajectory(out, times=os.path.join(folder, "out_times.txt") if fmt == "kitti" else None)
        rot = Slerp(read.times, Rotation.from_quat(read.q))(got.times)
        angle = (Rotation.from_quat(got.q) * rot.inv()).magnitude().max()
        pos = np.stack([np.interp(got.times, read.times, read.p[:, i]) for i in range(3)], axis=1)
        dist = np.linalg.norm(got.p - pos, axis=1).max()
        clock = ""
        if fmt == "euroc":
            k = np.arange(len(got.times))
            exact = np.array_equal(got.times_ns, read.times_ns[0] + np.rint(k * 1e9 / 200).astype(np.int64))
            clock = f", nanosecond clock exact: {exact}"
        print(f"{fmt}: {n:,} poses at 30 Hz -> {len(got.times):,} at 200 Hz in {wall:.1f} s (cpu {cpu:.1f} s); "
              f"vs SciPy Slerp + np.interp: max angle {angle:.2e} rad, max position {dist:.2e} m{clock}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--lines", type=int, default=10_000_000, help="poses per file (default 10^7)")
    parser.add_argument("--formats", nargs="+", default=["tum", "euroc", "kitti"], choices=["tum", "euroc", "kitti"])
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--baseline", action="store_true", help="also time one np.loadtxt of each file")
    parser.add_argument("--resample", action="store_true", help="the resampling run instead of the read timing")
    parser.add_argument("--resample-poses", type=int, default=300_000)
    parser.add_argument("--dir", default=None, help="folder for the scratch files")
    args = parser.parse_args()
    folder = tempfile.mkdtemp(prefix="quatpose-trajectory-io-", dir=args.dir)
    try:
        (bench_resample if args.resample else bench_read)(args, folder)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
