"""FormationGraph: topology queries, validation, loss of a UAV."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.core.graph import FormationGraph
from tests.helpers_graph import random_connected_graph


def test_complete_graph_of_the_paper():
    """GIVEN the paper's three UAVs, all linked, leader 1
    WHEN the graph is queried
    THEN followers, neighbours and a_ij are those of the complete graph."""
    g = FormationGraph.complete([3, 1, 2], leader_id=1)
    assert g.uav_ids == (1, 2, 3)
    assert g.followers == (2, 3)
    assert g.neighbours(2) == (1, 3)
    assert g.neighbours(1) == (2, 3)
    assert g.a(2, 3) == 1 and g.a(3, 2) == 1 and g.a(2, 2) == 0
    assert g.has_spanning_tree_from_leader()
    np.testing.assert_array_equal(g.adjacency(), np.ones((3, 3)) - np.eye(3))


def test_edges_are_bidirectional_and_deduplicated():
    """GIVEN edges given in both directions and twice
    WHEN the graph is built
    THEN each link is stored once and a is symmetric."""
    g = FormationGraph(1, [1, 2, 3], [(2, 1), (1, 2), (3, 2)])
    assert g.edges == frozenset({(1, 2), (2, 3)})
    assert g.a(1, 2) == g.a(2, 1) == 1
    assert g.a(1, 3) == 0
    assert g.neighbours(3) == (2,)


@pytest.mark.parametrize(
    ("leader", "ids", "edges", "match"),
    [
        (1, [1, 2, 3], [(2, 2)], "self loop"),
        (1, [1, 2, 3], [(1, 4)], "unknown"),
        (7, [1, 2, 3], [(1, 2)], "leader id 7"),
        (1, [1, 2, 2], [(1, 2)], "duplicate"),
        (1, [], [], "no UAV"),
    ],
)
def test_validation_names_the_problem(leader, ids, edges, match):
    """GIVEN an invalid topology WHEN a graph is built THEN ValueError says what is wrong."""
    with pytest.raises(ValueError, match=match):
        FormationGraph(leader, ids, edges)


def test_unknown_id_in_query_raises():
    """GIVEN a graph WHEN asked about an id it does not have THEN ValueError."""
    g = FormationGraph.complete([1, 2], leader_id=1)
    with pytest.raises(ValueError, match="unknown UAV id 9"):
        g.neighbours(9)
    with pytest.raises(ValueError, match="unknown"):
        g.without(9)


def test_without_a_follower_drops_its_links():
    """GIVEN a chain 1-2-3 (leader 1)
    WHEN follower 2 is lost
    THEN 3 has no path to the leader any more."""
    g = FormationGraph(1, [1, 2, 3], [(1, 2), (2, 3)])
    assert g.has_spanning_tree_from_leader()
    h = g.without(2)
    assert h.uav_ids == (1, 3)
    assert h.edges == frozenset()
    assert h.leader_id == 1
    assert not h.has_spanning_tree_from_leader()
    assert h.reachable_from_leader() == frozenset({1})


def test_without_the_leader_hands_lead_to_lowest_id():
    """GIVEN the complete graph on 1..4 with leader 1
    WHEN the leader is lost
    THEN the lowest remaining id (2) leads, unless another is named."""
    g = FormationGraph.complete([1, 2, 3, 4], leader_id=1)
    h = g.without(1)
    assert h.leader_id == 2 and h.followers == (3, 4)
    assert h.has_spanning_tree_from_leader()
    assert g.without(1, new_leader_id=4).leader_id == 4
    with pytest.raises(ValueError, match="leaves no UAV"):
        FormationGraph(1, [1], []).without(1)


def test_random_graphs_have_spanning_tree():
    """GIVEN random graphs grown as a tree from the leader (seeded)
    WHEN checked
    THEN every one has a spanning tree rooted at the leader."""
    rng = np.random.default_rng(20180814)
    for n in range(1, 21):
        g = random_connected_graph(rng, n, p_extra=0.1)
        assert g.has_spanning_tree_from_leader()
        assert len(g.followers) == n
