"""Camera and lidar models without a scene: intrinsics, depth conversion, noise, scan codes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge.sensors import (
    NO_RETURN,
    TOO_CLOSE,
    CameraParams,
    Lidar,
    LidarParams,
    apply_depth_noise,
    beam_angles_rad,
    depth_from_position,
    depth_sigma_m,
    intrinsics,
    noisy_depth,
    unit_noise,
)


def test_intrinsics_of_a_right_angle_field_of_view():
    k = intrinsics(320, 240, math.pi / 2)
    np.testing.assert_allclose(k, [[160.0, 0.0, 159.5], [0.0, 160.0, 119.5], [0.0, 0.0, 1.0]], atol=1e-12)


def test_intrinsics_map_the_field_edges_to_the_image_edges():
    c = CameraParams()
    k = intrinsics(c.width_px, c.height_px, c.hfov_rad)
    # A ray at half the field of view lands on the outer edge of the last pixel column.
    u_edge = k[0, 0] * math.tan(0.5 * c.hfov_rad) + k[0, 2]
    assert u_edge == pytest.approx(c.width_px - 0.5)


def test_depth_from_position_flips_the_opengl_axis_and_drops_invalid_pixels():
    pos = np.zeros((2, 3, 4), dtype=np.float32)
    pos[0, 0, 2] = -2.0          # 2 m in front
    pos[0, 1, 2] = -10.5         # beyond far
    pos[0, 2, 2] = 0.0           # background
    pos[1, :, 2] = [-0.5, -9.99, 1.0]
    depth = depth_from_position(pos, far_m=10.0)
    assert depth.dtype == np.float32 and depth.shape == (2, 3)
    np.testing.assert_allclose(depth, [[2.0, 0.0, 0.0], [0.5, 9.99, 0.0]], rtol=1e-6)


def test_depth_from_position_rejects_a_flat_buffer():
    with pytest.raises(ValueError, match="position buffer"):
        depth_from_position(np.zeros((4, 4)), 10.0)


def test_depth_sigma_follows_the_quadratic_model():
    c = CameraParams()
    z = np.array([c.depth_sigma_z0_m, c.depth_sigma_z0_m + 2.0])
    np.testing.assert_allclose(
        depth_sigma_m(z, c), [c.depth_sigma_a_m, c.depth_sigma_a_m + 4.0 * c.depth_sigma_b_per_m], rtol=1e-6
    )


def test_depth_noise_has_the_model_sigma_keeps_invalid_pixels_and_repeats_with_the_seed():
    c = CameraParams()
    depth = np.full((200, 200), 3.0, dtype=np.float32)
    depth[:10] = 0.0
    noisy = apply_depth_noise(depth, c, np.random.default_rng(7))
    assert noisy.dtype == np.float32
    assert (noisy[:10] == 0.0).all()
    err = noisy[10:] - 3.0
    sigma = float(depth_sigma_m(np.float32(3.0), c))
    assert abs(err.mean()) < 0.05 * sigma
    assert err.std() == pytest.approx(sigma, rel=0.05)
    np.testing.assert_array_equal(noisy, apply_depth_noise(depth, c, np.random.default_rng(7)))


def test_beam_angles_are_counter_clockwise_from_angle_min():
    p = LidarParams()
    a = beam_angles_rad(p)
    assert a.shape == (p.beams,)
    assert a[0] == p.angle_min_rad
    assert a[p.beams // 4] == pytest.approx(p.angle_min_rad + math.pi / 2)
    assert p.angle_increment_rad == pytest.approx(2 * math.pi / p.beams)


def test_scan_codes_follow_rep_117():
    p = LidarParams()
    lidar = Lidar(p)
    true = np.full(p.beams, 1.0, dtype=np.float32)
    true[:3] = [p.range_max_m + 0.1, 0.5 * p.range_min_m, np.inf]
    out = lidar.finish(true, rng=None)
    assert out[0] == NO_RETURN and out[1] == TOO_CLOSE and out[2] == NO_RETURN
    np.testing.assert_array_equal(out[3:], 1.0)
    noisy = lidar.finish(true, np.random.default_rng(0))
    assert np.isfinite(noisy[3:]).all()
    assert np.abs(noisy[3:] - 1.0).max() < 5 * p.sigma_m
    assert noisy[3:].std() == pytest.approx(p.sigma_m, rel=0.2)


@pytest.mark.parametrize("bad", [{"width_px": 0}, {"hfov_rad": 3.2}, {"near_m": 11.0}, {"shader": "rt"}])
def test_camera_params_reject_nonsense(bad):
    with pytest.raises(ValueError):
        CameraParams(**bad)


def test_lidar_params_reject_nonsense():
    with pytest.raises(ValueError):
        LidarParams(range_min_m=4.0)


def test_noise_drawn_ahead_of_the_depth_image_gives_the_same_result():
    c = CameraParams()
    depth = np.linspace(0.0, 8.0, 48, dtype=np.float32).reshape(6, 8)
    ahead = unit_noise(depth.shape, np.random.default_rng(4))
    np.testing.assert_array_equal(noisy_depth(depth, c, ahead), apply_depth_noise(depth, c, np.random.default_rng(4)))
    with pytest.raises(ValueError, match="noise shape"):
        noisy_depth(depth, c, np.zeros((8, 6), np.float32))
