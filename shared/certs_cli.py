"""``doorway certs --out DIR``: the CA and every identity's key and certificate of the secure
profile (:mod:`shared.certs`; identities from :data:`shared.security.GRANTS`)."""

from __future__ import annotations

import argparse
import sys


def cmd_certs(args: argparse.Namespace) -> int:
    from shared.certs import LOOPBACK_ADDRESSES, ROUTER, CertError, make_certs
    from shared.security import GRANTS

    addresses = list(dict.fromkeys([*LOOPBACK_ADDRESSES, *args.router_address]))
    try:
        made = make_certs(args.out, list(GRANTS), addresses, days=args.days)
    except (CertError, OSError, ValueError) as exc:  # a damaged key file: ValueError
        print(f"error: {exc}", file=sys.stderr)
        return 1
    ca = "made a new CA" if made.ca_issued else "kept the CA"
    issued = f"issued {', '.join(made.issued)}" if made.issued else "issued nothing"
    kept = f"; kept {', '.join(made.kept)}" if made.kept else ""
    print(f"{made.out_dir}: {ca}; {issued}{kept}")
    if ROUTER in made.issued:
        print(f"the router's certificate names {', '.join(addresses)}")
    print(f"secure profile: --config deploy/config/secure.yaml (certs_dir certs) or "
          f"--set bus.security.certs_dir={made.out_dir}; keep ca.key off the hosts")
    return 0


def register(sub) -> None:
    from shared.certs import DAYS

    p = sub.add_parser("certs", help="make the CA and one certificate per identity (every "
                       "service and the CLI) for the secure profile; keeps what is there")
    p.add_argument("--out", default="certs", help="folder to write (default certs; mode 0700, "
                   "keys 0600); one that holds certificates already is completed, never overwritten")
    p.add_argument("--router-address", action="append", default=[], metavar="ADDR",
                   help="an address or DNS name clients dial the router by, besides 127.0.0.1, "
                   "::1 and localhost (repeatable; clients check the router's certificate for it)")
    p.add_argument("--days", type=int, default=DAYS,
                   help=f"days each identity's certificate is valid (default {DAYS})")
    p.set_defaults(func=cmd_certs)
