"""zenflock-bridge / `python -m sim_bridge`: the simulated plant of every UAV.

Prints `BRIDGE READY ...` on stdout once its Zenoh peer and UDP endpoints are up, then
progress on stderr (logging). Exit codes: 0 at the end of the run (--exit-at-end) or on
SIGINT/SIGTERM, 2 on a bad argument or scenario (the message names it), 1 when the
session or a UDP port cannot be opened. See `sim_bridge.bridge` for the protocol.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from sim_bridge.bridge import LOOPBACK, Bridge, BridgeOptions
from sim_bridge.gcs_link import gcs_signing_key
from zenflock import aio
from zenflock.config import load_scenario
from zenflock.errors import ConfigError, SchemaError
from zenflock.keys import validate_swarm
from zenflock.mav.ports import UAV_ID_MAX, UAV_ID_MIN, PortPlan
from zenflock.security.runtime import (
    NetSecurity,
    add_security_args,
    gcs_passphrase,
    mavlink_signing_key,
)


def _number(*, lo: float | None = None, lo_open: bool = False, integer: bool = False) -> Callable[[str], float]:
    def conv(text: str) -> float:
        try:
            v: float = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {'an integer' if integer else 'a number'}, got {text!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
        if lo is not None and (v <= lo if lo_open else v < lo):
            raise argparse.ArgumentTypeError(f"must be {'>' if lo_open else '>='} {lo:g}, got {text!r}")
        return v
    return conv


def _endpoint(text: str) -> str:
    proto, sep, addr = text.partition("/")
    if not sep or not proto or ":" not in addr:
        raise argparse.ArgumentTypeError(f"expected <proto>/<host>:<port>, got {text!r}")
    return text


def _uav_at(text: str) -> tuple[int, float]:
    """K@T (UAV id, run time in s) of --await-loss."""
    k, sep, t = text.partition("@")
    try:
        uav, at = int(k), float(t)
    except ValueError:
        uav, at = -1, math.nan
    if not sep or uav < 1 or not math.isfinite(at) or at < 0:
        raise argparse.ArgumentTypeError(f"expected UAV@SECONDS (e.g. 2@30), got {text!r}")
    return uav, at


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="zenflock-bridge", description=__doc__.splitlines()[0])
    p.add_argument("--scenario", required=True, metavar="NAME|FILE", help="shipped scenario name or TOML file")
    p.add_argument("--swarm", help="swarm id (default: the scenario's)")
    p.add_argument("--clock", choices=("realtime", "lockstep"), help="clock mode (default: the scenario's)")
    p.add_argument("--duration", type=_number(lo=0.0, lo_open=True), metavar="S",
                   help="run length in s (default: the scenario's duration_s)")
    p.add_argument("--seed", type=_number(lo=0, integer=True), metavar="N", help="seed (default: the scenario's)")
    p.add_argument("--port-offset", type=_number(integer=True), default=0, metavar="N",
                   help="shift every MAVLink UDP port by N")
    p.add_argument("--router", type=_endpoint, action="append", metavar="ENDPOINT",
                   help="Zenoh router to connect to (repeatable), default tls/127.0.0.1:7447 (tcp/ with --insecure)")
    p.add_argument("--listen", type=_endpoint, action="append", metavar="ENDPOINT",
                   help="the bridge peer's own Zenoh endpoint (repeatable), default tls/127.0.0.1:0 "
                        "(tcp/ with --insecure)")
    add_security_args(p)
    p.add_argument("--signing-key-file", metavar="F",
                   help="MAVLink 2 signing key: 32 raw bytes or a passphrase (default: the key folder's "
                        "mavlink.key; unsigned only with --insecure)")
    p.add_argument("--lockstep-timeout", type=_number(lo=0.0, lo_open=True), default=2.0, metavar="S",
                   help="wall seconds a lockstep tick waits for the setpoints (default 2)")
    p.add_argument("--start-timeout", type=_number(lo=0.0), default=30.0, metavar="S",
                   help="wall seconds to wait for every agent before the start (default 30)")
    p.add_argument("--out", metavar="DIR", help="write truth.csv, obstacles.csv and bridge.json here")
    p.add_argument("--exit-at-end", action="store_true", help="exit 0 once duration_s is simulated")
    p.add_argument("--gcs-port", type=_number(lo=1024, integer=True), metavar="P",
                   help="UDP port on --gcs-host the GCS link streams every vehicle to, where a listening GCS "
                        "(MAVProxy --master=udpin:0.0.0.0:P) gets it (default 14550 + offset)")
    p.add_argument("--gcs-bind-port", type=_number(lo=0, integer=True), default=0, metavar="P",
                   help="the GCS link's own UDP port on --mav-bind, where it answers from and where a GCS that "
                        "connects out (MAVProxy --master=udpout:HOST:P) must send (default 0: a free port, logged)")
    p.add_argument("--gcs-passphrase-file", metavar="F",
                   help="passphrase of the GCS link's MAVLink 2 signing (key = sha256(passphrase), as MAVProxy's "
                        "`signing key <passphrase>`; default: the key folder's gcs-mavlink.passphrase; "
                        "unsigned only with --insecure)")
    p.add_argument("--mav-bind", default=LOOPBACK, metavar="ADDR",
                   help="address the vehicle-side MAVLink ports bind (default 127.0.0.1; 0.0.0.0 in a container)")
    p.add_argument("--agent-host", default=LOOPBACK, metavar="TEMPLATE",
                   help="host of UAV k's agent, '{id}' replaced by k (e.g. 'uav{id}' for compose services; "
                        "default 127.0.0.1); names are re-resolved every second")
    p.add_argument("--gcs-host", default=LOOPBACK, metavar="HOST",
                   help="host the GCS link streams every vehicle to (default 127.0.0.1)")
    p.add_argument("--loop-delay-ticks", type=_number(lo=0, integer=True), default=0, metavar="N",
                   help="lockstep delay model (models delay, not the network): hold sensor batches floor(N/2) "
                        "ticks and setpoints the rest")
    p.add_argument("--clock-offset", type=_number(), default=0.0, metavar="S",
                   help="realtime: seconds added to the wall clock in every stamp")
    p.add_argument("--await-loss", type=_uav_at, action="append", default=[], metavar="K@T",
                   help="lockstep: agent K is killed at run time T s (zenflock up's faults): the tick at T "
                        "publishes its truth and waits for K's liveliness to end before its MAVLink goes out")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                   type=str.upper, help="logging level on stderr (default INFO)")
    return p


def options_from_args(args: argparse.Namespace, parser: argparse.ArgumentParser) -> BridgeOptions:
    """BridgeOptions; parser.error (exit 2) names the argument, ConfigError a bad scenario."""
    scenario = load_scenario(args.scenario)
    try:
        swarm = validate_swarm(args.swarm if args.swarm is not None else scenario.swarm)
    except SchemaError as exc:
        parser.error(f"argument --swarm: {exc.reason}")
    try:
        plan = PortPlan(port_offset=int(args.port_offset))
    except ConfigError as exc:
        parser.error(f"argument --port-offset: {exc.reason}")
    for name in ("mav_bind", "agent_host", "gcs_host"):
        value = getattr(args, name)
        if not value or any(c.isspace() for c in value) or value.replace("{id}", "").count("{"):
            parser.error(f"argument --{name.replace('_', '-')}: not a host name or address: {value!r}")
    gcs_port = plan.gcs_stream_port if args.gcs_port is None else int(args.gcs_port)
    if gcs_port > 65535:
        parser.error(f"argument --gcs-port: {gcs_port} is above 65535")
    for name, base in (("vehicle", plan.vehicle_base), ("agent", plan.agent_base)):
        lo, hi = base + UAV_ID_MIN + plan.port_offset, base + UAV_ID_MAX + plan.port_offset
        if lo <= gcs_port <= hi:
            parser.error(f"argument --gcs-port: {gcs_port} is inside the {name} ports {lo}..{hi}")
    gcs_bind_port = int(args.gcs_bind_port)
    if gcs_bind_port:
        if gcs_bind_port < 1024 or gcs_bind_port > 65535:
            parser.error(f"argument --gcs-bind-port: {gcs_bind_port} outside 1024..65535 (or 0: a free port)")
        if gcs_bind_port == gcs_port:
            parser.error(f"argument --gcs-bind-port: {gcs_bind_port} is the GCS stream's destination (--gcs-port)")
        for name, base in (("vehicle", plan.vehicle_base), ("agent", plan.agent_base)):
            lo, hi = base + UAV_ID_MIN + plan.port_offset, base + UAV_ID_MAX + plan.port_offset
            if lo <= gcs_bind_port <= hi:
                parser.error(f"argument --gcs-bind-port: {gcs_bind_port} is inside the {name} ports {lo}..{hi}")
    sec = NetSecurity.from_args(args, swarm=swarm, who="zenflock-bridge")
    router = sec.check_endpoints("--router", args.router or [sec.default_router])
    listen = sec.check_endpoints("--listen", args.listen or [sec.default_listen])
    key = mavlink_signing_key(args.signing_key_file, sec)
    gcs_pass = gcs_passphrase(args.gcs_passphrase_file, sec)
    return BridgeOptions(
        scenario=scenario,
        swarm=swarm,
        clock=args.clock or scenario.clock,
        duration_s=float(args.duration) if args.duration is not None else scenario.duration_s,
        seed=int(args.seed) if args.seed is not None else scenario.seed,
        plan=plan,
        gcs_port=gcs_port,
        router=tuple(router),
        listen=tuple(listen),
        security=sec,
        signing_key=key,
        lockstep_timeout_s=float(args.lockstep_timeout),
        start_timeout_s=float(args.start_timeout),
        out_dir=Path(args.out) if args.out else None,
        exit_at_end=bool(args.exit_at_end),
        clock_offset_s=float(args.clock_offset),
        loop_delay_ticks=int(args.loop_delay_ticks),
        await_losses=tuple(args.await_loss),
        mav_bind=args.mav_bind,
        agent_host=args.agent_host,
        gcs_host=args.gcs_host,
        gcs_bind_port=gcs_bind_port,
        gcs_signing_key=gcs_signing_key(gcs_pass[0]) if gcs_pass is not None else None,
        gcs_passphrase_file=gcs_pass[1] if gcs_pass is not None else None,
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s bridge %(levelname)s %(name)s: %(message)s")
    try:
        opts = options_from_args(args, parser)
    except ConfigError as exc:
        print(f"zenflock-bridge: error: {exc}", file=sys.stderr)
        return 2
    try:
        bridge = Bridge(opts)
    except ConfigError as exc:  # e.g. a geodetic origin the MAVLink boundary refuses
        print(f"zenflock-bridge: error: {exc}", file=sys.stderr)
        return 2
    try:
        return aio.run(bridge.run())
    except KeyboardInterrupt:  # a second Ctrl-C while closing
        return 0


if __name__ == "__main__":
    sys.exit(main())
