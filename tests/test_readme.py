"""Every ```python block of README.md runs as written, each on its own in a fresh namespace.

A block that names a backend (``backend="opencl"``) needs it: skipped where it
cannot run, failed under CI, like every other test (support.py).  Tracebacks
point at the README's own line numbers.
"""
from __future__ import annotations

import re
from collections import Counter
from pathlib import Path

import pytest

from support import backend_or_skip

README = Path(__file__).resolve().parent.parent / "README.md"


def _blocks() -> list:
    """One pytest param per block: (its code, its first line in README.md), id from its section's heading."""
    params, seen = [], Counter()
    section, fence, first, body = "top", None, 0, []
    for number, line in enumerate(README.read_text(encoding="utf-8").splitlines(), 1):
        if fence is None and line.startswith("```"):
            fence, first, body = line[3:].strip(), number + 1, []
        elif fence is None and line.startswith("#"):
            section = re.sub(r"[^a-z0-9]+", "-", line.lstrip("#").lower()).strip("-")
        elif fence is not None and line.startswith("```"):
            if fence == "python":
                seen[section] += 1
                block_id = section if seen[section] == 1 else f"{section}-{seen[section]}"
                params.append(pytest.param("\n".join(body) + "\n", first, id=block_id))
            fence = None
        elif fence is not None:
            body.append(line)
    return params


BLOCKS = _blocks()


def test_every_python_block_is_found():
    assert len(BLOCKS) == README.read_text(encoding="utf-8").count("```python") > 0


@pytest.mark.parametrize(("code", "line"), BLOCKS)
def test_readme_block_runs(code, line):
    for backend in sorted(set(re.findall(r"""backend=["']([^"']+)["']""", code))):
        backend_or_skip(backend)
    # padded with blank lines so that a traceback's line numbers are README.md's
    exec(compile("\n" * (line - 1) + code, str(README), "exec"), {"__name__": "__readme__"})
