"""``doorway recover FILE``: a complete MCAP file from one whose recorder was killed."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def cmd_recover(args: argparse.Namespace) -> int:
    from services.recorder.mcap_log import recover_mcap

    src = Path(args.file)
    if not src.is_file():
        print(f"error: no file {src}", file=sys.stderr)
        return 1
    dest = Path(args.out) if args.out else src.with_name(f"{src.stem}.recovered.mcap")
    try:
        r = recover_mcap(src, dest)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    state = "was complete" if r.had_summary else "had no summary"
    until = f", up to log time {r.last_log_time_ns / 1e9:.1f} s" if r.last_log_time_ns is not None else ""
    print(f"{src} {state}: wrote {dest} with {r.messages} messages on {r.channels} channels{until}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("recover", help="rewrite an episode.mcap whose recorder was killed so that "
                                       "standard MCAP readers open it")
    p.add_argument("file", help="the MCAP file")
    p.add_argument("--out", help="where to write (default FILE's name with .recovered.mcap)")
    p.set_defaults(func=cmd_recover)
