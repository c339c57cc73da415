"""Training augmentations on a batch: horizontal flip, zoom-in crop, colour jitter, noise; for
depth: the same flip and crop, the simulator's axial noise model, and whole-frame dropout.

The zoom is centred on the horizon row (the camera is level, so the horizon stays where every
real frame has it) and only enlarges: a zoomed-out frame would need invented borders. A box
that the crop cuts to less than ``min_kept_area`` of its zoomed size becomes difficult. A zoom
by z makes things look z times nearer, so depth is divided by z to match. Depth noise is
:func:`sim_bridge.sensors.noisy_depth` (what the simulator publishes) at a random strength;
a dropped depth frame is all zeros, what the detector sees when called without depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from shared.params import param
from sim_bridge.sensors import CameraParams, noisy_depth


@dataclass(frozen=True)
class AugmentParams:
    """Augmentation strengths; each is drawn per image."""

    flip_prob: float = param(0.5, "probability of a horizontal flip")
    zoom_prob: float = param(0.5, "probability of a zoom-in crop")
    zoom_max: float = param(1.3, "largest zoom factor")
    min_kept_area: float = param(0.6, "a cropped box keeping less of its area becomes difficult")
    brightness: tuple[float, float] = param((0.6, 1.4), "brightness gain range")
    contrast: tuple[float, float] = param((0.7, 1.3), "contrast gain range")
    saturation: tuple[float, float] = param((0.6, 1.4), "saturation gain range")
    channel_gain: tuple[float, float] = param((0.9, 1.1), "per-channel gain range (tint)")
    noise_sigma_max: float = param(4.0, "largest Gaussian pixel noise sigma, 0..255 levels")
    depth_noise_scale_max: float = param(
        2.0, "depth noise is the simulator's model times a factor drawn up to this"
    )
    depth_dropout_prob: float = param(0.15, "probability that a frame's depth is dropped")


def augment(
    rgb: torch.Tensor,
    depth_m: np.ndarray | None,
    boxes: list[np.ndarray],
    difficult: list[np.ndarray],
    rng: np.random.Generator,
    params: AugmentParams | None = None,
    camera: CameraParams | None = None,
) -> tuple[torch.Tensor, torch.Tensor | None, list[np.ndarray], list[np.ndarray]]:
    """Augment a batch.

    ``rgb`` (B, H, W, 3) uint8; ``depth_m`` (B, H, W) float32 metres (0 invalid) or None;
    ``boxes[i]`` (K, 4) float xyxy pixels, ``difficult[i]`` (K,) bool; ``camera`` gives the
    depth noise model. Returns ``(rgb (B, H, W, 3) float32 0..255, depth (B, H, W) float32
    metres or None, boxes, difficult)`` (new arrays).
    """
    p = AugmentParams() if params is None else params
    camera = CameraParams() if camera is None else camera
    b, h, w, _ = rgb.shape
    x = rgb.permute(0, 3, 1, 2).float()
    dep = None
    if depth_m is not None:
        noisy = np.empty((b, h, w), np.float32)
        scale = rng.uniform(0.0, p.depth_noise_scale_max, b).astype(np.float32)
        for i in range(b):
            unit = rng.standard_normal((h, w), dtype=np.float32) * scale[i]
            noisy[i] = noisy_depth(depth_m[i], camera, unit)
        noisy[rng.random(b) < p.depth_dropout_prob] = 0.0
        dep = torch.from_numpy(noisy)[:, None]
    out_boxes, out_diff = [], []
    flip = rng.random(b) < p.flip_prob
    zoom = np.where(rng.random(b) < p.zoom_prob, rng.uniform(1.0, p.zoom_max, b), 1.0)
    # Crop window of size (w/z, h/z): vertically centred on the horizon, horizontally anywhere.
    cw, ch = w / zoom, h / zoom
    x0 = rng.uniform(0.0, 1.0, b) * (w - cw)
    y0 = 0.5 * (h - ch)
    theta = np.zeros((b, 2, 3), np.float32)
    # affine_grid maps output [-1, 1] to input [-1, 1] (align_corners=False: pixel edges).
    theta[:, 0, 0] = (1.0 / zoom) * np.where(flip, -1.0, 1.0)
    theta[:, 0, 2] = (2.0 * x0 + cw) / w - 1.0
    theta[:, 1, 1] = 1.0 / zoom
    theta[:, 1, 2] = (2.0 * y0 + ch) / h - 1.0
    if (zoom != 1.0).any() or flip.any():
        grid = F.affine_grid(torch.from_numpy(theta), (b, 3, h, w), align_corners=False)
        x = F.grid_sample(x, grid, mode="bilinear", padding_mode="border", align_corners=False)
        if dep is not None:
            # Nearest: interpolating across a jamb's edge would invent depths between near and far.
            dep = F.grid_sample(dep, grid, mode="nearest", padding_mode="border", align_corners=False)
            dep = dep / torch.from_numpy(zoom.astype(np.float32)).view(b, 1, 1, 1)
    for i in range(b):
        bx = np.asarray(boxes[i], np.float64).reshape(-1, 4).copy()
        dif = np.asarray(difficult[i], bool).reshape(-1).copy()
        # Pixel-edge coordinates (centres at integers, edges at -0.5) scale about the crop origin.
        e = bx + np.array([0.5, 0.5, 0.5, 0.5])
        e[:, 0::2] = (e[:, 0::2] - x0[i]) * zoom[i]
        e[:, 1::2] = (e[:, 1::2] - y0[i]) * zoom[i]
        full = np.clip(e[:, 2] - e[:, 0], 0, None) * np.clip(e[:, 3] - e[:, 1], 0, None)
        e[:, 0::2] = np.clip(e[:, 0::2], 0.0, w)
        e[:, 1::2] = np.clip(e[:, 1::2], 0.0, h)
        kept = np.clip(e[:, 2] - e[:, 0], 0, None) * np.clip(e[:, 3] - e[:, 1], 0, None)
        alive = kept > 1.0
        dif |= kept < p.min_kept_area * np.maximum(full, 1e-9)
        if flip[i]:
            e[:, [0, 2]] = w - e[:, [2, 0]]
        nb = np.clip(e - 0.5, 0.0, np.array([w - 1, h - 1, w - 1, h - 1]))
        out_boxes.append(nb[alive].astype(np.float32))
        out_diff.append(dif[alive])

    # Colour: brightness, contrast about the mean, saturation about the grey, tint, noise.
    def draw(rng_range, shape):
        return torch.from_numpy(rng.uniform(*rng_range, shape).astype(np.float32))

    x = x * draw(p.brightness, (b, 1, 1, 1))
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    x = (x - mean) * draw(p.contrast, (b, 1, 1, 1)) + mean
    grey = x.mean(dim=1, keepdim=True)
    x = (x - grey) * draw(p.saturation, (b, 1, 1, 1)) + grey
    x = x * draw(p.channel_gain, (b, 3, 1, 1))
    sigma = torch.from_numpy(rng.uniform(0.0, p.noise_sigma_max, (b, 1, 1, 1)).astype(np.float32))
    gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
    noise = torch.randn((b, 3, h, w), generator=gen)
    x = (x + noise * sigma).clamp(0.0, 255.0)
    return x.permute(0, 2, 3, 1), None if dep is None else dep[:, 0], out_boxes, out_diff
