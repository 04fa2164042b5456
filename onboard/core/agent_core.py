"""One UAV's onboard decision code, free of I/O: estimator, neighbour table, commands,
leader succession and the flight controller, stepped by whoever owns the clock.

The in-process harness and the onboard agent process run this same class: the agent
only feeds it what arrives over MAVLink and Zenoh and sends what it returns. Frame:
local ENU (x east, y north, h up), metres, seconds of the run's clock (sim time in
lockstep, wall time in realtime); ages are measured on that common time base.

Tick protocol (the brief's lockstep order): `estimate(t)` predicts the own-state filter
to t with the last setpoint and applies every measurement queued up to t, returning the
state to publish; `control(t)` then decides the setpoint from that estimate and the
neighbours' states stamped up to t.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from onboard.core import horizontal as hz
from onboard.core.controller import ControlOutput, FlightController
from onboard.core.delay import DelayLine
from onboard.core.estimator import OwnStateEstimator
from onboard.core.formations import MAIN, Deconflictor, FormationSet, after_leader_loss
from onboard.core.graph import FormationGraph
from onboard.core.hazards import AirframeTrack, Hazard, LostLinkModel
from onboard.core.measurements import AirspeedMeas, BaroAltitude, GpsFix, HeadingMeas, TrafficReport
from onboard.core.slots import SlotPlan, slot_offset
from onboard.core.types import AccelSetpoint, KinematicState, LeaderCommand, Obstacle
from zenflock.params import (
    AirframeParams,
    DeconflictionParams,
    FormationParams,
    GuidanceParams,
    SafetyParams,
    SensorParams,
    VerticalParams,
    WindParams,
)

Measurement = GpsFix | BaroAltitude | HeadingMeas | AirspeedMeas

#: Time constant (s) of the low-pass on the leader's turn rate, fed forward to the slots.
LEADER_TURN_TAU_S = 0.2

#: Horizontal distance (m) from the leader inside which a lost airframe makes the formation
#: keep a vertical separation from it (`AgentCore.hazard_separation`): the formation's extent
#: (a V of ten is ~45 m long) plus what a 56 m/s turn sweeps in a second.
HAZARD_RANGE_M = 100.0
#: Vertical margin (m) beyond the safe height dh that the formation aims for from a lost airframe,
#: and the part of it (HAZARD_CLEAR_M) every member must have before the formation counts as
#: vertically clear (turns go on, slots near the airframe are no longer blocked).
HAZARD_VERTICAL_MARGIN_M = 2.0
HAZARD_CLEAR_M = 1.0

#: Loiter radius (m) of hold and rtl: 1.5 times the 267 m turn radius of a 56 m/s airframe
#: at 12 deg/s, so the orbit is flown without saturating the turn rate.
LOITER_RADIUS_M = 400.0


def loiter_command(own: KinematicState, centre: tuple[float, float], base: LeaderCommand, *,
                   radius_m: float) -> LeaderCommand:
    """A clockwise orbit of radius_m around centre (ENU m) as a course command.

    Far away it flies to the centre; near the circle the course is the tangent
    (bearing to the centre - 90 deg) corrected toward the circle by up to 45 deg."""
    dx, dy = centre[0] - own.x_m, centre[1] - own.y_m
    d = math.hypot(dx, dy)
    if d > 2.0 * radius_m:
        return LeaderCommand(base.altitude_m, base.heading_deg, base.airspeed_mps, waypoint=centre)
    bearing = math.degrees(math.atan2(dx, dy))
    corr = max(-45.0, min(45.0, 45.0 * (d - radius_m) / radius_m))
    course = (bearing - 90.0 + corr) % 360.0
    return LeaderCommand(base.altitude_m, course, base.airspeed_mps, waypoint=None)


def geofence_hold(active: bool, x_m: float, y_m: float, radius_m: float) -> tuple[bool, bool]:
    """(active, newly breached) of the onboard geofence's hysteresis: on beyond 90 % of
    radius_m around the origin (ENU m), off again inside 80 %."""
    r = math.hypot(x_m, y_m)
    if r > 0.9 * radius_m and not active:
        return True, True
    if r < 0.8 * radius_m:
        return False, False
    return active, False


@dataclass(slots=True)
class LeaderTurnTracker:
    """The leader's turn rate (deg/s, clockwise positive) from its course history, low-passed
    with time constant LEADER_TURN_TAU_S: fed forward to the slots (`horizontal.slot_accel`)."""

    rate_dps: float = 0.0
    last: tuple[float, float] | None = None  # (stamp_s, heading_deg) of the last leader state

    def update(self, leader: KinematicState) -> None:
        if leader.ground_speed_mps < 1.0:
            return
        heading_deg = leader.heading_deg
        if self.last is not None:
            t0, h0 = self.last
            dt = leader.stamp_s - t0
            if dt > 1e-6:
                rate = hz.wrap_deg(heading_deg - h0) / dt
                alpha = min(1.0, dt / LEADER_TURN_TAU_S)
                self.rate_dps += alpha * (rate - self.rate_dps)
        self.last = (leader.stamp_s, heading_deg)


@dataclass(slots=True)
class NeighbourEntry:
    state: KinematicState
    role: str = "follower"
    received_s: float = 0.0


@dataclass(slots=True)
class NeighbourTable:
    """Latest state of every other UAV; states older than max_age_s are left out of the
    law (and counted), younger ones are predicted to the decision time (gap bridging)."""

    max_age_s: float
    entries: dict[int, NeighbourEntry] = field(default_factory=dict)
    lost: set[int] = field(default_factory=set)
    counters: dict[str, int] = field(default_factory=lambda: {"stale_excluded": 0, "out_of_order": 0, "from_lost": 0})
    last_ages_s: dict[int, float] = field(default_factory=dict)
    predict: bool = True  # False: use states as they are, without bridging their age

    def update(self, state: KinematicState, *, role: str = "follower", received_s: float = 0.0) -> bool:
        """Store a state unless it is older than the one held or its UAV is lost (a state
        still in flight when the loss was seen must not bring it back); returns whether it
        was kept. A lost UAV comes back only through `mark_alive` (its liveliness)."""
        if state.uav_id in self.lost:
            self.counters["from_lost"] += 1
            return False
        old = self.entries.get(state.uav_id)
        if old is not None and state.stamp_s < old.state.stamp_s:
            self.counters["out_of_order"] += 1
            return False
        self.entries[state.uav_id] = NeighbourEntry(state=state, role=role, received_s=received_s)
        return True

    def mark_alive(self, uav_id: int) -> None:
        self.lost.discard(uav_id)

    def mark_lost(self, uav_id: int) -> None:
        self.entries.pop(uav_id, None)
        self.lost.add(uav_id)

    def usable(self, now_s: float) -> dict[int, KinematicState]:
        """Fresh, valid states predicted to now_s; records each one's age (s)."""
        out: dict[int, KinematicState] = {}
        ages: dict[int, float] = {}
        self.last_ages_s = ages
        entries, max_age_s, predict = self.entries, self.max_age_s, self.predict
        # in ascending id, whatever the arrival order: the sums over peers (Eq. 13's, the
        # horizontal repulsion's) then add in one order in the harness and in every run
        for uid in sorted(entries):
            st = entries[uid].state
            age = now_s - st.stamp_s
            ages[uid] = age
            if not st.valid:
                continue
            if age > max_age_s:
                self.counters["stale_excluded"] += 1
                continue
            out[uid] = st if (age == 0.0 or not predict) else st.predicted(now_s)
        return out

    def known_ids(self) -> set[int]:
        return set(self.entries)


class AgentCore:
    """The decision code of UAV `uav_id`.

    Configuration is keyword-only and comes from the scenario; `avoidance` selects the law
    (see FlightController). Counters in `counters` feed the agent's status queryable.
    """

    def __init__(
        self,
        *,
        uav_id: int,
        graph: FormationGraph,
        vertical: VerticalParams,
        formation: FormationParams,
        guidance: GuidanceParams,
        safety: SafetyParams,
        airframe: AirframeParams,
        sensors: SensorParams,
        wind: WindParams,
        initial_command: LeaderCommand,
        control_period_s: float,
        neighbour_max_age_s: float,
        avoidance: hz.Avoidance = "composite",
        neighbour_delay_ticks: int = 0,
        predict_neighbours: bool = True,
        peer_failsafe_delay_s: dict[int, float] | None = None,
        formations: FormationSet | None = None,
        deconfliction: DeconflictionParams | None = None,
    ) -> None:
        """neighbour_delay_ticks: the lockstep delay model of issue 4 (it models delay, it is
        not the network): peers' states reach the law that many control ticks after they
        arrived; predict_neighbours: bridge a state's age by constant-velocity prediction
        (the agent's delay compensation; off only to show the uncompensated law);
        peer_failsafe_delay_s: per peer, how long its autopilot flies the last setpoint after
        its agent falls silent (`LostLinkModel.failsafe_delay_s`; default 1 s, the stand-in;
        an ArduPlane's forced attitude lapses after its GUIDED_TIMEOUT, 3 s);
        formations: the swarm's formations (`onboard.core.formations`, zenflock's extension
        of Assumption 2). None or a single formation: the paper's one formation on `graph`.
        Several: this UAV flies the law of its level (`_formation_level`): a follower Eqs.
        18-21 and its slot inside its own formation, the leader of a following formation the
        same one level up (the leaders' graph, the lead leader as the paper's leader N+1,
        D_F as d_i, its formation-level slot), a lead leader its command; every UAV avoids
        every UAV outside its own formation's followers; deconfliction: how lead leaders of
        several groups deconflict them (default DeconflictionParams(); never with avoidance
        "off")."""
        self.uav_id = uav_id
        self._base_formations = formations  # the scenario's, single or not: what a split starts from
        self.formations = formations if formations is not None and not formations.is_single else None
        self.formation_id = MAIN
        self.fixed_slot: tuple[float, float] | None = None
        if self.formations is not None:
            graph, formation = self._formation_level(self.formations, uav_id, formation)
        self.graph = graph
        self.airframe = airframe
        self.safety = safety
        self.control_period_s = control_period_s
        self.controller = FlightController(
            uav_id=uav_id, graph=graph, vertical=vertical, formation=formation,
            guidance=guidance, safety=safety, avoidance=avoidance,
        )
        self.deconflictor: Deconflictor | None = None
        self._deconfliction = deconfliction or DeconflictionParams()
        self._deconflict = avoidance != "off" and self._deconfliction.enabled  # "off": no avoidance of any kind
        if self.formations is not None:
            self._configure_level(self.formations)
        self.estimator = OwnStateEstimator.for_models(sensors, wind)
        self.neighbours = NeighbourTable(max_age_s=neighbour_max_age_s, predict=predict_neighbours)
        self._peer_delay: DelayLine[list[tuple]] | None = DelayLine(neighbour_delay_ticks) if neighbour_delay_ticks > 0 else None
        self._peer_inbox: list[tuple] = []
        self.command = initial_command
        self.leader_id = graph.leader_id
        self.alive: set[int] = set()
        self.peer_leader: dict[int, int] = {}
        self.obstacles: dict[str, Obstacle] = {}
        self._queue: list[Measurement] = []
        self._last_setpoint: AccelSetpoint | None = None
        self._est_time_s: float | None = None
        self.own: KinematicState | None = None
        self.last_output: ControlOutput | None = None
        self.leader_turn = LeaderTurnTracker()
        self.mode = "formation"  # formation | hold | rtl
        self.mode_epoch = 0  # swarm mode commands taken (resume too): an autopilot profile acts on each
        self.home_xy: tuple[float, float] | None = None  # launch point (first estimate)
        self._loiter_centre: tuple[float, float] | None = None
        self.geofence_active = False
        # Silent peers' airframes (onboard.core.hazards) and the slot plan (onboard.core.slots).
        self.lost_policy = safety.lost_peer_policy
        self.lost_model = LostLinkModel(drift_mps=safety.lost_drift_mps)
        self._peer_lost_models = {uid: LostLinkModel(drift_mps=safety.lost_drift_mps, failsafe_delay_s=d)
                                  for uid, d in (peer_failsafe_delay_s or {}).items()}
        self.tracks: dict[int, AirframeTrack] = {}
        self.traffic: dict[int, TrafficReport] = {}
        self.slot_plan = SlotPlan(policy="min_travel" if self.lost_policy == "avoid" else "sorted")
        self.slot_plan.update(leader_id=graph.leader_id, followers=[u for u in graph.uav_ids if u != graph.leader_id],
                              spacing_m=formation.spacing_m)  # the scenario's formation: the common start
        self.blocks: dict[int, int] = {}  # slot index -> the lost UAV whose airframe blocks it
        self.hazards_now: list[Hazard] = []
        self._separating: set[int] = set()
        self._separation_course: float | None = None
        self.counters: dict[str, int] = {
            "traffic_reports": 0, "rejected_traffic": 0, "lost_tracks": 0, "hazard_separation_ticks": 0,
            "hazard_turn_hold_ticks": 0,
            "geofence_breaches": 0,
            "measurements": 0, "rejected_measurements": 0, "states_used": 0,
            "ticks": 0, "ticks_with_all_neighbours": 0, "leader_changes": 0, "leader_adoptions": 0,
            "deconfliction_ticks": 0, "formation_changes": 0, "restructures": 0,
        }
        self.deconfliction_m = 0.0  # the lead leader's altitude adjustment now (m, up)

    def _configure_level(self, fs: FormationSet) -> None:
        """The controller's settings of this UAV's level in fs (see `__init__`): N_all, whom
        its avoidance leaves out (a leader's own followers), a lead leader's group
        footprint and turn limit, and the deconflictor of the lead leaders."""
        own_f = fs.formation_of(self.uav_id)
        ctl = self.controller
        ctl.n_all = len(fs.uav_ids)
        ctl.exempt = frozenset(own_f.followers) if self.uav_id == own_f.leader_id else frozenset()
        ctl.group_footprint, ctl.turn_limit = (), None
        if own_f.is_lead and self.uav_id == own_f.leader_id:
            ctl.group_footprint = self._group_footprint(fs, own_f.id)
            ctl.turn_limit = self.group_turn_limit(ctl.group_footprint, self.airframe)
        ctl._footprint_key = None  # the footprint's cache: the group may have changed
        ctl._turn_prev = None
        leads = tuple(g[0] for g in fs.groups())
        if self._deconflict and len(leads) > 1 and self.uav_id == own_f.leader_id and own_f.is_lead:
            if self.deconflictor is None or tuple(self.deconflictor.radii_m) != tuple(sorted(leads)):
                dc = self._deconfliction
                self.deconflictor = Deconflictor.for_set(fs, lookahead_s=dc.lookahead_s, vertical_gap_m=dc.vertical_gap_m,
                                                         margin_m=2.0 * ctl.vertical.safe_radius_m)
        else:
            self.deconflictor = None

    def _set_formations(self, fs: FormationSet) -> None:
        """Fly the formations fs from now on (after a succession or a change of lead): this
        UAV's law graph, formation parameters, slot and controller settings of its level."""
        self.formations = fs
        graph, formation = self._formation_level(fs, self.uav_id, self.controller.formation)
        self.graph = graph
        self.controller.graph = graph
        self.controller.formation = formation
        if graph.leader_id != self.leader_id:
            self.counters["leader_changes"] += 1
        self.leader_id = graph.leader_id
        self._configure_level(fs)
        self.counters["formation_changes"] += 1

    def formations_now(self) -> FormationSet:
        """The formations flown now (a single formation as a set of one, MAIN)."""
        if self.formations is not None:
            return self.formations
        if self._base_formations is None:
            self._base_formations = FormationSet.single(
                self.graph, shape=self.controller.formation.shape, spacing_m=self.controller.formation.spacing_m,
                altitude_offsets={int(u): float(d) for u, d in self.controller.formation.altitude_offsets_m.items()
                                  if int(u) != self.graph.leader_id})
        return self._base_formations

    def restructured(self, action: str, *, formation: str, members: tuple[int, ...] | None = None,
                     new_formation: str | None = None, leader: int | None = None,
                     into: str | None = None) -> FormationSet:
        """The formations after a ground station's split or merge (`FormationSet.split`,
        `FormationSet.merged`), not applied; FormationError naming the formation when the
        request does not fit the formations flown now."""
        fs = self.formations_now()
        if action == "split":
            assert members is not None and new_formation is not None
            return fs.split(formation, members, new_formation, leader=leader)
        if action == "merge":
            assert into is not None
            return fs.merged(formation, into)
        raise ValueError(f"unknown structure action {action!r}")

    def restructure(self, action: str, **kw: Any) -> FormationSet:
        """Apply a split or merge (see `restructured`): every agent applies the same command
        at the same tick, so all fly the same formations. A split's new formation flies the
        command its new leader had (a follower's: the leader's last altitude, heading and
        airspeed); a merge's members are slotted afresh by ascending id behind the formation
        they joined (every member computes the same assignment). Slot blocks of lost
        airframes are dropped (their slot indices belonged to the old formations)."""
        new = self.restructured(action, **kw)
        joined = action == "merge" and self.uav_id in new.get(kw["into"]).members
        self._set_formations(new)
        self.blocks = {}
        if joined:
            self.slot_plan = SlotPlan(policy=self.slot_plan.policy)  # fresh: sorted ids, as at a start
        self.counters["restructures"] += 1
        return new

    def _formation_leader_lost(self, uav_id: int) -> None:
        """A formation's leader was lost (liveliness): that formation's lead passes to its
        lowest-numbered member not lost (the brief's succession rule, per formation); if it
        was the lead formation of a group with following formations, the group's lead (the
        leaders' graph and the command) passes to the first following formation by id, which
        the former lead formation then follows at the place it had (`FormationSet.rerooted`).
        Every agent applies the same rule to the same liveliness events."""
        fs = self.formations
        assert fs is not None
        new = after_leader_loss(fs, uav_id, lost=self.neighbours.lost)
        if new is not fs:
            self._set_formations(new)

    def _formation_level(self, fs: FormationSet, uav_id: int,
                         formation: FormationParams) -> tuple[FormationGraph, FormationParams]:
        """(law graph, formation parameters) of uav_id's level in a multi-formation swarm.

        The leader of a following formation F: the group's leaders' graph with the lead
        leader as its leader, the formation-level offsets D_G as the d_j of Eq. 19 and the
        fixed slot F.slot_m in the lead leader's frame. Everyone else: its own formation's
        graph, shape, spacing and offsets d_i (a lead leader leads it)."""
        f = fs.formation_of(uav_id)
        self.formation_id = f.id
        self.fixed_slot = None
        if uav_id == f.leader_id and not f.is_lead:
            lead = fs.get(f.follows)  # type: ignore[arg-type]
            offsets = {fs.get(g).leader_id: fs.get(g).altitude_offset_m for g in fs.group_of(lead.id)
                       if g != lead.id}
            self.fixed_slot = f.slot_m
            return fs.leaders_graph(lead.id), dataclasses.replace(formation, altitude_offsets_m=offsets)
        return f.graph(), dataclasses.replace(formation, shape=f.shape, spacing_m=f.spacing_m,
                                              altitude_offsets_m=dict(f.altitude_offsets))

    @staticmethod
    def group_turn_limit(points: tuple[tuple[float, float], ...],
                         airframe: AirframeParams) -> tuple[float, float] | None:
        """(max turn rate rad/s, max turn-rate change rad/s^2) of a lead leader whose group
        has slot points (along_m, right_m) beyond its own formation, None without any.

        In a turn at rate omega a slot r = |right_m| to the side flies omega r faster or
        slower than the leader: omega <= min(yaw-rate limit, (v_max - v)/r, (v - v_min)/r)
        keeps both within the airframe's envelope (v = cruise), and omega may change by at
        most a_along / r per second, the rate at which that slot can change its speed."""
        r = max((abs(p[1]) for p in points), default=0.0)
        if r <= 0.0:
            return None
        a = airframe
        v = a.airspeed_nominal_mps
        w_max = min(math.radians(a.yaw_rate_limit_dps), (a.airspeed_max_mps - v) / r, (v - a.airspeed_min_mps) / r)
        return max(w_max, 0.0), a.accel_along_limit_mps2 / r

    @staticmethod
    def _group_footprint(fs: FormationSet, lead_fid: str) -> tuple[tuple[float, float], ...]:
        """Slot points (along_m, right_m) in the lead leader's frame of the formations that
        follow lead_fid: each one's leader slot and its followers' slots around it."""
        pts: list[tuple[float, float]] = []
        for fid in fs.group_of(lead_fid)[1:]:
            f = fs.get(fid)
            ax, ay = f.slot_m
            pts.append((ax, ay))
            for k in range(len(f.followers)):
                sx, sy = slot_offset(k, f.spacing_m)
                pts.append((ax + sx, ay + sy))
        return tuple(pts)

    # ------------------------------------------------------------------ inputs
    @property
    def is_leader(self) -> bool:
        return self.leader_id == self.uav_id

    @property
    def serves_leader_key(self) -> bool:
        """True when this UAV answers cmd/leader: it leads, and (several formations) its
        formation is the one the key addresses, the first lead formation by id."""
        if not self.is_leader:
            return False
        fs = self.formations
        return fs is None or self.formation_id == fs.groups()[0][0]

    def on_measurement(self, m: Measurement) -> None:
        """Queue a sensor measurement; it is applied at the next `estimate`."""
        self._queue.append(m)

    def on_peer_state(self, state: KinematicState, *, role: str = "follower", received_s: float = 0.0,
                      leader_id: int | None = None) -> None:
        """A peer's state; `leader_id` is whom that peer follows (a joining agent adopts it)."""
        if state.uav_id == self.uav_id:
            return
        if self._peer_delay is not None:
            self._peer_inbox.append((state, role, received_s, leader_id))
            return
        self._store_peer(state, role=role, received_s=received_s, leader_id=leader_id)

    def _store_peer(self, state: KinematicState, *, role: str, received_s: float, leader_id: int | None) -> None:
        if self.neighbours.update(state, role=role, received_s=received_s) and leader_id is not None:
            self.peer_leader[state.uav_id] = leader_id

    def on_peer_alive(self, uav_id: int) -> None:
        """A peer's liveliness token appeared (at start, or after a restart)."""
        self.alive.add(uav_id)
        self.neighbours.mark_alive(uav_id)
        self.tracks.pop(uav_id, None)
        self.blocks = {k: u for k, u in self.blocks.items() if u != uav_id}

    def on_peer_lost(self, uav_id: int) -> None:
        """A peer disappeared (liveliness): it leaves the law; if it led, the lead passes by
        the rule. Under the "avoid" policy its airframe stays avoided: a track from its last
        state (or broadcast) is predicted by the lost-link model, and the slot it flew in
        stays blocked while the airframe is predicted in it."""
        if uav_id == self.uav_id:
            return
        entry = self.neighbours.entries.get(uav_id)
        self.alive.discard(uav_id)
        self.peer_leader.pop(uav_id, None)
        self.neighbours.mark_lost(uav_id)
        if self.lost_policy == "avoid" and uav_id not in self.tracks:
            track = None
            if entry is not None:
                track = AirframeTrack.from_state(entry.state, silent_since_s=entry.state.stamp_s,
                                                 model=self.lost_model_of(uav_id))
            rep = self.traffic.get(uav_id)
            if rep is not None:
                if track is None:
                    track = AirframeTrack.from_report(rep)
                else:
                    track.correct(rep)
            if track is not None:
                self.tracks[uav_id] = track
                self.counters["lost_tracks"] += 1
            k = self.slot_plan.assignment.get(uav_id)
            if k is not None and uav_id != self.leader_id:
                self.blocks[k] = uav_id
        if self.formations is not None:
            self._formation_leader_lost(uav_id)  # every formation's succession, and the group's lead
        elif uav_id == self.leader_id:
            self.elect_leader()

    def on_traffic(self, report: TrafficReport) -> bool:
        """Another aircraft's own broadcast (its autopilot's, ADSB_VEHICLE): kept per UAV
        (the newest) and used to correct the track of a peer whose agent is silent.
        Non-finite or own reports are refused and counted."""
        if report.uav_id == self.uav_id or not report.is_finite():
            self.counters["rejected_traffic"] += 1
            return False
        old = self.traffic.get(report.uav_id)
        if old is not None and report.stamp_s < old.stamp_s:
            self.counters["rejected_traffic"] += 1
            return False
        self.traffic[report.uav_id] = report
        self.counters["traffic_reports"] += 1
        tr = self.tracks.get(report.uav_id)
        if tr is not None:
            tr.correct(report)
        elif self.lost_policy == "avoid" and report.uav_id in self.neighbours.lost:
            self.tracks[report.uav_id] = AirframeTrack.from_report(report)
            self.counters["lost_tracks"] += 1
        return True

    def hazards(self, t_s: float) -> list[Hazard]:
        """The predicted airframes of every silent peer at t_s (policy "avoid"; none
        under "drop"): lost ones (liveliness gone) and live ones whose latest state is
        older than neighbour_max_age_s or invalid, in ascending id."""
        if self.lost_policy != "avoid":
            return []
        out = [self.tracks[u].predict(t_s, self.lost_model_of(u)) for u in sorted(self.tracks)]
        entries, max_age_s = self.neighbours.entries, self.neighbours.max_age_s
        silent = [uid for uid, e in entries.items() if not (e.state.valid and t_s - e.state.stamp_s <= max_age_s)]
        for uid in sorted(silent):
            st = entries[uid].state
            rep = self.traffic.get(uid)
            if st.valid:
                tr = AirframeTrack.from_state(st, silent_since_s=st.stamp_s, model=self.lost_model_of(uid))
                if rep is not None:
                    tr.correct(rep)
            elif rep is not None:
                # an invalid estimate (a peer still converging at start-up) is no base: its
                # position and altitude are not known; only its autopilot's broadcast is
                tr = AirframeTrack.from_report(rep)
            else:
                continue
            out.append(tr.predict(t_s, self.lost_model_of(uid)))
        return sorted(out, key=lambda h: h.state.uav_id)

    def led_group(self) -> frozenset[int]:
        """The UAVs whose altitude follows this UAV's, directly or through the leaders' graph
        (Eqs. 18-21 one level up): every UAV of a single formation for its leader; with
        several formations, every member of the group this UAV leads (its lead formation and
        the formations following it); empty for a UAV that leads no group."""
        fs = self.formations
        if fs is None:
            return frozenset(self.graph.uav_ids) if self.is_leader else frozenset()
        own = fs.formation_of(self.uav_id)
        if not (own.is_lead and own.leader_id == self.uav_id):
            return frozenset()
        return frozenset(u for fid in fs.group_of(own.id) for u in fs.get(fid).members)

    def separation_hazards(self, hazards: list[Hazard]) -> list[Hazard]:
        """The hazards a leader keeps its formation's altitude clear of (`hazard_separation`):
        every airframe whose agent is lost (a track: its autopilot holds altitude), and every
        silent live peer outside the group it leads. A silent but live member of its own
        group (a partition, a starved process) is still avoided by everyone (the vertical APF
        and the repulsion from its uncertainty disc: `hazards`), and keeps its slot, but does
        not move the formation: its agent still flies the law, following this leader's
        altitude whenever it hears it, so climbing over it is a chase (seen on a loaded
        machine: a realtime lead leader climbed 160 m in 12 s over its starved followers, who
        followed it up). An agent that stalls outright loses its liveliness within the Zenoh
        lease (10 s) and becomes a track."""
        if not hazards:
            return hazards
        group = self.led_group()
        return [h for h in hazards if h.state.uav_id in self.tracks or h.state.uav_id not in group]

    def lost_model_of(self, uav_id: int) -> LostLinkModel:
        """How peer uav_id's airframe is predicted once its agent is silent (its autopilot's
        failsafe delay)."""
        return self._peer_lost_models.get(uav_id, self.lost_model)

    def hazard_separation(self, cmd: LeaderCommand, own: KinematicState, hazards: list[Hazard],
                          members: Mapping[int, KinematicState]) -> LeaderCommand:
        """The leader's altitude target kept clear of every lost airframe near the formation.

        While a hazard is within HAZARD_RANGE_M (plus its uncertainty) of the leader
        horizontally, the formation's altitude (the leader's; the followers follow it by
        Eqs. 18-21) is kept at least dh + HAZARD_VERTICAL_MARGIN_M above it, or as far
        below it when the commanded altitude is more than dh below the hazard's: a lost airframe holds
        its altitude, so a formation that is not at that altitude cannot meet it, whatever
        the turns (the safe regions overlap only while the vertical gap is below dh). Past
        the range + 20 m (hysteresis) the command is flown as given. zenflock's extension:
        the paper's vertical APF (Eq. 9) acts only while the safe regions already overlap.

        Until every live member (`members`: the peers' usable states, and the leader) is
        at least dh + HAZARD_CLEAR_M from every such hazard's altitude, the leader also keeps the
        course it had when the separation began: a turn could sweep the formation across
        the lost airframe's path before the climb is done, so the turn waits for it. The
        hold starts from the course flown when a hazard enters the separation (the first
        one, or one more); once clear, the command's course is flown. Called on every one
        of the leader's ticks: a tick without a hazard in range ends the separation."""
        safe_h = self.controller.vertical.safe_height_m
        dh = safe_h + HAZARD_VERTICAL_MARGIN_M
        target = cmd.altitude_m
        active: list[Hazard] = []
        for h in hazards:
            d = math.hypot(h.state.x_m - own.x_m, h.state.y_m - own.y_m) - h.uncertainty_m
            reach = HAZARD_RANGE_M + (20.0 if h.state.uav_id in self._separating else 0.0)
            if d > reach:
                continue
            active.append(h)
            if cmd.altitude_m > h.state.h_m - safe_h:  # over it unless commanded well below it
                target = max(target, h.state.h_m + dh)
            else:
                target = min(target, h.state.h_m - dh)
        if not active:
            if self._separating:  # the separation ends
                self._separating = set()
                self._separation_course = None
            return cmd
        ids = {h.state.uav_id for h in active}
        if ids - self._separating:  # a hazard new to the separation: (re)start the turn hold
            self._separation_course = own.heading_deg
        self._separating = ids
        self.counters["hazard_separation_ticks"] += 1
        alts = [own.h_m, *(m.h_m for m in members.values())]
        clear = all(abs(a - h.state.h_m) >= safe_h + HAZARD_CLEAR_M for h in active for a in alts)
        if clear or self._separation_course is None:
            self._separation_course = None  # once clear, the command's course is flown
            return LeaderCommand(altitude_m=target, heading_deg=cmd.heading_deg, airspeed_mps=cmd.airspeed_mps,
                                 waypoint=cmd.waypoint)
        self.counters["hazard_turn_hold_ticks"] += 1
        return LeaderCommand(altitude_m=target, heading_deg=self._separation_course, airspeed_mps=cmd.airspeed_mps,
                             waypoint=None)

    def _update_blocks(self, leader: KinematicState | None, hazards: list[Hazard], n_followers: int) -> None:
        """Slots a lost airframe is predicted in, at the formation's altitude.

        The lost follower's own slot is blocked from the loss on. Another slot becomes
        blocked while a lost airframe is predicted within 2r + u + slot_block_margin_m of
        it horizontally AND within dh + HAZARD_CLEAR_M of the slot's altitude
        (the leader's plus the slot holder's offset): a lost airframe sweeping through the
        leader's frame below a formation that already keeps its vertical separation
        (`hazard_separation`) blocks nothing, so a turn does not reshuffle the formation.
        Only lost peers' airframes block (a live but silent peer keeps its membership and its
        slot; it is still avoided). A slot a live follower holds is blocked only by a real conflict (the airframe within
        2r + margin of it: the uncertainty must not push a follower out of a slot that is
        safe, reshuffling the formation is the greater risk); a free slot with the
        uncertainty (nobody is sent into it). A block is released once the airframe is 3 m
        beyond that radius (hysteresis) or vertically clear; a release moves no one
        (`SlotPlan.update`)."""
        if leader is None:
            return
        spacing = self.controller.formation.spacing_m
        two_r = 2.0 * self.controller.vertical.safe_radius_m
        v_reach = self.controller.vertical.safe_height_m + HAZARD_CLEAR_M
        margin = self.safety.slot_block_margin_m
        n_slots = n_followers + len(hazards) + 2
        # only airframes whose agent is lost block slots; a live but silent peer (a partition,
        # a stall) is still a member flying its own fallback and gets its slot back
        rel = {h.state.uav_id: (hz.to_leader_frame(leader, h.state.x_m, h.state.y_m), h.uncertainty_m, h.state.h_m)
               for h in hazards if h.state.uav_id != self.leader_id and h.state.uav_id in self.tracks}
        holders = {k: u for u, k in self.slot_plan.assignment.items() if u not in self.tracks and u != self.leader_id}
        blocks: dict[int, int] = {}
        for k in range(n_slots):
            sx, sy = slot_offset(k, spacing)
            slot_h = leader.h_m + (self.controller.offset_of(holders[k], self.leader_id) if k in holders else 0.0)
            held_by = self.blocks.get(k)
            for uid, ((a, r), u, h_haz) in rel.items():
                d = math.hypot(a - sx, r - sy)
                on = two_r if k in holders else two_r + margin + u
                near_v = abs(h_haz - slot_h) < v_reach
                if held_by == uid and d < on + 3.0 and near_v:
                    blocks[k] = uid
                    break
                if d < on and near_v:
                    blocks[k] = uid
                    break
        # the lost follower's own slot, blocked at the loss, whatever its prediction says yet
        for k, uid in self.blocks.items():
            if k not in blocks and uid not in rel and uid not in self.alive:
                blocks[k] = uid
        self.blocks = blocks

    def live_ids(self) -> list[int]:
        """This UAV and every peer whose state it holds and that is not lost."""
        return sorted(({self.uav_id} | self.neighbours.known_ids()) - self.neighbours.lost)

    def adopt_leader(self) -> None:
        """A joining (or restarted) agent follows whom its live peers follow.

        Called before each decision until it has adopted: as soon as any live peer's state
        names a leader, the most named one (ties to the lowest id) becomes this agent's
        leader, so an agent restarted after a succession follows the new leader and a
        restarted former leader does not lead twice. If no peer names one, the scenario's
        leader stands. A peer naming a different live leader later also corrects a split
        view (the same rule)."""
        members = self.graph.uav_ids  # only this UAV's own graph names its leader (several formations)
        claims = [lid for uid, lid in self.peer_leader.items() if uid not in self.neighbours.lost
                  and (lid == self.uav_id or lid in self.neighbours.entries) and uid in members and lid in members]
        if not claims:
            return
        best = max(sorted(set(claims)), key=claims.count)
        if best != self.leader_id and claims.count(best) > claims.count(self.leader_id):
            self.leader_id = best
            self.counters["leader_adoptions"] += 1

    def elect_leader(self) -> int:
        """Deterministic succession: the lowest live follower id takes the lead.

        The lead is sticky: it passes only when the UAV holding it is lost, never back.
        """
        members = self.graph.uav_ids  # the lead passes inside this UAV's own graph
        live = [u for u in self.live_ids() if u not in self.neighbours.lost and u in members]
        if self.leader_id not in live and live:
            self.leader_id = min(live)
            self.counters["leader_changes"] += 1
        return self.leader_id

    def set_obstacle(self, ob: Obstacle) -> None:
        self.obstacles[ob.oid] = ob

    def remove_obstacle(self, oid: str) -> None:
        self.obstacles.pop(oid, None)

    def set_command(self, cmd: LeaderCommand) -> None:
        self.command = cmd

    def set_formation(self, *, shape: str, spacing_m: float, altitude_offsets_m: Mapping[int, float] | None = None,
                      gamma0: float | None = None, gamma1: float | None = None, k_h: float | None = None,
                      only: str | None = None) -> None:
        """Formation command: the shape and spacing (m) of the horizontal slots, the
        desired altitude offsets d_i (m, Eq. 19; None keeps them) and the gains of the
        vertical law (gamma0 in 1/s^2 and gamma1 in 1/s of Eq. 18, k_h of Eq. 9; None
        keeps each). The one way a formation command reaches the law. Several formations:
        every formation (or formation `only`) takes the shape, spacing and the offsets named
        (`FormationSet.reshaped`; FormationError when the shape does not fit one), then this
        UAV flies its level of it."""
        if self.formations is not None:
            self._set_formations(self.formations.reshaped(shape, spacing_m, altitude_offsets_m, only=only))
            self._set_gains(gamma0, gamma1, k_h)
            return
        ctl = self.controller
        f = dataclasses.replace(ctl.formation, shape=shape, spacing_m=spacing_m)
        if altitude_offsets_m is not None:
            f = dataclasses.replace(f, altitude_offsets_m=dict(altitude_offsets_m))
        ctl.formation = f
        self._set_gains(gamma0, gamma1, k_h)

    def _set_gains(self, gamma0: float | None, gamma1: float | None, k_h: float | None) -> None:
        """gamma0 (1/s^2), gamma1 (1/s) of Eq. 18 and k_h of Eq. 9; None keeps each."""
        ctl = self.controller
        if gamma0 is not None or gamma1 is not None or k_h is not None:
            v = ctl.vertical
            ctl.vertical = dataclasses.replace(
                v, gamma0=v.gamma0 if gamma0 is None else gamma0, gamma1=v.gamma1 if gamma1 is None else gamma1,
                k_h=v.k_h if k_h is None else k_h)

    def set_mode(self, action: str) -> None:
        """Swarm command: "hold" loiters where the UAV is, "rtl" flies to the launch point
        and loiters there, "resume" returns to formation flight (and the leader to its
        last command)."""
        if action not in ("hold", "rtl", "resume"):
            raise ValueError(f"unknown swarm action {action!r}")
        self.mode_epoch += 1
        if action == "resume":
            self.mode = "formation"
            self._loiter_centre = None
            return
        if action not in ("hold", "rtl"):
            raise ValueError(f"unknown swarm action {action!r}")
        own = self.own
        if action == "hold":
            self._loiter_centre = (own.x_m, own.y_m) if own is not None else (0.0, 0.0)
        else:
            self._loiter_centre = self.home_xy if self.home_xy is not None else (0.0, 0.0)
        self.mode = action

    def effective_command(self, own: KinematicState) -> LeaderCommand:
        """What the leader (or a follower flying on its own) flies now: the ground's
        command, a loiter in hold/rtl, or a turn home when the geofence is reached.

        Geofence (enforced onboard): beyond 90 % of the geofence radius around the origin
        the course points home until back inside 80 %; counted in geofence_breaches."""
        self.geofence_active, breached = geofence_hold(self.geofence_active, own.x_m, own.y_m,
                                                       self.safety.geofence_radius_m)
        self.counters["geofence_breaches"] += breached
        if self.geofence_active:
            return LeaderCommand(altitude_m=self.command.altitude_m, heading_deg=self.command.heading_deg,
                                 airspeed_mps=self.command.airspeed_mps, waypoint=(0.0, 0.0))
        if self.mode in ("hold", "rtl") and self._loiter_centre is not None:
            return loiter_command(own, self._loiter_centre, self.command, radius_m=LOITER_RADIUS_M)
        return self.command

    # ------------------------------------------------------------------ tick
    def estimate(self, t_s: float) -> KinematicState:
        """Predict the filter to t_s with the last setpoint, apply queued measurements."""
        if self._est_time_s is not None and t_s > self._est_time_s:
            sp = self._last_setpoint
            accel = None if sp is None else (sp.ax_mps2, sp.ay_mps2, sp.ah_mps2)
            self.estimator.predict(t_s - self._est_time_s, accel)
        self._est_time_s = t_s if self._est_time_s is None else max(self._est_time_s, t_s)
        for m in sorted(self._queue, key=lambda m: m.stamp_s):
            ok = self._apply(m)
            self.counters["measurements" if ok else "rejected_measurements"] += 1
        self._queue.clear()
        self.own = self.estimator.state(self.uav_id, t_s)
        if self.home_xy is None and self.estimator.valid:
            self.home_xy = (self.own.x_m, self.own.y_m)
        return self.own

    def _apply(self, m: Measurement) -> bool:
        if isinstance(m, GpsFix):
            return self.estimator.update_gps(m)
        if isinstance(m, BaroAltitude):
            return self.estimator.update_baro(m)
        if isinstance(m, HeadingMeas):
            return self.estimator.update_heading(m)
        if isinstance(m, AirspeedMeas):
            return self.estimator.update_airspeed(m)
        return False

    def sensed_obstacles(self, t_s: float) -> list[Obstacle]:
        """The known obstacles moved to t_s, in ascending oid (not in arrival order)."""
        return [ob.at(t_s) for _, ob in sorted(self.obstacles.items())]

    def control(self, t_s: float) -> ControlOutput:
        """Decide the setpoint at t_s from the own estimate and the usable neighbours."""
        if self.own is None:
            self.estimate(t_s)
        own = self.own
        assert own is not None
        if self._peer_delay is not None:
            # delay model: this tick's arrivals go in, those of n ticks ago reach the table
            due = self._peer_delay.step(self._peer_inbox)
            self._peer_inbox = []
            for st, role, rx, lid in due or ():
                self._store_peer(st, role=role, received_s=rx, leader_id=lid)
        self.adopt_leader()
        peers = self.neighbours.usable(t_s)
        self._track_leader_turn(peers.get(self.leader_id) if not self.is_leader else own)
        # a following formation's leader put on hold / rtl by its formation's key flies it
        # itself (detached from the lead leader, avoidance on); resume rejoins the slot
        detached = self.fixed_slot is not None and self.mode in ("hold", "rtl")
        leader_state = own if self.is_leader else (None if detached else peers.get(self.leader_id))
        if not self.is_leader and leader_state is not None:
            # remember what the leader flies: the command to hold if the path to it is lost
            self.command = LeaderCommand(altitude_m=leader_state.h_m, heading_deg=leader_state.heading_deg,
                                         airspeed_mps=self.command.airspeed_mps, waypoint=None)
        cmd = self.effective_command(own) if (self.is_leader or leader_state is None) else self.command
        leader_id, lost = self.leader_id, self.neighbours.lost
        if self.lost_policy == "avoid":
            # the scenario's followers less the lost ones: a peer not heard from yet (start-up,
            # realtime) keeps its slot, so every agent starts from the same plan
            live_followers = [u for u in self.graph.uav_ids if u != leader_id and u not in lost]
        else:
            live_followers = [u for u in self.live_ids() if u != leader_id and u not in lost]
        hazards = self.hazards(t_s)
        self.hazards_now = hazards
        if self.is_leader and self.deconflictor is not None:
            cmd = self.deconflicted(t_s, cmd, own, peers)
        if self.is_leader:
            # called on every tick, hazards or not: a tick without one ends the separation,
            # so the next hazard starts a new one (with its turn hold) from the course flown then
            cmd = self.hazard_separation(cmd, own, self.separation_hazards(hazards), peers)
        if self.lost_policy == "avoid" and (self.tracks or self.blocks):
            self._update_blocks(leader_state, hazards, len(live_followers))
        if self.fixed_slot is not None:  # a following formation's leader: its formation-level slot
            slot: tuple[float, float] | None = self.fixed_slot
        else:
            plan = self.slot_plan.update(leader_id=self.leader_id, followers=live_followers, blocked=self.blocks,
                                         spacing_m=self.controller.formation.spacing_m,
                                         clearance_m=2.0 * self.controller.vertical.safe_radius_m + 1.0)
            k = plan.get(self.uav_id)
            slot = slot_offset(k, self.controller.formation.spacing_m) if k is not None else None
        out = self.controller.step(
            t_s=t_s, own=own, peers=peers, leader_id=self.leader_id, command=cmd,
            obstacles=self.sensed_obstacles(t_s), live_followers=live_followers,
            airspeed_mps=self.estimator.airspeed_mps, leader_turn_rate_dps=self.leader_turn.rate_dps,
            hazards=hazards, slot=slot, detached=detached,
        )
        nbrs = self.graph.neighbours(self.uav_id)
        self.counters["ticks"] += 1
        self.counters["states_used"] += len(out.diagnostics.consensus_neighbours)
        if all(j in peers or j in lost for j in nbrs):
            self.counters["ticks_with_all_neighbours"] += 1
        self._last_setpoint = out.setpoint
        self.last_output = out
        return out

    def deconflicted(self, t_s: float, cmd: LeaderCommand, own: KinematicState,
                     peers: Mapping[int, KinematicState]) -> LeaderCommand:
        """A lead leader's command with the deconfliction between groups applied
        (`formations.Deconflictor`, zenflock's extension): its altitude raised or lowered
        by this group's resolution, from the lead leaders' states it has (its own and the
        usable peers'). A group whose lead leader is not heard is left out of the update."""
        fs = self.formations
        assert fs is not None and self.deconflictor is not None
        leads: dict[str, tuple[float, float, float, float, float]] = {}
        for group in fs.groups():
            lid = fs.get(group[0]).leader_id
            st = own if lid == self.uav_id else peers.get(lid)
            if st is not None:
                leads[group[0]] = (st.x_m, st.y_m, st.h_m, st.vx_mps, st.vy_mps)
        dz = self.deconflictor.update(t_s, leads).get(self.formation_id, 0.0)
        self.deconfliction_m = dz
        if dz == 0.0:
            return cmd
        self.counters["deconfliction_ticks"] += 1
        return LeaderCommand(altitude_m=cmd.altitude_m + dz, heading_deg=cmd.heading_deg,
                             airspeed_mps=cmd.airspeed_mps, waypoint=cmd.waypoint)

    def _track_leader_turn(self, leader: KinematicState | None) -> None:
        """Turn rate (deg/s) of the leader from its course history (`LeaderTurnTracker`)."""
        if leader is not None:
            self.leader_turn.update(leader)

    def neighbour_ages(self) -> dict[int, float]:
        return dict(self.neighbours.last_ages_s)

