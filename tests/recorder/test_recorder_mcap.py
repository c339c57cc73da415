"""The MCAP episode log: round trip, Foxglove views, and what survives a killed writer."""

from __future__ import annotations

import base64
import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader

from services.recorder import foxglove as fx
from services.recorder.mcap_log import McapLog, McapParams, read_mcap, sim_time_ns
from shared.grid import GridSpec
from shared.messages import Header, SimFrame
from shared.schema import decode, encode

REPO = Path(__file__).resolve().parents[2]


def frame(tick: int) -> bytes:
    return encode(SimFrame(header=Header(tick=tick, sim_time_s=0.1 * tick, episode="e"),
                           pose_xyyaw=np.array([0.1 * tick, 0.0, 0.0]), odom_xyyaw=np.zeros(3),
                           velocity_vw=np.zeros(2), scan_m=np.full(8, np.inf, np.float32)))


def test_round_trip_raw_and_foxglove_channels(tmp_path):
    path = tmp_path / "e.mcap"
    spec = GridSpec((-1.0, 2.0), 0.05, (6, 9))
    occ = np.full(spec.shape, -1, np.int8)
    occ[2:4, 3:7] = 0
    occ[5, :] = 100
    rgb = np.zeros((24, 32, 3), np.uint8)
    rgb[:, :16, 0] = 255
    log = McapLog(path, McapParams(flush_period_s=0.5))
    sent = []
    for k in range(12):
        t = sim_time_ns(0.1 * k)
        data = frame(k)
        log.raw("sim/frame", "sim/frame@1", t, data)
        sent.append(("sim/frame", data))
        if k % 4 == 0:
            log.json(fx.MAP, "foxglove.Grid", t, fx.grid(occ.view(np.uint8), spec, t, "occupancy"))
            log.json(fx.CAMERA, "foxglove.CompressedImage", t, fx.compressed_image(rgb, t, 90))
        log.tick(0.1 * k)
    log.flush()  # the bytes the log counts (status mcap.file_bytes) are those in the file
    assert log.file_bytes == path.stat().st_size > 0
    log.close()
    got = list(read_mcap(path))
    assert [(m.topic, m.data) for m in got if m.topic == "sim/frame"] == sent
    times = [m.log_time_ns for m in got if m.topic == "sim/frame"]
    assert times == [sim_time_ns(0.1 * k) for k in range(12)]
    assert sum(m.topic == fx.MAP for m in got) == 3 and sum(m.topic == fx.CAMERA for m in got) == 3
    assert {m.topic: m.schema for m in got} == {"sim/frame": "sim/frame@1", fx.MAP: "foxglove.Grid",
                                                fx.CAMERA: "foxglove.CompressedImage"}
    assert log.flushes >= 2
    # The bytes decode back to the message, and the grid to the right cells.
    assert decode(got[0].data, SimFrame).header.tick == 0
    g = json.loads(next(m.data for m in got if m.topic == fx.MAP))
    cells = np.frombuffer(base64.b64decode(g["data"]), np.uint8)
    assert cells.size == 6 * 9 and g["row_stride"] == 9 and g["cell_stride"] == 1
    assert g["column_count"] == 9 and g["cell_size"] == {"x": 0.05, "y": 0.05}
    assert g["pose"]["position"] == {"x": -1.0, "y": 2.0, "z": 0.0}
    np.testing.assert_array_equal(cells.reshape(6, 9).view(np.int8), occ)
    img = json.loads(next(m.data for m in got if m.topic == fx.CAMERA))
    back = cv2.imdecode(np.frombuffer(base64.b64decode(img["data"]), np.uint8), cv2.IMREAD_COLOR)
    assert img["format"] == "jpeg" and back.shape == (24, 32, 3) and back[5, 5, 2] > 200  # red, BGR
    # The schemas travel in the file, as JSON schemas; the summary is intact.
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert summary.statistics.message_count == len(got)
    assert schemas["foxglove.Grid"].encoding == "jsonschema"
    grid_schema = json.loads(schemas["foxglove.Grid"].data)
    assert grid_schema["properties"]["data"]["contentEncoding"] == "base64"
    assert "pose_xyyaw" in json.loads(schemas["sim/frame@1"].data)["properties"]


def test_excluded_topics_are_counted_not_logged(tmp_path):
    log = McapLog(tmp_path / "x.mcap", McapParams(exclude_topics=("sim/rgbd",)))
    assert not log.raw("sim/rgbd", "sim/rgbd@1", 0, b"\x80")
    assert log.raw("sim/frame", "sim/frame@1", 0, frame(0))
    log.close()
    assert [m.topic for m in read_mcap(tmp_path / "x.mcap")] == ["sim/frame"]
    assert log.excluded["sim/rgbd"] == 1


WRITER = textwrap.dedent("""
    import sys, time
    import numpy as np
    from services.recorder.mcap_log import McapLog, McapParams, sim_time_ns
    log = McapLog(sys.argv[1], McapParams(flush_period_s=1.0))
    for k in range(35):  # flushes as the sim time passes 1.0, 2.0 and 3.0 s
        log.raw("demo/ping", "demo/ping@1", sim_time_ns(0.1 * k), bytes([k]) * 100)
        log.tick(0.1 * k)
    print(log.flushes, flush=True)
    time.sleep(60)
""")


def test_a_killed_writer_leaves_every_flushed_message_readable(tmp_path):
    path = tmp_path / "crash.mcap"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE,
                            env=env, cwd=REPO, text=True)
    try:
        flushes = int(proc.stdout.readline())
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    assert flushes == 3
    got = list(read_mcap(path))
    # Messages of sim time up to the last flush (at 3.0 s, message 30 included) survive.
    assert [m.data[0] for m in got] == list(range(31))
    assert all(m.data == bytes([m.data[0]]) * 100 for m in got)
    # `doorway recover` rewrites it whole: the standard reader opens it, same messages.
    with open(path, "rb") as f, pytest.raises(Exception):  # noqa: B017 - the reader's own errors
        list(make_reader(f).iter_messages())
    out = tmp_path / "crash.recovered.mcap"
    res = subprocess.run([sys.executable, "-m", "shared.cli", "recover", str(path)], cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == (f"{path} had no summary: wrote {out} with 31 messages on 1 "
                                  "channels, up to log time 3.0 s")
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 31
        data = [m.data for _, _, m in reader.iter_messages()]
    assert data == [m.data for m in got]
    again = subprocess.run([sys.executable, "-m", "shared.cli", "recover", str(out),
                            "--out", str(tmp_path / "x.mcap")], cwd=REPO, capture_output=True,
                           text=True, timeout=60)
    assert again.returncode == 0 and f"{out} was complete" in again.stdout
    bad = subprocess.run([sys.executable, "-m", "shared.cli", "recover", str(tmp_path / "none")],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 1 and bad.stderr.strip() == f"error: no file {tmp_path / 'none'}"
