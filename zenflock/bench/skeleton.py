"""The transport floor of a swarm run (issue 15): `zenflock up`'s processes and traffic with
zenflock's computation taken out.

A skeleton run starts the processes a real run starts, on loopback:

- the router: the project's own launcher (``python -m zenflock.net.router``, the same
  config, mutual TLS and access control as `zenflock up` gives it);
- one bridge-like peer (identity ``bridge``), N agent-like peers (``uav<k>``), each agent
  with one UDP socket pair to the bridge on the run's port plan (`zenflock.mav.ports`);
- a recorder-like client (``observer``) subscribed to ``zenflock/<swarm>/**`` (as the
  recorder), storing every payload (appends its bytes to a bytearray) and polling
  ``uav/*/status`` once a second, as the recorder does;
- a ground-like client (``gcs``): the ground station that `zenflock up` runs in the
  launcher (subscribed to states, truth, obstacles, leader announcements and liveliness,
  holding a ground-link token); `ground=False` leaves it out.

Every Zenoh node is opened as the real ones are: `NetSecurity` settings (secure: the keys
`zenflock keys init` makes, `pki.init_keys`; the swarm's ACL; the log tap counting ACL
refusals at the peers and the router), `zenflock.net.node.ZenohNode`, its `Subscription`
queues, publishers with the real QoS (lockstep: congestion block; the clock and obstacles
on interactive_high), the same liveliness tokens and subscribers, the same queryables.
Payloads are opaque bytes of the real sizes whose first 4 bytes are the tick (uint32 LE):
nothing is encoded or decoded but that tick.

Lockstep tick k (dt = 20 ms), what each process does:

- bridge: puts the tick's obstacles (one per obstacle of the scenario `swarm.lockstep`
  flies: 1 in `default`, 0 in `v10` and generated V's), a ClockTick-sized payload on
  ``sim/clock`` and, at 20 Hz of sim time, a Truth-sized payload per UAV on
  ``sim/truth/<k>``; then to each agent the tick's sensor batch as one datagram (when the
  tick has sensor data: 6 ticks of 10), each airframe's 1 Hz ADSB_VEHICLE to every other
  agent (one datagram each) and a SYSTEM_TIME datagram that closes the tick; then it waits
  (one future, bounded by `lockstep_timeout_s`) for the setpoint of tick k from every agent.
- agent: on the SYSTEM_TIME datagram it puts a State-sized payload on ``uav/<k>/state``,
  waits (the real agent's barrier: an Event woken by its state and clock subscriptions,
  bounded) until it holds tick k's states from every other agent and tick k's ClockTick
  (taking the obstacle samples queued before it, as the agent does), then sends one
  setpoint datagram; heartbeats at 1 Hz both ways.
- recorder and ground: receive and store / count.

Realtime: the same processes on wall-clock timers at `rate_hz` (default 20 Hz, the rate of
`swarm.realtime`'s runs): the bridge sends each agent its sensor batch every tick and the
1 Hz ADSB_VEHICLE reports, puts truth at 20 Hz; each agent sends a setpoint every tick,
puts its state at `state_rate_hz` with an HLC stamp, receives every other agent's state,
and probes every live peer's ``uav/<k>/clock`` queryable once a second (the two-way clock
offset of the real agent).

Sizes (bytes, `SIZES`) were measured once from real runs on 2026-12-16 (`zenflock up
--clock lockstep --duration 5`, default scenario, secure and --insecure; `zenflock up
--uavs 11 --clock realtime` for the realtime figures): the MAVLink ones from the agents'
tlogs (packets grouped per tick by SYSTEM_TIME, signed packets 13 bytes longer), the Zenoh
ones (medians) from run.mcap. They are constants here: a skeleton run does not need a real
run first.

Two UDP transports (`mav`): "udp", plain asyncio DatagramProtocol sockets carrying
datagrams of those sizes (the floor); "mavlink", the project's `MavlinkEndpoint` (signed
in secure runs, with the swarm's mavlink.key) carrying the same pymavlink messages built
with pymavlink's own encoders and parsed by the endpoint: the difference is what MAVLink
itself costs.

What is measured: the CPU seconds (utime + stime, /proc/<pid>/stat) of every process,
router included, between two samples taken `warmup_s` after the start and `duration_s`
later; at each sample the bridge and the agents are sent SIGUSR1 and note their tick
counters (CLOCK_MONOTONIC, common to all processes), so the ticks of the window are the
bridge's own. Lockstep: CPU ms per tick (total and per role), ticks per wall second and
simulated s per wall s (ticks/s x dt). Realtime: CPU ms per agent-second (all processes /
(window x N)), per role, and the agents' missed ticks. `bare_interpreter` is the floor of
the floor: N Python processes that only run an asyncio loop with a timer.

Not reproduced (zenflock's own work): the plant, the estimator and control law, JSON
encode/decode, the tlogs, truth.csv, the MCAP file, the bridge's GCS stream (1 Hz
heartbeats per vehicle to a port nobody listens on), the fork server. Where the skeleton's
shell differs from the real one it is the cheaper way: the realtime loops sleep with
`asyncio.sleep` (the agent's waits on its stop event with a timeout), and an agent sends its
first heartbeat only once it sees every other agent's token (so the bridge, which starts on
the heartbeats, starts on a complete mesh; start-up is outside the window anyway).
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import contextlib
import dataclasses
import json
import math
import os
import select
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from zenflock.bench.measure import CpuWindow, free_tcp_port, machine, proc_cpu_s
from zenflock.mav.ports import COMP_AUTOPILOT, COMP_ONBOARD, PortPlan

SWARM = "demo"
LOCKSTEP_RATE_HZ = 50.0
REALTIME_RATE_HZ = 20.0  # swarm.realtime's control and state rate
TRUTH_RATE_HZ = 20.0
TRANSPONDER_RATE_HZ = 1.0
HEARTBEAT_PERIOD_S = 1.0
STATUS_POLL_PERIOD_S = 1.0
CLOCK_PROBE_PERIOD_S = 1.0
LOCKSTEP_TIMEOUT_S = 2.0
START_TIMEOUT_S = 60.0
MAV_MODES = ("udp", "mavlink")

_TICK = struct.Struct("<I")
# raw-UDP datagram kinds (first byte), then the tick (uint32 LE), then padding
_SENSORS, _SYSTEM_TIME, _ADSB, _HEARTBEAT, _SETPOINT = b"S", b"T", b"A", b"H", b"P"
_DGRAM = struct.Struct("<cI")


@dataclasses.dataclass(frozen=True)
class WireSizes:
    """Bytes per message on the wire (module doc: where they come from)."""

    state: int
    clock_tick: int
    obstacle: int
    truth: int
    status: int
    clock_probe: int  # the query's payload ({"t1_s": ...})
    clock_pong: int
    #: the sensor batch datagram of tick k is sensor_batches[k % len]; 0 = no datagram
    sensor_batches: tuple[int, ...]
    system_time: int
    setpoint: int
    adsb: int
    heartbeat: int


#: (clock, secure) -> sizes. Lockstep: GPS 10 Hz, baro and heading 25 Hz at 50 Hz ticks;
#: realtime: the same sensors at 20 Hz ticks (GPS every other tick).
SIZES: dict[tuple[str, bool], WireSizes] = {
    ("lockstep", True): WireSizes(state=491, clock_tick=71, obstacle=179, truth=321, status=631, clock_probe=27,
                                  clock_pong=99, sensor_batches=(212, 0, 151, 0, 151, 61, 151, 0, 151, 0),
                                  system_time=34, setpoint=78, adsb=62, heartbeat=34),
    ("lockstep", False): WireSizes(state=491, clock_tick=71, obstacle=179, truth=321, status=631, clock_probe=27,
                                   clock_pong=99, sensor_batches=(160, 0, 112, 0, 112, 48, 112, 0, 112, 0),
                                   system_time=21, setpoint=65, adsb=49, heartbeat=21),
    ("realtime", True): WireSizes(state=505, clock_tick=71, obstacle=179, truth=335, status=1435, clock_probe=27,
                                  clock_pong=99, sensor_batches=(212, 151), system_time=34, setpoint=78,
                                  adsb=62, heartbeat=34),
    ("realtime", False): WireSizes(state=505, clock_tick=71, obstacle=179, truth=335, status=1435, clock_probe=27,
                                   clock_pong=99, sensor_batches=(160, 112), system_time=21, setpoint=65,
                                   adsb=49, heartbeat=21),
}


def payload(tick: int, size: int) -> bytes:
    """`size` bytes whose first 4 are the tick."""
    return _TICK.pack(tick & 0xFFFFFFFF) + bytes(max(0, size - _TICK.size))


def tick_of(data: bytes) -> int:
    return int(_TICK.unpack_from(data)[0])


def lockstep_obstacles(n: int) -> int:
    """Obstacles of the scenario `swarm.lockstep(n)` flies: `default` (3 UAVs) has one,
    `v10` and the generated V's none."""
    return 1 if n == 3 else 0


class RateDue:
    """True once per due instant j / rate_hz of the run time (at most once per call)."""

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self._next = 0

    def due(self, t_s: float) -> bool:
        if t_s * self.rate_hz + 1e-9 >= self._next:
            self._next = math.floor(t_s * self.rate_hz + 1e-9) + 1
            return True
        return False


# =========================================================================== UDP links

class _RawProtocol(asyncio.DatagramProtocol):
    def __init__(self, on_datagram: Callable[[bytes], None]) -> None:
        self.on_datagram = on_datagram
        self.errors = 0

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.on_datagram(data)

    def error_received(self, exc: Exception) -> None:
        self.errors += 1


class RawLink:
    """One end of a UAV's UDP link, plain asyncio: datagrams of the real sizes.

    `on_event(kind, tick)` gets b"T" (SYSTEM_TIME), b"P" (setpoint), b"H" (heartbeat) and
    the other kinds; the first 5 bytes say which and the tick, the rest is padding."""

    def __init__(self, *, local: tuple[str, int], remote: tuple[str, int], sizes: WireSizes,
                 on_event: Callable[[bytes, int], None]) -> None:
        self.local, self.remote, self.sizes = local, remote, sizes
        self.on_event = on_event
        self.transport: asyncio.DatagramTransport | None = None
        self.tx = 0
        self.rx = 0
        self._pads: dict[int, bytes] = {}

    async def open(self) -> RawLink:
        loop = asyncio.get_running_loop()
        self.transport, _ = await loop.create_datagram_endpoint(lambda: _RawProtocol(self._on_datagram),
                                                                local_addr=self.local)
        return self

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()

    def _on_datagram(self, data: bytes) -> None:
        self.rx += 1
        if len(data) >= _DGRAM.size:
            kind, tick = _DGRAM.unpack_from(data)
            self.on_event(kind, tick)

    def _send(self, kind: bytes, tick: int, size: int) -> None:
        pad = self._pads.get(size)
        if pad is None:
            pad = self._pads[size] = bytes(max(0, size - _DGRAM.size))
        assert self.transport is not None
        self.transport.sendto(_DGRAM.pack(kind, tick & 0xFFFFFFFF) + pad, self.remote)
        self.tx += 1

    # bridge side
    def send_sensors(self, tick: int) -> None:
        size = self.sizes.sensor_batches[tick % len(self.sizes.sensor_batches)]
        if size:
            self._send(_SENSORS, tick, size)

    def send_adsb(self, tick: int, _uid: int) -> None:
        self._send(_ADSB, tick, self.sizes.adsb)

    def send_system_time(self, tick: int) -> None:
        self._send(_SYSTEM_TIME, tick, self.sizes.system_time)

    # agent side
    def send_setpoint(self, tick: int) -> None:
        self._send(_SETPOINT, tick, self.sizes.setpoint)

    def send_heartbeat(self) -> None:
        self._send(_HEARTBEAT, 0, self.sizes.heartbeat)


class MavLink:
    """The same link through the project's `MavlinkEndpoint` (signed when a key is given):
    the real messages built by pymavlink's encoders, a tick's sensor messages in one
    `batch()` (one datagram), everything parsed (and its signature checked) by the
    endpoint. Sensor schedule: lockstep (50 Hz ticks) HIL_GPS every 5th tick, ALTITUDE +
    ATTITUDE + VFR_HUD every 2nd; realtime (20 Hz ticks) HIL_GPS every 2nd, the rest every
    tick: the real runs' batches (`SIZES`)."""

    def __init__(self, *, local: tuple[str, int], remote: tuple[str, int], uid: int, bridge_side: bool,
                 realtime: bool, signing_key: bytes | None, on_event: Callable[[bytes, int], None]) -> None:
        from zenflock.mav.link import MavlinkEndpoint

        me, peer = (COMP_AUTOPILOT, COMP_ONBOARD) if bridge_side else (COMP_ONBOARD, COMP_AUTOPILOT)
        self.on_event = on_event
        self.ep = MavlinkEndpoint(local_addr=local, remote_addr=remote, system_id=uid, component_id=me,
                                  peer_system=uid, peer_component=peer, signing_key=signing_key,
                                  on_message=self._on_message)
        self.uid = uid
        self.bridge_side = bridge_side
        self.realtime = realtime

    async def open(self) -> MavLink:
        await self.ep.open()
        return self

    def close(self) -> None:
        self.ep.close()

    @property
    def tx(self) -> int:
        return self.ep.counters["tx_datagrams"]

    @property
    def rx(self) -> int:
        return self.ep.counters["rx_ok"]

    def _on_message(self, m: Any) -> None:
        mtype = m.get_type()
        if mtype == "SYSTEM_TIME":
            self.on_event(_SYSTEM_TIME, m.time_boot_ms // 20)
        elif mtype == "SET_POSITION_TARGET_LOCAL_NED":
            self.on_event(_SETPOINT, m.time_boot_ms // 20)
        elif mtype == "HEARTBEAT":
            self.on_event(_HEARTBEAT, 0)

    # bridge side: the stand-in profile's sensor messages
    def send_sensors(self, tick: int) -> None:
        gps, baro = (tick % 2 == 0, True) if self.realtime else (tick % 5 == 0, tick % 2 == 0)
        if not (gps or baro):
            return
        mav, ms = self.ep.mav, tick * 20
        usec = ms * 1000
        with self.ep.batch():
            if gps:
                self.ep.send(mav.hil_gps_encode(usec, 3, 473977420, 85455940, 600000, 120, 180, 5600,
                                                5600, 10, -3, 1, 10))
            if baro:
                self.ep.send(mav.altitude_encode(usec, 600.1, 600.1, 600.1, 600.1, 0.4, 1.2))
                self.ep.send(mav.attitude_encode(ms, 0.01, 0.02, 0.5, 0.0, 0.0, 0.001))
                self.ep.send(mav.vfr_hud_encode(56.0, 56.0, 0, 50, 600.1, 0.1))

    def send_adsb(self, tick: int, uid: int) -> None:
        self.ep.send(self.ep.mav.adsb_vehicle_encode(uid, 473977420, 85455940, 1, 600000, 9000, 5600, 10,
                                                     f"UAV{uid}".encode(), 14, 1, 0x1FF, 0))

    def send_system_time(self, tick: int) -> None:
        self.ep.send(self.ep.mav.system_time_encode(time.time_ns() // 1000, tick * 20))

    # agent side
    def send_setpoint(self, tick: int) -> None:
        self.ep.send(self.ep.mav.set_position_target_local_ned_encode(
            tick * 20, self.uid, COMP_AUTOPILOT, 1, 3135, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.3, -0.2, 0.1, 0.0, 0.0))

    def send_heartbeat(self) -> None:
        from pymavlink.dialects.v20 import common as m2

        kind = m2.MAV_TYPE_FIXED_WING if self.bridge_side else m2.MAV_TYPE_ONBOARD_CONTROLLER
        self.ep.send(self.ep.mav.heartbeat_encode(kind, m2.MAV_AUTOPILOT_INVALID, 0, 0, m2.MAV_STATE_ACTIVE))


Link = RawLink | MavLink


def make_link(ns: argparse.Namespace, uid: int, *, bridge_side: bool,
              on_event: Callable[[bytes, int], None]) -> Link:
    """UAV uid's link end on the run's port plan (the bridge binds vehicle_port, the agent
    agent_port), of the transport `ns.mav`."""
    plan = PortPlan(port_offset=ns.port_offset)
    vehicle, agent = ("127.0.0.1", plan.vehicle_port(uid)), ("127.0.0.1", plan.agent_port(uid))
    local, remote = (vehicle, agent) if bridge_side else (agent, vehicle)
    if ns.mav == "udp":
        return RawLink(local=local, remote=remote, sizes=_sizes(ns), on_event=on_event)
    from zenflock.security.runtime import mavlink_signing_key

    key = mavlink_signing_key(None, _security(ns))
    return MavLink(local=local, remote=remote, uid=uid, bridge_side=bridge_side, realtime=ns.clock == "realtime",
                   signing_key=key, on_event=on_event)


# =========================================================================== the processes

def _security(ns: argparse.Namespace) -> Any:
    from zenflock.security.runtime import NetSecurity

    return NetSecurity.secure(ns.keys, ns.swarm) if ns.keys else NetSecurity.insecure(ns.swarm)


def _sizes(ns: argparse.Namespace) -> WireSizes:
    return SIZES[(ns.clock, bool(ns.keys))]


class _Role:
    """What every skeleton process shares: a stop event (SIGINT/SIGTERM), marks of its
    counters on SIGUSR1 (`snapshot()`), its report (workdir/<name>.json) at exit."""

    def __init__(self, ns: argparse.Namespace, name: str) -> None:
        self.ns = ns
        self.name = name
        self.stop = asyncio.Event()
        self.marks: list[dict[str, Any]] = []
        self.tasks: list[asyncio.Task[Any]] = []
        self.acl: Any = None  # the AclDenialCounter of a secure peer (`NetSecurity.count_refusals`)

    def snapshot(self) -> dict[str, Any]:
        return {}

    def report(self) -> dict[str, Any]:
        return {}

    def install(self) -> None:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, self.stop.set)
        loop.add_signal_handler(signal.SIGUSR1, self._mark)

    def _mark(self) -> None:
        self.marks.append({"mono": time.monotonic(), **self.snapshot()})

    def spawn(self, coro: Any, name: str) -> None:
        self.tasks.append(asyncio.create_task(coro, name=name))

    async def finish(self) -> None:
        for t in self.tasks:
            t.cancel()
        await asyncio.gather(*self.tasks, return_exceptions=True)
        out = {"role": self.name, "pid": os.getpid(), "marks": self.marks, **self.report(),
               "acl_refused": self.acl.total() if self.acl is not None else None}
        Path(self.ns.workdir, f"{self.name}.json").write_text(json.dumps(out, indent=1) + "\n")


def _ready(what: str) -> None:
    print(f"SKELETON READY {what}", flush=True)


class BridgeRole(_Role):
    """The bridge's traffic without the world (module doc, "Lockstep tick k")."""

    def __init__(self, ns: argparse.Namespace) -> None:
        super().__init__(ns, "bridge")
        self.ids = tuple(range(1, ns.n + 1))
        self.live: set[int] = set()
        self.heard: set[int] = set()  # links that sent a heartbeat
        self.ticks = 0
        self.timeouts = 0
        self.setpoints = 0
        self.overruns = 0
        self._wait_tick = -1
        self._pending: set[int] = set()
        self._fut: asyncio.Future[None] | None = None

    def snapshot(self) -> dict[str, Any]:
        return {"ticks": self.ticks, "timeouts": self.timeouts, "setpoints": self.setpoints, "overruns": self.overruns}

    def report(self) -> dict[str, Any]:
        return self.snapshot()

    def on_event(self, uid: int, kind: bytes, tick: int) -> None:
        if kind == _SETPOINT:
            self.setpoints += 1
            if tick == self._wait_tick and uid in self._pending:
                self._pending.discard(uid)
                if not self._pending and self._fut is not None and not self._fut.done():
                    self._fut.set_result(None)
        elif kind == _HEARTBEAT:
            self.heard.add(uid)

    async def run(self) -> None:
        from zenflock import keys
        from zenflock.net.node import ZenohNode
        from zenflock.security import pki

        ns, sec, sizes = self.ns, _security(self.ns), _sizes(self.ns)
        settings = sec.peer(pki.BRIDGE, listen=[sec.default_listen], connect=[ns.router])
        self.acl = sec.count_refusals()
        self.install()
        links = {u: make_link(ns, u, bridge_side=True, on_event=lambda k, t, u=u: self.on_event(u, k, t))
                 for u in self.ids}
        async with ZenohNode(settings, name="bridge") as node:
            for link in links.values():
                await link.open()
            cc = "block" if ns.clock == "lockstep" else "drop"
            truth = [node.publisher(keys.sim_truth(ns.swarm, u), congestion=cc) for u in self.ids]
            clock = node.publisher(keys.sim_clock(ns.swarm), congestion=cc, priority="interactive_high")
            obstacles = [node.publisher(keys.sim_obstacle(ns.swarm, f"ob{i}"), congestion=cc,
                                        priority="interactive_high") for i in range(ns.obstacles)]

            async def sim_cmd(_key: str, _payload: bytes) -> bytes:
                return b"{}"

            node.declare_queryable(keys.sim_cmd(ns.swarm), sim_cmd)
            node.liveliness_token(f"{keys.ROOT}/{ns.swarm}/sim/alive")
            alive = node.liveliness_subscribe(keys.all_alive(ns.swarm), history=True)
            self.spawn(self._liveliness(alive), "liveliness")
            self.spawn(self._heartbeats(links), "heartbeats")
            _ready("bridge")
            deadline = time.monotonic() + START_TIMEOUT_S
            while not (self.live >= set(self.ids) and self.heard >= set(self.ids)) and time.monotonic() < deadline:
                await asyncio.sleep(0.02)
            print(f"SKELETON STARTED live={len(self.live)} heard={len(self.heard)}", flush=True)
            body = self._lockstep if ns.clock == "lockstep" else self._realtime
            self.spawn(body(links, truth, clock, obstacles, sizes), "ticks")
            await self.stop.wait()
            for link in links.values():
                link.close()
            await self.finish()

    async def _liveliness(self, sub: Any) -> None:
        async for ev in sub:
            try:
                uid = int(ev.key.split("/")[3])
            except (IndexError, ValueError):
                continue
            if ev.kind == "put":
                self.live.add(uid)
            else:
                self.live.discard(uid)

    async def _heartbeats(self, links: dict[int, Link]) -> None:
        while True:
            for link in links.values():
                link.send_heartbeat()
            await asyncio.sleep(HEARTBEAT_PERIOD_S)

    def _send_tick(self, k: int, t: float, links: dict[int, Link], truth: Sequence[Any], truth_due: RateDue,
                   clock: Any, obstacles: Sequence[Any], sizes: WireSizes, ticks_per_report: int) -> None:
        """Tick k's Zenoh puts and datagrams, in the real bridge's order."""
        for pub in obstacles:
            pub.put(payload(k, sizes.obstacle))
        if clock is not None:
            clock.put(payload(k, sizes.clock_tick))
        if truth_due.due(t):
            for pub in truth:
                pub.put(payload(k, sizes.truth))
        for link in links.values():
            link.send_sensors(k)
        for src in self.ids:  # each airframe's 1 Hz broadcast to every other agent
            if k % ticks_per_report == (src * 7) % ticks_per_report:
                for dst, link in links.items():
                    if dst != src:
                        link.send_adsb(k, src)

    async def _lockstep(self, links: dict[int, Link], truth: Sequence[Any], clock: Any,
                        obstacles: Sequence[Any], sizes: WireSizes) -> None:
        loop = asyncio.get_running_loop()
        dt = 1.0 / self.ns.rate_hz
        truth_due = RateDue(TRUTH_RATE_HZ)
        per_report = max(1, round(self.ns.rate_hz / TRANSPONDER_RATE_HZ))
        k = 0
        while True:
            self._send_tick(k, k * dt, links, truth, truth_due, clock, obstacles, sizes, per_report)
            self._wait_tick = k
            self._pending = {u for u in self.ids if u in self.live}
            fut = self._fut = loop.create_future()
            for link in links.values():
                link.send_system_time(k)
            if self._pending:
                handle = loop.call_later(LOCKSTEP_TIMEOUT_S + 1.0, _resolve, fut)
                try:
                    await fut
                finally:
                    handle.cancel()
                if self._pending:
                    self.timeouts += 1
            else:
                await asyncio.sleep(0)
            k += 1
            self.ticks = k

    async def _realtime(self, links: dict[int, Link], truth: Sequence[Any], _clock: Any,
                        obstacles: Sequence[Any], sizes: WireSizes) -> None:
        loop = asyncio.get_running_loop()
        dt = 1.0 / self.ns.rate_hz
        truth_due, obstacle_due = RateDue(TRUTH_RATE_HZ), RateDue(5.0)
        per_report = max(1, round(self.ns.rate_hz / TRANSPONDER_RATE_HZ))
        t0 = loop.time()
        k = 0
        while True:
            t = k * dt
            obs = obstacles if obstacle_due.due(t) else ()
            self._send_tick(k, t, links, truth, truth_due, None, obs, sizes, per_report)
            k += 1
            self.ticks = k
            delay = t0 + k * dt - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            else:
                behind = math.floor((loop.time() - t0) / dt)
                if behind > k + 1:
                    self.overruns += 1
                    k = behind
                await asyncio.sleep(0)


def _resolve(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)


class AgentRole(_Role):
    """An agent's traffic without the core (module doc)."""

    def __init__(self, ns: argparse.Namespace) -> None:
        super().__init__(ns, f"agent{ns.uav}")
        self.uid = ns.uav
        self.others = set(range(1, ns.n + 1)) - {self.uid}
        self.live: set[int] = set()
        self.latest: dict[int, int] = {}
        self.latest_clock = -1
        self.wake = asyncio.Event()
        self.ticks_in: asyncio.Queue[int] = asyncio.Queue()
        self.ticks = 0
        self.overruns = 0
        self.late = 0  # realtime: periods longer than 1.5 dt
        self.timeouts = 0
        self.states_received = 0
        self.obstacles_taken = 0  # lockstep: taken in by the ClockTick
        self.drained: collections.Counter[str] = collections.Counter()  # by their own tasks
        self.probes = 0
        self.probe_replies = 0

    def snapshot(self) -> dict[str, Any]:
        return {"ticks": self.ticks, "overruns": self.overruns, "late": self.late, "timeouts": self.timeouts,
                "states_received": self.states_received}

    def report(self) -> dict[str, Any]:
        return {**self.snapshot(), "obstacles_taken": self.obstacles_taken, "drained": dict(self.drained),
                "probes": self.probes,
                "probe_replies": self.probe_replies, "live": sorted(self.live)}

    def on_event(self, kind: bytes, tick: int) -> None:
        if kind == _SYSTEM_TIME:
            self.ticks_in.put_nowait(tick)

    async def run(self) -> None:
        from zenflock import keys
        from zenflock.net.node import ZenohNode
        from zenflock.security import pki

        ns, sec, sizes = self.ns, _security(self.ns), _sizes(self.ns)
        sw, lockstep = ns.swarm, ns.clock == "lockstep"
        settings = sec.peer(pki.uav_identity(self.uid), listen=[sec.default_listen], connect=[ns.router])
        self.acl = sec.count_refusals()
        self.install()
        link = make_link(ns, self.uid, bridge_side=False, on_event=self.on_event)
        status_reply, pong = payload(0, sizes.status), payload(0, sizes.clock_pong)

        async def on_status(_key: str, _payload: bytes) -> bytes:
            return status_reply

        async def on_clock(_key: str, _payload: bytes) -> bytes:
            return pong

        async def on_command(_key: str, _payload: bytes) -> bytes:
            return b"{}"

        async with ZenohNode(settings, name=self.name) as node:
            await link.open()
            pub = node.publisher(keys.state(sw, self.uid), congestion="block" if lockstep else "drop")
            states = node.subscribe(keys.all_states(sw), maxsize=4096, remote_only=True)
            alive = node.liveliness_subscribe(keys.all_alive(sw), history=True)
            obstacles = node.subscribe(keys.all_obstacles(sw), maxsize=1024)
            ground = node.liveliness_subscribe(keys.all_gcs_alive(sw), history=True)
            node.declare_queryable(keys.status(sw, self.uid), on_status)
            node.declare_queryable(keys.clock(sw, self.uid), on_clock)
            node.declare_queryable(keys.cmd_formation(sw), on_command)
            node.declare_queryable(keys.cmd_swarm(sw), on_command)
            if self.uid == 1:
                node.declare_queryable(keys.cmd_leader(sw), on_command)
            node.liveliness_token(keys.alive(sw, self.uid))
            self.spawn(self._states(states), "states")
            self.spawn(self._liveliness(alive), "liveliness")
            self.spawn(self._drain(obstacles, "obstacles"), "obstacles")
            self.spawn(self._drain(ground, "ground_link"), "ground_link")
            if lockstep:
                self.spawn(self._clock(node.subscribe(keys.sim_clock(sw), maxsize=1024), obstacles), "sim_clock")
                self.spawn(self._lockstep(pub, link, sizes), "control")
            else:
                self.spawn(self._realtime(pub, link, sizes), "control")
                self.spawn(self._clock_probes(node), "clock_probe")
            self.spawn(self._heartbeats(link), "heartbeat")
            _ready(self.name)
            await self.stop.wait()
            link.close()
            await self.finish()

    async def _states(self, sub: Any) -> None:
        latest, others = self.latest, self.others
        async for s in sub:
            if s.kind != "put":
                continue
            sender = int(s.key.split("/")[3])  # zenflock/<swarm>/uav/<id>/state
            if sender not in others:
                continue
            k = tick_of(s.payload)
            if k > latest.get(sender, -1):
                latest[sender] = k
            self.states_received += 1
            self.wake.set()

    async def _liveliness(self, sub: Any) -> None:
        async for ev in sub:
            try:
                uid = int(ev.key.split("/")[3])
            except (IndexError, ValueError):
                continue
            if uid == self.uid:
                continue
            (self.live.add if ev.kind == "put" else self.live.discard)(uid)
            self.wake.set()

    async def _drain(self, sub: Any, what: str) -> None:
        async for _ in sub:
            self.drained[what] += 1

    async def _clock(self, sub: Any, obstacles: Any) -> None:
        """The ClockTick takes in the obstacle samples queued before it (the real agent's
        `_clock_task`), then frees the barrier."""
        async for s in sub:
            k = tick_of(s.payload)
            while True:
                try:
                    obstacles.get_nowait()
                except IndexError:
                    break
                self.obstacles_taken += 1
            self.latest_clock = max(self.latest_clock, k)
            self.wake.set()

    async def _heartbeats(self, link: Link) -> None:
        """1 Hz, from the moment every other agent's token is seen (so the bridge, which
        starts on the heartbeats, starts on a complete mesh)."""
        deadline = time.monotonic() + START_TIMEOUT_S
        while not self.live >= self.others and time.monotonic() < deadline:
            await asyncio.sleep(0.02)
        while True:
            link.send_heartbeat()
            await asyncio.sleep(HEARTBEAT_PERIOD_S)

    async def _lockstep(self, pub: Any, link: Link, sizes: WireSizes) -> None:
        dt = 1.0 / self.ns.rate_hz
        while True:
            k = await self.ticks_in.get()
            started = time.perf_counter()
            pub.put(payload(k, sizes.state))
            await self._wait_for_neighbours(k)
            link.send_setpoint(k)
            self.ticks += 1
            if time.perf_counter() - started > dt:
                self.overruns += 1

    async def _wait_for_neighbours(self, k: int) -> None:
        """The real agent's barrier: every other agent's state of tick k and ClockTick k,
        bounded by the lockstep timeout."""
        deadline = time.monotonic() + LOCKSTEP_TIMEOUT_S
        latest = self.latest
        while True:
            if self.latest_clock >= k and all(latest.get(u, -1) >= k for u in self.others):
                return
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self.timeouts += 1
                return
            self.wake.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(remaining):
                    await self.wake.wait()

    async def _realtime(self, pub: Any, link: Link, sizes: WireSizes) -> None:
        dt = 1.0 / self.ns.rate_hz
        state_period = 1.0 / self.ns.state_rate_hz
        next_state = -math.inf
        next_t = time.monotonic()
        last = None
        k = 0
        while True:
            started = time.perf_counter()
            now = time.monotonic()
            if last is not None and now - last > 1.5 * dt:
                self.late += 1
            last = now
            if now >= next_state:
                pub.put(payload(k, sizes.state), stamp=True)  # realtime: an HLC stamp rides along
                next_state = max(next_state + state_period, now - state_period / 2)
            link.send_setpoint(k)
            k += 1
            self.ticks = k
            if time.perf_counter() - started > dt:
                self.overruns += 1
            next_t += dt
            delay = next_t - time.monotonic()
            if delay < -5 * dt:  # far behind: no catch-up burst (as the real loop)
                next_t = time.monotonic()
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))

    async def _clock_probes(self, node: Any) -> None:
        """Once a second a two-way probe of every live peer's clock queryable (the real
        agent's `_clock_probe_loop`)."""
        from zenflock import keys

        probe = payload(0, _sizes(self.ns).clock_probe)
        while True:
            for uid in sorted(self.live):
                self.probes += 1
                replies = await node.get(keys.clock(self.ns.swarm, uid), probe, timeout_s=1.0)
                self.probe_replies += sum(1 for r in replies if r.ok)
            await asyncio.sleep(CLOCK_PROBE_PERIOD_S)


class RecorderRole(_Role):
    """The recorder: every sample of zenflock/<swarm>/** stored (its bytes appended), the
    agents' liveliness, their status polled once a second; as the ``observer`` client."""

    def __init__(self, ns: argparse.Namespace) -> None:
        super().__init__(ns, "recorder")
        self.store = bytearray()
        self.samples = 0
        self.events: list[tuple[str, str]] = []
        self.status_replies = 0

    def report(self) -> dict[str, Any]:
        return {"samples": self.samples, "bytes": len(self.store), "liveliness_events": len(self.events),
                "status_replies": self.status_replies}

    async def run(self) -> None:
        from zenflock import keys
        from zenflock.net.node import ZenohNode
        from zenflock.security import pki

        ns, sec = self.ns, _security(self.ns)
        self.install()
        async with ZenohNode(sec.client(pki.OBSERVER, connect=[ns.router]), name="recorder") as node:
            data = node.subscribe(keys.everything(ns.swarm), maxsize=65536)
            alive = node.liveliness_subscribe(keys.all_alive(ns.swarm), history=True, maxsize=4096)
            self.spawn(self._pump(data), "data")
            self.spawn(self._alive(alive), "alive")
            self.spawn(self._poll(node), "status")
            _ready("recorder")
            await self.stop.wait()
            await self.finish()

    async def _pump(self, sub: Any) -> None:
        async for s in sub:
            self.store += s.payload
            self.samples += 1

    async def _alive(self, sub: Any) -> None:
        async for ev in sub:
            self.events.append((ev.kind, ev.key))

    async def _poll(self, node: Any) -> None:
        from zenflock import keys

        selector = f"{keys.all_status(self.ns.swarm)}?_time=[..]"
        while True:
            for r in await node.get(selector, timeout_s=1.0):
                if r.ok:
                    self.store += r.payload
                    self.status_replies += 1
            await asyncio.sleep(STATUS_POLL_PERIOD_S)


class GroundRole(_Role):
    """The ground station `zenflock up` runs in its launcher (``gcs`` client): states,
    truth, obstacles, leader announcements and liveliness received and counted; the
    ground-link token held."""

    def __init__(self, ns: argparse.Namespace) -> None:
        super().__init__(ns, "ground")
        self.received: collections.Counter[str] = collections.Counter()

    def report(self) -> dict[str, Any]:
        return {"received": dict(self.received)}

    async def run(self) -> None:
        from zenflock import keys
        from zenflock.net.node import ZenohNode
        from zenflock.security import pki

        ns, sec, sw = self.ns, _security(self.ns), self.ns.swarm
        self.install()
        async with ZenohNode(sec.client(pki.GCS, connect=[ns.router]), name="gcs") as node:
            node.liveliness_token(keys.gcs_alive(sw, f"skeleton-{os.getpid()}"))
            subs = {"state": node.subscribe(keys.all_states(sw), maxsize=1024),
                    "truth": node.subscribe(keys.all_truth(sw), maxsize=1024),
                    "obstacle": node.subscribe(keys.all_obstacles(sw), maxsize=256),
                    "leader": node.subscribe(keys.all_leader_announcements(sw), maxsize=64),
                    "alive": node.liveliness_subscribe(keys.all_alive(sw), history=True)}
            for what, sub in subs.items():
                self.spawn(self._count(what, sub), what)
            _ready("ground")
            await self.stop.wait()
            await self.finish()

    async def _count(self, what: str, sub: Any) -> None:
        async for _ in sub:
            self.received[what] += 1


class IdleRole(_Role):
    """The bare interpreter: an asyncio loop with a timer at `rate_hz`, nothing else."""

    def __init__(self, ns: argparse.Namespace) -> None:
        super().__init__(ns, f"idle{ns.uav}")
        self.ticks = 0

    def snapshot(self) -> dict[str, Any]:
        return {"ticks": self.ticks}

    def report(self) -> dict[str, Any]:
        return self.snapshot()

    async def run(self) -> None:
        self.install()
        self.spawn(self._timer(), "timer")
        _ready(self.name)
        await self.stop.wait()
        await self.finish()

    async def _timer(self) -> None:
        dt = 1.0 / self.ns.rate_hz
        next_t = time.monotonic()
        while True:
            next_t += dt
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
            self.ticks += 1


ROLES: dict[str, type[_Role]] = {"bridge": BridgeRole, "agent": AgentRole, "recorder": RecorderRole,
                                 "ground": GroundRole, "idle": IdleRole}


def child_main(ns: argparse.Namespace) -> int:
    """One skeleton process (``--role``), on the event loop zenflock's processes use."""
    from zenflock import aio

    role = ROLES[ns.role](ns)
    aio.run(role.run())  # type: ignore[attr-defined]
    return 0


# =========================================================================== orchestration

@dataclasses.dataclass
class _Child:
    name: str
    role: str
    proc: subprocess.Popen[bytes]
    log_path: Path
    lines: list[str] = dataclasses.field(default_factory=list)
    _buf: bytes = b""

    def wait_line(self, prefix: str, timeout_s: float) -> str:
        """The first stdout line starting with prefix (RuntimeError on timeout or exit)."""
        assert self.proc.stdout is not None
        fd = self.proc.stdout.fileno()
        deadline = time.monotonic() + timeout_s
        while True:
            while b"\n" in self._buf:
                raw, self._buf = self._buf.split(b"\n", 1)
                line = raw.decode("utf-8", "replace").strip()
                self.lines.append(line)
                if line.startswith(prefix):
                    return line
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise RuntimeError(f"{self.name}: no {prefix!r} within {timeout_s:.0f} s (see {self.log_path})")
            r, _, _ = select.select([fd], [], [], min(remaining, 0.5))
            if r:
                chunk = os.read(fd, 65536)
                if not chunk:
                    raise RuntimeError(f"{self.name} exited ({self.proc.poll()}) before {prefix!r} "
                                       f"(see {self.log_path})")
                self._buf += chunk

    def drain_in_background(self) -> None:
        """Keep reading stdout (zenoh's log tap forwards to it) so the child never blocks."""
        import threading

        def pump() -> None:
            assert self.proc.stdout is not None
            with self.log_path.open("ab") as out:
                out.write(self._buf)
                for chunk in iter(lambda: os.read(self.proc.stdout.fileno(), 65536), b""):  # type: ignore[union-attr]
                    out.write(chunk)

        threading.Thread(target=pump, name=f"drain-{self.name}", daemon=True).start()


class _Run:
    """The processes of one skeleton run, started in `zenflock up`'s order, always stopped."""

    def __init__(self, workdir: Path) -> None:
        self.workdir = workdir
        self.logs = workdir / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.children: dict[str, _Child] = {}

    def spawn(self, name: str, role: str, argv: list[str]) -> _Child:
        with (self.logs / f"{name}.log").open("ab") as err:
            proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=err, start_new_session=True,
                                    env={**os.environ, "PYTHONUNBUFFERED": "1"})
        child = _Child(name=name, role=role, proc=proc, log_path=self.logs / f"{name}.log")
        self.children[name] = child
        return child

    def signal(self, names: Sequence[str], sig: int) -> None:
        for n in names:
            with contextlib.suppress(ProcessLookupError):
                self.children[n].proc.send_signal(sig)

    def stop(self, order: Sequence[Sequence[str]], grace_s: float = 10.0) -> dict[str, int | None]:
        """SIGINT group by group (each waited for), SIGKILL to what outlives `grace_s`."""
        codes: dict[str, int | None] = {}
        for group in order:
            group = [n for n in group if n in self.children]
            self.signal(group, signal.SIGINT)
            deadline = time.monotonic() + grace_s
            for n in group:
                p = self.children[n].proc
                try:
                    codes[n] = p.wait(timeout=max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(p.pid, signal.SIGKILL)
                    codes[n] = p.wait()
        return codes

    def cpu(self) -> dict[str, float | None]:
        return {n: proc_cpu_s(c.proc.pid) for n, c in self.children.items()}

    def foreign_cpu(self) -> dict[int, float]:
        """CPU seconds of every other process on the machine (kernel threads included),
        to tell a window shared with other work (`foreign_cores`)."""
        ours = {c.proc.pid for c in self.children.values()} | {os.getpid()}
        out = {}
        for entry in os.scandir("/proc"):
            if entry.name.isdigit() and int(entry.name) not in ours:
                c = proc_cpu_s(int(entry.name))
                if c is not None:
                    out[int(entry.name)] = c
        return out

    def reports(self) -> dict[str, dict[str, Any]]:
        out = {}
        for n in self.children:
            p = self.workdir / f"{n}.json"
            if p.exists():
                out[n] = json.loads(p.read_text())
        return out


def _child_argv(role: str, *, n: int, clock: str, router: str, keys_dir: Path | None, port_offset: int,
                mav: str, workdir: Path, uav: int = 0, obstacles: int = 0, rate_hz: float = LOCKSTEP_RATE_HZ,
                state_rate_hz: float = REALTIME_RATE_HZ) -> list[str]:
    sec = ["--keys", str(keys_dir)] if keys_dir is not None else ["--insecure"]
    return [sys.executable, "-m", "zenflock.bench.skeleton", "--role", role, "--n", str(n), "--uav", str(uav),
            "--clock", clock, "--router", router, *sec, "--port-offset", str(port_offset), "--mav", mav,
            "--workdir", str(workdir), "--obstacles", str(obstacles), "--rate-hz", repr(rate_hz),
            "--state-rate-hz", repr(state_rate_hz), "--swarm", SWARM]


def _keys(workdir: Path, n: int) -> Path:
    """The swarm's key folder for n UAVs (`zenflock keys init`), kept between runs."""
    from zenflock.security import pki

    keys_dir = workdir / f"keys_n{n}"
    pki.init_keys(keys_dir, uav_ids=range(1, n + 1))
    return keys_dir


def _fly(n: int, *, clock: str, secure: bool, duration_s: float, warmup_s: float, workdir: Path, mav: str,
         obstacles: int, ground: bool, rate_hz: float, state_rate_hz: float) -> dict[str, Any]:
    """Start the skeleton's processes, measure one window, stop everything; raw figures."""
    if mav not in MAV_MODES:
        raise ValueError(f"mav must be one of {MAV_MODES}, got {mav!r}")
    if n < 2:
        raise ValueError(f"a swarm of at least 2 agents, got {n}")
    run_dir = workdir / f"skeleton_{clock}{n}_{'secure' if secure else 'insecure'}_{mav}"
    for old in run_dir.glob("*.json"):
        old.unlink()
    keys_dir = _keys(workdir, n) if secure else None
    from zenflock.bench.swarm import pick_port_offset  # not in the children: they stay lean
    from zenflock.security.runtime import check_endpoints

    proto = "tls" if secure else "tcp"
    router = check_endpoints("router", [f"{proto}/127.0.0.1:{free_tcp_port()}"], secure=secure)[0]
    offset = pick_port_offset(tuple(range(1, n + 1)))
    run = _Run(run_dir)
    common = {"n": n, "clock": clock, "router": router, "keys_dir": keys_dir, "port_offset": offset, "mav": mav,
              "workdir": run_dir, "rate_hz": rate_hz, "state_rate_hz": state_rate_hz}
    agents = [f"agent{u}" for u in range(1, n + 1)]
    clients = ["recorder", *(["ground"] if ground else [])]
    codes: dict[str, int | None] = {}
    try:
        sec_args = ["--keys", str(keys_dir)] if keys_dir is not None else ["--insecure"]
        r = run.spawn("router", "router", [sys.executable, "-m", "zenflock.net.router", "--listen", router,
                                           "--swarm", SWARM, *sec_args, "--report", str(run_dir / "router.json")])
        r.wait_line("ROUTER READY", 30)
        for name in clients:
            run.spawn(name, name, _child_argv(name, **common))
        for name in clients:
            run.children[name].wait_line("SKELETON READY", 30)
        b = run.spawn("bridge", "bridge", _child_argv("bridge", obstacles=obstacles, **common))
        b.wait_line("SKELETON READY", 30)
        for u in range(1, n + 1):
            run.spawn(f"agent{u}", "agent", _child_argv("agent", uav=u, **common))
        for name in agents:
            run.children[name].wait_line("SKELETON READY", 60)
        started = b.wait_line("SKELETON STARTED", START_TIMEOUT_S + 10)
        for c in run.children.values():
            c.drain_in_background()
        time.sleep(warmup_s)
        marked = ["bridge", *agents]
        window = CpuWindow()
        window.start()
        foreign0 = run.foreign_cpu()
        cpu0, m0 = run.cpu(), time.monotonic()
        run.signal(marked, signal.SIGUSR1)
        time.sleep(duration_s)
        cpu1, m1 = run.cpu(), time.monotonic()
        run.signal(marked, signal.SIGUSR1)
        foreign1 = run.foreign_cpu()
        window.stop()
        time.sleep(0.2)  # let the marks land
    finally:
        codes = run.stop([["bridge"], agents, clients, ["router"]])
    reports = run.reports()
    return {"n": n, "clock": clock, "secure": secure, "mav": mav, "obstacles": obstacles, "ground": ground,
            "start": started, "window_s": m1 - m0, "cpu0": cpu0, "cpu1": cpu1,
            "roles": {name: c.role for name, c in run.children.items()}, "reports": reports,
            "machine_busy_cores": window.cores_busy, "foreign_cores": _foreign_cores(foreign0, foreign1, m1 - m0),
            "exit_codes": codes, "run_dir": str(run_dir)}


def _foreign_cores(before: dict[int, float], after: dict[int, float], window_s: float) -> float:
    """Cores the machine's other processes used over the window (a process that started
    in it counts whole): above a few hundredths, the window was shared."""
    used = sum(c - before.get(pid, 0.0) for pid, c in after.items())
    return used / window_s if window_s > 0 else math.nan


def _role_cpu_s(raw: dict[str, Any]) -> tuple[dict[str, float], dict[str, bool]]:
    """CPU seconds of each process over the window, and whether it was counted (both
    samples read)."""
    out, counted = {}, {}
    for name in raw["roles"]:
        a, b = raw["cpu0"].get(name), raw["cpu1"].get(name)
        counted[name] = a is not None and b is not None
        out[name] = (b - a) if counted[name] else math.nan
    return out, counted


def _by_role(raw: dict[str, Any], per_process: dict[str, float], scale: float) -> dict[str, float | None]:
    roles = raw["roles"]
    agents = [v for k, v in per_process.items() if roles[k] == "agent"]
    out: dict[str, float | None] = {r: per_process[r] * scale if r in per_process else None
                                    for r in ("router", "bridge", "recorder", "ground")}
    out["agents_total"] = sum(agents) * scale
    out["agent_mean"] = sum(agents) / len(agents) * scale if agents else None
    out["agent_max"] = max(agents) * scale if agents else None
    return out


def _window_delta(report: dict[str, Any] | None, key: str) -> tuple[float, float] | None:
    """(counter change, mono change) between the report's two marks."""
    marks = (report or {}).get("marks") or []
    if len(marks) < 2:
        return None
    return float(marks[-1][key] - marks[0][key]), float(marks[-1]["mono"] - marks[0]["mono"])


def _acl_refused(raw: dict[str, Any]) -> dict[str, int | None]:
    """What the access control refused: at the router (its `security_report`) and at the
    peers (their log taps); None in an insecure run. A secure skeleton run refuses nothing."""
    p = Path(raw["run_dir"]) / "router.json"
    router = json.loads(p.read_text()).get("acl_refused") if p.exists() else None
    peers = [r.get("acl_refused") for r in raw["reports"].values() if r.get("acl_refused") is not None]
    return {"router": router, "peers": sum(peers) if peers else None}


def skeleton_lockstep(n: int, *, secure: bool, duration_s: float, workdir: Path, warmup_s: float = 2.0,
                      mav: str = "udp", obstacles: int | None = None, ground: bool = True) -> dict[str, Any]:
    """A lockstep skeleton run of n agents: CPU per tick (total and per role), ticks per
    wall second and simulated s per wall s over `duration_s` after `warmup_s`.

    `obstacles` None: as many as the scenario `swarm.lockstep(n)` flies (`lockstep_obstacles`);
    `mav`: "udp" (plain asyncio UDP) or "mavlink" (the project's MavlinkEndpoint);
    `ground`: with the ground-station client `zenflock up` runs in its launcher."""
    obstacles = lockstep_obstacles(n) if obstacles is None else obstacles
    raw = _fly(n, clock="lockstep", secure=secure, duration_s=duration_s, warmup_s=warmup_s, workdir=workdir,
               mav=mav, obstacles=obstacles, ground=ground, rate_hz=LOCKSTEP_RATE_HZ, state_rate_hz=LOCKSTEP_RATE_HZ)
    per_process, counted = _role_cpu_s(raw)
    bridge = _window_delta(raw["reports"].get("bridge"), "ticks")
    ticks, ticks_wall = bridge if bridge is not None else (math.nan, math.nan)
    ticks_per_s = ticks / ticks_wall if ticks_wall and ticks_wall > 0 else math.nan
    total_s = sum(per_process.values())
    ms_per_tick = total_s / ticks * 1e3 if ticks and ticks > 0 else math.nan
    timeouts = _window_delta(raw["reports"].get("bridge"), "timeouts")
    agent_timeouts = sum((_window_delta(raw["reports"].get(f"agent{u}"), "timeouts") or (0.0, 0.0))[0]
                         for u in range(1, n + 1))
    dt = 1.0 / LOCKSTEP_RATE_HZ
    cores = os.cpu_count() or 1
    return {
        "kind": "skeleton_lockstep", "n": n, "secure": secure, "mav": mav, "obstacles": obstacles,
        "ground": ground, "window_s": raw["window_s"], "ticks": ticks, "ticks_per_s": ticks_per_s,
        "sim_rate": ticks_per_s * dt,
        "cpu": {
            "cpu_ms_per_tick": ms_per_tick,
            "per_role_ms_per_tick": _by_role(raw, per_process, 1e3 / ticks if ticks else math.nan),
            "cores_ours": total_s / raw["window_s"],
            "machine_busy_cores": raw["machine_busy_cores"],
            "foreign_cores": raw["foreign_cores"],
            "cores": cores,
            # if CPU were the only limit: ticks/s <= cores / CPU per tick
            "cpu_bound_sim_rate": cores * 1e3 / ms_per_tick * dt if ms_per_tick > 0 else math.nan,
        },
        "counted": counted,
        "bridge_timeouts_in_window": timeouts[0] if timeouts else None,
        "agent_timeouts_in_window": agent_timeouts,
        "acl_refused": _acl_refused(raw),
        "exit_codes": raw["exit_codes"],
        "start": raw["start"],
        "run_dir": raw["run_dir"],
    }


def skeleton_realtime(n: int, *, secure: bool = True, duration_s: float, workdir: Path, warmup_s: float = 2.0,
                      mav: str = "udp", rate_hz: float = REALTIME_RATE_HZ, state_rate_hz: float = REALTIME_RATE_HZ,
                      ground: bool = True) -> dict[str, Any]:
    """A realtime skeleton run of n agents at `rate_hz` (bridge ticks: sensor datagrams;
    agent ticks: setpoints) with states at `state_rate_hz`: CPU per agent-second (all
    processes / (window x n)), per role, and the agents' missed ticks."""
    raw = _fly(n, clock="realtime", secure=secure, duration_s=duration_s, warmup_s=warmup_s, workdir=workdir,
               mav=mav, obstacles=0, ground=ground, rate_hz=rate_hz, state_rate_hz=state_rate_hz)
    per_process, counted = _role_cpu_s(raw)
    w = raw["window_s"]
    total_s = sum(per_process.values())
    per_agent_ms_s = total_s / (w * n) * 1e3
    expected = ticks = overruns = late = 0.0
    worst = 0.0
    for u in range(1, n + 1):
        rep = raw["reports"].get(f"agent{u}")
        d = _window_delta(rep, "ticks")
        if d is None:
            continue
        exp_u = max(1.0, d[1] * rate_hz)
        over = (_window_delta(rep, "overruns") or (0.0, 0.0))[0]
        missed_u = over + max(0.0, exp_u - d[0])
        worst = max(worst, missed_u / exp_u)
        expected += exp_u
        ticks += d[0]
        overruns += over
        late += (_window_delta(rep, "late") or (0.0, 0.0))[0]
    missed = overruns + max(0.0, expected - ticks)
    cores = os.cpu_count() or 1
    return {
        "kind": "skeleton_realtime", "n": n, "secure": secure, "mav": mav, "rate_hz": rate_hz,
        "state_rate_hz": state_rate_hz, "ground": ground, "window_s": w,
        "cpu": {
            "cpu_ms_per_agent_s": per_agent_ms_s,
            "cores_ours": total_s / w,
            "per_role_cores": _by_role(raw, per_process, 1.0 / w),
            "machine_busy_cores": raw["machine_busy_cores"],
            "foreign_cores": raw["foreign_cores"],
            "cores": cores,
            # if CPU were the only limit, agents on all cores at this cost per agent
            "cpu_bound_agents": cores * 1e3 / per_agent_ms_s if per_agent_ms_s > 0 else math.nan,
        },
        "agents": {"ticks": ticks, "expected": expected, "overruns": overruns, "late_periods": late,
                   "miss_rate": missed / expected if expected else None, "worst_agent_miss_rate": worst},
        "counted": counted,
        "acl_refused": _acl_refused(raw),
        "exit_codes": raw["exit_codes"],
        "start": raw["start"],
        "run_dir": raw["run_dir"],
    }


def bare_interpreter(n: int, *, duration_s: float, workdir: Path, rate_hz: float = LOCKSTEP_RATE_HZ,
                     warmup_s: float = 1.0) -> dict[str, Any]:
    """n Python processes that only run an asyncio loop with a timer at rate_hz: CPU ms per
    process-second (the interpreter's and the loop's own floor)."""
    run_dir = workdir / f"bare{n}"
    for old in run_dir.glob("*.json"):
        old.unlink()
    run = _Run(run_dir)
    names = [f"idle{u}" for u in range(1, n + 1)]
    try:
        for u in range(1, n + 1):
            run.spawn(f"idle{u}", "idle", _child_argv("idle", n=n, uav=u, clock="realtime", router="tcp/127.0.0.1:1",
                                                     keys_dir=None, port_offset=0, mav="udp", workdir=run_dir,
                                                     rate_hz=rate_hz))
        for name in names:
            run.children[name].wait_line("SKELETON READY", 30)
        for c in run.children.values():
            c.drain_in_background()
        time.sleep(warmup_s)
        cpu0, m0 = run.cpu(), time.monotonic()
        run.signal(names, signal.SIGUSR1)
        time.sleep(duration_s)
        cpu1, m1 = run.cpu(), time.monotonic()
        run.signal(names, signal.SIGUSR1)
        time.sleep(0.1)
    finally:
        codes = run.stop([names])
    raw = {"roles": {k: "idle" for k in names}, "cpu0": cpu0, "cpu1": cpu1}
    per_process, counted = _role_cpu_s(raw)
    w = m1 - m0
    ticks = [(_window_delta(r, "ticks") or (math.nan, 1.0)) for r in run.reports().values()]
    return {"kind": "bare_interpreter", "n": n, "rate_hz": rate_hz, "window_s": w,
            "cpu_ms_per_process_s": sum(per_process.values()) / (w * n) * 1e3,
            "cores_total": sum(per_process.values()) / w,
            "timer_rate_hz": sum(t[0] / t[1] for t in ticks) / len(ticks) if ticks else None,
            "counted": counted, "exit_codes": codes}


def summary_row(res: dict[str, Any]) -> dict[str, Any]:
    """The figures of a result a table needs (rounded)."""
    c = res.get("cpu", {})
    row: dict[str, Any] = {"kind": res.get("kind"), "n": res.get("n"), "secure": res.get("secure"),
                           "mav": res.get("mav")}
    if res.get("kind") == "skeleton_lockstep":
        row.update(cpu_ms_per_tick=c.get("cpu_ms_per_tick"), ticks_per_s=res.get("ticks_per_s"),
                   sim_rate=res.get("sim_rate"), cpu_bound_sim_rate=c.get("cpu_bound_sim_rate"),
                   per_role_ms_per_tick=c.get("per_role_ms_per_tick"))
    elif res.get("kind") == "skeleton_realtime":
        row.update(cpu_ms_per_agent_s=c.get("cpu_ms_per_agent_s"), cores_ours=c.get("cores_ours"),
                   cpu_bound_agents=c.get("cpu_bound_agents"), per_role_cores=c.get("per_role_cores"),
                   miss_rate=res.get("agents", {}).get("miss_rate"))
    return row


# =========================================================================== CLI

def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m zenflock.bench.skeleton",
                                description="issue 15's transport floor: a swarm run without zenflock's computation")
    what = p.add_mutually_exclusive_group()
    what.add_argument("--lockstep", type=int, metavar="N", help="lockstep skeleton of N agents")
    what.add_argument("--realtime", type=int, metavar="N", help="realtime skeleton of N agents")
    what.add_argument("--bare", type=int, metavar="N", help="N bare interpreters (asyncio loop + timer)")
    what.add_argument("--role", choices=tuple(ROLES), help=argparse.SUPPRESS)
    sec = p.add_mutually_exclusive_group()
    sec.add_argument("--secure", action="store_true", help="mutual TLS + ACL (the default)")
    sec.add_argument("--insecure", action="store_true", help="plain tcp/")
    p.add_argument("--duration", type=float, default=10.0, help="measured window, wall s (default 10)")
    p.add_argument("--warmup", type=float, default=2.0, help="wall s after the start before the window")
    p.add_argument("--mav", choices=MAV_MODES, default="udp", help="UDP transport (default udp)")
    p.add_argument("--no-ground", action="store_true", help="without the launcher's ground-station client")
    p.add_argument("--obstacles", type=int, default=None, help="lockstep obstacles (default: the scenario's)")
    p.add_argument("--rate-hz", type=float, default=None, help="realtime tick rate (default 20) / bare timer (50)")
    p.add_argument("--state-rate-hz", type=float, default=REALTIME_RATE_HZ)
    p.add_argument("--workdir", default=None, help="folder of the runs (default /tmp/zenflock-skeleton)")
    # the child processes' own options
    p.add_argument("--n", type=int, default=3, help=argparse.SUPPRESS)
    p.add_argument("--uav", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep", help=argparse.SUPPRESS)
    p.add_argument("--router", default="", help=argparse.SUPPRESS)
    p.add_argument("--keys", default=None, help=argparse.SUPPRESS)
    p.add_argument("--port-offset", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--swarm", default=SWARM, help=argparse.SUPPRESS)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    if ns.role is not None:
        ns.obstacles = ns.obstacles or 0
        ns.rate_hz = ns.rate_hz or LOCKSTEP_RATE_HZ
        return child_main(ns)
    workdir = Path(ns.workdir or "/tmp/zenflock-skeleton")
    workdir.mkdir(parents=True, exist_ok=True)
    secure = not ns.insecure
    if ns.lockstep is not None:
        res = skeleton_lockstep(ns.lockstep, secure=secure, duration_s=ns.duration, workdir=workdir,
                                warmup_s=ns.warmup, mav=ns.mav, obstacles=ns.obstacles, ground=not ns.no_ground)
    elif ns.realtime is not None:
        res = skeleton_realtime(ns.realtime, secure=secure, duration_s=ns.duration, workdir=workdir,
                                warmup_s=ns.warmup, mav=ns.mav, rate_hz=ns.rate_hz or REALTIME_RATE_HZ,
                                state_rate_hz=ns.state_rate_hz, ground=not ns.no_ground)
    elif ns.bare is not None:
        res = bare_interpreter(ns.bare, duration_s=ns.duration, workdir=workdir,
                               rate_hz=ns.rate_hz or LOCKSTEP_RATE_HZ, warmup_s=min(ns.warmup, 1.0))
    else:
        build_parser().error("one of --lockstep N, --realtime N, --bare N")
    res["machine"] = machine()
    print(json.dumps(res, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
