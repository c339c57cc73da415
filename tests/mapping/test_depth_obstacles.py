"""The depth-camera obstacle layer on synthetic depth images: a pinhole camera 0.2 m above a flat
floor (as the sim's), a 3 cm plate the lidar's scan plane passes over, walls and a ceiling."""

from __future__ import annotations

import math

import numpy as np
import pytest
from bus_helpers import rect_room_scan

from services.mapping.depth_obstacles import (
    DepthObstacleLayer,
    DepthObstacleParams,
    combine,
    depth_points,
)
from services.mapping.occupancy import OccupancyGrid
from services.mapping.synthetic_depth import camera_pose, pinhole_K, render_depth
from shared.grid import OCCUPIED, UNKNOWN, GridSpec
from shared.pose import camera_on_pose
from sim_bridge.layouts.ground_truth import GroundTruthParams
from sim_bridge.sensors import CameraParams, apply_depth_noise

CAM = CameraParams()
K = pinhole_K(CAM.width_px, CAM.height_px, CAM.hfov_rad)
HW = (CAM.height_px, CAM.width_px)
SPEC = GridSpec((-1.0, -3.0), 0.05, (120, 120))  # x -1..5, y -3..3
PLATE = (1.02, -0.28, 0.0, 1.48, 0.28, 0.03)  # xmin, ymin, zmin, xmax, ymax, zmax
WALL = (3.52, -3.0, 0.0, 3.67, 3.0, 2.5)


def cam(x=0.0, y=0.0, yaw=0.0):
    return camera_pose(x, y, yaw, CAM.height_m)


def cells_of(box, spec=SPEC):
    """Boolean mask of the cells whose centre lies inside ``box``'s footprint."""
    xs, ys = spec.cell_centres()
    return (xs > box[0]) & (xs < box[3]) & (ys > box[1]) & (ys < box[4])


def near(mask, cells=1):
    """``mask`` grown by ``cells`` in every direction."""
    out = mask.copy()
    for dr in range(-cells, cells + 1):
        for dc in range(-cells, cells + 1):
            out |= np.roll(np.roll(mask, dr, 0), dc, 1)
    return out


def test_z_max_is_the_ground_truths_robot_height():
    assert DepthObstacleParams().z_max_m == GroundTruthParams().robot_height_m


def test_points_of_a_floor_pixel_lie_on_the_floor_where_the_ray_meets_it():
    T = cam(1.0, 2.0, 0.5)
    depth = render_depth(K, T, HW)
    pts = depth_points(depth, K, T, stride=1)
    assert pts.shape == (int(np.count_nonzero(depth)), 3)
    assert np.abs(pts[:, 2]).max() < 1e-6  # float32 depth
    # The bottom centre pixel looks down the camera's heading.
    v, u = HW[0] - 1, (HW[1] - 1) // 2
    d = float(depth[v, u])
    ahead = CAM.height_m * K[1, 1] / (v - K[1, 2])
    assert d == pytest.approx(ahead, rel=1e-5)
    i = np.flatnonzero(depth.ravel()).searchsorted(v * HW[1] + u)
    right = ahead * (u - K[0, 2]) / K[0, 0]  # metres to the right of the heading
    expected = [1.0 + ahead * math.cos(0.5) + right * math.sin(0.5),
                2.0 + ahead * math.sin(0.5) - right * math.cos(0.5), 0.0]
    np.testing.assert_allclose(pts[i], expected, atol=1e-5)
    # Subsampled: every 4th pixel of every 4th row, starting at pixel 2.
    assert depth_points(depth, K, T, stride=4).shape[0] == np.count_nonzero(depth[2::4, 2::4])


def test_a_low_plate_is_marked_and_the_empty_floor_around_it_is_not():
    layer = DepthObstacleLayer(SPEC)
    T = cam()
    hits = layer.update(render_depth(K, T, HW, [PLATE]), K, T)
    occ = layer.occupied()
    plate = cells_of(PLATE)
    assert hits == np.count_nonzero(occ) > 0
    assert not np.any(occ & ~plate), "only cells of the plate are marked"
    # The plate's near edge (what the robot would drive into) is marked across its width.
    front = plate & (np.cumsum(plate, axis=1) == 1)
    assert np.count_nonzero(occ & front) >= 0.9 * np.count_nonzero(front)
    # Seen again from a few poses while approaching, the plate fills in.
    for x in np.linspace(-0.6, 0.4, 6):
        for yaw in (-0.2, 0.0, 0.2):
            layer.update(render_depth(K, cam(x, 0.0, yaw), HW, [PLATE]), K, cam(x, 0.0, yaw))
    occ = layer.occupied()
    assert not np.any(occ & ~plate)
    assert np.count_nonzero(occ & plate) >= 0.5 * np.count_nonzero(plate)


def test_noisy_empty_floor_over_a_whole_episode_marks_nothing():
    """The sim's depth noise model, 300 frames (an episode's minute at 5 Hz) from many poses."""
    rng = np.random.default_rng(7)
    layer = DepthObstacleLayer(SPEC)
    for _ in range(300):
        T = cam(*rng.uniform((-0.5, -2.0, -math.pi), (3.5, 2.0, math.pi)))
        layer.update(apply_depth_noise(render_depth(K, T, HW), CAM, rng), K, T)
    assert layer.frames == 300
    assert layer.occupied_cells() == 0
    assert (layer.logodds <= 0).all()


def test_tall_walls_and_a_ceiling_are_not_marked_by_this_layer():
    rng = np.random.default_rng(3)
    ceiling = (-5.0, -5.0, 0.8, 10.0, 5.0, 0.9)
    wall_x = (-5.0, 2.52, 0.0, 10.0, 2.67, 2.5)  # along x, seen at a slant
    layer = DepthObstacleLayer(SPEC)
    for x in np.linspace(-0.5, 1.5, 9):
        for yaw in (-0.6, 0.0, 0.6, 1.2):
            T = cam(x, 0.0, yaw)
            depth = render_depth(K, T, HW, [WALL, wall_x, ceiling])
            layer.update(apply_depth_noise(depth, CAM, rng), K, T)
    assert layer.occupied_cells() == 0
    # Nav2's rule (no wall band) marks the foot of every wall: the lidar's job here.
    nav2 = DepthObstacleLayer(SPEC, DepthObstacleParams(wall_band_m=0.0))
    nav2.update(render_depth(K, cam(1.0), HW, [WALL, ceiling]), K, cam(1.0))
    assert nav2.occupied_cells() > 0
    assert not np.any(nav2.occupied() & ~near(cells_of(WALL)))


def test_a_plate_in_front_of_a_wall_is_marked_the_wall_is_not():
    layer = DepthObstacleLayer(SPEC)
    plate = (2.82, -0.28, 0.0, 3.28, 0.28, 0.04)
    for x in (0.0, 0.5, 1.0):
        layer.update(render_depth(K, cam(x), HW, [plate, WALL]), K, cam(x))
    occ = layer.occupied()
    assert np.count_nonzero(occ & cells_of(plate)) >= 10
    assert not np.any(occ & ~cells_of(plate))


def test_lidar_clearing_over_the_plate_does_not_erase_it():
    room = (-0.9, -2.9, 4.9, 2.9)
    lidar = OccupancyGrid(SPEC)
    layer = DepthObstacleLayer(SPEC)
    T = cam()
    layer.update(render_depth(K, T, HW, [PLATE]), K, T)
    plate = cells_of(PLATE) & layer.occupied()
    assert plate.any()
    for k in range(30):  # the scan plane passes over the plate: its rays clear its cells
        pose = np.array([0.3 * (k % 5), 0.1 * (k % 3), 0.0])
        lidar.update(pose, rect_room_scan(pose, room), -np.pi, 2 * np.pi / 360, 0.12, 3.5)
    lidar_ros = lidar.to_ros()
    assert np.all((lidar_ros[plate] >= 0) & (lidar_ros[plate] < 20)), "the lidar sees free floor"
    out = combine(lidar_ros, layer.occupied())
    assert np.all(out[plate] == OCCUPIED)
    # Elsewhere the lidar's values stand, unknown included.
    np.testing.assert_array_equal(out[~plate], lidar_ros[~plate])
    assert (out == UNKNOWN).any()


def test_combine_marks_camera_cells_occupied_and_known_and_keeps_the_rest():
    lidar = np.array([[-1, -1, 0], [30, 80, 0]], np.int8)
    camera = np.array([[True, False, False], [False, False, True]])
    np.testing.assert_array_equal(combine(lidar, camera), [[100, -1, 0], [30, 80, 100]])
    assert combine(lidar, None) is lidar
    with pytest.raises(ValueError, match="shapes differ"):
        combine(lidar, camera[:, :2])


def test_a_later_view_of_empty_floor_clears_a_stale_plate():
    layer = DepthObstacleLayer(SPEC)
    poses = [cam(x, y) for x in np.linspace(-0.5, 0.0, 11) for y in (-0.05, 0.05)]  # 5 cm apart
    for _ in range(3):  # seen often: log-odds at the upper clamp
        for T in poses:
            layer.update(render_depth(K, T, HW, [PLATE]), K, T)
    seen = layer.occupied().copy()
    assert np.count_nonzero(seen) >= 0.5 * np.count_nonzero(cells_of(PLATE))
    assert layer.logodds[seen].max() == layer.params.clamp_max_logodds
    # The plate was taken away; the robot comes by again.
    layer.update(render_depth(K, poses[0], HW), K, poses[0])
    assert np.count_nonzero(layer.occupied()[seen]) >= 0.9 * np.count_nonzero(seen), \
        "one view does not undo many"
    p = layer.params
    frames = math.ceil((p.clamp_max_logodds - math.log(p.occupied_threshold / (1 - p.occupied_threshold)))
                       / -math.log(p.p_miss / (1 - p.p_miss)))
    for _ in range(frames):
        for T in poses:
            layer.update(render_depth(K, T, HW), K, T)
    assert layer.occupied_cells() == 0


def test_points_beyond_max_range_are_ignored():
    far_plate = (3.3, -0.3, 0.0, 3.8, 0.3, 0.03)
    layer = DepthObstacleLayer(SPEC, DepthObstacleParams(max_range_m=3.0))
    layer.update(render_depth(K, cam(), HW, [far_plate]), K, cam())
    assert layer.occupied_cells() == 0
    r, c = SPEC.world_to_cell(np.array([3.5, 0.0]))
    assert layer.logodds[r, c] == 0
    longer = DepthObstacleLayer(SPEC, DepthObstacleParams(max_range_m=4.0))
    longer.update(render_depth(K, cam(), HW, [far_plate]), K, cam())
    assert longer.occupied_cells() > 0


def test_camera_pose_moves_with_odometry():
    T = cam(1.0, 0.0, 0.0)
    np.testing.assert_array_equal(camera_on_pose(T, np.array([1.0, 0, 0]), np.array([1.0, 0, 0])), T)
    moved = camera_on_pose(T, np.array([1.0, 0.0, 0.0]), np.array([2.0, 1.0, math.pi / 2]))
    np.testing.assert_allclose(moved, cam(2.0, 1.0, math.pi / 2), atol=1e-12)


@pytest.mark.parametrize("depth, K_, T, match", [
    (np.zeros((4, 4, 1), np.float32), K, np.eye(4), r"\(H, W\) image"),
    (np.zeros((0, 4), np.float32), K, np.eye(4), r"\(H, W\) image"),
    (np.full((4, 4), np.nan, np.float32), K, np.eye(4), "NaN"),
    (np.full((4, 4), np.inf, np.float32), K, np.eye(4), "NaN or infinite"),
    (np.full((4, 4), -1.0, np.float32), K, np.eye(4), "negative"),
    (np.ones((4, 4), np.int32), K, np.eye(4), "floating-point"),
    (np.ones((4, 4), np.float32), np.eye(2), np.eye(4), r"\(3, 3\) camera matrix"),
    (np.ones((4, 4), np.float32), np.zeros((3, 3)), np.eye(4), "fx, fy > 0"),
    (np.ones((4, 4), np.float32), K, np.eye(4)[:3], r"\(4, 4\) transform"),
    (np.ones((4, 4), np.float32), K, np.full((4, 4), np.nan), r"finite \(4, 4\)"),
])
def test_bad_input_is_a_clear_value_error(depth, K_, T, match):
    layer = DepthObstacleLayer(SPEC)
    with pytest.raises(ValueError, match=match):
        layer.update(depth, K_, T)
    with pytest.raises(ValueError, match=match):
        depth_points(depth, K_, T)
    assert layer.frames == 0 and not layer.logodds.any()


@pytest.mark.parametrize("kw, match", [
    ({"z_min_m": 0.3}, "z_min_m < z_max_m"),
    ({"max_range_m": 0.0}, "max_range_m"),
    ({"pixel_stride": 0}, "pixel_stride"),
    ({"wall_band_m": -0.1}, "wall_band_m"),
    ({"p_hit": 0.4}, "p_hit"),
    ({"occupied_threshold": 1.0}, "occupied_threshold"),
])
def test_bad_params_are_rejected(kw, match):
    with pytest.raises(ValueError, match=match):
        DepthObstacleParams(**kw)


def test_bad_pose_for_odometry_is_rejected():
    with pytest.raises(ValueError, match="pose_xyyaw"):
        camera_on_pose(np.eye(4), np.zeros(3), np.array([0.0, np.nan, 0.0]))
