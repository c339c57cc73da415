"""The RGB-D geometry gate (eq. 3-6): does a detector box sit on plausible planar structure?

For one box: a square depth patch around the box centre, its valid-depth ratio (eq. 3), the
valid pixels back-projected with the intrinsics (eq. 4), a least-squares plane by SVD and its
inlier ratio (eq. 5), and the geometric score s_geo (eq. 6) that must reach eta_g.

Term choices the paper leaves open (documented here, used in eq. 6):

* ``s_rmse = 1 - rmse / residual``: the inlier RMSE relative to the inlier residual threshold,
  1 for a perfect plane, 0 when inliers sit at the threshold.
* ``s_depth = r_depth``: the valid-depth ratio is the depth-quality score.
* ``N_patch`` in eq. 3 counts the patch pixels inside the image (a patch clipped by the image
  border is judged on what exists).
* ``s_orient = 1 - |n_z|`` with ``n`` the plane's unit normal rotated into the world by
  ``T_world_cam``: 1 for a vertical plane (a wall, a door leaf), 0 for the floor or a table top.

One addition to the paper: eq. 6 alone lets a clean floor patch score
``w_plane + w_rmse + w_depth`` (far above eta_g), because orientation weighs only
``w_orient``. ``min_orient_score`` rejects such patches with the reason ``not_vertical``; set it
to 0 for the paper's gate unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.perception.camera import check_frame
from shared.params import param

OK = "ok"
INVALID_BOX = "invalid_box"
TOO_FEW_VALID = "too_few_valid"
LOW_VALID_RATIO = "low_valid_ratio"
PLANE_FIT_FAILED = "plane_fit_failed"
LOW_PLANE_RATIO = "low_plane_ratio"
NOT_VERTICAL = "not_vertical"
LOW_SCORE = "low_score"
REASONS = (
    OK, INVALID_BOX, TOO_FEW_VALID, LOW_VALID_RATIO, PLANE_FIT_FAILED, LOW_PLANE_RATIO,
    NOT_VERTICAL, LOW_SCORE,
)

# Second singular value below this fraction of the first: the points lie on a line and any
# plane through it fits, so the normal means nothing.
_COLLINEAR_REL = 1e-6


@dataclass(frozen=True)
class GateParams:
    """Geometry gate thresholds and weights (Table 1)."""

    depth_min_m: float = param(0.35, "smallest valid depth", source="Table 1")
    depth_max_m: float = param(10.0, "largest valid depth", source="Table 1")
    patch_scale: float = param(
        0.68, "patch side as a fraction of the box's shorter side", source="Table 1"
    )
    patch_min_px: int = param(9, "smallest patch side", source="Table 1")
    patch_max_px: int = param(81, "largest patch side", source="Table 1")
    min_valid_samples: int = param(4, "fewest valid depth samples in the patch", source="Table 1")
    eta_d: float = param(0.08, "smallest valid-depth ratio r_depth (eq. 3)", source="Table 1")
    plane_residual_m: float = param(
        0.05, "largest point-to-plane distance of an inlier (eq. 5)", source="Table 1"
    )
    eta_p: float = param(0.20, "smallest plane inlier ratio r_plane (eq. 5)", source="Table 1")
    eta_g: float = param(0.18, "smallest geometric score s_geo (eq. 6)", source="Table 1")
    w_plane: float = param(0.4, "weight of r_plane in s_geo (eq. 6)", source="Table 1")
    w_rmse: float = param(0.3, "weight of the residual score s_rmse in s_geo (eq. 6)", source="Table 1")
    w_depth: float = param(0.2, "weight of the depth score s_depth in s_geo (eq. 6)", source="Table 1")
    w_orient: float = param(
        0.1, "weight of the orientation score s_orient in s_geo (eq. 6)", source="Table 1"
    )
    min_orient_score: float = param(
        0.5,
        "smallest s_orient = 1 - |world normal z| = 1 - sin(plane tilt from vertical) "
        "accepted, reason not_vertical; 0 disables it, giving the paper's gate",
        source="doorway-explorer: a floor patch fails on orientation",
    )


@dataclass(frozen=True)
class GateResult:
    """Outcome of the gate for one box. Terms not reached before a rejection are NaN."""

    passed: bool
    reason: str
    patch_px: tuple[int, int, int, int]  # row0, row1, col0, col1 (half-open), clipped to image
    n_valid: int
    r_depth: float
    r_plane: float
    rmse_m: float
    s_rmse: float
    s_depth: float
    s_orient: float
    s_geo: float
    normal_world: np.ndarray  # (3,) unit plane normal in the world, NaN if no plane
    centroid_world: np.ndarray  # (3,) plane centroid in the world (m), NaN if no plane


def patch_bounds(
    box: np.ndarray, image_shape: tuple[int, int], params: GateParams
) -> tuple[int, int, int, int]:
    """Square patch around the box centre: side ``patch_scale`` x the shorter box side rounded,
    clamped to ``[patch_min_px, patch_max_px]``, then clipped to the image. Returns half-open
    ``(row0, row1, col0, col1)``; an empty range when the centre lies outside the image."""
    x0, y0, x1, y1 = (float(b) for b in box)
    side = int(round(params.patch_scale * min(x1 - x0, y1 - y0)))
    side = min(max(side, params.patch_min_px), params.patch_max_px)
    cu, cv = int(round(0.5 * (x0 + x1))), int(round(0.5 * (y0 + y1)))
    r0, c0 = cv - side // 2, cu - side // 2
    h, w = image_shape
    return max(r0, 0), min(r0 + side, h), max(c0, 0), min(c0 + side, w)


def valid_depth(patch_depth_m: np.ndarray, params: GateParams) -> tuple[np.ndarray, float]:
    """Valid-depth mask and ratio r_depth = N_valid / N_patch (eq. 3).

    ``patch_depth_m`` (h, w) float metres. Valid: finite and in ``[depth_min_m, depth_max_m]``.
    Returns ``(mask (h, w) bool, r_depth)``.
    """
    with np.errstate(invalid="ignore"):
        mask = (
            np.isfinite(patch_depth_m)
            & (patch_depth_m >= params.depth_min_m)
            & (patch_depth_m <= params.depth_max_m)
        )
    return mask, np.count_nonzero(mask) / mask.size if mask.size else 0.0


def back_project(u: np.ndarray, v: np.ndarray, z_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixels to camera-frame points (eq. 4): ``X = (u - cx) z / fx, Y = (v - cy) z / fy, Z = z``.

    ``u``, ``v`` (N,) pixel column / row (integer at pixel centres), ``z_m`` (N,) depth.
    Returns (N, 3) float64 metres in the OpenCV camera frame.
    """
    z = np.asarray(z_m, dtype=np.float64)
    x = (np.asarray(u, dtype=np.float64) - K[0, 2]) * z / K[0, 0]
    y = (np.asarray(v, dtype=np.float64) - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z], axis=-1)


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Least-squares plane through (N, 3) points by SVD, the plane eq. 5 measures:
    ``(unit normal (3,), centroid (3,))``, or None when fewer than 3 points or all collinear.

    The SVD is taken of the 3x3 scatter matrix of the centred points, whose singular vectors
    are those of the points themselves (singular values squared) at a fraction of the cost.
    """
    if len(points) < 3:
        return None
    centroid = points.sum(axis=0) / len(points)  # as mean(), without its Python overhead
    centred = points - centroid
    _, sv2, vt = np.linalg.svd(centred.T @ centred)
    if not np.all(np.isfinite(sv2)) or sv2[1] <= _COLLINEAR_REL**2 * max(sv2[0], 1e-300):
        return None
    return vt[2], centroid


def plane_inliers(
    points: np.ndarray, normal: np.ndarray, centroid: np.ndarray, params: GateParams
) -> tuple[float, float]:
    """Inlier ratio and RMSE of a plane (eq. 5): inliers are points within
    ``plane_residual_m`` of the plane; ``r_plane = N_inlier / N_valid``. Returns
    ``(r_plane, rmse_m)`` with the RMSE over inliers (NaN when there are none)."""
    residual = np.abs((points - centroid) @ normal)
    inlier = residual <= params.plane_residual_m
    n_in = int(inlier.sum())
    rmse = math.sqrt(float(np.square(residual[inlier]).sum()) / n_in) if n_in else float("nan")
    return n_in / len(points), rmse


def geometry_score(
    r_plane: float, s_rmse: float, s_depth: float, s_orient: float, params: GateParams
) -> float:
    """``s_geo = w_plane r_plane + w_rmse s_rmse + w_depth s_depth + w_orient s_orient`` (eq. 6)."""
    return (
        params.w_plane * r_plane
        + params.w_rmse * s_rmse
        + params.w_depth * s_depth
        + params.w_orient * s_orient
    )


def rmse_score(rmse_m: float, params: GateParams) -> float:
    """``s_rmse = 1 - rmse / plane_residual_m``, clipped to [0, 1]; a term of eq. 6."""
    return min(max(1.0 - rmse_m / params.plane_residual_m, 0.0), 1.0)


def orientation_score(normal_world: np.ndarray) -> float:
    """``s_orient = 1 - |n_z|`` of the world-frame unit normal, 1 for a vertical plane; a term of
    eq. 6."""
    return float(1.0 - abs(normal_world[2]))


def gate(
    box: np.ndarray,
    depth_m: np.ndarray,
    K: np.ndarray,
    T_world_cam: np.ndarray,
    params: GateParams,
    *,
    check: bool = True,
) -> GateResult:
    """Run the geometry gate (eq. 3-6) on one box.

    ``box`` (4,) ``[x0, y0, x1, y1]`` pixels; ``depth_m`` (H, W) float metres (0 invalid);
    ``K`` (3, 3); ``T_world_cam`` (4, 4). Checks in order: ``invalid_box``,
    ``too_few_valid``, ``low_valid_ratio``, ``plane_fit_failed``, ``low_plane_ratio``,
    ``not_vertical``, ``low_score``; the first failure is the reason. ``check=False`` skips
    validating the frame, for a caller that has (once per frame).
    """
    if check:
        check_frame(depth_m, K, T_world_cam)
    box = np.asarray(box, dtype=np.float64).reshape(-1)
    nan3 = np.full(3, np.nan)
    result = dict(
        patch_px=(0, 0, 0, 0), n_valid=0, r_depth=np.nan, r_plane=np.nan, rmse_m=np.nan,
        s_rmse=np.nan, s_depth=np.nan, s_orient=np.nan, s_geo=np.nan,
        normal_world=nan3, centroid_world=nan3,
    )

    def reject(reason: str) -> GateResult:
        return GateResult(passed=False, reason=reason, **result)

    if box.shape != (4,) or not np.all(np.isfinite(box)) or box[2] <= box[0] or box[3] <= box[1]:
        return reject(INVALID_BOX)
    r0, r1, c0, c1 = patch_bounds(box, depth_m.shape, params)
    if r1 <= r0 or c1 <= c0:
        return reject(INVALID_BOX)
    result["patch_px"] = (r0, r1, c0, c1)
    patch = depth_m[r0:r1, c0:c1]
    mask, r_depth = valid_depth(patch, params)
    result.update(n_valid=int(mask.sum()), r_depth=r_depth)
    if result["n_valid"] < params.min_valid_samples:
        return reject(TOO_FEW_VALID)
    if r_depth < params.eta_d:
        return reject(LOW_VALID_RATIO)
    rows, cols = np.nonzero(mask)
    points = back_project(cols + c0, rows + r0, patch[rows, cols], K)
    plane = fit_plane(points)
    if plane is None:
        return reject(PLANE_FIT_FAILED)
    normal, centroid = plane
    r_plane, rmse = plane_inliers(points, normal, centroid, params)
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    normal_world = R @ normal
    result.update(
        r_plane=r_plane, rmse_m=rmse, normal_world=normal_world, centroid_world=R @ centroid + t
    )
    if r_plane < params.eta_p:
        return reject(LOW_PLANE_RATIO)
    s_rmse, s_depth, s_orient = rmse_score(rmse, params), r_depth, orientation_score(normal_world)
    s_geo = geometry_score(r_plane, s_rmse, s_depth, s_orient, params)
    result.update(s_rmse=s_rmse, s_depth=s_depth, s_orient=s_orient, s_geo=s_geo)
    if s_orient < params.min_orient_score:
        return reject(NOT_VERTICAL)
    if s_geo < params.eta_g:
        return reject(LOW_SCORE)
    return GateResult(passed=True, reason=OK, **result)
