"""The ground station's view of a swarm's formations (issue 16): which UAV flies in which
formation, each formation's leader, and each UAV's slot and altitude errors; pure, no I/O.

Frame: local ENU (x east, y north, h up), metres. A UAV's formation is its State's
`formation` member (absent in a single-formation swarm), else the scenario's
(`onboard.core.formations.FormationSet`), else `MAIN`: a single-formation swarm is one
formation `MAIN`, shown as before formations existed.

A formation's leader is the member most of its live members' states name as `leader_id`
(a following formation's leader names the lead leader, outside its formation, so it never
counts), ties to the lowest id; else a member whose state says role "leader"; else the
scenario's. Slot error: with the scenario's formations, each UAV's horizontal distance from
its slot (`law_terms`: a follower's slot in its formation leader's frame, a following
formation's leader's formation-level slot in the lead leader's frame; followers take the
start assignment, by ascending id, as `zenflock.evaluation.formation_set_errors`) at
`onboard.core.horizontal.slot_position` of the reference UAV's latest state, and the
altitude error against that UAV's altitude plus d_i (or D_F). Without the scenario, or when
the reference's state is missing, the agent's own `Status.slot_error_m` where it reports
one; that report also goes first in a group where a formation's leader is no longer the
scenario's (after a succession the agents re-plan their slots, anchors and the group's
root beyond the scenario's set; the ground station's own value, from the set re-led by
`FormationSet.with_leader`, stands only where no report came). Lead leaders have no slot.

Colours: one per formation, in the order of the sorted formation ids, the same in the live
view (ANSI) and in the plots (`FORMATION_COLOURS`).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from onboard.core import horizontal as hz
from onboard.core.formations import MAIN, FormationError, FormationSet, law_terms
from zenflock.messages import State, Status, to_kinematic

__all__ = [
    "ANSI_COLOURS", "FORMATION_COLOURS", "FormationRow", "ansi_colour", "colour_of", "formation_ids",
    "formation_table", "is_multi_formation",
]

#: matplotlib colours of the formations (tab10 without its red, kept for limits, and grey)
FORMATION_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22")
#: ANSI SGR foreground codes of the same formations in the live view (no red: alerts)
ANSI_COLOURS = ("34", "33", "32", "35", "36", "94", "93", "92")


@dataclass(frozen=True, slots=True)
class FormationRow:
    """One formation as the ground station sees it.

    id: the formation id (MAIN for a single-formation swarm); leader_id: its leader now
    (None: unknown); follows: the lead formation it follows (scenario), None for a lead
    formation or when unknown; members: its UAVs seen or declared, sorted; slot_error_m /
    altitude_error_m: per member with a known value (m); reported: the members whose slot
    error is the agent's own (Status), not computed at the ground station.
    """

    id: str
    leader_id: int | None
    follows: str | None
    members: tuple[int, ...]
    slot_error_m: Mapping[int, float] = field(default_factory=dict)
    altitude_error_m: Mapping[int, float] = field(default_factory=dict)
    reported: frozenset[int] = frozenset()


def formation_ids(states: Mapping[int, State | None], formations: FormationSet | None = None,
                  uav_ids: Iterable[int] = ()) -> dict[int, str]:
    """Each UAV's formation id (of `states`' UAVs, the scenario's and `uav_ids`): its
    State's `formation`, else the scenario's, else MAIN."""
    ids = set(states) | set(uav_ids) | (set(formations.uav_ids) if formations is not None else set())
    out: dict[int, str] = {}
    for u in sorted(ids):
        s = states.get(u)
        if s is not None and s.formation is not None:
            out[u] = s.formation
        elif formations is not None and u in formations.uav_ids:
            out[u] = formations.formation_of(u).id
        else:
            out[u] = MAIN
    return out


def _leader(members: tuple[int, ...], states: Mapping[int, State | None], alive: Mapping[int, bool | None],
            declared: int | None) -> int | None:
    live = [u for u in members if alive.get(u) is not False and states.get(u) is not None]
    named = Counter(s.leader_id for u in live if (s := states[u]) is not None and s.leader_id in members)
    if named:
        top = max(named.values())
        return min(u for u, c in named.items() if c == top and u is not None)
    roles = [u for u in live if (s := states[u]) is not None and s.role == "leader"]
    if roles:
        return min(roles)
    return declared


def _current_set(fs: FormationSet, leaders: Mapping[str, int | None]) -> FormationSet:
    """The scenario's set with each formation led by the leader seen now (a succession)."""
    for f in fs.formations:
        now = leaders.get(f.id)
        if now is not None and now != f.leader_id and now in f.members:
            try:
                fs = fs.with_leader(f.id, now)
            except FormationError:
                pass
    return fs


def formation_table(states: Mapping[int, State | None], *, statuses: Mapping[int, Status | None] | None = None,
                    alive: Mapping[int, bool | None] | None = None,
                    formations: FormationSet | None = None) -> list[FormationRow]:
    """The formations of the swarm, sorted by id (see the module docstring): `states` and
    `statuses` the latest of each UAV, `alive` its liveliness (None: unknown, False: gone),
    `formations` the scenario's set of several formations, if known."""
    statuses = statuses or {}
    alive = alive or {}
    of = formation_ids(states, formations, statuses)
    by_f: dict[str, list[int]] = {}
    for u, fid in of.items():
        by_f.setdefault(fid, []).append(u)
    declared = {f.id: f for f in formations.formations} if formations is not None else {}
    leaders = {fid: _leader(tuple(sorted(us)), states, alive,
                            declared[fid].leader_id if fid in declared else None)
               for fid, us in by_f.items()}
    fs_now = _current_set(formations, leaders) if formations is not None else None
    slot: dict[int, float] = {}
    alt: dict[int, float] = {}
    if fs_now is not None:
        for u, fid in of.items():
            s = states.get(u)
            if s is None or u not in fs_now.uav_ids or fs_now.formation_of(u).id != fid:
                continue
            terms = law_terms(fs_now, u)
            ref = states.get(terms.leader_id) if terms is not None else None
            if terms is None or ref is None or alive.get(terms.leader_id) is False:
                continue
            sx, sy = hz.slot_position(to_kinematic(ref), terms.slot_m)
            slot[u] = math.hypot(s.x_m - sx, s.y_m - sy)
            alt[u] = s.h_m - (ref.h_m + terms.d_m)
    # after a succession the agents re-plan (anchors, a re-rooted group) beyond what the
    # scenario's set says: in that group the agent's own report goes first
    moved: set[str] = set()
    if formations is not None:
        for fid, now in leaders.items():
            if fid in declared and now is not None and now != declared[fid].leader_id:
                moved |= set(formations.group_of(fid))
    reported: set[int] = set()
    for u, st in statuses.items():
        if st is None or st.slot_error_m is None:
            continue
        if u not in slot or of.get(u) in moved:
            slot[u] = st.slot_error_m
            reported.add(u)
    rows = []
    for fid, us in sorted(by_f.items()):
        members = tuple(sorted(us))
        rows.append(FormationRow(
            id=fid, leader_id=leaders[fid], follows=declared[fid].follows if fid in declared else None,
            members=members, slot_error_m={u: slot[u] for u in members if u in slot},
            altitude_error_m={u: alt[u] for u in members if u in alt},
            reported=frozenset(u for u in members if u in reported),
        ))
    return rows


def is_multi_formation(rows: Iterable[FormationRow]) -> bool:
    """True unless the swarm is one formation MAIN (the view of before formations)."""
    ids = [r.id for r in rows]
    return ids != [MAIN] and bool(ids)


def colour_of(fid: str, fids: Iterable[str]) -> int:
    """Index of formation fid's colour: its place among the sorted formation ids."""
    order = sorted(set(fids) | {fid})
    return order.index(fid) % len(FORMATION_COLOURS)


def ansi_colour(text: str, fid: str, fids: Iterable[str]) -> str:
    """`text` in formation fid's ANSI colour."""
    return f"\x1b[{ANSI_COLOURS[colour_of(fid, fids) % len(ANSI_COLOURS)]}m{text}\x1b[0m"
