"""``quatpose resample`` and ``quatpose convert`` on trajectory files (in-process ``main([...])``; one subprocess).

Oracles: SciPy's ``Slerp`` and ``np.interp`` for slerp + linear positions, exact float64 arithmetic for
the clock, and the files' text.
"""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from quatpose import interpolation as ip
from quatpose import io as qio
from quatpose.cli import main


def run(capsys, *args):
    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


def refused(rc, err, folder, keep):
    """Exit 2, one line on stderr, no traceback, nothing but ``keep`` in ``folder``; the line."""
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("quatpose: error: ") and "Traceback" not in err, err
    assert sorted(os.listdir(folder)) == sorted(keep)
    return lines[0]


def tum_file(path, n=120, rate=30.0, t0=1305031102.175304, seed=0):
    """A TUM ground truth: epoch timestamps at ``rate`` Hz (µs digits), a smooth motion, 4-6 digits."""
    rng = np.random.default_rng(seed)
    times = np.round(t0 + np.arange(n) / rate, 6)
    p = np.round(np.cumsum(rng.normal(scale=0.02, size=(n, 3)), axis=0), 4)
    q = np.round(Rotation.from_rotvec(np.cumsum(rng.normal(scale=0.05, size=(n, 3)), axis=0)).as_quat(), 6)
    with open(path, "w") as f:
        f.write("# timestamp tx ty tz qx qy qz qw\n")
        for t, pp, qq in zip(times, p, q):
            f.write(f"{t:.6f} " + " ".join(f"{x:.4f}" for x in pp) + " " + " ".join(f"{x:.6f}" for x in qq) + "\n")
    return qio.read_trajectory(path)


def scipy_reference(times, q, p, s):
    """SciPy's Slerp for the rotations, np.interp per axis for the positions."""
    rot = Slerp(times, Rotation.from_quat(q))(s).as_matrix()
    pos = np.stack([np.interp(s, times, p[:, i]) for i in range(3)], axis=1)
    return rot, pos


def matrices(q):
    return Rotation.from_quat(q).as_matrix()


# --------------------------------------------------------------------------- resample


def test_resample_to_a_rate_matches_scipy_and_the_clock_is_exact(tmp_path, capsys):
    gt = tum_file(tmp_path / "gt.txt")
    rc, out, err = run(capsys, "resample", tmp_path / "gt.txt", "-o", tmp_path / "gt200.txt", "--to", "tum",
                       "--rate", 200, "--backend", "numpy", "--chunk", 100)
    assert rc == 0, err
    assert "wrote" in out and "--rate 200" in out
    got = qio.read_trajectory(tmp_path / "gt200.txt")
    t0 = gt.times[0]
    k = np.arange(len(got.times))
    np.testing.assert_array_equal(got.times, t0 + k / 200.0)  # t0 + k / rate in float64, no accumulated step
    assert got.times[-1] <= gt.times[-1] < t0 + len(k) / 200.0
    rot, pos = scipy_reference(gt.times, gt.q, gt.p, got.times)
    np.testing.assert_allclose(matrices(got.q), rot, atol=1e-12)
    np.testing.assert_allclose(got.p, pos, atol=1e-12)


def test_resample_start_end_and_outside(tmp_path, capsys):
    gt = tum_file(tmp_path / "gt.tum", n=30)
    lo, hi = float(gt.times[0]), float(gt.times[-1])
    args = ["resample", tmp_path / "gt.tum", "-o", tmp_path / "o.tum", "--rate", 100, "--backend", "numpy",
            "--start", lo - 0.5]
    line = refused(*run(capsys, *args)[::2], tmp_path, ["gt.tum"])
    assert f"goes outside gt.tum's times [{lo!r}, {hi!r}] (at {lo - 0.5!r}); use --outside clamp" in line
    rc, _, err = run(capsys, *args, "--outside", "clamp", "--quiet")
    assert rc == 0, err
    held = qio.read_trajectory(tmp_path / "o.tum")
    np.testing.assert_array_equal(held.times[:3], lo - 0.5 + np.arange(3) / 100)
    np.testing.assert_allclose(held.p[:50], np.broadcast_to(gt.p[0], (50, 3)), atol=0)
    rc, _, err = run(capsys, *args, "--outside", "extrapolate", "--force", "--end", hi + 0.25, "--quiet")
    assert rc == 0, err
    ext = qio.read_trajectory(tmp_path / "o.tum")
    ref = ip.Trajectory(gt.times, gt.q, gt.p, outside="extrapolate", backend="numpy")(ext.times)
    np.testing.assert_allclose(ext.p, ref.p[0], atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(ext.q * ref.q[0], axis=1)), 1.0, atol=1e-12)
    assert ext.times[-1] <= hi + 0.25 < ext.times[-1] + 0.01
    line = refused(*run(capsys, "resample", tmp_path / "gt.tum", "-o", tmp_path / "x.tum", "--rate", 100,
                        "--start", hi, "--end", lo)[::2], tmp_path, ["gt.tum", "o.tum"])
    assert "--end" in line and "before the clock's start" in line
    line = refused(*run(capsys, "resample", tmp_path / "gt.tum", "-o", tmp_path / "x.tum", "--times",
                        tmp_path / "gt.tum", "--start", lo)[::2], tmp_path, ["gt.tum", "o.tum"])
    assert "--start and --end go with --rate" in line
    line = refused(*run(capsys, "resample", tmp_path / "gt.tum", "-o", tmp_path / "x.tum", "--rate", 0)[::2],
                   tmp_path, ["gt.tum", "o.tum"])
    assert "expected a positive rate in Hz" in line


def test_resample_to_a_times_file(tmp_path, capsys):
    gt = tum_file(tmp_path / "gt.tum", n=40)
    s = np.sort(np.random.default_rng(3).uniform(gt.times[0], gt.times[-1] + 0.1, 25)).tolist()
    with open(tmp_path / "cam.txt", "w") as f:
        f.write("# camera timestamps\n" + "".join(f"{t!r}\n" for t in s))
    outside = np.array(s) > gt.times[-1]
    first = int(np.argmax(outside))
    line = refused(*run(capsys, "resample", tmp_path / "gt.tum", "-o", tmp_path / "o.csv", "--times",
                        tmp_path / "cam.txt")[::2], tmp_path, ["cam.txt", "gt.tum"])
    assert (f"--times cam.txt: {int(outside.sum())} of 25 times are outside gt.tum's times [{float(gt.times[0])!r}, "
            f"{float(gt.times[-1])!r}], the first {s[first]!r} (time {first + 1}); use --outside clamp") in line
    rc, _, err = run(capsys, "resample", tmp_path / "gt.tum", "-o", tmp_path / "o.csv", "--times", tmp_path / "cam.txt",
                     "--outside", "clamp", "--method", "squad", "--positions", "catmull-rom", "--backend", "numpy")
    assert rc == 0, err
    got = qio.read_trajectory(tmp_path / "o.csv")
    assert got.format == "csv"
    np.testing.assert_array_equal(got.times, s)
    ref = ip.Trajectory(gt.times, gt.q, gt.p, method="squad", positions="catmull-rom", outside="clamp",
                        backend="numpy")(s)
    np.testing.assert_allclose(got.q, ref.q[0], atol=1e-15)
    np.testing.assert_allclose(got.p, ref.p[0], atol=1e-15)


def euroc_file(path, n=60, seed=0):
    rng = np.random.default_rng(seed)
    ns = 1403636579758555392 + np.cumsum(rng.integers(4_990_000, 5_010_000, n)).astype(np.int64)
    p = np.cumsum(rng.normal(scale=0.01, size=(n, 3)), axis=0)
    q = Rotation.from_rotvec(np.cumsum(rng.normal(scale=0.03, size=(n, 3)), axis=0)).as_quat()
    with open(path, "w") as f:
        f.write("#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []\n")
        for i in range(n):
            f.write(",".join([str(ns[i])] + [f"{x:.6f}" for x in (*p[i], q[i, 3], *q[i, :3])]) + "\n")
    return qio.read_trajectory(path)


def test_resample_like_a_euroc_reference_keeps_its_nanoseconds(tmp_path, capsys):
    gt = tum_file(tmp_path / "gt.tum", n=200, rate=100.0, t0=1403636579.0)
    ref = euroc_file(tmp_path / "cam.csv", n=50)
    rc, _, err = run(capsys, "resample", tmp_path / "gt.tum", "-o", tmp_path / "out.csv", "--like", tmp_path / "cam.csv",
                     "--to", "euroc", "--backend", "numpy")
    assert rc == 0, err
    with open(tmp_path / "cam.csv") as a, open(tmp_path / "out.csv") as b:
        assert [x.split(",")[0] for x in a] == [x.split(",")[0] for x in b]  # header and every timestamp, byte for byte
    got = qio.read_trajectory(tmp_path / "out.csv")
    rot, pos = scipy_reference(gt.times, gt.q, gt.p, ref.times)
    np.testing.assert_allclose(matrices(got.q), rot, atol=1e-6)  # the file's 6 decimals
    np.testing.assert_allclose(got.p, pos, atol=1e-6)


def test_resample_a_euroc_input_at_a_rate_gives_whole_nanoseconds(tmp_path, capsys):
    gt = euroc_file(tmp_path / "data.csv", n=40)
    rc, _, err = run(capsys, "resample", tmp_path / "data.csv", "-o", tmp_path / "imu.csv", "--rate", 400,
                     "--backend", "numpy", "--chunk", 16)
    assert rc == 0, err
    got = qio.read_trajectory(tmp_path / "imu.csv")
    assert got.format == "euroc"  # a .csv OUT of a EuRoC IN is EuRoC
    k = np.arange(len(got.times))
    np.testing.assert_array_equal(got.times_ns, gt.times_ns[0] + np.rint(k * 1e9 / 400).astype(np.int64))
    assert got.times_ns[-1] <= gt.times_ns[-1] < got.times_ns[-1] + 2_500_000
    # IN on an exact 200 Hz grid, at 200 Hz: the same nanoseconds, the last one included (counting the clock
    # in float64 seconds dropped it for 27 of these 40 poses)
    lines = open(tmp_path / "data.csv").read().splitlines()[:28]
    grid = 1403636579758555392 + 5_000_000 * np.arange(len(lines) - 1)
    with open(tmp_path / "grid.csv", "w") as f:
        f.write("\n".join([lines[0]] + [f"{t}," + x.split(",", 1)[1] for t, x in zip(grid, lines[1:])]) + "\n")
    rc, _, err = run(capsys, "resample", tmp_path / "grid.csv", "-o", tmp_path / "same.csv", "--rate", 200, "--quiet")
    assert rc == 0, err
    np.testing.assert_array_equal(qio.read_trajectory(tmp_path / "same.csv").times_ns, grid)


def test_resample_to_npz_in_chunks_equals_one_chunk(tmp_path, capsys):
    tum_file(tmp_path / "gt.tum", n=50)
    for name, chunk in (("one.npz", 100000), ("many.npz", 7)):
        rc, _, err = run(capsys, "resample", tmp_path / "gt.tum", "-o", tmp_path / name, "--rate", 90,
                         "--backend", "numpy", "--chunk", chunk, "--quiet")
        assert rc == 0, err
    with np.load(tmp_path / "one.npz") as a, np.load(tmp_path / "many.npz") as b:
        assert sorted(a.files) == ["p", "q", "times"]
        for key in a.files:
            np.testing.assert_array_equal(a[key], b[key])
    src = qio.open_keyframes(str(tmp_path / "many.npz"))  # OUT is a keyframe file of `quatpose trajectory`
    assert src.b == 1 and src.has_positions


def test_resample_a_kitti_input_with_times_and_output_times(tmp_path, capsys):
    gt = tum_file(tmp_path / "gt.tum", n=30, t0=0.0)
    rc, _, err = run(capsys, "convert", tmp_path / "gt.tum", tmp_path / "00.txt", "--to", "kitti", "--out-times",
                     tmp_path / "times.txt")
    assert rc == 0, err
    rc, _, err = run(capsys, "resample", tmp_path / "00.txt", "--kitti-times", tmp_path / "times.txt", "-o",
                     tmp_path / "r.txt", "--to", "kitti", "--out-times", tmp_path / "r_times.txt", "--rate", 50,
                     "--backend", "numpy")
    assert rc == 0, err
    got = qio.read_trajectory(tmp_path / "r.txt", times=tmp_path / "r_times.txt")
    np.testing.assert_array_equal(got.times, np.arange(len(got.times)) / 50.0)
    rot, pos = scipy_reference(gt.times, gt.q, gt.p, got.times)
    np.testing.assert_allclose(matrices(got.q), rot, atol=1e-12)
    np.testing.assert_allclose(got.p, pos, atol=1e-12)
    line = refused(*run(capsys, "resample", tmp_path / "gt.tum", "--kitti-times", tmp_path / "times.txt", "-o",
                        tmp_path / "x.tum", "--rate", 5)[::2], tmp_path, sorted(os.listdir(tmp_path)))
    assert "--kitti-times is for a KITTI IN; gt.tum is not one" in line
    line = refused(*run(capsys, "resample", tmp_path / "gt.tum", "-o", tmp_path / "x.tum", "--like",
                        tmp_path / "00.txt")[::2], tmp_path, sorted(os.listdir(tmp_path)))
    assert "a KITTI file holds no times" in line


def test_resample_method_screw_is_offered_only_where_it_runs(tmp_path, capsys):
    tum_file(tmp_path / "gt.tum", n=10)
    result = run(capsys, "resample", tmp_path / "gt.tum", "-o", tmp_path / "o.tum", "--rate", 50, "--method", "screw",
                 "--backend", "numpy")
    if "screw" in ip.TRAJECTORY_METHODS:
        assert result[0] == 0, result[2]
    else:
        line = refused(*result[::2], tmp_path, ["gt.tum"])
        assert "--method screw is not available yet in this quatpose (it needs quatpose.sclerp); use slerp or squad" \
            in line


def test_resample_refusals_leave_no_output(tmp_path, capsys):
    tum_file(tmp_path / "gt.tum", n=10)
    with open(tmp_path / "o.tum", "w") as f:
        f.write("keep me\n")
    line = refused(*run(capsys, "resample", tmp_path / "gt.tum", "-o", tmp_path / "o.tum", "--rate", 50)[::2],
                   tmp_path, ["gt.tum", "o.tum"])
    assert "output exists" in line and "--force" in line
    assert open(tmp_path / "o.tum").read() == "keep me\n"
    with open(tmp_path / "bad.tum", "w") as f:
        f.write("1 0 0 0 0 0 0 1\n2 0 0 0 0 0 0 1\n1.5 0 0 0 0 0 0 1\n")
    line = refused(*run(capsys, "resample", tmp_path / "bad.tum", "-o", tmp_path / "x.tum", "--rate", 5)[::2],
                   tmp_path, ["bad.tum", "gt.tum", "o.tum"])
    assert "bad.tum, line 3: timestamp 1.5 is not after the one before it, 2.0 (line 2)" in line
    with open(tmp_path / "one.tum", "w") as f:
        f.write("1 0 0 0 0 0 0 1\n")
    line = refused(*run(capsys, "resample", tmp_path / "one.tum", "-o", tmp_path / "x.tum", "--rate", 5)[::2],
                   tmp_path, ["bad.tum", "gt.tum", "o.tum", "one.tum"])
    assert "one.tum has 1 pose(s); resampling needs at least 2" in line
    line = refused(*run(capsys, "resample", tmp_path / "gt.tum", "-o", tmp_path / "x.txt", "--rate", 5)[::2],
                   tmp_path, ["bad.tum", "gt.tum", "o.tum", "one.tum"])
    assert "cannot tell the trajectory format of x.txt from its suffix: pass --to (one of tum, kitti" in line


# --------------------------------------------------------------------------- convert


def test_convert_between_the_formats(tmp_path, capsys):
    gt = tum_file(tmp_path / "gt.txt", n=80)
    chain = [("gt.txt", "a.csv", ["--to", "euroc"]), ("a.csv", "b.npz", []), ("b.npz", "c.csv", []),
             ("c.csv", "d.tum", []), ("d.tum", "e.kitti", ["--out-times", tmp_path / "e_times.txt"])]
    for src, dst, extra in chain:
        rc, out, err = run(capsys, "convert", tmp_path / src, tmp_path / dst, *extra)
        assert rc == 0, err
        assert f"wrote {tmp_path / dst}: 80 poses" in out
    for name in ("a.csv", "b.npz", "c.csv", "d.tum"):
        got = qio.read_trajectory(tmp_path / name)
        np.testing.assert_array_equal(got.times, gt.times)  # via EuRoC's nanoseconds too
        np.testing.assert_array_equal(got.p, gt.p)
        np.testing.assert_array_equal(got.q, gt.q)
    kitti = qio.read_trajectory(tmp_path / "e.kitti", times=tmp_path / "e_times.txt")
    np.testing.assert_array_equal(kitti.times, gt.times)
    np.testing.assert_allclose(matrices(kitti.q), matrices(gt.q), atol=1e-15)
    np.savez(tmp_path / "rot.npz", times=gt.times, q=gt.q)
    line = refused(*run(capsys, "convert", tmp_path / "rot.npz", tmp_path / "rot.tum")[::2], tmp_path,
                   sorted(os.listdir(tmp_path)))
    assert "rot.npz has no positions, which the tum format needs" in line


def test_convert_in_a_subprocess_and_help(tmp_path):
    tum_file(tmp_path / "gt.tum", n=5)
    with open(tmp_path / "bad.tum", "w") as f:
        f.write("1 0 0 0 0 0 0 1\n2 0 0 zero 0 0 0 1\n")
    command = [sys.executable, "-m", "quatpose.cli", "convert"]
    good = subprocess.run(command + [str(tmp_path / "gt.tum"), str(tmp_path / "gt.csv"), "--to", "euroc"],
                          capture_output=True, text=True, cwd=tmp_path)
    assert good.returncode == 0, good.stderr
    assert qio.read_trajectory(tmp_path / "gt.csv").format == "euroc"
    bad = subprocess.run(command + [str(tmp_path / "bad.tum"), str(tmp_path / "bad.csv")], capture_output=True,
                         text=True, cwd=tmp_path)
    assert bad.returncode == 2
    assert bad.stderr == "quatpose: error: bad.tum, line 2, column tz: cannot parse 'zero' as a number\n"
    assert not (tmp_path / "bad.csv").exists()
    for name in ("convert", "resample"):
        shown = subprocess.run([sys.executable, "-m", "quatpose.cli", name, "--help"], capture_output=True, text=True)
        assert shown.returncode == 0 and "examples:" in shown.stdout and "tum" in shown.stdout
