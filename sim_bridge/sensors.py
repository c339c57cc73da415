"""The robot's sensors: an RGB-D camera and a 2-D lidar, their parameters and noise models.

Camera conventions: intrinsics ``K`` in the OpenCV pinhole convention (pixel centres at integer
coordinates, x right, y down, z forward); depth in metres along the optical (z) axis, 0 where
invalid. SAPIEN's position buffer is in the OpenGL camera frame (x right, y up, z backward).

Lidar conventions follow ROS ``sensor_msgs/LaserScan`` and REP 117: beam ``i`` points at
``angle_min_rad + i * increment`` in the robot frame, counter-clockwise from the robot's x axis,
``increment = 2 pi / beams``; a beam with no return within ``range_max_m`` reads ``+inf``, one
whose return is closer than ``range_min_m`` reads ``-inf``; every other reading is finite. A
scan is taken on every ``LidarParams.every_n_ticks``-th tick (the sensor's 5 Hz); a tick between
carries an empty scan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.params import Params, param

CAMERA_SHADERS = ("flat", "minimal", "default")

NO_RETURN = np.inf
TOO_CLOSE = -np.inf
# The scan of a tick the lidar takes none on (read-only: every such frame shares it).
NO_SCAN = np.zeros(0, dtype=np.float32)
NO_SCAN.setflags(write=False)


@dataclass(frozen=True)
class CameraParams(Params):
    """The forward-facing RGB-D camera."""

    width_px: int = param(320, "image width", source="Nav2 minimal TurtleBot3 simulation",
                          gt=0)
    height_px: int = param(240, "image height", source="Nav2 minimal TurtleBot3 simulation",
                           gt=0)
    hfov_rad: float = param(1.047, "horizontal field of view", source="Nav2 minimal TurtleBot3 simulation", gt=0, lt=math.pi)
    height_m: float = param(0.2, "optical centre above the floor", source="Nav2 minimal TurtleBot3 simulation")
    forward_m: float = param(
        0.064, "optical centre ahead of the robot centre",
        source="turtlebot3_waffle.urdf camera_joint x",
    )
    every_n_ticks: int = param(2, "a frame on every n-th tick (5 Hz at 0.1 s ticks)", source="Nav2 minimal TurtleBot3 simulation",
                               ge=1)
    near_m: float = param(0.05, "near clipping plane", source="Gazebo depth camera <clip><near>",
                          gt=0)
    far_m: float = param(10.0, "depth beyond this reads 0 (invalid)", source="Nav2 minimal TurtleBot3 simulation")
    depth_sigma_a_m: float = param(
        0.0012, "depth noise sigma at the reference distance",
        source="Nguyen, Izadi, Lovell 2012 (Kinect axial noise)",
    )
    depth_sigma_b_per_m: float = param(
        0.0019, "growth of depth noise sigma with (z - z0)^2",
        source="Nguyen, Izadi, Lovell 2012 (Kinect axial noise)",
    )
    depth_sigma_z0_m: float = param(
        0.4, "reference distance of the depth noise model",
        source="Nguyen, Izadi, Lovell 2012 (Kinect axial noise)",
    )
    shader: str = param(
        "flat", "camera shader: 'flat' (SAPIEN's 'minimal' with Lambertian lights only, no "
        "image-based lighting, no composite pass), "
        "'minimal' (one forward pass) or 'default' (deferred)",
        source="SAPIEN 3 vulkan_shader/", choices=CAMERA_SHADERS,
    )

    def __post_init__(self) -> None:
        if not self.near_m < self.far_m:
            raise ValueError(f"camera needs near_m < far_m, got {self.near_m}, {self.far_m}")


@dataclass(frozen=True)
class LidarParams(Params):
    """The LDS-01-like 360-degree 2-D lidar; its scan origin is the robot centre."""

    beams: int = param(360, "beams per revolution", source="LDS-01 datasheet", ge=1)
    every_n_ticks: int = param(
        2, "a scan on every n-th tick, on the camera's ticks when their periods agree (5 Hz at "
        "0.1 s ticks: the LDS-01 turns at 300 rpm); a tick without a scan carries none",
        source="LDS-01 datasheet; turtlebot3_waffle.gazebo.xacro <update_rate>", ge=1)
    angle_min_rad: float = param(0.0, "angle of beam 0 from the robot's x axis", source="hls_lfcd_lds driver")
    range_min_m: float = param(0.12, "closer returns read -inf", source="LDS-01 datasheet", ge=0)
    range_max_m: float = param(3.5, "no return within this reads +inf", source="LDS-01 datasheet")
    sigma_m: float = param(0.01, "Gaussian range noise", source="docs/architecture.md Robot", ge=0)
    height_m: float = param(
        0.132, "scan plane above the floor",
        source="turtlebot3_waffle.urdf (base_joint z + scan_joint z)",
    )

    def __post_init__(self) -> None:
        if not self.range_min_m < self.range_max_m:
            raise ValueError(
                f"lidar needs range_min_m < range_max_m, got {self.range_min_m}, {self.range_max_m}"
            )

    @property
    def angle_increment_rad(self) -> float:
        return 2.0 * math.pi / self.beams


@dataclass(frozen=True)
class SensorParams:
    """Every sensor on the robot."""

    camera: CameraParams = param(CameraParams(), "the RGB-D camera")
    lidar: LidarParams = param(LidarParams(), "the 2-D lidar")


def intrinsics(width_px: int, height_px: int, hfov_rad: float) -> np.ndarray:
    """``(3, 3)`` float64 OpenCV camera matrix for square pixels and a centred principal point.

    Pixel centres sit at integer coordinates, so the optical axis passes through
    ``((W - 1) / 2, (H - 1) / 2)``, which is where SAPIEN's projection puts it.
    """
    fx = 0.5 * width_px / math.tan(0.5 * hfov_rad)
    return np.array(
        [[fx, 0.0, 0.5 * (width_px - 1)], [0.0, fx, 0.5 * (height_px - 1)], [0.0, 0.0, 1.0]]
    )


def depth_from_camera_z(z_m: np.ndarray, far_m: float) -> np.ndarray:
    """Depth image from the OpenGL camera-frame z of each pixel.

    ``z_m``: ``(H, W)`` metres, negative in front of the camera (OpenGL looks along -z),
    ``>= 0`` for background. Returns ``(H, W)`` float32 metres along the OpenCV z axis
    (forward), 0 where there is no surface or the surface lies beyond ``far_m``.
    """
    depth = -np.asarray(z_m, dtype=np.float32)
    depth[(depth <= 0.0) | (depth > far_m)] = 0.0
    return depth


def depth_from_position(position_m: np.ndarray, far_m: float) -> np.ndarray:
    """Depth image from a camera-frame position buffer (SAPIEN's ``Position`` picture).

    ``position_m``: ``(H, W, >=3)`` camera-frame x, y, z in metres, OpenGL axes (z backward);
    background pixels have ``z >= 0``. Returns what :func:`depth_from_camera_z` returns.
    """
    position_m = np.asarray(position_m)
    if position_m.ndim != 3 or position_m.shape[2] < 3:
        raise ValueError(f"position buffer must be (H, W, >=3), got shape {position_m.shape}")
    return depth_from_camera_z(position_m[..., 2], far_m)


def depth_sigma_m(depth_m: np.ndarray, params: CameraParams) -> np.ndarray:
    """Axial depth noise sigma ``a + b (z - z0)^2`` in metres (Nguyen et al. 2012), float32."""
    s = np.asarray(depth_m, dtype=np.float32) - np.float32(params.depth_sigma_z0_m)
    s *= s
    s *= np.float32(params.depth_sigma_b_per_m)
    s += np.float32(params.depth_sigma_a_m)
    return s


def apply_depth_noise(depth_m: np.ndarray, params: CameraParams, rng: np.random.Generator) -> np.ndarray:
    """``(H, W)`` float32 depth with Gaussian axial noise drawn from ``rng``; invalid (0) pixels
    stay 0, and pixels the noise pushes outside ``[near_m, far_m]`` become 0."""
    depth = np.asarray(depth_m, dtype=np.float32)
    return noisy_depth(depth, params, unit_noise(depth.shape, rng))


def unit_noise(shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """``shape`` float32 standard normal draws: the random part of :func:`apply_depth_noise`,
    which may be drawn before the depth image exists (while the renderer draws it)."""
    return rng.standard_normal(shape, dtype=np.float32)


def noisy_depth(depth_m: np.ndarray, params: CameraParams, unit: np.ndarray) -> np.ndarray:
    """:func:`apply_depth_noise` with its standard normal draws ``unit`` (consumed in place)."""
    depth = np.asarray(depth_m, dtype=np.float32)
    if unit.shape != depth.shape:
        raise ValueError(f"noise shape {unit.shape} does not match depth shape {depth.shape}")
    unit *= depth_sigma_m(depth, params)
    unit += depth
    unit[(depth == 0.0) | (unit < params.near_m) | (unit > params.far_m)] = 0.0
    return unit


def beam_angles_rad(params: LidarParams) -> np.ndarray:
    """``(beams,)`` float64 beam angles in the robot frame, counter-clockwise."""
    return params.angle_min_rad + np.arange(params.beams) * params.angle_increment_rad


class Lidar:
    """PhysX ray casts in the scan plane; holds the beam directions so a scan allocates little."""

    def __init__(self, params: LidarParams):
        self.params = params
        self._angles = beam_angles_rad(params)
        # Cast a little beyond range_max so that noise can push a real return out of range,
        # as it does on the sensor, instead of truncating the noise distribution.
        self._cast_m = float(params.range_max_m + 5.0 * params.sigma_m)

    def true_ranges(self, physx_system, pose_xyyaw: np.ndarray) -> np.ndarray:
        """``(beams,)`` float32 distances in metres to the first surface, ``+inf`` for none
        within ``range_max_m + 5 sigma``; ``physx_system`` is a ``sapien.physx.PhysxCpuSystem``."""
        x, y, yaw = (float(v) for v in pose_xyyaw)
        a = self._angles + yaw
        dirs = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1).astype(np.float32)
        origin = np.array([x, y, self.params.height_m], dtype=np.float32)
        cast = physx_system.raycast
        hits = [cast(origin, d, self._cast_m) for d in dirs]
        return np.array([np.inf if h is None else h.distance for h in hits], dtype=np.float32)

    def finish(self, ranges_m: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        """Sensor readings from true ranges: Gaussian noise (with ``rng``), then the REP 117
        out-of-range codes (module docstring). ``(beams,)`` float32."""
        p = self.params
        r = np.asarray(ranges_m, dtype=np.float32).copy()
        hit = np.isfinite(r)
        if rng is not None and p.sigma_m > 0.0:
            noise = rng.standard_normal(r.shape, dtype=np.float32) * np.float32(p.sigma_m)
            r[hit] += noise[hit]
        r[hit & (r > p.range_max_m)] = NO_RETURN
        r[hit & (r < p.range_min_m)] = TOO_CLOSE
        return r
