"""The host loop of training: dispatch the compiled iteration, write its metrics while the next
one runs, save checkpoints; everything else of an iteration happens on device.

`train(run, out_dir)` is the whole loop; `Recorder` holds the files a session writes
(metrics.csv and TensorBoard through `mmjax.metrics`, checkpoints through
`mmjax.checkpoint`, summary.json, the progress bar). Process 0 of a multi-host run writes; the
others compute in step and write nothing.
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np
from jax.experimental import multihost_utils
from tqdm import tqdm

from mmjax.checkpoint import Checkpointer
from mmjax.files import write_json
from mmjax.finetune import init_from_checkpoint
from mmjax.metrics import MetricsLogger, flatten_metrics, plot_curve
from mmjax.run import EVAL_COLUMNS, Run, periodic_eval, programs

# Why the loop stops after an iteration, agreed by every process (`agree`).
_GO_ON, _END, _TIME_LIMIT, _CTRL_C = 0, 1, 2, 3


def train(run: Run, out_dir: Path, *, resume: bool = False, stop_after: int = 0, time_limit_min: float = 0.0,
          out=print, t_start: float | None = None) -> dict:
    """Train `run` (or continue it from its last checkpoint) in `out_dir` until its last
    iteration, `stop_after` iterations, `time_limit_min` minutes after `t_start` (the
    session's start; default now) or a first Ctrl-C, each stop with a checkpoint. Returns this
    session's summary (also appended to OUT/summary.json; ``interrupted``: stopped by Ctrl-C)."""
    cfg, total = run.cfg, run.cfg.ppo.num_iterations
    end = total if stop_after <= 0 else min(stop_after, total)
    # from the session's start: on a machine lent for M minutes, setup and compile count too
    deadline = (t_start or time.time()) + 60 * time_limit_min if time_limit_min > 0 else math.inf
    progs = programs(run)
    rec = Recorder(run, out_dir, main=jax.process_index() == 0)
    carry, start = rec.first_carry(progs, resume, out)
    if start >= end:
        rec.close()
        out(f"nothing to do: {start} of {total} iterations already done")
        return {"iterations": [start, start], "finished": start >= total}
    evaluate, every = periodic_eval(run), cfg.train.eval_every
    t0 = time.time()
    # The periodic evaluation compiles in a thread beside the iteration: XLA releases the GIL
    # while it compiles, so the two compiles share the host's cores instead of queueing.
    eval_job = None if evaluate is None else _in_background(
        lambda: jax.jit(evaluate).lower(carry.train.params, carry.obs_stats).compile())
    step = progs.compile(carry)
    rec.compile_s = time.time() - t0
    out(f"compiled one training iteration in {rec.compile_s:.1f} s")
    if eval_job is not None:
        evaluate, eval_s = eval_job()
        out(f"compiled the periodic evaluation (every {every} iterations, {cfg.train.eval_trials} episode(s) "
            f"per robot) in {eval_s:.1f} s, beside it; both ready {time.time() - t0:.1f} s after the start")
    rec.start_session(start, total, resume)

    # pending: (iteration, metrics, its carry if it is to be checkpointed), written while the next
    # iteration runs. On a GPU the dispatch itself can wait (the rollout's while loops read their
    # conditions on the host), so every row, checkpointed or not, is written at the same point of
    # the next iteration, and each row's time is one iteration's. (A process killed in that
    # dispatch loses the pending checkpoint too: the previous one is at most checkpoint_every older.)
    pending, done, why = None, start, _GO_ON
    with _stop_on_interrupt() as interrupted:
        try:
            for it in range(start, end):
                carry, metrics = step(carry)  # dispatched asynchronously
                if pending is not None:
                    _flush(rec, *pending)
                # after that write: the evaluation's dispatch waits too, so its time stays on its own row
                if evaluate is not None and (it + 1) % every == 0:
                    metrics = dict(metrics, **evaluate(carry.train.params, carry.obs_stats))
                done = it + 1
                why = agree(_END if done == end else _TIME_LIMIT if time.time() > deadline
                            else _CTRL_C if interrupted.is_set() else _GO_ON)
                stop = why != _GO_ON
                pending = (done, metrics, carry if stop or done % cfg.train.checkpoint_every == 0 else None)
                if stop:
                    break
            if pending is not None:
                _flush(rec, *pending)
        finally:
            rec.close()
    if why == _CTRL_C:
        out(f"interrupted (Ctrl-C): checkpoint of iteration {done} saved; continue with "
            f"`python -m mmjax.train --resume {out_dir}`")
    return rec.finish(start, done, total, out, interrupted=why == _CTRL_C)


@contextlib.contextmanager
def _stop_on_interrupt():
    """An event set by the first Ctrl-C (SIGINT), on which the loop stops as at a time limit:
    the iteration running finishes, is written and checkpointed. A second Ctrl-C interrupts at
    once. Off the main thread (where Python cannot take signals), or where SIGINT is ignored (a
    job started in the background by a script), the event is never set."""
    event = threading.Event()
    previous = signal.getsignal(signal.SIGINT) if threading.current_thread() is threading.main_thread() else None
    if previous is None or previous is signal.SIG_IGN:  # off the main thread, not set from Python, or ignored
        yield event
        return

    def first(signum, frame):
        event.set()
        signal.signal(signal.SIGINT, previous)

    signal.signal(signal.SIGINT, first)
    try:
        yield event
    finally:
        signal.signal(signal.SIGINT, previous)


def _flush(rec: Recorder, done: int, metrics, carry) -> None:
    rec.write(done, metrics)
    if carry is not None:
        rec.checkpoint(done, carry)


def _in_background(make: Callable[[], Any]) -> Callable[[], tuple[Any, float]]:
    """Starts ``make()`` in a daemon thread (an interrupted run exits without waiting for it) and
    returns the function that waits for it: () -> (its result, its seconds); its error is raised
    there."""
    box: dict = {}

    def work():
        t0 = time.time()
        try:
            box["result"] = make()
        except BaseException as e:  # noqa: BLE001 (raised again in the waiting thread)
            box["error"] = e
        box["seconds"] = time.time() - t0

    thread = threading.Thread(target=work, daemon=True)
    thread.start()

    def wait():
        thread.join()
        if "error" in box:
            raise box["error"]
        return box["result"], box["seconds"]

    return wait


class Recorder:
    """A session's files: checkpoints, metrics rows, the progress bar, summary.json."""

    def __init__(self, run: Run, out_dir: Path, main: bool):
        self.run, self.out_dir, self.main = run, Path(out_dir), main
        self.batch = run.cfg.ppo.batch_size
        self.checkpointer = Checkpointer(self.out_dir / "checkpoints", keep=run.cfg.train.keep_checkpoints)
        self.logger = self.bar = None
        self.rates: list[float] = []
        self.last_row: dict = {}
        self.time_before = 0.0
        self.compile_s = math.nan

    def first_carry(self, progs, resume: bool, out):
        """(carry, iterations done): the last complete checkpoint on resume, else a fresh
        carry (started from another run's weights with --init-from)."""
        cfg = self.run.cfg
        carry = progs.first(cfg.seed)
        latest = self.checkpointer.latest_step() if resume else None
        if latest is not None:
            carry, meta = self.checkpointer.restore(carry)
            carry = progs.place(carry)
            start, self.time_before = int(meta["iteration"]), float(meta.get("time_s", 0.0))
            if int(carry.train.iteration) != start:
                raise RuntimeError(f"checkpoint {latest}: iteration {int(carry.train.iteration)} != {start}")
            out(f"resumed from checkpoint {latest} ({start} iterations done)")
            return carry, start
        if resume:
            out("no complete checkpoint yet: starting from the beginning")
        if cfg.finetune.init_from:
            carry, report = init_from_checkpoint(cfg, carry, progs.optimizer)
            carry = progs.place(carry)
            for line in report.lines():
                out(line)
            if self.main:
                write_json(self.out_dir / "finetune.json", report.to_dict())
        return carry, 0

    def start_session(self, start: int, total: int, resume: bool) -> None:
        train_cfg = self.run.cfg.train
        if self.main:
            self.logger = MetricsLogger(self.out_dir, tensorboard=train_cfg.tensorboard,
                                        purge_step=start + 1 if resume else None)
            self.logger.truncate_after(start)
        self.bar = tqdm(total=total, initial=start, unit="it", dynamic_ncols=True, file=sys.stderr, mininterval=1.0,
                        disable=not (train_cfg.progress and self.main))
        self.session_t0 = self.last_t = time.time()

    def write(self, done: int, metrics) -> None:
        metrics = jax.device_get(metrics)
        now = time.time()
        dt, self.last_t = now - self.last_t, now
        rate = self.batch / dt if dt > 0 else float("nan")
        self.rates.append(rate)
        row = {"iteration": done, "env_steps": done * self.batch, "time_s": self.time_before + now - self.session_t0,
               "iteration_s": dt, "steps_per_s": rate}
        # every row has the evaluation's columns, empty where it did not run
        row.update(flatten_metrics({**{n: np.nan for n in EVAL_COLUMNS}, **metrics}, list(self.run.robot_names)))
        if self.logger is not None:
            self.logger.log(row)
        self.last_row = row
        self.bar.update(1)
        self.bar.set_postfix(steps_s=f"{rate:,.0f}", ret=_fmt(headline_return(row)), refresh=False)

    def checkpoint(self, done: int, carry) -> None:
        if self.logger is not None:
            self.logger.flush()
        self.checkpointer.save(done, carry, {"iteration": done, "env_steps": done * self.batch,
                                             "time_s": self.time_before + time.time() - self.session_t0})

    def close(self) -> None:
        for part in (self.bar, self.checkpointer, self.logger):
            if part is not None:
                part.close()

    def finish(self, start: int, done: int, total: int, out, interrupted: bool = False) -> dict:
        session_s = time.time() - self.session_t0
        steady = self.rates[1:] if len(self.rates) > 1 else self.rates
        summary = {
            "iterations": [start, done],
            "device": f"{jax.devices()[0].device_kind} ({jax.default_backend()})",
            "devices": self.run.layout.num_devices,
            "compile_s": round(self.compile_s, 2),
            "session_s": round(session_s, 2),
            "steps_per_s_median": float(np.median(steady)) if steady else None,
            "reference_mean_return": self.last_row.get("reference_mean_return"),
            "mean_return": self.last_row.get("mean_return"),
            "finished": done >= total,
            "interrupted": interrupted,
        }
        if not self.main:
            return summary
        path = self.out_dir / "summary.json"
        write_json(path, (json.loads(path.read_text()) if path.exists() else []) + [summary])
        curve = plot_curve(self.out_dir)
        out(f"{'done' if summary['finished'] else 'stopped'}: {done}/{total} iterations, "
            f"{done * self.batch:,} env steps; return {_fmt(summary['reference_mean_return'])} "
            f"(every robot's last 10 episodes; this iteration's episodes {_fmt(summary['mean_return'])}); "
            f"{summary['steps_per_s_median'] or 0:,.0f} steps/s; this session {session_s:.1f} s; curve {curve}")
        return summary


def headline_return(row: dict) -> float | None:
    """The return a person compares runs by: the reference's (the mean over robots of each robot's
    last 10 episodes), until every robot has finished an episode; this iteration's episodes before."""
    ref = row.get("reference_mean_return")
    return ref if ref is not None and not math.isnan(ref) else row.get("mean_return")


def _fmt(x) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.2f}"


def agree(decision: int) -> int:
    """Process 0's decision, on every process (multi-host runs only): a time limit read from
    each host's own clock, or a Ctrl-C that reached one host, could otherwise stop one host's
    loop while the others wait in the next iteration's collectives."""
    if jax.process_count() == 1:
        return decision
    return int(multihost_utils.broadcast_one_to_all(np.asarray(decision, np.int32)))


def sync(name: str) -> None:
    """A barrier across processes (multi-host runs only)."""
    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(name)
