"""The scripts of `experiments/` as modules, for the tests of their functions: they are files run
by path, not a package, so they are loaded from theirs."""

from __future__ import annotations

import importlib.util
from pathlib import Path

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def load_script(name: str):
    """``experiments/NAME.py``, executed as the module ``NAME``."""
    spec = importlib.util.spec_from_file_location(name, EXPERIMENTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
