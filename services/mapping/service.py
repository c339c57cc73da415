"""The mapping service: sim/frame + perception/observations in, map/occupancy + map/semantic out.

Every tick: the scan updates the log-odds grid (from the odometry pose, as a real robot would
have it). On camera ticks the verified observations run one semantic cycle (eq. 15, then the
decay of eq. 16, then the conflict reset against the occupancy prior): a "cycle" of the paper
is a processed camera frame, as for the anchors. Queryable ``map`` returns the latest
``map/occupancy`` message (for ``doorway map export``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.mapping.occupancy import OccupancyGrid, OccupancyParams
from services.mapping.quantise import SEMANTIC_LEVELS, quantise_semantic
from services.mapping.semantic import SemanticLayer, SemanticParams
from shared.grid import GridSpec
from shared.messages import MapOccupancy, MapSemantic, Observations, SimFrame
from shared.params import param
from shared.schema import encode
from shared.service import Service, main


@dataclass(frozen=True)
class MappingParams:
    """The mapping service: occupancy and semantic-support layers."""

    occupancy: OccupancyParams = param(OccupancyParams(), "log-odds occupancy grid")
    semantic: SemanticParams = param(SemanticParams(), "semantic-support layer (eq. 15-16)")
    semantic_enabled: bool = param(True, "maintain the semantic layer (off: the strict ablation)")


class MappingService(Service):
    NAME = "mapping"
    params: MappingParams

    def setup(self) -> None:
        self.grid: OccupancyGrid | None = None
        self.semantic: SemanticLayer | None = None
        self.last_occupancy: MapOccupancy | None = None
        self.cycles = 0
        self.updates_last = 0
        self.join({"sim/frame": 0, "perception/observations": 0}, self.on_tick,
                  optional=("perception/observations",))
        self.queryable("map", self.on_map)

    def on_reset(self, request: dict) -> dict:
        bounds = request.get("bounds_m")
        if not (isinstance(bounds, list) and len(bounds) == 4):
            raise ValueError("mapping reset needs bounds_m [xmin, ymin, xmax, ymax]")
        spec = self.params.occupancy.grid_for(tuple(float(b) for b in bounds))
        self.grid = OccupancyGrid(spec, self.params.occupancy)
        self.semantic = SemanticLayer(spec, self.params.semantic)
        self.last_occupancy = None
        self.cycles = self.updates_last = 0
        return {"grid": spec.to_dict()}

    @property
    def spec(self) -> GridSpec:
        assert self.grid is not None
        return self.grid.spec

    def on_tick(self, tick: int, msgs: dict) -> None:
        if self.grid is None or self.semantic is None:
            raise ValueError("mapping got data before a reset gave it the map extent")
        frame: SimFrame = msgs["sim/frame"]
        obs: Observations | None = msgs.get("perception/observations")
        self.grid.update(frame.odom_xyyaw, frame.scan_m, frame.scan_angle_min_rad,
                         frame.scan_angle_increment_rad, frame.scan_range_min_m, frame.scan_range_max_m)
        prob = self.grid.probability()
        self.updates_last = 0
        if obs is not None and obs.camera_tick and self.params.semantic_enabled:
            result = self.semantic.step(np.asarray(obs.points_xy), prob)
            self.updates_last = result.updates
            self.cycles += 1
        active = self.semantic.active_cells()
        spec = self.spec
        hdr = self.header(tick, frame.header.sim_time_s)
        occ = MapOccupancy(header=hdr, origin_xy_m=spec.origin_xy_m, resolution_m=spec.resolution_m,
                           grid=self.grid.to_ros())
        self.last_occupancy = occ
        self.publish("map/occupancy", occ)
        self.publish("map/semantic", MapSemantic(
            header=self.header(tick, frame.header.sim_time_s), origin_xy_m=spec.origin_xy_m,
            resolution_m=spec.resolution_m, scale=1.0 / SEMANTIC_LEVELS, active_cells=active,
            updates=self.updates_last,
            grid=quantise_semantic(self.semantic.support, self.params.semantic.active_threshold)))

    def on_map(self, request: dict) -> bytes:
        if self.last_occupancy is None:
            raise ValueError("no map yet: the mapping service has not processed a tick")
        return encode(self.last_occupancy)

    def status_extra(self) -> dict:
        if self.grid is None or self.semantic is None:
            return {"grid": None}
        return {
            "grid": self.spec.to_dict(),
            "known_area_m2": round(self.grid.known_area_m2(), 3),
            "semantic_cycles": self.cycles,
            "semantic_updates_total": self.semantic.updates_total,
            "semantic_updates_last": self.updates_last,
            "active_cells": self.semantic.active_cells(),
            "max_active_cells": self.semantic.max_active_cells,
            "activation_ratio": self.semantic.activation_ratio(),
        }


if __name__ == "__main__":
    raise SystemExit(main(MappingService))
