"""Detection metrics: matching with ignore regions, precision, recall, all-point AP.

Matching follows the Caltech pedestrian protocol (Dollar et al. 2012), PASCAL VOC's with its
ignore rule made explicit: detections of a frame, highest score first, each take the labelled,
not yet taken ground-truth box they overlap most at IoU >= the threshold (a true positive).
A detection left over is *ignored* when it covers a difficult box (IoU >= the threshold) or lies
mostly inside one (intersection over the detection's own area >= the threshold): it found a
doorway that the label rule leaves out, e.g. one cut by the image border. Every other detection
is a false positive, duplicates of a taken doorway included.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from services.perception.detector.nms import area, intersection_matrix, iou_matrix

TP, FP, IGNORED = 1, 0, -1


def match_frame(
    boxes: np.ndarray,
    scores: np.ndarray,
    gt_boxes: np.ndarray,
    gt_difficult: np.ndarray,
    iou_threshold: float = 0.5,
) -> np.ndarray:
    """``(N,)`` int8 outcome (:data:`TP`, :data:`FP`, :data:`IGNORED`) of each detection.

    ``boxes`` (N, 4), ``scores`` (N,), ``gt_boxes`` (M, 4) xyxy pixels, ``gt_difficult`` (M,) bool.
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    scores = np.asarray(scores, np.float64).reshape(-1)
    gt_boxes = np.asarray(gt_boxes, np.float64).reshape(-1, 4)
    gt_difficult = np.asarray(gt_difficult, bool).reshape(-1)
    if len(scores) != len(boxes) or len(gt_difficult) != len(gt_boxes):
        raise ValueError("boxes/scores or gt_boxes/gt_difficult lengths differ")
    out = np.full(len(boxes), FP, np.int8)
    if len(boxes) == 0 or len(gt_boxes) == 0:
        return out
    iou = iou_matrix(boxes, gt_boxes)
    free = ~gt_difficult
    for i in np.argsort(-scores, kind="stable"):
        cand = np.where(free, iou[i], -1.0)
        j = int(np.argmax(cand))
        if cand[j] >= iou_threshold:
            out[i] = TP
            free[j] = False
    hard = np.flatnonzero(gt_difficult)
    if len(hard):
        rest = np.flatnonzero(out == FP)
        inter = intersection_matrix(boxes[rest], gt_boxes[hard])
        a_d = area(boxes[rest])[:, None]
        ioa = np.divide(inter, a_d, out=np.zeros_like(inter), where=a_d > 0)
        covered = ((iou[rest][:, hard] >= iou_threshold) | (ioa >= iou_threshold)).any(axis=1)
        out[rest[covered]] = IGNORED
    return out


def average_precision(recall: np.ndarray, precision: np.ndarray) -> float:
    """All-point interpolated AP (PASCAL VOC 2010+): the area under the precision envelope.

    ``recall`` (K,) non-decreasing, ``precision`` (K,), one point per detection by score.
    """
    r = np.concatenate([[0.0], np.asarray(recall, np.float64), [1.0]])
    p = np.concatenate([[0.0], np.asarray(precision, np.float64), [0.0]])
    p = np.maximum.accumulate(p[::-1])[::-1]
    steps = np.flatnonzero(r[1:] != r[:-1])
    return float(np.sum((r[steps + 1] - r[steps]) * p[steps + 1]))


@dataclass
class DetectionTally:
    """Detections of many frames, accumulated for AP and thresholded precision/recall."""

    iou_threshold: float = 0.5
    scores: list[np.ndarray] = field(default_factory=list)
    outcomes: list[np.ndarray] = field(default_factory=list)
    n_gt: int = 0
    n_frames: int = 0

    def add(self, boxes, scores, gt_boxes, gt_difficult) -> None:
        """One frame's detections (N, 4)/(N,) and ground truth (M, 4)/(M,) bool."""
        self.outcomes.append(match_frame(boxes, scores, gt_boxes, gt_difficult, self.iou_threshold))
        self.scores.append(np.asarray(scores, np.float64).reshape(-1))
        self.n_gt += int((~np.asarray(gt_difficult, bool)).sum())
        self.n_frames += 1

    def curve(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(scores, recall, precision)`` per counted detection, by decreasing score."""
        s = np.concatenate(self.scores) if self.scores else np.zeros(0)
        o = np.concatenate(self.outcomes) if self.outcomes else np.zeros(0, np.int8)
        keep = o != IGNORED
        s, o = s[keep], o[keep]
        order = np.argsort(-s, kind="stable")
        s, tp = s[order], (o[order] == TP).astype(np.float64)
        ctp = np.cumsum(tp)
        recall = ctp / max(self.n_gt, 1)
        precision = ctp / np.arange(1, len(tp) + 1)
        return s, recall, precision

    def ap(self) -> float:
        _, r, p = self.curve()
        return average_precision(r, p) if self.n_gt else float("nan")

    def at(self, threshold: float) -> dict:
        """Precision, recall, true and false positives of the detections scoring >= threshold."""
        s, _, _ = self.curve()
        o = np.concatenate(self.outcomes) if self.outcomes else np.zeros(0, np.int8)
        sc = np.concatenate(self.scores) if self.scores else np.zeros(0)
        sel = (sc >= threshold) & (o != IGNORED)
        tp = int((o[sel] == TP).sum())
        fp = int((o[sel] == FP).sum())
        return {
            "threshold": float(threshold),
            "precision": tp / (tp + fp) if tp + fp else float("nan"),
            "recall": tp / self.n_gt if self.n_gt else float("nan"),
            "tp": tp,
            "fp": fp,
            "fn": self.n_gt - tp,
        }
