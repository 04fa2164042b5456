"""Horizontal guidance: formation slots, leader course keeping, and the APF avoidance fields.

Frame: local ENU (x east, y north), metres, m/s, m/s^2; heading degrees clockwise from
north. Every function returns an acceleration command (ax east, ay north) in m/s^2.

The paper (Sec. IV-C, V-A, VII) prescribes artificial potential fields alone in the
horizontal plane: attractive to the formation slot, repulsive from obstacles and from
neighbours inside the safety margin; it gives no field equations or numbers for it, so the
fields below are zenflock's (README, "What the paper leaves open"):

* slot attraction: a PD pull toward the slot, i.e. the gradient of the quadratic
  potential U_s = kp/2 |p - p_slot|^2 plus damping on the slot velocity error;
* classic APF (Khatib 1986), the baseline of Fig. 10: U = eta/2 (1/rho - 1/rho0)^2 on the
  current distance rho to the obstacle's surface, force along the radial direction;
* improved APF, zenflock's reading of the paper's "potential field with a spatial rotation
  vector": the same Khatib magnitude, but evaluated on the predicted distance at closest
  approach (moving obstacles) and applied perpendicular to the relative velocity (the
  rotation), so a fixed-wing that cannot stop is steered around instead of braked into the
  obstacle. Head-on with no lateral offset, the tie is broken deterministically: pass with
  the obstacle on the left (turn right, as the rules of the air ask);
* followers that have a leader keep their slots, so the formation moves around an
  obstacle as the rigid body of Sec. V-A: the leader's improved field acts on the whole
  formation's footprint, every slot point's closest approach (`formation_obstacle_accel`,
  issue 13: a leader-only field inflated by the half-width missed the trailing ranks of a
  deep V against a crossing obstacle); a follower only feels a radial last-resort field within
  `follower_obstacle_influence_m` of the obstacle's surface, so the formation never
  splits to pass on both sides;
* neighbour repulsion: Khatib form on horizontal distance inside the safety margin, only
  while the two safe-region cylinders overlap vertically.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

from onboard.core.hazards import Hazard
from onboard.core.types import KinematicState, LeaderCommand, Obstacle
from zenflock.frames import wrap_deg_180 as wrap_deg
from zenflock.params import GuidanceParams

Avoidance = Literal["composite", "improved", "classic", "off"]
_EPS = 1e-9


def forward_right(heading_deg: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """Unit vectors (ENU) of the forward and right axes of a frame with the given heading."""
    psi = math.radians(heading_deg)
    return (math.sin(psi), math.cos(psi)), (math.cos(psi), -math.sin(psi))


def slot_offsets(
    follower_ids: Iterable[int], *, shape: str, spacing_m: float
) -> dict[int, tuple[float, float]]:
    """Slot of every follower in the leader's frame: (along_m, right_m), along < 0 = behind.

    Followers are slotted in ascending id order, alternating right then left, rank by
    rank, each rank spacing_m further down its arm of a 60-degree V (half-angle 30 deg):
    along = -k s cos 30, right = +-k s sin 30 for rank k. With two followers this is the
    paper's regular triangle of side s with the leader in front; "triangle" and "v" only
    differ in name. Slotting by sorted live ids means a V re-slots after a loss.
    """
    if shape not in ("triangle", "v"):
        raise ValueError(f"unknown formation shape {shape!r}")
    out: dict[int, tuple[float, float]] = {}
    for n, uid in enumerate(sorted(follower_ids)):
        rank = n // 2 + 1
        side = 1.0 if n % 2 == 0 else -1.0
        out[uid] = (-rank * spacing_m * math.cos(math.radians(30.0)), side * rank * spacing_m * 0.5)
    return out


def slot_position(leader: KinematicState, offset: tuple[float, float]) -> tuple[float, float]:
    """ENU position (m) of a slot (along_m, right_m) of the leader's frame."""
    f, r = forward_right(leader.heading_deg)
    along, right = offset
    return (
        leader.x_m + along * f[0] + right * r[0],
        leader.y_m + along * f[1] + right * r[1],
    )


def slot_accel(
    own: KinematicState,
    leader: KinematicState,
    offset: tuple[float, float],
    *,
    params: GuidanceParams,
    leader_turn_rate_dps: float = 0.0,
    slot_xy: tuple[float, float] | None = None,
) -> tuple[float, float]:
    """Follower slot tracking: a = kp (p_slot - p) + kd (v_slot - v) + omega x v_slot, m/s^2.

    v_slot = v_leader + omega x r_slot (the slot moves faster on the outside of a turn);
    omega is the leader's turn rate (deg/s, clockwise positive); the last term feeds the
    slot's turning acceleration forward so a follower turns with the leader, not after it.
    slot_xy: p_slot (ENU m) when the caller has it, `slot_position(leader, offset)`.
    """
    sx, sy = slot_position(leader, offset) if slot_xy is None else slot_xy
    rx, ry = sx - leader.x_m, sy - leader.y_m
    w = -math.radians(leader_turn_rate_dps)  # ENU: clockwise heading rate is negative yaw about up
    vsx = leader.vx_mps - w * ry
    vsy = leader.vy_mps + w * rx
    # feed-forward: the slot's own acceleration in a steady turn, omega x v_slot
    ax = params.slot_kp * (sx - own.x_m) + params.slot_kd * (vsx - own.vx_mps) - w * vsy
    ay = params.slot_kp * (sy - own.y_m) + params.slot_kd * (vsy - own.vy_mps) + w * vsx
    return ax, ay


def course_to(own: KinematicState, cmd: LeaderCommand) -> float:
    """Course (deg) the leader should fly: the waypoint's bearing if set, else the heading."""
    if cmd.waypoint is not None:
        dx, dy = cmd.waypoint[0] - own.x_m, cmd.waypoint[1] - own.y_m
        if math.hypot(dx, dy) > _EPS:
            return math.degrees(math.atan2(dx, dy)) % 360.0
    return cmd.heading_deg % 360.0


def leader_accel(
    own: KinematicState, cmd: LeaderCommand, *, params: GuidanceParams, airspeed_mps: float | None = None
) -> tuple[float, float]:
    """Leader course and speed keeping, m/s^2 (ENU).

    Lateral: a_n = course_gain * V * wrap(course_cmd - course) (rad), i.e. a commanded turn
    rate proportional to the course error that the autopilot's 12 deg/s limit saturates.
    Along track: a_t = speed_gain (V_cmd - V), V the airspeed (ground speed if unknown).
    """
    speed = own.ground_speed_mps
    v_air = airspeed_mps if airspeed_mps is not None else speed
    f, r = forward_right(own.heading_deg if speed > 1.0 else cmd.heading_deg)
    err_rad = math.radians(wrap_deg(course_to(own, cmd) - own.heading_deg))
    a_n = params.course_gain * max(speed, 1.0) * err_rad
    a_t = params.speed_gain * (cmd.airspeed_mps - v_air)
    return a_t * f[0] + a_n * r[0], a_t * f[1] + a_n * r[1]


def vertical_overlap(h_m: float, obstacle: Obstacle, margin_m: float) -> bool:
    """Whether an altitude lies within the obstacle's height range widened by margin_m."""
    return obstacle.base_m - margin_m <= h_m <= obstacle.top_m + margin_m


def _khatib_magnitude(rho_m: float, rho0_m: float, gain: float, rho_min_m: float = 1.0) -> float:
    """|grad| of U = gain/2 (1/rho - 1/rho0)^2 for rho < rho0, else 0 (Khatib's field)."""
    if rho_m >= rho0_m:
        return 0.0
    rho = max(rho_m, rho_min_m)
    return gain * (1.0 / rho - 1.0 / rho0_m) / (rho * rho)


def classic_obstacle_accel(
    own: KinematicState, obstacle: Obstacle, *, params: GuidanceParams, inflate_m: float = 0.0,
    influence_m: float | None = None,
) -> tuple[float, float]:
    """Classic APF (baseline): repulsion along the radial direction from the obstacle's
    centre, Khatib magnitude on the current distance to the (inflated) surface, acting
    inside influence_m (default params.obstacle_influence_m) of it."""
    dx, dy = own.x_m - obstacle.x_m, own.y_m - obstacle.y_m
    d = math.hypot(dx, dy)
    rho = d - obstacle.radius_m - inflate_m
    rho0 = params.obstacle_influence_m if influence_m is None else influence_m
    mag = _khatib_magnitude(rho, rho0, params.obstacle_gain)
    if mag == 0.0 or d < _EPS:
        return 0.0, 0.0
    return mag * dx / d, mag * dy / d


def closest_approach(own: KinematicState, obstacle: Obstacle, lookahead_s: float) -> tuple[float, float, float]:
    """Predicted relative position (qx, qy) of own w.r.t. the obstacle at the time of closest
    approach t* in [0, lookahead_s] under constant velocities, and t* (s)."""
    px, py = own.x_m - obstacle.x_m, own.y_m - obstacle.y_m
    vx, vy = own.vx_mps - obstacle.vx_mps, own.vy_mps - obstacle.vy_mps
    v2 = vx * vx + vy * vy
    t_star = 0.0 if v2 < _EPS else min(max(-(px * vx + py * vy) / v2, 0.0), lookahead_s)
    return px + vx * t_star, py + vy * t_star, t_star


def improved_obstacle_accel(
    own: KinematicState, obstacle: Obstacle, *, params: GuidanceParams, inflate_m: float = 0.0
) -> tuple[float, float]:
    """Improved APF: Khatib magnitude on the predicted surface distance at closest approach,
    applied perpendicular to the relative velocity (rotation), m/s^2 (ENU).

    With q the predicted relative position at closest approach (`closest_approach`) and
    rho = |q| - r0 - inflate, the push is along the part of q normal to the relative
    velocity. When that part vanishes (dead-on), the push goes to the right of the relative
    velocity: the deterministic tie-break. Once the obstacle is behind (t* = 0 and moving
    apart), only the radial classic term remains.
    """
    qx, qy, t_star = closest_approach(own, obstacle, params.obstacle_lookahead_s)
    vx, vy = own.vx_mps - obstacle.vx_mps, own.vy_mps - obstacle.vy_mps
    vnorm = math.hypot(vx, vy)
    if t_star <= 0.0 or vnorm < _EPS:
        return classic_obstacle_accel(own, obstacle, params=params, inflate_m=inflate_m)
    rho = math.hypot(qx, qy) - obstacle.radius_m - inflate_m
    mag = _khatib_magnitude(rho, params.obstacle_influence_m, params.obstacle_gain)
    if mag == 0.0:
        return 0.0, 0.0
    ux, uy = vx / vnorm, vy / vnorm
    along = qx * ux + qy * uy
    nx, ny = qx - along * ux, qy - along * uy
    n = math.hypot(nx, ny)
    if n < 1e-3:
        nx, ny, n = uy, -ux, 1.0  # tie-break: to the right of the relative velocity
    return mag * nx / n, mag * ny / n


@dataclass(frozen=True, slots=True)
class FootprintPass:
    """How a formation's footprint passes one obstacle (`footprint_pass`), metres.

    (nx, ny): right normal of the relative velocity; right_shift / left_shift: how far the
    footprint must still move along +n / -n to leave the keep-out band (<= 0: it is clear
    by that much); along_m: how far beyond the lookahead's travel the first approaching
    point still is (0 inside it); to_leader_right: +1 when +n points to the leader's right."""

    nx: float
    ny: float
    right_shift: float
    left_shift: float
    along_m: float
    to_leader_right: float

    def shift(self, side: float) -> float:
        """The shift still needed passing on `side` of the relative velocity (+1 right)."""
        return self.right_shift if side > 0.0 else self.left_shift

    def rho(self, side: float) -> float:
        """Khatib's distance for passing on `side`: hypot(a, clearance) while clear, a -
        shift while the footprint still overlaps the band."""
        sh = self.shift(side)
        return math.hypot(self.along_m, max(-sh, 0.0)) - max(sh, 0.0)


def footprint_pass(leader: KinematicState, obstacle: Obstacle, footprint: Iterable[tuple[float, float]], *,
                   params: GuidanceParams, inflate_m: float) -> FootprintPass | None:
    """The footprint's pass of one obstacle (see `formation_obstacle_accel`); None when the
    relative velocity vanishes or every point has passed."""
    vx, vy = leader.vx_mps - obstacle.vx_mps, leader.vy_mps - obstacle.vy_mps
    vn = math.hypot(vx, vy)
    if vn < _EPS:
        return None
    ux, uy = vx / vn, vy / vn
    nx, ny = uy, -ux  # right of the relative velocity
    f, r = forward_right(leader.heading_deg)
    px0, py0 = leader.x_m - obstacle.x_m, leader.y_m - obstacle.y_m
    s_lo, s_hi, t_first = math.inf, -math.inf, math.inf
    for along, right in footprint:
        px = px0 + along * f[0] + right * r[0]
        py = py0 + along * f[1] + right * r[1]
        t_star = -(px * ux + py * uy) / vn
        if t_star <= 0.0:
            continue  # this point has passed the obstacle
        s = px * nx + py * ny
        s_lo, s_hi, t_first = min(s_lo, s), max(s_hi, s), min(t_first, t_star)
    if not math.isfinite(t_first):
        return None
    keep = obstacle.radius_m + inflate_m
    return FootprintPass(nx=nx, ny=ny, right_shift=keep - s_lo, left_shift=s_hi + keep,
                         along_m=max(0.0, t_first - params.obstacle_lookahead_s) * vn,
                         to_leader_right=1.0 if nx * r[0] + ny * r[1] >= 0.0 else -1.0)


def formation_obstacle_accel(
    leader: KinematicState, obstacle: Obstacle, footprint: Iterable[tuple[float, float]], *,
    params: GuidanceParams, inflate_m: float, fallback_inflate_m: float, leader_side: float | None = None,
) -> tuple[float, float]:
    """The leader's improved APF on the whole formation's footprint (m/s^2, ENU): the
    formation treated as the rigid body of Sec. V-A, every slot point (along_m, right_m)
    of `footprint` (the leader's (0, 0) included) moving with the leader's velocity.

    Theorem 1 (Eq. 15) keeps the leader off a static obstacle by more than the nearest
    follower's offset, and Theorem 2 (Eq. 16) covers a moving obstacle on a path parallel
    to the formation's; a leader-only field inflated by the formation's half-width (the
    earlier zenflock field, `improved_obstacle_accel`) covers exactly those cases, but an
    obstacle crossing at an angle meets the trailing ranks of a deep V at offsets the
    half-width does not bound, after the leader's own closest approach has passed. Here,
    with v_r the relative velocity, n its right normal and s_j the offset along n of slot
    point j at its closest approach (constant under constant velocities), the footprint's
    extent [s_lo, s_hi] over the points still approaching (t*_j > 0) must leave the
    keep-out band |s| < r0 + inflate_m (`footprint_pass`). The push is along +n or -n: the
    side needing the smaller shift (right on a tie: the rules of the air), or, given
    leader_side (+1 = the leader's right, -1 its left: `obstacle_accel`'s joint choice for
    several obstacles), that side while the footprint still overlaps the band; Khatib's
    magnitude on rho = hypot(a, max(-shift, 0)) - max(shift, 0), shift = how far the
    footprint must still move (negative: its clearance), a = how far beyond
    `obstacle_lookahead_s` of travel the first approaching point still is (0 inside it).
    This keeps Theorem 1's and 2's premise (the formation's footprint off the obstacle by
    xi / zeta) and extends Theorem 2 to any crossing angle: zenflock's extension.
    Once every point has passed, the radial classic term on the leader remains, inflated
    by fallback_inflate_m (as `improved_obstacle_accel` does)."""
    fp = footprint_pass(leader, obstacle, footprint, params=params, inflate_m=inflate_m)
    return footprint_push(leader, obstacle, fp, params=params, fallback_inflate_m=fallback_inflate_m,
                          leader_side=leader_side)


def footprint_push(leader: KinematicState, obstacle: Obstacle, fp: FootprintPass | None, *,
                   params: GuidanceParams, fallback_inflate_m: float,
                   leader_side: float | None = None) -> tuple[float, float]:
    """`formation_obstacle_accel` from the obstacle's `footprint_pass` (computed once per
    tick by `obstacle_accel` for the joint side and the push alike), m/s^2 ENU."""
    if fp is None:
        return classic_obstacle_accel(leader, obstacle, params=params, inflate_m=fallback_inflate_m)
    side = 1.0 if fp.right_shift <= fp.left_shift else -1.0
    if leader_side is not None and min(fp.right_shift, fp.left_shift) > 0.0:
        side = leader_side * fp.to_leader_right
    mag = _khatib_magnitude(fp.rho(side), params.obstacle_influence_m, params.obstacle_gain)
    return mag * side * fp.nx, mag * side * fp.ny


def joint_side(passes: Iterable[FootprintPass], *, influence_m: float) -> float | None:
    """One side (+1 the leader's right, -1 its left) for passing every obstacle the
    footprint's field acts on (rho < influence_m on its better side): the side of least
    total shift still needed, sum over those obstacles of max(0, shift) (a clear obstacle
    costs nothing on its clear side and its crossing on the other), right on a tie; None
    with fewer than two such obstacles (each takes its own least-shift side). Two
    obstacles close together are so passed on one side, not split between (the first
    campaign's one avoidable failure: a head-on obstacle escaped to the left, into a
    static one that popped up there)."""
    acting = [fp for fp in passes if min(fp.rho(1.0), fp.rho(-1.0)) < influence_m]
    if len(acting) < 2:
        return None
    cost = {side: sum(max(0.0, fp.shift(side * fp.to_leader_right)) for fp in acting) for side in (1.0, -1.0)}
    return 1.0 if cost[1.0] <= cost[-1.0] else -1.0


def obstacle_accel(
    own: KinematicState,
    obstacles: Iterable[Obstacle],
    *,
    method: Avoidance,
    params: GuidanceParams,
    inflate_m: float,
    sensing_range_m: float,
    vertical_margin_m: float,
    influence_m: float | None = None,
    footprint: Sequence[tuple[float, float]] | None = None,
    footprint_inflate_m: float = 0.0,
) -> tuple[float, float]:
    """Sum of the obstacle fields of every sensed obstacle that overlaps in height.

    influence_m, when given, replaces params.obstacle_influence_m (the classic field only:
    a follower's last-resort radial field). footprint (the leader's: its formation's slot
    points, `formation_obstacle_accel`) replaces the improved field's single point, with
    footprint_inflate_m as its keep-out margin and inflate_m once every point has passed."""
    if method == "off":
        return 0.0, 0.0
    sensed = [ob for ob in obstacles
              if math.hypot(own.x_m - ob.x_m, own.y_m - ob.y_m) - ob.radius_m <= sensing_range_m
              and vertical_overlap(own.h_m, ob, vertical_margin_m)]
    passes: list[FootprintPass | None] = []
    side = None
    if footprint is not None and method != "classic":
        passes = [footprint_pass(own, ob, footprint, params=params, inflate_m=footprint_inflate_m) for ob in sensed]
        if len(sensed) > 1:
            side = joint_side([fp for fp in passes if fp is not None], influence_m=params.obstacle_influence_m)
    ax = ay = 0.0
    for i, ob in enumerate(sensed):
        if method == "classic":
            fx, fy = classic_obstacle_accel(own, ob, params=params, inflate_m=inflate_m, influence_m=influence_m)
        elif footprint is not None:
            fx, fy = footprint_push(own, ob, passes[i], params=params, fallback_inflate_m=inflate_m, leader_side=side)
        else:
            fx, fy = improved_obstacle_accel(own, ob, params=params, inflate_m=inflate_m)
        ax += fx
        ay += fy
    return ax, ay


def neighbour_accel(
    own: KinematicState,
    others: Mapping[int, KinematicState],
    *,
    params: GuidanceParams,
    safe_height_m: float,
) -> tuple[float, float]:
    """Horizontal repulsion from every UAV closer than neighbour_margin_m whose safe-region
    cylinder overlaps ours vertically (|dh| <= safe height), Khatib form, m/s^2 (ENU).
    Exactly coincident positions push east (deterministic)."""
    ax = ay = 0.0
    own_id, x_m, y_m, h_m = own.uav_id, own.x_m, own.y_m, own.h_m
    rho0_m, gain = params.neighbour_margin_m, params.neighbour_gain
    hypot = math.hypot
    for uid, o in others.items():
        if uid == own_id or abs(h_m - o.h_m) > safe_height_m:
            continue
        dx, dy = x_m - o.x_m, y_m - o.y_m
        d = hypot(dx, dy)
        if d >= rho0_m:
            continue  # outside the margin: Khatib's magnitude is 0
        mag = _khatib_magnitude(d, rho0_m, gain, 0.5)
        if mag == 0.0:
            continue
        if d < _EPS:
            dx, dy, d = (1.0, 0.0, 1.0) if own_id > uid else (-1.0, 0.0, 1.0)
        ax += mag * dx / d
        ay += mag * dy / d
    return ax, ay


def hazard_accel(
    own: KinematicState,
    hazards: Iterable[Hazard],
    *,
    params: GuidanceParams,
    safe_height_m: float,
) -> tuple[float, float]:
    """Horizontal repulsion from the predicted airframes of silent peers (m/s^2, ENU).

    The neighbour field of `neighbour_accel` (Khatib form inside neighbour_margin_m),
    evaluated on the distance to the edge of the hazard's uncertainty disc, d - u, so the
    field reaches further the older the prediction; it acts while the two safe-region
    cylinders may overlap vertically (|dh| <= safe height + 0.5 m: a lost airframe holds
    its altitude, known from its agent's last state; a formation already passing over it
    must not be pushed sideways into its own members).
    It applies to the leader too: a lost airframe is not a formation member but an
    airborne hazard (Assumption 2 keeps the leader free of its followers, not of hazards;
    zenflock's extension). Coincident positions push east for the larger id."""
    ax = ay = 0.0
    for hzd in hazards:
        o = hzd.state
        if abs(own.h_m - o.h_m) > safe_height_m + 0.5:
            continue
        dx, dy = own.x_m - o.x_m, own.y_m - o.y_m
        d = math.hypot(dx, dy)
        mag = _khatib_magnitude(d - hzd.uncertainty_m, params.neighbour_margin_m, params.neighbour_gain,
                                rho_min_m=0.5)
        if mag == 0.0:
            continue
        if d < _EPS:
            dx, dy, d = (1.0, 0.0, 1.0) if own.uav_id > o.uav_id else (-1.0, 0.0, 1.0)
        ax += mag * dx / d
        ay += mag * dy / d
    return ax, ay


def to_leader_frame(leader: KinematicState, x_m: float, y_m: float) -> tuple[float, float]:
    """(along_m, right_m) of an ENU point in the leader's frame (the inverse of `slot_position`)."""
    f, r = forward_right(leader.heading_deg)
    dx, dy = x_m - leader.x_m, y_m - leader.y_m
    return dx * f[0] + dy * f[1], dx * r[0] + dy * r[1]


def saturate(ax: float, ay: float, limit: float) -> tuple[float, float]:
    """Scale a horizontal acceleration down to at most `limit` m/s^2 in norm."""
    n = math.hypot(ax, ay)
    if n <= limit or n < _EPS:
        return ax, ay
    return ax * limit / n, ay * limit / n


@dataclass(frozen=True, slots=True)
class HorizontalTerms:
    """The parts of a horizontal command, kept for diagnostics (m/s^2, ENU)."""

    track: tuple[float, float]
    obstacle: tuple[float, float]
    neighbour: tuple[float, float]
    total: tuple[float, float]
