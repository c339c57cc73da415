"""Map accuracy: how well an occupancy map's obstacles agree with the true ones. Pure numpy
and OpenCV (no Zenoh).

Everything is counted on the map's own grid, "within one cell" meaning the 8-neighbourhood
of a map cell (a 3 x 3 dilation), so that a wall drawn one cell off, which a 0.05 m grid
cannot avoid, still counts:

- *true obstacle cells*: map cells holding the centre of an occupied ground-truth cell, or
  whose centre lies in one (:func:`truth_on_grid`; the two agree on equal aligned grids, and
  together lose no true obstacle on a coarser map nor leave one hollow on a finer map);
- *occupied* cells: ROS value at or above the occupied threshold; *known* cells: any value
  but unknown (-1), i.e. cells a beam passed through or ended in;
- ``map_precision``: occupied cells within one cell of a true obstacle cell, over the
  occupied cells (``None`` when none is occupied);
- ``map_recall``: true obstacle cells *seen* (within one cell of a known cell: the sensor
  reached them or the space beside them), of which those within one cell of an occupied
  cell, over those seen (``None`` when none was seen). A true obstacle's inside and a wall's
  far side, which no sensor reached, do not count.

Seen is "beside a known cell", not "beside a known-free cell": a wall face that falls past a
cell centre puts the lidar's hits in the cell before the truth's first occupied one, so the
free cells before the hits are two cells from the truth. With known-free, the walls of a run
on the true pose (compact seed 2, 60 s) came out 74 % mapped; with known, 91 %, the rest
being obstacles the lidar's plane misses and door leaves seen edge-on.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from shared.grid import GridSpec

_EIGHT = np.ones((3, 3), np.uint8)


def within_one_cell(mask: np.ndarray) -> np.ndarray:
    """``(rows, cols)`` bool: cells with a True cell of ``mask`` in their 8-neighbourhood
    (itself included)."""
    # cv2.dilate pads with a value that never wins a maximum: beyond the grid is False.
    return cv2.dilate(np.ascontiguousarray(mask, dtype=bool).view(np.uint8), _EIGHT).view(bool)


def truth_on_grid(occupied: np.ndarray, truth_spec: GridSpec, map_spec: GridSpec) -> np.ndarray:
    """The true obstacle cells of a map placed by ``map_spec``: ``(rows, cols)`` bool, from the
    ground truth's ``occupied`` ``(rows, cols)`` on ``truth_spec`` (module docstring)."""
    occ = np.asarray(occupied, dtype=bool)
    if occ.shape != tuple(truth_spec.shape):
        raise ValueError(f"occupied has shape {occ.shape}, the spec says {tuple(truth_spec.shape)}")
    out = np.zeros(map_spec.shape, bool)
    rc = map_spec.world_to_cell(truth_spec.cell_to_world(np.argwhere(occ)))
    rc = rc[map_spec.inside(rc)]
    out[rc[:, 0], rc[:, 1]] = True
    xs, ys = map_spec.cell_centres()
    trc = truth_spec.world_to_cell(np.stack([xs, ys], axis=-1))
    inside = truth_spec.inside(trc)
    out[inside] |= occ[trc[inside][:, 0], trc[inside][:, 1]]
    return out


@dataclass(frozen=True)
class MapCounts:
    """The cell counts of :func:`map_counts`: ``near_truth`` of the ``occupied`` cells,
    ``mapped`` of the true obstacle cells ``seen``."""

    occupied: int
    near_truth: int
    seen: int
    mapped: int

    def shares(self) -> tuple[float | None, float | None]:
        """``(map_precision, map_recall)``, each None where its denominator is 0."""
        return (self.near_truth / self.occupied if self.occupied else None,
                self.mapped / self.seen if self.seen else None)


def map_counts(grid: np.ndarray, truth: np.ndarray, truth_near: np.ndarray,
               occupied_threshold: int) -> MapCounts:
    """Counts of an int8 ``(rows, cols)`` ROS ``grid`` against its true obstacle cells
    ``truth`` (:func:`truth_on_grid`) and ``truth_near`` (``within_one_cell(truth)``, kept by
    the caller per map placement), all on the map's grid."""
    g = np.asarray(grid)
    if g.shape != truth.shape or g.shape != truth_near.shape:
        raise ValueError(f"grid {g.shape} and truth {truth.shape} must be one grid")
    occ = g >= occupied_threshold
    seen = truth & within_one_cell(g >= 0)
    return MapCounts(occupied=int(np.count_nonzero(occ)),
                     near_truth=int(np.count_nonzero(occ & truth_near)),
                     seen=int(np.count_nonzero(seen)),
                     mapped=int(np.count_nonzero(seen & within_one_cell(occ))))
