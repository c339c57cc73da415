"""Gazebo SDF models (boxes, cylinders, meshes as bounding boxes) imported as layouts.

Geometry: each link's collision geometries (its visuals when it has none), posed by composing
model, link and geometry poses. Rules, in order:

* a box or cylinder whose bottom is at or above the robot height (lintels, shelves, table tops)
  cannot block the robot: a box joins ``furniture`` lifted by ``z_m`` (kind ``wall`` when it is
  part of a wall link), a lifted cylinder is dropped;
* a floor-standing box of a link of the top-level model, tall (``wall_min_height_m``) with one
  thin side (``wall_max_thickness_m``), is a wall along its longer side;
* everything else (all geometry of nested models, i.e. furniture models) is ``furniture``;
* a mesh becomes its bounding box when the mesh file resolves (``.obj``, ``.dae``), else a
  placeholder box of ``unresolved_mesh_size_m`` standing on the floor, with a warning.

Doorways are the gaps of ``doorway_gap_m`` between the facing ends of two collinear walls, with
no other wall across the gap; the lintel above a gap, if any, sets the doorway height.
"""

from __future__ import annotations

import logging
import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from shared.grid import GridSpec
from shared.params import param
from sim_bridge.layouts import ground_truth as gtm
from sim_bridge.layouts.model import Box, Cylinder, Doorway, Layout, Wall

logger = logging.getLogger(__name__)

# A box whose local x side is at least this fraction of its y side runs along x.
_SQUARE_RATIO = 0.9

@dataclass(frozen=True)
class SdfImportParams:
    """How SDF geometry is classified and where doorways and start poses are found."""

    wall_min_height_m: float = param(0.4, "a floor-standing box at least this tall may be a wall", source="doorway-explorer")
    wall_max_thickness_m: float = param(0.3, "a wall's thinner horizontal side is at most this", source="doorway-explorer")
    doorway_gap_m: tuple[float, float] = param((0.6, 1.6), "gap range between collinear walls that is a doorway", source="doorway-explorer (docs/architecture.md Layouts)")
    collinear_offset_m: float = param(0.05, "most a wall's centre line may be off another's line to count as collinear", source="doorway-explorer")
    collinear_angle_rad: float = param(0.02, "most two walls' directions may differ to count as collinear", source="doorway-explorer")
    unresolved_mesh_size_m: tuple[float, float, float] = param(
        (0.5, 0.5, 1.0), "placeholder box for a mesh whose file cannot be read", source="doorway-explorer"
    )
    start_pose_count: int = param(4, "start poses placed in the largest free region", source="doorway-explorer")
    start_clearance_m: float = param(0.3, "clearance beyond the robot radius around a start pose", source="doorway-explorer")


@dataclass
class _Solid:
    """One posed geometry: an oriented box (yaw only) or an upright cylinder, in world metres."""

    cx: float
    cy: float
    z0: float
    z1: float
    sx: float
    sy: float
    yaw: float
    radius: float = 0.0  # > 0: an upright cylinder
    in_wall_link: bool = False
    name: str = ""
    tags: list[str] = field(default_factory=list)


def _pose_matrix(text: str | None, where: str) -> np.ndarray:
    if not text or not text.strip():
        return np.eye(4)
    try:
        v = [float(t) for t in text.split()]
    except ValueError as e:
        raise ValueError(f"{where}: pose {text!r} is not six numbers") from e
    if len(v) != 6:
        raise ValueError(f"{where}: pose {text!r} is not six numbers")
    x, y, z, r, p, yw = v
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(yw), math.sin(yw)
    m = np.eye(4)
    m[:3, :3] = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    m[:3, 3] = (x, y, z)
    return m


def _own_pose(elem: ET.Element, where: str) -> np.ndarray:
    pose = elem.find("pose")
    if pose is not None and (pose.get("relative_to") or pose.get("frame")):
        logger.warning("%s: pose frame %r ignored; taken relative to the parent",
                       where, pose.get("relative_to") or pose.get("frame"))
    return _pose_matrix(pose.text if pose is not None else None, where)


def _floats(elem: ET.Element | None, tag: str, where: str, n: int | None = None) -> list[float]:
    text = elem.findtext(tag) if elem is not None else None
    if text is None:
        raise ValueError(f"{where}: missing <{tag}>")
    try:
        vals = [float(t) for t in text.split()]
    except ValueError as e:
        raise ValueError(f"{where}: <{tag}> {text!r} is not numbers") from e
    if n is not None and len(vals) != n:
        raise ValueError(f"{where}: <{tag}> needs {n} numbers, got {text!r}")
    return vals


def _mesh_bounds(uri: str, sdf_dir: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """Vertex bounds ``(lo, hi)`` of a mesh file (``.obj``, ``.dae``) when it can be found."""
    rel = re.sub(r"^(model|file|package)://", "", uri)
    candidates = [sdf_dir.parent / rel, sdf_dir / rel, sdf_dir / Path(*Path(rel).parts[1:])] if rel else []
    path = next((c for c in candidates if c.is_file()), None)
    if path is None:
        return None
    text = path.read_text(errors="replace")
    if path.suffix.lower() == ".obj":
        rows = [ln.split()[1:4] for ln in text.splitlines() if ln.startswith("v ")]
        pts = np.array(rows, dtype=np.float64).reshape(-1, 3)
    elif path.suffix.lower() == ".dae":
        arrays = re.findall(r'<float_array[^>]*id="[^"]*position[^"]*"[^>]*>([^<]*)</float_array>', text, re.I)
        vals = np.array(" ".join(arrays).split(), dtype=np.float64)
        pts = vals[: len(vals) // 3 * 3].reshape(-1, 3)
    else:
        return None
    if not len(pts):
        return None
    return pts.min(axis=0), pts.max(axis=0)


def _solid(geom: ET.Element, pose: np.ndarray, sdf_dir: Path, params: SdfImportParams,
           where: str) -> _Solid | None:
    kind = next(iter(geom), None)
    if kind is None:
        return None
    rot = pose[:3, :3]
    upright = abs(rot[2, 2]) > 1 - 1e-6
    yaw = math.atan2(rot[1, 0], rot[0, 0])
    cx, cy, cz = pose[:3, 3]
    if kind.tag == "box":
        size = np.array(_floats(kind, "size", where, 3))
    elif kind.tag == "cylinder":
        r = _floats(kind, "radius", where, 1)[0]
        length = _floats(kind, "length", where, 1)[0]
        if upright:
            return _Solid(cx, cy, cz - 0.5 * length, cz + 0.5 * length, 2 * r, 2 * r, 0.0, r, name=where)
        size = np.array([2 * r, 2 * r, length])
    elif kind.tag == "sphere":
        r = _floats(kind, "radius", where, 1)[0]
        return _Solid(cx, cy, cz - r, cz + r, 2 * r, 2 * r, 0.0, r, name=where)
    elif kind.tag == "mesh":
        uri = (kind.findtext("uri") or "").strip()
        scale = np.array(_floats(kind, "scale", where, 3)) if kind.find("scale") is not None else np.ones(3)
        bounds = _mesh_bounds(uri, sdf_dir)
        if bounds is None:
            sx, sy, sz = params.unresolved_mesh_size_m
            logger.warning("%s: mesh %r not readable; standing in a %.2f x %.2f x %.2f m box on the floor",
                           where, uri, sx, sy, sz)
            return _Solid(cx, cy, 0.0, sz, sx, sy, yaw if upright else 0.0, name=where, tags=["placeholder"])
        lo, hi = bounds[0] * scale, bounds[1] * scale
        logger.warning("%s: mesh %r imported as its bounding box", where, uri)
        centre = pose @ np.append(0.5 * (lo + hi), 1.0)
        pose = pose.copy()
        pose[:3, 3] = centre[:3]
        cx, cy, cz = centre[:3]
        size = np.abs(hi - lo)
    elif kind.tag == "plane":
        return None
    else:
        logger.warning("%s: <%s> geometry not supported, skipped", where, kind.tag)
        return None
    if not upright:
        # Tilted: the world-axis bounding box of the eight corners.
        corners = np.array([[sx_, sy_, sz_] for sx_ in (-0.5, 0.5) for sy_ in (-0.5, 0.5) for sz_ in (-0.5, 0.5)])
        world = (rot @ (corners * size).T).T + (cx, cy, cz)
        lo, hi = world.min(axis=0), world.max(axis=0)
        logger.warning("%s: tilted %s imported as its axis-aligned bounding box", where, kind.tag)
        return _Solid(*(0.5 * (lo[:2] + hi[:2])), lo[2], hi[2], *(hi[:2] - lo[:2]), 0.0, name=where)
    return _Solid(cx, cy, cz - 0.5 * size[2], cz + 0.5 * size[2], size[0], size[1], yaw, name=where)


def _collect(model: ET.Element, parent: np.ndarray, top: bool, sdf_dir: Path,
             params: SdfImportParams, out: list[_Solid]) -> None:
    name = model.get("name", "?")
    pose = parent @ _own_pose(model, f"model {name}")
    for inc in model.findall("include"):
        logger.warning("model %s: <include> %r not followed", name, inc.findtext("uri"))
    for link in model.findall("link"):
        lname = f"{name}/{link.get('name', '?')}"
        lpose = pose @ _own_pose(link, f"link {lname}")
        geoms = link.findall("collision") or link.findall("visual")
        for g in geoms:
            where = f"{lname}/{g.get('name', '?')}"
            geometry = g.find("geometry")
            if geometry is None:
                continue
            s = _solid(geometry, lpose @ _own_pose(g, where), sdf_dir, params, where)
            if s is not None:
                s.in_wall_link = top
                out.append(s)
    for sub in model.findall("model"):
        _collect(sub, pose, False, sdf_dir, params, out)


def _dedupe(solids: list[_Solid]) -> list[_Solid]:
    seen, out = set(), []
    for s in solids:
        key = tuple(round(v, 4) for v in (s.cx, s.cy, s.z0, s.z1, s.sx, s.sy, s.yaw % math.pi, s.radius))
        if key not in seen:
            seen.add(key)
            out.append(s)
    return out


def _as_wall(s: _Solid) -> Wall:
    """A wall along the box's local x unless its y side is clearly the longer one (near-square
    jamb pieces keep the direction of the wall they belong to)."""
    along_x = s.sx >= _SQUARE_RATIO * s.sy
    yaw = s.yaw if along_x else s.yaw + 0.5 * math.pi
    length, thick = (s.sx, s.sy) if along_x else (s.sy, s.sx)
    dx, dy = 0.5 * length * math.cos(yaw), 0.5 * length * math.sin(yaw)
    return Wall(float(s.cx - dx), float(s.cy - dy), float(s.cx + dx), float(s.cy + dy), float(thick), float(s.z1))


def find_doorways(walls: list[Wall], lifted: list[Box], params: SdfImportParams,
                  style: str) -> list[Doorway]:
    """Doorways in the gaps between facing ends of collinear walls (see the module docstring).

    Each wall end is matched with the nearest collinear wall beyond it; a match whose gap is in
    ``doorway_gap_m`` and that no third wall crosses is a doorway of that gap's width, centred
    in the gap, with the direction of the wall line in ``[0, pi)``.
    """
    n = len(walls)
    p0 = np.array([[w.x0, w.y0] for w in walls]).reshape(-1, 2)
    p1 = np.array([[w.x1, w.y1] for w in walls]).reshape(-1, 2)
    lengths = np.hypot(*(p1 - p0).T)
    out: list[Doorway] = []
    seen: set[tuple[int, int]] = set()
    for i in np.flatnonzero(lengths > 1e-9):
        u = (p1[i] - p0[i]) / lengths[i]
        nrm = np.array([-u[1], u[0]])
        ang = math.atan2(u[1], u[0])
        # Other walls on this wall's line: direction and both end points within tolerance.
        dj = p1 - p0
        diff = np.abs((np.arctan2(dj[:, 1], dj[:, 0]) - ang + 0.5 * math.pi) % math.pi - 0.5 * math.pi)
        off = np.maximum(np.abs((p0 - p0[i]) @ nrm), np.abs((p1 - p0[i]) @ nrm))
        along = np.stack([(p0 - p0[i]) @ u, (p1 - p0[i]) @ u], axis=1)
        line = (diff <= params.collinear_angle_rad) & (off <= params.collinear_offset_m)
        line[i] = False
        for lo_all, hi_all in ((np.full(n, lengths[i]), along.min(axis=1)), (along.max(axis=1), np.zeros(n))):
            gaps = np.where(line, hi_all - lo_all, np.inf)
            gaps[gaps <= 1e-6] = np.inf
            j = int(np.argmin(gaps))
            gap = float(gaps[j])
            key = (int(min(i, j)), int(max(i, j)))
            if not np.isfinite(gap) or key in seen or not (params.doorway_gap_m[0] <= gap <= params.doorway_gap_m[1]):
                continue
            seen.add(key)
            centre = p0[i] + 0.5 * (lo_all[j] + hi_all[j]) * u
            thick = max(walls[i].thickness_m, walls[j].thickness_m)
            if _gap_crossed(walls, (i, j), centre, gap, thick, ang):
                continue
            over = [
                b.z_m for b in lifted
                if abs((np.array([b.cx, b.cy]) - centre) @ nrm) <= params.collinear_offset_m
                and abs((np.array([b.cx, b.cy]) - centre) @ u) <= 0.5 * gap
            ]
            height = min(over) if over else Doorway.height_m
            out.append(Doorway(float(centre[0]), float(centre[1]), gap, float(ang % math.pi), style,
                               float(height), float(thick)))
    return _merge_same_gap(out)


def _merge_same_gap(doorways: list[Doorway]) -> list[Doorway]:
    """One doorway per gap: overlapping walls can make a gap show up from several pairs; the
    narrowest reading is the clear opening."""
    kept: list[Doorway] = []
    for d in sorted(doorways, key=lambda d: d.width_m):
        if all(math.hypot(d.cx - k.cx, d.cy - k.cy) > 0.5 * min(d.width_m, k.width_m) for k in kept):
            kept.append(d)
    return sorted(kept, key=lambda d: (round(d.cx, 3), round(d.cy, 3)))


def _gap_crossed(walls: list[Wall], pair: tuple[int, int], centre: np.ndarray, gap: float,
                 thick: float, ang: float) -> bool:
    """Whether a wall other than ``pair`` reaches into the gap between them."""
    others = [w for k, w in enumerate(walls) if k not in pair]
    if not others:
        return False
    res = 0.02
    spec = GridSpec.covering((centre[0] - gap, centre[1] - gap, centre[0] + gap, centre[1] + gap), res)
    occ = gtm.rasterize(Layout("walls", walls=others), spec)
    gap_box = np.array([[centre[0], centre[1], 0.5 * gap - res, 0.5 * thick, ang]])
    return bool((occ & gtm.rasterize_footprints(gap_box, np.zeros((0, 3)), spec)).any())


def import_sdf(path: str | Path, frame_doorways: bool = False, params: SdfImportParams | None = None) -> Layout:
    """A layout from a Gazebo SDF file (``<sdf><model>`` or ``<sdf><world>``).

    Doorways found in wall gaps get style ``framed`` with ``frame_doorways``, else ``open``.
    Start poses are spread deterministically over the largest free region inside the walls
    (:func:`ground_truth.spread_start_poses`).
    """
    params = params or SdfImportParams()
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"SDF file {path} does not exist")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise ValueError(f"{path} is not well-formed XML: {e}") from e
    if root.tag != "sdf":
        raise ValueError(f"{path}: root element is <{root.tag}>, expected <sdf>")
    tops = root.findall("model")
    for world in root.findall("world"):
        tops += world.findall("model")
    if not tops:
        raise ValueError(f"{path}: no <model> under <sdf> or <sdf><world>")
    solids: list[_Solid] = []
    for m in tops:
        _collect(m, np.eye(4), True, path.parent, params, solids)
    solids = _dedupe(solids)
    robot_h = gtm.GroundTruthParams().robot_height_m
    walls: list[Wall] = []
    furniture: list[Box] = []
    cylinders: list[Cylinder] = []
    for s in solids:
        lifted = s.z0 >= robot_h
        if s.radius > 0:
            if lifted:
                logger.info("%s: cylinder above the robot dropped", s.name)
            else:
                cylinders.append(Cylinder(float(s.cx), float(s.cy), float(s.radius), float(s.z1)))
            continue
        thin = min(s.sx, s.sy) <= params.wall_max_thickness_m
        if s.in_wall_link and not lifted and thin and s.z1 - max(s.z0, 0.0) >= params.wall_min_height_m:
            walls.append(_as_wall(s))
            continue
        kind = "wall" if s.in_wall_link and thin and lifted else "furniture"
        z = max(s.z0, 0.0)
        furniture.append(Box(float(s.cx), float(s.cy), float(s.sx), float(s.sy), float(s.z1 - z),
                             float(s.yaw), float(z), kind=kind))
    if not walls:
        raise ValueError(f"{path}: no walls found (no tall, thin floor-standing box in a top-level link)")
    lifted_pieces = [b for b in furniture if b.kind == "wall"]
    doorways = find_doorways(walls, lifted_pieces, params, "framed" if frame_doorways else "open")
    name = tops[0].get("name", path.stem)
    layout = Layout(name, walls, doorways, furniture, cylinders, family="sdf")
    gt = gtm.GroundTruthParams()
    spec = gtm.grid_spec(layout, gt)
    occ = gtm.rasterize(layout, spec, gt)
    layout.start_poses = gtm.spread_start_poses(
        occ, spec, params.start_pose_count, params.start_clearance_m, gt, ~gtm.outside(layout, occ, spec)
    )
    logger.info("%s: %d walls, %d doorways, %d furniture boxes, %d cylinders", path.name, len(walls),
                len(doorways), len(furniture), len(cylinders))
    return layout
