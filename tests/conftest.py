"""What the whole suite shares: one persistent JAX compilation cache for the run, compiled
programs released between test files, and pytest-xdist's worker count where it is asked for.

The suite's time is XLA compilation. It runs in one process by default: on the 2-core machines
measured (BENCHMARKS.md, "The test suite's time") two xdist workers took more CPU time and, on
CI's machine, more wall time than one process whose files already compile two programs at once
in threads (`side_by_side`). ``-n auto`` (pytest-xdist, in the ``dev`` extra) spreads the files
over up to four workers on a machine with more cores; ``--dist loadfile`` keeps a file's tests,
and so its module fixtures, in one worker."""

from __future__ import annotations

import gc
import os
import shutil
import sys
import tempfile

import pytest


def pytest_xdist_auto_num_workers(config):
    # the cores this process may use (Linux); macOS has no affinity call, only the core count
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return min(4, cores)


def pytest_configure(config):
    """The run's compilation cache: the tests' processes (this one, xdist workers,
    ``python -m mmjax.train`` and its resumed sessions, the notebooks' kernels) inherit it, so a
    program that several of them compile, such as a run and its resume, is compiled once. A
    loaded program is the compiled one, byte for byte. Set before JAX starts in any of them; a
    cache the user chose, or the one an xdist worker inherits, is kept. (Processes on several
    virtual CPU devices do without it: test_multidevice.)"""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return
    config._mmjax_jax_cache = tempfile.mkdtemp(prefix="mmjax-tests-jax-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = config._mmjax_jax_cache


def pytest_unconfigure(config):
    cache = getattr(config, "_mmjax_jax_cache", None)
    if cache:
        os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)
        shutil.rmtree(cache, ignore_errors=True)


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
