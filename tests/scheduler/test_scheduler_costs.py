from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scheduler_grids import RES, cell_xy, corridor, spec_for

from services.navigator.costmap import CostmapParams, build_costmap
from services.scheduler.costs import (
    PathCostParams,
    block_graph_distance,
    block_means,
    cost_distance,
    known_window,
    nearest_traversable,
    path_costs,
)
from shared.grid import FREE, OCCUPIED, UNKNOWN


def test_exact_transform_on_open_floor_is_path_length():
    cm = np.ones((20, 20))
    acc = cost_distance(cm, (2, 2), RES, block=1)
    assert acc[2, 2] == 0.0
    assert acc[2, 12] == pytest.approx(10 * RES)
    assert acc[12, 12] == pytest.approx(10 * math.sqrt(2) * RES)
    # Knight-like offset: 5 diagonal steps then 5 straight ones.
    assert acc[12, 7] == pytest.approx((5 * math.sqrt(2) + 5) * RES)


def test_transform_goes_around_a_wall():
    cm = np.ones((11, 11))
    cm[0:10, 5] = np.inf  # wall with a gap at row 10
    acc = cost_distance(cm, (0, 0), 1.0, block=1)
    assert np.isinf(acc[0:10, 5]).all()
    # Down the left (4 diagonal-free straight + diagonals) to the gap, up the right.
    assert acc[0, 10] > 2 * 10 - 1
    assert np.isfinite(acc[0, 10])


def random_costmap(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    cm = 1.0 + 3.0 * rng.random((n, n))
    cm[rng.random((n, n)) < 0.3] = np.inf
    cm[0, 0] = 1.0
    return cm


def test_block_graph_of_single_cells_equals_mcp_geometric():
    cm = random_costmap(50, 1)
    exact = cost_distance(cm, (0, 0), RES, block=1)
    graph = block_graph_distance(cm, (0, 0), RES, block=1)
    assert (np.isfinite(graph) == np.isfinite(exact)).all()
    finite = np.isfinite(exact)
    np.testing.assert_allclose(graph[finite], exact[finite], rtol=1e-6)


@pytest.mark.parametrize("block", [2, 3, 4])
def test_blocks_keep_the_full_grid_connectivity(block):
    cm = random_costmap(50, 2)  # a maze of pockets
    exact = cost_distance(cm, (0, 0), RES, block=1)
    coarse = cost_distance(cm, (0, 0), RES, block=block)
    assert (np.isfinite(coarse) == np.isfinite(exact)).all()


def test_blocks_do_not_leak_into_a_sealed_pocket():
    cm = np.ones((16, 16))
    cm[:, 6] = np.inf  # one-cell wall: blocks of columns 4..7 straddle it
    acc = cost_distance(cm, (1, 1), RES, block=4)
    assert np.isfinite(acc[:, :6]).all()
    assert np.isinf(acc[:, 6:]).all()


def test_blocks_do_not_shortcut_through_a_thin_wall():
    cm = np.ones((60, 60))
    cm[0:50, 30] = np.inf  # one-cell wall, open at rows 50..59
    exact = cost_distance(cm, (5, 25), RES, block=1)
    coarse = cost_distance(cm, (5, 25), RES, block=4)
    finite = np.isfinite(exact)
    assert (np.isfinite(coarse) == finite).all()
    # Just across the wall the path runs round its end: about 2 * 45 cells, not 6.
    assert exact[5, 35] > 80 * RES
    assert np.max(np.abs(coarse[finite] - exact[finite])) <= 2 * 4 * math.sqrt(2) * RES


def test_block_means_match_numpy():
    x = random_costmap(40, 3)
    x[~np.isfinite(x)] = 0.0
    np.testing.assert_allclose(block_means(x, 10, 10), x.reshape(10, 4, 10, 4).mean(axis=(1, 3)))


def test_crop_gives_the_same_costs_as_the_full_grid():
    occ = np.full((120, 120), UNKNOWN, np.int8)
    occ[40:80, 40:80] = OCCUPIED
    occ[41:79, 41:79] = FREE
    occ[60, 50:70] = OCCUPIED
    spec = spec_for(occ)
    robot = cell_xy(50, 60)
    exact = PathCostParams(downsample_cells=1)
    cropped = path_costs(occ, spec, robot, CostmapParams(), exact)
    full = path_costs(
        occ, spec, robot, CostmapParams(), dataclasses.replace(exact, crop_margin_m=10.0)
    )
    assert full.window == (0, 120, 0, 120)
    r0, r1, c0, c1 = cropped.window
    margin = math.ceil(exact.crop_margin_m / RES)
    assert (r0, r1, c0, c1) == (40 - margin, 80 + margin, 40 - margin, 80 + margin)
    inside = np.zeros(occ.shape, bool)
    inside[41:79, 41:79] = True
    np.testing.assert_allclose(cropped.cost_m[inside], full.cost_m[inside])
    assert np.isinf(cropped.cost_m[:r0]).all()


def test_robot_in_the_inscribed_zone_starts_from_the_nearest_traversable_cell():
    occ = corridor()
    spec = spec_for(occ)
    costmap = build_costmap(occ, RES, CostmapParams())
    assert np.isinf(costmap[6, 50])  # next to the wall on row 4
    pc = path_costs(occ, spec, cell_xy(6, 50), CostmapParams(), PathCostParams(downsample_cells=1))
    assert pc.start_rc is not None
    assert np.isfinite(costmap[pc.start_rc])
    assert pc.start_rc[1] == 50 and pc.start_rc[0] > 6
    assert pc.cost_m[pc.start_rc] == 0.0


def test_robot_off_the_grid_or_boxed_in_gets_no_start():
    occ = corridor()
    spec = spec_for(occ)
    off = path_costs(occ, spec, np.array([-1.0, -1.0]), CostmapParams(), PathCostParams())
    assert off.start_rc is None and np.isinf(off.cost_m).all()
    walled = np.full((40, 40), OCCUPIED, np.int8)
    boxed = path_costs(walled, spec_for(walled), cell_xy(20, 20), CostmapParams(), PathCostParams())
    assert boxed.start_rc is None and np.isinf(boxed.cost_m).all()


def test_nearest_traversable_prefers_distance_then_raster_order():
    cm = np.full((9, 9), np.inf)
    cm[4, 7] = 1.0
    cm[1, 4] = 1.0  # both 3 cells away from (4, 4): row 1 comes first
    assert nearest_traversable(cm, (4, 4), 3) == (1, 4)
    assert nearest_traversable(cm, (4, 4), 2) is None


def test_bad_inputs_raise_value_errors():
    occ = corridor()
    spec = spec_for(occ)
    with pytest.raises(ValueError, match="robot_xy_m"):
        path_costs(occ, spec, np.array([np.nan, 0.0]), CostmapParams(), PathCostParams())
    with pytest.raises(ValueError, match="grid spec"):
        path_costs(occ[:-1], spec, cell_xy(15, 50), CostmapParams(), PathCostParams())
    with pytest.raises(ValueError, match="downsample_cells"):
        PathCostParams(downsample_cells=0)
    with pytest.raises(ValueError, match="not traversable"):
        cost_distance(np.full((4, 4), np.inf), (1, 1), RES, 1)


def test_known_window_is_the_box_of_known_cells_and_robot_plus_margin():
    occ = np.full((40, 50), UNKNOWN, np.int8)
    occ[10:15, 20:31] = FREE
    occ[17, 8] = OCCUPIED
    # rows 10..17, cols 8..30 known; the robot at (5, 33) stretches the box up and right
    assert known_window(occ, (5, 33), 2) == (3, 20, 6, 36)
    assert known_window(occ, (12, 22), 0) == (10, 18, 8, 31)
    assert known_window(occ, (12, 22), 100) == (0, 40, 0, 50)
    nothing = np.full((40, 50), UNKNOWN, np.int8)
    assert known_window(nothing, (12, 22), 1) == (11, 14, 21, 24)
