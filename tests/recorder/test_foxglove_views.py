"""The Foxglove views' content against hand-computed values: the transform tree puts the camera
where the sim renders from, the scan, depth and calibration carry the sensor's numbers, grids
are drawn only when changed, and the log's cap and raw-channel metadata."""

from __future__ import annotations

import base64
import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader

from services.recorder import foxglove as fx
from services.recorder.mcap_log import McapLog, McapParams, read_mcap, sim_time_ns
from services.recorder.service import RecorderParams, sensors_from_config
from shared import config as cfg
from shared.grid import GridSpec
from shared.messages import Header, MapOccupancy
from sim_bridge.sensors import CameraParams, LidarParams, SensorParams, intrinsics


def matrix(translation: dict, rotation: dict) -> np.ndarray:
    """The (4, 4) transform of a foxglove translation and quaternion."""
    x, y, z, w = (rotation[k] for k in "xyzw")
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [translation[k] for k in "xyz"]
    return T


def test_the_transform_tree_puts_the_optical_frame_where_the_sim_renders_from():
    static = {t["child_frame_id"]: t for t in fx.static_transforms(SensorParams())["transforms"]}
    assert {c: t["parent_frame_id"] for c, t in static.items()} == {
        "base_scan": "base_link", "camera_link": "base_link",
        "camera_optical_frame": "camera_link"}
    # REP-103's optical rotation: roll -90 deg, then yaw -90 deg.
    assert static["camera_optical_frame"]["rotation"] == pytest.approx(
        {"x": -0.5, "y": 0.5, "z": -0.5, "w": 0.5})
    assert static["base_scan"]["translation"] == {"x": 0.0, "y": 0.0, "z": 0.132}
    # The robot at (1, 2) facing +y: the camera 0.064 m ahead (+y) and 0.2 m up, looking along
    # +y (optical z), image right = world +x (optical x), image down = world -z (optical y).
    frame = fx.FoxgloveViews()._sim_frame(type("F", (), {
        "odom_xyyaw": np.array([1.0, 2.0, math.pi / 2]), "pose_xyyaw": np.array([1.0, 2.0, 0.0]),
        "scan_m": np.ones(4, np.float32), "scan_angle_min_rad": 0.0,
        "scan_angle_increment_rad": 0.5, "header": Header(sim_time_s=0.0)})(), 0)
    tf = {t["child_frame_id"]: t for t in frame[0][2]["transforms"]}
    chain = [tf["odom"], tf["base_link"], static["camera_link"], static["camera_optical_frame"]]
    T = np.linalg.multi_dot([matrix(t["translation"], t["rotation"]) for t in chain])
    np.testing.assert_allclose(T[:3, 3], [1.0, 2.064, 0.2], atol=1e-9)
    np.testing.assert_allclose(T[:3, :3], [[1, 0, 0], [0, 0, 1], [0, -1, 0]], atol=1e-9)
    assert tf["odom"]["parent_frame_id"] == "map" and tf["odom"]["rotation"]["w"] == 1.0


def test_a_frame_without_a_scan_shows_the_pose_and_transforms_but_no_laser_scan():
    # The lidar scans every second tick; the ticks between have no /scan to show.
    def frame(beams):
        return type("F", (), {"odom_xyyaw": np.zeros(3), "pose_xyyaw": np.zeros(3),
                              "scan_m": np.ones(beams, np.float32), "scan_angle_min_rad": 0.0,
                              "scan_angle_increment_rad": 0.5, "header": Header(sim_time_s=0.0)})()

    with_scan = {v[0] for v in fx.FoxgloveViews()._sim_frame(frame(4), 0)}
    without = {v[0] for v in fx.FoxgloveViews()._sim_frame(frame(0), 0)}
    assert with_scan - without == {fx.SCAN} == {"/scan"} and {"/tf", "/robot_pose"} <= without


def test_mounts_come_from_the_episodes_config_and_fall_back_to_the_defaults():
    tree = {"sim": {"sensors": {"camera": {"forward_m": 0.1, "height_m": 0.3},
                                "lidar": {"height_m": 0.2}}}}
    sensors, source = sensors_from_config(tree)
    assert source == "config"
    assert (sensors.camera.forward_m, sensors.camera.height_m, sensors.lidar.height_m) == (0.1, 0.3, 0.2)
    assert sensors_from_config(None) == (SensorParams(), "defaults")
    bad, why = sensors_from_config({"sim": {"sensors": {"camera": {"lens": 1}}}})
    assert bad == SensorParams() and why.startswith("defaults (")


def test_laser_scan_keeps_the_beam_angles_and_writes_no_return_as_zero():
    r = np.array([1.0, np.inf, 2.0004, -np.inf], np.float32)
    s = fx.laser_scan(r, -math.pi, math.pi / 2, sim_time_ns(1.5))
    assert s["ranges"] == [1.0, 0.0, 2.0, 0.0] and s["intensities"] == []
    assert s["start_angle"] == -math.pi and s["end_angle"] == pytest.approx(math.pi / 2)
    assert s["frame_id"] == "base_scan" and s["timestamp"] == {"sec": 1, "nsec": 500_000_000}
    json.loads(fx.to_json(s))  # no Infinity: strict JSON


def test_depth_is_millimetres_in_16UC1_every_nth_pixel():
    d = np.array([[1.2346, 9.0, 0.0, 9.0], [9.0, 9.0, 9.0, 9.0], [70.0, 9.0, 0.5, 9.0]],
                 np.float32)
    img = fx.depth_image(d, 0, stride=2)
    assert (img["width"], img["height"], img["step"], img["encoding"]) == (2, 2, 4, "16UC1")
    px = np.frombuffer(base64.b64decode(img["data"]), "<u2").reshape(2, 2)
    np.testing.assert_array_equal(px, [[1235, 0], [65535, 500]])  # 70 m clips to the uint16 top


def test_camera_calibration_is_the_sims_pinhole():
    K = intrinsics(320, 240, 1.047)
    c = fx.camera_calibration(K, 320, 240, 0)
    fx_px = 160 / math.tan(0.5235)
    assert c["K"] == pytest.approx([fx_px, 0, 159.5, 0, fx_px, 119.5, 0, 0, 1])
    assert c["P"] == pytest.approx([fx_px, 0, 159.5, 0, 0, fx_px, 119.5, 0, 0, 0, 1, 0])
    assert c["R"] == [1, 0, 0, 0, 1, 0, 0, 0, 1] and c["D"] == [0] * 5
    assert (c["width"], c["height"], c["frame_id"]) == (320, 240, "camera_optical_frame")


def occupancy(t: float, free_cols: int) -> MapOccupancy:
    g = np.full((3, 4), -1, np.int8)
    g[:, :free_cols] = 0
    return MapOccupancy(header=Header(sim_time_s=t), origin_xy_m=(0.0, 0.0), resolution_m=0.1,
                        grid=g)


def test_a_grid_is_drawn_at_most_once_a_period_and_only_when_changed():
    views = fx.FoxgloveViews(fx.FoxgloveParams(map_period_s=1.0))
    drawn = [t for t, cols in [(0.0, 1), (0.5, 2), (1.0, 2), (1.1, 2), (2.0, 2), (2.1, 3),
                               (2.2, 4), (3.1, 4), (3.2, 1)]
             if views.on_message("map/occupancy", occupancy(t, cols), sim_time_ns(t))]
    # 0.5 is within the period; at 1.0 the grid changed (2 columns); 2.0 equals it, so 2.1 is
    # drawn as the next change; 2.2 and 3.2 are within a period of the grid before them.
    assert drawn == [0.0, 1.0, 2.1, 3.1]


def test_views_of_the_camera_are_left_out_without_the_camera():
    rgbd = type("R", (), {"rgb": np.zeros((4, 6, 3), np.uint8), "depth_m": np.ones((4, 6)),
                          "K": np.eye(3), "header": Header(sim_time_s=0.0)})()
    assert [v[0] for v in fx.FoxgloveViews().on_message("sim/rgbd", rgbd, 0)] == [
        fx.CAMERA, fx.CALIBRATION, fx.DEPTH]
    assert fx.FoxgloveViews(camera=False).on_message("sim/rgbd", rgbd, 0) == []


def test_profiles_choose_what_is_logged_raw_and_refuse_unknown_names():
    assert RecorderParams(profile="full").log_params.exclude_topics == ()
    assert RecorderParams().log_params.exclude_topics == ("sim/rgbd",)
    extra = RecorderParams(mcap=McapParams(exclude_topics=("perception/detections",)))
    assert extra.log_params.exclude_topics == ("perception/detections", "sim/rgbd")
    with pytest.raises(cfg.ConfigError, match="profile must be one of"):
        cfg.load(None, sets=["recorder.profile=tiny"], sections={"recorder": RecorderParams})


def test_raw_channels_name_their_decoder_and_a_full_log_takes_no_more(tmp_path):
    path = tmp_path / "cap.mcap"
    log = McapLog(path, McapParams(max_bytes=4096, chunk_size_bytes=1024, flush_period_s=0.1))
    payload = np.random.default_rng(0).bytes(1024)  # 1 kB that zstd cannot shrink
    taken = [log.raw("demo/ping", "demo/ping@1", sim_time_ns(0.1 * k), payload)
             for k in range(40)]
    log.close()
    n = taken.index(False)
    assert all(taken[:n]) and not any(taken[n:])
    assert log.capped["demo/ping"] == 40 - n and log.capped_at_ns == sim_time_ns(0.1 * n)
    assert 4096 <= path.stat().st_size < 4096 + 2 * 1024 + 4096  # a chunk past it, plus summary
    assert len(list(read_mcap(path))) == n
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    ch = next(iter(summary.channels.values()))
    assert ch.message_encoding == "msgpack" and ch.metadata["decoder"] == "shared.schema.decode"
    assert "ext type 42" in ch.metadata["codec"]


def test_running_metrics_match_the_final_ones():
    from services.recorder.metrics import EpisodeMetrics, GroundTruth

    spec = GridSpec((0.0, 0.0), 0.1, (10, 10))
    reach = np.zeros(spec.shape, np.uint8)
    reach[2:8, 2:8] = 1
    m = EpisodeMetrics(GroundTruth.of(spec, reach, np.zeros((0, 2))))
    for k, (x, y) in enumerate([(0, 0), (3, 4), (3, 4), (6, 8)]):
        m.on_frame(k, 0.1 * k, np.array([x, y, 0.0]), k // 2, False, False)
        if k == 1:
            assert m.running()["path_length_m"] == 5.0
    occ = np.full(spec.shape, -1, np.int8)
    occ[:, :5] = 0  # 3 of the 6 reachable columns
    m.on_occupancy(3, 0.3, occ, spec)
    r = m.running()
    assert (r["tick"], r["coverage"], r["path_length_m"], r["collisions"]) == (3, 0.5, 10.0, 1)
    f = m.final()
    assert (f["coverage_final"], f["path_length_m"], f["collisions"]) == (0.5, 10.0, 1)


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.20", "example.org"])
def test_the_live_server_refuses_a_host_that_is_not_loopback(host):
    with pytest.raises(cfg.ConfigError, match="loopback"):
        cfg.load(None, sets=[f"recorder.live.host={host}"], sections={"recorder": RecorderParams})
    for ok in ("127.0.0.1", "::1", "localhost"):
        assert cfg.load(None, sets=[f"recorder.live.host='{ok}'"],
                        sections={"recorder": RecorderParams})["recorder"].live.host == ok


def test_sensor_params_used_are_those_the_sim_declares():
    # The tree the runner sends holds the sim's section as the sim reads it.
    tree = {"sim": {"sensors": {"camera": cfg.to_tree(CameraParams()),
                                "lidar": cfg.to_tree(LidarParams())}}}
    assert sensors_from_config(tree) == (SensorParams(), "config")


def test_occupancy_cells_carry_the_ros_value_and_rvizs_map_colours():
    g = np.array([[0, 50, 100], [-1, 101, -128]], np.int8)
    cells = fx.occupancy_cells(g)
    assert cells.shape == (2, 3, 5) and cells.dtype == np.uint8
    np.testing.assert_array_equal(cells[..., 0].view(np.int8), g)  # the value, losslessly
    # free white, half grey (255 - 127.5 rounds to even: 128), occupied black, unknown
    # RViz's grey-green, anything else loud magenta; all opaque
    assert cells[0, :, 1:].tolist() == [[255, 255, 255, 255], [128, 128, 128, 255], [0, 0, 0, 255]]
    assert cells[1, :, 1:].tolist() == [[112, 137, 134, 255], [255, 0, 255, 255], [255, 0, 255, 255]]
    view = fx.grid(cells, GridSpec((1.0, 2.0), 0.05, (2, 3)), 0, fx.OCCUPANCY_FIELDS)
    assert (view["cell_stride"], view["row_stride"]) == (5, 15)
    assert [(f["name"], f["offset"]) for f in view["fields"]] == [
        ("occupancy", 0), ("red", 1), ("green", 2), ("blue", 3), ("alpha", 4)]
    with pytest.raises(ValueError, match="uint8"):
        fx.grid(cells[..., :4], GridSpec((1.0, 2.0), 0.05, (2, 3)), 0, fx.OCCUPANCY_FIELDS)


def dumped(obj) -> bytes:
    """What to_json must write: json.dumps of the view (the marked types are a str, lists and
    dicts to json, which writes them from their items, not from any text they carry)."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def test_views_that_carry_their_json_write_what_json_dumps_writes():
    g = np.array([[0, 50, 100], [-1, 101, -128]], np.int8)
    spec = GridSpec((1.0, 2.0), 0.05, (2, 3))
    depth = np.array([[1.2346, 0.0], [np.inf, 70.0]], np.float32)
    views = [fx.grid(fx.occupancy_cells(g), spec, 7, fx.OCCUPANCY_FIELDS),
             fx.grid(np.zeros((0, 0), np.uint8), GridSpec((0.0, 0.0), 0.1, (0, 0)), 0, "v"),
             fx.compressed_image(np.zeros((4, 6, 3), np.uint8), 0, 80), fx.depth_image(depth, 0)]
    assert all(type(v) is fx.Composite for v in views)
    for v in views:
        assert fx.to_json(v) == dumped(v)
    assert base64.b64decode(views[0]["data"]) == fx.occupancy_cells(g).tobytes()


@pytest.mark.parametrize("ranges, looked_up", [
    ([0.0, 0.0004, 0.0005, 0.0015, 1.0, 2.0004, 3.4999, np.inf, -np.inf, np.nan], True),
    ([4.095, 4.096, 12.345, 999.999], True),  # past the first table: it grows, stays exact
    ([1000.0, 2.0], False),  # 1 km and beyond: written by json
    ([-0.0001, 1.0], False),  # rounds to -0.0, which json writes "-0.0"
    ([-1.5, 1.0], False),
    ([], False),
])
def test_scan_ranges_looked_up_by_millimetre_are_what_json_writes(ranges, looked_up):
    s = fx.laser_scan(np.array(ranges, np.float32), 0.0, 0.1, 0)
    assert (type(s["ranges"]) is fx.EncodedList) == looked_up
    assert fx.to_json(s) == dumped(s)
    r = np.where(np.isfinite(ranges), np.round(np.asarray(ranges, np.float32).astype(np.float64), 3), 0.0)
    assert json.loads(fx.to_json(s))["ranges"] == r.tolist()


def test_spheres_from_a_template_are_what_json_writes_for_each_size_and_colour():
    xy = np.array([[0.0, -0.0], [1e-7, -3.0000004], [1234.5678915, -8.25], [2.0, 1e20]])
    # A template per size, colour and height, also where they are equal but written apart
    # (-0.0 and 0.0, 1 and 1.0).
    for d, c, z in [(0.15, fx.color(1.0, 0.9, 0.0, 0.8), 0.0), (0.3, fx.color(0.2, 0.4, 1.0), 0.1),
                    (0.15, fx.color(0.0, 0.0, 1.0, 0.5), -0.25), (0.15, fx.color(0.0, 0.0, 1.0, 0.5), 0),
                    (0.15, fx.color(-0.0, 0.0, 1.0, 0.5), -0.0), (1, {"r": 1, "g": 0, "b": 1, "a": 1}, 0),
                    (1.0, {"r": 1.0, "g": 0.0, "b": 1.0, "a": True}, 0.0)]:
        marks = fx.spheres(xy, d, c, z)
        assert type(marks) is fx.EncodedList
        assert marks == [fx.sphere(x, y, d, c, z) for x, y in xy]
        scene = fx.scene_update([fx.entity("e", 5, spheres=marks, metadata={"n": 4})])
        assert fx.to_json(scene) == dumped(scene)
    assert fx.spheres(np.zeros((0, 2)), 0.1, fx.color(1, 1, 1)) == []
    bad = fx.spheres(np.array([[np.nan, 0.0]]), 0.1, fx.color(1, 1, 1))
    assert type(bad) is list
    with pytest.raises(ValueError):
        fx.to_json(fx.scene_update([fx.entity("e", 0, spheres=bad)]))


def test_the_trajectory_drawn_from_its_kept_points_is_the_whole_path_drawn_anew():
    """The trajectory's points and their JSON are kept as they come: each snapshot must be
    the line strip through every point so far, as if drawn from scratch."""
    views = fx.FoxgloveViews(fx.FoxgloveParams(trajectory_period_s=0.25))
    path, drawn = [], 0
    rng = np.random.default_rng(3)
    for k in range(40):
        x, y = (0.03 * k + 0.001 * rng.standard_normal(), -0.02 * k)  # some steps under 5 cm
        if not path or math.dist(path[-1], (x, y)) >= fx.TRAJECTORY_SPACING_M:
            path.append((x, y))
        frame = type("F", (), {"odom_xyyaw": np.array([x, y, 0.0]), "pose_xyyaw": np.array([x, y, 0.0]),
                               "scan_m": np.ones(4, np.float32), "scan_angle_min_rad": 0.0,
                               "scan_angle_increment_rad": 0.5,
                               "header": Header(sim_time_s=0.1 * k)})()
        t_ns = sim_time_ns(0.1 * k)
        for topic, _, obj in views._sim_frame(frame, t_ns):
            if topic != fx.TRAJECTORY:
                continue
            drawn += 1
            anew = fx.scene_update([fx.entity("trajectory", t_ns, lines=[fx.line_strip(
                np.array(path), 0.03, fx.color(0.1, 0.6, 1.0))])])
            assert obj == anew
            assert fx.to_json(obj) == dumped(anew)
    assert drawn == 14 and 10 < len(path) < 40


def test_a_grid_moved_is_drawn_again_even_with_the_same_cells():
    views = fx.FoxgloveViews(fx.FoxgloveParams(map_period_s=0.0))
    cells = occupancy(0.0, 2).grid
    maps = [MapOccupancy(header=Header(sim_time_s=0.1 * k), origin_xy_m=(x, 0.0),
                         resolution_m=0.1, grid=cells)
            for k, x in enumerate([0.0, 0.0, 0.5, 0.5, 0.0])]
    assert [bool(views.on_message("map/occupancy", m, 0)) for m in maps] == [
        True, False, True, False, True]
