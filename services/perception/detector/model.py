"""The doorway detector: a small anchor-free (TTFNet/CenterNet-style) network in plain PyTorch.

The network maps a 320x240 RGB-D frame to maps at stride ``OUTPUT_STRIDE``: centre heatmaps
(one class, ``doorway``; logits) and, at every cell, the distances from the cell centre to the
four sides of the box centred there (left, top, right, bottom, in input pixels). A detection is
a heatmap peak (a cell that is the maximum of its 3x3 neighbourhood) whose score passes the
threshold, with the box its cell regresses; non-maximum suppression then removes duplicates.

There is one heatmap and one box map per *size bin* (box width ranges split at
``ModelParams.size_bins_px``). Seen through one doorway, the next doorway down the corridor is
nested in the first and shares its centre; a single centre map can hold only one of them there,
and its box regression learns a blend of the two. Doorways of different widths live in
different bins, so each keeps its own peak and box.

Input: RGB plus inverse depth as a fourth channel. In these flat-shaded renders an open doorway
into a room of similar colour, or a door-like wardrobe or picture, differs little in colour but
clearly in depth (a doorway is a near frame around a far region). Measured, the gain is small
(MODEL_CARD.md gives the numbers with and without depth), and the channel costs no measurable
time. Training drops the depth channel now and then (as if the sensor returned nothing), so
``detect(rgb)`` without depth works too; the geometry gate checks depth afterwards either way.
"""

from __future__ import annotations

import copy
import logging
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from services.perception.detector.calibration import IDENTITY
from services.perception.detector.nms import nms
from services.perception.pipeline import DetectorThresholds
from shared.params import param

log = logging.getLogger(__name__)

OUTPUT_STRIDE = 8
WEIGHTS_PATH = Path(__file__).resolve().parent / "weights" / "doorway_det.pt"

# ImageNet-like normalisation keeps the first layer's inputs centred; the exact values matter
# little for a network trained from scratch, but they must be the same in training and use.
_MEAN = (0.45, 0.45, 0.45)
_STD = (0.25, 0.25, 0.25)
# Depths below this read as this in the inverse-depth channel (the gate's own near limit).
_INV_DEPTH_NEAR_M = 0.35


@dataclass(frozen=True)
class ModelParams:
    """Shape of the network; stored with the weights so a checkpoint rebuilds its own net."""

    width_px: int = param(320, "input image width", source="sim_bridge CameraParams.width_px")
    height_px: int = param(240, "input image height", source="sim_bridge CameraParams.height_px")
    channels: tuple[int, ...] = param(
        (24, 48, 96, 128),
        "channels of the stride 4, 8, 16 and 32 stages",
        source="doorway-explorer",
    )
    blocks: tuple[int, ...] = param(
        (1, 2, 2, 2),
        "depthwise-separable blocks after the entry of the stride 4, 8, 16, 32 stages",
        source="doorway-explorer",
    )
    depth_input: bool = param(
        True, "inverse depth is a fourth input channel", source="doorway-explorer"
    )
    neck_channels: int = param(
        64, "channels of the feature pyramid and the heads", source="doorway-explorer"
    )
    box_scale_px: float = param(
        64.0,
        "box side distances are predicted as this times exp(output)",
        source="doorway-explorer",
    )
    size_bins_px: tuple[float, ...] = param(
        (60.0, 140.0),
        "box widths separating the size bins, each with its own heatmap and box map",
        source="doorway-explorer",
    )
    max_detections: int = param(
        50, "most heatmap peaks decoded per image", source="CenterNet (K=100)"
    )

    @property
    def n_bins(self) -> int:
        return len(self.size_bins_px) + 1


@dataclass(frozen=True)
class DecodeParams:
    """How network outputs become boxes."""

    min_score: float = param(
        0.01,
        "lowest peak score decoded before the confidence threshold (evaluation keeps "
        "these to trace the precision-recall curve)",
        source="doorway-explorer",
    )


def _conv_bn(
    cin: int,
    cout: int,
    k: int = 3,
    stride: int = 1,
    groups: int = 1,
    act: bool = True,
    padding: int | None = None,
) -> nn.Sequential:
    layers: list[nn.Module] = [
        nn.Conv2d(
            cin, cout, k, stride, k // 2 if padding is None else padding, groups=groups, bias=False
        ),
        nn.BatchNorm2d(cout),
    ]
    if act:
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class SepBlock(nn.Module):
    """Depthwise 3x3 (strided or not) then pointwise 1x1; residual when shapes agree."""

    def __init__(self, cin: int, cout: int, stride: int = 1, k: int = 3):
        super().__init__()
        self.dw = _conv_bn(cin, cin, k, stride, groups=cin)
        self.pw = _conv_bn(cin, cout, 1, act=False)
        self.residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.pw(self.dw(x))
        return F.relu(y + x if self.residual else y, inplace=True)


class DoorwayNet(nn.Module):
    """Backbone to stride 32, a top-down pyramid back to stride 8, heatmap and box heads.

    The stem is a 4x4 stride-4 convolution (a patchify stem): on the CPU the full-resolution
    activations of a conventional stem cost more time, in training above all, than their
    accuracy is worth here. ``forward(x (B, C, H, W) float from :func:`normalise`)`` returns
    ``(heat (B, K, H/8, W/8) logits, ltrb (B, K, 4, H/8, W/8) pixels > 0)`` for K size bins.
    """

    def __init__(self, params: ModelParams | None = None):
        super().__init__()
        p = ModelParams() if params is None else params
        if len(p.channels) != 4 or len(p.blocks) != 4:
            raise ValueError(f"ModelParams needs 4 channel and 4 block counts, got {p}")
        self.params = p
        c = p.channels
        self.stem = _conv_bn(4 if p.depth_input else 3, c[0], 4, 4, padding=0)
        stages = [nn.Sequential(*[SepBlock(c[0], c[0]) for _ in range(p.blocks[0])])]
        for i in range(3):
            layers: list[nn.Module] = [SepBlock(c[i], c[i + 1], stride=2)]
            layers += [SepBlock(c[i + 1], c[i + 1], k=5) for _ in range(p.blocks[i + 1])]
            stages.append(nn.Sequential(*layers))
        self.stages = nn.ModuleList(stages)
        n = p.neck_channels
        self.lateral = nn.ModuleList([_conv_bn(c[k], n, 1) for k in (1, 2, 3)])
        self.smooth = nn.ModuleList([SepBlock(n, n, k=5), SepBlock(n, n, k=5)])
        k = p.n_bins
        self.head_heat = nn.Sequential(SepBlock(n, n), nn.Conv2d(n, k, 1))
        self.head_box = nn.Sequential(SepBlock(n, n), nn.Conv2d(n, 4 * k, 1))
        # Focal-loss practice: start every cell at a low prior so early training is stable.
        nn.init.constant_(self.head_heat[-1].bias, -4.6)
        nn.init.zeros_(self.head_box[-1].bias)
        nn.init.normal_(self.head_box[-1].weight, std=0.01)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.stem(x)
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        s8, s16, s32 = feats[1], feats[2], feats[3]
        y = self.lateral[2](s32)
        y = F.interpolate(y, size=s16.shape[-2:], mode="nearest") + self.lateral[1](s16)
        y = self.smooth[0](y)
        y = F.interpolate(y, size=s8.shape[-2:], mode="nearest") + self.lateral[0](s8)
        y = self.smooth[1](y)
        heat = self.head_heat(y)
        box = self.head_box(y)
        b, _, h, w = box.shape
        ltrb = self.params.box_scale_px * torch.exp(box.clamp(max=4.0))
        return heat, ltrb.view(b, self.params.n_bins, 4, h, w)


def normalise(
    rgb: torch.Tensor, depth_m: torch.Tensor | None = None, depth_input: bool = True
) -> torch.Tensor:
    """Network input from a batch of frames.

    ``rgb`` (B, H, W, 3) uint8 (or float 0..255); ``depth_m`` (B, H, W) float metres, 0 where
    invalid, or None for no depth. Returns (B, 4, H, W) float32 (3 channels without
    ``depth_input``): normalised colour, then inverse depth (:func:`inverse_depth`), 0 where
    depth is invalid or missing.
    """
    x = rgb.permute(0, 3, 1, 2).float().div_(255.0)
    mean = torch.tensor(_MEAN, dtype=x.dtype).view(1, 3, 1, 1)
    std = torch.tensor(_STD, dtype=x.dtype).view(1, 3, 1, 1)
    x = (x - mean) / std
    if not depth_input:
        return x
    if depth_m is None:
        inv = torch.zeros((x.shape[0], 1, *x.shape[2:]), dtype=x.dtype)
    else:
        inv = inverse_depth(depth_m.float())[:, None]
    return torch.cat([x, inv], dim=1)


def inverse_depth(depth_m: torch.Tensor) -> torch.Tensor:
    """``_INV_DEPTH_NEAR_M / depth`` in (0, 1] for depth >= the near clamp, 0 where depth <= 0.

    Inverse depth resolves near structure (jambs, leaves) finely and maps everything far, and
    invalid pixels, smoothly towards 0.
    """
    d = depth_m.clamp(min=_INV_DEPTH_NEAR_M)
    return torch.where(depth_m > 0, _INV_DEPTH_NEAR_M / d, torch.zeros_like(d))


def cell_centres_px(
    rows: int, cols: int, stride: int = OUTPUT_STRIDE
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixel coordinates ``(ys (rows, 1), xs (1, cols))`` of the output cells' centres (OpenCV
    convention, pixel centres at integers)."""
    ys = (torch.arange(rows, dtype=torch.float32) * stride + 0.5 * (stride - 1)).view(rows, 1)
    xs = (torch.arange(cols, dtype=torch.float32) * stride + 0.5 * (stride - 1)).view(1, cols)
    return ys, xs


def decode(
    heat_logits: torch.Tensor,
    ltrb: torch.Tensor,
    max_detections: int,
    min_score: float,
    width_px: int,
    height_px: int,
    calibration: tuple[float, float] = IDENTITY,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Heatmap peaks to boxes, per image, before non-maximum suppression.

    ``heat_logits`` (B, K, h, w), ``ltrb`` (B, K, 4, h, w) pixels; scores are
    ``sigmoid(a logit + b)`` for ``calibration = (a, b)`` (:mod:`.calibration`). Returns per
    image ``(boxes (N, 4) float32 xyxy pixels clipped to the image, scores (N,) float32)``,
    highest score first.
    """
    a, b_ = calibration
    score = torch.sigmoid(a * heat_logits + b_)
    peak = F.max_pool2d(score, 3, 1, 1) == score
    score = torch.where(peak, score, torch.zeros_like(score))
    b, nb, h, w = score.shape
    ys, xs = cell_centres_px(h, w)
    k = min(max_detections, nb * h * w)
    top_s, top_i = score.reshape(b, -1).topk(k, dim=1)
    out = []
    for i in range(b):
        keep = top_s[i] >= min_score
        idx = top_i[i][keep]
        bin_, cell = idx // (h * w), idx % (h * w)
        r, c = cell // w, cell % w
        d = ltrb[i][bin_, :, r, c].T
        cx, cy = xs[0, c], ys[r, 0]
        boxes = torch.stack([cx - d[0], cy - d[1], cx + d[2], cy + d[3]], dim=1)
        boxes[:, 0::2] = boxes[:, 0::2].clamp(0.0, width_px - 1.0)
        boxes[:, 1::2] = boxes[:, 1::2].clamp(0.0, height_px - 1.0)
        out.append((boxes.numpy().astype(np.float32), top_s[i][keep].numpy().astype(np.float32)))
    return out


class Detector:
    """The shipped detector: ``detect(rgb)`` -> boxes and scores after threshold and NMS.

    Single-threaded use is the design point (one CPU thread per service); the caller decides
    the torch thread count. The detector runs its own inference copy of ``net``
    (:func:`inference_net`), fed by :func:`raw_input`, as a frozen TorchScript trace per input
    shape (the same outputs; on one CPU thread the eager module's per-layer Python overhead
    is a fifth of the network's time).
    """

    def __init__(
        self,
        net: DoorwayNet,
        thresholds: DetectorThresholds | None = None,
        decode_params: DecodeParams | None = None,
        calibration: tuple[float, float] = IDENTITY,
    ):
        self.net = inference_net(net)
        self._traced: dict[tuple[int, ...], torch.jit.ScriptModule] = {}
        self.calibration = (float(calibration[0]), float(calibration[1]))
        self.params = net.params
        self.thresholds = DetectorThresholds() if thresholds is None else thresholds
        self.decode_params = DecodeParams() if decode_params is None else decode_params

    @classmethod
    def load(
        cls, path: str | Path | None = None, thresholds: DetectorThresholds | None = None
    ) -> Detector:
        """The detector saved at ``path`` (default: the weights shipped in the package)."""
        path = WEIGHTS_PATH if path is None else Path(path)
        if not path.exists():
            raise FileNotFoundError(
                f"no detector weights at {path}: train them with `doorway detector train`"
            )
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
        net = DoorwayNet(model_params_from_dict(ckpt["model_params"]))
        net.load_state_dict(ckpt["state_dict"])
        calibration = tuple(ckpt.get("score_calibration", IDENTITY))
        return cls(net, thresholds, calibration=calibration)

    def raw(
        self, rgb: np.ndarray, depth_m: np.ndarray | None = None, min_score: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Boxes and scores after NMS but before the confidence threshold (scores >=
        ``min_score``, default :attr:`DecodeParams.min_score`); arguments and shapes as
        :meth:`detect`."""
        rgb, depth_m = self._check(rgb, depth_m)
        min_score = self.decode_params.min_score if min_score is None else float(min_score)
        boxes, scores = self.forward_batch(
            rgb[None], None if depth_m is None else depth_m[None], min_score
        )[0]
        keep = nms(boxes, scores, self.thresholds.nms_iou)
        return boxes[keep], scores[keep]

    def forward_batch(
        self, rgb: np.ndarray, depth_m: np.ndarray | None, min_score: float
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """Decoded boxes and scores (before NMS) of a batch: ``rgb`` (B, H, W, 3) uint8,
        ``depth_m`` (B, H, W) float metres or None; per image as :func:`decode` returns."""
        x = raw_input(rgb, depth_m, self.params.depth_input)
        with torch.inference_mode():
            heat, ltrb = self._forward(x)
            return decode(
                heat,
                ltrb,
                self.params.max_detections,
                min_score,
                self.params.width_px,
                self.params.height_px,
                self.calibration,
            )

    def _forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``self.net(x)`` through the frozen trace for ``x``'s shape (traced at first use:
        the head's reshapes bake the shape into a trace)."""
        key = tuple(x.shape)
        traced = self._traced.get(key)
        if traced is None:
            # torch 2.13 deprecates TorchScript for torch.compile, which needs a C++ toolchain
            # at run time; the pinned torch still traces and freezes.
            with torch.no_grad(), warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                traced = torch.jit.freeze(torch.jit.trace(self.net, x, check_trace=False).eval())
            self._traced[key] = traced
        return traced(x)

    def warm_up(self, runs: int = 3) -> None:
        """Trace and run the network on a blank frame ``runs`` times: the first call of a shape
        traces and freezes it, and TorchScript's profiling executor optimises the graph over
        the next calls, each far slower than a steady-state frame. A service warms up before
        it declares itself alive, so no episode's first camera frame pays for this (in lockstep
        that once cost a degraded tick, and identical episodes differed)."""
        rgb = np.zeros((self.params.height_px, self.params.width_px, 3), np.uint8)
        depth = np.zeros(rgb.shape[:2], np.float32) if self.params.depth_input else None
        for _ in range(runs):
            self.raw(rgb, depth)

    def detect(
        self, rgb: np.ndarray, depth_m: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Doorways in one frame.

        ``rgb`` (H, W, 3) uint8 and, best, ``depth_m`` (H, W) float metres along the optical
        axis (0 where invalid) at the network's input size; without depth the detector runs on
        colour alone, less accurately. Returns ``boxes`` (N, 4) float32 ``[x0, y0, x1, y1]``
        pixels and ``scores`` (N,) float32 in [0, 1], scores at least the confidence threshold
        (Table 1), after NMS at its IoU, highest score first.
        """
        return self.raw(rgb, depth_m, min_score=self.thresholds.confidence)

    def _check(
        self, rgb: np.ndarray, depth_m: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        rgb = np.asarray(rgb)
        want = (self.params.height_px, self.params.width_px, 3)
        if rgb.shape != want or rgb.dtype != np.uint8:
            raise ValueError(f"rgb must be {want} uint8, got {rgb.shape} {rgb.dtype}")
        if depth_m is not None:
            depth_m = np.asarray(depth_m, dtype=np.float32)
            if depth_m.shape != want[:2]:
                raise ValueError(f"depth_m must be {want[:2]}, got {depth_m.shape}")
            if not np.isfinite(depth_m).all():
                raise ValueError("depth_m must be finite (0 marks invalid pixels)")
            depth_m = np.ascontiguousarray(depth_m)
        return np.ascontiguousarray(rgb), depth_m


def raw_input(rgb: np.ndarray, depth_m: np.ndarray | None, depth_input: bool) -> torch.Tensor:
    """Input of an :func:`inference_net`: colour 0..255 and inverse depth, unnormalised,
    ``(B, C, H, W)`` float32 in channels-last memory.

    ``rgb`` (B, H, W, 3) uint8; ``depth_m`` (B, H, W) float metres (0 invalid) or None.
    """
    b, h, w, _ = rgb.shape
    if not depth_input:
        return torch.from_numpy(rgb.astype(np.float32)).permute(0, 3, 1, 2)
    # OpenCV widens to four channels, numpy converts the contiguous block: a third of the time
    # of numpy's strided uint8-to-float copy into a four-channel buffer.
    rgba = cv2.cvtColor(np.ascontiguousarray(rgb).reshape(b * h, w, 3), cv2.COLOR_RGB2RGBA)
    buf = rgba.astype(np.float32).reshape(b, h, w, 4)
    if depth_m is None:
        buf[..., 3] = 0.0
    else:
        d = np.asarray(depth_m, np.float32)
        inv = np.divide(_INV_DEPTH_NEAR_M, np.maximum(d, _INV_DEPTH_NEAR_M), dtype=np.float32)
        inv[d <= 0.0] = 0.0
        buf[..., 3] = inv
    return torch.from_numpy(buf).permute(0, 3, 1, 2)


def inference_net(net: DoorwayNet) -> DoorwayNet:
    """An evaluation copy of ``net`` that takes :func:`raw_input`: batch norms folded into the
    convolutions, the colour normalisation of :func:`normalise` folded into the stem (exact,
    the stem has no padding), channels-last memory (faster depthwise convolutions on CPU)."""
    out = fuse_batchnorm(copy.deepcopy(net).eval())
    stem = out.stem[0]
    with torch.no_grad():
        mean = torch.tensor(_MEAN).view(1, 3, 1, 1)
        std = torch.tensor(_STD).view(1, 3, 1, 1)
        w = stem.weight[:, :3]
        stem.bias -= (w * (mean / std)).sum(dim=(1, 2, 3))
        stem.weight[:, :3] = w / (255.0 * std)
    return out.to(memory_format=torch.channels_last)


def fuse_batchnorm(net: nn.Module) -> nn.Module:
    """Fold every eval-mode BatchNorm into the convolution before it, in place (inference only:
    the same outputs at a third less time on the CPU)."""
    for child in net.children():
        if (
            isinstance(child, nn.Sequential)
            and len(child) >= 2
            and isinstance(child[0], nn.Conv2d)
            and isinstance(child[1], nn.BatchNorm2d)
        ):
            conv, bn = child[0], child[1]
            scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
            fused = nn.Conv2d(
                conv.in_channels,
                conv.out_channels,
                conv.kernel_size,
                conv.stride,
                conv.padding,
                groups=conv.groups,
                bias=True,
            )
            with torch.no_grad():
                fused.weight.copy_(conv.weight * scale.view(-1, 1, 1, 1))
                bias = conv.bias if conv.bias is not None else torch.zeros_like(bn.running_mean)
                fused.bias.copy_((bias - bn.running_mean) * scale + bn.bias)
            child[0], child[1] = fused, nn.Identity()
        else:
            fuse_batchnorm(child)
    return net


def model_params_from_dict(d: dict) -> ModelParams:
    """ModelParams from its ``asdict`` form (tuples come back from lists)."""
    # Checkpoints from before depth input and size bins: colour only, one bin.
    d = {"depth_input": False, "size_bins_px": (), **d}
    return ModelParams(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def model_params_to_dict(p: ModelParams) -> dict:
    return asdict(p)


def count_macs(net: DoorwayNet) -> int:
    """Multiply-accumulates of one forward pass at the network's input size (conv layers)."""
    total = 0

    def hook(mod: nn.Conv2d, _inp, out):
        nonlocal total
        k = mod.kernel_size[0] * mod.kernel_size[1] * (mod.in_channels // mod.groups)
        total += int(out.numel() * k)

    hooks = [m.register_forward_hook(hook) for m in net.modules() if isinstance(m, nn.Conv2d)]
    try:
        with torch.inference_mode():
            c = 4 if net.params.depth_input else 3
            net.eval()(torch.zeros(1, c, net.params.height_px, net.params.width_px))
    finally:
        for h in hooks:
            h.remove()
    return total
