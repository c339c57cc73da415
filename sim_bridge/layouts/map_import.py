"""ROS map_server maps (``pgm`` + ``yaml``) as layouts, and occupancy grids written as such maps.

Reading follows map_server: a pixel's occupancy is ``(255 - v) / 255`` (``v / 255`` with
``negate``); above ``occupied_thresh`` it is occupied, below ``free_thresh`` free, otherwise
unknown (``trinary`` and ``scale`` modes; ``raw`` takes the value as the occupancy in percent).
Image row 0 is the top of the map, i.e. the grid's last row.

Occupied cells are extruded into walls: runs of occupied cells along each row are merged, then
identical runs on consecutive rows are merged into one rectangle, and each rectangle becomes a
wall along its longer side, as thick as its shorter side. The walls cover exactly the occupied
cells, so rasterizing the imported layout on the map's grid gives the map's occupied mask back.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from shared.grid import GridSpec
from shared.params import param
from sim_bridge.layouts import ground_truth as gtm
from sim_bridge.layouts.model import Layout, Wall

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class MapYamlParams:
    """Thresholds written into exported maps and assumed where a map's yaml leaves them out."""

    occupied_thresh: float = param(0.65, "occupancy above which a pixel is occupied", source="ROS map_server")
    free_thresh: float = param(
        0.196, "occupancy below which a pixel is free (0.196 keeps the unknown grey 205 unknown)",
        source="ROS map_server",
    )
    start_pose_count: int = param(4, "start poses placed in the largest free region", source="doorway-explorer")
    start_clearance_m: float = param(0.3, "clearance beyond the robot radius around a start pose", source="doorway-explorer")


# Trinary pixel values as map_saver writes them.
_PIXEL_OCCUPIED, _PIXEL_FREE, _PIXEL_UNKNOWN = 0, 254, 205


def read_map_yaml(yaml_path: str | Path, params: MapYamlParams | None = None) -> tuple[np.ndarray, GridSpec]:
    """A map_server map as ``(occupancy (rows, cols) int8 in {-1, 0, 100}, spec)``; row 0 = bottom."""
    params = params or MapYamlParams()
    yaml_path = Path(yaml_path)
    if not yaml_path.is_file():
        raise ValueError(f"map yaml {yaml_path} does not exist")
    try:
        meta = yaml.safe_load(yaml_path.read_text())
    except yaml.YAMLError as e:
        raise ValueError(f"{yaml_path} is not valid YAML: {e}") from e
    if not isinstance(meta, dict):
        raise ValueError(f"{yaml_path}: expected a mapping of map_server keys")
    missing = [k for k in ("image", "resolution", "origin") if k not in meta]
    if missing:
        raise ValueError(f"{yaml_path}: missing key(s) {missing}")
    res = float(meta["resolution"])
    origin = meta["origin"]
    if not (isinstance(origin, (list, tuple)) and len(origin) in (2, 3)) or res <= 0:
        raise ValueError(f"{yaml_path}: need resolution > 0 and origin [x, y, yaw], got {res}, {origin}")
    if len(origin) == 3 and abs(float(origin[2])) > 1e-9:
        logger.warning("%s: origin yaw %s ignored (as most of ROS does)", yaml_path, origin[2])
    image_path = Path(meta["image"])
    if not image_path.is_absolute():
        image_path = yaml_path.parent / image_path
    if not image_path.is_file():  # cv2.imread would also print its own warning line
        raise ValueError(f"{yaml_path}: no map image {image_path}")
    # An unreadable file: imdecode says nothing on the terminal, imread warns there.
    data = np.fromfile(image_path, dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise ValueError(f"{yaml_path}: cannot read map image {image_path}")
    if img.ndim == 3:
        # map_server averages the colour channels and ignores alpha.
        img = img[..., :3].mean(axis=2)
    img = np.flipud(img.astype(np.float64))
    mode = str(meta.get("mode", "trinary"))
    occ_t = float(meta.get("occupied_thresh", params.occupied_thresh))
    free_t = float(meta.get("free_thresh", params.free_thresh))
    grid = np.full(img.shape, -1, dtype=np.int8)
    if mode == "raw":
        known = img <= 100
        grid[known] = img[known].astype(np.int8)
    elif mode in ("trinary", "scale"):
        p = img / 255.0 if int(meta.get("negate", 0)) else (255.0 - img) / 255.0
        grid[p > occ_t] = 100
        grid[p < free_t] = 0
        if mode == "scale":
            mid = (p >= free_t) & (p <= occ_t)
            grid[mid] = np.rint(99 * (p[mid] - free_t) / (occ_t - free_t)).astype(np.int8)
    else:
        raise ValueError(f"{yaml_path}: unknown mode {mode!r} (trinary, scale, raw)")
    spec = GridSpec((float(origin[0]), float(origin[1])), res, grid.shape)
    return grid, spec


def occupied_rectangles(mask: np.ndarray) -> np.ndarray:
    """``(N, 4)`` int64 ``[row0, col0, row1, col1)`` rectangles exactly tiling ``mask``'s cells.

    Row runs are found with one ``diff``; runs with the same columns on consecutive rows merge.
    """
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise ValueError(f"mask must be 2-D, got shape {mask.shape}")
    d = np.diff(np.pad(mask, ((0, 0), (1, 1))).astype(np.int8), axis=1)
    starts = np.argwhere(d == 1)
    ends = np.argwhere(d == -1)
    runs = np.column_stack([starts[:, 0], starts[:, 1], ends[:, 1]])
    if not len(runs):
        return np.zeros((0, 4), dtype=np.int64)
    runs = runs[np.lexsort((runs[:, 0], runs[:, 2], runs[:, 1]))]
    new = np.ones(len(runs), dtype=bool)
    new[1:] = (
        (runs[1:, 1] != runs[:-1, 1]) | (runs[1:, 2] != runs[:-1, 2]) | (runs[1:, 0] != runs[:-1, 0] + 1)
    )
    first = np.flatnonzero(new)
    last = np.append(first[1:] - 1, len(runs) - 1)
    return np.column_stack([runs[first, 0], runs[first, 1], runs[last, 0] + 1, runs[first, 2]]).astype(np.int64)


def walls_from_occupancy(mask: np.ndarray, spec: GridSpec) -> list[Wall]:
    """Walls covering exactly the occupied cells of ``mask`` (see the module docstring)."""
    ox, oy = spec.origin_xy_m
    res = spec.resolution_m
    walls = []
    for r0, c0, r1, c1 in occupied_rectangles(mask).tolist():
        x0, x1 = ox + c0 * res, ox + c1 * res
        y0, y1 = oy + r0 * res, oy + r1 * res
        if x1 - x0 >= y1 - y0:
            yc = 0.5 * (y0 + y1)
            walls.append(Wall(x0, yc, x1, yc, y1 - y0))
        else:
            xc = 0.5 * (x0 + x1)
            walls.append(Wall(xc, y0, xc, y1, x1 - x0))
    return walls


def import_map_yaml(yaml_path: str | Path, params: MapYamlParams | None = None) -> Layout:
    """A layout whose walls are the occupied cells of a map_server map; unknown cells stay open.

    Start poses are spread over the largest region of known-free cells
    (:func:`ground_truth.spread_start_poses`).
    """
    params = params or MapYamlParams()
    grid, spec = read_map_yaml(yaml_path, params)
    occupied = grid >= int(math.ceil(params.occupied_thresh * 100))
    walls = walls_from_occupancy(occupied, spec)
    if not walls:
        raise ValueError(f"{yaml_path}: the map has no occupied cells to build walls from")
    layout = Layout(Path(yaml_path).stem, walls=walls, family="map")
    # On the map's own grid the walls are exactly the occupied cells.
    layout.start_poses = gtm.spread_start_poses(
        occupied, spec, params.start_pose_count, params.start_clearance_m, gtm.GroundTruthParams(), grid == 0
    )
    logger.info("%s: %d occupied cells -> %d walls", yaml_path, int(occupied.sum()), len(walls))
    return layout


def export_map_yaml(
    occupancy: np.ndarray,
    spec: GridSpec,
    out_dir: str | Path,
    name: str = "map",
    params: MapYamlParams | None = None,
) -> tuple[Path, Path]:
    """Write ``occupancy`` (``(rows, cols)`` int8, -1 unknown, 0..100) as ``name.pgm`` +
    ``name.yaml`` in ``out_dir``, trinary as Nav2's map_saver writes them; returns both paths.

    Row 0 of the grid (lowest y) becomes the bottom row of the image.
    """
    params = params or MapYamlParams()
    occ = np.asarray(occupancy)
    if occ.shape != tuple(spec.shape):
        raise ValueError(f"occupancy shape {occ.shape} does not match the grid spec {spec.shape}")
    if not np.issubdtype(occ.dtype, np.integer):
        raise ValueError(f"occupancy must be an integer array (int8), got {occ.dtype}")
    if ((occ < -1) | (occ > 100)).any():
        raise ValueError("occupancy values must be -1 (unknown) or 0..100")
    if not name or Path(name).name != name:
        raise ValueError(f"map name {name!r} must be a plain file name")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    pixels = np.full(occ.shape, _PIXEL_UNKNOWN, dtype=np.uint8)
    pixels[(occ >= 0) & (occ <= round(params.free_thresh * 100))] = _PIXEL_FREE
    pixels[occ >= round(params.occupied_thresh * 100)] = _PIXEL_OCCUPIED
    pixels = np.ascontiguousarray(np.flipud(pixels))
    pgm = out_dir / f"{name}.pgm"
    header = f"P5\n# CREATOR: doorway-explorer {spec.resolution_m:.3f} m/pix\n{occ.shape[1]} {occ.shape[0]}\n255\n"
    pgm.write_bytes(header.encode("ascii") + pixels.tobytes())
    meta = {
        "image": pgm.name,
        "mode": "trinary",
        "resolution": float(spec.resolution_m),
        "origin": [float(spec.origin_xy_m[0]), float(spec.origin_xy_m[1]), 0.0],
        "negate": 0,
        "occupied_thresh": float(params.occupied_thresh),
        "free_thresh": float(params.free_thresh),
    }
    yml = out_dir / f"{name}.yaml"
    yml.write_text(yaml.safe_dump(meta, sort_keys=False, default_flow_style=None))
    return pgm, yml
