"""Two rooms joined by a doorway, as boxes: the scene the mesh and USD tests author in their formats."""

from scenes.semantic import SemanticObject


def _box(name, cat, x0, y0, z0, x1, y1, z1) -> SemanticObject:
    centre = ((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2)
    return SemanticObject(name, cat, "", "", centre, ((x1 - x0) / 2, (y1 - y0) / 2, (z1 - z0) / 2))


def two_rooms(door_width_m: float, with_table: bool = False) -> list[SemanticObject]:
    """Two 4 x 6 m rooms, 12 cm walls 2.5 m tall, a doorway of `door_width_m` in the middle wall."""
    lo, hi = 3.0 - door_width_m / 2, 3.0 + door_width_m / 2
    boxes = [
        _box("floor", "floor", 0, 0, -0.1, 8, 6, 0),
        _box("w_s", "wall", 0, -0.06, 0, 8, 0.06, 2.5),
        _box("w_n", "wall", 0, 5.94, 0, 8, 6.06, 2.5),
        _box("w_w", "wall", -0.06, 0, 0, 0.06, 6, 2.5),
        _box("w_e", "wall", 7.94, 0, 0, 8.06, 6, 2.5),
        _box("mid_a", "wall", 3.94, 0, 0, 4.06, lo, 2.5),
        _box("mid_b", "wall", 3.94, hi, 0, 4.06, 6, 2.5),
    ]
    return boxes + [_box("table", "table", 1.5, 4.0, 0, 2.5, 5.0, 0.75)] if with_table else boxes
