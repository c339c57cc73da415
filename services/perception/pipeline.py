"""One camera frame from detector boxes to verified doorway observations.

``process_frame`` takes the detector's output (the service runs the detector first, which keeps
this core free of torch) and applies, per candidate: the confidence threshold, the image
heuristics, the geometry gate (eq. 3-6) and the doorway position. Verified candidates become
observations o_i = (class "doorway", p_i (x, y), s_det, s_geo, r_depth, r_plane).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from services.perception import geometry_gate, heuristics, position
from services.perception.camera import check_frame
from services.perception.geometry_gate import GateParams, GateResult
from services.perception.heuristics import HeuristicParams
from services.perception.position import PositionParams, PositionResult
from shared.params import param

DOORWAY = "doorway"
LOW_CONFIDENCE = "low_confidence"
OVER_CAPACITY = "over_capacity"
NO_POSITION = "no_position"


@dataclass(frozen=True)
class DetectorThresholds:
    """Detector output thresholds (Table 1); the detector package imports these."""

    confidence: float = param(0.36, "smallest detection score kept", source="Table 1")
    nms_iou: float = param(0.45, "IoU above which non-maximum suppression drops a box", source="Table 1")


@dataclass(frozen=True)
class PerceptionParams:
    """Everything the perception core needs, one section per stage."""

    detector: DetectorThresholds = param(DetectorThresholds(), "detector thresholds")
    heuristics: HeuristicParams = param(HeuristicParams(), "image heuristics")
    gate: GateParams = param(GateParams(), "geometry gate (eq. 3-6)")
    position: PositionParams = param(PositionParams(), "doorway position from the jambs")
    detector_weights: str = param("", "detector weights file; empty: the weights shipped in the package")
    max_candidates: int = param(
        20, "most candidates examined per frame, highest scores first; the rest are counted "
        "as over_capacity", source="doorway-explorer",
    )


@dataclass(frozen=True)
class Candidate:
    """One detector box and what became of it."""

    box: np.ndarray  # (4,) float32 [x0, y0, x1, y1] pixels
    score: float  # s_det
    heuristic: str  # heuristics outcome ("ok" or its reason); "" when not screened
    gate: GateResult | None  # None when screened out before the gate
    position: PositionResult | None  # set for verified candidates
    reason: str  # "ok" when verified, else the first stage's rejection reason

    @property
    def verified(self) -> bool:
        return self.reason == geometry_gate.OK


@dataclass(frozen=True)
class VerifiedObservations:
    """Verified observations of one frame, M rows."""

    label: list[str]  # (M,) class names, "doorway"
    p_xy: np.ndarray  # (M, 2) float64 world metres
    s_det: np.ndarray  # (M,) float64
    s_geo: np.ndarray  # (M,) float64
    r_depth: np.ndarray  # (M,) float64
    r_plane: np.ndarray  # (M,) float64
    method: list[str] = field(default_factory=list)  # (M,) how p_xy was found (position.METHODS)

    def __len__(self) -> int:
        return len(self.label)

    def as_array(self) -> np.ndarray:
        """(M, 6) float64 columns ``x, y, s_det, s_geo, r_depth, r_plane``."""
        return np.column_stack([self.p_xy, self.s_det, self.s_geo, self.r_depth, self.r_plane])


@dataclass(frozen=True)
class FrameResult:
    """Everything perception concluded about one frame."""

    candidates: list[Candidate]
    observations: VerifiedObservations
    counts: dict[str, int]  # candidates by final reason ("ok" = verified)


def process_frame(
    boxes: np.ndarray,
    scores: np.ndarray,
    depth_m: np.ndarray,
    K: np.ndarray,
    T_world_cam: np.ndarray,
    params: PerceptionParams,
) -> FrameResult:
    """Screen, gate and locate the detector's candidates of one frame.

    ``boxes`` (N, 4) float ``[x0, y0, x1, y1]`` pixels, ``scores`` (N,) float s_det in [0, 1];
    ``depth_m`` (H, W) float metres along the camera z axis, 0 invalid; ``K`` (3, 3) OpenCV
    intrinsics; ``T_world_cam`` (4, 4) camera-to-world. Candidates keep the input order.
    """
    check_frame(depth_m, K, T_world_cam)
    boxes = np.asarray(boxes, dtype=np.float32)
    if boxes.size == 0:
        boxes = boxes.reshape(0, 4)
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    if boxes.ndim != 2 or boxes.shape[1] != 4:
        raise ValueError(f"boxes must be (N, 4) [x0, y0, x1, y1], got shape {boxes.shape}")
    if len(scores) != len(boxes):
        raise ValueError(f"{len(boxes)} boxes but {len(scores)} scores")
    if not np.all(np.isfinite(scores)) or np.any((scores < 0) | (scores > 1)):
        raise ValueError("scores must be finite detection confidences in [0, 1]")

    outcome = heuristics.screen_boxes(boxes, depth_m.shape, params.heuristics)
    confident = scores >= params.detector.confidence
    examined = np.zeros(len(boxes), dtype=bool)
    order = np.argsort(-scores, kind="stable")
    examined[order[confident[order]][: params.max_candidates]] = True
    depth_range = (params.gate.depth_min_m, params.gate.depth_max_m)
    candidates = []
    for i in range(len(boxes)):
        box, score = boxes[i], float(scores[i])
        if not confident[i]:
            candidates.append(Candidate(box, score, "", None, None, LOW_CONFIDENCE))
            continue
        if not examined[i]:
            candidates.append(Candidate(box, score, "", None, None, OVER_CAPACITY))
            continue
        if outcome[i] != heuristics.OK:
            candidates.append(Candidate(box, score, str(outcome[i]), None, None, str(outcome[i])))
            continue
        g = geometry_gate.gate(box, depth_m, K, T_world_cam, params.gate, check=False)
        if not g.passed:
            candidates.append(Candidate(box, score, heuristics.OK, g, None, g.reason))
            continue
        p = position.locate(
            box, depth_m, K, T_world_cam, params.position, depth_range, g.centroid_world,
            check=False,
        )
        reason = geometry_gate.OK if p.ok else NO_POSITION
        candidates.append(Candidate(box, score, heuristics.OK, g, p, reason))

    verified = [c for c in candidates if c.verified]
    obs = VerifiedObservations(
        label=[DOORWAY] * len(verified),
        p_xy=np.array([c.position.p_xy for c in verified], dtype=np.float64).reshape(-1, 2),
        s_det=np.array([c.score for c in verified], dtype=np.float64),
        s_geo=np.array([c.gate.s_geo for c in verified], dtype=np.float64),
        r_depth=np.array([c.gate.r_depth for c in verified], dtype=np.float64),
        r_plane=np.array([c.gate.r_plane for c in verified], dtype=np.float64),
        method=[c.position.method for c in verified],
    )
    return FrameResult(candidates, obs, dict(Counter(c.reason for c in candidates)))
