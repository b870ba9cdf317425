"""The GPU mode of the benchmark harness (``bench --gpu``, what ``bash run.sh gpu`` runs), without a GPU.

A GPU's end-to-end numbers include the host <-> device copies, so the GPU targets
are read on the kernel-only numbers; the results name the GPU they ran on.
"""
from __future__ import annotations

from quatpose import bench


def _record(op, runner, kind, fraction, size=bench.TARGET_SIZE):
    return {"op": op, "runner": runner, "role": "backend", "kind": kind, "size": size, "dtype": "float32",
            "overhead": False, "median_s": 1e-3, "rate": 1e9 * fraction, "fraction": fraction,
            "roofline_rate": 1e9, "roofline_gbps": 1000.0, "roofline_by": "wp.copy (device to device)"}


def _result(mode: str) -> dict:
    records = []
    for b in bench.KERNEL_BACKENDS:
        records += [_record("slerp", b, "e2e", 0.05), _record("slerp", b, "kernel", 0.85),
                    _record("slerp_grid", b, "e2e", 0.02), _record("slerp_grid", b, "kernel", 0.7)]
    return {"mode": mode, "records": records, "config": {"target_size": bench.TARGET_SIZE, "grid_m": 32},
            "backends": {b: {"status": "ok"} for b in bench.KERNEL_BACKENDS}}


def test_gpu_targets_are_read_on_the_kernel_only_numbers():
    rows = {t["what"]: t for t in bench.targets(_result("gpu"))}
    for b in bench.KERNEL_BACKENDS:
        row = rows[f"slerp pairwise, {b} (GPU, kernel-only)"]
        assert row["measured"] == 0.85 and row["pass"]
    grid = rows["slerp grid N×M (M = 32)"]
    assert grid["measured"] == 0.7 and grid["pass"] and grid["kernel_only"] == 0.7
    cpu_grid = {t["what"]: t for t in bench.targets(_result("cpu"))}["slerp grid N×M (M = 32)"]
    assert cpu_grid["measured"] == 0.02 and not cpu_grid["pass"]  # a CPU host's target is end to end


def test_gpu_results_are_named_after_the_gpu():
    result = {"mode": "gpu", "machine": {"cpu": "Intel Xeon", "cores": 16},
              "backends": {"warp": {"device": "Warp 1.20.1, cuda:0 (NVIDIA H100 80GB HBM3, sm_90), fp64"}}}
    assert bench.default_name(result) == "gpu-nvidia-h100-80gb-hbm3"
    assert isinstance(bench.machine_info(gpu=True)["gpus"], list)  # nvidia-smi's lines; none here
    assert "gpus" not in bench.machine_info()
