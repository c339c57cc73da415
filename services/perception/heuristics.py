"""Image heuristics that screen detector boxes before the geometry gate (Table 1).

The paper names three constraints, aspect ratio, width ratio and edge touch, without numbers.
The defaults below are derived for the project's camera: 320x240, hfov 1.047 rad, 0.2 m above
the floor, looking horizontally. A 2 m doorway seen from 1-10 m then spans the image from its
floor line up to, or past, the top edge, so:

* aspect ratio h/w of a 0.7-1.2 m doorway runs from about 0.7 (1 m away, top cut) to about 3
  (far away, whole doorway visible); oblique views narrow the box, doubling the ratio at
  60 degrees. The defaults bracket that range with a margin: much flatter boxes are wide
  horizontal structures (a table, a window sill), much taller ones poles or door edges.
* width ratio (box width / image width): a doorway at the 10 m depth limit is about 0.06 of
  the image; the lower bound sits just below that, near the gate's smallest patch, and the
  upper bound rejects a wall seen too close to hold a whole doorway.
* edge touch: a box cut by the left or right image edge has a wrong horizontal centre and
  misses one jamb, so the doorway position would be wrong. The top edge is allowed because
  from this low camera the lintel of a near doorway is routinely above the field of view; the
  bottom edge is allowed because the doorway's centre and jambs do not depend on the floor line.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.params import param

OK = "ok"
INVALID_BOX = "invalid_box"
ASPECT_RATIO = "aspect_ratio"
WIDTH_RATIO = "width_ratio"
EDGE_TOUCH = "edge_touch"
REASONS = (OK, INVALID_BOX, ASPECT_RATIO, WIDTH_RATIO, EDGE_TOUCH)


@dataclass(frozen=True)
class HeuristicParams:
    """Box screening constraints (Table 1 names them; values derived for the low camera)."""

    min_aspect_ratio: float = param(
        0.5, "smallest box height / width kept: a near doorway with its top cut off",
        source="doorway-explorer (Table 1 names the constraint)",
    )
    max_aspect_ratio: float = param(
        6.0, "largest box height / width kept: a far doorway seen about 60 degrees oblique",
        source="doorway-explorer (Table 1 names the constraint)",
    )
    min_width_ratio: float = param(
        0.04, "smallest box width / image width kept: a doorway at the depth limit",
        source="doorway-explorer (Table 1 names the constraint)",
    )
    max_width_ratio: float = param(
        0.85, "largest box width / image width kept",
        source="doorway-explorer (Table 1 names the constraint)",
    )
    edge_margin_px: float = param(
        2.0, "a box side within this many pixels of an image edge touches that edge",
        source="doorway-explorer (Table 1 names the constraint)",
    )
    reject_side_touch: bool = param(
        True, "reject boxes touching the left or right image edge (wrong centre, one jamb lost)",
        source="doorway-explorer (Table 1 names the constraint)",
    )
    reject_top_touch: bool = param(
        False, "reject boxes touching the top edge (off: a near doorway's lintel is out of view)",
        source="doorway-explorer (Table 1 names the constraint)",
    )
    reject_bottom_touch: bool = param(
        False, "reject boxes touching the bottom edge (off: the centre does not use the floor line)",
        source="doorway-explorer (Table 1 names the constraint)",
    )


def screen_boxes(
    boxes: np.ndarray, image_shape: tuple[int, int], params: HeuristicParams
) -> np.ndarray:
    """Heuristic outcome per box.

    ``boxes`` (N, 4) float ``[x0, y0, x1, y1]`` pixels; ``image_shape`` ``(H, W)``. Returns
    (N,) str array: ``"ok"`` or the first failed check, in the order ``invalid_box`` (non-finite
    or non-positive size), ``aspect_ratio``, ``width_ratio``, ``edge_touch``.
    """
    boxes = np.asarray(boxes, dtype=np.float64)
    if boxes.ndim != 2 or boxes.shape[1] != 4:
        raise ValueError(f"boxes must be (N, 4) [x0, y0, x1, y1], got shape {boxes.shape}")
    h_img, w_img = int(image_shape[0]), int(image_shape[1])
    if h_img <= 0 or w_img <= 0:
        raise ValueError(f"image_shape must be positive (H, W), got {image_shape}")
    x0, y0, x1, y1 = boxes.T
    bw, bh = x1 - x0, y1 - y0
    with np.errstate(invalid="ignore", divide="ignore"):
        invalid = ~np.all(np.isfinite(boxes), axis=1) | ~(bw > 0) | ~(bh > 0)
        aspect = bh / bw
        bad_aspect = (aspect < params.min_aspect_ratio) | (aspect > params.max_aspect_ratio)
        width_ratio = bw / w_img
        bad_width = (width_ratio < params.min_width_ratio) | (width_ratio > params.max_width_ratio)
        m = params.edge_margin_px
        touch = np.zeros(len(boxes), dtype=bool)
        if params.reject_side_touch:
            touch |= (x0 <= m) | (x1 >= w_img - 1 - m)
        if params.reject_top_touch:
            touch |= y0 <= m
        if params.reject_bottom_touch:
            touch |= y1 >= h_img - 1 - m
    outcome = np.full(len(boxes), OK, dtype=f"<U{max(map(len, REASONS))}")
    # Later assignments win, so write the checks in reverse order of precedence.
    outcome[touch] = EDGE_TOUCH
    outcome[bad_width] = WIDTH_RATIO
    outcome[bad_aspect] = ASPECT_RATIO
    outcome[invalid] = INVALID_BOX
    return outcome
