"""Where the tests find the 100 benchmark robots (read-only, not part of the project): the folder
named by MMJAX_BENCH_ROBOTS, else ../shared/unimals_100/train beside the repository. The tests
that read them skip when the folder is absent."""

from __future__ import annotations

import os
from pathlib import Path

DEFAULT = Path(__file__).resolve().parents[2] / "shared" / "unimals_100" / "train"
BENCHMARK = Path(os.environ.get("MMJAX_BENCH_ROBOTS") or DEFAULT)
REASON = f"benchmark robots not at {BENCHMARK} (set MMJAX_BENCH_ROBOTS to their folder)"
