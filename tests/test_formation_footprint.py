"""The leader's obstacle field on its formation's footprint (`hz.formation_obstacle_accel`).

Pure: constructed geometry, no I/O. Frame ENU metres, m/s, m/s^2; the leader at the
origin heading north at 56 m/s, a V of ten behind it (slots of `hz.slot_offsets`: the
trailing rank 5 is 43.3 m behind and 25 m aside).
"""

from __future__ import annotations

import math

from onboard.core import horizontal as hz
from onboard.core.types import KinematicState, Obstacle
from zenflock.params import GuidanceParams

G = GuidanceParams()
LEADER = KinematicState(1, 0.0, 0.0, 0.0, 600.0, 0.0, 56.0, 0.0)
V10 = ((0.0, 0.0), *hz.slot_offsets(range(2, 11), shape="v", spacing_m=10.0).values())
INFLATE = 10.0  # max(xi, zeta) + buffer
HALF_WIDTH = 25.0


def crossing_through(point: tuple[float, float], *, r: float = 10.0, t_cpa: float = 4.0) -> Obstacle:
    """An obstacle moving east at 56 m/s whose relative path (relative velocity
    (-56, 56)) runs through the formation point (along, right) t_cpa s from now."""
    along, right = point
    px, py = right, along  # heading north: right = east, along = north
    vrx, vry = -56.0, 56.0  # formation minus obstacle velocity
    # the obstacle's centre now, such that point - centre = -v_r * t_cpa (meets the point at t_cpa)
    return Obstacle("o", px + vrx * t_cpa, py + vry * t_cpa, r, 500.0, 200.0, vx_mps=56.0, vy_mps=0.0)


def test_after_the_leader_passes_the_trailing_rank_still_steers_the_formation() -> None:
    """GIVEN an obstacle crossing at 45 deg relative whose relative path runs through the
    V's trailing UAV (rank 5, 43 m behind, 25 m right) 0.4 s from now, when the leader's own
    closest approach is already behind it WHEN the leader's fields are evaluated THEN the
    single-point field has fallen back to the radial push (mostly along the relative
    velocity: it cannot move the trailing rank off the path), and the footprint field pushes
    at full strength normal to the relative velocity."""
    ob = crossing_through(V10[-1], t_cpa=0.4)
    _, _, t_leader = hz.closest_approach(LEADER, ob, G.obstacle_lookahead_s)
    assert t_leader == 0.0  # the leader's point has passed
    ux, uy = -56.0 / 79.196, 56.0 / 79.196
    ax0, ay0 = hz.improved_obstacle_accel(LEADER, ob, params=G, inflate_m=INFLATE + HALF_WIDTH)
    assert abs(ax0 * ux + ay0 * uy) > 0.5 * math.hypot(ax0, ay0)
    ax, ay = hz.formation_obstacle_accel(LEADER, ob, V10, params=G, inflate_m=INFLATE,
                                         fallback_inflate_m=INFLATE + HALF_WIDTH)
    assert math.hypot(ax, ay) > 100.0  # saturating (the controller clips to 11 m/s^2)
    assert abs(ax * ux + ay * uy) < 1e-6 * math.hypot(ax, ay)  # normal to v_r


def test_the_push_moves_the_footprint_the_shorter_way_out() -> None:
    """GIVEN the relative path through the trailing left UAV WHEN pushed THEN the push moves
    the formation so that the trailing rank leaves the band on its own side (the smaller
    shift): along -n here, n the right normal of the relative velocity."""
    ob = crossing_through(V10[-1])
    ax, ay = hz.formation_obstacle_accel(LEADER, ob, V10, params=G, inflate_m=INFLATE,
                                         fallback_inflate_m=INFLATE + HALF_WIDTH)
    nx, ny = 56.0 / 79.2, 56.0 / 79.2  # right normal of (-56, 56)/|.|: (uy, -ux)
    offsets = []
    for along, right in V10:
        px, py = right - ob.x_m, along - ob.y_m
        offsets.append(px * nx + py * ny)
    s_lo, s_hi = min(offsets), max(offsets)
    keep = ob.radius_m + INFLATE
    expected = 1.0 if keep - s_lo <= s_hi + keep else -1.0
    assert math.copysign(1.0, ax * nx + ay * ny) == expected


def test_head_on_through_the_leader_breaks_the_tie_to_the_right() -> None:
    """GIVEN a symmetric V and an obstacle dead ahead WHEN pushed THEN east (right of the
    relative velocity, the rules of the air), as the single-point field's tie-break."""
    ob = Obstacle("o", 0.0, 400.0, 15.0, 500.0, 200.0, vx_mps=0.0, vy_mps=-56.0)
    ax, ay = hz.formation_obstacle_accel(LEADER, ob, V10, params=G, inflate_m=INFLATE,
                                         fallback_inflate_m=INFLATE + HALF_WIDTH)
    assert ax > 5.0 and abs(ay) < 1e-9


def test_a_clear_footprint_feels_only_a_weak_push_and_a_passed_one_the_radial_field() -> None:
    """GIVEN a static obstacle 120 m east of the path WHEN evaluated THEN no push (the
    footprint clears the band by more than the influence distance); GIVEN one every point
    has passed THEN the result is the classic radial field of the leader's point."""
    far = Obstacle("o", 120.0 + 25.0, 300.0, 15.0, 500.0, 200.0)
    assert hz.formation_obstacle_accel(LEADER, far, V10, params=G, inflate_m=INFLATE,
                                       fallback_inflate_m=INFLATE + HALF_WIDTH) == (0.0, 0.0)
    behind = Obstacle("o", 30.0, -80.0, 15.0, 500.0, 200.0)
    got = hz.formation_obstacle_accel(LEADER, behind, V10, params=G, inflate_m=INFLATE,
                                      fallback_inflate_m=INFLATE + HALF_WIDTH)
    assert got == hz.classic_obstacle_accel(LEADER, behind, params=G, inflate_m=INFLATE + HALF_WIDTH)


def test_two_obstacles_are_passed_on_one_side_not_split_between() -> None:
    """GIVEN a head-on obstacle a little right of the path (alone: escaped to the left, the
    shorter way) and a static one just left of the path nearer by (alone: escaped to the
    right) WHEN the leader evaluates both (`obstacle_accel` with the footprint) THEN one
    side for both: right (the smaller total shift), so both pushes point right of the
    track; the single-obstacle choice is unchanged (`joint_side` None for one)."""
    footprint = ((0.0, 0.0), *hz.slot_offsets([2, 3, 4, 5], shape="v", spacing_m=10.0).values())
    headon = Obstacle("a", 6.0, 700.0, 19.0, 500.0, 200.0, vx_mps=0.0, vy_mps=-55.0)
    static = Obstacle("b", -25.0, 300.0, 27.0, 500.0, 200.0)
    alone = hz.formation_obstacle_accel(LEADER, headon, footprint, params=G, inflate_m=INFLATE,
                                        fallback_inflate_m=INFLATE + 10.0)
    assert alone[0] < 0.0  # left, alone
    passes = [hz.footprint_pass(LEADER, ob, footprint, params=G, inflate_m=INFLATE) for ob in (headon, static)]
    assert hz.joint_side(passes[:1], influence_m=G.obstacle_influence_m) is None
    assert hz.joint_side(passes, influence_m=G.obstacle_influence_m) == 1.0
    for ob in (headon, static):
        ax, _ = hz.formation_obstacle_accel(LEADER, ob, footprint, params=G, inflate_m=INFLATE,
                                            fallback_inflate_m=INFLATE + 10.0, leader_side=1.0)
        assert ax > 0.0, ob.oid
    ax, _ = hz.obstacle_accel(LEADER, [headon, static], method="improved", params=G, inflate_m=INFLATE + 10.0,
                              sensing_range_m=500.0, vertical_margin_m=3.0, footprint=footprint,
                              footprint_inflate_m=INFLATE)
    assert ax > 5.0
