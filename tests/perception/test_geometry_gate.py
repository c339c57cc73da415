from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from services.perception import geometry_gate as gg
from services.perception.camera import camera_to_world, intrinsics_from_hfov
from services.perception.geometry_gate import GateParams, gate, patch_bounds
from services.perception.synthetic import DoorwayScene, render_depth

H, W = 240, 320
K = intrinsics_from_hfov(W, H, 1.047)
CAM_HEIGHT_M = 0.2
T = camera_to_world(0.0, 0.0, 0.0, CAM_HEIGHT_M)
P = GateParams()
BOX = np.array([110.0, 60.0, 210.0, 200.0], dtype=np.float32)  # shorter side 100 px


def patch_side(box: np.ndarray) -> int:
    short = min(box[2] - box[0], box[3] - box[1])
    return min(max(int(round(P.patch_scale * short)), P.patch_min_px), P.patch_max_px)


def wall(depth_m: float) -> np.ndarray:
    return np.full((H, W), depth_m, dtype=np.float32)


def floor_depth() -> np.ndarray:
    v = np.mgrid[0:H, 0:W][0].astype(np.float64)
    with np.errstate(divide="ignore"):
        d = np.where(v > K[1, 2] + 1, CAM_HEIGHT_M * K[1, 1] / (v - K[1, 2]), 0.0)
    return d.astype(np.float32)


def test_patch_size_rule() -> None:
    r0, r1, c0, c1 = patch_bounds(BOX, (H, W), P)
    side = patch_side(BOX)
    assert (r1 - r0, c1 - c0) == (side, side)
    assert abs(0.5 * (r0 + r1) - 130) <= 1 and abs(0.5 * (c0 + c1) - 160) <= 1
    tiny = np.array([100.0, 100.0, 105.0, 140.0])
    r0, r1, c0, c1 = patch_bounds(tiny, (H, W), P)
    assert r1 - r0 == P.patch_min_px
    huge = np.array([0.0, 0.0, 300.0, 239.0])
    r0, r1, c0, c1 = patch_bounds(huge, (H, W), P)
    assert r1 - r0 == P.patch_max_px


def test_vertical_plane_at_2m_passes_with_hand_computed_score() -> None:
    depth = wall(2.0)
    r0, r1, c0, c1 = patch_bounds(BOX, (H, W), P)
    depth[r0:r1, c0 : c1 : 4] = 0.0  # every 4th patch column invalid
    side = patch_side(BOX)
    n_valid = side * side - side * len(range(0, side, 4))
    r_depth = n_valid / side**2
    # Points exactly on the plane: r_plane = 1, rmse = 0 so s_rmse = 1, normal horizontal
    # so s_orient = 1; s_depth = r_depth.
    expected = P.w_plane * 1.0 + P.w_rmse * 1.0 + P.w_depth * r_depth + P.w_orient * 1.0
    g = gate(BOX, depth, K, T, P)
    assert g.passed and g.reason == gg.OK
    assert g.n_valid == n_valid
    assert g.r_depth == pytest.approx(r_depth)
    assert g.r_plane == pytest.approx(1.0)
    assert g.rmse_m == pytest.approx(0.0, abs=1e-6)
    assert g.s_orient == pytest.approx(1.0, abs=1e-9)
    assert g.s_geo == pytest.approx(expected, abs=1e-5)
    assert abs(g.normal_world[0]) == pytest.approx(1.0)  # faces the camera (world x)
    assert g.centroid_world[0] == pytest.approx(2.0, abs=1e-5)


def test_residual_term_from_a_known_rmse() -> None:
    e = 0.2 * P.plane_residual_m
    v, u = np.mgrid[0:H, 0:W]
    depth = (2.0 + np.where((u + v) % 2 == 0, e, -e)).astype(np.float32)
    g = gate(BOX, depth, K, T, P)
    s_rmse = 1.0 - e / P.plane_residual_m
    expected = P.w_plane + P.w_rmse * s_rmse + P.w_depth + P.w_orient
    assert g.passed
    assert g.rmse_m == pytest.approx(e, rel=1e-3)
    assert g.s_geo == pytest.approx(expected, abs=1e-3)


def test_tilted_camera_still_sees_a_vertical_wall() -> None:
    pitch = np.deg2rad(20.0)
    T_tilt = camera_to_world(0.0, 0.0, 0.0, 1.0, pitch_rad=pitch)
    scene = DoorwayScene(3.0, 5.0, np.pi / 2)  # opening far to the left, out of view
    depth = render_depth(scene, K, T_tilt, (H, W))
    box = np.array([120.0, 20.0, 200.0, 110.0])
    g = gate(box, depth, K, T_tilt, P)
    assert g.passed
    assert g.s_orient == pytest.approx(1.0, abs=1e-4)
    # The same plane seen by a camera believed level is tilted by the pitch.
    g_level = gate(box, depth, K, camera_to_world(0.0, 0.0, 0.0, 1.0), P)
    assert g_level.s_orient == pytest.approx(1.0 - np.sin(pitch), abs=1e-3)


def test_floor_patch_fails_on_orientation() -> None:
    box = np.array([120.0, 160.0, 200.0, 235.0])
    g = gate(box, floor_depth(), K, T, P)
    assert not g.passed and g.reason == gg.NOT_VERTICAL
    assert g.s_orient == pytest.approx(0.0, abs=1e-6)
    assert abs(g.normal_world[2]) == pytest.approx(1.0)
    # The paper's eq. 6 alone passes it: orientation is only w_orient of the score.
    paper = gate(box, floor_depth(), K, T, replace(P, min_orient_score=0.0))
    assert paper.passed
    assert paper.s_geo == pytest.approx(P.w_plane + P.w_rmse + P.w_depth, abs=1e-5)


def test_too_few_valid_pixels() -> None:
    depth = np.zeros((H, W), dtype=np.float32)
    depth[130, 158:158 + P.min_valid_samples - 1] = 2.0
    g = gate(BOX, depth, K, T, P)
    assert g.reason == gg.TOO_FEW_VALID and g.n_valid == P.min_valid_samples - 1


def test_out_of_range_depth() -> None:
    too_far = wall(P.depth_max_m + 2.0)
    assert gate(BOX, too_far, K, T, P).reason == gg.TOO_FEW_VALID
    too_near = wall(0.5 * P.depth_min_m)
    assert gate(BOX, too_near, K, T, P).reason == gg.TOO_FEW_VALID
    # Some in range, but fewer than eta_d of the patch.
    r0, r1, c0, c1 = patch_bounds(BOX, (H, W), P)
    n_in = int(0.5 * P.eta_d * (r1 - r0) * (c1 - c0))
    assert n_in >= P.min_valid_samples
    rows, cols = np.unravel_index(np.arange(n_in), (r1 - r0, c1 - c0))
    too_far[rows + r0, cols + c0] = 2.0
    g = gate(BOX, too_far, K, T, P)
    assert g.reason == gg.LOW_VALID_RATIO
    assert g.r_depth == pytest.approx(n_in / ((r1 - r0) * (c1 - c0)))


def test_strong_noise_fails_on_plane_ratio() -> None:
    rng = np.random.default_rng(7)
    depth = (5.0 + rng.normal(0.0, 1.0, (H, W))).astype(np.float32)
    box = np.array([100.0, 40.0, 220.0, 200.0])
    g = gate(box, depth, K, T, P)
    assert g.reason == gg.LOW_PLANE_RATIO
    assert g.r_plane < P.eta_p


def test_collinear_points_fail_the_plane_fit() -> None:
    box = np.array([150.0, 120.0, 161.0, 135.0])  # patch clamped to the smallest side
    r0, r1, c0, c1 = patch_bounds(box, (H, W), P)
    assert 1 / (r1 - r0) >= P.eta_d
    depth = np.zeros((H, W), dtype=np.float32)
    depth[r0, c0:c1] = 2.0  # one valid row at constant depth: a line
    assert gate(box, depth, K, T, P).reason == gg.PLANE_FIT_FAILED


def test_low_score() -> None:
    g = gate(BOX, wall(2.0), K, T, replace(P, eta_g=1.01))
    assert g.reason == gg.LOW_SCORE and g.s_geo == pytest.approx(1.0, abs=1e-5)


def test_invalid_boxes_and_inputs() -> None:
    for box in ([np.nan, 0, 10, 10], [50, 50, 40, 80], [400, 300, 500, 400]):
        assert gate(np.array(box, float), wall(2.0), K, T, P).reason == gg.INVALID_BOX
    with pytest.raises(ValueError, match="depth_m"):
        gate(BOX, np.zeros((H, W, 1), np.float32), K, T, P)
    with pytest.raises(ValueError, match="K"):
        gate(BOX, wall(2.0), np.eye(2), T, P)
    with pytest.raises(ValueError, match="T_world_cam"):
        gate(BOX, wall(2.0), K, np.full((4, 4), np.nan), P)


def test_patch_clipped_by_the_image_border_uses_what_exists() -> None:
    box = np.array([-60.0, -60.0, 60.0, 60.0])  # detector boxes may extend past the image
    r0, r1, c0, c1 = patch_bounds(box, (H, W), P)
    assert (r0, c0) == (0, 0) and r1 == c1 == P.patch_max_px - P.patch_max_px // 2
    g = gate(box, wall(2.0), K, T, P)
    assert g.passed and g.r_depth == pytest.approx(1.0)
