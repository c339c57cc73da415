"""Training the doorway detector on the CPU: resumable, one checkpoint per epoch.

The train split is held in memory as uint8 frames. Each step augments a batch
(:mod:`~training.detector.augment`), builds TTFNet targets
(:mod:`~training.detector.targets`) and takes an AdamW step under a cosine learning
rate with linear warm-up; an exponential moving average of the weights is what gets evaluated
and shipped. After every epoch the EMA weights are scored (AP@0.5) on the validation split and
the run folder receives ``last.pt`` (everything needed to resume) and ``best.pt``.
"""

from __future__ import annotations

import copy
import json
import logging
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from services.perception.detector.calibration import IDENTITY, fit_platt
from services.perception.detector.model import (
    OUTPUT_STRIDE,
    DecodeParams,
    Detector,
    DoorwayNet,
    ModelParams,
    model_params_from_dict,
    model_params_to_dict,
    normalise,
)
from shared.params import param
from training.detector.augment import AugmentParams, augment
from training.detector.dataset import FrameSet, load_split
from training.detector.evaluate import tally_frames
from training.detector.metrics import IGNORED, TP
from training.detector.targets import TargetParams, build_targets, focal_loss, giou_loss

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainParams:
    """Optimisation schedule of ``doorway detector train``."""

    epochs: int = param(14, "passes over the train split")
    batch_size: int = param(32, "frames per step")
    lr: float = param(4e-3, "peak AdamW learning rate")
    weight_decay: float = param(1e-4, "AdamW weight decay")
    warmup_steps: int = param(200, "linear learning-rate warm-up steps")
    ema_decay: float = param(0.998, "decay of the weights' exponential moving average")
    threads: int = param(2, "torch threads (this machine's cores)")
    val_frames: int = param(600, "validation frames scored after each epoch (evenly spaced)")
    seed: int = param(0, "seed of shuffling and augmentation")
    family_repeats: tuple[tuple[str, int], ...] = param(
        (),
        "(family, n) pairs: each frame of that family is drawn n times per epoch (the family "
        "with the most distant and oblique doorways trails the others)",
    )
    time_budget_min: float = param(
        42.0,
        "wall time of the optimisation (the issue bounds the whole run at 60 min): the "
        "learning rate anneals over whichever runs out first, the epochs or this time, so a "
        "busy machine gets a shorter but complete schedule",
    )


class Ema:
    """Exponential moving average of a module's parameters and buffers."""

    def __init__(self, net: nn.Module, decay: float):
        self.net = copy.deepcopy(net).eval()
        self.decay = decay
        for p in self.net.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, net: nn.Module, step: int) -> None:
        # Early on the average would remember the random init: warm the decay up.
        d = min(self.decay, (1 + step) / (10 + step))
        for e, p in zip(self.net.state_dict().values(), net.state_dict().values(), strict=True):
            if e.dtype.is_floating_point:
                e.mul_(d).add_(p.detach(), alpha=1 - d)
            else:
                e.copy_(p)


def progress(step: int, total: int, elapsed_s: float, params: TrainParams) -> float:
    """How far the schedule has run, 0..1: by steps of ``total`` or by the time budget,
    whichever is further."""
    return max(step / max(total, 1), elapsed_s / (60.0 * params.time_budget_min))


def lr_at(step: int, done: float, params: TrainParams) -> float:
    """Learning rate at ``step``, ``done`` (:func:`progress`) into the schedule: linear warm-up
    over the first steps, then a cosine from the peak to zero over the rest of the schedule."""
    if step < params.warmup_steps:
        return params.lr * (step + 1) / params.warmup_steps
    return params.lr * 0.5 * (1.0 + math.cos(math.pi * min(done, 1.0)))


def save_weights(
    net: nn.Module, path: Path, extra: dict, calibration: tuple[float, float] = IDENTITY
) -> None:
    """The shipped weights file: model parameters, state dict (float32, contiguous), score
    calibration and provenance."""
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.contiguous() for k, v in net.state_dict().items()}
    # Plain Python numbers only: torch.load(weights_only=True) refuses numpy scalars.
    extra = json.loads(json.dumps(extra, default=lambda o: o.item() if hasattr(o, "item") else str(o)))
    torch.save(
        {
            "model_params": model_params_to_dict(net.params),
            "state_dict": state,
            "score_calibration": list(calibration),
            "info": extra,
        },
        path,
    )


def calibrate(detector: Detector, fs: FrameSet) -> tuple[float, float]:
    """Platt scaling of ``detector``'s raw scores (:mod:`.calibration`) fitted on every frame
    of ``fs``: its detections matched at IoU 0.5, matches on difficult doorways left out."""
    # A shallow copy without calibration: ``Detector(detector.net)`` would fold the input
    # normalisation into the already folded inference net a second time.
    raw = copy.copy(detector)
    raw.calibration = IDENTITY
    tally = tally_frames(raw, fs)[0]
    scores = np.concatenate(tally.scores)
    outcome = np.concatenate(tally.outcomes)
    keep = outcome != IGNORED
    tp = outcome[keep] == TP
    if tp.all() or not tp.any():
        log.warning("calibration skipped: the val detections are all of one kind")
        return IDENTITY
    ab = fit_platt(scores[keep], tp)
    if ab[0] <= 0.0:
        log.warning("calibration skipped: fitted slope %.3f is not positive", ab[0])
        return IDENTITY
    return ab


def warm_start(net: DoorwayNet, path: Path) -> None:
    """Load the weights file ``path`` into ``net`` where the shapes agree; output layers of a
    net with fewer size bins are copied into every bin (each bin starts as the old detector).
    Raises ValueError for any other mismatch (a different backbone or input)."""
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    src = ckpt["state_dict"]
    own = net.state_dict()
    heads = ("head_heat.1.weight", "head_heat.1.bias", "head_box.1.weight", "head_box.1.bias")
    for key, want in own.items():
        if key not in src:
            raise ValueError(f"warm start from {path}: no tensor {key}")
        have = src[key]
        if have.shape == want.shape:
            own[key] = have
        elif key in heads and want.shape[0] % have.shape[0] == 0 and have.shape[1:] == want.shape[1:]:
            own[key] = have.repeat(want.shape[0] // have.shape[0], *([1] * (have.dim() - 1)))
        else:
            raise ValueError(
                f"warm start from {path}: {key} is {tuple(have.shape)}, needs {tuple(want.shape)}"
            )
    net.load_state_dict(own)
    log.info("warm start from %s", path)


def epoch_index(fs: FrameSet, family_repeats: tuple[tuple[str, int], ...]) -> np.ndarray:
    """The frames one epoch draws, ``(N,)`` int64 indices into ``fs``: every frame once, those
    of a family in ``family_repeats`` that many times."""
    repeats = dict(family_repeats)
    bad = {f: n for f, n in repeats.items() if int(n) != n or n < 1}
    if bad:
        raise ValueError(f"family_repeats must be whole numbers >= 1, got {bad}")
    layouts = fs.meta["layouts"]
    per_layout = [np.full(m["frames"], int(repeats.get(m["family"], 1))) for m in layouts]
    counts = np.concatenate(per_layout) if per_layout else np.zeros(0, np.int64)
    if counts.shape[0] != len(fs):
        raise ValueError(f"the split's layouts list {counts.shape[0]} frames, it holds {len(fs)}")
    return np.repeat(np.arange(len(fs)), counts)


def split_frames(data_root: Path, split: str) -> int:
    """Frames stored in one split (read from the files' headers, not their images)."""
    n = 0
    for f in sorted((Path(data_root) / split).glob("*.npz")):
        with np.load(f) as z:
            n += len(z["poses"])
    return n


def finalize(run_dir: Path, data_root: Path, weights_out: Path | None) -> dict:
    """Calibrate the run's best weights on the whole val split and write the shipped file.

    Returns the run's summary: provenance, history and the val numbers after calibration.
    """
    run_dir = Path(run_dir)
    best = torch.load(run_dir / "best.pt", map_location="cpu", weights_only=True)
    last = torch.load(run_dir / "last.pt", map_location="cpu", weights_only=False)
    net = DoorwayNet(model_params_from_dict(best["model_params"]))
    net.load_state_dict(best["state_dict"])
    net.eval()
    val_fs = load_split(data_root, "val")
    det = Detector(net)
    ab = calibrate(det, val_fs)
    tally = tally_frames(Detector(net, calibration=ab), val_fs)[0]
    at = tally.at(det.thresholds.confidence)
    history = last["history"]
    info = {
        **best["info"],
        "train_frames": int(last.get("train_frames") or split_frames(data_root, "train")),
        "epochs_run": len(history),
        "train_minutes": history[-1]["elapsed_s"] / 60 if history else 0.0,
        "init": last.get("init"),
        "score_calibration": list(ab),
        "val_frames": len(val_fs),
        "val_ap50_full": tally.ap(),
        "val_precision": at["precision"],
        "val_recall": at["recall"],
        "train_params": last.get("train_params", {}),
        "history": history,
    }
    if weights_out is not None:
        save_weights(net, Path(weights_out), info, ab)
    (run_dir / "summary.json").write_text(json.dumps(info, indent=1))
    return {k: v for k, v in info.items() if k not in ("history", "train_params")}


def train(
    data_root: Path,
    run_dir: Path,
    params: TrainParams | None = None,
    resume: bool = False,
    weights_out: Path | None = None,
    model_params: ModelParams | None = None,
    augment_params: AugmentParams | None = None,
    target_params: TargetParams | None = None,
    init: Path | None = None,
) -> dict:
    """Train on ``data_root``'s train split, validate on its val split, checkpoint into
    ``run_dir``; write the best EMA weights to ``weights_out``. Returns a summary dict.

    ``init`` starts from the weights of an earlier run (:func:`warm_start`) instead of from
    random weights."""
    from tqdm import tqdm

    params = TrainParams() if params is None else params
    tparams = TargetParams() if target_params is None else target_params
    torch.set_num_threads(params.threads)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    t_start = time.time()
    train_fs = load_split(data_root, "train")
    val_fs = load_split(data_root, "val")
    boxes, diff = train_fs.frame_labels()
    val_index = (
        np.linspace(0, len(val_fs) - 1, min(params.val_frames, len(val_fs))).round().astype(int)
    )
    log.info(
        "train %d frames (%d boxes), val %d of %d frames",
        len(train_fs),
        train_fs.n_labelled,
        len(val_index),
        len(val_fs),
    )
    epoch_frames = epoch_index(train_fs, params.family_repeats)
    steps_per_epoch = len(epoch_frames) // params.batch_size
    total = steps_per_epoch * params.epochs

    # Channels-last makes the depthwise convolutions' backward pass several times faster on CPU.
    net = DoorwayNet(model_params)
    if init is not None and not resume:
        warm_start(net, Path(init))
    net = net.to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(net.parameters(), lr=params.lr, weight_decay=params.weight_decay)
    ema = Ema(net, params.ema_decay)
    history: list[dict] = []
    epoch0, step, best_ap, elapsed_before = 0, 0, -1.0, 0.0
    last = run_dir / "last.pt"
    if resume:
        if not last.exists():
            raise FileNotFoundError(f"--resume: no checkpoint {last}")
        ck = torch.load(last, map_location="cpu", weights_only=False)
        net.load_state_dict(ck["net"])
        ema.net.load_state_dict(ck["ema"])
        opt.load_state_dict(ck["opt"])
        epoch0, step, best_ap = ck["epoch"], ck["step"], ck["best_ap"]
        history, elapsed_before = ck["history"], ck["elapsed_s"]
        log.info("resumed after epoch %d (step %d, best AP %.3f)", epoch0, step, best_ap)
    for epoch in range(epoch0, params.epochs):
        # One stream per epoch, so a resumed run draws what an uninterrupted one would have.
        rng = np.random.default_rng(np.random.SeedSequence([params.seed, epoch]))
        net.train()
        perm = epoch_frames[rng.permutation(len(epoch_frames))]
        sums = np.zeros(2)
        bar = tqdm(range(steps_per_epoch), desc=f"epoch {epoch + 1}/{params.epochs}", unit="step")
        n_steps = 0
        for k in bar:
            elapsed = elapsed_before + time.time() - t_start
            done = progress(step, total, elapsed, params)
            if done >= 1.0:
                break
            idx = np.sort(perm[k * params.batch_size : (k + 1) * params.batch_size])
            rgb, dep, bx, df = augment(
                torch.from_numpy(train_fs.rgb[idx]),
                train_fs.depth_m(idx) if net.params.depth_input else None,
                [boxes[i] for i in idx],
                [diff[i] for i in idx],
                rng,
                augment_params,
            )
            x = normalise(rgb, dep, net.params.depth_input).contiguous(
                memory_format=torch.channels_last
            )
            grid = (x.shape[2] // OUTPUT_STRIDE, x.shape[3] // OUTPUT_STRIDE)
            t = build_targets(bx, df, grid, net.params.size_bins_px, tparams)
            for g in opt.param_groups:
                g["lr"] = lr_at(step, done, params)
            heat, ltrb = net(x)
            n_boxes = int(sum(int((~d).sum()) for d in df))
            l_heat = focal_loss(heat, t.heat, t.heat_weight, tparams)
            l_box = giou_loss(ltrb, t, n_boxes)
            loss = l_heat + tparams.box_weight * l_box
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
            opt.step()
            ema.update(net, step)
            step += 1
            sums += (l_heat.item(), l_box.item())
            n_steps += 1
            bar.set_postfix(
                heat=f"{sums[0] / n_steps:.3f}",
                giou=f"{sums[1] / n_steps:.3f}",
                lr=f"{opt.param_groups[0]['lr']:.1e}",
            )
        det = Detector(ema.net, decode_params=DecodeParams())
        tally = tally_frames(det, val_fs, index=val_index)[0]
        ap = tally.ap()
        at = tally.at(det.thresholds.confidence)
        elapsed = elapsed_before + time.time() - t_start
        history.append(
            {
                "epoch": epoch + 1,
                "steps": n_steps,
                "heat_loss": sums[0] / max(n_steps, 1),
                "giou_loss": sums[1] / max(n_steps, 1),
                "val_ap50": ap,
                "val_precision": at["precision"],
                "val_recall": at["recall"],
                "elapsed_s": elapsed,
            }
        )
        log.info("epoch %d: %s", epoch + 1, json.dumps(history[-1]))
        print(
            f"epoch {epoch + 1}: val AP@0.5 {ap:.3f}  P {at['precision']:.3f} R {at['recall']:.3f} "
            f"at {at['threshold']}  ({elapsed / 60:.1f} min)",
            flush=True,
        )
        if ap > best_ap:
            best_ap = ap
            save_weights(ema.net, run_dir / "best.pt", {"epoch": epoch + 1, "val_ap50": ap})
        torch.save(
            {
                "net": net.state_dict(),
                "ema": ema.net.state_dict(),
                "opt": opt.state_dict(),
                "epoch": epoch + 1,
                "step": step,
                "best_ap": best_ap,
                "history": history,
                "elapsed_s": elapsed,
                "train_params": asdict(params),
                "train_frames": len(train_fs),
                "epoch_frames": len(epoch_frames),
                "init": None if init is None else str(init),
            },
            last.with_suffix(".tmp"),
        )
        last.with_suffix(".tmp").replace(last)
        if progress(step, total, elapsed, params) >= 1.0:
            if epoch + 1 < params.epochs:
                log.warning("time budget spent after %d steps (%.1f min)", step, elapsed / 60)
            break
    return finalize(run_dir, data_root, weights_out)
