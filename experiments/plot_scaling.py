"""Scaling plots from `bench_env.py --json` files: env steps/s against the number of envs (one
line per variant) and against the number of robots K in the padded batch.

    python experiments/plot_scaling.py bench_out/env.json bench_out/scaling_k*.json --out scaling.png

Rows are read as written (variant, envs, robots, steps_per_s, compile_s); the left panel has
one line per (variant, K), the right panel one line per env count over the K values found.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path


def load_rows(paths) -> list[dict]:
    rows = []
    for path in paths:
        for row in json.loads(Path(path).read_text()):
            row.setdefault("robots", 1 if row["variant"].startswith("native") else None)
            rows.append(row)
    return rows


def plot(rows: list[dict], out: Path, title: str = "") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.2))
    by_line = defaultdict(list)
    for r in rows:
        by_line[(r["variant"], r["robots"])].append((r["envs"], r["steps_per_s"]))
    for (variant, k), pts in sorted(by_line.items(), key=lambda kv: (kv[0][0], kv[0][1] or 0)):
        pts.sort()
        label = "native, largest robot alone" if variant == "native" else f"{variant}, K = {k}"
        left.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=label)
    left.set(xscale="log", yscale="log", xlabel="envs", ylabel="env steps/s", title="vs batch size")
    left.legend(fontsize=8)
    by_envs = defaultdict(list)
    for r in rows:
        if r["variant"] != "native" and r["robots"]:
            by_envs[(r["variant"], r["envs"])].append((r["robots"], r["steps_per_s"], r["compile_s"]))
    for (variant, n), pts in sorted(by_envs.items()):
        if len({p[0] for p in pts}) < 2:
            continue
        pts.sort()
        right.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=f"{variant}, {n} envs")
        for k, sps, c in pts:
            right.annotate(f"compile {c:.0f} s", (k, sps), fontsize=7, textcoords="offset points", xytext=(4, 4))
    right.set(xscale="log", xlabel="robots K in the padded batch", ylabel="env steps/s", title="vs K")
    if right.lines:
        right.legend(fontsize=8)
    for ax in (left, right):
        ax.grid(alpha=0.3, which="both")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("json", nargs="+", help="bench_env.py --json files")
    p.add_argument("--out", default="scaling.png")
    p.add_argument("--title", default="")
    args = p.parse_args(argv)
    rows = load_rows(args.json)
    if not rows:
        raise SystemExit("no rows in the given files")
    print(f"wrote {plot(rows, Path(args.out), args.title)} from {len(rows)} rows")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
