"""Foxglove-viewable views of the bus: JSON messages of Foxglove's published schemas, shaped as
a ROS user expects them (REP-103 axes, REP-105 frames, the usual topic names).

Schemas: the ``foxglove.*`` JSON schemas are Foxglove's own, read from the npm package
``@foxglove/schemas`` vendored unmodified in ``foxglove_schemas/`` (MIT, see its README), and
travel inside the MCAP file and the live server's advertisements, so nothing is fetched at run
time. Two channels carry schemas of this project (:data:`CUSTOM_SCHEMAS`): ``/cmd_vel`` (a
twist in ``base_link``) and ``/doorway/metrics`` (running metrics for Plot panels, e.g.
``/doorway/metrics.coverage``). Byte fields are base64 strings (``contentEncoding: base64``), as
Foxglove's JSON encoding expects. JSON has no infinity: a lidar beam without a return (``+inf``
on the bus, as ROS) reads 0 in ``/scan``.

Frames: ``map`` -> ``odom`` (identity: the sim's odometry is the robot's only pose estimate; a
SLAM service would publish this correction) -> ``base_link`` (``sim/frame.odom_xyyaw``, the
pose the mapping integrates scans at, so the scan overlays the map), and, static,
``base_link`` -> ``base_scan`` (the lidar) and ``base_link`` -> ``camera_link`` ->
``camera_optical_frame`` (z forward, x right, y down), mounted as the sim's sensor params say.
``/robot_pose`` is the sim's true pose in ``map`` (the ground truth; equal to the odometry
unless the sim's odometry drifts).

:class:`FoxgloveViews` turns decoded bus messages into these views (channel topic, schema
name, JSON object): see :data:`TOPICS`. The occupancy map and the semantic layer are grids of
uint8 cells, at most every ``map_period_s`` and only when changed; an occupancy cell holds its
int8 ROS value as uint8 (-1 = 255) and its colour in RViz's "map" scheme as rgba fields
(:func:`occupancy_cells`), which the viewers' "RGBA fields" colour mode draws as RViz does.
"""

from __future__ import annotations

import base64
import functools
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from services.mapping.synthetic_depth import R_MOUNT_CV
from shared.grid import GridSpec
from shared.params import Params, param
from sim_bridge.sensors import SensorParams

# ---------------------------------------------------------------------------- schemas
SCHEMA_FILE = Path(__file__).with_name("foxglove_schemas") / "index.js"
_EXPORT = re.compile(r"^exports\.(\w+) = (?=\{)", re.M)


@functools.cache
def foxglove_schemas() -> dict[str, dict]:
    """Foxglove's JSON schemas by name (``"foxglove.Grid"`` ...), from the vendored
    ``@foxglove/schemas`` file: every ``exports.X = {...};`` there is a JSON object literal."""
    src = SCHEMA_FILE.read_text()
    decoder = json.JSONDecoder()
    out = {}
    for m in _EXPORT.finditer(src):
        obj, _ = decoder.raw_decode(src, m.end())
        out[obj["title"]] = obj
    if "foxglove.Grid" not in out:
        raise ValueError(f"{SCHEMA_FILE} holds no foxglove.Grid schema: not @foxglove/schemas?")
    return out


_NUM = {"type": "number"}
_VEC3 = {"type": "object", "properties": {"x": _NUM, "y": _NUM, "z": _NUM},
         "required": ["x", "y", "z"]}
_TIME = {"type": "object", "properties": {
    "sec": {"type": "integer", "minimum": 0},
    "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
    "required": ["sec", "nsec"]}
CUSTOM_SCHEMAS: dict[str, dict] = {
    "doorway.Twist": {
        "title": "doorway.Twist", "type": "object",
        "description": "nav/cmd_vel as a ROS geometry_msgs/TwistStamped: velocity of base_link in "
                       "base_link (m/s, rad/s)",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "linear": _VEC3,
                       "angular": _VEC3, "goal_id": {"type": "integer"}},
        "required": ["timestamp", "frame_id", "linear", "angular"]},
    "doorway.Metrics": {
        "title": "doorway.Metrics", "type": "object",
        "description": "the recorder's running episode metrics (services/recorder/metrics.py)",
        "properties": {"timestamp": _TIME, "tick": {"type": "integer"}, "coverage": _NUM,
                       "path_length_m": _NUM, "collisions": {"type": "integer"},
                       "goals_succeeded": {"type": "integer"}, "goals_aborted": {"type": "integer"},
                       "activation_ratio": _NUM, "anchors": {"type": "integer"},
                       "anchors_active": {"type": "integer"}, "anchors_matched": {"type": "integer"},
                       "anchor_q_max": _NUM},
        "required": ["timestamp", "coverage", "anchors_active", "anchor_q_max"]},
}


def schema(name: str) -> dict:
    """The JSON schema of a view channel's schema ``name``."""
    return CUSTOM_SCHEMAS[name] if name in CUSTOM_SCHEMAS else foxglove_schemas()[name]


# ---------------------------------------------------------------------------- JSON
# Most views are small and go through json.dumps as they are. A few values are costly to
# write that way and cheap to know as JSON text: a grid's megabyte of base64 (json.dumps scans
# it for characters to escape), a scan's 360 readings, a trajectory that only grows, spheres
# that differ only in position. Those values carry their text (Base64Text, EncodedList), and
# the dicts and lists above them are marked (Composite, CompositeList) so that to_json knows
# where to look; every other value is still written by json.dumps, so the bytes are the same.
_SEPARATORS = (",", ":")
# What json.dumps(value, separators=_SEPARATORS, allow_nan=False) builds for every call, built
# once: a view's JSON is a few microseconds, and making the encoder was one of them.
_dumps = json.JSONEncoder(separators=_SEPARATORS, allow_nan=False).encode


class Base64Text(str):
    """A str of base64 characters only (``A-Z a-z 0-9 + / =``), made by :func:`base64_text`:
    its JSON is the string between quotes, nothing to escape. ``ascii`` holds the same
    characters as bytes, which to_json copies straight into its output (a megabyte for a map:
    each temporary copy of that size cost more than the copy itself, in fresh pages)."""

    ascii: bytes


def base64_text(data: bytes | memoryview | np.ndarray) -> Base64Text:
    """Base64 of the bytes of ``data`` (a C-contiguous array is read in place, not copied)."""
    raw = base64.b64encode(data)
    text = Base64Text(raw.decode("ascii"))
    text.ascii = raw
    return text


class EncodedList(list):
    """A list that carries ``json``, exactly what ``json.dumps`` writes for it. Views are not
    changed once made, so the text does not go stale."""

    __slots__ = ("json",)

    def __init__(self, items: list, text: str):
        super().__init__(items)
        self.json = text


class Composite(dict):
    """A view dict with a value, here or deeper, that carries its JSON text."""

    __slots__ = ()


class CompositeList(list):
    """A list with an item, here or deeper, that carries its JSON text."""

    __slots__ = ()


_CARRIERS = frozenset({Base64Text, EncodedList, Composite, CompositeList})


def composite(d: dict) -> dict:
    """``d`` marked :class:`Composite` when one of its values carries JSON text, else ``d``."""
    return Composite(d) if not _CARRIERS.isdisjoint(map(type, d.values())) else d


def composite_list(items: list) -> list:
    """``items`` marked :class:`CompositeList` when one carries JSON text, else ``items``."""
    return CompositeList(items) if not _CARRIERS.isdisjoint(map(type, items)) else items


def _key(k: Any) -> bytes:
    if not isinstance(k, str):  # json.dumps would write 1 for the key 1; views have none
        raise TypeError(f"view keys must be strings, got {k!r}")
    return json.dumps(k).encode() + b":"


def _write(value: Any, out: list[bytes]) -> None:
    """Append the JSON of ``value`` (as ``json.dumps`` with compact separators writes it) to
    ``out`` in pieces, joined once at the end: no temporary copy of a large value.

    In a marked dict or list, each run of plain values goes through one ``json.dumps`` (of a
    dict or list of that run, its brackets cut off): a call per value cost more than the
    splicing saved.
    """
    t = type(value)
    if t is Base64Text:
        out += (b'"', getattr(value, "ascii", None) or value.encode("ascii"), b'"')
    elif t is EncodedList:
        out.append(value.json.encode())
    elif t is Composite:
        out.append(b"{")
        first, run = len(out), {}
        for k, v in value.items():
            if type(v) in _CARRIERS:
                if run:
                    _item(out, first, _dumps(run)[1:-1].encode())
                    run = {}
                _item(out, first, _key(k))
                _write(v, out)
            else:
                run[k] = v
        if run:
            _item(out, first, _dumps(run)[1:-1].encode())
        out.append(b"}")
    elif t is CompositeList:
        out.append(b"[")
        first, run = len(out), []
        for v in value:
            if type(v) in _CARRIERS:
                if run:
                    _item(out, first, _dumps(run)[1:-1].encode())
                    run = []
                _item(out, first, b"")
                _write(v, out)
            else:
                run.append(v)
        if run:
            _item(out, first, _dumps(run)[1:-1].encode())
        out.append(b"]")
    else:
        out.append(_dumps(value).encode())


def _item(out: list[bytes], first: int, piece: bytes) -> None:
    """Start the next item of the container whose first item is at ``out[first]``."""
    if len(out) > first:
        out.append(b",")
    out.append(piece)


def to_json(obj: dict) -> bytes:
    """A view message as written to the MCAP file and sent live: compact JSON, byte for byte
    ``json.dumps(obj, separators=(",", ":"), allow_nan=False)``, with the values that carry
    their JSON text spliced in."""
    if type(obj) is not Composite:
        return _dumps(obj).encode()
    out: list[bytes] = []
    _write(obj, out)
    return b"".join(out)


# _MM_TEXT[k] is the JSON of k / 1000 (float64 division, as np.round(x, 3) divides): a reading
# rounded to millimetres is looked up, not formatted. Grown on demand up to _MM_TEXT_MAX;
# anything beyond, or negative, is left to json.
_MM_TEXT_MAX = 1_000_000  # 1 km in millimetres
_MM_TEXT = np.array([repr(v) for v in (np.arange(4096) / 1000.0).tolist()], dtype=object)


def _mm_text(n: int) -> np.ndarray:
    """The JSON texts of ``k / 1000`` for ``k`` in ``0 .. n - 1`` (object array, ``n`` at
    most ``_MM_TEXT_MAX``; it may hold more)."""
    global _MM_TEXT
    if n > len(_MM_TEXT):
        size = min(max(n, 2 * len(_MM_TEXT)), _MM_TEXT_MAX)
        _MM_TEXT = np.array([repr(v) for v in (np.arange(size) / 1000.0).tolist()], dtype=object)
    return _MM_TEXT


def millimetre_floats(v: np.ndarray) -> list[float]:
    """``v`` ``(n,)`` float64 as a list of floats: an :class:`EncodedList` when every value is
    ``k / 1000`` for an integer ``0 <= k < 10**6`` (as ``np.round(x, 3)`` gives; checked bit
    for bit), a plain list otherwise."""
    values = v.tolist()
    if v.ndim != 1 or v.dtype != np.float64 or not v.size:
        return values
    # + 0.0 turns rint's -0.0 into 0.0, so a value -0.0 (written "-0.0") fails the check.
    k = np.rint(v * 1000.0) + 0.0
    if not (k.min() >= 0 and k.max() < _MM_TEXT_MAX
            and ((k / 1000.0).view(np.int64) == v.view(np.int64)).all()):
        return values
    ki = k.astype(np.intp)
    return EncodedList(values, "[" + ",".join(_mm_text(int(ki.max()) + 1)[ki].tolist()) + "]")


UINT8 = 1  # foxglove.NumericType
TRAJECTORY_SPACING_M = 0.05  # a pose joins the drawn trajectory once this far from the last one
MM = 3  # decimals of a drawn position: the sim's sensors are no finer than millimetres

# Frames (REP-105 names).
MAP_FRAME, ODOM_FRAME, BASE_FRAME = "map", "odom", "base_link"
SCAN_FRAME, CAMERA_FRAME, OPTICAL_FRAME = "base_scan", "camera_link", "camera_optical_frame"

# View channel topics (the raw bus channels are named by their bus topic, without a slash).
TF, TF_STATIC, SCAN, POSE = "/tf", "/tf_static", "/scan", "/robot_pose"
CAMERA, DEPTH, CALIBRATION = "/camera/image/compressed", "/camera/depth", "/camera/calibration"
MAP, SEMANTIC, PLAN, TRAJECTORY = "/map", "/semantic", "/plan", "/trajectory"
ANCHORS, GOAL, FRONTIERS, CMD_VEL, METRICS = "/anchors", "/goal", "/frontiers", "/cmd_vel", "/doorway/metrics"
REACHABLE, DOORWAYS = "/ground_truth/reachable", "/ground_truth/doorways"
TOPICS: dict[str, str] = {
    TF: "foxglove.FrameTransforms", TF_STATIC: "foxglove.FrameTransforms",
    SCAN: "foxglove.LaserScan", POSE: "foxglove.PoseInFrame",
    CAMERA: "foxglove.CompressedImage", DEPTH: "foxglove.RawImage",
    CALIBRATION: "foxglove.CameraCalibration", MAP: "foxglove.Grid", SEMANTIC: "foxglove.Grid",
    PLAN: "foxglove.SceneUpdate", TRAJECTORY: "foxglove.SceneUpdate",
    ANCHORS: "foxglove.SceneUpdate", GOAL: "foxglove.SceneUpdate",
    FRONTIERS: "foxglove.SceneUpdate", CMD_VEL: "doorway.Twist", METRICS: "doorway.Metrics",
    REACHABLE: "foxglove.Grid", DOORWAYS: "foxglove.SceneUpdate",
}
CAMERA_TOPICS = (CAMERA, DEPTH, CALIBRATION)


# ---------------------------------------------------------------------------- builders
def stamp(t_ns: int) -> dict:
    return {"sec": int(t_ns) // 1_000_000_000, "nsec": int(t_ns) % 1_000_000_000}


def quaternion(x: float = 0.0, y: float = 0.0, z: float = 0.0, w: float = 1.0) -> dict:
    return {"x": float(x), "y": float(y), "z": float(z), "w": float(w)}


def yaw_quaternion(yaw: float) -> dict:
    return quaternion(z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def quaternion_of(R: np.ndarray) -> dict:
    """The unit quaternion of a ``(3, 3)`` rotation matrix (Shepperd's method, w >= 0)."""
    m = np.asarray(R, dtype=np.float64)
    tr = float(np.trace(m))
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4)
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        v = [0.0, 0.0, 0.0]
        v[i], v[j], v[k] = s / 4, (m[j, i] + m[i, j]) / s, (m[k, i] + m[i, k]) / s
        q = (*v, (m[k, j] - m[j, k]) / s)
    if q[3] < 0:
        q = tuple(-c for c in q)
    return quaternion(*q)


def vec3(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> dict:
    return {"x": round(float(x), 6), "y": round(float(y), 6), "z": round(float(z), 6)}


def pose(x: float, y: float, yaw: float = 0.0, z: float = 0.0) -> dict:
    """A foxglove.Pose in the x-y plane rotated by ``yaw`` radians about z."""
    return {"position": vec3(x, y, z), "orientation": yaw_quaternion(yaw)}


def color(r: float, g: float, b: float, a: float = 1.0) -> dict:
    return {"r": float(r), "g": float(g), "b": float(b), "a": float(a)}


def frame_transform(parent: str, child: str, t_ns: int, translation: dict | None = None,
                    rotation: dict | None = None) -> dict:
    """foxglove.FrameTransform: the pose of ``child`` in ``parent``."""
    return {"timestamp": stamp(t_ns), "parent_frame_id": parent, "child_frame_id": child,
            "translation": translation or vec3(), "rotation": rotation or quaternion()}


def static_transforms(sensors: SensorParams, t_ns: int = 0) -> dict:
    """foxglove.FrameTransforms of the sensor mounts: the lidar's scan plane above the robot
    centre, the camera's optical centre ahead of it and above the floor (``sensors``: the sim's
    section ``sim.sensors``), and the optical axes of OpenCV (the sim's ``R_MOUNT_CV``)."""
    cam, lidar = sensors.camera, sensors.lidar
    return {"transforms": [
        frame_transform(BASE_FRAME, SCAN_FRAME, t_ns, vec3(z=lidar.height_m)),
        frame_transform(BASE_FRAME, CAMERA_FRAME, t_ns, vec3(x=cam.forward_m, z=cam.height_m)),
        frame_transform(CAMERA_FRAME, OPTICAL_FRAME, t_ns, rotation=quaternion_of(R_MOUNT_CV)),
    ]}


def grid(values: np.ndarray, spec: GridSpec, t_ns: int, field: str | tuple[str, ...],
         frame_id: str = MAP_FRAME) -> dict:
    """foxglove.Grid of uint8 ``values`` placed by ``spec``: ``(rows, cols)`` (row = y) for one
    field, ``(rows, cols, k)`` for ``k`` fields named by ``field``, interleaved per cell."""
    v = np.ascontiguousarray(values)
    names = (field,) if isinstance(field, str) else tuple(field)
    want = tuple(spec.shape) if len(names) == 1 else (*spec.shape, len(names))
    if v.dtype != np.uint8 or v.shape != want:
        raise ValueError(f"grid values must be uint8 {want}, got {v.dtype} {v.shape}")
    ox, oy = spec.origin_xy_m
    k = len(names)
    return composite({
        "timestamp": stamp(t_ns), "frame_id": frame_id, "pose": pose(ox, oy),
        "column_count": spec.cols, "cell_size": {"x": spec.resolution_m, "y": spec.resolution_m},
        "row_stride": spec.cols * k, "cell_stride": k,
        "fields": [{"name": n, "offset": i, "type": UINT8} for i, n in enumerate(names)],
        "data": base64_text(v)})


# RViz's "map" colour scheme for a ROS occupancy value: 0 (free) white to 100 (occupied)
# black, -1 (unknown) grey-green. Foxglove and Lichtblick colour a foxglove.Grid by gradient
# (which clamps unknown, 255 as uint8, to the occupied end) or by rgba fields, so the map view
# carries these colours beside the value (OCCUPANCY_FIELDS; deploy/foxglove/layout.json).
_MAP_LUT = np.zeros((256, 4), np.uint8)
_MAP_LUT[:101, :3] = np.round(255 - 2.55 * np.arange(101))[:, None].astype(np.uint8)
_MAP_LUT[101:] = (255, 0, 255, 255)  # not a ROS occupancy value: loud
_MAP_LUT[255] = (112, 137, 134, 255)  # -1 as uint8
_MAP_LUT[:101, 3] = 255
OCCUPANCY_FIELDS = ("occupancy", "red", "green", "blue", "alpha")
# The five bytes of a cell (value, red, green, blue, alpha) of each uint8 value, as one 5-byte
# record: one gather of records is a tenth of the time of gathering the colours as (n, 4) rows
# and joining the value to them.
_CELL_LUT = np.ascontiguousarray(np.concatenate(
    [np.arange(256, dtype=np.uint8)[:, None], _MAP_LUT], axis=1)).view("V5").reshape(256)


def occupancy_cells(occ_int8: np.ndarray) -> np.ndarray:
    """``(rows, cols, 5)`` uint8 of an int8 ROS occupancy grid ``(rows, cols)``: the value (as
    uint8, -1 = 255) and its RViz map colour as red, green, blue, alpha."""
    v = np.ascontiguousarray(occ_int8).view(np.uint8)
    return _CELL_LUT.take(v).view(np.uint8).reshape(*v.shape, 5)


def compressed_image(rgb: np.ndarray, t_ns: int, quality: int,
                     frame_id: str = OPTICAL_FRAME) -> dict:
    """foxglove.CompressedImage: JPEG of an RGB uint8 ``(h, w, 3)`` image."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(np.asarray(rgb), cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding of the camera image failed")
    return composite({"timestamp": stamp(t_ns), "frame_id": frame_id, "format": "jpeg",
                      "data": base64_text(buf)})


def depth_image(depth_m: np.ndarray, t_ns: int, stride: int = 1,
                frame_id: str = OPTICAL_FRAME) -> dict:
    """foxglove.RawImage ``16UC1``: depth in millimetres (ROS's depth-image convention, 0 =
    invalid, as on the bus), every ``stride``-th pixel of every ``stride``-th row."""
    d = np.asarray(depth_m, dtype=np.float64)[::stride, ::stride]
    mm = np.where(np.isfinite(d) & (d > 0), np.clip(np.round(d * 1000.0), 0, 65535), 0)
    img = np.ascontiguousarray(mm.astype("<u2"))
    h, w = img.shape
    return composite({"timestamp": stamp(t_ns), "frame_id": frame_id, "width": w, "height": h,
                      "encoding": "16UC1", "step": 2 * w, "data": base64_text(img)})


def camera_calibration(K: np.ndarray, width: int, height: int, t_ns: int,
                       frame_id: str = OPTICAL_FRAME) -> dict:
    """foxglove.CameraCalibration of an undistorted pinhole camera with OpenCV intrinsics
    ``K`` ``(3, 3)``: R is identity and P = [K | 0], as ROS's camera_info for a mono camera."""
    k = np.asarray(K, dtype=np.float64).reshape(3, 3)
    P = np.hstack([k, np.zeros((3, 1))])
    return {"timestamp": stamp(t_ns), "frame_id": frame_id, "width": int(width),
            "height": int(height), "distortion_model": "plumb_bob", "D": [0.0] * 5,
            "K": k.ravel().tolist(), "R": np.eye(3).ravel().tolist(), "P": P.ravel().tolist()}


def laser_scan(ranges_m: np.ndarray, angle_min_rad: float, increment_rad: float, t_ns: int,
               frame_id: str = SCAN_FRAME) -> dict:
    """foxglove.LaserScan: beam ``i`` at ``angle_min + i * increment`` (so ``end_angle`` is the
    last beam's angle); readings rounded to millimetres, non-finite ones (no return, too
    close) as 0, since JSON has no infinity."""
    r = np.asarray(ranges_m, dtype=np.float64).reshape(-1)
    r = np.where(np.isfinite(r), np.round(r, MM), 0.0)
    n = len(r)
    return composite({"timestamp": stamp(t_ns), "frame_id": frame_id, "pose": pose(0.0, 0.0),
                      "start_angle": float(angle_min_rad),
                      "end_angle": float(angle_min_rad + max(n - 1, 0) * increment_rad),
                      "ranges": millimetre_floats(r), "intensities": []})


def pose_in_frame(pose_xyyaw: np.ndarray, t_ns: int, frame_id: str = MAP_FRAME) -> dict:
    x, y, yaw = (float(v) for v in pose_xyyaw)
    return {"timestamp": stamp(t_ns), "frame_id": frame_id, "pose": pose(x, y, yaw)}


def twist(v_mps: float, w_rps: float, t_ns: int, goal_id: int = -1) -> dict:
    """doorway.Twist: a differential drive's command in ``base_link`` (x forward, yaw rate)."""
    return {"timestamp": stamp(t_ns), "frame_id": BASE_FRAME, "linear": vec3(x=v_mps),
            "angular": vec3(z=w_rps), "goal_id": int(goal_id)}


def entity(entity_id: str, t_ns: int, *, spheres: list | None = None, cubes: list | None = None,
           lines: list | None = None, texts: list | None = None, metadata: dict | None = None,
           frame_id: str = MAP_FRAME) -> dict:
    """foxglove.SceneEntity (replaces any earlier entity of the same id on its topic)."""
    return composite({
        "timestamp": stamp(t_ns), "frame_id": frame_id, "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False,
        "metadata": [{"key": k, "value": str(v)} for k, v in (metadata or {}).items()],
        "arrows": [], "cubes": cubes or [], "spheres": spheres or [], "cylinders": [],
        "lines": composite_list(lines or []), "triangles": [], "texts": texts or [],
        "models": []})


def scene_update(entities: list[dict], deletions: list[dict] | None = None) -> dict:
    return composite({"deletions": deletions or [], "entities": composite_list(entities)})


def delete(entity_id: str, t_ns: int) -> dict:
    return {"timestamp": stamp(t_ns), "type": 0, "id": entity_id}


def sphere(x: float, y: float, diameter_m: float, c: dict, z: float = 0.0) -> dict:
    d = float(diameter_m)
    return {"pose": pose(x, y, 0.0, z), "size": {"x": d, "y": d, "z": d}, "color": c}


_AT_X, _AT_Y = "\x00x\x00", "\x00y\x00"  # stand-ins no view string holds (json writes \u0000)


def spheres(xy: np.ndarray, diameter_m: float, c: dict, z: float = 0.0) -> list[dict]:
    """:func:`sphere` at each row of ``xy`` ``(n, 2)`` (metres), all of one size and colour.

    The JSON of such spheres differs only in the two position numbers, so it is written from
    one template, the JSON of a sphere whose x and y are stand-ins, cut at them (an
    :class:`EncodedList`); the numbers are the rounded floats :func:`sphere` holds, written
    as json writes floats. With a non-finite position the plain list is returned (json then
    refuses it, as it always did).
    """
    items = [sphere(x, y, diameter_m, c, z)
             for x, y in np.asarray(xy, dtype=np.float64).reshape(-1, 2).tolist()]
    if not items:
        return items
    head, mid, tail = _sphere_template(diameter_m, c, z)
    texts = []
    for item in items:
        p = item["pose"]["position"]
        px, py = p["x"], p["y"]
        if not (math.isfinite(px) and math.isfinite(py)):
            return items
        texts.append(head + float.__repr__(px) + mid + float.__repr__(py) + tail)
    return EncodedList(items, "[" + ",".join(texts) + "]")


# Templates by what their JSON depends on: frontiers come every tick in one size and colour.
_SPHERE_TEMPLATES: dict[tuple, tuple[str, str, str]] = {}


def _sphere_template(diameter_m: float, c: dict, z: float) -> tuple[str, str, str]:
    """The JSON of ``sphere(x, y, diameter_m, c, z)`` cut where x and y go."""
    # Keyed by type and repr, not value: 0.0 == -0.0 and 1 == 1.0, but json writes them apart.
    key = (type(diameter_m), repr(diameter_m), type(z), repr(z), repr(c),
           tuple(map(type, c.values())))
    parts = _SPHERE_TEMPLATES.get(key)
    if parts is None:
        model = sphere(0.0, 0.0, diameter_m, c, z)
        model["pose"]["position"].update(x=_AT_X, y=_AT_Y)
        head, rest = _dumps(model).split(json.dumps(_AT_X))
        mid, tail = rest.split(json.dumps(_AT_Y))
        if len(_SPHERE_TEMPLATES) >= 64:  # bounded, whatever callers pass
            _SPHERE_TEMPLATES.clear()
        parts = _SPHERE_TEMPLATES[key] = (head, mid, tail)
    return parts


def strip_points(xy: np.ndarray, z: float = 0.0) -> list[dict]:
    """The points of a line strip through ``xy`` ``(n, 2)`` metres (rounded to millimetres)."""
    pts = np.round(np.asarray(xy, dtype=np.float64).reshape(-1, 2), MM)
    return [{"x": px, "y": py, "z": z} for px, py in pts.tolist()]


def line_strip(xy: np.ndarray, thickness_m: float, c: dict, z: float = 0.0) -> dict:
    return line_strip_of(strip_points(xy, z), thickness_m, c)


def line_strip_of(points: list[dict], thickness_m: float, c: dict) -> dict:
    """foxglove.LinePrimitive, a line strip through ``points`` (:func:`strip_points`)."""
    return composite({"type": 0, "pose": pose(0.0, 0.0), "thickness": float(thickness_m),
                      "scale_invariant": False, "points": points, "color": c, "colors": [],
                      "indices": []})


def confidence_color(q: float, alpha: float = 1.0) -> dict:
    """Red at confidence 0 to green at 1."""
    q = min(max(float(q), 0.0), 1.0)
    return color(1.0 - q, q, 0.0, alpha)


# ---------------------------------------------------------------------------- views
@dataclass(frozen=True)
class FoxgloveParams(Params):
    """Which Foxglove views the recorder writes beside the raw bus messages, and how often."""

    enabled: bool = param(True, "write the Foxglove JSON views into the log at all (the live "
                                "server, recorder.live, gets them either way)")
    map_period_s: float = param(
        1.0, "least sim time between two map (and two semantic) grids; a grid equal to the last "
        "one written is skipped (full grids are large)", source="doorway-explorer", finite=True, ge=0)
    trajectory_period_s: float = param(
        1.0, "sim time between snapshots of the travelled trajectory", source="doorway-explorer",
        finite=True, ge=0)
    jpeg_quality: int = param(80, "JPEG quality of the camera view (0..100)", source="OpenCV",
                              ge=0, le=100)
    depth_period_s: float = param(
        1.0, "least sim time between two depth images (/camera/depth): 16UC1 does not compress "
        "like JPEG, 28 kB a 160 x 120 frame in the log", source="doorway-explorer, measured in the demo episode",
        finite=True, ge=0)
    depth_stride: int = param(
        2, "the depth image keeps every n-th pixel of every n-th row (2: 160 x 120 of 320 x 240)",
        source="doorway-explorer", ge=1)


View = tuple[str, str, dict]  # (channel topic, schema name, JSON object)


class _Every:
    """Whether a view is due: at most once per ``period_s`` of sim time."""

    def __init__(self, period_s: float):
        self.period_s = period_s
        self.next_s = -math.inf

    def due(self, t_s: float) -> bool:
        return t_s >= self.next_s

    def done(self, t_s: float) -> None:
        self.next_s = t_s + self.period_s


class FoxgloveViews:
    """Decoded bus messages in, Foxglove view messages out (see the module docstring).

    ``camera``: whether the camera views (JPEG, depth, calibration) are made at all.
    """

    def __init__(self, params: FoxgloveParams | None = None, *, camera: bool = True):
        self.params = p = params if params is not None else FoxgloveParams()
        self.camera = camera
        self._map, self._semantic = _Every(p.map_period_s), _Every(p.map_period_s)
        self._traj, self._depth = _Every(p.trajectory_period_s), _Every(p.depth_period_s)
        self._last_grid: dict[str, tuple[str, bytes]] = {}
        self.latched: dict[str, View] = {}  # the last grid drawn of each grid topic
        self._trajectory_end: tuple[float, float] | None = None  # the last point kept, unrounded
        # The trajectory's line-strip points and their JSON, each made once as it is added:
        # the trajectory only grows, and drawing all of it anew cost O(length) per snapshot.
        self._trajectory_points: list[dict] = []
        self._trajectory_json: list[str] = []
        self._last_plan: bytes | None = None
        self._had_goal = False
        self.anchors = (0, 0, 0.0)  # the last anchors/state: anchors, active, highest q

    def ground_truth(self, spec: GridSpec, reachable: np.ndarray, doorways_xy: np.ndarray,
                     t_ns: int = 0) -> list[View]:
        """The static views of an episode: the reachable area and the true doorways."""
        doors = np.asarray(doorways_xy, dtype=np.float64).reshape(-1, 2)
        marks = spheres(doors, 0.3, color(0.2, 0.4, 1.0, 0.6))
        return [
            (REACHABLE, TOPICS[REACHABLE],
             grid(np.asarray(reachable).astype(np.uint8) * 100, spec, t_ns, "reachable")),
            (DOORWAYS, TOPICS[DOORWAYS],
             scene_update([entity("doorways", t_ns, spheres=marks,
                                  metadata={"count": len(doors)})])),
        ]

    def static(self, sensors: SensorParams, t_ns: int = 0) -> list[View]:
        """``/tf_static``: the sensor mounts (:func:`static_transforms`)."""
        return [(TF_STATIC, TOPICS[TF_STATIC], static_transforms(sensors, t_ns))]

    def on_message(self, topic: str, msg: Any, t_ns: int) -> list[View]:
        handler = getattr(self, "_" + topic.replace("/", "_"), None)
        return handler(msg, t_ns) if handler is not None else []

    def doorway_metrics(self, running: dict, t_ns: int) -> list[View]:
        """``/doorway/metrics``: the recorder's running metrics (``EpisodeMetrics.running``)
        with the last anchors/state's count, active count and highest confidence."""
        n, active, q_max = self.anchors
        return [(METRICS, TOPICS[METRICS], {"timestamp": stamp(t_ns), **running, "anchors": n,
                                            "anchors_active": active, "anchor_q_max": q_max})]

    # One method per bus topic, named after it.
    def _sim_frame(self, msg: Any, t_ns: int) -> list[View]:
        ox, oy, oyaw = (float(v) for v in msg.odom_xyyaw)
        out: list[View] = [
            (TF, TOPICS[TF], {"transforms": [
                frame_transform(MAP_FRAME, ODOM_FRAME, t_ns),
                frame_transform(ODOM_FRAME, BASE_FRAME, t_ns, vec3(ox, oy), yaw_quaternion(oyaw)),
            ]}),
            (POSE, TOPICS[POSE], pose_in_frame(msg.pose_xyyaw, t_ns)),
        ]
        if len(msg.scan_m):  # the lidar's 5 Hz: a tick between its scans has none to show
            out.append((SCAN, TOPICS[SCAN], laser_scan(msg.scan_m, msg.scan_angle_min_rad,
                                                       msg.scan_angle_increment_rad, t_ns)))
        t = msg.header.sim_time_s
        x, y = float(msg.pose_xyyaw[0]), float(msg.pose_xyyaw[1])
        end = self._trajectory_end
        if end is None or math.dist(end, (x, y)) >= TRAJECTORY_SPACING_M:
            self._trajectory_end = (x, y)
            point = strip_points(np.array([(x, y)]))[0]
            self._trajectory_points.append(point)
            self._trajectory_json.append(_dumps(point))
        if self._traj.due(t):
            self._traj.done(t)
            points = EncodedList(self._trajectory_points, "[" + ",".join(self._trajectory_json) + "]")
            out.append((TRAJECTORY, TOPICS[TRAJECTORY], scene_update([entity(
                "trajectory", t_ns, lines=[line_strip_of(points, 0.03, color(0.1, 0.6, 1.0))])])))
        return out

    def _sim_rgbd(self, msg: Any, t_ns: int) -> list[View]:
        if not self.camera:
            return []
        h, w = msg.rgb.shape[:2]
        out: list[View] = [
            (CAMERA, TOPICS[CAMERA], compressed_image(msg.rgb, t_ns, self.params.jpeg_quality)),
            (CALIBRATION, TOPICS[CALIBRATION], camera_calibration(msg.K, w, h, t_ns)),
        ]
        t = msg.header.sim_time_s
        if self._depth.due(t):
            self._depth.done(t)
            out.append((DEPTH, TOPICS[DEPTH],
                        depth_image(msg.depth_m, t_ns, self.params.depth_stride)))
        return out

    def _grid_due(self, topic: str, every: _Every, msg: Any) -> bool:
        """Whether the grid of ``msg`` is to be drawn now: its period passed and it differs
        from the last one drawn (the next message is asked again when it does not)."""
        t = msg.header.sim_time_s
        if not every.due(t):
            return False
        # Placement first: equal placements compare the cells (bytes, compared in C), and
        # nothing is joined into one key (a copy of the grid per look).
        key = (repr((tuple(msg.origin_xy_m), msg.resolution_m, msg.grid.shape)),
               np.ascontiguousarray(msg.grid).tobytes())
        if self._last_grid.get(topic) == key:
            return False
        self._last_grid[topic] = key
        every.done(t)
        return True

    def _map_occupancy(self, msg: Any, t_ns: int) -> list[View]:
        if not self._grid_due(MAP, self._map, msg):
            return []
        spec = GridSpec.of(msg)
        self.latched[MAP] = (MAP, TOPICS[MAP], grid(occupancy_cells(np.asarray(msg.grid)), spec,
                                                    t_ns, OCCUPANCY_FIELDS))
        return [self.latched[MAP]]

    def _map_semantic(self, msg: Any, t_ns: int) -> list[View]:
        if not self._grid_due(SEMANTIC, self._semantic, msg):
            return []
        spec = GridSpec.of(msg)
        self.latched[SEMANTIC] = (SEMANTIC, TOPICS[SEMANTIC],
                                  grid(np.asarray(msg.grid), spec, t_ns, "support"))
        return [self.latched[SEMANTIC]]

    def _nav_cmd_vel(self, msg: Any, t_ns: int) -> list[View]:
        return [(CMD_VEL, TOPICS[CMD_VEL], twist(msg.v_mps, msg.w_rps, t_ns, msg.goal_id))]

    def _nav_status(self, msg: Any, t_ns: int) -> list[View]:
        path = np.ascontiguousarray(msg.path_xy, dtype=np.float64)
        key = path.tobytes()
        if key == self._last_plan:
            return []
        self._last_plan = key
        return [(PLAN, TOPICS[PLAN], scene_update([entity(
            "plan", t_ns, lines=[line_strip(path, 0.04, color(1.0, 0.5, 0.0), z=0.01)],
            metadata={"goal_id": msg.goal_id, "state": msg.state})]))]

    def _anchors_state(self, msg: Any, t_ns: int) -> list[View]:
        p = np.asarray(msg.p_xy, dtype=np.float64).reshape(-1, 2)
        q = np.asarray(msg.q, dtype=np.float64)
        active = np.asarray(msg.active, dtype=bool)
        self.anchors = (len(p), int(np.count_nonzero(active)), float(q.max()) if len(q) else 0.0)
        spheres = [sphere(x, y, 0.25 if a else 0.12, confidence_color(c, 1.0 if a else 0.35), z=0.1)
                   for (x, y), c, a in zip(p, q, active)]
        return [(ANCHORS, TOPICS[ANCHORS], scene_update([entity(
            "anchors", t_ns, spheres=spheres,
            metadata={"anchors": len(p), "active": self.anchors[1]})]))]

    def _scheduler_goal(self, msg: Any, t_ns: int) -> list[View]:
        if msg.state != "goal":
            if not self._had_goal:
                return []
            self._had_goal = False
            return [(GOAL, TOPICS[GOAL], scene_update([], [delete("goal", t_ns)]))]
        self._had_goal = True
        x, y = msg.point_xy
        return [(GOAL, TOPICS[GOAL], scene_update([entity(
            "goal", t_ns, spheres=[sphere(x, y, 0.3, color(0.9, 0.1, 0.9), z=0.15)],
            metadata={"goal_id": msg.goal_id, "utility": msg.utility, "anchor": msg.anchor})]))]

    def _scheduler_frontiers(self, msg: Any, t_ns: int) -> list[View]:
        marks = spheres(msg.centroids_xy, 0.15, color(1.0, 0.9, 0.0, 0.8))
        return [(FRONTIERS, TOPICS[FRONTIERS],
                 scene_update([entity("frontiers", t_ns, spheres=marks)]))]
