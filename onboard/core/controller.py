"""The flight controller: one UAV's decision from its own estimate and its neighbours'.

Frame: local ENU (x east, y north, h up), metres, m/s; the output is an acceleration
setpoint (m/s^2, ENU) for the autopilot stand-in.

Vertical channel (Sec. V-B):
* follower i: Eq. 20, T_i/m = f_form_i + f_ca_i, with f_form_i the consensus law of
  Eq. 21 over i's graph neighbours (leader included when linked) and f_ca_i the improved
  APF force of Eq. 13 over every UAV it knows of (Eq. 10 sums over all j), normalised by
  the swarm's size N_all = len(graph.uav_ids) (Eq. 10's 1/(N_all-1)), whatever the
  number of states at hand; the same two functions (`consensus_accel`, `apf_force_on`)
  make the paper's figures (`sim_bridge.paper_vertical`);
* leader: unaffected by the followers (Assumption 2): an altitude hold on the commanded
  altitude with a climb-rate limit; its vertical acceleration is the "leader input" whose
  zero value Eq. 28-31 assume.

Horizontal plane: artificial potential fields alone (`onboard.core.horizontal`): the
leader tracks the commanded course/airspeed or waypoint, followers their slot in the
leader's frame; both are pushed by the obstacle field, followers also by neighbours
inside the safety margin. The leader's obstacle field is inflated by the formation's
half-width, max(xi, zeta) and a buffer, so that the whole formation clears (Theorem 1/2: the leader's path is
kept off the obstacle by more than the nearest follower's offset).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from onboard.core import horizontal as hz
from onboard.core.consensus import consensus_accel
from onboard.core.graph import FormationGraph
from onboard.core.hazards import Hazard
from onboard.core.types import AccelSetpoint, KinematicState, LeaderCommand, Obstacle
from onboard.core.vertical_apf import apf_force_on
from zenflock.params import FormationParams, GuidanceParams, SafetyParams, VerticalParams

_MISSING = object()


@dataclass(frozen=True, slots=True)
class ControlDiagnostics:
    """What went into a setpoint (m/s^2 unless named otherwise)."""

    role: str
    leader_id: int | None
    f_form_mps2: float
    f_ca_mps2: float
    horizontal: hz.HorizontalTerms
    consensus_neighbours: tuple[int, ...]
    apf_neighbours: int
    slot_error_m: float | None
    holding_last_command: bool
    hazards: int = 0  # silent peers' predicted airframes avoided this decision


@dataclass(frozen=True, slots=True)
class ControlOutput:
    setpoint: AccelSetpoint
    diagnostics: ControlDiagnostics


class FlightController:
    """Stateless decision code of one UAV (the same code the onboard agent runs).

    Keyword-only configuration: the UAV's id, the scenario's law parameters and graph, and
    the avoidance method ("composite" = vertical consensus + APF and the improved
    horizontal field, the zenflock law; "improved" = improved horizontal field, no vertical
    APF; "classic" = Khatib's radial field, no vertical APF; "off" = no avoidance at all).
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
        avoidance: hz.Avoidance = "composite",
    ) -> None:
        self.uav_id = uav_id
        self.graph = graph
        self.vertical = vertical
        self.formation = formation
        self.guidance = guidance
        self.safety = safety
        self.avoidance = avoidance
        self._slot_key: tuple | None = None
        self._slots: dict[int, tuple[float, float]] = {}
        self._footprint_key: tuple | None = None
        self._footprint_pts: tuple[tuple[float, float], ...] = ((0.0, 0.0),)
        # Formations of formations (`onboard.core.formations`; zenflock's extension), set by
        # AgentCore; the defaults are the paper's one formation on `graph`:
        #: N_all of Eq. 10: the swarm's size (default: the graph's ids)
        self.n_all: int | None = None
        #: the UAVs this one's avoidance does not react to. None: the paper's one formation
        #: (the leader reacts to none of its followers, a follower to everyone); a set: a
        #: formation's leader is unaffected by its own followers (Assumption 2) and avoids
        #: every other UAV, a follower avoids everyone (the empty set)
        self.exempt: frozenset[int] | None = None
        #: slot points (along_m, right_m) in the leader's frame of the formations that follow
        #: this (lead) leader's: the group's footprint, steered clear of obstacles as one body
        self.group_footprint: tuple[tuple[float, float], ...] = ()
        #: (max turn rate rad/s, max turn-rate change rad/s^2) of a lead leader whose group
        #: is wider than its own formation (`AgentCore`): None = the paper's leader, unlimited
        self.turn_limit: tuple[float, float] | None = None
        self._turn_prev: tuple[float, float] | None = None  # (t_s, turn rate rad/s) last flown

    # ------------------------------------------------------------------ helpers
    def offset_of(self, uav_id: int, leader_id: int) -> float:
        """Desired altitude offset d_i (m) from the leader; the leader's own is 0."""
        offsets = self.formation.altitude_offsets_m
        if uav_id == leader_id or not offsets:
            return 0.0
        d = offsets.get(uav_id, _MISSING)
        if d is _MISSING:  # a TOML table's keys are strings
            d = offsets.get(str(uav_id), 0.0)
        return float(d)

    def formation_half_width_m(self, n_followers: int) -> float:
        """Largest lateral slot offset (m) of a formation with n followers."""
        if n_followers <= 0:
            return 0.0
        ranks = (n_followers + 1) // 2
        return ranks * self.formation.spacing_m * 0.5

    def _footprint(self, followers: Sequence[int]) -> tuple[tuple[float, float], ...]:
        """The formation's slot points (along_m, right_m) in the leader's frame, the
        leader's (0, 0) first: the rigid body the leader's obstacle field steers."""
        key = (tuple(followers), self.formation.shape, self.formation.spacing_m)
        if self._footprint_key != key:
            self._footprint_key = key
            slots = hz.slot_offsets(followers, shape=self.formation.shape, spacing_m=self.formation.spacing_m)
            self._footprint_pts = ((0.0, 0.0), *(slots[u] for u in sorted(slots)), *self.group_footprint)
        return self._footprint_pts

    # ------------------------------------------------------------------ step
    def step(
        self,
        *,
        t_s: float,
        own: KinematicState,
        peers: Mapping[int, KinematicState],
        leader_id: int,
        command: LeaderCommand,
        obstacles: Sequence[Obstacle] = (),
        live_followers: Sequence[int] | None = None,
        airspeed_mps: float | None = None,
        leader_turn_rate_dps: float = 0.0,
        hazards: Sequence[Hazard] = (),
        slot: tuple[float, float] | None = None,
        detached: bool = False,
    ) -> ControlOutput:
        """One control decision at time t_s.

        own: this UAV's estimate; peers: the latest usable (fresh, predicted to t_s)
        states of the other UAVs, by id; leader_id: who leads now; command: the leader
        command in force (for a follower without a leader state, the last one it knows:
        the "no path to the leader" degraded mode flies it itself); live_followers: ids
        slotted in the formation (default: the graph's followers that are in peers or
        self); airspeed_mps: own airspeed estimate if known; hazards: the predicted
        airframes of silent peers (`onboard.core.hazards`), avoided by every UAV, leader
        included, through the vertical APF (Eq. 13, zenflock's extension for the leader)
        and the horizontal repulsion, never part of the consensus law; slot: this
        follower's slot (along_m, right_m) by the agent's slot plan (default: by sorted
        live follower ids, `hz.slot_offsets`); detached: fly `command` as if no leader state
        were at hand (a following formation's leader on its own hold / rtl), avoidance on.
        """
        g, sp = self.guidance, self.safety
        is_leader = own.uav_id == leader_id
        leader_state = own if is_leader else (None if detached else peers.get(leader_id))
        if live_followers is None:
            live_followers = [u for u in self.graph.uav_ids if u != leader_id and (u in peers or u == own.uav_id)]
        followers = sorted(live_followers)
        half_width = self.formation_half_width_m(len(followers))

        # ---- vertical channel
        holding = False
        f_form = f_ca = 0.0
        cons_ids: tuple[int, ...] = ()
        if is_leader or leader_state is None:
            holding = not is_leader
            ah = self._altitude_hold(own, command.altitude_m + (0.0 if is_leader else self.offset_of(own.uav_id, leader_id)))
        else:
            d_i = self.offset_of(own.uav_id, leader_id)
            nbrs = []
            ids = []
            graph_nbrs = self.graph.neighbours(own.uav_id)
            for j in graph_nbrs:
                s = peers.get(j)
                if s is None:
                    continue
                nbrs.append((s.h_m, s.vh_mps, self.offset_of(j, leader_id)))
                ids.append(j)
            # a follower whose configured leader was replaced is linked to the new leader
            if leader_id not in ids and leader_state is not None and leader_id not in graph_nbrs:
                nbrs.append((leader_state.h_m, leader_state.vh_mps, 0.0))
                ids.append(leader_id)
            cons_ids = tuple(ids)
            f_form = consensus_accel(
                h_m=own.h_m, vh_mps=own.vh_mps, d_m=d_i, neighbours=nbrs,
                gamma0=self.vertical.gamma0, gamma1=self.vertical.gamma1,
            )
            ah = f_form
        n_apf = 0
        if self.avoidance == "composite":
            own_id = own.uav_id
            ex = self.exempt
            if ex is None:
                others = [] if is_leader else [(uid, s.h_m, (s.x_m, s.y_m)) for uid, s in peers.items()
                                               if uid != own_id]
            else:
                others = [(uid, s.h_m, (s.x_m, s.y_m)) for uid, s in peers.items() if uid != own_id and uid not in ex]
            others += [(h.state.uav_id, h.state.h_m, (h.state.x_m, h.state.y_m)) for h in hazards]
            n_apf = len(others)
            if others:
                # Eq. 10's 1/(N_all-1): N_all is the swarm's size (the scenario's UAVs, lost
                # airframes included), not the states at hand, so a stale or missing peer drops
                # its own pair term and leaves the others' unchanged (an aircraft outside the
                # scenario, should one be known, still counts)
                n_all = max(self.n_all or len(self.graph.uav_ids), n_apf + 1)
                f_ca = apf_force_on(own.uav_id, own.h_m, (own.x_m, own.y_m), others, n_all, self.vertical)
                ah += f_ca
        ah = max(-self.vertical.max_accel_mps2, min(self.vertical.max_accel_mps2, ah))

        # ---- horizontal plane
        slot_err = None
        if is_leader or leader_state is None:
            track = hz.leader_accel(own, command, params=g, airspeed_mps=airspeed_mps)
            if is_leader and self.turn_limit is not None:
                track = self._limited_turn(own, track, t_s)
        else:
            key = (tuple(followers), self.formation.shape, self.formation.spacing_m)
            if self._slot_key != key:  # slots change only with the live set or the formation
                self._slot_key = key
                self._slots = hz.slot_offsets(followers, shape=self.formation.shape, spacing_m=self.formation.spacing_m)
            off = slot if slot is not None else self._slots.get(own.uav_id, (0.0, 0.0))
            sx, sy = hz.slot_position(leader_state, off)
            track = hz.slot_accel(own, leader_state, off, params=g, leader_turn_rate_dps=leader_turn_rate_dps,
                                  slot_xy=(sx, sy))
            slot_err = math.hypot(sx - own.x_m, sy - own.y_m)
        if is_leader or leader_state is None:
            # the leader steers its formation's footprint (its slot points) clear; a follower
            # without a leader flies alone (its own point)
            footprint = self._footprint(followers) if is_leader and self.avoidance != "classic" else None
            obs = hz.obstacle_accel(
                own, obstacles, method=self.avoidance if self.avoidance != "composite" else "improved",
                params=g, inflate_m=max(sp.xi_m, sp.zeta_m) + half_width + g.obstacle_buffer_m, sensing_range_m=sp.sensing_range_m,
                vertical_margin_m=self.vertical.safe_height_m, footprint=footprint,
                footprint_inflate_m=max(sp.xi_m, sp.zeta_m) + g.obstacle_buffer_m,
            )
        else:
            # a follower keeps its slot: the formation passes as a rigid body
            obs = hz.obstacle_accel(
                own, obstacles, method="off" if self.avoidance == "off" else "classic",
                params=g, inflate_m=0.0, sensing_range_m=sp.sensing_range_m,
                vertical_margin_m=self.vertical.safe_height_m, influence_m=g.follower_obstacle_influence_m,
            )
        nbr = (0.0, 0.0)
        if self.avoidance != "off":
            if self.exempt is None:
                if not is_leader:
                    nbr = hz.neighbour_accel(own, peers, params=g, safe_height_m=self.vertical.safe_height_m)
            else:
                near = {u: s for u, s in peers.items() if u not in self.exempt} if self.exempt else peers
                if near:
                    nbr = hz.neighbour_accel(own, near, params=g, safe_height_m=self.vertical.safe_height_m)
        if self.avoidance != "off" and hazards:
            ha = hz.hazard_accel(own, hazards, params=g, safe_height_m=self.vertical.safe_height_m)
            nbr = (nbr[0] + ha[0], nbr[1] + ha[1])
        ax = track[0] + obs[0] + nbr[0]
        ay = track[1] + obs[1] + nbr[1]
        ax, ay = hz.saturate(ax, ay, g.max_lateral_accel_mps2)

        diag = ControlDiagnostics(
            role="leader" if is_leader else "follower",
            leader_id=leader_id,
            f_form_mps2=f_form,
            f_ca_mps2=f_ca,
            horizontal=hz.HorizontalTerms(track=track, obstacle=obs, neighbour=nbr, total=(ax, ay)),
            consensus_neighbours=cons_ids,
            apf_neighbours=n_apf,
            slot_error_m=slot_err,
            holding_last_command=holding,
            hazards=len(hazards),
        )
        return ControlOutput(AccelSetpoint(stamp_s=t_s, ax_mps2=ax, ay_mps2=ay, ah_mps2=ah), diag)

    def _limited_turn(self, own: KinematicState, track: tuple[float, float], t_s: float) -> tuple[float, float]:
        """A lead leader's course-keeping acceleration (m/s^2, ENU) with its turn rate
        omega = a_n / V limited to |omega| <= w_max and |d omega / dt| <= alpha
        (`turn_limit`): the group's outermost slot, r m to the side, must change its speed
        by omega r in a turn, which the airframe's envelope and along-track acceleration
        limit (zenflock's extension: the paper's formation is 10 m wide). The along-track
        part is kept; obstacle avoidance is added after this, unlimited."""
        assert self.turn_limit is not None
        w_max, alpha = self.turn_limit
        speed = max(own.ground_speed_mps, 1.0)
        f, r = hz.forward_right(own.heading_deg)
        a_t = track[0] * f[0] + track[1] * f[1]
        w = (track[0] * r[0] + track[1] * r[1]) / speed
        w = max(-w_max, min(w_max, w))
        if self._turn_prev is not None and t_s > self._turn_prev[0]:
            t0, w0 = self._turn_prev
            step = alpha * (t_s - t0)
            w = max(w0 - step, min(w0 + step, w))
        self._turn_prev = (t_s, w)
        a_n = w * speed
        return a_t * f[0] + a_n * r[0], a_t * f[1] + a_n * r[1]

    def _altitude_hold(self, own: KinematicState, target_m: float) -> float:
        """Altitude hold with a climb-rate limit: vh_des = clip(kp/kd (h* - h)), ah = kd (vh_des - vh)."""
        g = self.guidance
        vh_des = (g.altitude_kp / max(g.altitude_kd, 1e-9)) * (target_m - own.h_m)
        vh_des = max(-g.climb_rate_limit_mps, min(g.climb_rate_limit_mps, vh_des))
        return g.altitude_kd * (vh_des - own.vh_mps)
