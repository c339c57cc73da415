from __future__ import annotations

import numpy as np
import pytest
from scheduler_grids import RES, corridor, spec_for

from services.navigator.costmap import CostmapParams
from services.scheduler.costs import PathCostParams, path_costs
from services.scheduler.frontiers import FrontierParams, extract_frontiers, frontier_mask
from shared.grid import FREE, OCCUPIED, UNKNOWN, GridSpec


def half_room() -> np.ndarray:
    """A 30 x 30 free room (rows/cols 5..34) walled on rows 4, 35 and col 4; its columns 20..34
    and everything outside are unknown. The frontier is column 19, rows 5..34: 30 cells."""
    occ = np.full((40, 40), UNKNOWN, np.int8)
    occ[4, 4:20] = OCCUPIED
    occ[35, 4:20] = OCCUPIED
    occ[4:36, 4] = OCCUPIED
    occ[5:35, 5:20] = FREE
    return occ


def free_cost(occ: np.ndarray) -> np.ndarray:
    """Every known-free cell reachable at zero cost, everything else not."""
    return np.where(occ == FREE, 0.0, np.inf)


def test_half_room_one_frontier_with_hand_computed_size_centroid_and_goal():
    occ = half_room()
    spec = spec_for(occ)
    fr = extract_frontiers(occ, spec, free_cost(occ), FrontierParams())
    assert len(fr) == 1
    assert fr.size_cells.tolist() == [30]
    assert fr.size_m[0] == pytest.approx(30 * RES)
    # Centroid: rows 5..34 average to 19.5, all on column 19.
    np.testing.assert_allclose(fr.centroid_xy_m[0], [(19 + 0.5) * RES, (19.5 + 0.5) * RES])
    # Rows 19 and 20 are equally near the centroid: the earlier in raster order wins.
    assert fr.goal_rc[0].tolist() == [19, 19]
    np.testing.assert_allclose(fr.goal_xy_m[0], spec.cell_to_world(np.array([19, 19])))
    assert fr.labels.sum() == 30 and set(np.flatnonzero(fr.labels.any(axis=0))) == {19}


def test_goal_moves_to_the_nearest_reachable_cell_and_unreachable_clusters_drop():
    occ = half_room()
    spec = spec_for(occ)
    cost = free_cost(occ)
    cost[12:27, 19] = np.inf  # rows 12..26 unreachable: row 27 is 7.5 cells from 19.5, row 11 8.5
    fr = extract_frontiers(occ, spec, cost, FrontierParams())
    assert fr.goal_rc[0].tolist() == [27, 19]
    assert np.isfinite(fr.goal_cost_m[0])
    assert fr.size_cells[0] == 30  # size counts every frontier cell, reachable or not
    cost[:, 19] = np.inf
    assert len(extract_frontiers(occ, spec, cost, FrontierParams())) == 0


def test_fully_explored_room_has_no_frontiers():
    occ = half_room()
    occ[4, 4:36] = OCCUPIED
    occ[35, 4:36] = OCCUPIED
    occ[4:36, 35] = OCCUPIED
    occ[5:35, 5:35] = FREE
    occ[occ == UNKNOWN] = OCCUPIED  # outside the walls, seen as solid
    assert not frontier_mask(occ, FrontierParams().free_threshold).any()
    assert len(extract_frontiers(occ, spec_for(occ), free_cost(occ), FrontierParams())) == 0


def test_frontier_at_the_edge_of_min_size_is_kept_and_one_cell_less_dropped():
    p = FrontierParams()
    width = round(p.min_frontier_size_m / RES)
    for w, expected in ((width, 1), (width - 1, 0)):
        occ = np.full((30, w + 10), OCCUPIED, np.int8)
        occ[2:21, 5 : 5 + w] = FREE
        occ[21:, :] = UNKNOWN
        fr = extract_frontiers(occ, spec_for(occ), free_cost(occ), p)
        assert len(fr) == expected, w
        if expected:
            assert fr.size_cells[0] == w and fr.goal_rc[0, 0] == 20


def test_unknown_holes_make_ring_frontiers_and_small_rings_drop():
    occ = np.zeros((40, 40), np.int8)
    occ[5:8, 5:8] = UNKNOWN  # 3 x 3 hole: ring of 5*5 - 9 = 16 cells
    occ[25:27, 25:27] = UNKNOWN  # 2 x 2 hole: ring of 4*4 - 4 = 12 cells
    assert 12 * RES < FrontierParams().min_frontier_size_m <= 16 * RES
    fr = extract_frontiers(occ, spec_for(occ), free_cost(occ), FrontierParams())
    assert fr.size_cells.tolist() == [16]
    np.testing.assert_allclose(fr.centroid_xy_m[0], [(6 + 0.5) * RES, (6 + 0.5) * RES])


def test_two_frontiers_get_ids_in_raster_order_and_goals_on_reachable_frontier_cells():
    occ = corridor()
    spec = spec_for(occ)
    pc = path_costs(
        occ, spec, np.array([50.5 * RES, 15.5 * RES]), CostmapParams(), PathCostParams()
    )
    fr = extract_frontiers(occ, spec, pc.cost_m, FrontierParams())
    assert fr.id.tolist() == [0, 1]
    assert fr.size_cells.tolist() == [21, 21]
    assert fr.goal_rc.tolist() == [[15, 10], [15, 90]]
    mask = frontier_mask(occ, FrontierParams().free_threshold)
    for r, c in fr.goal_rc:
        assert mask[r, c] and np.isfinite(pc.cost_m[r, c])
        assert fr.labels[r, c] > 0


def test_bad_inputs_raise_value_errors():
    occ = half_room()
    spec = spec_for(occ)
    with pytest.raises(ValueError, match="int8"):
        extract_frontiers(occ.astype(np.int16), spec, free_cost(occ), FrontierParams())
    with pytest.raises(ValueError, match="grid spec"):
        extract_frontiers(
            occ, GridSpec((0.0, 0.0), RES, (41, 40)), free_cost(occ), FrontierParams()
        )
    with pytest.raises(ValueError, match="reachable_cost"):
        extract_frontiers(occ, spec, free_cost(occ)[:-1], FrontierParams())
    bad = occ.copy()
    bad[0, 0] = -5
    with pytest.raises(ValueError, match="-1"):
        extract_frontiers(bad, spec, free_cost(occ), FrontierParams())
