"""mmjax: MetaMorph universal controllers, trained end to end on device with JAX and MJX."""

import contextlib as _contextlib
import importlib.metadata as _metadata
import io as _io
import os as _os

_FLAG = "--xla_cpu_use_fusion_emitters"
# jaxlib releases whose XLA knows the flag (0.11.2 aborts at start on an unknown XLA flag).
_FLAG_KNOWN = ("0.9.", "0.10.")


def _with_cpu_flags(xla_flags: str, jaxlib_version: str) -> str:
    """XLA_FLAGS plus ``--xla_cpu_use_fusion_emitters=false`` where this jaxlib knows the flag and
    the user has not set it. XLA's CPU fusion emitters compile MJX's body-tree kinematics of some
    templates into far slower code than XLA's older CPU fusion path, and lengthen every CPU
    compile (docs/cpu.md); the flag only reaches the CPU backend."""
    if _FLAG in xla_flags or not jaxlib_version.startswith(_FLAG_KNOWN):
        return xla_flags
    return f"{xla_flags} {_FLAG}=false".strip()


try:  # XLA reads the flags once, when JAX starts: before anything runs in JAX.
    _os.environ["XLA_FLAGS"] = _with_cpu_flags(_os.environ.get("XLA_FLAGS", ""), _metadata.version("jaxlib"))
except _metadata.PackageNotFoundError:
    pass

# MJX prints "Failed to import warp" to stdout when the optional Warp backend is absent; keep
# stdout clean for machine-readable output (--json). We use MJX's JAX backend only.
with _contextlib.redirect_stdout(_io.StringIO()):
    from mujoco import mjx as _mjx  # noqa: F401
