"""A synthetic episode for the recorder's tests: a fake sim's ground truth and the bus
messages of ten ticks, whose metrics are hand-computed in test_recorder_service.py."""

from __future__ import annotations

import numpy as np

from shared import codec
from shared.grid import GridSpec
from shared.messages import (
    AnchorsState,
    CmdVel,
    Header,
    MapOccupancy,
    MapSemantic,
    NavStatus,
    Observations,
    SchedulerFrontiers,
    SchedulerGoal,
    SimEpisode,
    SimFrame,
    SimRgbd,
)
from shared.service import Service
from sim_bridge.sensors import intrinsics

SPEC = GridSpec((0.0, 0.0), 0.1, (10, 10))
DOORS = np.array([[0.5, 0.5], [2.0, 2.0]])
TICKS = 10
BEAMS = 16


class FakeSim(Service):
    """Answers ``ground_truth`` like the sim bridge: 36 reachable cells, two doorways."""

    NAME = "sim"

    def setup(self) -> None:
        self.queryable("ground_truth", lambda req: codec.pack(ground_truth(self.episode)))

    def status_extra(self) -> dict:
        return {"real_time_factor": 2.5}


def ground_truth(episode: str) -> dict:
    """The sim's ``ground_truth`` reply, unpacked: 36 reachable cells, two doorways."""
    reach = np.zeros(SPEC.shape, np.uint8)
    reach[2:8, 2:8] = 1
    return {"episode": episode, "spec": SPEC.to_dict(), "reachable": reach,
            "occupied": np.zeros(SPEC.shape, np.uint8), "doorway_centres_xy": DOORS,
            "doorway_widths_m": np.ones(2), "doorway_directions_rad": np.zeros(2),
            "doorway_styles": ["open", "open"]}


def occupancy(k: int) -> np.ndarray:
    """The map of tick ``k``: at tick 9 the free columns 0..4 hold 3 reachable columns."""
    occ = np.full(SPEC.shape, -1, np.int8)
    occ[:, : 2 + k // 3] = 0
    return occ


def scan(k: int) -> np.ndarray:
    """16 beams from 0.5 m up by 0.1 m plus 0.01 m a tick; beam 3 without a return."""
    r = (0.5 + 0.1 * np.arange(BEAMS) + 0.01 * k).astype(np.float32)
    r[3] = np.inf
    return r


def pose(k: int) -> np.ndarray:
    return np.array([0.1 * k, 0.05 * k * k, 0.0])


def tick_messages(k: int, episode: str = "ep1") -> list[tuple[str, object]]:
    def h(frame_id: str = "map") -> Header:
        return Header(tick=k, sim_time_s=0.1 * k, episode=episode, frame_id=frame_id)

    cam = k % 2 == 0
    sem = np.zeros(SPEC.shape, np.uint8)
    sem.flat[:k] = 3
    pts = np.array([[0.55, 0.5]]) if cam else np.zeros((0, 2))
    anchors = np.array([[0.5, 0.6], [5.0, 5.0]]) if k >= 4 else np.zeros((0, 2))
    out: list[tuple[str, object]] = [
        ("sim/frame", SimFrame(header=h(), pose_xyyaw=pose(k), odom_xyyaw=pose(k),
                               velocity_vw=np.zeros(2), scan_m=scan(k),
                               scan_angle_min_rad=-np.pi,
                               scan_angle_increment_rad=2 * np.pi / BEAMS,
                               scan_range_min_m=0.12, scan_range_max_m=3.5, collisions=k // 5,
                               degraded=k == 7, camera_tick=cam)),
    ]
    if cam:
        depth = np.full((24, 32), 1.5, np.float32)
        depth[:, :4] = 0.0  # invalid
        out.append(("sim/rgbd", SimRgbd(header=h("camera"), rgb=np.full((24, 32, 3), 90, np.uint8),
                                        depth_m=depth, K=intrinsics(32, 24, 1.047),
                                        T_world_cam=np.eye(4))))
    n = len(pts)
    out += [
        ("perception/observations", Observations(
            header=h(), points_xy=pts, s_det=np.ones(n, np.float32), s_geo=np.ones(n, np.float32),
            r_depth=np.ones(n, np.float32), r_plane=np.ones(n, np.float32),
            rejected_boxes_xyxy=np.zeros((0, 4), np.float32), rejected_reasons=[],
            camera_tick=cam)),
        ("anchors/state", AnchorsState(
            header=h(), ids=np.arange(len(anchors), dtype=np.int64), labels=["door"] * len(anchors),
            p_xy=anchors, q=np.full(len(anchors), 0.7), visible=np.ones(len(anchors), bool),
            misses=np.zeros(len(anchors), np.int32), active=np.ones(len(anchors), bool))),
        ("map/occupancy", MapOccupancy(header=h(), origin_xy_m=SPEC.origin_xy_m,
                                       resolution_m=SPEC.resolution_m, grid=occupancy(k))),
        ("map/semantic", MapSemantic(header=h(), origin_xy_m=SPEC.origin_xy_m,
                                     resolution_m=SPEC.resolution_m, scale=1 / 255, active_cells=k,
                                     updates=2 if cam else 0, grid=sem)),
        ("scheduler/goal", SchedulerGoal(
            header=h(), state="goal", goal_id=1 + k // 4, point_xy=(1.0, 2.0), frontier_id=0,
            info=1.0, cost=1.0, anchor=0.0, utility=1.0, reference_utility=1.0, reason="",
            strategy="proposed")),
        ("scheduler/frontiers", SchedulerFrontiers(
            header=h(), ids=np.arange(2, dtype=np.int64), centroids_xy=np.array([[1.0, 2.0], [3.0, 1.0]]),
            goals_xy=np.array([[1.0, 2.0], [3.0, 1.0]]), size_m=np.ones(2), info=np.ones(2),
            cost=np.ones(2), anchor=np.zeros(2), utility=np.ones(2))),
        ("nav/status", NavStatus(header=h(), goal_id=1 + k // 4, state="active", reason="",
                                 path_xy=np.array([[0.0, 0.0], [1.0, 2.0]]),
                                 succeeded_total=k // 4, aborted_total=int(k >= 8))),
        ("nav/cmd_vel", CmdVel(header=h("base_link"), v_mps=0.2, w_rps=-0.1 * k, goal_id=1 + k // 4)),
    ]
    return out


def announcement(state: str = "ended", episode: str = "ep1") -> SimEpisode:
    tick = TICKS - 1 if state == "ended" else 0
    return SimEpisode(
        header=Header(tick=tick, sim_time_s=0.1 * tick, episode=episode),
        state=state, layout_name="test", family="test", seed=3, start_index=0, window_s=1.0,
        tick_s=0.1, bounds_m=(0.0, 0.0, 1.0, 1.0),
        end_reason="window" if state == "ended" else "",
    )


def start_recording(loopback, out_dir, params) -> object:
    """A :class:`FakeSim` and a recorder (``params``) writing into ``out_dir``, both reset into
    episode ``ep1``; returns the test's client session."""
    from services.recorder.service import RecorderService
    from shared.run_params import RunParams

    loopback.add(FakeSim(None, loopback.bus))
    loopback.add(RecorderService(params, loopback.bus, run=RunParams(out_root=str(out_dir))))
    client = loopback.connect()
    loopback.query("doorway/tb3/sim/reset", {"episode": "ep1"})
    loopback.query("doorway/tb3/recorder/reset", {"episode": "ep1", "out_dir": str(out_dir)})
    return client


def send_ticks(client, ticks: int = TICKS) -> None:
    """Every bus message of ticks ``0 .. ticks - 1`` (:func:`tick_messages`)."""
    from shared.schema import encode

    for k in range(ticks):
        for topic, msg in tick_messages(k):
            client.put(f"doorway/tb3/{topic}", encode(msg))
