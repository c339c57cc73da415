"""Box overlap and greedy non-maximum suppression (numpy).

Boxes are ``[x0, y0, x1, y1]`` in pixels with ``x1 >= x0``, ``y1 >= y0``; area is
``(x1 - x0) * (y1 - y0)`` (continuous coordinates, no +1).
"""

from __future__ import annotations

import numpy as np


def _as_boxes(boxes: np.ndarray, name: str) -> np.ndarray:
    b = np.asarray(boxes, dtype=np.float64)
    if b.size == 0:
        return b.reshape(0, 4)
    if b.ndim != 2 or b.shape[1] != 4:
        raise ValueError(f"{name} must be (N, 4) [x0, y0, x1, y1], got shape {b.shape}")
    if not np.isfinite(b).all():
        raise ValueError(f"{name} contain non-finite coordinates")
    return b


def area(boxes: np.ndarray) -> np.ndarray:
    """``(N,)`` float64 areas in square pixels (0 for degenerate boxes)."""
    b = _as_boxes(boxes, "boxes")
    return np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)


def intersection_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(N, M)`` float64 intersection areas of every box of ``a`` with every box of ``b``."""
    a = _as_boxes(a, "boxes a")
    b = _as_boxes(b, "boxes b")
    x0 = np.maximum(a[:, None, 0], b[None, :, 0])
    y0 = np.maximum(a[:, None, 1], b[None, :, 1])
    x1 = np.minimum(a[:, None, 2], b[None, :, 2])
    y1 = np.minimum(a[:, None, 3], b[None, :, 3])
    return np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(N, M)`` float64 intersection over union of every box of ``a`` with every box of ``b``."""
    inter = intersection_matrix(a, b)
    union = area(a)[:, None] + area(b)[None, :] - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


def nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Greedy NMS: indices of the kept boxes, highest score first.

    A box is dropped when its IoU with an already kept, higher-scoring box exceeds
    ``iou_threshold``. Ties in score keep the earlier box. ``boxes`` (N, 4), ``scores`` (N,).
    """
    b = _as_boxes(boxes, "boxes")
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    if len(s) != len(b):
        raise ValueError(f"{len(b)} boxes but {len(s)} scores")
    if not 0.0 <= iou_threshold <= 1.0:
        raise ValueError(f"iou_threshold must lie in [0, 1], got {iou_threshold}")
    order = np.argsort(-s, kind="stable")
    if len(order) == 0:
        return order.astype(np.int64)
    iou = iou_matrix(b[order], b[order])
    keep = np.ones(len(order), dtype=bool)
    # Greedy: a box survives only if no earlier survivor overlaps it too much.
    for i in range(len(order)):
        if keep[i]:
            keep[i + 1 :] &= iou[i, i + 1 :] <= iou_threshold
    return order[keep].astype(np.int64)
