"""The recorder's parameters, and the sensor mounts its views draw from an episode's
configuration."""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

from services.recorder.foxglove import FoxgloveParams
from services.recorder.live import LiveParams
from services.recorder.mcap_log import McapParams
from services.recorder.metrics import MetricsParams
from shared.params import Params, param
from sim_bridge.sensors import CameraParams, LidarParams, SensorParams

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Profile:
    """What a ``recorder.profile`` keeps beyond every per-tick bus message and the views."""

    raw_camera: bool  # sim/rgbd as received (95 % of a full log)
    camera_views: bool  # /camera/image/compressed, /camera/depth, /camera/calibration


PROFILES = {"full": Profile(raw_camera=True, camera_views=True),
            "default": Profile(raw_camera=False, camera_views=True),
            "light": Profile(raw_camera=False, camera_views=False)}
CAMERA_TOPIC = "sim/rgbd"


@dataclass(frozen=True)
class RecorderParams(Params):
    """The recorder service: metrics, the episode log and its Foxglove views."""

    metrics: MetricsParams = param(MetricsParams(), "how an episode is scored")
    profile: str = param(
        "default", "what the log keeps: full (every bus message raw, camera frames included: "
        "1.4 MB per sim second), default (every bus message raw but the camera's, which the "
        "views show as JPEG and a depth image), light (default without the camera views)",
        source="doorway-explorer", choices=PROFILES)
    mcap: McapParams = param(McapParams(), "the episode log")
    foxglove: FoxgloveParams = param(FoxgloveParams(), "Foxglove views written into the log")
    live: LiveParams = param(LiveParams(), "the Foxglove views served live over WebSocket")
    ground_truth_timeout_s: float = param(
        10.0, "wall time reset waits for the sim's ground truth", source="doorway-explorer")
    finish_wait_s: float = param(
        10.0, "wall time finish waits at most for the final tick's messages (a finish asking "
        "for longer waits this long: the recorder answers no query meanwhile)", source="doorway-explorer")
    status_timeout_s: float = param(
        2.0, "wall time finish waits for each service's status (runtime.json)",
        source="doorway-explorer")
    max_pending_per_topic: int = param(
        4096, "messages of one key the recorder holds unlogged; beyond, the oldest is dropped and "
        "counted (status raw_queue.dropped, and the episode then misses ticks)",
        source="doorway-explorer (docs/architecture.md Zenoh topology)")
    slice_s: float = param(
        0.05, "wall time of message processing between two looks at the query queue",
        source="doorway-explorer")
    niceness: int = param(
        10, "CPU niceness of the recorder process's loop, which logs, scores and draws the "
        "views (raised at start, never lowered; its Zenoh threads keep theirs): it is off the "
        "lockstep's path, so on a busy host the stages the sim waits for go first",
        source="doorway-explorer", ge=-20, le=19)

    @property
    def log_params(self) -> McapParams:
        """``mcap`` with the topics ``profile`` leaves out added to ``exclude_topics``."""
        dropped = () if PROFILES[self.profile].raw_camera else (CAMERA_TOPIC,)
        keep = tuple(self.mcap.exclude_topics)
        return dataclasses.replace(self.mcap, exclude_topics=keep + tuple(
            t for t in dropped if t not in keep))


def sensors_from_config(tree: object) -> tuple[SensorParams, str]:
    """The sim's sensor mounts from an episode's configuration ``tree`` (its ``sim.sensors``;
    the recorder does not load the sim's section, whose module needs SAPIEN), and where they
    came from: the defaults where the tree has none or holds what the params refuse."""
    node = tree.get("sim", {}).get("sensors") if isinstance(tree, dict) and isinstance(
        tree.get("sim"), dict) else None
    if not isinstance(node, dict):
        return SensorParams(), "defaults"
    try:
        cam, lidar = node.get("camera", {}), node.get("lidar", {})
        return SensorParams(camera=dataclasses.replace(CameraParams(), **cam),
                            lidar=dataclasses.replace(LidarParams(), **lidar)), "config"
    except (TypeError, ValueError) as exc:
        log.warning("recorder: sim.sensors of the episode's config refused (%s): /tf_static "
                    "from the defaults", exc)
        return SensorParams(), f"defaults ({str(exc)[:120]})"
