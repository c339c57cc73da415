"""The mapping service: sim/frame + sim/rgbd + perception/observations in, map/occupancy +
map/semantic out.

Every tick: the scan updates the lidar's log-odds grid (from the odometry pose, as a real robot
would have it). On camera ticks the depth image updates the depth-camera obstacle layer
(``depth_obstacles.py``: points 0.01-0.2 m above the floor, which the lidar's scan plane passes
over), and the verified observations run one semantic cycle (eq. 15, then the decay of eq. 16,
then the conflict reset against the lidar's occupancy prior): a "cycle" of the paper is a
processed camera frame, as for the anchors. ``map/occupancy`` is the lidar grid with every cell
the depth layer says is occupied set to 100 (:func:`depth_obstacles.combine`). Queryable ``map``
returns the latest ``map/occupancy`` message (for ``doorway map export``).

The two grids go out on their own schedules. ``map/occupancy`` of tick k needs only the frame
(and image) of tick k, so it goes out without waiting for perception, which the navigator and
the scheduler would otherwise wait for on every camera tick (docs/architecture.md "Time, ticks and determinism").
``map/semantic`` of tick k goes out when perception's observations of tick k come: the cycle
runs against the occupancy probability of tick k, kept from when that tick's scan went in, so
its content is what it would be had it waited (the scans of later ticks do not reach it). The
semantic grid changes only with a cycle, so its wire form is kept between cycles (and the
layers keep their own exports current where a frame changed them).

The join needs ``sim/rgbd`` only on the ticks ``sim/frame`` announces as camera ticks (as
perception's does), and only while the camera is live: from the episode's start (the sim
publishes a tick's image just after its frame) and again from any image on. So in lockstep every
camera frame is integrated on its own tick, bit for bit the same in every run. A camera tick
whose image never comes is handled without it after the sync timeout, and the service stops
waiting for images until the next one arrives: a stack without a camera, or with a dead one,
holds up the map (which the navigator waits for) on one camera tick, not on every one.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from services.mapping.depth_obstacles import (
    DepthObstacleLayer,
    DepthObstacleParams,
    camera_to_odom,
    combine_indices,
)
from services.mapping.occupancy import OccupancyGrid, OccupancyParams
from services.mapping.quantise import SEMANTIC_LEVELS, quantise_semantic
from services.mapping.semantic import SemanticLayer, SemanticParams
from services.mapping.semantic_pairing import EARLY, LATE, STALE, SemanticPairing
from shared.grid import GridSpec
from shared.messages import MapOccupancy, MapSemantic, Observations, SimFrame, SimRgbd
from shared.params import param
from shared.schema import array_spec, encode
from shared.service import LoopTimer, Service, main

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MappingParams:
    """The mapping service: occupancy and semantic-support layers."""

    occupancy: OccupancyParams = param(OccupancyParams(), "log-odds occupancy grid")
    semantic: SemanticParams = param(SemanticParams(), "semantic-support layer (eq. 15-16)")
    semantic_enabled: bool = param(True, "maintain the semantic layer (off: the strict ablation)")
    depth: DepthObstacleParams = param(
        DepthObstacleParams(), "depth-camera obstacle layer merged into map/occupancy "
        "(switch: depth.enabled)")
    rejoin_timeout_s: float = param(
        30.0, "wall time a restarted mapping waits for the recorder's log of the episode's "
        "scans and observations when it rejoins an episode", source="doorway-explorer (docs/architecture.md Processes)")


class MappingService(Service):
    NAME = "mapping"
    params: MappingParams

    def setup(self) -> None:
        self.grid: OccupancyGrid | None = None
        self.semantic: SemanticLayer | None = None
        self.last_occupancy: MapOccupancy | None = None
        self.depth: DepthObstacleLayer | None = None
        self.cycles = 0
        self.updates_last = 0
        self._semantic_wire: tuple[np.ndarray, int] | None = None  # (grid, active cells)
        self._reset_depth_counters()
        self.depth_timer = LoopTimer()
        self.pairing = SemanticPairing()
        if self.params.depth.enabled:
            self.join({"sim/frame": 0, "sim/rgbd": 0}, self.on_tick, requires=self._needs,
                      optional=("sim/rgbd",))
        else:
            self.join({"sim/frame": 0}, self.on_tick)
        self.subscribe("perception/observations", Observations, self.on_observations)
        self.queryable("map", self.on_map)

    def _reset_depth_counters(self) -> None:
        self.camera_live = True  # images are arriving (or the episode starts): camera ticks wait
        self.depth_frames_missed = 0
        self.depth_frames_rejected = 0

    def _on_joined_input(self, topic: str, msg) -> None:
        if topic == "sim/rgbd" and msg.header.episode == self.episode:
            self.camera_live = True  # an image came (even a late one): wait for them
        super()._on_joined_input(topic, msg)

    def _needs(self, tick: int, msgs: dict) -> tuple[str, ...]:
        """The inputs tick ``tick`` waits for: ``sim/rgbd`` only on camera ticks."""
        frame: SimFrame | None = msgs.get("sim/frame")
        if frame is None or (frame.camera_tick and self.camera_live):
            return ("sim/frame", "sim/rgbd")
        return ("sim/frame",)

    def on_reset(self, request: dict) -> dict:
        bounds = request.get("bounds_m")
        if not (isinstance(bounds, list) and len(bounds) == 4
                and all(isinstance(b, (int, float)) and not isinstance(b, bool) and math.isfinite(b)
                        for b in bounds) and bounds[0] < bounds[2] and bounds[1] < bounds[3]):
            raise ValueError(f"mapping reset needs bounds_m [xmin, ymin, xmax, ymax] of finite "
                             f"numbers, min below max; got {str(bounds)[:80]}")
        spec = self.params.occupancy.grid_for(tuple(float(b) for b in bounds))
        # A grid the bus cannot carry would be refused by every reader of map/occupancy.
        cap = array_spec(MapOccupancy, "grid").max_elements
        if spec.rows * spec.cols > cap:
            raise ValueError(f"mapping reset: bounds_m {bounds} need a {spec.rows} x {spec.cols} "
                             f"grid, above the {cap} cells map/occupancy may carry")
        self.grid = OccupancyGrid(spec, self.params.occupancy)
        self.semantic = SemanticLayer(spec, self.params.semantic)
        self.depth = DepthObstacleLayer(spec, self.params.depth) if self.params.depth.enabled else None
        self.last_occupancy = None
        self._semantic_wire = None
        self.pairing.reset()
        self.cycles = self.updates_last = 0
        self._reset_depth_counters()
        reply = {"grid": spec.to_dict()}
        if self.rejoin_tick is not None:
            reply["seeded"] = self._rebuild_from_recorder(self.rejoin_tick)
        return reply

    def _rebuild_from_recorder(self, rejoin_tick: int) -> dict:
        """A restarted mapping joining its episode rebuilds its occupancy and semantic layers
        by integrating every scan and observation of the episode the recorder logged
        (``recorder/replay``), tick by tick as it did the first time, so that the map goes
        on as if it had not stopped (its depth layer starts empty: camera images are not
        replayed), up to the tick before ``rejoin_tick``, which it then handles as any tick
        (:meth:`shared.service.Service._catch_up`). Without that log, from the last published
        map (:meth:`_seed_from_recorder`)."""
        try:
            logged = self.fetch_replay(["sim/frame", "perception/observations"],
                                       self.params.rejoin_timeout_s)
        except ValueError as exc:
            log.warning("mapping: no log to rebuild from (%s)", exc)
            return self._seed_from_recorder()
        obs = {m.header.tick: m for t, m in logged if t == "perception/observations"}
        frames = [m for t, m in logged if t == "sim/frame" and m.header.tick < rejoin_tick]
        keep_from = rejoin_tick - self.horizon.window  # observations still to come are this recent
        for frame in frames:
            self._integrate_scan(frame)
            tick = frame.header.tick
            o = obs.get(tick)
            if o is not None:
                self._cycle(o, self.grid.probability() if o.camera_tick else None)
                self.pairing.last_tick = tick
            elif frame.camera_tick and self.params.semantic_enabled and tick >= keep_from:
                self.pairing.keep(tick, self.grid.probability())  # its observations may come live
        if frames:
            self.last_tick = frames[-1].header.tick
        log.info("mapping: rejoined, rebuilt from %d scans and %d observations of the log (to tick %d)",
                 len(frames), len(obs), self.last_tick)
        return {"from_tick": self.last_tick, "scans": len(frames), "known_cells": self.grid.known_cells()}

    def _seed_from_recorder(self) -> dict:
        """A restarted mapping joining its episode starts from the map it last published, as
        the recorder holds it (``recorder/latest``), not from nothing: the coverage and the
        frontiers the others work from stay. Without it (no recorder, another grid), empty."""
        assert self.grid is not None
        try:
            occ = self.fetch_recorded("map/occupancy", MapOccupancy,
                                      self.run_params.rejoin_fetch_timeout_s)
            cells = self.grid.seed_from_ros(occ.grid)
        except ValueError as exc:  # no map recorded, or one of another grid
            log.warning("mapping: rejoining without a map (%s)", exc)
            return {"from_tick": None, "known_cells": 0}
        log.info("mapping: rejoined with the map of tick %d (%d known cells)", occ.header.tick, cells)
        return {"from_tick": occ.header.tick, "known_cells": cells}

    def _catch_up(self, tick: int) -> list[str]:
        """The joined inputs of ``tick`` (the base class), then its observations, which are
        not joined (the module doc): perception may have sent them while this was down."""
        fed = super()._catch_up(tick)
        try:
            obs = self.fetch_recorded("perception/observations", Observations,
                                      self.run_params.rejoin_fetch_timeout_s, tick=tick)
        except ValueError:
            return fed
        if obs.header.tick == tick and obs.header.robot == self.bus.robot:
            self.on_observations(obs)
            fed.append("perception/observations")
        return fed

    @property
    def spec(self) -> GridSpec:
        assert self.grid is not None
        return self.grid.spec

    def on_tick(self, tick: int, msgs: dict) -> None:
        if self.grid is None or self.semantic is None:
            raise ValueError("mapping got data before a reset gave it the map extent")
        frame: SimFrame = msgs["sim/frame"]
        if self.depth is not None:
            self._update_depth(frame, msgs.get("sim/rgbd"))
        self._integrate_scan(frame)
        if frame.camera_tick and self.params.semantic_enabled:
            self.pairing.keep(tick, self.grid.probability())
        spec = self.spec
        hdr = self.header(tick, frame.header.sim_time_s)
        grid = self.grid.to_ros()
        if self.depth is not None:
            grid = combine_indices(grid, self.depth.occupied_indices())
        occ = MapOccupancy(header=hdr, origin_xy_m=spec.origin_xy_m, resolution_m=spec.resolution_m,
                           grid=grid)
        self.last_occupancy = occ
        self.publish("map/occupancy", occ)
        early = self.pairing.occupancy_out(tick, self.horizon.window)
        if early is not None:
            self.on_observations(early)

    def on_observations(self, obs: Observations) -> None:
        """Tick k's observations: its semantic cycle, against the occupancy of tick k, and
        ``map/semantic`` of tick k; held until tick k's scan went in when they come first."""
        if self.grid is None or self.semantic is None:
            raise ValueError("mapping got data before a reset gave it the map extent")
        if obs.header.episode != self.episode:
            self.other_episode += 1
            return
        tick = obs.header.tick
        occ_tick = self.last_occupancy.header.tick if self.last_occupancy is not None else None
        verdict, prob = self.pairing.take(tick, obs, occ_tick,
                                          cycles=obs.camera_tick and self.params.semantic_enabled)
        if verdict in (STALE, EARLY):
            return
        if verdict == LATE:
            self.updates_last = 0
        else:
            self._cycle(obs, prob)
        spec = self.spec
        semantic, active = self._semantic_out()
        self.publish("map/semantic", MapSemantic(
            header=self.header(tick, obs.header.sim_time_s), origin_xy_m=spec.origin_xy_m,
            resolution_m=spec.resolution_m, scale=1.0 / SEMANTIC_LEVELS, active_cells=active,
            updates=self.updates_last, grid=semantic))

    def _semantic_out(self) -> tuple[np.ndarray, int]:
        """``map/semantic``'s grid (uint8 levels, read-only) and active-cell count: made by the
        last semantic cycle (only a cycle changes the layer, and half the ticks have none), or
        here for a layer no cycle has changed since its reset."""
        assert self.semantic is not None
        if self._semantic_wire is None:
            self._set_semantic_wire(self.semantic.active_cells())
        assert self._semantic_wire is not None
        return self._semantic_wire

    def _set_semantic_wire(self, active_cells: int) -> None:
        assert self.semantic is not None
        grid = quantise_semantic(self.semantic.support, self.params.semantic.active_threshold)
        grid.flags.writeable = False  # sent again on later ticks
        self._semantic_wire = (grid, active_cells)

    def _integrate_scan(self, frame: SimFrame) -> None:
        """One tick's scan into the occupancy grid."""
        assert self.grid is not None
        self.grid.update(frame.odom_xyyaw, frame.scan_m, frame.scan_angle_min_rad,
                         frame.scan_angle_increment_rad, frame.scan_range_min_m, frame.scan_range_max_m)

    def _cycle(self, obs: Observations, probability: np.ndarray | None) -> None:
        """A tick's verified observations (camera ticks) into the semantic layer against the
        occupancy ``probability`` of the same tick (eq. 15-16)."""
        assert self.semantic is not None
        self.updates_last = 0
        if obs.camera_tick and self.params.semantic_enabled:
            assert probability is not None
            result = self.semantic.step(np.asarray(obs.points_xy), probability)
            self._set_semantic_wire(result.active_cells)  # the layer's count after the cycle
            self.updates_last = result.updates
            self.cycles += 1

    def _update_depth(self, frame: SimFrame, rgbd: SimRgbd | None) -> None:
        assert self.depth is not None
        if rgbd is None:
            if frame.camera_tick:
                self.depth_frames_missed += 1
                self.camera_live = False
            return
        t0 = time.perf_counter()
        try:
            T = camera_to_odom(rgbd.T_world_cam, frame.pose_xyyaw, frame.odom_xyyaw)
            self.depth.update(rgbd.depth_m, rgbd.K, T)
        except ValueError as exc:
            self.depth_frames_rejected += 1
            if self.depth_frames_rejected <= 3:
                log.warning("mapping: depth frame of tick %d not used: %s", frame.header.tick, exc)
            return
        self.depth_timer.add((time.perf_counter() - t0) * 1e3)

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
            "semantic_late": self.pairing.late, "semantic_stale": self.pairing.stale,
            "active_cells": self.semantic.active_cells(),
            "max_active_cells": self.semantic.max_active_cells,
            "activation_ratio": self.semantic.activation_ratio(),
            "depth": self._depth_status(),
        }

    def _depth_status(self) -> dict:
        if self.depth is None:
            return {"enabled": False}
        return {"enabled": True, "frames": self.depth.frames, "occupied_cells": self.depth.occupied_cells(),
                "hit_cells_last": self.depth.hit_cells_last, "points_last": self.depth.points_last,
                "frames_missed": self.depth_frames_missed, "frames_rejected": self.depth_frames_rejected,
                "camera_live": self.camera_live, "latency": self.depth_timer.to_dict()}


if __name__ == "__main__":
    raise SystemExit(main(MappingService))
