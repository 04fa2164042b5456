"""A Zenoh router as a Python process: ``python -m zenflock.net.router --keys DIR --listen EP``.

The rendezvous for the UAV peers (gossip of their locators; they then talk directly)
and the gateway of the ground clients. Secure by default: ``--keys DIR`` (identity
``router``, mutual TLS, the swarm's access control list for ``--swarm``, which is what
checks everything the ground clients send), ``--insecure`` for plain tcp/, or
``--config FILE`` for a complete zenoh config of your own. Prints ``ROUTER READY
<endpoint>`` on stdout once listening, exits 0 after closing its session on
SIGINT/SIGTERM (writing ``--report FILE``: its access-control refusals), 2 on a bad
argument or config, 1 when the session cannot be opened.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from collections.abc import Sequence
from types import FrameType

import zenoh

from zenflock.errors import ConfigError, ZenflockError
from zenflock.jsonio import write_json
from zenflock.net.zconfig import to_config
from zenflock.security.runtime import NetSecurity, add_security_args, security_report

log = logging.getLogger("zenflock.net.router")


def build_config(
    *, listen: Sequence[str], config_file: str | None, lease_s: float | None, security: NetSecurity | None = None,
) -> zenoh.Config:
    """The router's config: from `config_file` if given (listen/lease override it), else
    from `security` (insecure when None)."""
    if config_file is None:
        sec = security or NetSecurity.insecure("demo")
        eps = sec.check_endpoints("--listen", listen or [sec.default_router])
        return to_config(sec.router(listen=eps, lease_s=lease_s))
    try:
        cfg = zenoh.Config.from_file(config_file)
        cfg.insert_json5("mode", '"router"')
        if listen:
            cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
        if lease_s is not None:
            cfg.insert_json5("transport/link/tx/lease", str(max(round(lease_s * 1000), 10)))
    except zenoh.ZError as exc:
        raise ConfigError("config", str(exc), source=config_file) from exc
    return cfg


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m zenflock.net.router", description=__doc__)
    parser.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to listen on (repeatable), default tls/127.0.0.1:7447 (tcp/ with --insecure)",
    )
    parser.add_argument("--swarm", default="demo", help="swarm id the access control is written for (default demo)")
    add_security_args(parser)
    parser.add_argument("--config", metavar="FILE", help="zenoh JSON5 config file (instead of --keys/--insecure)")
    parser.add_argument("--lease-s", type=float, default=None, help="link lease announced (s)")
    parser.add_argument("--report", metavar="FILE", help="write the refusals of its access control here at exit")
    parser.add_argument("--log-level", default="WARNING")
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(message)s")

    try:
        sec = None if args.config else NetSecurity.from_args(args, swarm=args.swarm, who="router")
        cfg = build_config(listen=args.listen, config_file=args.config, lease_s=args.lease_s, security=sec)
    except ZenflockError as exc:
        print(f"router: {exc}", file=sys.stderr)
        return 2
    acl = sec.count_refusals() if sec is not None else None

    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        log.info("signal %d: stopping", signum)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    try:
        session = zenoh.open(cfg)
    except zenoh.ZError as exc:
        print(f"router: cannot open zenoh session: {exc}", file=sys.stderr)
        return 1
    try:
        endpoints = json.loads(cfg.get_json("listen/endpoints"))
        if isinstance(endpoints, dict):  # mode-dependent form of a config file
            endpoints = endpoints.get("router", [])
        first = endpoints[0] if endpoints else "?"
        print(f"ROUTER READY {first} zid={session.zid()}", flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
        if sec is not None:
            sec.stop_counting()
        if args.report:
            write_json(args.report, security_report(sec, acl))
        if acl is not None and acl.total():
            print(f"router: access control refused {acl.total()} message(s): {acl.snapshot()}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
