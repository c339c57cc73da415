"""The perception service: sim/rgbd in, perception/detections and perception/observations out.

Runs the learned detector, then the pure pipeline (heuristics, geometry gate, position),
with the camera where the robot's pose (``run.pose_source``: the odometry, or the SLAM
estimate of the tick, then joined) puts it.
Publishes on every tick (empty on ticks without a camera image), stamped with the input tick.
"""

from __future__ import annotations

import time
from collections import Counter

import numpy as np

from services.perception.pipeline import PerceptionParams, process_frame
from shared.messages import Detections, Observations, SimFrame
from shared.pose_source import camera_pose, needing_pose, pose_inputs
from shared.service import LoopTimer, Service, main

F32 = np.float32


def _needs(tick: int, msgs: dict) -> tuple[str, ...]:
    frame: SimFrame | None = msgs.get("sim/frame")
    return ("sim/frame", "sim/rgbd") if frame is None or frame.camera_tick else ("sim/frame",)


def _inputs(source: str) -> dict[str, int]:
    """The frame, the image and, under ``run.pose_source`` slam, the pose estimate."""
    return {"sim/frame": 0, "sim/rgbd": 0, **pose_inputs(source)}


class PerceptionService(Service):
    NAME = "perception"
    params: PerceptionParams

    def setup(self) -> None:
        import torch

        from services.perception.detector.model import Detector

        # One CPU thread per service process: the stack runs many processes on few cores.
        torch.set_num_threads(1)
        self.detector = Detector.load(self.params.detector_weights or None, thresholds=self.params.detector)
        self.detector.warm_up()
        self.frames = 0
        self.reasons: Counter[str] = Counter()
        self.verified_total = 0
        self.detector_timer = LoopTimer()
        self.pipeline_timer = LoopTimer()
        self.join(_inputs(self.pose_source), self.on_tick, requires=needing_pose(_needs))

    def on_reset(self, request: dict) -> dict:
        self.set_join_topics(_inputs(self.pose_source))
        self.frames = 0
        self.verified_total = 0
        self.reasons.clear()
        return {}

    def on_tick(self, tick: int, msgs: dict) -> None:
        frame: SimFrame = msgs["sim/frame"]
        rgbd = msgs.get("sim/rgbd")
        hdr = self.header(tick, frame.header.sim_time_s)
        if rgbd is None:
            self._publish_empty(hdr)
            return
        t0 = time.perf_counter()
        boxes, scores = self.detector.detect(rgbd.rgb, rgbd.depth_m)
        t1 = time.perf_counter()
        T_world_cam = camera_pose(self.pose_source, msgs, rgbd.T_world_cam)
        res = process_frame(boxes, scores, rgbd.depth_m, rgbd.K, T_world_cam, self.params)
        t2 = time.perf_counter()
        self.detector_timer.add((t1 - t0) * 1e3)
        self.pipeline_timer.add((t2 - t1) * 1e3)
        self.frames += 1
        self.reasons.update(c.reason for c in res.candidates)
        cands = res.candidates
        self.publish("perception/detections", Detections(
            header=hdr, camera_tick=True,
            boxes_xyxy=np.array([c.box for c in cands], F32).reshape(-1, 4),
            scores=np.array([c.score for c in cands], F32),
            screen_outcomes=[c.heuristic or c.reason for c in cands]))
        obs = res.observations
        self.verified_total += len(obs)
        rejected = [c for c in cands if not c.verified]
        self.publish("perception/observations", Observations(
            header=hdr, camera_tick=True,
            points_xy=np.asarray(obs.p_xy, np.float64).reshape(-1, 2),
            s_det=np.asarray(obs.s_det, F32), s_geo=np.asarray(obs.s_geo, F32),
            r_depth=np.asarray(obs.r_depth, F32), r_plane=np.asarray(obs.r_plane, F32),
            rejected_boxes_xyxy=np.array([c.box for c in rejected], F32).reshape(-1, 4),
            rejected_reasons=[c.reason for c in rejected]))

    def _publish_empty(self, hdr) -> None:
        none4 = np.zeros((0, 4), F32)
        none = np.zeros(0, F32)
        self.publish("perception/detections", Detections(
            header=hdr, boxes_xyxy=none4, scores=none, screen_outcomes=[], camera_tick=False))
        self.publish("perception/observations", Observations(
            header=hdr, points_xy=np.zeros((0, 2)), s_det=none, s_geo=none, r_depth=none,
            r_plane=none, rejected_boxes_xyxy=none4, rejected_reasons=[], camera_tick=False))

    def status_extra(self) -> dict:
        return {"frames": self.frames, "verified": self.verified_total,
                "candidates_by_reason": dict(self.reasons),
                "latency": {"detector": self.detector_timer.to_dict(),
                            "pipeline": self.pipeline_timer.to_dict()}}


if __name__ == "__main__":
    raise SystemExit(main(PerceptionService))
