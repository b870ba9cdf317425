"""The benchmark harness runs: one tiny run writes sane JSON, Markdown and PNG (benchmarks are not timed tests).

The run happens in a subprocess (as ``bash run.sh bench`` would run it), so that
the frameworks' thread pools and the Dr.Jit probe never touch the test process.
"""
from __future__ import annotations

import json
import math
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from quatpose import bench, cli

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "bench" / "run_bench.py"


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--tiny", "--dtypes", "float32", "--out", str(out), "--name", "ci"],
        capture_output=True, text=True, timeout=300, cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    return out, proc


def test_writes_json_markdown_png(tiny_run):
    out, _ = tiny_run
    assert sorted(p.name for p in out.iterdir()) == ["ci.json", "ci.md", "ci.png"]


def _finite_positive(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0


def test_json_is_complete_and_sane(tiny_run):
    out, _ = tiny_run
    result = json.loads((out / "ci.json").read_text())
    assert result["schema"] == bench.SCHEMA
    assert result["machine"]["cores"] >= 1 and result["machine"]["cpu"]
    assert result["versions"]["numpy"] == np.__version__
    assert result["date"] and result["elapsed_s"] > 0 and not result["interrupted"]
    assert "commit" in result["git"]
    assert result["config"]["tiny"] and result["config"]["dtypes"] == ["float32"]
    records = result["records"]
    assert {r["op"] for r in records} == set(bench.OPS)
    for r in records:
        assert r["status"] in ("ok", "skipped", "failed")
        if r["status"] == "ok":
            samples = r["samples_s"]
            assert r["repeats"] >= 1 and len(samples) == r["repeats"], r
            assert all(_finite_positive(x) for x in samples), r
            # the summary fields are those of the samples, the rates those of the median
            assert r["min_s"] == min(samples) and r["max_s"] == max(samples)
            assert r["median_s"] == pytest.approx(float(np.median(samples)), rel=1e-12)
            assert r["elements"] > 0 and r["bytes"] > 0
            assert r["rate"] == pytest.approx(r["elements"] / r["median_s"], rel=1e-9)
            assert r["gbps"] == pytest.approx(r["bytes"] / r["median_s"] / 1e9, rel=1e-9)
            assert r["write_gbps"] == pytest.approx(r["written"] / r["median_s"] / 1e9, rel=1e-9)
        else:
            assert r["reason"], r
    # the NumPy reference always runs: end-to-end and kernel-only, with a roofline at N = 1000
    slerp = [r for r in records if r["op"] == "slerp" and r["runner"] == "numpy" and r["size"] == 1000]
    assert {r["kind"]: r["status"] for r in slerp} == {"e2e": "ok", "kernel": "ok"}
    for r in slerp:
        assert r["bytes"] == 52 * r["elements"]  # STREAM bytes of float32 pairwise slerp
        assert r["roofline_kind"] == "copy" and _finite_positive(r["roofline_gbps"])
        assert _finite_positive(r["fraction"])
    grid = [r for r in records if r["op"] == "slerp_grid" and r["role"] == "backend" and r.get("fraction")]
    assert grid and all(r["roofline_kind"] == "write" for r in grid)
    # per-call overhead at N = 1 and 100, not interleaved
    assert {r["size"] for r in records if r["overhead"]} == set(bench.OVERHEAD_SIZES)
    # every kernel backend that runs here has working kernel-only adapters
    for name, info in result["backends"].items():
        if info["status"] != "ok" or name == "numpy":
            continue
        kernel = [r for r in records if r["runner"] == name and r["kind"] == "kernel" and r["op"] != "interpolate"
                  and r["role"] == "backend"]
        assert kernel and all(r["status"] == "ok" for r in kernel), [r["reason"] for r in kernel if r["status"] != "ok"]
    # the target table is filled in at the run's largest size; the targets are defined at
    # N = 8M, so a tiny run shows the values without a verdict
    targets = {t["what"]: t for t in result["targets"]}
    assert any(w.startswith("slerp pairwise, best backend") for w in targets)
    assert any(w.startswith("every backend against SciPy") for w in targets)
    for t in targets.values():
        assert t["target"] and t["detail"] and t["pass"] is None and t["size"] == 1000, t
        assert t["verdict"] == ("not measured" if t["measured"] is None else "not evaluated at this size"), t
        assert t["measured"] is None or _finite_positive(t["measured"]), t
        assert t["kernel_only"] is None or _finite_positive(t["kernel_only"]), t
    for what in ("slerp pairwise, best backend", "slerp grid N×M (M = 8)"):  # the NumPy reference always runs
        assert targets[what]["measured"] is not None, targets[what]


def test_targets_get_a_verdict_only_at_the_size_they_are_defined_at(tiny_run):
    """The tiny run's records relabelled as N = 8M: the same values now pass or fail (which one is the
    benchmark's finding, not a test's), and the report says so where the tiny run said "not evaluated"."""
    out, proc = tiny_run
    assert "FAIL" not in proc.stderr and "  not evaluated at this size  slerp pairwise, best backend: " in proc.stderr
    result = json.loads((out / "ci.json").read_text())
    at_tiny = {t["what"]: t for t in result["targets"]}
    for r in result["records"]:
        if not r["overhead"]:
            r["size"] = bench.TARGET_SIZE
    result["config"]["target_size"] = bench.TARGET_SIZE
    result["targets"] = bench.targets(result)
    assert [t["what"] for t in result["targets"]] == list(at_tiny)
    for t in result["targets"]:
        assert t["measured"] == at_tiny[t["what"]]["measured"], t
        if t["measured"] is None:
            assert t["verdict"] == "not measured" and t["pass"] is None, t
        else:
            assert t["verdict"] == ("pass" if t["pass"] else "fail") and t["pass"] in (True, False), t
    md = bench.markdown(result)
    assert "not evaluated" not in md and "no verdict" not in md
    assert f"## Targets (N = {bench.TARGET_SIZE:,}, float32, end-to-end (kernel-only alongside))" in md
    for t in result["targets"]:
        cell = f"**{t['verdict']}**" if t["pass"] is not None else t["verdict"]
        assert f"| {cell} | {t['detail']} |" in md, t


def test_rooflines_and_fractions_follow_the_stated_convention(tiny_run):
    """Each measured group (op, size) has a copy or write roofline, and every fraction is of it.

    The convention the JSON states: a fraction is of the best copy of the same byte
    count (pairwise ops) or of the best pure write of the same output bytes (grid
    ops), measured at the same size in the same run.
    """
    out, _ = tiny_run
    result = json.loads((out / "ci.json").read_text())
    records = [r for r in result["records"] if not r["overhead"]]
    groups = {}
    for r in records:
        groups.setdefault((r["op"], r["dtype"], r["size"]), []).append(r)
    assert {op for op, _, _ in groups} == set(bench.OPS)
    fractions = 0
    for (op, _, _), recs in groups.items():
        role = "write" if op in bench.GRID_OPS else "copy"
        roofs = [r for r in recs if r["role"] == role and r["status"] == "ok"]
        assert roofs, f"{op}: no {role} roofline measured"
        best = max(roofs, key=lambda r: r["gbps"])
        for r in recs:
            if r["role"] not in ("backend", "peer") or r["status"] != "ok":
                continue
            assert r["roofline_kind"] == role and r["roofline_by"] == best["runner"], r
            assert r["roofline_gbps"] == pytest.approx(best["gbps"], rel=1e-12)
            moved = r["write_gbps"] if role == "write" else r["gbps"]
            assert _finite_positive(r["fraction"]), r
            assert r["fraction"] == pytest.approx(moved / best["gbps"], rel=1e-9)
            per = r["written"] if role == "write" else r["bytes"]
            assert r["roofline_rate"] == pytest.approx(best["gbps"] * 1e9 * r["elements"] / per, rel=1e-9)
            fractions += 1
    assert fractions > 0


def test_markdown_has_the_tables(tiny_run):
    out, _ = tiny_run
    md = (out / "ci.md").read_text()
    result = json.loads((out / "ci.json").read_text())
    for heading in ("## Targets", "## All ops at N = 1,000, float32", "## Per-call overhead"):
        assert heading in md
    assert "| slerp pairwise, best backend | ≥ 0.8 of roofline |" in md
    assert "STREAM" in md
    lines = md.splitlines()
    assert "## Targets (N = 1,000, float32, end-to-end (kernel-only alongside); the targets are defined at " \
           "N = 8,000,000, so no verdict at this size)" in md
    for t in result["targets"]:  # one row per target, with its verdict
        row = [line for line in lines if line.startswith(f"| {t['what']} | {t['target']} |")]
        assert len(row) == 1, t["what"]
        assert row[0].endswith(f"| {t['verdict']} | {t['detail']} |"), row[0]
    table = lines[lines.index("## All ops at N = 1,000, float32"):]
    for title in {r["title"] for r in result["records"] if r["size"] == 1000}:  # a row per op in the size table
        assert any(line.startswith(f"| {title} |") for line in table), title


def test_png_is_a_picture(tiny_run):
    out, _ = tiny_run
    data = (out / "ci.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", data[16:24])
    assert width >= 800 and height >= 400 and len(data) > 20_000


def test_byte_counts_follow_stream():
    assert bench.byte_counts("slerp", 10, 1, 4) == (10, 520, 160)
    assert bench.byte_counts("multiply", 10, 1, 8) == (10, 960, 320)
    elements, total, written = bench.byte_counts("slerp_grid", 5, 8, 4)
    assert (elements, written, total) == (40, 640, 640 + (5 * 8 + 8) * 4)


def test_results_go_to_the_current_folder_or_out_never_the_checkout(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    parse = cli.build_parser().parse_args
    assert bench.make_config(parse(["bench", "--tiny"])).out == tmp_path
    assert bench.make_config(parse(["bench", "--tiny", "--out", "sub"])).out == Path("sub")
    # the checkout's own script is the one told to write into bench/results
    proc = subprocess.run([sys.executable, str(SCRIPT), "--help"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert str(ROOT / "bench" / "results").replace(" ", "") in "".join(proc.stdout.split())  # argparse wraps at spaces and hyphens


@pytest.mark.parametrize("entry", ["quatpose", "script"])
def test_existing_results_are_kept_without_force(tmp_path, monkeypatch, capsys, entry):
    """Refused before anything is measured, with one line naming the file; nothing else is written."""
    (tmp_path / "ci.md").write_text("precious")
    monkeypatch.setattr(bench, "measure", lambda *a, **k: pytest.fail("measured before refusing"))
    argv = ["--tiny", "--backends", "numpy", "--no-peers", "--out", str(tmp_path), "--name", "ci", "--quiet"]
    rc = cli.main(["bench", *argv]) if entry == "quatpose" else bench.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    prog = "quatpose" if entry == "quatpose" else "run_bench.py"
    assert err[0] == f"{prog}: error: output exists: {tmp_path / 'ci.md'} (use --force to overwrite)"
    assert os.listdir(tmp_path) == ["ci.md"] and (tmp_path / "ci.md").read_text() == "precious"


def test_force_replaces_the_results(tmp_path, capsys):
    for name in ("ci.json", "ci.md"):
        (tmp_path / name).write_text("old")
    rc = cli.main(["bench", "--tiny", "--backends", "numpy", "--no-peers", "--ops", "slerp", "--dtypes", "float32",
                   "--no-plot", "--out", str(tmp_path), "--name", "ci", "--quiet", "--force"])
    assert rc == 0, capsys.readouterr().err
    assert sorted(os.listdir(tmp_path)) == ["ci.json", "ci.md"]  # no temporary file left behind
    assert json.loads((tmp_path / "ci.json").read_text())["name"] == "ci"
    assert (tmp_path / "ci.md").read_text().startswith("# quatpose benchmark: ci")


def test_cli_forwards_to_the_harness():
    args = cli.build_parser().parse_args(["bench", "--tiny", "--ops", "slerp,grid", "--sizes", "1e3,8M"])
    assert args.tiny and args.ops == ["slerp", "slerp_grid"] and args.sizes == [1000, 8_000_000]
    assert callable(args.func)
    assert cli.main(["bench", "--ops", "nonsense"]) == 2
