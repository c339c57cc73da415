"""The recorder's live Foxglove WebSocket server (foxglove-sdk) over loopback: a client of the
protocol's own (serverInfo, advertise, subscribe, binary messageData, opcode 1) subscribes and
receives ``/map``, ``/scan``, ``/tf`` and ``/tf_static`` while the real recorder service records
a synthetic episode sent over loopback Zenoh; a viewer that never reads holds nothing up."""

from __future__ import annotations

import base64
import json
import socket
import struct
import time

import numpy as np
import pytest
from synthetic import TICKS, FakeSim, occupancy, pose, scan, tick_messages
from websockets.sync.client import connect

from services.recorder import foxglove as fx
from services.recorder.live import LiveParams
from services.recorder.service import RecorderParams, RecorderService
from shared.run_params import RunParams
from shared.schema import encode

SUBPROTOCOL = "foxglove.sdk.v1"  # foxglove-sdk's name of the foxglove.websocket.v1 framing
MESSAGE_DATA = 1


class Viewer:
    """The client side of the protocol, as far as a viewer needs it."""

    def __init__(self, ws):
        self.ws = ws
        assert ws.subprotocol == SUBPROTOCOL
        self.info = json.loads(self.ws.recv(timeout=5))
        self.channels: dict[str, dict] = {}  # topic -> advertised channel
        self.subscribed: dict[int, str] = {}  # subscription id -> topic
        self.received: dict[str, list[tuple[int, dict]]] = {}  # topic -> [(log time, message)]
        self.status: list[dict] = []  # the server's status messages (errors, warnings)

    def read(self, timeout: float = 0.2) -> bool:
        """Take one message; False when none came within ``timeout``."""
        try:
            m = self.ws.recv(timeout=timeout)
        except TimeoutError:
            return False
        if isinstance(m, str):
            op = json.loads(m)
            if op["op"] == "advertise":
                self.channels.update({c["topic"]: c for c in op["channels"]})
            elif op["op"] == "status":
                self.status.append(op)
        else:
            assert m[0] == MESSAGE_DATA, m[:1]
            sub, log_time = struct.unpack_from("<IQ", m, 1)
            self.received.setdefault(self.subscribed[sub], []).append(
                (log_time, json.loads(m[13:])))
        return True

    def subscribe(self, topics: list[str]) -> None:
        subs = [{"id": len(self.subscribed) + i, "channelId": self.channels[t]["id"]}
                for i, t in enumerate(topics)]
        self.subscribed.update({s["id"]: t for s, t in zip(subs, topics)})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def until(self, done, timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            assert time.monotonic() < deadline, (sorted(self.channels), sorted(self.received))
            self.read()



def viewer_of(url: str):
    return connect(url, subprotocols=[SUBPROTOCOL], compression=None, proxy=None, max_size=None,
                   close_timeout=1)


def start(loopback, tmp_path, live: LiveParams) -> tuple[object, dict]:
    loopback.add(FakeSim(None, loopback.bus))
    loopback.add(RecorderService(RecorderParams(live=live), loopback.bus, run=RunParams(out_root=str(tmp_path))))
    client = loopback.connect()
    loopback.query("doorway/tb3/sim/reset", {"episode": "ep1"})
    loopback.query("doorway/tb3/recorder/reset", {"episode": "ep1", "out_dir": str(tmp_path)})
    return client, loopback.query("doorway/tb3/recorder/status")


def send_tick(client, k: int) -> None:
    for topic, msg in tick_messages(k):
        client.put(f"doorway/tb3/{topic}", encode(msg))


def wait_processed(loopback, topic: str, tick: int) -> None:
    deadline = time.monotonic() + 5
    while loopback.query("doorway/tb3/recorder/status")["last_ticks"].get(topic) != tick:
        assert time.monotonic() < deadline, f"the recorder did not take {topic} of tick {tick}"
        time.sleep(0.02)


def test_a_viewer_subscribes_and_receives_map_scan_and_tf_live(loopback, tmp_path):
    client, status = start(loopback, tmp_path, LiveParams(enabled=True, port=0))
    url = status["live_url"]
    assert url.startswith("ws://127.0.0.1:") and int(url.rsplit(":", 1)[1]) > 0
    with viewer_of(url) as ws:
        viewer = Viewer(ws)
        assert viewer.info["op"] == "serverInfo"
        # Every view channel is advertised on connecting, with Foxglove's schema.
        viewer.until(lambda: len(viewer.channels) == len(fx.TOPICS))
        assert viewer.channels["/tf_static"]["schemaName"] == "foxglove.FrameTransforms"
        assert json.loads(viewer.channels["/scan"]["schema"]) == fx.foxglove_schemas()[
            "foxglove.LaserScan"]
        send_tick(client, 0)  # before the viewer subscribes: its map comes when it does
        wait_processed(loopback, "nav/cmd_vel", 0)
        wanted = ["/map", "/scan", "/tf", "/tf_static"]
        viewer.subscribe(wanted)
        for k in range(1, TICKS):
            send_tick(client, k)
        viewer.until(lambda: len(viewer.received.get("/scan", [])) >= TICKS - 1
                     and all(t in viewer.received for t in wanted))
    got = viewer.received
    # Sent before the viewer subscribed, so sent again when it did: the mounts and the map.
    static = {t["child_frame_id"] for _, m in got["/tf_static"] for t in m["transforms"]}
    assert static == {"base_scan", "camera_link", "camera_optical_frame"}
    grid = got["/map"][0][1]
    assert grid["cell_stride"] == 5 and grid["fields"][0]["name"] == "occupancy"
    cells = np.frombuffer(base64.b64decode(grid["data"]), np.int8).reshape(10, 10, 5)[..., 0]
    np.testing.assert_array_equal(cells, occupancy(0))
    for log_time, m in got["/scan"]:
        k = round(log_time / 1e8)
        expected = np.round(scan(k).astype(np.float64), 3)
        expected[3] = 0.0  # no return
        assert m["ranges"] == pytest.approx(expected.tolist(), abs=1e-12) and m["frame_id"] == "base_scan"
    for log_time, m in got["/tf"]:
        k = round(log_time / 1e8)
        odom = {t["child_frame_id"]: t for t in m["transforms"]}["base_link"]
        assert [odom["translation"]["x"], odom["translation"]["y"]] == pytest.approx(pose(k)[:2])
    assert {round(t / 1e8) for t, _ in got["/scan"]} >= set(range(1, TICKS))
    st = loopback.query("doorway/tb3/recorder/status")
    assert st["live_view"]["subscriptions"] == 4 and st["live_error"] is None
    assert viewer.status == []


def test_a_viewer_that_never_reads_does_not_hold_up_the_recorder(loopback, tmp_path):
    client, status = start(loopback, tmp_path, LiveParams(enabled=True, port=0,
                                                          backlog_messages=8))
    with viewer_of(status["live_url"]) as ws:
        stalled = Viewer(ws)
        stalled.until(lambda: len(stalled.channels) == len(fx.TOPICS))
        stalled.subscribe(sorted(stalled.channels))  # then it reads nothing more
        send_tick(client, 0)
        sent = 0
        for k in range(1, 60):
            send_tick(client, k)
            sent += len(tick_messages(k))
        deadline = time.monotonic() + 20
        while loopback.query("doorway/tb3/recorder/status")["processed"] < sent + len(
                tick_messages(0)):
            assert time.monotonic() < deadline, "the recorder stalled behind a viewer"
            time.sleep(0.05)
        st = loopback.query("doorway/tb3/recorder/status")
        assert st["live_view"]["published"] > 60 * 8 and st["handler_errors"] == 0


def test_a_port_taken_is_reported_and_the_recorder_records_on(loopback, tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        client, status = start(loopback, tmp_path, LiveParams(enabled=True, port=port))
    assert status["live_url"] is None and f"127.0.0.1:{port} did not start" in status["live_error"]
    send_tick(client, 0)
    wait_processed(loopback, "nav/cmd_vel", 0)
