"""The SAPIEN scene rendered for real (lavapipe on the CPU): depth, labels, lidar, footprint."""

from __future__ import annotations

import gc
import math

import numpy as np
import pytest
from sim_rooms import FACE_M, door_room, square_room

from sim_bridge.layouts import ground_truth as gtm
from sim_bridge.robot import RobotParams
from sim_bridge.scene import Scene
from sim_bridge.sensors import NO_RETURN, CameraParams, LidarParams


def _project(frame, xyz_world):
    """Pixel (u, v) of a world point and its depth, through the frame's own K and pose."""
    p = np.linalg.inv(frame.T_world_cam) @ np.append(xyz_world, 1.0)
    uvw = frame.K @ p[:3]
    return uvw[0] / uvw[2], uvw[1] / uvw[2], p[2]


def test_depth_of_a_wall_two_metres_ahead(door_scene):
    c = CameraParams()
    # Camera optical centre 2.0 m in front of the +x wall face, away from the doorway.
    pose = np.array([FACE_M - 2.0 - c.forward_m, -1.0, 0.0])
    f = door_scene.render(pose)
    assert f.rgb.shape == (c.height_px, c.width_px, 3) and f.rgb.dtype == np.uint8
    assert f.depth_m.dtype == np.float32 and f.seg.dtype == np.int32
    h, w = c.height_px // 2, c.width_px // 2
    np.testing.assert_allclose(f.depth_m[h - 1 : h + 1, w - 1 : w + 1], 2.0, atol=0.02)
    # Depth is along the optical axis, so the whole wall plane reads 2.0 m.
    x_wall = [i for i, n in door_scene.actor_name.items() if n == "wall:1"]  # +x wall, y < 0 part
    assert int(f.seg[h, w]) in x_wall
    wall = np.isin(f.seg, x_wall)
    assert wall.sum() > 0.3 * wall.size
    np.testing.assert_allclose(f.depth_m[wall], 2.0, atol=0.02)


def test_back_projected_depth_lands_on_the_wall(door_scene):
    # K, depth and T_world_cam together: every wall pixel back-projects onto the plane x = FACE_M.
    f = door_scene.render(np.array([0.0, -1.0, 0.3]))
    k_inv = np.linalg.inv(f.K)
    v, u = np.nonzero((f.depth_m > 0) & np.isin(f.seg, [i for i, k in door_scene.actor_kind.items() if k == "wall"]))
    rays = k_inv @ np.stack([u, v, np.ones_like(u)]).astype(np.float64)
    pts_cam = rays * f.depth_m[v, u]
    pts = (f.T_world_cam[:3, :3] @ pts_cam).T + f.T_world_cam[:3, 3]
    # Not the -y wall on the right of the view, nor the wall ends hidden in the door frame.
    on_x_wall = (pts[:, 1] > -FACE_M + 0.05) & (np.abs(pts[:, 1]) > 0.6)
    assert on_x_wall.sum() > 1000
    np.testing.assert_allclose(pts[on_x_wall, 0], FACE_M, atol=0.01)
    assert np.abs(pts[:, 2] - 0.5).max() < 2.5  # between floor and wall top


def test_camera_pose_is_opencv_and_faces_along_the_yaw(door_scene):
    c = CameraParams()
    t = door_scene.camera_pose(np.array([1.0, 2.0, math.pi / 2]))
    np.testing.assert_allclose(t[:3, 2], [0.0, 1.0, 0.0], atol=1e-12)  # z forward = world +y
    np.testing.assert_allclose(t[:3, 1], [0.0, 0.0, -1.0], atol=1e-12)  # y down
    np.testing.assert_allclose(t[:3, 3], [1.0, 2.0 + c.forward_m, c.height_m], atol=1e-12)


def test_door_frame_pixels_carry_that_doorways_ids(door_scene):
    layout = door_room()
    d = layout.doorways[0]
    f = door_scene.render(np.array([0.3, 0.0, 0.0]))  # facing the framed doorway in the +x wall
    ids = door_scene.doorway_actor_ids[0]
    assert {door_scene.actor_kind[i] for i in ids} == {"frame"}
    for side in (-1.0, 1.0):  # the middle of each jamb's face, at 0.6 m height
        jamb_y = side * (0.5 * d.width_m + 0.035)
        u, v, _ = _project(f, np.array([d.cx - 0.5 * d.wall_thickness_m - 0.02, jamb_y, 0.6]))
        assert int(f.seg[int(round(v)), int(round(u))]) in ids
    # Through the opening the camera sees nothing of this doorway.
    u, v, _ = _project(f, np.array([d.cx + 1.0, 0.0, 0.4]))
    assert int(f.seg[int(round(v)), int(round(u))]) not in ids
    assert np.isin(f.seg, list(ids)).sum() > 500


def test_doorway_ids_by_style(door_scene):
    kinds = [{door_scene.actor_kind[i] for i in ids} for ids in door_scene.doorway_actor_ids]
    assert kinds == [{"frame"}, {"frame", "leaf"}, set()]
    all_door = set().union(*door_scene.doorway_actor_ids)
    assert set(door_scene.actor_kind.values()) == {"floor", "ceiling", "wall", "frame", "leaf", "furniture", "distractor"}
    assert all(door_scene.actor_kind[i] in ("frame", "leaf") for i in all_door)


def _analytic_ranges(x, y, angles):
    """Distance from (x, y) along each angle to the square room's inner faces."""
    c, s = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (FACE_M - x) / c, np.where(c < 0, (-FACE_M - x) / c, np.inf))
        ty = np.where(s > 0, (FACE_M - y) / s, np.where(s < 0, (-FACE_M - y) / s, np.inf))
    return np.minimum(tx, ty)


@pytest.mark.parametrize("yaw", [0.0, 0.7])
def test_noise_free_lidar_matches_the_room(square_scene, yaw):
    p = LidarParams()
    x, y = 0.5, -0.3
    true = square_scene.lidar_true(np.array([x, y, yaw]))
    expect = _analytic_ranges(x, y, yaw + p.angle_min_rad + np.arange(p.beams) * p.angle_increment_rad)
    np.testing.assert_allclose(true, expect, atol=1e-4)


def test_noisy_lidar_within_three_sigma_at_the_axes_and_diagonals(square_scene):
    p = LidarParams()
    x, y = 0.5, -0.3
    scan = square_scene.lidar(np.array([x, y, 0.0]), np.random.default_rng(11))
    assert scan.shape == (p.beams,) and scan.dtype == np.float32
    beams = np.arange(0, p.beams, p.beams // 8)  # 0, 45, ..., 315 degrees
    hand = {0: FACE_M - x, 90: FACE_M - y, 180: FACE_M + x, 270: FACE_M + y}
    for b in beams:
        deg = int(round(math.degrees(b * p.angle_increment_rad)))
        expect = hand.get(deg, _analytic_ranges(x, y, np.array([b * p.angle_increment_rad]))[0])
        assert abs(scan[b] - expect) < 3 * p.sigma_m, (deg, scan[b], expect)


def test_beams_beyond_range_read_no_return(square_scene):
    p = LidarParams()
    scan = square_scene.lidar(np.array([1.5, 1.5, 0.0]))
    far = _analytic_ranges(1.5, 1.5, np.arange(p.beams) * p.angle_increment_rad) > p.range_max_m
    assert far.any()
    assert (scan[far] == NO_RETURN).all()
    assert np.isfinite(scan[~far]).all()


def test_footprint_against_a_wall_a_cylinder_and_a_picture(door_scene):
    r = RobotParams().footprint_radius_m
    assert not door_scene.footprint_collides(FACE_M - r - 0.01, -1.0, r)
    assert door_scene.footprint_collides(FACE_M - r + 0.01, -1.0, r)
    cyl = door_room().cylinders[0]
    assert not door_scene.footprint_collides(cyl.cx + cyl.radius_m + r + 0.01, cyl.cy, r)
    assert door_scene.footprint_collides(cyl.cx + cyl.radius_m + r - 0.01, cyl.cy, r)
    # The picture hangs at 1.2 m: its footprint reaches 0.02 m off the -y wall, and a robot
    # closer to the wall than that would still be stopped by the wall, not by the picture.
    pic = door_room().distractors[0]
    assert door_scene.clearance_m(np.array([[pic.cx, pic.cy]]))[0] > 0.0


def test_footprint_agrees_with_the_ground_truth_grid(door_scene):
    layout = door_room()
    gp = gtm.GroundTruthParams()
    spec = gtm.grid_spec(layout, gp)
    occ = gtm.rasterize(layout, spec, gp)
    trav = gtm.traversable(occ, spec.resolution_m, RobotParams().footprint_radius_m)
    xs, ys = spec.cell_centres()
    clear = door_scene.clearance_m(np.stack([xs.ravel(), ys.ravel()], 1)).reshape(spec.shape)
    free_here = clear >= RobotParams().footprint_radius_m
    disagree = free_here != trav
    # Cells differ only within a cell of the footprint boundary (the grid rasterises).
    margin = np.abs(clear - RobotParams().footprint_radius_m)
    assert disagree.any() and (margin[disagree] <= spec.resolution_m).all()
    assert disagree.mean() < 0.1


def test_many_scenes_one_after_another_release_their_memory():
    def rss_mb():
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * 4096 / 1e6

    layout = square_room()
    pose = np.array([FACE_M - 2.0 - CameraParams().forward_m, 0.0, 0.0])
    depths, sizes = [], []
    for k in range(5):
        with Scene(layout, seed=k) as s:
            depths.append(float(s.render(pose).depth_m[120, 160]))
        gc.collect()
        sizes.append(rss_mb())
    assert depths == pytest.approx([2.0] * 5, abs=0.02)
    assert sizes[-1] - sizes[1] < 40.0, sizes


def test_split_render_gives_the_same_frame_and_guards_its_order(door_scene):
    pose = np.array([0.2, -0.5, 0.4])
    whole = door_scene.render(pose)
    door_scene.start_render(pose)
    with pytest.raises(RuntimeError, match="twice"):
        door_scene.start_render(pose)
    lidar_meanwhile = door_scene.lidar(pose)
    split = door_scene.finish_render()
    assert split.rgb.tobytes() == whole.rgb.tobytes() and split.depth_m.tobytes() == whole.depth_m.tobytes()
    np.testing.assert_array_equal(lidar_meanwhile, door_scene.lidar(pose))
    with pytest.raises(RuntimeError, match="without start_render"):
        door_scene.finish_render()


def _point_lights(scene: Scene) -> np.ndarray:
    import sapien

    lights = [c for c in scene._render_system.lights if isinstance(c, sapien.render.RenderPointLightComponent)]
    return np.array([c.global_pose.p for c in lights])


def test_each_light_region_gets_point_lights_of_its_own():
    from sim_bridge.scene import MAX_POINT_LIGHTS, SceneParams

    p = SceneParams()
    regions = [(0.0, 0.0, 1.0, 1.0), (50.0, 0.0, 51.0, 1.0), (100.0, 5.0, 101.0, 6.0)]
    with Scene(square_room(), seed=3, light_regions=regions) as s:
        pos = _point_lights(s)
    assert len(regions) <= len(pos) <= len(regions) * p.point_lights_max
    assert np.allclose(pos[:, 2], p.point_light_z_m)
    for xmin, ymin, xmax, ymax in regions:
        inside = (pos[:, 0] >= xmin) & (pos[:, 0] <= xmax) & (pos[:, 1] >= ymin) & (pos[:, 1] <= ymax)
        assert 1 <= inside.sum() <= p.point_lights_max
    # Without regions the room's own bounds hold every light, drawn as before.
    with Scene(square_room(), seed=3) as s:
        xmin, ymin, xmax, ymax = s.bounds_m
        pos = _point_lights(s)
    assert ((pos[:, 0] >= xmin) & (pos[:, 0] <= xmax) & (pos[:, 1] >= ymin) & (pos[:, 1] <= ymax)).all()
    too_many = [(0.0, 0.0, 1.0, 1.0)] * (MAX_POINT_LIGHTS // p.point_lights_max + 1)
    with pytest.raises(ValueError, match="at most"):
        Scene(square_room(), seed=3, light_regions=too_many)
