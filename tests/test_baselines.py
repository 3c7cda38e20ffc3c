"""Baselines and ablations (the paper's) as configurations of the same trainer: every variant's
parameter count and the inputs it reads, the DFS-order augmentation (depth-first orders, the
action mapping inverting the observation mapping), short training runs on the toy env through
the CLI and the sweep script, and one run on the real MJX env."""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mmjax import config as C
from mmjax import train
from mmjax.envs import augment
from mmjax.envs.observations import TOKEN_DIM, TOKEN_SLICES
from mmjax.metrics import read_csv
from mmjax.model import (
    ModelSpec,
    ActorCritic,
    PROPRIOCEPTIVE_FEATURES,
    RobotStructure,
    apply_model,
    init_params,
    mlp_hidden_dims,
    parameter_counts,
)
from mmjax.envs import Obs
from mmjax.envs.toy import TARGET_SCALE, ToyEnv
from experiment_scripts import load_script

REPO = Path(__file__).resolve().parents[1]


def variant_model(name: str, **dims) -> ModelSpec:
    """The network the CLI builds for a variant of mmjax.config.VARIANTS (default preset, FT
    heads), with input sizes `dims` the trainer derives from the env."""
    return ModelSpec.of(train.parse_args(["--preset", "default", *C.VARIANTS[name]]).config.model, **dims)


# ------------------------------------------------------------------------------ parameter counts


def test_parameter_counts_of_the_variants(capsys):
    """Full size (L = 12, 52 features, FT heads, K = 100 robots): the Transformer is unchanged,
    the multi-task MLP has its parameter count, and every ablation differs from it by exactly
    the input layer it changes."""
    counts = {name: parameter_counts(variant_model(name, num_robots=100))
              for name in ("metamorph", "mlp", "per_robot_mlp", "gnn", "nm", "npe", "hpe", "ao", "nmt")}
    with capsys.disabled():
        print("\nparameters (actor + critic) at full size, FT, K = 100:")
        for name, c in counts.items():
            print(f"  {name:14s} {c['actor']:>10,} + {c['critic']:>10,} = {c['total']:>10,}")
    d, ref = 128, counts["metamorph"]
    assert (ref["actor"], ref["critic"]) == (1_657_858, 1_657_729)  # the original's counts, unchanged

    mlp = variant_model("mlp", num_robots=100)
    width = mlp_hidden_dims(mlp)[0]
    assert mlp_hidden_dims(mlp) == (width,) * 3 and width % 8 == 0
    assert abs(counts["mlp"]["total"] - ref["total"]) / ref["total"] < 0.01
    # Exact: input = 12 x 52 tokens + 12 mask values.
    n_in = 12 * 52 + 12
    per_net = lambda out: n_in * width + width + 2 * (width * width + width) + width * out + out  # noqa: E731
    assert (counts["mlp"]["actor"], counts["mlp"]["critic"]) == (per_net(24), per_net(1))

    # One MLP per robot: K copies stacked on a leading axis, at least 32 wide.
    per_robot = variant_model("per_robot_mlp", num_robots=100)
    assert mlp_hidden_dims(per_robot) == (32, 32, 32)
    shapes = jax.eval_shape(lambda k: init_params(ActorCritic(per_robot), k), jax.random.key(0))["params"]
    assert shapes["actor"]["hidden_0"]["kernel"].shape == (100, n_in, 32)
    assert shapes["actor"]["out"]["kernel"].shape == (100, 32, 24)
    width = 32
    assert counts["per_robot_mlp"]["actor"] == 100 * per_net(24)

    # GNN: encoder 52 -> 128, 5 rounds of (parent message, children message, GRU), decoder.
    round_ = 2 * (d * d + d) + 2 * (d * 3 * d + 3 * d)
    assert counts["gnn"]["actor"] == 52 * d + d + 5 * round_ + d * 2 + 2
    assert counts["gnn"]["critic"] == 52 * d + d + 5 * round_ + d + 1

    assert counts["nm"]["actor"] == ref["actor"] - (52 - 17) * d  # 17 proprioceptive features
    assert counts["ao"]["actor"] == ref["actor"] - (52 - 23) * d  # + 4 joint ranges + 2 limb types
    assert counts["npe"]["actor"] == ref["actor"] - 12 * d  # no position table
    assert counts["hpe"]["actor"] == ref["actor"] - 12 * d + 12 * d  # table -> 12 one-hot inputs
    assert counts["nmt"]["actor"] == counts["nm"]["actor"] + 7 * d + d  # 7 bits for K = 100
    hpe = jax.eval_shape(lambda k: init_params(ActorCritic(variant_model("hpe")), k), jax.random.key(0))
    assert "pos_embedding" not in hpe["params"]["actor"]
    assert hpe["params"]["actor"]["embed"]["kernel"].shape == (52 + 12, d)


# ------------------------------------------------------------------------------ inputs


L = 6
TREES = [(-1, 0), (-1, 0, 1, 0), (-1, 0, 0, 2, 2, 1)]  # depth-first, padded to L
SMALL = ModelSpec(d_model=16, num_layers=1, num_heads=2, ffn_dim=32, max_limbs=L, num_robots=3,
                      ext_mix="late", ext_hidden_dims=(8,), decoder_dims=(8,), hfield_dim=5, mlp_dims=(16, 16))


def _batch(key):
    """Three samples (robots 0, 1, 2 with 2, 4, 6 tokens), as the trainer feeds them."""
    parent = np.full((3, L), -1, np.int32)
    for k, tree in enumerate(TREES):
        parent[k, : len(tree)] = tree
    mask = jnp.asarray(np.arange(L)[None] >= np.array([len(t) for t in TREES])[:, None])
    tokens = jax.random.normal(key, (3, L, TOKEN_DIM))
    hfield = jax.random.normal(jax.random.fold_in(key, 1), (3, SMALL.hfield_dim))
    structure = RobotStructure(jnp.arange(3, dtype=jnp.int32), jnp.asarray(parent))
    return tokens, mask, hfield, structure


def _stack(*batches):
    return jax.tree_util.tree_map(lambda *x: jnp.concatenate(x), *batches)


@functools.lru_cache(maxsize=None)
def _model(cfg: ModelSpec):
    """(params, jitted forward(tokens, mask, hfield, structure) -> (mean, value)) of one variant,
    compiled once per config and batch shape."""
    model = ActorCritic(cfg)
    params = init_params(model, jax.random.key(0))

    @jax.jit
    def forward(params, tokens, mask, hfield, structure):
        mean, _, value = apply_model(model, params, tokens, mask, hfield if cfg.uses_hfield else None, None, structure)
        return mean, value

    return params, forward


def _replace(tokens, mask, names, values):
    """tokens with the features `names` of the real tokens set to `values`."""
    idx = np.concatenate([np.arange(TOKEN_SLICES[n].start, TOKEN_SLICES[n].stop) for n in names])
    real = (~mask)[..., None] & np.isin(np.arange(TOKEN_DIM), idx)
    return jnp.where(real, values, tokens)


@pytest.mark.parametrize("arch", ["mlp", "per_robot_mlp", "gnn"])
def test_padding_tokens_reach_no_output(arch):
    """Garbage in padding tokens (features and parent indices) changes no real output (the
    Transformer's case is tests/test_model_ppo.py's)."""
    cfg = dataclasses.replace(SMALL, arch=arch)
    params, forward = _model(cfg)
    tokens, mask, hfield, structure = _batch(jax.random.key(1))
    garbage = 100.0 * jax.random.normal(jax.random.key(2), tokens.shape)
    bad_parent = jnp.where(mask, 1, structure.limb_parent)  # padding "children" of token 1
    batch = _stack((tokens, mask, hfield, structure),
                   (jnp.where(mask[..., None], garbage, tokens), mask, hfield, structure._replace(limb_parent=bad_parent)))
    mean, value = forward(params, *batch)
    real_slots = np.repeat(~np.asarray(mask), 2, axis=1)
    np.testing.assert_allclose(np.where(real_slots, mean[:3], 0), np.where(real_slots, mean[3:], 0), atol=1e-5)
    np.testing.assert_allclose(value[:3], value[3:], rtol=1e-5, atol=1e-6)
    assert np.all(np.isfinite(mean)) and np.all(np.isfinite(value))


def test_observation_ablations_read_only_their_features():
    """NM sees only proprioception, AO adds the joint ranges, NMT adds the robot's ID; the
    default Transformer ignores the robot index."""
    tokens, mask, hfield, structure = _batch(jax.random.key(3))
    morphology = [n for n in TOKEN_SLICES if n not in PROPRIOCEPTIVE_FEATURES]
    changed_morphology = _replace(tokens, mask, morphology, 7.0)
    changed_range = _replace(tokens, mask, ["x/joint_range", "y/joint_range"], 7.0)
    changed_mass = _replace(tokens, mask, ["body_mass", "body_shape", "x/gear"], 7.0)
    changed_qvel = _replace(tokens, mask, ["x/qvel", "y/qvel"], 7.0)
    other_robot = structure._replace(robot_idx=jnp.asarray([2, 0, 1], jnp.int32))
    batch = _stack(*[(t, mask, hfield, s) for t, s in [
        (tokens, structure), (changed_morphology, structure), (changed_range, structure),
        (changed_mass, structure), (changed_qvel, structure), (tokens, other_robot)]])

    def outputs(**fields):
        params, forward = _model(dataclasses.replace(SMALL, **fields))
        mean, value = forward(params, *batch)
        return [(mean[i:i + 3], value[i:i + 3]) for i in range(0, 18, 3)]

    def same(a, b):
        return all(np.allclose(x, y, atol=1e-6) for x, y in zip(a, b))

    base, morph, rng, mass, qvel, robot = outputs()
    assert not same(base, morph) and not same(base, mass) and same(base, robot)
    base, morph, rng, mass, qvel, robot = outputs(obs="nm")
    assert same(base, morph) and same(base, rng) and same(base, mass) and same(base, robot)
    assert not same(base, qvel)
    base, morph, rng, mass, qvel, robot = outputs(obs="ao")
    assert same(base, mass) and not same(base, rng) and not same(base, qvel)
    base, morph, rng, mass, qvel, robot = outputs(obs="nm", context_token="binary")
    assert same(base, morph) and not same(base, robot)


def test_per_robot_mlp_uses_its_robots_parameters():
    """Each sample's output is that of its robot's MLP alone (the stacked parameters sliced at
    its index, run as the multi-task MLP); changing robot 1's parameters changes only robot 1's
    samples."""
    cfg = dataclasses.replace(SMALL, arch="per_robot_mlp")
    params, forward = _model(cfg)
    tokens, mask, hfield, structure = _batch(jax.random.key(4))
    robots = jnp.asarray([2, 0, 1, 2, 0, 1], jnp.int32)  # unsorted, every robot twice
    batch = _stack((tokens, mask, hfield, structure), (tokens[::-1], mask[::-1], hfield[::-1], structure))
    batch = batch[:3] + (batch[3]._replace(robot_idx=robots),)
    mean, value = forward(params, *batch)
    flat_params, flat_forward = _model(dataclasses.replace(SMALL, arch="mlp"))
    for k in range(3):
        own = jax.tree_util.tree_map(lambda x: x[k], params)  # (K, ...) -> robot k's MLP
        assert jax.tree_util.tree_structure(own) == jax.tree_util.tree_structure(flat_params)
        k_mean, k_value = flat_forward(own, *batch)
        rows = np.asarray(robots) == k
        np.testing.assert_allclose(mean[rows], k_mean[rows], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(value[rows], k_value[rows], rtol=1e-5, atol=1e-6)
    bumped = jax.tree_util.tree_map(lambda x: x.at[1].add(0.5), params)
    mean_b, value_b = forward(bumped, *batch)
    others = np.asarray(robots) != 1
    np.testing.assert_array_equal(mean_b[others], mean[others])
    assert not np.allclose(mean_b[~others], mean[~others])


def test_gnn_reads_the_tree_and_not_the_token_order():
    """The GNN (like the Transformer without positions) is equivariant to any depth-first
    order of the same tree: augmented observations give the augmented actions of the
    canonical ones, and the same value. Changing the tree changes its output."""
    tokens, mask, hfield, structure = _batch(jax.random.key(5))
    obs = Obs(tokens=tokens, obs_padding_mask=mask, act_padding_mask=jnp.repeat(mask, 2, axis=1),
                 hfield=hfield, robot_idx=structure.robot_idx, limb_parent=structure.limb_parent)
    order = augment.random_orders(jax.random.key(6), obs)
    assert not np.array_equal(order[2], np.arange(L))  # sample 2's tree has several orders
    aug = augment.permute_obs(obs, order)
    rewired = structure.limb_parent.at[2, 5].set(2)  # token 5 moved under token 2
    batch = _stack((tokens, mask, hfield, structure),
                   (aug.tokens, aug.obs_padding_mask, hfield, RobotStructure.of(aug)),
                   (tokens, mask, hfield, structure._replace(limb_parent=rewired)))
    for fields, equivariant in [(dict(arch="gnn"), True), (dict(pos_embedding="none"), True),
                                (dict(), False)]:
        params, forward = _model(dataclasses.replace(SMALL, **fields))
        mean, value = forward(params, *batch)
        same = np.allclose(augment.permute_actions(mean[:3], order), mean[3:6], atol=1e-5)
        assert same == equivariant, fields
        if equivariant:
            np.testing.assert_allclose(value[:3], value[3:6], rtol=1e-5)
        if fields.get("arch") == "gnn":
            assert not np.allclose(mean[2], mean[8], atol=1e-6)  # the tree matters
            np.testing.assert_allclose(mean[:2], mean[6:8], atol=1e-6)  # only for that robot


# ------------------------------------------------------------------------------ DFS augmentation


def _subtree_is_contiguous(parent):
    """Every subtree of a depth-first pre-order occupies consecutive slots after its root."""
    n = len(parent)
    for i in range(n):
        members = {i}
        for j in range(i + 1, n):
            if parent[j] in members:
                members.add(j)
        if members != set(range(i, i + len(members))):
            return False
    return all(parent[j] < j for j in range(1, n)) and parent[0] == -1


def test_dfs_orders_are_depth_first_and_actions_map_back_exactly():
    parent = jnp.asarray([-1, 0, 1, 1, 0, 4, 0, -1, -1], jnp.int32)  # 7 limbs, 2 padding
    mask = jnp.arange(9) >= 7
    keys = jax.random.split(jax.random.key(0), 300)
    orders = np.asarray(jax.jit(jax.vmap(augment.random_dfs_order, (0, None, None)))(keys, parent, mask))
    # The torso's 3 children in any order, limb 1's two in either: 3! * 2! = 12 orders, all seen.
    assert len({tuple(o) for o in orders}) == 12
    obs = Obs(tokens=jnp.arange(9.0)[None, :, None] * jnp.ones((300, 1, 3)), obs_padding_mask=jnp.tile(mask, (300, 1)),
                 act_padding_mask=jnp.tile(jnp.repeat(mask, 2), (300, 1)), hfield=jnp.zeros((300, 0)),
                 robot_idx=jnp.zeros(300, jnp.int32), limb_parent=jnp.tile(parent, (300, 1)))
    aug = augment.permute_obs(obs, jnp.asarray(orders))
    for o, p, tok in zip(orders, np.asarray(aug.limb_parent), np.asarray(aug.tokens)):
        assert o[0] == 0 and list(o[7:]) == [7, 8]  # torso first, padding last
        assert sorted(o) == list(range(9))
        assert _subtree_is_contiguous(list(p[:7]))
        # The parent of each augmented token is its original parent, renumbered.
        assert all(int(tok[p[j], 0]) == int(parent[o[j]]) for j in range(1, 7))
    assert np.array_equal(np.asarray(aug.obs_padding_mask), np.asarray(obs.obs_padding_mask))
    # The action mapping: back-mapping inverts the forward one (both ways), the inverse of the
    # inverse is the order, and masks move with their tokens.
    actions = jax.random.normal(jax.random.key(1), (300, 18))
    o = jnp.asarray(orders)
    np.testing.assert_array_equal(augment.unpermute_actions(augment.permute_actions(actions, o), o), actions)
    np.testing.assert_array_equal(augment.permute_actions(augment.unpermute_actions(actions, o), o), actions)
    np.testing.assert_array_equal(augment.inverse_order(augment.inverse_order(o)), o)
    token_of_slot = jnp.repeat(jnp.arange(9.0), 2)[None].repeat(300, 0)
    np.testing.assert_array_equal(augment.permute_actions(token_of_slot, o)[:, ::2], o)


def test_augmented_env_applies_the_actions_of_the_augmented_tokens():
    """On the toy task the optimal action of a slot is a function of its own token: a policy
    acting optimally on the augmented observation gets reward 0 exactly, so every action
    reached the joint of the token it was computed from. Orders are redrawn only at resets."""
    env = augment.DFSAugmentedEnv(ToyEnv(32, max_limbs=5))
    probs = jnp.full((3,), 1 / 3)
    step = jax.jit(env.step)
    state = jax.jit(env.reset)(jax.random.key(0), probs)
    seen = set()
    for _ in range(9):  # robot 0 falls at step 5, the others time out at step 8
        optimal = TARGET_SCALE * state.obs.tokens[..., :2].reshape(32, -1)
        new = step(state, optimal, probs)
        np.testing.assert_allclose(new.reward, 0.0, atol=1e-6)
        kept = ~np.asarray(new.terminated | new.truncated)
        np.testing.assert_array_equal(np.asarray(new.order)[kept], np.asarray(state.order)[kept])
        np.testing.assert_array_equal(new.final_obs.tokens[kept], new.obs.tokens[kept])
        seen |= {tuple(o) for o in np.asarray(new.order).tolist()}
        state = new
    assert {(0, 1, 2, 3, 4), (0, 2, 1, 3, 4), (0, 3, 1, 2, 4)} <= seen  # robot 1 and 2's orders


# ------------------------------------------------------------------------------ CLI and training


def test_cli_selects_every_variant():
    with pytest.raises(SystemExit) as e:
        train.parse_args(["--help"])
    assert e.value.code == 0
    with pytest.raises(SystemExit) as e:
        train.parse_args(["--model.arch", "transformer"])
    assert e.value.code == 2
    for name, flags in C.VARIANTS.items():
        cfg = train.parse_args(["--task", "toy", *flags]).config
        train.validate(cfg)
        assert C.from_dict(C.Config, json.loads(json.dumps(C.to_dict(cfg)))) == cfg, name
    model = train.parse_args(["--model.arch", "gnn", "--model.obs", "ao", "--model.context-token", "onehot",
                              "--model.pos-embedding", "onehot", "--model.mlp-dims", "64", "32"]).config.model
    assert (model.arch, model.obs, model.context_token, model.pos_embedding, model.mlp_dims) == \
        ("gnn", "ao", "onehot", "onehot", (64, 32))
    assert train.parse_args(["--env.dfs-augmentation", "True"]).config.env.dfs_augmentation
    with pytest.raises(SystemExit) as e:  # a closed choice: the parser refuses it
        train.parse_args(["--model.pos-embedding", "rope"])
    assert e.value.code == 2


def tiny_args(out: Path | None = None, iterations: int = 2) -> list[str]:
    """A toy-task run that compiles in seconds (the heightmap path on, 1 gradient step)."""
    return (["--out", str(out)] if out else []) + [
        "--task", "toy", "--envs", "8", "--ppo.rollout-steps", "4",
        "--total-steps", str(32 * iterations), "--ppo.epochs", "1", "--ppo.minibatch-size", "32",
        "--model.d-model", "16", "--model.num-layers", "1", "--model.ffn-dim", "32", "--model.max-limbs", "5",
        "--model.ext-mix", "late", "--model.ext-hidden-dims", "8", "--model.decoder-dims", "8",
        "--balance.warmup-iters", "1", "--balance.seed-episodes", "1",
        "--progress", "False", "--tensorboard", "False", "--checkpoint-every", "100",
    ]


@pytest.mark.parametrize("flags", [
    C.VARIANTS["per_robot_mlp"] + C.VARIANTS["no_balance"],
    C.VARIANTS["nmt"] + C.VARIANTS["hpe"] + C.VARIANTS["dfs_aug"],
], ids=["per_robot_mlp", "nmt_hpe_dfs"])
def test_variant_trains_on_the_toy_task(tmp_path, flags):
    out = tmp_path / "run"
    assert train.main(tiny_args(out) + list(flags)) == 0
    _, rows = read_csv(out / "metrics.csv")
    assert [r["iteration"] for r in rows] == [1, 2]
    assert all(np.isfinite(r["loss"]) and r["gradient_steps"] == 1 for r in rows)
    assert C.read_record(out)["model"]["num_robots"] == 3  # derived from the env


def test_sweep_trains_variants_over_seeds_and_reports(tmp_path):
    """The sweep script on the toy task: the MLP over 2 seeds and the GNN over 1 (3 runs, the GNN
    through the parallel path: its own process and log), the figure and the tables; calling it
    again skips the finished runs, and with a larger --total-steps goes on with them. Under a time
    limit an unfinished run is resumed with the minutes left, and none is started with fewer than
    MIN_START_MIN left."""
    sweep = load_script("sweep_baselines")
    out = tmp_path / "sweep"
    common = tiny_args()
    assert sweep.main(["--variants", "mlp", "--seeds", "0", "--out", str(out), "--", *common, "--stop-after", "1"]) == 0
    assert sweep.run_state(out / "mlp" / "seed_0") == "partial"
    logs = []
    sweep.run_sweep(["mlp"], [0, 1], out, common, log=logs.append, time_limit_min=0.5 * sweep.train.MIN_START_MIN)
    assert sum("not started" in line for line in logs) == 2
    assert sweep.run_state(out / "mlp" / "seed_0") == "partial" and sweep.run_state(out / "mlp" / "seed_1") == "new"
    assert sweep.main(["--variants", "mlp", "--seeds", "0", "1", "--time-limit-min", "10", "--out", str(out),
                       "--", *common]) == 0
    _, rows = read_csv(out / "mlp" / "seed_0" / "metrics.csv")
    assert [r["iteration"] for r in rows] == [1, 2]  # resumed, not restarted
    assert sweep.main(["--variants", "gnn", "--seeds", "0", "--parallel", "2", "--out", str(out), "--", *common]) == 0
    assert "done: 2/2 iterations" in (out / "gnn" / "seed_0.log").read_text()
    for variant, seed in [("mlp", 0), ("mlp", 1), ("gnn", 0)]:
        assert sweep.run_state(out / variant / f"seed_{seed}") == "finished"
    sweep.report(out, ["mlp", "gnn"], log=lambda *_: None)
    assert (out / "baselines.png").stat().st_size > 0
    table = (out / "final_returns.md").read_text()
    assert "| mlp | `--model.arch mlp` |" in table and "| 2 |" in table and "| gnn |" in table
    with open(out / "final_returns.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["variant"], r["seed"]) for r in rows] == [("mlp", "0"), ("mlp", "1"), ("gnn", "0")]
    assert all(np.isfinite(float(r["final_return"])) for r in rows)
    results = sweep.collect(out, ["gnn", "mlp"])
    assert list(results) == ["gnn", "mlp"] and results["mlp"]["curves"].shape == (2, 2)
    logs = []
    sweep.run_sweep(["mlp"], [0], out, common, log=logs.append)
    assert logs == ["[sweep] mlp seed 0: finished, skipped"]
    larger = tiny_args(iterations=3)
    assert sweep.resume_args(larger, out / "mlp" / "seed_0")[-2:] == ["--total-steps", "96"]
    sweep.run_sweep(["mlp"], [0], out, larger, log=lambda *_: None)
    _, rows = read_csv(out / "mlp" / "seed_0" / "metrics.csv")
    assert [r["iteration"] for r in rows] == [1, 2, 3]  # the finished run went on to the larger budget


def test_sweep_final_return_and_bands():
    sweep = load_script("sweep_baselines")
    rows = [{"reference_mean_return": v, "mean_return": 9.0, "env_steps": 10.0 * i}
            for i, v in enumerate([np.nan, 1.0, 2.0, 3.0, 5.0])]
    assert sweep.final_return(rows, 0.1) == 5.0
    assert sweep.final_return(rows, 0.4) == 4.0
    assert np.isnan(sweep.final_return(rows[:1], 0.5))
    assert sweep.final_return(rows, 0.4, "mean_return") == 9.0
    value, at = sweep.last_evaluation(rows)
    assert np.isnan(value) and at is None
    rows[1]["eval_return"], rows[3]["eval_return"], rows[4]["eval_return"] = 7.0, 8.0, np.nan
    assert sweep.last_evaluation(rows) == (8.0, 30)
    mean, std = sweep._mean_std([1.0, 3.0, np.nan])
    assert (mean, std) == (2.0, pytest.approx(np.sqrt(2.0)))


def test_sweep_report_says_when_runs_end_at_different_env_steps(tmp_path):
    """Runs cut by a time limit end at different env steps: the table gives each run's, and the
    report says the final returns are not comparable yet. A run with the reference's figure is
    scored by it (not by ``mean_return``) with its last evaluation beside it; a run written
    before that column existed falls back to ``mean_return``."""
    sweep = load_script("sweep_baselines")
    run = tmp_path / "mlp" / "seed_0"
    run.mkdir(parents=True)
    lines = ["iteration,env_steps,reference_mean_return,mean_return,eval_return"] + [
        f"{i + 1},{32 * (i + 1)},{float(i)},{10.0 + i},{20.0 + i if i == 1 else ''}" for i in range(4)]
    (run / "metrics.csv").write_text("\n".join(lines) + "\n")
    run = tmp_path / "gnn" / "seed_0"
    run.mkdir(parents=True)
    lines = ["iteration,env_steps,mean_return"] + [f"{i + 1},{32 * (i + 1)},{float(i)}" for i in range(2)]
    (run / "metrics.csv").write_text("\n".join(lines) + "\n")
    logs = []
    results = sweep.report(tmp_path, ["mlp", "gnn"], log=logs.append)
    assert results["mlp"]["columns"] == ["reference_mean_return"] and results["gnn"]["columns"] == ["mean_return"]
    table = (tmp_path / "final_returns.md").read_text()
    assert "| mlp | `--model.arch mlp` | 3.00 ± 0.00 | 1 | 3.00 | 21.00 (64) | 128 |" in table
    assert "| gnn | `--model.arch gnn` | 1.00 ± 0.00 | 1 | 1.00 | - | 64 |" in table
    assert any("different env steps (64 to 128)" in line for line in logs)


def test_real_env_observations_carry_the_robots_trees():
    """The real env's parent table (read by the GNN and the augmentation, `Obs.limb_parent`)
    is each robot's own tree in token order, padded with -1 (host side: no MJX compile; the
    trainer's real-env rollout, which passes it on, is tests/test_regression.py's ft run)."""
    from mmjax.envs import EnvConfig, make_env
    from mmjax.envs.observations import token_tables
    from unimals.robot import load_robot_dir

    robots = load_robot_dir(REPO / "tests" / "robots")
    env = make_env(robots, EnvConfig(), "ft", 2)
    table = token_tables(env.template).limb_parent
    assert table.shape == (2, env.max_limbs) and table.dtype == np.int32
    for k, robot in enumerate(robots):
        assert list(table[k, : len(robot.limbs)]) == [limb.parent for limb in robot.limbs]
        assert (table[k, len(robot.limbs):] == -1).all()
    assert any(len(robot.children(0)) > 1 for robot in robots)  # a tree the augmentation reorders


def test_finetune_vs_scratch_reads_the_reference_figure_and_the_steps_to_a_level(tmp_path):
    """experiments/finetune_vs_scratch.py's comparison on two written runs: the curves are the
    reference's figure (not ``mean_return``, set here to a decoy that would reach the level at
    once), smoothed; the level defaults to 80 % of the way from scratch's first to its best
    smoothed value, and the ratio is scratch's env steps to the level over the fine-tuned run's."""
    script = load_script("finetune_vs_scratch")
    ref = {"scratch": [np.nan, np.nan, 0.0, 2.0, 4.0, 6.0, 8.0, 10.0],
           "fine-tune": [np.nan, 6.0, 8.0, 9.0, 10.0, 10.0, 10.0, 10.0]}
    for name, values in ref.items():
        run = tmp_path / name
        run.mkdir()
        lines = ["iteration,env_steps,reference_mean_return,mean_return"] + [
            f"{i + 1},{100 * (i + 1)},{'' if np.isnan(v) else v},100.0" for i, v in enumerate(values)]
        (run / "metrics.csv").write_text("\n".join(lines) + "\n")
    result = script.compare(tmp_path / "scratch", tmp_path / "fine-tune", tmp_path, smooth_k=1)
    assert result["level"] == pytest.approx(8.0)  # 0 + 0.8 * (10 - 0)
    assert result["steps_to_level"] == {"scratch": 700.0, "fine-tune": 300.0}
    assert result["sample_efficiency_ratio"] == pytest.approx(700 / 300)
    assert result["final"] == {"scratch": 10.0, "fine-tune": 10.0}
    assert (tmp_path / "finetune_vs_scratch.png").stat().st_size > 0
    assert json.loads((tmp_path / "finetune_vs_scratch.json").read_text())["steps_to_level"]["scratch"] == 700.0
    smoothed = script.compare(tmp_path / "scratch", tmp_path / "fine-tune", tmp_path, smooth_k=2, level=5.0)
    assert smoothed["steps_to_level"] == {"scratch": 600.0, "fine-tune": 200.0}  # (4 + 6) / 2; 6 alone
