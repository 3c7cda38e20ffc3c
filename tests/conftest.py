"""How the suite shares two or more cores: pytest-xdist's worker count for ``-n auto`` (set in
pyproject's addopts), and compiled programs released between test files.

The suite's time is spent compiling XLA programs, mostly one thread each, so on a 2-core machine
two workers finish well before one (BENCHMARKS.md, "The test suite's time"). ``--dist loadfile``
keeps a file's tests, and so its module fixtures, in one worker. Past four workers the longest
file, not the core count, sets the time, so more would only cost memory."""

from __future__ import annotations

import gc
import os
import sys

import pytest


def pytest_xdist_auto_num_workers(config):
    # the cores this process may use (Linux); macOS has no affinity call, only the core count
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return min(4, cores)


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """A worker runs many files, and JAX keeps every program it compiled: without this the
    workers' memory grows file after file. Files build their own envs and models, so the programs
    compiled again for it are few and small."""
    yield
    jax = sys.modules.get("jax")  # only where the file used JAX
    if jax is not None:
        jax.clear_caches()
    gc.collect()
