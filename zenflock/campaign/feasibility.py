"""Feasibility of an encounter: avoidable or not, decided before it is flown (issue 13).

Frame: local ENU in metres (x east, y north, h up), times in seconds from the start of the
run, headings in degrees clockwise from north (a right turn is a positive heading change).
Pure: no I/O; numpy over time, UAVs and maneuvers.

The rule (docs/campaign.md, "Feasibility: avoidable or not"):

1. Kinematic model. The formation flies as a rigid body (the law's own model: followers
   keep their slots, Sec. V-A): the leader starts at its UavSpec (x, y, h, heading,
   airspeed); follower i sits at its slot s_i = (along_i, right_i) of
   `onboard.core.horizontal.slot_offsets` in the leader's frame,
       p_i = p_L + along_i f(psi) + right_i r(psi),  f = (sin psi, cos psi), r = (cos psi, -sin psi),
   at altitude h_i = h_L + d_i (formation.altitude_offsets_m, default 0). psi is the
   course over ground, which the leader's guidance holds (`hz.leader_accel`; followers
   keep their slots in the frame of that course), crabbing into the wind: ground velocity
       v = (sqrt(V_h^2 - w_c^2) + w_a) f(psi),  V_h = sqrt(V^2 - vh^2),
   with w_a = w . f(psi) and w_c = w . r(psi) the along- and cross-track parts of the
   constant wind w = (wind.east_mps, wind.north_mps) (V the airspeed, less what the climb
   takes; no gusts, no vertical wind; the start's transient, about a second flying the
   initial heading before the course is taken up, is left out). Heading moves toward its
   target at the turn-rate limit
       omega = min(airframe.yaw_rate_limit_dps, deg(guidance.max_lateral_accel_mps2 / V)),
   airspeed at airframe.accel_along_limit_mps2 toward a target clipped to
   [airspeed_min_mps, airspeed_max_mps], altitude at guidance.climb_rate_limit_mps toward
   a target clipped to [safety.altitude_floor_m, altitude_ceiling_m]. Positions integrate
   the ground velocity by the trapezoid rule on the grid t_k = k dt_s.
2. Nominal path (no avoidance): sc.leader_command from t = 0 (its waypoints flown in
   order, each reached inside guidance.waypoint_radius_m; the heading applies again after
   the last), then each scripted command of kind "leader" from its at_s (unset targets
   keep their value, a waypoint replaces the remaining ones: LeaderCommand.applied_to).
   Formation, swarm and sim commands are not flown.
3. Obstacles: cylinders at (x_m + vx_mps t, y_m + vy_mps t), existing from appear_s on.
   Clearance of UAV i to obstacle o at t_k: |p_i - c_o| - radius_m while
   base_m <= h_i <= base_m + height_m and the obstacle exists, else +inf
   (zenflock.evaluation.obstacle_clearances' definition).
4. Threat: the nominal min clearance over UAVs, obstacles and t in [0, horizon] is below
   margin_m (default vertical.safe_radius_m). Not threatened: avoidable, "none needed".
5. Detection: the obstacle of the first nominal entry is detected at the first t >= its
   appear_s at which some UAV is within safety.sensing_range_m of its surface
   (horizontally) on the nominal path; the formation reacts from
   react_s = detect_s + reaction_s. (If it never comes that close, only possible when
   margin_m > sensing_range_m, it counts as detected at the first entry.)
6. Escapes, each from the nominal state at react_s (the nominal path flown before), held
   to the horizon, replacing every later scripted command; tried in ESCAPES' order:
     for dpsi in 15, 30, 45, 60, 90 deg (smallest first), side right then left (the law's
       tie-break and the rules of the air), speed hold, max, min:
       "turn <side> <dpsi> deg[, speed max|min]": heading target psi(react) +- dpsi;
     "climb", "descend": heading held, the flight-path angle gamma slews at
       airframe.pitch_rate_limit_dps from its nominal value asin(vh/V) to
       +-flight_path_limit_deg, vh = V sin(gamma), the altitude stopped at the floor or
       ceiling;
     "speed max", "speed min": heading held, airspeed target airspeed_max/min_mps.
   "Speed hold" and the altitude of a turn or speed escape keep the targets in force at
   react_s. An escape clears when its min clearance over every UAV, obstacle and sample of
   [0, horizon] (the nominal prefix included) is >= margin_m; the first that clears makes
   the encounter avoidable.
7. Unavoidable: no escape clears (also when react_s is past the horizon).

Sampling: t_k = k dt_s for t_k <= horizon; a command or react_s takes effect at the first
sample at or after it. best_clearance_m is the largest min clearance of any escape (the
nominal's when not threatened or when react_s is past the horizon).

Evaluation: the formation is rigid, so the leader's distance to an obstacle's centre
bounds every UAV's clearance within the formation radius R = max |s_i| (triangle
inequality). The bounds decide most escapes outright (clear if the lower bound is >= the
margin, fail if the upper one is below); only the samples whose lower bound reaches the
threshold in question are evaluated UAV by UAV, so every reported clearance is exact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from onboard.core.horizontal import slot_offsets
from zenflock import messages as msgs
from zenflock.config import Scenario
from zenflock.frames import wrap_deg_180

#: Default latency (s) from detection to the escape. The law reacts within a control tick
#: of an obstacle being sensed (the bridge publishes it every tick) and the autopilot
#: stand-in then needs a few tenths of a second to reach its turn rate; 0.5 s covers both.
#: 1.0 s (the first default) made encounters "unavoidable" that the law cleared by 15 m.
REACTION_S = 0.5
TURN_STEPS_DEG: tuple[float, ...] = (15.0, 30.0, 45.0, 60.0, 90.0)
SIDES: tuple[tuple[str, float], ...] = (("right", 1.0), ("left", -1.0))  # sign of the heading change
SPEEDS: tuple[str, ...] = ("hold", "max", "min")
NONE_NEEDED = "none needed"
_EPS_S = 1e-9


@dataclass(frozen=True, slots=True)
class Escape:
    """One escape maneuver: heading change dpsi_deg (clockwise +, 0 = heading held), airspeed
    target ('hold' = the one in force, 'max', 'min'), vertical mode (+1 climb, -1 descend at
    the flight-path limit, 0 = the altitude target in force)."""

    name: str
    dpsi_deg: float
    speed: str
    climb: int


def _escapes() -> tuple[Escape, ...]:
    out = []
    for dpsi in TURN_STEPS_DEG:
        for side, sign in SIDES:
            for speed in SPEEDS:
                suffix = "" if speed == "hold" else f", speed {speed}"
                out.append(Escape(f"turn {side} {dpsi:g} deg{suffix}", sign * dpsi, speed, 0))
    out += [Escape("climb", 0.0, "hold", 1), Escape("descend", 0.0, "hold", -1),
            Escape("speed max", 0.0, "max", 0), Escape("speed min", 0.0, "min", 0)]
    return tuple(out)


#: Every escape, in the order they are tried.
ESCAPES: tuple[Escape, ...] = _escapes()
MANEUVER_ORDER: tuple[str, ...] = tuple(e.name for e in ESCAPES)


@dataclass(frozen=True, slots=True)
class Feasibility:
    """Whether an encounter can be avoided, judged on the rigid formation's kinematics.

    Times in s from the start of the run; clearances in m, horizontal, from a UAV's
    position to an obstacle's surface while their heights overlap (+inf if they never do).
    """

    threatened: bool        # the nominal path (no avoidance) brings some UAV's safe region into an obstacle
    avoidable: bool         # some escape from react_s clears every obstacle by margin_m (True when not threatened)
    maneuver: str | None    # first clearing escape ("none needed" when not threatened, None when unavoidable)
    detect_s: float | None  # the first threatening obstacle is detected (None when not threatened)
    react_s: float | None   # detect_s + reaction_s
    first_entry_s: float | None  # nominal: first time a UAV's clearance < margin_m
    nominal_min_clearance_m: float  # nominal path's min clearance
    best_clearance_m: float  # largest min clearance of any escape (the nominal's when not threatened)
    reason: str             # one sentence for humans


@dataclass(frozen=True, slots=True)
class _Formation:
    """The rigid formation: per UAV (leader first) slot (along_m, right_m) and altitude
    offset d_m, shape (N,); radius_m = max horizontal slot distance from the leader."""

    along_m: np.ndarray
    right_m: np.ndarray
    d_m: np.ndarray
    radius_m: float


@dataclass(frozen=True, slots=True)
class _Path:
    """Leader samples, shape (M, n): position (m), altitude (m), heading (deg, not wrapped),
    airspeed and vertical speed (m/s), and sin/cos of the heading."""

    x_m: np.ndarray
    y_m: np.ndarray
    h_m: np.ndarray
    psi_deg: np.ndarray
    v_mps: np.ndarray
    vh_mps: np.ndarray
    sin_psi: np.ndarray
    cos_psi: np.ndarray

    def arrays(self) -> tuple[np.ndarray, ...]:
        return (self.x_m, self.y_m, self.h_m, self.psi_deg, self.v_mps, self.vh_mps,
                self.sin_psi, self.cos_psi)

    def state(self, m: int, k: int) -> tuple[float, ...]:
        """(x_m, y_m, h_m, psi_deg, v_mps, vh_mps) of path m at sample k."""
        return tuple(float(a[m, k]) for a in self.arrays()[:6])


@dataclass(frozen=True, slots=True)
class _Command:
    """Targets in force: altitude (m), heading (deg), airspeed (m/s), waypoints left (m)."""

    altitude_m: float
    heading_deg: float
    airspeed_mps: float
    waypoints: tuple[tuple[float, float], ...]


class _Model:
    """The kinematic limits of one scenario (rule 1) on the time grid of step dt_s."""

    def __init__(self, sc: Scenario, dt_s: float) -> None:
        af, gd, sf = sc.airframe, sc.guidance, sc.safety
        self.dt_s = dt_s
        self.yaw_dps = af.yaw_rate_limit_dps
        self.a_lat_mps2 = gd.max_lateral_accel_mps2
        self.a_along_mps2 = af.accel_along_limit_mps2
        self.v_min_mps, self.v_max_mps = af.airspeed_min_mps, af.airspeed_max_mps
        self.climb_mps = gd.climb_rate_limit_mps
        self.pitch_rate_rad_s = math.radians(af.pitch_rate_limit_dps)
        self.gamma_max_rad = math.radians(af.flight_path_limit_deg)
        self.floor_m, self.ceiling_m = sf.altitude_floor_m, sf.altitude_ceiling_m
        self.wind_mps = (sc.wind.east_mps, sc.wind.north_mps)
        self.wp_radius_m = gd.waypoint_radius_m

    def clip_v(self, v_mps: float) -> float:
        return min(max(v_mps, self.v_min_mps), self.v_max_mps)

    def clip_h(self, h_m: float) -> float:
        return min(max(h_m, self.floor_m), self.ceiling_m)

    def omega_dps(self, v_mps: np.ndarray) -> np.ndarray:
        """Turn-rate limit (deg/s) at airspeed v: min(yaw limit, deg(a_lat / V))."""
        return np.minimum(self.yaw_dps, np.degrees(self.a_lat_mps2 / np.maximum(v_mps, 1e-6)))

    def _slews(self, start: tuple[float, ...], tau_s: np.ndarray, v_t: np.ndarray,
               h_t: np.ndarray) -> tuple[np.ndarray, ...]:
        """Airspeed (M, n+1) slewed to v_t at the along-track limit; altitude and vertical
        speed slewed to h_t at the climb-rate limit."""
        _, _, h0, _, v0, _ = start
        dv = (v_t - v0)[:, None]
        v = v0 + np.sign(dv) * np.minimum(self.a_along_mps2 * tau_s, np.abs(dv))
        dh = (h_t - h0)[:, None]
        rise = self.climb_mps * tau_s
        h = h0 + np.sign(dh) * np.minimum(rise, np.abs(dh))
        vh = np.where(rise < np.abs(dh), np.sign(dh) * self.climb_mps, 0.0)
        return v, h, vh

    def fly(self, start: tuple[float, ...], n: int, *, psi_t: np.ndarray, v_t: np.ndarray,
            h_t: np.ndarray, climb: np.ndarray | None = None) -> _Path:
        """Samples 0..n of M legs from one start (x, y, h, psi, V, vh), each with constant
        targets of shape (M,): heading psi_t (deg) at the turn-rate limit, airspeed v_t
        (m/s) and altitude h_t (m); where climb (M,) is +-1 instead of 0, the flight-path
        angle slews at the pitch-rate limit from asin(vh/V) to +-flight_path_limit_deg
        (vh = V sin gamma, the altitude stopped at the floor or ceiling) and h_t is unused."""
        x0, y0, h0, psi0, v0, vh0 = start
        dt = self.dt_s
        tau = np.arange(n + 1) * dt  # s since the leg's start
        v, h, vh = self._slews(start, tau, v_t, h_t)
        err = _wrap180(psi_t - psi0)
        turned = np.zeros_like(v)  # deg turned by sample j, at the limit of each step's airspeed
        np.cumsum(self.omega_dps(v[:, :-1]) * dt, axis=1, out=turned[:, 1:])
        psi = psi0 + np.sign(err)[:, None] * np.minimum(turned, np.abs(err)[:, None])
        sin_psi, cos_psi = np.empty_like(psi), np.empty_like(psi)
        for m in range(len(err)):  # sin/cos are constant once the turn is done
            j = min(int(np.searchsorted(turned[m], abs(err[m]))) + 1, n + 1)
            rad = np.radians(psi[m, :j])
            sin_psi[m, :j], cos_psi[m, :j] = np.sin(rad), np.cos(rad)
            sin_psi[m, j:], cos_psi[m, j:] = sin_psi[m, j - 1], cos_psi[m, j - 1]
        for m in np.nonzero(climb)[0] if climb is not None else ():
            g0 = math.asin(min(max(vh0 / max(v0, 1e-6), -1.0), 1.0))
            dg = climb[m] * self.gamma_max_rad - g0
            gamma = g0 + math.copysign(1.0, dg) * np.minimum(self.pitch_rate_rad_s * tau, abs(dg))
            vh[m] = v[m] * np.sin(gamma)
            h[m] = np.clip(_integrate(h0, vh[m], dt), self.floor_m, self.ceiling_m)
            vh[m, (h[m] <= self.floor_m) | (h[m] >= self.ceiling_m)] = 0.0
        g = self.ground_speed(np.sqrt(np.maximum(v * v - vh * vh, 0.0)), sin_psi, cos_psi)
        x = _integrate(x0, g * sin_psi, dt)
        y = _integrate(y0, g * cos_psi, dt)
        return _Path(x, y, h, psi, v, vh, sin_psi, cos_psi)

    def ground_speed(self, hs: Any, sin_psi: Any, cos_psi: Any) -> Any:
        """Ground speed (m/s) along course psi at horizontal airspeed hs in the wind,
        crabbing into the crosswind: sqrt(hs^2 - w_c^2) + w_a (rule 1)."""
        we, wn = self.wind_mps
        w_a = we * sin_psi + wn * cos_psi
        w_c = we * cos_psi - wn * sin_psi
        return np.sqrt(np.maximum(hs * hs - w_c * w_c, 0.0)) + w_a

    def fly_waypoints(self, start: tuple[float, ...], n: int, cmd: _Command) -> tuple[_Path, _Command]:
        """One nominal leg of n steps toward cmd's waypoints, stepped sample by sample (the
        course depends on the position), and the command left at its end."""
        dt = self.dt_s
        x, y, _, psi, _, _ = start
        v, h, vh = self._slews(start, np.arange(n + 1) * dt, np.array([cmd.airspeed_mps]),
                               np.array([cmd.altitude_m]))
        hs = np.sqrt(np.maximum(v * v - vh * vh, 0.0))[0]
        lim = (self.omega_dps(v) * dt)[0]
        wps = list(cmd.waypoints)
        psis = np.empty(n + 1)
        xs, ys = np.empty(n + 1), np.empty(n + 1)
        xs[0], ys[0], psis[0] = x, y, psi
        def ground(k: int, psi_deg: float) -> tuple[float, float]:
            sp, cp = math.sin(math.radians(psi_deg)), math.cos(math.radians(psi_deg))
            g = float(self.ground_speed(hs[k], sp, cp))
            return g * sp, g * cp

        gx, gy = ground(0, psi)
        for k in range(n):
            while wps and math.hypot(wps[0][0] - x, wps[0][1] - y) <= self.wp_radius_m:
                wps.pop(0)
            course = math.degrees(math.atan2(wps[0][0] - x, wps[0][1] - y)) if wps else cmd.heading_deg
            psi += min(max(wrap_deg_180(course - psi), -lim[k]), lim[k])
            gx1, gy1 = ground(k + 1, psi)
            x, y = x + 0.5 * (gx + gx1) * dt, y + 0.5 * (gy + gy1) * dt
            gx, gy = gx1, gy1
            xs[k + 1], ys[k + 1], psis[k + 1] = x, y, psi
        rad = np.radians(psis)
        left = _Command(cmd.altitude_m, cmd.heading_deg, cmd.airspeed_mps, tuple(wps))
        return _Path(xs[None], ys[None], h, psis[None], v, vh, np.sin(rad)[None], np.cos(rad)[None]), left


def _wrap180(a_deg: np.ndarray) -> np.ndarray:
    """Angles wrapped to (-180, 180] deg (the shorter turn, clockwise +; 180 = right), as
    zenflock.frames.wrap_deg_180."""
    a = np.fmod(a_deg + 180.0, 360.0)
    return np.where(a <= 0.0, a + 360.0, a) - 180.0


def _integrate(x0: float, v: np.ndarray, dt: float) -> np.ndarray:
    """x0 + the trapezoid integral of v (..., n + 1) along the last axis, from sample 0."""
    out = np.empty_like(v)
    out[..., 0] = x0
    np.cumsum(0.5 * (v[..., 1:] + v[..., :-1]) * dt, axis=-1, out=out[..., 1:])
    out[..., 1:] += x0
    return out


def _formation(sc: Scenario) -> _Formation:
    """Slots and altitude offsets of every UAV, the leader first (rule 1)."""
    fids = sc.follower_ids
    slots = slot_offsets(fids, shape=sc.formation.shape, spacing_m=sc.formation.spacing_m)
    offsets = sc.formation.altitude_offsets_m
    along = np.array([0.0, *(slots[i][0] for i in fids)])
    right = np.array([0.0, *(slots[i][1] for i in fids)])
    d = np.array([0.0, *(float(offsets.get(i, offsets.get(str(i), 0.0))) for i in fids)])
    return _Formation(along, right, d, float(np.max(np.hypot(along, right))))


def _step_index(t_s: float, dt_s: float) -> int:
    """The first grid index k with k dt_s >= t_s."""
    return max(0, math.ceil(t_s / dt_s - _EPS_S))


def _nominal(sc: Scenario, model: _Model, n_steps: int) -> tuple[_Path, list[tuple[int, _Command]]]:
    """The leader's nominal path on samples 0..n_steps (rule 2), and the commands in force
    as (first sample, command), the initial one first, in time order."""
    lead = sc.uav(sc.leader_id)
    lc = sc.leader_command
    cmd = _Command(model.clip_h(lc.altitude_m if lc.altitude_m is not None else lead.h_m),
                   (lc.heading_deg if lc.heading_deg is not None else lead.heading_deg) % 360.0,
                   model.clip_v(lc.airspeed_mps if lc.airspeed_mps is not None else lead.airspeed_mps),
                   tuple(lc.waypoints))
    events: list[tuple[int, msgs.LeaderCommand | None]] = [
        (k, c.message) for c in sc.commands  # sorted by at_s on load
        if c.kind == "leader" and isinstance(c.message, msgs.LeaderCommand)
        and (k := _step_index(c.at_s, model.dt_s)) <= n_steps]
    start: tuple[float, ...] = (lead.x_m, lead.y_m, lead.h_m, lead.heading_deg, lead.airspeed_mps, 0.0)
    legs: list[tuple[np.ndarray, ...]] = []
    in_force = [(0, cmd)]
    k0 = 0
    for k, m in [*events, (n_steps, None)]:
        if k > k0:  # fly the command in force from sample k0 to k
            if cmd.waypoints:
                leg, cmd = model.fly_waypoints(start, k - k0, cmd)
            else:
                leg = model.fly(start, k - k0, psi_t=np.array([cmd.heading_deg]),
                                v_t=np.array([cmd.airspeed_mps]), h_t=np.array([cmd.altitude_m]))
            legs.append(tuple(a if not legs else a[:, 1:] for a in leg.arrays()))
            start = leg.state(0, k - k0)
            k0 = k
        if m is not None:  # LeaderCommand.applied_to: unset targets keep their value
            cmd = _Command(
                cmd.altitude_m if m.altitude_m is None else model.clip_h(m.altitude_m),
                cmd.heading_deg if m.heading_deg is None else m.heading_deg % 360.0,
                cmd.airspeed_mps if m.airspeed_mps is None else model.clip_v(m.airspeed_mps),
                cmd.waypoints if m.waypoint is None else (tuple(m.waypoint),))
            in_force.append((k, cmd))
    return _Path(*(np.concatenate(parts, axis=1) for parts in zip(*legs, strict=True))), in_force


def _in_force(in_force: list[tuple[int, _Command]], r: int) -> _Command:
    """The command the escapes start from at sample r: the initial one, then every
    scripted one of an earlier sample (later ones are replaced by the escape)."""
    cmd = in_force[0][1]
    for k, c in in_force[1:]:
        if k < r:
            cmd = c
    return cmd


def _escape_paths(nom: _Path, model: _Model, r: int, n: int, cmd: _Command) -> _Path:
    """Every escape of ESCAPES from nominal sample r, n steps on: shape (len(ESCAPES), n + 1)
    (rule 6)."""
    start = nom.state(0, r)
    psi_r = start[3]
    speed = {"hold": cmd.airspeed_mps, "max": model.v_max_mps, "min": model.v_min_mps}
    return model.fly(start, n, psi_t=np.array([psi_r + e.dpsi_deg for e in ESCAPES]),
                     v_t=np.array([speed[e.speed] for e in ESCAPES]),
                     h_t=np.full(len(ESCAPES), cmd.altitude_m),
                     climb=np.array([float(e.climb) for e in ESCAPES]))


@dataclass(frozen=True, slots=True)
class _Obstacles:
    """Obstacles on a run of grid samples: centres (O, K) in m, radius, base and top (O,)
    in m, existence (O, K)."""

    oid: tuple[str, ...]
    cx_m: np.ndarray
    cy_m: np.ndarray
    radius_m: np.ndarray
    base_m: np.ndarray
    top_m: np.ndarray
    exists: np.ndarray

    def since(self, k0: int) -> _Obstacles:
        """The same obstacles on samples k0.. ."""
        return _Obstacles(self.oid, self.cx_m[:, k0:], self.cy_m[:, k0:], self.radius_m,
                          self.base_m, self.top_m, self.exists[:, k0:])


def _obstacles(sc: Scenario, t_s: np.ndarray) -> _Obstacles:
    """Every obstacle on the grid t_s (K,) (rule 3: constant velocity from its t = 0 centre)."""
    obs = sc.obstacles
    a = np.array([(o.x_m, o.y_m, o.vx_mps, o.vy_mps, o.radius_m, o.base_m, o.height_m, o.appear_s)
                  for o in obs], dtype=float).reshape(len(obs), 8).T[:, :, None]
    x, y, vx, vy, radius, base, height, appear = a
    return _Obstacles(tuple(o.oid for o in obs), x + vx * t_s, y + vy * t_s, radius[:, 0],
                      base[:, 0], (base + height)[:, 0], t_s >= appear - _EPS_S)


@dataclass(frozen=True, slots=True)
class _Bounds:
    """Bounds on the min clearance over the UAVs of each path, obstacle and sample.

    d2_m2 (M, O, K): the leader's squared horizontal distance to the obstacle's centre
    (m^2), +inf where no UAV's height overlaps the obstacle or it does not exist. By the
    triangle inequality the min clearance over the UAVs at a sample lies within
    sqrt(d2) - radius -+ R, R the formation radius (m)."""

    d2_m2: np.ndarray
    obstacle_radius_m: np.ndarray  # (O,)
    formation_radius_m: float

    def _closest_m(self, k1: int | None) -> np.ndarray:
        """The leader's least distance (M, O) to each centre, samples 0..k1-1."""
        return np.sqrt(self.d2_m2[:, :, :k1].min(axis=2, initial=math.inf))

    def lower_min(self, k1: int | None = None) -> np.ndarray:
        """Lower bound (M,) of each path's min clearance over obstacles and samples 0..k1-1."""
        d = self._closest_m(k1) - self.obstacle_radius_m - self.formation_radius_m
        return d.min(axis=1, initial=math.inf)

    def upper_min(self, k1: int | None = None) -> np.ndarray:
        """Upper bound (M,) of each path's min clearance over obstacles and samples 0..k1-1."""
        d = self._closest_m(k1) - self.obstacle_radius_m + self.formation_radius_m
        return d.min(axis=1, initial=math.inf)


def _bounds(p: _Path, fm: _Formation, ob: _Obstacles) -> _Bounds:
    dx = p.x_m[:, None, :] - ob.cx_m
    dy = p.y_m[:, None, :] - ob.cy_m
    d2 = dx * dx
    d2 += dy * dy
    inside = np.zeros(d2.shape, dtype=bool)  # some UAV inside the obstacle's height band
    for d in np.unique(fm.d_m):
        h = p.h_m[:, None, :] + d
        inside |= (h >= ob.base_m[:, None]) & (h <= ob.top_m[:, None])
    outside = ~(inside & ob.exists)
    np.copyto(d2, math.inf, where=outside)
    return _Bounds(d2, ob.radius_m, fm.radius_m)


def _clearance_at(p: _Path, fm: _Formation, ob: _Obstacles, m: np.ndarray, o: np.ndarray,
                  k: np.ndarray) -> np.ndarray:
    """Min clearance (n,) over the UAVs of path m to obstacle o at sample k (index arrays
    (n,)), rule 3: the obstacle's centre in the leader's frame (along, right) against the
    slots (the formation is rigid)."""
    dx, dy = ob.cx_m[o, k] - p.x_m[m, k], ob.cy_m[o, k] - p.y_m[m, k]
    s, c = p.sin_psi[m, k], p.cos_psi[m, k]
    along, right = dx * s + dy * c, dx * c - dy * s
    d2 = (along[:, None] - fm.along_m) ** 2 + (right[:, None] - fm.right_m) ** 2
    h = p.h_m[m, k][:, None] + fm.d_m
    d2 = np.where((h >= ob.base_m[o][:, None]) & (h <= ob.top_m[o][:, None]) & ob.exists[o, k][:, None],
                  d2, math.inf)
    return np.sqrt(d2.min(axis=1)) - ob.radius_m[o]


def _exact(p: _Path, fm: _Formation, ob: _Obstacles, b: _Bounds, rows: np.ndarray, cut_m: np.ndarray,
           *, k1: int | None = None) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """Min clearance over every UAV, obstacle and sample 0..k1-1 of paths `rows`: exact
    where it is <= cut_m (per row), else some value > cut_m (only the samples whose lower
    bound is <= cut_m are evaluated UAV by UAV). Also the evaluated (row, obstacle, sample,
    clearance)."""
    # lower bound <= cut  <=>  sqrt(d2) <= cut + radius + R
    reach = np.maximum(cut_m[:, None] + b.obstacle_radius_m + b.formation_radius_m, 0.0)
    thr = np.minimum(reach * reach, 1e300)[:, :, None]  # finite: +inf distances never pass
    ri, oi, ki = np.nonzero(b.d2_m2[rows, :, :k1] <= thr)
    c = _clearance_at(p, fm, ob, rows[ri], oi, ki)
    out = np.full(len(rows), math.inf)
    np.minimum.at(out, ri, c)
    return out, (ri, oi, ki, c)


def _detection_index(p: _Path, fm: _Formation, ob: _Obstacles, o: int, *, range_m: float) -> int | None:
    """First nominal sample at which obstacle o exists and some UAV is within range_m of
    its surface, horizontally (rule 5); None if never."""
    d_lead = np.hypot(p.x_m[0] - ob.cx_m[o], p.y_m[0] - ob.cy_m[o]) - ob.radius_m[o]
    maybe = ob.exists[o] & (d_lead - fm.radius_m <= range_m)
    if not maybe.any():
        return None
    sure = ob.exists[o] & (d_lead + fm.radius_m <= range_m)
    k = np.arange(int(np.argmax(maybe)), int(np.argmax(sure)) + 1 if sure.any() else len(d_lead))
    dx, dy = ob.cx_m[o, k] - p.x_m[0, k], ob.cy_m[o, k] - p.y_m[0, k]
    s, c = p.sin_psi[0, k], p.cos_psi[0, k]
    along, right = dx * s + dy * c, dx * c - dy * s
    d = np.sqrt(((along[:, None] - fm.along_m) ** 2 + (right[:, None] - fm.right_m) ** 2).min(axis=1))
    seen = ob.exists[o, k] & (d - ob.radius_m[o] <= range_m)
    return int(k[np.argmax(seen)]) if seen.any() else None


def _m(v: float) -> str:
    return f"{v:.1f} m" if math.isfinite(v) else "inf"


def _t(k: int, dt_s: float) -> float:
    return round(k * dt_s, 9)


def classify(sc: Scenario, *, reaction_s: float = REACTION_S, margin_m: float | None = None,
             dt_s: float = 0.02, horizon_s: float | None = None) -> Feasibility:
    """Classify an encounter scenario as threatened or not and avoidable or not (module
    docstring, rules 1-7).

    reaction_s: sensing, estimation and decision latency from detection to the escape (s,
    >= 0). margin_m: clearance the UAVs must keep from every obstacle's surface (m,
    default vertical.safe_radius_m). dt_s: sample time (s, > 0). horizon_s: end of the
    judged interval (s, > 0, default sc.duration_s). ValueError on an input out of range.
    """
    margin = sc.vertical.safe_radius_m if margin_m is None else float(margin_m)
    horizon = sc.duration_s if horizon_s is None else float(horizon_s)
    for name, v, ok in (("reaction_s", reaction_s, reaction_s >= 0.0), ("dt_s", dt_s, dt_s > 0.0),
                        ("horizon_s", horizon, horizon > 0.0), ("margin_m", margin, True)):
        if not (math.isfinite(v) and ok):
            raise ValueError(f"classify: {name} out of range: {v}")
    model = _Model(sc, dt_s)
    fm = _formation(sc)
    n_steps = max(1, math.floor(horizon / dt_s + _EPS_S))  # t_k <= horizon
    ob = _obstacles(sc, np.arange(n_steps + 1) * dt_s)
    nom, in_force = _nominal(sc, model, n_steps)
    b_nom = _bounds(nom, fm, ob)
    one = np.zeros(1, dtype=int)

    # Rule 4: the nominal min clearance, exact, and every sample below the margin.
    cut = np.maximum(b_nom.upper_min(), margin)
    nom_c, (_, oi, ki, c) = _exact(nom, fm, ob, b_nom, one, cut)
    nom_min = float(nom_c[0])
    hit = c < margin
    if not hit.any():
        why = (f"the nominal path clears every obstacle by {_m(nom_min)} (margin {margin:g} m)"
               if math.isfinite(nom_min) else "the nominal path never shares an obstacle's heights")
        return Feasibility(False, True, NONE_NEEDED, None, None, None, nom_min, nom_min,
                           f"{why}: no maneuver needed")
    first = np.lexsort((oi[hit], ki[hit]))[0]  # the earliest entry, then the first obstacle
    k_entry, o = int(ki[hit][first]), int(oi[hit][first])
    entry_s = _t(k_entry, dt_s)

    # Rule 5: detection and reaction.
    k_det = _detection_index(nom, fm, ob, o, range_m=sc.safety.sensing_range_m)
    detect_s = _t(k_entry if k_det is None else k_det, dt_s)
    react_s = round(max(0.0, detect_s + reaction_s), 9)
    r = _step_index(react_s, dt_s)
    what = f"'{ob.oid[o]}' detected at {detect_s:.2f} s, nominal entry at {entry_s:.2f} s (min {_m(nom_min)})"

    def threat(maneuver: str | None, best_m: float, reason: str) -> Feasibility:
        return Feasibility(threatened=True, avoidable=maneuver is not None, maneuver=maneuver,
                           detect_s=detect_s, react_s=react_s, first_entry_s=entry_s,
                           nominal_min_clearance_m=nom_min, best_clearance_m=best_m, reason=reason)

    if r > n_steps:
        return threat(None, nom_min, f"{what}; the reaction at {react_s:.2f} s is past the {horizon:g} s horizon")

    # Rule 6: the escapes share the nominal prefix (samples 0..r-1), exact once.
    prefix = math.inf
    if r > 0:
        up = b_nom.upper_min(k1=r)
        prefix = float(_exact(nom, fm, ob, b_nom, one, up, k1=r)[0][0])
    esc = _escape_paths(nom, model, r, n_steps - r, _in_force(in_force, r))
    ob_tail = ob.since(r)
    b_esc = _bounds(esc, fm, ob_tail)
    rows = np.arange(len(ESCAPES))
    lo = np.minimum(prefix, b_esc.lower_min())
    up_tail = b_esc.upper_min()
    hi = np.minimum(prefix, up_tail)
    exact = np.full(len(ESCAPES), math.nan)

    def exact_of(m: int) -> float:
        if math.isnan(exact[m]):
            tail = _exact(esc, fm, ob_tail, b_esc, rows[m:m + 1], up_tail[m:m + 1])[0][0]
            exact[m] = min(prefix, float(tail))
        return float(exact[m])

    # The first escape that clears: sure by its bounds, or exactly where they straddle the margin.
    clears = lo >= margin
    open_ = (~clears) & (hi >= margin)
    if open_.any():
        tail = _exact(esc, fm, ob_tail, b_esc, rows[open_], np.full(int(open_.sum()), margin))[0]
        clears[open_] = np.minimum(prefix, tail) >= margin
    # The best escape: the largest exact min, looked for in order of upper bounds.
    best_i, best = -1, -math.inf
    for m in np.argsort(-hi, kind="stable"):
        if hi[m] <= best:
            break
        if exact_of(int(m)) > best:
            best_i, best = int(m), exact_of(int(m))
    if clears.any():
        e = int(np.argmax(clears))
        return threat(ESCAPES[e].name, best, f"{what}; from {react_s:.2f} s '{ESCAPES[e].name}' "
                                             f"clears by {_m(exact_of(e))} (margin {margin:g} m)")
    late = f" (after the entry at {entry_s:.2f} s)" if entry_s < react_s else ""
    return threat(None, best, f"{what}; no maneuver from {react_s:.2f} s{late} clears by {margin:g} m: "
                              f"best '{ESCAPES[best_i].name}' {_m(best)}")
