"""Every message on every ``foxglove.*`` channel of a recorded episode validates against
Foxglove's published JSON schemas: those of the npm package ``@foxglove/schemas`` 2.1.0,
vendored unmodified in ``services/recorder/foxglove_schemas/`` and read here by this file's own
parser, not by the project's code, with the ``jsonschema`` package. The episode is the
synthetic one of test_recorder_service.py, recorded by the real recorder service over
loopback Zenoh with every view on (profile ``full``)."""

from __future__ import annotations

import base64
import hashlib
import json
import re
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader
from synthetic import TICKS, announcement, send_ticks, start_recording

from services.recorder import episode_files as ef
from services.recorder.service import RecorderParams
from shared.schema import encode

VENDORED = Path(__file__).resolve().parents[2] / "services" / "recorder" / "foxglove_schemas"
# sha256 of dist/jsonschema/index.js in `npm pack @foxglove/schemas@2.1.0`.
PUBLISHED_SHA256 = "17764cc15afefd8f5ca8fc7e9d22e5a71b640176fe483d7d9b5c0e3df1b3784b"

# What the recorder's views are, by channel topic (the Foxglove layout is written against it).
CHANNELS = {
    "/tf": "foxglove.FrameTransforms", "/tf_static": "foxglove.FrameTransforms",
    "/scan": "foxglove.LaserScan", "/robot_pose": "foxglove.PoseInFrame",
    "/camera/image/compressed": "foxglove.CompressedImage", "/camera/depth": "foxglove.RawImage",
    "/camera/calibration": "foxglove.CameraCalibration", "/map": "foxglove.Grid",
    "/semantic": "foxglove.Grid", "/plan": "foxglove.SceneUpdate",
    "/trajectory": "foxglove.SceneUpdate", "/anchors": "foxglove.SceneUpdate",
    "/goal": "foxglove.SceneUpdate", "/frontiers": "foxglove.SceneUpdate",
    "/ground_truth/reachable": "foxglove.Grid", "/ground_truth/doorways": "foxglove.SceneUpdate",
    "/cmd_vel": "doorway.Twist", "/doorway/metrics": "doorway.Metrics",
}


def official_schemas() -> dict[str, dict]:
    """``exports.Name = {...};`` of the package's JSON-schema module, by schema title."""
    src = (VENDORED / "index.js").read_text()
    out = {}
    for m in re.finditer(r"^exports\.\w+ = (\{.*?^\});$", src, re.M | re.S):
        obj = json.loads(m.group(1))
        out[obj["title"]] = obj
    return out


def base64_strings(schema: dict, value):
    """Every value that ``schema`` declares a base64 string (``contentEncoding``)."""
    if schema.get("contentEncoding") == "base64":
        yield value
    elif schema.get("type") == "object" and isinstance(value, dict):
        for key, sub in schema.get("properties", {}).items():
            if key in value:
                yield from base64_strings(sub, value[key])
    elif schema.get("type") == "array" and isinstance(value, list):
        for item in value:
            yield from base64_strings(schema.get("items", {}), item)


_VALIDATORS: dict[str, jsonschema.protocols.Validator] = {}


def problems(schema: dict, message: dict) -> list[str]:
    key = json.dumps(schema, sort_keys=True)
    if key not in _VALIDATORS:
        cls = jsonschema.validators.validator_for(schema, default=jsonschema.Draft202012Validator)
        cls.check_schema(schema)
        _VALIDATORS[key] = cls(schema)
    out = [f"{'/'.join(map(str, e.absolute_path))}: {e.message}"
           for e in _VALIDATORS[key].iter_errors(message)]
    for s in base64_strings(schema, message):
        try:
            base64.b64decode(s, validate=True)
        except ValueError as exc:
            out.append(f"not base64: {exc}")
    return out


def test_the_vendored_schemas_are_the_published_file_with_its_licence():
    assert hashlib.sha256((VENDORED / "index.js").read_bytes()).hexdigest() == PUBLISHED_SHA256
    licence = (VENDORED / "LICENSE").read_text()
    assert licence.startswith("MIT License") and "Foxglove Technologies" in licence
    schemas = official_schemas()
    assert len(schemas) == 49 and schemas["foxglove.LaserScan"]["required"] == [
        "timestamp", "frame_id", "pose", "start_angle", "end_angle", "ranges", "intensities"]


def test_the_validator_refuses_what_foxglove_would_not_draw():
    """The check can fail: a scan without intensities, a grid whose data is not base64."""
    schemas = official_schemas()
    scan = {"timestamp": {"sec": 0, "nsec": 0}, "frame_id": "base_scan",
            "pose": {"position": {"x": 0, "y": 0, "z": 0},
                     "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}},
            "start_angle": 0, "end_angle": 1, "ranges": [1.0]}
    assert problems(schemas["foxglove.LaserScan"], scan) == [
        ": 'intensities' is a required property"]
    grid = {"timestamp": {"sec": 0, "nsec": 0}, "frame_id": "map", "pose": scan["pose"],
            "column_count": 1, "cell_size": {"x": 1, "y": 1}, "row_stride": 1, "cell_stride": 1,
            "fields": [{"name": "v", "offset": 0, "type": 1}], "data": "not base64!"}
    assert len(problems(schemas["foxglove.Grid"], grid)) == 1


@pytest.fixture
def recorded(loopback, tmp_path) -> Path:
    client = start_recording(loopback, tmp_path, RecorderParams(profile="full"))
    send_ticks(client)
    client.put("doorway/tb3/sim/episode", encode(announcement()))
    out = loopback.query("doorway/tb3/recorder/finish",
                         {"end_reason": "window", "final_tick": TICKS - 1}, timeout=20)
    assert out["missing"] == {}
    return tmp_path / ef.MCAP_FILE


def test_every_message_of_every_foxglove_channel_validates_against_the_official_schema(recorded):
    schemas = official_schemas()
    checked: dict[str, int] = {}
    with open(recorded, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        views = {ch.topic: summary.schemas[ch.schema_id].name
                 for ch in summary.channels.values() if ch.message_encoding == "json"}
        assert views == CHANNELS
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding != "json":
                continue
            embedded = json.loads(schema.data)
            if schema.name.startswith("foxglove."):
                assert embedded == schemas[schema.name]  # the file carries the official schema
                against = schemas[schema.name]
            else:  # the project's own two: checked against what the file says they are
                against = embedded
            assert schema.encoding == "jsonschema"
            found = problems(against, json.loads(message.data))
            assert not found, (channel.topic, found[:3])
            checked[channel.topic] = checked.get(channel.topic, 0) + 1
    assert checked["/scan"] == TICKS and checked["/tf"] == TICKS and checked["/tf_static"] == 1
    # Eight views every tick, 5 camera frames with their calibration, one depth image, one
    # map, semantic grid, plan and trajectory each, three static messages.
    assert checked["/camera/image/compressed"] == 5 and sum(checked.values()) == 8 * TICKS + 10 + 1 + 4 + 3
