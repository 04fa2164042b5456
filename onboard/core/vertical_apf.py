"""Improved vertical artificial potential field between UAVs (paper Eqs. 9-14).

Frame: altitude h up (ENU), metres; horizontal positions (x east, y north) in metres;
forces are accelerations in m/s^2, positive up. dh = h_i - h_j is signed (positive when
i is above j); l is the horizontal distance between the two UAVs.

Eq. 9 (pair potential, active while the safe-region cylinders overlap):
    U_ij = k_h/2 (1/(|dh|+1) - 1/(Dh+1))^2
with U in m^2/s^2 (Eq. 28 adds it to 1/2 h'^T h') and the bracket in 1/m (the 1 added
to |dh| is 1 m), so k_h is in m^4/s^2 and the force -dU/dh in m/s^2.
Eq. 10-12 (averaged per UAV, summed over all UAVs, leader included):
    U_i = 1/(N_all-1) sum_{j != i} U_ij,   U_c = sum_i U_i = 2/(N_all-1) sum_{i<j} U_ij
Eq. 13-14: f_ca_i = -dU_c/dh_i = -2/(N_all-1) sum_{j != i} dU_ij/dh_i
(three UAVs: the factor 2/(N_all-1) is 1). The force is applied to followers only.
N_all is the swarm's size (every UAV of the scenario, a lost one's airframe included),
not the number of states at hand: a missing neighbour removes its own pair term and
leaves the others unchanged. So a pair's force weakens with the swarm: in a V of ten
the factor is 2/9, 4.5 times less than in the paper's triangle.

The law guarantees neither a vertical gap of Dh nor that a pair never crosses: U_ij is
bounded (k_h/2 (Dh/(Dh+1))^2 at dh = 0, the force at most 2/(N_all-1) k_h Dh/(Dh+1) per
pair), so a pair closing fast enough passes through. A pair settles where the consensus
pull balances its force (the paper's triangle: +-0.402 m around the leader), and with
the leader's input zero V of Eq. 28 (U_c included) never increases (Eq. 31).

Overlap test. The paper writes "|h_r| <= Dh or |l_r| <= 2r"; two cylinders of height Dh
and radius r overlap when BOTH hold, which is the default (params.overlap_test = "and").
The literal "or" stays selectable. Under "or", a pair within 2r horizontally but more
than Dh apart vertically gets U_ij = k_h/2 (1/(|dh|+1) - 1/(Dh+1))^2 with the bracket
negative, a potential that GROWS with the gap: the resulting force pulls the pair
together (attracting). That is what the literal text says; tests show it.

Tie-break. At exactly equal altitudes (dh == 0) the gradient of |dh| is undefined. The
UAV with the larger id counts as above: it is pushed up, the smaller id pushed down, so
the pair force stays antisymmetric and the outcome does not depend on call order.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from zenflock.params import VerticalParams


def _check_finite(**values: float) -> None:
    for name, v in values.items():
        if not math.isfinite(v):
            raise ValueError(f"vertical_apf: {name} must be finite, got {v}")


def overlaps(dh_m: float, l_m: float, params: VerticalParams) -> bool:
    """Activation test of Eq. 9: do the safe regions of two UAVs overlap?

    "and" (default): |dh| <= Dh and l <= 2r (the cylinders intersect).
    "or" (paper's literal text): |dh| <= Dh or l <= 2r.
    dh_m: vertical gap (m, either sign); l_m: horizontal distance (m, >= 0).
    """
    _check_finite(dh_m=dh_m, l_m=l_m)
    if l_m < 0.0:
        raise ValueError(f"vertical_apf: horizontal distance l_m must be >= 0, got {l_m}")
    vertical = abs(dh_m) <= params.safe_height_m
    horizontal = l_m <= 2.0 * params.safe_radius_m
    if params.overlap_test == "or":
        return vertical or horizontal
    return vertical and horizontal


def pair_potential(dh_m: float, l_m: float, params: VerticalParams) -> float:
    """U_ij of Eq. 9 (m^2/s^2): k_h/2 (1/(|dh|+1) - 1/(Dh+1))^2 while overlapping, else 0.

    dh_m = h_i - h_j (m, signed; U is even in it), l_m: horizontal distance (m);
    params.k_h in m^4/s^2.
    """
    if not overlaps(dh_m, l_m, params):
        return 0.0
    g = 1.0 / (abs(dh_m) + 1.0) - 1.0 / (params.safe_height_m + 1.0)
    return 0.5 * params.k_h * g * g


def pair_force_unchecked(dh_m: float, tie_sign: float, k_h: float, inv_dh1: float) -> float:
    """-dU_ij/dh_i for a pair KNOWN to overlap, gap dh_m = h_i - h_j (no checks; hot path).

    inv_dh1 = 1/(Dh+1) (1/m); tie_sign: +1 if i has the larger id, else -1; k_h in
    m^4/s^2; returns m/s^2.

    With s = |dh|, g = 1/(s+1) - 1/(Dh+1):  -dU/dh_i = k_h g / (s+1)^2 * sign(dh),
    sign(0) := tie_sign.
    """
    s1 = abs(dh_m) + 1.0
    mag = k_h * (1.0 / s1 - inv_dh1) / (s1 * s1)
    if dh_m > 0.0:
        return mag
    if dh_m < 0.0:
        return -mag
    return tie_sign * mag


def pair_force(h_i: float, h_j: float, l_m: float, params: VerticalParams, *, i_id: int, j_id: int) -> float:
    """Pair force on i, -dU_ij/dh_i (m/s^2), from Eq. 9.

    = k_h (1/(|dh|+1) - 1/(Dh+1)) / (|dh|+1)^2 * sign(dh), dh = h_i - h_j, while the
    regions overlap, else 0. Inside |dh| < Dh it pushes i away from j; at dh == 0 the
    larger id goes up (module docstring). Antisymmetric: pair_force(i, j) = -pair_force(j, i).
    """
    if i_id == j_id:
        raise ValueError(f"vertical_apf: a UAV exerts no force on itself (id {i_id})")
    _check_finite(h_i=h_i, h_j=h_j)
    dh = h_i - h_j
    if not overlaps(dh, l_m, params):
        return 0.0
    tie = 1.0 if i_id > j_id else -1.0
    return pair_force_unchecked(dh, tie, params.k_h, 1.0 / (params.safe_height_m + 1.0))


def apf_force_on(
    uav_id: int,
    h_m: float,
    xy_m: tuple[float, float],
    others: Sequence[tuple[int, float, tuple[float, float]]],
    n_all: int,
    params: VerticalParams,
) -> float:
    """Collision-avoidance acceleration f_ca_i = -dU_c/dh_i of Eq. 13 (m/s^2, up positive).

    f_ca_i = 2/(N_all-1) sum_{j != i} (-dU_ij/dh_i), since U_ij enters U_c through both
    U_i and U_j (Eqs. 10-12). others: (id, h_m, (x_m, y_m)) of the other UAVs whose state
    is known, leader included, summed in the order given; n_all: the number of UAVs in
    the swarm (the 1/(N_all-1) of Eq. 10 normalises by the swarm, not by the states at
    hand: a UAV missing from `others` drops its own pair term only). This is the one
    implementation of Eq. 13: the onboard controller and the paper runner
    (`sim_bridge.paper_vertical`) both call it.
    """
    if n_all < 2:
        raise ValueError(f"vertical_apf: n_all must be >= 2, got {n_all}")
    x_i, y_i = xy_m
    isfinite = math.isfinite
    if not isfinite(h_m + x_i + y_i):  # a sum is non-finite if any term is (or overflows)
        _check_finite(h_m=h_m, x_m=x_i, y_m=y_i)
    two_r, dh_safe, k_h = 2.0 * params.safe_radius_m, params.safe_height_m, params.k_h
    inv_dh1 = 1.0 / (dh_safe + 1.0)
    literal_or = params.overlap_test == "or"
    hypot = math.hypot
    total = 0.0
    for j_id, h_j, (x_j, y_j) in others:
        if j_id == uav_id:
            raise ValueError(f"vertical_apf: 'others' contains the UAV itself (id {uav_id})")
        if not isfinite(h_j + x_j + y_j):
            _check_finite(h_j=h_j, x_j=x_j, y_j=y_j)
        dh = h_m - h_j
        vert = -dh_safe <= dh <= dh_safe
        if literal_or:
            if not (vert or hypot(x_i - x_j, y_i - y_j) <= two_r):
                continue
        elif not (vert and hypot(x_i - x_j, y_i - y_j) <= two_r):
            continue
        total += pair_force_unchecked(dh, 1.0 if uav_id > j_id else -1.0, k_h, inv_dh1)
    # Eq. 13 with Eqs. 10-12: U_ij counted in U_i and U_j, each over N_all - 1
    return 2.0 / (n_all - 1) * total


def total_potential(
    ids: Sequence[int],
    h: Sequence[float],
    xy: Sequence[tuple[float, float]],
    params: VerticalParams,
) -> float:
    """U_c of Eqs. 10-12 over all UAVs (leader included): 2/(N-1) sum_{i<j} U_ij.

    ids, h (m), xy (m) are aligned sequences. One UAV alone has U_c = 0.
    """
    n = len(ids)
    if len(h) != n or len(xy) != n:
        raise ValueError(f"vertical_apf: ids ({n}), h ({len(h)}) and xy ({len(xy)}) must be aligned")
    if n < 2:
        return 0.0
    acc = 0.0
    for a in range(n):
        for b in range(a + 1, n):
            l_ab = math.hypot(xy[a][0] - xy[b][0], xy[a][1] - xy[b][1])
            acc += pair_potential(h[a] - h[b], l_ab, params)
    return 2.0 / (n - 1) * acc
