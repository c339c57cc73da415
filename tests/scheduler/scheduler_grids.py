"""Hand-built occupancy grids for the scheduler tests (0.05 m cells, ROS values).

Imported by the test modules of this folder (pytest puts the folder on ``sys.path``)."""

from __future__ import annotations

import numpy as np

from shared.grid import FREE, OCCUPIED, UNKNOWN, GridSpec

RES = 0.05


def spec_for(occ: np.ndarray) -> GridSpec:
    return GridSpec((0.0, 0.0), RES, occ.shape)


def cell_xy(r: int, c: int) -> np.ndarray:
    """World position of a cell centre on these grids."""
    return np.array([(c + 0.5) * RES, (r + 0.5) * RES])


def corridor(left_open: bool = True, right_open: bool = True, rows: tuple[int, int] = (5, 25)):
    """A corridor along x: free rows ``rows`` (inclusive), cols 10..90, walls on the row just
    outside; columns 0..9 and 91..100 unknown when that end is open, walled when closed."""
    r0, r1 = rows
    occ = np.full((r1 + 6, 101), UNKNOWN, np.int8)
    occ[r0 - 1, 10:91] = OCCUPIED
    occ[r1 + 1, 10:91] = OCCUPIED
    occ[r0 : r1 + 1, 10:91] = FREE
    if not left_open:
        occ[r0 - 1 : r1 + 2, 9] = OCCUPIED
    if not right_open:
        occ[r0 - 1 : r1 + 2, 91] = OCCUPIED
    return occ


def gap_room():
    """A room, rows 10..169, cols 10..69 free; walls on rows 9 and 170 and on column 9 except a
    gap at rows 80..99, left unknown, with unknown space beyond it; the room's right side
    (cols 70+) is unexplored. Frontiers: col 10 rows 79..100 (22 cells) and col 69 rows
    10..169 (160 cells)."""
    occ = np.full((180, 140), UNKNOWN, np.int8)
    occ[9, 9:70] = OCCUPIED
    occ[170, 9:70] = OCCUPIED
    occ[9:171, 9] = OCCUPIED
    occ[80:100, 9] = UNKNOWN
    occ[10:170, 10:70] = FREE
    return occ
