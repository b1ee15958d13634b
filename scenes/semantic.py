"""Semantic objects: what a scene contains, by name, colour and room, with an oriented box.

Shared by the apartment generator, the mesh loader (walls only), the navigation grid (footprints)
and the instruction writer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class SemanticObject:
    """One object; `name` is also the name of its collision geom in the scene's MjSpec."""

    name: str
    category: str  # catalogue category, or "wall" / "floor" for structure
    colour: str  # colour name from the catalogue ("" when unnamed)
    room: str  # room name the object stands in; walls: the rooms they separate, joined by "/"
    centre: Vec3  # metres, world frame (z up)
    half_size: Vec3  # metres, in the box's own frame
    yaw_rad: float = 0.0
    material: str = ""
    solid: bool = True  # False: visual only, walked over (rugs)

    def footprint_corners(self) -> np.ndarray:
        """(4, 2) xy corners of the box seen from above."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        hx, hy = self.half_size[0], self.half_size[1]
        local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        rot = np.array([[c, -s], [s, c]])
        return local @ rot.T + np.array(self.centre[:2])

    def distance_xy(self, xy: np.ndarray) -> np.ndarray | float:
        """Distance in the floor plane from point(s) (..., 2) to the box's footprint (0 inside)."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        d = np.asarray(xy, dtype=float) - np.array(self.centre[:2])
        u = np.maximum(np.abs(c * d[..., 0] + s * d[..., 1]) - self.half_size[0], 0.0)
        v = np.maximum(np.abs(-s * d[..., 0] + c * d[..., 1]) - self.half_size[1], 0.0)
        out = np.hypot(u, v)
        return float(out) if out.ndim == 0 else out

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "category": self.category,
            "colour": self.colour,
            "room": self.room,
            "material": self.material,
            "solid": self.solid,
            "centre": list(self.centre),
            "half_size": list(self.half_size),
            "yaw_rad": self.yaw_rad,
        }

    @classmethod
    def from_json(cls, d: dict) -> SemanticObject:
        return cls(
            name=d["name"],
            category=d["category"],
            colour=d["colour"],
            room=d["room"],
            centre=tuple(float(v) for v in d["centre"]),
            half_size=tuple(float(v) for v in d["half_size"]),
            yaw_rad=float(d["yaw_rad"]),
            material=d.get("material", ""),
            solid=bool(d.get("solid", True)),
        )
