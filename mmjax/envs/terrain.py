"""Terrains generated on device, one per env and episode, as the original MetaMorph tasks make them.

Every non-flat task is one world height field (``TerrainGeom`` in the template) whose elevation
data is per env: the traced ``hfield_data`` of the env's MJX model. Each generator returns the
absolute-height array ``H`` (rows grow towards -y, columns towards +x, 0.1 m cells) that
the heightmap observation reads; the physics data is the same array, so what the robot sees is
what it walks on:

* ``exact_heightmap=True`` (default, the fix of the original's mirrored, stretched fields): the height-field vertices sit at the
  cell centres, exactly 0.1 m apart, and MuJoCo's row 0 (at -y) is H's last row, so the
  physics is not mirrored in y;
* ``exact_heightmap=False`` (the original): the field spans the full cell extent (vertex spacing
  ``2 * half_length / (n - 1)``) and H's row 0 is MuJoCo's row 0 (mirrored in y). The original
  stretched each segment separately; here the stretch is over the whole corridor.

Tasks
    vt         corridor x in [-3, 107], |y| <= 20: start flat, then flat + {hill, steps, rubble}
               segments (the ranges are below, in cells), base height 1.
    obstacles  corridor x in [-3, 97], |y| <= 20 plus 1 m boundary walls; 50 placement attempts
               of cuboids with half-sizes in {0.5, ..., 1.0} (footprint 1-2 m), rejection on
               overlap, 10 tries each. An obstacle is a 2 m block resting on the floor
               (top at z = 3, what the original's heightmap reports; the original's boxes float
               0.1 m above the floor and reach z = 5.1). Walls: top z = 3 (the original's
               heightmap says 4; ``obstacles_on_floor=False`` reports 4).
    cylinders  the obstacle task with round obstacles, rasterised on the 0.1 m grid (a cell is
               inside if its centre is). Size distribution (ours; the original ships none):
               radius uniform in {0.3, 0.4, 0.5, 0.6} m (diameters 0.6-1.2 m, thinner than the
               cuboids' 1-2 m footprints), 2 m tall, the same 50 attempts and placement rules.
    escape     a bowl (half size S = 50, max height 1.3, bumps on a 2 m grid upsampled by a cubic
               spline, ring ridge at radius 25 m); the whole world is shifted up by the 1 m base
               used by every other task (the original spawns at z_xml on a bowl at z ~ 0), so
               heights relative to the ground are unchanged.

Everything physical about an obstacle is in the height field: collisions use MJX's
height-field prisms, so a block's side is a 0.1 m-wide ramp between the last floor and the
first block cell centre (a wall tilted by ~3 degrees), and a cylinder is its raster.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from scipy import ndimage

from mmjax.envs.observations import GAP_DEPTH
from mmjax.template import TerrainGeom

DIVS = 10
BASE = 1.0  # TERRAIN.SIZE[2]: flat ground top
HFIELD_BASE = 0.1  # MuJoCo height-field base thickness

# VT, in cells (0.1 m); lengths are full lengths (twice the original's half-lengths).
VT_START_FLAT = 3
VT_SIZE = (55, 20)
VT_FLAT_LENS = (20, 40, 60)
VT_HILL_LENS = (80, 160)
VT_STEP_LENS = (240, 320)
VT_RUBBLE_LENS = (80, 160)
VT_HILL_HEIGHTS = (0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2)
VT_STEP_LEVELS = (0.0, 0.2, 0.4, 0.6, 0.6, 0.4, 0.2, 0.0)  # per eighth of the segment
VT_RUBBLE_WIDTHS = tuple(range(10, 20))
VT_RUBBLE_FREQS = (10.0, 15.0)
VT_RUBBLE_CLIPS = (0.2, 0.3)
VT_ITERATIONS = 32  # loop bound: each iteration adds >= 2 m; 32 always reach 110 m
VT_MAX_STRIPS = 40  # 400 rows / 10 rows per strip at least

# Obstacles
OBS_START_FLAT = 3
OBS_SIZE = (50, 20)
OBS_WALL = 10  # 1 m boundary walls, in cells
OBS_NUM = 50
OBS_TRIES = 10
OBS_BUFFER = 60  # PLACEMENT_BUFFER_LEN 3 m x 10 x 2
OBS_BOX_HALF = (5, 6, 7, 8, 9, 10)  # half-sizes 0.5..1.0 m in cells
CYL_RADII = (0.3, 0.4, 0.5, 0.6)  # ours, see the module docstring
OBS_TOP = 3.0  # obstacle and wall top (z)
WALL_REPORTED_REFERENCE = 4.0

# Escape bowl
BOWL_S = 50
BOWL_MAX_Z = 1.3


@dataclasses.dataclass(frozen=True)
class TerrainSpec:
    """Static shape and placement of one task's terrain array."""

    task: str
    nrow: int
    ncol: int
    x0: float  # world x of column 0's left edge
    y_top: float  # world y of row 0's upper edge
    zscale: float  # height-field elevation scale: data = H / zscale
    exact: bool
    wall: int = 0  # border cells that are boundary walls (obstacle tasks)
    wall_reported: float = OBS_TOP

    @property
    def size(self) -> int:
        return self.nrow * self.ncol

    def geom(self) -> TerrainGeom:
        cx = self.x0 + self.ncol / (2 * DIVS)
        cy = self.y_top - self.nrow / (2 * DIVS)
        if self.exact:  # vertices at cell centres, 0.1 m apart
            rx, ry = (self.ncol - 1) / (2 * DIVS), (self.nrow - 1) / (2 * DIVS)
        else:  # the reference: the field spans the cells' full extent
            rx, ry = self.ncol / (2 * DIVS), self.nrow / (2 * DIVS)
        return TerrainGeom(nrow=self.nrow, ncol=self.ncol, size=(rx, ry, self.zscale, HFIELD_BASE), pos=(cx, cy, 0.0))

    # -- array <-> physics data
    def to_data(self, H: jax.Array) -> jax.Array:
        """(nrow, ncol) absolute heights -> flat MuJoCo elevation data (row 0 at -y)."""
        if self.exact:
            H = H[::-1]
        return (H / self.zscale).reshape(-1)

    def lookup(self, data: jax.Array, r: jax.Array, c: jax.Array) -> jax.Array:
        """Absolute height of cells (r, c) of H from one env's flat data; GAP_DEPTH outside."""
        inside = (r >= 0) & (r < self.nrow) & (c >= 0) & (c < self.ncol)
        rr = jnp.clip(r, 0, self.nrow - 1)
        cc = jnp.clip(c, 0, self.ncol - 1)
        if self.exact:
            rr = self.nrow - 1 - rr
        h = data[rr * self.ncol + cc] * self.zscale
        if self.wall and self.wall_reported != OBS_TOP:
            w = self.wall
            border = (r < w) | (r >= self.nrow - w) | (c < w) | (c >= self.ncol - w)
            h = jnp.where(border, self.wall_reported, h)
        return jnp.where(inside, h, GAP_DEPTH)

    def cell(self, x: jax.Array, y: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The cell (row, col) of H containing world point (x, y)."""
        c = jnp.floor(DIVS * (x - self.x0)).astype(jnp.int32)
        if self.exact:  # row r covers y in (y_top - (r + 1) / 10, y_top - r / 10]
            r = jnp.floor(DIVS * (self.y_top - y)).astype(jnp.int32)
        else:  # the reference: row = R/2 - floor(10 y), one row off for non-grid y
            r = (self.nrow // 2 - jnp.floor(DIVS * y)).astype(jnp.int32)
        return r, c

    def cell_center(self, r, c):
        """World (x, y) of cell centres in the physics surface's convention."""
        return self.x0 + (np.asarray(c) + 0.5) / DIVS, self.y_top - (np.asarray(r) + 0.5) / DIVS


def spec_for(task: str, exact: bool = True, obstacles_on_floor: bool = True) -> TerrainSpec | None:
    if task == "ft":
        return None
    if task == "vt":
        L, W = VT_SIZE
        return TerrainSpec(task, 2 * DIVS * W, 2 * DIVS * L, -VT_START_FLAT, W, BASE + max(VT_HILL_HEIGHTS), exact)
    if task in ("obstacles", "cylinders"):
        L, W = OBS_SIZE
        w = OBS_WALL
        return TerrainSpec(
            task, 2 * DIVS * W + 2 * w, 2 * DIVS * L + 2 * w, -OBS_START_FLAT - w / DIVS, W + w / DIVS, OBS_TOP, exact,
            wall=w, wall_reported=OBS_TOP if obstacles_on_floor else WALL_REPORTED_REFERENCE,
        )
    if task == "escape":
        S = BOWL_S
        return TerrainSpec(task, 2 * DIVS * S, 2 * DIVS * S, -S, S, BASE + 2 * BOWL_MAX_Z, exact)  # spline overshoot
    raise ValueError(f"unknown task {task!r}")


def _choice(key, values, shape=()):
    return jnp.asarray(values)[jax.random.randint(key, shape, 0, len(values))]


# ----------------------------------------------------------------------------- VT


def vt_heights(key: jax.Array, spec: TerrainSpec) -> jax.Array:
    """(400, 1100) absolute heights of one variable-terrain corridor."""
    R, C, n = spec.nrow, spec.ncol, VT_ITERATIONS
    ks = jax.random.split(key, 10)
    kind = jax.random.randint(ks[0], (n,), 0, 3)  # 0 hill, 1 steps, 2 rubble
    flat = _choice(ks[1], VT_FLAT_LENS, (n,))
    length = jnp.stack([_choice(ks[2], VT_HILL_LENS, (n,)), _choice(ks[3], VT_STEP_LENS, (n,)),
                        _choice(ks[4], VT_RUBBLE_LENS, (n,))])[kind, jnp.arange(n)]
    hill_h = _choice(ks[5], VT_HILL_HEIGHTS, (n,))
    widths = _choice(ks[6], VT_RUBBLE_WIDTHS, (n, VT_MAX_STRIPS))
    freqs = _choice(ks[7], VT_RUBBLE_FREQS, (n, VT_MAX_STRIPS))
    clips = _choice(ks[8], VT_RUBBLE_CLIPS, (n, VT_MAX_STRIPS))

    def body(end, i):
        active = end < C
        e1 = jnp.where(active, end + jnp.minimum(flat[i], C - end), end)  # a flat, shortened to fit
        ok = active & (e1 + length[i] <= C)  # the segment, skipped if it would overshoot
        return jnp.where(ok, e1 + length[i], e1), (ok, e1)

    _, (ok, start) = jax.lax.scan(body, jnp.int32(DIVS * 2 * VT_START_FLAT), jnp.arange(n))
    cols = jnp.arange(C)
    inseg = ok[:, None] & (cols >= start[:, None]) & (cols < (start + length)[:, None])  # (n, C)
    has = inseg.any(0)
    seg = jnp.argmax(inseg, 0)
    j = (cols - start[seg]).astype(jnp.float32)
    ln = length[seg]
    t = j / (ln - 1).astype(jnp.float32)
    hill = hill_h[seg] * jnp.sin(jnp.pi * t)
    steps = jnp.asarray(VT_STEP_LEVELS)[jnp.clip((cols - start[seg]) * 8 // ln, 0, 7)]
    # rubble: strips across y with their own frequency and clip level
    strip = jax.vmap(lambda cw: jnp.searchsorted(cw, jnp.arange(R), side="right"))(jnp.cumsum(widths, 1))  # (n, R)
    f_row = jnp.take_along_axis(freqs, strip, 1)[seg].T  # (R, C)
    c_row = jnp.take_along_axis(clips, strip, 1)[seg].T
    phase = jnp.mod(f_row * jnp.pi * t[None, :], 2 * jnp.pi)
    tri = jnp.where(phase < jnp.pi, 2 * phase / jnp.pi, 2 - 2 * (phase - jnp.pi) / jnp.pi)
    rubble = jnp.minimum(c_row, tri)
    k = kind[seg]
    profile = jnp.where(k[None] == 2, rubble, jnp.where(k == 0, hill, steps)[None])
    H = BASE + jnp.where(has[None], profile, 0.0)
    return jnp.round(H, 3)


# ----------------------------------------------------------------------------- obstacles


def obstacle_layout(key: jax.Array, cylinders: bool, num: int = OBS_NUM):
    """Placement on the (400, 1000) occupancy grid (row towards +y): (centre row, centre col,
    half-width rows, half-length cols, radius cells, placed) per attempt."""
    R0, C0 = 2 * DIVS * OBS_SIZE[1], 2 * DIVS * OBS_SIZE[0]
    ks = jax.random.split(key, 5)
    if cylinders:
        radius = _choice(ks[0], CYL_RADII, (num,))
        hl = jnp.ceil(DIVS * radius - 1e-6).astype(jnp.int32)
        hw = hl
    else:
        hl = _choice(ks[0], OBS_BOX_HALF, (num,))
        hw = _choice(ks[1], OBS_BOX_HALF, (num,))
        radius = jnp.zeros((num,))
    u_r = jax.random.uniform(ks[2], (num, OBS_TRIES))
    u_c = jax.random.uniform(ks[3], (num, OBS_TRIES))
    # randint(lo, hi) with per-obstacle bounds
    rlo, rhi = hw, R0 - hw
    clo, chi = hl + OBS_BUFFER, C0 - hl - OBS_BUFFER
    rows = (rlo[:, None] + jnp.floor(u_r * (rhi - rlo)[:, None])).astype(jnp.int32)
    cols = (clo[:, None] + jnp.floor(u_c * (chi - clo)[:, None])).astype(jnp.int32)

    def place(carry, i):
        pr, pc, pw, pl, pok = carry  # placed so far (num,)
        r, c = rows[i], cols[i]  # (tries,)
        over = ((r[:, None] - hw[i] < pr + pw) & (pr - pw < r[:, None] + hw[i])
                & (c[:, None] - hl[i] < pc + pl) & (pc - pl < c[:, None] + hl[i]) & pok)
        free = ~over.any(1)
        ok = free.any()
        t = jnp.argmax(free)
        carry = (pr.at[i].set(r[t]), pc.at[i].set(c[t]), pw.at[i].set(hw[i]), pl.at[i].set(hl[i]), pok.at[i].set(ok))
        return carry, None

    z = jnp.zeros((num,), jnp.int32)
    (pr, pc, pw, pl, pok), _ = jax.lax.scan(place, (z, z, z, z, jnp.zeros((num,), bool)), jnp.arange(num))
    return pr, pc, pw, pl, radius * DIVS, pok


def obstacle_heights(key: jax.Array, spec: TerrainSpec, cylinders: bool) -> jax.Array:
    """(420, 1020) absolute heights: floor 1, walls and obstacles 3."""
    R, C, w = spec.nrow, spec.ncol, spec.wall
    pr, pc, pw, pl, rad, ok = obstacle_layout(key, cylinders)
    H = jnp.full((R, C), BASE)
    H = H.at[:w].set(OBS_TOP).at[-w:].set(OBS_TOP).at[:, :w].set(OBS_TOP).at[:, -w:].set(OBS_TOP)
    d = jnp.arange(-10, 10)
    da, db = jnp.meshgrid(d, d, indexing="ij")  # window offsets (rows, cols)

    def window(r, c, hw, hl, radius, placed):
        if cylinders:
            inside = (da + 0.5) ** 2 + (db + 0.5) ** 2 < radius**2
        else:
            inside = (da >= -hw) & (da < hw) & (db >= -hl) & (db < hl)
        inside &= placed
        occ_r = r + da  # occupancy row (towards +y) -> H row (towards -y)
        hr = (R - w - 1) - occ_r
        hc = c + db + w
        return hr.reshape(-1), hc.reshape(-1), jnp.where(inside, OBS_TOP, 0.0).reshape(-1)

    hr, hc, val = jax.vmap(window)(pr, pc, pw, pl, rad, ok)
    H = H.at[hr.reshape(-1), hc.reshape(-1)].max(val.reshape(-1), mode="drop")
    return H


# ----------------------------------------------------------------------------- escape bowl


@functools.lru_cache(maxsize=4)
def _zoom_matrix(n: int, factor: int) -> np.ndarray:
    """(n * factor, n) matrix of scipy's cubic-spline ``zoom`` (order 3) along one axis; the
    2-D zoom is separable, so ``zoom(B) = M @ B @ M.T``."""
    eye = np.eye(n)
    return np.stack([ndimage.zoom(eye[i], factor, order=3) for i in range(n)], axis=1).astype(np.float32)


def bowl_heights(key: jax.Array, spec: TerrainSpec) -> jax.Array:
    """(1000, 1000) absolute heights of the escape bowl, shifted up by 1 m."""
    S, res = BOWL_S, spec.nrow
    u = jnp.linspace(-1.0, 1.0, res)
    rho = jnp.clip(jnp.sqrt(u[:, None] ** 2 + u[None, :] ** 2), 0.04, 1.0)
    bowl = 0.5 - jnp.cos(2 * jnp.pi * rho) / 2
    bumps = jax.random.uniform(key, (S, S), minval=0.15, maxval=1.0)
    M = jnp.asarray(_zoom_matrix(S, res // S))
    up = M @ bumps @ M.T
    return jnp.round(BASE + up * bowl * BOWL_MAX_Z, 3)


def device_bytes_limit() -> int | None:
    """The default device's memory for arrays (bytes), where JAX reports it (GPUs); None on
    the CPU, whose memory the operating system manages."""
    try:
        stats = jax.devices()[0].memory_stats()
    except Exception:  # noqa: BLE001 - a backend without memory statistics
        return None
    return int(stats["bytes_limit"]) if stats and "bytes_limit" in stats else None


def check_terrain_memory(spec: TerrainSpec | None, num_envs: int, bytes_limit: int | None,
                         fraction: float = 0.25) -> None:
    """Every env keeps its own float32 terrain array (the escape bowl is 1000 x 1000 cells,
    3.8 MiB), so the batch's terrains alone grow with the env count; refuse a batch whose
    terrains would take more than `fraction` of the device's memory (the rest is for the
    physics state, the rollout and XLA's temporaries, which can hold another copy of the
    terrains), naming the largest that fits, instead of failing later inside XLA with an
    out-of-memory error."""
    if spec is None or bytes_limit is None:
        return
    per_env = spec.size * 4
    need = num_envs * per_env
    if need > fraction * bytes_limit:
        most = int(fraction * bytes_limit // per_env)
        raise ValueError(
            f"task {spec.task!r} keeps a {spec.nrow} x {spec.ncol} float32 terrain per env "
            f"({per_env / 2**20:.1f} MiB): {num_envs} envs need {need / 2**30:.1f} GiB, more than "
            f"{fraction:.0%} of this device's {bytes_limit / 2**30:.1f} GiB; use at most {most} envs")


def generate(key: jax.Array, spec: TerrainSpec) -> jax.Array:
    """One env's absolute-height array for ``spec.task``."""
    if spec.task == "vt":
        return vt_heights(key, spec)
    if spec.task == "obstacles":
        return obstacle_heights(key, spec, cylinders=False)
    if spec.task == "cylinders":
        return obstacle_heights(key, spec, cylinders=True)
    if spec.task == "escape":
        return bowl_heights(key, spec)
    raise ValueError(spec.task)


def generate_data(key: jax.Array, spec: TerrainSpec) -> jax.Array:
    """One env's flat physics elevation data (what goes into ``hfield_data``)."""
    return spec.to_data(generate(key, spec))
