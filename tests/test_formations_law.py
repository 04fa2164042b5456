"""Formations of formations (docs/formations.md): the types, the law one level up, its
stability (the cascade is Hurwitz) and the deconfliction between groups.

GIVEN / WHEN / THEN in each test's docstring; randomness from numpy.random.default_rng(seed).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from onboard.core.analysis import closed_loop_matrix, m_matrix
from onboard.core.consensus import consensus_accel_all
from onboard.core.formations import (
    MAIN,
    Deconflictor,
    Formation,
    FormationError,
    FormationSet,
    cascade_matrix,
    closest_approach,
    group_radius_m,
    is_hurwitz,
    law_terms,
    target_offset_m,
    vertical_accels,
)
from onboard.core.graph import FormationGraph
from onboard.core.slots import slot_offset

G0, G1 = 0.5, 1.2  # consensus gains (1/s^2, 1/s) of the hand-computed cases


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
    with pytest.raises(AttributeError, match="immutable"):
        fs.leader_edges = frozenset()  # type: ignore[misc]
    with pytest.raises(FormationError, match=r"'B'.*new leader 1"):
        fs.with_leader("B", 1)


# ---------------------------------------------------------------- the law one level up

def _offset_three() -> FormationSet:
    return FormationSet([_tri("A", 1, altitude_offsets={2: 2.0}),
                         _tri("B", 4, follows="A", slot_m=(0.0, 40.0), altitude_offset_m=5.0,
                              altitude_offsets={5: 3.0}),
                         _tri("C", 7, follows="A", slot_m=(0.0, 80.0), altitude_offset_m=-5.0)],
                        [("A", "B"), ("B", "C")])


def test_law_terms_of_every_role() -> None:
    """GIVEN A leads, B and C follow (leader edges A-B, B-C; D_B = 5, D_C = -5; d_2 = 2, d_5 = 3)
    THEN the lead leader has no terms; a follower sums over its formation's graph with d_j
    relative to its own leader; a following leader sums over the leaders' graph with D_G,
    the lead leader at 0; the slots are slot_offset by rank and slot_m."""
    fs = _offset_three()
    assert law_terms(fs, 1) is None
    t2 = law_terms(fs, 2)
    assert t2 is not None and t2.level == "follower" and t2.leader_id == 1 and t2.d_m == 2.0
    assert t2.neighbours == ((1, 0.0), (3, 0.0)) and t2.slot_reference == (1, slot_offset(0, 10.0))
    t6 = law_terms(fs, 6)
    assert t6 is not None and t6.leader_id == 4 and t6.neighbours == ((4, 0.0), (5, 3.0))
    assert t6.slot_m == slot_offset(1, 10.0)
    t4 = law_terms(fs, 4)
    assert t4 is not None and t4.level == "leader" and t4.leader_id == 1 and t4.d_m == 5.0
    assert t4.neighbours == ((1, 0.0), (7, -5.0)) and t4.slot_reference == (1, (0.0, 40.0))
    t7 = law_terms(fs, 7)
    assert t7 is not None and t7.leader_id == 1 and t7.neighbours == ((4, 5.0),) and t7.slot_m == (0.0, 80.0)
    assert [target_offset_m(fs, u) for u in (1, 2, 4, 5, 7, 8)] == [0.0, 2.0, 5.0, 8.0, -5.0, -5.0]


def test_following_leaders_acceleration_known_answer() -> None:
    """GIVEN the set above, h1 = 100, h4 = 105 (vh 1), h7 = 96 (vh -0.5), h5 = 107, h6 = 104 (vh 0.5),
    gamma0 = 0.5, gamma1 = 1.2
    WHEN vertical_accels
    THEN by hand (hh = h - D or h - d):
      UAV 4 (hh 100): vs 1 (hh 100): 0.5*0 + 1.2*(1-0) = 1.2; vs 7 (hh 101): 0.5*(-1) + 1.2*1.5 = 1.3 -> -2.5
      UAV 7 (hh 101): vs 4: 0.5*1 + 1.2*(-1.5) = -1.3 -> +1.3
      UAV 5 (hh 104): vs 4 (hh 105): 0.5*(-1) + 1.2*(-1) = -1.7; vs 6 (hh 104): 1.2*(-0.5) = -0.6 -> +2.3
      UAV 1 (lead leader): 0."""
    fs = _offset_three()
    h = dict.fromkeys(fs.uav_ids, 100.0) | {4: 105.0, 7: 96.0, 5: 107.0, 6: 104.0, 2: 102.0, 8: 96.0, 9: 96.0}
    vh = dict.fromkeys(fs.uav_ids, 0.0) | {4: 1.0, 7: -0.5, 6: 0.5, 8: -0.5, 9: -0.5}
    a = vertical_accels(fs, h, vh, G0, G1)
    assert_allclose([a[1], a[4], a[7], a[5]], [0.0, -2.5, 1.3, 2.3], atol=1e-12)
    assert_allclose([a[2], a[3], a[8], a[9]], [0.0, 0.0, 0.0, 0.0], atol=1e-12)  # at their targets


def test_single_formation_law_is_the_papers() -> None:
    """GIVEN a single formation (a path graph with offsets) THEN vertical_accels equals Eq. 26
    (consensus_accel_all) and the cascade equals Eq. 27's matrix from M (Eq. 25)."""
    g = FormationGraph(1, (1, 2, 3, 4, 5), [(1, 2), (2, 3), (3, 4), (1, 5), (4, 5)])
    d = {2: 3.0, 3: -2.0, 4: 1.0, 5: 0.5}
    fs = FormationSet.single(g, shape="v", altitude_offsets=d)
    rng = np.random.default_rng(7)
    h = {u: 100.0 + rng.normal(0, 5) for u in g.uav_ids}
    vh = {u: rng.normal(0, 1) for u in g.uav_ids}
    a = vertical_accels(fs, h, vh, G0, G1)
    f = g.followers
    ref = consensus_accel_all(np.array([h[u] for u in f]), np.array([vh[u] for u in f]),
                              np.array([d[u] for u in f]), g.adjacency(f), h[1], vh[1],
                              np.array([float(g.a(u, 1)) for u in f]), gamma0=G0, gamma1=G1)
    assert_allclose([a[u] for u in f], ref, atol=1e-12)
    A, order = cascade_matrix(fs, G0, G1)
    assert order == f
    assert_allclose(A, closed_loop_matrix(m_matrix(g), gamma0=G0, gamma1=G1), atol=1e-12)


def _analytic_cascade(fs: FormationSet, order: tuple[int, ...], g0: float, g1: float) -> np.ndarray:
    """The block lower triangular form from M matrices (Eq. 25-27 per block): every leaders'
    level and every formation's followers get Eq. 27's block with their own M; a follower
    linked to a following leader l_F is driven by +gamma0 b_i e_lF + gamma1 b_i e_lF'."""
    n = len(order)
    idx = {u: k for k, u in enumerate(order)}
    A = np.zeros((2 * n, 2 * n))

    def put(graph: FormationGraph) -> None:
        rows = [idx[u] for u in graph.followers]
        if not rows:  # a formation of one UAV, a group of one formation
            return
        blk = closed_loop_matrix(m_matrix(graph), gamma0=g0, gamma1=g1)
        cols = rows + [n + r for r in rows]
        A[np.ix_(cols, cols)] = blk
        if graph.leader_id in idx:  # driven by a following leader's error
            lk = idx[graph.leader_id]
            for r, u in zip(rows, graph.followers, strict=True):
                b = graph.a(u, graph.leader_id)
                A[n + r, lk] += g0 * b
                A[n + r, n + lk] += g1 * b

    for group in fs.groups():
        put(fs.leaders_graph(group[0]))
        for fid in group:
            put(fs.get(fid).graph())
    return A


def test_cascade_equals_the_block_triangular_form_of_the_m_matrices() -> None:
    """GIVEN three triangles (B, C follow A; A-B, B-C) WHEN the cascade is linearised from the
    code THEN it equals the analytic block lower triangular matrix, and its eigenvalues are the
    union of the blocks' (Eq. 27 per block)."""
    fs = _offset_three()
    A, order = cascade_matrix(fs, G0, G1)
    assert order == (4, 7, 2, 3, 5, 6, 8, 9)
    assert_allclose(A, _analytic_cascade(fs, order, G0, G1), atol=1e-12)
    blocks = [fs.leaders_graph("A")] + [fs.get(x).graph() for x in "ABC"]
    eig_blocks = np.concatenate([np.linalg.eigvals(closed_loop_matrix(m_matrix(g), gamma0=G0, gamma1=G1))
                                 for g in blocks])
    def key(z: np.ndarray) -> np.ndarray:
        return z[np.lexsort((np.round(z.imag, 6), np.round(z.real, 6)))]
    assert_allclose(key(np.linalg.eigvals(A)), key(eig_blocks), atol=1e-6)


@pytest.mark.parametrize("build", [_two, _three], ids=["two_side_by_side", "three_C_through_B"])
def test_cascade_is_hurwitz_for_the_shipped_shapes(build) -> None:  # type: ignore[no-untyped-def]
    """GIVEN two triangles side by side, or three with C reached only through B THEN the
    linearised closed loop is Hurwitz (for several gain pairs)."""
    fs = build()
    for g0, g1 in ((G0, G1), (0.1, 0.3), (2.0, 2.0)):
        A, _ = cascade_matrix(fs, g0, g1)
        assert is_hurwitz(A)
        assert np.max(np.linalg.eigvals(A).real) < -1e-3


def _random_set(rng: np.random.Generator) -> FormationSet:
    """Random valid set: 1-2 groups of 1-3 formations of 2-6 UAVs, random spanning trees plus
    extra edges, random offsets and slots, and a leader edge between the groups."""
    formations: list[Formation] = []
    leader_edges: list[tuple[str, str]] = []
    next_id = 1
    for gi in range(int(rng.integers(1, 3))):
        fids = [f"G{gi}F{k}" for k in range(int(rng.integers(1, 4)))]
        for k, fid in enumerate(fids):
            n = int(rng.integers(2, 7))
            mem = list(range(next_id, next_id + n))
            next_id += n
            perm = [int(x) for x in rng.permutation(mem)]
            edges = {(perm[i], perm[int(rng.integers(0, i))]) for i in range(1, n)}  # spanning tree
            edges |= {(a, b) for a in mem for b in mem if a < b and rng.random() < 0.3}
            leader = perm[int(rng.integers(0, n))]
            offs = {u: float(rng.normal(0, 5)) for u in mem if u != leader and rng.random() < 0.5}
            kw: dict = {"follows": fids[0], "slot_m": (float(rng.normal(0, 30)), 40.0 * k),
                        "altitude_offset_m": float(rng.normal(0, 5))} if k else {}
            formations.append(Formation(fid, mem, leader, edges, shape="triangle" if n == 3 else "v",
                                        altitude_offsets=offs, **kw))
        for i in range(1, len(fids)):  # the leaders' spanning tree plus extras
            leader_edges.append((fids[i], fids[int(rng.integers(0, i))]))
            leader_edges += [(fids[i], fids[j]) for j in range(i) if rng.random() < 0.3]
    if gi == 1:
        leader_edges.append(("G0F0", "G1F0"))  # between groups: no consensus
    return FormationSet(formations, leader_edges)


def test_cascade_is_hurwitz_for_50_random_valid_sets() -> None:
    """GIVEN 50 random valid formation sets (seed 16) and random positive gains THEN every
    linearised closed loop is Hurwitz and equals the analytic block form."""
    rng = np.random.default_rng(16)
    worst = -math.inf
    for _ in range(50):
        fs = _random_set(rng)
        g0, g1 = float(rng.uniform(0.05, 3.0)), float(rng.uniform(0.1, 3.0))
        A, order = cascade_matrix(fs, g0, g1)
        assert_allclose(A, _analytic_cascade(fs, order, g0, g1), atol=1e-12)
        assert is_hurwitz(A), fs
        worst = max(worst, float(np.max(np.linalg.eigvals(A).real)))
    assert worst < 0.0


def test_a_disconnected_follower_gives_a_zero_eigenvalue() -> None:
    """GIVEN two side-by-side triangles whose B follower 6 has lost every link (validation
    bypassed on purpose: the loader refuses this graph) THEN the cascade has an eigenvalue
    at 0 and is_hurwitz is False: the stability test can fail. The same with B cut from the
    leaders' graph."""
    fs = _two()
    object.__setattr__(fs.get("B"), "edges", frozenset({(4, 5)}))
    A, _ = cascade_matrix(fs, G0, G1)
    eig = np.linalg.eigvals(A)
    assert np.min(np.abs(eig)) < 1e-9
    assert not is_hurwitz(A)
    fs2 = _two()
    object.__setattr__(fs2, "leader_edges", frozenset())
    assert not is_hurwitz(cascade_matrix(fs2, G0, G1)[0])


# ---------------------------------------------------------------- deconfliction

V = 56.0  # m/s, each formation's ground speed


def test_closest_approach() -> None:
    """GIVEN head-on, diverging and parallel pairs THEN t_cpa and d_cpa by hand."""
    assert_allclose(closest_approach((0, 0), (V, 0), (1120, 10), (-V, 0)), (10.0, 10.0))
    assert closest_approach((0, 0), (-V, 0), (100, 0), (V, 0)) == (0.0, 100.0)  # diverging
    assert closest_approach((0, 0), (V, 0), (0, 50), (V, 0)) == (0.0, 50.0)  # same velocity
    assert_allclose(closest_approach((-1000, 0), (V, 0), (0, -1000), (0, V)), (1000 / V, 0.0), atol=1e-9)


def test_group_radius_covers_every_slot() -> None:
    """GIVEN one triangle of spacing 10 THEN r = 10 (its slots at 10 m); GIVEN B 40 m right of A
    THEN r = |(0, 40) + slot 0| = |(-8.66, 45)|."""
    assert_allclose(group_radius_m(FormationSet([_tri("A", 1)]), "A"), 10.0)
    assert_allclose(group_radius_m(_two(), "A"), math.hypot(10 * math.cos(math.radians(30)), 45.0))
    with pytest.raises(FormationError, match="'B'"):
        group_radius_m(_two(), "B")


def _fly(dc: Deconflictor, a0, va, b0, vb, t_end: float, dt: float = 0.5):  # type: ignore[no-untyped-def]
    """Constant-velocity lead leaders A and B; the (t, adjustments, t_cpa) of every step."""
    out = []
    for k in range(int(t_end / dt) + 1):
        t = k * dt
        pa = (a0[0] + va[0] * t, a0[1] + va[1] * t)
        pb = (b0[0] + vb[0] * t, b0[1] + vb[1] * t)
        adj = dc.update(t, {"A": (*pa, 100.0, *va), "B": (*pb, 100.0, *vb)})
        out.append((t, adj, closest_approach(pa, va, pb, vb)))
    return out


def _two_leads() -> FormationSet:
    return FormationSet([_tri("A", 1), _tri("B", 4)], [("A", "B")])


@pytest.mark.parametrize("b0,vb,t_cpa", [((6000.0, 0.0), (-V, 0.0), 6000 / (2 * V)),
                                         ((0.0, -4000.0), (0.0, V), 4000 / V)],
                         ids=["head_on", "crossing_90deg"])
def test_converging_groups_take_layers_well_before_the_cpa(b0, vb, t_cpa: float) -> None:  # type: ignore[no-untyped-def]
    """GIVEN A flying east at 56 m/s from the origin (crossing: from (-4000, 0)) and B head-on
    or crossing at 90 degrees, both at 56 m/s, aimed at the same point
    WHEN every lead leader runs the deconflictor
    THEN A (lower id) climbs +7.5 m and B descends -7.5 m from 40 s before the CPA on (30 s
    at least), the advisory holds through the pass and ends once the discs are clear."""
    a0 = (0.0, 0.0) if vb[0] else (-4000.0, 0.0)
    dc = Deconflictor.for_set(_two_leads())
    steps = _fly(dc, a0, (V, 0.0), b0, vb, t_cpa + 20.0)
    start = next(t for t, adj, _ in steps if adj["A"] != 0.0)
    assert t_cpa - start >= 30.0
    during = [adj for t, adj, _ in steps if start <= t <= t_cpa + 0.1]
    assert all(adj == {"A": 7.5, "B": -7.5} for adj in during)
    assert steps[-1][1] == {"A": 0.0, "B": 0.0} and not dc.active


def test_parallel_groups_far_apart_take_no_layers() -> None:
    """GIVEN A and B flying east side by side 500 m apart THEN no resolution, ever."""
    dc = Deconflictor.for_set(_two_leads())
    steps = _fly(dc, (0.0, 0.0), (V, 0.0), (0.0, 500.0), (V, 0.0), 120.0)
    assert all(adj == {"A": 0.0, "B": 0.0} for _, adj, _ in steps)


def test_hysteresis_keeps_the_resolution_until_the_pass_is_behind() -> None:
    """GIVEN a head-on conflict under resolution
    WHEN B's prediction clears before the pass (it turns to a 60 m miss, above the 27 m needed)
    THEN the resolution is kept until the CPA has passed and the discs are apart; a pair that
    passes with a 10 m miss keeps it while t_cpa == 0 but the discs still overlap."""
    dc = Deconflictor.for_set(_two_leads())
    sep = 2 * 10.0 + dc.margin_m
    assert dc.update(0.0, {"A": (0, 0, 100, V, 0), "B": (3000, 0, 100, -V, 0)}) == {"A": 7.5, "B": -7.5}
    # B now offset 60 m sideways: predicted miss 60 m > sep, CPA still ahead
    t_cpa, d_cpa = closest_approach((560, 0), (V, 0), (2440, 60), (-V, 0))
    assert d_cpa > sep and t_cpa > 0
    assert dc.update(10.0, {"A": (560, 0, 100, V, 0), "B": (2440, 60, 100, -V, 0)}) == {"A": 7.5, "B": -7.5}
    # passed (t_cpa == 0), discs apart: released
    assert dc.update(30.0, {"A": (1680, 0, 100, V, 0), "B": (1320, 60, 100, -V, 0)}) == {"A": 0.0, "B": 0.0}
    # a 10 m miss: just after the pass, t_cpa == 0 but 10.5 m < sep apart: kept
    dc2 = Deconflictor.for_set(_two_leads())
    dc2.update(0.0, {"A": (0, 0, 100, V, 0), "B": (1120, 10, 100, -V, 0)})
    p = dc2.update(10.01, {"A": (V * 10.01, 0, 100, V, 0), "B": (1120 - V * 10.01, 10, 100, -V, 0)})
    assert closest_approach((V * 10.01, 0), (V, 0), (1120 - V * 10.01, 10), (-V, 0))[0] == 0.0
    assert p == {"A": 7.5, "B": -7.5}
    assert dc2.update(11.0, {"A": (V * 11, 0, 100, V, 0), "B": (1120 - V * 11, 10, 100, -V, 0)})["A"] == 0.0


def test_every_lead_leader_computes_the_same_layers() -> None:
    """GIVEN three lead formations converging on one point and two deconflictors fed the same
    states in a different dict order THEN identical adjustments every step; with all three in
    conflict the layers are A +7.5, B 0 (climb and descent combine), C -7.5."""
    fs = FormationSet([_tri("A", 1), _tri("B", 4), _tri("C", 7)])
    d1, d2 = Deconflictor.for_set(fs), Deconflictor.for_set(fs)
    rng = np.random.default_rng(3)
    starts = {"A": ((-3000.0, 0.0), (V, 0.0)), "B": ((0.0, -3000.0), (0.0, V)), "C": ((3000.0, 0.0), (-V, 0.0))}
    seen_three = False
    for k in range(140):
        t = 0.5 * k
        st = {f: (p[0] + v[0] * t + rng.normal(0, 1), p[1] + v[1] * t, 100.0, *v) for f, (p, v) in starts.items()}
        r1 = d1.update(t, st)
        r2 = d2.update(t, dict(reversed(list(st.items()))))
        assert r1 == r2
        seen_three |= r1 == {"A": 7.5, "B": 0.0, "C": -7.5}
    assert seen_three


def test_deconflictor_refuses_bad_input() -> None:
    """GIVEN a deconflictor THEN an unknown formation, a non-finite state and time going back are refused."""
    dc = Deconflictor.for_set(_two_leads())
    with pytest.raises(FormationError, match="'Z'"):
        dc.update(0.0, {"Z": (0, 0, 0, 0, 0)})
    with pytest.raises(ValueError, match="finite"):
        dc.update(0.0, {"A": (0, float("nan"), 0, 0, 0)})
    dc.update(5.0, {"A": (0, 0, 0, 0, 0)})
    with pytest.raises(ValueError, match="before"):
        dc.update(4.0, {"A": (0, 0, 0, 0, 0)})
