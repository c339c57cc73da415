"""``doorway detector ...``: render the data, train the detector, evaluate it.

``register(subparsers)`` adds the ``detector`` command with ``make-data``, ``train`` and
``eval``; each leaf sets ``func(args) -> int`` (the exit status).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

log = logging.getLogger(__name__)


def _seed_range(text: str) -> range:
    """``"A-B"`` (inclusive) or ``"A"`` as a range of seeds."""
    try:
        lo, _, hi = text.partition("-")
        a, b = int(lo), int(hi) if hi else int(lo)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"seeds must be A-B or A, got {text!r}") from e
    if a < 0 or b < a:
        raise argparse.ArgumentTypeError(f"seeds must satisfy 0 <= A <= B, got {text!r}")
    return range(a, b + 1)


def _make_data(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from training.detector.dataset import DATA_DIR, SPLITS, DataParams, make_data

    splits = tuple(args.splits.split(",")) if args.splits else SPLITS
    bad = [s for s in splits if s not in SPLITS]
    if bad:
        print(f"unknown split(s) {bad}; splits are {SPLITS}", file=sys.stderr)
        return 2
    families = tuple(args.families.split(",")) if args.families else None
    out = make_data(
        Path(args.out) if args.out else DATA_DIR,
        DataParams(),
        families,
        splits,
        progress=lambda it: tqdm(list(it), desc="render batches", unit="batch"),
    )
    if args.json:
        print(json.dumps(out))
    else:
        for split, s in out.items():
            print(
                f"{split:6s} {s['layouts']:4d} layouts {s['frames']:6d} frames "
                f"{s['boxes']:6d} boxes "
                f"{s['difficult']:5d} difficult {s['bytes'] / 1e6:8.1f} MB"
            )
    return 0


def _family_repeats(items: list[str] | None) -> tuple[tuple[str, int], ...] | None:
    if not items:
        return None
    out = []
    for item in items:
        family, sep, n = item.partition("=")
        if not sep or not n.isdigit():
            raise SystemExit(f"--repeat-family wants FAMILY=N, got {item!r}")
        out.append((family, int(n)))
    return tuple(out)


def _train(args: argparse.Namespace) -> int:
    from services.perception.detector.model import WEIGHTS_PATH
    from training.detector.dataset import DATA_DIR
    from training.detector.train import TrainParams, train

    params = TrainParams()
    over = {
        k: v
        for k, v in (
            ("epochs", args.epochs),
            ("batch_size", args.batch_size),
            ("threads", args.threads),
            ("lr", args.lr),
            ("warmup_steps", args.warmup_steps),
            ("time_budget_min", args.time_budget_min),
            ("family_repeats", _family_repeats(args.repeat_family)),
        )
        if v is not None
    }
    if over:
        import dataclasses

        params = dataclasses.replace(params, **over)
    result = train(
        Path(args.data) if args.data else DATA_DIR,
        Path(args.run),
        params,
        resume=args.resume,
        weights_out=Path(args.weights) if args.weights else WEIGHTS_PATH,
        init=Path(args.init) if args.init else None,
    )
    print(json.dumps(result) if args.json else "\n".join(f"{k}: {v}" for k, v in result.items()))
    return 0


def _eval(args: argparse.Namespace) -> int:
    from training.detector.evaluate import run_eval

    try:
        out = run_eval(args)
    except (ValueError, FileNotFoundError) as e:
        print(f"doorway detector eval: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(out))
    return 0


def register(subparsers) -> None:
    """Add ``detector`` and its subcommands to the ``doorway`` argument parser."""
    det = subparsers.add_parser(
        "detector", help="the learned doorway detector: data, training, evaluation"
    )
    sub = det.add_subparsers(dest="detector_command", required=True)

    md = sub.add_parser("make-data", help="render labelled frames of many layouts (resumes)")
    md.add_argument("--out", help="data folder (default data/doorways)")
    md.add_argument("--splits", help="comma-separated subset of train,val,test,tb3")
    md.add_argument("--families", help="comma-separated subset of the layout families")
    md.add_argument("--json", action="store_true", help="print the summary as JSON")
    md.set_defaults(func=_make_data)

    tr = sub.add_parser("train", help="train the detector on the CPU (resumable)")
    tr.add_argument("--data", help="data folder (default data/doorways)")
    tr.add_argument("--run", default="runs/detector", help="checkpoint folder")
    tr.add_argument(
        "--resume", action="store_true", help="continue from the run folder's last checkpoint"
    )
    tr.add_argument("--epochs", type=int)
    tr.add_argument("--batch-size", type=int)
    tr.add_argument("--threads", type=int, help="torch threads")
    tr.add_argument("--lr", type=float, help="peak learning rate")
    tr.add_argument("--warmup-steps", type=int, help="learning-rate warm-up steps")
    tr.add_argument("--time-budget-min", type=float, help="wall time of the optimisation")
    tr.add_argument(
        "--repeat-family", action="append", metavar="FAMILY=N",
        help="draw each frame of FAMILY N times per epoch (repeatable)",
    )
    tr.add_argument("--init", help="start from these weights (warm start) instead of random ones")
    tr.add_argument(
        "--weights", help="where to write the final weights (default: the shipped path)"
    )
    tr.add_argument("--json", action="store_true")
    tr.set_defaults(func=_train)

    ev = sub.add_parser("eval", help="precision, recall, AP@0.5, PR curve and latency")
    src = ev.add_mutually_exclusive_group()
    src.add_argument("--split", default=None, help="a stored split (default test)")
    src.add_argument("--family", help="render fresh layouts of this family (with --seeds)")
    src.add_argument("--layout", help="render an imported layout file (.json, .sdf, .yaml)")
    ev.add_argument("--seeds", type=_seed_range, default=None, help="A-B, with --family")
    ev.add_argument("--frames", type=int, default=None, help="frames per freshly rendered layout")
    ev.add_argument("--data", help="data folder (default data/doorways)")
    ev.add_argument("--weights", help="detector weights (default: the shipped ones)")
    ev.add_argument("--out", help="folder for the PR curve PNG and the numbers")
    ev.add_argument(
        "--no-depth", action="store_true", help="run the detector on colour alone (no depth channel)"
    )
    ev.add_argument("--json", action="store_true", help="print the numbers as JSON")
    ev.set_defaults(func=_eval)
