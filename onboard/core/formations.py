"""Formations of formations: the swarm's formations, their leaders' graph and groups.

zenflock's extension of the paper's Assumption 2 ("the communication between the leader of
one formation and the leader of another formation is bidirectional"); see
docs/formations.md. No frame in the types except two: `slot_m` is (along_m, right_m) of a
following formation's leader in the lead leader's frame (the frame of `onboard.core.slots`,
along < 0 = behind, right > 0 = right of the track), and the altitude offsets are metres,
positive up (ENU), relative to the formation's own leader (d_i, Eq. 19) or, for a following
formation's leader, relative to the lead formation's leader (D_F).

A single-formation scenario is a `FormationSet` of one formation with id `MAIN`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from onboard.core.graph import FormationGraph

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
        self.formations = tuple(sorted(fl, key=lambda f: f.id))
        self.leader_edges = frozenset(norm)
        self._by_id = by_id
        self._of_uav = of_uav
        for group in self.groups():
            g = self.leaders_graph(group[0])
            if not g.has_spanning_tree_from_leader():
                reach = g.reachable_from_leader()
                cut = [fid for fid in group if by_id[fid].leader_id not in reach]
                raise FormationError(cut[0], f"the leaders' graph of group {group[0]!r} has no spanning tree rooted "
                                             f"at its leader: formation(s) {cut} cannot be reached from {group[0]!r}")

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

    def with_leader(self, fid: str, new_leader_id: int) -> FormationSet:
        """The set after a succession inside formation fid: new_leader_id (a member) leads it.

        The followers' graph is kept. The altitude shape is kept: the offsets are re-referenced
        to the new leader, d_i' = d_i - d_new (the former leader gets -d_new). The formation's
        place in its group (follows, slot_m, D_F) is kept: the new leader flies it.
        """
        f = self.get(fid)
        new = int(new_leader_id)
        if new not in f.members:
            raise FormationError(fid, f"new leader {new} is not a member {list(f.members)}")
        if new == f.leader_id:
            return self
        d_new = f.offset_of(new)
        offs = {u: f.offset_of(u) - d_new for u in f.members if u != new}
        nf = f._replace(leader_id=new, altitude_offsets=offs)
        return FormationSet([nf if g.id == fid else g for g in self.formations], self.leader_edges)
