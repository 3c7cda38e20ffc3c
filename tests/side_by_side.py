"""Work that overlaps, for a suite that runs on a 2-core CPU: XLA compiles one program on one core
and releases the GIL while it does, so two compiles in threads, or a compiling subprocess beside
the tests in this process, take both cores where one at a time leaves one idle."""

from __future__ import annotations

import concurrent.futures as cf
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def compile_together(*calls) -> None:
    """Compiles every ``(jitted_function, *args)`` in a thread of its own. ``args`` may hold
    ``jax.ShapeDtypeStruct`` trees (``jax.eval_shape`` of the call that makes them), so a step can
    compile beside the reset whose state it takes. A later call of the jitted function with
    arguments of those shapes and types finds its program compiled."""
    with cf.ThreadPoolExecutor(len(calls)) as pool:
        for job in [pool.submit(lambda c: c[0].lower(*c[1:]).compile(), c) for c in calls]:
            job.result()


def in_threads(*calls) -> list:
    """``[f(*args) for f, *args in calls]``, each call in a thread of its own."""
    with cf.ThreadPoolExecutor(len(calls)) as pool:
        jobs = [pool.submit(c[0], *c[1:]) for c in calls]
        return [j.result() for j in jobs]


class Started:
    """A Python subprocess started now, its output going to files in ``out``; `wait` for it."""

    def __init__(self, args: list[str], out: Path, env: dict | None = None, cwd: Path | None = None):
        self.out = out
        out.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ if env is None else env)
        env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
        with open(out / "stdout", "w") as stdout, open(out / "stderr", "w") as stderr:
            self.proc = subprocess.Popen([sys.executable, *args], cwd=cwd or out, env=env, stdout=stdout,
                                         stderr=stderr, stdin=subprocess.DEVNULL, text=True)

    def wait(self, timeout: float) -> subprocess.CompletedProcess:
        rc = self.proc.wait(timeout=timeout)
        return subprocess.CompletedProcess(self.proc.args, rc, (self.out / "stdout").read_text(),
                                           (self.out / "stderr").read_text())

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def selected(request, *names: str) -> bool:
    """Whether this session runs any test of these names (so a module starts only the
    background work of the tests that were selected)."""
    return any(item.originalname in names or item.name in names for item in request.session.items)
