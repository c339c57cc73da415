"""Passages a TurtleBot3 can live in: doorway clear openings and the way into rooms.

A passage is at least 0.75 m wide when a disc of diameter 0.75 m can travel it. On the 0.05 m
ground-truth grid that disc is a "wide robot" of radius 0.75 / 2 - 0.025 = 0.35 m: half a cell of
discretisation tolerance (a gap between two faces that is wider than 0.75 m always passes, at any
alignment of the grid).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import ndimage

from sim_bridge.layouts import ground_truth as gtm
from sim_bridge.layouts import passages
from sim_bridge.layouts.families import FAMILIES, FamilyParams, generate, layout_problem
from sim_bridge.layouts.floorplan import Room
from sim_bridge.layouts.furnish import RoomFurnisher, RoomShell
from sim_bridge.layouts.model import LEAF_THICKNESS_M, Box, Doorway, Layout, Wall

SEEDS = range(200)
GT = gtm.GroundTruthParams()
FP = FamilyParams()
PASSAGE_M = 0.75
# Half a 0.05 m cell of discretisation tolerance: the wide robot's radius is 0.35 m.
WIDE_RADIUS_M = PASSAGE_M / 2 - 0.5 * GT.resolution_m
WIDE = replace(GT, robot_radius_m=WIDE_RADIUS_M)
EIGHT = np.ones((3, 3), dtype=bool)


@pytest.fixture(scope="module", params=FAMILIES)
def generated(request) -> tuple[str, list[tuple[Layout, object, np.ndarray]]]:
    """200 layouts of one family, each with its grid and rasterized occupancy."""
    out = []
    for seed in SEEDS:
        layout = generate(request.param, seed)
        spec = gtm.grid_spec(layout, GT)
        out.append((layout, spec, gtm.rasterize(layout, spec, GT)))
    return request.param, out


def _rooms(layout: Layout, spec) -> tuple[np.ndarray, int]:
    """Rooms as the walls make them: free regions of >= 1.5 m2 inside, every doorway shut."""
    shell = Layout("shell", walls=layout.walls, doorways=layout.doorways)
    labels, n = ndimage.label(~gtm.rasterize(shell, spec, GT, doorways_closed=True))
    sizes = np.bincount(labels.ravel(), minlength=n + 1) * GT.resolution_m**2
    sizes[np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))] = 0
    sizes[0] = 0
    keep = np.flatnonzero(sizes >= 1.5)
    remap = np.zeros(n + 1, dtype=np.int64)
    remap[keep] = np.arange(1, len(keep) + 1)
    return remap[labels], len(keep)


def _wide_robot_problem(layout: Layout, spec, occ: np.ndarray) -> str | None:
    """The passage check, written out on its own: with the wide robot, every room is reachable
    from the first start pose, every doorway on both sides, and the wide robot's reachable
    region of each room (its largest part there) comes to each of the room's doors."""
    reach = gtm.reachable_from_occupancy(layout, occ, spec, WIDE)
    sides = gtm.doorway_sides_reachable(layout, reach, spec, WIDE)
    if not sides.all():
        return f"doorways {np.flatnonzero(~sides.all(axis=1)).tolist()} not reachable on both sides"
    rooms, n = _rooms(layout, spec)
    comp, _ = ndimage.label(reach & (rooms > 0), structure=EIGHT)
    probes = gtm.doorway_side_points(layout.doorways, GT.doorway_probe_m)
    rc = spec.world_to_cell(probes.reshape(-1, 2))
    probe_room = rooms[rc[:, 0], rc[:, 1]].reshape(-1, 2)
    for k in range(1, n + 1):
        sizes = np.bincount(comp[rooms == k])
        sizes[0] = 0
        if not sizes.any():
            return f"room {k} not reachable"
        main = comp == int(np.argmax(sizes))
        doors = np.argwhere(probe_room == k)
        near = gtm.points_near_mask(main, spec, probes[doors[:, 0], doors[:, 1]], GT.doorway_probe_radius_m)
        if not near.all():
            return f"room {k}: its wide-robot region does not come to doorways {doors[~near, 0].tolist()}"
    return None


def test_every_layout_keeps_its_passages(generated):
    family, layouts = generated
    for layout, spec, occ in layouts:
        assert _wide_robot_problem(layout, spec, occ) is None, layout.name
        assert passages.passage_problem(layout, occ, spec, GT, PASSAGE_M, 0.5 * GT.resolution_m) is None, layout.name
    # The doorways are what the check says they are: both styles with jambs and leaves occur.
    styles = {d.style for layout, _, _ in layouts for d in layout.doorways}
    assert styles == {"open", "framed", "leaf"}, family


def test_every_doorway_leaves_a_clear_opening(generated):
    family, layouts = generated
    leaves = []
    for layout, _, _ in layouts:
        clear = passages.doorway_clear_widths_m(layout)
        assert (clear >= PASSAGE_M - 1e-6).all(), (layout.name, np.round(clear, 3).tolist())
        for d, c in zip(layout.doorways, clear):
            if d.style == "leaf":
                assert FP.leaf_angle_rad[0] <= abs(d.leaf_angle_rad) <= FP.leaf_angle_rad[1]
                # Measured on the geometry = the closed form for the leaf and its opposite jamb.
                assert c == pytest.approx(passages.leaf_clear_width_m(d.width_m, d.leaf_angle_rad), abs=1e-6)
                leaves.append(c)
            else:
                assert c == pytest.approx(d.width_m, abs=1e-6)
    assert len(leaves) > 50 and min(leaves) >= PASSAGE_M + FP.doorway_clear_slack_m - 1e-6, family


def test_compact_dividers_leave_a_passage():
    assert FP.divider_gap_m[0] >= PASSAGE_M


# A hand-built corridor: rooms A (x 0..3) and B (x 3..6) below a corridor 1.2 m wide between its
# wall faces (y 3.05..4.25), each with a door into it; a box against the corridor's far wall
# between the two doors narrows it.
T = 0.1
FACE_LO, FACE_HI = 3.0 + 0.5 * T, 4.3 - 0.5 * T


def _corridor_layout(gap_m: float, door_a: Doorway | None = None, box_x: float = 3.0, box_w: float = 0.8) -> Layout:
    doors = [door_a or Doorway(1.0, 3.0, 0.9, 0.0, "open", wall_thickness_m=T),
             Doorway(5.0, 3.0, 0.9, 0.0, "open", wall_thickness_m=T)]
    lo_a, hi_a = doors[0].cx - 0.5 * doors[0].width_m, doors[0].cx + 0.5 * doors[0].width_m
    walls = [
        Wall(-0.05, 0.0, 6.05, 0.0, T), Wall(-0.05, 4.3, 6.05, 4.3, T),
        Wall(0.0, 0.0, 0.0, 4.3, T), Wall(6.0, 0.0, 6.0, 4.3, T), Wall(3.0, 0.0, 3.0, 3.0, T),
        Wall(0.0, 3.0, lo_a, 3.0, T), Wall(hi_a, 3.0, 4.55, 3.0, T), Wall(5.45, 3.0, 6.0, 3.0, T),
    ]
    depth = FACE_HI - 0.02 - FACE_LO - gap_m
    box = Box(box_x, FACE_HI - 0.02 - 0.5 * depth, box_w, depth, 0.9)
    return Layout("corridor", walls=walls, doorways=doors, furniture=[box],
                  start_poses=[(1.5, 1.5, 0.0), (4.5, 1.5, 0.0)])


def _corridor_rooms() -> list[Room]:
    return [Room(0.0, 0.0, 3.0, 3.0, "living"), Room(3.0, 0.0, 6.0, 3.0, "bath"), Room(0.0, 3.0, 6.0, 4.3, "corridor")]


def test_a_corridor_narrowed_to_0_6_m_is_rejected_and_0_8_m_accepted():
    narrow = _corridor_layout(0.6)
    # The real robot (0.44 m across) still passes: only the passage rule rejects it.
    real = gtm.compute(narrow, GT)
    assert gtm.doorway_sides_reachable(narrow, real.reachable, real.spec, GT).all()
    problem = layout_problem(narrow, _corridor_rooms())
    assert problem is not None and "0.75 m passage" in problem, problem
    assert "room" in problem
    spec = gtm.grid_spec(narrow, GT)
    assert _wide_robot_problem(narrow, spec, gtm.rasterize(narrow, spec, GT)) is not None
    wide = _corridor_layout(0.8)
    assert layout_problem(wide, _corridor_rooms()) is None
    assert layout_problem(wide) is None
    spec = gtm.grid_spec(wide, GT)
    assert _wide_robot_problem(wide, spec, gtm.rasterize(wide, spec, GT)) is None


def test_a_narrow_leaf_doorway_is_rejected_with_its_clear_width():
    # 0.8 m between the jambs, the leaf (into room A) only 1.2 rad open: 0.71 m clear.
    leaf = Doorway(1.0, 3.0, 0.8, 0.0, "leaf", wall_thickness_m=T, leaf_angle_rad=-1.2)
    clear = passages.leaf_clear_width_m(0.8, 1.2)
    assert clear == pytest.approx((0.8 - 0.5 * LEAF_THICKNESS_M) * math.sin(1.2) - 0.5 * LEAF_THICKNESS_M)
    layout = _corridor_layout(0.8, leaf)
    assert passages.doorway_clear_widths_m(layout)[0] == pytest.approx(clear)
    problem = layout_problem(layout, _corridor_rooms())
    assert problem is not None and "doorway 0" in problem and f"{clear:.3f} m" in problem, problem
    # Open further, the same leaf leaves the passage.
    angle = passages.min_leaf_angle_rad(0.8, PASSAGE_M + 0.01)
    assert angle is not None and passages.min_leaf_angle_rad(0.8, 0.8) is None
    layout = _corridor_layout(0.8, replace(leaf, leaf_angle_rad=-angle))
    assert passages.doorway_clear_widths_m(layout)[0] == pytest.approx(PASSAGE_M + 0.01)
    assert layout_problem(layout, _corridor_rooms()) is None


def test_the_furnisher_rejects_a_box_that_narrows_a_corridor():
    layout = _corridor_layout(0.8)
    doors = tuple((d, "S") for d in layout.doorways)
    shell = RoomShell((0.5 * T, FACE_LO, 6.0 - 0.5 * T, FACE_HI), frozenset({"N", "W", "E"}), doors)

    def furnisher() -> RoomFurnisher:
        return RoomFurnisher(shell, layout.walls, layout.doorways, np.random.default_rng(0), GT,
                             FP.passage_slack_m, FP.keep_fraction, FP.door_zone_margin_m,
                             wide_radius_m=WIDE_RADIUS_M, corridor=True, lattice_xy_m=(-0.55, -0.55))

    for gap, ok in ((0.6, False), (0.8, True)):
        box = _corridor_layout(gap).furniture[0]
        assert furnisher().place_floor(box) is ok, gap
        # Without the wide robot the old rule (robot radius plus slack) takes both.
        plain = RoomFurnisher(shell, layout.walls, layout.doorways, np.random.default_rng(0), GT,
                              FP.passage_slack_m, FP.keep_fraction, FP.door_zone_margin_m)
        assert plain.place_floor(box)


def test_a_corridor_dead_end_may_not_be_cut_off():
    # Door A moved to x = 2.3 leaves a dead end of 1.8 m; a box at x = 1.3 narrows it.
    door_a = Doorway(2.3, 3.0, 0.9, 0.0, "open", wall_thickness_m=T)
    narrow = _corridor_layout(0.6, door_a, box_x=1.3, box_w=0.3)
    problem = layout_problem(narrow, _corridor_rooms())
    assert problem is not None and "corridor" in problem and "cut off" in problem, problem
    # Not a corridor: the dead end is a pocket off the way between the doors, which is allowed.
    assert layout_problem(narrow) is None
    assert layout_problem(_corridor_layout(0.8, door_a, box_x=1.3, box_w=0.3), _corridor_rooms()) is None
    shell = RoomShell((0.5 * T, FACE_LO, 6.0 - 0.5 * T, FACE_HI), frozenset({"N", "W", "E"}),
                      tuple((d, "S") for d in narrow.doorways))
    for corridor, gap, ok in ((True, 0.6, False), (False, 0.6, True), (True, 0.8, True)):
        f = RoomFurnisher(shell, narrow.walls, narrow.doorways, np.random.default_rng(0), GT,
                          FP.passage_slack_m, FP.keep_fraction, FP.door_zone_margin_m,
                          wide_radius_m=WIDE_RADIUS_M, corridor=corridor)
        box = _corridor_layout(gap, door_a, box_x=1.3, box_w=0.3).furniture[0]
        assert f.place_floor(box) is ok, (corridor, gap)


def test_shape_distances():
    sq = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    assert passages.shape_distance_m(sq, 0.0, sq + [2.0, 0.0], 0.0) == pytest.approx(1.0)
    assert passages.shape_distance_m(sq, 0.0, sq + [2.0, 2.0], 0.0) == pytest.approx(math.sqrt(2.0))
    assert passages.shape_distance_m(sq, 0.0, sq + [0.5, 0.5], 0.0) == 0.0
    assert passages.shape_distance_m(np.array([[3.0, 0.5]]), 0.5, sq, 0.0) == pytest.approx(1.5)
    assert passages.shape_distance_m(np.array([[0.5, 0.5]]), 0.1, sq, 0.0) == 0.0
    assert passages.shape_distance_m(np.array([[0.0, 0.0]]), 0.5, np.array([[3.0, 4.0]]), 1.0) == pytest.approx(3.5)


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ({"divider_gap_m": (0.6, 0.8)}, "divider_gap_m"),
        ({"doorway_width_m": (0.7, 1.2)}, "doorway_width_m"),
        ({"compact_doorway_width_m": (0.95, 0.8)}, "compact_doorway_width_m"),
        ({"passage_width_m": 0.04}, "passage_width_m"),
        ({"passage_tolerance_m": -0.01}, "tolerance"),
        ({"leaf_angle_rad": (1.35, 1.8)}, "leaf_angle_rad"),
        ({"doorway_clear_slack_m": float("nan")}, "doorway_clear_slack_m"),
    ],
)
def test_bad_passage_parameters(override, match):
    with pytest.raises(ValueError, match=match):
        generate("compact", 0, replace(FP, **override))


def test_bad_measurement_input():
    with pytest.raises(ValueError, match="finite"):
        passages.wide_radius_m(float("nan"), 0.025)
    with pytest.raises(ValueError, match="width"):
        passages.leaf_clear_width_m(0.01, 1.0)
    layout = _corridor_layout(0.8)
    spec = gtm.grid_spec(layout, GT)
    with pytest.raises(ValueError, match="shape"):
        passages.passage_problem(layout, np.zeros((3, 3), dtype=bool), spec, GT, PASSAGE_M, 0.025)
