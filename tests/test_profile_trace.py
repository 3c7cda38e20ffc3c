"""experiments/profile_trace.py's summariser: a real trace of a small jitted program, each device
event put in the trainer's phase and the op category its HLO metadata names."""

import glob
import json
import re

import jax
import jax.numpy as jnp
import pytest

from experiment_scripts import load_script


@pytest.fixture(scope="module")
def profile_trace():
    return load_script("profile_trace")


def test_categories_from_metadata(profile_trace):
    cat = profile_trace.category_of
    mjx = dict(opcode="fusion", op_name="jit(it)/rollout/while/body/solve/mul",
               source="/site/mujoco/mjx/_src/solver.py")
    assert cat(mjx, "loop_fusion") == "physics:solve/solver"
    assert cat(dict(opcode="fusion", op_name="jit(it)/update/adam", source="/x/optax/_src/transform.py"),
               "f") == "optimizer"
    assert cat(dict(opcode="fusion", op_name="jit(it)/update/actor/block_0/self_attn/softmax",
                    source="/r/mmjax/model.py"), "f") == "attention"
    assert cat(dict(opcode="fusion", op_name="jit(it)/update/actor/ffn", source="/r/mmjax/model.py",
                    inner_opcodes={"dot", "add"}), "f") == "matmuls"
    assert cat(dict(opcode="fusion", op_name="jit(it)/update/actor/ln", source="/r/mmjax/model.py"),
               "f") == "model (other)"
    assert cat(dict(opcode="custom-call", op_name="jit(it)/update/pallas_call", source="/r/mmjax/ffn.py",
                    target="__gpu$xla.gpu.triton"), "_forward_kernel") == "ffn (fused kernels)"
    assert cat(dict(opcode="gather", op_name="jit(it)/update/take", source="/r/mmjax/ppo.py"), "g") == "gather/scatter"
    assert cat(dict(opcode="fusion", op_name="jit(it)/rollout/obs", source="/r/mmjax/envs/locomotion.py"),
               "f") == "env"
    assert cat(dict(opcode="copy"), "Memcpy DtoD") == "copies"
    assert profile_trace.phase_of("jit(it)/rollout/while/body/x") == "rollout"
    assert profile_trace.phase_of("jit(it)/shard/update/x") == "update"
    assert profile_trace.phase_of("jit(it)/other") == "other"


def test_trace_scales_from_a_reduced_iteration(profile_trace):
    from mmjax.config import PPOConfig

    full = PPOConfig(num_envs=2048, rollout_steps=40, epochs=8, minibatch_size=5120)  # 128 gradient steps
    traced = PPOConfig(num_envs=2048, rollout_steps=10, epochs=1, minibatch_size=5120)  # 4
    assert profile_trace.trace_scales(full, traced) == {"rollout": 4.0, "update": 32.0, "other": 1.0}
    assert profile_trace.trace_scales(full, full) == {"rollout": 1.0, "update": 1.0, "other": 1.0}


def test_a_real_trace_is_summarised_by_phase_and_category(profile_trace, tmp_path):
    def program(x, w, key):
        with jax.named_scope("rollout"):
            y = jnp.tanh(x @ w) + jax.random.uniform(key, (x.shape[0], w.shape[1]))
        with jax.named_scope("update"):
            return ((jnp.exp(y) * 3.0 + jnp.sin(y)) @ w.T).sum()

    x, w, key = jnp.ones((256, 512)), jnp.full((512, 512), 0.01), jax.random.key(0)
    compiled = jax.jit(program).lower(x, w, key).compile()
    text = compiled.as_text()
    hlo = profile_trace.hlo_instructions(text)
    module = re.search(r"HloModule\s+([\w.\-]+)", text).group(1)
    jax.block_until_ready(compiled(x, w, key))
    with jax.profiler.trace(str(tmp_path)):
        for _ in range(2):
            jax.block_until_ready(compiled(x, w, key))
    xplane = sorted(glob.glob(f"{tmp_path}/**/*.xplane.pb", recursive=True))[-1]
    events = profile_trace.device_events(xplane, module)
    summary = profile_trace.summarise(events, hlo, iterations=2)
    ms = {(r["phase"], r["category"]): r["ms"] for r in summary["rows"]}
    assert ms.get(("rollout", "matmuls"), 0) > 0 and ms.get(("update", "matmuls"), 0) > 0, ms
    assert ms.get(("rollout", "random"), 0) > 0, ms
    assert not any(c == "random" for p, c in ms if p == "update"), ms  # no PRNG op in the update
    assert all(v >= 0 for v in ms.values())
    # per iteration: at most half the two calls' event time (loop thunks are not counted twice)
    total = sum(d for *_, d in events) / 1e6
    assert 0 < sum(ms.values()) <= total / 2 + 1e-9
    busy = profile_trace.busy_ns(events) / 1e6
    assert 0 < busy <= total + 1e-9
    assert "| **sum of kernels** |" in profile_trace.table(summary, wall_ms=busy, busy_ms=busy / 2)
    # a reduced iteration's phases scaled to the full one's
    scaled = profile_trace.summarise(events, hlo, iterations=2, scales={"rollout": 4.0, "update": 32.0})
    sms = {(r["phase"], r["category"]): r["ms"] for r in scaled["rows"]}
    for (phase, cat), v in ms.items():
        factor = {"rollout": 4.0, "update": 32.0}.get(phase, 1.0)
        assert sms[(phase, cat)] == pytest.approx(factor * v), (phase, cat)
    # the same summary later, from what a tracing run keeps beside its trace (--summarise)
    (tmp_path / "program.hlo.txt").write_text(text)
    meta = dict(label="", device="cpu", jax=jax.__version__, date="", flags=[], compile_s=0.0,
                walls_s=[busy / 2e3, busy / 2e3], untraced_s=busy / 2e3, samples=1)
    (tmp_path / "meta.json").write_text(json.dumps(meta))
    profile_trace.main(["--summarise", str(tmp_path), "--json", str(tmp_path / "s.json")])
    assert json.loads((tmp_path / "s.json").read_text())["rows"] == summary["rows"]
