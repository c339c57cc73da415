"""The simulator core: collisions, lockstep determinism, resets, ground truth, top-down view."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from sim_rooms import FACE_M, door_room, square_room

from sim_bridge.robot import OdometryParams
from sim_bridge.simulator import SimParams, Simulator

COMMANDS = [(0.26, 0.0), (0.26, 0.5), (0.1, -1.0), (0.0, 1.82), (0.26, 0.0), (-0.1, 0.0), (0.2, 0.3)]


@pytest.fixture(scope="module")
def sim():
    s = Simulator()
    yield s
    s.close()


@pytest.fixture
def other():
    """A second simulator, for tests that compare two."""
    s = Simulator()
    yield s
    s.close()


def _same(a, b):
    assert a.tick == b.tick and a.collided == b.collided and a.collisions == b.collisions
    for name in ("pose_xyyaw", "odom_xyyaw", "velocity", "scan"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    assert (a.camera is None) == (b.camera is None)
    if a.camera is not None:
        for name in ("rgb", "depth_m", "seg", "K", "T_world_cam"):
            assert getattr(a.camera, name).tobytes() == getattr(b.camera, name).tobytes(), name


def test_driving_into_a_wall_stops_the_robot_before_it_penetrates(sim):
    layout = square_room()
    sim.reset(layout, 0, seed=1)
    p = sim.params
    r = sim.robot.footprint_radius_m
    frames = [sim.step(sim.robot.max_linear_mps, 0.0) for _ in range(90)]  # 2.3 m of command
    xs = np.array([f.pose_xyyaw[0] for f in frames])
    assert xs.max() <= FACE_M - r + 1e-9
    assert xs[-1] >= FACE_M - r - p.collision_step_m
    blocked = [f for f in frames if f.collided]
    assert blocked and frames[-1].collisions == len(blocked)
    assert all(f.velocity.tolist() == [0.0, 0.0] for f in blocked)
    assert all(sim.scene.clearance_m(f.pose_xyyaw[None, :2])[0] >= r - 1e-9 for f in frames)
    # Backing away is free again.
    f = sim.step(-sim.robot.max_linear_mps, 0.0)
    assert not f.collided and f.pose_xyyaw[0] < xs[-1]
    assert f.collisions == frames[-1].collisions


def test_turning_in_place_against_a_wall_is_not_a_collision(sim):
    sim.reset(square_room(), 0, seed=1)
    for _ in range(90):
        sim.step(0.26, 0.0)
    before = sim.frame.collisions
    f = sim.step(0.0, 1.0)
    assert not f.collided and f.collisions == before


def test_camera_frames_on_every_second_tick(sim):
    sim.reset(door_room(), 0, seed=2)
    n = sim.params.sensors.camera.every_n_ticks
    ticks = [sim.frame] + [sim.step(0.1, 0.0) for _ in range(4)]
    assert [f.tick for f in ticks] == [0, 1, 2, 3, 4]
    assert [f.camera is not None for f in ticks] == [k % n == 0 for k in range(5)]
    assert ticks[2].sim_time_s == pytest.approx(2 * sim.params.tick_s)


def test_the_lidar_scans_at_5_hz_on_the_camera_ticks_and_the_ticks_between_carry_none(sim):
    # The LDS-01 turns at 300 rpm: a scan every second 0.1 s tick, the camera's ticks.
    sim.reset(door_room(), 0, seed=2)
    beams = sim.params.sensors.lidar.beams
    ticks = [sim.frame] + [sim.step(0.1, 0.0) for _ in range(5)]
    assert [len(f.scan) for f in ticks] == [beams, 0, beams, 0, beams, 0]
    assert [f.camera is not None for f in ticks] == [len(f.scan) > 0 for f in ticks]
    assert all(f.scan.dtype == np.float32 for f in ticks)
    # A scan is what the scene's lidar reads where the robot stands (beyond the noise, 1 cm).
    true = sim.scene.lidar(ticks[4].pose_xyyaw)
    hit = np.isfinite(true) & np.isfinite(ticks[4].scan)
    assert hit.sum() > beams // 2
    assert np.abs(ticks[4].scan[hit] - true[hit]).max() < 6 * sim.params.sensors.lidar.sigma_m


def test_two_simulators_with_one_seed_give_byte_identical_frames(sim, other):
    layout = door_room()
    sim.reset(layout, 0, seed=5)
    other.reset(layout, 0, seed=5)
    _same(sim.frame, other.frame)
    for cmd in COMMANDS:
        _same(sim.step(*cmd), other.step(*cmd))
    # Another seed draws other noise.
    other.reset(layout, 0, seed=6)
    sim.reset(layout, 0, seed=5)
    assert sim.frame.scan.tobytes() != other.frame.scan.tobytes()


def test_a_frame_sent_before_its_image_is_rendered_is_the_same_frame(sim, other):
    # The sim bridge publishes a camera tick's frame while its image renders (camera_later):
    # the frame, then the image finish_camera gives, are bit for bit those of a plain step.
    layout = door_room()
    sim.reset(layout, 0, seed=5)
    other.reset(layout, 0, seed=5)
    pending = 0
    for cmd in COMMANDS * 2:
        plain, later = sim.step(*cmd), other.step(*cmd, camera_later=True)
        assert later.camera is None and later.camera_pending == (plain.camera is not None)
        assert later.camera_tick == plain.camera_tick
        if later.camera_pending:
            pending += 1
            with pytest.raises(RuntimeError, match="pending"):
                other.step(*cmd)  # the image first
            camera = other.finish_camera()
            assert other.frame.camera is camera and not other.frame.camera_pending
            later = other.frame
        _same(plain, later)
    assert pending == 7  # every second tick of 14
    with pytest.raises(RuntimeError, match="without a pending camera frame"):
        other.finish_camera()


def test_a_reset_mid_episode_starts_clean(sim, other):
    layout = door_room()
    other.reset(layout, 1, seed=9)
    first = [other.frame] + [other.step(*c) for c in COMMANDS[:3]]
    sim.reset(layout, 0, seed=9)
    for _ in range(60):  # wander and bump into things
        sim.step(0.26, 0.4)
    sim.reset(layout, 1, seed=9)
    assert sim.frame.tick == 0 and sim.frame.collisions == 0
    np.testing.assert_array_equal(sim.frame.velocity, [0.0, 0.0])
    again = [sim.frame] + [sim.step(*c) for c in COMMANDS[:3]]
    for a, b in zip(first, again, strict=True):
        _same(a, b)


def test_the_odometry_drifts_by_default_and_is_the_true_pose_with_drift_off(sim):
    sim.reset(door_room(), 0, seed=3)  # the default: drift on
    for cmd in COMMANDS:
        g = sim.step(*cmd)
    true = Simulator(SimParams(odometry=OdometryParams(drift=False)))
    try:
        true.reset(door_room(), 0, seed=3)
        for cmd in COMMANDS:
            f = true.step(*cmd)
            np.testing.assert_array_equal(f.odom_xyyaw, f.pose_xyyaw)
        np.testing.assert_array_equal(g.pose_xyyaw, f.pose_xyyaw)  # drift never moves the robot
        assert 1e-4 < np.linalg.norm(g.odom_xyyaw[:2] - g.pose_xyyaw[:2]) < 0.1
    finally:
        true.close()


def test_bad_input_is_refused(sim):
    with pytest.raises(ValueError, match="start_index"):
        sim.reset(door_room(), 5)
    sim.reset(door_room(), 0)
    with pytest.raises(ValueError, match="finite"):
        sim.step(math.nan, 0.0)
    inside = door_room()
    inside.start_poses = [(FACE_M + 0.05, -1.0, 0.0)]
    with pytest.raises(ValueError, match="inside a solid"):
        sim.reset(inside, 0)


def test_step_before_reset_is_an_error():
    with pytest.raises(RuntimeError, match="reset"):
        Simulator().step(0.0, 0.0)


def test_ground_truth_and_topdown_view(sim):
    layout = door_room()
    sim.reset(layout, 0, seed=0)
    gt = sim.ground_truth()
    r, c = gt.spec.world_to_cell(np.array(layout.start_poses[0][:2]))
    assert gt.reachable[r, c] and not gt.occupied[r, c]
    xs, ys = gt.spec.cell_centres()
    inside = (np.abs(xs) < FACE_M) & (np.abs(ys) < FACE_M)
    area = (gt.reachable & inside).sum() * gt.spec.resolution_m**2
    free_square = (2 * (FACE_M - sim.robot.passage_radius_m)) ** 2
    assert 0.9 * free_square < area < 1.02 * free_square
    np.testing.assert_allclose(gt.doorway_centres_xy, [(d.cx, d.cy) for d in layout.doorways])
    np.testing.assert_allclose(gt.doorway_widths_m, [d.width_m for d in layout.doorways])
    assert gt.doorway_styles == ("framed", "leaf", "open")
    png = sim.render_topdown_png()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape[0] > 100 and img.shape[1] > 100


def test_a_failed_reset_leaves_nothing_to_step(sim):
    sim.reset(door_room(), 0)
    inside = door_room()
    inside.start_poses = [(FACE_M + 0.05, -1.0, 0.0)]
    with pytest.raises(ValueError):
        sim.reset(inside, 0)
    with pytest.raises(RuntimeError, match="reset"):
        sim.step(0.0, 0.0)
