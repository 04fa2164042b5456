"""Seeded encounters: one scenario per (campaign seed, index), the same on every executor.

Frame: local ENU (x east, y north, h up), metres, m/s, seconds; headings in degrees
clockwise from north. The formation's leader starts at (0, 0) heading north at the
nominal airspeed (56 m/s, the paper's), its followers in their slots
(`onboard.core.horizontal.slot_offsets`: a triangle for 3 UAVs, a V of 30-degree arms
for 4 to 10, spacing 10 m), linked like the shipped v10 scenario (the leader to every
follower, each follower to the next one down its arm: a spanning tree rooted at the
leader, Assumption 1).

Encounter i of campaign seed S draws everything from its own generator,
``numpy.random.default_rng([S, i, STREAM])``, so it does not depend on how many
encounters the campaign has, on their order, or on the executor that flies them. Each
encounter:

* a leader altitude change just before (the initial command differs from the start
  altitude by up to +-15 m, flown from t = 0 at the climb-rate limit);
* a constant wind of up to `Options.wind_max_mps` from any direction, gusts of
  `Options.gust_sigma_mps`, the sensor noise of the scenario defaults
  (`zenflock.params.SensorParams`);
* one obstacle (three for "multi"), a cylinder of radius 8-30 m whose height band spans
  the formation's altitudes, timed to meet one member of the formation (drawn: the
  leader or any follower) at t_meet (8-11 s), its centre within 0.6 radii of that
  member's nominal position (so the encounter is real: without avoidance the member
  enters the cylinder, unless the wind or the altitude change takes it out);
* 30 % of obstacles (POPUP_SHARE) pop up: they exist (are sensed) only from 1-6 s before
  the meeting (`appear_s`), which is what makes some encounters unavoidable
  (`zenflock.campaign.feasibility`);
* the family fixes the obstacle's motion or the leader's manoeuvre:

  ===============  ===========================================================
  headon           moving towards the formation (heading 180 +- 10 deg), 40-70 m/s
  crossing_left    from the left (moving east, 90 +- 30 deg), 30-60 m/s
  crossing_right   from the right (moving west, 270 +- 30 deg), 30-60 m/s
  overtaking       slower ahead on the same course (15-35 m/s), or faster from
                   behind (75-95 m/s), even odds
  static           not moving
  multi            three obstacles of the families above, met 0-4 s apart
  turn             static or crossing, the leader commanded to turn 30-90 deg
                   2-5 s before the meeting (the obstacle meets the turning path)
  climb            static or head-on, the leader commanded to climb or descend
                   10-30 m 2-5 s before the meeting
  ===============  ===========================================================

The nominal path the obstacle is aimed at (`nominal_leader`) is the leader's kinematic
model without avoidance: course over ground held (turned at the turn-rate limit), the
ground speed of the nominal airspeed in the wind (`ground_speed`); followers rigid in
their slots.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from onboard.core import horizontal as hz
from zenflock.errors import ConfigError

FAMILIES = ("headon", "crossing_left", "crossing_right", "overtaking", "static", "multi", "turn", "climb")
SIZES = (3, 4, 5, 6, 7, 8, 9, 10)
STREAM = 0xE7C0
ALT_M = 600.0
AIRSPEED_MPS = 56.0
SPACING_M = 10.0
YAW_RATE_DPS = 12.0  # the airframe's turn-rate limit (AirframeParams default)
CLIMB_RATE_MPS = 5.0  # the leader's commanded climb-rate limit (GuidanceParams default)
RECOVERY_WINDOW_S = 12.0  # flown after the last meeting, for the formation to re-form
POPUP_SHARE = 0.3  # of obstacles sensed only 1-6 s before the meeting (appear_s)


@dataclass(frozen=True)
class Options:
    """What a campaign draws from (every field part of the campaign's identity)."""

    families: tuple[str, ...] = FAMILIES
    sizes: tuple[int, ...] = SIZES
    wind_max_mps: float = 6.0
    gust_sigma_mps: float = 0.5

    def __post_init__(self) -> None:
        bad = [f for f in self.families if f not in FAMILIES]
        if bad or not self.families:
            raise ConfigError("--families", f"unknown {', '.join(bad) or '(none given)'} (known: {', '.join(FAMILIES)})")
        wrong = [n for n in self.sizes if not 3 <= n <= 10]
        if wrong or not self.sizes:
            raise ConfigError("--sizes", f"formations of 3 to 10 UAVs, got {wrong or '(none)'}")
        if not 0.0 <= self.wind_max_mps <= 20.0:
            raise ConfigError("--wind-max", f"0 to 20 m/s, got {self.wind_max_mps:g}")
        if not 0.0 <= self.gust_sigma_mps <= 5.0:
            raise ConfigError("--gust-sigma", f"0 to 5 m/s, got {self.gust_sigma_mps:g}")

    def as_dict(self) -> dict[str, Any]:
        return {"families": list(self.families), "sizes": list(self.sizes), "wind_max_mps": self.wind_max_mps,
                "gust_sigma_mps": self.gust_sigma_mps}


@dataclass(frozen=True)
class Encounter:
    """One generated encounter: its scenario (a TOML-shaped dict) and what it was drawn as."""

    index: int
    family: str
    n_uavs: int
    t_meet_s: float  # the last obstacle's meeting time
    duration_s: float  # the run with avoidance
    off_duration_s: float  # the run without avoidance: until every obstacle has passed
    scenario: dict[str, Any]


def formation(n: int) -> tuple[list[dict[str, Any]], list[list[int]], str]:
    """The [[uav]] tables, edges and shape name of a formation of n UAVs at (0, 0) heading north."""
    followers = list(range(2, n + 1))
    slots = hz.slot_offsets(followers, shape="v", spacing_m=SPACING_M)
    uavs = [{"id": 1, "role": "leader", "x_m": 0.0, "y_m": 0.0, "h_m": ALT_M, "heading_deg": 0.0,
             "airspeed_mps": AIRSPEED_MPS}]
    for uid in followers:
        along, right = slots[uid]
        uavs.append({"id": uid, "role": "follower", "x_m": round(right, 6), "y_m": round(along, 6), "h_m": ALT_M,
                     "heading_deg": 0.0, "airspeed_mps": AIRSPEED_MPS})
    # the leader to everyone, each follower to the next one down its arm (slot k and k + 2)
    edges = [[1, u] for u in followers] + [[a, b] for a, b in zip(followers, followers[2:], strict=False)]
    return uavs, edges, ("triangle" if n == 3 else "v")


def ground_speed(course_deg: float, wind: tuple[float, float]) -> float:
    """Ground speed (m/s) of a UAV holding `course_deg` over ground at the nominal airspeed
    in the wind (east, north) m/s: it crabs into the crosswind, sqrt(V^2 - w_cross^2) +
    w_along (the leader's guidance holds course over ground, `hz.leader_accel`)."""
    f, r = hz.forward_right(course_deg)
    w_along = wind[0] * f[0] + wind[1] * f[1]
    w_cross = wind[0] * r[0] + wind[1] * r[1]
    return math.sqrt(max(AIRSPEED_MPS**2 - w_cross**2, 0.0)) + w_along


def nominal_leader(t_s: float, *, wind: tuple[float, float], turn: tuple[float, float] | None = None,
                   dt_s: float = 0.02) -> tuple[float, float, float]:
    """Leader's nominal (x_m, y_m, course_deg) at t_s without avoidance: course 000 over
    ground at the nominal airspeed in the wind (`ground_speed`), and `turn` = (at_s, new
    course deg) flown at the turn-rate limit the shortest way round (integrated in dt_s steps)."""
    x = y = psi = 0.0
    n = round(t_s / dt_s)
    for k in range(n):
        t = k * dt_s
        if turn is not None and t >= turn[0]:
            err = ((turn[1] - psi + 180.0) % 360.0) - 180.0
            psi += max(-YAW_RATE_DPS * dt_s, min(YAW_RATE_DPS * dt_s, err))
        g = ground_speed(psi, wind)
        p = math.radians(psi)
        x += g * math.sin(p) * dt_s
        y += g * math.cos(p) * dt_s
    return (x, y, psi % 360.0)


def _member_position(slot: tuple[float, float], leader: tuple[float, float, float]) -> tuple[float, float]:
    f, r = hz.forward_right(leader[2])
    along, right = slot
    return (leader[0] + along * f[0] + right * r[0], leader[1] + along * f[1] + right * r[1])


def _obstacle(rng: np.random.Generator, kind: str, oid: str, *, t_meet: float, target: tuple[float, float],
              formation_vel: tuple[float, float], alt_lo: float, alt_hi: float) -> tuple[dict[str, Any], float]:
    """An [[obstacle]] of `kind` whose centre is within 0.6 radii of `target` at t_meet,
    and the relative speed (m/s) at which it passes the formation."""
    radius = float(rng.uniform(8.0, 30.0))
    if kind == "headon":
        heading, speed = 180.0 + rng.uniform(-10.0, 10.0), rng.uniform(40.0, 70.0)
    elif kind == "crossing_left":
        heading, speed = 90.0 + rng.uniform(-30.0, 30.0), rng.uniform(30.0, 60.0)
    elif kind == "crossing_right":
        heading, speed = 270.0 + rng.uniform(-30.0, 30.0), rng.uniform(30.0, 60.0)
    elif kind == "overtaking":
        slow = rng.random() < 0.5
        heading = rng.uniform(-10.0, 10.0)
        speed = rng.uniform(15.0, 35.0) if slow else rng.uniform(75.0, 95.0)
    elif kind == "static":
        heading, speed = 0.0, 0.0
    else:
        raise ValueError(f"no obstacle kind {kind!r}")
    psi = math.radians(heading)
    vx, vy = speed * math.sin(psi), speed * math.cos(psi)
    rvx, rvy = formation_vel[0] - vx, formation_vel[1] - vy
    vr = math.hypot(rvx, rvy)
    nx, ny = (-rvy / vr, rvx / vr) if vr > 1e-6 else (1.0, 0.0)
    miss = float(rng.uniform(-0.6, 0.6)) * radius  # across the relative path
    cx, cy = target[0] + miss * nx, target[1] + miss * ny
    base = alt_lo - float(rng.uniform(20.0, 50.0))
    top = alt_hi + float(rng.uniform(20.0, 50.0))
    ob = {"oid": oid, "x_m": round(cx - vx * t_meet, 3), "y_m": round(cy - vy * t_meet, 3),
          "vx_mps": round(vx, 3), "vy_mps": round(vy, 3), "radius_m": round(radius, 2),
          "base_m": round(base, 1), "height_m": round(top - base, 1)}
    if rng.random() < POPUP_SHARE:  # sensed late: appears 1-6 s before the meeting
        ob["appear_s"] = round(max(0.0, t_meet - float(rng.uniform(1.0, 6.0))), 2)
    return ob, vr


def generate(seed: int, index: int, options: Options = Options()) -> Encounter:
    """Encounter `index` of the campaign of `seed` (see the module docstring)."""
    rng = np.random.default_rng([int(seed), int(index), STREAM])
    family = options.families[index % len(options.families)]
    n = int(options.sizes[int(rng.integers(len(options.sizes)))])
    uavs, edges, shape = formation(n)
    followers = list(range(2, n + 1))
    slots = {1: (0.0, 0.0), **hz.slot_offsets(followers, shape="v", spacing_m=SPACING_M)}
    depth = max(-a for a, _ in slots.values())
    w_speed = float(rng.uniform(0.0, options.wind_max_mps))
    w_dir = math.radians(float(rng.uniform(0.0, 360.0)))
    wind = (round(w_speed * math.sin(w_dir), 3), round(w_speed * math.cos(w_dir), 3))
    alt0 = ALT_M + round(float(rng.uniform(-15.0, 15.0)), 1)  # the altitude change before the encounter
    t_meet = float(rng.uniform(8.0, 11.0))
    commands: list[dict[str, Any]] = []
    turn = None
    alt_lo, alt_hi = min(ALT_M, alt0) - 5.0, max(ALT_M, alt0) + 5.0
    kinds: list[tuple[str, float]] = []  # (obstacle kind, meeting time)
    if family == "multi":
        pool = ("headon", "crossing_left", "crossing_right", "static", "overtaking")
        times = sorted(t_meet + float(rng.uniform(0.0, 4.0)) for _ in range(3))
        kinds = [(pool[int(rng.integers(len(pool)))], t) for t in times]
    elif family == "turn":
        at = round(t_meet - float(rng.uniform(2.0, 5.0)), 2)
        psi1 = float(rng.choice([-1.0, 1.0])) * float(rng.uniform(30.0, 90.0))
        turn = (at, psi1 % 360.0)
        commands.append({"at_s": at, "kind": "leader", "heading_deg": round(psi1 % 360.0, 3)})
        kinds = [("static" if rng.random() < 0.5 else "crossing_left" if psi1 > 0 else "crossing_right", t_meet)]
    elif family == "climb":
        at = round(t_meet - float(rng.uniform(2.0, 5.0)), 2)
        dh = float(rng.choice([-1.0, 1.0])) * float(rng.uniform(10.0, 30.0))
        commands.append({"at_s": at, "kind": "leader", "altitude_m": round(alt0 + dh, 1)})
        alt_lo, alt_hi = min(alt_lo, alt0 + dh - 5.0), max(alt_hi, alt0 + dh + 5.0)
        kinds = [("static" if rng.random() < 0.5 else "headon", t_meet)]
    else:
        kinds = [(family, t_meet)]
    obstacles = []
    passes = []
    for j, (kind, tm) in enumerate(kinds):
        target_id = int(rng.integers(1, n + 1))
        leader = nominal_leader(tm, wind=wind, turn=turn)
        target = _member_position(slots[target_id], leader)
        psi = math.radians(leader[2])
        g = ground_speed(leader[2], wind)
        fvel = (g * math.sin(psi), g * math.cos(psi))
        ob, vr = _obstacle(rng, kind, f"o{j + 1}", t_meet=tm, target=target, formation_vel=fvel,
                           alt_lo=alt_lo, alt_hi=alt_hi)
        obstacles.append(ob)
        passes.append(tm + (depth + 2.0 * ob["radius_m"] + 30.0) / max(vr, 5.0))
    t_last = max(t for _, t in kinds)
    duration = round(t_last + RECOVERY_WINDOW_S, 2)
    off_duration = round(min(duration, max(passes) + 1.0), 2)
    scenario = {
        "name": f"encounter_{index:05d}",
        "description": (f"campaign seed {seed} encounter {index}: {family}, {n} UAVs ({shape}), "
                        f"{len(obstacles)} obstacle(s), met at {t_last:.1f} s"),
        "seed": int(np.random.default_rng([int(seed), int(index), STREAM + 1]).integers(1, 2**31)),
        "duration_s": duration,
        "clock": "lockstep",
        "edges": edges,
        "formation": {"shape": shape, "spacing_m": SPACING_M},
        "wind": {"east_mps": wind[0], "north_mps": wind[1], "gust_sigma_mps": options.gust_sigma_mps},
        "leader_command": {"altitude_m": alt0, "heading_deg": 0.0, "airspeed_mps": AIRSPEED_MPS},
        "uav": uavs,
        "obstacle": obstacles,
        "expect": {"no_contact": True, "min_obstacle_clearance_m": 0.0},
    }
    if commands:
        scenario["command"] = commands
    return Encounter(index=index, family=family, n_uavs=n, t_meet_s=round(t_last, 3), duration_s=duration,
                     off_duration_s=off_duration, scenario=scenario)
