"""zenflock-bridge: the simulated plant of every UAV, its MAVLink links and the sim clock.

Frame: local ENU metres (x east, y north, h up), headings degrees clockwise from north;
converted to NED / WGS-84 only inside the MAVLink builders (`zenflock.mav.codec`).

Two parts, kept apart in the PX4 manner:
- `sim_bridge.world.World` is the one pure simulation (no asyncio, Zenoh or MAVLink),
  the very object the in-process harness steps: airframes with their autopilot stand-ins,
  sensors, transponders, wind, obstacles, faults and the `sim/cmd` actions, seeded and
  stepped in one order (its module docstring).
- `Bridge` is the asyncio shell of docs/runtime.md: per UAV k a `MavlinkEndpoint` on
  127.0.0.1:vehicle_port(k) -> agent_port(k) (system k, component 1), the two-way GCS
  link (`sim_bridge.gcs_link`: every vehicle as an ArduPlane), and a Zenoh peer publishing
  `sim/truth/<id>`, `sim/obstacle/<oid>`, `sim/clock`, serving `sim/cmd`, watching
  `uav/*/alive` and holding a liveliness token of its own on `zenflock/<swarm>/sim/alive`.

Containers (docker/): `mav_bind` (e.g. 0.0.0.0) is the address the vehicle ports bind,
`agent_host` a template such as ``uav{id}`` naming the host of UAV k's agent, `gcs_host`
where the GCS stream goes. A host name is resolved off the event loop and again every
AGENT_RESOLVE_PERIOD_S, so an agent container that comes back with another address
(`docker network disconnect` / `connect`) gets its sensor data again; until a name first
resolves, nothing is sent to that UAV (counted in `unresolved_sends`), and while it does not
resolve the last address is kept.

Clocks. `t` below is the run time since the start (s); the stamp every message carries is
`stamp0 + t`, with stamp0 = 0 in lockstep and the wall clock at the start (UNIX s +
--clock-offset) in realtime. MAVLink fields: HIL_GPS / ALTITUDE `time_usec` carry the full
stamp; ATTITUDE `time_boot_ms` carries round(stamp * 1000) - exact in lockstep, modulo
2**32 in realtime (a UNIX time in ms does not fit a uint32; the receiver unwraps it
against its own clock); SYSTEM_TIME (lockstep only) `time_boot_ms = round(t_k * 1000)`,
`time_unix_usec` the bridge's wall clock (informative only);
the GCS stream's `time_boot_ms` is the run time since the start (ms), as a GCS expects.

Lockstep tick k (t_k = k dt, dt = 1 / control_rate_hz): expire faults; publish every
live obstacle at t_k and `ClockTick(k, t_k, dt)`; truth (csv every tick, Zenoh at 20 Hz
of sim time); per UAV its sensor messages due at t_k; every airframe's own broadcast due at
t_k (transponder, ascending id, dead agents' airframes too) as ADSB_VEHICLE to every other
UAV's agent; per UAV `SYSTEM_TIME`, which closes the tick's batch; wait (no sleep:
one future, resolved when the last setpoint stamped round(t_k * 1000) is in) for every
agent whose liveliness token is present, bounded by --lockstep-timeout wall seconds; a
token that disappears ends its wait at once. Setpoints stamped otherwise are stale and
ignored. Then each UAV: its setpoint is latched (resuming from hold), or it holds
(timeout, lost agent, or no setpoint for > 1 s of sim time for an agent not waited for);
then the world integrates dt. After duration_s: a final tick (obstacles, ClockTick,
truth) without a sensor batch. A run with a timeout, a liveliness change after the start
or an incomplete start is reported `deterministic: false` in bridge.json.

Realtime: the same tick body (sensors, then the broadcasts) on a wall-clock timer at the
control rate (the plant catches up with one longer step when the loop is late), setpoints
latched on arrival, hold when an agent's setpoints stop for more than 1 wall second,
resume on the next one.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import dataclasses
import json
import logging
import math
import signal
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TextIO

from onboard.core.delay import DelayLine, split_loop_ticks
from onboard.core.measurements import GpsFix
from onboard.core.types import AccelSetpoint, Obstacle
from sim_bridge.autopilot_mav import (
    arduplane_sensor_messages,
    autopilot_input,
    sensor_messages,
    system_time,
    traffic_messages,
)
from sim_bridge.gcs_link import (
    STAND_IN_PLANE_MODES,
    GcsLink,
    GcsTelemetry,
    ReadOnlyPlane,
    scenario_gcs_params,
)
from sim_bridge.world import (
    OBSTACLES_HEADER,
    OFFBOARD_LOSS_S,
    TRUTH_HEADER,
    World,
    encode_sim_reply,
    obstacle_rows,
)
from zenflock import keys
from zenflock import messages as msgs
from zenflock.config import Scenario
from zenflock.errors import ConfigError, SchemaError, ZenflockError
from zenflock.frames import GeodeticOrigin, wrap_deg_360
from zenflock.mav import ardupilot, codec
from zenflock.mav.link import MavlinkEndpoint, SignatureVerdict
from zenflock.mav.ports import COMP_AUTOPILOT, COMP_ONBOARD, PortPlan
from zenflock.net import NetError, Publisher, ZenohNode
from zenflock.ratelimit import RateLimitedLog
from zenflock.security import pki
from zenflock.security.runtime import NetSecurity, security_report
from zenflock.security.zenoh_secure import AclDenialCounter

log = logging.getLogger("zenflock.bridge")

ClockMode = Literal["realtime", "lockstep"]

LOOPBACK = "127.0.0.1"
READY_LINE = "BRIDGE READY"
CLOCK_PRIORITY = "interactive_high"  # sim/clock and sim/obstacle/* (one lane: they stay in order)
TRUTH_RATE_HZ = 20.0
#: wall seconds a lockstep tick waits for an announced agent loss (`BridgeOptions.await_losses`)
LOSS_WAIT_S = 10.0
OBSTACLE_RATE_HZ = 5.0
HEARTBEAT_PERIOD_S = 1.0
STATUS_PERIOD_S = 1.0
CSV_FLUSH_PERIOD_S = 0.25
_EPS_S = 1e-9
AGENT_RESOLVE_PERIOD_S = 1.0
_UINT32_MOD = 2**32


class RateSchedule:
    """Due instants n / rate_hz (n = 0, 1, ...) of the run time; `due(t)` is True once
    for each call at or after a due instant (at most once per call, no drift)."""

    __slots__ = ("_next_n", "rate_hz")

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self._next_n = 0

    def due(self, t_s: float) -> bool:
        if self._next_n / self.rate_hz > t_s + 1e-6:
            return False
        self._next_n = math.floor((t_s + 1e-6) * self.rate_hz) + 1
        return True


# ---------------------------------------------------------------------------------------
# The asyncio shell.
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class BridgeOptions:
    """What the command line sets (see `sim_bridge.__main__`)."""

    scenario: Scenario
    swarm: str
    clock: ClockMode
    duration_s: float
    seed: int
    plan: PortPlan
    gcs_port: int
    router: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    #: Zenoh security (mutual TLS + access control as ``bridge``); None = insecure
    security: NetSecurity | None = None
    signing_key: bytes | None = None
    lockstep_timeout_s: float = 2.0
    start_timeout_s: float = 30.0
    out_dir: Path | None = None
    exit_at_end: bool = False
    clock_offset_s: float = 0.0
    #: lockstep delay model (issue 4; it models delay, it is not the network): the MAVLink
    #: loop delay in ticks, sensor batches floor(n/2) ticks late, setpoints the rest
    loop_delay_ticks: int = 0
    mav_bind: str = LOOPBACK
    agent_host: str = LOOPBACK
    gcs_host: str = LOOPBACK
    #: the GCS link (sim_bridge.gcs_link): it streams to gcs_host:gcs_port and answers from
    #: its own UDP port mav_bind:gcs_bind_port (0: a free one, logged at the start), which is
    #: where a GCS that connects out (MAVProxy --master=udpout:HOST:PORT) must send
    gcs_bind_port: int = 0
    #: its signing key, sha256 of the GCS passphrase (gcs_link.gcs_signing_key); None:
    #: unsigned (--insecure); gcs_passphrase_file: where the passphrase is (for the log)
    gcs_signing_key: bytes | None = None
    gcs_passphrase_file: Path | None = None
    #: lockstep: (uav, t_s) of the agents the launcher kills at run time t_s (its faults):
    #: at the first tick at or after t_s the bridge publishes that tick's truth, then waits
    #: (at most LOSS_WAIT_S of wall time) for the agent's liveliness to end before it sends the
    #: tick's MAVLink, so the agent never starts that tick and every run loses it on the same
    #: tick as the harness does (`_await_losses`)
    await_losses: tuple[tuple[int, float], ...] = ()


#: MAVLink counters of packets the signing check refused
_SIGNING_REFUSALS = tuple(v.value for v in SignatureVerdict if v is not SignatureVerdict.OK)


def agent_host_for(template: str, uid: int) -> str:
    """The host of UAV uid's agent: `template` with ``{id}`` replaced (``uav{id}`` ->
    ``uav3``); a template without ``{id}`` is one host for every UAV."""
    return template.replace("{id}", str(uid))


def _is_ip_literal(host: str) -> bool:
    try:
        socket.inet_pton(socket.AF_INET, host)
    except OSError:
        try:
            socket.inet_pton(socket.AF_INET6, host)
        except OSError:
            return False
    return True


@dataclass
class UavLink:
    """Per-UAV state of the shell: MAVLink link, setpoints, failsafe, faults, counters."""

    uid: int
    endpoint: MavlinkEndpoint
    mode: codec.VehicleMode = codec.VehicleMode.BOOT
    timeouts: int = 0
    setpoints: int = 0  # accepted (parsed) setpoints
    setpoints_stale: int = 0  # lockstep: stamped for another tick
    rejected: collections.Counter[str] = field(default_factory=collections.Counter)
    pending: AccelSetpoint | ardupilot.AttitudeCommand | None = None  # lockstep: the setpoint of the current tick
    arduplane: bool = False  # the ArduPlane-like autopilot of a jsbsim plant (else the stand-in)
    last_sp_mono: float = 0.0  # wall (monotonic) time of the last setpoint (realtime)
    last_gps: GpsFix | None = None
    hb_alive: bool = False
    hb_losses: int = 0
    agent_host: str = LOOPBACK
    addr_known: bool = True  # False until agent_host first resolves (nothing is sent before)
    unresolved_sends: int = 0
    addr_changes: int = 0
    traffic_sent: int = 0  # ADSB_VEHICLE reports of the other vehicles sent to this agent


@dataclass
class _TickWait:
    ms: int
    pending: set[int]
    future: asyncio.Future[None]
    lost: set[int] = field(default_factory=set)


class _CsvWriter:
    """A CSV file written row by row, flushed at most every CSV_FLUSH_PERIOD_S."""

    def __init__(self, path: Path, header: str) -> None:
        self._f: TextIO | None = path.open("w", encoding="utf-8", newline="")
        self._f.write(header + "\n")
        self._f.flush()
        self._last_flush = time.monotonic()

    def row(self, text: str) -> None:
        if self._f is None:
            return
        self._f.write(text)
        now = time.monotonic()
        if now - self._last_flush >= CSV_FLUSH_PERIOD_S:
            self._f.flush()
            self._last_flush = now

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None




class Bridge:
    """The bridge process: `await Bridge(opts).run()` returns the exit code."""

    def __init__(self, opts: BridgeOptions) -> None:
        self.opts = opts
        sc = opts.scenario
        self.scenario = sc
        self.swarm = opts.swarm
        self.dt_s = 1.0 / sc.control_rate_hz
        self.steps = round(opts.duration_s / self.dt_s)
        self.lockstep = opts.clock == "lockstep"
        self.world = World(sc, seed=opts.seed, on_mode=self._on_mode)
        o = sc.origin
        self.origin = GeodeticOrigin(lat_deg=o.lat_deg, lon_deg=o.lon_deg, alt_m=o.alt_m)
        self.links: dict[int, UavLink] = {}
        self.node: ZenohNode | None = None
        self.acl: AclDenialCounter | None = None  # refusals of this node's access control (secure)
        self.gcs: GcsLink | None = None
        self.live: set[int] = set()
        # realtime: re-read when the run starts
        self.stamp0_s = 0.0 if self.lockstep else time.time() + opts.clock_offset_s
        self.t_s = 0.0  # current run time
        self.tick = 0
        self.started = False
        self.finished = False
        self.nondeterminism: list[str] = []
        self._losses_ahead: list[tuple[int, float]] = sorted(opts.await_losses, key=lambda ua: (ua[1], ua[0]))
        self._awaiting_loss: set[int] = set()  # the announced losses the current tick waits for
        self.live_at_start: list[int] = []
        self.liveliness_events: list[dict[str, Any]] = []
        self.sim_commands: list[dict[str, Any]] = []
        self.overruns = 0
        self.wall_start_s: float | None = None
        self.wall_end_s: float | None = None
        self._tick_ms = -1  # lockstep: round(t_k * 1000) of the batch sent last
        self._wait: _TickWait | None = None
        self._stop = asyncio.Event()
        self._rl = RateLimitedLog(log)
        self._truth_pubs: dict[int, Publisher] = {}
        self._obstacle_pubs: dict[str, Publisher] = {}
        self._clock_pub: Publisher | None = None
        self._truth_sched = RateSchedule(TRUTH_RATE_HZ)
        self._obstacle_sched = RateSchedule(OBSTACLE_RATE_HZ)
        self._csv_sched = RateSchedule(TRUTH_RATE_HZ)
        self._obstacles_dirty = False
        self._truth_csv: _CsvWriter | None = None
        self._obstacles_csv: _CsvWriter | None = None
        self._tasks: list[asyncio.Task[Any]] = []
        self._congestion: Literal["drop", "block"] = "block" if self.lockstep else "drop"
        n_s, n_a = split_loop_ticks(opts.loop_delay_ticks if self.lockstep else 0)
        self.traffic_broadcasts: collections.Counter[int] = collections.Counter()
        self.traffic_unencodable = 0
        self._sensor_lines: dict[int, DelayLine[list[Any]]] = {u: DelayLine(n_s) for u in self.world.ids}
        self._setpoint_lines: dict[int, DelayLine[AccelSetpoint]] = {u: DelayLine(n_a) for u in self.world.ids}

    # ---------------------------------------------------------------- clock helpers

    def stamp(self, t_s: float) -> float:
        """The run clock's stamp of run time t_s."""
        return self.stamp0_s + t_s

    def _boot_ms(self, t_s: float) -> int:
        """time_boot_ms of the messages to the agents (see the module doc)."""
        ms = round(self.stamp(t_s) * 1000.0)
        return ms if self.lockstep else ms % _UINT32_MOD

    # ---------------------------------------------------------------- lifecycle

    async def run(self) -> int:
        """Open everything, print the readiness line, run, close; the exit code."""
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, self._on_signal, sig)
        rc = 0
        try:
            sec = self.opts.security or NetSecurity.insecure(self.swarm)
            settings = sec.peer(pki.BRIDGE, listen=list(self.opts.listen), connect=list(self.opts.router))
            self.acl = sec.count_refusals()
            node = ZenohNode(settings, name="bridge")
            await node.open()
        except (NetError, ConfigError) as exc:
            print(f"zenflock-bridge: {exc}", file=sys.stderr)
            return 1
        self.node = node
        try:
            await self._open_links()
            self._declare_zenoh()
            self._open_files()
            print(f"{READY_LINE} swarm={self.swarm} clock={self.opts.clock} "
                  f"uavs={','.join(map(str, self.world.ids))} gcs_port={self.opts.gcs_port}", flush=True)
            log.info("bridge ready: %s, %d UAVs, %s, duration %.3g s, dt %.4g s",
                     self.scenario.name, len(self.world.ids), self.opts.clock, self.opts.duration_s, self.dt_s)
            self._tasks += [
                asyncio.create_task(self._heartbeat_loop(), name="heartbeats"),
                asyncio.create_task(self._status_loop(), name="status"),
            ]
            main = asyncio.create_task(self._main(), name="main")
            stop = asyncio.create_task(self._stop.wait(), name="stop")
            done, _ = await asyncio.wait({main, stop}, return_when=asyncio.FIRST_COMPLETED)
            for t in (main, stop):
                t.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await main
            if main in done and main.exception() is not None:
                exc = main.exception()
                log.error("bridge failed: %r", exc, exc_info=exc)
                rc = 1
        except ZenflockError as exc:
            print(f"zenflock-bridge: {exc}", file=sys.stderr)
            rc = 1
        finally:
            for t in self._tasks:
                t.cancel()
            for t in self._tasks:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await t
            self._finish_files()
            for link in self.links.values():
                link.endpoint.close()
            if self.gcs is not None:
                await self.gcs.aclose()
            await node.aclose()
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)
        return rc

    def _on_signal(self, sig: int) -> None:
        log.info("signal %d: stopping", sig)
        self._stop.set()

    async def _open_links(self) -> None:
        plan, key, bind = self.opts.plan, self.opts.signing_key, self.opts.mav_bind
        needs_lookup = False
        for uid in self.world.ids:
            host = agent_host_for(self.opts.agent_host, uid)
            literal = _is_ip_literal(host)
            ep = MavlinkEndpoint(
                local_addr=(bind, plan.vehicle_port(uid)),
                remote_addr=(host if literal else LOOPBACK, plan.agent_port(uid)),
                system_id=uid, component_id=COMP_AUTOPILOT,
                peer_system=uid, peer_component=COMP_ONBOARD,
                signing_key=key,
            )
            link = UavLink(uid=uid, endpoint=ep, agent_host=host, addr_known=literal,
                           arduplane=self.world.autopilot_kind[uid] == "arduplane")
            needs_lookup |= not literal
            ep.on_message = self._make_on_message(link)
            await ep.open()
            self.links[uid] = link
        gcs_host = self.opts.gcs_host
        if not _is_ip_literal(gcs_host):
            gcs_host = await self._lookup(gcs_host) or LOOPBACK
        self.gcs = GcsLink(
            autopilots=self._gcs_autopilots(), telemetry=self._gcs_telemetry, origin=self.origin,
            clock=lambda: self.t_s, gcs_addr=(gcs_host, self.opts.gcs_port),
            local_addr=(bind, self.opts.gcs_bind_port), extra_params=scenario_gcs_params(self.scenario),
            signing_key=self.opts.gcs_signing_key, on_accepted=self._on_gcs_accepted,
        )
        await self.gcs.open()
        self._log_gcs_setup()
        if needs_lookup:
            await self._resolve_agents()
            self._tasks.append(asyncio.create_task(self._resolve_loop(), name="resolve"))

    async def _lookup(self, host: str) -> str | None:
        """The IPv4 address of `host`, or None while it does not resolve."""
        try:
            infos = await asyncio.get_running_loop().getaddrinfo(
                host, None, family=socket.AF_INET, type=socket.SOCK_DGRAM)
        except (OSError, UnicodeError):
            return None
        return str(infos[0][4][0]) if infos else None

    async def _resolve_agents(self) -> None:
        for link in self.links.values():
            if _is_ip_literal(link.agent_host):
                continue
            addr = await self._lookup(link.agent_host)
            if addr is None:
                if link.addr_known:
                    self._rl.warning(f"resolve:{link.uid}", "uav %d: %s does not resolve; keeping %s",
                                     link.uid, link.agent_host, link.endpoint.remote_addr[0])
                continue
            old = link.endpoint.remote_addr
            new = (addr, old[1])
            if not link.addr_known or new != old:
                if link.addr_known:
                    link.addr_changes += 1
                log.info("uav %d: agent %s at %s:%d", link.uid, link.agent_host, *new)
                link.endpoint.remote_addr = new
                link.addr_known = True

    async def _resolve_loop(self) -> None:
        while True:
            await asyncio.sleep(AGENT_RESOLVE_PERIOD_S)
            await self._resolve_agents()

    def _declare_zenoh(self) -> None:
        node = self.node
        assert node is not None
        cc = self._congestion
        for uid in self.world.ids:
            self._truth_pubs[uid] = node.publisher(keys.sim_truth(self.swarm, uid), congestion=cc)
        self._clock_pub = node.publisher(keys.sim_clock(self.swarm), congestion=cc, priority=CLOCK_PRIORITY)
        node.declare_queryable(keys.sim_cmd(self.swarm), self._on_sim_cmd)
        node.liveliness_token(f"{keys.ROOT}/{self.swarm}/sim/alive")
        self._alive_sub = node.liveliness_subscribe(keys.all_alive(self.swarm), history=True)
        self._tasks.append(asyncio.create_task(self._liveliness_loop(), name="liveliness"))

    def _open_files(self) -> None:
        out = self.opts.out_dir
        if out is None:
            return
        out.mkdir(parents=True, exist_ok=True)
        self._truth_csv = _CsvWriter(out / "truth.csv", TRUTH_HEADER)
        self._obstacles_csv = _CsvWriter(out / "obstacles.csv", OBSTACLES_HEADER)

    def _finish_files(self) -> None:
        if self.wall_start_s is not None and self.wall_end_s is None:
            self.wall_end_s = time.monotonic()
        for w in (self._truth_csv, self._obstacles_csv):
            if w is not None:
                w.close()
        out = self.opts.out_dir
        summary = self.summary()
        log.info("bridge summary: ticks=%d t=%.3f s deterministic=%s rtf=%s timeouts=%s failsafe=%s",
                 summary["ticks"], summary["t_end_s"], summary["deterministic"], summary["rtf"],
                 summary["timeouts"], summary["failsafe_entries"])
        if out is not None:
            tmp = out / "bridge.json.tmp"
            tmp.write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n", encoding="utf-8")
            tmp.replace(out / "bridge.json")

    # ---------------------------------------------------------------- main sequence

    async def _main(self) -> None:
        await self._wait_for_agents()
        self.started = True
        self.wall_start_s = time.monotonic()
        for link in self.links.values():
            link.last_sp_mono = self.wall_start_s
            holding = self.world.autopilots[link.uid].failsafe
            self._set_mode(link, codec.VehicleMode.HOLD if holding else codec.VehicleMode.OFFBOARD)
        if self.lockstep:
            await self._run_lockstep()
        else:
            await self._run_realtime()
        self.finished = True
        self.wall_end_s = time.monotonic()
        wall = self.wall_end_s - self.wall_start_s
        log.info("run finished: %d ticks, %.3f s sim in %.3f s wall", self.tick, self.t_s, wall)
        if self.opts.exit_at_end:
            return
        await self._stop.wait()

    async def _wait_for_agents(self) -> None:
        """Until every scenario UAV's token is present and its heartbeat seen, bounded."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.opts.start_timeout_s
        want = set(self.world.ids)
        while True:
            ready = {uid for uid in want if uid in self.live and self.links[uid].endpoint.last_heartbeat is not None}
            if ready == want:
                break
            if loop.time() >= deadline:
                missing = sorted(want - ready)
                log.warning("start timeout (%.3g s): starting without %s", self.opts.start_timeout_s, missing)
                self.nondeterminism.append(f"start without agents {missing}")
                break
            await asyncio.sleep(0.02)
        self.live_at_start = sorted(uid for uid in self.live if uid in want)
        log.info("starting with live agents %s", self.live_at_start)

    # ---------------------------------------------------------------- lockstep

    async def _run_lockstep(self) -> None:
        dt = self.dt_s
        for k in range(self.steps + 1):
            t = k * dt
            self.tick, self.t_s = k, t
            self._start_tick(t)
            due = [uid for uid, at in self._losses_ahead if at <= t + 1e-9]
            self._publish_tick(k, t, every_tick=True, truth=bool(due))
            lost_before: set[int] = set()  # lost before this tick's wait: held from this tick
            if due:
                self._losses_ahead = [(u, at) for u, at in self._losses_ahead if u not in due]
                lost_before = {u for u in due if u in self.live}
                await self._await_losses(k, due)
                lost_before -= self.live
            if k == self.steps:
                break
            ms = round(t * 1000.0)
            wait_ids = {uid for uid in self.world.ids if uid in self.live}
            self._tick_ms = ms
            for link in self.links.values():
                link.pending = None
            self._wait = None
            fut: asyncio.Future[None] | None = None
            if wait_ids:
                fut = asyncio.get_running_loop().create_future()
                self._wait = _TickWait(ms, set(wait_ids), fut)
            for uid in self.world.ids:
                self._send_sensors(self.links[uid], t)
            self._send_traffic(t)  # in the batch of tick k: before its SYSTEM_TIME
            for uid in self.world.ids:
                self._send_system_time(self.links[uid], t)
            timed_out: set[int] = set()
            lost: set[int] = set(lost_before)
            if fut is not None:
                w = self._wait
                assert w is not None
                handle = asyncio.get_running_loop().call_later(self.opts.lockstep_timeout_s, _resolve, fut)
                try:
                    await fut
                finally:
                    handle.cancel()
                    self._wait = None
                timed_out, lost = set(w.pending), lost | set(w.lost)
                if timed_out:
                    self._note_nondeterminism(f"lockstep timeout at tick {k} for {sorted(timed_out)}")
            else:
                await asyncio.sleep(0)  # a yield, not a delay: let the other tasks run
            self._apply_lockstep(t, timed_out, lost)
            self.world.step(dt)
        self._tick_ms = -1

    async def _await_losses(self, k: int, uids: list[int]) -> None:
        """Lockstep tick k, its truth published, its MAVLink not yet sent: wait until the
        agents of `uids` (killed by the launcher on seeing this tick's truth) are no longer
        live, at most LOSS_WAIT_S of wall time (then noted as nondeterminism and flown on).
        A loss seen in this wait falls on its announced tick in every run: not nondeterminism."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + LOSS_WAIT_S
        self._awaiting_loss = set(uids)
        try:
            while any(u in self.live for u in uids):
                if loop.time() >= deadline:
                    still = sorted(u for u in uids if u in self.live)
                    log.warning("tick %d: agent(s) %s still live %.0f s after their loss was due", k, still,
                                LOSS_WAIT_S)
                    self._note_nondeterminism(f"agent(s) {still} not lost at tick {k} as announced")
                    return
                await asyncio.sleep(0.001)
        finally:
            self._awaiting_loss = set()

    def _apply_lockstep(self, t: float, timed_out: set[int], lost: set[int]) -> None:
        setpoints = {}
        for uid in self.world.ids:
            link = self.links[uid]
            sp, link.pending = link.pending, None
            setpoints[uid] = self._setpoint_lines[uid].step(sp)  # the delay model (0 ticks: as is)
            if uid in timed_out:
                link.timeouts += 1
        self.world.apply_setpoints(t, setpoints, timed_out=timed_out, lost=lost,
                                   timeout_s=self.opts.lockstep_timeout_s)

    def _send_system_time(self, link: UavLink, t: float) -> None:
        self._send(link, system_time(t, unix_usec=time.time_ns() // 1000))

    # ---------------------------------------------------------------- realtime

    async def _run_realtime(self) -> None:
        loop = asyncio.get_running_loop()
        dt = self.dt_s
        self.stamp0_s = time.time() + self.opts.clock_offset_s
        t0 = loop.time()  # time.monotonic(), as link.last_sp_mono
        k = 0
        t = 0.0
        while True:
            self.tick, self.t_s = k, t
            self._start_tick(t)
            now = loop.time()
            for link in self.links.values():
                if now - link.last_sp_mono > OFFBOARD_LOSS_S:
                    self.world.hold(link.uid, f"no setpoint for {now - link.last_sp_mono:.3g} s")
            self._publish_tick(k, t, every_tick=False)
            if k >= self.steps:
                break
            for uid in self.world.ids:
                self._send_sensors(self.links[uid], t)
            self._send_traffic(t)
            # next deadline; when late by more than 2 periods, catch up in one longer step
            k_next = k + 1
            delay = t0 + k_next * dt - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            else:
                behind = math.floor((loop.time() - t0) / dt)
                if behind > k_next + 1:
                    self.overruns += 1
                    k_next = min(behind, self.steps)
                await asyncio.sleep(0)
            step_dt = (k_next - k) * dt
            self.world.step(step_dt)
            k = k_next
            t = k * dt

    # ---------------------------------------------------------------- per tick output

    def _publish_tick(self, k: int, t: float, *, every_tick: bool, truth: bool = False) -> None:
        """Tick k's obstacles, ClockTick, truth (TRUTH_RATE_HZ, or `truth`: this tick's
        anyway) and truth.csv row."""
        stamp = self.stamp(t)
        obstacles = self.world.live_obstacles(t)
        if every_tick or self._obstacles_dirty or self._obstacle_sched.due(t):
            self._obstacles_dirty = False
            for ob in obstacles:
                self._publish_obstacle(ob, stamp)
        if self.lockstep and self._clock_pub is not None:
            self._put(self._clock_pub, msgs.ClockTick(tick=k, stamp_s=stamp, dt_s=self.dt_s,
                                                      obstacles=len(obstacles) if every_tick else None))
        states = {uid: self.world.truth(uid, t) for uid in self.world.ids}
        if self._truth_sched.due(t) or truth:
            for uid, ks in states.items():
                st = self.world.airframes[uid].state
                self._put(self._truth_pubs[uid], msgs.Truth(
                    uav_id=uid, stamp_s=stamp, x_m=ks.x_m, y_m=ks.y_m, h_m=ks.h_m,
                    vx_mps=ks.vx_mps, vy_mps=ks.vy_mps, vh_mps=ks.vh_mps,
                    heading_deg=wrap_deg_360(st.heading_deg), airspeed_mps=st.airspeed_mps,
                    flight_path_deg=st.flight_path_deg))
        if (every_tick or self._csv_sched.due(t)) and self._truth_csv is not None:
            self._truth_csv.row(self.world.truth_rows(t, stamp))
            if self._obstacles_csv is not None and obstacles:
                self._obstacles_csv.row(obstacle_rows(obstacles, stamp))

    def _publish_obstacle(self, ob: Obstacle, stamp: float) -> None:
        pub = self._obstacle_pubs.get(ob.oid)
        if pub is None:
            assert self.node is not None
            # the clock's priority: a ClockTick never overtakes the obstacle samples (and the
            # deletes) of its tick, so a lockstep agent that has ClockTick k has them too
            pub = self.node.publisher(keys.sim_obstacle(self.swarm, ob.oid), congestion=self._congestion,
                                      priority=CLOCK_PRIORITY)
            self._obstacle_pubs[ob.oid] = pub
        self._put(pub, msgs.replace(msgs.from_obstacle(ob), stamp_s=stamp))

    def _put(self, pub: Publisher, msg: msgs.Message) -> None:
        try:
            pub.put(msgs.encode(msg))
        except (NetError, SchemaError) as exc:
            self._rl.warning(f"put:{pub.key}", "cannot publish on %s: %s", pub.key, exc)

    def _send(self, link: UavLink, msg: Any) -> bool:
        """Send msg to link's agent; False if it could not go out."""
        if not link.addr_known:
            link.unresolved_sends += 1
            return False
        try:
            link.endpoint.send(msg)
        except ZenflockError as exc:
            self._rl.warning(f"send:{link.uid}", "uav %d: cannot send %s: %s", link.uid, msg.get_type(), exc)
            return False
        return True

    def _send_sensors(self, link: UavLink, t: float) -> None:
        """The sensor messages of link.uid due at t (HIL_GPS, ALTITUDE, ATTITUDE, VFR_HUD:
        `autopilot_mav.sensor_messages`, as the harness builds them)."""
        uid = link.uid
        try:
            if link.arduplane:  # what an ArduPlane sends its companion computer
                batch, gps = arduplane_sensor_messages(self.world, uid, t, stamp_s=self.stamp(t),
                                                       boot_s=self._boot_ms(t) / 1000.0, origin=self.origin,
                                                       last_fix=link.last_gps)
            else:
                batch, gps = sensor_messages(self.world, uid, t, stamp_s=self.stamp(t),
                                             boot_s=self._boot_ms(t) / 1000.0, origin=self.origin)
        except SchemaError as exc:  # a value out of a MAVLink field's range
            self._rl.warning(f"sensor:{uid}", "uav %d: cannot encode a sensor message: %s", uid, exc)
            batch, gps = [], None
        if gps is not None:
            link.last_gps = gps
        with link.endpoint.batch():  # the tick's messages in one datagram
            for msg in self._sensor_lines[uid].step(batch) or ():  # the delay model (0 ticks: as is)
                self._send(link, msg)

    def _send_traffic(self, t: float) -> None:
        """Every airframe's broadcast due at t (ascending id, dead agents' airframes too)
        as ADSB_VEHICLE to every other vehicle's agent, as its autopilot forwards what its
        ADS-B receiver hears. Not delayed by the delay model (as in the harness)."""
        for rep in self.world.traffic(t):
            self.traffic_broadcasts[rep.uav_id] += 1
            try:
                ((_, msg),) = traffic_messages([rep], self.origin)
            except SchemaError as exc:  # a value out of a MAVLink field's range
                self.traffic_unencodable += 1
                self._rl.warning(f"traffic:{rep.uav_id}", "uav %d: cannot encode its broadcast: %s", rep.uav_id, exc)
                continue
            for uid in self.world.ids:
                if uid != rep.uav_id:
                    link = self.links[uid]
                    link.traffic_sent += self._send(link, msg)

    # ---------------------------------------------------------------- MAVLink input

    def _make_on_message(self, link: UavLink) -> Callable[[Any], None]:
        def on_message(m: Any) -> None:
            mtype = m.get_type()
            if link.arduplane:
                if mtype == "SET_ATTITUDE_TARGET":
                    self._on_setpoint(link, m)
                elif mtype in ardupilot.DISPATCH_MESSAGES:  # guided commands, mode changes: as ArduPlane
                    for reply in self.world.autopilot_message(link.uid, m, self.t_s):
                        self._send(link, reply)
                elif mtype == "SET_POSITION_TARGET_LOCAL_NED":
                    link.rejected["ignored_accel_setpoint"] += 1  # ArduPlane ignores acceleration setpoints
                elif mtype not in ("HEARTBEAT", "SYSTEM_TIME"):
                    link.rejected[f"unexpected_{mtype.lower()}"] += 1
                return
            if mtype == "SET_POSITION_TARGET_LOCAL_NED":
                self._on_setpoint(link, m)
            elif mtype in ("HEARTBEAT", "SYSTEM_TIME"):
                pass  # heartbeats are tracked by the endpoint
            elif mtype == "SET_ATTITUDE_TARGET":
                link.rejected["unsupported_attitude_target"] += 1
                self._rl.warning(f"att:{link.uid}", "uav %d: SET_ATTITUDE_TARGET is not supported by the stand-in", link.uid)
            else:
                link.rejected[f"unexpected_{mtype.lower()}"] += 1
        return on_message

    def _on_setpoint(self, link: UavLink, m: Any) -> None:
        try:
            sp = autopilot_input(self.world, link.uid, m)
        except SchemaError as exc:
            link.rejected[f"bad_setpoint:{getattr(exc, 'field', '?')}"] += 1
            self._rl.warning(f"sp:{link.uid}", "uav %d: setpoint rejected: %s", link.uid, exc)
            return
        link.setpoints += 1
        if not self.started or self.finished:
            return
        if self.lockstep:
            if m.time_boot_ms != self._tick_ms:
                link.setpoints_stale += 1
                return
            link.pending = sp
            w = self._wait
            if w is not None and link.uid in w.pending:
                w.pending.discard(link.uid)
                if not w.pending:
                    _resolve(w.future)
            return
        link.last_sp_mono = time.monotonic()
        self.world.command(link.uid, sp, self.t_s)

    # ---------------------------------------------------------------- failsafe

    def _on_mode(self, uid: int, holding: bool, reason: str) -> None:
        """The world's autopilot of uid entered or left its hold: log it, tell the agent."""
        link = self.links.get(uid)
        if holding:
            tgt = self.world.airframes[uid].autopilot.hold_target
            log.warning("uav %d: failsafe hold at t=%.3f s (%s); holding heading %.1f deg, h %.1f m, V %.1f m/s",
                        uid, self.t_s, reason, *(tgt or (0.0, 0.0, 0.0)))
        else:
            log.info("uav %d: setpoints again at t=%.3f s: offboard", uid, self.t_s)
        if link is not None:
            self._set_mode(link, codec.VehicleMode.HOLD if holding else codec.VehicleMode.OFFBOARD)

    def _set_mode(self, link: UavLink, mode: codec.VehicleMode) -> None:
        if link.mode == mode:
            return
        link.mode = mode
        if link.endpoint.is_open:  # tell the agent (and a GCS) at once
            self._send(link, self._vehicle_heartbeat(link))

    def _vehicle_heartbeat(self, link: UavLink) -> Any:
        """The autopilot's HEARTBEAT: the stand-in's (generic, its VehicleMode) or, for an
        ArduPlane, ArduPlane's (fixed wing, ArduPilot, its mode number and armed state)."""
        if link.arduplane:
            ap = self.world.airframes[link.uid].autopilot
            return ardupilot.build_plane_heartbeat(int(ap.mode), armed=ap.armed)
        return codec.build_vehicle_heartbeat(link.mode)

    # ---------------------------------------------------------------- faults

    def _start_tick(self, t: float) -> None:
        """Start of the tick of t: the world's faults that end, its sim commands due."""
        for uid, kind in self.world.apply_due(t):
            log.info("uav %d: fault %s ended at t=%.3f s", uid, kind, t)

    # ---------------------------------------------------------------- sim/cmd

    async def _on_sim_cmd(self, _key: str, payload: bytes) -> bytes:
        """sim/cmd through the world's command path (zenflock.command_path): executed at
        once, or with effective_s (schema /2) on the first tick at or after it."""
        stamp = self.stamp(self.t_s)

        def reply(seq: int, accepted: bool, reason: str, duplicate: bool, extra: Any) -> bytes:
            if not accepted:
                self._rl.warning("simcmd", "sim/cmd seq %d: refused: %s", seq, reason)
            return encode_sim_reply(stamp, seq, accepted, reason, duplicate, extra)

        return self.world.serve(payload, now_s=self.t_s, monotonic_s=time.monotonic(), reply=reply,
                                on_applied=self._sim_applied)

    def _sim_applied(self, cmd: msgs.SimCommand, out: tuple) -> None:
        """A sim command was executed by the world: publish or delete what it changed."""
        accepted, reason, _ = out
        if accepted and cmd.action == "add_obstacle":
            self._obstacles_dirty = True
        elif accepted and cmd.action == "remove_obstacle":
            assert cmd.oid is not None
            pub = self._obstacle_pubs.pop(cmd.oid, None)
            if pub is not None:
                try:
                    pub.delete()
                except NetError as exc:
                    log.warning("delete on %s failed: %s", pub.key, exc)
                pub.close()
        self.sim_commands.append({"seq": cmd.seq, "sender": cmd.sender, "action": cmd.action,
                                  "tick": self.tick, "t_s": self.world.tick_t, "accepted": accepted,
                                  "reason": reason})
        (log.info if accepted else log.warning)("sim/cmd seq %d %s from %r at t=%.3f s: %s (%s)", cmd.seq,
                                                cmd.action, cmd.sender, self.world.tick_t,
                                                "accepted" if accepted else "rejected", reason)

    # ---------------------------------------------------------------- liveliness

    async def _liveliness_loop(self) -> None:
        async for ev in self._alive_sub:
            try:
                uid = keys.uav_id_from_key(ev.key)
            except SchemaError:
                self._rl.warning("alive-key", "liveliness: ignoring key %s", ev.key)
                continue
            if uid not in self.links:
                continue
            if ev.kind == "put":
                if uid in self.live:
                    continue
                self.live.add(uid)
                log.info("agent %d is live", uid)
            else:
                self.live.discard(uid)
                log.warning("agent %d lost (liveliness token gone) at t=%.3f s", uid, self.t_s)
                w = self._wait
                if w is not None and uid in w.pending:
                    w.pending.discard(uid)
                    w.lost.add(uid)
                    if not w.pending:
                        _resolve(w.future)
            if self.started and not self.finished:
                self.liveliness_events.append({"uav_id": uid, "kind": ev.kind, "tick": self.tick, "t_s": self.t_s})
                if not (ev.kind == "delete" and uid in self._awaiting_loss):  # an announced loss, on its tick
                    self._note_nondeterminism(f"agent {uid} liveliness {ev.kind} at tick {self.tick}")

    def _note_nondeterminism(self, reason: str) -> None:
        if len(self.nondeterminism) < 100:
            self.nondeterminism.append(reason)

    # ---------------------------------------------------------------- background loops

    async def _heartbeat_loop(self) -> None:
        while True:
            for link in self.links.values():
                self._send(link, self._vehicle_heartbeat(link))
            await asyncio.sleep(HEARTBEAT_PERIOD_S)

    # -- the GCS link (sim_bridge.gcs_link): what it shows and what it may command

    def _gcs_autopilots(self) -> dict[int, Any]:
        """The GCS link's vehicles: an ArduPlane UAV's own ArduPlaneAutopilot (a GCS may
        change its mode and give it guided commands, as the agent can); the stand-in as a
        ReadOnlyPlane showing its mode as ArduPlane's (STAND_IN_PLANE_MODES), refusing every
        command (its agent's setpoints are all it flies)."""
        out: dict[int, Any] = {}
        for uid, link in self.links.items():
            if link.arduplane:
                out[uid] = self.world.airframes[uid].autopilot
            else:
                out[uid] = ReadOnlyPlane(lambda link=link: STAND_IN_PLANE_MODES[link.mode])
        return out

    def _gcs_telemetry(self, uid: int) -> GcsTelemetry | None:
        """UAV uid as the GCS link shows it now: the world's truth stamped with the run time,
        its attitude and heading rate, airspeed (and an ArduPlane's throttle), the link's
        last GPS fix (GPS unhealthy in a dropout), the scenario's geofence (the horizontal
        circle safety.geofence_radius_m about the origin, as the agents enforce it) and the
        stand-in's failsafe hold."""
        link = self.links.get(uid)
        if link is None:
            return None
        t = self.t_s
        st = self.world.airframes[uid].state
        ks = dataclasses.replace(self.world.truth(uid, t), stamp_s=t)
        roll, pitch = self.world.roll_pitch_rad(uid)
        throttle = 100.0 * self.world.airframes[uid].autopilot.surfaces.throttle if link.arduplane else 0.0
        return GcsTelemetry(
            state=ks, heading_deg=st.heading_deg, roll_rad=roll, pitch_rad=pitch,
            yaw_rate_rps=math.radians(self.world.heading_rate_dps[uid]), airspeed_mps=st.airspeed_mps,
            throttle_pct=throttle, gps=link.last_gps, gps_ok=self.world.sensors[uid].gps_available(t),
            inside_fence=math.hypot(ks.x_m, ks.y_m) <= self.scenario.safety.geofence_radius_m,
            failsafe=self.world.autopilots[uid].failsafe, flying=True)

    def _on_gcs_accepted(self, uid: int, what: str) -> None:
        """An autopilot took a GCS command: logged; a lockstep run is no longer reproducible
        (the command came at a wall-clock moment)."""
        log.info("uav %d: GCS command %s accepted at t=%.3f s", uid, what, self.t_s)
        if self.lockstep and self.started and not self.finished:
            self._note_nondeterminism(f"GCS command {what} to uav {uid} at tick {self.tick}")

    def _log_gcs_setup(self) -> None:
        """How a GCS joins: where the stream goes, the link's own port, and the signing."""
        gcs = self.gcs
        assert gcs is not None
        (dhost, dport), (bhost, bport) = gcs.gcs_addr or ("-", 0), gcs.bound_addr
        log.info("GCS link: streaming every vehicle to %s:%d (a GCS listens there: MAVProxy --master=udpin:%s:%d); "
                 "answering from %s:%d (a GCS that connects out sends there: --master=udpout:%s:%d)",
                 dhost, dport, dhost, dport, bhost, bport, bhost, bport)
        if gcs.signing:
            log.info("GCS link: MAVLink 2 signed with sha256 of the passphrase in %s; in MAVProxy: "
                     "`signing key <passphrase>` and `set allow_unsigned 0` (or the line 'udpin:%s:%d <passphrase>' "
                     "in ~/.mavproxy/signing.keys); unsigned or wrongly signed packets are dropped and counted",
                     self.opts.gcs_passphrase_file or "the passphrase file", dhost, dport)
        else:
            log.warning("GCS link: UNSIGNED (--insecure): whoever reaches %s:%d may change an ArduPlane's mode",
                        bhost, bport)

    async def _status_loop(self) -> None:
        last_tick, last_wall = 0, time.monotonic()
        while True:
            await asyncio.sleep(STATUS_PERIOD_S)
            for link in self.links.values():
                alive = link.endpoint.peer_alive()
                if alive != link.hb_alive:
                    if alive:
                        log.info("uav %d: agent heartbeat seen", link.uid)
                    elif link.endpoint.last_heartbeat is not None:
                        link.hb_losses += 1
                        log.warning("uav %d: agent heartbeat lost (last %.2g s ago)", link.uid,
                                    link.endpoint.heartbeat_age_s() or 0.0)
                    link.hb_alive = alive
            now = time.monotonic()
            rate = (self.tick - last_tick) / max(now - last_wall, 1e-9)
            last_tick, last_wall = self.tick, now
            state = "waiting for agents" if not self.started else ("finished" if self.finished else "running")
            refused = {u: {k: v for k, v in li.endpoint.counters.items() if k in _SIGNING_REFUSALS and v}
                       for u, li in self.links.items()}
            log.info("%s: t=%.2f s tick=%d (%.0f ticks/s) live=%s hb=%s hold=%s timeouts=%s mavlink_refused=%s",
                     state, self.t_s, self.tick, rate, sorted(self.live),
                     [u for u, li in self.links.items() if li.hb_alive],
                     [u for u, ap in self.world.autopilots.items() if ap.failsafe],
                     {u: li.timeouts for u, li in self.links.items() if li.timeouts},
                     {u: r for u, r in refused.items() if r})

    # ---------------------------------------------------------------- report

    def summary(self) -> dict[str, Any]:
        """bridge.json: clock, ticks, determinism, per-UAV counters, timing."""
        wall = None
        if self.wall_start_s is not None:
            wall = (self.wall_end_s or time.monotonic()) - self.wall_start_s
        rtf = (self.t_s / wall) if wall and wall > 0 else None
        timeouts = {str(u): li.timeouts for u, li in self.links.items()}
        deterministic = self.lockstep and self.started and not self.nondeterminism
        return {
            "schema": "zenflock.BridgeSummary/1",
            "scenario": self.scenario.name,
            "swarm": self.swarm,
            "clock": self.opts.clock,
            "seed": self.opts.seed,
            "dt_s": self.dt_s,
            "duration_s": self.opts.duration_s,
            "stamp0_s": self.stamp0_s,
            "started": self.started,
            "finished": self.finished,
            "ticks": self.tick,
            "t_end_s": self.t_s,
            "deterministic": deterministic,
            "nondeterminism": self.nondeterminism if self.lockstep else ["realtime clock"],
            "live_at_start": self.live_at_start,
            "liveliness_events": self.liveliness_events,
            "lockstep_timeout_s": self.opts.lockstep_timeout_s,
            "timeouts": timeouts,
            "failsafe_entries": {str(u): ap.failsafe_entries for u, ap in self.world.autopilots.items()},
            "holding_at_end": [u for u, ap in self.world.autopilots.items() if ap.failsafe],
            "setpoints_received": {str(u): li.setpoints for u, li in self.links.items()},
            "setpoints_applied": {str(u): ap.setpoints_applied for u, ap in self.world.autopilots.items()},
            "setpoints_stale": {str(u): li.setpoints_stale for u, li in self.links.items()},
            "setpoints_ignored": {str(u): ap.setpoints_ignored for u, ap in self.world.autopilots.items()},
            "rejected": {str(u): dict(li.rejected) for u, li in self.links.items()},
            # the ArduPlane-like autopilots: mode, what they took and refused (dispatch outcomes)
            "arduplane": {str(u): {"mode": self.world.airframes[u].autopilot.mode.name,
                                   "autopilot": dict(self.world.airframes[u].autopilot.counters),
                                   "dispatched": dict(self.world.dispatched[u])}
                          for u, li in self.links.items() if li.arduplane},
            # ADSB_VEHICLE: reports sent to each agent (the others' broadcasts), broadcasts per airframe
            "traffic_reports_sent": {str(u): li.traffic_sent for u, li in self.links.items()},
            "traffic_broadcasts": {str(u): self.traffic_broadcasts[u] for u in self.world.ids},
            "traffic_unencodable": self.traffic_unencodable,
            "heartbeat": {str(u): {"peer_alive": li.endpoint.peer_alive(), "losses": li.hb_losses,
                                   "age_s": li.endpoint.heartbeat_age_s()} for u, li in self.links.items()},
            "mavlink": {str(u): dict(li.endpoint.counters) for u, li in self.links.items()},
            "agent_addresses": {str(u): {"host": li.agent_host, "addr": li.endpoint.remote_addr[0],
                                         "known": li.addr_known, "changes": li.addr_changes,
                                         "unresolved_sends": li.unresolved_sends}
                                for u, li in self.links.items()},
            # the GCS link: bound/destination addresses, signing, counters, command outcomes, peers
            "gcs_mavlink": self.gcs.summary() if self.gcs is not None else {},
            "signing": self.opts.signing_key is not None,
            "zenoh": self.node.counters if self.node is not None else {},
            "zenoh_security": security_report(self.opts.security, self.acl),
            "sim_commands": self.sim_commands[-200:],
            "sim_commands_rate_limited": self.world.commands.bucket.refused,
            "realtime_overruns": self.overruns,
            "wall_time_s": wall,
            "rtf": rtf,
            "ticks_per_s": (self.tick / wall) if wall and wall > 0 else None,
        }


def _resolve(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)
