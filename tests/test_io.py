"""quatpose.io: pose files read in chunks without unpickling, outputs written atomically and streamed."""
from __future__ import annotations

import os
import pickle
import zipfile

import numpy as np
import pytest

from quatpose import io as qio
from quatpose.io import InputError


def _pairs(n=11, seed=0, dtype=np.float64):
    rng = np.random.default_rng(seed)
    q0 = rng.normal(size=(n, 4)).astype(dtype)
    q1 = rng.normal(size=(n, 4)).astype(dtype)
    p0 = rng.normal(size=(n, 3)).astype(dtype)
    p1 = rng.normal(size=(n, 3)).astype(dtype)
    return q0, q1, p0, p1


def _read_all(src, size, dtype=None):
    chunks = list(src.chunks(size, dtype))
    cat = lambda name: np.concatenate([getattr(c, name) for c in chunks]) if chunks else None
    return chunks, cat("r0"), cat("r1"), (cat("p0") if src.has_positions else None), (cat("p1") if src.has_positions else None)


class _Payload:
    """Unpickling this runs code that creates a marker file: proof that a loader executed it."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('executed')",))


# --------------------------------------------------------------------------- reading npz


@pytest.mark.parametrize("save", [np.savez, np.savez_compressed], ids=["stored", "compressed"])
@pytest.mark.parametrize("size", [1, 4, 11, 100])
def test_npz_chunks_reassemble(tmp_path, save, size):
    q0, q1, p0, p1 = _pairs()
    path = tmp_path / "pairs.npz"
    save(path, q0=q0, q1=q1, p0=p0, p1=p1)
    src = qio.open_pairs(path)
    assert (src.kind, src.n, src.has_positions, src.file_dtype) == ("quaternions", 11, True, np.float64)
    chunks, r0, r1, a0, a1 = _read_all(src, size)
    assert [c.start for c in chunks] == list(range(0, 11, size))
    np.testing.assert_array_equal(r0, q0)
    np.testing.assert_array_equal(r1, q1)
    np.testing.assert_array_equal(a0, p0)
    np.testing.assert_array_equal(a1, p1)
    # a second pass gives the same again (the CLI reads once per output array)
    _, r0b, *_ = _read_all(src, size)
    np.testing.assert_array_equal(r0b, q0)


def test_stored_members_are_memory_mapped_compressed_streamed(tmp_path):
    q0, q1, _, _ = _pairs()
    np.savez(tmp_path / "a.npz", q0=q0, q1=q1)
    np.savez_compressed(tmp_path / "b.npz", q0=q0, q1=q1)
    stored = qio._open_npz(str(tmp_path / "a.npz"))
    compressed = qio._open_npz(str(tmp_path / "b.npz"))
    assert all(m.data_offset is not None for m in stored.values())
    assert all(m.data_offset is None for m in compressed.values())
    reader = stored["q0"].rows()
    block = reader.read(5)
    assert isinstance(block, np.memmap) or isinstance(getattr(block, "base", None), np.memmap)
    reader.read(100)
    reader.finish()


@pytest.mark.parametrize("save", [np.savez, np.savez_compressed], ids=["stored", "compressed"])
def test_npz_dtypes_and_layouts(tmp_path, save):
    q0, q1, _, _ = _pairs()
    path = tmp_path / "x.npz"
    save(path, q0=np.asfortranarray(q0.astype(np.float32)), q1=q1.astype(">f4"))
    src = qio.open_pairs(path)
    assert src.file_dtype == np.float32
    _, r0, r1, _, _ = _read_all(src, 3)
    assert r0.dtype == np.float32 and r0.flags.c_contiguous
    np.testing.assert_array_equal(r0, q0.astype(np.float32))
    np.testing.assert_array_equal(r1, q1.astype(np.float32))
    save(path, q0=q0.astype(np.float16), q1=(q1 * 10).astype(np.int32))
    src = qio.open_pairs(path)
    assert src.file_dtype == np.float64  # int32 is not float32: compute in float64
    _, r0, r1, _, _ = _read_all(src, 4, np.float32)
    assert r0.dtype == np.float32
    np.testing.assert_array_equal(r1, (q1 * 10).astype(np.int32).astype(np.float32))


def test_scalar_first_reorders(tmp_path):
    q0, q1, _, _ = _pairs()
    np.savez(tmp_path / "s.npz", q0=q0[:, [3, 0, 1, 2]], q1=q1[:, [3, 0, 1, 2]])
    _, r0, r1, _, _ = _read_all(qio.open_pairs(tmp_path / "s.npz", scalar_first=True), 4)
    np.testing.assert_array_equal(r0, q0)
    np.testing.assert_array_equal(r1, q1)
    np.testing.assert_array_equal(qio.to_scalar_last(qio.to_scalar_first(q0)), q0)


def test_frames_npz(tmp_path):
    import quatpose

    f0 = np.swapaxes(quatpose.to_matrix(quatpose.random(5, seed=1), backend="numpy"), -1, -2)
    f1 = np.swapaxes(quatpose.to_matrix(quatpose.random(5, seed=2), backend="numpy"), -1, -2)
    np.savez(tmp_path / "f.npz", frames0=f0, frames1=f1)
    src = qio.open_pairs(tmp_path / "f.npz")
    assert src.kind == "frames" and not src.has_positions
    _, r0, r1, _, _ = _read_all(src, 2)
    np.testing.assert_array_equal(r0, f0)
    np.testing.assert_array_equal(r1, f1)


def test_empty_batch_is_valid(tmp_path):
    np.savez(tmp_path / "e.npz", q0=np.zeros((0, 4)), q1=np.zeros((0, 4)))
    src = qio.open_pairs(tmp_path / "e.npz")
    assert src.n == 0
    assert list(src.chunks(4)) == []


# --------------------------------------------------------------------------- bad npz files


def _message(exc_info) -> str:
    text = str(exc_info.value)
    assert "\n" not in text
    return text


@pytest.mark.parametrize(
    "arrays, words",
    [
        (dict(q0=np.zeros((3, 4))), "missing key 'q1'"),
        (dict(q0=np.ones((3, 4)), q1=np.ones((3, 4)), p0=np.ones((3, 3))), "missing key 'p1'"),
        (dict(q0=np.ones((3, 4)), q1=np.ones((3, 4)), extra=np.ones(3)), "unexpected array 'extra'"),
        (dict(q0=np.ones((3, 3)), q1=np.ones((3, 4))), "array 'q0' has shape (3, 3), expected (N, 4)"),
        (dict(q0=np.ones((3, 4)), q1=np.ones((2, 4))), "same N"),
        (dict(q0=np.ones(4), q1=np.ones(4)), "expected (N, 4)"),
        (dict(frames0=np.ones((3, 3, 4)), frames1=np.ones((3, 3, 3))), "expected (N, 3, 3)"),
        (dict(q0=np.ones((3, 4)), q1=np.ones((3, 4)), p0=np.ones((3, 2)), p1=np.ones((3, 2))), "expected (N, 3)"),
        (dict(q0=np.ones((3, 4)), q1=np.ones((3, 4)), frames0=np.ones((3, 3, 3)), frames1=np.ones((3, 3, 3))), "not both"),
        (dict(p0=np.ones((3, 3)), p1=np.ones((3, 3))), "missing the rotations"),
        (dict(q0=np.array([["a", "b", "c", "d"]]), q1=np.ones((1, 4))), "expected real numbers"),
        (dict(q0=np.ones((3, 4), complex), q1=np.ones((3, 4))), "expected real numbers"),
    ],
)
def test_bad_keys_and_shapes(tmp_path, arrays, words):
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(InputError) as info:
        qio.open_pairs(tmp_path / "bad.npz")
    assert words in _message(info)


def test_inputerror_is_valueerror_and_one_line():
    assert issubclass(InputError, ValueError)
    assert "\n" not in str(InputError("two\nlines"))


def test_empty_and_missing_and_not_zip(tmp_path):
    (tmp_path / "empty.npz").write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        qio.open_pairs(tmp_path / "empty.npz")
    with pytest.raises(InputError, match="not found"):
        qio.open_pairs(tmp_path / "nope.npz")
    (tmp_path / "text.npz").write_text("hello, world\n")
    with pytest.raises(InputError, match="not a valid .npz"):
        qio.open_pairs(tmp_path / "text.npz")
    np.save(tmp_path / "plain.npy", np.ones((2, 4)))
    os.replace(tmp_path / "plain.npy", tmp_path / "plain.npz")
    with pytest.raises(InputError, match="a .npy file"):
        qio.open_pairs(tmp_path / "plain.npz")
    with pytest.raises(InputError, match="unsupported input format"):
        qio.open_pairs(tmp_path / "x.txt")


@pytest.mark.parametrize("save", [np.savez, np.savez_compressed], ids=["stored", "compressed"])
@pytest.mark.parametrize("cut", [0.5, 0.97])
def test_truncated_npz(tmp_path, save, cut):
    q0, q1, p0, p1 = _pairs(200)
    save(tmp_path / "full.npz", q0=q0, q1=q1, p0=p0, p1=p1)
    data = (tmp_path / "full.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: int(len(data) * cut)])
    with pytest.raises(InputError) as info:
        src = qio.open_pairs(tmp_path / "cut.npz")
        list(src.chunks(16))
    assert "truncated or corrupted" in _message(info)


@pytest.mark.parametrize("save", [np.savez, np.savez_compressed], ids=["stored", "compressed"])
def test_corrupted_numbers_are_detected_by_crc(tmp_path, save):
    q0, q1, p0, p1 = _pairs(200)
    save(tmp_path / "full.npz", q0=q0, q1=q1, p0=p0, p1=p1)
    data = bytearray((tmp_path / "full.npz").read_bytes())
    with zipfile.ZipFile(tmp_path / "full.npz") as zf:
        info = zf.getinfo("q1.npy")
    # a byte well inside q1's data (past the local header and the .npy header)
    data[info.header_offset + 30 + len("q1.npy") + 200 + info.compress_size // 2] ^= 0x5A
    (tmp_path / "bad.npz").write_bytes(bytes(data))
    with pytest.raises(InputError) as info_:
        list(qio.open_pairs(tmp_path / "bad.npz").chunks(16))
    assert "q1" in _message(info_) and "corrupt" in _message(info_)


def test_object_array_refused_and_pickle_never_executed(tmp_path):
    marker = tmp_path / "executed.txt"
    payload = np.empty((2, 4), dtype=object)
    payload[...] = _Payload(marker)
    path = tmp_path / "evil.npz"
    np.savez(path, q0=payload, q1=np.ones((2, 4)))
    np.savez_compressed(tmp_path / "evil_c.npz", q0=payload, q1=np.ones((2, 4)))
    for p in (path, tmp_path / "evil_c.npz"):
        with pytest.raises(InputError) as info:
            src = qio.open_pairs(p)
            list(src.chunks(1))
        assert "pickled" in _message(info)
        assert not marker.exists()
    # the payload is live: a loader that allows pickles does run it
    with np.load(path, allow_pickle=True) as z:
        z["q0"]
    assert marker.exists()


def test_raw_pickle_named_npz_never_executed(tmp_path):
    marker = tmp_path / "executed.txt"
    path = tmp_path / "evil.npz"
    path.write_bytes(pickle.dumps(_Payload(marker)))
    with pytest.raises(InputError, match="not a valid .npz"):
        qio.open_pairs(path)
    assert not marker.exists()


# --------------------------------------------------------------------------- CSV


def _write_csv(path, header, rows):
    with open(path, "w") as f:
        f.write(",".join(header) + "\n")
        for row in rows:
            f.write(",".join(str(x) for x in row) + "\n")


def test_csv_quaternions_any_order_comments_blank_lines(tmp_path):
    q0, q1, p0, p1 = _pairs(7)
    cols = list(qio.CSV_QUATERNION_COLUMNS + qio.CSV_POSITION_COLUMNS)
    data = np.concatenate([q0, q1, p0, p1], axis=1)
    perm = np.random.default_rng(1).permutation(len(cols))
    path = tmp_path / "p.csv"
    with open(path, "w") as f:
        f.write("# " + ",".join(cols[i].upper() for i in perm) + "\n\n")
        for k, row in enumerate(data):
            f.write(", ".join(repr(float(row[i])) for i in perm) + "\n")
            if k == 2:
                f.write("\n")
    src = qio.open_pairs(path)
    assert (src.kind, src.n, src.has_positions) == ("quaternions", 7, True)
    chunks, r0, r1, a0, a1 = _read_all(src, 3)
    np.testing.assert_array_equal(r0, q0)
    np.testing.assert_array_equal(r1, q1)
    np.testing.assert_array_equal(a0, p0)
    np.testing.assert_array_equal(a1, p1)
    # pair 3 is on line 7: header (1), blank (2), pairs 0-2 (3-5), blank (6)
    assert chunks[1].where(0) == "pair 3 (line 7)"


def test_csv_frames(tmp_path):
    import quatpose

    f0 = np.swapaxes(quatpose.to_matrix(quatpose.random(4, seed=1), backend="numpy"), -1, -2)
    f1 = np.swapaxes(quatpose.to_matrix(quatpose.random(4, seed=2), backend="numpy"), -1, -2)
    _write_csv(tmp_path / "f.csv", qio.CSV_FRAME_COLUMNS,
               [[repr(float(x)) for x in np.concatenate([a.reshape(-1), b.reshape(-1)])] for a, b in zip(f0, f1)])
    src = qio.open_pairs(tmp_path / "f.csv")
    assert src.kind == "frames"
    _, r0, r1, _, _ = _read_all(src, 10)
    np.testing.assert_array_equal(r0, f0)  # f0_xy == frames0[i, 0, 1]
    np.testing.assert_array_equal(r1, f1)


@pytest.mark.parametrize(
    "text, words",
    [
        ("", "empty"),
        ("\n\n", "no header"),
        ("1,2,3,4,5,6,7,8\n", "line 1: expected a header"),
        ("q0_x,q0_y,q0_z,q0_w,q1_x,q1_y,q1_z\n", "missing column 'q1_w'"),
        ("q0_x,q0_y,q0_z,q0_w,q1_x,q1_y,q1_z,q1_w,speed\n", "unknown column 'speed'"),
        ("q0_x,q0_y,q0_z,q0_w,q1_x,q1_y,q1_z,q1_w,q1_w\n", "appears twice"),
        ("q0_x,q0_y,q0_z,q0_w,q1_x,q1_y,q1_z,q1_w,p0_x\n", "missing column 'p0_y'"),
        ("q0_x,q0_y,q0_z,q0_w,q1_x,q1_y,q1_z,q1_w\n0,0,0,1,0,0,0,1\n0,0,0,1,0,0,0,1\n\n0,0,zero,1,0,0,0,1\n",
         "line 5, column q0_z: cannot parse 'zero'"),
        ("q0_x,q0_y,q0_z,q0_w,q1_x,q1_y,q1_z,q1_w\n0,0,0,1,0,0,0,1\n0,0,0,1,0,0,0\n", "line 3: expected 8 fields, got 7"),
        ("q0_x,q0_y,q0_z,q0_w,q1_x,q1_y,q1_z,q1_w\n0,0,0,1,0,0,0,1\n0,0,0,1,0,0,0,\n", "line 3, column q1_w: cannot parse ''"),
    ],
)
def test_bad_csv(tmp_path, text, words):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(InputError) as info:
        src = qio.open_pairs(path)
        list(src.chunks(2))
    assert words in _message(info)


def test_csv_binary_garbage(tmp_path):
    path = tmp_path / "bin.csv"
    path.write_bytes(b"\xff\xfe\x00\x81garbage\x00\x00")
    with pytest.raises(InputError):
        list(qio.open_pairs(path).chunks(2))


# The reader parses blocks of text with pyarrow and re-reads a block line by line only to name a bad
# line; these tests shrink the blocks so that a small file spans many of them.

_Q_HEADER = ",".join(qio.CSV_QUATERNION_COLUMNS)


@pytest.fixture(params=[16, 64, 1 << 20], ids=lambda b: f"blocks-{b}B")
def block_bytes(request, monkeypatch):
    monkeypatch.setattr(qio, "_CSV_BLOCK_BYTES", request.param)
    return request.param


@pytest.fixture
def fast_path_only(monkeypatch):
    """Fail if a block is parsed line by line (the slow path meant for bad lines)."""

    def refuse(*args):
        raise AssertionError("a valid file took the line-by-line path")

    monkeypatch.setattr(qio, "_parse_lines", refuse)


def _layout(n_rows, blanks):
    """File lines: a '#' header, then n_rows rows with the given blank lines after some rows; the values
    and the 1-based line number of every row."""
    values = np.random.default_rng(5).normal(size=(n_rows, 8)).round(3)
    lines = ["# " + _Q_HEADER]
    numbers = []
    for i, row in enumerate(values):
        lines.append(",".join(repr(float(x)) for x in row))
        numbers.append(len(lines))
        lines += blanks.get(i, [])
    return lines, values, numbers


@pytest.mark.parametrize("newline", ["\n", "\r\n", "\r"], ids=["LF", "CRLF", "CR"])
@pytest.mark.parametrize("final_newline", [True, False], ids=["final-newline", "no-final-newline"])
def test_csv_blocks_keep_values_and_line_numbers(tmp_path, block_bytes, fast_path_only, newline, final_newline):
    blanks = {0: [""], 4: ["   ", ",,"], 9: [" , ", "\t"], 17: ["", "", ""]}
    lines, values, numbers = _layout(23, blanks)
    text = newline.join(lines) + (newline if final_newline else "")
    (tmp_path / "p.csv").write_bytes(b"\xef\xbb\xbf" + text.encode())  # with a byte-order mark
    src = qio.open_pairs(tmp_path / "p.csv")
    assert src.n == 23
    chunks, r0, r1, _, _ = _read_all(src, 4)
    assert [len(c) for c in chunks] == [4, 4, 4, 4, 4, 3]
    np.testing.assert_array_equal(np.concatenate([r0, r1], axis=1), values)
    assert np.concatenate([c.lines for c in chunks]).tolist() == numbers


def test_csv_padded_numbers_are_not_looked_at_line_by_line(tmp_path, block_bytes, fast_path_only, monkeypatch):
    """Right-aligned fields (``%12.6f``) are numbers to the vectorized blank-line test too."""
    looked_at = []
    is_blank = qio._is_blank
    monkeypatch.setattr(qio, "_is_blank", lambda raw: looked_at.append(raw) or is_blank(raw))
    values = np.random.default_rng(6).normal(size=(12, 8)).round(6)
    rows = [",".join(f"{x:12.6f}" for x in row) for row in values]
    (tmp_path / "p.csv").write_text("\n".join([_Q_HEADER] + rows + ["", "\t  "]) + "\n")
    _, r0, r1, _, _ = _read_all(qio.open_pairs(tmp_path / "p.csv"), 5)
    np.testing.assert_array_equal(np.concatenate([r0, r1], axis=1), values)
    assert set(looked_at) == {_Q_HEADER.encode(), b"\t  "}


def test_csv_line_longer_than_a_block(tmp_path, monkeypatch, fast_path_only):
    monkeypatch.setattr(qio, "_CSV_BLOCK_BYTES", 16)
    row = ",".join(["0.000000000000000000000000000001"] * 3 + ["1"] * 5)
    (tmp_path / "p.csv").write_text(_Q_HEADER + "\n" + row + "\n" + row)
    _, r0, r1, _, _ = _read_all(qio.open_pairs(tmp_path / "p.csv"), 8)
    np.testing.assert_array_equal(r0, [[1e-30, 1e-30, 1e-30, 1.0]] * 2)


_BAD_NUMBER = "0,0,0,1,0,0.6,x,0.8"
_SHORT_ROW = "0,0,0,1,0,0.6,0"


@pytest.mark.parametrize(
    "bad_after, final_newline",
    [(0, True), (1, True), (30, True), (59, False)],
    ids=["first-line", "first-chunk", "later-chunk", "last-line-without-newline"],
)
@pytest.mark.parametrize(
    "bad, words",
    [(_BAD_NUMBER, "column q1_z: cannot parse 'x' as a number"), (_SHORT_ROW, "expected 8 fields, got 7")],
    ids=["number", "fields"],
)
@pytest.mark.parametrize("newline", ["\n", "\r\n"], ids=["LF", "CRLF"])
def test_csv_bad_line_is_named(tmp_path, block_bytes, bad_after, final_newline, bad, words, newline):
    """60 rows after a '#' header and a blank line; blank lines among them; row ``bad_after`` is bad."""
    lines, _, numbers = _layout(60, {3: [""], 20: ["  "], 40: ["", ""]})
    lines.insert(1, "")
    line = numbers[bad_after] + 1  # after the inserted blank line
    lines[line - 1] = bad
    text = newline.join(lines) + (newline if final_newline else "")
    (tmp_path / "bad.csv").write_bytes(text.encode())
    with pytest.raises(InputError) as info:
        list(qio.open_pairs(tmp_path / "bad.csv").chunks(8))
    assert _message(info).startswith(f"bad.csv, line {line}")
    assert words in _message(info)


def test_csv_first_bad_line_of_a_block_is_named(tmp_path):
    """A bad number on line 7 comes before a short row on line 8 (both in one block and one chunk)."""
    rows = ["0,0,0,1,0,0.6,0,0.8"] * 5 + [_BAD_NUMBER, _SHORT_ROW]
    (tmp_path / "bad.csv").write_text("\n".join([_Q_HEADER] + rows) + "\n")
    with pytest.raises(InputError, match="line 7, column q1_z: cannot parse 'x'"):
        list(qio.open_pairs(tmp_path / "bad.csv").chunks(100))


def test_csv_what_python_reads_but_pyarrow_refuses_still_reads(tmp_path):
    """A quoted number after the space that follows a comma: Python's csv module strips the space."""
    (tmp_path / "q.csv").write_text(_Q_HEADER + '\n0, 0, 0, 1, 0, "0.6", 0, 0.8\n0,0,0,1,0,0,0,1\n')
    _, r0, r1, _, _ = _read_all(qio.open_pairs(tmp_path / "q.csv"), 10)
    np.testing.assert_array_equal(r1, [[0, 0.6, 0, 0.8], [0, 0, 0, 1]])


@pytest.mark.parametrize("separator, what", [("\t", "tabs"), (" ", "spaces"), ("  ", "spaces"), (";", "semicolons")])
def test_csv_other_separator_is_named(tmp_path, separator, what):
    header = separator.join(qio.CSV_QUATERNION_COLUMNS)
    row = separator.join("0 0 0 1 0 0.6 0 0.8".split())
    (tmp_path / "sep.csv").write_text("\n" + header + "\n" + row + "\n")
    with pytest.raises(InputError) as info:
        qio.open_pairs(tmp_path / "sep.csv")
    assert _message(info) == f"sep.csv, line 2: columns must be separated by commas, not {what}"
    # a comma header over rows separated otherwise: named at the first such row
    (tmp_path / "rows.csv").write_text(_Q_HEADER + "\n0,0,0,1,0,0.6,0,0.8\n" + row + "\n")
    with pytest.raises(InputError) as info:
        list(qio.open_pairs(tmp_path / "rows.csv").chunks(10))
    assert _message(info) == f"rows.csv, line 3: columns must be separated by commas, not {what}"


# --------------------------------------------------------------------------- keyframes


def test_keyframes(tmp_path):
    import quatpose

    q = quatpose.random((3, 5), seed=3)
    np.savez(tmp_path / "k.npz", times=np.arange(5.0), q=q, p=np.ones((3, 5, 3)))
    src = qio.open_keyframes(tmp_path / "k.npz")
    assert (src.b, src.k, src.shared_times, src.has_positions, src.single) == (3, 5, True, True, False)
    got = list(src.chunks(2))
    assert [g[0] for g in got] == [0, 2]
    np.testing.assert_array_equal(np.concatenate([g[2] for g in got]), q)
    np.savez(tmp_path / "one.npz", times=np.arange(5.0), q=q[0])
    src = qio.open_keyframes(tmp_path / "one.npz")
    assert (src.b, src.single) == (1, True)
    np.savez(tmp_path / "bad.npz", times=np.array([0.0, 1, 1, 2, 3]), q=q)
    with pytest.raises(InputError, match="strictly increasing"):
        qio.open_keyframes(tmp_path / "bad.npz")
    np.savez(tmp_path / "bad2.npz", times=np.arange(4.0), q=q)
    with pytest.raises(InputError, match="'times' has shape"):
        qio.open_keyframes(tmp_path / "bad2.npz")
    np.savez(tmp_path / "bad3.npz", q=q)
    with pytest.raises(InputError, match="missing key 'times'"):
        qio.open_keyframes(tmp_path / "bad3.npz")


def test_keyframe_times_stay_float64_and_refusals_name_index_and_values(tmp_path):
    """TUM-style times survive float32 rotations; a refusal names the index, the values and the trajectory."""
    import quatpose

    times = 1305031040.10 + 0.03 * np.arange(100)
    q = quatpose.random((2, 100), np.float32, seed=3)
    np.savez(tmp_path / "k.npz", times=times, q=q)
    (start, got, rot, _), = qio.open_keyframes(tmp_path / "k.npz").chunks(2, np.float32)
    assert got.dtype == np.float64 and rot.dtype == np.float32
    np.testing.assert_array_equal(got, times)
    dup = np.stack([times, times])
    dup[1, 78] = dup[1, 77]
    np.savez(tmp_path / "keys_dup.npz", times=dup, q=q)
    with pytest.raises(InputError) as info:
        qio.open_keyframes(tmp_path / "keys_dup.npz")
    assert _message(info) == (f"keys_dup.npz: `times` must be strictly increasing per trajectory, but "
                              f"times[1, 78] = {float(dup[1, 77])!r} <= times[1, 77] = {float(dup[1, 77])!r} "
                              f"(trajectory 1).")
    dup[1, 77] = np.nan
    np.savez(tmp_path / "keys_nan.npz", times=dup, q=q)
    with pytest.raises(InputError) as info:
        qio.open_keyframes(tmp_path / "keys_nan.npz")
    assert _message(info) == "keys_nan.npz: `times` is non-finite (NaN or inf) at index 1, 77: nan."


# --------------------------------------------------------------------------- output


def _listing(folder):
    return sorted(os.listdir(folder))


def test_npz_block_writer_roundtrip(tmp_path):
    """Blocks land where they belong in any order: whole rows, slices of one row, (rows, steps) blocks."""
    q = np.random.default_rng(0).normal(size=(10, 5, 4))
    t = np.random.default_rng(1).normal(size=(10, 5))
    out = tmp_path / "out.npz"
    layout = {"t": (np.float64, (10, 5)), "q": (np.float32, (10, 5, 4)), "s": (np.float64, (5,)),
              "empty": (np.float64, (0, 5, 3))}
    with qio.atomic_output(out) as f, qio.NpzBlockWriter(out, layout) as w:
        assert len(_listing(tmp_path)) == 5  # the output's and one temporary .npy per member, hidden
        assert all(name.startswith(".out.npz.") for name in _listing(tmp_path))
        w.write("q", (3, 0), q[3:])
        w.write("q", (1, 2), q[1:2, 2:])
        w.write("q", (0, 0), q[:1])
        w.write("q", (1, 0), q[1:3, :2])
        w.write("q", (2, 2), q[2:3, 2:])
        w.write("t", (0, 0), t[:, :3])
        w.write("t", (0, 3), t[:, 3:])
        w.write("s", (2,), np.arange(2.0, 5.0))
        w.write("s", (0,), np.arange(2.0))
        w.finish(f)
    assert _listing(tmp_path) == ["out.npz"]
    with np.load(out, allow_pickle=False) as z:
        assert z.files == ["t", "q", "s", "empty"]
        np.testing.assert_array_equal(z["t"], t)
        np.testing.assert_array_equal(z["q"], q.astype(np.float32))
        np.testing.assert_array_equal(z["s"], np.arange(5.0))
        assert z["empty"].shape == (0, 5, 3)
    members = qio._open_npz(str(out))  # uncompressed: memory-mappable again, CRCs correct
    reader = members["q"].rows()
    np.testing.assert_array_equal(reader.read(10), q.astype(np.float32))
    reader.finish()


def test_npz_block_writer_refuses_incomplete_or_misplaced_blocks(tmp_path):
    layout = {"q": (np.float64, (4, 4))}
    with pytest.raises(RuntimeError, match="12 elements of 'q' written"):
        with qio.atomic_output(tmp_path / "o.npz") as f, qio.NpzBlockWriter(tmp_path / "o.npz", layout) as w:
            w.write("q", (0,), np.ones((3, 4)))
            w.finish(f)
    assert _listing(tmp_path) == []
    with pytest.raises(RuntimeError, match="does not fit"):
        with qio.atomic_output(tmp_path / "o.npz") as f, qio.NpzBlockWriter(tmp_path / "o.npz", layout) as w:
            w.write("q", (2,), np.ones((3, 4)))
    assert _listing(tmp_path) == []


@pytest.mark.parametrize("when", ["writing", "copying into the archive"])
def test_npz_block_writer_removes_its_files_on_interrupt(tmp_path, monkeypatch, when):
    copies = []

    def interrupted_copy(*args):  # the first member is copied, the second interrupted
        if copies:
            raise KeyboardInterrupt()
        copies.append(args)
        real_copy(*args)

    real_copy = qio.shutil.copyfileobj
    monkeypatch.setattr(qio.shutil, "copyfileobj", interrupted_copy)
    with pytest.raises(KeyboardInterrupt):
        with qio.atomic_output(tmp_path / "o.npz") as f, \
                qio.NpzBlockWriter(tmp_path / "o.npz", {"q": (np.float64, (4, 4)), "p": (np.float64, (4, 3))}) as w:
            w.write("q", (0,), np.ones((4, 4)))
            if when == "writing":
                raise KeyboardInterrupt()
            w.write("p", (0,), np.ones((4, 3)))
            w.finish(f)
    assert _listing(tmp_path) == []


@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt])
def test_atomic_output_removes_temp_on_failure(tmp_path, exc):
    with pytest.raises(exc):
        with qio.atomic_output(tmp_path / "o.npz") as f:
            f.write(b"partial")
            assert len(_listing(tmp_path)) == 1 and _listing(tmp_path)[0].startswith(".o.npz.")
            raise exc()
    assert _listing(tmp_path) == []


def test_atomic_output_force_and_permissions(tmp_path):
    target = tmp_path / "o.csv"
    target.write_text("old")
    with pytest.raises(InputError, match="output exists.*--force"):
        with qio.atomic_output(target):
            pass
    assert target.read_text() == "old"
    old_umask = os.umask(0o022)
    try:
        with qio.atomic_output(target, force=True) as f:
            f.write(b"new")
    finally:
        os.umask(old_umask)
    assert target.read_text() == "new"
    assert (os.stat(target).st_mode & 0o777) == 0o644
    assert _listing(tmp_path) == ["o.csv"]


def test_output_path_checks(tmp_path, monkeypatch):
    with pytest.raises(InputError, match="output folder does not exist"):
        qio.check_output_path(tmp_path / "missing" / "o.npz")
    with pytest.raises(InputError, match="output is a folder"):
        qio.check_output_path(tmp_path)
    (tmp_path / "in.npz").write_bytes(b"x")
    with pytest.raises(InputError, match="is the input file"):
        qio.check_output_path(tmp_path / "in.npz", force=True, inputs=[str(tmp_path / "in.npz")])
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if str(p) == str(tmp_path) else real_access(p, mode))
    with pytest.raises(InputError, match="not writable"):
        qio.check_output_path(tmp_path / "o.npz")


def _written(path):
    """The data rows of a CSV output, as lists of field texts."""
    return [line.split(",") for line in path.read_text().splitlines()[1:]]


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_csv_writer_reads_back_bit_for_bit_with_fewest_digits(tmp_path, dtype):
    special = [0.1, 1 / 3, -0.0, 5e-324, 2.2250738585072014e-308, 1e-30, 1.7976931348623157e308, 123456789.0,
               np.nan, np.inf, -np.inf, 1.0]
    rng = np.random.default_rng(7)
    wide = rng.normal(size=28) * 10.0 ** rng.integers(-30, 30, 28)
    with np.errstate(over="ignore"):
        q = np.concatenate([special, wide]).astype(dtype).reshape(2, 5, 4)
    cols = qio.csv_output_columns(positions=False, matrices=False, scalar_first=False)
    t = np.linspace(0, 1, 5, dtype=dtype) / dtype(3)
    with qio.atomic_output(tmp_path / "o.csv") as f:
        w = qio.CsvPoseWriter(f, cols, dtype)
        w.write(0, t, q[:1])
        w.write(1, t, q[1:])
        w.close()
    rows = _written(tmp_path / "o.csv")
    assert [r[:2] for r in rows] == [[str(i), str(j)] for i in range(2) for j in range(5)]
    # what the reader does: parse as float64, round to the compute dtype
    back = np.array([[float(c) for c in r[3:]] for r in rows]).astype(dtype)
    assert back.tobytes() == q.reshape(10, 4).tobytes()  # bit for bit: -0.0, nan, subnormals included
    assert [float(r[2]) for r in rows[:5]] == t.astype(np.float64).tolist()  # t is written as float64
    # the fewest digits for the dtype (the old fixed 17 / 9 significant digits wrote 0.10000000000000001)
    short = {np.float64: ["0.1", "0.3333333333333333"], np.float32: ["0.1", "0.33333334"]}[dtype]
    assert rows[0][3:5] == short


def test_csv_writer_float64_times_keep_their_digits_in_a_float32_run(tmp_path):
    """Absolute float64 timestamps next to float32 poses: t is written as float64."""
    t = 1305031040.1 + np.arange(4) / 30
    q = np.tile(np.array([0, 0, 0.6, 0.8], np.float32), (1, 4, 1))
    cols = qio.csv_output_columns(positions=False, matrices=False, scalar_first=False)
    with qio.atomic_output(tmp_path / "o.csv") as f:
        w = qio.CsvPoseWriter(f, cols, np.float32)
        w.write(0, t, q)
        w.close()
    rows = _written(tmp_path / "o.csv")
    assert [float(r[2]) for r in rows] == t.tolist()
    assert rows[0][2] == "1305031040.1"
    assert rows[0][5:7] == ["0.6", "0.8"]


def test_csv_bench_script_runs(tmp_path):
    """bench/csv_io.py on a tiny size: it reads back every row and leaves no scratch files."""
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parent.parent / "bench" / "csv_io.py"
    done = subprocess.run([sys.executable, str(script), "--pairs", "300", "--rows", "4800", "--positions",
                           "--repeats", "1", "--dir", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert [line.split(":")[0] for line in lines[1:]] == ["read q+p", "write float64 q+p", "write float32 q+p"]
    assert "300 rows" in lines[1] and "4,800 rows" in lines[2]
    assert os.listdir(tmp_path) == []


def test_csv_writer(tmp_path):
    q = np.arange(2 * 3 * 4, dtype=np.float64).reshape(2, 3, 4) / 7
    p = np.ones((2, 3, 3))
    cols = qio.csv_output_columns(positions=True, matrices=False, scalar_first=True)
    assert cols[:7] == ["pair", "step", "t", "q_w", "q_x", "q_y", "q_z"]
    with qio.atomic_output(tmp_path / "o.csv") as f:
        w = qio.CsvPoseWriter(f, cols, np.float64)
        w.write(5, np.array([0, 0.5, 1]), q, p)
        w.close()
    lines = (tmp_path / "o.csv").read_text().splitlines()
    assert lines[0] == ",".join(cols)
    assert len(lines) == 7
    first = lines[1].split(",")
    assert first[:3] == ["5", "0", "0"]
    assert float(first[4]) == q[0, 0, 1]  # round-trip digits
    back = np.loadtxt(tmp_path / "o.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(back[:, 3:7], q.reshape(6, 4))


def test_csv_writer_steps_from_first_step_and_times_in_float64(tmp_path):
    """A slice of a long trajectory numbers its steps from ``first_step``; float32 poses keep float64 times."""
    t = 1305031040.1 + np.array([0.0, 0.03, 0.06])
    q = np.ones((1, 3, 4), np.float32) / 2
    cols = qio.csv_output_columns(positions=False, matrices=False, scalar_first=False, index="trajectory")
    with qio.atomic_output(tmp_path / "o.csv") as f:
        w = qio.CsvPoseWriter(f, cols, np.float32)
        w.write(4, t, q, first_step=7)
        w.close()
    back = np.loadtxt(tmp_path / "o.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(back[:, :2], [[4, 7], [4, 8], [4, 9]])
    np.testing.assert_array_equal(back[:, 2], t)
