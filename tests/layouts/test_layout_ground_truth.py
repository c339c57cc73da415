"""Ground truth on hand-made layouts with hand-computed answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage

from shared.grid import GridSpec
from sim_bridge.layouts import ground_truth as gtm
from sim_bridge.layouts.model import (
    FRAME_PROTRUSION_M,
    FRAME_WIDTH_M,
    LEAF_THICKNESS_M,
    Box,
    Cylinder,
    Doorway,
    Layout,
    Wall,
)

GT = gtm.GroundTruthParams()
SPEC = GridSpec((0.0, 0.0), 0.05, (60, 80))  # 4 m x 3 m


def _room(x0: float, y0: float, x1: float, y1: float, t: float = 0.1) -> list[Wall]:
    return [
        Wall(x0, y0, x1, y0, t), Wall(x1, y0, x1, y1, t), Wall(x1, y1, x0, y1, t), Wall(x0, y1, x0, y0, t)
    ]


def _two_rooms(door_width_m: float, style: str = "open") -> Layout:
    """Rooms [0, 3] x [0, 3] and [3, 6] x [0, 3]; a doorway centred at (3, 1.5) in the shared wall."""
    t = 0.1
    h = 0.5 * door_width_m
    walls = [
        Wall(0, 0, 6, 0, t), Wall(6, 0, 6, 3, t), Wall(6, 3, 0, 3, t), Wall(0, 3, 0, 0, t),
        Wall(3, 0, 3, 1.5 - h, t), Wall(3, 1.5 + h, 3, 3, t),
    ]
    door = Doorway(3.0, 1.5, door_width_m, 0.5 * math.pi, style, wall_thickness_m=t, leaf_angle_rad=1.5)
    return Layout("two", walls=walls, doorways=[door], start_poses=[(1.5, 1.5, 0.0)])


def test_axis_aligned_box_covers_exactly_its_cells():
    box = Box(1.0, 1.0, 0.5, 0.3, 1.0)
    occ = gtm.rasterize(Layout("b", furniture=[box]), SPEC)
    # Centres 0.775..1.225 in x (10 cells) and 0.875..1.125 in y (6 cells).
    assert occ.sum() == 60
    rows, cols = np.nonzero(occ)
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (17, 22, 15, 24)


def test_rotated_box_and_cylinder_areas():
    box = Box(2.0, 1.5, 1.0, 0.6, 1.0, yaw_rad=math.radians(30))
    occ = gtm.rasterize(Layout("b", furniture=[box]), SPEC)
    assert occ.sum() * 0.05**2 == pytest.approx(0.6, rel=0.06)
    cyl = Cylinder(2.0, 1.5, 0.4, 0.8)
    occ = gtm.rasterize(Layout("c", cylinders=[cyl]), SPEC)
    assert occ.sum() * 0.05**2 == pytest.approx(math.pi * 0.16, rel=0.04)


def test_obstacle_rule_by_height():
    floor = Box(1.0, 1.0, 0.4, 0.4, 0.8)
    lifted = Box(3.0, 1.0, 0.4, 0.4, 0.5, z_m=GT.robot_height_m)
    low = Box(3.0, 2.0, 0.4, 0.4, 0.5, z_m=0.5 * GT.robot_height_m, kind="cabinet")
    picture = Box(2.0, 2.5, 0.8, 0.03, 0.5, z_m=1.2, kind="picture")
    occ = gtm.rasterize(Layout("h", furniture=[floor, lifted], distractors=[low, picture]), SPEC)
    assert occ.sum() == 2 * 64  # the floor box and the low cabinet, 8 x 8 cells each
    assert occ[20, 20] and occ[40, 60] and not occ[20, 60] and not occ[50, 40]


def test_thin_footprint_leaves_a_continuous_trace():
    wall = Wall(0.3, 0.2, 3.7, 2.6, thickness_m=0.01)
    occ = gtm.rasterize(Layout("w", walls=[wall]), SPEC)
    cols = np.flatnonzero(occ.any(axis=0))
    assert cols.min() <= 6 and cols.max() >= 73
    assert np.all(np.diff(cols) == 1)
    labels, n = ndimage.label(occ, structure=np.ones((3, 3)))
    assert n == 1


def test_wall_has_no_end_caps():
    wall = Wall(1.0, 1.5, 3.0, 1.5, thickness_m=0.1)
    occ = gtm.rasterize(Layout("w", walls=[wall]), SPEC)
    cols = np.flatnonzero(occ.any(axis=0))
    assert (cols.min(), cols.max()) == (20, 59)


def test_clearance_matches_scipy_edt():
    rng = np.random.default_rng(3)
    occ = rng.random((50, 70)) < 0.03
    expect = ndimage.distance_transform_edt(~occ) * 0.05 - 0.025
    got = gtm.clearance_m(occ, 0.05)
    assert np.allclose(got[~occ], expect[~occ], atol=1e-5)
    assert (got[occ] == 0).all()
    assert np.isinf(gtm.clearance_m(np.zeros((3, 3), bool), 0.05)).all()


def test_reachable_area_of_a_plain_room():
    layout = Layout("room", walls=_room(0, 0, 4, 3), start_poses=[(2.0, 1.5, 0.0)])
    mask, spec = gtm.reachable_free(layout)
    # Inner faces at 0.05 and 3.95 / 2.95; the robot centre keeps its radius from them.
    side_x = 3.9 - 2 * GT.robot_radius_m
    side_y = 2.9 - 2 * GT.robot_radius_m
    assert mask.sum() * spec.resolution_m**2 == pytest.approx(side_x * side_y, abs=0.45)
    xy = spec.cell_to_world(np.argwhere(mask))
    assert xy[:, 0].min() >= 0.05 + GT.robot_radius_m - 1e-9
    assert xy[:, 0].max() <= 3.95 - GT.robot_radius_m + 1e-9


def test_doorway_narrower_than_the_robot_cuts_the_second_room_off():
    wide = gtm.compute(_two_rooms(0.8))
    narrow = gtm.compute(_two_rooms(0.4))
    gx, _ = wide.spec.cell_centres()
    right = gx > 3.1
    assert (wide.reachable & right).sum() * 0.05**2 > 4.0
    assert not (narrow.reachable & right).any()
    assert gtm.doorway_sides_reachable(_two_rooms(0.8), wide.reachable, wide.spec).all()
    sides = gtm.doorway_sides_reachable(_two_rooms(0.4), narrow.reachable, narrow.spec)
    # Normal of a doorway along +y points to -x: index 1 is the left room.
    assert sides.tolist() == [[False, True]]


def test_shut_doorways_split_rooms():
    layout = _two_rooms(1.0)
    spec = gtm.grid_spec(layout)
    shut = gtm.rasterize(layout, spec, doorways_closed=True)
    _, n_shut = ndimage.label(~shut)
    _, n_open = ndimage.label(~gtm.rasterize(layout, spec))
    assert n_shut == n_open + 1


def test_leaf_geometry_and_obstacle():
    d = Doorway(0.0, 0.0, 1.0, 0.0, "leaf", wall_thickness_m=0.1, leaf_angle_rad=0.5 * math.pi)
    leaf = d.leaf_box()
    # Hinge on the -x jamb, on the +y wall face; the leaf stands straight up from it.
    assert leaf.cx == pytest.approx(-0.5 + 0.5 * LEAF_THICKNESS_M)
    assert leaf.cy == pytest.approx(0.05 + 0.5 * LEAF_THICKNESS_M + 0.5 * (1.0 - LEAF_THICKNESS_M))
    assert leaf.yaw_rad == pytest.approx(0.5 * math.pi)
    mirrored = Doorway(0.0, 0.0, 1.0, 0.0, "leaf", wall_thickness_m=0.1, leaf_angle_rad=-0.5 * math.pi).leaf_box()
    assert mirrored.cy == pytest.approx(-leaf.cy)
    jambs = [b for b in d.frame_boxes() if b.z_m == 0]
    assert [round(b.cx, 6) for b in jambs] == [round(-0.5 - 0.5 * FRAME_WIDTH_M, 6), round(0.5 + 0.5 * FRAME_WIDTH_M, 6)]
    assert jambs[0].sy_m == pytest.approx(0.1 + 2 * FRAME_PROTRUSION_M)
    assert Doorway(0, 0, 1, 0, "open").leaf_box() is None and Doorway(0, 0, 1, 0, "open").frame_boxes() == []
    # A leaf in the two-room layout is an obstacle, but the passage beside it stays open.
    truth = gtm.compute(_two_rooms(1.0, "leaf"))
    assert truth.occupied.sum() > gtm.compute(_two_rooms(1.0, "open")).occupied.sum()
    assert gtm.doorway_sides_reachable(_two_rooms(1.0, "leaf"), truth.reachable, truth.spec).all()


def test_outside_is_not_reachable_through_a_front_door():
    t = 0.1
    walls = [Wall(0, 0, 1.0, 0, t), Wall(2.0, 0, 4, 0, t), Wall(4, 0, 4, 3, t), Wall(4, 3, 0, 3, t), Wall(0, 3, 0, 0, t)]
    door = Doorway(1.5, 0.0, 1.0, 0.0, wall_thickness_m=t)
    layout = Layout("front", walls=walls, doorways=[door], start_poses=[(2.0, 1.5, 0.0)])
    params = gtm.GroundTruthParams(margin_m=1.5)
    inside = gtm.compute(layout, params)
    _, gy = inside.spec.cell_centres()
    # Only the doorway gap itself (within the wall's thickness) lies below y = 0.
    assert not (inside.reachable & (gy < -0.5 * t)).any()
    assert (inside.reachable & (gy < 0)).any()
    open_world = gtm.compute(layout, gtm.GroundTruthParams(margin_m=1.5, exclude_outside=False))
    assert (open_world.reachable & (gy < -0.5)).sum() > 100
    # A start pose outside keeps the outside.
    layout.start_poses = [(2.0, -1.0, 0.0)]
    assert gtm.compute(layout, params).reachable[inside.spec.world_to_cell(np.array([2.0, -1.0]))[0], 40]


def test_doorway_centres_and_errors():
    layout = _two_rooms(0.9)
    centres = gtm.doorway_centres(layout)
    assert centres.dtype == np.float64 and centres.shape == (1, 2)
    assert centres.tolist() == [[3.0, 1.5]]
    assert gtm.doorway_centres(Layout("none", walls=_room(0, 0, 1, 1))).shape == (0, 2)
    with pytest.raises(ValueError, match="no start pose"):
        gtm.reachable_free(Layout("x", walls=_room(0, 0, 2, 2)))
    with pytest.raises(ValueError, match="resolution_m"):
        gtm.reachable_free(layout, resolution_m=-1.0)
    buried = Layout("x", walls=_room(0, 0, 3, 3), furniture=[Box(1.5, 1.5, 1.4, 1.4, 1.0)],
                    start_poses=[(1.5, 1.5, 0.0)])
    with pytest.raises(ValueError, match="not within"):
        gtm.reachable_free(buried)
    with pytest.raises(ValueError, match="non-finite"):
        gtm.rasterize(Layout("n", furniture=[Box(float("nan"), 0, 1, 1, 1)]), SPEC)


def test_overrides_change_the_grid():
    layout = _two_rooms(0.9)
    fine, fine_spec = gtm.reachable_free(layout)
    coarse, coarse_spec = gtm.reachable_free(layout, resolution_m=0.1, margin_m=0.2)
    assert coarse_spec.resolution_m == 0.1
    assert coarse.sum() * 0.01 == pytest.approx(fine.sum() * 0.0025, rel=0.1)
    bigger, _ = gtm.reachable_free(layout, robot_radius_m=0.4)
    assert bigger.sum() < fine.sum()


def test_spread_start_poses_deterministic_and_spread():
    layout = Layout("room", walls=_room(0, 0, 4, 3))
    spec = gtm.grid_spec(layout)
    occ = gtm.rasterize(layout, spec)
    poses = gtm.spread_start_poses(occ, spec, 4, 0.2)
    assert poses == gtm.spread_start_poses(occ, spec, 4, 0.2)
    xy = np.array([p[:2] for p in poses])
    # The first on the ridge of greatest clearance (y = 1.5, 1.5 <= x <= 2.5), the others far off.
    assert xy[0, 1] == pytest.approx(1.5, abs=0.05) and 1.45 <= xy[0, 0] <= 2.55
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    assert d[np.triu_indices(4, 1)].min() > 1.0
    assert ((xy > 0.05 + 0.42 - 0.05) & (xy < np.array([3.95, 2.95]) - 0.42 + 0.05)).all()
