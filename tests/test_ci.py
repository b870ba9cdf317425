"""``.ci/run``: the README's test command, then the versions it tested, then that command's exit status."""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_ci_prints_the_versions_then_runs_the_readme_command(tmp_path):
    (tmp_path / ".ci").mkdir()
    shutil.copy(ROOT / ".ci" / "run", tmp_path / ".ci" / "run")
    (tmp_path / "run.sh").write_text('echo "run.sh $*"\n[ "$1" = test ] && exit 3\nexit 0\n')  # stands in for run.sh
    proc = subprocess.run(["bash", str(tmp_path / ".ci" / "run")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 3, proc.stderr
    assert proc.stdout.splitlines() == ["== versions tested ==", "run.sh versions", "run.sh test"]


def test_versions_lists_what_the_tests_run_with():
    env = os.environ | {"QUATPOSE_VENV": sys.prefix}  # the virtual environment running this test
    proc = subprocess.run(["bash", str(ROOT / "run.sh"), "versions"], env=env, capture_output=True, text=True,
                          timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    for package in ("numpy", "scipy", "warp-lang", "drjit", "pyopencl", "hypothesis", "pytest"):
        assert re.search(rf"^{package}==\S+$", proc.stdout, re.M | re.I), f"{package} missing from:\n{proc.stdout}"
