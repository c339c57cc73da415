"""What publishing the sim's messages over Zenoh costs: encode + put on a loopback stack
(a router and a subscriber in this process), per ``sim/frame`` and per ``sim/rgbd``.
Used by ``python -m sim_bridge.bench`` through its ``extra`` hook."""

from __future__ import annotations

import socket
import statistics
import threading
import time

from shared.bus import BusParams, open_session
from shared.messages import Header, SimFrame, SimRgbd
from shared.schema import encode
from sim_bridge.simulator import Simulator


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def publish_figures(sim: Simulator, repeats: int = 200) -> dict[str, float]:
    """Median ms to encode and put one frame and one RGB-D message of ``sim``'s current tick,
    and the median ms until the subscriber has the RGB-D message."""
    bus = BusParams().with_router_port(_free_port())
    router = open_session(bus, as_router=True)
    pub, sub_s = open_session(bus), open_session(bus)
    got = threading.Event()
    sub = sub_s.declare_subscriber("doorway/tb3/sim/rgbd", lambda s: got.set())
    time.sleep(0.3)
    f = sim.frame
    cam = f.camera if f.camera is not None else sim.scene.render(f.pose_xyyaw)
    hdr = Header(tick=f.tick, sim_time_s=f.sim_time_s)
    frame = SimFrame(header=hdr, pose_xyyaw=f.pose_xyyaw, odom_xyyaw=f.odom_xyyaw, velocity_vw=f.velocity,
                     scan_m=f.scan)
    rgbd = SimRgbd(header=hdr, rgb=cam.rgb, depth_m=cam.depth_m, K=cam.K, T_world_cam=cam.T_world_cam)
    frame_pub = pub.declare_publisher("doorway/tb3/sim/frame")
    rgbd_pub = pub.declare_publisher("doorway/tb3/sim/rgbd")
    t_frame, t_rgbd, t_deliver = [], [], []
    try:
        for _ in range(repeats):
            t0 = time.perf_counter()
            frame_pub.put(encode(frame))
            t1 = time.perf_counter()
            got.clear()
            rgbd_pub.put(encode(rgbd))
            t2 = time.perf_counter()
            got.wait(1.0)
            t3 = time.perf_counter()
            t_frame.append(t1 - t0)
            t_rgbd.append(t2 - t1)
            t_deliver.append(t3 - t1)
    finally:
        sub.undeclare()
        frame_pub.undeclare()
        rgbd_pub.undeclare()
        for s in (pub, sub_s, router):
            s.close()
    ms = lambda xs: 1e3 * statistics.median(xs)  # noqa: E731
    return {"publish_frame_ms": ms(t_frame), "publish_rgbd_320x240_ms": ms(t_rgbd),
            "deliver_rgbd_320x240_ms": ms(t_deliver)}
