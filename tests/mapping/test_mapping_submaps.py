"""The lidar grid as keyframe submaps (services/mapping/submaps.py): exact while nothing moves,
and carried rigidly, cell for cell, when the pose graph moves a keyframe."""

import math

import numpy as np
import pytest

from services.mapping.occupancy import OccupancyGrid, OccupancyParams
from services.mapping.submaps import SubmapGrid, SubmapParams
from shared.grid import GridSpec
from tests.bus_helpers import rect_room_scan

SPEC = GridSpec((0.0, 0.0), 0.05, (160, 200))  # 10 m x 8 m
ROOM = (0.5, 0.5, 9.5, 7.5)
GEOM = (-math.pi, 2 * math.pi / 360, 0.12, 3.5)  # angle min, increment, range min, max


def scan(pose):
    return rect_room_scan(pose, ROOM)


def feed(grid, pose, key, key_pose):
    return grid.add_scan(np.asarray(pose, float), scan(pose), *GEOM, key, np.asarray(key_pose, float))


def plain(*poses):
    g = OccupancyGrid(SPEC)
    for p in poses:
        g.update(np.asarray(p, float), scan(p), *GEOM)
    return g


def test_the_scans_of_one_keyframe_make_exactly_the_occupancy_grid_of_those_scans():
    poses = [(3.0, 3.0, 0.0), (3.2, 3.1, 0.1), (3.4, 3.0, 0.3)]
    sub = SubmapGrid(SPEC)
    for p in poses:
        feed(sub, p, 0, poses[0])
    ref = plain(*poses)
    assert np.array_equal(sub.logodds, ref.logodds)
    assert np.array_equal(sub.to_ros(), ref.to_ros())
    assert sub.known_cells() == ref.known_cells() > 1000
    assert len(sub.submaps) == 1


def test_two_keyframes_sum_their_clamped_submaps():
    a, b = (3.0, 3.0, 0.0), (6.0, 4.0, 0.0)
    sub = SubmapGrid(SPEC)
    feed(sub, a, 0, a)
    feed(sub, b, 1, b)
    p = OccupancyParams()
    want = np.clip(plain(a).logodds + plain(b).logodds, p.clamp_min_logodds, p.clamp_max_logodds)
    assert np.allclose(sub.logodds, want, atol=1e-6)
    assert np.array_equal(sub.observed, plain(a).observed | plain(b).observed)


def test_a_keyframe_moved_by_two_cells_carries_its_submap_two_columns_and_leaves_the_other():
    a, b = (3.0, 3.0, 0.0), (6.0, 4.0, 0.0)
    sub = SubmapGrid(SPEC)
    feed(sub, a, 0, a)
    feed(sub, b, 1, b)
    assert sub.place(np.array([[3.10, 3.0, 0.0], [6.0, 4.0, 0.0]]))
    la, lb = plain(a).logodds, plain(b).logodds
    shifted = np.zeros_like(la)
    shifted[:, 2:] = la[:, :-2]  # +0.10 m in x: two columns
    p = OccupancyParams()
    want = np.clip(shifted + lb, p.clamp_min_logodds, p.clamp_max_logodds)
    assert np.allclose(sub.logodds, want, atol=1e-6)
    assert sub.recompositions == 1


def test_a_quarter_turn_about_the_keyframe_carries_a_wall_cell_a_metre_east_to_a_metre_north():
    key = (2.025, 2.025, 0.0)  # a cell centre
    ranges = np.full(360, np.nan, np.float32)
    ranges[180] = 1.0  # the beam at bearing 0 (angle min -pi): a hit 1 m east
    sub = SubmapGrid(SPEC)
    sub.add_scan(np.asarray(key), ranges, *GEOM, 0, np.asarray(key))
    east = tuple(SPEC.world_to_cell(np.array([3.025, 2.025])))
    north = tuple(SPEC.world_to_cell(np.array([2.025, 3.025])))
    assert sub.logodds[east] > 0.8 and sub.logodds[north] == 0.0
    assert sub.place(np.array([[2.025, 2.025, math.pi / 2]]))
    assert sub.logodds[north] == pytest.approx(OccupancyGrid(SPEC)._l_hit)
    assert sub.logodds[east] == 0.0 and not sub.observed[east]
    # The free cells along the beam turned with it: half a metre north of the keyframe.
    assert sub.logodds[tuple(SPEC.world_to_cell(np.array([2.025, 2.525])))] < 0


def test_a_move_within_the_tolerances_redraws_nothing():
    a = (3.0, 3.0, 0.0)
    sub = SubmapGrid(SPEC, submaps=SubmapParams(replace_m=0.025, replace_rad=0.006))
    feed(sub, a, 0, a)
    before = sub.to_ros()
    assert not sub.place(np.array([[3.02, 3.0, 0.005]]))
    assert sub.recompositions == 0 and np.array_equal(sub.to_ros(), before)
    assert sub.place(np.array([[3.03, 3.0, 0.0]]))


def test_after_its_keyframe_moved_the_next_scans_start_a_submap_drawn_where_it_is_now():
    a = (3.0, 3.0, 0.0)
    sub = SubmapGrid(SPEC)
    feed(sub, a, 0, a)
    moved = (3.1, 3.0, 0.0)
    sub.place(np.array([moved]))
    feed(sub, moved, 0, moved)  # the estimate now hangs from the moved keyframe
    assert len(sub.submaps) == 2
    la = plain(a).logodds
    shifted = np.zeros_like(la)
    shifted[:, 2:] = la[:, :-2]
    p = OccupancyParams()
    want = np.clip(shifted + plain(moved).logodds, p.clamp_min_logodds, p.clamp_max_logodds)
    assert np.allclose(sub.logodds, want, atol=1e-6)


def test_keyframes_before_the_first_key_given_stay_where_they_are():
    a, b = (3.0, 3.0, 0.0), (6.0, 4.0, 0.0)
    sub = SubmapGrid(SPEC)
    feed(sub, a, 0, a)
    feed(sub, b, 5, b)  # a restarted SLAM numbers its keyframes on from 5
    assert sub.place(np.array([[7.0, 4.0, 0.0]]), first_key=5)
    assert sub.submaps[0].placed_xyyaw.tolist() == list(a)
    assert sub.submaps[1].placed_xyyaw.tolist() == [7.0, 4.0, 0.0]


def test_recomposing_a_long_episode_costs_one_warp_per_submap():
    sub = SubmapGrid(SPEC)
    poses = [(1.5 + 0.5 * (k % 14), 2.0 + 1.5 * (k // 14), 0.0) for k in range(56)]
    for k, p in enumerate(poses):
        feed(sub, p, k, p)
    moved = np.array(poses) + [0.05, 0.0, 0.01]
    assert sub.place(moved)
    assert len(sub.submaps) == 56 and sub.recompositions == 1
    assert sub.last_recompose_ms < 500  # a generous bound: about 8 ms here


def test_a_map_seeded_from_a_published_one_stays_under_the_submaps():
    a = (3.0, 3.0, 0.0)
    seed = plain((6.0, 4.0, 0.0)).to_ros()
    sub = SubmapGrid(SPEC)
    known = sub.seed_from_ros(seed)
    feed(sub, a, 0, a)
    sub.place(np.array([[3.1, 3.0, 0.0]]))
    assert sub.known_cells() >= known
    assert np.all(sub.observed[seed >= 0])


def test_submaps_fold_oldest_first_so_newer_evidence_changes_the_mind_of_older():
    """A cell two keyframes saw as a wall (3.5, the upper clamp, in each) and a third saw
    through (-2, the lower clamp): clip(clip(3.5 + 3.5) - 2) = 1.5, where a plain sum would
    stay at the clamp."""
    one = np.full(360, np.nan, np.float32)
    one[180] = 1.0  # bearing 0, 1 m
    x = tuple(SPEC.world_to_cell(np.array([3.025, 2.025])))
    sub = SubmapGrid(SPEC)
    for key, pose in ((0, (2.025, 2.025, 0.0)), (1, (2.025, 2.025, 0.0)), (2, (2.525, 2.025, 0.0))):
        for _ in range(5):
            sub.add_scan(np.asarray(pose), one, *GEOM, key, np.asarray(pose))
        if key == 1:
            assert sub.logodds[x] == pytest.approx(3.5)
    assert sub.logodds[x] == pytest.approx(1.5)
    # Recomposed (keyframe 2 moved 10 cm north, off the cell), the cell is the first two's again.
    sub.place(np.array([[2.025, 2.025, 0.0], [2.025, 2.025, 0.0], [2.525, 2.125, 0.0]]))
    assert sub.logodds[x] == pytest.approx(3.5)


def test_scans_without_a_keyframe_go_where_their_poses_say_and_never_move():
    poses = [(3.0, 3.0, 0.0), (7.0, 5.0, 0.4)]  # 4.5 m apart: one window could not hold both
    sub = SubmapGrid(SPEC)
    for p in poses:
        feed(sub, p, -1, (0.0, 0.0, 0.0))
    assert np.array_equal(sub.logodds, plain(*poses).logodds)
    assert not sub.place(np.array([[1.0, 1.0, 0.0]]))  # keys from 0 on: -1 is none of them


def test_a_closed_submap_keeps_only_what_it_observed_and_the_map_is_the_same():
    """A keyframe's walls hide most of its window: once the next keyframe opens, the submap is
    cropped to its observed rows and columns, and recomposing gives the map it gave before."""
    a, b = (3.0, 3.0, 0.0), (6.0, 4.0, 0.0)
    sub = SubmapGrid(SPEC)
    feed(sub, a, 0, a)
    full = sub.submaps[0].logodds.shape
    feed(sub, b, 1, b)
    first = sub.submaps[0]
    # The room's walls at x = y = 0.5 m (cells 10, a hit may land a cell short) bound what
    # keyframe 0 saw to the west and south; 3.5 m of range (70 cells) to the east and north.
    assert full == (150, 150) and first.logodds.shape == (121, 121)
    assert (first.r0, first.c0) == (9, 9) and first.observed[0].any() and first.observed[:, 0].any()
    before = sub.logodds.copy()
    sub._recompose()
    np.testing.assert_array_equal(sub.logodds, before)
    assert sub.status()["submaps_mb"] > 0


def test_a_frame_between_the_lidars_scans_changes_no_cell_but_a_keyframe_move_still_lands():
    # The sim scans every second tick: a frame's empty scan leaves both grids as they were,
    # while the keyframe poses its tick's slam/pose carries still move the submaps.
    from types import SimpleNamespace

    a = (3.0, 3.0, 0.0)
    empty = SimpleNamespace(scan_m=np.zeros(0, np.float32), scan_angle_min_rad=GEOM[0],
                            scan_angle_increment_rad=GEOM[1], scan_range_min_m=GEOM[2],
                            scan_range_max_m=GEOM[3])
    grid = plain(a)
    before = grid.logodds.copy()
    assert grid.integrate(np.asarray(a), empty) == 0 and grid.cells_touched_last == 0
    assert np.array_equal(grid.logodds, before) and grid.scans == 1
    sub = SubmapGrid(SPEC)
    feed(sub, a, 0, a)
    cells = sub.logodds.copy()
    moved = SimpleNamespace(keyframe_index=0, keyframe_pose_xyyaw=np.asarray(a),
                            keyframe_poses_xyyaw=np.array([[3.1, 3.0, 0.0]]), keyframe_base=0)
    assert sub.integrate(np.asarray(a), empty, moved) == 0
    # Carried two columns east (0.1 m), nothing added.
    assert np.array_equal(sub.logodds[:, 2:], cells[:, :-2]) and sub.scans == 1
