"""The detector at run time: NMS, the shipped weights, the folded and traced inference net."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from services.perception.detector.model import (
    WEIGHTS_PATH,
    Detector,
    DoorwayNet,
    inference_net,
    normalise,
    raw_input,
)
from services.perception.detector.nms import iou_matrix, nms
from services.perception.pipeline import DetectorThresholds

# ---------------------------------------------------------------- NMS


def test_iou_hand_computed() -> None:
    a = np.array([[0, 0, 10, 10]], float)
    b = np.array([[1, 1, 11, 11], [5, 0, 15, 10], [20, 20, 30, 30], [0, 0, 10, 5]], float)
    np.testing.assert_allclose(iou_matrix(a, b)[0], [81 / 119, 50 / 150, 0.0, 50 / 100])


def test_nms_keeps_the_best_of_each_overlapping_group() -> None:
    boxes = np.array(
        [[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30], [0, 0, 10, 5], [5, 0, 15, 10]],
        np.float32,
    )
    scores = np.array([0.9, 0.8, 0.7, 0.6, 0.5], np.float32)
    iou = DetectorThresholds().nms_iou
    # IoU with box 0: box 1 81/119, box 3 1/2 (both above the threshold), box 4 1/3 (below).
    assert nms(boxes, scores, iou).tolist() == [0, 2, 4]
    # Order is by score, not by input position.
    assert nms(boxes[::-1], scores[::-1], iou).tolist() == [4, 2, 0]
    assert nms(np.zeros((0, 4)), np.zeros(0), iou).tolist() == []
    with pytest.raises(ValueError, match="scores"):
        nms(boxes, scores[:2], iou)


def test_weights_are_shipped_and_small() -> None:
    assert WEIGHTS_PATH.exists()
    assert WEIGHTS_PATH.stat().st_size <= 5 * 1024 * 1024


def test_inference_net_matches_the_training_net() -> None:
    torch.manual_seed(0)
    net = DoorwayNet()
    for m in net.modules():  # non-trivial batch-norm statistics
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
    net.eval()
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (2, 240, 320, 3), dtype=np.uint8)
    depth = rng.uniform(0.0, 8.0, (2, 240, 320)).astype(np.float32)
    depth[:, :10] = 0.0
    with torch.no_grad():
        want = net(normalise(torch.from_numpy(rgb), torch.from_numpy(depth)))
        got = inference_net(net)(raw_input(rgb, depth, True))
    for a, b in zip(want, got, strict=True):
        torch.testing.assert_close(b, a, rtol=1e-3, atol=1e-3)


def test_the_traced_forward_equals_the_inference_net_for_each_input_shape() -> None:
    torch.manual_seed(1)
    det = Detector(DoorwayNet().eval())
    rng = np.random.default_rng(1)
    for batch in (1, 3, 1):
        rgb = rng.integers(0, 256, (batch, 240, 320, 3), dtype=np.uint8)
        depth = rng.uniform(0.0, 8.0, (batch, 240, 320)).astype(np.float32)
        x = raw_input(rgb, depth, True)
        with torch.inference_mode():
            want = det.net(x)
            got = det._forward(x)
        for a, b in zip(want, got, strict=True):
            torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-5)
    assert sorted(det._traced) == [(1, 4, 240, 320), (3, 4, 240, 320)]


def test_warm_up_traces_the_frame_shape_before_the_first_frame() -> None:
    det = Detector(DoorwayNet().eval())
    assert det._traced == {}
    det.warm_up(runs=2)
    p = det.params
    assert list(det._traced) == [(1, 4, p.height_px, p.width_px)]


