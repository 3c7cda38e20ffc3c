"""mmjax: MetaMorph universal controllers, trained end to end on device with JAX and MJX."""

import contextlib as _contextlib
import io as _io

# MJX prints "Failed to import warp" to stdout when the optional Warp backend is absent; keep
# stdout clean for machine-readable output (--json). We use MJX's JAX backend only.
with _contextlib.redirect_stdout(_io.StringIO()):
    from mujoco import mjx as _mjx  # noqa: F401
