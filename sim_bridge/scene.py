"""A SAPIEN scene built from a :class:`~sim_bridge.layouts.model.Layout`: geometry, lights, camera.

Every piece of static geometry is first described as a :class:`Solid` (a box or an upright
cylinder with a kind, a colour and, for door frames and leaves, its doorway). The same solids
become the SAPIEN actors (render shapes and PhysX collision shapes, so the camera and the lidar
see the same world) and the 2-D footprint test, so collision checks agree with what is rendered.

Door frames and leaves are the layout model's own boxes (``Doorway.frame_boxes``,
``Doorway.leaf_box``), the ones the ground truth rasterises; above the lintel of a ``framed`` or
``leaf`` doorway a header of wall closes the gap up to the nearest wall's height. ``open``
doorways are full-height gaps. Walls are exactly their segments, without end caps, as the
model defines them. Which solids block the robot follows the ground truth's rule: those whose
bottom lies below ``GroundTruthParams.robot_height_m``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import cv2
import numpy as np
import sapien

from shared.params import param
from shared.pose import se3_from_planar
from sim_bridge.device import color_picture, keep_pipelines_warm, render_device, shader_dir
from sim_bridge.layouts.ground_truth import GroundTruthParams
from sim_bridge.layouts.model import (
    DOORWAY_STYLES,
    FRAME_WIDTH_M,
    LINTEL_HEIGHT_M,
    Box,
    Layout,
    Wall,
)
from sim_bridge.robot import RobotParams
from sim_bridge.sensors import (
    CameraParams,
    Lidar,
    LidarParams,
    depth_from_camera_z,
    depth_from_position,
    intrinsics,
)

log = logging.getLogger(__name__)

ACTOR_KINDS = ("floor", "ceiling", "wall", "frame", "leaf", "furniture", "distractor")

# Columns are the OpenCV camera axes (x right, y down, z forward) in SAPIEN's camera-mount
# frame (x forward, y left, z up).
R_MOUNT_CV = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

# The point-light array of SAPIEN's rasterising shaders (vulkan_shader/*/gbuffer.frag).
MAX_POINT_LIGHTS = 10

# SAPIEN cylinders run along their local x axis; this turns x into z.
Q_X_TO_Z = (math.sqrt(0.5), 0.0, -math.sqrt(0.5), 0.0)


@dataclass(frozen=True)
class SceneParams:
    """Appearance the layout leaves open: leaf shade, floor extent, seeded lighting ranges."""

    leaf_shade: float = param(0.8, "leaf colour as a fraction of the frame colour")
    floor_margin_m: float = param(1.0, "floor and ceiling extend this far beyond the layout bounds")
    ceiling: bool = param(True, "close the rooms with a ceiling on the highest wall")
    ceiling_color: tuple[float, float, float] = param((0.92, 0.92, 0.9), "ceiling colour (RGB 0..1)")
    ambient_range: tuple[float, float] = param((0.25, 0.4), "ambient light level, uniform per seed")
    sun_range: tuple[float, float] = param((1.5, 3.0), "directional light strength, uniform per seed")
    point_lights_max: int = param(2, "point lights (1..max, per seed) under the ceiling")
    point_range: tuple[float, float] = param((2.0, 6.0), "point light strength, uniform per seed")
    point_light_z_m: float = param(2.3, "height of the point lights")


@dataclass(frozen=True)
class Solid:
    """A static body: a yawed box ``size_x_m x size_y_m`` (or, for ``shape == "cylinder"``, an
    upright cylinder of ``radius_m``) centred at ``(cx, cy)``, spanning ``z0_m..z1_m``."""

    kind: str
    shape: str
    cx: float
    cy: float
    z0_m: float
    z1_m: float
    size_x_m: float = 0.0
    size_y_m: float = 0.0
    yaw_rad: float = 0.0
    radius_m: float = 0.0
    color: tuple[float, float, float] = (0.5, 0.5, 0.5)
    doorway: int = -1
    name: str = ""


@dataclass
class CameraFrame:
    """One rendered camera frame.

    rgb ``(H, W, 3)`` uint8; depth_m ``(H, W)`` float32 metres along the optical axis, 0 where
    invalid; seg ``(H, W)`` int32 actor ids (0 = nothing); K ``(3, 3)`` float64 OpenCV
    intrinsics; T_world_cam ``(4, 4)`` float64 camera-to-world, OpenCV camera axes.
    """

    rgb: np.ndarray
    depth_m: np.ndarray
    seg: np.ndarray
    K: np.ndarray
    T_world_cam: np.ndarray


@dataclass
class _Footprint:
    """Solids that can touch the robot body, as arrays for vectorised distance queries."""

    box_c: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    box_half: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    box_cs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    cyl_c: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    cyl_r: np.ndarray = field(default_factory=lambda: np.zeros((0,)))


def _box(kind, cx, cy, z0, z1, sx, sy, yaw, color, doorway=-1, name="") -> Solid:
    return Solid(kind, "box", float(cx), float(cy), float(z0), float(z1), float(sx), float(sy),
                 float(yaw), 0.0, tuple(float(c) for c in color), doorway, name)


def layout_solids(layout: Layout, params: SceneParams | None = None) -> list[Solid]:
    """Every static body of ``layout`` except the floor, in a fixed order (module docstring)."""
    params = SceneParams() if params is None else params
    solids: list[Solid] = []
    for i, w in enumerate(layout.walls):
        length = math.hypot(w.x1 - w.x0, w.y1 - w.y0)
        if length <= 1e-6:
            raise ValueError(f"wall {i} of layout {layout.name!r} has zero length")
        solids.append(_box("wall", 0.5 * (w.x0 + w.x1), 0.5 * (w.y0 + w.y1), 0.0, w.height_m, length,
                           w.thickness_m, math.atan2(w.y1 - w.y0, w.x1 - w.x0), w.color, name=f"wall:{i}"))
    for i in range(len(layout.doorways)):
        solids += _doorway_solids(layout, i, params)
    for i, b in enumerate(layout.furniture):
        solids.append(_box("furniture", b.cx, b.cy, b.z_m, b.z_m + b.sz_m, b.sx_m, b.sy_m, b.yaw_rad,
                           b.color, name=f"furniture:{b.kind}:{i}"))
    for i, c in enumerate(layout.cylinders):
        solids.append(Solid("furniture", "cylinder", float(c.cx), float(c.cy), 0.0, float(c.height_m),
                            radius_m=float(c.radius_m), color=tuple(c.color), name=f"cylinder:{i}"))
    for i, b in enumerate(layout.distractors):
        solids.append(_box("distractor", b.cx, b.cy, b.z_m, b.z_m + b.sz_m, b.sx_m, b.sy_m, b.yaw_rad,
                           b.color, name=f"distractor:{b.kind}:{i}"))
    for s in solids:
        if s.z1_m <= s.z0_m or (s.shape == "box" and min(s.size_x_m, s.size_y_m) <= 0.0) or (
            s.shape == "cylinder" and s.radius_m <= 0.0
        ):
            raise ValueError(f"{s.name} of layout {layout.name!r} has no volume: {s}")
    return solids


def _doorway_solids(layout: Layout, index: int, p: SceneParams) -> list[Solid]:
    """Frame, leaf and header of one doorway; frame and leaf come from the layout model
    (:meth:`Doorway.frame_boxes`, :meth:`Doorway.leaf_box`), which the ground truth uses too."""
    d = layout.doorways[index]
    if d.style not in DOORWAY_STYLES:
        raise ValueError(f"doorway {index} of layout {layout.name!r} has unknown style {d.style!r}")
    if d.width_m <= 0.0 or d.height_m <= 0.0:
        raise ValueError(f"doorway {index} of layout {layout.name!r} needs positive width and height")
    solids = [_from_box("frame", b, index, f"frame:{index}:{k}") for k, b in enumerate(d.frame_boxes())]
    leaf = d.leaf_box()
    if leaf is not None:
        leaf.color = tuple(p.leaf_shade * c for c in leaf.color)
        solids.append(_from_box("leaf", leaf, index, f"leaf:{index}"))
    wall = _nearest_wall(layout, d.cx, d.cy)
    top = d.height_m + LINTEL_HEIGHT_M
    if d.style != "open" and wall is not None and wall.height_m > top:
        solids.append(_box("wall", d.cx, d.cy, top, wall.height_m, d.width_m + 2.0 * FRAME_WIDTH_M,
                           d.wall_thickness_m, d.direction_rad, wall.color, name=f"header:{index}"))
    return solids


def _from_box(kind: str, b: Box, doorway: int = -1, name: str = "") -> Solid:
    return _box(kind, b.cx, b.cy, b.z_m, b.z_m + b.sz_m, b.sx_m, b.sy_m, b.yaw_rad, b.color, doorway, name)


def _nearest_wall(layout: Layout, x: float, y: float) -> Wall | None:
    best, best_d = None, math.inf
    for w in layout.walls:
        for ex, ey in ((w.x0, w.y0), (w.x1, w.y1)):
            dd = math.hypot(ex - x, ey - y)
            if dd < best_d:
                best, best_d = w, dd
    return best


def _footprint(solids: list[Solid], height_m: float) -> _Footprint:
    low = [s for s in solids if s.z0_m < height_m]
    boxes = [s for s in low if s.shape == "box"]
    cyls = [s for s in low if s.shape == "cylinder"]
    fp = _Footprint()
    if boxes:
        fp.box_c = np.array([(s.cx, s.cy) for s in boxes])
        fp.box_half = 0.5 * np.array([(s.size_x_m, s.size_y_m) for s in boxes])
        fp.box_cs = np.array([(math.cos(s.yaw_rad), math.sin(s.yaw_rad)) for s in boxes])
    if cyls:
        fp.cyl_c = np.array([(s.cx, s.cy) for s in cyls])
        fp.cyl_r = np.array([s.radius_m for s in cyls])
    return fp


def clearance_m(fp: _Footprint, xy_m: np.ndarray) -> np.ndarray:
    """``(K,)`` float64 distance from each of ``(K, 2)`` points to the nearest footprint solid
    (negative inside one; ``inf`` with no solids)."""
    xy = np.atleast_2d(np.asarray(xy_m, dtype=np.float64))
    best = np.full(len(xy), np.inf)
    if len(fp.box_c):
        d = xy[:, None, :] - fp.box_c[None, :, :]
        c, s = fp.box_cs[None, :, 0], fp.box_cs[None, :, 1]
        local = np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)
        q = np.abs(local) - fp.box_half[None]
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        inside = np.minimum(q.max(axis=-1), 0.0)
        best = np.minimum(best, (outside + inside).min(axis=1))
    if len(fp.cyl_c):
        d = np.linalg.norm(xy[:, None, :] - fp.cyl_c[None], axis=-1) - fp.cyl_r[None]
        best = np.minimum(best, d.min(axis=1))
    return best


def _pose(x: float, y: float, z: float, yaw: float) -> sapien.Pose:
    return sapien.Pose([x, y, z], [math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)])


class Scene:
    """The SAPIEN world of one layout: static actors, seeded lights, one camera, PhysX queries.

    ``doorway_actor_ids[i]`` holds the actor (segmentation) ids of doorway ``i``'s frame and
    leaf (empty for open gaps); ``actor_kind`` maps every actor id to one of
    :data:`ACTOR_KINDS`. Build many scenes one after another freely: :meth:`close` (or
    dropping the object) releases the renderer's resources.
    """

    def __init__(self, layout: Layout, camera: CameraParams | None = None, device: sapien.Device | None = None,
                 seed: int = 0, *, lidar: LidarParams | None = None, params: SceneParams | None = None,
                 light_regions: list[tuple[float, float, float, float]] | None = None):
        camera = CameraParams() if camera is None else camera
        lidar = LidarParams() if lidar is None else lidar
        params = SceneParams() if params is None else params
        self.layout = layout
        self.camera_params = camera
        self.params = params
        self.seed = int(seed)
        self.solids: list[Solid] = layout_solids(layout, params)
        self.bounds_m = layout.bounds_m()
        self.K = intrinsics(camera.width_px, camera.height_px, camera.hfov_rad)
        self.doorway_actor_ids: list[set[int]] = [set() for _ in layout.doorways]
        self.actor_kind: dict[int, str] = {}
        self.actor_name: dict[int, str] = {}
        self._footprints: dict[float, _Footprint] = {}
        self._lidar = Lidar(lidar)
        self._pending: tuple[float, float, float] | None = None
        light_regions = [self.bounds_m] if light_regions is None else list(light_regions)
        if len(light_regions) * params.point_lights_max > MAX_POINT_LIGHTS:
            raise ValueError(
                f"{len(light_regions)} light regions of up to {params.point_lights_max} point lights "
                f"each: SAPIEN's shaders take at most {MAX_POINT_LIGHTS}"
            )

        device = render_device() if device is None else device
        keep_pipelines_warm(device, camera.shader)
        self._render_system = sapien.render.RenderSystem(device)
        self._physx = sapien.physx.PhysxCpuSystem()
        self._scene = sapien.Scene([self._physx, self._render_system])
        self._materials: dict[tuple, sapien.render.RenderMaterial] = {}
        self._add_floor()
        for s in self.solids:
            self._add_solid(s)
        self._add_lights(np.random.default_rng(self.seed), light_regions)
        self._camera, self._camera_mount = self._add_camera(camera)
        log.debug("scene %r: %d actors", layout.name, len(self.actor_kind))

    # -- building ---------------------------------------------------------------------------

    def _material(self, color) -> sapien.render.RenderMaterial:
        key = tuple(round(float(c), 4) for c in color[:3])
        if key not in self._materials:
            self._materials[key] = sapien.render.RenderMaterial(base_color=[*key, 1.0], roughness=0.8)
        return self._materials[key]

    def _register(self, entity: sapien.Entity, kind: str, doorway: int) -> None:
        self.actor_kind[entity.per_scene_id] = kind
        self.actor_name[entity.per_scene_id] = entity.name
        if doorway >= 0:
            self.doorway_actor_ids[doorway].add(entity.per_scene_id)

    def _add_floor(self) -> None:
        """Floor slab with its top at z = 0 and, with ``params.ceiling``, a ceiling slab on the
        highest wall; both render and collide (horizontal lidar rays never reach them)."""
        xmin, ymin, xmax, ymax = self.bounds_m
        m = self.params.floor_margin_m
        half = [0.5 * (xmax - xmin) + m, 0.5 * (ymax - ymin) + m, 0.01]
        slabs = [("floor", -half[2], self.layout.floor_color)]
        if self.params.ceiling and self.layout.walls:
            top = max(w.height_m for w in self.layout.walls)
            slabs.append(("ceiling", top + half[2], self.params.ceiling_color))
        for kind, z, color in slabs:
            b = self._scene.create_actor_builder()
            b.add_box_visual(half_size=half, material=self._material(color))
            b.add_box_collision(half_size=half)
            b.set_initial_pose(sapien.Pose([0.5 * (xmin + xmax), 0.5 * (ymin + ymax), z]))
            self._register(b.build_static(name=kind), kind, -1)

    def _add_solid(self, s: Solid) -> None:
        b = self._scene.create_actor_builder()
        mat = self._material(s.color)
        half_z = 0.5 * (s.z1_m - s.z0_m)
        if s.shape == "box":
            half = [0.5 * s.size_x_m, 0.5 * s.size_y_m, half_z]
            b.add_box_visual(half_size=half, material=mat)
            b.add_box_collision(half_size=half)
            b.set_initial_pose(_pose(s.cx, s.cy, s.z0_m + half_z, s.yaw_rad))
        else:
            local = sapien.Pose([0.0, 0.0, 0.0], Q_X_TO_Z)
            b.add_cylinder_visual(local, radius=s.radius_m, half_length=half_z, material=mat)
            b.add_cylinder_collision(local, radius=s.radius_m, half_length=half_z)
            b.set_initial_pose(sapien.Pose([s.cx, s.cy, s.z0_m + half_z]))
        self._register(b.build_static(name=s.name), s.kind, s.doorway)

    def _add_lights(self, rng: np.random.Generator, regions: list[tuple[float, float, float, float]]) -> None:
        """Seeded ambient and sun for the scene, and point lights for each of ``regions``
        (xmin, ymin, xmax, ymax metres): a scene of many layouts (an atlas) lights each one as a
        scene of its own would, rather than spreading a layout's few lights over all of them."""
        p = self.params
        self._scene.set_ambient_light([float(rng.uniform(*p.ambient_range))] * 3)
        az = rng.uniform(-math.pi, math.pi)
        sun = float(rng.uniform(*p.sun_range))
        self._scene.add_directional_light([0.6 * math.cos(az), 0.6 * math.sin(az), -0.8], [sun] * 3, shadow=False)
        for xmin, ymin, xmax, ymax in regions:
            for _ in range(int(rng.integers(1, p.point_lights_max + 1))):
                pos = [float(rng.uniform(xmin, xmax)), float(rng.uniform(ymin, ymax)), p.point_light_z_m]
                self._scene.add_point_light(pos, [float(rng.uniform(*p.point_range))] * 3, shadow=False)

    def _add_camera(self, c: CameraParams):
        cam = sapien.render.RenderCameraComponent(c.width_px, c.height_px, shader_dir(c.shader))
        cam.set_fovx(c.hfov_rad, compute_y=True)
        cam.near = c.near_m
        # The renderer clips beyond twice the depth range so RGB still shows distant surfaces.
        cam.far = 2.0 * c.far_m
        mount = sapien.Entity()
        mount.name = "camera"
        mount.add_component(cam)
        self._scene.add_entity(mount)
        return cam, mount

    # -- queries ----------------------------------------------------------------------------

    def camera_pose(self, pose_xyyaw: np.ndarray) -> np.ndarray:
        """``(4, 4)`` float64 camera-to-world with OpenCV camera axes, for a robot pose."""
        x, y, yaw = (float(v) for v in pose_xyyaw)
        c = self.camera_params
        t = se3_from_planar(x + c.forward_m * math.cos(yaw), y + c.forward_m * math.sin(yaw), yaw, c.height_m)
        t[:3, :3] = t[:3, :3] @ R_MOUNT_CV
        return t

    def render(self, pose_xyyaw: np.ndarray) -> CameraFrame:
        """Noise-free camera frame from the robot at ``pose_xyyaw`` ``(3,)`` (x_m, y_m, yaw_rad)."""
        self.start_render(pose_xyyaw)
        return self.finish_render()

    def start_render(self, pose_xyyaw: np.ndarray) -> None:
        """Start rendering the camera frame of ``pose_xyyaw``; the renderer works in its own
        threads until :meth:`finish_render`, which must follow (freeing a scene mid-render
        crashes SAPIEN, so :meth:`close` finishes a pending one)."""
        if self._pending is not None:
            raise RuntimeError("start_render() twice without finish_render()")
        x, y, yaw = _check_pose(pose_xyyaw)
        c = self.camera_params
        self._camera_mount.set_pose(_pose(x + c.forward_m * math.cos(yaw), y + c.forward_m * math.sin(yaw),
                                          c.height_m, yaw))
        self._scene.update_render()
        self._camera.take_picture()
        self._pending = (x, y, yaw)

    def finish_render(self) -> CameraFrame:
        """Wait for the frame :meth:`start_render` began and return it."""
        if self._pending is None:
            raise RuntimeError("finish_render() without start_render()")
        pose, self._pending = self._pending, None
        c = self.camera_params
        rgb = cv2.cvtColor(self._camera.get_picture(color_picture(c.shader)), cv2.COLOR_RGBA2RGB)
        if c.shader in ("flat", "minimal"):
            # The minimal shader stores camera-frame positions as integer millimetres, truncated
            # towards zero; the half millimetre recentres the quantisation error.
            ps = self._camera.get_picture("PositionSegmentation")
            z_m = ps[..., 2].astype(np.float32) * np.float32(1e-3)
            z_m[z_m < 0.0] -= np.float32(0.5e-3)
            depth = depth_from_camera_z(z_m, c.far_m)
            seg = ps[..., 3].astype(np.int32)
        else:
            depth = depth_from_position(self._camera.get_picture("Position"), c.far_m)
            seg = self._camera.get_picture("Segmentation")[..., 1].astype(np.int32)
        return CameraFrame(rgb=rgb, depth_m=depth, seg=seg, K=self.K.copy(), T_world_cam=self.camera_pose(pose))

    def lidar_true(self, pose_xyyaw: np.ndarray) -> np.ndarray:
        """``(beams,)`` float32 noise-free distances to the first surface (``inf`` for none);
        :meth:`lidar` turns them into readings."""
        return self._lidar.true_ranges(self._physx, np.array(_check_pose(pose_xyyaw)))

    def lidar(self, pose_xyyaw: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """``(beams,)`` float32 lidar readings (conventions in :mod:`sim_bridge.sensors`),
        noise-free unless ``rng`` is given."""
        return self._lidar.finish(self.lidar_true(pose_xyyaw), rng)

    def clearance_m(self, xy_m: np.ndarray, height_m: float | None = None) -> np.ndarray:
        """``(K,)`` float64 distance from ``(K, 2)`` points to the nearest solid whose bottom lies
        below ``height_m`` (default: the ground truth's robot height); negative inside a solid."""
        h = GroundTruthParams().robot_height_m if height_m is None else float(height_m)
        if h not in self._footprints:
            self._footprints[h] = _footprint(self.solids, h)
        return clearance_m(self._footprints[h], xy_m)

    def footprint_collides(self, x: float, y: float, radius_m: float, height_m: float | None = None) -> bool:
        """Whether a disc of ``radius_m`` at ``(x, y)`` overlaps a solid that reaches below
        ``height_m`` (default: the ground truth's robot height)."""
        return bool(self.clearance_m(np.array([[x, y]]), height_m)[0] < radius_m)

    def topdown(self, pose_xyyaw: np.ndarray | None = None, px_per_m: float = 40.0,
                radius_m: float | None = None) -> np.ndarray:
        """``(H, W, 3)`` uint8 BGR plan view: solids by kind, doorway centres, start poses and,
        if given, the robot (a disc of ``radius_m``, default the robot footprint) with its heading."""
        xmin, ymin, xmax, ymax = self.bounds_m
        m = 0.5
        w = int(math.ceil((xmax - xmin + 2 * m) * px_per_m))
        h = int(math.ceil((ymax - ymin + 2 * m) * px_per_m))
        img = np.full((h, w, 3), 255, np.uint8)
        floor = tuple(int(255 * c) for c in self.layout.floor_color[::-1])
        img[:] = floor

        def px(xy):
            xy = np.asarray(xy, dtype=np.float64)
            return np.stack([(xy[..., 0] - xmin + m) * px_per_m, (ymax + m - xy[..., 1]) * px_per_m], -1)

        shade = {"wall": (40, 40, 40), "frame": (30, 90, 200), "leaf": (60, 160, 240),
                 "furniture": (120, 120, 120), "distractor": (170, 80, 170)}
        for s in sorted(self.solids, key=lambda s: s.z0_m):
            if s.shape == "box":
                c, sn = math.cos(s.yaw_rad), math.sin(s.yaw_rad)
                hx, hy = 0.5 * s.size_x_m, 0.5 * s.size_y_m
                corners = [(s.cx + c * a - sn * b, s.cy + sn * a + c * b)
                           for a, b in ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))]
                cv2.fillPoly(img, [np.round(px(corners)).astype(np.int32)], shade[s.kind], cv2.LINE_AA)
            else:
                cc = np.round(px((s.cx, s.cy))).astype(int)
                cv2.circle(img, tuple(cc), max(1, int(s.radius_m * px_per_m)), shade[s.kind], -1, cv2.LINE_AA)
        for d in self.layout.doorways:
            cc = np.round(px((d.cx, d.cy))).astype(int)
            cv2.circle(img, tuple(cc), 4, (0, 200, 0), -1, cv2.LINE_AA)
        for sx, sy, _ in self.layout.start_poses:
            cc = np.round(px((sx, sy))).astype(int)
            cv2.drawMarker(img, tuple(cc), (0, 140, 255), cv2.MARKER_CROSS, 10, 2)
        if pose_xyyaw is not None:
            x, y, yaw = _check_pose(pose_xyyaw)
            r = RobotParams().footprint_radius_m if radius_m is None else radius_m
            cc = np.round(px((x, y))).astype(int)
            tip = np.round(px((x + r * math.cos(yaw), y + r * math.sin(yaw)))).astype(int)
            cv2.circle(img, tuple(cc), max(2, int(r * px_per_m)), (0, 0, 220), 2, cv2.LINE_AA)
            cv2.line(img, tuple(cc), tuple(tip), (0, 0, 220), 2, cv2.LINE_AA)
        return img

    def close(self) -> None:
        """Release the SAPIEN scene; the object is unusable afterwards."""
        if self._pending is not None:
            self.finish_render()
        if self._scene is not None:
            self._scene.clear()
        self._camera = self._camera_mount = None
        self._scene = self._render_system = self._physx = None
        self._materials.clear()

    def __del__(self) -> None:
        # A camera freed mid-render crashes SAPIEN; wait for a frame nobody collected.
        if getattr(self, "_pending", None) is not None:
            try:
                self.finish_render()
            except RuntimeError:
                log.warning("could not finish a pending render of scene %r", self.layout.name)

    def __enter__(self) -> Scene:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _check_pose(pose_xyyaw) -> tuple[float, float, float]:
    p = np.asarray(pose_xyyaw, dtype=np.float64)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise ValueError(f"pose must be a finite (3,) array (x_m, y_m, yaw_rad), got {pose_xyyaw!r}")
    return float(p[0]), float(p[1]), float(p[2])
