"""Analysis of a trained MetaMorph policy (the paper's attention and position-embedding figures).

    python -m mmjax.analysis runs/ft --robot gen-0-3 [--robots DIR] [--task ft] [--steps 1000]
        [--at 0 250 500 750] [--net actor] [--out DIR]

For one robot the policy is rolled out for one episode (`mmjax.eval.rollout_trajectory`,
deterministic unless ``--stochastic``) and the attention matrices of every step are read back
(`mmjax.model.attention_weights`, a deterministic forward over the observations the policy
saw). Written to ``--out`` (default RUN/analysis/ROBOT):

* ``stable_rank.png`` / ``.csv``: the stable rank ``sum_i s_i^2 / max_i s_i^2`` (s = singular
  values) of each layer's attention matrix over the robot's real tokens, averaged over heads,
  along the episode. 1 = every token attends the same way (one "synergy"); n (the number of
  limbs) = each token attends differently (an identity-like pattern). The paper reads low
  values as limbs being coordinated in a few groups.
* ``attention.png``: the head-averaged attention maps (query row, key column) of every layer at
  the steps ``--at``.
* ``position_similarity.png``: cosine similarity between the learned position embeddings of
  the token slots (actor and critic), the paper's check of what positions encode.

`plot_zero_shot` draws the zero-shot comparison (bars per robot set and policy, CI error bars)
of `experiments/zero_shot.py` and `experiments/notebooks/zero_shot.ipynb`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mmjax.errors import UserError, reports_user_errors
from mmjax.eval import make_eval_env, policy_and_robots, robots_named, rollout_trajectory
from mmjax.files import write_csv, write_json
from mmjax.metrics import pyplot
from mmjax.model import RobotStructure, attention_weights, sinusoidal_positions


class AnalysisError(UserError):
    """An analysis the policy does not support (no attention, no position table)."""


# --------------------------------------------------------------------------------------------
# Numbers
# --------------------------------------------------------------------------------------------


def stable_rank(a) -> np.ndarray:
    """sum(s^2) / max(s^2) of the matrices in the last two axes of `a` (batched; float64);
    the squared Frobenius norm over the squared spectral norm, between 1 and min(m, n). A zero
    matrix gives NaN."""
    a = np.asarray(a, np.float64)
    s = np.linalg.svd(a, compute_uv=False)
    top = s[..., 0] ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(top > 0, np.sum(s**2, axis=-1) / np.where(top > 0, top, 1.0), np.nan)


def real_tokens(obs_padding_mask, attended_length: int | None = None) -> np.ndarray:
    """Indices of a sample's real tokens, plus the context token (appended after the L slots)
    when the network has one (attention over L + 1 tokens)."""
    mask = np.asarray(obs_padding_mask, bool)
    idx = np.nonzero(~mask)[0]
    if attended_length is not None and attended_length > mask.shape[-1]:
        idx = np.concatenate([idx, np.arange(mask.shape[-1], attended_length)])
    return idx


def episode_attention(policy, traj: dict, env: int = 0) -> dict[str, list[np.ndarray]]:
    """{"actor"|"critic": [(T, H, n, n) per layer]}: the attention over env `env`'s real tokens
    at every step of its episode in a `rollout_trajectory` (steps after the episode's end are
    left out), from one jitted deterministic forward over the T recorded observations."""
    cfg = policy.config.model
    if cfg.arch != "metamorph":
        raise AnalysisError(f"{policy.name}: arch {cfg.arch} has no attention")
    alive = np.asarray(traj["alive"][:, env], bool)
    T = int(alive.sum())
    tokens = jnp.asarray(traj["tokens"][:T, env])
    mask = jnp.broadcast_to(jnp.asarray(traj["obs_padding_mask"][env]), (T, cfg.max_limbs))
    hfield = jnp.asarray(traj["hfield"][:T, env]) if cfg.uses_hfield else None
    structure = RobotStructure(jnp.full((T,), int(traj["robot_idx"][env]), jnp.int32),
                               jnp.broadcast_to(jnp.asarray(traj["limb_parent"][env]), (T, cfg.max_limbs)))
    fn = jax.jit(lambda p, t, m, h, s: attention_weights(policy.model, p, t, m, h, s))
    att = jax.device_get(fn(policy.params, tokens, mask, hfield, structure))
    out = {}
    for net, layers in att.items():
        idx = real_tokens(traj["obs_padding_mask"][env], layers[0].shape[-1])
        out[net] = [np.asarray(a)[:, :, idx][:, :, :, idx] for a in layers]
    return out


def attention_stable_ranks(layers: list[np.ndarray]) -> np.ndarray:
    """(T, num_layers): each layer's stable rank at each step, averaged over heads."""
    return np.stack([stable_rank(a).mean(axis=1) for a in layers], axis=1)


def position_embeddings(policy, net: str = "actor") -> np.ndarray:
    """(L, d) position table of a network: the learned one, or the fixed sinusoidal one."""
    cfg = policy.config.model
    if cfg.pos_embedding == "learnt":
        return np.asarray(policy.params["params"][net]["pos_embedding"])
    if cfg.pos_embedding == "abs":
        return np.asarray(sinusoidal_positions(cfg.max_limbs, cfg.d_model))
    raise AnalysisError(f"{policy.name}: pos_embedding {cfg.pos_embedding!r} has no position table")


def cosine_similarity(x) -> np.ndarray:
    """(n, n) cosine similarity of the rows of x."""
    x = np.asarray(x, np.float64)
    unit = x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-12)
    return unit @ unit.T


# --------------------------------------------------------------------------------------------
# Plots
# --------------------------------------------------------------------------------------------


def plot_stable_rank(ranks: np.ndarray, path, title: str = "", num_tokens: int | None = None) -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 3.8))
    for i in range(ranks.shape[1]):
        ax.plot(np.arange(len(ranks)), ranks[:, i], label=f"layer {i}", lw=1.2)
    if num_tokens:
        ax.axhline(num_tokens, color="grey", ls="--", lw=0.8, label=f"{num_tokens} tokens (max)")
    ax.set_xlabel("control step")
    ax.set_ylabel("stable rank of attention")
    ax.set_ylim(bottom=0.9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def plot_attention_maps(layers: list[np.ndarray], steps: list[int], labels: list[str], path, title: str = "") -> Path:
    """Rows = layers, columns = steps; head-averaged maps, rows = queries, columns = keys."""
    plt = pyplot()
    L, S = len(layers), len(steps)
    fig, axes = plt.subplots(L, S, figsize=(2.6 * S + 1, 2.5 * L + 0.6), squeeze=False)
    im = None
    for i, a in enumerate(layers):
        for j, t in enumerate(steps):
            ax = axes[i, j]
            im = ax.imshow(a[t].mean(axis=0), vmin=0.0, vmax=1.0, cmap="viridis")
            ax.set_xticks(range(len(labels)), labels, rotation=90, fontsize=6)
            ax.set_yticks(range(len(labels)), labels, fontsize=6)
            if i == 0:
                ax.set_title(f"step {t}", fontsize=9)
            if j == 0:
                ax.set_ylabel(f"layer {i}", fontsize=9)
    fig.colorbar(im, ax=axes, shrink=0.8, label="attention")
    fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def plot_similarity(matrices: dict[str, np.ndarray], path, title: str = "", num_real: int | None = None) -> Path:
    plt = pyplot()
    fig, axes = plt.subplots(1, len(matrices), figsize=(4.4 * len(matrices) + 0.8, 4), squeeze=False)
    im = None
    for ax, (name, m) in zip(axes[0], matrices.items()):
        im = ax.imshow(m, vmin=-1.0, vmax=1.0, cmap="RdBu_r")
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("token slot")
        ax.set_ylabel("token slot")
        if num_real is not None and num_real < len(m):  # slots beyond the trained robots' sizes
            ax.axvline(num_real - 0.5, color="k", lw=0.6, ls=":")
            ax.axhline(num_real - 0.5, color="k", lw=0.6, ls=":")
    fig.colorbar(im, ax=axes, shrink=0.85, label="cosine similarity")
    fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def plot_zero_shot(rows: list[dict], labels: list[str], sets: list[str], path, title: str = "") -> Path:
    """The zero-shot bar plot: one group of bars per robot set, one bar per policy (`labels`),
    95% CI error bars; where a set is named ``train`` (the policy's own training robots), each
    policy's figure there is also drawn across the plot as its reference line. `rows` are dicts
    with label, set, return_mean, return_ci_low and return_ci_high
    (`mmjax.eval.EvalResult.summary` plus label and set)."""
    plt = pyplot()
    width = 0.8 / max(1, len(labels))
    fig, ax = plt.subplots(figsize=(1.4 * len(sets) * max(1, len(labels)) ** 0.5 + 2, 4))
    x = np.arange(len(sets))
    for i, label in enumerate(labels):
        by_set = {r["set"]: r for r in rows if r["label"] == label}
        mean = np.array([by_set[s]["return_mean"] for s in sets])
        lo = mean - np.array([by_set[s]["return_ci_low"] for s in sets])
        hi = np.array([by_set[s]["return_ci_high"] for s in sets]) - mean
        bars = ax.bar(x + (i - (len(labels) - 1) / 2) * width, mean, width, yerr=[lo, hi], capsize=3, label=label)
        if "train" in by_set:
            ax.axhline(by_set["train"]["return_mean"], color=bars.patches[0].get_facecolor(), ls="--", lw=0.9)
    ax.set_xticks(x, sets, rotation=20)
    ax.set_ylabel("episode return (mean over robots)")
    ax.axhline(0, color="k", lw=0.6)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return Path(path)


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------


def analyse(policy, robot, task: str | None, steps: int, at: list[int] | None, out_dir: Path, *, seed: int = 0,
            deterministic: bool = True, net: str = "actor", out=print) -> dict:
    """Roll out `robot`, write the three figures and the stable-rank table; returns a summary."""
    out_dir.mkdir(parents=True, exist_ok=True)
    env = make_eval_env(policy, [robot], task, num_envs=1)
    traj = rollout_trajectory(policy, env, np.zeros(1, np.int32), steps, seed=seed, deterministic=deterministic)
    att = episode_attention(policy, traj, 0)[net]
    T = att[0].shape[0]
    ranks = attention_stable_ranks(att)
    n = att[0].shape[-1]
    names = ["torso" if i == 0 else limb.name.replace("limb/", "l") for i, limb in enumerate(robot.limbs)]
    labels = (names + ["ctx"])[:n]
    title = f"{policy.name}, {net}, {robot.name} on {env.task}"
    plot_stable_rank(ranks, out_dir / "stable_rank.png", title, num_tokens=n)
    write_csv(out_dir / "stable_rank.csv", ["step"] + [f"layer_{i}" for i in range(ranks.shape[1])],
              ([t, *map(float, r)] for t, r in enumerate(ranks)))
    at = sorted({min(max(0, t), T - 1) for t in (at or np.linspace(0, T - 1, 4).astype(int).tolist())})
    plot_attention_maps(att, at, labels, out_dir / "attention.png", title)
    summary = {"policy": policy.name, "robot": robot.name, "task": env.task, "net": net, "steps": T,
               "tokens": n, "stable_rank_mean": [float(x) for x in ranks.mean(axis=0)], "attention_steps": at}
    try:
        sims = {f"{k} position embedding": cosine_similarity(position_embeddings(policy, k)) for k in ("actor", "critic")}
        plot_similarity(sims, out_dir / "position_similarity.png", f"{policy.name}: {policy.config.model.pos_embedding}")
        summary["position_similarity"] = str(out_dir / "position_similarity.png")
    except AnalysisError as e:
        out(f"no position similarity: {e}")
    write_json(out_dir / "summary.json", summary)
    return summary


@reports_user_errors
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mmjax.analysis", description=__doc__.split("\n\n")[0])
    p.add_argument("run", help="training run folder, or one checkpoint RUN/checkpoints/STEP")
    p.add_argument("--step", type=int, default=None)
    p.add_argument("--robots", default=None, help="robot folder; default: the run's training robots")
    p.add_argument("--robot", default=None, help="robot name; default: the folder's first")
    p.add_argument("--task", default=None)
    p.add_argument("--steps", type=int, default=1000, help="episode steps at most")
    p.add_argument("--at", type=int, nargs="*", default=None, help="steps of the attention maps (default: 4 spread)")
    p.add_argument("--net", choices=("actor", "critic"), default="actor")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stochastic", action="store_true")
    p.add_argument("--out", default=None, help="output folder; default RUN/analysis/ROBOT")
    args = p.parse_args(argv)
    if args.steps < 1:
        p.error("--steps must be >= 1")

    policy, robots_dir, robots = policy_and_robots(args.run, args.step, args.robots)
    robot = robots_named(robots, [args.robot], robots_dir)[0] if args.robot else robots[0]
    out_dir = Path(args.out) if args.out else policy.run_dir / "analysis" / robot.name
    summary = analyse(policy, robot, args.task, args.steps, args.at, out_dir, seed=args.seed,
                      deterministic=not args.stochastic, net=args.net)
    print(json.dumps(summary, indent=2))
    print(f"wrote {out_dir}/stable_rank.png, attention.png, position_similarity.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
