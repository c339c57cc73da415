"""One robot, declared once (config section ``robot``): a footprint set in the configuration
reaches the sim, the navigator, the scheduler and the ground truth (issue 12).

The three services run from one configuration as their processes build them
(:func:`shared.service.from_config`), over real Zenoh on loopback; each reports the robot it
works with in ``status``, and the sim's ground truth is the reachable area of that robot."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from test_sim_service import client_get

from services.navigator.costmap import INSCRIBED, nav2_cost
from services.navigator.service import NavigatorService
from services.scheduler.service import SchedulerService
from shared import codec
from shared import config as cfg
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
