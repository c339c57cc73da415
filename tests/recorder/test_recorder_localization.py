"""Localization and map accuracy metrics (services.recorder.localization, .map_accuracy and
their place in EpisodeMetrics) on hand-built trajectories and grids with hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.recorder import localization as loc
from services.recorder import map_accuracy as ma
from services.recorder.metrics import EpisodeMetrics, GroundTruth, MetricsParams
from shared.grid import GridSpec

STEP_M = 0.125  # exact in binary: 8 steps are exactly 1 m, so the RPE pairs are (i, i + 8)
TICKS = 33  # 0 .. 4 m


def straight(yaw_rad: float = 0.0) -> np.ndarray:
    """The truth: 0.125 m a tick along x, ``(TICKS, 3)``."""
    p = np.zeros((TICKS, 3))
    p[:, 0] = STEP_M * np.arange(TICKS)
    p[:, 2] = yaw_rad
    return p


# ---------------------------------------------------------------------------- trajectories
def test_the_pairs_are_one_metre_of_true_travel_apart():
    i, j = loc.interval_pairs(straight(), 1.0)
    np.testing.assert_array_equal(i, np.arange(25))
    np.testing.assert_array_equal(j, np.arange(25) + 8)
    # Standing still adds no distance: a pause of 5 ticks at 2 m lengthens the pairs over it.
    paused = np.concatenate([straight()[:17], np.repeat(straight()[16:17], 5, axis=0),
                             straight()[17:]])
    i, j = loc.interval_pairs(paused, 1.0)
    assert (i[8], j[8]) == (8, 16) and (i[9], j[9]) == (9, 22) and (i[16], j[16]) == (16, 29)
    assert (i[17], j[17]) == (17, 29)  # the pause's ticks start where the robot stands


def test_a_constant_offset_is_absolute_error_but_no_relative_error():
    truth = straight()
    est = truth + [0.0, 0.1, 0.0]
    out = loc.trajectory_errors(est, truth, 1.0)
    assert out["ate_rmse_m"] == pytest.approx(0.1, rel=1e-12)
    assert out["ate_max_m"] == pytest.approx(0.1, rel=1e-12)
    assert out["rpe_trans_m"] == pytest.approx(0.0, abs=1e-12)
    assert out["rpe_rot_rad"] == pytest.approx(0.0, abs=1e-12)


def test_a_scale_drift_of_ten_percent_is_ten_centimetres_per_metre():
    truth = straight()
    est = truth * [1.1, 1.0, 1.0]
    out = loc.trajectory_errors(est, truth, 1.0)
    x = truth[:, 0]
    assert out["ate_rmse_m"] == pytest.approx(0.1 * math.sqrt(np.mean(x**2)), rel=1e-12)
    assert out["ate_max_m"] == pytest.approx(0.4, rel=1e-12)  # 10 % of the last 4 m
    assert out["rpe_trans_m"] == pytest.approx(0.1, rel=1e-9)
    assert out["rpe_rot_rad"] == pytest.approx(0.0, abs=1e-12)
    # Over 2 m of travel the same drift is 0.2 m.
    assert loc.relative_pose_error(est, truth, 2.0)[0] == pytest.approx(0.2, rel=1e-9)


def test_a_heading_drift_is_relative_rotation_error_and_bends_the_relative_motion():
    """The estimate's heading gains 0.01 rad a tick, its positions are the truth's: no ATE.
    Over 8 ticks the rotation error is 0.08 rad; from tick i the estimate sees the 1 m step
    at heading i * 0.01 in its own frame, off the truth's by 2 sin(i * 0.01 / 2) metres."""
    truth = straight()
    est = truth.copy()
    est[:, 2] = 0.01 * np.arange(TICKS)
    out = loc.trajectory_errors(est, truth, 1.0)
    assert out["ate_rmse_m"] == 0.0 and out["ate_max_m"] == 0.0
    assert out["rpe_rot_rad"] == pytest.approx(0.08, rel=1e-9)
    i = np.arange(25)
    want = math.sqrt(np.mean((2 * np.sin(0.01 * i / 2)) ** 2))
    assert out["rpe_trans_m"] == pytest.approx(want, rel=1e-9)


def test_a_heading_across_plus_minus_pi_is_no_rotation_error():
    """Truth and estimate turn alike near pi, 0.005 rad apart, so they wrap at other ticks:
    the relative rotations agree (an unwrapped difference would be 2 pi off), and the
    constant heading offset bends every 1 m step by 2 sin(0.0025) m."""
    truth = straight()
    truth[:, 2] = (3.10 + 0.01 * np.arange(TICKS) + np.pi) % (2 * np.pi) - np.pi
    est = truth.copy()
    est[:, 2] = (truth[:, 2] + 0.005 + np.pi) % (2 * np.pi) - np.pi
    assert (np.diff(np.sign(est[:, 2])) != 0).sum() == 1  # both cross the cut, not at once
    assert np.flatnonzero(np.diff(np.sign(est[:, 2])))[0] != np.flatnonzero(
        np.diff(np.sign(truth[:, 2])))[0]
    trans, rot = loc.relative_pose_error(est, truth, 1.0)
    assert rot == pytest.approx(0.0, abs=1e-12)
    assert trans == pytest.approx(2 * math.sin(0.0025), rel=1e-9)


def test_short_and_empty_trajectories():
    truth = straight()[:8]  # 0.875 m: no pair
    out = loc.trajectory_errors(truth + [0.1, 0.0, 0.0], truth, 1.0)
    assert out["ate_rmse_m"] == pytest.approx(0.1) and out["rpe_trans_m"] is None
    assert out["rpe_rot_rad"] is None
    assert loc.trajectory_errors(np.zeros((0, 3)), np.zeros((0, 3)), 1.0) == dict.fromkeys(
        loc.KEYS)
    with pytest.raises(ValueError, match="one row per tick"):
        loc.absolute_trajectory_error(np.zeros((3, 3)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="NaN"):
        loc.absolute_trajectory_error(np.full((1, 3), np.nan), np.zeros((1, 3)))


# ---------------------------------------------------------------------------- maps
SPEC = GridSpec((0.0, 0.0), 0.05, (20, 20))


def room(shift_cols: int = 0) -> np.ndarray:
    """The square room's wall ring on rows 4 and 15, columns 4 and 15 (44 cells), shifted by
    ``shift_cols``: a map (int8 ROS values) with the ring at 100, its inside free, the rest
    unknown."""
    g = np.full(SPEC.shape, -1, np.int8)
    c0, c1 = 4 + shift_cols, 15 + shift_cols
    g[4:16, c0:c1 + 1] = 100
    g[5:15, c0 + 1:c1] = 0
    return g


def walls() -> np.ndarray:
    return room() == 100


def counts(grid: np.ndarray) -> ma.MapCounts:
    t = walls()
    return ma.map_counts(grid, t, ma.within_one_cell(t), occupied_threshold=65)


def test_the_true_map_is_exact():
    c = counts(room())
    assert (c.occupied, c.near_truth, c.seen, c.mapped) == (44, 44, 44, 44)
    assert c.shares() == (1.0, 1.0)


def test_a_map_one_cell_off_is_still_exact_within_one_cell():
    """Shifted one column right, every true wall cell is still beside a known map cell and
    an occupied one."""
    c = counts(room(1))
    assert (c.occupied, c.near_truth, c.seen, c.mapped) == (44, 44, 44, 44)
    assert c.shares() == (1.0, 1.0)


def test_a_map_two_cells_off_loses_what_is_more_than_one_cell_from_the_truth():
    """Shifted two columns right (ring on columns 6 and 17).

    Precision: the map's rows 4 and 15 (columns 7 .. 16, 20 cells) lie on the true rows; its
    left wall (column 6) is near only at rows 4, 5, 14, 15 (the true rows' bands); its right
    wall (column 17) nowhere: 24 of 44.
    Recall: the map knows columns 6 .. 17, so the true left wall (column 4, 12 cells) is
    unseen: 32 seen. Mapped: rows 4 and 15 at columns 5 .. 15 (11 each, on or beside the map's
    rows) and the right wall's rows 5 and 14 (beside the map's corners at column 16); its rows
    6 .. 13 are two columns from the map's wall: 24 of 32."""
    c = counts(room(2))
    assert (c.occupied, c.near_truth, c.seen, c.mapped) == (44, 24, 32, 24)
    assert c.shares() == (24 / 44, 24 / 32)


def test_a_wall_hit_before_the_truths_first_cell_is_seen_and_mapped():
    """A wall face just past a cell centre: the truth's wall is columns 10 .. 11, the lidar's
    hits fill column 9, free space ends at column 8, two cells from the truth. The hit cells
    make the face seen; its back (column 11, beside no known cell) is not."""
    truth = np.zeros(SPEC.shape, bool)
    truth[:, 10:12] = True
    g = np.full(SPEC.shape, -1, np.int8)
    g[:, :9] = 0
    g[:, 9] = 100
    c = ma.map_counts(g, truth, ma.within_one_cell(truth), occupied_threshold=65)
    assert (c.occupied, c.near_truth, c.seen, c.mapped) == (20, 20, 20, 20)


def test_an_unknown_map_has_no_precision_nor_recall_and_the_threshold_counts():
    assert counts(np.full(SPEC.shape, -1, np.int8)).shares() == (None, None)
    g = room()
    g[g == 100] = 64  # known, but below the occupied threshold: not an obstacle
    c = counts(g)
    assert (c.occupied, c.seen, c.mapped) == (0, 44, 0) and c.shares() == (None, 0.0)
    g[g == 64] = 65
    assert counts(g).shares() == (1.0, 1.0)


def test_the_truth_is_resampled_onto_coarser_and_finer_maps():
    occ = np.zeros(SPEC.shape, bool)
    occ[:, 10] = True  # a one-cell wall, x in [0.50, 0.55)
    coarse = ma.truth_on_grid(occ, SPEC, GridSpec((0.0, 0.0), 0.1, (10, 10)))
    assert np.flatnonzero(coarse.any(axis=0)).tolist() == [5] and coarse[:, 5].all()
    fine = ma.truth_on_grid(occ, SPEC, GridSpec((0.0, 0.0), 0.025, (40, 40)))
    assert np.flatnonzero(fine.any(axis=0)).tolist() == [20, 21] and fine[:, 20:22].all()
    moved = ma.truth_on_grid(occ, SPEC, GridSpec((0.3, -0.5), 0.05, (30, 30)))
    assert np.flatnonzero(moved.any(axis=0)).tolist() == [4] and moved[10:, 4].all()
    assert not moved[:10].any()  # below the truth's grid: nothing
    with pytest.raises(ValueError, match="the spec says"):
        ma.truth_on_grid(np.zeros((3, 3), bool), SPEC, SPEC)


# ---------------------------------------------------------------------------- the episode
def truth_with_room() -> GroundTruth:
    reach = np.zeros(SPEC.shape, bool)
    reach[6:14, 6:14] = True
    return GroundTruth.of(SPEC, reach, np.zeros((0, 2)), occupied=walls())


def test_the_episode_scores_odometry_always_and_slam_where_it_came():
    em = EpisodeMetrics(truth_with_room(), MetricsParams(rpe_distance_m=1.0))
    truth = straight()
    for k in range(TICKS):
        em.on_frame(k, 0.1 * k, truth[k], 0, False, False, odom_xyyaw=truth[k] + [0.0, 0.2, 0.0])
    out = em.final("window")
    assert out["odom_ate_rmse_m"] == pytest.approx(0.2) and out["odom_ate_max_m"] == pytest.approx(0.2)
    assert out["odom_rpe_trans_m"] == pytest.approx(0.0, abs=1e-12)
    assert out["odom_rpe_rot_rad"] == pytest.approx(0.0, abs=1e-12)
    assert out["slam_ticks"] == 0
    assert all(out[k] is None for k in loc.KEYS)  # no slam/pose: null, not 0
    assert out["map_precision"] is None and out["map_recall"] is None  # no map yet
    # The estimate from tick 5 on, 10 % long: over the ticks that have it.
    for k in range(5, TICKS):
        em.on_slam_pose(k, truth[k] * [1.1, 1.0, 1.0])
    assert not em.on_slam_pose(7, truth[7])  # a duplicate tick does not count
    out = em.final("window")
    x = truth[5:, 0]
    assert out["slam_ticks"] == TICKS - 5
    assert out["ate_rmse_m"] == pytest.approx(0.1 * math.sqrt(np.mean(x**2)), rel=1e-12)
    assert out["rpe_trans_m"] == pytest.approx(0.1, rel=1e-9)
    cut = em.final("window", final_tick=20)
    assert cut["slam_ticks"] == 16 and cut["ate_max_m"] == pytest.approx(0.1 * truth[20, 0])
    # Frames without odometry give no odometry metrics.
    bare = EpisodeMetrics(truth_with_room())
    bare.on_frame(0, 0.0, truth[0], 0, False, False)
    assert bare.final()["odom_ate_rmse_m"] is None


def test_the_episode_scores_the_last_map_up_to_the_final_tick():
    em = EpisodeMetrics(truth_with_room())
    em.on_occupancy(0, 0.0, room(2), SPEC)
    em.on_occupancy(1, 0.1, room(), SPEC)
    assert (em.final()["map_precision"], em.final()["map_recall"]) == (1.0, 1.0)
    assert em.final()["map_occupied_cells"] == 44 and em.final()["map_walls_seen"] == 44
    first = em.final(final_tick=0)
    assert (first["map_precision"], first["map_recall"]) == (24 / 44, 24 / 32)
    # A map of another placement, one cell wider on the low side: the truth follows it.
    grown = GridSpec((-0.05, 0.0), 0.05, (20, 21))
    em.on_occupancy(2, 0.2, np.pad(room(), ((0, 0), (1, 0)), constant_values=-1), grown)
    assert (em.final()["map_precision"], em.final()["map_recall"]) == (1.0, 1.0)
    # The navigator's occupied threshold decides what is an obstacle.
    from services.navigator.costmap import CostmapParams

    strict = EpisodeMetrics(truth_with_room(), costmap=CostmapParams(occupied_threshold=100))
    faint = room()
    faint[4, 4:16] = 99
    strict.on_occupancy(0, 0.0, faint, SPEC)
    assert strict.final()["map_occupied_cells"] == 44 - 12
    # A ground truth without obstacles (an older sim's) gives no map accuracy.
    bare = EpisodeMetrics(GroundTruth.of(SPEC, np.ones(SPEC.shape), np.zeros((0, 2))))
    bare.on_occupancy(0, 0.0, room(), SPEC)
    assert bare.final()["map_precision"] is None and bare.final()["map_occupied_cells"] is None
