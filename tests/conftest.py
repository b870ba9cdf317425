"""pytest fixtures: the kernel backends × dtypes every conformance test runs on (helpers in support.py).

The hypothesis profiles (:data:`support.HYPOTHESIS_PROFILES`) are registered
and loaded here, once, before any test file is imported; they alone set how
many examples each property test runs and whether the examples are random (a
test's own ``@settings`` set only its deadline and health checks):

* ``ci``: 50 examples from a fixed seed (``derandomize=True``), no example
  database, so every CI run tries the same inputs; the default when ``CI`` is set;
* ``dev``: 50 random examples, failures kept in ``.hypothesis/`` and replayed
  first next time; the default elsewhere;
* ``soak``: ``dev`` with 300 examples, for a long local run.

Pick one with ``QUATPOSE_HYPOTHESIS_PROFILE=soak`` (or ``HYPOTHESIS_PROFILE``,
or pytest's ``--hypothesis-profile=soak``); tests/README.md has the commands.
"""
from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import settings

from support import (ALL_BACKENDS, DTYPES, HYPOTHESIS_PROFILES, KERNEL_BACKENDS, REQUIRE_GPU, TARGETS, backend_or_skip,
                     hypothesis_profile, target_id)

# Loaded here, on import, because test files build their @settings from the profile loaded when they are
# imported; pytest's --hypothesis-profile is applied later (at configure) and so still wins.
for _name, _profile in HYPOTHESIS_PROFILES.items():
    settings.register_profile(_name, _profile)
settings.load_profile(hypothesis_profile(os.environ))


@pytest.fixture(params=[(b, d) for b in TARGETS for d in DTYPES], ids=[target_id(b, d) for b in TARGETS for d in DTYPES])
def target(request) -> tuple[str, np.dtype]:
    """(backend, dtype) for the conformance suite, ids like ``opencl-float32``, ``opencl-gpu-layout-float64``
    or (QUATPOSE_TEST_GPU=1) ``warp-cuda-float32``."""
    name, dtype = request.param
    return backend_or_skip(name, dtype, gpu=REQUIRE_GPU), np.dtype(dtype)


@pytest.fixture(params=KERNEL_BACKENDS)
def kernel_backend(request) -> str:
    return backend_or_skip(request.param)


@pytest.fixture(params=ALL_BACKENDS)
def any_backend(request) -> str:
    return backend_or_skip(request.param)
