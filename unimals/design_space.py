"""Constants of the UNIMAL design space (DERL / MetaMorph) and its two numeric helpers.

Everything here is the design space of the original DERL/MetaMorph generator (``docs/unimals.md``):

* :class:`DesignSpace` holds every range and constant of the design space as one frozen
  dataclass with the original's values as defaults.
* :func:`expand_range` is the expansion of a "range triple" (start, stop, step).
* :func:`sph` is the rounding spherical-to-Cartesian map ``S(rho, theta, phi)``, and
  :func:`sph_sym` the variant the generator uses: for an azimuth above 180 degrees it returns the
  exact y-mirror of ``S(rho, 360 - theta, phi)`` instead of rounding the mirrored direction
  independently (the design space leaves this open). With it a limb and its mirror image always have
  exactly y-negated coordinates, so the symmetry test never fails because of rounding; the only
  orientations this admits that the reference rejects are the diagonal-down pairs
  (theta 45/135 degrees, phi 135 degrees), which the original's separate rounding of the
  mirrored direction breaks by 0.01.

Orientation angles are kept as integer degrees (the grid is 45 degrees) and converted to radians
only inside :func:`sph`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

Vec3 = tuple[float, float, float]


def expand_range(triple: Sequence[float]) -> list[float]:
    """Candidate values of a range: a one-element list is a constant; ``[start, stop, step]``
    expands to ``start, start+step, ...`` strictly below ``stop`` (numpy ``arange`` semantics,
    each value rounded to 2 decimals), then ``stop`` itself."""
    if len(triple) == 1:
        return [triple[0]]
    if len(triple) != 3:
        raise ValueError(f"a range is [value] or [start, stop, step], got {list(triple)}")
    start, stop, step = triple
    if step <= 0 or stop < start:
        raise ValueError(f"bad range triple {list(triple)}")
    n = math.ceil((stop - start) / step)  # numpy arange length
    out = [round(start + i * step, 2) for i in range(n)]
    out = [v for v in out if v < stop]
    out.append(stop)
    # integers stay integers (densities, gears) so files read "600", not "600.0"
    if all(float(v).is_integer() for v in out) and all(isinstance(v, int) for v in triple):
        out = [int(v) for v in out]
    return out


def _clean(v: float) -> float:
    return v + 0.0  # replaces -0.0 by +0.0


def sph(rho: float, theta_deg: float, phi_deg: float, decimals: int = 2) -> Vec3:
    """``S(rho, theta, phi) = (rho sin(phi) cos(theta), rho sin(phi) sin(theta), rho cos(phi))``,
    evaluated in float64 left to right, each component rounded with Python ``round`` to
    ``decimals`` and negative zero replaced by +0.0. theta is the azimuth from +x towards
    +y, phi the polar angle from +z, both in degrees here."""
    t = math.radians(theta_deg)
    p = math.radians(phi_deg)
    x = rho * math.sin(p) * math.cos(t)
    y = rho * math.sin(p) * math.sin(t)
    z = rho * math.cos(p)
    return (_clean(round(x, decimals)), _clean(round(y, decimals)), _clean(round(z, decimals)))


def sph_sym(rho: float, theta_deg: float, phi_deg: float, decimals: int = 2) -> Vec3:
    """:func:`sph` made exactly mirror-symmetric: for theta in (180, 360) degrees the result is
    ``S(rho, 360 - theta, phi)`` with y negated (exact y negation). For every
    other theta it equals :func:`sph`. It agrees with :func:`sph` everywhere except the
    rounding cases (phi 135 with theta 225/315 at a few distances)."""
    theta_deg = theta_deg % 360
    if theta_deg > 180:
        x, y, z = sph(rho, 360 - theta_deg, phi_deg, decimals)
        return (x, _clean(-y), z)
    return sph(rho, theta_deg, phi_deg, decimals)


JOINT_ANGLE_LIST: tuple[tuple[int, int], ...] = (
    (-30, 0),
    (0, 30),
    (-30, 30),
    (-45, 45),
    (-45, 0),
    (0, 45),
    (-60, 0),
    (0, 60),
    (-60, 60),
    (-90, 0),
    (0, 90),
    (-60, 30),
    (-30, 60),
)


@dataclasses.dataclass(frozen=True)
class DesignSpace:
    """The UNIMAL design space. Defaults are the original's configuration.

    Ranges are range triples (see :func:`expand_range`); the ``*_values`` properties give the
    expanded candidate lists. Angles are in degrees.
    """

    torso_radius_range: tuple[float, ...] = (0.10,)
    torso_density_range: tuple[int, ...] = (500, 1000, 100)
    torso_condim: int = 3
    torso_modes: tuple[str, ...] = ("horizontal_y", "vertical")
    limb_radius_range: tuple[float, ...] = (0.05,)
    limb_height_range: tuple[float, ...] = (0.2, 0.4, 0.1)
    limb_density_range: tuple[int, ...] = (500, 1000, 100)
    motor_gear_range: tuple[int, ...] = (150, 300, 50)
    num_limbs_range: tuple[int, ...] = (2, 8, 1)  # initial-population limb target
    max_limbs: int = 10  # hard cap on limbs, torso not counted
    joint_axis: tuple[str, ...] = ("x", "y", "xy")
    joint_angle_list: tuple[tuple[int, int], ...] = JOINT_ANGLE_LIST
    theta_deg: tuple[int, ...] = (0, 45, 90, 135, 180, 225, 270, 315)
    phi_deg: tuple[int, ...] = (90, 135, 180)
    floor_offset: float = 0.2
    grow_attempts: int = 50  # attempts of one grow_limb
    decimals: int = 2  # rounding of every coordinate produced by S
    # Default joint class ``normal_joint`` of the robot files; variants override damping/armature per joint.
    joint_damping: float = 1.0
    joint_stiffness: float = 1.0
    joint_armature: float = 1.0
    timestep: float = 0.005
    # Optional sampling weights (None: uniform, the reference). Same length as the candidates.
    limb_height_weights: tuple[float, ...] | None = None
    gear_weights: tuple[float, ...] | None = None
    limb_density_weights: tuple[float, ...] | None = None
    torso_density_weights: tuple[float, ...] | None = None
    phi_weights: tuple[float, ...] | None = None

    @property
    def torso_radius(self) -> float:
        """R = 0.1 (the range is a constant)."""
        return float(expand_range(self.torso_radius_range)[0])

    @property
    def limb_radius(self) -> float:
        """r = 0.05 (the range is a constant)."""
        return float(expand_range(self.limb_radius_range)[0])

    @property
    def limb_height_values(self) -> list[float]:
        return [float(v) for v in expand_range(self.limb_height_range)]

    @property
    def limb_density_values(self) -> list[int]:
        return expand_range(self.limb_density_range)

    @property
    def torso_density_values(self) -> list[int]:
        return expand_range(self.torso_density_range)

    @property
    def gear_values(self) -> list[int]:
        return expand_range(self.motor_gear_range)

    @property
    def num_limbs_values(self) -> list[int]:
        return expand_range(self.num_limbs_range)


DEFAULT = DesignSpace()

# The same design space with sampling biased towards the evolved benchmark's marginals:
# heights 0.2/0.3/0.4 at 16/37/46 %, gears 150/200/250/300 at 38/21/24/17 %, limb density 1000
# at 55 % and 900 at 24 % (the rest split evenly), torso density 500..1000 at 17/13/6/35/9/20 %,
# and straight-down limbs (phi 180) at 14 % (the 86 % split evenly between phi 90 and 135, which
# the benchmark's statistics do not separate). Every robot it yields is still inside the design space.
BENCHMARK_BIASED = DesignSpace(
    limb_height_weights=(16, 37, 46),
    gear_weights=(38, 21, 24, 17),
    limb_density_weights=(5.25, 5.25, 5.25, 5.25, 24, 55),
    torso_density_weights=(17, 13, 6, 35, 9, 20),
    phi_weights=(43, 43, 14),
)

# Benchmark (unimals_100 train) limb-count histogram, used by ``unimals.generate`` to draw
# a robot's target limb count so generated robots resemble the evolved benchmark in size.
BENCHMARK_LIMB_HISTOGRAM: dict[int, int] = {4: 1, 5: 5, 6: 8, 7: 16, 8: 28, 9: 26, 10: 16}

# MetaMorph's zero-shot variation table. Continuous ranges; ``*_scale`` are multipliers.
VARIANT_RANGES: dict[str, tuple[float, float]] = {
    "limb_radius": (0.03, 0.05),
    "limb_height": (0.15, 0.45),
    "armature": (0.1, 2.0),
    "density_scale": (0.8, 1.2),
    "damping": (0.01, 5.0),
    "gear_scale": (0.8, 1.2),
}


def range_overlap_fraction(original: tuple[float, float], new: tuple[float, float]) -> float:
    """Fraction of the original joint range covered by the new one (MetaMorph's joint-angle variant rule)."""
    lo_o, hi_o = original
    lo_n, hi_n = new
    overlap = max(0.0, min(hi_o, hi_n) - max(lo_o, lo_n))
    return overlap / (hi_o - lo_o)


def allowed_joint_ranges(
    original: tuple[float, float], space: DesignSpace = DEFAULT, min_overlap: float = 0.5
) -> list[tuple[int, int]]:
    """The pairs of the joint-angle list whose overlap with ``original`` covers at least
    ``min_overlap`` of the original range's length (the original itself qualifies)."""
    return [r for r in space.joint_angle_list if range_overlap_fraction(original, r) >= min_overlap]
