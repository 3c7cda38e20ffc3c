"""Where a warm training iteration's device time goes: a `jax.profiler` trace, summarised by op category.

    python experiments/profile_trace.py --robots DIR [--iterations 2] [--json F] [--trace-dir D] \
        [-- TRAINER FLAGS ...]      # e.g. -- --model.matmul-dtype bfloat16 --envs 4096
    python experiments/profile_trace.py --robots DIR --trace-rollout-steps 10 --trace-epochs 1   # a smaller trace
    python experiments/profile_trace.py --summarise D [--json F]   # a kept trace, elsewhere

The program is the trainer's own: the flags after ``--`` are parsed by `mmjax.train` (preset
``default`` unless given), the env and the jitted iteration are built as the trainer builds them,
the iteration is compiled and called once to warm up, then ``--iterations`` calls are traced.
With ``--trace-rollout-steps R`` / ``--trace-epochs E`` a reduced iteration is traced instead
(R rollout steps of the same envs, E epochs of the same minibatches: the same per-step programs,
fewer of them, so a smaller trace) and its rollout and update times are scaled to the full
iteration's rollout steps and gradient steps.

Each device event of the trace (a GPU kernel or copy; on the CPU, each XLA thunk) carries the
name of the HLO instruction it ran. The compiled program's HLO text gives that instruction's
opcode and metadata (the JAX name stack and the Python source file of the op), from which the
event is put in one phase (``rollout`` / ``update`` / ``other``, from the trainer's named scopes)
and one category, first match wins:

    copies          memcpy / memset kernels (host <-> device and device-to-device)
    physics:STAGE   ops from MuJoCo MJX's sources; STAGE = MJX's own named scope (fwd_position,
                    fwd_velocity, fwd_actuation, fwd_acceleration, solve, euler, ...) and the
                    source file (smooth = kinematics / inertia / factorisation, collision_*,
                    constraint = constraint rows)
    random          PRNG ops (threefry, random bits, splits, dropout masks, categorical draws)
    optimizer       Optax's ops (Adam, clipping)
    attention       the Transformer's self-attention (score and value products, softmax, mask)
    matmuls         other dot products and GEMM kernels (the model's dense layers)
    gather/scatter  gathers, scatters and dynamic slices outside the physics (minibatches,
                    per-env tables)
    model (other)   the model's elementwise work: layer norms, activations, embeddings
    env             mmjax.envs: observations, rewards, terminations, auto-reset bookkeeping
    ppo             mmjax.ppo / mmjax.rollout: GAE, losses, normalisers, balancing
    other           anything else (by source file)

Times are summed kernel durations (ms per iteration); the device's busy time (the union of its
events) against the wall time of a call gives the idle fraction (launch gaps, host work).

On a GPU the traced process runs with XLA's command buffers off (``--xla_gpu_enable_command_buffer=``
is added to XLA_FLAGS unless ``--keep-command-buffers``): kernels replayed from a CUDA graph lose
the HLO instruction they came from in the trace, and with them on, the traced call of the
trainer's iteration has not returned on the GPUs tried (BENCHMARKS.md). The iteration is then not
quite the trainer's program (command buffers off slow the env), so the untraced call's wall time
is reported with the XLA_FLAGS it ran under. Before the
iteration, a small program is traced as a probe, so a profiler that does not work on the
machine shows up in seconds.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import datetime
import faulthandler
import glob
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_env import timing_lock  # noqa: E402

# --------------------------------------------------------------------------------------------
# The compiled program's HLO: instruction -> (opcode, name stack, source file)
# --------------------------------------------------------------------------------------------

_COMPUTATION = re.compile(r"^\s*(?:ENTRY\s+)?%?([\w.\-]+)\s.*\{\s*$")
_INSTRUCTION = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=\s*(.*)$")
_OP_NAME = re.compile(r'op_name="([^"]*)"')
_SOURCE = re.compile(r'source_file="([^"]*)"')
_CALLS = re.compile(r"(?:calls|to_apply|body)=%?([\w.\-]+)")
_TARGET = re.compile(r'custom_call_target="([^"]*)"')
_FRAME = re.compile(r"stack_frame_id=(\d+)")


def _opcode(rhs: str) -> str:
    """The opcode of an instruction's right-hand side `SHAPE opcode(operands), ...`."""
    i = 0
    if rhs.startswith("("):  # a tuple shape: skip to its closing parenthesis
        depth = 0
        for i, ch in enumerate(rhs):
            depth += ch == "("
            depth -= ch == ")"
            if depth == 0:
                break
        i += 1
    else:
        i = rhs.find(" ")
    m = re.match(r"\s*([\w\-]+)\(", rhs[i:])
    return m.group(1) if m else ""


def _stack_frame_files(hlo_text: str) -> dict[int, str]:
    """stack_frame_id -> source file of that frame, from the module's FileNames / FileLocations /
    StackFrames tables (the metadata form of recent XLA; older text has source_file= inline)."""
    tables: dict[str, dict[int, str]] = collections.defaultdict(dict)
    section = None
    for line in hlo_text.splitlines():
        word = line.strip()
        if word in ("FileNames", "FunctionNames", "FileLocations", "StackFrames"):
            section = word
            continue
        if not word or word.startswith("%") or "{" in word and "=" in word.split("{")[0]:
            if word.startswith("%") or word.startswith("ENTRY"):
                section = None
            if section is None:
                continue
        m = re.match(r"^(\d+)\s+(.*)$", word)
        if section and m:
            tables[section][int(m.group(1))] = m.group(2)
    files = {i: v.strip('"') for i, v in tables["FileNames"].items()}
    loc_file = {}
    for i, v in tables["FileLocations"].items():
        m = re.search(r"file_name_id=(\d+)", v)
        loc_file[i] = files.get(int(m.group(1)), "") if m else ""
    frames = {}
    for i, v in tables["StackFrames"].items():
        m = re.search(r"file_location_id=(\d+)", v)
        frames[i] = loc_file.get(int(m.group(1)), "") if m else ""
    return frames


def hlo_instructions(hlo_text: str) -> dict[str, dict]:
    """name -> {opcode, op_name, source, target} for every instruction of an HLO module's text.
    A fusion without metadata of its own takes the most common of its fused instructions'."""
    info: dict[str, dict] = {}
    members: dict[str, list[str]] = collections.defaultdict(list)
    frame_files = _stack_frame_files(hlo_text)
    computation = ""
    for line in hlo_text.splitlines():
        inst = _INSTRUCTION.match(line)
        if inst and not line.rstrip().endswith("{"):
            name, rhs = inst.groups()
            op = _OP_NAME.search(rhs)
            src = _SOURCE.search(rhs)
            frame = _FRAME.search(rhs)
            if not src and frame:
                src = re.match(r"(.*)", frame_files.get(int(frame.group(1)), ""))
            calls = _CALLS.search(rhs)
            target = _TARGET.search(rhs)
            info[name] = dict(opcode=_opcode(rhs), op_name=op.group(1) if op else "",
                              source=src.group(1) if src else "", calls=calls.group(1) if calls else "",
                              target=target.group(1) if target else "")
            members[computation].append(name)
            continue
        comp = _COMPUTATION.match(line)
        if comp:
            computation = comp.group(1)
    for name, row in info.items():
        if not row["op_name"] and row["calls"]:
            inner = [info[m] for m in members.get(row["calls"], []) if info[m]["op_name"]]
            if inner:
                best = collections.Counter((r["op_name"], r["source"]) for r in inner).most_common(1)[0][0]
                row["op_name"], row["source"] = best
                row.setdefault("inner_opcodes", {r["opcode"] for r in inner})
        if row["calls"]:
            row["inner_opcodes"] = {info[m]["opcode"] for m in members.get(row["calls"], [])}
    return info


# --------------------------------------------------------------------------------------------
# Categories
# --------------------------------------------------------------------------------------------

MJX_SCOPES = ("fwd_position", "fwd_velocity", "fwd_actuation", "fwd_acceleration", "solve", "euler",
              "implicit", "rungekutta4")
RANDOM_WORDS = ("random_bits", "threefry", "random_split", "random_fold_in", "random_wrap", "random_unwrap",
                "random_seed", "bernoulli", "categorical", "permutation", "_uniform", "_normal", "random_")
GATHER_OPS = {"gather", "scatter", "dynamic-slice", "dynamic-update-slice"}
CONTROL_OPS = {"while", "conditional", "call", "async-start", "async-done", "tuple", "get-tuple-element",
               "parameter", "constant", "bitcast"}


def phase_of(op_name: str) -> str:
    parts = op_name.split("/")
    for name in ("rollout", "update"):
        if name in parts:
            return name
    return "other"


def category_of(row: dict, kernel: str, name: str = "") -> str:
    op_name, source, opcode = row.get("op_name", ""), row.get("source", ""), row.get("opcode", "")
    inner = row.get("inner_opcodes", set())
    low = kernel.lower()
    if "memcpy" in low or "memset" in low or opcode in ("copy-start", "copy-done"):
        return "copies"
    if "/mjx/_src/" in source:
        scope = next((s for s in reversed(op_name.split("/")) if s in MJX_SCOPES), "step")
        return f"physics:{scope}/{Path(source).stem}"
    if any(w in op_name for w in RANDOM_WORDS) or source.endswith(("random.py", "prng.py")):
        return "random"
    if "optax" in source:
        return "optimizer"
    if "self_attn" in op_name or "SelfAttention" in op_name:
        return "attention"
    if "mmjax/ffn.py" in source or (opcode == "custom-call" and "triton" in row.get("target", "").lower()):
        return "ffn (fused kernels)"
    is_dot = opcode in ("dot", "convolution") or "dot" in inner or any(
        w in (row.get("target", "") + low) for w in ("gemm", "cublas", "cutlass", "xmma"))
    if is_dot:
        return "matmuls"
    # a fusion counts as a gather/scatter when XLA named it after one (its root op)
    if opcode in GATHER_OPS or any(w in name.replace("-", "_") for w in ("gather", "scatter", "dynamic_update_slice")):
        return "gather/scatter"
    if "mmjax/model.py" in source or "/flax/" in source:
        return "model (other)"
    if "mmjax/envs/" in source or "mmjax/physics.py" in source:
        return "env"
    if "mmjax/ppo.py" in source or "mmjax/rollout.py" in source:
        return "ppo"
    return f"other ({Path(source).name or opcode or 'unknown'})"


# --------------------------------------------------------------------------------------------
# The trace
# --------------------------------------------------------------------------------------------


def _stats(event) -> dict:
    return {k: v for k, v in event.stats}


def device_events(xplane: str, module: str):
    """[(hlo_op, kernel name, start_ns, duration_ns)] of the device events of HLO module `module`
    (GPU stream lines; on a CPU-only trace the host's XLA thunks)."""
    from jax.profiler import ProfileData

    data = ProfileData.from_file(xplane)
    planes = list(data.planes)
    gpu = [p for p in planes if p.name.startswith("/device:GPU")]
    out = []
    for plane in gpu or [p for p in planes if p.name == "/host:CPU"]:
        for line in plane.lines:
            if gpu and not line.name.startswith("Stream"):
                continue  # derived timelines (XLA Modules / XLA Ops) would count kernels twice
            if not gpu and line.name == "python":
                continue
            for ev in line.events:
                st = _stats(ev)
                hlo_op = st.get("hlo_op", "")
                mod = str(st.get("hlo_module", ""))
                low = ev.name.lower()
                if not (module in mod or (not mod and ("memcpy" in low or "memset" in low))):
                    continue
                out.append((str(hlo_op), ev.name, float(ev.start_ns), float(ev.duration_ns)))
    return out


def busy_ns(events) -> float:
    """Length of the union of the events' intervals."""
    spans = sorted((s, s + d) for _, _, s, d in events)
    total, end = 0.0, -float("inf")
    for s, e in spans:
        if s > end:
            total += e - s
            end = e
        elif e > end:
            total += e - end
            end = e
    return total


def summarise(events, hlo: dict, iterations: int, scales: dict | None = None) -> dict:
    """Per (phase, category): ms per iteration and kernel count; and the top instructions.
    `scales` (phase -> factor, default 1) turns a reduced iteration's phase times into the full
    iteration's (`trace_scales`); kernel counts stay as traced."""
    scales = scales or {}
    by = collections.defaultdict(lambda: [0.0, 0])
    top = collections.defaultdict(float)
    for hlo_op, kernel, _, dur in events:
        row = hlo.get(hlo_op, {})
        if row.get("opcode") in CONTROL_OPS:
            continue  # CPU thunks of loops/conditionals contain their bodies' events
        key = (phase_of(row.get("op_name", "")), category_of(row, kernel, hlo_op))
        ms = dur / 1e6 / iterations * scales.get(key[0], 1.0)
        by[key][0] += ms
        by[key][1] += 1
        top[(key[0], key[1], hlo_op or kernel)] += ms
    rows = [dict(phase=p, category=c, ms=ms, kernels=n // iterations) for (p, c), (ms, n) in by.items()]
    rows.sort(key=lambda r: -r["ms"])
    tops = sorted(top.items(), key=lambda kv: -kv[1])[:25]
    return dict(rows=rows, top=[dict(phase=p, category=c, op=o, ms=ms) for (p, c, o), ms in tops])


def trace_scales(ppo, traced) -> dict:
    """Phase -> factor from a reduced iteration (`traced`, a PPOConfig with fewer rollout steps
    and/or epochs, the same envs and minibatch size) to the full one (`ppo`). Each rollout step
    and each gradient step is the same program at either size, so the rollout's time scales with
    the rollout steps and the update's with the gradient steps; "other" (per-iteration
    bookkeeping between them) is left as traced."""
    steps = lambda c: c.epochs * c.num_minibatches  # noqa: E731
    return {"rollout": ppo.rollout_steps / traced.rollout_steps, "update": steps(ppo) / steps(traced), "other": 1.0}


def table(summary: dict, wall_ms: float, busy_ms: float) -> str:
    rows = summary["rows"]
    phases = ("rollout", "update", "other")
    cats = []
    for r in rows:
        if r["category"] not in cats:
            cats.append(r["category"])
    cell = {(r["phase"], r["category"]): r for r in rows}
    total = {p: sum(r["ms"] for r in rows if r["phase"] == p) for p in phases}
    lines = ["| category | rollout ms | update ms | other ms | total ms | share | kernels |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    grand = sum(total.values()) or 1.0
    for c in cats:
        ms = [cell[(p, c)]["ms"] if (p, c) in cell else 0.0 for p in phases]
        n = sum(cell[(p, c)]["kernels"] for p in phases if (p, c) in cell)
        lines.append(f"| {c} | {ms[0]:.1f} | {ms[1]:.1f} | {ms[2]:.1f} | {sum(ms):.1f} | "
                     f"{100 * sum(ms) / grand:.1f} % | {n} |")
    lines.append(f"| **sum of kernels** | {total['rollout']:.1f} | {total['update']:.1f} | {total['other']:.1f} "
                 f"| {grand:.1f} | | |")
    lines.append(f"\nwall time per iteration {wall_ms:.1f} ms; device busy {busy_ms:.1f} ms "
                 f"({100 * busy_ms / wall_ms:.1f} %), idle {wall_ms - busy_ms:.1f} ms")
    return "\n".join(lines)


def report(trace_dir: str, meta: dict, json_path: str | None = None) -> dict:
    """Summarise the trace kept in `trace_dir` (its newest .xplane.pb and the program's HLO text,
    `program.hlo.txt`, which the tracing run writes first): the table, the top instructions and,
    with `json_path`, the JSON. `meta`: what the tracing run measured (`meta.json` there)."""
    text = (Path(trace_dir) / "program.hlo.txt").read_text()
    hlo = hlo_instructions(text)
    module = re.search(r"HloModule\s+([\w.\-]+)", text).group(1)
    print(f"module {module}: {len(hlo)} HLO instructions", flush=True)
    xplanes = sorted(glob.glob(f"{trace_dir}/**/*.xplane.pb", recursive=True), key=os.path.getmtime)
    if not xplanes:
        raise SystemExit(f"no .xplane.pb under {trace_dir}")
    t = time.perf_counter()
    events = device_events(xplanes[-1], module)
    print(f"{len(events)} device events of {module} read in {time.perf_counter() - t:.1f} s "
          f"({os.path.getsize(xplanes[-1]) / 2**20:.0f} MiB trace)", flush=True)
    if not events:
        print(f"no device events of {module} in the trace {xplanes[-1]} (is CUPTI available?)", flush=True)
    walls = meta["walls_s"]
    scales = meta.get("scales")
    summary = summarise(events, hlo, len(walls), scales)
    if scales:
        print(f"a reduced iteration ({meta['traced_shape']}) was traced: the rollout's times are scaled "
              f"x{scales['rollout']:g} and the update's x{scales['update']:g} to the full iteration, "
              f"'other' is as traced; the wall and busy times below are the traced call's", flush=True)
    wall_ms = 1e3 * sum(walls) / len(walls)
    busy_ms = busy_ns(events) / 1e6 / len(walls)
    print(table(summary, wall_ms, busy_ms))
    print("\ntop instructions (ms per iteration):")
    for r in summary["top"][:15]:
        print(f"  {r['ms']:9.2f}  {r['phase']:8} {r['category']:34} {r['op']}")
    samples, untraced_s = meta["samples"], meta["untraced_s"]
    print(f"\n{samples / untraced_s:,.0f} env steps/s untraced (one call), "
          f"{samples / (wall_ms / 1e3):,.0f} in the traced calls; XLA_FLAGS {meta.get('xla_flags', '')!r}")
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(dict(
            label=meta["label"], device=meta["device"], jax=meta["jax"], date=meta["date"], flags=meta["flags"],
            compile_s=meta["compile_s"], wall_ms=wall_ms, untraced_ms=1e3 * untraced_s, busy_ms=busy_ms,
            xla_flags=meta.get("xla_flags", ""), scales=scales, traced_shape=meta.get("traced_shape"),
            events=len(events), **summary), indent=2))
    return summary


def _options():
    """The profiler's options: device and XLA host events only (the Python tracer's events of
    every Python call are not summarised)."""
    options = jax.profiler.ProfileOptions()
    options.python_tracer_level = 0
    return options


def probe(trace_dir: Path) -> float:
    """Seconds to trace two calls of a small jitted program into ``trace_dir`` (the profiler
    starting, recording and writing, on this machine)."""
    f = jax.jit(lambda x: jnp.tanh(x @ x).sum())
    x = jnp.ones((256, 256))
    jax.block_until_ready(f(x))
    t = time.perf_counter()
    with jax.profiler.trace(str(trace_dir), profiler_options=_options()):
        for _ in range(2):
            jax.block_until_ready(f(x))
    return time.perf_counter() - t


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--robots", default=None, help="training robots (required unless --summarise)")
    p.add_argument("--iterations", type=int, default=1, help="traced warm iterations")
    p.add_argument("--watchdog", type=float, default=60.0, help="print the Python stacks every this-many seconds")
    p.add_argument("--keep-command-buffers", action="store_true",
                   help="trace with XLA's GPU command buffers as the trainer runs (kernels lose their HLO names)")
    p.add_argument("--trace-dir", default=None, help="keep the raw trace here (default: a temporary folder)")
    p.add_argument("--summarise", metavar="DIR", default=None,
                   help="summarise the trace an earlier run kept with --trace-dir DIR, without running")
    p.add_argument("--trace-rollout-steps", type=int, default=0,
                   help="trace an iteration of this many rollout steps (same envs) and scale the rollout's times "
                        "to the config's; 0: the config's own")
    p.add_argument("--trace-epochs", type=int, default=0,
                   help="trace an update of this many epochs (same minibatch size) and scale the update's times "
                        "to the config's gradient steps; 0: the config's own")
    p.add_argument("--json", default=None)
    p.add_argument("--label", default="")
    args, trainer_flags = p.parse_known_args(argv)
    trainer_flags = [a for a in trainer_flags if a != "--"]
    if args.summarise:
        meta_file = Path(args.summarise) / "meta.json"
        if not meta_file.is_file():
            p.error(f"{meta_file} not found: --summarise needs a folder written by --trace-dir")
        return report(args.summarise, json.loads(meta_file.read_text()), args.json)
    if args.robots is None:
        p.error("--robots is required (or --summarise DIR)")
    from mmjax.physics import NO_COMMAND_BUFFERS_FLAG

    # a command-buffer setting of the user's own stays; before anything runs in JAX, as XLA
    # reads XLA_FLAGS once, when its backend starts
    flags = os.environ.get("XLA_FLAGS", "")
    if not args.keep_command_buffers and NO_COMMAND_BUFFERS_FLAG.rstrip("=") not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {NO_COMMAND_BUFFERS_FLAG}".strip()

    from mmjax.model import ActorCritic
    from mmjax.rollout import make_iteration
    from mmjax.run import build_run
    from mmjax.train import parse_args, validate

    if not any(a == "--preset" or a.startswith("--preset=") for a in trainer_flags):
        trainer_flags = ["--preset", "default", *trainer_flags]
    full = parse_args([*trainer_flags, "--robots", args.robots]).config
    validate(full)
    cfg, scales = full, None
    if args.trace_rollout_steps > 0 or args.trace_epochs > 0:
        # A smaller trace of the same per-step programs: the full iteration's trace has not come
        # back on the GPUs tried (BENCHMARKS.md)
        traced = dataclasses.replace(full.ppo, rollout_steps=args.trace_rollout_steps or full.ppo.rollout_steps,
                                     epochs=args.trace_epochs or full.ppo.epochs)
        if traced.num_minibatches < 1:
            p.error(f"--trace-rollout-steps {traced.rollout_steps}: {traced.num_envs} envs x {traced.rollout_steps} "
                    f"steps is less than one minibatch of {traced.minibatch_size}")
        cfg, scales = dataclasses.replace(full, ppo=traced), trace_scales(full.ppo, traced)
    run = build_run(cfg)
    env = run.env
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), jax {jax.__version__}, "
          f"{datetime.date.today()}; {cfg.ppo.num_envs} envs x {cfg.ppo.rollout_steps} steps, "
          f"{env.num_robots} robots, matmul {cfg.model.matmul_dtype}; flags {' '.join(trainer_flags)}", flush=True)
    model = ActorCritic(run.model)
    _, _, init, iteration = make_iteration(cfg, env, model)
    carry = jax.jit(init)(jax.random.key(cfg.seed))
    t0 = time.perf_counter()
    lowered = jax.jit(iteration).lower(carry)
    compiled = lowered.compile()
    compile_s = time.perf_counter() - t0
    text = compiled.as_text()
    module = re.search(r"HloModule\s+([\w.\-]+)", text).group(1)
    print(f"compiled in {compile_s:.1f} s; module {module}", flush=True)
    trace_dir = args.trace_dir or tempfile.mkdtemp(prefix="mmjax_trace_")
    # Everything the summary needs is kept beside the trace, so a run cut off while reading it
    # can be summarised later, elsewhere (--summarise).
    Path(trace_dir).mkdir(parents=True, exist_ok=True)
    (Path(trace_dir) / "program.hlo.txt").write_text(text)
    walls = []
    # If a stage hangs (a call that never ended on a GPU once, cause unknown), the Python stacks
    # are printed every --watchdog seconds, so the log says where.
    faulthandler.dump_traceback_later(args.watchdog, repeat=True)
    print(f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}; profiler probe ...", end=" ", flush=True)
    probe_s = probe(Path(trace_dir) / "probe")
    print(f"traced a small program in {probe_s:.1f} s", flush=True)
    with timing_lock():  # alone on the device while traced (other benchmark processes wait)
        t = time.perf_counter()
        carry, _ = jax.block_until_ready(compiled(carry))  # warm-up
        t1 = time.perf_counter()
        carry, _ = jax.block_until_ready(compiled(carry))
        untraced_s = time.perf_counter() - t1
        print(f"warm-up call {t1 - t:.1f} s, untraced call {untraced_s:.2f} s; tracing {args.iterations}", flush=True)
        t = time.perf_counter()
        with jax.profiler.trace(trace_dir, profiler_options=_options()):
            for _ in range(args.iterations):
                t1 = time.perf_counter()
                carry, _ = jax.block_until_ready(compiled(carry))
                walls.append(time.perf_counter() - t1)
            print(f"traced calls {', '.join(f'{w:.2f}' for w in walls)} s; writing the trace", flush=True)
        print(f"trace written {time.perf_counter() - t:.1f} s after it started", flush=True)
    meta = dict(label=args.label, device=jax.devices()[0].device_kind, jax=jax.__version__,
                date=str(datetime.date.today()), flags=trainer_flags, compile_s=compile_s, walls_s=walls,
                untraced_s=untraced_s, samples=cfg.ppo.num_envs * cfg.ppo.rollout_steps,
                xla_flags=os.environ.get("XLA_FLAGS", ""), scales=scales,
                traced_shape=f"{cfg.ppo.num_envs} envs x {cfg.ppo.rollout_steps} steps, {cfg.ppo.epochs} epochs x "
                             f"{cfg.ppo.num_minibatches} minibatches")
    (Path(trace_dir) / "meta.json").write_text(json.dumps(meta, indent=2))
    summary = report(trace_dir, meta, args.json)
    faulthandler.cancel_dump_traceback_later()
    return summary


if __name__ == "__main__":
    main()
