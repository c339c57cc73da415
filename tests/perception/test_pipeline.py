from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from services.perception import geometry_gate as gg
from services.perception import heuristics as hz
from services.perception import pipeline as pl
from services.perception.camera import camera_to_world, intrinsics_from_hfov
from services.perception.pipeline import DetectorThresholds, PerceptionParams, process_frame
from services.perception.synthetic import DoorwayScene, doorway_box, render_depth
from shared.params import describe

H, W = 240, 320
K = intrinsics_from_hfov(W, H, 1.047)
T = camera_to_world(0.5, 1.0, 0.0, 0.2)
SCENE = DoorwayScene(3.5, 1.0, np.pi / 2)
DEPTH = render_depth(SCENE, K, T, (H, W))
TRUE_BOX = doorway_box(SCENE, K, T, (H, W))
P = PerceptionParams()


def candidates() -> tuple[np.ndarray, np.ndarray]:
    conf = P.detector.confidence
    boxes = np.array(
        [
            TRUE_BOX,
            [0.0, 10.0, 60.0, 150.0],  # touches the left edge
            [120.0, 170.0, 200.0, 235.0],  # on the floor
            TRUE_BOX,  # same box, too unsure
            [np.nan, 0.0, 1.0, 1.0],
        ],
        dtype=np.float32,
    )
    scores = np.array([0.9, 0.8, 0.7, 0.5 * conf, 0.6], dtype=np.float32)
    return boxes, scores


def test_table1_detector_thresholds() -> None:
    rows = {r["name"]: r for r in describe(DetectorThresholds)}
    assert rows["confidence"]["source"] == rows["nms_iou"]["source"] == "Table 1"


def test_every_candidate_is_accounted_for() -> None:
    boxes, scores = candidates()
    r = process_frame(boxes, scores, DEPTH, K, T, P)
    reasons = [c.reason for c in r.candidates]
    assert reasons == [gg.OK, hz.EDGE_TOUCH, gg.NOT_VERTICAL, pl.LOW_CONFIDENCE, hz.INVALID_BOX]
    assert r.counts == {
        gg.OK: 1, hz.EDGE_TOUCH: 1, gg.NOT_VERTICAL: 1, pl.LOW_CONFIDENCE: 1, hz.INVALID_BOX: 1
    }
    assert [c.heuristic for c in r.candidates] == [hz.OK, hz.EDGE_TOUCH, hz.OK, "", hz.INVALID_BOX]
    assert r.candidates[1].gate is None and r.candidates[2].gate is not None
    assert r.candidates[2].position is None


def test_verified_observation() -> None:
    boxes, scores = candidates()
    r = process_frame(boxes, scores, DEPTH, K, T, P)
    obs = r.observations
    assert len(obs) == 1 and obs.label == [pl.DOORWAY]
    assert np.linalg.norm(obs.p_xy[0] - [SCENE.cx_m, SCENE.cy_m]) < 0.05
    gate = r.candidates[0].gate
    row = obs.as_array()[0]
    assert row.shape == (6,)
    assert row[2] == pytest.approx(scores[0])
    assert tuple(row[3:]) == pytest.approx((gate.s_geo, gate.r_depth, gate.r_plane))
    assert obs.method == ["jambs"]


def test_capacity_keeps_the_highest_scores() -> None:
    boxes = np.repeat(TRUE_BOX[None], 3, axis=0)
    scores = np.array([0.5, 0.9, 0.7])
    r = process_frame(boxes, scores, DEPTH, K, T, replace(P, max_candidates=2))
    assert [c.reason for c in r.candidates] == [pl.OVER_CAPACITY, gg.OK, gg.OK]
    assert r.observations.s_det.tolist() == pytest.approx([0.9, 0.7])


def test_empty_frame() -> None:
    r = process_frame(np.zeros((0, 4)), np.zeros(0), DEPTH, K, T, P)
    assert r.candidates == [] and r.counts == {} and r.observations.as_array().shape == (0, 6)


def test_bad_inputs_raise() -> None:
    boxes, scores = candidates()
    with pytest.raises(ValueError, match="scores"):
        process_frame(boxes, scores[:2], DEPTH, K, T, P)
    with pytest.raises(ValueError, match="scores"):
        process_frame(boxes, scores * 3, DEPTH, K, T, P)
    with pytest.raises(ValueError, match="boxes"):
        process_frame(boxes[:, :3], scores, DEPTH, K, T, P)
    with pytest.raises(ValueError, match="depth_m"):
        process_frame(boxes, scores, DEPTH.astype(np.int32), K, T, P)
