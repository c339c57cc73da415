"""The simulator core: one robot in one SAPIEN scene, stepped one control tick at a time.

No Zenoh here: the sim-bridge service drives :class:`Simulator` through ``reset`` and ``step``
and publishes the :class:`Frame` each returns. Same layout, seed and command sequence give
byte-identical frames: every random draw comes from generators seeded by ``reset``, one per
noise source, so the draws of one source never shift another's.

Collisions: the motion of a tick is tested at points no further apart than
``collision_step_m`` along its arc; the robot stops at the last point before the footprint
would reach deeper into a solid, its velocity is zeroed and the tick counts as one collision
(``Frame.collisions`` counts blocked ticks, so pushing into a wall for three ticks counts three).
Motion that leaves a contact is free, so a robot placed touching a wall can still drive away.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from shared.grid import GridSpec
from shared.params import Params, param
from shared.pose import wrap_angle
from sim_bridge.device import render_device
from sim_bridge.layouts import ground_truth as gtm
from sim_bridge.layouts.model import Layout
from sim_bridge.robot import (
    OdometryParams,
    RobotParams,
    RobotState,
    integrate_pose,
    limit_velocity,
    step_odometry,
)
from sim_bridge.scene import CameraFrame, Scene, SceneParams
from sim_bridge.sensors import NO_SCAN, SensorParams, noisy_depth, unit_noise

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SimParams(Params):
    """Everything the simulator core is configured by."""

    tick_s: float = param(0.1, "sim time per control tick", source="docs/architecture.md Time, ticks and determinism",
                          finite=True, gt=0)
    sensors: SensorParams = param(SensorParams(), "camera and lidar")
    odometry: OdometryParams = param(OdometryParams(), "odometry model")
    scene: SceneParams = param(SceneParams(), "scene appearance")
    collision_step_m: float = param(0.005, "longest stretch of motion between two footprint tests",
                                    gt=0)
    render_device: str = param("auto", "SAPIEN render device: auto (GPU if any, else CPU), cuda or cpu")


@dataclass
class Frame:
    """What the robot senses after one tick.

    pose_xyyaw, odom_xyyaw ``(3,)`` float64 (x_m, y_m, yaw_rad; odometry starts at the start pose,
    in the world frame); velocity ``(2,)`` float64 (v_mps, w_rps); scan ``(beams,)`` float32
    metres (conventions in :mod:`sim_bridge.sensors`), ``(0,)`` on a tick without a scan;
    collided: this tick's motion was blocked; collisions: blocked ticks so far in the episode;
    camera: a noisy frame on camera ticks
    (None while ``camera_pending``: the image is still being rendered, :meth:`Simulator.finish_camera`).
    """

    tick: int
    sim_time_s: float
    pose_xyyaw: np.ndarray
    odom_xyyaw: np.ndarray
    velocity: np.ndarray
    scan: np.ndarray
    collided: bool
    collisions: int
    camera: CameraFrame | None
    camera_pending: bool = False

    @property
    def camera_tick(self) -> bool:
        """Whether this tick has an image (made or still being rendered)."""
        return self.camera is not None or self.camera_pending


@dataclass(frozen=True)
class EpisodeGroundTruth:
    """What metrics need about the current layout.

    occupied, reachable ``(rows, cols)`` bool on ``spec`` (reachable free area for the robot's
    footprint from the start pose of the episode); doorway arrays in ``layout.doorways`` order:
    centres ``(N, 2)`` float64 metres, widths ``(N,)`` metres, wall directions ``(N,)`` radians.
    """

    spec: GridSpec
    occupied: np.ndarray
    reachable: np.ndarray
    doorway_centres_xy: np.ndarray
    doorway_widths_m: np.ndarray
    doorway_directions_rad: np.ndarray
    doorway_styles: tuple[str, ...]


class Simulator:
    """Kinematic robot, PhysX lidar and SAPIEN camera over a layout; see the module docstring."""

    def __init__(self, params: SimParams | None = None, device=None, robot: RobotParams | None = None):
        """``robot``: the body and limits of config section ``robot`` (:mod:`shared.robot`)."""
        self.params = SimParams() if params is None else params
        self.robot = RobotParams() if robot is None else robot
        self._device = device
        self._scene: Scene | None = None
        self._scene_key: tuple[str, int] | None = None
        self._layout: Layout | None = None
        self._ground_truth: EpisodeGroundTruth | None = None
        self._ground_truth_key: tuple[str, int] | None = None
        self.frame: Frame | None = None

    # -- episode ----------------------------------------------------------------------------

    def reset(self, layout: Layout, start_index: int = 0, seed: int = 0) -> None:
        """Start an episode at ``layout.start_poses[start_index]``: tick 0, counters 0, noise
        generators reseeded; the tick-0 frame is in :attr:`frame`. The scene is rebuilt only
        when the layout or the seed (which sets the lighting) changed."""
        if not 0 <= start_index < len(layout.start_poses):
            raise ValueError(
                f"start_index {start_index} out of range: layout {layout.name!r} has "
                f"{len(layout.start_poses)} start poses"
            )
        self.frame = None  # a reset that fails leaves no episode to step
        key = (layout.to_json(), int(seed))
        if key != self._scene_key:
            self.close()
            if self._device is None:
                self._device = render_device(self.params.render_device)
            s = self.params.sensors
            self._scene = Scene(layout, s.camera, self._device, int(seed), lidar=s.lidar, params=self.params.scene)
            self._scene_key = key
        if (key[0], start_index) != self._ground_truth_key:
            self._ground_truth = None
            self._ground_truth_key = (key[0], start_index)
        self._layout = layout
        self._start_index = start_index
        x, y, yaw = (float(v) for v in layout.start_poses[start_index])
        clearance = float(self._scene.clearance_m(np.array([[x, y]]))[0])
        if clearance < 0.0:
            raise ValueError(f"start pose {start_index} ({x:.3f}, {y:.3f}) of {layout.name!r} lies inside a solid")
        if clearance < self.robot.footprint_radius_m:
            log.warning("start pose %d of %r touches a solid (clearance %.3f m)", start_index, layout.name, clearance)
        lidar_ss, depth_ss, odom_ss = np.random.SeedSequence(int(seed)).spawn(3)
        self._lidar_rng = np.random.default_rng(lidar_ss)
        self._depth_rng = np.random.default_rng(depth_ss)
        self._odom_rng = np.random.default_rng(odom_ss)
        self._state = RobotState(x, y, float(wrap_angle(yaw)), 0.0, 0.0)
        self._odom = self._state.pose_xyyaw
        self._tick = 0
        self._collisions = 0
        self.frame = self._sense(collided=False)

    def resume(self, layout: Layout, start_index: int, seed: int, tick: int, pose_xyyaw: np.ndarray,
               odom_xyyaw: np.ndarray, collisions: int) -> None:
        """Continue an episode whose simulator was lost: :meth:`reset`, then the robot at rest at
        ``pose_xyyaw`` ``(3,)`` (x m, y m, yaw rad) with odometry ``odom_xyyaw`` ``(3,)``, the
        tick counter at ``tick`` and ``collisions`` blocked ticks so far; the frame of ``tick``
        is in :attr:`frame`. The noise generators are seeded from ``(seed, tick)``, so that a
        resume at the same tick gives the same episode (docs/architecture.md "Restarts")."""
        pose = np.asarray(pose_xyyaw, dtype=np.float64).reshape(-1)
        odom = np.asarray(odom_xyyaw, dtype=np.float64).reshape(-1)
        if pose.shape != (3,) or odom.shape != (3,) or not (np.isfinite(pose).all()
                                                           and np.isfinite(odom).all()):
            raise ValueError("resume: pose and odometry must be 3 finite numbers each")
        if not 0 < tick or collisions < 0:
            raise ValueError(f"resume: tick must be > 0 and collisions >= 0, got {tick}, {collisions}")
        self.reset(layout, start_index=start_index, seed=seed)
        self.frame = None
        x, y, yaw = (float(v) for v in pose)
        x0, y0, x1, y1 = layout.bounds_m()
        if not (x0 <= x <= x1 and y0 <= y <= y1) or float(self._scene.clearance_m(np.array([[x, y]]))[0]) < 0.0:
            raise ValueError(f"resume: pose ({x:.3f}, {y:.3f}) lies outside {layout.name!r} or inside a solid")
        lidar_ss, depth_ss, odom_ss = np.random.SeedSequence([int(seed), int(tick)]).spawn(3)
        self._lidar_rng = np.random.default_rng(lidar_ss)
        self._depth_rng = np.random.default_rng(depth_ss)
        self._odom_rng = np.random.default_rng(odom_ss)
        self._state = RobotState(x, y, float(wrap_angle(yaw)), 0.0, 0.0)
        self._odom = odom.copy()
        self._tick = int(tick)
        self._collisions = int(collisions)
        self.frame = self._sense(collided=False)

    def step(self, cmd_v_mps: float, cmd_w_rps: float, camera_later: bool = False) -> Frame:
        """Advance one tick under the velocity command; returns (and keeps in :attr:`frame`)
        the new tick's frame. ``camera_later``: a camera tick's frame comes back while its image
        is still being rendered (``camera_pending``), and :meth:`finish_camera` gives the image,
        the same as without. Raises ``ValueError`` for a non-finite command."""
        if self._scene is None or self.frame is None:
            raise RuntimeError("Simulator.step() before reset()")
        if self.frame.camera_pending:
            raise RuntimeError(f"Simulator.step() while the image of tick {self.frame.tick} is "
                               "pending: finish_camera() first")
        v_cmd, w_cmd = float(cmd_v_mps), float(cmd_w_rps)
        if not (math.isfinite(v_cmd) and math.isfinite(w_cmd)):
            raise ValueError(f"velocity command must be finite, got v={cmd_v_mps}, w={cmd_w_rps}")
        p = self.params
        before = self._state
        v, w = limit_velocity(before.v_mps, before.w_rps, v_cmd, w_cmd, p.tick_s, self.robot)
        x, y, yaw, blocked = self._move(before, v, w)
        self._state = RobotState(x, y, yaw, 0.0 if blocked else v, 0.0 if blocked else w)
        if blocked:
            self._collisions += 1
        if p.odometry.drift:
            self._odom = step_odometry(self._odom, before.pose_xyyaw, self._state.pose_xyyaw, p.odometry,
                                       self._odom_rng)
        else:
            self._odom = self._state.pose_xyyaw
        self._tick += 1
        self.frame = self._sense(collided=blocked, camera_later=camera_later)
        return self.frame

    def finish_camera(self) -> CameraFrame:
        """The image of a frame :meth:`step` returned with ``camera_pending``: waits for the
        renderer, adds the depth noise (drawn meanwhile), and keeps it in :attr:`frame`."""
        if self.frame is None or not self.frame.camera_pending:
            raise RuntimeError("finish_camera() without a pending camera frame")
        cam_p = self.params.sensors.camera
        try:
            unit = unit_noise((cam_p.height_px, cam_p.width_px), self._depth_rng)
        finally:
            camera = self._scene.finish_render()
        camera.depth_m = noisy_depth(camera.depth_m, cam_p, unit)
        self.frame = replace(self.frame, camera=camera, camera_pending=False)
        return camera

    def _move(self, s: RobotState, v: float, w: float) -> tuple[float, float, float, bool]:
        """Pose after a tick at ``(v, w)`` from ``s``, stopped before a collision."""
        dt = self.params.tick_s
        n = max(1, math.ceil(abs(v) * dt / self.params.collision_step_m))
        xs, ys, yaws = integrate_pose(s.x_m, s.y_m, s.yaw_rad, v, w, dt * np.arange(1, n + 1) / n)
        clear = self._scene.clearance_m(np.stack([np.concatenate([[s.x_m], xs]), np.concatenate([[s.y_m], ys])], 1))
        # Blocked: the footprint overlaps a solid and overlaps it more than one sample before.
        bad = (clear[1:] < self.robot.footprint_radius_m) & (clear[1:] < clear[:-1])
        if not bad.any():
            return float(xs[-1]), float(ys[-1]), float(yaws[-1]), False
        k = int(np.argmax(bad))
        if k == 0:
            return s.x_m, s.y_m, s.yaw_rad, True
        return float(xs[k - 1]), float(ys[k - 1]), float(yaws[k - 1]), True

    def _sense(self, collided: bool, camera_later: bool = False) -> Frame:
        """The frame of the tick just reached; on a camera tick its image is rendered while the
        lidar casts (on a scan tick) and the depth noise is drawn, and, unless ``camera_later``,
        finished here (:meth:`finish_camera`). The lidar's and the depth noise's draws use
        generators of their own, so when each is drawn changes neither."""
        pose = self._state.pose_xyyaw
        sensors = self.params.sensors
        pending = self._tick % sensors.camera.every_n_ticks == 0
        scanning = self._tick % sensors.lidar.every_n_ticks == 0
        if pending:
            self._scene.start_render(pose)
        try:
            scan = self._scene.lidar(pose, self._lidar_rng) if scanning else NO_SCAN
        except BaseException:
            if pending:
                self._scene.finish_render()
            raise
        self.frame = Frame(
            tick=self._tick,
            sim_time_s=self._tick * self.params.tick_s,
            pose_xyyaw=pose,
            odom_xyyaw=np.array(self._odom, dtype=np.float64),
            velocity=self._state.velocity_vw,
            scan=scan,
            collided=collided,
            collisions=self._collisions,
            camera=None,
            camera_pending=pending,
        )
        if pending and not camera_later:
            self.finish_camera()
        return self.frame

    # -- read-outs --------------------------------------------------------------------------

    @property
    def scene(self) -> Scene:
        if self._scene is None:
            raise RuntimeError("no scene before reset()")
        return self._scene

    @property
    def tick(self) -> int:
        return self._tick if self.frame is not None else 0

    @property
    def start_index(self) -> int:
        """Index into ``layout.start_poses`` of the current episode's start."""
        return getattr(self, "_start_index", 0)

    def ground_truth(self) -> EpisodeGroundTruth:
        """Occupancy, reachable free area (grown from the episode's start pose, for this
        robot's footprint plus clearance) and doorways of the current layout; computed once per layout
        and start pose."""
        if self._layout is None:
            raise RuntimeError("Simulator.ground_truth() before reset()")
        if self._ground_truth is None:
            layout = self._layout
            start = layout.start_poses[self._start_index]
            grow = replace(layout, start_poses=[start, *layout.start_poses])
            # The truth's reachable area is where the navigator may plan the robot's centre.
            gp = replace(gtm.GroundTruthParams(), robot_radius_m=self.robot.passage_radius_m)
            gt = gtm.compute(grow, gp)
            d = layout.doorways
            self._ground_truth = EpisodeGroundTruth(
                spec=gt.spec,
                occupied=gt.occupied,
                reachable=gt.reachable,
                doorway_centres_xy=gt.doorways,
                doorway_widths_m=np.array([x.width_m for x in d], dtype=np.float64),
                doorway_directions_rad=np.array([x.direction_rad for x in d], dtype=np.float64),
                doorway_styles=tuple(x.style for x in d),
            )
        return self._ground_truth

    def render_topdown_png(self, px_per_m: float = 40.0) -> bytes:
        """PNG bytes of the layout seen from above with the robot's true pose and footprint."""
        img = self.scene.topdown(self._state.pose_xyyaw, px_per_m, self.robot.footprint_radius_m)
        ok, buf = cv2.imencode(".png", img)
        if not ok:
            raise RuntimeError("PNG encoding of the top-down view failed")
        return buf.tobytes()

    def close(self) -> None:
        """Release the scene (a later ``reset`` builds a new one)."""
        if self._scene is not None:
            self._scene.close()
        self._scene = None
        self._scene_key = None
