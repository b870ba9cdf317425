"""The hypothesis profiles (support.py, loaded by conftest.py).

The environment picks one, and under CI every run draws the same examples.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import settings

from support import HYPOTHESIS_PROFILES, hypothesis_profile

TESTS = Path(__file__).resolve().parent


def test_the_environment_picks_the_profile():
    assert hypothesis_profile({}) == "dev"
    assert hypothesis_profile({"CI": "true"}) == "ci"
    assert hypothesis_profile({"CI": "true", "QUATPOSE_HYPOTHESIS_PROFILE": "soak"}) == "soak"
    assert hypothesis_profile({"HYPOTHESIS_PROFILE": "soak"}) == "soak"
    assert hypothesis_profile({"QUATPOSE_HYPOTHESIS_PROFILE": "dev", "HYPOTHESIS_PROFILE": "soak"}) == "dev"
    with pytest.raises(pytest.UsageError, match=r"to be one of 'ci', 'dev', 'soak', got 'long'\.$"):
        hypothesis_profile({"QUATPOSE_HYPOTHESIS_PROFILE": "long"})


def test_this_run_uses_the_chosen_profile(pytestconfig):
    chosen = HYPOTHESIS_PROFILES[pytestconfig.getoption("hypothesis_profile") or hypothesis_profile(os.environ)]
    # (compared by value: pytest's --hypothesis-verbosity loads a renamed copy of the profile)
    assert (settings.default.max_examples, settings.default.derandomize) == (chosen.max_examples, chosen.derandomize)


def test_ci_profile_is_reproducible():
    ci = HYPOTHESIS_PROFILES["ci"]
    assert ci.derandomize and ci.database is None
    assert HYPOTHESIS_PROFILES["soak"].max_examples > HYPOTHESIS_PROFILES["dev"].max_examples


DRAW = """
import hashlib, sys
sys.path.insert(0, sys.argv[1])
import conftest  # loads the profile the environment picks, as a pytest run does
from hypothesis import given, strategies as st

drawn = []

@given(st.lists(st.floats(), max_size=5))
def draw(values):
    drawn.append(repr(values))

draw()
print(len(drawn), hashlib.sha256("\\n".join(drawn).encode()).hexdigest())
"""


def test_two_ci_runs_draw_the_same_examples():
    env = {k: val for k, val in os.environ.items() if "HYPOTHESIS_PROFILE" not in k} | {"CI": "true"}
    runs = [subprocess.run([sys.executable, "-c", DRAW, str(TESTS)], env=env, capture_output=True, text=True,
                           timeout=300) for _ in range(2)]
    for run in runs:
        assert run.returncode == 0, run.stderr
    assert runs[0].stdout == runs[1].stdout
    assert runs[0].stdout.split()[0] == str(HYPOTHESIS_PROFILES["ci"].max_examples)
