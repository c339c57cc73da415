"""The depth layer fed with the camera's images (services.mapping.depth_feed), no bus: which
ticks wait for an image, what a missing or unusable image counts, and ``map/occupancy``'s grid."""

from __future__ import annotations

import dataclasses

import numpy as np
from test_mapping_caches import ROOM, _episode_inputs

from services.mapping.depth_feed import FRAME, IMAGE, DepthFeed
from services.mapping.depth_obstacles import DepthObstacleLayer, DepthObstacleParams
from services.mapping.occupancy import OccupancyParams
from shared.grid import OCCUPIED, UNKNOWN

INPUTS = list(_episode_inputs(40))  # camera on even ticks, with an image of a plate


class Timer:
    def __init__(self) -> None:
        self.ms: list[float] = []

    def add(self, ms: float) -> None:
        self.ms.append(ms)

    def to_dict(self) -> dict:
        return {"count": len(self.ms)}


def feed() -> DepthFeed:
    f = DepthFeed(Timer())
    f.reset(DepthObstacleLayer(OccupancyParams().grid_for(ROOM), DepthObstacleParams()))
    return f


def test_camera_ticks_wait_for_an_image_until_one_never_comes_and_again_from_the_next():
    f = feed()
    camera, plain = INPUTS[0][0], INPUTS[1][0]
    assert f.needs(0, {}) == (FRAME, IMAGE)  # the frame is not in yet: it may be a camera tick
    assert f.needs(0, {FRAME: camera}) == (FRAME, IMAGE)
    assert f.needs(1, {FRAME: plain}) == (FRAME,)
    assert f.take(plain, None) is None and f.frames_missed == 0 and f.camera_live
    assert f.take(camera, None) is None  # the sync timeout handed the camera tick in without one
    assert (f.frames_missed, f.camera_live) == (1, False)
    assert f.needs(2, {FRAME: camera}) == (FRAME,)
    f.image_came()
    assert f.needs(2, {FRAME: camera}) == (FRAME, IMAGE)
    assert f.layer.frames == 0 and f.timer.ms == []


def test_images_go_into_the_layer_and_its_occupied_cells_into_the_lidar_grid():
    f = feed()
    for frame, _, rgbd in INPUTS:
        assert f.take(frame, rgbd) is None
    assert f.layer.frames == 20 and len(f.timer.ms) == 20 and min(f.timer.ms) > 0
    occupied = f.layer.occupied_indices()
    assert occupied.size > 0
    lidar = np.full(f.layer.spec.shape, UNKNOWN, np.int8)
    lidar[0, :3] = (0, 40, 100)
    expected = lidar.copy()
    expected.reshape(-1)[occupied] = OCCUPIED
    np.testing.assert_array_equal(f.over(lidar), expected)
    assert np.count_nonzero(lidar == OCCUPIED) == 1  # the lidar's own grid is left as it was
    st = f.status()
    assert st["enabled"] and st["frames"] == 20 and st["occupied_cells"] == occupied.size
    assert (st["frames_missed"], st["frames_rejected"], st["camera_live"], st["latency"]) == (
        0, 0, True, {"count": 20})


def test_an_image_the_layer_cannot_use_is_counted_and_said_why():
    f = feed()
    frame, _, rgbd = INPUTS[0]
    bad = dataclasses.replace(rgbd, depth_m=-rgbd.depth_m - 1.0)
    why = f.take(frame, bad)
    assert why is not None and why.startswith("depth_m holds negative depths")
    assert (f.frames_rejected, f.layer.frames, f.timer.ms) == (1, 0, [])
    assert f.take(frame, rgbd) is None and f.layer.frames == 1


def test_switched_off_it_takes_nothing_and_leaves_the_lidar_grid():
    f = DepthFeed(Timer())
    frame, _, rgbd = INPUTS[0]
    assert f.take(frame, rgbd) is None and f.take(frame, None) is None
    assert f.frames_missed == 0 and f.timer.ms == []
    lidar = np.zeros((3, 4), np.int8)
    assert f.over(lidar) is lidar and f.status() == {"enabled": False}
