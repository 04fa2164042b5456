"""The onboard agent: one asyncio process per UAV (`zenflock-agent --uav N`).

A thin shell around `onboard.core.agent_core.AgentCore`: it gathers what arrives over
MAVLink (the autopilot stand-in's sensor data) and Zenoh (the other UAVs' states, their
liveliness, obstacles, ground commands), checks it, steps the core, and sends what the
core returns (its state to the mesh, its setpoint to the autopilot). docs/runtime.md fixes
the protocol; frames are local ENU metres, times are the run's clock (sim time in
lockstep, the wall clock plus --clock-offset in realtime).

Two autopilot profiles (`--autopilot`): "stand-in" (default: the bridge's point-mass
autopilot stand-in, fed acceleration setpoints, SET_POSITION_TARGET_LOCAL_NED, sending
HIL_GPS / ALTITUDE / ATTITUDE / VFR_HUD) and "arduplane" (a real ArduPlane in GUIDED: the
agent asks for GPS_RAW_INT, GLOBAL_POSITION_INT, ATTITUDE and VFR_HUD with
MAV_CMD_SET_MESSAGE_INTERVAL at the scenario's sensor rates, once a second until each has
come, and sends each tick's setpoint through the outer loop of
`onboard.core.output_profile` as SET_ATTITUDE_TARGET, stamped as the setpoint would be).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import logging
import math
import signal
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

from onboard.core.delay import ClockOffsetEstimator, TwoWayClockOffset
from zenflock import aio, keys
from zenflock import messages as msgs
from zenflock.agent_io import core_for, own_state_message, peer_input
from zenflock.command_path import AgentCommands, command_key, serves
from zenflock.config import Scenario, load_scenario
from zenflock.errors import ConfigError, SchemaError, ZenflockError
from zenflock.frames import GeodeticOrigin
from zenflock.mav import codec
from zenflock.mav.link import MavlinkEndpoint
from zenflock.mav.ports import COMP_AUTOPILOT, COMP_ONBOARD, PortPlan
from zenflock.mav.sensor_input import PROFILES, SensorInput
from zenflock.mav.setpoint_output import SetpointOutput, arduplane_failsafe_delays
from zenflock.net.node import ZenohNode
from zenflock.params import SensorParams
from zenflock.ratelimit import RateLimitedLog, TokenBucket
from zenflock.security import pki
from zenflock.security.runtime import (
    NetSecurity,
    add_security_args,
    mavlink_signing_key,
    security_report,
)

log = logging.getLogger("zenflock.agent")

#: Wall seconds between two rounds of stream requests while an ArduPlane's stream is missing.
STREAM_REQUEST_PERIOD_S = 1.0


def arduplane_stream_rates(sensors: SensorParams) -> dict[str, float]:
    """The rate (Hz) the "arduplane" profile asks for each message of `codec.ARDUPLANE_STREAM`:
    the scenario's sensor rates (GPS_RAW_INT the GPS fix rate, GLOBAL_POSITION_INT the baro
    rate, ATTITUDE the heading rate, VFR_HUD the airspeed's, which is sampled at the baro
    rate)."""
    return {"GPS_RAW_INT": sensors.gps_rate_hz, "GLOBAL_POSITION_INT": sensors.baro_rate_hz,
            "ATTITUDE": sensors.heading_rate_hz, "VFR_HUD": sensors.baro_rate_hz}


@dataclasses.dataclass
class LoopTimer:
    """Control-loop timing: achieved period and compute time (s)."""

    ticks: int = 0
    overruns: int = 0
    period_sum: float = 0.0
    period_max: float = 0.0
    compute_sum: float = 0.0
    compute_max: float = 0.0
    _last: float | None = None

    def start(self) -> float:
        now = time.perf_counter()
        if self._last is not None:
            p = now - self._last
            self.period_sum += p
            self.period_max = max(self.period_max, p)
        self._last = now
        return now

    def done(self, started: float, period_s: float) -> None:
        c = time.perf_counter() - started
        self.ticks += 1
        self.compute_sum += c
        self.compute_max = max(self.compute_max, c)
        if c > period_s:
            self.overruns += 1

    def stats(self) -> msgs.LoopStats:
        n = max(self.ticks - 1, 1)
        mean_p = self.period_sum / n if self.ticks > 1 else 0.0
        return msgs.LoopStats(
            rate_hz=1.0 / mean_p if mean_p > 0 else 0.0,
            period_mean_s=mean_p, period_max_s=self.period_max,
            compute_mean_s=self.compute_sum / max(self.ticks, 1), compute_max_s=self.compute_max,
            overruns=self.overruns, ticks=self.ticks,
        )


@dataclasses.dataclass(frozen=True)
class AgentOptions:
    """Command-line options of one agent (see `build_parser`)."""

    uav_id: int
    scenario: Scenario
    swarm: str
    clock: str
    router: tuple[str, ...]
    listen: tuple[str, ...]
    port_plan: PortPlan
    out_dir: Path | None
    signing_key: bytes | None
    lockstep_timeout_s: float
    clock_offset_s: float
    lease_s: float | None
    avoidance: str
    ground_timeout_s: float
    mav_bind: str = "127.0.0.1"
    bridge_host: str = "127.0.0.1"
    peers: tuple[str, ...] = ()
    autoconnect: bool = True
    neighbour_delay_ticks: int = 0
    #: Zenoh security (mutual TLS + access control as ``uav<k>``, or insecure)
    security: NetSecurity | None = None
    #: the autopilot's MAVLink profile: "stand-in" or "arduplane" (module doc)
    autopilot: str = "stand-in"


class OnboardAgent:
    """One UAV's onboard process: wiring only; the decisions are AgentCore's."""

    def __init__(self, opts: AgentOptions) -> None:
        self.opts = opts
        sc = opts.scenario
        self.uav_id = opts.uav_id
        self.swarm = opts.swarm
        self.lockstep = opts.clock == "lockstep"
        self.dt_s = 1.0 / sc.control_rate_hz
        self.origin = GeodeticOrigin(lat_deg=sc.origin.lat_deg, lon_deg=sc.origin.lon_deg, alt_m=sc.origin.alt_m)
        # the one way a core is built (zenflock.agent_io.core_for): the harness builds it so too
        self.core = core_for(
            sc, opts.uav_id, avoidance=opts.avoidance, neighbour_delay_ticks=opts.neighbour_delay_ticks,
            peer_failsafe_delay_s=arduplane_failsafe_delays(sc.autopilot_of, sc.uav_ids),
        )
        self.dropped: dict[str, int] = defaultdict(int)
        self.rejected: dict[str, int] = defaultdict(int)
        self.acl: Any = None  # AclDenialCounter of a secure run (set in run())
        # the one command path (zenflock.command_path): the harness serves its scripted commands the same way
        self.commands = AgentCommands(self.core, scenario=sc, now_s=self.now_s, last_t=self._last_t,
                                      bucket=TokenBucket(), on_refused=self._command_refused,
                                      on_heard=self._ground_heard, log=log)
        self.states_sent = 0
        self.states_received: dict[int, int] = defaultdict(int)
        self.live: set[int] = set()
        # lockstep: the scenario's UAVs not seen alive yet; the first tick waits (bounded) for
        # them too, since their liveliness may reach us after the bridge's start (it arrives
        # on our direct link to them, which mutual TLS makes slower to set up than the router's)
        self.not_seen_yet: set[int] = set(sc.uav_ids) - {opts.uav_id}
        self.latest_stamp: dict[int, float] = {}
        self.timer = LoopTimer()
        self.lockstep_timeouts = 0
        self.ground_seen_s: float | None = None
        self.ground_stations: set[str] = set()
        self.used_ages: list[float] = []
        # realtime ages on a common time base (issue 4, item 5): per-peer offset estimate;
        # the sender's HLC stamp (host clock, never skewed by --clock-offset) is kept only
        # to report the age error, it is not used for the ages themselves
        self.clock_offsets: dict[int, ClockOffsetEstimator] = {}
        self.clock_probes: dict[int, TwoWayClockOffset] = {}
        self._hlc_of: dict[int, tuple[float, float]] = {}  # uid -> (stamp on our clock, HLC send time)
        self.age_errors: list[float] = []
        self.last_age_errors: dict[int, float] = {}
        self._ratelog = RateLimitedLog(log)
        self._state_seq = 0
        self._tick_queue: asyncio.Queue[float] = asyncio.Queue()
        self._obstacle_sub: Any = None
        self._states_sub: Any = None
        self._scenario_ids = frozenset(opts.scenario.uav_ids)
        self._sender_of: dict[str, int] = {}  # state key -> UAV id (`keys.uav_id_from_key`)
        self.latest_tick_s = -math.inf  # lockstep: the stamp of the last ClockTick (sim/clock)
        self._tick_obstacles: int | None = None  # lockstep: the last ClockTick's obstacle count
        self._obstacle_stamps: dict[str, float] = {}  # oid -> stamp_s of its last sample taken
        self._wake = asyncio.Event()
        self._leader_q: Any = None
        self._formation_qs: dict[str, tuple[str, Any]] = {}  # kind -> (key, queryable) of the own formation
        self._formation_keys_state: tuple | None = None  # what _formation_qs was made for
        self._stop = asyncio.Event()
        self.failed = False
        self.node: ZenohNode | None = None
        self.mav: MavlinkEndpoint | None = None
        self._pub: Any = None
        self.arduplane = opts.autopilot == "arduplane"
        self.mav_in = SensorInput(self.core, origin=self.origin, sensors=sc.sensors, uav_ids=sc.uav_ids,
                                  lockstep=self.lockstep, now_s=self.now_s, on_tick=self._tick_queue.put_nowait,
                                  warn=self._mav_refused, rejected=self.rejected,
                                  profile=opts.autopilot)  # type: ignore[arg-type]
        self.traffic_received = self.mav_in.traffic_received
        # arduplane: the outer loop to attitude targets, and the stream requests sent
        self.output = SetpointOutput(opts.autopilot, uav_id=self.uav_id, airframe=sc.airframe)
        self.outer = self.output.outer
        self.stream_requests = 0

    # ------------------------------------------------------------------ clock
    def now_s(self) -> float:
        """The run's clock in realtime: wall time plus the injected offset (s)."""
        return time.time() + self.opts.clock_offset_s

    # ------------------------------------------------------------------ MAVLink input
    def on_mavlink(self, msg: Any) -> None:
        """Sensor data and traffic from the autopilot stand-in -> the core, through the
        one MAVLink input path (`zenflock.mav.sensor_input`, which the harness uses too);
        the autopilot's COMMAND_ACKs to the setpoint output (a refused mode request)."""
        if msg.get_type() == "COMMAND_ACK":
            self.output.on_ack(msg)
            return
        self.mav_in.feed(msg)

    def _mav_refused(self, key: str, text: str) -> None:
        self._ratelog.warning(key, "%s", text)

    # ------------------------------------------------------------------ Zenoh input
    def on_state_sample(self, sample: Any) -> None:
        """Lockstep: each state as zenoh hands it to the loop (the subscription's consumer:
        no queue and no task between; the tick that waits for it is woken through `_wake`)."""
        self._on_state(sample, self.now_s())

    def _take_states(self) -> None:
        """Realtime: the states that came since the last tick, taken by the tick itself
        (a polled subscription: no loop wake-up per burst of neighbour states), each with
        the time it arrived on this host's clock."""
        off = self.opts.clock_offset_s
        for arrived, sample in self._states_sub.poll():
            self._on_state(sample, arrived + off)

    def _on_state(self, sample: Any, recv_s: float) -> None:
        """A neighbour's state sample received at recv_s (s, this agent's clock): checked,
        decoded and handed to the core; anything malformed is dropped and counted."""
        if sample.kind != "put":
            return
        try:
            sender = self._sender_of.get(sample.key)
            if sender is None:
                sender = keys.uav_id_from_key(sample.key)
                if len(self._sender_of) < 1024:  # keys of well-formed samples only, bounded
                    self._sender_of[sample.key] = sender
            st = msgs.decode(sample.payload, msgs.State)
        except SchemaError as e:
            self.dropped["state_malformed"] += 1
            self._ratelog.warning("state-bad", "dropped malformed state on %s: %s", sample.key, e)
            return
        assert isinstance(st, msgs.State)
        if st.uav_id != sender:
            self.rejected["state_id_mismatch"] += 1
            self._ratelog.warning("state-id", "state on %s claims uav_id %s", sample.key, st.uav_id)
            return
        if sender == self.uav_id:
            return
        if sender not in self._scenario_ids:
            self.rejected["state_unknown_uav"] += 1
            return
        ks, role, leader_id = peer_input(st)
        if not self.lockstep:
            ks = self._to_own_clock(sender, ks, recv_s, sample.timestamp)
        self.core.on_peer_state(ks, role=role, received_s=recv_s, leader_id=leader_id)
        self.states_received[sender] += 1
        self.latest_stamp[sender] = max(self.latest_stamp.get(sender, -math.inf), st.stamp_s)
        if not st.valid:
            self.dropped["state_invalid_flag"] += 1
        self._wake.set()

    def _to_own_clock(self, sender: int, ks: Any, recv_s: float, hlc_s: float | None) -> Any:
        """Realtime: the peer's stamp moved onto this agent's clock with the offset estimate
        (two-way probes of uav/<id>/clock; before the first answer, the windowed minimum of
        receive time - stamp), so ages use a common time base."""
        est = self.clock_offsets.setdefault(sender, ClockOffsetEstimator())
        est.add(recv_s, ks.stamp_s)
        # the two-way estimate once a probe was answered (a link's latency does not leak
        # into it); the one-way minimum until then
        off = self._offset_of(sender) or 0.0
        local = ks.restamped(ks.stamp_s + off)
        if hlc_s is not None:
            self._hlc_of[sender] = (local.stamp_s, hlc_s)
        return local

    def _offset_of(self, uid: int) -> float | None:
        """Our clock minus peer uid's (s): two-way if probed, else the one-way minimum."""
        p = self.clock_probes.get(uid)
        if p is not None and p.offset_s is not None:
            return p.offset_s
        e = self.clock_offsets.get(uid)
        return None if e is None else e.offset_s

    async def _liveliness_task(self, sub: Any) -> None:
        async for ev in sub:
            try:
                uid = keys.uav_id_from_key(ev.key)
            except SchemaError:
                self.dropped["liveliness_bad_key"] += 1
                continue
            if uid == self.uav_id:
                continue
            if ev.kind == "put":
                self.live.add(uid)
                self.not_seen_yet.discard(uid)
                self.core.on_peer_alive(uid)
                log.info("UAV %d is alive", uid)
            else:
                self.live.discard(uid)
                was_leader = self.core.leader_id
                self.core.on_peer_lost(uid)
                log.warning("UAV %d lost (liveliness)", uid)
                if self.core.leader_id != was_leader:
                    self._on_leader_change(was_leader)
            self._wake.set()

    async def _ground_task(self, sub: Any) -> None:
        """Ground stations' liveliness tokens: the leader's ground link."""
        async for ev in sub:
            if ev.kind == "put":
                self.ground_stations.add(ev.key)
            else:
                self.ground_stations.discard(ev.key)
            self.ground_seen_s = time.monotonic()

    async def _obstacles_task(self, sub: Any) -> None:
        async for sample in sub:
            self._on_obstacle(sample)

    def _on_obstacle(self, sample: Any) -> None:
        try:
            oid = keys.oid_from_key(sample.key)
        except SchemaError:
            self.dropped["obstacle_bad_key"] += 1
            return
        if sample.kind == "delete":
            self.core.remove_obstacle(oid)
            self._obstacle_stamps.pop(oid, None)
            return
        try:
            ob = msgs.decode(sample.payload, msgs.ObstacleMsg)
        except SchemaError as e:
            self.dropped["obstacle_malformed"] += 1
            self._ratelog.warning("obs-bad", "dropped malformed obstacle on %s: %s", sample.key, e)
            return
        assert isinstance(ob, msgs.ObstacleMsg)
        if ob.oid != oid:
            self.rejected["obstacle_oid_mismatch"] += 1
            self._ratelog.warning("obs-oid", "obstacle on %s claims oid %r", sample.key, ob.oid)
            return
        self.core.set_obstacle(msgs.to_obstacle(ob))
        self._obstacle_stamps[oid] = ob.stamp_s
        self._wake.set()  # a lockstep tick may be waiting for it (_wait_for_neighbours)

    async def _clock_task(self, sub: Any) -> None:
        """Lockstep: the bridge's ClockTick k (sim/clock) follows tick k's obstacle samples
        and deletions on the same session and priority, but zenoh hands each subscription
        over on a thread of its own, so they may reach the loop after it: the obstacles
        queued so far are taken in now, and the ClockTick's count of the tick's obstacle
        samples (`ClockTick.obstacles`) tells `_wait_for_neighbours` whether they are all
        in before tick k may run. Obstacles never race the MAVLink tick."""
        async for sample in sub:
            try:
                tick = msgs.decode(sample.payload, msgs.ClockTick)
            except SchemaError as e:
                self.dropped["clock_tick_malformed"] += 1
                self._ratelog.warning("tick-bad", "dropped malformed clock tick: %s", e)
                continue
            assert isinstance(tick, msgs.ClockTick)
            obs = self._obstacle_sub
            while obs is not None:
                try:
                    self._on_obstacle(obs.get_nowait())
                except IndexError:
                    break
            if tick.stamp_s >= self.latest_tick_s:
                self.latest_tick_s = tick.stamp_s
                self._tick_obstacles = tick.obstacles
            self._wake.set()

    def _on_leader_change(self, previous: int) -> None:
        lead = self.core.leader_id
        log.warning("leader %d lost: UAV %d leads now (lowest live follower id)", previous, lead)
        if lead == self.uav_id and self.node is not None:
            ann = msgs.LeaderAnnouncement(uav_id=self.uav_id, stamp_s=self.now_s(), leader_id=lead,
                                          rule="lowest_live_id", epoch=self.core.counters["leader_changes"],
                                          previous_leader_id=previous)
            self.node.put(keys.leader_announcement(self.swarm, self.uav_id), msgs.encode(ann))
            self._declare_leader_queryable()

    # ------------------------------------------------------------------ commands
    def _command_refused(self, reason: str) -> None:
        self.rejected[reason] += 1

    def _ground_heard(self) -> None:
        self.ground_seen_s = time.monotonic()

    async def _on_leader_cmd(self, _key: str, payload: bytes) -> bytes:
        return self.commands.leader(payload, monotonic_s=time.monotonic())

    async def _on_formation_cmd(self, _key: str, payload: bytes) -> bytes:
        return self.commands.formation(payload, monotonic_s=time.monotonic())

    async def _on_one_formation_cmd(self, key: str, payload: bytes) -> bytes:
        try:
            fid = keys.formation_of_cmd_key(key)
        except SchemaError as e:  # a wildcard query: which formation is not said
            self.rejected["command_formation_key"] += 1
            return msgs.encode(msgs.CommandReply(seq=0, stamp_s=self._last_t(), uav_id=self.uav_id, accepted=False,
                                                 reason=f"name one formation: {e.reason}"))
        return self.commands.formation(payload, monotonic_s=time.monotonic(), only=fid)

    async def _on_swarm_cmd(self, _key: str, payload: bytes) -> bytes:
        return self.commands.swarm(payload, monotonic_s=time.monotonic())

    async def _on_clock(self, _key: str, payload: bytes) -> bytes:
        """Two-way time probe: echo the asker's t1 with our clock now."""
        t2 = self.now_s()
        try:
            t1 = float(json.loads(payload)["t1_s"])
        except (ValueError, KeyError, TypeError):
            self.rejected["clock_probe_malformed"] += 1
            t1 = math.nan
        if not math.isfinite(t1):
            return msgs.encode(msgs.ClockPong(uav_id=self.uav_id, stamp_s=t2, t1_s=0.0))
        return msgs.encode(msgs.ClockPong(uav_id=self.uav_id, stamp_s=t2, t1_s=t1))

    async def _clock_probe_loop(self) -> None:
        """Realtime: probe every live peer's clock once a second (two-way offset)."""
        while not self._stop.is_set():
            for uid in sorted(self.live):
                if self.node is None:
                    break
                t1 = self.now_s()
                replies = await self.node.get(keys.clock(self.swarm, uid), json.dumps({"t1_s": t1}).encode(),
                                              timeout_s=1.0)
                t3 = self.now_s()
                for r in replies:
                    if not r.ok:
                        continue
                    try:
                        pong = msgs.decode(r.payload, msgs.ClockPong)
                    except SchemaError:
                        self.dropped["clock_pong_malformed"] += 1
                        continue
                    assert isinstance(pong, msgs.ClockPong)
                    if pong.uav_id == uid and pong.t1_s == t1:
                        self.clock_probes.setdefault(uid, TwoWayClockOffset()).add(t1, pong.stamp_s, t3)
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(1.0):
                    await self._stop.wait()

    async def _on_status(self, _key: str, _payload: bytes) -> bytes:
        return msgs.encode(self.status())

    def _declare_leader_queryable(self) -> None:
        """Declare cmd/leader if this agent serves it now (`command_path.serves`: a new
        leader of a formation other than the first lead one does not)."""
        if self._leader_q is None and self.node is not None and serves(self.core, "leader"):
            self._leader_q = self.node.declare_queryable(command_key(self.swarm, "leader"), self._on_leader_cmd)

    def _sync_leader_role(self) -> None:
        """Serve cmd/leader exactly while this agent serves it (`command_path.serves`: it
        leads the first lead formation; the lead can pass to it, or it can learn on joining
        that another UAV leads); with several formations, also the keys of its own formation
        (`_sync_formation_keys`)."""
        if serves(self.core, "leader"):
            self._declare_leader_queryable()
        elif self._leader_q is not None:
            self._leader_q.close()
            self._leader_q = None
            log.info("UAV %d does not lead (leader %d): cmd/leader withdrawn", self.uav_id, self.core.leader_id)
        if self.core.formations is not None or self._formation_qs:
            self._sync_formation_keys()

    def _sync_formation_keys(self) -> None:
        """Several formations: serve formation/<own id>/cmd/swarm and /cmd/leader while
        `command_path.serves` says so (every member; the leader of a lead formation);
        re-declared when a split, a merge or a succession changes them."""
        core = self.core
        # called every tick: the keys are rebuilt only when what decides them changed
        state = (core.formations, core.formation_id, core.is_leader, self.node is not None)
        if state == self._formation_keys_state:
            return
        self._formation_keys_state = state
        want: dict[str, str] = {}
        if core.formations is not None and self.node is not None:
            fid = core.formation_id
            want = {kind: command_key(self.swarm, kind, fid) for kind in ("leader", "swarm") if serves(core, kind, fid)}
        for kind in ("leader", "swarm"):
            have = self._formation_qs.get(kind)
            if have is not None and have[0] != want.get(kind):
                have[1].close()
                del self._formation_qs[kind]
            if kind in want and kind not in self._formation_qs and self.node is not None:
                handler = self._on_leader_cmd if kind == "leader" else self._on_formation_swarm_cmd
                self._formation_qs[kind] = (want[kind], self.node.declare_queryable(want[kind], handler))

    async def _on_formation_swarm_cmd(self, _key: str, payload: bytes) -> bytes:
        """hold / rtl / resume of this formation only; a split or a merge changes every
        agent's formations and is refused here (it goes to cmd/swarm)."""
        try:
            cmd = msgs.decode(payload, msgs.SwarmCommand)
        except SchemaError:
            cmd = None
        if isinstance(cmd, msgs.SwarmCommand) and cmd.action in ("split", "merge"):
            self.rejected["command_structure_on_formation_key"] += 1
            return msgs.encode(msgs.CommandReply(
                seq=cmd.seq, stamp_s=self._last_t(), uav_id=self.uav_id, accepted=False,
                reason=f"{cmd.action} changes every formation: send it to cmd/swarm"))
        return self.commands.swarm(payload, monotonic_s=time.monotonic())

    # ------------------------------------------------------------------ status
    def status(self) -> msgs.Status:
        core = self.core
        ages = {u: max(0.0, a) for u, a in core.neighbour_ages().items()}
        autopilot = self.mav is not None and self.mav.peer_alive()
        leader_path = core.is_leader or core.leader_id in core.neighbours.usable(self._last_t())
        notes = []
        if not autopilot:
            notes.append("autopilot link lost")
        if not leader_path:
            notes.append("no path to the leader: holding the last leader command")
        stale = [u for u, a in ages.items() if a > self.opts.scenario.neighbour_max_age_s]
        if stale:
            notes.append(f"stale neighbours {stale}")
        if core.geofence_active:
            notes.append("geofence: turning home")
        if self.arduplane:
            notes.extend(self._arduplane_notes())
        health = "ok" if not notes else "degraded"
        counters = {**{f"core_{k}": v for k, v in core.counters.items()},
                    **{f"neighbours_{k}": v for k, v in core.neighbours.counters.items()}}
        rejected = {**dict(self.rejected), **{f"estimator_{k}": v for k, v in core.estimator.rejected.items() if v}}
        if core.counters.get("rejected_traffic"):  # traffic reports the core refused (own id, out of order, NaN)
            rejected["traffic_rejected"] = core.counters["rejected_traffic"]
        dropped = {**dict(self.dropped), "lockstep_timeouts": self.lockstep_timeouts}
        if self.acl is not None:  # refused by this node's Zenoh access control (never decoded)
            rejected["acl"] = self.acl.total()
        if self.mav is not None:
            for k, v in self.mav.counters.items():
                if k.startswith("rx_") and k != "rx_ok" and v:
                    rejected[f"mavlink_{k}"] = v
        dropped.update({k: v for k, v in counters.items() if k.startswith("neighbours_")})
        return msgs.Status(
            uav_id=self.uav_id, stamp_s=self._last_t(), role="leader" if core.is_leader else "follower",
            health=health, loop=self.timer.stats(),
            links=msgs.LinkFlags(autopilot=autopilot, ground=bool(self.ground_stations),
                                 leader_path=leader_path, mesh=bool(core.neighbours.usable(self._last_t()))),
            neighbour_ages_s=ages, dropped={k: int(v) for k, v in dropped.items()},
            rejected={k: int(v) for k, v in rejected.items()}, leader_id=core.leader_id,
            mode=core.mode, notes=tuple(notes),
            clock_offsets_s={u: o for u in self.clock_offsets if (o := self._offset_of(u)) is not None},
            neighbour_age_errors_s=dict(self.last_age_errors),
            slot_error_m=self._slot_error_m(),
        )

    def _slot_error_m(self) -> float | None:
        """The last decision's distance (m) from the own slot (None for a leader flying its
        command, or not finite: a NaN would make the status unencodable)."""
        out = self.core.last_output
        se = out.diagnostics.slot_error_m if out is not None else None
        return se if se is not None and math.isfinite(se) else None

    def _last_t(self) -> float:
        return self.core.own.stamp_s if self.core.own is not None else self.now_s()

    def _arduplane_notes(self) -> list[str]:
        """What keeps an ArduPlane from flying the targets: not in GUIDED, stream missing."""
        notes = []
        hb = self.mav.last_heartbeat if self.mav is not None else None
        if hb is not None:
            mode = codec.parse_heartbeat(hb).arduplane_mode
            if mode is not codec.ArduPlaneMode.GUIDED:
                notes.append(f"autopilot in {mode.name if mode is not None else 'an unknown mode'}, "
                             "not GUIDED: attitude targets ignored")
        missing = [m for m in codec.ARDUPLANE_STREAM if not self.mav_in.received[m]]
        if missing:
            notes.append(f"autopilot stream missing {missing}")
        return notes

    # ------------------------------------------------------------------ tick
    def _publish_state(self, t_s: float, valid: bool = True) -> None:
        own = self.core.own
        if own is None or self._pub is None:
            return
        self._state_seq += 1
        st = own_state_message(self.core, seq=self._state_seq, valid=valid)
        try:
            # realtime: an HLC stamp rides along (the receiver's age-error reference)
            self._pub.put(msgs.encode(st), stamp=not self.lockstep)
            self.states_sent += 1
        except SchemaError as e:  # a non-finite estimate: published invalid once, not held
            self.rejected["own_state_unencodable"] += 1
            self._ratelog.warning("own-bad", "own state not publishable: %s", e)

    def _send_setpoint(self, sp: Any) -> None:
        """The tick's setpoint to the autopilot: as an acceleration setpoint (stand-in) or,
        through the outer loop, as an attitude target (arduplane); time_boot_ms = the
        tick's stamp in lockstep (the bridge matches it to the tick), ms since the agent's
        start in realtime."""
        if self.mav is None:
            return
        try:
            stamp = sp.stamp_s if self.lockstep else (time.monotonic() - self._boot)
            out = self.output.messages(self.core, sp, stamp_s=stamp, origin=self.origin)
            with self.mav.batch():  # a mode change or guided point rides with the setpoint
                for msg in out:
                    self.mav.send(msg)
        except SchemaError as e:
            self.rejected["setpoint_unencodable"] += 1
            self._ratelog.warning("sp-bad", "setpoint not sent: %s", e)

    def _request_stream(self) -> list[str]:
        """One round of MAV_CMD_SET_MESSAGE_INTERVAL for every message of the ArduPlane
        stream not received yet; returns those asked for."""
        missing = [m for m in codec.ARDUPLANE_STREAM if not self.mav_in.received[m]]
        if self.mav is None:
            return missing
        rates = arduplane_stream_rates(self.opts.scenario.sensors)
        for m in missing:
            self.mav.send(codec.build_message_interval_request(m, rates[m], target_system=self.uav_id,
                                                               target_component=COMP_AUTOPILOT))
            self.stream_requests += 1
        return missing

    async def _stream_request_loop(self) -> None:
        """arduplane: ask for the stream at start and again every STREAM_REQUEST_PERIOD_S
        until each message of it has come."""
        while not self._stop.is_set():
            if not self._request_stream():
                log.info("UAV %d: the autopilot's stream is in (%d requests)", self.uav_id, self.stream_requests)
                return
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._stop.wait(), timeout=STREAM_REQUEST_PERIOD_S)

    def _record_ages(self, t_s: float | None = None) -> None:
        entries = self.core.neighbours.entries
        for u, a in self.core.neighbour_ages().items():
            if u in self.live:
                self.used_ages.append(a)
                hlc = self._hlc_of.get(u)
                e = entries.get(u)
                if t_s is not None and hlc is not None and e is not None and e.state.stamp_s == hlc[0]:
                    # true age: on the host's clock, from the sender's HLC send stamp
                    err = a - ((t_s - self.opts.clock_offset_s) - hlc[1])
                    self.age_errors.append(err)
                    self.last_age_errors[u] = err
        if len(self.used_ages) > 200_000:
            del self.used_ages[:100_000]
        if len(self.age_errors) > 200_000:
            del self.age_errors[:100_000]

    async def _realtime_loop(self) -> None:
        state_period = 1.0 / self.opts.scenario.state_rate_hz
        next_state_t = -math.inf
        next_t = time.monotonic()
        while not self._stop.is_set():
            started = self.timer.start()
            self._take_states()
            t = self.now_s()
            self.commands.apply_due(t)
            self.core.estimate(t)
            if t >= next_state_t:  # state rate on a time schedule, whatever the control rate
                self._publish_state(t)
                next_state_t = max(next_state_t + state_period, t - state_period / 2)
            out = self.core.control(t)
            self._sync_leader_role()
            self._send_setpoint(out.setpoint)
            self._record_ages(t)
            self.timer.done(started, self.dt_s)
            next_t += self.dt_s
            delay = next_t - time.monotonic()
            if delay < -5 * self.dt_s:  # far behind: do not try to catch up in a burst
                next_t = time.monotonic()
                delay = 0.0
            # a plain sleep: run() cancels this task on stop (wait_for on the stop event made
            # a task, a future and a timeout on every tick: ~25 us of CPU each)
            await asyncio.sleep(max(0.0, delay))

    async def _lockstep_loop(self) -> None:
        while not self._stop.is_set():
            t = await self._tick_queue.get()  # run() cancels this task on stop
            started = self.timer.start()
            self.commands.apply_due(t)
            self.core.estimate(t)
            self._publish_state(t)
            await self._wait_for_neighbours(t)
            out = self.core.control(t)
            self._sync_leader_role()
            self._send_setpoint(out.setpoint)
            self._record_ages()
            self.timer.done(started, self.dt_s)

    def _obstacles_of_tick(self, t: float) -> bool | None:
        """Lockstep: are all the obstacle samples of the tick of t in (None: the ClockTick
        of t did not count them, or is not here)?"""
        n = self._tick_obstacles
        if n is None or abs(self.latest_tick_s - t) > 1e-9:
            return None
        return sum(1 for s in self._obstacle_stamps.values() if s >= t - 1e-9) >= n

    def _drop_obstacles_before(self, t: float) -> None:
        """Lockstep, with every obstacle of the tick of t in: an obstacle the bridge did not
        publish at t is no longer live (its delete may still be on its way), as the harness
        removes it on the same tick."""
        for oid in [o for o, s in self._obstacle_stamps.items() if s < t - 1e-9]:
            del self._obstacle_stamps[oid]
            self.core.remove_obstacle(oid)

    async def _wait_for_neighbours(self, t: float) -> None:
        """Lockstep: hold the tick until every live UAV's state stamped >= t is in,
        bounded by --lockstep-timeout (liveliness loss ends the wait at once). The first
        tick also waits for the scenario's UAVs not seen alive yet (once: a UAV that never
        starts costs one timeout)."""
        deadline = time.monotonic() + self.opts.lockstep_timeout_s
        while True:
            expected = self.live | self.not_seen_yet  # not_seen_yet is empty after the first tick
            missing: list[Any] = [u for u in expected if self.latest_stamp.get(u, -math.inf) < t - 1e-9]
            complete = self._obstacles_of_tick(t)
            if self.latest_tick_s < t - 1e-9:
                missing.append("sim/clock")  # the tick's obstacles are not all in yet
            elif complete is False:
                missing.append("sim/obstacle")  # the ClockTick came before some of them
            if not missing:
                if complete:
                    self._drop_obstacles_before(t)
                break
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self.lockstep_timeouts += 1
                self._ratelog.warning("ls-timeout", "tick t=%.3f: no state from %s in time", t, missing)
                break
            self._wake.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(remaining):
                    await self._wake.wait()
        self.not_seen_yet.clear()

    async def _heartbeat_loop(self) -> None:
        while not self._stop.is_set():
            if self.mav is not None:
                self.mav.send(codec.build_agent_heartbeat())
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._stop.wait(), timeout=1.0)

    async def _ground_watch(self) -> None:
        """Ground link lost at the leader: after ground_timeout_s without any ground
        command (once one has been seen), loiter."""
        while not self._stop.is_set():
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._stop.wait(), timeout=1.0)
            if self.ground_stations:
                self.ground_seen_s = time.monotonic()
            gt = self.opts.ground_timeout_s
            if (gt > 0 and self.core.is_leader and self.ground_seen_s is not None
                    and time.monotonic() - self.ground_seen_s > gt and self.core.mode == "formation"):
                log.warning("ground link lost for %.0f s: loitering", gt)
                self.core.set_mode("hold")
                self.ground_seen_s = None  # one loiter per loss; a returning ground station re-arms it

    # ------------------------------------------------------------------ run
    async def run(self) -> int:
        o = self.opts
        self._boot = time.monotonic()
        extra = None if o.autoconnect else {"scouting/gossip/autoconnect": {"router": [], "peer": ["router"]}}
        sec = o.security or NetSecurity.insecure(self.swarm)
        settings = sec.peer(pki.uav_identity(self.uav_id), listen=o.listen, connect=(*o.router, *o.peers),
                            lease_s=o.lease_s, extra=extra)
        self.acl = sec.count_refusals()
        tlog = o.out_dir / f"uav{self.uav_id}.tlog" if o.out_dir is not None else None
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, self._stop.set)
        async with ZenohNode(settings, name=f"agent{self.uav_id}") as node, MavlinkEndpoint(
            local_addr=(o.mav_bind, o.port_plan.agent_port(self.uav_id)),
            remote_addr=(o.bridge_host, o.port_plan.vehicle_port(self.uav_id)),
            system_id=self.uav_id, component_id=COMP_ONBOARD, peer_system=self.uav_id,
            peer_component=COMP_AUTOPILOT, signing_key=o.signing_key, tlog_path=tlog,
            on_message=self.on_mavlink,
        ) as mav:
            self.node, self.mav = node, mav
            congestion = "block" if self.lockstep else "drop"
            self._pub = node.publisher(keys.state(self.swarm, self.uav_id), congestion=congestion)
            subs = [
                # not our own; lockstep: handed to `on_state_sample`, realtime: taken by the tick (`_take_states`)
                node.subscribe(keys.all_states(self.swarm), maxsize=4096, remote_only=True, polled=not self.lockstep,
                               consumer=self.on_state_sample if self.lockstep else None),
                node.liveliness_subscribe(keys.all_alive(self.swarm), history=True),
                node.subscribe(keys.all_obstacles(self.swarm), maxsize=1024),
                node.liveliness_subscribe(keys.all_gcs_alive(self.swarm), history=True),
            ]
            self._states_sub, self._obstacle_sub = subs[0], subs[2]
            clock_sub = node.subscribe(keys.sim_clock(self.swarm), maxsize=1024) if self.lockstep else None
            node.declare_queryable(keys.status(self.swarm, self.uav_id), self._on_status)
            node.declare_queryable(keys.clock(self.swarm, self.uav_id), self._on_clock)
            node.declare_queryable(keys.cmd_formation(self.swarm), self._on_formation_cmd)
            # formation/<id>/cmd/formation: every agent reshapes that formation (all keep the same set)
            node.declare_queryable(keys.formation_cmd(self.swarm, "*", "formation"), self._on_one_formation_cmd)
            node.declare_queryable(keys.cmd_swarm(self.swarm), self._on_swarm_cmd)
            token = node.liveliness_token(keys.alive(self.swarm, self.uav_id))
            tasks = [
                asyncio.create_task(self._liveliness_task(subs[1]), name="liveliness"),
                asyncio.create_task(self._obstacles_task(subs[2]), name="obstacles"),
                *([] if clock_sub is None else [asyncio.create_task(self._clock_task(clock_sub), name="sim_clock")]),
                asyncio.create_task(self._ground_task(subs[3]), name="ground_link"),
                asyncio.create_task(self._heartbeat_loop(), name="heartbeat"),
                *([asyncio.create_task(self._stream_request_loop(), name="stream_request")] if self.arduplane else []),
                asyncio.create_task(self._ground_watch(), name="ground"),
                *([] if self.lockstep else [asyncio.create_task(self._clock_probe_loop(), name="clock_probe")]),
                asyncio.create_task(self._lockstep_loop() if self.lockstep else self._realtime_loop(), name="control"),
            ]
            for tk in tasks:
                tk.add_done_callback(self._task_died)
            print(f"AGENT READY uav={self.uav_id} clock={o.clock} autopilot={o.autopilot}", flush=True)
            log.info("UAV %d up: %s clock, MAVLink %d<->%d", self.uav_id, o.clock,
                     o.port_plan.agent_port(self.uav_id), o.port_plan.vehicle_port(self.uav_id))
            await self._stop.wait()
            log.info("UAV %d stopping", self.uav_id)
            # final invalid state, so the others drop us at once
            self._publish_state(self._last_t(), valid=False)
            for tk in tasks:
                tk.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            with contextlib.suppress(Exception):
                token.undeclare()
            self._write_report()
        return 1 if self.failed else 0

    def _task_died(self, task: asyncio.Task[None]) -> None:
        """A loop of the agent ended with an error: log it and stop the agent (exit 1),
        rather than fly on with a dead loop."""
        if task.cancelled() or task.exception() is None:
            return
        exc = task.exception()
        log.critical("task %s died: %r", task.get_name(), exc, exc_info=exc)
        self.failed = True
        self._stop.set()

    def _write_report(self) -> None:
        if self.opts.out_dir is None:
            return
        ages = sorted(self.used_ages)

        def pct(p: float) -> float | None:
            return ages[min(len(ages) - 1, int(p * len(ages)))] if ages else None

        rep = {
            "uav_id": self.uav_id,
            "clock": self.opts.clock,
            "states_sent": self.states_sent,
            "states_received": {str(k): v for k, v in self.states_received.items()},
            "lockstep_timeouts": self.lockstep_timeouts,
            "late_commands": self.commands.server.late,
            "leader_id": self.core.leader_id,
            "mode": self.core.mode,
            "counters": dict(self.core.counters),
            "neighbour_counters": dict(self.core.neighbours.counters),
            "dropped": dict(self.dropped),
            "rejected": dict(self.rejected),
            "zenoh_security": security_report(self.opts.security, self.acl),
            "estimator_rejected": dict(self.core.estimator.rejected),
            # the other airframes' own broadcasts (ADSB_VEHICLE from our autopilot)
            "traffic": {"received": {str(k): v for k, v in sorted(self.traffic_received.items())},
                        "used": self.core.counters.get("traffic_reports", 0),
                        "rejected_by_core": self.core.counters.get("rejected_traffic", 0),
                        "malformed": self.rejected.get("mavlink_adsb_vehicle", 0),
                        "lost_tracks": self.core.counters.get("lost_tracks", 0)},
            "mavlink": dict(self.mav.counters) if self.mav is not None else {},
            "autopilot": {"profile": self.opts.autopilot,
                          "received": dict(self.mav_in.received),
                          "stream_requests": self.stream_requests,
                          "outer_loop": dict(self.outer.counters) if self.outer is not None else {}},
            "loop": msgs.asdict(self.timer.stats()),
            "neighbour_age_used_s": {"p50": pct(0.5), "p95": pct(0.95), "max": ages[-1] if ages else None},
            "clock_sync": self._clock_report(),
        }
        path = self.opts.out_dir / f"agent{self.uav_id}.json"
        path.write_text(json.dumps(rep, indent=2) + "\n")


    def _clock_report(self) -> dict[str, Any]:
        """Time base of the ages and, in realtime, the offset estimates and the age error."""
        if self.lockstep:
            return {"base": "sim clock (lockstep): ages exact by construction", "clock_offset_s": self.opts.clock_offset_s,
                    "neighbour_delay_ticks": self.opts.neighbour_delay_ticks}
        errs = sorted(abs(e) for e in self.age_errors)
        return {
            "base": "own clock; peers' stamps corrected by a two-way (NTP-style) offset estimate",
            "clock_offset_s": self.opts.clock_offset_s,
            "offsets_s": {str(u): self._offset_of(u) for u in self.clock_offsets},
            "two_way_rtt_s": {str(u): p.rtt_s for u, p in self.clock_probes.items()},
            "age_error_s": {"samples": len(errs),
                            "p50_abs": errs[len(errs) // 2] if errs else None,
                            "p95_abs": errs[min(len(errs) - 1, int(0.95 * len(errs)))] if errs else None,
                            "max_abs": errs[-1] if errs else None,
                            "reference": "sender's Zenoh HLC stamp (host clock, unskewed)"},
        }


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="zenflock-agent", description="zenflock onboard agent (one UAV)")
    p.add_argument("--uav", type=int, required=True, help="UAV id (MAVLink system id, 1..254)")
    p.add_argument("--scenario", default="default", help="shipped scenario name or TOML file")
    p.add_argument("--swarm", default=None, help="swarm id (default: the scenario's)")
    p.add_argument("--clock", choices=("realtime", "lockstep"), default=None, help="default: the scenario's")
    p.add_argument("--router", action="append", default=None,
                   help="router endpoint (repeatable; default tls/127.0.0.1:7447, tcp/ with --insecure)")
    p.add_argument("--listen", action="append", default=None,
                   help="own Zenoh listen endpoint (default tls/127.0.0.1:0, tcp/ with --insecure)")
    p.add_argument("--port-offset", type=int, default=0, help="shift every MAVLink port by this much")
    p.add_argument("--out", default=None, help="folder for the tlog and the final report")
    add_security_args(p)
    p.add_argument("--signing-key-file", default=None,
                   help="MAVLink 2 signing: file with 32 raw bytes or a passphrase (default: the key folder's "
                        "mavlink.key; unsigned only with --insecure)")
    p.add_argument("--lockstep-timeout", type=float, default=2.0, help="wall seconds to wait for neighbours per tick")
    p.add_argument("--clock-offset", type=float, default=0.0, help="seconds added to this process's wall clock (skew injection)")
    p.add_argument("--lease", type=float, default=None, help="Zenoh link lease (s): how fast a silent agent is seen gone")
    p.add_argument("--avoidance", choices=("composite", "improved", "classic", "off"), default="composite")
    p.add_argument("--ground-timeout", type=float, default=60.0,
                   help="leader loiters this long after the last ground station left (0 = never); armed once one was seen")
    p.add_argument("--peer", action="append", default=None,
                   help="connect to this peer endpoint too (repeatable; e.g. a link shaper's relay)")
    p.add_argument("--no-autoconnect", action="store_true",
                   help="do not connect to peers found by gossip: UAV links only through --peer endpoints")
    p.add_argument("--neighbour-delay-ticks", type=int, default=0,
                   help="lockstep delay model: peers' states reach the law N ticks late (models delay; not the network)")
    p.add_argument("--mav-bind", default="127.0.0.1", help="address the MAVLink link binds (0.0.0.0 in a container)")
    p.add_argument("--bridge-host", default="127.0.0.1", help="host of the sim bridge / autopilot (MAVLink peer)")
    p.add_argument("--autopilot", choices=PROFILES, default=None,
                   help="the autopilot's MAVLink profile: 'stand-in' (the point-mass stand-in: acceleration setpoints, "
                        "HIL_GPS/ALTITUDE in) or 'arduplane' (a real ArduPlane in GUIDED: SET_ATTITUDE_TARGET out, "
                        "GPS_RAW_INT/GLOBAL_POSITION_INT in); default: the one of the UAV's plant in the scenario "
                        "(point-mass: stand-in, jsbsim: arduplane)")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def options_from_args(ns: argparse.Namespace) -> AgentOptions:
    sc = load_scenario(ns.scenario)
    if ns.uav not in sc.uav_ids:
        raise ConfigError("--uav", f"UAV {ns.uav} is not in scenario {sc.name!r} (ids {list(sc.uav_ids)})")
    if ns.lockstep_timeout <= 0:
        raise ConfigError("--lockstep-timeout", "must be > 0")
    if ns.neighbour_delay_ticks < 0:
        raise ConfigError("--neighbour-delay-ticks", "must be >= 0")
    swarm = keys.validate_swarm(ns.swarm or sc.swarm)
    sec = NetSecurity.from_args(ns, swarm=swarm, who=f"zenflock-agent uav{ns.uav}")
    router = sec.check_endpoints("--router", ns.router or [sec.default_router])
    listen = sec.check_endpoints("--listen", ns.listen or [sec.default_listen])
    peers = sec.check_endpoints("--peer", ns.peer or [])
    out = Path(ns.out) if ns.out else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    return AgentOptions(
        uav_id=ns.uav, scenario=sc, swarm=swarm,
        clock=ns.clock or sc.clock, router=tuple(router),
        listen=tuple(listen), port_plan=PortPlan(port_offset=ns.port_offset),
        out_dir=out, signing_key=mavlink_signing_key(ns.signing_key_file, sec),
        lockstep_timeout_s=ns.lockstep_timeout, clock_offset_s=ns.clock_offset, lease_s=ns.lease,
        avoidance=ns.avoidance, ground_timeout_s=ns.ground_timeout,
        mav_bind=ns.mav_bind, bridge_host=_resolve_host(ns.bridge_host),
        peers=tuple(peers), autoconnect=not ns.no_autoconnect,
        neighbour_delay_ticks=ns.neighbour_delay_ticks, security=sec,
        autopilot=ns.autopilot or sc.autopilot_of(ns.uav),
    )


def _resolve_host(host: str) -> str:
    """A host name (e.g. a compose service) to the IPv4 address the UDP link sends to."""
    import socket

    try:
        return socket.gethostbyname(host)
    except OSError as e:
        raise ConfigError("--bridge-host", f"cannot resolve {host!r}: {e}") from None


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if ns.verbose else logging.INFO,
                        format=f"%(asctime)s %(levelname)s uav{ns.uav} %(name)s: %(message)s")
    try:
        opts = options_from_args(ns)
        return aio.run(OnboardAgent(opts).run())
    except ZenflockError as e:
        print(f"zenflock-agent: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0


if __name__ == "__main__":
    sys.exit(main())
