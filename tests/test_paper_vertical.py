"""The paper's vertical scenario (Sec. VI, Figs. 7-8) on its exact-state model."""

from __future__ import annotations

import csv
import json
import time

import numpy as np
import pytest

from onboard.core.analysis import theorem3_limit
from onboard.core.graph import FormationGraph
from sim_bridge.paper_vertical import (
    VerticalRun,
    hand_equilibrium_gap,
    run_paper_vertical,
    simulate_vertical,
    v_increase,
    vertical_summary,
    write_vertical_csv,
)
from tests.helpers_graph import random_connected_graph

V_REL_TOL = 1e-9  # RK4 roundoff on V, relative to max V


@pytest.fixture(scope="module")
def paper_runs() -> tuple[VerticalRun, VerticalRun, float]:
    t0 = time.perf_counter()
    no_ca = simulate_vertical(with_ca=False)
    ca = simulate_vertical(with_ca=True)
    return no_ca, ca, (time.perf_counter() - t0) / 2


def test_run_layout(paper_runs):
    """GIVEN the paper runs WHEN inspected THEN 60 s at 10 ms, ids 1..3, leader 1 held at 600 m."""
    no_ca, ca, runtime_s = paper_runs
    print(f"simulate_vertical 60 s at dt 1 ms: {runtime_s:.2f} s per run")
    for run in (no_ca, ca):
        assert run.ids == (1, 2, 3) and run.roles == ("leader", "follower", "follower")
        assert run.h_m.shape == (6001, 3) == run.vh_mps.shape == run.ah_mps2.shape == run.f_ca_mps2.shape
        np.testing.assert_allclose(run.t_s[-1], 60.0)
        np.testing.assert_array_equal(run.h_m[:, 0], 600.0)
        np.testing.assert_array_equal(run.ah_mps2[:, 0], 0.0)
    np.testing.assert_array_equal(no_ca.f_ca_mps2, 0.0)


def test_without_ca_followers_merge_with_the_leader(paper_runs):
    """GIVEN followers at +1.2 / -1.2 m and no collision avoidance
    WHEN the paper's 60 s are flown
    THEN both converge to the leader's altitude (gap under 1 cm; in fact ~1e-10 m)."""
    no_ca, _, _ = paper_runs
    for f in (2, 3):
        assert abs(no_ca.gap(f, 1)[-1]) < 0.01
    np.testing.assert_allclose(no_ca.h_m[-1], 600.0, atol=1e-6)


def test_with_ca_gaps_stay_positive_and_settle(paper_runs):
    """GIVEN the same start with collision avoidance (Eq. 21 with Eq. 13)
    WHEN the paper's 60 s are flown
    THEN every pair keeps its order and a gap > 0.3 m after the transient, the gaps are
    constant over the last 10 s, and they equal the hand equilibrium
    3 gamma0 a = F(a) + F(2a) (a ~ 0.402 m)."""
    _, ca, _ = paper_runs
    after = ca.t_s >= 10.0
    last = ca.t_s >= 50.0
    a = hand_equilibrium_gap()
    settled = {}
    for (i, j), sign in {(2, 1): 1.0, (1, 3): 1.0, (2, 3): 1.0}.items():
        gap = ca.gap(i, j)
        assert np.all(sign * gap > 0.0)
        assert np.min(sign * gap[after]) > 0.3
        assert np.ptp(gap[last]) < 1e-9
        settled[f"{i}-{j}"] = float(gap[-1])
    print(f"settled gaps with CA: {settled}; hand equilibrium a = {a:.6f} m")
    np.testing.assert_allclose(settled["2-1"], a, rtol=1e-7)
    np.testing.assert_allclose(settled["1-3"], a, rtol=1e-7)
    np.testing.assert_allclose(settled["2-3"], 2 * a, rtol=1e-7)
    np.testing.assert_allclose(a, 0.40216, atol=1e-5)
    np.testing.assert_allclose(ca.ah_mps2[-1], 0.0, atol=1e-9)  # an equilibrium


def test_v_non_increasing_on_paper_runs(paper_runs):
    """GIVEN both paper runs (leader input zero)
    WHEN V of Eq. 28 (incl. U_c with CA) is followed sample to sample
    THEN it never increases beyond RK4 roundoff, and it starts at 6.48 (+U_c)."""
    no_ca, ca, _ = paper_runs
    for run in (no_ca, ca):
        inc, rel = v_increase(run)
        print(f"with_ca={run.with_ca}: V {run.V[0]:.6f} -> {run.V[-1]:.3e}, max increase {inc:.2e} (rel {rel:.2e})")
        assert rel <= V_REL_TOL
    np.testing.assert_allclose(no_ca.V[0], 6.48, rtol=1e-12)
    np.testing.assert_allclose(ca.V[0], 6.48 + (2 * 5.5 / 2 * (1 / 2.2 - 0.25) ** 2 + 5.5 / 2 * (1 / 3.4 - 0.25) ** 2), rtol=1e-12)


def test_v_drop_matches_eq31(paper_runs):
    """GIVEN both paper runs
    WHEN V(t) - V(0) is compared with the integral of Eq. 31, -gamma1 e'^T M e' dt
    (trapezoid rule on the 10 ms samples)
    THEN they agree: the APF's work is exactly the change of U_c."""
    M = np.array([[2.0, -1.0], [-1.0, 2.0]])
    for run in paper_runs[:2]:
        ev = run.vh_mps[:, 1:] - run.vh_mps[:, :1]
        vdot = -3.0 * np.einsum("ti,ij,tj->t", ev, M, ev)
        integral = np.concatenate([[0.0], np.cumsum(0.5 * (vdot[1:] + vdot[:-1]) * np.diff(run.t_s))])
        np.testing.assert_allclose(run.V - run.V[0], integral, atol=1e-4 * run.V[0])


@pytest.mark.parametrize("with_ca", [False, True])
def test_v_non_increasing_random_graphs(with_ca):
    """GIVEN random connected graphs with 2..5 followers, random altitudes (all within
    the safe-region overlap), speeds and offsets (seeded), the leader at constant altitude
    WHEN 8 s are simulated
    THEN V of Eq. 28 never increases beyond roundoff."""
    rng = np.random.default_rng(55 + int(with_ca))
    for _ in range(3):
        n = int(rng.integers(2, 6))
        g = random_connected_graph(rng, n)
        h0 = 600.0 + np.concatenate([[0.0], rng.uniform(-2.5, 2.5, n)])
        vh0 = np.concatenate([[0.0], rng.normal(0.0, 0.5, n)])
        d = np.concatenate([[0.0], rng.normal(0.0, 1.0, n)])
        run = simulate_vertical(with_ca=with_ca, graph=g, h0=h0, vh0=vh0, offsets=d, duration_s=8.0)
        inc, rel = v_increase(run)
        assert rel <= V_REL_TOL, (n, inc, rel)
        assert run.V[-1] < run.V[0]


def test_theorem3_offsets_far_apart():
    """GIVEN offsets 0 / +20 / -20 m (regions never overlap vertically) and CA on
    WHEN 60 s are flown from 1.2 m errors
    THEN f_ca stays 0 and the followers reach leader + offsets (Eq. 33)."""
    run = simulate_vertical(with_ca=True, h0=(600.0, 621.2, 578.8), offsets=(0.0, 20.0, -20.0), duration_s=40.0, dt_s=1e-2, sample_dt_s=0.1)
    np.testing.assert_array_equal(run.f_ca_mps2, 0.0)
    h_lim, vh_lim = theorem3_limit(600.0, 0.0, np.array(run.offsets_m))
    np.testing.assert_allclose(run.h_m[-1], h_lim, atol=1e-6)
    np.testing.assert_allclose(run.vh_mps[-1], vh_lim, atol=1e-6)


def test_theorem3_horizontal_distance_beyond_2r():
    """GIVEN the paper's start but every pair 8 m > 2r = 7 m apart horizontally, CA on
    WHEN 60 s are flown
    THEN the APF never acts and the followers merge with the leader's altitude."""
    run = simulate_vertical(with_ca=True, horizontal_distance_m=8.0, dt_s=1e-2, sample_dt_s=0.1)
    np.testing.assert_array_equal(run.f_ca_mps2, 0.0)
    np.testing.assert_allclose(run.h_m[-1], 600.0, atol=1e-6)


def test_theorem3_leader_climbing_random_graph():
    """GIVEN a leader climbing at a constant 2 m/s (second derivative zero), a random
    connected graph of 4 followers spread 10 m horizontally, followers at rest with
    errors of a few metres (seeded)
    WHEN 40 s are flown
    THEN every follower tracks h_L(t) + d_i at 2 m/s, and V still never increases."""
    rng = np.random.default_rng(3)
    g = random_connected_graph(rng, 4)
    d = np.array([0.0, 8.0, -8.0, 16.0, -16.0])
    h0 = 600.0 + d + np.concatenate([[0.0], rng.uniform(-3.0, 3.0, 4)])
    vh0 = np.array([2.0, 0.0, 0.0, 0.0, 0.0])
    xy = [(10.0 * k, 0.0) for k in range(5)]
    run = simulate_vertical(with_ca=True, graph=g, h0=h0, vh0=vh0, offsets=d, xy_m=xy, duration_s=40.0, dt_s=1e-2, sample_dt_s=0.1)
    h_l = 600.0 + 2.0 * run.t_s[-1]
    np.testing.assert_allclose(run.h_m[-1, 0], h_l, rtol=1e-12)
    h_lim, vh_lim = theorem3_limit(h_l, 2.0, d)
    np.testing.assert_allclose(run.h_m[-1], h_lim, atol=1e-4)
    np.testing.assert_allclose(run.vh_mps[-1], vh_lim, atol=1e-4)
    assert v_increase(run)[1] <= V_REL_TOL


def test_input_validation():
    """GIVEN inconsistent inputs WHEN simulating THEN ValueError names them."""
    with pytest.raises(ValueError, match="h0 has 2 values"):
        simulate_vertical(with_ca=True, h0=(600.0, 601.0))
    with pytest.raises(ValueError, match="leader's offset"):
        simulate_vertical(with_ca=True, offsets=(1.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="multiple"):
        simulate_vertical(with_ca=True, duration_s=1.0, dt_s=1e-3, sample_dt_s=0.0015)
    with pytest.raises(ValueError, match="horizontal_distance_m"):
        simulate_vertical(with_ca=True, horizontal_distance_m=-1.0)
    g = FormationGraph.complete([1, 2], leader_id=1)
    with pytest.raises(ValueError, match="xy_m"):
        simulate_vertical(with_ca=True, graph=g, h0=(600.0, 601.0), vh0=(0.0, 0.0), offsets=(0.0, 0.0), xy_m=[(0.0, 0.0)])
    # four UAVs cannot all be 8 m apart in the plane (the flight code's APF takes positions)
    g4 = FormationGraph.complete([1, 2, 3, 4], leader_id=1)
    with pytest.raises(ValueError, match="give xy_m"):
        simulate_vertical(with_ca=True, graph=g4, h0=(600.0,) * 4, vh0=(0.0,) * 4, offsets=(0.0,) * 4, horizontal_distance_m=8.0)


def test_csv_long_format(tmp_path):
    """GIVEN a 1 s run WHEN written as CSV
    THEN one row per UAV per sample, columns starting t_s,uav_id,role,h_m,vh_mps,ah_mps2,f_ca_mps2."""
    run = simulate_vertical(with_ca=True, duration_s=1.0)
    path = tmp_path / "v.csv"
    write_vertical_csv(path, run)
    with path.open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0][:7] == ["t_s", "uav_id", "role", "h_m", "vh_mps", "ah_mps2", "f_ca_mps2"]
    assert len(rows) == 1 + 101 * 3
    assert [r[2] for r in rows[1:4]] == ["leader", "follower", "follower"]
    np.testing.assert_allclose(float(rows[-1][3]), run.h_m[-1, 2], atol=1e-9)
    np.testing.assert_allclose(float(rows[2][6]), run.f_ca_mps2[0, 1], rtol=1e-9)


def test_run_paper_vertical_writes_artefacts(tmp_path, paper_runs):
    """GIVEN an output folder WHEN the paper's vertical scenario is run
    THEN the CSVs and figures exist and the summary is JSON and says what the runs show."""
    summary = run_paper_vertical(tmp_path)
    for name in ("vertical_ca.csv", "vertical_no_ca.csv", "fig7_vertical.png", "fig8_vertical_gaps.png", "fig_lyapunov.png"):
        assert (tmp_path / name).stat().st_size > 1000, name
    json.dumps(summary)
    assert summary["ca"]["V_non_increasing"] and summary["no_ca"]["V_non_increasing"]
    np.testing.assert_allclose(summary["ca"]["final_gap_m"]["2-3"], 2 * summary["hand_equilibrium_follower_gap_m"], rtol=1e-7)
    assert abs(summary["no_ca"]["final_gap_m"]["1-2"]) < 0.01
    assert summary["ca"]["min_abs_gap_after_transient_m"]["1-2"] > 0.3
    # deterministic: the same scenario gives the same numbers
    assert summary["ca"] == vertical_summary(*paper_runs[:2])["ca"]
