"""One robot, declared once (config section ``robot``): a footprint set in the configuration
reaches the sim, the navigator, the scheduler and the ground truth; a speed limit reaches the
sim and the navigator's controller.

The three services run from one configuration as their processes build them
(:func:`shared.service.from_config`), over real Zenoh on loopback; each reports the robot it
works with in ``status``, and the sim's ground truth is the reachable area of that robot."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from bus_helpers import Collector
from test_sim_service import answer, client_get

from services.navigator.costmap import INSCRIBED, CostmapParams, build_layers, nav2_cost
from services.navigator.navigator import Navigator
from services.navigator.service import NavigatorService
from services.scheduler.service import SchedulerService
from shared import codec
from shared import config as cfg
from shared.grid import GridSpec
from shared.messages import SimFrame
from shared.service import from_config
from sim_bridge.layouts import ground_truth as gtm
from sim_bridge.layouts.cli import load_layout_arg
from sim_bridge.service import SimBridgeService


def test_a_footprint_set_in_config_reaches_sim_navigator_scheduler_and_truth(loopback):
    port = loopback.bus.connect[0]
    conf = cfg.load(None, None, [f"bus.connect=[{port}]", f"bus.router_listen=[{port}]",
                                 "robot.footprint_radius_m=0.3", "robot.clearance_m=0.04"])
    services = {s.NAME: loopback.add(from_config(s, conf))
                for s in (SimBridgeService, NavigatorService, SchedulerService)}
    loopback.connect()
    for name in services:
        st = loopback.query(f"doorway/tb3/{name}/status")
        assert st["robot"]["footprint_radius_m"] == 0.3, name
        assert abs(st["robot"]["passage_radius_m"] - 0.34) < 1e-12, name
    # The cores use it: the sim collides with it, the navigator's and the scheduler's costmaps
    # are inscribed at footprint + clearance.
    assert services["sim"].sim.robot.footprint_radius_m == 0.3
    nav, sched = services["navigator"].nav, services["scheduler"].core
    assert nav.controller.footprint_radius_m == 0.3
    assert sched.robot.passage_radius_m == nav.robot.passage_radius_m
    obstacle = np.zeros((21, 21), np.int8)
    obstacle[10, 10] = 100
    cost = nav2_cost(obstacle, 0.05, nav.params.costmap, nav.robot.passage_radius_m)
    assert cost[10, 16] == INSCRIBED and cost[10, 17] < INSCRIBED  # 0.30 m in, 0.35 m out
    # The sim's ground truth is the reachable area of footprint + clearance.
    loopback.query("doorway/tb3/sim/reset", {"episode": "fp", "family": "compact",
                                             "layout_seed": 2, "seed": 1}, timeout=90.0)
    gt = codec.unpack(client_get(loopback.client, "doorway/tb3/sim/ground_truth"))
    layout = load_layout_arg(family="compact", seed=2)
    start = layout.start_poses[1 % len(layout.start_poses)]  # the sim's: seed % count
    grow = replace(layout, start_poses=[start, *layout.start_poses])

    def reachable(radius_m: float) -> np.ndarray:
        return gtm.compute(grow, gtm.GroundTruthParams(robot_radius_m=radius_m)).reachable

    np.testing.assert_array_equal(gt["reachable"].astype(bool), reachable(0.34))
    assert gt["reachable"].sum() < reachable(0.27).sum()  # smaller than the default robot's


def test_one_speed_limit_set_in_config_moves_the_controller_and_the_sim(loopback):
    port = loopback.bus.connect[0]
    strict = [f"run.pipeline.{k}=0" for k in ("map_to_navigator_ticks", "goal_to_navigator_ticks",
                                              "goal_to_sim_ticks")]
    conf = cfg.load(None, None, [f"bus.connect=[{port}]", f"bus.router_listen=[{port}]", *strict,
                                 "robot.max_linear_mps=0.15", "robot.max_angular_rps=0.9"])
    # The controller cruises at the robot's top speed and clamps its yaw rate to the robot's.
    ctrl = Navigator(conf["navigator"], conf["robot"]).controller
    spec = GridSpec((-5.0, -5.0), 0.05, (200, 200))
    free = build_layers(np.zeros(spec.shape, np.int8), spec.resolution_m, CostmapParams())
    ctrl.set_path(np.stack([np.linspace(0.0, 4.0, 200), np.zeros(200)], axis=1))
    ahead = ctrl.compute(np.zeros(3), (0.15, 0.0), free, spec, 0.1)
    assert (ahead.status, ahead.v_m_s) == ("tracking", 0.15)
    behind = ctrl.compute(np.array([0.0, 0.0, np.pi * 0.9]), (0.0, -0.9), free, spec, 0.1)
    assert (behind.status, behind.w_rad_s) == ("rotating_to_heading", -0.9)
    # The sim holds a command beyond the limits to the same ones.
    loopback.add(from_config(SimBridgeService, conf))
    client = loopback.connect()
    frames = Collector(client, "doorway/tb3/sim/frame", SimFrame)
    loopback.query("doorway/tb3/sim/reset", {"episode": "sim-test", "family": "compact",
                                             "layout_seed": 2, "seed": 3}, timeout=90.0)
    loopback.query("doorway/tb3/sim/start", {})
    for tick in range(5):
        frames.wait(tick + 1)
        answer(client, tick, v=1.0, w=5.0)
    got = frames.wait(6)
    frames.close()
    v, w = np.array([f.velocity_vw for f in got[1:6]]).T
    assert not any(f.collided for f in got)
    assert v.tolist() == [0.15] * 5 and w.max() == 0.9 and w[-1] == 0.9
