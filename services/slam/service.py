"""The SLAM service: sim/frame in, slam/pose out, once per tick, while ``run.pose_source`` is
``slam`` (docs/architecture.md "Localization (SLAM)").

Each tick's scan and wheel odometry go into :class:`services.slam.slam.Slam`, a new one at
every reset; on a tick between the lidar's scans the odometry carries the last estimate
(:meth:`~services.slam.slam.Slam.predict`). ``slam/pose`` of tick k, stamped k, is what
mapping, perception, the scheduler and the navigator take as the robot's pose of tick k. Under ``odometry`` the service joins nothing
(no subscription to the frames), so it costs the loop nothing.

A scan the core cannot take (another beam count or geometry than the episode's first, a range
limit it refuses) is counted as ``bad_scan`` and the tick still gets its pose: the last
``map -> odom`` correction over the tick's odometry, so no stage waits for a pose that never
comes.

A restarted service rejoining its episode starts a fresh map (the keyframes and loop closures
of the killed one are lost) over the odometry carried by the last ``map -> odom`` correction
the recorder holds, so the pose the stages see goes on where it was; ``status`` says so
(``started``).
"""

from __future__ import annotations

import logging
import time

import numpy as np

from services.slam.slam import Slam, SlamParams
from shared.messages import SimFrame, SlamPose
from shared.pose_source import FRAME, SLAM, SLAM_POSE
from shared.schema import Rejected
from shared.se2 import compose
from shared.service import LoopTimer, Service, main

log = logging.getLogger(__name__)


class SlamService(Service):
    NAME = "slam"
    params: SlamParams

    def setup(self) -> None:
        self.update_timer = LoopTimer()
        self._new_episode()
        self.join(self._inputs(self.pose_source), self.on_tick)

    @staticmethod
    def _inputs(source: str) -> dict[str, int]:
        return {FRAME: 0} if source == SLAM else {}

    def _new_episode(self) -> None:
        self.slam: Slam | None = None  # built on the episode's first frame, from its scan geometry
        self.geometry: tuple | None = None
        # The map frame of this Slam in the episode's map frame: identity, or after a restart
        # the last correction, so the estimate goes on where the killed process left it.
        self.offset = np.zeros(3)
        self.map_to_odom = np.zeros(3)
        self.keyframes = 0
        # Keyframes are numbered over the episode: a restarted SLAM's go on from the count
        # the recorder holds (slam/pose's keyframe_base), its own from 0 in its Slam.
        self.key_base = 0
        self.key_index = -1
        self.key_pose = np.zeros(3)
        self.dead_reckoned = 0
        self.last_score = 0.0
        self.started = "at the episode's start"

    def on_reconfigure(self, changed: list[str]) -> None:
        """Nothing to rebuild: every reset starts a new Slam with ``self.params``."""

    def on_reset(self, request: dict) -> dict:
        self.set_join_topics(self._inputs(self.pose_source))
        self._new_episode()
        if self.rejoin_tick is not None and self.pose_source == SLAM:
            self.started = self._resume(self.rejoin_tick)
            log.warning("slam: %s", self.started)
        return {"pose_source": self.pose_source, "started": self.started}

    def _resume(self, tick: int) -> str:
        """The correction the restarted estimate starts from (module docstring)."""
        try:
            last = self.fetch_recorded(SLAM_POSE, SlamPose, self.run_params.rejoin_fetch_timeout_s)
        except ValueError as exc:
            return f"restarted at tick {tick} with a fresh map on the bare odometry ({exc})"
        self.offset = self.map_to_odom = np.asarray(last.map_to_odom_xyyaw, dtype=np.float64)
        self.keyframes = self.key_base = int(last.keyframes)
        return (f"restarted at tick {tick} with a fresh map, on the odometry corrected as at tick "
                f"{last.header.tick} (keyframes and loop closures before it are lost)")

    def on_tick(self, tick: int, msgs: dict) -> None:
        frame: SimFrame = msgs[FRAME]
        odom = np.asarray(frame.odom_xyyaw, dtype=np.float64)
        score, key, closed = 0.0, False, False
        poses = np.zeros((0, 3))
        est = None
        try:
            if len(frame.scan_m):
                slam = self._slam_for(frame)
                t0 = time.perf_counter()
                est = slam.update(frame.scan_m, compose(self.offset, odom))
                self.update_timer.add((time.perf_counter() - t0) * 1e3)
                self.last_score = est.score
            elif self.slam is not None:  # a tick between the lidar's scans: the odometry carries it
                est = self.slam.predict(compose(self.offset, odom))
        except ValueError as exc:
            self._reject(FRAME, Rejected("bad_scan", str(exc)))
            self.dead_reckoned += 1
        if est is None:  # a bad scan, or no scan yet this episode: the correction so far
            pose = compose(self.map_to_odom, odom)
        else:
            pose, score, key, closed = est.pose_xyyaw, est.score, est.keyframe, est.loop_closed
            self.map_to_odom = compose(est.map_to_odom_xyyaw, self.offset)
            self.keyframes += int(key)
            self.key_index, self.key_pose = self.key_base + est.anchor_index, est.anchor_xyyaw
            if key:
                # The graph may have moved the other keyframes (a loop closed), which the map
                # follows (slam/pose docstring).
                poses = self.slam.keyframe_poses()
        self.publish(SLAM_POSE, SlamPose(
            header=self.header(tick, frame.header.sim_time_s), pose_xyyaw=pose,
            map_to_odom_xyyaw=self.map_to_odom, keyframe_pose_xyyaw=self.key_pose,
            keyframe_poses_xyyaw=poses.reshape(-1, 3), score=float(score),
            keyframes=self.keyframes, closures=self.slam.closures if self.slam is not None else 0,
            loop_closed=bool(closed), keyframe_index=self.key_index, keyframe_base=self.key_base))

    def _slam_for(self, frame: SimFrame) -> Slam:
        """The episode's Slam, built on its first frame; ValueError for a frame whose scan
        geometry is not the one it was built for."""
        n = len(frame.scan_m)
        geometry = (n, frame.scan_angle_min_rad, frame.scan_angle_increment_rad,
                    frame.scan_range_min_m, frame.scan_range_max_m)
        if self.slam is None:
            angles = frame.scan_angle_min_rad + frame.scan_angle_increment_rad * np.arange(n)
            self.slam = Slam(angles, frame.scan_range_min_m, frame.scan_range_max_m, self.params)
            self.geometry = geometry
        elif geometry != self.geometry:
            raise ValueError(f"scan geometry (beams, angle min, increment, range min, max) "
                             f"{geometry} is not the episode's {self.geometry}")
        return self.slam

    def status_extra(self) -> dict:
        return {"pose_source": self.pose_source, "started": self.started,
                "estimating": self.slam is not None, "keyframes": self.keyframes,
                "closures": self.slam.closures if self.slam is not None else 0,
                "dead_reckoned": self.dead_reckoned, "score_last": round(self.last_score, 4),
                "map_to_odom_xyyaw": self.map_to_odom, "update": self.update_timer.to_dict()}


if __name__ == "__main__":
    raise SystemExit(main(SlamService))
