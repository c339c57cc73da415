"""Foxglove-viewable views of the bus: JSON messages of Foxglove's well-known schemas.

The schemas (``jsonschema`` encoding, written compactly after Foxglove's published definitions
of ``foxglove.Grid``, ``foxglove.CompressedImage``, ``foxglove.PoseInFrame`` and
``foxglove.SceneUpdate``) travel inside the MCAP file, so nothing is fetched at run time. Byte
fields are base64 strings (``contentEncoding: base64``), as Foxglove's JSON encoding expects.
Scene entities carry every primitive list Foxglove knows, empty where unused.

:class:`FoxgloveViews` turns decoded bus messages into these views: the occupancy map and the
semantic layer as grids (uint8 cells; an occupancy cell's uint8 is its int8 ROS value, so that
Foxglove's "map" colour mode shows -1 as unknown, as RViz does), the camera as JPEG, the robot
pose, the planned path and the travelled trajectory, anchors coloured by confidence, the goal,
the frontiers and the true doorways.
"""

from __future__ import annotations

import base64
import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from shared.grid import GridSpec
from shared.params import param

# ---------------------------------------------------------------------------- schemas
_NUM = {"type": "number"}
_STR = {"type": "string"}
_BOOL = {"type": "boolean"}
_UINT = {"type": "integer", "minimum": 0}
_BYTES = {"type": "string", "contentEncoding": "base64"}
_TIME = {"type": "object", "title": "time", "properties": {
    "sec": _UINT, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}
_DURATION = {"type": "object", "title": "duration", "properties": {
    "sec": {"type": "integer"}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}


def _obj(title: str, **props: Any) -> dict:
    return {"title": title, "type": "object", "properties": props}


def _array(items: dict) -> dict:
    return {"type": "array", "items": items}


def _enum(title: str, *names: str) -> dict:
    return {"title": title, "oneOf": [{"title": n, "const": i} for i, n in enumerate(names)]}


_VEC2 = _obj("foxglove.Vector2", x=_NUM, y=_NUM)
_VEC3 = _obj("foxglove.Vector3", x=_NUM, y=_NUM, z=_NUM)
_POINT3 = _obj("foxglove.Point3", x=_NUM, y=_NUM, z=_NUM)
_QUAT = _obj("foxglove.Quaternion", x=_NUM, y=_NUM, z=_NUM, w=_NUM)
_POSE = _obj("foxglove.Pose", position=_VEC3, orientation=_QUAT)
_COLOR = _obj("foxglove.Color", r=_NUM, g=_NUM, b=_NUM, a=_NUM)
_FIELD = _obj("foxglove.PackedElementField", name=_STR, offset=_UINT, type=_enum(
    "foxglove.NumericType", "UNKNOWN", "UINT8", "INT8", "UINT16", "INT16", "UINT32", "INT32",
    "FLOAT32", "FLOAT64"))
_SPHERE = _obj("foxglove.SpherePrimitive", pose=_POSE, size=_VEC3, color=_COLOR)
_CUBE = _obj("foxglove.CubePrimitive", pose=_POSE, size=_VEC3, color=_COLOR)
_LINE = _obj("foxglove.LinePrimitive", type=_enum("foxglove.LineType", "LINE_STRIP", "LINE_LOOP",
                                                  "LINE_LIST"),
             pose=_POSE, thickness=_NUM, scale_invariant=_BOOL, points=_array(_POINT3),
             color=_COLOR, colors=_array(_COLOR), indices=_array(_UINT))
_TEXT = _obj("foxglove.TextPrimitive", pose=_POSE, billboard=_BOOL, font_size=_NUM,
             scale_invariant=_BOOL, color=_COLOR, text=_STR)
_UNUSED = _array({"type": "object"})  # primitive kinds this project never draws
_ENTITY = _obj(
    "foxglove.SceneEntity", timestamp=_TIME, frame_id=_STR, id=_STR, lifetime=_DURATION,
    frame_locked=_BOOL, metadata=_array(_obj("foxglove.KeyValuePair", key=_STR, value=_STR)),
    arrows=_UNUSED, cubes=_array(_CUBE), spheres=_array(_SPHERE), cylinders=_UNUSED,
    lines=_array(_LINE), triangles=_UNUSED, texts=_array(_TEXT), models=_UNUSED)
_DELETION = _obj("foxglove.SceneEntityDeletion", timestamp=_TIME,
                 type=_enum("foxglove.SceneEntityDeletionType", "MATCHING_ID", "ALL"), id=_STR)

SCHEMAS: dict[str, dict] = {
    "foxglove.Grid": _obj("foxglove.Grid", timestamp=_TIME, frame_id=_STR, pose=_POSE,
                          column_count=_UINT, cell_size=_VEC2, row_stride=_UINT, cell_stride=_UINT,
                          fields=_array(_FIELD), data=_BYTES),
    "foxglove.CompressedImage": _obj("foxglove.CompressedImage", timestamp=_TIME, frame_id=_STR,
                                     data=_BYTES, format=_STR),
    "foxglove.PoseInFrame": _obj("foxglove.PoseInFrame", timestamp=_TIME, frame_id=_STR,
                                 pose=_POSE),
    "foxglove.SceneUpdate": _obj("foxglove.SceneUpdate", deletions=_array(_DELETION),
                                 entities=_array(_ENTITY)),
}

UINT8 = 1  # foxglove.NumericType
TRAJECTORY_SPACING_M = 0.05  # a pose joins the drawn trajectory once this far from the last one

# Channel topics of the views (the raw bus channels are named by their bus topic).
MAP, SEMANTIC, CAMERA, POSE, PATH, ANCHORS, GOAL, FRONTIERS = (
    "foxglove/map", "foxglove/semantic", "foxglove/camera", "foxglove/pose", "foxglove/path",
    "foxglove/anchors", "foxglove/goal", "foxglove/frontiers")
REACHABLE, DOORWAYS = "foxglove/ground_truth/reachable", "foxglove/ground_truth/doorways"


# ---------------------------------------------------------------------------- builders
def stamp(t_ns: int) -> dict:
    return {"sec": int(t_ns) // 1_000_000_000, "nsec": int(t_ns) % 1_000_000_000}


def pose(x: float, y: float, yaw: float = 0.0, z: float = 0.0) -> dict:
    """A foxglove.Pose in the x-y plane rotated by ``yaw`` radians about z."""
    return {"position": {"x": float(x), "y": float(y), "z": float(z)},
            "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}}


def color(r: float, g: float, b: float, a: float = 1.0) -> dict:
    return {"r": float(r), "g": float(g), "b": float(b), "a": float(a)}


def grid(values: np.ndarray, spec: GridSpec, t_ns: int, field: str, frame_id: str = "map") -> dict:
    """foxglove.Grid of uint8 ``values`` ``(rows, cols)`` (row = y) placed by ``spec``."""
    v = np.ascontiguousarray(values)
    if v.dtype != np.uint8 or v.shape != tuple(spec.shape):
        raise ValueError(f"grid values must be uint8 {tuple(spec.shape)}, got {v.dtype} {v.shape}")
    ox, oy = spec.origin_xy_m
    return {"timestamp": stamp(t_ns), "frame_id": frame_id, "pose": pose(ox, oy),
            "column_count": spec.cols,
            "cell_size": {"x": spec.resolution_m, "y": spec.resolution_m},
            "row_stride": spec.cols, "cell_stride": 1,
            "fields": [{"name": field, "offset": 0, "type": UINT8}],
            "data": base64.b64encode(v.tobytes()).decode("ascii")}


def compressed_image(rgb: np.ndarray, t_ns: int, quality: int, frame_id: str = "camera") -> dict:
    """foxglove.CompressedImage: JPEG of an RGB uint8 ``(h, w, 3)`` image."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(np.asarray(rgb), cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding of the camera image failed")
    return {"timestamp": stamp(t_ns), "frame_id": frame_id, "format": "jpeg",
            "data": base64.b64encode(buf.tobytes()).decode("ascii")}


def pose_in_frame(pose_xyyaw: np.ndarray, t_ns: int, frame_id: str = "map") -> dict:
    x, y, yaw = (float(v) for v in pose_xyyaw)
    return {"timestamp": stamp(t_ns), "frame_id": frame_id, "pose": pose(x, y, yaw)}


def entity(entity_id: str, t_ns: int, *, spheres: list | None = None, cubes: list | None = None,
           lines: list | None = None, texts: list | None = None, metadata: dict | None = None,
           frame_id: str = "map") -> dict:
    """foxglove.SceneEntity (replaces any earlier entity of the same id on its topic)."""
    return {"timestamp": stamp(t_ns), "frame_id": frame_id, "id": entity_id,
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False,
            "metadata": [{"key": k, "value": str(v)} for k, v in (metadata or {}).items()],
            "arrows": [], "cubes": cubes or [], "spheres": spheres or [], "cylinders": [],
            "lines": lines or [], "triangles": [], "texts": texts or [], "models": []}


def scene_update(entities: list[dict], deletions: list[dict] | None = None) -> dict:
    return {"deletions": deletions or [], "entities": entities}


def delete(entity_id: str, t_ns: int) -> dict:
    return {"timestamp": stamp(t_ns), "type": 0, "id": entity_id}


def sphere(x: float, y: float, diameter_m: float, c: dict, z: float = 0.0) -> dict:
    d = float(diameter_m)
    return {"pose": pose(x, y, 0.0, z), "size": {"x": d, "y": d, "z": d}, "color": c}


def line_strip(xy: np.ndarray, thickness_m: float, c: dict, z: float = 0.0) -> dict:
    pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    return {"type": 0, "pose": pose(0.0, 0.0), "thickness": float(thickness_m),
            "scale_invariant": False,
            "points": [{"x": float(px), "y": float(py), "z": z} for px, py in pts],
            "color": c, "colors": [], "indices": []}


def confidence_color(q: float, alpha: float = 1.0) -> dict:
    """Red at confidence 0 to green at 1."""
    q = min(max(float(q), 0.0), 1.0)
    return color(1.0 - q, q, 0.0, alpha)


# ---------------------------------------------------------------------------- views
@dataclass(frozen=True)
class FoxgloveParams:
    """Which Foxglove views the recorder writes beside the raw bus messages, and how often."""

    enabled: bool = param(True, "write the Foxglove JSON views at all")
    map_period_s: float = param(
        1.0, "sim time between map and semantic grids (full grids are large)",
        source="doorway-explorer")
    trajectory_period_s: float = param(
        1.0, "sim time between snapshots of the travelled trajectory", source="doorway-explorer")
    jpeg_quality: int = param(80, "JPEG quality of the camera view (0..100)", source="OpenCV")

    def __post_init__(self) -> None:
        if not 0 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be in 0..100, got {self.jpeg_quality}")
        if self.map_period_s < 0 or self.trajectory_period_s < 0:
            raise ValueError("map_period_s and trajectory_period_s must be >= 0")


View = tuple[str, str, dict]  # (channel topic, schema name, JSON object)


class FoxgloveViews:
    """Decoded bus messages in, Foxglove view messages out (see the module docstring)."""

    def __init__(self, params: FoxgloveParams | None = None):
        self.params = params if params is not None else FoxgloveParams()
        self._next_map_s = -math.inf
        self._next_semantic_s = -math.inf
        self._next_traj_s = -math.inf
        self._trajectory: list[tuple[float, float]] = []
        self._last_plan: bytes | None = None
        self._had_goal = False

    def ground_truth(self, spec: GridSpec, reachable: np.ndarray, doorways_xy: np.ndarray,
                     t_ns: int = 0) -> list[View]:
        """The static views of an episode: the reachable area and the true doorways."""
        doors = np.asarray(doorways_xy, dtype=np.float64).reshape(-1, 2)
        spheres = [sphere(x, y, 0.3, color(0.2, 0.4, 1.0, 0.6)) for x, y in doors]
        return [
            (REACHABLE, "foxglove.Grid",
             grid(np.asarray(reachable).astype(np.uint8) * 100, spec, t_ns, "reachable")),
            (DOORWAYS, "foxglove.SceneUpdate",
             scene_update([entity("doorways", t_ns, spheres=spheres,
                                  metadata={"count": len(doors)})])),
        ]

    def on_message(self, topic: str, msg: Any, t_ns: int) -> list[View]:
        if not self.params.enabled:
            return []
        handler = getattr(self, "_" + topic.replace("/", "_"), None)
        return handler(msg, t_ns) if handler is not None else []

    # One method per bus topic, named after it.
    def _sim_frame(self, msg: Any, t_ns: int) -> list[View]:
        out: list[View] = [(POSE, "foxglove.PoseInFrame", pose_in_frame(msg.pose_xyyaw, t_ns))]
        t = msg.header.sim_time_s
        x, y = float(msg.pose_xyyaw[0]), float(msg.pose_xyyaw[1])
        if not self._trajectory or math.dist(self._trajectory[-1], (x, y)) >= TRAJECTORY_SPACING_M:
            self._trajectory.append((x, y))
        if t >= self._next_traj_s:
            self._next_traj_s = t + self.params.trajectory_period_s
            out.append((PATH, "foxglove.SceneUpdate", scene_update([entity(
                "trajectory", t_ns, lines=[line_strip(np.array(self._trajectory), 0.03,
                                                      color(0.1, 0.6, 1.0))])])))
        return out

    def _sim_rgbd(self, msg: Any, t_ns: int) -> list[View]:
        return [(CAMERA, "foxglove.CompressedImage",
                 compressed_image(msg.rgb, t_ns, self.params.jpeg_quality))]

    def _map_occupancy(self, msg: Any, t_ns: int) -> list[View]:
        t = msg.header.sim_time_s
        if t < self._next_map_s:
            return []
        self._next_map_s = t + self.params.map_period_s
        spec = GridSpec(tuple(msg.origin_xy_m), msg.resolution_m, tuple(msg.grid.shape))
        return [(MAP, "foxglove.Grid",
                 grid(np.asarray(msg.grid).view(np.uint8), spec, t_ns, "occupancy"))]

    def _map_semantic(self, msg: Any, t_ns: int) -> list[View]:
        t = msg.header.sim_time_s
        if t < self._next_semantic_s:
            return []
        self._next_semantic_s = t + self.params.map_period_s
        spec = GridSpec(tuple(msg.origin_xy_m), msg.resolution_m, tuple(msg.grid.shape))
        return [(SEMANTIC, "foxglove.Grid", grid(np.asarray(msg.grid), spec, t_ns, "support"))]

    def _nav_status(self, msg: Any, t_ns: int) -> list[View]:
        path = np.ascontiguousarray(msg.path_xy, dtype=np.float64)
        key = path.tobytes()
        if key == self._last_plan:
            return []
        self._last_plan = key
        return [(PATH, "foxglove.SceneUpdate", scene_update([entity(
            "plan", t_ns, lines=[line_strip(path, 0.04, color(1.0, 0.5, 0.0), z=0.01)],
            metadata={"goal_id": msg.goal_id, "state": msg.state})]))]

    def _anchors_state(self, msg: Any, t_ns: int) -> list[View]:
        p = np.asarray(msg.p_xy, dtype=np.float64).reshape(-1, 2)
        spheres = [sphere(x, y, 0.25 if a else 0.12, confidence_color(q, 1.0 if a else 0.35), z=0.1)
                   for (x, y), q, a in zip(p, np.asarray(msg.q), np.asarray(msg.active))]
        return [(ANCHORS, "foxglove.SceneUpdate", scene_update([entity(
            "anchors", t_ns, spheres=spheres,
            metadata={"anchors": len(p), "active": int(np.count_nonzero(msg.active))})]))]

    def _scheduler_goal(self, msg: Any, t_ns: int) -> list[View]:
        if msg.state != "goal":
            if not self._had_goal:
                return []
            self._had_goal = False
            return [(GOAL, "foxglove.SceneUpdate", scene_update([], [delete("goal", t_ns)]))]
        self._had_goal = True
        x, y = msg.point_xy
        return [(GOAL, "foxglove.SceneUpdate", scene_update([entity(
            "goal", t_ns, spheres=[sphere(x, y, 0.3, color(0.9, 0.1, 0.9), z=0.15)],
            metadata={"goal_id": msg.goal_id, "utility": msg.utility, "anchor": msg.anchor})]))]

    def _scheduler_frontiers(self, msg: Any, t_ns: int) -> list[View]:
        c = np.asarray(msg.centroids_xy, dtype=np.float64).reshape(-1, 2)
        spheres = [sphere(x, y, 0.15, color(1.0, 0.9, 0.0, 0.8)) for x, y in c]
        return [(FRONTIERS, "foxglove.SceneUpdate",
                 scene_update([entity("frontiers", t_ns, spheres=spheres)]))]
