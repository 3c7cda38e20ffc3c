"""How much smaller the template gets if the robots are split into G groups, each its own template.

    python experiments/template_groups.py --robots ../shared/unimals_100/train [--groups 1 2 3 4 6]

The padded env steps every env at the template's size (its slots, hinge dofs and self-collision
pairs), whatever robot it runs. G templates, each over a group of robots, would each be the
union of fewer trees. This prints, for each G, two partitions into groups of equal size and the
layout of each group's template (`mmjax.template.make_layout`, no MuJoCo compile):

* ``greedy``: robots taken from the most hinges to the fewest, each into the group whose union
  of (slot, hinge axis) in the full template grows least (ties: the smaller group);
* ``by dofs``: robots sorted by their own hinge count, cut into G consecutive runs.

A robot's cost in the padded env grows with the template's dofs (mass matrix ~ nv^2, the
solver's rows x nv); the env-weighted mean dofs over groups against the single template's is
the bound on what the lever can save, before it is built.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from mmjax.template import make_layout  # noqa: E402
from unimals.robot import load_robot_dir  # noqa: E402


def layout_size(layout) -> dict:
    return dict(slots=layout.num_slots, dofs=sum(len(x) for x in layout.letters),
                self_pairs=len(layout.self_pairs), pair_cap=layout.max_geom_pairs)


def greedy_groups(robots, full, num_groups: int) -> list[list[int]]:
    hinges = [{(s, j.axis_letter) for s, limb in zip(full.tree.slot_of[k], r.limbs) for j in limb.joints}
              for k, r in enumerate(robots)]
    cap = -(-len(robots) // num_groups)
    groups: list[list[int]] = [[] for _ in range(num_groups)]
    unions: list[set] = [set() for _ in range(num_groups)]
    for k in sorted(range(len(robots)), key=lambda k: -len(hinges[k])):
        open_groups = [g for g in range(num_groups) if len(groups[g]) < cap]
        g = min(open_groups, key=lambda g: (len(unions[g] | hinges[k]) - len(unions[g]), len(groups[g])))
        groups[g].append(k)
        unions[g] |= hinges[k]
    return groups


def dof_groups(robots, num_groups: int) -> list[list[int]]:
    cap = -(-len(robots) // num_groups)
    order = sorted(range(len(robots)), key=lambda k: sum(len(limb.joints) for limb in robots[k].limbs))
    return [order[i * cap:(i + 1) * cap] for i in range(num_groups)]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", required=True)
    p.add_argument("--groups", type=int, nargs="+", default=[1, 2, 3, 4, 6])
    args = p.parse_args(argv)
    robots = load_robot_dir(args.robots)
    too_many = [g for g in args.groups if not 1 <= g <= len(robots)]
    if too_many:
        p.error(f"--groups {too_many}: each G must be between 1 and the {len(robots)} robots")
    full_layout = make_layout(robots)
    full = layout_size(full_layout)
    own = np.mean([sum(len(limb.joints) for limb in r.limbs) for r in robots])
    print(f"{len(robots)} robots, own hinge dofs mean {own:.1f}; one template: {full}")
    print("| G | partition | robots per group | template dofs per group | self pairs per group | "
          "mean dofs (robot-weighted) / one template's |")
    print("| --- | --- | --- | --- | --- | --- |")
    for G in args.groups:
        for name, groups in (("greedy", greedy_groups(robots, full_layout, G)), ("by dofs", dof_groups(robots, G))):
            name = "one template" if G == 1 else name
            sizes = [layout_size(make_layout([robots[k] for k in g])) for g in groups]
            mean = sum(len(g) * s["dofs"] for g, s in zip(groups, sizes)) / len(robots)
            print(f"| {G} | {name} | {' / '.join(str(len(g)) for g in groups)} | "
                  f"{' / '.join(str(s['dofs']) for s in sizes)} | {' / '.join(str(s['self_pairs']) for s in sizes)} | "
                  f"{mean:.1f} / {full['dofs']} = {mean / full['dofs']:.2f} |")
            if G == 1:
                break
    return 0


if __name__ == "__main__":
    sys.exit(main())
