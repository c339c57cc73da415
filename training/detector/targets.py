"""Training targets and losses of the detector (TTFNet-style, Liu et al. 2020).

Per box, an elliptical Gaussian on the output grid, its sigmas a fixed share of the box's width
and height, gives the centre heatmap (1 at the box centre's cell). The box-side distances are
regressed at the cells of a smaller Gaussian area around the centre, weighted by that Gaussian
(each box's weights sum to one) and trained with the GIoU loss. Where boxes overlap, the smaller
box owns a cell. Around a difficult box's centre the heatmap loss is switched off.

Each box is a positive in its own size bin (:class:`~.model.ModelParams`). Near a bin edge
(within ``bin_margin`` of it, as a width ratio) it is also a soft target of the neighbouring
bin: a Gaussian whose peak stays below 1 (the focal loss then neither demands nor much punishes
a peak there) with box targets, so a detection in either bin carries the right box.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from services.perception.detector.model import OUTPUT_STRIDE, cell_centres_px
from shared.params import param


@dataclass(frozen=True)
class TargetParams:
    """Shapes of the training targets and weights of the losses."""

    heat_alpha: float = param(
        0.54, "heatmap Gaussian sigma = alpha * box side / 6", source="TTFNet"
    )
    reg_beta: float = param(
        0.54, "regression area Gaussian sigma = beta * box side / 6", source="TTFNet"
    )
    focal_alpha: float = param(
        2.0, "focal loss exponent on (1 - p) at positives", source="CenterNet"
    )
    focal_beta: float = param(
        4.0, "focal loss exponent on (1 - y) at negatives", source="CenterNet"
    )
    box_weight: float = param(
        5.0, "weight of the GIoU loss against the heatmap loss", source="TTFNet"
    )
    bin_margin: float = param(
        1.25,
        "width ratio to a bin edge within which a box is a soft target of the next bin",
        source="doorway-explorer",
    )
    soft_peak: float = param(
        0.8, "peak of a box's Gaussian in a neighbouring size bin", source="doorway-explorer"
    )


@dataclass
class Targets:
    """Batch targets on the ``(h, w)`` output grid, K size bins."""

    heat: torch.Tensor  # (B, K, h, w) float32 in [0, 1], exactly 1 at box centres
    heat_weight: torch.Tensor  # (B, K, h, w) float32: 0 where difficult boxes switch loss off
    box: torch.Tensor  # (B, K, 4, h, w) float32 target box xyxy pixels at regression cells
    box_weight: torch.Tensor  # (B, K, h, w) float32, each box's weights sum to 1 per bin


def _gauss(xs, ys, cx, cy, sx, sy) -> np.ndarray:
    return np.exp(-((xs - cx) ** 2) / (2 * sx * sx) - ((ys - cy) ** 2) / (2 * sy * sy))


def _bins_of(width: float, edges: np.ndarray, margin: float) -> list[tuple[int, bool]]:
    """``(bin, primary)`` pairs a box of ``width`` pixels trains: its own bin, and a neighbour
    whose edge lies within the width ratio ``margin``."""
    own = int(np.searchsorted(edges, width, side="right"))
    out = [(own, True)]
    if own > 0 and width < edges[own - 1] * margin:
        out.append((own - 1, False))
    if own < len(edges) and width * margin > edges[own]:
        out.append((own + 1, False))
    return out


def build_targets(
    boxes: list[np.ndarray],
    difficult: list[np.ndarray],
    grid_hw: tuple[int, int],
    size_bins_px: tuple[float, ...] = (),
    params: TargetParams | None = None,
) -> Targets:
    """Targets of a batch: per image ``boxes[i]`` (N, 4) xyxy pixels and ``difficult[i]`` (N,),
    for the size bins split at ``size_bins_px`` (box widths)."""
    p = TargetParams() if params is None else params
    h, w = grid_hw
    edges = np.asarray(size_bins_px, np.float64)
    nb = len(edges) + 1
    ys_t, xs_t = cell_centres_px(h, w, OUTPUT_STRIDE)
    ys, xs = ys_t.numpy().astype(np.float64), xs_t.numpy().astype(np.float64)
    b = len(boxes)
    heat = np.zeros((b, nb, h, w), np.float32)
    hw = np.ones((b, nb, h, w), np.float32)
    box = np.zeros((b, nb, 4, h, w), np.float32)
    bw = np.zeros((b, nb, h, w), np.float32)
    for i in range(b):
        bx = np.asarray(boxes[i], np.float64).reshape(-1, 4)
        dif = np.asarray(difficult[i], bool).reshape(-1)
        size = np.clip(bx[:, 2:] - bx[:, :2], 1.0, None)
        order = np.argsort(-(size[:, 0] * size[:, 1]))  # large first: small ones overwrite
        for k in order:
            x0, y0, x1, y1 = bx[k]
            cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
            bwid, bhei = size[k]
            g = _gauss(xs, ys, cx, cy, p.heat_alpha * bwid / 6, p.heat_alpha * bhei / 6)
            if dif[k]:
                hw[i][:, g > 0.3] = 0.0
                continue
            r = min(max(int((cy - 0.5 * (OUTPUT_STRIDE - 1)) / OUTPUT_STRIDE + 0.5), 0), h - 1)
            c = min(max(int((cx - 0.5 * (OUTPUT_STRIDE - 1)) / OUTPUT_STRIDE + 0.5), 0), w - 1)
            g[r, c] = 1.0
            greg = _gauss(xs, ys, cx, cy, p.reg_beta * bwid / 6, p.reg_beta * bhei / 6)
            inside = (xs >= x0) & (xs <= x1) & (ys >= y0) & (ys <= y1) & (greg > 0.05)
            inside[r, c] = True
            wgt = np.where(inside, greg, 0.0)
            wgt /= wgt.sum()
            for j, primary in _bins_of(bwid, edges, p.bin_margin):
                heat[i, j] = np.maximum(heat[i, j], g if primary else p.soft_peak * g)
                box[i, j][:, inside] = np.array([x0, y0, x1, y1], np.float32)[:, None]
                bw[i, j][inside] = wgt[inside]
        hw[i][heat[i] >= 1.0] = 1.0
    return Targets(
        torch.from_numpy(heat), torch.from_numpy(hw), torch.from_numpy(box), torch.from_numpy(bw)
    )


def focal_loss(
    logits: torch.Tensor, target: torch.Tensor, weight: torch.Tensor, p: TargetParams
) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss, summed and divided by the number of centres."""
    prob = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = target >= 1.0
    log_p = torch.nn.functional.logsigmoid(logits)
    log_1p = torch.nn.functional.logsigmoid(-logits)
    pos_loss = -((1 - prob) ** p.focal_alpha) * log_p * pos
    neg_loss = -((1 - target) ** p.focal_beta) * prob**2 * log_1p * (~pos)
    n = pos.sum().clamp(min=1)
    return ((pos_loss + neg_loss) * weight).sum() / n


def giou_loss(ltrb: torch.Tensor, t: Targets, n_boxes: int) -> torch.Tensor:
    """GIoU loss of the boxes the regression cells predict, weighted, per box.

    ``ltrb`` (B, K, 4, h, w) pixels as the network returns it."""
    h, w = ltrb.shape[-2:]
    ys, xs = cell_centres_px(h, w, OUTPUT_STRIDE)
    mask = t.box_weight > 0
    if not mask.any():
        return ltrb.sum() * 0.0
    d = ltrb.permute(0, 1, 3, 4, 2)[mask]
    cx = xs.expand(h, w).expand_as(mask)[mask]
    cy = ys.expand(h, w).expand_as(mask)[mask]
    pred = torch.stack([cx - d[:, 0], cy - d[:, 1], cx + d[:, 2], cy + d[:, 3]], 1)
    tgt = t.box.permute(0, 1, 3, 4, 2)[mask]
    wgt = t.box_weight[mask]
    area_p = (pred[:, 2] - pred[:, 0]) * (pred[:, 3] - pred[:, 1])
    area_t = (tgt[:, 2] - tgt[:, 0]).clamp(min=1) * (tgt[:, 3] - tgt[:, 1]).clamp(min=1)
    lt = torch.maximum(pred[:, :2], tgt[:, :2])
    rb = torch.minimum(pred[:, 2:], tgt[:, 2:])
    inter = (rb - lt).clamp(min=0).prod(1)
    union = area_p + area_t - inter
    iou = inter / union
    elt = torch.minimum(pred[:, :2], tgt[:, :2])
    erb = torch.maximum(pred[:, 2:], tgt[:, 2:])
    enc = (erb - elt).clamp(min=0).prod(1)
    giou = iou - (enc - union) / enc
    return ((1 - giou) * wgt).sum() / max(n_boxes, 1)
