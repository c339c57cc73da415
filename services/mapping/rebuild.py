"""A restarted mapping's layers rebuilt from the recorder's log (docs/architecture.md
"Restarts"): every scan and observation of the episode the recorder logged
(``recorder/replay``), integrated tick by tick as they were the first time, so that the map
goes on as if the mapping had not stopped (its depth layer starts empty: camera images are not
replayed), up to the tick before the one it rejoins at, which it then handles as any tick
(:meth:`shared.service.Service._catch_up`). Apart from the bus: the service hands in what the
recorder logged."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from services.mapping.occupancy import OccupancyGrid, integrate_scan
from services.mapping.semantic_output import SemanticOutput

FRAME, OBSERVATIONS = "sim/frame", "perception/observations"
REPLAYED = [FRAME, OBSERVATIONS]  # the topics a rebuild asks the recorder for


@dataclass(frozen=True)
class Rebuilt:
    """What went in: ``scans``, the logged frames before the rejoin tick; ``observations``,
    the logged ticks' observations; ``last_tick``, the newest scan's tick (None: none)."""

    scans: int
    observations: int
    last_tick: int | None


def rebuild(logged: list[tuple[str, Any]], rejoin_tick: int, horizon_ticks: int,
            grid: OccupancyGrid, semantic: SemanticOutput) -> Rebuilt:
    """``logged`` ``[(topic, message)]`` of :data:`REPLAYED`, in the order logged, into the
    freshly reset layers; a camera tick of the last ``horizon_ticks`` before ``rejoin_tick``
    whose observations were not logged keeps its occupancy for them."""
    obs = {m.header.tick: m for t, m in logged if t == OBSERVATIONS}
    frames = [m for t, m in logged if t == FRAME and m.header.tick < rejoin_tick]
    keep_from = rejoin_tick - horizon_ticks  # observations still to come are this recent
    for frame in frames:
        integrate_scan(grid, frame)
        tick = frame.header.tick
        o = obs.get(tick)
        if o is not None:
            semantic.cycle(o.camera_tick, o.points_xy, grid.probability() if o.camera_tick else None)
            semantic.pairing.last_tick = tick
        elif tick >= keep_from:
            semantic.scanned(tick, frame.camera_tick, grid)  # its observations may come live
    return Rebuilt(len(frames), len(obs), frames[-1].header.tick if frames else None)
