"""unimals.reader: a robot file's generator state recovered from its XML (the writer's inverse),
its round-trip check, and variants of robots that carry no saved state (the benchmark's)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import mujoco
import pytest

from benchmark_robots import BENCHMARK, REASON as BENCHMARK_REASON
from unimals import reader as R
from unimals import variants as V
from unimals.robot import BUNDLED_TRAIN
from unimals.writer import robot_xml

BUNDLED = sorted((BUNDLED_TRAIN / "xml").glob("*.xml"))


def _bare_copy(src: Path, names: list[str], out: Path) -> Path:
    """Robots of `src` with the benchmark's metadata only (no saved generator state)."""
    for sub in ("xml", "metadata"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    for name in names:
        shutil.copy(src / "xml" / f"{name}.xml", out / "xml")
        meta = json.loads((src / "metadata" / f"{name}.json").read_text())
        keep = {k: meta[k] for k in ("symmetric_limbs", "dof", "num_limbs")}
        (out / "metadata" / f"{name}.json").write_text(json.dumps(keep))
    return out


def test_bundled_robots_are_rewritten_byte_for_byte_from_their_xml():
    """The recovered state of every bundled robot, written again with its file's excludes, is
    the very file its saved state was written to."""
    assert len(BUNDLED) >= 10
    for xml in BUNDLED:
        meta = json.loads((BUNDLED_TRAIN / "metadata" / f"{xml.stem}.json").read_text())
        meta.pop("unimal_state")
        state = R.state_from_mjcf(xml, meta)
        assert robot_xml(state, excludes=R.file_excludes(xml)) == xml.read_text(), xml.stem
        assert R.roundtrip_problems(xml, state) == []


def test_roundtrip_names_what_differs_and_bad_files_fail_with_one_line(tmp_path):
    xml = BUNDLED[0]
    meta = json.loads((BUNDLED_TRAIN / "metadata" / f"{xml.stem}.json").read_text())
    state = R.state_from_mjcf(xml, meta)
    limb = next(iter(state.limbs.values()))
    limb.hinges[0].gear += 50
    problems = R.roundtrip_problems(xml, state)
    assert len(problems) == 1 and problems[0].startswith("actuator_gear")
    # a limb moved off every parent site is refused, naming the limb
    bad = tmp_path / "bad"
    _bare_copy(BUNDLED_TRAIN, [xml.stem], bad)
    text = (bad / "xml" / f"{xml.stem}.xml").read_text()
    first = next(k for k, lb in state.limbs.items() if lb.parent == "torso/0")
    i = text.index(f'<body name="limb/{first}" pos="')
    j = text.index('"', i + len(f'<body name="limb/{first}" pos="'))
    (bad / "xml" / f"{xml.stem}.xml").write_text(text[:i] + f'<body name="limb/{first}" pos="0.5 0.5 0.5' + text[j:])
    with pytest.raises(R.ReadError, match=f"limb 'limb/{first}'.*none of"):
        R.robot_state(bad, xml.stem)
    assert R.main([str(bad)]) == 1


@pytest.mark.skipif(not BENCHMARK.is_dir(), reason=BENCHMARK_REASON)
def test_benchmark_robots_round_trip_and_their_variants_change_only_their_kind(tmp_path, capsys):
    """All 100 benchmark robots round-trip exactly; a density variant made of two of them (bare
    metadata, as the benchmark ships them) changes masses and inertias and nothing else compared,
    a joint-angle variant only joint ranges."""
    assert R.main([str(BENCHMARK)]) == 0
    assert "100/100 robots" in capsys.readouterr().out
    names = sorted(p.stem for p in (BENCHMARK / "xml").glob("*.xml"))[:2]
    src = _bare_copy(BENCHMARK, names, tmp_path / "src")
    for kind, changed in (("density", {"body_mass", "body_inertia"}), ("joint_angle", {"jnt_range"})):
        assert V.main(["--robots", str(src), "--out", str(tmp_path / kind), "--kind", kind,
                       "--per-robot", "1", "--quiet"]) == 0
        for name in names:
            a = mujoco.MjModel.from_xml_path(str(src / "xml" / f"{name}.xml"))
            b = mujoco.MjModel.from_xml_path(str(tmp_path / kind / "xml" / f"{name}-{kind}-0.xml"))
            assert set(R.model_differences(a, b)) == changed, (kind, name)
