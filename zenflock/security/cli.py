"""`zenflock keys`: the swarm's key material.

    zenflock keys init --out DIR [--uavs 1,2,3 | --scenario S] [--dns NAME ...]

Creates (or completes) DIR with the swarm CA and one certificate per identity (see
`zenflock.security.pki`); idempotent: valid material is kept, so it is safe to run before
every start. Prints one line per identity (created / kept) and exits 0; a bad argument
exits 2 with a message naming it.
"""

from __future__ import annotations

import argparse
from typing import Any

from zenflock.errors import ConfigError
from zenflock.security import pki


def parse_uav_list(text: str) -> list[int]:
    """``"1,2,3"`` or ``"1-5,8"`` -> sorted UAV ids (ConfigError naming --uavs otherwise)."""
    ids: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        try:
            first = int(lo)
            last = int(hi) if sep else first
        except ValueError:
            raise ConfigError("--uavs", f"{part!r} is not a UAV id or a range a-b") from None
        if first > last:
            raise ConfigError("--uavs", f"empty range {part!r}")
        for uid in range(first, last + 1):
            if not 1 <= uid <= 254:
                raise ConfigError("--uavs", f"{uid} is outside 1..254")
            ids.add(uid)
    if not ids:
        raise ConfigError("--uavs", "no UAV id given")
    return sorted(ids)


def _init(ns: argparse.Namespace) -> int:
    if ns.uavs is not None:
        uav_ids = parse_uav_list(ns.uavs)
    else:
        from zenflock.config import load_scenario

        uav_ids = list(load_scenario(ns.scenario or "default").uav_ids)
    report = pki.init_keys(ns.out, uav_ids=uav_ids, extra_dns=ns.dns)
    print(f"{report.out_dir}: CA {'created' if report.ca_created else 'kept'}")
    for ident in report.created:
        print(f"  created {ident}")
    for ident in report.kept:
        print(f"  kept    {ident}")
    print(f"  {'created' if report.mavlink_key_created else 'kept   '} mavlink.key (MAVLink 2 signing)")
    print(f"  {'created' if report.gcs_passphrase_created else 'kept   '} {pki.GCS_PASSPHRASE} (the GCS link's "
          "signing: MAVProxy `signing key <passphrase>`)")
    for path in report.permissions_fixed:
        print(f"  chmod 600 {path}")
    return 0


def add_parser(sub: Any) -> None:
    """Add the `keys` subcommand to the `zenflock` parser's subparsers."""
    p = sub.add_parser("keys", help="swarm CA and per-identity certificates (mTLS, access control)")
    ksub = p.add_subparsers(dest="keys_command", required=True, metavar="ACTION")
    pi = ksub.add_parser("init", help="create or complete a key folder (idempotent)")
    pi.add_argument("--out", required=True, help="key folder (created 0700)")
    group = pi.add_mutually_exclusive_group()
    group.add_argument("--uavs", default=None, help="UAV ids, e.g. 1,2,3 or 1-10")
    group.add_argument("--scenario", default=None, help="shipped scenario name or TOML file (default: default)")
    pi.add_argument("--dns", action="append", default=[], metavar="NAME",
                    help="extra DNS name on every certificate (container host names); repeatable")
    pi.set_defaults(func=_init)
