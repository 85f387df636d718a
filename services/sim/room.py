"""The office of the paper's experiment (section 7, Fig. 9): about 4.60 m x 3.40 m, a door, wooden
furniture whose colour lies inside the skin locus, and lighting that varies across the room.

The world frame is the odometry frame at the start of a run: the robot starts at (0, 0) facing +x
(REP 103). The room spans x in [-0.60, 4.00] m and y in [-1.70, 1.70] m; the door is a gap in the
wall y = -1.70 m between x = 0.45 and 1.35 m that opens onto a corridor.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

WOOD_RGB = (176, 118, 82)  # r = 0.470, g = 0.315 in r-g chromaticity: inside the skin locus
WOOD_DARK_RGB = (150, 98, 66)
WALL_RGB = (206, 204, 196)
FLOOR_RGB = (92, 96, 104)
CEILING_RGB = (226, 226, 222)
CORRIDOR_WALL_RGB = (180, 182, 170)


@dataclass(frozen=True)
class Box:
    """An axis-aligned box standing in the room (a table top, a leg post, a shelf)."""

    name: str
    x_min_m: float
    y_min_m: float
    x_max_m: float
    y_max_m: float
    z_min_m: float
    z_max_m: float
    rgb: tuple[int, int, int] = WOOD_RGB

    def segments(self) -> np.ndarray:
        """The footprint as 4 line segments, rows (x0, y0, x1, y1)."""
        a, b, c, d = self.x_min_m, self.y_min_m, self.x_max_m, self.y_max_m
        return np.array([[a, b, c, b], [c, b, c, d], [c, d, a, d], [a, d, a, b]], dtype=np.float64)

    def spans_height(self, z_m: float) -> bool:
        return self.z_min_m <= z_m <= self.z_max_m


@dataclass(frozen=True)
class Wall:
    """A vertical wall: a line segment from the floor to height_m."""

    x0_m: float
    y0_m: float
    x1_m: float
    y1_m: float
    height_m: float = 2.50
    rgb: tuple[int, int, int] = WALL_RGB


def table(name: str, x_min: float, y_min: float, x_max: float, y_max: float, *,
          top_z_m: float = 0.72, top_thick_m: float = 0.03, leg_m: float = 0.05,
          inset_m: float = 0.03, rgb: tuple[int, int, int] = WOOD_RGB) -> tuple[Box, ...]:
    """A table or desk: a top and four leg posts (a laser at 0.30 m sees only the legs)."""
    top = Box(f"{name}.top", x_min, y_min, x_max, y_max, top_z_m - top_thick_m, top_z_m, rgb)
    legs = []
    for i, (lx, ly) in enumerate(((x_min + inset_m, y_min + inset_m), (x_max - inset_m - leg_m, y_min + inset_m),
                                  (x_max - inset_m - leg_m, y_max - inset_m - leg_m),
                                  (x_min + inset_m, y_max - inset_m - leg_m))):
        legs.append(Box(f"{name}.leg{i}", lx, ly, lx + leg_m, ly + leg_m, 0.0, top_z_m - top_thick_m, WOOD_DARK_RGB))
    return (top, *legs)


def chair(name: str, x_m: float, y_m: float, *, back: str = "+x", size_m: float = 0.42,
          leg_m: float = 0.035) -> tuple[Box, ...]:
    """A wooden chair centred at (x_m, y_m): seat at 0.45 m, four legs, a backrest on one side."""
    h = size_m / 2
    x0, y0, x1, y1 = x_m - h, y_m - h, x_m + h, y_m + h
    seat = Box(f"{name}.seat", x0, y0, x1, y1, 0.42, 0.46, WOOD_RGB)
    legs = [Box(f"{name}.leg{i}", lx, ly, lx + leg_m, ly + leg_m, 0.0, 0.42, WOOD_DARK_RGB)
            for i, (lx, ly) in enumerate(((x0, y0), (x1 - leg_m, y0), (x1 - leg_m, y1 - leg_m), (x0, y1 - leg_m)))]
    t = 0.03
    bx = {"+x": (x1 - t, y0, x1, y1), "-x": (x0, y0, x0 + t, y1),
          "+y": (x0, y1 - t, x1, y1), "-y": (x0, y0, x1, y0 + t)}[back]
    backrest = Box(f"{name}.back", *bx, 0.46, 0.90, WOOD_RGB)
    return (seat, *legs, backrest)


@dataclass(frozen=True)
class Lighting:
    """A smooth brightness and colour-temperature field: daylight from a window on the far wall
    (bright, bluish), a warm ceiling lamp near the robot's start, darker towards the door corner."""

    ambient: float = 0.42
    window_x_m: float = 4.00
    window_gain: float = 0.55
    window_width_m: float = 1.1
    window_rgb: tuple[float, float, float] = (0.92, 1.00, 1.12)
    lamp_xy_m: tuple[float, float] = (0.50, 0.40)
    lamp_gain: float = 0.45
    lamp_sigma_m: float = 1.0
    lamp_rgb: tuple[float, float, float] = (1.12, 1.00, 0.80)

    def gain_rgb(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Per-point RGB multipliers, shape x_m.shape + (3,), around 0.45..1.1."""
        x = np.asarray(x_m, dtype=np.float32)
        y = np.asarray(y_m, dtype=np.float32)
        w = self.window_gain * np.exp(-np.square(x - self.window_x_m) / (2 * self.window_width_m ** 2))
        lx, ly = self.lamp_xy_m
        lamp = self.lamp_gain * np.exp(-(np.square(x - lx) + np.square(y - ly)) / (2 * self.lamp_sigma_m ** 2))
        amb = np.float32(self.ambient)
        out = np.empty(x.shape + (3,), dtype=np.float32)
        for c in range(3):
            out[..., c] = amb + w * self.window_rgb[c] + lamp * self.lamp_rgb[c]
        return out


@dataclass(frozen=True)
class Room:
    """Walls, furniture boxes, lighting and the experiment's route and standing places."""

    x_min_m: float
    y_min_m: float
    x_max_m: float
    y_max_m: float
    walls: tuple[Wall, ...]
    boxes: tuple[Box, ...]
    door_x_m: tuple[float, float]
    door_y_m: float
    lighting: Lighting = field(default_factory=Lighting)
    robot_start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    p1_start_xy_m: tuple[float, float] = (2.40, 1.20)
    route_xy_m: tuple[tuple[float, float], ...] = ()
    standing_xy_m: dict[str, tuple[float, float]] = field(default_factory=dict)
    # setup 3 (beyond the paper): P1 leaves by `leave_xy_m`, comes back by `return_xy_m`, then guides
    # along `return_route_xy_m`; `crossings`: the others' to-and-fro places (person id -> (a, b))
    leave_xy_m: tuple[tuple[float, float], ...] = ()
    return_xy_m: tuple[tuple[float, float], ...] = ()
    return_route_xy_m: tuple[tuple[float, float], ...] = ()
    crossings: dict[str, tuple[tuple[float, float], tuple[float, float]]] = field(default_factory=dict)
    floor_rgb: tuple[int, int, int] = FLOOR_RGB
    ceiling_rgb: tuple[int, int, int] = CEILING_RGB
    ceiling_z_m: float = 2.50

    def wall_segments(self) -> np.ndarray:
        """Rows (x0, y0, x1, y1) of every wall."""
        return np.array([[w.x0_m, w.y0_m, w.x1_m, w.y1_m] for w in self.walls], dtype=np.float64)

    def laser_segments(self, height_m: float) -> np.ndarray:
        """Every segment a horizontal beam at height_m can hit: walls plus the footprints of the
        boxes that span that height (table legs, chair legs, shelves, not table tops).

        Rows (x0, y0, x1, y1, one_sided): 1 marks a box edge (counter-clockwise, seen from outside
        only), 0 a wall; see laser_model.visible_segments."""
        walls = self.wall_segments()
        parts = [np.c_[walls, np.zeros(len(walls))]]
        parts += [np.c_[b.segments(), np.ones(4)] for b in self.boxes if b.spans_height(height_m)]
        return np.concatenate(parts, axis=0)

    def footprint_segments(self, below_z_m: float = 1.5) -> np.ndarray:
        """Segments of everything a robot body up to below_z_m collides with."""
        parts = [self.wall_segments()] + [b.segments() for b in self.boxes if b.z_min_m < below_z_m]
        return np.concatenate(parts, axis=0)

    def route_length_m(self) -> float:
        r = np.asarray(self.route_xy_m)
        return float(np.sum(np.hypot(*np.diff(r, axis=0).T)))

    def inside(self, x_m: float, y_m: float) -> bool:
        return self.x_min_m < x_m < self.x_max_m and self.y_min_m < y_m < self.y_max_m


def segment_distance(points_xy: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distance of each point (P, 2) to each segment (S, 4): shape (P, S)."""
    p = np.atleast_2d(np.asarray(points_xy, dtype=np.float64))
    a = segments[:, 0:2][None]
    ab = (segments[:, 2:4] - segments[:, 0:2])[None]
    ap = p[:, None, :] - a
    denom = np.maximum(np.sum(ab * ab, axis=-1), 1e-12)
    t = np.clip(np.sum(ap * ab, axis=-1) / denom, 0.0, 1.0)
    d = ap - t[..., None] * ab
    return np.hypot(d[..., 0], d[..., 1])


def office() -> Room:
    """The paper's office (section 7, Fig. 9), laid out so the route of about 7.5 m fits."""
    x0, y0, x1, y1 = -0.60, -1.70, 4.00, 1.70
    door = (0.45, 1.35)
    corridor_y = y0 - 1.60
    walls = (
        Wall(x0, y0, door[0], y0), Wall(door[1], y0, x1, y0),  # door wall with the gap
        Wall(x1, y0, x1, y1), Wall(x1, y1, x0, y1), Wall(x0, y1, x0, y0),
        Wall(-2.0, corridor_y, 6.0, corridor_y, rgb=CORRIDOR_WALL_RGB),  # corridor beyond the door
        Wall(-2.0, y0, x0, y0, rgb=CORRIDOR_WALL_RGB), Wall(x1, y0, 6.0, y0, rgb=CORRIDOR_WALL_RGB),
        Wall(-2.0, y0, -2.0, corridor_y, rgb=CORRIDOR_WALL_RGB), Wall(6.0, y0, 6.0, corridor_y, rgb=CORRIDOR_WALL_RGB),
    )
    boxes = (
        *table("desk_window", 3.50, 0.70, 4.00, 1.70),
        *chair("chair_window", 3.22, 1.25, back="-x"),
        *table("table_corner", 3.40, -1.70, 4.00, -1.05),
        *table("desk_door", -0.60, -1.70, 0.20, -1.20),
        *chair("chair_door", -0.10, -0.98, back="+y"),
        Box("shelf_top_wall", 0.20, 1.32, 1.10, 1.70, 0.0, 1.80, WOOD_RGB),
        Box("shelf_back_wall", -0.60, 0.45, -0.26, 1.40, 0.0, 1.60, WOOD_RGB),
    )
    route = ((0.80, 0.20), (1.30, 0.85), (2.40, 0.95), (3.10, 0.30), (3.00, -0.70),
             (2.20, -1.05), (1.20, -1.10), (0.90, -1.70), (0.90, -2.60))
    standing = {"P2": (1.70, 0.00), "P3": (3.72, -0.35), "P4": (0.30, 1.00), "P5": (2.65, -1.45)}
    # setup 3: out of the door to the corridor's west end (behind the wall, out of the robot's sight)
    # and back; three others walk to and fro across the way between the door and the robot
    leave = ((1.30, -0.50), (0.90, -1.30), (0.90, -2.20), (-1.20, -2.55))
    back = ((0.90, -2.20), (0.90, -1.30))
    route3 = ((0.90, -1.20), (0.90, -1.70), (0.90, -2.60))
    crossings = {"P2": ((0.35, -1.25), (2.50, -1.25)), "P3": ((2.30, -0.60), (0.75, -0.60)),
                 "P4": ((1.50, -1.40), (1.50, 0.30))}
    return Room(x0, y0, x1, y1, walls, boxes, door, y0, route_xy_m=route, standing_xy_m=standing,
                leave_xy_m=leave, return_xy_m=back, return_route_xy_m=route3, crossings=crossings)


def rg_chromaticity(rgb: tuple[int, int, int] | np.ndarray) -> tuple[float, float]:
    """(r, g) = (R, G) / (R + G + B): the colour space of the paper's skin segmentation (6.2)."""
    r, g, b = (float(v) for v in rgb)
    s = max(r + g + b, 1e-9)
    return r / s, g / s
