"""Recorder benchmark: ``python -m services.recorder.bench``.

Times what the recorder does per message on a 400 x 400 map with about 60 000 reachable
cells walled in, so that its cost per tick can be compared with the tick (it must keep up on average):
decoding, the metrics update (coverage and map accuracy of a map), the raw MCAP write and the Foxglove views (the camera's views
with a depth image every time, the worst case), then the views of every tick one by one (a
360-beam scan with its transforms, frontiers, a trajectory of 1000 points, each with its JSON)
and the semantic layer's recount. Prints the report of :func:`shared.bench.print_report`:
medians in milliseconds.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from services.recorder import foxglove as fx
from services.recorder.foxglove import FoxgloveParams, FoxgloveViews
from services.recorder.mcap_log import McapLog, sim_time_ns
from services.recorder.metrics import EpisodeMetrics, GroundTruth
from shared.bench import measure_ms, print_report, seeded_args
from shared.grid import GridSpec
from shared.messages import (
    AnchorsState,
    Header,
    MapOccupancy,
    MapSemantic,
    SchedulerFrontiers,
    SimFrame,
    SimRgbd,
)
from shared.schema import decode, encode

SPEC = GridSpec((-10.0, -10.0), 0.05, (400, 400))


def _time_ms(fn, repeats: int) -> float:
    return measure_ms(fn, repeats, warmup=0).median_ms


def main(argv: list[str] | None = None) -> dict:
    args, rng = seeded_args(__doc__, argv, repeats=100)
    reach = np.zeros(SPEC.shape, np.uint8)
    reach[50:350, 50:250] = 1
    walls = np.zeros(SPEC.shape, bool)
    walls[49:351, 49:251] = True
    walls[50:350, 50:250] = False
    gt = GroundTruth.of(SPEC, reach, rng.uniform(-8, 8, (12, 2)), occupied=walls)
    map_spec = GridSpec((-10.3, -9.8), 0.05, (410, 405))
    occ = np.where(rng.random(map_spec.shape) < 0.5, 0, -1).astype(np.int8)
    occ[rng.random(map_spec.shape) < 0.05] = 100
    h = Header(tick=1, sim_time_s=0.1, episode="bench")
    frame = encode(SimFrame(header=h, pose_xyyaw=np.zeros(3), odom_xyyaw=np.zeros(3),
                            velocity_vw=np.zeros(2), scan_m=np.full(360, 2.0, np.float32)))
    occ_msg = encode(MapOccupancy(header=h, origin_xy_m=map_spec.origin_xy_m,
                                  resolution_m=map_spec.resolution_m, grid=occ))
    rgbd = encode(SimRgbd(header=h, rgb=rng.integers(0, 255, (240, 320, 3), dtype=np.uint8),
                          depth_m=rng.uniform(0.5, 5, (240, 320)).astype(np.float32), K=np.eye(3),
                          T_world_cam=np.eye(4)))
    k = 20
    anchors = AnchorsState(header=h, ids=np.arange(k), labels=["door"] * k,
                           p_xy=rng.uniform(-8, 8, (k, 2)), q=rng.random(k),
                           visible=np.ones(k, bool), misses=np.zeros(k, np.int32),
                           active=np.ones(k, bool))
    metrics = EpisodeMetrics(gt)
    tick = iter(range(1, 10**9))
    with tempfile.TemporaryDirectory() as tmp:
        log = McapLog(Path(tmp) / "bench.mcap")
        occ_decoded = decode(occ_msg, MapOccupancy)
        rgbd_decoded = decode(rgbd, SimRgbd)

        def occupancy_metrics():
            metrics.on_occupancy(next(tick), 0.1, occ_decoded.grid, map_spec)

        live = FoxgloveViews(FoxgloveParams())
        t_s = iter(np.arange(1, 10**6) * 0.1)

        # A lidar's scan as the sim sends it: 0.2 .. 3.5 m, every seventh beam without a return.
        scan = rng.uniform(0.2, 3.5, 360).astype(np.float32)
        scan[::7] = np.inf
        frame_360 = decode(encode(SimFrame(
            header=h, pose_xyyaw=np.zeros(3), odom_xyyaw=np.array([1.0, 2.0, 0.3]),
            velocity_vw=np.zeros(2), scan_m=scan, scan_angle_min_rad=-np.pi,
            scan_angle_increment_rad=2 * np.pi / 360)), SimFrame)
        frame_views = FoxgloveViews(FoxgloveParams(trajectory_period_s=1e9))
        frame_views.on_message("sim/frame", frame_360, 0)  # the trajectory's first snapshot

        # The trajectory view of a robot 1000 points (50 m) into its path; each timed call adds
        # a point and draws the whole trajectory.
        walk = FoxgloveViews(FoxgloveParams(trajectory_period_s=0.0))
        path = iter(np.arange(10**6) * 0.06)
        along = decode(encode(SimFrame(header=h, pose_xyyaw=np.zeros(3), odom_xyyaw=np.zeros(3),
                                       velocity_vw=np.zeros(2), scan_m=scan[:8])), SimFrame)

        def trajectory_view():
            along.pose_xyyaw = np.array([next(path), 0.0, 0.0])
            return [fx.to_json(o) for t, s, o in walk.on_message("sim/frame", along, 0)
                    if t == fx.TRAJECTORY]

        for _ in range(1000):
            trajectory_view()
        c = 12
        frontiers = decode(encode(SchedulerFrontiers(
            header=h, ids=np.arange(c), centroids_xy=rng.uniform(-8, 8, (c, 2)),
            goals_xy=rng.uniform(-8, 8, (c, 2)), size_m=np.ones(c), info=np.ones(c),
            cost=np.ones(c), anchor=np.zeros(c), utility=np.ones(c))), SchedulerFrontiers)
        semantic = np.zeros(map_spec.shape, np.uint8)
        semantic[100:140, 200:260] = rng.integers(0, 255, (40, 60))
        semantic_msg = decode(encode(MapSemantic(
            header=h, origin_xy_m=map_spec.origin_xy_m, resolution_m=map_spec.resolution_m,
            scale=1 / 255, active_cells=100, updates=3, grid=semantic)), MapSemantic)

        def one_second():
            # What the recorder does with one second of sim traffic, as in its loop.
            for i in range(10):
                t = float(next(t_s))
                topics = [("sim/frame", SimFrame, frame), ("map/occupancy", MapOccupancy, occ_msg)]
                if i % 2 == 0:
                    topics.append(("sim/rgbd", SimRgbd, rgbd))
                for topic, cls, payload in topics:
                    msg = decode(payload, cls)
                    msg.header.tick, msg.header.sim_time_s = int(round(t * 10)), t
                    metrics.update(topic, msg)
                    log.raw(topic, cls.SCHEMA, sim_time_ns(t), payload)
                    for vt, vs, vo in live.on_message(topic, msg, sim_time_ns(t)):
                        log.json(vt, vs, sim_time_ns(t), vo)
            log.flush()

        rows = [
            ("decode sim/frame", _time_ms(lambda: decode(frame, SimFrame), args.repeats)),
            ("decode map/occupancy (410 x 405)", _time_ms(lambda: decode(occ_msg, MapOccupancy),
                                                          args.repeats)),
            ("decode sim/rgbd (320 x 240)", _time_ms(lambda: decode(rgbd, SimRgbd), args.repeats)),
            ("metrics: coverage + map accuracy of one map", _time_ms(occupancy_metrics,
                                                                     args.repeats)),
            ("metrics: anchors P/R (20 anchors, 12 doorways)",
             _time_ms(lambda: metrics.on_anchors(next(tick), anchors.p_xy, anchors.active),
                      args.repeats)),
            # Fresh views each time: a grid equal to the last one drawn is not drawn again.
            ("foxglove: map grid view + write", _time_ms(
                lambda: [log.json(t, s, 0, o) for t, s, o in FoxgloveViews(
                    FoxgloveParams(map_period_s=0.0))._map_occupancy(occ_decoded, 0)],
                args.repeats)),
            ("foxglove: camera JPEG, depth, calibration + write", _time_ms(
                lambda: [log.json(t, s, 0, o) for t, s, o in FoxgloveViews()._sim_rgbd(
                    rgbd_decoded, 0)], args.repeats)),
            ("one sim second (10 ticks, 5 rgbd): all + flush",
             _time_ms(one_second, max(args.repeats // 10, 3))),
            ("metrics: final() after the ticks above", _time_ms(metrics.final, 10)),
            ("foxglove: scan (360 beams), tf, pose + JSON", _time_ms(
                lambda: [fx.to_json(o) for _, _, o in frame_views.on_message(
                    "sim/frame", frame_360, 0)], args.repeats)),
            ("foxglove: trajectory of 1000 points + JSON", _time_ms(trajectory_view,
                                                                     args.repeats)),
            ("foxglove: 12 frontiers + JSON", _time_ms(
                lambda: [fx.to_json(o) for _, _, o in FoxgloveViews().on_message(
                    "scheduler/frontiers", frontiers, 0)], args.repeats)),
            ("metrics: semantic recount (410 x 405)", _time_ms(
                lambda: metrics.update("map/semantic", semantic_msg), args.repeats)),
        ]
        log.close()
    keys = ["decode_frame_ms", "decode_map_ms", "decode_rgbd_ms", "map_metrics_ms", "anchors_ms",
            "fox_map_ms", "fox_camera_ms", "sim_second_ms", "final_ms", "fox_scan_ms",
            "fox_trajectory_ms", "fox_frontiers_ms", "semantic_ms"]
    return print_report(f"recorder bench, {gt.reachable_cells} reachable cells, median of {args.repeats} runs",
                        ("median ms",), rows, {k: round(ms, 3) for k, (_, ms) in zip(keys, rows, strict=True)})


if __name__ == "__main__":
    main()
