"""Stands in for a stack process whose service is not built yet: says so and exits cleanly."""

from __future__ import annotations

import argparse
import logging

log = logging.getLogger("placeholder")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m shared.placeholder")
    parser.add_argument("--name", required=True)
    parser.add_argument("--module", required=True)
    parser.add_argument("--issue", default="")
    args, _ = parser.parse_known_args(argv)
    logging.basicConfig(level="INFO", format="%(asctime)s %(levelname)s: %(message)s")
    where = f" (issue {args.issue})" if args.issue else ""
    log.warning("%s is not built yet: module %s has no __main__%s; exiting", args.name, args.module, where)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
