"""Trajectory files (quatpose.io.read_trajectory / write_trajectory): TUM, KITTI, EuRoC, .npz, .csv.

Oracles: the files' text written here by hand or with Python's own formatting, Python's ``float`` and
``fractions.Fraction`` for the numbers, NumPy's ``np.loadtxt``, SciPy's ``Rotation`` for the KITTI
rotations.
"""
from __future__ import annotations

import fractions
import os

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import quatpose
from quatpose import _trajectory_formats as tf
from quatpose import io as qio

EUROC_HEADER_17 = ("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], "
                   "v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], "
                   "b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], "
                   "b_a_RS_S_z [m s^-2]")


def synthetic(n=500, seed=0, t0=1305031102.175304, rate=100.0):
    """A realistic trajectory: a smooth walk at ``rate`` Hz from epoch time ``t0``, values rounded as a tool
    prints them (positions to 0.1 mm, quaternions to 4 decimals, times to µs)."""
    rng = np.random.default_rng(seed)
    times = np.round(t0 + np.arange(n) / rate, 6)
    p = np.round(np.cumsum(rng.normal(scale=0.01, size=(n, 3)), axis=0), 4)
    rotvec = np.cumsum(rng.normal(scale=0.02, size=(n, 3)), axis=0)
    q = np.round(Rotation.from_rotvec(rotvec).as_quat(), 4)
    return times, q, p


def write_text(path, text: str) -> str:
    with open(path, "w", newline="") as f:
        f.write(text)
    return str(path)


def tum_text(times, q, p, fmt="%.6f") -> str:
    lines = [f"{fmt % t} {x:.4f} {y:.4f} {z:.4f} {a:.4f} {b:.4f} {c:.4f} {d:.4f}"
             for t, (x, y, z), (a, b, c, d) in zip(times, p, q)]
    return "# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n" + "\n".join(lines) + "\n"


@pytest.fixture
def small_blocks(monkeypatch):
    """Blocks of 256 bytes, so that a few hundred lines cross many block boundaries."""
    monkeypatch.setattr(tf, "BLOCK_BYTES", 256)


# --------------------------------------------------------------------------- the number parser


def random_fields(rng, form: str, count: int) -> list[str]:
    """Numbers as text: "plain" decimals (15 or fewer digits), "exponent" (every field m.mmme±xx, as
    KITTI's %e), or "mixed" (also 17-digit reprs, nan, inf, -0.0, 5., .5, huge and tiny values)."""
    fields = []
    for _ in range(count):
        digits = int(rng.integers(1, {"plain": 16, "exponent": 16, "mixed": 18}[form]))
        mantissa = "".join(rng.choice(list("0123456789"), digits))
        point = int(rng.integers(0, digits + 1))
        text = mantissa[:point] + "." + mantissa[point:] if rng.integers(5) else mantissa
        if form == "exponent":
            exponent = f"{int(rng.integers(0, 7)):0{int(rng.integers(1, 3))}d}"  # |e - k| <= 22
            text += rng.choice(["e", "E"]) + rng.choice(["", "+", "-"]) + exponent
        kind = rng.integers(8) if form == "mixed" else 0
        if kind == 5:
            text = f"{rng.normal() * 10.0 ** rng.integers(-30, 30):.6e}"
        if kind == 6:
            text = repr(float(rng.normal()))
        if kind == 7:
            text = rng.choice(["-0.0", "0.000", "-0", "5.", ".5", "-.25", "+1.5", "1e-300", "12345678901234567",
                               "0.1", "-0.0000", "9007199254740993", "1.7976931348623157e308", "-nan", "inf",
                               "-0.000000e+00"])
        fields.append(("-" if rng.integers(2) and not text.startswith(("-", "+")) else "") + text)
    return fields


@pytest.mark.parametrize("form", ["plain", "exponent", "mixed"])
def test_parsed_numbers_have_the_bits_of_pythons_float(form, small_blocks):
    """Plain decimals and all-exponent lines take the integer fast path, everything else np.loadtxt's
    floats: either way the bits of Python's float (which rounds correctly) for every field."""
    rng = np.random.default_rng(1)
    fields = random_fields(rng, form, 4000)
    rows = [fields[i:i + 4] for i in range(0, len(fields), 4)]
    layout = tf._Layout("x.txt", ("a", "b", "c", "d"), None)
    block = "".join(" ".join(r) + "\n" for r in rows).encode()
    if form != "mixed":
        assert tf._fixed_point(block, 4, None, None) is not None
    values = np.concatenate([tf._parse_block(layout, b, 1)[0] for _, b in tf._blocks(_Bytes(block), 1, None)])
    expected = np.array([[float(x) for x in r] for r in rows])
    assert values.shape == expected.shape
    np.testing.assert_array_equal(values.view(np.int64), expected.view(np.int64))


class _Bytes:
    def __init__(self, data: bytes):
        self.data = data

    def read(self, n: int) -> bytes:
        out, self.data = self.data[:n], self.data[n:]
        return out


def test_fast_path_is_taken_for_plain_decimals_and_refused_otherwise():
    assert tf._fixed_point(b"1.5 -0.25 3\n2 .5 -7.\n", 3, None, None) is not None
    assert tf._fixed_point(b"1.5e5 -2E-3 3e+00\n", 3, None, None) is not None
    for text in (b"1e5 2 3\n", b"nan 2 3\n", b"1.2.3 4 5\n", b"1 2 3 # note\n", b"12345678901234567 1 2\n",
                 b"0.00000000000000000000001 1 2\n", b"1.5 e5 2.0e1\n", b"1e5e5 e5 1e1\n", b"1e99 1e1 1e1\n"):
        assert tf._fixed_point(text, 3 if text.count(b" ") == 2 else 2, None, None) is None, text
    values, integers = tf._fixed_point(b"1403636579758555392,1.5\n", 2, ",", 0)  # an integer column may be big
    assert integers.tolist() == [1403636579758555392] and values[0, 1] == 1.5
    assert tf._fixed_point(b"14036365.5,1.5\n", 2, ",", 0) is None  # a point in the integer column


# --------------------------------------------------------------------------- round trips


def test_tum_round_trip_and_the_file_text(tmp_path, small_blocks):
    times, q, p = synthetic()
    path = write_text(tmp_path / "groundtruth.txt", tum_text(times, q, p))
    got = qio.read_trajectory(path)
    assert got.format == "tum" and got.times_ns is None
    ref = np.loadtxt(path)
    np.testing.assert_array_equal(got.times, ref[:, 0])
    np.testing.assert_array_equal(got.p, ref[:, 1:4])
    np.testing.assert_array_equal(got.q, ref[:, 4:8])  # as in the file, scalar last
    t, qq, pp = got
    assert t.dtype == qq.dtype == pp.dtype == np.float64
    qio.write_trajectory(tmp_path / "out.tum", *got)
    with open(tmp_path / "out.tum") as f:
        lines = f.read().splitlines()
    assert lines[0] == "# timestamp tx ty tz qx qy qz qw"
    assert lines[1].split() == [repr(float(x)) for x in ref[0]]  # shortest round-trip digits
    again = qio.read_trajectory(tmp_path / "out.tum")
    for a, b in zip(got, again):
        np.testing.assert_array_equal(a, b)


def test_tum_comments_blank_lines_whitespace_crlf_and_bom(tmp_path, small_blocks):
    text = ("\ufeff# comment\n\n1.0 1 2 3 0 0 0 1\r\n   \n\t2.5\t4  5 6  0 0 1 0   \r\n# more\n"
            "3.25 -1.5e-3 2E2 0.0 0.5 0.5 0.5 0.5 # trailing note\n4 0 0 0 -0.0 0 0 1")  # no final newline
    got = qio.read_trajectory(write_text(tmp_path / "a.tum", text))
    np.testing.assert_array_equal(got.times, [1.0, 2.5, 3.25, 4.0])
    np.testing.assert_array_equal(got.p, [[1, 2, 3], [4, 5, 6], [-1.5e-3, 200, 0], [0, 0, 0]])
    np.testing.assert_array_equal(got.q[1], [0, 0, 1, 0])
    assert np.signbit(got.q[3, 0])  # -0.0 stays -0.0


def test_kitti_round_trip_with_a_times_file(tmp_path, small_blocks):
    times, q, p = synthetic(300, seed=2)
    r = Rotation.from_quat(q).as_matrix()
    rows = np.concatenate([r, p[:, :, None]], axis=2).reshape(-1, 12)
    path = tmp_path / "00.txt"
    with open(path, "w") as f:
        for row in rows:
            f.write(" ".join(f"{x:e}" for x in row) + "\n")  # KITTI's %e: 7 significant digits
    with open(tmp_path / "times.txt", "w") as f:
        f.write("".join(f"{t - times[0]:e}\n" for t in times))
    got = qio.read_trajectory(path, times=tmp_path / "times.txt")
    assert got.format == "kitti"
    np.testing.assert_array_equal(got.times, [float(f"{t - times[0]:e}") for t in times])
    np.testing.assert_array_equal(got.p, [[float(f"{x:e}") for x in row] for row in p])
    rotation_error = (Rotation.from_quat(got.q) * Rotation.from_quat(q).inv()).magnitude()
    assert rotation_error.max() < 5e-6  # the file's 7 digits
    assert np.all(got.q[:, 3] >= 0)  # from_matrix's w >= 0
    by_index = qio.read_trajectory(path)
    np.testing.assert_array_equal(by_index.times, np.arange(300.0))
    np.testing.assert_array_equal(qio.read_trajectory(path, times=got.times).times, got.times)
    qio.write_trajectory(tmp_path / "out.txt", *got, format="kitti", times_file=tmp_path / "out_times.txt")
    again = qio.read_trajectory(tmp_path / "out.txt", times=tmp_path / "out_times.txt")
    np.testing.assert_array_equal(again.times, got.times)
    np.testing.assert_array_equal(again.p, got.p)
    np.testing.assert_allclose(np.abs(np.sum(again.q * got.q, axis=1)), 1.0, atol=1e-15)
    with open(tmp_path / "out.txt") as f:
        first = [float(x) for x in f.readline().split()]
    np.testing.assert_allclose(np.reshape(first, (3, 4))[:, :3], quatpose.to_matrix(got.q[0]), atol=0)


def test_euroc_keeps_the_nanoseconds_exactly(tmp_path, small_blocks):
    _, q, p = synthetic(400, seed=3)
    rng = np.random.default_rng(3)
    ns = 1403636579758555392 + np.cumsum(rng.integers(4_999_000, 5_001_000, 400)).astype(np.int64)
    extra = rng.normal(size=(400, 9))
    lines = [EUROC_HEADER_17]
    for i in range(400):
        wxyz = [q[i, 3], *q[i, :3]]
        lines.append(",".join([str(ns[i])] + [f"{x:.6f}" for x in [*p[i], *wxyz, *extra[i]]]))
    path = write_text(tmp_path / "data.csv", "\n".join(lines) + "\n")
    got = qio.read_trajectory(path)
    assert got.format == "euroc" and got.times_ns.dtype == np.int64
    np.testing.assert_array_equal(got.times_ns, ns)
    np.testing.assert_array_equal(got.times, [float(fractions.Fraction(int(x), 10**9)) for x in ns])  # correctly rounded
    np.testing.assert_array_equal(got.q, [[float(f"{x:.6f}") for x in row] for row in q])  # back to (x, y, z, w)
    qio.write_trajectory(tmp_path / "out.csv", *got, format="euroc", times_ns=got.times_ns)
    with open(tmp_path / "out.csv") as f:
        out = f.read().splitlines()
    assert out[0] == ",".join(tf.EUROC_HEADER)
    assert [line.split(",")[0] for line in out[1:]] == [line.split(",")[0] for line in lines[1:]]  # byte for byte
    again = qio.read_trajectory(tmp_path / "out.csv")
    np.testing.assert_array_equal(again.times_ns, ns)
    np.testing.assert_array_equal(again.q, got.q)
    # from seconds: the nanoseconds with the most zeros that read back as the same float64
    qio.write_trajectory(tmp_path / "s.csv", np.array([1305031102.175304, 1305031102.180304]), q[:2], p[:2],
                         format="euroc")
    with open(tmp_path / "s.csv") as f:
        assert [line.split(",")[0] for line in f.read().splitlines()[1:]] == ["1305031102175304000",
                                                                             "1305031102180304000"]


def test_npz_and_csv_round_trips_keep_the_dtype(tmp_path, small_blocks):
    times, q, p = synthetic(200, seed=4)
    q32, p32 = q.astype(np.float32), p.astype(np.float32)
    qio.write_trajectory(tmp_path / "k.npz", times, q32, p32)
    with np.load(tmp_path / "k.npz") as z:
        assert sorted(z.files) == ["p", "q", "times"] and z["q"].dtype == np.float32 and z["times"].dtype == np.float64
    got = qio.read_trajectory(tmp_path / "k.npz")
    np.testing.assert_array_equal(got.times, times)
    np.testing.assert_array_equal(got.q, q32)
    assert got.q.dtype == np.float32
    src = qio.open_keyframes(str(tmp_path / "k.npz"))  # the keyframes of `quatpose trajectory`
    assert (src.b, src.k, src.single) == (1, 200, True)
    qio.write_trajectory(tmp_path / "t.csv", times, q32, p32)
    with open(tmp_path / "t.csv") as f:
        header, first = f.readline().strip(), f.readline().strip()
    assert header == "trajectory,step,t,q_x,q_y,q_z,q_w,p_x,p_y,p_z"
    assert first.split(",")[:3] == ["0", "0", repr(float(times[0]))]
    back = qio.read_trajectory(tmp_path / "t.csv")
    assert back.format == "csv"
    np.testing.assert_array_equal(back.times, times)
    np.testing.assert_array_equal(back.q.astype(np.float32), q32)  # 9 digits: float32 exactly
    qio.write_trajectory(tmp_path / "noposition.csv", times, q, None)
    assert qio.read_trajectory(tmp_path / "noposition.csv").p is None
    qio.write_trajectory(tmp_path / "noposition.npz", times, q, None)
    assert qio.read_trajectory(tmp_path / "noposition.npz").p is None


def test_the_trajectory_commands_csv_is_a_trajectory_file(tmp_path, capsys):
    from quatpose.cli import main

    times, q, p = synthetic(20, seed=5, t0=0.0)
    np.savez(tmp_path / "keys.npz", times=times, q=q, p=p)
    assert main(["trajectory", str(tmp_path / "keys.npz"), "-o", str(tmp_path / "path.csv"), "--steps", "7",
                 "--matrices", "--angular-velocity", "--quiet", "--backend", "numpy"]) == 0
    got = qio.read_trajectory(tmp_path / "path.csv")
    np.testing.assert_allclose(got.times, np.linspace(times[0], times[-1], 7), rtol=0, atol=1e-15)
    assert got.q.shape == (7, 4) and got.p.shape == (7, 3)


# --------------------------------------------------------------------------- formats by suffix


def test_format_from_the_suffix_or_the_first_line(tmp_path):
    times, q, p = synthetic(3)
    tum = write_text(tmp_path / "a.txt", tum_text(times, q, p))
    kitti = write_text(tmp_path / "b.txt", "# poses\n1 0 0 0 0 1 0 0 0 0 1 0\n")
    euroc = write_text(tmp_path / "c.csv", EUROC_HEADER_17.replace(", ", ",") + "\n")
    csv = write_text(tmp_path / "d.csv", "t,q_x,q_y,q_z,q_w\n")
    assert [tf.trajectory_format(x) for x in (tum, kitti, euroc, csv)] == ["tum", "kitti", "euroc", "csv"]
    assert tf.trajectory_format("x.npz") == "npz" and tf.trajectory_format("x.TUM") == "tum"
    assert tf.trajectory_format(tmp_path / "anything.dat", "EuRoC") == "euroc"
    with pytest.raises(ValueError, match=r"from its suffix \.txt: pass format='tum' or format='kitti'"):
        qio.write_trajectory(tmp_path / "out.txt", times, q, p)
    with pytest.raises(ValueError, match=r"suffix '\.dat' .*pass format= one of tum, kitti, euroc, npz, csv"):
        qio.read_trajectory(tmp_path / "x.dat")
    with pytest.raises(ValueError, match="Unknown trajectory format 'bag'"):
        qio.read_trajectory(tum, format="bag")
    odd = write_text(tmp_path / "odd.txt", "\n# x\n1 2 3 4 5\n")
    with pytest.raises(qio.InputError, match=r"odd.txt, line 3: 5 fields, so neither TUM .* nor KITTI"):
        qio.read_trajectory(odd)
    with pytest.raises(qio.InputError, match="input file not found"):
        qio.read_trajectory(tmp_path / "missing.txt")
    with pytest.raises(ValueError, match="`times` is for KITTI files"):
        qio.read_trajectory(tum, times=[1, 2, 3])


# --------------------------------------------------------------------------- bad files


@pytest.mark.parametrize("line, message", [
    ("7.0 1 2 3 0 0 0", r"line 5: expected 8 fields \(timestamp tx ty tz qx qy qz qw\), got 7"),
    ("7.0 1 2 3 0 0 0 1 9", r"line 5: expected 8 fields .*, got 9"),
    ("7.0 1 2 x 0 0 0 1", r"line 5, column tz: cannot parse 'x' as a number"),
    ("7.0 1 2 1_000 0 0 0 1", r"line 5, column tz: cannot parse '1_000' as a number"),
    ("7.0 1 nan 3 0 0 0 1", r"line 5: ty is nan; poses need finite numbers"),
    ("7.0 1 2 3 inf 0 0 1", r"line 5: qx is inf"),
    ("7.0 1 2 3 0 0 0 0", r"line 5: the quaternion is zero"),
    ("2.0 1 2 3 0 0 0 1", r"line 5: timestamp 2.0 is not after the one before it, 3.0 \(line 4\); a trajectory's "
                          r"times must increase"),
    ("3.0 1 2 3 0 0 0 1", r"line 5: timestamp 3.0 is not after the one before it, 3.0 \(line 4\)"),
    ("7.0 1 2 3 0 0 0 1 caf\u00e9", r"line 5: not ASCII text"),
])
def test_a_bad_tum_line_is_named(tmp_path, line, message):
    text = "# t x y z qx qy qz qw\n1.0 0 0 0 0 0 0 1\n\n3.0 0 0 0 0 0 0 1\n" + line + "\n8.0 0 0 0 0 0 0 1\n"
    path = write_text(tmp_path / "gt.tum", text)
    with pytest.raises(qio.InputError) as err:
        qio.read_trajectory(path)
    text = str(err.value)
    assert text.startswith("gt.tum, ") and "\n" not in text
    assert __import__("re").search(message, text), text


def test_bad_lines_are_named_in_later_blocks(tmp_path, small_blocks):
    times, q, p = synthetic(300, seed=6)
    text = tum_text(times, q, p).splitlines()
    line = 250  # far beyond the first 256-byte block
    bad = text.copy()
    bad[line - 1] = bad[line - 1].replace(" ", " x", 1)
    with pytest.raises(qio.InputError, match=rf"gt.tum, line {line}, column tx: cannot parse 'x"):
        qio.read_trajectory(write_text(tmp_path / "gt.tum", "\n".join(bad) + "\n"))
    swapped = text.copy()
    swapped[line - 1], swapped[line] = swapped[line], swapped[line - 1]
    t = [float(x.split()[0]) for x in swapped[line - 1:line + 1]]
    with pytest.raises(qio.InputError, match=rf"line {line + 1}: timestamp {t[1]!r} is not after the one before it, "
                                             rf"{t[0]!r} \(line {line}\)"):
        qio.read_trajectory(write_text(tmp_path / "gt.tum", "\n".join(swapped) + "\n"))
    # the first line of a block against the last of the one before: find such a pair and break it there
    blocks = list(tf._blocks(open(write_text(tmp_path / "gt.tum", "\n".join(text) + "\n"), "rb"), 1, None))
    first = blocks[3][0]  # the number of the first line of the fourth block
    broken = text.copy()
    broken[first - 1] = broken[first - 2]
    with pytest.raises(qio.InputError, match=rf"line {first}: timestamp .* \(line {first - 1}\)"):
        qio.read_trajectory(write_text(tmp_path / "gt.tum", "\n".join(broken) + "\n"))


def test_bad_kitti_files(tmp_path):
    good = "1 0 0 0 0 1 0 0 0 0 1 0\n"
    scaled = "1.01 0 0 0 0 1 0 0 0 0 1 0\n"
    mirrored = "-1 0 0 0 0 1 0 0 0 0 1 0\n"
    path = write_text(tmp_path / "00.txt", good + scaled)
    with pytest.raises(qio.InputError, match=r"00.txt, line 2: the rotation R is not orthonormal: max \|R\^T R - I\| = "
                                             r"0.0201 > 1e-05"):
        qio.read_trajectory(path)
    with pytest.raises(qio.InputError, match=r"line 2: the rotation R is a reflection \(det = -1\), not a rotation"):
        qio.read_trajectory(write_text(tmp_path / "00.txt", good + mirrored))
    noisy = "1.000001 0 0 0 0 0.999999 0 0 0 0 1 0\n"  # printing noise: within ORTHONORMAL_TOL
    assert qio.read_trajectory(write_text(tmp_path / "00.txt", good + noisy)).q.shape == (2, 4)
    write_text(tmp_path / "times.txt", "0.0\n0.1\n0.2\n")
    with pytest.raises(qio.InputError, match="00.txt has 2 poses but 3 times were given"):
        qio.read_trajectory(tmp_path / "00.txt", times=tmp_path / "times.txt")
    write_text(tmp_path / "times.txt", "0.0\n")
    with pytest.raises(qio.InputError, match=r"00.txt, line 2: more poses than the 1 times given"):
        qio.read_trajectory(tmp_path / "00.txt", times=tmp_path / "times.txt")
    write_text(tmp_path / "times.txt", "0.0\n# c\n0.0\n")
    with pytest.raises(qio.InputError, match=r"times.txt, line 3: time 0.0 is not after the one before it, 0.0 "
                                             r"\(line 1\)"):
        qio.read_trajectory(tmp_path / "00.txt", times=tmp_path / "times.txt")
    with pytest.raises(ValueError, match=r"`times` must be strictly increasing per trajectory, but times\[1\] = 0.5 <= times\[0\] = 1.0"):
        qio.read_trajectory(tmp_path / "00.txt", times=[1.0, 0.5])


def test_bad_euroc_and_csv_files(tmp_path):
    header = ",".join(tf.EUROC_HEADER)
    with pytest.raises(qio.InputError, match=r"data.csv, line 1: missing column 'q_RS_w'"):
        qio.read_trajectory(write_text(tmp_path / "data.csv", header.replace("q_RS_w", "q_w") + "\n"), format="euroc")
    with pytest.raises(qio.InputError, match=r"data.csv, line 3, column timestamp: expected integer nanoseconds, "
                                             r"got '1403636579.5'"):
        qio.read_trajectory(write_text(tmp_path / "data.csv", header + "\n1,0,0,0,1,0,0,0\n1403636579.5,0,0,0,1,0,0,0\n"))
    with pytest.raises(qio.InputError, match=r"line 3: timestamp 5 is not after the one before it, 7 \(line 2\)"):
        qio.read_trajectory(write_text(tmp_path / "data.csv", header + "\n7,0,0,0,1,0,0,0\n5,0,0,0,1,0,0,0\n"))
    with pytest.raises(qio.InputError, match=r"line 3: timestamp 1403636579758555393 ns is too close to the one "
                                             r"before to differ as float64 seconds"):
        qio.read_trajectory(write_text(tmp_path / "data.csv", header + "\n1403636579758555392,0,0,0,1,0,0,0\n"
                                       "1403636579758555393,0,0,0,1,0,0,0\n"))
    with pytest.raises(qio.InputError, match=r"line 2: expected 8 fields"):
        qio.read_trajectory(write_text(tmp_path / "data.csv", header + "\n7,0,0,,0,1,0,0,0\n"))
    two = "trajectory,step,t,q_x,q_y,q_z,q_w\n0,0,0.0,0,0,0,1\n1,0,0.0,0,0,0,1\n"
    with pytest.raises(qio.InputError, match=r"t.csv, line 3: trajectory 1 after trajectory 0; a trajectory file "
                                             r"holds one trajectory"):
        qio.read_trajectory(write_text(tmp_path / "t.csv", two))
    with pytest.raises(qio.InputError, match=r"t.csv, line 1: unknown column 'speed'"):
        qio.read_trajectory(write_text(tmp_path / "t.csv", "t,q_x,q_y,q_z,q_w,speed\n"))
    with pytest.raises(qio.InputError, match=r"t.csv, line 1: missing column 'p_z' \(positions need p_x, p_y and p_z\)"):
        qio.read_trajectory(write_text(tmp_path / "t.csv", "t,q_x,q_y,q_z,q_w,p_x,p_y\n"))
    np.savez(tmp_path / "two.npz", times=np.arange(3.0), q=quatpose.random((2, 3), seed=1))
    with pytest.raises(qio.InputError, match="two.npz holds 2 trajectories; a trajectory file holds one"):
        qio.read_trajectory(tmp_path / "two.npz")
    q = quatpose.random(3, seed=1)
    q[1] = 0
    np.savez(tmp_path / "zero.npz", times=np.arange(3.0), q=q)
    with pytest.raises(qio.InputError, match=r"array 'q' of zero.npz, row 1: the quaternion is zero"):
        qio.read_trajectory(tmp_path / "zero.npz")


def test_empty_files_give_no_poses(tmp_path):
    got = qio.read_trajectory(write_text(tmp_path / "e.tum", "# nothing yet\n\n"))
    assert got.times.shape == (0,) and got.q.shape == (0, 4) and got.p.shape == (0, 3)
    with pytest.raises(qio.InputError, match="e.csv is empty"):
        qio.read_trajectory(write_text(tmp_path / "e.csv", ""), format="euroc")


# --------------------------------------------------------------------------- writing


def test_write_refuses_bad_arrays_and_keeps_existing_files(tmp_path):
    times, q, p = synthetic(5, seed=7)
    out = tmp_path / "o.tum"
    cases = [
        ((times[::-1], q, p), r"`times` must be strictly increasing per trajectory, but times\[1\] = 1305031102.205304 <= "
                              r"times\[0\] = 1305031102.215304\."),
        ((np.where(np.arange(5) == 2, np.nan, times), q, p), r"`times` is non-finite \(NaN or inf\) at index 2: nan\."),
        ((times, np.zeros((5, 4)), p), r"`q` has zero norm at index 0"),
        ((times, q, np.full((5, 3), np.inf)), r"`p` is non-finite \(NaN or inf\) at index 0"),
        ((times, q[:4], p), r"Expected `q` to have shape \(5, 4\) to match `times`, got \(4, 4\)\."),
        ((times, q, None), r"The tum format needs positions"),
    ]
    for arrays, message in cases:
        with pytest.raises(ValueError, match=message):
            qio.write_trajectory(out, *arrays)
    assert not out.exists()
    with pytest.raises(ValueError, match=r"`times_ns` disagrees with `times` at index 0"):
        qio.write_trajectory(tmp_path / "o.csv", times, q, p, format="euroc", times_ns=np.arange(5) + 10**18)
    with pytest.raises(ValueError, match=r"do not increase at pose 1: 1000000000 ns, then 1000000000 ns"):
        qio.write_trajectory(tmp_path / "o.csv", np.array([1.0, 1.0000000001]), q[:2], p[:2], format="euroc")
    with pytest.raises(ValueError, match="`times_file` is for the kitti format"):
        qio.write_trajectory(out, times, q, p, times_file=tmp_path / "t.txt")
    qio.write_trajectory(out, times, q, p)
    before = out.read_bytes()
    with pytest.raises(qio.InputError, match="output exists"):
        qio.write_trajectory(out, times + 1, q, p)
    assert out.read_bytes() == before
    qio.write_trajectory(out, times + 1, q, p, force=True)
    assert qio.read_trajectory(out).times[0] == times[0] + 1
    assert sorted(os.listdir(tmp_path)) == ["o.tum"]  # no temporary files left
