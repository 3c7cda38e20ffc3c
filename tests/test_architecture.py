"""The import direction of `docs/architecture.md`: a module imports (anywhere in its source,
function-level imports included) only modules of its own layer or of lower layers. Source only,
nothing is imported or compiled."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# Lowest first; the order of docs/architecture.md, "Import direction".
LAYERS: list[tuple[str, ...]] = [
    ("unimals",),
    ("mmjax", "mmjax.template", "mmjax.equivalence"),
    ("mmjax.physics",),
    ("mmjax.envs",),
    ("mmjax.config", "mmjax.checkpoint", "mmjax.metrics"),
    ("mmjax.model",),
    ("mmjax.brax_env",),
    ("mmjax.ppo",),
    ("mmjax.policy", "mmjax.testing"),
    ("mmjax.finetune",),
    ("mmjax.rollout", "mmjax.parallel"),
    ("mmjax.train",),
    ("mmjax.eval",),
    ("mmjax.render", "mmjax.analysis"),
]


def layer_of(module: str) -> int | None:
    """The layer of a module: its own entry, else its package's (mmjax.envs.core -> mmjax.envs);
    the bare package `mmjax` (its __init__) is layer 1."""
    parts = module.split(".")
    for n in range(len(parts), 0, -1):
        name = ".".join(parts[:n])
        for i, layer in enumerate(LAYERS):
            if name in layer and (n == len(parts) or name not in ("mmjax",)):
                return i
    return None


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        out.update(n for n in names if n.split(".")[0] in ("mmjax", "unimals"))
    return out


def test_modules_import_only_downwards():
    files = sorted([*REPO.glob("mmjax/**/*.py"), *REPO.glob("unimals/**/*.py")])
    assert files
    unplaced, upward = [], []
    for f in files:
        me = module_name(f)
        mine = layer_of(me)
        if mine is None:
            unplaced.append(me)
            continue
        for dep in sorted(imports_of(f)):
            theirs = layer_of(dep)
            if theirs is None:
                unplaced.append(dep)
            elif theirs > mine:
                upward.append(f"{me} (layer {mine}) imports {dep} (layer {theirs})")
    assert not unplaced, f"modules without a layer (add them to docs/architecture.md and LAYERS): {sorted(set(unplaced))}"
    assert not upward, "imports against the direction of docs/architecture.md:\n  " + "\n  ".join(upward)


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
