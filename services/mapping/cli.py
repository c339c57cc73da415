"""``doorway map export``: the mapping service's current map as a ROS map_server pgm + yaml."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def cmd_export(args: argparse.Namespace) -> int:
    from shared import keys
    from shared.bus import open_session
    from shared.cli import CLIENT_SETTLE_S, bus_for
    from shared.grid import GridSpec
    from shared.messages import MapOccupancy
    from shared.schema import Rejected, decode
    from sim_bridge.layouts.map_import import export_map_yaml

    bus = bus_for(args)
    session = open_session(bus, settle_s=CLIENT_SETTLE_S)
    try:
        replies = list(session.get(keys.service_key("mapping", "map", bus.robot, bus.prefix),
                                   timeout=args.timeout))
    finally:
        session.close()
    if not replies:
        print("error: no mapping service answered (is the stack up?)", file=sys.stderr)
        return 1
    reply = replies[0]
    if reply.ok is None:
        print(f"error: {reply.err.payload.to_bytes().decode(errors='replace')}", file=sys.stderr)
        return 1
    try:
        occ = decode(reply.ok.payload.to_bytes(), MapOccupancy)
    except Rejected as exc:
        print(f"error: the map reply was not a map: {exc}", file=sys.stderr)
        return 1
    spec = GridSpec.of(occ)
    pgm, yml = export_map_yaml(occ.grid, spec, Path(args.out), name=args.name)
    result = {"pgm": str(pgm), "yaml": str(yml), "shape": list(spec.shape),
              "resolution_m": spec.resolution_m, "tick": occ.header.tick}
    print(json.dumps(result) if args.json else f"wrote {pgm} and {yml} ({spec.cols}x{spec.rows} px)")
    return 0


def register(sub) -> None:
    from shared.cli import port_arg

    p = sub.add_parser("map", help="maps of a running stack")
    msub = p.add_subparsers(dest="map_command", required=True)
    e = msub.add_parser("export", help="write the current map as map_server pgm + yaml")
    e.add_argument("--out", required=True, help="output folder")
    e.add_argument("--name", default="map", help="file stem (default map)")
    e.add_argument("--run", help="run folder of the stack (default runs/latest)")
    e.add_argument("--router-port", type=port_arg, help="router port on 127.0.0.1 (overrides "
                   "the run folder's)")
    e.add_argument("--timeout", type=float, default=3.0)
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=cmd_export)
