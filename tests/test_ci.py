"""``.ci/run``: the README's test command, then the versions it tested, then that command's exit status."""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_ci_runs_the_readme_command_then_prints_the_versions_it_tested(tmp_path):
    (tmp_path / ".ci").mkdir()
    shutil.copy(ROOT / ".ci" / "run", tmp_path / ".ci" / "run")
    (tmp_path / "run.sh").write_text('echo "run.sh $*"\nexit 3\n')  # stands in for the real set-up and pytest run
    env = os.environ | {"QUATPOSE_VENV": sys.prefix}  # the virtual environment running this test
    proc = subprocess.run(["bash", str(tmp_path / ".ci" / "run")], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 3, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0] == "run.sh test"
    assert "== versions tested ==" in lines
    for package in ("numpy", "scipy", "warp-lang", "drjit", "pyopencl", "hypothesis", "pytest"):
        assert re.search(rf"^{package}==\S+$", proc.stdout, re.M | re.I), f"{package} missing from:\n{proc.stdout}"
