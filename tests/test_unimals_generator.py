"""UNIMAL design space: generator, mutations, writer, variants, bundled robots (CPU, fast)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pytest

from unimals import design_space as ds
from unimals import generator as G
from unimals import mutations as M
from unimals import state as S
from unimals import variants as V
from unimals import writer as W
from unimals.generate import generate_one

from benchmark_robots import BENCHMARK, REASON as BENCHMARK_REASON

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "unimals" / "data"


def _robots(n: int, seed: int = 7, target: int | None = None):
    rng = np.random.default_rng(seed)
    return [M.random_robot(rng, target)[0] for _ in range(n)]


def _assert_valid_file(xml_path: Path):
    """Compiles; COM y exactly 0; rest contacts (filterparent disabled, excludes dropped) only
    between parent-child pairs or excluded same-site siblings; no contact left with the
    file's own settings plus filterparent enabled."""
    text = xml_path.read_text()
    model = mujoco.MjModel.from_xml_string(text)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert data.subtree_com[1][1] == 0.0
    root = ET.fromstring(text)
    excl = {tuple(sorted((e.get("body1"), e.get("body2")))) for e in root.iter("exclude")}
    for c in root.findall("contact"):
        for e in list(c):
            c.remove(e)
    m2 = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
    d2 = mujoco.MjData(m2)
    mujoco.mj_forward(m2, d2)
    for i in range(d2.ncon):
        b1, b2 = (m2.geom_bodyid[d2.contact.geom1[i]], m2.geom_bodyid[d2.contact.geom2[i]])
        names = tuple(sorted(mujoco.mj_id2name(m2, mujoco.mjtObj.mjOBJ_BODY, b) for b in (b1, b2)))
        parent_child = m2.body_parentid[b1] == b2 or m2.body_parentid[b2] == b1
        assert parent_child or names in excl, f"{xml_path.name}: unexpected contact {names}"
    model.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_FILTERPARENT)
    d3 = mujoco.MjData(model)
    mujoco.mj_forward(model, d3)
    assert d3.ncon == 0, f"{xml_path.name}: contacts left after excludes"


def _assert_metadata_consistent(xml_path: Path, json_path: Path):
    meta = json.loads(json_path.read_text())
    for key in ("symmetric_limbs", "dof", "num_limbs"):
        assert key in meta
    model = mujoco.MjModel.from_xml_path(str(xml_path))
    assert meta["num_limbs"] == model.nbody - 2
    assert meta["dof"] == model.njnt - 1 == model.nu
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for a, b in meta["symmetric_limbs"]:
        assert b == a + 1
        pa = data.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"limb/{a}")]
        pb = data.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"limb/{b}")]
        assert pa[0] == pb[0] and pa[2] == pb[2] and pa[1] == -pb[1]
    # actuator i drives hinge i, in document order, x before y inside a limb
    for i in range(model.nu):
        assert model.actuator_trnid[i, 0] == i + 1
        assert model.actuator(i).name == model.joint(i + 1).name


# ----------------------------------------------------------------------------------- helpers


def test_range_expansion_and_constants():
    s = ds.DEFAULT
    assert ds.expand_range([0.2, 0.4, 0.1]) == [0.2, 0.3, 0.4]
    assert ds.expand_range([500, 1000, 100]) == [500, 600, 700, 800, 900, 1000]
    assert ds.expand_range([150, 300, 50]) == [150, 200, 250, 300]
    assert ds.expand_range([2, 8, 1]) == [2, 3, 4, 5, 6, 7, 8]
    assert ds.expand_range([0.1]) == [0.1]
    assert (s.torso_radius, s.limb_radius, s.max_limbs, s.floor_offset) == (0.1, 0.05, 10, 0.2)
    assert len(s.joint_angle_list) == 13 and s.joint_angle_list[-1] == (-30, 60)
    with pytest.raises(dataclasses_frozen_error()):
        s.max_limbs = 11  # type: ignore[misc]


def dataclasses_frozen_error():
    import dataclasses

    return dataclasses.FrozenInstanceError


def test_rounding_map_and_mirror():
    assert ds.sph(0.35, 45, 90) == (0.25, 0.25, 0.0)
    assert ds.sph(0.45, 0, 180) == (0.0, 0.0, -0.45)
    v = ds.sph(0.05, 180, 90)
    assert v == (-0.05, 0.0, 0.0) and math.copysign(1, v[1]) == 1  # no negative zero
    # sph_sym: exact mirror for every grid orientation and distance used
    for rho in (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5):
        for t in (45, 90, 135):
            for p in (90, 135, 180):
                a, b = ds.sph_sym(rho, t, p), ds.sph_sym(rho, 360 - t, p)
                assert a[0] == b[0] and a[2] == b[2] and a[1] == -b[1]
    # the original's map is not always symmetric there
    a, b = ds.sph(0.45, 45, 135), ds.sph(0.45, 315, 135)
    assert (a[0], -a[1], a[2]) != b


def test_hinge_axis_table():
    cases = {  # direction (theta, phi) -> (axis_x, axis_y) of the capsule's frame
        (0, 180): ((1, 0, 0), (0, 1, 0)),
        (0, 90): ((0, 0, 1), (0, 1, 0)),
        (180, 90): ((0, 0, -1), (0, 1, 0)),
        (90, 90): ((1, 0, 0), (0, 0, 1)),
        (270, 90): ((1, 0, 0), (0, 0, -1)),
        (0, 135): ((0.7071, 0, 0.7071), (0, 1, 0)),
        (180, 135): ((0.7071, 0, -0.7071), (0, 1, 0)),
    }
    for (t, p), (ax, ay) in cases.items():
        end = ds.sph_sym(0.45, t, p)
        assert W.hinge_axis(end, "x") == pytest.approx(ax, abs=1e-4)
        assert W.hinge_axis(end, "y") == pytest.approx(ay, abs=1e-4)
    assert W.hinge_axis((0.32, 0.32, 0.0), "x") == pytest.approx((0.5, -0.5, 0.7071), abs=1e-4)


@pytest.mark.skipif(not BENCHMARK.is_dir(), reason=BENCHMARK_REASON)
def test_hinge_axes_match_benchmark_files():
    files = sorted((BENCHMARK / "xml").glob("*.xml"))[:20]
    n = 0
    for f in files:
        for body in ET.parse(f).getroot().iter("body"):
            geom = body.find("geom")
            if not body.get("name").startswith("limb"):
                continue
            end = tuple(float(v) for v in geom.get("fromto").split()[3:])
            for j in body.findall("joint"):
                letter = j.get("name")[4]
                axis = tuple(float(v) for v in j.get("axis").split())
                assert W.hinge_axis(end, letter) == pytest.approx(axis, abs=1e-4), f.name
                n += 1
        assert not W.check_mjcf_file(f), f.name
    assert n > 100


def test_joint_angle_overlap_rule_matches_table():
    table = {
        (-30, 0): [(-30, 0), (-30, 30), (-45, 45), (-45, 0), (-60, 0), (-60, 60), (-90, 0),
                   (-60, 30), (-30, 60)],
        (-30, 30): list(ds.JOINT_ANGLE_LIST),
        (-90, 0): [(-45, 45), (-45, 0), (-60, 0), (-60, 60), (-90, 0), (-60, 30)],
        (0, 90): [(-45, 45), (0, 45), (0, 60), (-60, 60), (0, 90), (-30, 60)],
        (-60, 60): [(-30, 30), (-45, 45), (-60, 0), (0, 60), (-60, 60), (-90, 0), (0, 90),
                    (-60, 30), (-30, 60)],
    }
    for orig, allowed in table.items():
        assert sorted(ds.allowed_joint_ranges(orig)) == sorted(allowed)
    assert (-30, 0) not in ds.allowed_joint_ranges((-45, 45))
    assert len(ds.allowed_joint_ranges((-45, 45))) == 11


# --------------------------------------------------------------------------------- generator


def test_reproducible_bytes(tmp_path):
    for out in ("a", "b"):
        state, recipe = generate_one(3, 0, min_limbs=4, max_limbs=6)
        W.save_robot(state, tmp_path / out, "gen-3-0", extra={"recipe": recipe})
    for sub in ("xml/gen-3-0.xml", "metadata/gen-3-0.json"):
        assert (tmp_path / "a" / sub).read_bytes() == (tmp_path / "b" / sub).read_bytes()
    other, _ = generate_one(4, 0, min_limbs=4, max_limbs=6)
    assert W.robot_xml(other) != (tmp_path / "a" / "xml/gen-3-0.xml").read_text()


def test_cli_reproducible_across_hash_seeds(tmp_path):
    """Same seed, same bytes, also across processes with different string hashing."""
    outs = []
    for hs in ("1", "2"):
        out = tmp_path / hs
        env = dict(os.environ, PYTHONHASHSEED=hs)
        subprocess.run(
            [sys.executable, "-m", "unimals.generate", "--n", "2", "--seed", "11", "--out",
             str(out), "--min-limbs", "4", "--max-limbs", "6", "--quiet"],
            check=True, cwd=ROOT, env=env, capture_output=True,
        )
        outs.append(out)
    for f in sorted((outs[0] / "xml").glob("*.xml")) + sorted((outs[0] / "metadata").glob("*")):
        rel = f.relative_to(outs[0])
        assert f.read_bytes() == (outs[1] / rel).read_bytes(), rel


def test_generated_robots_valid(tmp_path):
    states = _robots(4, seed=1) + _robots(2, seed=2, target=10)
    for i, s in enumerate(states):
        assert s.num_limbs <= 10
        assert not W.design_space_problems(s)
        x, j = W.save_robot(s, tmp_path, f"r{i}")
        _assert_valid_file(x)
        _assert_metadata_consistent(x, j)
        # lowest capsule tip at the floor offset (tip markers are the far capsule tips)
        m = mujoco.MjModel.from_xml_path(str(x))
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        tips = [d.site_xpos[k][2] for k in range(m.nsite) if "btm_pos" in m.site(k).name]
        assert min(tips) == pytest.approx(0.2, abs=0.0051)
        # orientation rules: lone limbs lie in the symmetry plane
        for g in s.limb_list:
            limb = s.limbs[g[0]]
            if len(g) == 1:
                assert limb.theta in (0, 180) or limb.phi == 180
    try:
        from unimals.robot import load_robot_dir
    except ImportError:
        return
    assert len(load_robot_dir(tmp_path)) == len(states)


def test_grow_limb_rules():
    rng = np.random.default_rng(5)
    s = S.new_robot(rng)
    for _ in range(30):
        before = s.num_limbs
        added = G.grow_limb(s, rng)
        assert s.num_limbs == before + added <= 10
        if s.num_limbs == 10:
            break
    assert s.num_limbs >= 6
    assert s.limb_idx == max(s.limbs) + 1
    for g in s.limb_list:
        if len(g) == 2:
            a, b = (s.limbs[k] for k in g)
            assert b.idx == a.idx + 1
            assert (a.h, a.phi, a.joint_axis) == (b.h, b.phi, b.joint_axis)
            assert [h.range for h in a.hinges] == [h.range for h in b.hinges]
            assert [h.gear for h in a.hinges] == [h.gear for h in b.hinges]
            assert s.mirror_sites[f"limb/mid/{a.idx}"] == f"limb/mid/{b.idx}"
            if a.site == b.site:
                assert b.theta == (360 - a.theta) % 360 and a.phi != 180
        for k in g:
            limb = s.limbs[k]
            if "/mid/" in limb.site:  # same-direction rule at mid sites
                p = s.limbs[S.limb_index(limb.parent)]
                assert not (p.phi == 180 and limb.phi == 180)
                assert not (p.theta == limb.theta and p.phi == limb.phi)
    assert s.torso_z == S.head_height(s)


# ---------------------------------------------------------------------------------- mutations


@pytest.mark.parametrize("op", M.OPERATORS)
def test_mutation_keeps_validity(op):
    rng = np.random.default_rng(M.OPERATORS.index(op))
    states = _robots(3, seed=10 + M.OPERATORS.index(op))
    changed = 0
    for s in states:
        for _ in range(12):
            if op == "grow_limb" and s.num_limbs >= 10:
                M.delete_limb(s, rng)
            if op == "delete_limb" and s.num_limbs <= 2:
                M.op_grow_limb(s, rng)
            before = s.to_dict()
            changed += bool(M.mutate(s, op, rng))
            assert not W.design_space_problems(s), (op, W.design_space_problems(s))
            assert s.num_limbs <= 10
            if op in ("gear", "joint_angle", "density"):
                assert [limb["idx"] for limb in before["limbs"]] == list(s.limbs)
    assert changed > 0


def test_random_mutation_chain_and_choice_rule():
    rng = np.random.default_rng(0)
    s = S.new_robot(rng)
    assert M.available_operators(s) == ["grow_limb"]
    seen = set()
    for _ in range(60):
        ops = M.available_operators(s)
        if s.num_limbs >= 10:
            assert "grow_limb" not in ops
        if s.num_limbs <= 2:
            assert "delete_limb" not in ops
        seen.add(M.random_mutation(s, rng))
    assert not W.design_space_problems(s)
    assert len(seen) >= 5


def test_limb_params_moves_children_and_tip_marker():
    s = next(r for r in _robots(10, seed=4) if any(r.child_list(f"limb/{k}") for k in r.limbs))
    k = next(k for k in s.limbs if s.child_list(f"limb/{k}"))
    g = s.group_of(k)
    for h in (0.2, 0.3, 0.4):
        for j in g:
            s.limbs[j].h = h
        geo = S.limb_geom(s, s.limbs[k])
        assert geo.tip == ds.sph_sym(2 * 0.05 + h, s.limbs[k].theta, s.limbs[k].phi)
        for c in s.child_list(f"limb/{k}"):
            child = s.limbs[c]
            site = geo.mid if "/mid/" in child.site else geo.end
            expect = tuple(round(site[i] + ds.sph_sym(0.05, child.theta, child.phi)[i], 2)
                           for i in range(3))
            assert S.limb_geom(s, child).pos == expect


# ----------------------------------------------------------------------------------- writer


def test_writer_refuses_invalid_robots(tmp_path):
    s = _robots(1, seed=8, target=10)[0]
    assert s.num_limbs == 10
    too_many = s.copy()
    k = too_many.limb_idx
    too_many.limbs[k] = S.Limb(k, "torso/0", "torso/0", 0.2, 0, 180, "x",
                               [S.Hinge("x", (-30, 0), 150)], S.GROWTH)
    too_many.children["torso/0"].append(k)
    too_many.limb_list.append([k])
    with pytest.raises(W.DesignSpaceError, match="11 limbs, more than the maximum of 10"):
        W.save_robot(too_many, tmp_path, "bad")
    assert not (tmp_path / "xml" / "bad.xml").exists()

    bad_axis = s.copy()
    limb = next(iter(bad_axis.limbs.values()))
    limb.joint_axis, limb.hinges = "z", [S.Hinge("z", (-30, 0), 150)]
    with pytest.raises(W.DesignSpaceError, match="only hinges"):
        W.save_robot(bad_axis, tmp_path, "bad")

    pair = next(g for g in s.limb_list if len(g) == 2)
    asym = s.copy()
    asym.limbs[pair[1]].h = 0.4 if asym.limbs[pair[1]].h != 0.4 else 0.2
    with pytest.raises(W.DesignSpaceError, match="not bilaterally symmetric"):
        W.save_robot(asym, tmp_path, "bad")

    off_grid = s.copy()
    off_grid.limbs[pair[0]].hinges[0].gear = 175
    with pytest.raises(W.DesignSpaceError, match="gear 175"):
        W.save_robot(off_grid, tmp_path, "bad")
    assert issubclass(W.DesignSpaceError, ValueError)
    assert not list(tmp_path.rglob("bad.*"))


def test_writer_format(tmp_path):
    s = _robots(1, seed=9)[0]
    x, _ = W.save_robot(s, tmp_path, "fmt")
    text = x.read_text()
    assert text.startswith("<?xml version='1.0' encoding='UTF-8'?>\n<mujoco model=\"unimal\">")
    root = ET.fromstring(text)
    tags = [c.tag for c in root if isinstance(c.tag, str)]
    assert tags == ["compiler", "size", "option", "default", "worldbody", "actuator", "sensor",
                    "asset", "contact", "asset", "asset", "visual"]
    assert root.find("option").get("timestep") == "0.005"
    assert root.find("option/flag").get("filterparent") == "disable"
    assert root.find("default/default[@class='normal_joint']/joint").get("armature") == "1"
    sensors = [e.get("name") for e in root.find("sensor")]
    assert sensors[:4] == ["torso_accel", "torso_gyro", "torso_vel", "unimal_am"]
    assert sensors[4:] == ["torso/0"] + [f"limb/{k}" for k in s.body_order()]
    for j in root.find("worldbody").iter("joint"):
        if j.get("name") != "root":
            assert j.get("type") == "hinge" and j.get("class") == "normal_joint"


# ---------------------------------------------------------------------------------- variants


def test_variant_ranges(tmp_path):
    base = _robots(2, seed=12, target=7)
    for kind in V.KINDS:
        for bi, s in enumerate(base):
            for i in range(3):
                v = V.make_variant(s, kind, V.variant_rng(0, f"b{bi}", kind, i))
                assert not W.design_space_problems(v, strict=False), kind
                for g in v.limb_list:
                    limbs = [v.limbs[k] for k in g]
                    for j, hg in enumerate(limbs[0].hinges):
                        orig = s.limbs[g[0]].hinges[j]
                        if kind == "armature":
                            assert 0.1 <= hg.armature <= 2.0
                        if kind == "damping":
                            assert 0.01 <= hg.damping <= 5.0
                        if kind == "gear":
                            assert 0.8 - 1e-3 <= hg.gear / orig.gear <= 1.2 + 1e-3
                        if kind == "joint_angle":
                            assert tuple(hg.range) in ds.JOINT_ANGLE_LIST
                            assert ds.range_overlap_fraction(orig.range, hg.range) >= 0.5
                        for other in limbs[1:]:  # mirrored pairs share values
                            oh = other.hinges[j]
                            assert (oh.armature, oh.damping, oh.gear, oh.range) == (
                                hg.armature, hg.damping, hg.gear, hg.range)
                    if kind == "density":
                        assert 0.8 * s.limb_density - 0.1 <= limbs[0].density <= 1.2 * s.limb_density + 0.1
                    if kind == "limb_shape":
                        assert 0.03 <= limbs[0].radius <= 0.05
                        assert 0.15 <= limbs[0].h <= 0.45
                        assert v.torso_z == S.head_height(v)
                if kind == "density":
                    assert 0.8 * s.torso_density - 0.1 <= v.torso_density <= 1.2 * s.torso_density + 0.1
    # written variants compile, stay symmetric and load
    x, j = W.save_robot(V.make_variant(base[0], "limb_shape", V.variant_rng(0, "x", "limb_shape", 0)),
                        tmp_path, "v", strict=False)
    _assert_valid_file(x)
    _assert_metadata_consistent(x, j)


def test_variants_cli(tmp_path):
    s = _robots(1, seed=13)[0]
    W.save_robot(s, tmp_path / "in", "r0")
    subprocess.run(
        [sys.executable, "-m", "unimals.variants", "--robots", str(tmp_path / "in"), "--out",
         str(tmp_path / "out"), "--kind", "joint_angle", "--per-robot", "2", "--seed", "1",
         "--quiet"],
        check=True, cwd=ROOT, capture_output=True,
    )
    names = sorted(p.name for p in (tmp_path / "out" / "xml").glob("*.xml"))
    assert names == ["r0-joint_angle-0.xml", "r0-joint_angle-1.xml"]
    meta = json.loads((tmp_path / "out" / "metadata" / "r0-joint_angle-0.json").read_text())
    assert meta["variant"] == {"kind": "joint_angle", "of": "r0", "index": 0, "seed": 1}


# ---------------------------------------------------------------------------- bundled robots


@pytest.mark.skipif(not (DATA / "train" / "xml").is_dir(), reason="bundled robots not generated")
def test_bundled_robots():
    for split, n, seed in (("train", 100, 0), ("test", 20, 1)):
        xmls = sorted((DATA / split / "xml").glob("*.xml"))
        assert len(xmls) == n
        assert {p.stem for p in xmls} == {f"gen-{seed}-{i}" for i in range(n)}
        limbs = []
        for x in xmls[:: max(1, n // 10)]:
            j = DATA / split / "metadata" / (x.stem + ".json")
            _assert_metadata_consistent(x, j)
            meta = json.loads(j.read_text())
            limbs.append(meta["num_limbs"])
            assert 4 <= meta["num_limbs"] <= 10 and 5 <= meta["dof"] <= 15
    try:
        from unimals.robot import load_robot_dir
    except ImportError:
        pytest.skip("unimals.robot not available")
    assert len(load_robot_dir(DATA / "train")) == 100
    assert len(load_robot_dir(DATA / "test")) == 20


@pytest.mark.skipif(not (DATA / "train" / "xml").is_dir(), reason="bundled robots not generated")
def test_bundled_robot_regenerates_exactly(tmp_path):
    """The documented recipe (python -m unimals.generate --seed 0, default bias) reproduces the
    bundled files byte for byte; checked on one robot."""
    state, recipe = generate_one(0, 5, space=ds.BENCHMARK_BIASED)
    recipe["bias"] = "benchmark"
    W.save_robot(state, tmp_path, "gen-0-5", extra={"recipe": recipe})
    for sub in ("xml/gen-0-5.xml", "metadata/gen-0-5.json"):
        assert (tmp_path / sub).read_bytes() == (DATA / "train" / sub).read_bytes()


# ------------------------------------------------------------------------------------- show


def test_show_renders_or_fails_clearly(tmp_path):
    s = _robots(1, seed=14)[0]
    x, _ = W.save_robot(s, tmp_path, "pic")
    out = tmp_path / "pic.png"
    p = subprocess.run(
        [sys.executable, "-m", "unimals.show", str(x), "--out", str(out), "--width", "96",
         "--height", "72"],
        cwd=ROOT, capture_output=True, text=True,
    )
    if p.returncode != 0:
        assert "error" in p.stderr.lower() and "MUJOCO_GL" in p.stderr
        pytest.skip(f"no headless GL here: {p.stderr.strip()}")
    import matplotlib.image as mpimg

    img = mpimg.imread(out)
    assert img.shape[:2] == (72, 96) and img[..., :3].std() > 0.01
