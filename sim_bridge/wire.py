"""What the sim puts on the bus of the simulator's state: a tick's frame (and image, on camera
ticks) and the episode's ground truth (``sim/ground_truth``, for the recorder's metrics)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from shared import codec
from shared.messages import SimFrame, SimRgbd
from shared.schema import Header, Message
from sim_bridge.sensors import LidarParams
from sim_bridge.simulator import CameraFrame, EpisodeGroundTruth, Frame


def frame_messages(f: Frame, header: Callable[..., Header], lidar: LidarParams,
                   degraded: bool) -> list[tuple[str, Message]]:
    """``[(topic, message)]`` of frame ``f`` in the order they go out: the frame, then its
    image on a camera tick where the image is made (:func:`rgbd_message`; a frame whose image
    is still being rendered announces it, ``camera_tick``, and it follows);
    ``header(tick, sim_time_s, frame_id="map")`` stamps them."""
    out: list[tuple[str, Message]] = [("sim/frame", SimFrame(
        header=header(f.tick, f.sim_time_s), pose_xyyaw=f.pose_xyyaw, odom_xyyaw=f.odom_xyyaw,
        velocity_vw=f.velocity, scan_m=f.scan, scan_angle_min_rad=lidar.angle_min_rad,
        scan_angle_increment_rad=lidar.angle_increment_rad, scan_range_min_m=lidar.range_min_m,
        scan_range_max_m=lidar.range_max_m, collided=f.collided, collisions=f.collisions,
        degraded=degraded, camera_tick=f.camera_tick))]
    if f.camera is not None:
        out.append(rgbd_message(f.tick, f.sim_time_s, f.camera, header))
    return out


def rgbd_message(tick: int, sim_time_s: float, c: CameraFrame,
                 header: Callable[..., Header]) -> tuple[str, Message]:
    """``("sim/rgbd", message)`` of tick ``tick``'s image ``c``."""
    return ("sim/rgbd", SimRgbd(header=header(tick, sim_time_s, "camera"), rgb=c.rgb,
                                depth_m=c.depth_m, K=c.K, T_world_cam=c.T_world_cam))


def ground_truth_payload(episode: str, gt: EpisodeGroundTruth) -> bytes:
    """msgpack of the ground truth, as :meth:`services.recorder.metrics.GroundTruth.from_payload`
    reads it."""
    return codec.pack({
        "episode": episode, "spec": gt.spec.to_dict(),
        "reachable": gt.reachable.astype(np.uint8), "occupied": gt.occupied.astype(np.uint8),
        "doorway_centres_xy": gt.doorway_centres_xy, "doorway_widths_m": gt.doorway_widths_m,
        "doorway_directions_rad": gt.doorway_directions_rad, "doorway_styles": list(gt.doorway_styles),
    })
