"""A dead onboard computer must not cause a collision (the pure core and the harness).

GIVEN a formation in the in-process harness (the same AgentCore the agent processes run)
WHEN one UAV's agent is lost for good (scenario fault ``agent_lost``: its airframe holds
heading, altitude and airspeed) in steady flight, during the climb or just before the
leader's turn THEN no two live UAVs and no live UAV and the lost airframe have their safe
regions overlapping (distance < 2r while the vertical gap < dh), there is no contact, and
the lead passes by the rule when the leader is lost. The old behaviour (policy "drop":
lost peers leave the avoidance, re-slot by sorted ids) is flown too and collides, so the
case is real. Unit tests: the slot assignment (least travel, no crossings, blocked slots)
and the lost-link prediction.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from onboard.core.hazards import AirframeTrack, Hazard, LostLinkModel
from onboard.core.measurements import TrafficReport
from onboard.core.slots import SlotPlan, assign_min_travel, candidate_slots, slot_offset
from onboard.core.types import KinematicState, LeaderCommand
from sim_bridge.harness import Harness
from zenflock.config import FaultSpec, load_scenario

SPACING = 10.0


# ---------------------------------------------------------------------------------------
# Slots
# ---------------------------------------------------------------------------------------


def test_follower_loss_moves_nobody_and_blocks_its_slot() -> None:
    """GIVEN the triangle WHEN follower 2 (right slot) is lost and its slot blocked THEN 3 keeps the left slot."""
    plan = SlotPlan()
    assert plan.update(leader_id=1, followers=[2, 3], spacing_m=SPACING) == {2: 0, 3: 1}
    assert plan.update(leader_id=1, followers=[3], blocked=[0], spacing_m=SPACING) == {3: 1}
    # the old rule (sorted ids) moves 3 into the lost airframe's slot
    old = SlotPlan(policy="sorted")
    old.update(leader_id=1, followers=[2, 3], spacing_m=SPACING)
    assert old.update(leader_id=1, followers=[3], blocked=[0], spacing_m=SPACING) == {3: 0}


def test_leader_loss_takes_the_nearer_side() -> None:
    """GIVEN the triangle WHEN the leader is lost and 2 leads THEN 3 (10 m left of 2) takes 2's
    left slot (10 m of travel), not its right one (17.3 m, behind 2)."""
    plan = SlotPlan()
    plan.update(leader_id=1, followers=[2, 3], spacing_m=SPACING)
    assert plan.update(leader_id=2, followers=[3], spacing_m=SPACING) == {3: 1}


def test_v5_leader_loss_least_travel() -> None:
    plan = SlotPlan()
    plan.update(leader_id=1, followers=[2, 3, 4, 5], spacing_m=SPACING)
    # relative to 2: 4 is in its right slot already, 3 beside it, 5 behind-left
    assert plan.update(leader_id=2, followers=[3, 4, 5], spacing_m=SPACING) == {3: 1, 4: 0, 5: 3}


def test_release_of_a_block_moves_nobody() -> None:
    plan = SlotPlan()
    plan.update(leader_id=1, followers=[2, 3, 4, 5], spacing_m=SPACING)
    blocked = plan.update(leader_id=1, followers=[2, 4, 5], blocked=[1], spacing_m=SPACING)
    assert blocked == {2: 0, 4: 2, 5: 3}
    assert plan.update(leader_id=1, followers=[2, 4, 5], blocked=[], spacing_m=SPACING) == blocked


def test_candidate_slots_fill_ranks_front_to_back() -> None:
    assert candidate_slots(3) == ([0, 1], [2, 3])
    assert candidate_slots(3, blocked=[0]) == ([1, 2, 3], [])
    assert candidate_slots(1) == ([], [0, 1])


def _cross(a, b, c, d) -> bool:
    """Proper intersection of segments ab and cd."""
    def orient(p, q, r) -> float:
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])
    o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
    return o1 * o2 < -1e-9 and o3 * o4 < -1e-9


@pytest.mark.parametrize("seed", range(30))
def test_min_travel_assignment_has_no_crossing_paths(seed: int) -> None:
    """GIVEN random start points of n followers WHEN assigned to the formation's slots by least
    travel THEN no two straight paths cross, and no permutation is shorter."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 6))
    starts = {10 + k: (float(rng.uniform(-40, 5)), float(rng.uniform(-25, 25))) for k in range(n)}
    mandatory, optional = candidate_slots(n)
    got = assign_min_travel(starts, mandatory, optional, spacing_m=SPACING)
    assert set(got) == set(starts) and set(mandatory) <= set(got.values())
    paths = [(starts[u], slot_offset(k, SPACING)) for u, k in got.items()]
    for (a, b), (c, d) in itertools.combinations(paths, 2):
        assert not _cross(a, b, c, d)
    total = sum(math.dist(a, b) for a, b in paths)
    slots = mandatory + optional
    for perm in itertools.permutations(slots, n):
        if set(mandatory) <= set(perm):
            assert total <= sum(math.dist(starts[u], slot_offset(k, SPACING))
                                for u, k in zip(sorted(starts), perm, strict=True)) + 1e-9


# ---------------------------------------------------------------------------------------
# Lost-link prediction
# ---------------------------------------------------------------------------------------


def test_lost_link_prediction_and_correction() -> None:
    """GIVEN a last state climbing at 2 m/s WHEN predicted 5 s on THEN straight at the last
    ground velocity, the altitude captured after the 1 s failsafe delay, uncertainty grown;
    WHEN a broadcast arrives THEN the track moves 0.3 of the way to it (alpha filter) and the
    uncertainty drops to 2 sigma of the filtered noise + 1 m."""
    m = LostLinkModel(drift_mps=1.0, max_accel_mps2=3.0, state_uncertainty_m=1.0)
    st = KinematicState(uav_id=2, stamp_s=10.0, x_m=0.0, y_m=0.0, h_m=600.0, vx_mps=0.0, vy_mps=56.0, vh_mps=2.0)
    tr = AirframeTrack.from_state(st, silent_since_s=10.0, model=m)
    h = tr.predict(15.0, m)
    np.testing.assert_allclose([h.state.x_m, h.state.y_m, h.state.h_m, h.state.vh_mps], [0.0, 280.0, 602.0, 0.0])
    assert h.uncertainty_m == pytest.approx(1.0 + 5.0 + 0.5 * 3.0 * 1.0)
    rep = TrafficReport(uav_id=2, stamp_s=15.0, x_m=1.0, y_m=281.0, h_m=606.0, vx_mps=0.0, vy_mps=56.0,
                        vh_mps=0.0, pos_sigma_m=1.5, alt_sigma_m=3.0)
    assert tr.correct(rep)
    h2 = tr.predict(16.0, m)
    # the alpha filter: 0.3 of the innovation (1, 1) m at 15 s, then straight on
    assert (h2.state.x_m, h2.state.y_m) == pytest.approx((0.3, 336.3))
    assert h2.state.h_m == pytest.approx(602.0)  # the held altitude, not the noisy broadcast
    assert h2.uncertainty_m == pytest.approx(2.0 * 1.5 * math.sqrt(0.3 / 1.7) + 1.0 + 1.0)
    assert not tr.correct(dataclasses.replace(rep, stamp_s=14.0))


# ---------------------------------------------------------------------------------------
# The leader's separation from a lost airframe (AgentCore.hazard_separation, hazards)
# ---------------------------------------------------------------------------------------


def _leader_core():
    return Harness(load_scenario("default")).agents[1]


def _north(uav_id: int, t: float, x: float, y: float, h: float, *, valid: bool = True) -> KinematicState:
    return KinematicState(uav_id=uav_id, stamp_s=t, x_m=x, y_m=y, h_m=h, vx_mps=0.0, vy_mps=56.0, vh_mps=0.0,
                          valid=valid)


def _hazard(uav_id: int, t: float, x: float, y: float, h: float) -> Hazard:
    return Hazard(state=_north(uav_id, t, x, y, h), uncertainty_m=2.0, source="state", silent_since_s=t)


def test_separation_holds_the_turn_until_clear_even_after_an_earlier_separation() -> None:
    """GIVEN a leader that already separated once (a spurious start-up hazard, cleared, then
    gone) WHEN a lost airframe 10 m away at the formation's altitude appears just before a
    turn to 060 THEN the turn waits (course kept at 000) and the altitude target is over the
    airframe by dh + 2 m; once every member is clear the commanded course is flown.
    Realtime run of 2026-12-16 (kill 2 at 39 s): the old state machine remembered the first
    separation and let the turn sweep UAV 3 across the lost airframe (overlap 1.6 s)."""
    core = _leader_core()
    dh = core.controller.vertical.safe_height_m
    turn = LeaderCommand(altitude_m=630.0, heading_deg=60.0, airspeed_mps=56.0)
    own0 = _north(1, 0.5, 0.0, 0.0, 598.0)
    # start-up: a hazard far below (clear at once), then none
    core.hazard_separation(turn, own0, [_hazard(2, 0.5, 5.0, -8.0, 0.0)], {})
    assert core.hazard_separation(turn, own0, [], {}) == turn
    own = _north(1, 40.0, 0.0, 2240.0, 630.0)
    members = {3: _north(3, 40.0, -5.0, 2231.3, 630.0)}
    out = core.hazard_separation(turn, own, [_hazard(2, 40.0, 5.0, 2231.3, 630.0)], members)
    assert out.heading_deg == pytest.approx(0.0, abs=1e-9) and out.waypoint is None
    assert out.altitude_m == pytest.approx(630.0 + dh + 2.0)
    climbed = {3: dataclasses.replace(members[3], h_m=630.0 + dh + 1.5)}
    own_up = dataclasses.replace(own, h_m=630.0 + dh + 1.5)
    out = core.hazard_separation(turn, own_up, [_hazard(2, 40.5, 5.0, 2259.3, 630.0)], climbed)
    assert out.heading_deg == 60.0


def test_every_leader_tick_runs_the_separation_so_a_start_up_hazard_is_forgotten() -> None:
    """GIVEN a leader that separated from a spurious start-up hazard (cleared at once)
    WHEN it then flies control ticks without any hazard THEN a lost airframe appearing
    next at the formation's altitude holds the turn again (the realtime 2@39 collision:
    the separation ran only on ticks with hazards, so the first one was never ended)."""
    h = Harness(load_scenario("default"))
    h.run(1.0)
    core = h.agents[1]
    turn = LeaderCommand(altitude_m=600.0, heading_deg=60.0, airspeed_mps=56.0)
    own = core.own
    core.hazard_separation(turn, own, [_hazard(2, own.stamp_s, own.x_m + 5.0, own.y_m - 8.7, 0.0)], {})  # far below
    core.control(own.stamp_s + 0.02)  # no hazard on this tick
    here = core.own
    out = core.hazard_separation(turn, here, [_hazard(2, here.stamp_s, here.x_m + 5.0, here.y_m - 8.7, here.h_m)], {})
    assert out.heading_deg == pytest.approx(here.heading_deg)


def test_a_second_hazard_restarts_the_turn_hold() -> None:
    """GIVEN a separation from lost airframe 2 that is already clear WHEN a second lost
    airframe (3) appears at the formation's altitude THEN the course is held again."""
    core = _leader_core()
    dh = core.controller.vertical.safe_height_m
    turn = LeaderCommand(altitude_m=630.0, heading_deg=60.0, airspeed_mps=56.0)
    own = _north(1, 40.0, 0.0, 0.0, 640.0)
    h2 = _hazard(2, 40.0, 5.0, -8.0, 630.0)
    assert core.hazard_separation(turn, own, [h2], {}).heading_deg == 60.0  # 10 m over it: clear
    out = core.hazard_separation(turn, own, [h2, _hazard(3, 40.0, -5.0, -8.0, 640.0 - dh)], {})
    assert out.heading_deg == pytest.approx(0.0, abs=1e-9)


def test_an_invalid_estimate_is_no_base_for_a_silent_peer() -> None:
    """GIVEN a peer whose only state is invalid (its estimator still converging: position 0)
    WHEN it is predicted as a hazard THEN without a broadcast there is none, and with one the
    hazard is where the broadcast says, not at the invalid state's altitude 0."""
    core = _leader_core()
    core.neighbours.update(_north(2, 0.0, 0.0, 0.0, 0.0, valid=False), received_s=0.0)
    assert [h.state.uav_id for h in core.hazards(0.5)] == []
    core.on_traffic(TrafficReport(uav_id=2, stamp_s=0.4, x_m=5.0, y_m=-8.7, h_m=600.0, vx_mps=0.0, vy_mps=56.0,
                                  vh_mps=0.0, pos_sigma_m=1.5, alt_sigma_m=3.0))
    (h,) = core.hazards(0.5)
    assert h.state.h_m == pytest.approx(600.0) and h.source == "traffic"
    assert h.state.y_m == pytest.approx(-8.7 + 56.0 * 0.1)


# ---------------------------------------------------------------------------------------
# The harness: every kill, no overlap
# ---------------------------------------------------------------------------------------


def _fly(name: str, uav: int, at_s: float, *, policy: str = "avoid", duration_s: float = 70.0) -> dict:
    sc = load_scenario(name)
    sc = dataclasses.replace(sc, faults=(FaultSpec(kind="agent_lost", uav=uav, at_s=at_s),),
                             safety=dataclasses.replace(sc.safety, lost_peer_policy=policy))
    r = Harness(sc).run(duration_s)
    s = r.summary()
    s["leader_end"] = int(r.truth.leader_id[-1])
    return s


# steady flight (15 s), during the climb (22 s), just before the turn (39 s); each flown
# until the formation has been judged for a while after the loss (settle_time_s 20 s) and
# through the turn at 40 s
CASES = ([("default", u, t) for u in (1, 2, 3) for t in (15.0, 22.0, 39.0)]
         + [("v5", u, t) for u in (1, 2, 3, 4, 5) for t in (15.0, 39.0)])
DURATION_S = {15.0: 45.0, 22.0: 50.0, 39.0: 65.0}


@pytest.mark.parametrize("name,uav,at_s", CASES)
def test_no_safe_region_overlap_after_an_agent_is_lost(name: str, uav: int, at_s: float) -> None:
    s = _fly(name, uav, at_s, duration_s=DURATION_S[at_s])
    overlaps = {k: p["overlap_time_s"] for k, p in s["pairs"].items() if p["overlap_time_s"] > 0.0}
    assert not overlaps, overlaps
    assert s["contacts"] == 0
    assert s["leader_end"] == (2 if uav == 1 else 1)
    # re-formed: the live followers in slots of the leader of the moment (matched, README)
    assert s["max_formation_error_m"] is not None and s["max_formation_error_m"] < 5.0, s["max_formation_error_m"]


def test_old_behaviour_collides() -> None:
    """GIVEN the triangle WHEN follower 2's agent dies just before the turn under the old
    policy (lost peers dropped, re-slot by sorted ids) THEN UAV 3 makes contact with 2's airframe."""
    s = _fly("default", 2, 39.0, policy="drop", duration_s=50.0)
    assert s["pairs"]["2-3"]["contacts"] >= 1, s["pairs"]["2-3"]
    assert s["pairs"]["2-3"]["overlap_time_s"] > 0.5
