"""One law (issue 12): the paper runner, the harness and the agent evaluate Eqs. 13, 18-21
through the same functions; N_all of Eq. 10 is the swarm's size; k_h is in m^4/s^2; and a
close pair in the V of ten (where a pair's force is 2/9 of the triangle's) still separates.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

import onboard.core.consensus as consensus
import onboard.core.controller as controller
import onboard.core.vertical_apf as vertical_apf
import sim_bridge.paper_vertical as paper_vertical
from onboard.core.controller import FlightController
from onboard.core.graph import FormationGraph
from onboard.core.hazards import Hazard
from onboard.core.types import KinematicState, LeaderCommand
from onboard.core.vertical_apf import apf_force_on, pair_force, pair_potential
from sim_bridge.harness import Harness
from sim_bridge.paper_vertical import simulate_vertical, v_increase
from zenflock.config import load_scenario
from zenflock.params import FormationParams, GuidanceParams, SafetyParams, VerticalParams

P = VerticalParams()  # k_h 5.5, dh 3 m, r 3.5 m, "and"
CMD = LeaderCommand(altitude_m=600.0, heading_deg=0.0, airspeed_mps=56.0)


def _state(uid: int, x_m: float, y_m: float, h_m: float, vh_mps: float = 0.0, t_s: float = 0.0) -> KinematicState:
    return KinematicState(uav_id=uid, stamp_s=t_s, x_m=x_m, y_m=y_m, h_m=h_m, vx_mps=0.0, vy_mps=56.0, vh_mps=vh_mps)


def _controller(uid: int, graph: FormationGraph, vertical: VerticalParams = P) -> FlightController:
    return FlightController(uav_id=uid, graph=graph, vertical=vertical, formation=FormationParams(),
                            guidance=GuidanceParams(), safety=SafetyParams())


# ---------------------------------------------------------------------------------------
# 1. The paper runner runs the flight code's law
# ---------------------------------------------------------------------------------------


def test_paper_runner_and_controller_share_the_law_functions(monkeypatch: pytest.MonkeyPatch) -> None:
    """GIVEN the paper runner and the onboard controller
    WHEN their law functions are compared and the runner's calls counted
    THEN both hold the very same consensus_accel and apf_force_on, and the runner calls
    them for each follower at every RK4 stage (no inline copy of Eq. 13 or Eq. 18)."""
    assert paper_vertical.consensus_accel is consensus.consensus_accel is controller.consensus_accel
    assert paper_vertical.apf_force_on is vertical_apf.apf_force_on is controller.apf_force_on
    calls = {"consensus": 0, "apf": 0}

    def counting(name, fn):
        def wrapped(*a, **k):
            calls[name] += 1
            return fn(*a, **k)
        return wrapped

    monkeypatch.setattr(paper_vertical, "consensus_accel", counting("consensus", consensus.consensus_accel))
    monkeypatch.setattr(paper_vertical, "apf_force_on", counting("apf", vertical_apf.apf_force_on))
    simulate_vertical(with_ca=True, duration_s=0.1, dt_s=1e-2, sample_dt_s=1e-2)
    # 10 steps x 4 stages + 11 recorded samples, 2 followers each
    assert calls == {"consensus": 2 * (10 * 4 + 11), "apf": 2 * (10 * 4 + 11)}


def test_paper_runner_accelerations_equal_the_controllers_bit_for_bit() -> None:
    """GIVEN the paper's start (followers +-1.2 m) with the three UAVs 1 m apart horizontally
    (all safe regions overlapping) and CA on
    WHEN at every sample of 3 s the followers' states are handed to FlightController.step
    THEN its vertical setpoint and its f_ca equal the runner's ah and f_ca exactly."""
    xy = [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)]
    run = simulate_vertical(with_ca=True, duration_s=3.0, sample_dt_s=0.1, xy_m=xy)
    g = FormationGraph.complete((1, 2, 3), leader_id=1)
    ctl = {u: _controller(u, g) for u in (2, 3)}
    checked = 0
    for s in range(len(run.t_s)):
        states = {uid: _state(uid, *xy[k], run.h_m[s, k], run.vh_mps[s, k], t_s=float(run.t_s[s]))
                  for k, uid in enumerate(run.ids)}
        for k, uid in enumerate(run.ids):
            if uid == 1:
                continue
            peers = {j: st for j, st in states.items() if j != uid}
            out = ctl[uid].step(t_s=float(run.t_s[s]), own=states[uid], peers=peers, leader_id=1, command=CMD)
            assert out.diagnostics.f_ca_mps2 == run.f_ca_mps2[s, k]
            assert out.setpoint.ah_mps2 == run.ah_mps2[s, k]
            checked += 1
    assert checked == 2 * 31
    assert np.count_nonzero(run.f_ca_mps2[:, 1:]) == 2 * 31  # the APF acted at every check


# ---------------------------------------------------------------------------------------
# 2. N_all is the swarm's size
# ---------------------------------------------------------------------------------------


def test_a_missing_peer_does_not_double_f_ca_of_a_follower() -> None:
    """GIVEN a 3-UAV swarm, follower 2 0.5 m above the leader and 2 m from it (overlapping)
    WHEN follower 3 is known far away (no overlap) or its state is missing (stale)
    THEN f_ca of 2 is the same, the leader pair's force with 2/(N_all-1) = 1: it does not
    double when 3 drops out (N_all stays 3, the swarm's size)."""
    g = FormationGraph.complete((1, 2, 3), leader_id=1)
    ctl = _controller(2, g)
    own = _state(2, 2.0, 0.0, 600.5)
    lead = _state(1, 0.0, 0.0, 600.0)
    far3 = _state(3, -50.0, 0.0, 600.2)
    with3 = ctl.step(t_s=0.0, own=own, peers={1: lead, 3: far3}, leader_id=1, command=CMD).diagnostics.f_ca_mps2
    without3 = ctl.step(t_s=0.0, own=own, peers={1: lead}, leader_id=1, command=CMD).diagnostics.f_ca_mps2
    expected = pair_force(600.5, 600.0, 2.0, P, i_id=2, j_id=1)
    assert expected > 0.5
    assert with3 == without3 == pytest.approx(expected, rel=1e-14)


def test_a_leader_avoiding_a_hazard_is_normalised_by_the_swarm() -> None:
    """GIVEN the leader of a 3-UAV swarm and the predicted airframe of silent UAV 3 0.4 m
    below it, 1 m away
    WHEN follower 2's state is at hand or missing
    THEN the leader's f_ca is the same (N_all = 3 either way)."""
    g = FormationGraph.complete((1, 2, 3), leader_id=1)
    ctl = _controller(1, g)
    own = _state(1, 0.0, 0.0, 600.0)
    hz = Hazard(state=_state(3, 1.0, 0.0, 599.6), uncertainty_m=1.0, source="state", silent_since_s=0.0)
    f2 = _state(2, 5.0, -8.66, 600.0)
    a = ctl.step(t_s=0.0, own=own, peers={2: f2}, leader_id=1, command=CMD, hazards=[hz]).diagnostics.f_ca_mps2
    b = ctl.step(t_s=0.0, own=own, peers={}, leader_id=1, command=CMD, hazards=[hz]).diagnostics.f_ca_mps2
    assert a == b == pytest.approx(pair_force(600.0, 599.6, 1.0, P, i_id=1, j_id=3), rel=1e-14)


def test_f_ca_in_a_v_of_ten_is_two_ninths_of_the_pair_force() -> None:
    """GIVEN the v10 graph and one overlapping neighbour of follower 2
    WHEN the other eight states are missing
    THEN f_ca = 2/9 of the pair force (N_all = 10), not the pair force of a 2-UAV swarm."""
    sc = load_scenario("v10")
    g = FormationGraph(sc.leader_id, [u.id for u in sc.uavs], sc.edges)
    ctl = _controller(2, g)
    own = _state(2, 5.0, -8.66, 600.2)
    lead = _state(1, 0.0, 0.0, 600.0)
    near3 = _state(3, 6.5, -8.66, 600.0)
    f = ctl.step(t_s=0.0, own=own, peers={1: lead, 3: near3}, leader_id=1, command=CMD).diagnostics.f_ca_mps2
    assert f == pytest.approx(2.0 / 9.0 * pair_force(600.2, 600.0, 1.5, P, i_id=2, j_id=3), rel=1e-14)


# ---------------------------------------------------------------------------------------
# 3. The unit of k_h
# ---------------------------------------------------------------------------------------


def _dims(unit: str) -> dict[str, int]:
    """Exponents of a unit string such as "m^4/s^2", "1/s^2", "m/s^2", "m"."""
    out: dict[str, int] = {}
    num, _, den = unit.partition("/")
    for part, sign in ((num, 1), (den, -1)):
        for tok in filter(None, re.split(r"[ *]", part)):
            if tok == "1":
                continue
            base, _, exp = tok.partition("^")
            out[base] = out.get(base, 0) + sign * int(exp or 1)
    return {k: v for k, v in out.items() if v}


def _mul(*dims: dict[str, int]) -> dict[str, int]:
    out: dict[str, int] = {}
    for d in dims:
        for k, v in d.items():
            out[k] = out.get(k, 0) + v
    return {k: v for k, v in out.items() if v}


def _unit_of(group: type, name: str) -> dict[str, int]:
    return _dims(next(f for f in dataclasses.fields(group) if f.name == name).metadata["unit"])


def test_k_h_unit_makes_eq9_a_potential_and_eq13_an_acceleration() -> None:
    """GIVEN the declared units of params.py (gamma0, k_h, max_accel_mps2)
    WHEN Eq. 28's terms and Eq. 13 are checked dimensionally
    THEN 1/2 gamma0 h^2 (m^2/s^2) and U_ij = k_h/2 (1/(|dh|+1 m))^2 share a unit, and
    -dU/dh is an acceleration: k_h is m^4/s^2 (m^3/s^2 fails all three)."""
    m = {"m": 1}
    k_h = _unit_of(VerticalParams, "k_h")
    assert k_h == {"m": 4, "s": -2}
    u_ij = _mul(k_h, {"m": -2})  # the bracket is in 1/m
    assert u_ij == _mul(_unit_of(VerticalParams, "gamma0"), m, m) == _dims("m^2/s^2")
    assert _mul(u_ij, {"m": -1}) == _unit_of(VerticalParams, "max_accel_mps2") == _dims("m/s^2")
    assert _dims("m^3/s^2") != k_h and _dims("1/s^2") == {"s": -2}


def test_eq13_force_is_the_metre_derivative_of_eq9() -> None:
    """GIVEN a pair 0.7 m apart vertically, overlapping
    WHEN U_ij (m^2/s^2) is differentiated numerically over a metre of h_i
    THEN it is minus the force (m/s^2) apf_force_on returns for a 3-UAV swarm (factor 1)."""
    e = 1e-6
    fd = -(pair_potential(0.7 + e, 1.0, P) - pair_potential(0.7 - e, 1.0, P)) / (2 * e)
    f = apf_force_on(2, 600.7, (1.0, 0.0), [(1, 600.0, (0.0, 0.0)), (3, 650.0, (0.0, 0.0))], 3, P)
    np.testing.assert_allclose(f, fd, rtol=1e-7)
    np.testing.assert_allclose(f, 5.5 * (1 / 1.7 - 0.25) / 1.7**2, rtol=1e-12)


# ---------------------------------------------------------------------------------------
# 4. A close pair in the V of ten
# ---------------------------------------------------------------------------------------

# UAV 3 (slot: left, first rank) placed 1.5 m right of UAV 2 (right, first rank), 5 cm above:
# both inside each other's safe region (l < 2r = 7 m, |dh| < dh = 3 m), 1.5 m apart in 3D.
PAIR_START = {"x_m": 6.5, "y_m": -8.66, "h_m": 600.05}


def _v10_close_pair():
    sc = load_scenario("v10")
    uavs = tuple(dataclasses.replace(u, **PAIR_START) if u.id == 3 else u for u in sc.uavs)
    return dataclasses.replace(sc, uavs=uavs)


def test_v10_close_pair_opens_its_vertical_gap_in_exact_states() -> None:
    """GIVEN the v10 graph and positions, UAV 3 held 1.5 m from UAV 2 (safe regions
    overlapping for good), 5 cm above it, exact states (the paper runner: the flight code's
    law, N_all = 10)
    WHEN 40 s are flown
    THEN the pair keeps its order, the gap opens from 0.05 m to a settled 0.305 m (the
    consensus pull of the V balancing 2/9 of the pair force; the law does not promise
    dh = 3 m, the triangle settles at 0.402/0.804 m), and V never increases."""
    sc = _v10_close_pair()
    g = FormationGraph(sc.leader_id, [u.id for u in sc.uavs], sc.edges)
    by_id = {u.id: u for u in sc.uavs}
    run = simulate_vertical(with_ca=True, params=sc.vertical, graph=g,
                            h0=[by_id[u].h_m for u in g.uav_ids], vh0=[0.0] * 10, offsets=[0.0] * 10,
                            xy_m=[(by_id[u].x_m, by_id[u].y_m) for u in g.uav_ids],
                            duration_s=40.0, dt_s=5e-3, sample_dt_s=0.05)
    gap = run.gap(3, 2)
    print(f"v10 exact-state pair 3-2: {gap[0]:.3f} m -> {gap[-1]:.4f} m (max {gap.max():.4f}); "
          f"max |f_ca| {np.abs(run.f_ca_mps2).max():.3f} m/s^2")
    assert np.all(gap > 0.0)
    assert np.ptp(gap[run.t_s >= 30.0]) < 1e-6
    np.testing.assert_allclose(gap[-1], 0.3053, atol=5e-4)
    assert np.abs(run.f_ca_mps2).max() <= 2.0 / 9.0 * P.k_h * P.safe_height_m / (P.safe_height_m + 1.0)
    assert v_increase(run)[1] <= 1e-9


@pytest.fixture(scope="module")
def v10_pair_runs() -> dict[str, object]:
    sc = _v10_close_pair()
    return {av: Harness(sc, avoidance=av, sample_every=1).run(20.0) for av in ("composite", "improved")}


def test_v10_close_pair_separates_in_the_harness_without_contact(v10_pair_runs) -> None:
    """GIVEN v10 in the harness (estimates, point-mass plant) with UAV 3 started inside UAV
    2's safe region, 1.5 m away and 5 cm above
    WHEN 20 s are flown
    THEN there is no contact (3D distance > contact radius 1 m), the safe regions stop
    overlapping within 6 s for good, the vertical APF acts on the pair with N_all = 10
    (|f_ca| never above 2/9 k_h dh/(dh+1) = 0.917 m/s^2) and from 15 s on no two UAVs are
    within 2r of each other."""
    res = v10_pair_runs["composite"]
    s = res.summary()
    tr = res.truth
    i2, i3 = tr.ids.index(2), tr.ids.index(3)
    d = tr.pos_m[:, i3] - tr.pos_m[:, i2]
    lat = np.hypot(d[:, 0], d[:, 1])
    ov = (lat < 2 * P.safe_radius_m) & (np.abs(d[:, 2]) < P.safe_height_m)
    pair = s["pairs"]["2-3"]
    gap_ov = float(np.max(np.abs(d[ov, 2])))
    no_apf = v10_pair_runs["improved"].truth
    d0 = no_apf.pos_m[:, i3] - no_apf.pos_m[:, i2]
    ov0 = (np.hypot(d0[:, 0], d0[:, 1]) < 2 * P.safe_radius_m) & (np.abs(d0[:, 2]) < P.safe_height_m)
    print(f"v10 harness pair 2-3: min 3D {pair['min_distance_m']:.3f} m, overlap {pair['overlap_time_s']:.2f} s "
          f"(last {tr.t_s[ov][-1]:.2f} s), largest |dh| while overlapping {gap_ov:.3f} m "
          f"(without the vertical APF: {float(np.max(np.abs(d0[ov0, 2]))):.3f} m), "
          f"max |f_ca| {np.nanmax(np.abs(res.f_ca[:, [i2, i3]])):.3f} m/s^2")
    assert s["contacts"] == 0
    assert pair["min_distance_m"] > res.scenario.safety.contact_radius_m
    assert ov[0] and tr.t_s[ov][-1] < 6.0
    f_pair = np.abs(res.f_ca[:, [i2, i3]])
    assert 0.5 < np.nanmax(f_pair) <= 2.0 / 9.0 * P.k_h * P.safe_height_m / (P.safe_height_m + 1.0)
    late = tr.pos_m[tr.t_s >= 15.0]
    rel = late[:, :, None, :2] - late[:, None, :, :2]
    dist = np.hypot(rel[..., 0], rel[..., 1]) + np.eye(len(tr.ids)) * 1e9
    assert dist.min() > 2 * P.safe_radius_m  # the V has re-formed: nobody within 2r of anybody
