"""mmjax: MetaMorph universal controllers, trained end to end on device with JAX and MJX."""

import contextlib as _contextlib
import io as _io
import os as _os

# XLA's CPU fusion emitters compile MJX's body-tree kinematics of some templates into code ~400x
# slower than XLA's older CPU fusion path, and slow every CPU compile (BENCHMARKS.md, "CPU: XLA
# fusion emitters"). The flag only reaches the CPU backend and must be set before JAX starts;
# a user's own setting of it in XLA_FLAGS wins.
_FLAG = "--xla_cpu_use_fusion_emitters"
if _FLAG not in _os.environ.get("XLA_FLAGS", ""):
    _os.environ["XLA_FLAGS"] = f"{_os.environ.get('XLA_FLAGS', '')} {_FLAG}=false".strip()

# MJX prints "Failed to import warp" to stdout when the optional Warp backend is absent; keep
# stdout clean for machine-readable output (--json). We use MJX's JAX backend only.
with _contextlib.redirect_stdout(_io.StringIO()):
    from mujoco import mjx as _mjx  # noqa: F401
