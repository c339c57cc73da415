"""Every message on the bus, one dataclass per topic (schema name = topic, ``@version``).

Units are in the field names; arrays state dtype and shape. All fields are keyword-only. Shapes with ``None`` vary per
message (N candidates, K anchors, rows x cols of a grid). Structure-of-arrays everywhere: a
candidate list is several arrays of equal length, not a list of maps.
"""

from __future__ import annotations

import numpy as np

from shared.schema import Header, Message, array, message

__all__ = [
    "Header", "SimFrame", "SimRgbd", "SimEpisode", "CmdVel", "NavStatus", "Detections",
    "Observations", "AnchorsState", "MapOccupancy", "MapSemantic", "SchedulerGoal",
    "SchedulerFrontiers", "SlamPose", "Ping", "Pong",
]

F32 = "float32"
F64 = "float64"


@message("sim/frame", 1)
class SimFrame(Message):
    """Odometry, true pose and lidar for one tick (published every tick). ``scan_m`` is empty
    on a tick the lidar takes no scan on (it turns slower than the ticks: ``sim.sensors.lidar``)."""

    pose_xyyaw: np.ndarray = array(F64, (3,))
    odom_xyyaw: np.ndarray = array(F64, (3,))
    velocity_vw: np.ndarray = array(F64, (2,))
    scan_m: np.ndarray = array(F32, (None,), finite=False)  # beyond range is +inf, as ROS LaserScan
    scan_angle_min_rad: float = 0.0
    scan_angle_increment_rad: float = 0.0
    scan_range_min_m: float = 0.0
    scan_range_max_m: float = 0.0
    collided: bool = False
    collisions: int = 0
    degraded: bool = False
    camera_tick: bool = False


@message("sim/rgbd", 1, max_bytes=32 * 1024 * 1024)
class SimRgbd(Message):
    """One RGB-D camera frame; ``T_world_cam`` maps OpenCV camera axes to the world."""

    rgb: np.ndarray = array("uint8", (None, None, 3))
    depth_m: np.ndarray = array(F32, (None, None))
    K: np.ndarray = array(F64, (3, 3))
    T_world_cam: np.ndarray = array(F64, (4, 4))


@message("sim/episode", 1)
class SimEpisode(Message):
    """Announces an episode (its id is the header's): layout, seed, extent for every grid."""

    state: str  # "ready" (announced at reset) | "resumed" (a restarted sim goes on) | "ended"
    layout_name: str
    family: str
    seed: int
    start_index: int
    window_s: float
    tick_s: float
    bounds_m: tuple[float, float, float, float]
    lockstep: bool = True
    end_reason: str = ""  # "window" | "done" | "stopped" once ended


@message("nav/cmd_vel", 1)
class CmdVel(Message):
    """The velocity command for the tick in the header."""

    v_mps: float
    w_rps: float
    goal_id: int = -1


@message("nav/status", 1)
class NavStatus(Message):
    """NavigateToPose-like status of the current (or last) goal."""

    goal_id: int
    state: str  # idle | accepted | active | succeeded | aborted | canceled
    reason: str
    path_xy: np.ndarray = array(F64, (None, 2))
    distance_remaining_m: float = -1.0  # along the path; -1 without a path
    recoveries: int = 0
    succeeded_total: int = 0
    aborted_total: int = 0
    canceled_total: int = 0


# Version 2: ``heuristic`` became ``screen_outcomes``, the name of what it holds.
@message("perception/detections", 2)
class Detections(Message):
    """Every detector candidate of a camera frame, with the outcome of its screening."""

    boxes_xyxy: np.ndarray = array(F32, (None, 4))
    scores: np.ndarray = array(F32, (None,))
    # Per candidate: "ok" when the image heuristics passed it, else the reason it was not
    # passed (a heuristic's, or low_confidence / over_capacity when it was never screened).
    screen_outcomes: list[str]
    camera_tick: bool = False


@message("perception/observations", 1)
class Observations(Message):
    """Verified doorway observations o_i and the rejected candidates with reasons."""

    points_xy: np.ndarray = array(F64, (None, 2))
    s_det: np.ndarray = array(F32, (None,))
    s_geo: np.ndarray = array(F32, (None,))
    r_depth: np.ndarray = array(F32, (None,))
    r_plane: np.ndarray = array(F32, (None,))
    rejected_boxes_xyxy: np.ndarray = array(F32, (None, 4))
    rejected_reasons: list[str]
    camera_tick: bool = False


@message("anchors/state", 1)
class AnchorsState(Message):
    """Every anchor after this tick's update cycle."""

    ids: np.ndarray = array("int64", (None,))
    labels: list[str]
    p_xy: np.ndarray = array(F64, (None, 2))
    q: np.ndarray = array(F64, (None,))
    visible: np.ndarray = array("bool", (None,))
    misses: np.ndarray = array("int32", (None,))
    active: np.ndarray = array("bool", (None,))


@message("map/occupancy", 1)
class MapOccupancy(Message):
    """ROS OccupancyGrid values: -1 unknown, 0..100; row = y, col = x."""

    origin_xy_m: tuple[float, float]
    resolution_m: float
    grid: np.ndarray = array("int8", (None, None))


@message("map/semantic", 1)
class MapSemantic(Message):
    """Semantic-support layer (eq. 15-16) quantised to uint8 by ``scale``."""

    origin_xy_m: tuple[float, float]
    resolution_m: float
    scale: float
    active_cells: int
    updates: int
    grid: np.ndarray = array("uint8", (None, None))


@message("scheduler/goal", 1)
class SchedulerGoal(Message):
    """The scheduler's current decision."""

    state: str  # "goal" | "idle" | "done"
    goal_id: int
    point_xy: tuple[float, float]
    frontier_id: int
    info: float
    cost: float
    anchor: float
    utility: float
    reference_utility: float
    reason: str
    strategy: str


@message("scheduler/frontiers", 1)
class SchedulerFrontiers(Message):
    """All candidate frontiers with their utility terms."""

    ids: np.ndarray = array("int64", (None,))
    centroids_xy: np.ndarray = array(F64, (None, 2))
    goals_xy: np.ndarray = array(F64, (None, 2))
    size_m: np.ndarray = array(F64, (None,))
    info: np.ndarray = array(F64, (None,))
    cost: np.ndarray = array(F64, (None,))
    anchor: np.ndarray = array(F64, (None,))
    utility: np.ndarray = array(F64, (None,))


@message("slam/pose", 2)
class SlamPose(Message):
    """The localization estimate of one tick (``services/slam``): the robot's pose in the map
    frame, the ``map -> odom`` correction (``pose = map_to_odom * odom`` as SE(2)), the
    scan match score in [0, 1] (0 on a tick without a scan: the odometry carried the last
    estimate), the keyframes and loop closures so far, and whether a loop
    closed on this tick.

    The estimate hangs from keyframe ``keyframe_index`` (numbered over the episode, across a
    restarted SLAM), now at ``keyframe_pose_xyyaw``. A tick that made a keyframe carries every
    keyframe's optimised pose from ``keyframe_base`` on, ``keyframe_poses_xyyaw`` ``(K, 3)``
    (empty on the other ticks): what a map drawn per keyframe follows
    (``services/mapping/submaps.py``)."""

    pose_xyyaw: np.ndarray = array(F64, (3,))
    map_to_odom_xyyaw: np.ndarray = array(F64, (3,))
    keyframe_pose_xyyaw: np.ndarray = array(F64, (3,), zeros=True)
    keyframe_poses_xyyaw: np.ndarray = array(F64, (None, 3), max_elements=3 * 100_000, zeros=True)
    score: float = 0.0
    keyframes: int = 0
    closures: int = 0
    loop_closed: bool = False
    keyframe_index: int = -1
    keyframe_base: int = 0


@message("demo/ping", 1)
class Ping(Message):
    """A counter and a payload, for loopback tests and bus benchmarks."""

    seq: int
    data: np.ndarray = array("uint8", (None,))


@message("demo/pong", 1)
class Pong(Message):
    """The echo service's answer to a :class:`Ping`."""

    seq: int
    data: np.ndarray = array("uint8", (None,))
