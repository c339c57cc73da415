"""Hand-built layouts with known geometry for the simulator tests."""

from __future__ import annotations

import math

from sim_bridge.layouts.model import Box, Cylinder, Doorway, Layout, Wall

HALF_M = 2.0  # wall centre lines at +-HALF_M
THICK_M = 0.12
FACE_M = HALF_M - 0.5 * THICK_M  # inner wall faces at +-FACE_M
DOOR_W_M = 0.9


def square_room() -> Layout:
    """A closed 4 x 4 m room centred on the origin, nothing inside."""
    h = HALF_M
    walls = [Wall(-h, -h, h, -h, THICK_M), Wall(h, -h, h, h, THICK_M), Wall(h, h, -h, h, THICK_M),
             Wall(-h, h, -h, -h, THICK_M)]
    return Layout("square", walls=walls, start_poses=[(0.0, 0.0, 0.0)])


def door_room() -> Layout:
    """The square room with three doorways at the middle of three walls: +x framed, -x leaf,
    +y open; a cylinder and a picture on the -y wall."""
    h, g = HALF_M, 0.5 * DOOR_W_M
    walls = [
        Wall(-h, -h, h, -h, THICK_M),
        Wall(h, -h, h, -g, THICK_M), Wall(h, g, h, h, THICK_M),
        Wall(h, h, g, h, THICK_M), Wall(-g, h, -h, h, THICK_M),
        Wall(-h, h, -h, g, THICK_M), Wall(-h, -g, -h, -h, THICK_M),
    ]
    doorways = [
        Doorway(h, 0.0, DOOR_W_M, math.pi / 2, style="framed", wall_thickness_m=THICK_M),
        Doorway(-h, 0.0, DOOR_W_M, -math.pi / 2, style="leaf", wall_thickness_m=THICK_M),
        Doorway(0.0, h, DOOR_W_M, 0.0, style="open", wall_thickness_m=THICK_M),
    ]
    picture = Box(1.0, -FACE_M + 0.02, 0.6, 0.04, 0.5, z_m=1.2, kind="picture", color=(0.9, 0.2, 0.2))
    return Layout(
        "doors", walls=walls, doorways=doorways, cylinders=[Cylinder(-1.0, -1.0, 0.15, 0.7)],
        distractors=[picture], start_poses=[(0.0, -1.0, 0.0), (0.5, 0.5, math.pi)],
    )
