"""Who flies which formation slot: the assignment after a loss, a succession or a join.

Frame: the leader's frame, (along_m, right_m), along < 0 = behind the leader; metres.

Slots come in one canonical order (`slot_offset(k)`): rank by rank down the two arms of a
60-degree V, right then left (index 0 = rank 1 right, 1 = rank 1 left, 2 = rank 2 right,
...). With two followers this is the paper's regular triangle with the leader in front.
At the start, followers take the slots in ascending id order (`hz.slot_offsets`).

After a change of the live follower set, of the leader or of the blocked slots, the m
live followers are assigned to slots rank by rank from the front, blocked slots skipped
(`candidate_slots`: full ranks are filled, a last half-filled rank's follower takes the
side that costs least), by the assignment that minimises the sum of the straight-line
distances each follower travels from where it is in the formation to its new slot
(`scipy.optimize.linear_sum_assignment`). A minimum-sum Euclidean assignment has no two
crossing paths: if the straight paths a->s and b->t crossed at a point X, then by the
triangle inequality |a-t| + |b-s| < |a-X| + |X-t| + |b-X| + |X-s| = |a-s| + |b-t|, so
swapping the two targets would be shorter, contradicting optimality. Followers already
in a slot that stays free keep it (zero travel is optimal), so a loss moves no one who
need not move.

"Where it is in the formation" is computed from what every agent knows alike (the
previous assignment's slot offsets, expressed relative to the new leader's previous
slot after a succession), not from anyone's estimate, so every agent that saw the same
events computes the same assignment. Blocked slots (a lost airframe predicted in or near
them, `onboard.core.hazards`) are left out, so the formation opens away from a lost
airframe instead of closing into it; the slot the lost follower flew in is blocked from
the moment of the loss, while its airframe is predicted in it.

`policy = "sorted"` is the behaviour before zenflock tracked lost airframes (slots by
sorted live ids, blocking ignored): kept, not default, to show why it is not.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

Offset = tuple[float, float]

_COS_30 = math.cos(math.radians(30.0))  # the V's half-angle


def slot_offset(index: int, spacing_m: float) -> Offset:
    """(along_m, right_m) of canonical slot `index` (0-based) for arm spacing spacing_m."""
    rank = index // 2 + 1
    side = 1.0 if index % 2 == 0 else -1.0
    return (-rank * spacing_m * _COS_30, side * rank * spacing_m * 0.5)


def candidate_slots(m: int, blocked: Iterable[int] = ()) -> tuple[list[int], list[int]]:
    """The slots m followers may take: (mandatory, optional) slot indices.

    Ranks are filled front to back, skipping blocked slots: every free slot of a rank that
    the m followers fill completely is mandatory; the last, partly filled rank's free
    slots are optional (its followers take the side that costs least travel)."""
    blk = set(blocked)
    mandatory: list[int] = []
    optional: list[int] = []
    need = m
    rank = 0
    while need > 0:
        free = [k for k in (2 * rank, 2 * rank + 1) if k not in blk]
        if len(free) <= need:
            mandatory += free
            need -= len(free)
        else:
            optional = free
            need = 0
        rank += 1
        if rank > m + len(blk) + 1:  # cannot happen with finitely many blocked slots
            raise ValueError("slots: no free slots")
    return mandatory, optional


def _segment_distance(a: Offset, b: Offset, p: Offset) -> float:
    """Distance (m) from point p to the segment a-b."""
    ax, ay = a
    dx, dy = b[0] - ax, b[1] - ay
    n2 = dx * dx + dy * dy
    t = 0.0 if n2 < 1e-12 else max(0.0, min(1.0, ((p[0] - ax) * dx + (p[1] - ay) * dy) / n2))
    return math.hypot(ax + t * dx - p[0], ay + t * dy - p[1])


def assign_min_travel(starts: Mapping[int, Offset], mandatory: Sequence[int], optional: Sequence[int] = (),
                      *, spacing_m: float, clearance_m: float = 0.0) -> dict[int, int]:
    """Followers (id -> start offset in the leader's frame, m) to slot indices: every
    mandatory slot is taken, the rest of the followers take optional ones, and the sum of
    Euclidean travel is the least among such assignments (mandatory columns carry a bonus
    larger than any travel, so filling them always wins). A path that passes within
    clearance_m of another follower's start or of another candidate slot costs a penalty
    larger than any travel per such point, so a follower is not sent past another UAV's
    position when an assignment without that exists (the cost stays linear, so the
    no-crossing property of the Euclidean sum still holds among the assignments of least
    penalty). Deterministic for the same input (followers sorted by id, slots in the
    given order)."""
    ids = sorted(starts)
    slots = list(mandatory) + list(optional)
    if len(ids) < len(mandatory) or len(ids) > len(slots):
        raise ValueError(f"slots: {len(ids)} followers for {len(mandatory)} mandatory / {len(slots)} slots")
    if not ids:
        return {}
    cost = np.empty((len(ids), len(slots)))
    ends = {s: slot_offset(s, spacing_m) for s in slots}
    for r, uid in enumerate(ids):
        ax, ay = starts[uid]
        for c, s in enumerate(slots):
            bx, by = ends[s]
            cost[r, c] = math.hypot(ax - bx, ay - by)
    penalty = 10.0 * (float(cost.max()) + 1.0) * len(ids)
    if clearance_m > 0.0:
        for r, uid in enumerate(ids):
            for c, s in enumerate(slots):
                points = [starts[v] for v in ids if v != uid] + [ends[x] for x in slots if x != s]
                near = sum(1 for pt in points if _segment_distance(starts[uid], ends[s], pt) < clearance_m
                           and math.hypot(pt[0] - ends[s][0], pt[1] - ends[s][1]) > 1e-6
                           and math.hypot(pt[0] - starts[uid][0], pt[1] - starts[uid][1]) > 1e-6)
                cost[r, c] += penalty * near
    bonus = 10.0 * (float(cost.max()) + 1.0) * len(ids)
    cost[:, : len(mandatory)] -= bonus
    rows, cols = linear_sum_assignment(cost)
    return {ids[r]: int(slots[c]) for r, c in zip(rows, cols, strict=True)}


@dataclass(slots=True)
class SlotPlan:
    """The formation's slot assignment as one agent keeps it (see the module docstring).

    `update()` is called every decision with the live followers, the leader and the
    blocked slot indices; it reassigns only when one of them changed and returns
    follower id -> slot index. `reassignments` counts the changes."""

    policy: str = "min_travel"  # "min_travel" | "sorted"
    leader_id: int | None = None
    followers: tuple[int, ...] = ()
    blocked: frozenset[int] = frozenset()
    assignment: dict[int, int] = field(default_factory=dict)
    reassignments: int = 0

    def update(self, *, leader_id: int, followers: Iterable[int], blocked: Iterable[int] = (),
               spacing_m: float, clearance_m: float = 0.0) -> dict[int, int]:
        """clearance_m: see `assign_min_travel` (the agent passes 2r + 1 m). A slot that is
        released (its lost airframe has left it) does not by itself move anyone: the
        formation stays as it is, with the hole, until the next loss, join, succession or
        new block (moving followers back into it would cross the formation for nothing)."""
        fol = tuple(sorted(followers))
        blk = frozenset(blocked) if self.policy == "min_travel" else frozenset()
        if (self.policy == "min_travel" and self.leader_id is not None and (leader_id, fol) == (self.leader_id, self.followers)
                and blk < self.blocked):
            self.blocked = blk  # released only: nobody moves
            return self.assignment
        if self.leader_id is None or self.policy == "sorted":
            if (self.leader_id, self.followers, self.blocked) != (leader_id, fol, blk):
                if self.leader_id is not None:
                    self.reassignments += 1
                self.leader_id, self.followers, self.blocked = leader_id, fol, blk
                self.assignment = {u: k for k, u in enumerate(fol)}
            return self.assignment
        if (leader_id, fol, blk) == (self.leader_id, self.followers, self.blocked):
            return self.assignment
        prev = self.assignment
        # where each follower is, relative to the new leader, by the previous assignment
        ref = slot_offset(prev[leader_id], spacing_m) if leader_id in prev else (0.0, 0.0)
        canonical = {u: k for k, u in enumerate(fol)}
        starts: dict[int, Offset] = {}
        for u in fol:
            if u in prev:
                ox, oy = slot_offset(prev[u], spacing_m)
            elif u == self.leader_id:  # the former leader is back as a follower: it was at the apex
                ox, oy = 0.0, 0.0
            else:  # a joiner: its canonical slot
                ox, oy = slot_offset(canonical[u], spacing_m)
            starts[u] = (ox - ref[0], oy - ref[1])
        mandatory, optional = candidate_slots(len(fol), blk)
        self.assignment = assign_min_travel(starts, mandatory, optional, spacing_m=spacing_m, clearance_m=clearance_m)
        self.leader_id, self.followers, self.blocked = leader_id, fol, blk
        self.reassignments += 1
        return self.assignment
