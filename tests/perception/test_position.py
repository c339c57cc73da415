from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from services.perception import position as pos
from services.perception.camera import camera_to_world, intrinsics_from_hfov
from services.perception.geometry_gate import GateParams
from services.perception.position import PositionParams, locate
from services.perception.synthetic import DoorwayScene, doorway_box, render_depth

H, W = 240, 320
K = intrinsics_from_hfov(W, H, 1.047)
CAM_HEIGHT_M = 0.2
P = PositionParams()
G = GateParams()
RANGE = (G.depth_min_m, G.depth_max_m)
CAM_X, CAM_Y, CAM_YAW = 1.0, -2.0, 0.4
TOL_M = 0.05


def doorway_ahead(distance_m: float, oblique_rad: float = 0.0, **kw) -> DoorwayScene:
    """A doorway ``distance_m`` ahead of the camera, its wall turned ``oblique_rad`` away from
    facing the camera; 1 m wide, far wall 3 m behind it (depth ~6 m through the opening)."""
    cx = CAM_X + distance_m * np.cos(CAM_YAW)
    cy = CAM_Y + distance_m * np.sin(CAM_YAW)
    return DoorwayScene(cx, cy, CAM_YAW + np.pi / 2 + oblique_rad, **kw)


def frame(scene: DoorwayScene, yaw_rad: float = CAM_YAW):
    T = camera_to_world(CAM_X, CAM_Y, yaw_rad, CAM_HEIGHT_M)
    return render_depth(scene, K, T, (H, W)), T, doorway_box(scene, K, T, (H, W))


def error_m(result: pos.PositionResult, scene: DoorwayScene) -> float:
    return float(np.linalg.norm(result.p_xy - [scene.cx_m, scene.cy_m]))


def test_frontal_doorway_at_3m() -> None:
    scene = doorway_ahead(3.0, width_m=1.0, far_wall_offset_m=3.0)
    depth, T, box = frame(scene)
    # The opening centre looks through to the far wall, the strips beside it see the wall.
    assert depth[int(0.5 * (box[1] + box[3])), int(0.5 * (box[0] + box[2]))] == pytest.approx(
        6.0, abs=0.1
    )
    r = locate(box, depth, K, T, P, RANGE)
    assert r.method == pos.JAMBS
    assert error_m(r, scene) < TOL_M
    sep = np.linalg.norm(r.jambs_world[0, :2] - r.jambs_world[1, :2])
    assert sep == pytest.approx(scene.width_m, abs=TOL_M)


@pytest.mark.parametrize("oblique_deg", [-30.0, 30.0])
def test_oblique_doorway(oblique_deg: float) -> None:
    scene = doorway_ahead(3.0, np.deg2rad(oblique_deg))
    depth, T, box = frame(scene)
    r = locate(box, depth, K, T, P, RANGE)
    assert r.method == pos.JAMBS
    assert error_m(r, scene) < TOL_M


def test_doorway_off_the_optical_axis_and_far() -> None:
    scene = doorway_ahead(6.0, np.deg2rad(20.0))
    depth, T, box = frame(scene, yaw_rad=CAM_YAW + 0.25)
    r = locate(box, depth, K, T, P, RANGE)
    assert r.method == pos.JAMBS and error_m(r, scene) < TOL_M


def test_noisy_depth_and_imprecise_box_stay_within_the_target() -> None:
    rng = np.random.default_rng(3)
    scene = doorway_ahead(3.5, np.deg2rad(25.0))
    T = camera_to_world(CAM_X, CAM_Y, CAM_YAW, CAM_HEIGHT_M)
    exact = doorway_box(scene, K, T, (H, W))
    errors = []
    for _ in range(20):
        depth = render_depth(scene, K, T, (H, W), noise_sigma_m=0.02, rng=rng)
        box = exact + rng.uniform(-4.0, 4.0, 4).astype(np.float32)
        errors.append(error_m(locate(box, depth, K, T, P, RANGE), scene))
    assert max(errors) < 0.3  # the target radius, for every trial


def test_one_jamb_fallback() -> None:
    scene = doorway_ahead(3.0)
    depth, T, box = frame(scene)
    depth[:, int(np.ceil(box[2])) :] = 0.0  # nothing valid right of the box
    r = locate(box, depth, K, T, P, RANGE)
    assert r.method == pos.ONE_JAMB
    assert np.all(np.isnan(r.jambs_world[1]))
    assert error_m(r, scene) < TOL_M  # exact for a frontal wall


def test_plane_centroid_and_none_fallbacks() -> None:
    scene = doorway_ahead(3.0)
    depth, T, box = frame(scene)
    depth[:, : int(box[0])] = 0.0
    depth[:, int(np.ceil(box[2])) :] = 0.0
    centroid = np.array([5.0, 6.0, 1.0])
    r = locate(box, depth, K, T, P, RANGE, fallback_world=centroid)
    assert r.method == pos.PLANE_CENTROID and np.allclose(r.p_xy, centroid[:2])
    r = locate(box, depth, K, T, P, RANGE)
    assert r.method == pos.NONE and not r.ok and np.all(np.isnan(r.p_xy))


def test_implausible_separation_keeps_one_jamb() -> None:
    scene = doorway_ahead(3.0)
    depth, T, box = frame(scene)
    too_close = replace(P, min_jamb_separation_m=scene.width_m + 0.5)
    too_far = replace(P, max_jamb_separation_m=scene.width_m - 0.5)
    for params in (too_close, too_far):
        r = locate(box, depth, K, T, params, RANGE)
        assert r.method == pos.ONE_JAMB
        assert error_m(r, scene) < TOL_M


def test_wall_face_offset() -> None:
    # With no offset the estimate lies on the visible face, half a wall thickness short.
    scene = doorway_ahead(3.0)
    depth, T, box = frame(scene)
    r = locate(box, depth, K, T, replace(P, wall_offset_m=0.0), RANGE)
    assert error_m(r, scene) == pytest.approx(0.5 * scene.thickness_m, abs=0.01)


def test_column_percentile_matches_numpy() -> None:
    rng = np.random.default_rng(5)
    values = rng.uniform(0.5, 9.0, (30, 12))
    valid = rng.uniform(size=values.shape) < 0.6
    valid[0] = True
    expected = np.nanpercentile(np.where(valid, values, np.nan), P.near_percentile, axis=0)
    got = pos.column_percentile(values, valid, P.near_percentile)
    assert np.allclose(got, expected)


def test_line_fit() -> None:
    x = np.array([1.0, 2.0, 4.0])
    assert pos.line_fit(x, 3.0 * x - 1.0) == pytest.approx((3.0, -1.0))
    assert pos.line_fit(np.array([2.0, 2.0]), np.array([1.0, 3.0])) == pytest.approx((0.0, 2.0))


def test_bad_box_raises() -> None:
    depth, T, _ = frame(doorway_ahead(3.0))
    with pytest.raises(ValueError, match="box"):
        locate(np.array([10.0, 10.0, 5.0, 50.0]), depth, K, T, P, RANGE)


def test_grazing_view_gives_no_position() -> None:
    # The doorway sits on the optical axis, so the viewing ray meets the wall at 90 deg minus
    # the wall's turn: 20 deg is located exactly, 10 deg (below min_incidence_deg = 15) is a
    # grazing view (in the episode: 1.5 m errors from a far doorway's jamb paired with the end
    # of a nearer wall, or a box edge a few pixels off) and gives none.
    assert P.min_incidence_deg == 15.0
    scene = doorway_ahead(3.0, np.deg2rad(70.0))
    depth, T, box = frame(scene)
    r = locate(box, depth, K, T, P, RANGE)
    assert r.method == pos.JAMBS and error_m(r, scene) < TOL_M
    scene = doorway_ahead(3.0, np.deg2rad(80.0))
    depth, T, box = frame(scene)
    r = locate(box, depth, K, T, P, RANGE)
    assert r.method == pos.NONE and np.all(np.isnan(r.p_xy))


def test_occluder_beside_the_box_gives_no_position() -> None:
    # Nothing valid right of the box and an occluder 0.6 m away covering the left strip: the
    # box (94 px for a 1 m opening at 3 m, fx 277) spans 94 * 0.6 / 277 = 0.2 m at the
    # occluder's depth, narrower than min_opening_m = 0.4: not the doorway's wall. Before, the
    # box-centre ray at 0.6 m put the doorway 2.4 m short.
    scene = doorway_ahead(3.0)
    depth, T, box = frame(scene)
    x0, x1 = int(np.floor(box[0])), int(np.ceil(box[2]))
    depth[:, x1:] = 0.0
    depth[:, : x0] = 0.6
    assert (box[2] - box[0]) * 0.6 / K[0, 0] == pytest.approx(0.2, abs=0.01)
    r = locate(box, depth, K, T, P, RANGE)
    assert r.method == pos.NONE and not r.ok
    # The same occluder 1.5 m away: the box spans 0.5 m there, so it stays a one-jamb estimate.
    depth[:, : x0] = 1.5
    r = locate(box, depth, K, T, P, RANGE)
    assert r.method == pos.ONE_JAMB


def test_box_cut_by_the_image_border() -> None:
    # A box whose left edge is the image border (the doorway runs on out of view): its left
    # strip has no column in the image, so the only jamb is the right one, and the box centre is
    # not the opening's; no position. Before, the centre of the visible part was taken: the box
    # (0 .. 206.6 px) centre is 56.2 px left of the principal point, 56.2 / 277.2 * 2.94 m
    # (the wall face) = 0.60 m left of the true centre, plus the 0.06 m offset along the ray.
    scene = doorway_ahead(3.0)
    depth, T, box = frame(scene)
    cut = box.copy()
    cut[0] = 0.0
    r = locate(cut, depth, K, T, P, RANGE)
    assert r.method == pos.NONE
    assert np.all(np.isnan(r.jambs_world[0])) and np.all(np.isfinite(r.jambs_world[1]))
    old = locate(cut, depth, K, T, replace(P, strip_min_px=0, border_margin_px=0.0), RANGE)
    assert old.method == pos.ONE_JAMB and error_m(old, scene) == pytest.approx(0.60, abs=0.02)


def test_far_doorway_behind_a_nearer_wall_end_gives_no_position() -> None:
    # A 1 m doorway 4 m ahead (box 124.3 .. 194.7 px) whose right part is hidden by the end of
    # a nearer wall 1.5 m away from column 175 on, which ends the box. Left jamb: u 124.3 at the
    # wall face z 3.94, x = -35.2 / 277.2 * 3.94 = -0.50; right "jamb": u 175 at z 1.5,
    # x = 15.0 / 277.2 * 1.5 = 0.08. They are 2.5 m apart (a plausible separation) but their
    # line meets the viewing ray to their midpoint at asin(0.16) = 9 deg < min_incidence_deg:
    # two surfaces, no position. Before, their midpoint was taken, 1.3 m short of the doorway.
    scene = doorway_ahead(4.0)
    depth, T, box = frame(scene)
    u_occ = 175
    depth[:, u_occ:] = 1.5
    cut = box.copy()
    cut[2] = u_occ - 0.5
    r = locate(cut, depth, K, T, P, RANGE)
    assert r.method == pos.NONE and np.all(np.isfinite(r.jambs_world))
    sep = np.linalg.norm(r.jambs_world[0, :2] - r.jambs_world[1, :2])
    assert sep == pytest.approx(2.5, abs=0.1)
    assert P.min_jamb_separation_m < sep < P.max_jamb_separation_m
    old = locate(cut, depth, K, T, replace(P, min_incidence_deg=0.0), RANGE)
    assert old.method == pos.JAMBS and error_m(old, scene) == pytest.approx(1.3, abs=0.1)


def test_one_jamb_on_a_grazing_wall_gives_no_position() -> None:
    # One jamb (nothing valid right of the box) on a wall turned 80 deg from facing the camera:
    # its strip's depth gradient puts the left edge ray (0.6 deg off the axis) at about
    # 90 - 80 = 10 deg to the wall, below min_incidence_deg: the box-centre ray at the jamb's
    # depth, exact only for a frontal wall, is 0.44 m off here, so no position. (min_opening_m
    # off: this 1 m opening spans only 0.3 m frontally at that depth.)
    scene = doorway_ahead(3.0, np.deg2rad(80.0))
    depth, T, box = frame(scene)
    depth[:, int(np.ceil(box[2])) :] = 0.0
    params = replace(P, min_opening_m=0.0)
    r = locate(box, depth, K, T, params, RANGE)
    assert r.method == pos.NONE and np.all(np.isfinite(r.jambs_world[0]))
    old = locate(box, depth, K, T, replace(params, min_incidence_deg=0.0), RANGE)
    assert old.method == pos.ONE_JAMB and error_m(old, scene) == pytest.approx(0.44, abs=0.02)


def test_strip_incidence_sin() -> None:
    # A frontal plane z = 2 (slope 0): the ray of column u meets it at 90 deg minus the ray's
    # angle off the axis. A plane turned 45 deg, x = z - 1 (1/z = (1 - x/z) = 1 - (u - cx) /
    # fx): the axis ray (u = cx) meets it at 45 deg.
    fx, cx = K[0, 0], K[0, 2]
    u = cx + fx * np.tan(np.deg2rad(20.0))
    assert pos.strip_incidence_sin(0.0, 0.5, u, K) == pytest.approx(np.cos(np.deg2rad(20.0)))
    assert pos.strip_incidence_sin(-1.0 / fx, 1.0 + cx / fx, cx, K) == pytest.approx(np.sqrt(0.5))
