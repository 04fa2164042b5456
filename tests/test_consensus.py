"""Consensus law of Eqs. 18-19: known answers and the vectorised form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.core.analysis import m_matrix
from onboard.core.consensus import consensus_accel, consensus_accel_all
from tests.helpers_graph import random_connected_graph

G0, G1 = 1.5, 3.0


def test_known_answer_by_hand():
    """GIVEN follower i at 601.2 m, 0.5 m/s, offset +1 m, linked to the leader (600 m,
    0 m/s) and to j (598.8 m, -0.2 m/s, offset -1 m)
    WHEN Eq. 18 is evaluated with gamma0 = 1.5, gamma1 = 3
    THEN f = -[1.5*0.2 + 3*0.5] - [1.5*0.4 + 3*0.7] = -1.8 - 2.7 = -4.5 m/s^2."""
    f = consensus_accel(
        h_m=601.2, vh_mps=0.5, d_m=1.0,
        neighbours=[(600.0, 0.0, 0.0), (598.8, -0.2, -1.0)],
        gamma0=G0, gamma1=G1,
    )
    np.testing.assert_allclose(f, -4.5, rtol=0, atol=1e-12)


def test_paper_initial_state():
    """GIVEN the paper's start (leader 600, followers 601.2 / 598.8, at rest, d = 0)
    WHEN follower 2's law is evaluated
    THEN f = -1.5 (1.2 + 2.4) = -5.4 m/s^2."""
    f = consensus_accel(h_m=601.2, vh_mps=0.0, d_m=0.0, neighbours=[(600.0, 0.0, 0.0), (598.8, 0.0, 0.0)], gamma0=G0, gamma1=G1)
    np.testing.assert_allclose(f, -5.4, atol=1e-12)


def test_no_neighbours_and_consensus_give_zero():
    """GIVEN no neighbours, or every neighbour at its offset-consistent state
    WHEN evaluated THEN the formation term is zero."""
    assert consensus_accel(h_m=1.0, vh_mps=2.0, d_m=0.0, neighbours=[], gamma0=G0, gamma1=G1) == 0.0
    f = consensus_accel(h_m=605.0, vh_mps=1.0, d_m=5.0, neighbours=[(600.0, 1.0, 0.0), (597.0, 1.0, -3.0)], gamma0=G0, gamma1=G1)
    np.testing.assert_allclose(f, 0.0, atol=1e-12)


def test_non_finite_input_raises():
    """GIVEN a NaN neighbour state WHEN evaluated THEN ValueError."""
    with pytest.raises(ValueError, match="non-finite"):
        consensus_accel(h_m=0.0, vh_mps=0.0, d_m=0.0, neighbours=[(math.nan, 0.0, 0.0)], gamma0=G0, gamma1=G1)
    with pytest.raises(ValueError, match="non-finite"):
        consensus_accel_all(np.array([math.inf]), np.zeros(1), np.zeros(1), np.zeros((1, 1)), 0.0, 0.0, np.ones(1), gamma0=G0, gamma1=G1)


def test_vectorised_matches_scalar_on_random_graphs():
    """GIVEN random connected graphs and states (seeded)
    WHEN the vectorised law is evaluated
    THEN it equals the scalar law per follower and -g0 (M e) - g1 (M e') (Eq. 24)."""
    rng = np.random.default_rng(7)
    for n in (1, 2, 5, 12):
        g = random_connected_graph(rng, n)
        f_ids = g.followers
        h = 600.0 + rng.normal(0, 3, n)
        vh = rng.normal(0, 1, n)
        d = rng.normal(0, 2, n)
        h_l, vh_l = 600.0 + rng.normal(), rng.normal()
        A = g.adjacency(f_ids)
        b = np.array([g.a(i, g.leader_id) for i in f_ids], dtype=float)
        out = consensus_accel_all(h, vh, d, A, h_l, vh_l, b, gamma0=G0, gamma1=G1)
        state = {g.leader_id: (h_l, vh_l, 0.0)} | {u: (h[k], vh[k], d[k]) for k, u in enumerate(f_ids)}
        for k, u in enumerate(f_ids):
            ref = consensus_accel(h_m=h[k], vh_mps=vh[k], d_m=d[k], neighbours=[state[j] for j in g.neighbours(u)], gamma0=G0, gamma1=G1)
            np.testing.assert_allclose(out[k], ref, rtol=1e-12, atol=1e-9)
        M = m_matrix(g)
        np.testing.assert_allclose(out, -G0 * M @ (h - d - h_l) - G1 * M @ (vh - vh_l), rtol=1e-10, atol=1e-9)


def test_vectorised_shape_mismatch_raises():
    """GIVEN an adjacency of the wrong size WHEN evaluated THEN ValueError."""
    with pytest.raises(ValueError, match="shapes"):
        consensus_accel_all(np.zeros(2), np.zeros(2), np.zeros(2), np.zeros((3, 3)), 0.0, 0.0, np.ones(2), gamma0=G0, gamma1=G1)
