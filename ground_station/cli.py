"""`zenflock-gcs`: the ground station command line (a Zenoh client of the router).

    zenflock-gcs [--keys DIR | --insecure | --config F.json5] [--connect EP] [--swarm ID] [--scenario S] COMMAND
      status [--json]                     one row per UAV (liveliness + state + status), by formation
      watch [--rate HZ] [--once]          live view (positions, separations, slot errors, alerts)
      leader [--altitude M] [--heading DEG] [--airspeed MPS] [--goto X,Y] [--formation ID]
      formation --shape {triangle,v} --spacing M [--offset ID=M ...] [--formation ID]
      hold | rtl | resume [--formation ID]
      split --formation ID --members I,J,... --new ID [--leader ID]   members leave and form a new formation
      merge --formation ID --into ID                                 a formation joins another
      obstacle add --id OID --x M --y M [--vx --vy --radius --base --height]
      obstacle remove --id OID | obstacle list
      record --out FILE.mcap [--duration S]
      plot FILE.mcap|truth.csv --out DIR
      replay FILE.mcap [--speed X] [--swarm ID]   into ID (default '<orig>-replay')

Security: ``--keys DIR`` (default ``$ZENFLOCK_KEYS``; a run of ``zenflock up`` keeps its
folder in ``OUT/keys``) opens the session over mutual TLS as the ``gcs`` identity, the only
one the swarm takes commands from; ``record`` runs as ``observer`` (read only) and
``replay`` as ``replay`` (writes only into ``<swarm>-replay``); ``--identity`` overrides.
``--config`` takes a complete Zenoh config (``OUT/zenoh-gcs.json5``); its certificate
decides the identity. ``--insecure`` talks plain tcp/ and says so. A command the identity
may not give (the swarm's access control would drop it without an answer: a command
would time out, a replay would publish into nothing) is refused before anything is
sent, naming the identity and the one to use (exit 2).

Frame: local ENU (x east, y north, h up) in metres, headings degrees clockwise from north.
`--scenario` (a shipped name or a TOML file) gives the limits commands are checked
against, the default swarm id and, with several formations, the formations whose slot
errors status and watch compute (`ground_station.formation_view`). Exit codes: 0 accepted / done, 1 rejected (locally or
by an agent), no reply or no router, 2 bad argument or scenario (the message names it).
Expected errors print one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import re
import signal
import sys
from collections.abc import Sequence
from typing import Any

from ground_station.client import GroundStation, NoReplyError, fmt_opt
from zenflock import keys
from zenflock.errors import CommandRejectedError, ConfigError, SchemaError, ZenflockError
from zenflock.messages import CommandReply, ObstacleSpec, SimReply
from zenflock.net import NetError
from zenflock.pipes import stdout_closed
from zenflock.security import pki
from zenflock.security import zenoh_secure as zs
from zenflock.security.runtime import NetSecurity, add_security_args
from zenflock.validate import Limits

log = logging.getLogger("zenflock-gcs")
DEFAULT_SWARM = "demo"


class UsageError(ZenflockError, ValueError):
    """A bad command-line argument (exit 2)."""


def _ids(text: str) -> tuple[int, ...]:
    """'6,7,8' -> (6, 7, 8): UAV ids, for argparse (a bad one names itself)."""
    try:
        ids = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected UAV ids I,J,..., got {text!r}") from None
    if not ids:
        raise argparse.ArgumentTypeError("no UAV id given")
    return ids


def _xy(text: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        return float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y in metres, got {text!r}") from None


def _offset(text: str) -> tuple[int, float]:
    uid, sep, val = text.partition("=")
    try:
        if not sep:
            raise ValueError
        return int(uid), float(val)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected ID=METRES, got {text!r}") from None


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="zenflock-gcs", description=(__doc__ or "").splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--connect", metavar="ENDPOINT", default=None,
                   help="router endpoint (default tls/127.0.0.1:7447, tcp/ with --insecure)")
    p.add_argument("--config", metavar="FILE", default=None,
                   help="complete Zenoh JSON5 client config (e.g. OUT/zenoh-gcs.json5), instead of --keys")
    add_security_args(p)
    p.add_argument("--identity", default=None, choices=("gcs", "observer", "replay"),
                   help="certificate to use (default: gcs; record: observer; replay: replay)")
    p.add_argument("--swarm", default=None, help=f"swarm id (default: the scenario's, else {DEFAULT_SWARM!r})")
    p.add_argument("--scenario", default=None, help="shipped scenario name or TOML file: limits, swarm id, formations")
    p.add_argument("--timeout", type=_positive, default=2.0, metavar="S", help="reply timeout (s), default 2")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("status", help="one row per UAV")
    s.add_argument("--json", action="store_true", help="rows as JSON")

    w = sub.add_parser("watch", help="live-updating view (Ctrl-C exits)")
    w.add_argument("--rate", type=_positive, default=4.0, metavar="HZ", help="redraw rate, 2-5 Hz (default 4)")
    w.add_argument("--once", action="store_true", help="print one frame and exit")

    ld = sub.add_parser("leader", help="command the leader")
    ld.add_argument("--altitude", type=float, metavar="M", help="target altitude h (m)")
    ld.add_argument("--heading", type=float, metavar="DEG", help="course, deg clockwise from north")
    ld.add_argument("--airspeed", type=float, metavar="MPS", help="target airspeed (m/s)")
    ld.add_argument("--goto", type=_xy, metavar="X,Y", help="waypoint (m, ENU)")
    ld.add_argument("--formation", default=None, metavar="ID",
                    help="the leader of this formation (several formations; default: cmd/leader, the first "
                         "lead formation's)")

    fm = sub.add_parser("formation", help="formation shape and spacing (all agents)")
    fm.add_argument("--shape", required=True, help="triangle or v")
    fm.add_argument("--spacing", type=float, required=True, metavar="M", help="spacing (m)")
    fm.add_argument("--offset", type=_offset, action="append", default=[], metavar="ID=M",
                    help="desired altitude offset d_i of UAV ID (repeatable)")
    fm.add_argument("--formation", default=None, metavar="ID",
                    help="this formation only (several formations; every agent answers; default: all)")

    for action, text in (("hold", "loiter"), ("rtl", "return to launch"), ("resume", "resume the formation")):
        sa = sub.add_parser(action, help=text)
        sa.add_argument("--formation", default=None, metavar="ID", help="this formation only (default: the whole swarm)")

    sp = sub.add_parser("split", help="some members of a formation leave it and form a new one (all agents)")
    sp.add_argument("--formation", required=True, metavar="ID", help="the formation split ('main' with one)")
    sp.add_argument("--members", required=True, type=_ids, metavar="I,J,...", help="the UAVs that leave it")
    sp.add_argument("--new", required=True, dest="new_formation", metavar="ID", help="id of the new formation")
    sp.add_argument("--leader", type=int, default=None, metavar="ID",
                    help="its leader (default: the lowest of the members)")
    mg = sub.add_parser("merge", help="a formation joins another (all agents)")
    mg.add_argument("--formation", required=True, metavar="ID", help="the formation that joins")
    mg.add_argument("--into", required=True, metavar="ID", help="the formation it joins")

    ob = sub.add_parser("obstacle", help="simulated obstacles (bridge)")
    obs = ob.add_subparsers(dest="obstacle_command", required=True, metavar="ACTION")
    oa = obs.add_parser("add", help="add a cylinder")
    oa.add_argument("--id", required=True, dest="oid")
    oa.add_argument("--x", type=float, required=True, metavar="M")
    oa.add_argument("--y", type=float, required=True, metavar="M")
    oa.add_argument("--vx", type=float, default=0.0, metavar="MPS")
    oa.add_argument("--vy", type=float, default=0.0, metavar="MPS")
    oa.add_argument("--radius", type=float, default=15.0, metavar="M")
    oa.add_argument("--base", type=float, default=0.0, metavar="M")
    oa.add_argument("--height", type=float, default=60.0, metavar="M")
    orm = obs.add_parser("remove", help="remove a cylinder")
    orm.add_argument("--id", required=True, dest="oid")
    obs.add_parser("list", help="list the obstacles")

    rc = sub.add_parser("record", help="record zenflock/<swarm>/** into an MCAP file")
    rc.add_argument("--out", required=True, metavar="FILE.mcap")
    rc.add_argument("--duration", type=_positive, default=None, metavar="S", help="stop after S seconds")
    rc.add_argument("--status-period", type=float, default=1.0, metavar="S",
                    help="poll uav/*/status every S s and record the replies (0: off)")

    pl = sub.add_parser("plot", help="plot a recording (or truth.csv)")
    pl.add_argument("file", metavar="FILE.mcap|truth.csv")
    pl.add_argument("--out", required=True, metavar="DIR")

    rp = sub.add_parser("replay", help="republish a recording into another swarm id")
    rp.add_argument("file", metavar="FILE.mcap")
    rp.add_argument("--speed", type=_positive, default=1.0, metavar="X", help="time factor (default 1)")
    rp.add_argument("--swarm", default=argparse.SUPPRESS,
                    help="target swarm id (default '<recorded swarm>-replay', the only one a secure replay may "
                         "write)")
    return p


# ---------------------------------------------------------------------------------------

def _limits(ns: argparse.Namespace) -> tuple[Limits, str]:
    if ns.scenario is None:
        return Limits(), ns.swarm or DEFAULT_SWARM
    from zenflock.config import load_scenario

    sc = load_scenario(ns.scenario)
    return Limits.from_scenario(sc), ns.swarm or sc.swarm


_DEFAULT_IDENTITY = {"record": pki.OBSERVER, "replay": pki.REPLAY}


def _identity(ns: argparse.Namespace) -> str:
    return ns.identity or _DEFAULT_IDENTITY.get(ns.command, pki.GCS)


def _security(ns: argparse.Namespace, swarm: str) -> NetSecurity | None:
    """None with --config (the file is the whole Zenoh config), else from --keys/--insecure."""
    if ns.config is not None:
        if ns.connect is not None:
            raise UsageError("--connect and --config: the config file names its endpoints")
        return None
    return NetSecurity.from_args(ns, swarm=swarm, who="zenflock-gcs")


#: the key each commanding subcommand queries (only identities allowed to query it may run it)
_COMMAND_KEYS = {"leader": keys.cmd_leader, "formation": keys.cmd_formation, "hold": keys.cmd_swarm,
                 "rtl": keys.cmd_swarm, "resume": keys.cmd_swarm, "split": keys.cmd_swarm, "merge": keys.cmd_swarm,
                 "obstacle": keys.sim_cmd}


def config_identity(path: str) -> str | None:
    """The identity a Zenoh config file opens its session as: the common name of its TLS
    certificate (None: no certificate, e.g. an insecure config, or one zenoh will refuse
    anyway with its own message)."""
    from pathlib import Path

    import zenoh
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    try:
        text = Path(path).read_text(encoding="utf-8")
        cert_path = json.loads(zenoh.Config.from_json5(text).get_json("transport/link/tls/connect_certificate"))
        if not isinstance(cert_path, str):
            return None
        cert = x509.load_pem_x509_certificate(Path(cert_path).read_bytes())
    except (OSError, ValueError, zenoh.ZError):
        return None
    names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(names[0].value) if names else None


def _session_identity(ns: argparse.Namespace) -> tuple[str | None, str]:
    """The identity the session opens as (None: insecure or unknown) and where it comes
    from, for messages."""
    if ns.config is not None:
        return config_identity(ns.config), f"the certificate of --config {ns.config}"
    if ns.insecure:
        return None, ""
    ident = _identity(ns)
    return ident, (f"--identity {ident}" if ns.identity else f"{ns.command}'s default identity")


def check_rights(ns: argparse.Namespace, swarm: str, *, replay_target: str | None = None) -> None:
    """UsageError unless the session's identity may do `ns.command` in `swarm` (from the
    swarm's access control, `zenoh_secure.grants`); nothing to check when insecure.
    `replay_target`: the swarm a replay writes into."""
    identity, source = _session_identity(ns)
    if identity is None:
        return
    try:
        g = zs.grants(identity, swarm)
    except pki.PkiError:
        return  # not one of the swarm's identities: its access control refuses everything
    cmd, who = ns.command, f"identity {identity!r} ({source})"
    if cmd in _COMMAND_KEYS:
        key = _COMMAND_KEYS[cmd](swarm)
        if key not in g.query:
            raise UsageError(f"{cmd}: {who} may not command the swarm: its access control takes commands "
                             f"({key}) from '{pki.GCS}' only; drop --identity or use --identity {pki.GCS} "
                             "(with --config: OUT/zenoh-gcs.json5)")
    elif cmd in ("status", "watch", "record"):
        if f"{keys.ROOT}/{swarm}/**" not in g.subscribe:
            raise UsageError(f"{cmd}: {who} may not read swarm {swarm!r}: use --identity {pki.GCS} or "
                             f"{pki.OBSERVER}")
    elif cmd == "replay" and replay_target is not None:
        if f"{keys.ROOT}/{replay_target}/**" not in g.put:
            raise UsageError(f"replay: {who} may not publish into {replay_target!r}: only '{pki.REPLAY}' writes "
                             f"there (the swarm's access control); use --keys DIR (replay runs as "
                             f"'{pki.REPLAY}') and no --identity")


def _station(ns: argparse.Namespace, limits: Limits, swarm: str, *, watch: bool = True) -> GroundStation:
    identity, _ = _session_identity(ns)
    # only the gcs identity holds the ground link (an observer's watch would be refused it)
    return GroundStation(swarm=swarm, security=_security(ns, swarm), connect=ns.connect, config_file=ns.config,
                         identity=_identity(ns), limits=limits, reply_timeout_s=ns.timeout, watch=watch,
                         ground_link=identity in (None, pki.GCS))


def _print_replies(replies: Sequence[CommandReply]) -> None:
    for r in sorted(replies, key=lambda r: r.uav_id):
        dup = " (duplicate)" if r.duplicate else ""
        print(f"{'ACCEPTED' if r.accepted else 'REJECTED'} uav {r.uav_id}: {r.reason}{dup} [seq {r.seq}]")


def _print_sim(reply: SimReply) -> None:
    print(f"{'ACCEPTED' if reply.accepted else 'REJECTED'} bridge: {reply.reason} [seq {reply.seq}]")
    if reply.obstacles is not None:
        if not reply.obstacles:
            print("no obstacles")
        for o in reply.obstacles:
            print(f"  {o.oid}: centre ({o.x_m:g}, {o.y_m:g}) m, velocity ({o.vx_mps:g}, {o.vy_mps:g}) m/s, "
                  f"radius {o.radius_m:g} m, altitudes [{o.base_m:g}, {o.base_m + o.height_m:g}] m")


def _stop_event() -> asyncio.Event:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    return stop


def _status_line(r: Any, *, slot: bool) -> str:
    alive = "?" if r.alive is None else ("yes" if r.alive else "NO")
    # grouped by formation: a formation's leader is its leader, also when it follows another's
    role = "leader" if slot and r.formation_leader_id == r.uav_id else r.role
    line = (f"{r.uav_id:>3} {role or '-':<8} {alive:<5} {r.leader_id or '-':>6} {fmt_opt(r.x_m):>9} "
            f"{fmt_opt(r.y_m):>9} {fmt_opt(r.h_m):>7} {fmt_opt(r.airspeed_mps):>5} "
            f"{fmt_opt(r.heading_deg, '.0f'):>5} {fmt_opt(r.state_age_s, '.2f'):>6} {r.health or '-':<8} "
            f"{r.mode or '-':<10}")
    return line + (f" {fmt_opt(r.slot_error_m, '.2f'):>6}" if slot else "")


def status_table(rows: Sequence[Any], *, formations: Any = None, colour: bool = False) -> str:
    """The `status` table: one line per UAV; in a swarm of several formations (rows with a
    `formation`) grouped by formation, each headed by its leader (and what it follows) and
    with each UAV's slot error (m), coloured by formation when `colour`."""
    head = (f"{'id':>3} {'role':<8} {'alive':<5} {'leader':>6} {'x_m':>9} {'y_m':>9} {'h_m':>7} "
            f"{'v_mps':>5} {'hdg':>5} {'age_s':>6} {'health':<8} {'mode':<10}")
    if not any(r.formation is not None for r in rows):
        return "\n".join([head, *(_status_line(r, slot=False) for r in rows)])
    from ground_station.formation_view import ansi_colour

    groups: dict[str, list[Any]] = {}
    for r in rows:
        groups.setdefault(r.formation or "?", []).append(r)
    follows = {f.id: f.follows for f in formations.formations} if formations is not None else {}
    lines = [head + f" {'slot_m':>6}"]
    for fid, members in sorted(groups.items()):
        leader = next((r.formation_leader_id for r in members if r.formation_leader_id is not None), None)
        what = f"follows {follows[fid]}" if follows.get(fid) else ("lead" if fid in follows else "")
        title = f"formation {fid}  leader {leader if leader is not None else '?'}" + (f"  ({what})" if what else "")
        lines.append(ansi_colour(title, fid, groups) if colour else title)
        for r in members:
            line = _status_line(r, slot=True)
            lines.append(ansi_colour(line, fid, groups) if colour else line)
    return "\n".join(lines)


async def _run_network(ns: argparse.Namespace, limits: Limits, swarm: str) -> int:
    cmd = ns.command
    if cmd == "record":
        return await _record(ns, swarm)
    if cmd == "replay":
        return await _replay(ns)
    check_rights(ns, swarm)
    watch_view = cmd in ("status", "watch", "formation", "hold", "rtl", "resume", "split", "merge")
    async with _station(ns, limits, swarm, watch=watch_view) as gs:
        if cmd == "status":
            rows = await gs.status(timeout_s=min(ns.timeout, 2.0))
            if ns.json:
                print(json.dumps([{**{k: getattr(r, k) for k in r.__slots__},
                                   "neighbour_ages_s": {str(k): v for k, v in r.neighbour_ages_s.items()}}
                                  for r in rows], indent=2))
            elif not rows:
                print(f"no UAV seen in swarm {swarm!r}")
            else:
                print(status_table(rows, formations=limits.formations, colour=sys.stdout.isatty()))
            return 0 if rows else 1
        if cmd == "watch":
            from ground_station.watch import watch

            await watch(gs, rate_hz=ns.rate, once=ns.once, stop=None if ns.once else _stop_event())
            return 0
        if cmd in ("formation", "hold", "rtl", "resume", "split", "merge"):
            await gs.wait_for_states(0.3)  # learn who is alive, to report missing replies
        if cmd == "leader":
            replies = await gs.leader(altitude_m=ns.altitude, heading_deg=ns.heading,
                                      airspeed_mps=ns.airspeed, waypoint=ns.goto, formation=ns.formation)
            _print_replies(replies)
            return 0
        if cmd == "formation":
            replies = await gs.formation(ns.shape, ns.spacing, dict(ns.offset) or None, only=ns.formation)
            _print_replies(replies)
            return 0
        if cmd in ("hold", "rtl", "resume"):
            _print_replies(await gs.swarm(cmd, only=ns.formation))
            return 0
        if cmd == "split":
            _print_replies(await gs.swarm("split", formation=ns.formation, members=ns.members,
                                          new_formation=ns.new_formation, leader=ns.leader))
            return 0
        if cmd == "merge":
            _print_replies(await gs.swarm("merge", formation=ns.formation, into=ns.into))
            return 0
        if cmd == "obstacle":
            if ns.obstacle_command == "add":
                spec = ObstacleSpec(oid=ns.oid, x_m=ns.x, y_m=ns.y, vx_mps=ns.vx, vy_mps=ns.vy,
                                    radius_m=ns.radius, base_m=ns.base, height_m=ns.height)
                _print_sim(await gs.obstacle_add(spec))
            elif ns.obstacle_command == "remove":
                _print_sim(await gs.obstacle_remove(ns.oid))
            else:
                _print_sim(await gs.obstacle_list())
            return 0
    raise UsageError(f"unknown command {cmd!r}")


def _open_node(ns: argparse.Namespace, swarm: str) -> Any:
    from pathlib import Path

    from zenflock.net import ZenohNode

    sec = _security(ns, swarm)
    if sec is None:
        try:
            settings: Any = Path(ns.config).read_text(encoding="utf-8")
        except OSError as e:
            raise ConfigError("config", f"cannot read: {e.strerror or e}", source=ns.config) from None
    else:
        eps = sec.check_endpoints("--connect", [ns.connect or sec.default_router])
        settings = sec.client(_identity(ns), connect=eps)
    return ZenohNode(settings, name=_identity(ns))


async def _record(ns: argparse.Namespace, swarm: str) -> int:
    from ground_station.recorder import Recorder

    def progress(st: Any) -> None:
        print(f"record: {st.messages} messages, {st.channels} channels, {st.undecodable} undecodable, "
              f"{st.dropped} dropped", file=sys.stderr, flush=True)

    check_rights(ns, swarm)
    stop = _stop_event()
    async with _open_node(ns, swarm) as node:
        rec = Recorder(ns.out, swarm=swarm, status_period_s=ns.status_period or None)
        task = asyncio.create_task(rec.run(node, stop=stop, duration_s=ns.duration, progress=progress))
        ready = asyncio.create_task(rec.ready.wait())
        await asyncio.wait({task, ready}, return_when=asyncio.FIRST_COMPLETED)
        ready.cancel()
        if not task.done():
            print(f"RECORDING zenflock/{swarm}/** to {ns.out}", flush=True)
        stats = await task
    print(f"recorded {stats.messages} messages on {stats.channels} channels to {ns.out} "
          f"({stats.undecodable} undecodable, {stats.liveliness_events} liveliness events, "
          f"{stats.dropped} dropped)", flush=True)
    return 0


async def _replay(ns: argparse.Namespace) -> int:
    from ground_station.recorder import iter_mcap
    from ground_station.replay import replay, source_swarm
    from zenflock.security.zenoh_secure import replay_swarm

    try:
        recording = list(iter_mcap(ns.file))  # read once: its swarm decides the identity's rights
        src = source_swarm(recording)
    except OSError as e:
        raise ConfigError("file", f"cannot read: {e.strerror or e}", source=ns.file) from None
    if ns.config is None and not ns.insecure:
        # the replay identity may write into <source>-replay and nowhere else
        allowed = replay_swarm(src)
        if ns.swarm is not None and ns.swarm != allowed:
            raise UsageError(f"--swarm {ns.swarm!r}: a secure replay of {src!r} goes into {allowed!r} only "
                             "(the replay identity's access control); --insecure for another target")
    check_rights(ns, src, replay_target=ns.swarm or replay_swarm(src))
    stop = _stop_event()
    async with _open_node(ns, src) as node:
        def ready(st: Any) -> None:
            print(f"REPLAYING {ns.file}: swarm {st.source_swarm!r} -> {st.target_swarm!r}, "
                  f"UAVs {list(st.uavs)}, speed x{ns.speed:g}", flush=True)

        stats = await replay(node, ns.file, target_swarm=ns.swarm, speed=ns.speed, stop=stop, on_ready=ready,
                             messages=recording)
    print(f"replayed {stats.published} samples, {stats.liveliness_events} liveliness events into "
          f"{stats.target_swarm!r}", flush=True)
    return 0


def _plot(ns: argparse.Namespace) -> int:
    from ground_station.plot import plot_mcap, plot_truth_csv

    sc = None
    if ns.scenario is not None:
        from zenflock.config import load_scenario

        sc = load_scenario(ns.scenario)
    if ns.file.endswith(".csv"):
        summary = plot_truth_csv(ns.file, ns.out, scenario=sc)
    else:
        summary = plot_mcap(ns.file, ns.out, scenario=sc)
    for name in summary["figures"].values():
        print(f"wrote {ns.out}/{name}")
    print(f"wrote {ns.out}/figures.json ({summary['source']}, {len(summary['uavs'])} UAVs, "
          f"{summary['duration_s']:.1f} s)")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    ns = parser.parse_args(argv)  # exits 2 naming a bad argument
    logging.basicConfig(level=logging.DEBUG if ns.verbose else logging.WARNING,
                        format="zenflock-gcs: %(message)s", stream=sys.stderr)
    if ns.command == "leader" and all(v is None for v in (ns.altitude, ns.heading, ns.airspeed, ns.goto)):
        parser.error("leader: give at least one of --altitude, --heading, --airspeed, --goto")
    if ns.command == "watch" and not 2.0 <= ns.rate <= 5.0:
        parser.error(f"argument --rate: {ns.rate:g} Hz is outside 2..5 Hz")
    try:
        if ns.command == "plot":
            return _plot(ns)
        limits, swarm = _limits(ns)
        keys.validate_swarm(swarm)
        return asyncio.run(_run_network(ns, limits, swarm))
    except (ConfigError, UsageError) as e:
        print(f"zenflock-gcs: error: {e}", file=sys.stderr)
        return 2
    except SchemaError as e:
        print(f"zenflock-gcs: error: argument {e.field}: {e.reason}", file=sys.stderr)
        return 2
    except CommandRejectedError as e:
        print(f"REJECTED: {e.reason}")
        return 1
    except NoReplyError as e:
        print(f"NO REPLY: {e}")
        return 1
    except NetError as e:
        text = re.sub(r"\s+at /\S+\.rs:\d+\.?", "", str(e))  # zenoh's Rust source location
        hint = "" if ns.insecure else (" (is the router up there, and are the keys this swarm's? a certificate of "
                                       "another swarm's CA cannot connect)")
        print(f"zenflock-gcs: cannot reach the swarm: {text}{hint}", file=sys.stderr)
        return 1
    except ZenflockError as e:
        print(f"zenflock-gcs: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `zenflock-gcs status | head`
        return stdout_closed()
