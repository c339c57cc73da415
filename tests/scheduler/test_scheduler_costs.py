from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scheduler_grids import RES, cell_xy, corridor, spec_for

from services.navigator.costmap import CostmapParams, build_costmap
from services.scheduler.block_graph import BlockGraph, label_pieces, max_pieces
from services.scheduler.costs import (
    PathCostCache,
    PathCostParams,
    block_graph_distance,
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


def test_pieces_are_numbered_by_their_first_cell_in_raster_order():
    fin = np.zeros((2, 4, 4), bool)
    fin[0, [0, 0, 2, 2], [0, 2, 0, 2]] = True  # four isolated cells: the most a 4 x 4 holds
    fin[1, 3, :] = True
    fin[1, 0, 3] = True
    fin[1, 1, 2] = True  # touches (0, 3) diagonally: one piece with it, apart from row 3
    pieces = label_pieces(fin)
    assert max_pieces(4) == 4
    assert pieces[0, 0, 0] == 1 and pieces[0, 0, 2] == 2
    assert pieces[0, 2, 0] == 3 and pieces[0, 2, 2] == 4
    assert pieces[1, 0, 3] == 1 and pieces[1, 1, 2] == 1
    assert (pieces[1, 3] == 2).all() and pieces[1].max() == 2
    assert (label_pieces(np.ones((1, 4, 4), bool)) == 1).all()


def test_an_updated_block_graph_equals_one_built_from_scratch():
    rng = np.random.default_rng(4)
    rows, cols, f = 67, 65, 4  # the grid's edge cuts the last blocks
    cm = random_costmap(70, 5)[:rows, :cols]
    graph = BlockGraph(cm.shape, f)
    graph.update(cm, 0, 0)
    for _ in range(40):
        r0, c0 = int(rng.integers(0, rows // f)) * f, int(rng.integers(0, cols // f)) * f
        h = min(int(rng.integers(1, 4)) * f, rows - r0)
        w = min(int(rng.integers(1, 4)) * f, cols - c0)
        patch = cm[r0 : r0 + h, c0 : c0 + w]
        flip = rng.random(patch.shape) < 0.2
        patch[flip] = np.where(rng.random(flip.sum()) < 0.5, np.inf, 2.0)
        cm[0, 0] = 1.0
        graph.update(cm[r0 : r0 + h, c0 : c0 + w], r0, c0)
        graph.update(cm[0:f, 0:f], 0, 0)
    fresh = BlockGraph(cm.shape, f)
    fresh.update(cm, 0, 0)
    for name in ("cost", "piece", "block_cost", "adjacent", "linked", "simple", "valid"):
        assert np.array_equal(getattr(graph, name), getattr(fresh, name)), name
    blocks = (0, graph.R, 0, graph.C)
    d = graph.distances(blocks, (0, 0), RES)
    assert np.array_equal(d, fresh.distances(blocks, (0, 0), RES))
    np.testing.assert_array_equal(
        graph.cell_costs(d, blocks, (0, rows, 0, cols)), block_graph_distance(cm, (0, 0), RES, f)
    )


def test_block_graph_rejects_a_region_off_the_blocks():
    graph = BlockGraph((16, 16), 4)
    with pytest.raises(ValueError, match="block-aligned"):
        graph.update(np.ones((4, 4)), 2, 0)
    with pytest.raises(ValueError, match="ends inside a block"):
        graph.update(np.ones((3, 4)), 0, 0)
    with pytest.raises(ValueError, match="not all written"):
        graph.distances((0, 4, 0, 4), (0, 0), RES)


def test_cached_path_costs_equal_fresh_ones_as_the_map_grows_and_changes():
    """Exploration in miniature: the known area grows, cells flip near the robot and far from
    it (outside the window, so the cache must forget them), the robot moves. Every cached
    answer is bit for bit the uncached one."""
    rng = np.random.default_rng(7)
    truth = np.full((90, 110), FREE, np.int8)
    truth[rng.random(truth.shape) < 0.04] = OCCUPIED
    truth[45, 10:100] = OCCUPIED  # a long wall with a gap
    truth[45, 60:64] = FREE
    occ = np.full(truth.shape, UNKNOWN, np.int8)
    spec = spec_for(occ)
    cache, params = PathCostCache(), PathCostParams()
    for step in range(12):
        r, c = 20 + 3 * step, 30 + 4 * step
        occ[max(r - 15, 0) : r + 15, max(c - 15, 0) : c + 15] = truth[
            max(r - 15, 0) : r + 15, max(c - 15, 0) : c + 15
        ]
        occ[r + 2, c + 3] = OCCUPIED if step % 2 else FREE  # a flicker near the robot
        if step in (3, 8):  # a far corner seen, forgotten, seen again changed
            occ[80:90, 95:110] = truth[80:90, 95:110]
            truth[84:86, 99:102] = OCCUPIED
        elif step == 5:
            occ[80:90, 95:110] = UNKNOWN
        robot = cell_xy(r, c)
        cached = path_costs(occ, spec, robot, CostmapParams(), params, cache=cache)
        fresh = path_costs(occ, spec, robot, CostmapParams(), params)
        assert cached.window == fresh.window and cached.start_rc == fresh.start_rc
        np.testing.assert_array_equal(cached.cost_m, fresh.cost_m)
    assert cache.calls == 12 and cache.rebuilds == 1
    assert 0 < cache.blocks_recomputed < (90 // 4) * (110 // 4) // 4


def test_the_cache_forgets_blocks_that_change_outside_the_window():
    """Cells seen and then forgotten leave the window with costs of the seen map; when the
    window grows back over them (known cells elsewhere stretch it) they must be rebuilt."""
    occ = np.full((80, 120), UNKNOWN, np.int8)
    occ[10:40, 10:40] = FREE
    spec, cache, params = spec_for(occ), PathCostCache(), PathCostParams()
    robot = cell_xy(25, 25)
    windows = []
    for change in (
        (slice(10, 40), slice(40, 70), FREE),
        (slice(10, 40), slice(40, 70), UNKNOWN),
        (slice(60, 75), slice(10, 70), FREE),
    ):
        occ[change[0], change[1]] = change[2]
        cached = path_costs(occ, spec, robot, CostmapParams(), params, cache=cache)
        fresh = path_costs(occ, spec, robot, CostmapParams(), params)
        np.testing.assert_array_equal(cached.cost_m, fresh.cost_m)
        windows.append(cached.window[3])
    assert windows == [80, 52, 80]  # out and back over the forgotten columns
