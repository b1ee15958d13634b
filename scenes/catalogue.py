"""The furniture, room and colour catalogue of the procedural apartments.

Everything here is data: the generator draws from it, the instruction writer names things with it.
Sizes are integer centimetres so that the generator's output is exact on every machine.
"""

from __future__ import annotations

from dataclasses import dataclass

#: named colours (sRGB 0..1); names are what instructions say ("the blue sofa")
COLOURS: dict[str, tuple[float, float, float]] = {
    "red": (0.80, 0.12, 0.12),
    "green": (0.15, 0.62, 0.20),
    "blue": (0.14, 0.30, 0.80),
    "yellow": (0.92, 0.82, 0.15),
    "orange": (0.95, 0.50, 0.10),
    "purple": (0.52, 0.20, 0.65),
    "pink": (0.95, 0.55, 0.70),
    "teal": (0.10, 0.60, 0.60),
    "brown": (0.45, 0.28, 0.14),
    "white": (0.93, 0.93, 0.93),
    "black": (0.08, 0.08, 0.08),
    "grey": (0.50, 0.50, 0.50),
    "beige": (0.85, 0.78, 0.62),
}

#: PBR-ish parameters per material name: (specular, shininess, reflectance)
MATERIALS: dict[str, tuple[float, float, float]] = {
    "wood": (0.2, 0.3, 0.0),
    "fabric": (0.05, 0.05, 0.0),
    "metal": (0.8, 0.8, 0.1),
    "ceramic": (0.6, 0.7, 0.05),
    "plastic": (0.4, 0.5, 0.0),
    "leaves": (0.05, 0.1, 0.0),
    "stone": (0.3, 0.4, 0.02),
}

WALL_COLOUR = (0.88, 0.87, 0.84)


@dataclass(frozen=True)
class RoomType:
    name: str
    floor_rgb: tuple[float, float, float]  # distinct per type so rooms differ at a glance
    floor_checker: bool  # tiled floors (kitchen, bathroom) get a checker texture
    required: tuple[str, ...]  # categories every room of this type has
    optional: tuple[str, ...]  # drawn from to fill the room


ROOM_TYPES: tuple[RoomType, ...] = (
    RoomType(
        "living room",
        (0.62, 0.45, 0.28),
        False,
        ("sofa", "tv stand"),
        ("armchair", "coffee table", "plant", "floor lamp", "bookshelf", "rug"),
    ),
    RoomType(
        "kitchen",
        (0.80, 0.80, 0.78),
        True,
        ("fridge", "counter"),
        ("stove", "cabinet", "plant", "table", "chair"),
    ),
    RoomType(
        "bedroom",
        (0.74, 0.66, 0.52),
        False,
        ("bed",),
        ("wardrobe", "nightstand", "floor lamp", "rug", "desk"),
    ),
    RoomType("bathroom", (0.62, 0.78, 0.86), True, ("toilet", "bathtub"), ("sink", "cabinet", "plant")),
    RoomType("hallway", (0.36, 0.36, 0.38), False, (), ("plant", "cabinet", "floor lamp", "shelf", "rug")),
    RoomType(
        "office", (0.55, 0.62, 0.55), False, ("desk", "office chair"), ("bookshelf", "plant", "floor lamp")
    ),
    RoomType("dining room", (0.70, 0.40, 0.32), False, ("table",), ("chair", "cabinet", "plant", "shelf")),
    RoomType("laundry room", (0.86, 0.84, 0.62), True, ("washing machine",), ("shelf", "cabinet", "sink")),
)
ROOM_TYPE_BY_NAME: dict[str, RoomType] = {r.name: r for r in ROOM_TYPES}


@dataclass(frozen=True)
class Category:
    name: str
    width_cm: tuple[int, int]  # along the wall it stands against (x before yaw)
    depth_cm: tuple[int, int]
    height_cm: tuple[int, int]
    colours: tuple[str, ...]
    material: str
    against_wall: bool  # False: placed free in the room (tables, rugs)
    solid: bool = True  # False: visual only, the robot walks over it (rugs)


CATEGORIES: tuple[Category, ...] = (
    Category(
        "sofa", (180, 230), (85, 100), (80, 95), ("blue", "red", "grey", "green", "beige"), "fabric", True
    ),
    Category(
        "armchair", (75, 95), (75, 90), (80, 100), ("orange", "purple", "teal", "brown"), "fabric", True
    ),
    Category("coffee table", (90, 120), (50, 70), (40, 48), ("brown", "white", "black"), "wood", False),
    Category("tv stand", (120, 180), (40, 50), (50, 60), ("black", "white", "brown"), "wood", True),
    Category("bed", (140, 180), (200, 210), (50, 65), ("white", "blue", "pink", "beige"), "fabric", True),
    Category("nightstand", (40, 55), (35, 45), (50, 60), ("brown", "white"), "wood", True),
    Category("wardrobe", (100, 160), (55, 65), (190, 220), ("brown", "white", "grey"), "wood", True),
    Category("desk", (110, 150), (60, 75), (72, 76), ("brown", "white", "black"), "wood", True),
    Category("office chair", (55, 65), (55, 65), (90, 110), ("black", "red", "blue"), "plastic", False),
    Category("bookshelf", (80, 120), (30, 40), (180, 200), ("brown", "white", "black"), "wood", True),
    Category("table", (120, 180), (80, 100), (73, 77), ("brown", "white", "black"), "wood", False),
    Category("chair", (42, 50), (45, 52), (85, 95), ("brown", "red", "green", "yellow"), "wood", True),
    Category("fridge", (60, 80), (60, 70), (170, 195), ("white", "grey", "black"), "metal", True),
    Category("counter", (180, 260), (60, 65), (88, 92), ("white", "grey", "brown"), "stone", True),
    Category("stove", (60, 76), (60, 65), (88, 92), ("black", "white"), "metal", True),
    Category("toilet", (38, 45), (65, 72), (75, 80), ("white",), "ceramic", True),
    Category("bathtub", (150, 175), (70, 80), (55, 60), ("white", "blue"), "ceramic", True),
    Category("sink", (50, 70), (45, 55), (85, 90), ("white", "grey"), "ceramic", True),
    Category("cabinet", (60, 120), (40, 50), (80, 120), ("yellow", "teal", "white", "brown"), "wood", True),
    Category("shelf", (80, 120), (30, 35), (100, 150), ("black", "white", "orange"), "metal", True),
    Category("washing machine", (60, 60), (60, 60), (85, 85), ("white", "grey"), "metal", True),
    Category("plant", (35, 50), (35, 50), (80, 150), ("green",), "leaves", True),
    Category("floor lamp", (30, 40), (30, 40), (150, 180), ("yellow", "white", "black"), "metal", True),
    Category(
        "rug", (140, 220), (100, 160), (1, 1), ("red", "blue", "purple", "beige"), "fabric", False, False
    ),
)
CATEGORY_BY_NAME: dict[str, Category] = {c.name: c for c in CATEGORIES}
