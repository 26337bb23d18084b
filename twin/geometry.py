"""Bolt and clearance-hole geometry: ISO tables and the limits they put on the pose.

Dimensions are in millimetres. Hex head bolts follow ISO 4017 (across-flats ``s``,
head height ``k``, minimum bearing-face diameter ``d_w``), socket head cap screws ISO 4762
(head diameter ``d_k``, ``k``, ``d_w``); clearance holes follow ISO 273 (fine / medium /
coarse series).

Coordinates used throughout the twin: the plate's top face is ``z = 0``, the hole axis
is the ``z`` axis and the plate occupies ``-t <= z <= 0``. The pose of a bolt is given
by the lateral offset of its *head centre* (the axis point at mid head height, where
the socket grips and what the vision system reports) and two projection angles of its
axis (pointing from tip to head): ``theta_xz = atan(a_x / a_z)``, ``theta_yz =
atan(a_y / a_z)``. A positive ``theta_xz`` means the head sits further +x than the tip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

ClearanceClass = Literal["fine", "medium", "coarse"]


class Pose(NamedTuple):
    """Posture of a bolt (the twin's one pose type): projection angles of its axis (deg)
    and the head centre's lateral offset (mm), as described in the module docstring."""

    theta_xz_deg: float
    theta_yz_deg: float
    s_x_mm: float
    s_y_mm: float


#: The pose's field names (table columns, FMU variable stems, result columns).
POSE_FIELDS: tuple[str, ...] = Pose._fields

#: ISO 4017 hex head: size -> (s across flats, k head height, d_w min bearing diameter).
ISO4017_HEAD_MM: dict[str, tuple[float, float, float]] = {
    "M6": (10.0, 4.0, 8.88),
    "M8": (13.0, 5.3, 11.63),
    "M10": (16.0, 6.4, 14.63),
    "M12": (18.0, 7.5, 16.63),
    "M14": (21.0, 8.8, 19.64),
    "M16": (24.0, 10.0, 22.49),
    "M20": (30.0, 12.5, 28.19),
    "M24": (36.0, 15.0, 33.61),
}

#: ISO 4762 socket head cap screw: size -> (d_k head diameter, k head height, d_w min).
ISO4762_HEAD_MM: dict[str, tuple[float, float, float]] = {
    "M6": (10.0, 6.0, 9.38),
    "M8": (13.0, 8.0, 12.33),
    "M10": (16.0, 10.0, 15.33),
    "M12": (18.0, 12.0, 17.23),
    "M14": (21.0, 14.0, 20.17),
    "M16": (24.0, 16.0, 23.17),
    "M20": (30.0, 20.0, 28.87),
    "M24": (36.0, 24.0, 34.81),
}
HeadType = Literal["hex", "socket_cap"]

#: ISO 273 clearance hole diameters: size -> {class: hole diameter}.
ISO273_HOLE_MM: dict[str, dict[str, float]] = {
    "M6": {"fine": 6.4, "medium": 6.6, "coarse": 7.0},
    "M8": {"fine": 8.4, "medium": 9.0, "coarse": 10.0},
    "M10": {"fine": 10.5, "medium": 11.0, "coarse": 12.0},
    "M12": {"fine": 13.0, "medium": 13.5, "coarse": 14.5},
    "M14": {"fine": 15.0, "medium": 15.5, "coarse": 16.5},
    "M16": {"fine": 17.0, "medium": 17.5, "coarse": 18.5},
    "M20": {"fine": 21.0, "medium": 22.0, "coarse": 24.0},
    "M24": {"fine": 25.0, "medium": 26.0, "coarse": 28.0},
}

STEEL_DENSITY_KG_M3 = 7850.0
#: Height of the head's lowest rim point above the bearing plane as the twin places a bolt
#: (mm): the socket holds it just clear (a contact starting at zero gap chatters). Whether
#: an initial pose is possible is judged at this gap everywhere (scenario tables, reset
#: options, exports) as the bolt model judges it.
PLACED_BEARING_GAP_MM = 0.01


def nominal_diameter_mm(size: str) -> float:
    """Nominal shank diameter of a metric size name such as ``"M12"``."""
    if size not in ISO4017_HEAD_MM:
        raise ValueError(f"bolt size {size!r} is not in the table; expected one of "
                         f"{', '.join(ISO4017_HEAD_MM)}")
    return float(size[1:])


@dataclass(frozen=True)
class JointGeometry:
    """A hex bolt in a clearance hole through a plate (all lengths in mm)."""

    bolt_diameter_mm: float
    """Shank diameter (nominal size)."""
    bolt_length_mm: float
    """Shank length below the head's bearing face."""
    head_height_mm: float
    """Head height ``k``."""
    head_across_flats_mm: float
    """Width across flats ``s`` (used for the head's mass; a round head is given as the
    hexagon of equal area)."""
    bearing_diameter_mm: float
    """Diameter of the head's bearing face ``d_w``."""
    hole_diameter_mm: float
    """Clearance hole diameter."""
    plate_thickness_mm: float
    """Plate thickness, i.e. engagement length of the shank in the hole."""
    washer_thickness_mm: float = 0.0
    """Washer or gasket under the head (0: the head bears on the plate); it raises the
    bearing plane above the plate's top face, the hole edges stay at the plate."""

    @classmethod
    def iso(cls, size: str = "M12", clearance: ClearanceClass = "medium",
            length_mm: float = 40.0, plate_thickness_mm: float = 20.0,
            hole_diameter_mm: float | None = None,
            washer_thickness_mm: float = 0.0, head: HeadType = "hex") -> JointGeometry:
        """Geometry from the ISO 4017 (hex) or ISO 4762 (socket cap) and ISO 273 tables
        (an explicit hole diameter wins)."""
        d = nominal_diameter_mm(size)
        if head == "socket_cap":
            d_k, k, d_w = ISO4762_HEAD_MM[size]
            s = d_k * math.sqrt(math.pi / (2.0 * math.sqrt(3.0)))  # hex of the same area
        else:
            s, k, d_w = ISO4017_HEAD_MM[size]
        hole = hole_diameter_mm if hole_diameter_mm is not None else ISO273_HOLE_MM[size][clearance]
        geo = cls(d, length_mm, k, s, d_w, hole, plate_thickness_mm, washer_thickness_mm)
        geo.validate()
        return geo

    def validate(self) -> None:
        """Raise ``ValueError`` naming the dimension that is impossible."""
        for name in ("bolt_diameter_mm", "bolt_length_mm", "head_height_mm",
                     "head_across_flats_mm", "bearing_diameter_mm", "hole_diameter_mm",
                     "plate_thickness_mm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} = {value!r}: expected a positive length in mm")
        if not (math.isfinite(self.washer_thickness_mm) and self.washer_thickness_mm >= 0):
            raise ValueError(f"washer_thickness_mm = {self.washer_thickness_mm!r}: expected a "
                             "length >= 0 mm")
        if self.hole_diameter_mm <= self.bolt_diameter_mm:
            raise ValueError(f"hole_diameter_mm = {self.hole_diameter_mm}: must exceed the "
                             f"bolt diameter {self.bolt_diameter_mm} mm (a clearance hole)")
        if self.bolt_length_mm <= self.plate_thickness_mm + self.washer_thickness_mm:
            raise ValueError(f"bolt_length_mm = {self.bolt_length_mm}: the shank must pass "
                             f"through washer and plate ({self.washer_thickness_mm} + "
                             f"{self.plate_thickness_mm} mm)")
        if self.bearing_diameter_mm <= self.hole_diameter_mm:
            raise ValueError(f"bearing_diameter_mm = {self.bearing_diameter_mm}: the head "
                             f"must cover the hole ({self.hole_diameter_mm} mm)")

    @property
    def radial_clearance_mm(self) -> float:
        """Gap between shank and hole wall when the bolt is centred and upright."""
        return 0.5 * (self.hole_diameter_mm - self.bolt_diameter_mm)

    @property
    def limits_text(self) -> str:
        """The clearance's limits for a message about a pose they do not allow."""
        return (f"radial clearance {self.radial_clearance_mm:.6g} mm, max tilt "
                f"{self.max_tilt_deg:.6g} deg")

    @property
    def head_centre_height_mm(self) -> float:
        """Height of the head centre above the bearing face (half the head height)."""
        return 0.5 * self.head_height_mm

    @property
    def max_tilt_deg(self) -> float:
        """Largest tilt the hole allows: shank touching opposite walls at both hole edges.

        Uses the same idealisation as the contact model (the shank's section at a hole
        edge is a circle of the shank radius), ``tan(theta) = 2 c / t``.
        """
        return math.degrees(math.atan(2.0 * self.radial_clearance_mm / self.plate_thickness_mm))

    def mass_kg(self) -> float:
        """Steel mass of shank (cylinder) and head (hexagonal prism)."""
        r = 0.5e-3 * self.bolt_diameter_mm
        shank = math.pi * r * r * self.bolt_length_mm * 1e-3
        s = self.head_across_flats_mm * 1e-3
        head = (math.sqrt(3.0) / 2.0) * s * s * self.head_height_mm * 1e-3
        return STEEL_DENSITY_KG_M3 * (shank + head)

    def placement_mm(self, theta_xz_deg: float, theta_yz_deg: float, s_x_mm: float,
                     s_y_mm: float, bearing_gap_mm: float = 0.0
                     ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """Axis direction (unit, tip -> head) and bearing-face centre of a placed bolt.

        The head centre sits at the offset (``s_x_mm``, ``s_y_mm``) and the lowest point of
        the bearing-face rim ``bearing_gap_mm`` above the bearing plane (washer top).
        """
        tx, ty = math.tan(math.radians(theta_xz_deg)), math.tan(math.radians(theta_yz_deg))
        norm = math.sqrt(tx * tx + ty * ty + 1.0)
        a = (tx / norm, ty / norm, 1.0 / norm)
        rim_drop = 0.5 * self.bearing_diameter_mm * math.sqrt(max(0.0, 1.0 - a[2] * a[2]))
        k2 = self.head_centre_height_mm
        face = (s_x_mm - k2 * a[0], s_y_mm - k2 * a[1],
                self.washer_thickness_mm + rim_drop + bearing_gap_mm)
        return a, face

    def edge_offsets_mm(self, theta_xz_deg: float, theta_yz_deg: float,
                        s_x_mm: float, s_y_mm: float, bearing_gap_mm: float = 0.0
                        ) -> tuple[float, float]:
        """Radial distance of the shank axis from the hole axis at the top and bottom edge
        for a bolt placed as in :meth:`placement_mm`."""
        a, face = self.placement_mm(theta_xz_deg, theta_yz_deg, s_x_mm, s_y_mm,
                                    bearing_gap_mm)
        out = []
        for z_edge in (0.0, -self.plate_thickness_mm):
            s = (z_edge - face[2]) / a[2]
            out.append(math.hypot(face[0] + s * a[0], face[1] + s * a[1]))
        return out[0], out[1]

    def pose_is_feasible(self, theta_xz_deg: float, theta_yz_deg: float,
                         s_x_mm: float, s_y_mm: float, margin_mm: float = 0.0,
                         bearing_gap_mm: float = 0.0) -> bool:
        """True when the shank clears the hole wall at both edges (by ``margin_mm``)."""
        c = self.radial_clearance_mm - margin_mm
        top, bottom = self.edge_offsets_mm(theta_xz_deg, theta_yz_deg, s_x_mm, s_y_mm,
                                           bearing_gap_mm)
        return top <= c and bottom <= c
