"""Random formation graphs for the tests of the graph, consensus and analysis code."""

from __future__ import annotations

import numpy as np

from onboard.core.graph import FormationGraph


def random_connected_graph(rng: np.random.Generator, n_followers: int, *, leader_id: int = 1, p_extra: float = 0.3) -> FormationGraph:
    """A random graph on ids leader_id.. with a spanning tree rooted at the leader.

    Each new UAV attaches to a uniformly chosen earlier one (random tree), then every
    other pair is linked with probability p_extra.
    """
    ids = list(range(leader_id, leader_id + n_followers + 1))
    edges = {(ids[int(rng.integers(0, k))], ids[k]) for k in range(1, len(ids))}
    for a in range(len(ids)):
        for b in range(a + 1, len(ids)):
            if rng.random() < p_extra:
                edges.add((ids[a], ids[b]))
    return FormationGraph(leader_id, ids, edges)
