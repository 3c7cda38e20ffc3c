"""Test-session setup: one persistent JAX compilation cache, fresh for every session.

Many tests build the same program again (a run and its resumed copy, the same tiny training in
several tests, the CLI's subprocesses): with the cache, XLA compiles each distinct program once
per session. It lives in a temporary folder, so no session reads another's entries; a cache the
user names in JAX_COMPILATION_CACHE_DIR is used instead. Set before JAX is imported, so the test
process and every subprocess it starts (they inherit the environment) share it.
"""

from __future__ import annotations

import os
import shutil
import tempfile

if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
    _CACHE = tempfile.mkdtemp(prefix="mmjax-test-jax-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE
else:
    _CACHE = None


def pytest_unconfigure(config):
    if _CACHE is not None:
        shutil.rmtree(_CACHE, ignore_errors=True)
