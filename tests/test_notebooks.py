"""The notebooks of `experiments/notebooks`: stored without outputs, and executed top to bottom
on the CPU with nbclient in their CI size (``MMJAX_NOTEBOOK_TINY=1``: the smoke preset on the
two hand robots, three tiny iterations, 12- and 20-step episodes, 2 trials). quickstart.ipynb
trains the run that zero_shot.ipynb then evaluates (``MMJAX_NOTEBOOK_RUN``). Their kernels use
the suite's JAX compilation cache (tests/conftest.py), so the episode program of the
quickstart's video is not compiled again for the zero-shot notebook's attention analysis, and
the tiny run is tests/test_regression.py's smoke_ft run, whose process (started after this
module) loads the notebook's compiled training programs. Rendering cells print a note instead
of a picture where no headless OpenGL backend works."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = REPO / "experiments" / "notebooks"
ORDER = ("quickstart.ipynb", "zero_shot.ipynb")  # the second evaluates the first one's run


def test_notebooks_are_stored_without_outputs():
    nbformat = pytest.importorskip("nbformat")
    found = sorted(p.name for p in NOTEBOOK_DIR.glob("*.ipynb"))
    assert set(ORDER) <= set(found), found
    for name in found:
        nb = nbformat.read(NOTEBOOK_DIR / name, as_version=4)
        nbformat.validate(nb)
        for i, cell in enumerate(nb.cells):
            if cell.cell_type == "code":
                assert cell.outputs == [] and cell.execution_count is None, (
                    f"{name}, cell {i}: outputs are stored; strip them: "
                    f"jupyter nbconvert --clear-output --inplace experiments/notebooks/*.ipynb")
        assert "widgets" not in nb.metadata, f"{name}: widget state is stored"


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_notebooks_execute_top_to_bottom(tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    run = tmp_path / "run"
    monkeypatch.setenv("MMJAX_NOTEBOOK_TINY", "1")
    monkeypatch.setenv("MMJAX_NOTEBOOK_RUN", str(run))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])))
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    seconds = {}
    for name in ORDER:
        nb = nbformat.read(NOTEBOOK_DIR / name, as_version=4)
        client = nbclient.NotebookClient(nb, timeout=900, kernel_name="python3",
                                         resources={"metadata": {"path": str(tmp_path)}})
        t0 = time.perf_counter()
        client.execute()  # raises CellExecutionError, with the cell and its traceback, on a failure
        seconds[name] = time.perf_counter() - t0
        text = "\n".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs)
        assert "tiny=True" in text, name
    print("notebook seconds:", {k: round(v, 1) for k, v in seconds.items()})
    assert (run / "metrics.csv").is_file() and (run / "curve.png").is_file()
    assert sorted(p.name for p in (run / "checkpoints").iterdir() if p.name.isdigit()) == ["3"]
    # the regression's smoke_ft run, field by field but for where it writes (so that one compile
    # serves both; a change to either shows here)
    from mmjax import config as C, train
    from mmjax.parallel import resolve_devices
    from test_regression import RUNS

    ours, theirs = (C.to_dict(cfg) for cfg in (C.load_json(run / "config.json"),
                                               train.parse_args(list(RUNS["smoke_ft"])).config))
    assert Path(ours["train"]["robots"]).resolve() == (REPO / theirs["train"]["robots"]).resolve()
    assert json.loads((run / "run.json").read_text())["robots"] == ["biped", "chain"]  # all of them
    host = {"out", "robots", "num_robots", "tensorboard", "progress", "checkpoint_every"}
    for d in (ours, theirs):
        d["train"] = {k: v for k, v in d["train"].items() if k not in host}
        d["train"]["devices"] = resolve_devices(d["train"]["devices"])  # 0: all, as the run saves it
    assert ours == theirs
    out = run / "zero_shot"
    assert (out / "zero_shot.png").is_file() and (out / "zero_shot.csv").is_file()
    sets = [line.split(",")[1] for line in (out / "zero_shot.csv").read_text().splitlines()[1:]]
    assert sets == ["train", "test", "gear"]
    assert (out / "analysis" / "biped" / "stable_rank.csv").is_file()
