"""``python -m mmjax.train``: the MetaMorph PPO trainer (arrives with the trainer issue).

Until then this entry point loads the bundled robots, builds their padded template and says so,
so the README's first command already exercises the install and the robot pipeline.
"""

from __future__ import annotations

import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    from mmjax.template import build_template
    from unimals.robot import load_robot_dir

    robots_dir = Path(__file__).resolve().parents[1] / "unimals" / "data" / "train"
    robots = load_robot_dir(robots_dir)
    summary = build_template(robots).summary()
    print(f"loaded {len(robots)} bundled robots from {robots_dir}; padded template: "
          f"{summary['template_bodies']} bodies, {summary['template_dofs']} hinge dofs, "
          f"{summary['contact_pairs']} contact pairs")
    print("training arrives with the trainer issue (PPO + Transformer); nothing is trained yet.")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
