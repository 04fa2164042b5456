"""The formation's communication graph: who exchanges consensus states with whom.

Edges are bidirectional (Assumption 1 of the paper), so a_ij = a_ji in {0, 1} and
a_ii = 0. The leader is the UAV the paper numbers N+1; here it is any id. No frame: this
module is pure topology.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np


@functools.lru_cache(maxsize=64)
def _adjacency(uav_ids: tuple[int, ...], edges: frozenset[tuple[int, int]]) -> dict[int, tuple[int, ...]]:
    """Sorted neighbours of every id (computed once per graph)."""
    acc: dict[int, list[int]] = {u: [] for u in uav_ids}
    for a, b in edges:
        acc[a].append(b)
        acc[b].append(a)
    return {u: tuple(sorted(v)) for u, v in acc.items()}


def _edge(i: int, j: int) -> tuple[int, int]:
    return (i, j) if i < j else (j, i)


@dataclass(frozen=True, slots=True, init=False)
class FormationGraph:
    """Undirected (bidirectional) graph of the formation with a distinguished leader.

    leader_id: the UAV every follower tracks (Eq. 18's UAV N+1); uav_ids: every UAV,
    leader included, stored sorted; edges: bidirectional links, stored once each as
    (smaller id, larger id). Raises ValueError on self loops, edges naming unknown ids,
    duplicate ids, or a leader that is not among the ids.
    """

    leader_id: int
    uav_ids: tuple[int, ...]
    edges: frozenset[tuple[int, int]]

    def __init__(self, leader_id: int, uav_ids: Iterable[int], edges: Iterable[tuple[int, int]]) -> None:
        ids_list = [int(u) for u in uav_ids]
        ids = tuple(sorted(ids_list))
        if len(set(ids)) != len(ids):
            dup = sorted({u for u in ids if ids_list.count(u) > 1})
            raise ValueError(f"FormationGraph: duplicate UAV ids {dup}")
        if not ids:
            raise ValueError("FormationGraph: no UAV ids given")
        if int(leader_id) not in ids:
            raise ValueError(f"FormationGraph: leader id {leader_id} is not among the UAV ids {list(ids)}")
        known = set(ids)
        norm: set[tuple[int, int]] = set()
        for e in edges:
            i, j = (int(e[0]), int(e[1]))
            if i == j:
                raise ValueError(f"FormationGraph: self loop on UAV {i} (a_ii must be 0)")
            unknown = [u for u in (i, j) if u not in known]
            if unknown:
                raise ValueError(f"FormationGraph: edge ({i}, {j}) names unknown UAV id(s) {unknown}")
            norm.add(_edge(i, j))
        object.__setattr__(self, "leader_id", int(leader_id))
        object.__setattr__(self, "uav_ids", ids)
        object.__setattr__(self, "edges", frozenset(norm))

    @classmethod
    def complete(cls, ids: Iterable[int], leader_id: int) -> FormationGraph:
        """Every UAV linked to every other (the paper's three-UAV topology)."""
        ids_t = tuple(ids)
        edges = [(i, j) for k, i in enumerate(ids_t) for j in ids_t[k + 1 :]]
        return cls(leader_id, ids_t, edges)

    @property
    def followers(self) -> tuple[int, ...]:
        """Every id except the leader's, sorted (the row order of M, Eq. 25)."""
        return tuple(u for u in self.uav_ids if u != self.leader_id)

    def _check(self, uav_id: int) -> None:
        if uav_id not in _adjacency(self.uav_ids, self.edges):
            raise ValueError(f"FormationGraph: unknown UAV id {uav_id} (ids {list(self.uav_ids)})")

    def neighbours(self, i: int) -> tuple[int, ...]:
        """Sorted ids j with a_ij = 1 (the leader among them when linked)."""
        adj = _adjacency(self.uav_ids, self.edges)  # one cache look-up (not _check's too): every tick
        if i not in adj:
            self._check(i)  # raises
        return adj[i]

    def a(self, i: int, j: int) -> int:
        """Adjacency a_ij of Eq. 18: 1 when i and j exchange states, else 0 (a_ii = 0)."""
        self._check(i)
        self._check(j)
        return 1 if i != j and _edge(i, j) in self.edges else 0

    def adjacency(self, order: Iterable[int] | None = None) -> np.ndarray:
        """Symmetric 0/1 matrix [a_ij] in the given id order (default: uav_ids)."""
        ids = tuple(order) if order is not None else self.uav_ids
        for u in ids:
            self._check(u)
        return np.array([[float(self.a(i, j)) for j in ids] for i in ids])

    def reachable_from_leader(self) -> frozenset[int]:
        """Ids with a path to the leader (the leader included)."""
        seen = {self.leader_id}
        frontier = [self.leader_id]
        while frontier:
            u = frontier.pop()
            for v in self.neighbours(u):
                if v not in seen:
                    seen.add(v)
                    frontier.append(v)
        return frozenset(seen)

    def has_spanning_tree_from_leader(self) -> bool:
        """True when every UAV has a path to the leader (then M of Eq. 25 is positive definite)."""
        return len(self.reachable_from_leader()) == len(self.uav_ids)

    def without(self, uav_id: int, *, new_leader_id: int | None = None) -> FormationGraph:
        """The graph after `uav_id` is lost: the UAV and its links removed.

        Losing the leader hands the lead to `new_leader_id`, or by default to the lowest
        remaining id (the brief's deterministic succession rule). Losing the last UAV
        raises ValueError.
        """
        self._check(uav_id)
        rest = tuple(u for u in self.uav_ids if u != uav_id)
        if not rest:
            raise ValueError(f"FormationGraph: removing UAV {uav_id} leaves no UAV")
        if uav_id == self.leader_id:
            leader = min(rest) if new_leader_id is None else new_leader_id
        else:
            leader = self.leader_id
        edges = [e for e in self.edges if uav_id not in e]
        return FormationGraph(leader, rest, edges)
