from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from services.perception import heuristics as hz
from services.perception.heuristics import HeuristicParams, screen_boxes

H, W = 240, 320
P = HeuristicParams()


def box_with(aspect: float, width_ratio: float, x0: float = 100.0, y0: float = 20.0) -> list:
    w = width_ratio * W
    return [x0, y0, x0 + w, y0 + aspect * w]


def mid(lo: float, hi: float) -> float:
    return 0.5 * (lo + hi)


def test_a_typical_doorway_box_passes() -> None:
    box = box_with(mid(P.min_aspect_ratio, P.max_aspect_ratio) / 2, mid(P.min_width_ratio, 0.3))
    assert screen_boxes(np.array([box]), (H, W), P).tolist() == [hz.OK]


def test_each_reason() -> None:
    a_ok, w_ok = 1.5, 0.2
    boxes = np.array(
        [
            box_with(a_ok, w_ok),
            box_with(P.min_aspect_ratio * 0.9, w_ok),
            box_with(P.max_aspect_ratio * 1.1, P.min_width_ratio * 1.5, y0=0.0),
            box_with(P.min_aspect_ratio * 1.2, P.max_width_ratio * 1.05, x0=10.0),
            box_with(a_ok, P.min_width_ratio * 0.9),
            box_with(a_ok, w_ok, x0=P.edge_margin_px),  # touches the left edge
            [W - 1 - w_ok * W, 20.0, W - 1, 20.0 + a_ok * w_ok * W],  # right edge
            [np.nan, 0, 10, 10],
            [50, 50, 40, 80],  # x1 < x0
            [50, 50, 80, 50],  # zero height
        ]
    )
    out = screen_boxes(boxes, (H, W), P).tolist()
    assert out == [
        hz.OK, hz.ASPECT_RATIO, hz.ASPECT_RATIO, hz.WIDTH_RATIO, hz.WIDTH_RATIO,
        hz.EDGE_TOUCH, hz.EDGE_TOUCH, hz.INVALID_BOX, hz.INVALID_BOX, hz.INVALID_BOX,
    ]


def test_top_and_bottom_edges_allowed_by_default_and_switchable() -> None:
    box_top = box_with(1.5, 0.2, y0=0.0)
    box_bottom = [100.0, 100.0, 164.0, H - 1.0]
    boxes = np.array([box_top, box_bottom])
    assert screen_boxes(boxes, (H, W), P).tolist() == [hz.OK, hz.OK]
    strict = replace(P, reject_top_touch=True, reject_bottom_touch=True)
    assert screen_boxes(boxes, (H, W), strict).tolist() == [hz.EDGE_TOUCH, hz.EDGE_TOUCH]
    lax = replace(P, reject_side_touch=False)
    assert screen_boxes(np.array([[0.0, 10, 64, 110]]), (H, W), lax).tolist() == [hz.OK]


def test_precedence_aspect_before_width_before_edge() -> None:
    # Fails aspect, width and edge at once: the reported reason is the first check.
    box = [0.0, 0.0, 0.95 * W, 0.1 * W]
    assert screen_boxes(np.array([box]), (H, W), P).tolist() == [hz.ASPECT_RATIO]


def test_empty_and_bad_shapes() -> None:
    assert screen_boxes(np.zeros((0, 4)), (H, W), P).shape == (0,)
    with pytest.raises(ValueError, match="boxes"):
        screen_boxes(np.zeros((3, 5)), (H, W), P)
    with pytest.raises(ValueError, match="image_shape"):
        screen_boxes(np.zeros((1, 4)), (0, W), P)
