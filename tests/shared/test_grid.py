"""shared.grid.distance_cells: the exact Euclidean transform, the same on every call."""

from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage

from shared.grid import distance_cells


def test_distance_cells_is_the_exact_transform_and_repeatable():
    rng = np.random.default_rng(3)
    free = rng.random((120, 90)) > 0.005
    expected = ndimage.distance_transform_edt(free)
    first = distance_cells(free)
    np.testing.assert_array_equal(first, expected)
    assert first.dtype == np.float64
    for _ in range(6):  # OpenCV's own result changes in the last bit from call to call
        np.testing.assert_array_equal(distance_cells(free), first)
    raw = [cv2.distanceTransform(free.view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) for _ in range(6)]
    assert all(np.abs(r - first).max() < 1e-5 for r in raw)


def test_distance_cells_hand_computed_and_edge_cases():
    free = np.ones((3, 5), bool)
    free[1, 0] = False
    np.testing.assert_array_equal(distance_cells(free)[1], [0.0, 1.0, 2.0, 3.0, 4.0])
    assert distance_cells(free)[0, 2] == np.sqrt(5.0)
    assert np.isinf(distance_cells(np.ones((2, 2), bool))).all()
    assert (distance_cells(np.zeros((2, 2), bool)) == 0.0).all()
    wide = np.ones((3, 10), bool)
    wide[1, 0] = False
    np.testing.assert_array_equal(distance_cells(wide[:, ::2]), distance_cells(free))  # a strided view
