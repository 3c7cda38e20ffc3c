"""The import direction of `docs/architecture.md`: every module has a layer of its own and imports
(anywhere in its source, function-level imports included) only modules of lower layers, so no
two modules import each other, directly or round a loop. Source only, nothing is imported or
compiled."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# Lowest first, one module per layer: the order of docs/architecture.md, "Import direction".
LAYERS: list[str] = [
    "unimals",
    "unimals.design_space",
    "unimals.robot",
    "unimals.state",
    "unimals.writer",
    "unimals.reader",
    "unimals.generator",
    "unimals.mutations",
    "unimals.variants",
    "unimals.generate",
    "unimals.show",
    "mmjax",
    "mmjax.errors",
    "mmjax.files",
    "mmjax.config",
    "mmjax.template",
    "mmjax.physics",
    "mmjax.equivalence",
    "mmjax.envs.observations",
    "mmjax.envs.terrain",
    "mmjax.envs.core",
    "mmjax.envs.augment",
    "mmjax.envs.toy",
    "mmjax.envs.terrain_check",
    "mmjax.envs",
    "mmjax.envs.__main__",
    "mmjax.checkpoint",
    "mmjax.metrics",
    "mmjax.ffn",
    "mmjax.model",
    "mmjax.brax_env",
    "mmjax.ppo",
    "mmjax.policy",
    "mmjax.finetune",
    "mmjax.rollout",
    "mmjax.parallel",
    "mmjax.run",
    "mmjax.loop",
    "mmjax.train",
    "mmjax.eval",
    "mmjax.render",
    "mmjax.analysis",
]


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


SOURCES = sorted([*REPO.glob("mmjax/**/*.py"), *REPO.glob("unimals/**/*.py")])
MODULES = {module_name(f) for f in SOURCES}


def _is_main_block(node) -> bool:
    """``if __name__ == "__main__":``: the code of a module run as a script (``python -m``)."""
    test = node.test if isinstance(node, ast.If) else None
    return (isinstance(test, ast.Compare) and isinstance(test.left, ast.Name) and test.left.id == "__name__"
            and any(isinstance(c, ast.Constant) and c.value == "__main__" for c in test.comparators))


def imports_of(path: Path) -> set[str]:
    """The project modules a file imports, anywhere but in its ``__main__`` block: that block
    runs only when the file is the script (module ``__main__``), so what it imports never
    imports the module back (`python -m mmjax.template check` dispatches to the checker above
    the template this way). ``from mmjax import physics`` counts as mmjax.physics."""
    tree = ast.parse(path.read_text())
    skip = {id(n) for block in ast.walk(tree) if _is_main_block(block) for n in ast.walk(block)}
    out = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in MODULES else node.module
                     for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        out.update(n for n in names if n.split(".")[0] in ("mmjax", "unimals"))
    return out


def test_modules_import_only_downwards():
    assert SOURCES
    unplaced, upward = sorted(MODULES - set(LAYERS)), []
    for f in SOURCES:
        me = module_name(f)
        if me not in LAYERS:
            continue
        for dep in sorted(imports_of(f)):
            if dep not in LAYERS:
                unplaced.append(dep)
            elif LAYERS.index(dep) > LAYERS.index(me):
                upward.append(f"{me} (layer {LAYERS.index(me)}) imports {dep} (layer {LAYERS.index(dep)})")
    assert not unplaced, f"modules without a layer (add them to docs/architecture.md and LAYERS): {sorted(set(unplaced))}"
    assert not upward, "imports against the direction of docs/architecture.md:\n  " + "\n  ".join(upward)


def test_a_planted_upward_import_is_caught(tmp_path):
    """The check itself: an import of a higher layer inside a function is found; one in a
    ``__main__`` block is not an import of the module."""
    src = tmp_path / "m.py"
    src.write_text("def f():\n    from mmjax import train\n\nif __name__ == '__main__':\n    import mmjax.eval\n")
    assert imports_of(src) == {"mmjax.train"}


def test_import_turns_off_cpu_fusion_emitters_and_keeps_the_users_flags():
    """``import mmjax`` adds --xla_cpu_use_fusion_emitters=false to XLA_FLAGS (BENCHMARKS.md, "CPU:
    XLA fusion emitters") where the installed jaxlib knows the flag, keeps the flags already there,
    and leaves a user's own setting alone; a jaxlib that does not know it (0.11.2 aborts on it) is
    left without it."""
    import importlib.metadata
    import os
    import subprocess
    import sys

    import mmjax

    code = "import mmjax, os; print(os.environ.get('XLA_FLAGS', ''))"
    root = Path(__file__).resolve().parents[1]

    def flags_after_import(xla_flags):
        env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
        if xla_flags is not None:
            env["XLA_FLAGS"] = xla_flags
        out = subprocess.run([sys.executable, "-c", code], env=env, cwd=root, capture_output=True, text=True,
                             check=True)
        return out.stdout.split()

    off = "--xla_cpu_use_fusion_emitters=false"
    known = importlib.metadata.version("jaxlib").startswith(("0.9.", "0.10."))
    assert flags_after_import(None) == ([off] if known else [])
    assert flags_after_import("--xla_force_host_platform_device_count=2") == (
        ["--xla_force_host_platform_device_count=2"] + ([off] if known else []))
    assert flags_after_import("--xla_cpu_use_fusion_emitters=true") == ["--xla_cpu_use_fusion_emitters=true"]
    assert mmjax._with_cpu_flags("--a=1", "0.9.2") == "--a=1 " + off
    assert mmjax._with_cpu_flags("--a=1", "0.11.2") == "--a=1"
