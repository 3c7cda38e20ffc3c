"""Compare a robot folder with the unimals_100 benchmark training robots.

    python experiments/robot_stats.py unimals/data/train [--benchmark ../shared/unimals_100/train]
                                      [--markdown]

For each folder (``xml/*.xml`` + optional ``metadata/*.json``) it prints min-max, mean and
median of: limbs (torso excluded), DoF, tree depth (limb generations), limbs on the torso,
mirrored pairs (metadata ``symmetric_limbs``), contact excludes, total mass (kg) and standing
height (torso z in the file). Quantities come from MuJoCo's compile of each file. The benchmark
column is left out when the benchmark folder is absent.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import mujoco
import numpy as np

DEFAULT_BENCH = Path(__file__).resolve().parents[1] / ".." / "shared" / "unimals_100" / "train"
QUANTITIES = (
    ("limbs", "limbs (torso excluded)"),
    ("dof", "DoF"),
    ("depth", "tree depth (limb generations)"),
    ("torso_children", "limbs on the torso"),
    ("pairs", "mirrored pairs"),
    ("excludes", "contact excludes"),
    ("mass", "total mass (kg)"),
    ("height", "standing height: torso z (m)"),
)


def robot_stats(xml_path: Path) -> dict[str, float]:
    model = mujoco.MjModel.from_xml_path(str(xml_path))
    torso = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "torso/0")
    depth = np.zeros(model.nbody, dtype=int)
    for b in range(torso + 1, model.nbody):
        depth[b] = depth[model.body_parentid[b]] + 1
    meta_path = xml_path.parent.parent / "metadata" / (xml_path.stem + ".json")
    pairs = float("nan")
    if meta_path.exists():
        pairs = len(json.loads(meta_path.read_text()).get("symmetric_limbs", []))
    return {
        "limbs": model.nbody - 1 - torso,
        "dof": model.njnt - 1,
        "depth": int(depth.max()),
        "torso_children": int(sum(model.body_parentid[b] == torso for b in range(model.nbody) if b != torso)),
        "pairs": pairs,
        "excludes": model.nexclude,
        "mass": float(model.body_mass.sum()),
        "height": float(model.body_pos[torso][2]),
    }


def folder_stats(folder: Path) -> dict[str, np.ndarray]:
    files = sorted((folder / "xml").glob("*.xml")) or sorted(folder.glob("*.xml"))
    if not files:
        raise SystemExit(f"no robot XML files in {folder}")
    rows = [robot_stats(f) for f in files]
    return {k: np.array([r[k] for r in rows], dtype=float) for k, _ in QUANTITIES}


def summary(a: np.ndarray, integer: bool) -> str:
    a = a[~np.isnan(a)]
    if len(a) == 0:
        return "n/a"
    f = (lambda v: f"{v:.0f}") if integer else (lambda v: f"{v:.2f}")
    return f"{f(a.min())}-{f(a.max())}, mean {a.mean():.2f}, median {f(np.median(a))}"


def histogram(a: np.ndarray) -> str:
    vals, counts = np.unique(a[~np.isnan(a)].astype(int), return_counts=True)
    return " ".join(f"{v}:{c}" for v, c in zip(vals, counts))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--benchmark", type=Path, default=DEFAULT_BENCH)
    ap.add_argument("--hist", action="store_true", help="also print histograms of integer counts")
    args = ap.parse_args(argv)

    cols = [(str(args.folder), folder_stats(args.folder))]
    if args.benchmark.is_dir():
        cols.insert(0, ("benchmark " + str(args.benchmark.name), folder_stats(args.benchmark)))
    else:
        print(f"(benchmark folder {args.benchmark} absent: only {args.folder} is shown)")
    header = "| quantity | " + " | ".join(f"{name} (n={len(s['limbs'])})" for name, s in cols) + " |"
    print(header)
    print("|" + " --- |" * (len(cols) + 1))
    for key, label in QUANTITIES:
        integer = key not in ("mass", "height")
        print(f"| {label} | " + " | ".join(summary(s[key], integer) for _, s in cols) + " |")
    if args.hist:
        for key, label in QUANTITIES:
            if key in ("mass", "height"):
                continue
            print(f"| {label} histogram | " + " | ".join(histogram(s[key]) for _, s in cols) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
