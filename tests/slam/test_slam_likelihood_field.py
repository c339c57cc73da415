"""The likelihood field: distances to the surfaces in occupied cells, block maxima, normals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.slam.likelihood_field import LikelihoodField
from shared.grid import GridSpec

SPEC = GridSpec((0.0, 0.0), 0.1, (20, 20))
SIGMA = 0.1


def wall_at_y1() -> LikelihoodField:
    # Points along y = 1.0, one at each cell centre's x: the wall lies on the border between
    # rows 9 and 10, and its points fall in row 10, whose centres are at y = 1.05.
    xs = 0.05 + 0.1 * np.arange(20)
    return LikelihoodField.from_points(np.column_stack([xs, np.full(20, 1.0)]), SPEC, SIGMA)


def test_distance_is_to_the_points_not_to_the_cell_centres():
    field = wall_at_y1()
    assert field.occupied_cells == 20
    # Cell (3, 5), centre (0.55, 0.35): 0.65 m below the wall (0.70 to row 10's centres).
    assert field.distance_m[3, 5] == pytest.approx(0.65, abs=1e-6)
    assert field.likelihood[3, 5] == pytest.approx(math.exp(-0.5 * (0.65 / SIGMA) ** 2), rel=1e-5)
    # Row 10 holds the wall's points, 0.05 m from its centres; the row above, 0.15 m.
    assert field.distance_m[10, 7] == pytest.approx(0.05, abs=1e-6)
    assert field.distance_m[11, 7] == pytest.approx(0.15, abs=1e-6)


def test_nearest_surface_and_its_normal():
    field = wall_at_y1()
    q, n, ok = field.nearest_surface(np.array([[0.52, 0.4], [0.52, 1.9], [5.0, 5.0]]))
    np.testing.assert_allclose(q[:2], [[0.55, 1.0], [0.55, 1.0]], atol=1e-9)
    # A horizontal wall's normal is +-y.
    np.testing.assert_allclose(np.abs(n[:2]), [[0.0, 1.0], [0.0, 1.0]], atol=1e-9)
    assert ok.tolist() == [True, True, False]  # the last point lies beyond the grid


def test_a_lone_cell_has_no_normal():
    field = LikelihoodField.from_points(np.array([[1.05, 1.05]]), SPEC, SIGMA)
    _, _, ok = field.nearest_surface(np.array([[0.5, 0.5]]))
    assert not ok[0]


def test_upper_bound_is_the_block_maximum():
    rng = np.random.default_rng(3)
    occupied = rng.random(SPEC.shape) < 0.05
    field = LikelihoodField(SPEC, occupied, SIGMA)
    for f in (1, 3, 4):
        ub = field.upper_bound(f)
        padded = np.pad(field.likelihood, ((0, f), (0, f)))
        brute = np.array([[padded[r:r + f, c:c + f].max() for c in range(SPEC.cols)]
                          for r in range(SPEC.rows)])
        np.testing.assert_array_equal(ub, brute)


def test_from_occupancy_takes_cells_at_or_above_the_threshold():
    values = np.full(SPEC.shape, -1, dtype=np.int8)
    values[5, 5], values[5, 6], values[5, 7] = 65, 64, 100
    field = LikelihoodField.from_occupancy(values, SPEC, SIGMA)
    assert field.occupied_cells == 2
    # No points, so the surfaces are the cell centres: (0.55, 0.55) and (0.75, 0.55).
    assert field.distance_m[5, 6] == pytest.approx(0.1, abs=1e-6)
    assert field.distance_m[5, 5] == 0.0


def test_empty_field_and_bad_input():
    empty = LikelihoodField(SPEC, np.zeros(SPEC.shape, dtype=bool), SIGMA)
    assert empty.occupied_cells == 0 and np.all(np.isinf(empty.distance_m))
    assert not np.any(empty.likelihood)
    with pytest.raises(ValueError, match="bool of the grid's shape"):
        LikelihoodField(SPEC, np.zeros((3, 3), dtype=bool), SIGMA)
    with pytest.raises(ValueError, match="sigma_m"):
        LikelihoodField(SPEC, np.zeros(SPEC.shape, dtype=bool), 0.0)
    with pytest.raises(ValueError, match="points_xy"):
        LikelihoodField.from_points(np.zeros(4), SPEC, SIGMA)
    with pytest.raises(ValueError, match="block_cells"):
        empty.upper_bound(0)
