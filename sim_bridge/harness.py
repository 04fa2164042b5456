"""In-process, deterministic, seeded simulation harness: the distributed run without the network.

Steps N agents' decision code (`onboard.core.agent_core.AgentCore`, the very class the
onboard agent process runs) against the one World the bridge process steps
(`sim_bridge.world`), in the bridge's lockstep order: at tick k the scripted commands due,
the world's sim commands and faults, the agents' scheduled commands; every agent gets its
sensor data for t_k as MAVLink messages built by the bridge's builders
(`sim_bridge.autopilot_mav`) and read by the agent's input path (`zenflock.mav.sensor_input`),
through `codec.as_received` (the float32 fields of the wire); publishes its estimate
stamped t_k (encoded and decoded as on Zenoh, `zenflock.agent_io`); reads the others'
estimates and the obstacles (also through their JSON); decides its setpoint, which goes
to its autopilot as SET_POSITION_TARGET_LOCAL_NED (built, as received, parsed); the world
then integrates to t_{k+1}. Nothing differs from `zenflock up --clock lockstep` but the
transport (tests/test_one_system.py compares the two truth.csv files).

Frame: local ENU (x east, y north, h up), metres, seconds of simulated time. The same
scenario and seed give bit-identical trajectories (one numpy Generator per random source,
spawned from the scenario's seed).
"""

from __future__ import annotations

import contextlib
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from onboard.core import horizontal as hz
from onboard.core.agent_core import AgentCore
from onboard.core.delay import DelayLine, DelayModel
from onboard.core.graph import FormationGraph
from onboard.core.monitors import applies, theorem1_margins, theorem2_margin
from onboard.core.types import KinematicState, Obstacle
from sim_bridge.autopilot_mav import (
    arduplane_sensor_messages,
    autopilot_input,
    sensor_messages,
    system_time,
    traffic_messages,
)
from sim_bridge.world import OBSTACLES_HEADER, TRUTH_HEADER, World, encode_sim_reply, obstacle_rows
from zenflock import messages as msgs
from zenflock.agent_io import core_for, own_state_message, peer_input
from zenflock.command_path import (
    COMMAND_LEAD_S,
    AgentCommands,
    ScheduleWatch,
    resend_record,
    serves,
)
from zenflock.config import Scenario
from zenflock.errors import SchemaError
from zenflock.evaluation import (
    Trajectories,
    estimation_errors,
    formation_errors,
    obstacle_clearances,
    pair_separations,
)
from zenflock.frames import GeodeticOrigin
from zenflock.mav.codec import as_received
from zenflock.mav.sensor_input import SensorInput
from zenflock.mav.setpoint_output import SetpointOutput, arduplane_failsafe_delays

Progress = Callable[[float, float], None]


@dataclass
class HarnessResult:
    """Sampled run: truth and estimates per UAV, obstacles, monitors and counters."""

    scenario: Scenario
    avoidance: str
    truth: Trajectories
    est_pos_m: np.ndarray
    est_vel_mps: np.ndarray
    est_cov: np.ndarray
    accel_cmd: np.ndarray  # (T, N, 3) setpoints
    f_ca: np.ndarray  # (T, N) vertical APF term
    theorem1: dict[str, np.ndarray] = field(default_factory=dict)  # oid -> (T, 2) margins
    theorem2: dict[str, np.ndarray] = field(default_factory=dict)  # oid -> (T, 2) margin, parallel
    counters: dict[int, dict[str, int]] = field(default_factory=dict)
    lost_at_s: dict[int, float] = field(default_factory=dict)  # uav -> when its agent was lost
    #: (from_s, FormationSet) each time the formations changed by a split or a merge
    structures: list[tuple[float, Any]] = field(default_factory=list)
    #: each scheduled leader command resent because its holder was lost before it was due
    #: (`command_path.ScheduleWatch`): at_s, to, resends (after_loss_of, accepted_by, ...), lost
    command_resends: list[dict[str, Any]] = field(default_factory=list)

    def summary(self) -> dict:
        """The brief's run measures as plain JSON-able numbers.

        With lost agents (`lost_at_s`) and successions (`truth.leader_id` is the leader of
        the moment), the formation error is that of the live followers around the leader of
        the moment (`formation_errors`), judged `safety.settle_time_s` after the start and
        after every loss or succession (`judged_samples`); `lost_airframes` measures each
        lost airframe against the live UAVs; `safety_failures` is the scenario's verdict
        (any safe-region overlap with a lost airframe fails it)."""
        from zenflock.evaluation import (
            final_formations,
            formation_events,
            formation_set_errors,
            formation_summaries,
            judged_samples,
            leader_segments,
            lost_airframe_separations,
            safety_failures,
            structure_events,
        )

        sc = self.scenario
        v, s = sc.vertical, sc.safety
        pairs = pair_separations(self.truth, safe_radius_m=v.safe_radius_m, safe_height_m=v.safe_height_m,
                                 contact_radius_m=s.contact_radius_m)
        clear = obstacle_clearances(self.truth)
        multi = (sc.is_multi_formation and not sc.formation_set().is_single) or bool(self.structures)
        if multi:
            fe = formation_set_errors(self.truth, sc.formation_set(), lost_at_s=self.lost_at_s,
                                      structures=self.structures)
        else:
            fe = formation_errors(self.truth, shape=sc.formation.shape, spacing_m=sc.formation.spacing_m,
                                  altitude_offsets_m=sc.formation.altitude_offsets_m, lost_at_s=self.lost_at_s)
        events = sorted({*formation_events(self.truth, self.lost_at_s), *(t for t, _ in self.structures)})
        settled = judged_samples(self.truth.t_s, settle_time_s=s.settle_time_s, events_s=events)
        slot = fe["slot_error_m"][settled]
        alt = fe["altitude_error_m"][settled]
        est = estimation_errors(self.truth, self.est_pos_m, self.est_vel_mps, self.est_cov)
        all_clear = [c for per in clear.values() for c in per.values()]
        out = {
            "scenario": sc.name,
            "avoidance": self.avoidance,
            "uav_ids": list(self.truth.ids),
            "duration_s": float(self.truth.t_s[-1]),
            "min_distance_m": min((p["min_distance_m"] for p in pairs.values()), default=math.inf),
            "contacts": sum(p["contacts"] for p in pairs.values()),
            "pairs": pairs,
            "obstacle_clearance_m": clear,
            "min_obstacle_clearance_m": min(all_clear, default=math.inf),
            "obstacle_contacts": sum(1 for c in all_clear if c < 0.0),
            "max_formation_error_m": float(np.nanmax(slot)) if np.isfinite(slot).any() else None,
            "rms_formation_error_m": float(np.sqrt(np.nanmean(slot**2))) if np.isfinite(slot).any() else None,
            "max_altitude_consensus_error_m": float(np.nanmax(np.abs(alt))) if np.isfinite(alt).any() else None,
            "estimation": est,
            "theorem1_min_margin_m": {oid: _nanmin(m) for oid, m in self.theorem1.items()},
            "theorem2_min_margin_m": {oid: _nanmin(m[:, :1]) for oid, m in self.theorem2.items()},
            "counters": {str(k): v for k, v in self.counters.items()},
            "lost_at_s": {str(u): t for u, t in sorted(self.lost_at_s.items())},
            "leaders": leader_segments(self.truth.t_s, self.truth.leader_id),
            "formation_events_s": events,
            "command_resends": self.command_resends,
            "lost_airframes": lost_airframe_separations(
                self.truth, self.lost_at_s, safe_radius_m=v.safe_radius_m, safe_height_m=v.safe_height_m,
                contact_radius_m=s.contact_radius_m),
        }
        if multi:
            start = sc.formation_set()
            final = final_formations(start, lost_at_s=self.lost_at_s, structures=self.structures)
            out.update(formation_summaries(self.truth, final, fe, settled, pairs))
            out["structure_events"] = structure_events(self.truth.t_s, fe["slot_error_m"], start,
                                                       lost_at_s=self.lost_at_s, structures=self.structures)
        out["safety_failures"] = safety_failures(out, expect=sc.expect, max_formation_error_m=s.max_formation_error_m)
        out["passed"] = not out["safety_failures"]
        return out


def _nanmin(a: np.ndarray) -> float | None:
    return float(np.nanmin(a)) if np.isfinite(a).any() else None


class Harness:
    """Runs a scenario in-process. `avoidance` picks the law (FlightController).

    It steps the one `sim_bridge.world.World` the bridge process steps, and serves the
    scenario's scripted commands through the one command path (`zenflock.command_path`):
    each agent's `AgentCommands` (leader commands to the agent that leads, formation and
    swarm commands to every live agent, as `command_path.serves` routes them) and the
    world's `sim/cmd` server, sent COMMAND_LEAD_S ahead with effective_s = at_s as `zenflock
    up` sends them; a leader command whose holder is lost before it is due is resent on the
    tick of the loss, after the cores' succession, as `zenflock up` resends it
    (`command_path.ScheduleWatch`, `HarnessResult.command_resends`)."""

    def __init__(self, scenario: Scenario, *, avoidance: hz.Avoidance = "composite", seed: int | None = None,
                 sample_every: int = 5, delay: DelayModel | None = None) -> None:
        """delay: the lockstep delay model (issue 4), None = every input on time."""
        self.scenario = scenario
        self.delay = delay if delay is not None else DelayModel()
        self.avoidance = avoidance
        self.seed = scenario.seed if seed is None else seed
        self.sample_every = max(1, sample_every)
        self.dt_s = 1.0 / scenario.control_rate_hz
        sc = scenario
        self.ids = sorted(u.id for u in sc.uavs)
        self.graph = FormationGraph(sc.leader_id, self.ids, sc.edges)
        self.world = World(sc, seed=self.seed)
        self.agents: dict[int, AgentCore] = {}
        self.commands: dict[int, AgentCommands] = {}
        self.mav_in: dict[int, SensorInput] = {}
        self.outputs: dict[int, SetpointOutput] = {}  # the agents' setpoint output (their autopilot's profile)
        self._last_fix: dict[int, object] = {}  # arduplane: the latest GPS fix sent (GLOBAL_POSITION_INT's position)
        self.origin = GeodeticOrigin(lat_deg=sc.origin.lat_deg, lon_deg=sc.origin.lon_deg, alt_m=sc.origin.alt_m)
        self._state_seq = dict.fromkeys(self.ids, 0)
        self._t = 0.0
        for u in sorted(sc.uavs, key=lambda u: u.id):
            core = core_for(
                sc, u.id, avoidance=avoidance,
                neighbour_delay_ticks=self.delay.neighbour_ticks, predict_neighbours=self.delay.predict_neighbours,
                peer_failsafe_delay_s=arduplane_failsafe_delays(self.world.autopilot_kind.__getitem__, self.ids),
            )
            self.agents[u.id] = core
            self.commands[u.id] = AgentCommands(core, scenario=sc, now_s=self._now, last_t=self._now)
            profile = self.world.autopilot_kind[u.id]
            self.mav_in[u.id] = SensorInput(core, origin=self.origin, sensors=sc.sensors, uav_ids=sc.uav_ids,
                                            lockstep=True, now_s=self._now, profile=profile)  # type: ignore[arg-type]
            self.outputs[u.id] = SetpointOutput(profile, uav_id=u.id, airframe=sc.airframe)
        self.script = sorted(sc.commands, key=lambda c: c.at_s)
        self.replies: list[tuple[float, str, list]] = []  # (at_s, kind, decoded replies) of every scripted command
        self._seq = 0
        self.watch = ScheduleWatch()  # the leader commands scheduled, resent when their holder is lost
        # faults: "agent_lost" = the agent stops for good at at_s (its airframe holds)
        self.faults = list(sc.faults)
        self.lost_at: dict[int, float] = {}
        # MAVLink path of the delay model: sensor batches and setpoints held n ticks
        self._sensor_lines = {u: DelayLine[list](self.delay.sensor_ticks) for u in self.ids}
        self._setpoint_lines = {u: DelayLine[object](self.delay.setpoint_ticks) for u in self.ids}
        self._loss_rng = np.random.default_rng([int(self.delay.seed), 0x10E55])

    def _now(self) -> float:
        return self._t

    def _send_script(self, t: float) -> None:
        """Serve the scripted commands due at t (at_s - COMMAND_LEAD_S <= t), each as the
        ground station sends it: re-stamped, effective_s = at_s, encoded, then served by
        the agents that serve its key (`command_path.serves`); a leader command accepted
        for a future time is watched (`ScheduleWatch`)."""
        while self.script and self.script[0].at_s - COMMAND_LEAD_S <= t + 1e-9:
            c = self.script.pop(0)
            self._seq += 1
            payload = msgs.encode(msgs.replace(c.message, seq=self._seq, stamp_s=t, sender="harness",
                                               effective_s=c.at_s))
            replies: list = []
            if c.kind == "sim":
                reply = functools.partial(encode_sim_reply, t)
                replies.append(msgs.decode(self.world.serve(payload, now_s=t, monotonic_s=t, reply=reply)))
            else:
                replies = self._route(c.kind, c.to, payload, t)
                if c.kind == "leader":
                    self.watch.accepted(self._seq, effective_s=c.at_s, now_s=t, message=payload, to=c.to,
                                        by=[r.uav_id for r in replies if r.accepted])
            self.replies.append((c.at_s, c.kind, replies))

    def _route(self, kind: str, to: str | None, payload: bytes, t: float) -> list:
        """The replies of the live agents that serve `kind` addressed to `to` (each as its
        queryable of that key serves it)."""
        replies = []
        for uid, cmds in self.commands.items():
            if not serves(self.agents[uid], kind, to):
                continue
            if kind == "formation" and to is not None:  # formation/<to>/cmd/formation
                replies.append(msgs.decode(cmds.formation(payload, monotonic_s=t, only=to)))
            else:
                replies.append(msgs.decode(cmds.by_kind(kind)(payload, monotonic_s=t)))
        return replies

    def _resend_unheld(self, t: float, lost_now: list[int]) -> None:
        """After this tick's losses (and every core's succession): each leader command whose
        every holder is lost before it was due is resent to its key, the same payload (same
        seq), until a live agent accepts it; one whose time passed unaccepted is reported."""
        for uid in lost_now:
            self.watch.on_lost(uid, now_s=t)
        for w in self.watch.waiting(now_s=t):
            replies = self._route("leader", w.to, w.message, t)
            self.watch.resent(w.seq, now_s=t, by=[r.uav_id for r in replies if r.accepted],
                              reply="; ".join(f"uav {r.uav_id}: {r.reason}" for r in replies) or "no server")
        self.watch.expire(now_s=t)

    def run(self, duration_s: float | None = None, *, progress: Progress | None = None,
            truth_csv: Path | None = None, obstacles_csv: Path | None = None) -> HarnessResult:
        """Simulate duration_s (default: the scenario's) and return the sampled result;
        truth_csv / obstacles_csv: also write every tick's truth and obstacles there, in
        the bridge's format (`World.truth_rows`: a lockstep run's truth.csv compares to
        the last bit)."""
        with contextlib.ExitStack() as files:
            tf = files.enter_context(truth_csv.open("w")) if truth_csv is not None else None
            of = files.enter_context(obstacles_csv.open("w")) if obstacles_csv is not None else None
            for f, header in ((tf, TRUTH_HEADER), (of, OBSTACLES_HEADER)):
                if f is not None:
                    f.write(header + "\n")
            return self._run(duration_s, progress, tf, of)

    def _run(self, duration_s: float | None, progress: Progress | None, tf: TextIO | None,
             of: TextIO | None) -> HarnessResult:
        sc = self.scenario
        w = self.world
        dur = sc.duration_s if duration_s is None else duration_s
        steps = round(dur / self.dt_s)
        n_ids = len(self.ids)
        n_samples = steps // self.sample_every + 1
        t_arr = np.zeros(n_samples)
        pos = np.zeros((n_samples, n_ids, 3))
        vel = np.zeros((n_samples, n_ids, 3))
        epos = np.zeros((n_samples, n_ids, 3))
        evel = np.zeros((n_samples, n_ids, 3))
        ecov = np.zeros((n_samples, n_ids, 7))
        acc = np.zeros((n_samples, n_ids, 3))
        fca = np.zeros((n_samples, n_ids))
        leader = np.zeros(n_samples, dtype=int)
        structures: list[tuple[float, Any]] = [(0.0, next(iter(self.agents.values())).formations_now())]
        obs_series: dict[str, list[Obstacle | None]] = {}
        th1: dict[str, np.ndarray] = {}
        th2: dict[str, np.ndarray] = {}
        sample = 0
        for k in range(steps + 1):
            t = k * self.dt_s
            self._t = t
            # 0. what arrived since the last tick, then the start of tick k (world, agents)
            self._send_script(t)
            lost_now = []
            while self.faults and self.faults[0].at_s <= t + 1e-9:
                lost_now.append(self.faults.pop(0).uav)
                self._lose_agent(lost_now[-1], t)
            self._resend_unheld(t, lost_now)
            w.apply_due(t)
            for cmds in self.commands.values():
                cmds.apply_due(t)
            live_obs = w.live_obstacles(t)
            truth = {uid: w.truth(uid, t) for uid in self.ids}
            if tf is not None:
                tf.write(w.truth_rows(t, t))
            if of is not None and live_obs:
                of.write(obstacle_rows(live_obs, t))
            # 1. sensor data for t_k: the bridge's MAVLink messages, as the agents decode them
            d = self.delay
            boot_s = round(t * 1000.0) / 1000.0
            batches: dict[int, list] = {}
            for uid in self.ids:
                # built for every airframe (as the bridge does), delivered to live agents
                try:
                    if w.autopilot_kind[uid] == "arduplane":
                        built, fix = arduplane_sensor_messages(w, uid, t, stamp_s=t, boot_s=boot_s, origin=self.origin,
                                                               last_fix=self._last_fix.get(uid))
                        if fix is not None:
                            self._last_fix[uid] = fix
                    else:
                        built, _ = sensor_messages(w, uid, t, stamp_s=t, boot_s=boot_s, origin=self.origin)
                except SchemaError:
                    built = []
                batches[uid] = self._sensor_lines[uid].step(built) or []
            traffic = []
            for rep in w.traffic(t):
                try:
                    traffic += traffic_messages([rep], self.origin)
                except SchemaError:
                    continue
            tick = system_time(t)
            for uid, mav_in in self.mav_in.items():
                for m in batches[uid]:
                    if d.mavlink_loss > 0.0 and self._loss_rng.random() < d.mavlink_loss:
                        continue
                    mav_in.feed(as_received(m))
                for sender, m in traffic:  # the autopilots' own broadcasts, to every other agent
                    if sender != uid:
                        mav_in.feed(as_received(m))
                mav_in.feed(tick)
            # 2. every agent publishes its estimate stamped t_k (uav/<id>/state, JSON)
            est = {uid: agent.estimate(t) for uid, agent in self.agents.items()}
            states = {}
            for uid, agent in self.agents.items():
                self._state_seq[uid] += 1
                try:
                    states[uid] = msgs.decode(msgs.encode(own_state_message(agent, seq=self._state_seq[uid])),
                                              msgs.State)
                except SchemaError:
                    continue  # a non-finite estimate is not publishable (the agent counts it)
            obs_in = [msgs.to_obstacle(msgs.decode(msgs.encode(msgs.from_obstacle(ob)), msgs.ObstacleMsg))
                      for ob in live_obs]
            live_oids = {ob.oid for ob in obs_in}
            for uid, agent in self.agents.items():
                for j, st in states.items():
                    if j != uid:
                        if d.neighbour_loss > 0.0 and self._loss_rng.random() < d.neighbour_loss:
                            continue
                        ks, role, lid = peer_input(st)
                        agent.on_peer_state(ks, role=role, received_s=t, leader_id=lid)
                for ob in obs_in:  # the bridge publishes every live obstacle each tick ...
                    agent.set_obstacle(ob)
                for oid in set(agent.obstacles) - live_oids:
                    agent.remove_obstacle(oid)  # ... and deletes a removed one
            # 3. decide and command
            outs = {uid: agent.control(t) for uid, agent in self.agents.items()}
            if k % self.sample_every == 0:
                t_arr[sample] = t
                for n, uid in enumerate(self.ids):
                    s = truth[uid]
                    pos[sample, n] = (s.x_m, s.y_m, s.h_m)
                    vel[sample, n] = (s.vx_mps, s.vy_mps, s.vh_mps)
                    if uid not in self.agents:  # its agent is lost: no estimate, no setpoint
                        epos[sample, n] = evel[sample, n] = acc[sample, n] = np.nan
                        ecov[sample, n] = np.nan
                        fca[sample, n] = np.nan
                        continue
                    e = est[uid]
                    epos[sample, n] = (e.x_m, e.y_m, e.h_m)
                    evel[sample, n] = (e.vx_mps, e.vy_mps, e.vh_mps)
                    ecov[sample, n] = self.agents[uid].estimator.covariance_diag()
                    sp = outs[uid].setpoint
                    acc[sample, n] = (sp.ax_mps2, sp.ay_mps2, sp.ah_mps2)
                    fca[sample, n] = outs[uid].diagnostics.f_ca_mps2
                lid = next(a.leader_id for a in self.agents.values())
                leader[sample] = lid
                fs_now = next(iter(self.agents.values())).formations_now()
                if structures[-1][1] != fs_now:  # a split or merge took effect (every agent applies it alike)
                    structures.append((t, fs_now))
                for ob in live_obs:  # obstacles added at run time get their series then
                    if ob.oid not in obs_series:
                        obs_series[ob.oid] = [None] * n_samples
                        th1[ob.oid] = np.full((n_samples, 2), np.nan)
                        th2[ob.oid] = np.full((n_samples, 2), np.nan)
                self._monitor(sample, truth, lid, live_obs, th1, th2, obs_series)
                sample += 1
                if progress is not None:
                    progress(t, dur)
            if k == steps:
                break
            setpoints = {}
            for uid in self.ids:
                out = outs.get(uid)
                m = None
                if out is not None:
                    try:  # what the agent sends its autopilot (setpoint_output: its profile)
                        *cmds, m = self.outputs[uid].messages(self.agents[uid], out.setpoint, stamp_s=t,
                                                              origin=self.origin)
                    except SchemaError:
                        cmds, m = [], None  # not encodable: not sent (the agent counts it)
                    for c in cmds:  # mode requests, guided points: taken on receipt, before the tick's setpoint
                        for reply in w.autopilot_message(uid, as_received(c), t):  # the acks, back at once
                            self.outputs[uid].on_ack(as_received(reply))
                m = self._setpoint_lines[uid].step(m)
                if m is not None and d.mavlink_loss > 0.0 and self._loss_rng.random() < d.mavlink_loss:
                    m = None  # lost on the link: the autopilot keeps the previous one
                setpoints[uid] = None if m is None else autopilot_input(w, uid, as_received(m))
            w.apply_setpoints(t, setpoints, lost=self.lost_at)
            w.step(self.dt_s)
        for oid in (o.oid for o in sc.obstacles):
            if oid not in obs_series:  # a scenario obstacle never met: an empty series still
                obs_series[oid] = [None] * n_samples
                th1[oid] = np.full((n_samples, 2), np.nan)
                th2[oid] = np.full((n_samples, 2), np.nan)
        tr = Trajectories(t_s=t_arr[:sample], ids=list(self.ids), pos_m=pos[:sample], vel_mps=vel[:sample],
                          leader_id=leader[:sample], obstacles={k: v[:sample] for k, v in obs_series.items()})
        return HarnessResult(
            structures=structures[1:],
            scenario=sc, avoidance=self.avoidance, truth=tr, est_pos_m=epos[:sample], est_vel_mps=evel[:sample],
            est_cov=ecov[:sample], accel_cmd=acc[:sample], f_ca=fca[:sample],
            theorem1={k: v[:sample] for k, v in th1.items()}, theorem2={k: v[:sample] for k, v in th2.items()},
            counters={uid: dict(a.counters) for uid, a in self.agents.items()},
            lost_at_s=dict(self.lost_at),
            command_resends=[resend_record(w) for w in self.watch.resent_commands],
        )

    def _lose_agent(self, uid: int, t_s: float) -> None:
        """Fault "agent_lost": the agent stops for good at t_s; the others see its
        liveliness end at once (as on loopback, ~ms); its autopilot holds heading,
        altitude and airspeed from this tick (the bridge's lockstep "agent liveliness
        lost" failsafe)."""
        if uid not in self.agents:
            return
        del self.agents[uid]
        del self.commands[uid]
        del self.mav_in[uid]
        self.lost_at[uid] = t_s
        self.world.hold(uid, "agent liveliness lost")
        for agent in self.agents.values():
            agent.on_peer_lost(uid)

    def _monitor(self, sample: int, truth: dict[int, KinematicState], lid: int, live_obs: list[Obstacle],
                 th1: dict, th2: dict, obs_series: dict) -> None:
        xi, zeta = self.scenario.safety.xi_m, self.scenario.safety.zeta_m
        leader = truth[lid]
        followers = [s for u, s in truth.items() if u != lid]
        for ob in live_obs:
            obs_series[ob.oid][sample] = ob
            if not any(applies(s, ob) for s in truth.values()):
                continue
            m1 = theorem1_margins(leader, followers, ob, xi_m=xi)
            th1[ob.oid][sample] = (m1.leader_m, m1.follower_m)
            m2 = theorem2_margin(list(truth.values()), ob, zeta_m=zeta)
            th2[ob.oid][sample] = (m2.margin_m, m2.parallel_deg)
