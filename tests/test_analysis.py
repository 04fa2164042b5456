"""Eqs. 25-28: M, the closed loop of Eq. 27, the Lyapunov function."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.core.analysis import (
    closed_loop_eigenvalues,
    closed_loop_matrix,
    is_hurwitz,
    lyapunov_v,
    lyapunov_v_dot,
    m_matrix,
    theorem3_limit,
)
from onboard.core.graph import FormationGraph
from tests.helpers_graph import random_connected_graph

G0, G1 = 1.5, 3.0


def test_m_of_the_paper_graph():
    """GIVEN the paper's complete three-UAV graph (leader 1)
    WHEN M is built (Eq. 25)
    THEN M = [[2, -1], [-1, 2]], eigenvalues 1 and 3."""
    M = m_matrix(FormationGraph.complete([1, 2, 3], leader_id=1))
    np.testing.assert_array_equal(M, [[2.0, -1.0], [-1.0, 2.0]])
    np.testing.assert_allclose(np.linalg.eigvalsh(M), [1.0, 3.0], atol=1e-14)


def test_closed_loop_structure():
    """GIVEN M WHEN Eq. 27's matrix is built THEN it is [[0, I], [-g0 M, -g1 M]]."""
    M = np.array([[2.0, -1.0], [-1.0, 2.0]])
    A = closed_loop_matrix(M, gamma0=G0, gamma1=G1)
    np.testing.assert_array_equal(A[:2, :2], 0.0)
    np.testing.assert_array_equal(A[:2, 2:], np.eye(2))
    np.testing.assert_array_equal(A[2:, :2], -G0 * M)
    np.testing.assert_array_equal(A[2:, 2:], -G1 * M)


def _as_multiset(z: np.ndarray) -> np.ndarray:
    """Eigenvalues in an order that roundoff cannot flip: by real then imaginary part, each
    rounded to 1e-9 (np.sort_complex on the raw values put a conjugate pair whose real parts
    differed by 1e-15 in opposite orders on two machines)."""
    return z[np.lexsort((np.round(z.imag, 9), np.round(z.real, 9)))]


def test_random_connected_graphs_give_pd_m_and_hurwitz_loop():
    """GIVEN random graphs with a spanning tree rooted at the leader, 2 to 20 followers (seeded)
    WHEN M and Eq. 27 are analysed
    THEN M is symmetric positive definite, the loop is Hurwitz, and each eigenvalue
    lambda solves lambda^2 + g1 mu lambda + g0 mu = 0 for an eigenvalue mu of M."""
    rng = np.random.default_rng(2018)
    for n in range(2, 21):
        for p_extra in (0.0, 0.2, 0.6):
            g = random_connected_graph(rng, n, p_extra=p_extra)
            M = m_matrix(g)
            assert M.shape == (n, n)
            np.testing.assert_array_equal(M, M.T)
            mu = np.linalg.eigvalsh(M)
            assert mu.min() > 1e-9, (n, p_extra, mu.min())
            assert is_hurwitz(M, gamma0=G0, gamma1=G1)
            lam = closed_loop_eigenvalues(M, gamma0=G0, gamma1=G1)
            expected = np.concatenate([np.roots([1.0, G1 * m, G0 * m]) for m in mu])
            np.testing.assert_allclose(_as_multiset(lam), _as_multiset(expected), atol=1e-7)


def test_component_without_path_to_leader_makes_m_singular():
    """GIVEN followers 4 and 5 linked to each other but with no path to the leader
    WHEN M is built
    THEN M is singular (eigenvalue 0 on the vector (0, 0, 1, 1)) and Eq. 27 is not Hurwitz."""
    g = FormationGraph(1, [1, 2, 3, 4, 5], [(1, 2), (2, 3), (4, 5)])
    assert not g.has_spanning_tree_from_leader()
    M = m_matrix(g)
    np.testing.assert_allclose(np.linalg.eigvalsh(M).min(), 0.0, atol=1e-12)
    np.testing.assert_allclose(M @ np.array([0.0, 0.0, 1.0, 1.0]), 0.0, atol=1e-15)
    assert not is_hurwitz(M, gamma0=G0, gamma1=G1)


def test_lyapunov_known_answer():
    """GIVEN the paper's start (errors +1.2 / -1.2 m, at rest) and M of the paper graph
    WHEN V of Eq. 28 is computed without U_c and with U_c = 1
    THEN V = 1/2 * 1.5 * e^T M e = 0.75 * 8.64 = 6.48 (+1), and dV/dt = -g1 v^T M v."""
    M = np.array([[2.0, -1.0], [-1.0, 2.0]])
    e = np.array([1.2, -1.2])
    np.testing.assert_allclose(lyapunov_v(e, np.zeros(2), M, gamma0=G0), 6.48, rtol=1e-14)
    np.testing.assert_allclose(lyapunov_v(e, np.zeros(2), M, gamma0=G0, U_c=1.0), 7.48, rtol=1e-14)
    v = np.array([0.5, 1.0])
    np.testing.assert_allclose(lyapunov_v(np.zeros(2), v, M, gamma0=G0), 0.625, rtol=1e-14)
    np.testing.assert_allclose(lyapunov_v_dot(v, M, gamma1=G1), -3.0 * (2 * 0.25 - 2 * 0.5 + 2 * 1.0), rtol=1e-14)


def test_theorem3_limit():
    """GIVEN a leader at 600 m climbing 2 m/s and offsets WHEN Eq. 33 is asked
    THEN followers tend to leader + offsets at the leader's climb rate."""
    h, vh = theorem3_limit(600.0, 2.0, np.array([0.0, 5.0, -5.0]))
    np.testing.assert_allclose(h, [600.0, 605.0, 595.0])
    np.testing.assert_allclose(vh, [2.0, 2.0, 2.0])


@pytest.mark.parametrize("gammas", [(0.0, 3.0), (1.5, 0.0)])
def test_zero_gain_is_not_hurwitz(gammas):
    """GIVEN a zero gain WHEN Eq. 27 is analysed THEN it is not Hurwitz (Theorem 3 needs both > 0)."""
    M = np.array([[2.0, -1.0], [-1.0, 2.0]])
    assert not is_hurwitz(M, gamma0=gammas[0], gamma1=gammas[1])
