"""Occupancy grid from analytic scans of a robot in a known rectangular room."""

from __future__ import annotations

import numpy as np
import pytest
from bus_helpers import rect_room_scan

from services.mapping.occupancy import OccupancyGrid, OccupancyParams, logit
from shared.grid import GridSpec

# Room walls sit inside cells (not on cell borders) so every hit falls in a known cell.
X0, Y0, X1, Y1 = 0.01, 0.01, 4.01, 3.01
P = OccupancyParams()
SPEC = P.grid_for((0.0, 0.0, 4.0, 3.0))
BEAMS = 360
ANGLE_MIN = -np.pi
INC = 2 * np.pi / BEAMS
RMIN, RMAX = 0.12, 3.5


def room_scan(pose) -> np.ndarray:
    """Exact ranges to the room walls; beams longer than RMAX read +inf (no return)."""
    return rect_room_scan(pose, (X0, Y0, X1, Y1), BEAMS, ANGLE_MIN, RMAX)


def hit_cells(pose, ranges) -> np.ndarray:
    a = pose[2] + ANGLE_MIN + INC * np.arange(BEAMS)
    ok = np.isfinite(ranges)
    pts = np.stack([pose[0] + ranges[ok] * np.cos(a[ok]), pose[1] + ranges[ok] * np.sin(a[ok])], 1)
    return SPEC.world_to_cell(pts)


def test_walls_occupied_rays_free_and_outside_unknown():
    pose = np.array([1.5, 1.2, 0.3])
    grid = OccupancyGrid(SPEC, P)
    ranges = room_scan(pose)
    touched = grid.update(pose, ranges, ANGLE_MIN, INC, RMIN, RMAX)
    ros = grid.to_ros()
    assert ros.dtype == np.int8 and ros.shape == SPEC.shape
    assert touched == grid.known_cells() == int(np.count_nonzero(ros >= 0))

    hits = hit_cells(pose, ranges)
    expected_hit = round(100 / (1 + np.exp(-logit(P.p_hit))))
    assert np.all(ros[hits[:, 0], hits[:, 1]] == expected_hit)

    # Cells the rays crossed well before their end are free.
    a = pose[2] + ANGLE_MIN + INC * np.arange(BEAMS)
    r = np.minimum(np.nan_to_num(ranges, posinf=RMAX), RMAX)
    t = np.linspace(0.0, 1.0, 200)[None, :] * (r - 2 * SPEC.resolution_m)[:, None]
    pts = np.stack([pose[0] + t * np.cos(a)[:, None], pose[1] + t * np.sin(a)[:, None]], -1)
    along = SPEC.world_to_cell(pts.reshape(-1, 2))
    expected_free = round(100 / (1 + np.exp(-logit(P.p_miss))))
    assert np.all(ros[along[:, 0], along[:, 1]] == expected_free)

    # Nothing inside the room is occupied; nothing beyond the walls is known.
    xs, ys = SPEC.cell_centres()
    inside = (xs > X0 + 0.05) & (xs < X1 - 0.05) & (ys > Y0 + 0.05) & (ys < Y1 - 0.05)
    assert not np.any(ros[inside] > 50)
    outside = (xs < X0 - 0.05) | (xs > X1 + 0.05) | (ys < Y0 - 0.05) | (ys > Y1 + 0.05)
    assert np.all(ros[outside] == -1)


def test_max_range_beams_clear_but_mark_nothing():
    pose = np.array([0.0, 0.0, 0.0])
    spec = GridSpec((-5.0, -5.0), 0.05, (200, 200))
    grid = OccupancyGrid(spec, P)
    ranges = np.full(BEAMS, np.inf, dtype=np.float32)
    ranges[::2] = RMAX  # exactly range_max: also "no return"
    grid.update(pose, ranges, ANGLE_MIN, INC, RMIN, RMAX)
    ros = grid.to_ros()
    assert not np.any(ros > 50)
    xs, ys = spec.cell_centres()
    d = np.hypot(xs, ys)
    assert np.all(ros[d > RMAX + 0.1] == -1)
    # The beam along +x cleared every cell out to range_max.
    row = spec.world_to_cell(np.array([0.0, 0.0]))[0]
    cols = spec.world_to_cell(np.stack([np.arange(0.0, RMAX - 0.05, 0.05), np.zeros(69)], 1))[:, 1]
    assert np.all(ros[row, cols] >= 0) and np.all(ros[row, cols] < 50)


def test_invalid_beams_are_ignored_and_counted():
    pose = np.array([1.5, 1.2, 0.0])
    grid = OccupancyGrid(SPEC, P)
    ranges = np.full(BEAMS, np.nan, dtype=np.float32)
    ranges[:10] = 0.05  # below range_min
    ranges[10:20] = -np.inf
    assert grid.update(pose, ranges, ANGLE_MIN, INC, RMIN, RMAX) == 0
    assert grid.rejected_beams_last == BEAMS
    assert np.all(grid.to_ros() == -1)


def test_log_odds_clamp_and_probability():
    pose = np.array([1.5, 1.2, 0.0])
    grid = OccupancyGrid(SPEC, P)
    ranges = room_scan(pose)
    for _ in range(30):
        grid.update(pose, ranges, ANGLE_MIN, INC, RMIN, RMAX)
    hits = hit_cells(pose, ranges)
    assert np.allclose(grid.logodds[hits[:, 0], hits[:, 1]], P.clamp_max_logodds)
    assert grid.logodds.min() == pytest.approx(P.clamp_min_logodds)
    prob = grid.probability()
    assert prob.dtype == np.float32
    assert prob[0, 0] == 0.5  # never observed
    assert prob[hits[0, 0], hits[0, 1]] == pytest.approx(1 / (1 + np.exp(-P.clamp_max_logodds)))


def test_a_wall_seen_as_free_before_becomes_occupied():
    """A box that appears in front of the robot turns free cells occupied within a few scans."""
    pose = np.array([1.5, 1.5, 0.0])
    grid = OccupancyGrid(SPEC, P)
    ranges = room_scan(pose)
    for _ in range(10):
        grid.update(pose, ranges, ANGLE_MIN, INC, RMIN, RMAX)
    blocked = ranges.copy()
    front = np.abs(ANGLE_MIN + INC * np.arange(BEAMS)) < 0.1
    blocked[front] = 1.0
    cell = SPEC.world_to_cell(np.array([2.5 + 0.001, 1.5 + 0.001]))
    assert grid.to_ros()[cell[0], cell[1]] < 50
    n = int(np.ceil((-P.clamp_min_logodds) / logit(P.p_hit))) + 1
    for _ in range(n):
        grid.update(pose, blocked, ANGLE_MIN, INC, RMIN, RMAX)
    assert grid.to_ros()[cell[0], cell[1]] > 50


def test_bad_input_is_a_value_error():
    grid = OccupancyGrid(SPEC, P)
    r = room_scan(np.array([1.5, 1.2, 0.0]))
    with pytest.raises(ValueError, match="pose_xyyaw"):
        grid.update(np.array([1.0, np.nan, 0.0]), r, ANGLE_MIN, INC, RMIN, RMAX)
    with pytest.raises(ValueError, match="ranges"):
        grid.update(np.zeros(3), r.reshape(2, -1), ANGLE_MIN, INC, RMIN, RMAX)
    with pytest.raises(ValueError, match="range_min_m"):
        grid.update(np.zeros(3), r, ANGLE_MIN, INC, RMAX, RMIN)
    with pytest.raises(ValueError, match="p_hit"):
        OccupancyParams(p_hit=0.4)


def test_grid_extent_covers_bounds_plus_margin():
    spec = P.grid_for((0.0, 0.0, 4.0, 3.0))
    assert spec.origin_xy_m == (-P.margin_m, -P.margin_m)
    assert spec.resolution_m == P.resolution_m
    assert spec.shape == (
        round((3.0 + 2 * P.margin_m) / P.resolution_m),
        round((4.0 + 2 * P.margin_m) / P.resolution_m),
    )
