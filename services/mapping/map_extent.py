"""The grid a mapping reset's ``bounds_m`` give, checked before the layers change: a refused
reset leaves the last episode's map as it was."""

from __future__ import annotations

import math

from services.mapping.occupancy import OccupancyParams
from shared.grid import GridSpec
from shared.messages import MapOccupancy
from shared.schema import array_spec


def grid_of(bounds, params: OccupancyParams) -> GridSpec:
    """The grid covering ``bounds`` ``[xmin, ymin, xmax, ymax]`` as a reset names them
    (``ValueError``, one line, for another form or a grid the bus cannot carry)."""
    if not (isinstance(bounds, list) and len(bounds) == 4
            and all(isinstance(b, (int, float)) and not isinstance(b, bool) and math.isfinite(b)
                    for b in bounds) and bounds[0] < bounds[2] and bounds[1] < bounds[3]):
        raise ValueError(f"mapping reset needs bounds_m [xmin, ymin, xmax, ymax] of finite "
                         f"numbers, min below max; got {str(bounds)[:80]}")
    spec = params.grid_for(tuple(float(b) for b in bounds))
    # A grid the bus cannot carry would be refused by every reader of map/occupancy.
    cap = array_spec(MapOccupancy, "grid").max_elements
    if spec.rows * spec.cols > cap:
        raise ValueError(f"mapping reset: bounds_m {bounds} need a {spec.rows} x {spec.cols} "
                         f"grid, above the {cap} cells map/occupancy may carry")
    return spec
