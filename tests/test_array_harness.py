"""The array harness (sim_bridge.array_harness) against brute force and the exact harness.

Frame: local ENU metres (x east, y north, h up), seconds of simulated time.

(a) `grid_pairs` finds exactly the pairs a brute-force search finds, on seeded random points
and on points placed on cell boundaries; (b) the vectorised and the scalar point-mass
integration equal `sim_bridge.plant.Airframe.step`; the grid path equals the all-pairs path
bit for bit; (c) on the shipped `default` scenario and a generated V of 10, noise-free, the
truth trajectories agree with `Harness` within TRUTH_TOL_M / TRUTH_VEL_TOL_MPS; with the
scenario's noise, the run measures agree within the bounds of `test_noisy_measures_agree`;
(d) what the array harness does not fly is refused by name.

"Noise-free" is `_quiet`: sensor sigmas of 1 cm / 1 cm/s (not 0: the GPS accuracy the
filter's R is made of is the sigma, and a zero accuracy is refused by the estimator, so an
exact run with zero sigmas never initialises its filter), no baro drift, no gusts.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from onboard.core.types import AccelSetpoint
from sim_bridge import array_harness as ah
from sim_bridge.array_harness import ArrayHarness, all_pairs, grid_pairs
from sim_bridge.harness import Harness
from sim_bridge.plant import Airframe, AirframeState
from zenflock import messages as msgs
from zenflock.bench.scenarios import v_scenario
from zenflock.config import FaultSpec, Scenario, ScenarioObstacle, ScriptedCommand, load_scenario

#: Largest truth position difference (m) allowed between the array and the exact harness,
#: noise-free. Measured (this tree): 0.039 m on `default` over 30 s (climb at 20 s included),
#: 0.020 m on the squeezed V of 10 over 6 s (APF and repulsion acting). What remains is the exact path's wire
#: quantisation (lat/lon 1e-7 deg ~ 1 cm, velocity 1 cm/s, float32 setpoints) and the
#: independent 1 cm sensor noise of `_quiet`; 0.2 m is five times the measured figure and
#: well inside the 2r = 7 m the avoidance acts on.
TRUTH_TOL_M = 0.2
#: The same for the truth velocities (m/s); measured 0.037 m/s (default), 0.033 m/s (V10).
TRUTH_VEL_TOL_MPS = 0.2


def _quiet(sc: Scenario) -> Scenario:
    """A noise-free copy (module docstring): 1 cm sensor noise, no drift, no gusts."""
    s = dataclasses.replace(sc.sensors, gps_pos_sigma_m=0.01, gps_alt_sigma_m=0.01, gps_vel_sigma_mps=0.01,
                            baro_sigma_m=0.01, baro_drift_sigma_m_per_sqrt_s=0.0, heading_sigma_deg=0.0,
                            airspeed_sigma_mps=0.0)
    return dataclasses.replace(sc, sensors=s, wind=dataclasses.replace(sc.wind, gust_sigma_mps=0.0))


def _brute(xy: np.ndarray, r: float) -> set[tuple[int, int]]:
    n = len(xy)
    return {(i, j) for i in range(n) for j in range(i + 1, n)
            if math.hypot(xy[i, 0] - xy[j, 0], xy[i, 1] - xy[j, 1]) <= r}


# ---------------------------------------------------------------------------- (a) grid
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize(("n", "box_m", "r_m", "cell_m"), [(300, 100.0, 7.0, None), (200, 20.0, 3.5, 9.0),
                                                             (50, 1000.0, 50.0, None)])
def test_grid_pairs_equal_brute_force(seed: int, n: int, box_m: float, r_m: float, cell_m: float | None) -> None:
    # GIVEN seeded random points, some of them in negative coordinates
    rng = np.random.default_rng([seed, n])
    xy = rng.uniform(-box_m / 2, box_m / 2, size=(n, 2))
    # WHEN the grid finds the pairs within r
    i, j = grid_pairs(xy, r_m, cell_m=cell_m)
    # THEN exactly brute force's pairs, each once, sorted, i < j
    assert set(zip(i.tolist(), j.tolist(), strict=True)) == _brute(xy, r_m)
    assert len(i) == len(set(zip(i.tolist(), j.tolist(), strict=True)))
    assert np.all(i < j)
    assert list(zip(i.tolist(), j.tolist(), strict=True)) == sorted(zip(i.tolist(), j.tolist(), strict=True))


def test_grid_pairs_on_cell_boundaries() -> None:
    # GIVEN points on the lattice of the cell size c = r (every point on a cell corner),
    # pairs at exactly r across a boundary, diagonal neighbours at r*sqrt(2) > r, points a
    # hair inside r across a boundary, and coincident points
    r = 7.0
    lattice = np.array([(a * r, b * r) for a in range(-3, 4) for b in range(-3, 4)], dtype=float)
    near = np.array([(r - 1e-9, 0.5), (2 * r - 2e-9, 0.5), (-1e-12, -3.0), (1e-12, -3.0), (0.0, -3.0),
                     (3.5, 3.5), (3.5, 3.5), (-r, -r - r)])
    xy = np.vstack([lattice, near])
    # WHEN / THEN the grid (cell = r, and a larger cell) finds brute force's pairs
    for cell in (None, r * 1.5, 100.0):
        i, j = grid_pairs(xy, r, cell_m=cell)
        assert set(zip(i.tolist(), j.tolist(), strict=True)) == _brute(xy, r), cell
    # and the lattice's pairs at exactly r are in (<=, as Eq. 9's l <= 2r)
    i, j = grid_pairs(lattice, r)
    assert len(i) == 2 * 7 * 6  # 7 rows of 6 horizontal and 7 columns of 6 vertical links


def test_grid_pairs_small_inputs_and_bad_cell() -> None:
    # GIVEN zero, one and two points; WHEN / THEN no pairs, one pair
    assert grid_pairs(np.zeros((0, 2)), 7.0)[0].size == 0
    assert grid_pairs(np.zeros((1, 2)), 7.0)[0].size == 0
    i, j = grid_pairs(np.array([[0.0, 0.0], [0.0, 7.0]]), 7.0)
    assert (i.tolist(), j.tolist()) == ([0], [1])
    # a cell smaller than the radius would miss partners: refused
    with pytest.raises(ValueError, match="cell_m"):
        grid_pairs(np.zeros((3, 2)), 7.0, cell_m=5.0)
    assert all_pairs(4)[0].size == 6


# ---------------------------------------------------------------------------- (b) plant, paths
def test_plants_equal_airframe_step() -> None:
    # GIVEN random airframes and setpoints, many of them saturating a limit (airspeed
    # envelope, flight-path limit, turn and pitch rates), and a wind
    rng = np.random.default_rng(7)
    sc = v_scenario(40)
    p = sc.airframe
    n = 40
    states = [AirframeState(x_m=float(rng.uniform(-50, 50)), y_m=float(rng.uniform(-50, 50)),
                            h_m=float(rng.uniform(550, 650)),
                            airspeed_mps=float(rng.choice([p.airspeed_min_mps, p.airspeed_max_mps, rng.uniform(40, 72)])),
                            heading_deg=float(rng.uniform(0, 360)),
                            flight_path_deg=float(rng.choice([-p.flight_path_limit_deg, p.flight_path_limit_deg,
                                                              rng.uniform(-20, 20)])))
              for _ in range(n)]
    sps = rng.normal(0.0, 8.0, size=(n, 3))
    wind = np.array([3.0, -2.0, 0.5])
    ref = []
    for st, sp in zip(states, sps, strict=True):
        af = Airframe(p, st)
        af.command(AccelSetpoint(0.0, *map(float, sp)))
        for _ in range(5):
            af.step(0.02, wind)
        s = af.state
        ref.append((s.x_m, s.y_m, s.h_m, s.airspeed_mps, math.radians(s.heading_deg), math.radians(s.flight_path_deg)))
    ref_a = np.array(ref)
    for step in ("_step_plant_scalar", "_step_plant_array"):
        # WHEN the array harness integrates the same airframes
        h = ArrayHarness(sc)
        h.pos = np.array([[s.x_m, s.y_m, s.h_m] for s in states])
        h.v = np.array([s.airspeed_mps for s in states])
        h.psi = np.radians([s.heading_deg for s in states])
        h.gamma = np.radians([s.flight_path_deg for s in states])
        h.sp = sps.copy()
        for _ in range(5):
            getattr(h, step)(0.02, wind)
        # THEN the same states to rounding
        got = np.column_stack([h.pos, h.v, h.psi, h.gamma])
        dpsi = np.angle(np.exp(1j * (got[:, 4] - ref_a[:, 4])))
        np.testing.assert_allclose(got[:, :4], ref_a[:, :4], atol=1e-8, err_msg=step)
        np.testing.assert_allclose(dpsi, 0.0, atol=1e-10, err_msg=step)
        np.testing.assert_allclose(got[:, 5], ref_a[:, 5], atol=1e-10, err_msg=step)


def test_grid_path_equals_all_pairs_path(monkeypatch: pytest.MonkeyPatch) -> None:
    # GIVEN a V of 60, squeezed to a spacing of 4 m so that the neighbour repulsion and the
    # vertical APF act, climbing at 0.5 s
    sc = v_scenario(60)
    sc = dataclasses.replace(sc, uavs=tuple(dataclasses.replace(u, x_m=u.x_m * 0.4, y_m=u.y_m * 0.4,
                                                                h_m=600.0 + 0.1 * (u.id % 3)) for u in sc.uavs),
                             commands=(_leader_cmd(0.5, altitude_m=605.0),))
    # WHEN it is flown with the grid's pairs and with every pair as candidate
    monkeypatch.setattr(ah, "GRID_MIN_UAVS", 2)
    grid = ArrayHarness(sc).run(2.0)
    assert grid.counters[0]["pairs_max"] < 60 * 59 // 2  # the grid's candidates, not all pairs
    monkeypatch.setattr(ah, "GRID_MIN_UAVS", 10_000)
    every = ArrayHarness(sc).run(2.0)
    # THEN bit-identical (the same pairs, summed in the same order), and the pairs acted
    assert np.array_equal(grid.truth.pos_m, every.truth.pos_m)
    assert np.abs(grid.f_ca).max() > 0.0


@pytest.mark.parametrize("overlap", ["and", "or"])
def test_scalar_decisions_equal_the_array_decisions(monkeypatch: pytest.MonkeyPatch, overlap: str) -> None:
    # GIVEN a V of 10 squeezed to 6 m (the vertical APF and the neighbour repulsion act), its
    # right arm flying past an obstacle (the followers' radial field acts), a formation
    # command with new gains at 1 s and a climb at 0.5 s, under either overlap reading
    base = v_scenario(10)
    sq = tuple(dataclasses.replace(u, x_m=u.x_m * 0.6, y_m=u.y_m * 0.6, h_m=600.0 + 0.5 * (u.id % 3))
               for u in base.uavs)
    post = ScenarioObstacle(oid="post", x_m=40.0, y_m=40.0, radius_m=15.0, base_m=500.0, height_m=200.0)
    spacing = msgs.FormationCommand(seq=0, stamp_s=1.0, sender="script", shape="v", spacing_m=7.0,
                                    gains=msgs.Gains(gamma0=0.9))
    sc = dataclasses.replace(base, uavs=sq, obstacles=(post,),
                             vertical=dataclasses.replace(base.vertical, overlap_test=overlap),
                             commands=(_leader_cmd(0.5, altitude_m=605.0),
                                       ScriptedCommand(at_s=1.0, kind="formation", message=spacing)))
    # WHEN it is flown with the followers' decisions on Python floats and as arrays
    monkeypatch.setattr(ah, "SCALAR_DECIDE_MAX_UAVS", 12)
    scalar = ArrayHarness(sc).run(3.0)
    monkeypatch.setattr(ah, "SCALAR_DECIDE_MAX_UAVS", 0)
    array = ArrayHarness(sc).run(3.0)
    # THEN the same to the last bits (the same terms summed in the same order; math.hypot
    # and np.hypot differ by an ulp now and then: measured 8.9e-16 m/s^2 at most), and
    # every term acted
    np.testing.assert_allclose(scalar.accel_cmd, array.accel_cmd, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(scalar.f_ca, array.f_ca, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(scalar.truth.pos_m, array.truth.pos_m, rtol=0.0, atol=1e-9)
    assert np.abs(scalar.f_ca).max() > 0.0
    no_post = ArrayHarness(dataclasses.replace(sc, obstacles=())).run(3.0)
    assert not np.array_equal(no_post.accel_cmd[:, 1:], scalar.accel_cmd[:, 1:])  # the followers felt the post


def _leader_cmd(at_s: float, **kw: float) -> ScriptedCommand:
    return ScriptedCommand(at_s=at_s, kind="leader",
                           message=msgs.LeaderCommand(seq=0, stamp_s=at_s, sender="script", **kw))


# ---------------------------------------------------------------------------- (c) vs exact
def _truth_diff(sc: Scenario, duration_s: float) -> tuple[float, float, dict, dict]:
    a = ArrayHarness(sc).run(duration_s)
    e = Harness(sc).run(duration_s)
    assert a.truth.pos_m.shape == e.truth.pos_m.shape
    np.testing.assert_array_equal(a.truth.t_s, e.truth.t_s)
    dp = float(np.linalg.norm(a.truth.pos_m - e.truth.pos_m, axis=2).max())
    dv = float(np.linalg.norm(a.truth.vel_mps - e.truth.vel_mps, axis=2).max())
    return dp, dv, a.summary(), e.summary()


@pytest.mark.timeout(120)
def test_default_noise_free_truth_agrees_with_exact() -> None:
    # GIVEN the shipped default scenario (climb to 630 m at 20 s), noise-free
    sc = _quiet(load_scenario("default"))
    # WHEN both harnesses fly 30 s
    dp, dv, sa, se = _truth_diff(sc, 30.0)
    # THEN the truth trajectories agree within the stated tolerance
    assert dp <= TRUTH_TOL_M, dp
    assert dv <= TRUTH_VEL_TOL_MPS, dv
    assert abs(sa["min_distance_m"] - se["min_distance_m"]) <= TRUTH_TOL_M


@pytest.mark.timeout(120)
def test_v10_noise_free_truth_agrees_with_exact() -> None:
    # GIVEN a generated V of 10, noise-free, squeezed to a spacing of 6 m (< 2r = 7 m: the
    # vertical APF and the neighbour repulsion act all along) with altitudes 0 / 0.5 / 1 m
    # apart, commanded to climb 8 m and turn to 030 at 1 s
    sc = _quiet(v_scenario(10))
    sc = dataclasses.replace(
        sc, formation=dataclasses.replace(sc.formation, spacing_m=6.0),
        uavs=tuple(dataclasses.replace(u, x_m=u.x_m * 0.6, y_m=u.y_m * 0.6, h_m=600.0 + 0.5 * (u.id % 3))
                   for u in sc.uavs),
        commands=(_leader_cmd(1.0, altitude_m=608.0, heading_deg=30.0),))
    # WHEN both harnesses fly 6 s
    a = ArrayHarness(sc).run(6.0)
    e = Harness(sc).run(6.0)
    # THEN the truth within the stated tolerance (measured 0.020 m, 0.033 m/s), and the
    # APF term of Eq. 13 acted alike (measured: up to 1.24 m/s^2, 0.042 m/s^2 apart)
    assert float(np.linalg.norm(a.truth.pos_m - e.truth.pos_m, axis=2).max()) <= TRUTH_TOL_M
    assert float(np.linalg.norm(a.truth.vel_mps - e.truth.vel_mps, axis=2).max()) <= TRUTH_VEL_TOL_MPS
    assert np.abs(a.f_ca).max() > 0.5 and np.abs(e.f_ca).max() > 0.5
    assert float(np.abs(a.f_ca - e.f_ca).max()) <= 0.2


@pytest.mark.timeout(120)
def test_literal_or_all_pairs_agrees_with_exact() -> None:
    """Under the literal "or" every pair within Dh vertically couples at any horizontal
    distance: the all-pairs path. Altitudes start 0.5 m apart: two UAVs at one altitude
    split up or down by the sign of dh, i.e. of their first 1 cm of noise, which the two
    harnesses draw differently (measured: 0.43 m apart then, the same split as chance)."""
    # GIVEN a V of 6, noise-free, 0.5 m altitude steps, the overlap test "or"
    sc = _quiet(v_scenario(6))
    sc = dataclasses.replace(sc, vertical=dataclasses.replace(sc.vertical, overlap_test="or"),
                             uavs=tuple(dataclasses.replace(u, h_m=600.0 + 0.5 * u.id) for u in sc.uavs))
    # WHEN both harnesses fly 5 s, and the array harness under "and"
    a = ArrayHarness(sc).run(5.0)
    e = Harness(sc).run(5.0)
    a_and = ArrayHarness(dataclasses.replace(sc, vertical=dataclasses.replace(sc.vertical, overlap_test="and"))).run(5.0)
    # THEN within the tolerance of the exact run (measured 0.020 m, f_ca 0.10 m/s^2 apart),
    # and not the "and" run (the pairs 10 m apart couple only under "or": 0.70 m apart)
    assert float(np.linalg.norm(a.truth.pos_m - e.truth.pos_m, axis=2).max()) <= TRUTH_TOL_M
    assert float(np.abs(a.f_ca - e.f_ca).max()) <= 0.3
    assert float(np.linalg.norm(a.truth.pos_m - a_and.truth.pos_m, axis=2).max()) > 0.3


@pytest.mark.timeout(120)
def test_noisy_measures_agree() -> None:
    """With the default scenario's sensor noise the two runs draw different noise, so they
    agree in their measures, not sample by sample. Over seeds 1-3 (30 s, judged after 10 s)
    the measures were, array / exact: min distance 9.49-9.90 / 9.62-9.88 m, max formation
    error 0.27-0.37 / 0.30-0.61 m, RMS formation error 0.15-0.24 / 0.15-0.36 m, max altitude
    consensus error 0.86-1.25 / 1.16-1.20 m. The bounds below are about the seed-to-seed
    spread of one harness (a difference beyond it is a different law, not other noise)."""
    # GIVEN the default scenario with its noise, formation judged after 10 s
    sc = load_scenario("default")
    sc = dataclasses.replace(sc, safety=dataclasses.replace(sc.safety, settle_time_s=10.0))
    # WHEN both fly 30 s with seed 1
    a = ArrayHarness(sc, seed=1).run(30.0)
    e = Harness(sc, seed=1).run(30.0)
    sa, se = a.summary(), e.summary()
    # THEN the measures agree within the bounds, and neither has a contact
    assert sa["contacts"] == se["contacts"] == 0
    assert abs(sa["min_distance_m"] - se["min_distance_m"]) <= 0.6
    assert abs(sa["max_formation_error_m"] - se["max_formation_error_m"]) <= 0.4
    assert abs(sa["rms_formation_error_m"] - se["rms_formation_error_m"]) <= 0.25
    assert abs(sa["max_altitude_consensus_error_m"] - se["max_altitude_consensus_error_m"]) <= 0.5
    # and the filters alike: the covariance (data-independent: the same schedule and R) to
    # rounding, the error against truth within the spread of seeds 1-6 (velocity RMS
    # 0.044-0.050 m/s per axis in both harnesses, position RMS 0.07-0.27 m)
    np.testing.assert_allclose(a.est_cov, e.est_cov, rtol=1e-6)
    k = a.truth.t_s >= 5.0
    rms = {name: (float(np.sqrt(np.mean((r.est_pos_m[k] - r.truth.pos_m[k]) ** 2))),
                  float(np.sqrt(np.mean((r.est_vel_mps[k] - r.truth.vel_mps[k]) ** 2)))) for name, r in
           (("array", a), ("exact", e))}
    assert rms["array"][1] == pytest.approx(rms["exact"][1], rel=0.15), rms
    assert rms["array"][0] == pytest.approx(rms["exact"][0], rel=0.6), rms


@pytest.mark.timeout(120)
def test_formation_command_agrees_with_exact() -> None:
    # GIVEN the default triangle, noise-free, without its scripted commands, and a formation
    # command at 2 s: spacing 14 m, offsets d_2 = +2 m and d_3 = -2 m (Eq. 19), gamma0 = 2
    fc = ScriptedCommand(at_s=2.0, kind="formation", message=msgs.FormationCommand(
        seq=0, stamp_s=2.0, sender="script", shape="triangle", spacing_m=14.0,
        altitude_offsets_m={2: 2.0, 3: -2.0}, gains=msgs.Gains(gamma0=2.0)))
    sc = dataclasses.replace(_quiet(load_scenario("default")), commands=(fc,))
    # WHEN both harnesses fly 15 s
    a = ArrayHarness(sc).run(15.0)
    e = Harness(sc).run(15.0)
    # THEN the truth within the tolerance (measured 0.026 m), and the new formation is flown
    assert float(np.linalg.norm(a.truth.pos_m - e.truth.pos_m, axis=2).max()) <= TRUTH_TOL_M
    rel_h = a.truth.pos_m[-1, :, 2] - a.truth.pos_m[-1, 0, 2]
    np.testing.assert_allclose(rel_h[1:], [2.0, -2.0], atol=0.1)
    assert float(np.linalg.norm(a.truth.pos_m[-1, 1] - a.truth.pos_m[-1, 0])) == pytest.approx(14.14, abs=0.3)


# ---------------------------------------------------------------------------- (d) refusals
def test_refuses_what_it_does_not_fly() -> None:
    sc = load_scenario("default")
    # GIVEN a JSBSim plant; WHEN / THEN refused naming plant
    with pytest.raises(ValueError, match="plant"):
        ArrayHarness(dataclasses.replace(sc, plant="jsbsim"))
    # faults (a lost agent)
    with pytest.raises(ValueError, match="faults"):
        ArrayHarness(dataclasses.replace(sc, faults=(FaultSpec(kind="agent_lost", uav=2, at_s=5.0),)))
    # swarm commands
    swarm = ScriptedCommand(at_s=5.0, kind="swarm",
                            message=msgs.SwarmCommand(seq=0, stamp_s=5.0, sender="script", action="hold"))
    with pytest.raises(ValueError, match="swarm"):
        ArrayHarness(dataclasses.replace(sc, commands=(*sc.commands, swarm)))


def test_leader_commands_followed_and_refused_ones_recorded() -> None:
    # GIVEN the default scenario's climb and turn, and a climb beyond the ceiling at 1 s
    sc = load_scenario("default")
    bad = _leader_cmd(1.0, altitude_m=sc.safety.altitude_ceiling_m + 100.0)
    h = ArrayHarness(dataclasses.replace(sc, commands=(bad, *sc.commands)))
    # WHEN it flies 50 s
    res = h.run(50.0)
    # THEN the refused one is recorded and not flown; the climb and the turn are
    assert h.replies[0][:3] == (1.0, "leader", False)
    assert h.command.altitude_m == 630.0 and h.command.heading_deg == 60.0
    li = res.truth.ids.index(sc.leader_id)
    assert res.truth.pos_m[-1, li, 2] == pytest.approx(630.0, abs=3.0)
    v = res.truth.vel_mps[-1, li]
    assert math.degrees(math.atan2(v[0], v[1])) == pytest.approx(60.0, abs=5.0)
