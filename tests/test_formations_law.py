"""Formations of formations (docs/formations.md): the types, the law one level up, its
stability (the cascade is Hurwitz) and the deconfliction between groups.

GIVEN / WHEN / THEN in each test's docstring; randomness from numpy.random.default_rng(seed).
"""

from __future__ import annotations

import pytest

from onboard.core.formations import MAIN, Formation, FormationError, FormationSet
from onboard.core.graph import FormationGraph


def _tri(fid: str, base: int, **kw: object) -> Formation:
    return Formation(fid, (base, base + 1, base + 2), base, **kw)  # type: ignore[arg-type]


def _two() -> FormationSet:
    return FormationSet([_tri("A", 1), _tri("B", 4, follows="A", slot_m=(0.0, 40.0))], [("A", "B")])


def _three() -> FormationSet:
    return FormationSet([_tri("A", 1), _tri("B", 4, follows="A", slot_m=(0.0, 40.0)),
                         _tri("C", 7, follows="A", slot_m=(0.0, 80.0))], [("B", "A"), ("B", "C")])


# ---------------------------------------------------------------- the types

def test_formation_defaults_and_normalisation() -> None:
    """GIVEN a formation with edges=None and offsets as a mapping THEN the graph is complete,
    members sorted, offsets sorted and the leader's d is 0."""
    f = Formation("A", (3, 1, 2), 1, altitude_offsets={3: -5.0, 2: 5.0})
    assert f.members == (1, 2, 3)
    assert f.edges == frozenset({(1, 2), (1, 3), (2, 3)})
    assert f.followers == (2, 3)
    assert f.altitude_offsets == ((2, 5.0), (3, -5.0))
    assert f.offset_of(1) == 0.0 and f.offset_of(3) == -5.0
    assert f.graph() == FormationGraph(1, (1, 2, 3), [(1, 2), (1, 3), (2, 3)])
    g = Formation("B", (4, 5, 6, 7), 4, [(5, 4), (6, 4), (7, 6)], shape="v", altitude_offsets=[(5, 1.0)])
    assert g.edges == frozenset({(4, 5), (4, 6), (6, 7)}) and g.offset_of(7) == 0.0


@pytest.mark.parametrize("kwargs,fid,words", [
    ({"id": "bad id!", "members": (1, 2, 3), "leader_id": 1}, "bad id!", "id must match"),
    ({"id": "x" * 33, "members": (1, 2, 3), "leader_id": 1}, "x" * 33, "id must match"),
    ({"id": "A", "members": (1, 2, 3), "leader_id": 9}, "A", "leader 9"),
    ({"id": "A", "members": (1, 2, 2), "leader_id": 1}, "A", "duplicate members"),
    ({"id": "A", "members": (1, 2, 3), "leader_id": 1, "edges": [(1, 2), (2, 7)]}, "A", "outside the members"),
    ({"id": "A", "members": (1, 2, 3), "leader_id": 1, "edges": [(1, 2), (2, 2)]}, "A", "self loop"),
    ({"id": "A", "members": (1, 2, 3), "leader_id": 1, "edges": [(1, 2)]}, "A", "no spanning tree"),
    ({"id": "A", "members": (1, 2, 3, 4), "leader_id": 1}, "A", "exactly 3 members"),
    ({"id": "A", "members": (1, 2, 3), "leader_id": 1, "shape": "circle"}, "A", "unknown shape"),
    ({"id": "A", "members": (1, 2, 3), "leader_id": 1, "spacing_m": 0.0}, "A", "spacing_m"),
    ({"id": "A", "members": (1, 2, 3), "leader_id": 1, "altitude_offsets": {5: 1.0}}, "A", "not a member"),
    ({"id": "A", "members": (1, 2, 3), "leader_id": 1, "altitude_offsets": {1: 2.0}}, "A", "for the leader"),
    ({"id": "A", "members": (1, 2, 3), "leader_id": 1, "altitude_offsets": [(2, 1.0), (2, 3.0)]}, "A", "twice"),
    ({"id": "A", "members": (1, 2, 3), "leader_id": 1, "altitude_offsets": {2: float("nan")}}, "A", "not finite"),
    ({"id": "A", "members": (1, 2, 3), "leader_id": 1, "follows": "A"}, "A", "cannot follow itself"),
    ({"id": "A", "members": (1, 2, 3), "leader_id": 1, "slot_m": (0.0, 40.0)}, "A", "lead formation"),
    ({"id": "A", "members": (1, 2, 3), "leader_id": 1, "altitude_offset_m": 5.0}, "A", "lead formation"),
])
def test_every_formation_error_names_the_formation(kwargs: dict, fid: str, words: str) -> None:
    """GIVEN an invalid formation WHEN it is built THEN a FormationError (a ValueError) names it."""
    args = dict(kwargs)
    with pytest.raises(FormationError) as ei:
        Formation(args.pop("id"), args.pop("members"), args.pop("leader_id"), args.pop("edges", None), **args)
    assert isinstance(ei.value, ValueError)
    assert ei.value.formation == fid
    assert repr(fid) in str(ei.value) and words in str(ei.value)


@pytest.mark.parametrize("build,fid,words", [
    (lambda: FormationSet([_tri("A", 1), _tri("A", 4)]), "A", "given twice"),
    (lambda: FormationSet([_tri("A", 1), Formation("B", (3, 4, 5), 4)]), "B", "also a member of formation 'A'"),
    (lambda: FormationSet([_tri("A", 1), _tri("B", 4, follows="Z", slot_m=(0, 40))]), "B", "not a formation"),
    (lambda: FormationSet([_tri("A", 1), _tri("B", 4, follows="A", slot_m=(0, 40)),
                           _tri("C", 7, follows="B", slot_m=(0, 40))], [("A", "B"), ("B", "C")]),
     "C", "itself follows 'A'"),
    (lambda: FormationSet([_tri("A", 1), _tri("B", 4)], [("A", "Q")]), "Q", "unknown formation"),
    (lambda: FormationSet([_tri("A", 1), _tri("B", 4)], [("A", "A")]), "A", "self loop"),
    (lambda: FormationSet([_tri("A", 1), _tri("B", 4, follows="A", slot_m=(0, 40))]), "B", "cannot be reached"),
    (lambda: FormationSet([_tri("A", 1), _tri("B", 4, follows="A", slot_m=(0, 40)),
                           _tri("C", 7, follows="A", slot_m=(0, 80))], [("A", "B")]), "C", "cannot be reached"),
])
def test_every_set_error_names_the_formation(build, fid: str, words: str) -> None:  # type: ignore[no-untyped-def]
    """GIVEN an invalid set of formations WHEN it is built THEN a FormationError names the formation at fault."""
    with pytest.raises(FormationError) as ei:
        build()
    assert ei.value.formation == fid
    assert repr(fid) in str(ei.value) and words in str(ei.value), str(ei.value)


def test_a_leaders_graph_without_spanning_tree_is_rejected_naming_every_cut_formation() -> None:
    """GIVEN B and C follow A with only the leader edge B-C WHEN the set is built THEN the error
    names both B and C (neither is reached from A)."""
    with pytest.raises(FormationError, match=r"\['B', 'C'\] cannot be reached from 'A'"):
        FormationSet([_tri("A", 1), _tri("B", 4, follows="A", slot_m=(0, 40)),
                      _tri("C", 7, follows="A", slot_m=(0, 80))], [("B", "C")])


def test_single_is_the_legacy_formation() -> None:
    """GIVEN a legacy graph WHEN FormationSet.single THEN one lead formation MAIN with the same
    ids, leader, edges and offsets, and its graph() equals the input graph."""
    g = FormationGraph(1, (1, 2, 3, 4), [(1, 2), (2, 3), (3, 4)])
    fs = FormationSet.single(g, shape="v", spacing_m=12.0, altitude_offsets={3: 4.0})
    assert fs.is_single and fs.uav_ids == (1, 2, 3, 4)
    f = fs.get(MAIN)
    assert f.graph() == g and f.follows is None and f.spacing_m == 12.0 and f.offset_of(3) == 4.0
    assert fs.groups() == ((MAIN,),) and fs.leaders_graph(MAIN) == FormationGraph(1, (1,), ())
    assert fs.formation_of(4) is f and fs.lead_of(MAIN) is f
    with pytest.raises(FormationError):
        FormationSet.single(FormationGraph(1, (1, 2, 3), [(1, 2)]))


def test_groups_and_leaders_graph() -> None:
    """GIVEN A (lead), B and C following A (edges A-B, B-C) and a lone lead D linked to A
    THEN two groups; the leaders' graph of A's group maps formation ids to leader UAV ids
    and leaves the inter-group edge A-D out."""
    fs = FormationSet([_tri("C", 7, follows="A", slot_m=(0, 80)), _tri("A", 1), _tri("D", 10),
                       _tri("B", 4, follows="A", slot_m=(0, 40))], [("B", "A"), ("C", "B"), ("D", "A")])
    assert [f.id for f in fs.formations] == ["A", "B", "C", "D"]
    assert fs.leader_edges == frozenset({("A", "B"), ("B", "C"), ("A", "D")})
    assert fs.groups() == (("A", "B", "C"), ("D",))
    assert fs.group_of("C") == ("A", "B", "C") and fs.group_of("D") == ("D",)
    assert fs.lead_of("C").id == "A" and fs.formation_of(8).id == "C"
    assert not fs.is_single and fs.uav_ids == tuple(range(1, 13))
    assert fs.leaders_graph("A") == FormationGraph(1, (1, 4, 7), [(1, 4), (4, 7)])
    assert fs.leaders_graph("D") == FormationGraph(10, (10,), ())
    with pytest.raises(FormationError, match=r"'B'.*not a lead formation"):
        fs.leaders_graph("B")
    with pytest.raises(FormationError, match="'Z'"):
        fs.get("Z")
    with pytest.raises(FormationError, match="UAV 99"):
        fs.formation_of(99)


def test_with_leader_keeps_the_altitude_shape_and_the_group_place() -> None:
    """GIVEN B (4 leads, d_5 = 3, d_6 = -2) following A WHEN 5 succeeds 4 THEN offsets are
    re-referenced to 5 (d_4 = -3, d_6 = -5), slot and D_F are kept; a non-member is refused."""
    fs = FormationSet([_tri("A", 1), _tri("B", 4, follows="A", slot_m=(0, 40), altitude_offset_m=5.0,
                                          altitude_offsets={5: 3.0, 6: -2.0})], [("A", "B")])
    ns = fs.with_leader("B", 5)
    b = ns.get("B")
    assert b.leader_id == 5 and b.altitude_offsets == ((4, -3.0), (6, -5.0))
    assert b.slot_m == (0.0, 40.0) and b.altitude_offset_m == 5.0 and b.follows == "A"
    assert ns.leaders_graph("A") == FormationGraph(1, (1, 5), [(1, 5)])
    assert fs.with_leader("B", 4) is fs
    with pytest.raises(FormationError, match=r"'B'.*new leader 1"):
        fs.with_leader("B", 1)
