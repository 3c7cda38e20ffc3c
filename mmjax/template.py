"""The padded template: K different UNIMAL robots as one MJX model shape.

MJX can vmap over a Model only when its static fields (tree, joint types, contact pairs, names)
are identical. So every robot of a set is embedded into one *template tree* and compiled by
MuJoCo into that tree's shape; only numeric fields (positions, masses, axes, gears, pair margins)
differ, and they are stacked into per-robot tables with a leading axis K.

Template tree (merge algorithm)
    Robots are merged largest first. Each next robot is embedded root to root, child to child,
    with the embedding that reuses the most existing slots: ``best(r, t) = 1 + max matching of
    r's children to t's children`` with weights ``best(child, child)``, solved exactly with the
    Hungarian algorithm at every node (trees are tiny). Ties prefer slots whose existing robots
    put a body at the same position in the parent frame (so similar limbs share slots, which
    keeps the union of self-collision pairs small). Robot subtrees that do not fit are added as
    new slots. Slots are then numbered in depth-first pre-order, so MuJoCo body id = slot + 1.

Slots
    Slot 0 is the torso: a free joint and a sphere. Every other slot is a limb body with one
    capsule and up to two hinges, ``x`` then ``y`` (a slot gets a hinge letter only if some robot
    uses it there), each with its own motor.

Ghosts (slots or hinges that robot k does not have) do exactly nothing:
    * ghost bodies have zero mass and inertia (set after compiling, which needs positive mass);
    * ghost hinges have a zero axis, so their Jacobian columns and mass-matrix coupling vanish
      and their acceleration is exactly 0 (no gear, no spring, no damping); armature 1 keeps the
      mass matrix invertible;
    * ghost geoms are in no active contact pair, and sit 100 + 10 s m above their body (slot s),
      so they are far from real geoms and from each other.
    MuJoCo's ``mj_setConst`` then recomputes the derived constants (invweights, subtree masses)
    of the neutralised model, and the solver's tolerance scale (``stat.meaninertia``) is set so
    that ``meaninertia * nv`` equals the robot's own, as if the ghosts were not there.

Contacts are explicit ``<pair>`` elements (every geom has contype = conaffinity = 0): one per
slot with the floor, plus the union over robots of their self-collision pairs in slot space.
A pair is switched off for robot k with a large negative ``pair_margin`` (traced), so it never
becomes an active constraint.

Contact cap (``max_contacts``, ``"exact"`` unless asked otherwise): MJX gives every pair of the template its contacts'
constraint rows on every step, active or not, so the solver works on the template's union of
contacts where one robot touches with a few. MJX's
``max_contact_points`` keeps, per step and env, only the nearest contacts (by distance, after
collision). ``"exact"`` sets it to the most contacts the pairs among one robot's own geoms can
make (the worst robot): every dropped contact then involves a ghost geom, which never touches,
so nothing computed changes but the order of sums. An integer keeps that many, which is exact
while no more than that many contacts are near at once (`contact_cap_reached` says when the cap
was full).

Terrain (optional, ``TerrainGeom``): one world height-field geom ``terrain`` (asset ``terrain``,
data all zeros in the template; the env writes each env's own elevation data into the traced
``hfield_data`` per episode) with one explicit pair per slot, ``terrain:g{s}``, active exactly
when the floor pair would be. With a terrain, the floor plane stays in the model (geom 0, so geom
ids of the flat template are unchanged) but gets no pairs: the height field is the only ground.

Equivalence with native MuJoCo on each robot's own MJCF is what makes all this trustworthy:
``python -m mmjax.template check ROBOT_DIR`` (see ``mmjax/equivalence.py``), which steps the
template through the trainer's own physics (``mmjax/physics.py``).
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Literal, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx
from mujoco.mjx._src import collision_driver
from mujoco.mjx._src.types import GeomType
from scipy.optimize import linear_sum_assignment
from tqdm import tqdm

from mmjax.errors import UserError
from unimals.robot import MAX_LIMBS, Robot

PAIR_OFF_MARGIN = -1.0e3  # a pair whose distance can never fall below this never activates
GHOST_MASS = 1e-3  # compile-time only; zeroed afterwards
GHOST_GEOM_HEIGHT = 100.0  # m above its body ...
GHOST_GEOM_SPACING = 10.0  # ... plus 10 m per slot index
LETTERS = ("x", "y")


# ----------------------------------------------------------------------------- tree merging


@dataclasses.dataclass(frozen=True)
class TemplateTree:
    """Slots in depth-first pre-order: ``parent[s]`` (-1 for the torso) and, per robot, the slot
    of each of its limbs (``slot_of[k][i]``)."""

    parent: tuple[int, ...]
    slot_of: tuple[tuple[int, ...], ...]

    @property
    def num_slots(self) -> int:
        return len(self.parent)


def _children(parents: Sequence[int], i: int) -> list[int]:
    return [c for c, p in enumerate(parents) if p == i]


def merge_trees(robots: Sequence[Robot]) -> TemplateTree:
    """One template tree that every robot embeds into (see the module docstring)."""
    order = sorted(range(len(robots)), key=lambda k: (-len(robots[k].limbs), robots[k].name))
    parent: list[int] = [-1]
    slot_pos: list[set] = [set()]  # body positions (rounded) that robots placed in each slot
    slot_of: dict[int, list[int]] = {}

    for k in order:
        robot = robots[k]
        rpar = [limb.parent for limb in robot.limbs]
        rpos = [tuple(np.round(limb.pos, 4)) for limb in robot.limbs]
        memo: dict[tuple[int, int], tuple[int, list[tuple[int, int]]]] = {}

        def best(r: int, t: int):
            """(score, list of (robot child, template child) matches) of embedding r at t."""
            key = (r, t)
            if key in memo:
                return memo[key]
            rc, tc = _children(rpar, r), _children(parent, t)
            score = 1000 + (1 if rpos[r] in slot_pos[t] else 0)
            matches: list[tuple[int, int]] = []
            if rc and tc:
                w = np.array([[best(a, b)[0] for b in tc] for a in rc], dtype=float)
                rows, cols = linear_sum_assignment(w, maximize=True)
                for i, j in zip(rows, cols):
                    score += int(w[i, j])
                    matches.append((rc[i], tc[j]))
            memo[key] = (score, matches)
            return memo[key]

        mapping = {0: 0}

        def assign(r: int, t: int):
            matched = dict(best(r, t)[1])
            for c in _children(rpar, r):
                if c in matched:
                    mapping[c] = matched[c]
                    assign(c, matched[c])
                else:
                    parent.append(t)
                    slot_pos.append(set())
                    mapping[c] = len(parent) - 1
                    assign(c, mapping[c])

        assign(0, 0)
        for i, s in mapping.items():
            slot_pos[s].add(rpos[i])
        slot_of[k] = [mapping[i] for i in range(len(robot.limbs))]

    # Renumber slots in depth-first pre-order.
    order_dfs: list[int] = []

    def visit(s: int):
        order_dfs.append(s)
        for c in _children(parent, s):
            visit(c)

    visit(0)
    new_id = {old: new for new, old in enumerate(order_dfs)}
    new_parent = tuple(-1 if parent[old] < 0 else new_id[parent[old]] for old in order_dfs)
    return TemplateTree(
        parent=new_parent,
        slot_of=tuple(tuple(new_id[s] for s in slot_of[k]) for k in range(len(robots))),
    )


# ----------------------------------------------------------------------------- MJCF writing


def _f(x) -> str:
    """Floats written so that MuJoCo's parser reads back the exact same double."""
    return " ".join(repr(float(v)) for v in np.atleast_1d(x))


@dataclasses.dataclass(frozen=True)
class TerrainGeom:
    """A world height field replacing the floor: ``nrow`` x ``ncol`` vertices, MuJoCo ``size``
    ``(radius_x, radius_y, elevation_z, base_z)``, centred at ``pos``. Its elevation data is
    per env (traced ``hfield_data``), written by ``mmjax.envs``."""

    nrow: int
    ncol: int
    size: tuple[float, float, float, float]
    pos: tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class TemplateLayout:
    """Everything static about the template: tree, hinge letters per slot, contact pairs."""

    tree: TemplateTree
    letters: tuple[tuple[str, ...], ...]  # hinge letters present in each slot (torso: ())
    self_pairs: tuple[tuple[int, int], ...]  # slot pairs (a < b) with a self-collision pair
    ground_z: float
    keep_exclusions: bool
    max_limbs: int
    terrain: TerrainGeom | None = None  # None: the flat floor plane at ground_z
    # MJX's ``max_geom_pairs``: per collision group (sphere-capsule, capsule-capsule), only the
    # pairs whose bounding spheres are nearest are collided. The cap is the largest number of
    # union pairs in a group whose two geoms are both real for one robot (its own pairs plus its
    # excluded ones); every other pair involves a ghost geom at least ~7 m from its partner
    # (ghosts sit 100 + 10 s m above their bodies), farther than any two geoms of one robot,
    # so the nearest ``cap`` pairs always include all of the robot's own: exact.
    max_geom_pairs: int | None = None
    # MJX's ``max_contact_points`` (see the module docstring's contact cap); None: every contact
    max_contact_points: int | None = None

    @property
    def num_slots(self) -> int:
        return self.tree.num_slots


def make_layout(
    robots: Sequence[Robot],
    *,
    ground_z: float = 1.0,
    keep_exclusions: bool = True,
    max_limbs: int = MAX_LIMBS,
    terrain: TerrainGeom | None = None,
    cap_self_pairs: bool = True,
    max_contacts: int | Literal["exact"] | None = "exact",
) -> TemplateLayout:
    tree = merge_trees(robots)
    letters: list[set] = [set() for _ in range(tree.num_slots)]
    pairs: set = set()
    for robot, slots in zip(robots, tree.slot_of):
        for limb, s in zip(robot.limbs, slots):
            letters[s].update(j.axis_letter for j in limb.joints)
        for a, b in robot.self_collision_pairs(keep_exclusions):
            pairs.add(tuple(sorted((slots[a], slots[b]))))
    cap = 0
    for slots in tree.slot_of:
        real = set(slots)
        both = [(a, b) for a, b in pairs if a in real and b in real]
        with_torso = sum(1 for a, _ in both if a == 0)  # sphere-capsule group; the rest capsule-capsule
        cap = max(cap, with_torso, len(both) - with_torso)
    return TemplateLayout(
        tree=tree,
        letters=tuple(tuple(x for x in LETTERS if x in ls) for ls in letters),
        self_pairs=tuple(sorted(pairs)),
        ground_z=float(ground_z),
        keep_exclusions=keep_exclusions,
        max_limbs=max_limbs,
        terrain=terrain,
        max_geom_pairs=max(cap, 1) if cap_self_pairs else None,
        max_contact_points=contact_cap(max_contacts, tree.slot_of, pairs, terrain is not None),
    )


def contact_cap(max_contacts: int | Literal["exact"] | None, slot_of, self_pairs, terrain: bool) -> int | None:
    """The ``max_contact_points`` of a ``max_contacts`` setting ("exact": `robot_contacts`)."""
    if max_contacts == "exact":
        return robot_contacts(slot_of, self_pairs, terrain)
    if max_contacts is not None and (isinstance(max_contacts, bool) or not isinstance(max_contacts, int)
                                     or max_contacts < 1):
        raise TemplateError(f"max_contacts must be 'exact', a positive integer or None (got {max_contacts!r})")
    return max_contacts


def contacts_per_pair(t1: GeomType, t2: GeomType) -> int:
    """How many contacts MJX's collider for geoms of these types returns for one pair."""
    return collision_driver._COLLISION_FUNC[tuple(sorted((t1, t2)))].ncon


def robot_contacts(slot_of: Sequence[Sequence[int]], self_pairs, terrain: bool) -> int:
    """The most contacts that pairs among one robot's own geoms can return at once, over the
    robots (``slot_of``: each robot's slots): its geoms with the ground, and the template's
    self pairs with both geoms its own (switched off or not: a switched-off pair's contact is
    still a candidate for the nearest). Every other contact has a ghost geom, 7 m or more from
    its partner (ghosts sit 100 + 10 s m above their bodies); MJX's height-field colliders
    report what does not touch at 1 m, never nearer than a contact that does."""
    ground = GeomType.HFIELD if terrain else GeomType.PLANE
    geom = lambda s: GeomType.SPHERE if s == 0 else GeomType.CAPSULE  # noqa: E731  the torso's sphere
    most = 0
    for slots in slot_of:
        real = set(slots)
        n = sum(contacts_per_pair(ground, geom(s)) for s in real)
        n += sum(contacts_per_pair(geom(a), geom(b)) for a, b in self_pairs if a in real and b in real)
        most = max(most, n)
    return max(most, 1)


def template_mjcf(layout: TemplateLayout, robot: Robot | None, slots: Sequence[int] | None) -> str:
    """The template MJCF with ``robot``'s parameters in its slots and ghosts elsewhere
    (``robot=None``: all ghosts but the torso, used only to inspect the layout)."""
    tree = layout.tree
    limb_at = {s: i for i, s in enumerate(slots)} if robot is not None else {}
    lines = [
        '<mujoco model="mmjax_template">',
        '  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
        '  <option timestep="0.005"><flag filterparent="enable"/></option>',
    ]
    ter = layout.terrain
    if ter is not None:
        lines.append(
            f'  <asset><hfield name="terrain" nrow="{ter.nrow}" ncol="{ter.ncol}" size="{_f(ter.size)}"/></asset>'
        )
    numerics = [(name, v) for name, v in [("max_geom_pairs", layout.max_geom_pairs),
                                          ("max_contact_points", layout.max_contact_points)] if v is not None]
    if numerics:
        lines.append("  <custom>" + "".join(f'<numeric name="{n}" data="{v}"/>' for n, v in numerics) + "</custom>")
    hidden = ' rgba="0 0 0 0"' if ter is not None else ""  # with a terrain: no pairs, not drawn
    lines += [
        "  <worldbody>",
        f'    <geom name="floor" type="plane" pos="0 0 {_f(layout.ground_z)}" size="100 100 1"'
        f' contype="0" conaffinity="0" condim="3"{hidden}/>',
    ]
    if ter is not None:
        lines.append(
            f'    <geom name="terrain" type="hfield" hfield="terrain" pos="{_f(ter.pos)}"'
            ' contype="0" conaffinity="0" condim="3"/>'
        )
    friction = np.array([0.7, 0.1, 0.1])

    def body(s: int, depth: int):
        pad = "  " * depth
        i = limb_at.get(s)
        limb = robot.limbs[i] if i is not None else None
        if limb is not None:
            pos, quat = np.array(limb.pos), np.array(limb.quat)
            if s == 0:
                pos = pos + np.array([0.0, 0.0, layout.ground_z])
            inertial = (
                f'<inertial pos="{_f(limb.ipos)}" quat="{_f(limb.iquat)}" mass="{_f(limb.mass)}"'
                f' diaginertia="{_f(limb.inertia)}"/>'
            )
            gsize, gpos, gquat = limb.geom_size, limb.geom_pos, limb.geom_quat
        else:
            pos = np.array([0.0, 0.0, layout.ground_z + 1.0]) if s == 0 else np.zeros(3)
            quat = np.array([1.0, 0.0, 0.0, 0.0])
            inertial = f'<inertial pos="0 0 0" mass="{GHOST_MASS}" diaginertia="1e-6 1e-6 1e-6"/>'
            # far above everything and 10 m apart per slot (so also from each other), so
            # distance-based pair culling (max_geom_pairs) never prefers a ghost pair
            gpos = (0.0, 0.0, GHOST_GEOM_HEIGHT + GHOST_GEOM_SPACING * s)
            gsize, gquat = (0.01, 0.01, 0.0), (1, 0, 0, 0)
        lines.append(f'{pad}<body name="s{s}" pos="{_f(pos)}" quat="{_f(quat)}">')
        lines.append(f"{pad}  {inertial}")
        if s == 0:
            lines.append(f'{pad}  <joint name="root" type="free" limited="false"/>')
        joints = {j.axis_letter: j for j in limb.joints} if limb is not None else {}
        for letter in layout.letters[s]:
            j = joints.get(letter)
            if j is not None:
                lines.append(
                    f'{pad}  <joint name="s{s}{letter}" type="hinge" pos="{_f(j.pos)}"'
                    f' axis="{_f(j.axis)}" range="{_f(j.range)}" limited="true"'
                    f' stiffness="{_f(j.stiffness)}" springref="{_f(j.springref)}"'
                    f' damping="{_f(j.damping)}" armature="{_f(j.armature)}"'
                    f' frictionloss="{_f(j.frictionloss)}" margin="{_f(j.margin)}"'
                    f' solreflimit="{_f(j.solref_limit)}" solimplimit="{_f(j.solimp_limit)}"/>'
                )
            else:
                axis = "1 0 0" if letter == "x" else "0 1 0"
                lines.append(
                    f'{pad}  <joint name="s{s}{letter}" type="hinge" axis="{axis}"'
                    ' range="-1 1" limited="true" armature="1"/>'
                )
        gtype = "sphere" if s == 0 else "capsule"
        lines.append(
            f'{pad}  <geom name="g{s}" type="{gtype}" size="{_f(gsize[:1] if s == 0 else gsize[:2])}"'
            f' pos="{_f(gpos)}" quat="{_f(gquat)}" contype="0" conaffinity="0" condim="3"/>'
        )
        for c in _children(tree.parent, s):
            body(c, depth + 1)
        lines.append(f"{pad}</body>")

    body(0, 2)
    lines.append("  </worldbody>")
    lines.append("  <contact>")
    if robot is not None:
        friction = np.max([limb.geom_friction for limb in robot.limbs], axis=0)
    fr = _f([friction[0], friction[0], friction[1], friction[2], friction[2]])
    ground = "floor" if ter is None else "terrain"
    for s in range(tree.num_slots):
        lines.append(f'    <pair name="{ground}:g{s}" geom1="{ground}" geom2="g{s}" condim="3" friction="{fr}"/>')
    for a, b in layout.self_pairs:
        lines.append(f'    <pair name="g{a}:g{b}" geom1="g{a}" geom2="g{b}" condim="3" friction="{fr}"/>')
    lines.append("  </contact>")
    lines.append("  <actuator>")
    for s in range(tree.num_slots):
        gears = {j.axis_letter: j.gear for j in robot.limbs[limb_at[s]].joints} if s in limb_at else {}
        for letter in layout.letters[s]:
            gear = gears.get(letter, 0.0)
            lines.append(
                f'    <motor name="s{s}{letter}" joint="s{s}{letter}" gear="{_f(gear)}"'
                ' ctrlrange="-1 1" ctrllimited="true"/>'
            )
    lines.append("  </actuator>")
    lines.append("</mujoco>")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- compiling


class TemplateError(UserError):
    """A robot that does not compile into the template's shape."""


# Static flags that depend on numeric values (a body whose inertial frame happens to equal its
# frame); set to the general case for every robot so the static fields agree.
_GENERAL_FLAGS = ("body_sameframe", "geom_sameframe", "body_simple", "dof_simplenum")


def compile_robot(layout: TemplateLayout, robot: Robot, slots: Sequence[int]) -> mujoco.MjModel:
    """Robot ``robot`` compiled by MuJoCo into the template's shape, ghosts neutralised."""
    xml = template_mjcf(layout, robot, slots)
    try:
        m = mujoco.MjModel.from_xml_string(xml)
    except Exception as e:
        raise TemplateError(f"{robot.path}: template MJCF does not compile: {e}") from None
    native = mujoco.MjModel.from_xml_string(robot.xml)

    real_bodies = {s + 1 for s in slots}
    real_joints = set()
    for limb, s in zip(robot.limbs, slots):
        for j in limb.joints:
            real_joints.add(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"s{s}{j.axis_letter}"))
    for b in range(1, m.nbody):
        if b not in real_bodies:
            m.body_mass[b] = 0.0
            m.body_inertia[b] = 0.0
            m.body_ipos[b] = 0.0
    for jid in range(1, m.njnt):
        if jid not in real_joints:
            m.jnt_axis[jid] = 0.0
            m.jnt_stiffness[jid] = 0.0
            m.dof_damping[m.jnt_dofadr[jid]] = 0.0
    # Pairs: active iff both geoms are real and the robot has that pair.
    ground = "floor" if layout.terrain is None else "terrain"
    active = {(ground, f"g{s}") for s in slots}
    for a, b in robot.self_collision_pairs(layout.keep_exclusions):
        sa, sb = sorted((slots[a], slots[b]))
        active.add((f"g{sa}", f"g{sb}"))
    for p in range(m.npair):
        g1 = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, m.pair_geom1[p])
        g2 = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, m.pair_geom2[p])
        if (g1, g2) not in active:
            m.pair_margin[p] = PAIR_OFF_MARGIN

    d = mujoco.MjData(m)
    mujoco.mj_setConst(m, d)
    for name in _GENERAL_FLAGS:  # after mj_setConst, which recomputes them
        getattr(m, name)[1:] = 0
    m.geom_sameframe[:] = 0
    # Solver tolerance is scaled by 1 / (meaninertia * nv): keep the robot's own scale.
    m.stat.meaninertia = native.stat.meaninertia * native.nv / m.nv
    return m


def _unify_bounds(models: list[mjx.Model]) -> list[mjx.Model]:
    """MJX keeps a static copy of the geom bounding radii for height-field collisions; give
    every robot the elementwise maximum (a looser bound only culls less)."""
    impls = [mx._impl for mx in models]
    if not hasattr(impls[0], "geom_rbound_hfield"):
        return models
    bound = np.max([np.asarray(i.geom_rbound_hfield) for i in impls], axis=0)
    return [mx.replace(_impl=i.replace(geom_rbound_hfield=bound)) for mx, i in zip(models, impls)]


def _same_static(x, y) -> bool:
    """Equality of static model values, elementwise through tuples and dataclasses of arrays
    (Warp's models hold tuples of tile sets)."""
    if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
        return np.shape(x) == np.shape(y) and np.array_equal(x, y)
    if isinstance(x, tuple):
        return isinstance(y, tuple) and len(x) == len(y) and all(_same_static(u, v) for u, v in zip(x, y))
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return type(x) is type(y) and all(_same_static(getattr(x, f.name), getattr(y, f.name))
                                          for f in dataclasses.fields(x))
    return x == y


def static_differences(a, b) -> list[str]:
    """Names of the static (untraced) fields in which two put models differ; ``_impl.NAME`` for
    the backend's own fields."""
    diffs = []
    for f in dataclasses.fields(a):
        if f.name == "_impl":
            diffs += [f"_impl.{n}" for n in static_differences(a._impl, b._impl)
                      if n != "geom_rbound_hfield"]
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            if x.shape != y.shape or not np.array_equal(x, y):
                diffs.append(f.name)
        elif isinstance(x, (int, str, bytes, tuple)) and not isinstance(x, jax.Array):
            if not _same_static(x, y):
                diffs.append(f.name)
    return diffs


# ----------------------------------------------------------------------------- the template


@dataclasses.dataclass(frozen=True)
class RobotMaps:
    """Per-robot index tables (numpy, leading axis K) between tokens and template slots.

    Tokens are each robot's own limbs in depth-first order (``max_limbs`` of them, padded).
    Action slot ``2 t + a`` is token t's hinge with letter ``LETTERS[a]``.
    """

    token_mask: np.ndarray  # (K, L) bool: real token
    token_body: np.ndarray  # (K, L) int: template body id (slot + 1); 0 (world) for padding
    token_geom: np.ndarray  # (K, L) int: template geom id; 0 for padding
    joint_mask: np.ndarray  # (K, L, 2) bool: token has the x / y hinge (= action mask)
    joint_id: np.ndarray  # (K, L, 2) int: template joint id (0 where masked)
    joint_qposadr: np.ndarray  # (K, L, 2)
    joint_dofadr: np.ndarray  # (K, L, 2)
    actuator_action: np.ndarray  # (K, nu) int: action slot that drives each template motor
    actuator_mask: np.ndarray  # (K, nu) bool: template motor is real for the robot
    qpos_mask: np.ndarray  # (K, nq) bool: coordinates the robot really has (free + hinges)
    qvel_mask: np.ndarray  # (K, nv) bool
    native_qposadr: np.ndarray  # (K, nq_native_max) template qpos address of native coords
    native_dofadr: np.ndarray  # (K, nv_native_max)
    num_limbs: np.ndarray  # (K,) bodies incl. torso
    num_dof: np.ndarray  # (K,) hinges


@dataclasses.dataclass(frozen=True)
class Template:
    """K robots in one template shape: the stacked MJX model (leading axis K on every traced
    field), per-robot index maps, and the host-side MuJoCo models for inspection."""

    robots: tuple[Robot, ...]
    layout: TemplateLayout
    model: mjx.Model  # array leaves have a leading robot axis K
    maps: RobotMaps
    mj_models: tuple[mujoco.MjModel, ...]

    @property
    def num_robots(self) -> int:
        return len(self.robots)

    @property
    def mj_model(self) -> mujoco.MjModel:
        return self.mj_models[0]

    def summary(self) -> dict:
        m = self.mj_model
        robots = self.robots
        return {
            "robots": len(robots),
            "template_bodies": self.layout.num_slots,
            "template_dofs": int(m.nv - 6),
            "template_actuators": int(m.nu),
            "contact_pairs": int(m.npair),
            "floor_pairs": self.layout.num_slots,
            "self_pairs": len(self.layout.self_pairs),
            "max_geom_pairs": self.layout.max_geom_pairs,
            "max_contact_points": self.layout.max_contact_points,
            "robot_bodies_mean": float(np.mean([len(r.limbs) for r in robots])),
            "robot_dofs_mean": float(np.mean([r.dof for r in robots])),
            "robot_pairs_mean": float(
                np.mean(
                    [len(r.self_collision_pairs(self.layout.keep_exclusions)) + len(r.limbs) for r in robots]
                )
            ),
        }


def _put(m: mujoco.MjModel) -> mjx.Model:
    """``mjx.put_model``. MJX refuses a nonzero margin on height-field pairs (its height-field
    colliders ignore margins), but the switched-off terrain pairs of ghost slots carry
    ``PAIR_OFF_MARGIN``; the constraint stage still reads the traced ``pair_margin``
    (active iff dist - margin < 0), so the model is put with those margins at 0 and the traced
    field is then set to the real margins."""
    hf = int(mujoco.mjtGeom.mjGEOM_HFIELD)
    pairs = [p for p in range(m.npair) if hf in (m.geom_type[m.pair_geom1[p]], m.geom_type[m.pair_geom2[p]])]
    if not pairs:
        return mjx.put_model(m, device=jax.devices("cpu")[0], impl="jax")
    margin = m.pair_margin.copy()
    m.pair_margin[pairs] = 0.0
    try:
        mx = mjx.put_model(m, device=jax.devices("cpu")[0], impl="jax")
    finally:
        m.pair_margin[:] = margin
    return mx.replace(pair_margin=jax.device_put(jnp.asarray(margin, mx.pair_margin.dtype), jax.devices("cpu")[0]))


def build_template(
    robots: Sequence[Robot],
    *,
    ground_z: float = 1.0,
    keep_exclusions: bool = True,
    max_limbs: int = MAX_LIMBS,
    layout: TemplateLayout | None = None,
    progress: bool = False,
    terrain: TerrainGeom | None = None,
    cap_self_pairs: bool = True,
    max_contacts: int | Literal["exact"] | None = "exact",
) -> Template:
    """Merges the robots into one template, compiles each into its shape with MuJoCo, checks
    that the static fields agree, and stacks the numeric fields into (K, ...) tables."""
    robots = tuple(robots)
    if not robots:
        raise ValueError("build_template needs at least one robot")
    for r in robots:
        if len(r.limbs) > max_limbs:
            raise TemplateError(f"{r.path}: {len(r.limbs)} limbs exceed max_limbs = {max_limbs}")
    if layout is None:
        layout = make_layout(
            robots, ground_z=ground_z, keep_exclusions=keep_exclusions, max_limbs=max_limbs, terrain=terrain,
            cap_self_pairs=cap_self_pairs, max_contacts=max_contacts,
        )
    iterator = tqdm(zip(robots, layout.tree.slot_of), total=len(robots), desc="compiling robots into the template",
                    file=sys.stderr, disable=not progress)
    mj_models, mx_models = [], []
    for robot, slots in iterator:
        m = compile_robot(layout, robot, slots)
        mx = _put(m)
        if mx_models:
            diffs = static_differences(mx_models[0], mx)
            if diffs:
                raise TemplateError(
                    f"{robot.path}: compiled template differs from the first robot's in static "
                    f"fields {diffs}"
                )
        mj_models.append(m)
        mx_models.append(mx)
    mx_models = _unify_bounds(mx_models)
    stacked = jax.tree.map(lambda *xs: jnp.asarray(np.stack([np.asarray(x) for x in xs])), *mx_models)
    maps = _robot_maps(layout, robots, mj_models[0], max_limbs)
    return Template(robots=robots, layout=layout, model=stacked, maps=maps, mj_models=tuple(mj_models))


def _robot_maps(layout: TemplateLayout, robots: Sequence[Robot], m: mujoco.MjModel, L: int) -> RobotMaps:
    K = len(robots)
    jid = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)  # noqa: E731
    gid = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)  # noqa: E731
    maps = dict(
        token_mask=np.zeros((K, L), bool),
        token_body=np.zeros((K, L), np.int32),
        token_geom=np.zeros((K, L), np.int32),
        joint_mask=np.zeros((K, L, 2), bool),
        joint_id=np.zeros((K, L, 2), np.int32),
        joint_qposadr=np.zeros((K, L, 2), np.int32),
        joint_dofadr=np.zeros((K, L, 2), np.int32),
        actuator_action=np.zeros((K, m.nu), np.int32),
        actuator_mask=np.zeros((K, m.nu), bool),
        qpos_mask=np.zeros((K, m.nq), bool),
        qvel_mask=np.zeros((K, m.nv), bool),
        num_limbs=np.array([len(r.limbs) for r in robots], np.int32),
        num_dof=np.array([r.dof for r in robots], np.int32),
    )
    max_dof = max(r.dof for r in robots)
    native_q = np.zeros((K, 7 + max_dof), np.int32)
    native_v = np.zeros((K, 6 + max_dof), np.int32)
    for k, (robot, slots) in enumerate(zip(robots, layout.tree.slot_of)):
        maps["qpos_mask"][k, :7] = True
        maps["qvel_mask"][k, :6] = True
        native_q[k, :7] = np.arange(7)
        native_v[k, :6] = np.arange(6)
        n = 0
        for t, (limb, s) in enumerate(zip(robot.limbs, slots)):
            maps["token_mask"][k, t] = True
            maps["token_body"][k, t] = s + 1
            maps["token_geom"][k, t] = gid(f"g{s}")
            for j in limb.joints:
                a = LETTERS.index(j.axis_letter)
                j_id = jid(f"s{s}{j.axis_letter}")
                qadr, dadr = m.jnt_qposadr[j_id], m.jnt_dofadr[j_id]
                maps["joint_mask"][k, t, a] = True
                maps["joint_id"][k, t, a] = j_id
                maps["joint_qposadr"][k, t, a] = qadr
                maps["joint_dofadr"][k, t, a] = dadr
                u = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"s{s}{j.axis_letter}")
                maps["actuator_action"][k, u] = 2 * t + a
                maps["actuator_mask"][k, u] = True
                maps["qpos_mask"][k, qadr] = True
                maps["qvel_mask"][k, dadr] = True
                native_q[k, 7 + n] = qadr
                native_v[k, 6 + n] = dadr
                n += 1
    return RobotMaps(native_qposadr=native_q, native_dofadr=native_v, **maps)


if __name__ == "__main__":  # `python -m mmjax.template check|info`: the checker sits above the physics it checks
    from mmjax.equivalence import main

    sys.exit(main())
