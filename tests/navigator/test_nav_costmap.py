"""Costmap: Nav2 inflation values and float traversal costs on hand-made grids."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from services.navigator.costmap import (
    INSCRIBED,
    LETHAL,
    NO_INFORMATION,
    CostmapParams,
    DistanceCache,
    build_costmap,
    build_layers,
    costs_from_nav2,
    inflation_cost,
    nav2_cost,
    squeeze_cost,
)

RES = 0.05
NAV2 = CostmapParams(inflation_radius_m=0.55, cost_scaling_factor=3.0)
R_NAV2 = 0.22  # Nav2's TurtleBot3 inscribed radius, so that the hand-computed values hold


def _single_obstacle() -> np.ndarray:
    occ = np.zeros((41, 41), dtype=np.int8)
    occ[20, 20] = 100
    return occ


def test_nav2_cost_matches_hand_computed_inflation():
    c = nav2_cost(_single_obstacle(), RES, NAV2, R_NAV2)
    assert c[20, 20] == LETHAL
    assert c[20, 24] == INSCRIBED  # 0.20 m
    # 0.25 m: floor(252 exp(-3 * 0.03)) = floor(230.3)
    assert c[20, 25] == 230
    # 0.50 m: floor(252 exp(-3 * 0.28)) = floor(108.8)
    assert c[20, 30] == 108
    assert c[20, 32] == 0  # 0.60 m: beyond the inflation radius
    # diagonal (3, 4) cells = 0.25 m: same cost as straight 0.25 m
    assert c[23, 24] == 230


def test_costs_fall_monotonically_away_from_obstacle():
    c = nav2_cost(_single_obstacle(), RES, NAV2, R_NAV2).astype(int)
    row = c[20, 20:]
    assert np.all(np.diff(row) <= 0)


def test_float_costmap_free_inscribed_unknown():
    occ = _single_obstacle()
    occ[:, :3] = -1
    p = CostmapParams()
    cost = build_costmap(occ, RES, p)
    assert cost[0, 40] == 1.0  # far from the obstacle
    assert np.isinf(cost[20, 20]) and np.isinf(cost[20, 23])
    assert cost[5, 1] == p.unknown_cost
    inflated = cost[20, 26]  # 0.30 m, beyond the default robot's 0.27 m inscribed radius
    assert 1.0 < inflated < np.inf
    blocked = build_costmap(occ, RES, CostmapParams(unknown_traversable=False))
    assert np.isinf(blocked[5, 1])
    assert blocked[0, 40] == 1.0


def test_unknown_within_inscribed_radius_is_inscribed_else_no_information():
    occ = _single_obstacle()
    occ[20, 21:26] = -1
    c = nav2_cost(occ, RES, NAV2, R_NAV2)
    assert c[20, 22] == INSCRIBED
    assert c[20, 25] == NO_INFORMATION


def test_distance_layer_equals_scipy_edt():
    rng = np.random.default_rng(3)
    occ = np.where(rng.random((80, 90)) < 0.02, 100, 0).astype(np.int8)
    layers = build_layers(occ, RES, CostmapParams())
    expected = ndimage.distance_transform_edt(occ < 65) * RES
    np.testing.assert_allclose(layers.distance_m, expected, atol=1e-6)


def test_empty_map_is_all_free():
    cost = build_costmap(np.zeros((10, 12), np.int8), RES, CostmapParams())
    assert np.all(cost == 1.0)


@pytest.mark.parametrize(
    "occ",
    [np.zeros(10, np.int8), np.zeros((4, 4), np.float32), np.zeros((0, 3), np.int8)],
)
def test_bad_occupancy_is_a_value_error(occ):
    with pytest.raises(ValueError, match="occupancy"):
        build_costmap(occ, RES, CostmapParams())


def test_inscribed_radius_is_the_robots_and_follows_it():
    occ = _single_obstacle()
    # 0.25 m from the obstacle: inflated for a 0.22 m robot, inscribed for a 0.27 m one.
    assert nav2_cost(occ, RES, NAV2, 0.22)[20, 25] == 230
    assert nav2_cost(occ, RES, NAV2, 0.27)[20, 25] == INSCRIBED
    assert np.isinf(build_costmap(occ, RES, NAV2, 0.27)[20, 25])
    assert np.isfinite(build_costmap(occ, RES, NAV2, 0.22)[20, 25])


def test_bad_params_are_value_errors():
    with pytest.raises(ValueError, match="inscribed radius"):
        build_costmap(_single_obstacle(), RES, CostmapParams(inflation_radius_m=0.2), 0.3)
    with pytest.raises(ValueError, match="inflation_radius_m"):
        CostmapParams(inflation_radius_m=-1.0)
    with pytest.raises(ValueError, match="unknown_cost"):
        CostmapParams(unknown_cost=0.5)


@pytest.mark.parametrize("res", [0.05, 0.1, 0.025])
def test_table_lookups_equal_the_formula_per_cell(res):
    rng = np.random.default_rng(11)
    occ = rng.choice(
        np.array([-1, 0, 0, 0, 100], np.int8), size=(70, 90), p=[0.2, 0.3, 0.3, 0.17, 0.03]
    )
    p = CostmapParams()
    layers = build_layers(occ, res, p)
    want = inflation_cost(ndimage.distance_transform_edt(occ < 65) * res, p)
    unknown = occ < 0
    want[unknown & (want < INSCRIBED)] = NO_INFORMATION
    np.testing.assert_array_equal(layers.nav2, want)
    np.testing.assert_array_equal(layers.cost, costs_from_nav2(want, p))


def test_obstacle_distance_is_exact_near_obstacles_and_the_layer_beyond():
    from services.navigator.costmap import obstacle_distance_at
    from shared.grid import GridSpec

    rng = np.random.default_rng(5)
    occ = np.where(rng.random((60, 70)) < 0.01, 100, 0).astype(np.int8)
    spec = GridSpec((0.0, 0.0), RES, occ.shape)
    layers = build_layers(occ, RES, CostmapParams())
    pts = rng.uniform([0.2, 0.2], [3.3, 2.8], size=(300, 2))
    centres = spec.cell_to_world(np.argwhere(occ >= 65))
    brute = np.hypot(*(pts[:, None, :] - centres[None, :, :]).transpose(2, 0, 1)).min(axis=1)
    d = obstacle_distance_at(layers, spec, pts, 0.3)
    cells = spec.world_to_cell(pts)
    layer = layers.distance_m[cells[:, 0], cells[:, 1]]
    exact = layer <= 0.3 + RES  # the cell's distance says an obstacle may lie within 0.3 m
    assert exact[brute <= 0.3].all()
    np.testing.assert_allclose(d[exact], brute[exact], atol=1e-9)
    np.testing.assert_allclose(d[~exact], layer[~exact])
    assert np.isneginf(obstacle_distance_at(layers, spec, np.array([[-1.0, 1.0]]), 0.3)).all()


def _map_sequence(rng, params, steps=40, shape=(60, 80)):
    """Maps whose free and unknown cells change every step and whose walls change every
    fifth step (one cell added or cleared); yields ``(step, occupancy, walls_changed)``."""
    occ = np.full(shape, -1, np.int8)
    occ[10:50, 10:70] = 0
    occ[30, 10:50] = 100
    for step in range(steps):
        occ = occ.copy()
        cells = rng.integers(0, occ.size, 50)
        occ.flat[cells] = np.where(occ.flat[cells] >= params.occupied_threshold, 100,
                                   rng.integers(-1, params.occupied_threshold, 50))
        walls = step % 5 == 4
        if walls:
            r, c = rng.integers(10, 50), rng.integers(10, 70)
            occ[r, c] = 0 if occ[r, c] >= params.occupied_threshold else 100
        yield step, occ, walls


def test_distance_cache_reuses_the_transform_only_for_the_same_lethal_cells():
    """Uncapped: the cached layers equal the uncached ones at every step, and the transform
    is recomputed exactly when the lethal cells changed."""
    params = CostmapParams()
    cache = DistanceCache()
    wall_changes = 0
    for step, occ, walls in _map_sequence(np.random.default_rng(3), params):
        wall_changes += walls
        cached = build_layers(occ, 0.05, params, cache=cache)
        fresh = build_layers(occ, 0.05, params)
        for name in ("distance_m", "nav2", "cost", "unknown"):
            np.testing.assert_array_equal(getattr(cached, name), getattr(fresh, name), err_msg=f"{name} at {step}")
    assert cache.misses == 1 + wall_changes
    assert cache.hits == 40 - cache.misses and cache.windows == 0


def test_capped_distance_cache_redoes_windows_with_the_whole_grids_values():
    """Capped at 0.6 m (12 cells): the distance layer is the whole grid's transform capped,
    at every step, though after the first only windows around the changed walls are redone;
    the other layers are the uncapped ones."""
    params = CostmapParams()
    cache = DistanceCache(cap_m=0.6)
    wall_changes = 0
    for step, occ, walls in _map_sequence(np.random.default_rng(5), params, shape=(90, 120)):
        wall_changes += walls
        cached = build_layers(occ, 0.05, params, cache=cache)
        fresh = build_layers(occ, 0.05, params)
        np.testing.assert_array_equal(cached.distance_m, np.minimum(fresh.distance_m, 0.6), err_msg=f"step {step}")
        for name in ("nav2", "cost", "unknown"):
            np.testing.assert_array_equal(getattr(cached, name), getattr(fresh, name), err_msg=f"{name} at {step}")
    assert (cache.misses, cache.windows, cache.hits) == (1, wall_changes, 39 - wall_changes)
    # A new grid shape starts afresh; a cap inside the inflation radius is refused.
    small = np.zeros((20, 20), np.int8)
    small[5, 5] = 100
    build_layers(small, 0.05, params, cache=cache)
    assert cache.misses == 2
    with pytest.raises(ValueError, match="within the inflation radius"):
        build_layers(occ, 0.05, params, cache=DistanceCache(cap_m=params.inflation_radius_m / 2))


def test_squeeze_opens_the_cells_the_footprint_fits_near_the_robot_only():
    # Walls on columns 10 and 21: the free cells 11..20 lie 1..5 cells (0.05..0.25 m) from a
    # wall, so at the inscribed radius 0.27 m none is traversable; between the walls the
    # footprint (0.22 m) fits in columns 15 and 16 alone (0.25 m from both).
    occ = np.zeros((60, 32), dtype=np.int8)
    occ[:, 10] = occ[:, 21] = 100
    params = CostmapParams()
    layers = build_layers(occ, RES, params, 0.27)
    assert not np.isfinite(layers.cost[:, 11:21]).any()
    out = squeeze_cost(layers, RES, params, 0.22, (30, 15), 1.0)
    top = (50.0 + 0.8 * 252) / 50.0  # NavFn weighting of Nav2's highest finite cost
    opened = np.isfinite(out) & ~np.isfinite(layers.cost)
    rows, cols = np.nonzero(opened)
    # So do columns 5 and 26, 0.25 m outside the walls. Within 20 cells (1.0 m) of (30, 15),
    # |dr| <= sqrt(400 - dc^2): 20 in column 15, 19 in 16, 17 in 5, 16 in 26.
    assert set(cols.tolist()) == {5, 15, 16, 26}
    for col, half in ((15, 20), (16, 19), (5, 17), (26, 16)):
        assert sorted(rows[cols == col].tolist()) == list(range(30 - half, 31 + half)), col
    np.testing.assert_allclose(out[opened], top)
    unchanged = ~opened
    np.testing.assert_array_equal(out[unchanged], layers.cost[unchanged])
    assert not np.isfinite(layers.cost[:, 11:21]).any()  # the layers are not written


def test_squeeze_keeps_unknown_cells_shut_where_unknown_is_not_traversable():
    occ = np.full((60, 32), -1, dtype=np.int8)
    occ[:, 10] = occ[:, 21] = 100
    occ[:30] = np.where(occ[:30] < 0, 0, occ[:30])  # rows 0..29 known free
    for traversable, expected_rows in ((True, 41), (False, 20)):
        params = CostmapParams(unknown_traversable=traversable)
        layers = build_layers(occ, RES, params, 0.27)
        out = squeeze_cost(layers, RES, params, 0.22, (30, 15), 1.0)
        opened = np.isfinite(out[:, 15]) & ~np.isfinite(layers.cost[:, 15])
        assert int(opened.sum()) == expected_rows  # rows 10..50, or the known rows 10..29
