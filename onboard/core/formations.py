"""Formations of formations: the swarm's formations, the law one level up, its stability
and the deconfliction between groups.

zenflock's extension of the paper's Assumption 2 ("the communication between the leader of
one formation and the leader of another formation is bidirectional"); see
docs/formations.md. No frame in the types except two: `slot_m` is (along_m, right_m) of a
following formation's leader in the lead leader's frame (the frame of `onboard.core.slots`,
along < 0 = behind, right > 0 = right of the track), and the altitude offsets are metres,
positive up (ENU), relative to the formation's own leader (d_i, Eq. 19) or, for a following
formation's leader, relative to the lead formation's leader (D_F).

A single-formation scenario is a `FormationSet` of one formation with id `MAIN`.

The law one level up (zenflock's extension; the paper flies one formation). Notation: l_F
the leader of formation F, L the lead formation of F's group, hh = h - offset (Eq. 19).
Altitudes h up (ENU, m), vertical speeds m/s, accelerations m/s^2 positive up.

    lead leader l_L:        flies its command; the paper's zero leader input (Theorem 3)
    follower i of F:        Eq. 18 on F's graph with l_F as the leader N+1 and d_i (Eq. 19)
    following leader l_F:   Eq. 18 on the group's leaders' graph with l_L as the leader N+1
                            and D_F in the role of d_i (D_L = 0):
        f_F = -sum_{G in N_lead(F)} a_FG [gamma0 (hh_F - hh_G) + gamma1 (hh_F' - hh_G')]

`law_terms` says what each UAV's law sums over, `vertical_accels` evaluates it through
`onboard.core.consensus.consensus_accel` (the function the agent flies), `cascade_matrix`
linearises exactly that (Eqs. 25-27 one level up) and `is_hurwitz` checks it.

Deconfliction between groups (zenflock's extension, TCAS's coordinated resolution advisory
applied to formations; docs/formations.md "Deconfliction"): `closest_approach`,
`group_radius_m` and `Deconflictor`. Horizontal positions are ENU (x east, y north) in m,
velocities m/s.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from onboard.core.consensus import consensus_accel
from onboard.core.graph import FormationGraph
from onboard.core.slots import slot_offset
from zenflock.params import VerticalParams

MAIN = "main"  # id of the one formation of a legacy single-formation scenario

SHAPES = ("triangle", "v")
_ID_RE = re.compile(r"[A-Za-z0-9_-]{1,32}")


class FormationError(ValueError):
    """A formation or a set of formations that cannot fly; `formation` is the id at fault."""

    def __init__(self, formation: str | None, message: str) -> None:
        self.formation = formation
        prefix = f"formation {formation!r}: " if formation is not None else "formations: "
        super().__init__(prefix + message)


def _pair(e: Iterable[int]) -> tuple[int, int]:
    a, b = (int(x) for x in e)
    return (a, b) if a < b else (b, a)


def _offset_items(fid: str, offsets: Mapping[int, float] | Iterable[tuple[int, float]]) -> list[tuple[int, float]]:
    items = list(offsets.items()) if isinstance(offsets, Mapping) else [tuple(p) for p in offsets]
    out: list[tuple[int, float]] = []
    seen: set[int] = set()
    for p in items:
        if len(p) != 2:
            raise FormationError(fid, f"altitude offset {p!r} is not a (uav_id, offset_m) pair")
        uid, d = int(p[0]), float(p[1])
        if uid in seen:
            raise FormationError(fid, f"altitude offset of UAV {uid} given twice")
        if not math.isfinite(d):
            raise FormationError(fid, f"altitude offset of UAV {uid} is not finite ({d})")
        seen.add(uid)
        out.append((uid, d))
    return out


@dataclass(frozen=True, slots=True, init=False)
class Formation:
    """One leader-follower formation (the paper's formation) and, when it follows another
    formation, its leader's place in that formation's group.

    id: `[A-Za-z0-9_-]{1,32}`; members: sorted UAV ids, the leader included; edges: the
    followers' graph including the leader's links, bidirectional (Assumption 1), stored as
    (i < j), within members; shape: "triangle" (exactly 3 members) or "v"; spacing_m: the
    slot spacing (m, > 0); altitude_offsets: d_i (m) of followers from this formation's
    leader (Eq. 19), sorted by id, unset = 0; follows: id of the lead formation whose leader
    this formation's leader follows (None = a lead formation, flying its own command);
    slot_m: (along_m, right_m) of this leader in the lead leader's frame; altitude_offset_m:
    D_F (m) of this leader from the lead leader. A lead formation has slot_m == (0, 0) and
    altitude_offset_m == 0. Every error is a FormationError naming the formation.
    """

    id: str
    members: tuple[int, ...]
    leader_id: int
    edges: frozenset[tuple[int, int]]
    shape: str = "triangle"
    spacing_m: float = 10.0
    altitude_offsets: tuple[tuple[int, float], ...] = ()
    follows: str | None = None
    slot_m: tuple[float, float] = (0.0, 0.0)
    altitude_offset_m: float = 0.0

    def __init__(
        self,
        id: str,
        members: Iterable[int],
        leader_id: int,
        edges: Iterable[tuple[int, int]] | None = None,
        *,
        shape: str = "triangle",
        spacing_m: float = 10.0,
        altitude_offsets: Mapping[int, float] | Iterable[tuple[int, float]] = (),
        follows: str | None = None,
        slot_m: tuple[float, float] = (0.0, 0.0),
        altitude_offset_m: float = 0.0,
    ) -> None:
        fid = str(id)
        if not isinstance(id, str) or not _ID_RE.fullmatch(id):
            raise FormationError(fid, "id must match [A-Za-z0-9_-]{1,32}")
        mem_list = [int(u) for u in members]
        mem = tuple(sorted(set(mem_list)))
        if len(mem) != len(mem_list):
            dup = sorted({u for u in mem_list if mem_list.count(u) > 1})
            raise FormationError(fid, f"duplicate members {dup}")
        if not mem:
            raise FormationError(fid, "no members")
        leader = int(leader_id)
        if leader not in mem:
            raise FormationError(fid, f"leader {leader} is not among the members {list(mem)}")
        if edges is None:
            norm = frozenset((a, b) for k, a in enumerate(mem) for b in mem[k + 1:])
        else:
            pairs = [tuple(int(x) for x in e) for e in edges]
            for p in pairs:
                if len(p) != 2:
                    raise FormationError(fid, f"edge {p!r} is not a pair of UAV ids")
                if p[0] == p[1]:
                    raise FormationError(fid, f"self loop on UAV {p[0]} (a_ii must be 0)")
                outside = [u for u in p if u not in mem]
                if outside:
                    raise FormationError(fid, f"edge {p} names UAV(s) {outside} outside the members {list(mem)}")
            norm = frozenset(_pair(p) for p in pairs)
        graph = FormationGraph(leader, mem, norm)
        if not graph.has_spanning_tree_from_leader():
            cut = sorted(set(mem) - graph.reachable_from_leader())
            raise FormationError(fid, f"the followers' graph has no spanning tree rooted at leader {leader}: "
                                      f"UAV(s) {cut} have no path to it")
        if shape not in SHAPES:
            raise FormationError(fid, f"unknown shape {shape!r} (one of {list(SHAPES)})")
        if shape == "triangle" and len(mem) != 3:
            raise FormationError(fid, f"shape 'triangle' needs exactly 3 members, it has {len(mem)} (use 'v')")
        sp = float(spacing_m)
        if not (math.isfinite(sp) and sp > 0.0):
            raise FormationError(fid, f"spacing_m must be finite and > 0, got {spacing_m}")
        offs: list[tuple[int, float]] = []
        for uid, d in _offset_items(fid, altitude_offsets):
            if uid not in mem:
                raise FormationError(fid, f"altitude offset for UAV {uid}, which is not a member {list(mem)}")
            if uid == leader:
                if d != 0.0:
                    raise FormationError(fid, f"altitude offset {d} m for the leader {leader} (d of the leader is 0)")
                continue
            offs.append((uid, d))
        if follows is not None and (not isinstance(follows, str) or follows == fid):
            raise FormationError(fid, f"follows {follows!r}: a formation cannot follow itself")
        slot = (float(slot_m[0]), float(slot_m[1]))
        dz = float(altitude_offset_m)
        if not (math.isfinite(slot[0]) and math.isfinite(slot[1]) and math.isfinite(dz)):
            raise FormationError(fid, f"slot_m {slot_m} and altitude_offset_m {altitude_offset_m} must be finite")
        if follows is None and (slot != (0.0, 0.0) or dz != 0.0):
            raise FormationError(fid, "a lead formation (no `follows`) must have slot_m = (0, 0) and "
                                      f"altitude_offset_m = 0, got {slot} and {dz}")
        object.__setattr__(self, "id", fid)
        object.__setattr__(self, "members", mem)
        object.__setattr__(self, "leader_id", leader)
        object.__setattr__(self, "edges", norm)
        object.__setattr__(self, "shape", shape)
        object.__setattr__(self, "spacing_m", sp)
        object.__setattr__(self, "altitude_offsets", tuple(sorted(offs)))
        object.__setattr__(self, "follows", follows)
        object.__setattr__(self, "slot_m", slot)
        object.__setattr__(self, "altitude_offset_m", dz)

    def graph(self) -> FormationGraph:
        """The followers' graph of this formation (Assumption 1), leader = its leader."""
        return FormationGraph(self.leader_id, self.members, self.edges)

    @property
    def followers(self) -> tuple[int, ...]:
        """Every member except the leader, sorted (the slot order and M's row order)."""
        return tuple(u for u in self.members if u != self.leader_id)

    @property
    def is_lead(self) -> bool:
        """True for a lead formation (its leader flies its own command)."""
        return self.follows is None

    def offset_of(self, uav_id: int) -> float:
        """d_i (m) of member uav_id from this formation's leader (Eq. 19): 0 for the leader or unset."""
        if uav_id not in self.members:
            raise FormationError(self.id, f"UAV {uav_id} is not a member {list(self.members)}")
        return dict(self.altitude_offsets).get(uav_id, 0.0)

    def _replace(self, **kw: object) -> Formation:
        args: dict[str, object] = {
            "shape": self.shape, "spacing_m": self.spacing_m, "altitude_offsets": self.altitude_offsets,
            "follows": self.follows, "slot_m": self.slot_m, "altitude_offset_m": self.altitude_offset_m,
        }
        args.update(kw)
        leader = args.pop("leader_id", self.leader_id)
        return Formation(self.id, self.members, leader, self.edges, **args)  # type: ignore[arg-type]


class FormationSet:
    """Every formation of the swarm and the leaders' graph (Assumption 2), validated.

    formations: sorted by id; leader_edges: bidirectional links between formation leaders
    by formation id, normalised (a < b). Within a group (a lead formation and the formations
    that follow it) the leaders' graph must have a spanning tree rooted at the lead
    formation's leader; edges between groups carry no consensus (the deconfliction link).
    Immutable and hashable (`with_leader` returns a new set).
    """

    __slots__ = ("_by_id", "_of_uav", "formations", "leader_edges")

    formations: tuple[Formation, ...]
    leader_edges: frozenset[tuple[str, str]]

    def __init__(self, formations: Iterable[Formation], leader_edges: Iterable[tuple[str, str]] = ()) -> None:
        fl = list(formations)
        by_id: dict[str, Formation] = {}
        for f in fl:
            if f.id in by_id:
                raise FormationError(f.id, "formation id given twice")
            by_id[f.id] = f
        if not by_id:
            raise FormationError(None, "no formation given")
        of_uav: dict[int, str] = {}
        for f in sorted(fl, key=lambda f: f.id):
            for u in f.members:
                if u in of_uav:
                    raise FormationError(f.id, f"UAV {u} is also a member of formation {of_uav[u]!r} "
                                               "(members must be disjoint)")
                of_uav[u] = f.id
        for f in fl:
            if f.follows is None:
                continue
            lead = by_id.get(f.follows)
            if lead is None:
                raise FormationError(f.id, f"follows {f.follows!r}, which is not a formation of the set "
                                           f"({sorted(by_id)})")
            if lead.follows is not None:
                raise FormationError(f.id, f"follows {lead.id!r}, which itself follows {lead.follows!r} "
                                           "(a following formation names a lead formation directly)")
        norm: set[tuple[str, str]] = set()
        for e in leader_edges:
            pair = tuple(str(x) for x in e)
            if len(pair) != 2:
                raise FormationError(None, f"leader edge {e!r} is not a pair of formation ids")
            a, b = pair
            unknown = [x for x in (a, b) if x not in by_id]
            if unknown:
                raise FormationError(unknown[0], f"leader edge ({a}, {b}) names unknown formation(s) {unknown} "
                                                 f"(known: {sorted(by_id)})")
            if a == b:
                raise FormationError(a, "leader edge is a self loop")
            norm.add((a, b) if a < b else (b, a))
        object.__setattr__(self, "formations", tuple(sorted(fl, key=lambda f: f.id)))
        object.__setattr__(self, "leader_edges", frozenset(norm))
        object.__setattr__(self, "_by_id", by_id)
        object.__setattr__(self, "_of_uav", of_uav)
        for group in self.groups():
            g = self.leaders_graph(group[0])
            if not g.has_spanning_tree_from_leader():
                reach = g.reachable_from_leader()
                cut = [fid for fid in group if by_id[fid].leader_id not in reach]
                raise FormationError(cut[0], f"the leaders' graph of group {group[0]!r} has no spanning tree rooted "
                                             f"at its leader: formation(s) {cut} cannot be reached from {group[0]!r}")

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"FormationSet is immutable (cannot set {name!r}); build a new one")

    def __repr__(self) -> str:
        return f"FormationSet({list(self.formations)!r}, leader_edges={sorted(self.leader_edges)!r})"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, FormationSet):
            return NotImplemented
        return (self.formations, self.leader_edges) == (other.formations, other.leader_edges)

    def __hash__(self) -> int:
        return hash((self.formations, self.leader_edges))

    @classmethod
    def single(
        cls,
        graph: FormationGraph,
        *,
        shape: str = "triangle",
        spacing_m: float = 10.0,
        altitude_offsets: Mapping[int, float] | Iterable[tuple[int, float]] = (),
    ) -> FormationSet:
        """The set of a legacy single-formation scenario: one lead formation with id MAIN."""
        return cls([Formation(MAIN, graph.uav_ids, graph.leader_id, graph.edges, shape=shape,
                              spacing_m=spacing_m, altitude_offsets=altitude_offsets)])

    @property
    def is_single(self) -> bool:
        """True for a set of one formation (the legacy single-formation swarm)."""
        return len(self.formations) == 1

    @property
    def uav_ids(self) -> tuple[int, ...]:
        """Every UAV of the swarm, sorted."""
        return tuple(sorted(self._of_uav))

    def get(self, fid: str) -> Formation:
        """The formation with id fid (FormationError when there is none)."""
        try:
            return self._by_id[fid]
        except KeyError:
            raise FormationError(fid, f"no such formation (known: {sorted(self._by_id)})") from None

    def formation_of(self, uav_id: int) -> Formation:
        """The formation UAV uav_id is a member of (FormationError when none)."""
        fid = self._of_uav.get(int(uav_id))
        if fid is None:
            raise FormationError(None, f"UAV {uav_id} is in no formation (UAVs {list(self.uav_ids)})")
        return self._by_id[fid]

    def lead_of(self, fid: str) -> Formation:
        """The lead formation of fid's group (fid itself for a lead formation)."""
        f = self.get(fid)
        return f if f.follows is None else self._by_id[f.follows]

    def groups(self) -> tuple[tuple[str, ...], ...]:
        """Every group, sorted by lead id: the lead formation's id first, then its followers' ids sorted."""
        out = []
        for f in self.formations:
            if f.follows is None:
                out.append((f.id, *sorted(g.id for g in self.formations if g.follows == f.id)))
        return tuple(out)

    def group_of(self, fid: str) -> tuple[str, ...]:
        """The group fid belongs to (lead id first)."""
        lead = self.lead_of(fid).id
        return next(g for g in self.groups() if g[0] == lead)

    def leaders_graph(self, lead_fid: str) -> FormationGraph:
        """The leaders' graph of lead_fid's group as a FormationGraph over UAV ids: the group's
        leaders, leader_id = the lead formation's leader, edges = leader_edges within the group
        mapped to the leaders' UAV ids (edges to other groups are left out)."""
        lead = self.get(lead_fid)
        if lead.follows is not None:
            raise FormationError(lead_fid, f"is not a lead formation (it follows {lead.follows!r})")
        group = (lead.id, *sorted(g.id for g in self.formations if g.follows == lead.id))
        inside = set(group)
        edges = [(self._by_id[a].leader_id, self._by_id[b].leader_id)
                 for a, b in self.leader_edges if a in inside and b in inside]
        return FormationGraph(lead.leader_id, [self._by_id[f].leader_id for f in group], edges)

    def with_leader(self, fid: str, new_leader_id: int, *, anchor_m: tuple[float, float] = (0.0, 0.0)) -> FormationSet:
        """The set after a succession inside formation fid: new_leader_id (a member) leads it.

        The followers' graph is kept. The altitude shape is kept: the offsets are re-referenced
        to the new leader, d_i' = d_i - d_new (the former leader gets -d_new). The formation's
        place in its group (follows, slot_m, D_F) is kept: the new leader flies it, moved by
        anchor_m (along_m, right_m) for a following formation (the successor's place in the
        formation: after a loss it keeps flying where it is, not into the lost airframe's place).
        """
        f = self.get(fid)
        new = int(new_leader_id)
        if new not in f.members:
            raise FormationError(fid, f"new leader {new} is not a member {list(f.members)}")
        if new == f.leader_id:
            return self
        d_new = f.offset_of(new)
        offs = {u: f.offset_of(u) - d_new for u in f.members if u != new}
        kw: dict[str, object] = {}
        if f.follows is not None and anchor_m != (0.0, 0.0):
            kw["slot_m"] = (f.slot_m[0] + anchor_m[0], f.slot_m[1] + anchor_m[1])
        nf = f._replace(leader_id=new, altitude_offsets=offs, **kw)
        return FormationSet([nf if g.id == fid else g for g in self.formations], self.leader_edges)


    def rerooted(self, new_lead_fid: str, *, anchor_m: tuple[float, float] = (0.0, 0.0)) -> FormationSet:
        """The set after the lead of a group passes to its following formation new_lead_fid
        (the lead formation's leader was lost: "the next formation leader takes the lead of
        the leaders' graph"; zenflock's rule, deterministic).

        The group keeps its shape: new_lead_fid becomes the lead formation (no slot, D = 0);
        every other formation G of the group follows it with slot_G - slot_new (the former
        lead formation at -slot_new, in the same frame: a steady formation flies one heading)
        and D_G - D_new. The leaders' graph is unchanged; it spans the group from any root.
        anchor_m: (along_m, right_m) added to the former lead formation's slot: after its
        leader was lost, its new leader's place in it (the successor keeps flying where it
        is instead of moving into the place of the lost airframe, which holds its course)."""
        f = self.get(new_lead_fid)
        if f.follows is None:
            raise FormationError(new_lead_fid, "is already a lead formation")
        group = self.group_of(new_lead_fid)
        sa, sr = f.slot_m
        d = f.altitude_offset_m
        out = []
        for g in self.formations:
            if g.id not in group:
                out.append(g)
            elif g.id == f.id:
                out.append(g._replace(follows=None, slot_m=(0.0, 0.0), altitude_offset_m=0.0))
            else:
                ga, gr = g.slot_m
                if g.follows is None:  # the former lead formation
                    ga, gr = ga + anchor_m[0], gr + anchor_m[1]
                out.append(g._replace(follows=f.id, slot_m=(ga - sa, gr - sr), altitude_offset_m=g.altitude_offset_m - d))
        return FormationSet(out, self.leader_edges)


    def reshaped(self, shape: str, spacing_m: float, altitude_offsets: Mapping[int, float] | None = None,
                 *, only: str | None = None) -> FormationSet:
        """The set after a formation command to every formation (or to formation `only`):
        each one's shape and spacing, and (when given) the altitude offsets d_i of the UAVs
        named, from their own formation's leader (others keep theirs). FormationError naming
        a formation the shape does not fit (a triangle needs 3 members), or an unknown `only`."""
        if only is not None:
            self.get(only)  # raises for an unknown id
        out = []
        for f in self.formations:
            if only is not None and f.id != only:
                out.append(f)
                continue
            offs = dict(f.altitude_offsets)
            for u, d in (altitude_offsets or {}).items():
                if int(u) in f.members and int(u) != f.leader_id:
                    offs[int(u)] = float(d)
            out.append(f._replace(shape=shape, spacing_m=spacing_m, altitude_offsets=offs))
        return FormationSet(out, self.leader_edges)

    def split(self, fid: str, members: Iterable[int], new_id: str, *, leader: int | None = None) -> FormationSet:
        """The set after `members` of formation fid leave it and form formation new_id (the
        ground station's `split`; zenflock's extension).

        The new formation: those members, led by `leader` (one of them) or, by the
        deterministic rule, the lowest id; its followers' graph is fid's links among them,
        plus a link to the new leader for any member those leave unreached; fid's shape if
        it still fits ("v" otherwise), spacing and altitude offsets re-referenced to its
        leader. It is a lead formation (its leader flies the command it had), linked to
        fid's leader in the leaders' graph (the deconfliction link). fid keeps the rest,
        repaired the same way. FormationError naming the formation on a bad request: an
        unknown formation or member, fid's leader among the members, all of fid leaving, a
        taken id."""
        f = self.get(fid)
        leave = sorted({int(u) for u in members})
        if not leave:
            raise FormationError(fid, "split: no members given")
        if new_id in self._by_id:
            raise FormationError(new_id, "split: the formation id is taken")
        if not _ID_RE.fullmatch(new_id):
            raise FormationError(new_id, "split: a formation id is 1-32 of [A-Za-z0-9_-]")
        bad = [u for u in leave if u not in f.members]
        if bad:
            raise FormationError(fid, f"split: UAV(s) {bad} are not members {list(f.members)}")
        if f.leader_id in leave:
            raise FormationError(fid, f"split: its leader {f.leader_id} cannot leave it (name the others)")
        stay = [u for u in f.members if u not in leave]
        new_leader = min(leave) if leader is None else int(leader)
        if new_leader not in leave:
            raise FormationError(new_id, f"split: leader {new_leader} is not among the members {leave}")
        d_new = f.offset_of(new_leader)
        nf = Formation(new_id, leave, new_leader, _repaired(f.edges, leave, new_leader),
                       shape=_shape_for(f.shape, len(leave)), spacing_m=f.spacing_m,
                       altitude_offsets={u: f.offset_of(u) - d_new for u in leave if u != new_leader})
        rest = Formation(f.id, stay, f.leader_id, _repaired(f.edges, stay, f.leader_id),
                         shape=_shape_for(f.shape, len(stay)), spacing_m=f.spacing_m,
                         altitude_offsets={u: f.offset_of(u) for u in stay if u != f.leader_id},
                         follows=f.follows, slot_m=f.slot_m, altitude_offset_m=f.altitude_offset_m)
        out = [rest if g.id == fid else g for g in self.formations] + [nf]
        return FormationSet(out, set(self.leader_edges) | {_fid_pair(fid, new_id)})

    def merged(self, fid: str, into: str) -> FormationSet:
        """The set after formation fid joins formation `into` (the ground station's `merge`):
        its members become followers of into's leader; into's followers' graph gains fid's
        links and a link between the two leaders; into's shape becomes "v" unless a triangle
        still fits; fid's altitude offsets are kept, now from into's leader; fid's
        leaders'-graph links pass to into. FormationError naming the formation: the same
        formation, an unknown one, or fid still led by other formations (merge those first)."""
        f, g = self.get(fid), self.get(into)
        if f.id == g.id:
            raise FormationError(fid, "merge: a formation cannot merge into itself")
        deps = sorted(h.id for h in self.formations if h.follows == fid)
        if deps:
            raise FormationError(fid, f"merge: formation(s) {deps} follow it; merge or split them first")
        members = sorted({*g.members, *f.members})
        edges = set(g.edges) | set(f.edges) | {_pair((g.leader_id, f.leader_id))}
        offs = {u: g.offset_of(u) for u in g.members if u != g.leader_id}
        offs.update({u: f.offset_of(u) for u in f.members})
        ng = Formation(g.id, members, g.leader_id, edges, shape=_shape_for(g.shape, len(members)),
                       spacing_m=g.spacing_m, altitude_offsets={u: d for u, d in offs.items() if u != g.leader_id},
                       follows=g.follows, slot_m=g.slot_m, altitude_offset_m=g.altitude_offset_m)
        ledges = set()
        for a, b in self.leader_edges:
            a2, b2 = (into if a == fid else a), (into if b == fid else b)
            if a2 != b2:
                ledges.add(_fid_pair(a2, b2))
        return FormationSet([ng if h.id == into else h for h in self.formations if h.id != fid], ledges)


def _fid_pair(a: str, b: str) -> tuple[str, str]:
    return (a, b) if a < b else (b, a)


def _shape_for(shape: str, n_members: int) -> str:
    """A formation's shape after its membership changed: a triangle only with 3 members."""
    return shape if shape != "triangle" or n_members == 3 else "v"


def _repaired(edges: Iterable[tuple[int, int]], members: Sequence[int], leader: int) -> set[tuple[int, int]]:
    """The links of `edges` among `members`, plus a link to `leader` for every member they
    leave without a path to it (so the graph keeps a spanning tree rooted at the leader)."""
    keep = set(members)
    out = {e for e in edges if e[0] in keep and e[1] in keep}
    reached = FormationGraph(leader, members, out).reachable_from_leader()
    out |= {_pair((leader, u)) for u in members if u not in reached}
    return out


# ------------------------------------------------------------------ the law one level up

@dataclass(frozen=True, slots=True)
class VerticalTerms:
    """What the vertical consensus law (Eq. 18) of one UAV sums over, and its slot.

    uav_id: the UAV; leader_id: the UAV in the role of the paper's leader N+1 (l_F for a
    follower of F, the lead leader l_L for a following formation's leader); d_m: the own
    offset (m, up) from that leader (d_i of Eq. 19, or D_F); neighbours: (UAV id, its offset
    in the same reference, m) of every graph neighbour j with a_ij = 1, sorted by id, the
    leader with offset 0 when linked; slot_m: (along_m, right_m) of this UAV in leader_id's
    frame (`onboard.core.slots`), the horizontal reference (`horizontal.slot_accel`).
    level: "follower" (inside a formation) or "leader" (a following formation's leader).
    """

    uav_id: int
    leader_id: int
    d_m: float
    neighbours: tuple[tuple[int, float], ...]
    slot_m: tuple[float, float]
    level: str

    @property
    def slot_reference(self) -> tuple[int, tuple[float, float]]:
        """(reference UAV id, (along_m, right_m)): whom the horizontal slot guidance tracks."""
        return (self.leader_id, self.slot_m)


def law_terms(fs: FormationSet, uav_id: int) -> VerticalTerms | None:
    """The terms of UAV uav_id's vertical law (see the module docstring), None for a lead leader.

    A follower of F: leader l_F, own offset d_i, neighbours F's graph neighbours with their
    d_j (l_F: 0), slot `slot_offset(k, F.spacing_m)` with k its index among F's followers in
    ascending id order (the start assignment, as `horizontal.slot_offsets`). The leader of a
    following formation F: leader l_L, own offset D_F, neighbours its leaders'-graph
    neighbours with their D_G (l_L: 0), slot F.slot_m relative to l_L (zenflock's extension).
    """
    f = fs.formation_of(uav_id)
    uid = int(uav_id)
    if uid != f.leader_id:
        g = f.graph()
        nb = tuple((j, f.offset_of(j)) for j in g.neighbours(uid))
        k = f.followers.index(uid)
        return VerticalTerms(uid, f.leader_id, f.offset_of(uid), nb, slot_offset(k, f.spacing_m), "follower")
    if f.follows is None:
        return None
    lead = fs.get(f.follows)
    lg = fs.leaders_graph(lead.id)
    nb = tuple((j, fs.formation_of(j).altitude_offset_m) for j in lg.neighbours(uid))
    return VerticalTerms(uid, lead.leader_id, f.altitude_offset_m, nb, f.slot_m, "leader")


def after_leader_loss(fs: FormationSet, uav_id: int, *, lost: Iterable[int]) -> FormationSet:
    """The formations flown after UAV uav_id's agent is lost (liveliness), `lost` the UAVs
    lost so far (uav_id may be among them): the brief's succession rule per formation, which
    every agent applies alike to the same event (`AgentCore._formation_leader_lost`) and the
    reports reproduce (`zenflock.evaluation.structures_in_force`).

    A lost follower, a UAV outside fs or one no longer leading changes nothing (fs itself is
    returned). A formation's leader lost: its lowest-numbered member not lost leads it
    (`FormationSet.with_leader`), the formation's place anchored at that successor's start
    slot in the formation (`law_terms(fs, successor).slot_m`, (along_m, right_m) in the lost
    leader's frame: known to every agent alike, not a measured position), so the successor
    flies on where it is and the lost airframe holds its course there. If the formation led a
    group of several, the group's lead (the leaders' graph and the command) passes to the
    first following formation by id, which the former lead formation then follows at the
    place it had (`FormationSet.rerooted`, the same anchor)."""
    if uav_id not in fs.uav_ids:
        return fs
    f = fs.formation_of(uav_id)
    if uav_id != f.leader_id:
        return fs
    gone = set(lost)
    live = [u for u in f.members if u != uav_id and u not in gone]
    successor = min(live) if live else None
    terms = law_terms(fs, successor) if successor is not None else None
    anchor = terms.slot_m if terms is not None else (0.0, 0.0)
    new = fs.with_leader(f.id, successor, anchor_m=anchor) if successor is not None else fs
    group = fs.group_of(f.id)
    if f.is_lead and len(group) > 1:
        new = new.rerooted(group[1], anchor_m=anchor)
    return new


def vertical_accels(
    fs: FormationSet, h: Mapping[int, float], vh: Mapping[int, float], gamma0: float, gamma1: float
) -> dict[int, float]:
    """Eq. 18's formation acceleration (m/s^2, up) of every UAV of the swarm, by `law_terms`.

    h: altitude (m, up) and vh: vertical speed (m/s, up) of every UAV; gamma0 (1/s^2),
    gamma1 (1/s): consensus gains. Lead leaders get 0 (the paper's zero leader input of
    Theorem 3: the consensus does not move them). Each other UAV's value is
    `consensus_accel` over its terms: f_i = -sum_j a_ij [gamma0 (hh_i - hh_j) + gamma1 (vh_i - vh_j)].
    No collision-avoidance term (f_ca of Eq. 21 is added by the caller).
    """
    out: dict[int, float] = {}
    for uid in fs.uav_ids:
        t = law_terms(fs, uid)
        if t is None:
            out[uid] = 0.0
            continue
        # Eq. 18 with Eq. 19 (hh = h - d), neighbours in the same reference as d_m
        out[uid] = consensus_accel(h_m=h[uid], vh_mps=vh[uid], d_m=t.d_m,
                                   neighbours=[(h[j], vh[j], d_j) for j, d_j in t.neighbours],
                                   gamma0=gamma0, gamma1=gamma1)
    return out


def target_offset_m(fs: FormationSet, uav_id: int) -> float:
    """The altitude (m, up) UAV uav_id converges to relative to its group's lead leader
    (Eq. 33 one level up): 0 for the lead leader, D_F for a following leader, d_i for a
    follower of the lead formation, D_F + d_i for a follower of a following formation F."""
    f = fs.formation_of(uav_id)
    return f.altitude_offset_m + f.offset_of(int(uav_id))


def cascade_order(fs: FormationSet) -> tuple[int, ...]:
    """The state order of `cascade_matrix`: per group (groups() order) the following leaders
    in formation id order, then the followers of each formation of the group (lead first,
    then by id, each in ascending UAV id). Lead leaders are not states."""
    order: list[int] = []
    for group in fs.groups():
        order += [fs.get(fid).leader_id for fid in group[1:]]
        for fid in group:
            order += list(fs.get(fid).followers)
    return tuple(order)


def cascade_matrix(fs: FormationSet, gamma0: float, gamma1: float) -> tuple[np.ndarray, tuple[int, ...]]:
    """The closed vertical loop (Eq. 27 one level up) as the code computes it: (A, order).

    State x = [e, e'] over the UAVs of `order` (`cascade_order`, n of them, A is 2n x 2n),
    e_i = h_i - h_{l_L} - target_offset_m(i) (m), e_i' its rate (m/s), relative to the lead
    leader of i's group, whose input is zero (Theorem 3). x' = A x. A is obtained by finite
    differences of `vertical_accels` around the formation's equilibrium (lead leaders at rest
    at 0 m, every other UAV at its target): exact, the law is linear, so a unit step gives
    the column. It is block lower triangular (leaders' level first, then each formation's
    followers driven by their leader): see docs/formations.md "Stability".
    """
    order = cascade_order(fs)
    n = len(order)
    idx = {u: k for k, u in enumerate(order)}
    h0 = {u: (target_offset_m(fs, u) if u in idx else 0.0) for u in fs.uav_ids}
    v0 = {u: 0.0 for u in fs.uav_ids}
    a0 = vertical_accels(fs, h0, v0, gamma0, gamma1)
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)  # e' = e'
    for k, u in enumerate(order):
        for col, (h, v) in ((k, ({**h0, u: h0[u] + 1.0}, v0)), (n + k, (h0, {**v0, u: 1.0}))):
            a = vertical_accels(fs, h, v, gamma0, gamma1)
            A[n:, col] = [a[w] - a0[w] for w in order]  # e'' = h'' (the lead leader's h'' is 0)
    return A, order


def is_hurwitz(A: np.ndarray, *, tol: float = 1e-9) -> bool:
    """True when every eigenvalue of A has real part < -tol * max(1, ||A||_2).

    The tolerance is relative to A's size: a zero eigenvalue of a defective (Jordan) block
    comes out of the eigen-solver at about sqrt(machine eps) * ||A|| ~ 1e-8 ||A|| at most in
    magnitude, so it may read as slightly negative; 1e-9 ||A|| is far below any stable
    eigenvalue of a connected graph with sensible gains (those are ~1e-2 or larger).
    Use a larger tol when A has repeated eigenvalues near zero. An empty A (a swarm of lead
    leaders only) is Hurwitz.
    """
    A = np.asarray(A, dtype=float)
    if A.size == 0:
        return True
    scale = max(1.0, float(np.linalg.norm(A, 2)))
    return bool(np.max(np.linalg.eigvals(A).real) < -tol * scale)


# ------------------------------------------------------------------ deconfliction between groups

LeadState = tuple[float, float, float, float, float]  # (x_m, y_m, h_m, vx_mps, vy_mps), ENU


def closest_approach(
    p1: tuple[float, float], v1: tuple[float, float], p2: tuple[float, float], v2: tuple[float, float]
) -> tuple[float, float]:
    """Horizontal closest point of approach at constant velocity: (t_cpa_s, d_cpa_m).

    p1, p2: ENU positions (m); v1, v2: ENU velocities (m/s). With r = p2 - p1, w = v2 - v1:
    t_cpa = -r.w / |w|^2 clipped at >= 0 (0 when the pair does not close, or has the same
    velocity), d_cpa = |r + w t_cpa|.
    """
    rx, ry = p2[0] - p1[0], p2[1] - p1[1]
    wx, wy = v2[0] - v1[0], v2[1] - v1[1]
    w2 = wx * wx + wy * wy
    t = 0.0 if w2 < 1e-12 else max(0.0, -(rx * wx + ry * wy) / w2)
    d = math.hypot(rx + wx * t, ry + wy * t)
    if not (math.isfinite(t) and math.isfinite(d)):
        raise ValueError(f"closest_approach: non-finite input {p1} {v1} {p2} {v2}")
    return t, d


def group_radius_m(fs: FormationSet, lead_fid: str) -> float:
    """Horizontal radius (m) of the group's footprint around its lead leader.

    The largest distance from the lead leader of: every follower slot of the lead
    formation (`slot_offset` by rank), every following formation's leader slot (slot_m) and
    every follower slot of it (slot_m + its slot_offset, in the same frame: a following
    formation flies the lead leader's heading in steady formation). No UAV size: the
    deconfliction margin (2r) adds it.
    """
    group = fs.group_of(lead_fid)
    if group[0] != lead_fid:
        raise FormationError(lead_fid, f"is not a lead formation (it follows {fs.get(lead_fid).follows!r})")
    r = 0.0
    for fid in group:
        f = fs.get(fid)
        ax, ay = f.slot_m
        r = max(r, math.hypot(ax, ay))
        for k in range(len(f.followers)):
            sx, sy = slot_offset(k, f.spacing_m)
            r = max(r, math.hypot(ax + sx, ay + sy))
    return r


class Deconflictor:
    """Coordinated vertical resolution between groups, as every lead leader computes it.

    zenflock's extension (beyond the paper; TCAS's coordinated resolution advisory applied
    to formations). Each group is a disc of radius r_G (`group_radius_m`) around its lead
    leader. For every pair of lead formations (A < B by id) the constant-velocity closest
    approach (`closest_approach`) is predicted from the lead leaders' states; a resolution
    starts when t_cpa <= lookahead_s and d_cpa < r_A + r_B + margin_m: the lower formation
    id climbs +vertical_gap_m/2, the other descends -vertical_gap_m/2. It is kept
    (hysteresis: a prediction that clears before the pass does not end it) until the closest
    approach has passed (t_cpa == 0, the pair no longer closing) and the discs are farther
    apart than r_A + r_B + margin_m. Several resolutions of one formation combine by the
    largest climb plus the largest descent: a formation asked to climb by one and to
    descend by another holds its altitude (so three formations in mutual conflict take
    three layers gap/2 apart, ordered by id). A pair with a member missing from `update`'s
    states keeps its resolution state (no release without seeing the pass).

    Deterministic: the result depends only on the sequence of (t_s, states), pairs are
    visited in id order, so every lead leader running it on the same states computes the
    same adjustments. Defaults: lookahead 40 s (a head-on closure at 112 m/s starts ~4.5 km
    out), gap 15 m, margin 2r (r = VerticalParams.safe_radius_m).
    """

    def __init__(
        self,
        radii_m: Mapping[str, float],
        *,
        lookahead_s: float = 40.0,
        vertical_gap_m: float = 15.0,
        margin_m: float = 2.0 * VerticalParams().safe_radius_m,
    ) -> None:
        for name, v in (("lookahead_s", lookahead_s), ("vertical_gap_m", vertical_gap_m), ("margin_m", margin_m)):
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"Deconflictor: {name} must be finite and >= 0, got {v}")
        for fid, r in radii_m.items():
            if not (math.isfinite(r) and r >= 0.0):
                raise FormationError(fid, f"group radius must be finite and >= 0, got {r}")
        self.radii_m = dict(sorted(radii_m.items()))
        self.lookahead_s = float(lookahead_s)
        self.vertical_gap_m = float(vertical_gap_m)
        self.margin_m = float(margin_m)
        self.active: set[tuple[str, str]] = set()  # pairs (a < b) under resolution
        self.last_t_s: float | None = None

    @classmethod
    def for_set(cls, fs: FormationSet, **kw: float) -> Deconflictor:
        """A Deconflictor over every lead formation of fs, radii by `group_radius_m`."""
        return cls({g[0]: group_radius_m(fs, g[0]) for g in fs.groups()}, **kw)

    def update(self, t_s: float, leads: Mapping[str, LeadState]) -> dict[str, float]:
        """Altitude adjustment (m, up, added to the commanded altitude) of every lead
        formation in `leads` (id -> (x_m, y_m, h_m, vx_mps, vy_mps) of its lead leader, ENU).

        t_s: time (s), non-decreasing. Raises FormationError for an unknown formation and
        ValueError for time going back or a non-finite state.
        """
        if not math.isfinite(t_s) or (self.last_t_s is not None and t_s < self.last_t_s):
            raise ValueError(f"Deconflictor: t_s {t_s} is not finite or before {self.last_t_s}")
        for fid, st in leads.items():
            if fid not in self.radii_m:
                raise FormationError(fid, f"is not a lead formation of the deconflictor ({list(self.radii_m)})")
            if len(st) != 5 or not all(math.isfinite(float(x)) for x in st):
                raise ValueError(f"Deconflictor: state of {fid!r} is not 5 finite numbers: {st}")
        self.last_t_s = float(t_s)
        ids = sorted(leads)
        for k, a in enumerate(ids):
            xa, ya, _, vxa, vya = leads[a]
            for b in ids[k + 1:]:
                xb, yb, _, vxb, vyb = leads[b]
                sep_m = self.radii_m[a] + self.radii_m[b] + self.margin_m
                t_cpa, d_cpa = closest_approach((xa, ya), (vxa, vya), (xb, yb), (vxb, vyb))
                pair = (a, b)
                if pair in self.active:
                    # hysteresis: released only once the pass is behind and the discs are clear
                    if t_cpa == 0.0 and math.hypot(xb - xa, yb - ya) > sep_m:
                        self.active.discard(pair)
                elif t_cpa <= self.lookahead_s and d_cpa < sep_m:
                    self.active.add(pair)
        climb = dict.fromkeys(ids, 0.0)
        descend = dict.fromkeys(ids, 0.0)
        half = 0.5 * self.vertical_gap_m
        for a, b in sorted(self.active):
            if a in climb:
                climb[a] = max(climb[a], half)  # the lower id climbs
            if b in descend:
                descend[b] = min(descend[b], -half)  # the other descends
        return {fid: climb[fid] + descend[fid] for fid in ids}
