"""Formations of formations flown in the in-process harness (issue 16): the shipped
multi-formation scenarios, the deconfliction of crossing groups and the degraded modes
per formation. The harness steps the very AgentCore the agents fly (`agent_io.core_for`);
tests/test_one_system.py holds the two to the same trajectories.

Runs are shortened (commands earlier, groups closer) to keep the suite fast; the
geometry, speeds and laws are the shipped scenarios'.
"""

from __future__ import annotations

import dataclasses

import pytest

from onboard.core.formations import cascade_matrix, is_hurwitz
from sim_bridge.harness import Harness
from zenflock.config import FaultSpec, load_scenario

MULTI = ("two_triangles", "three_triangles", "crossing_triangles")


@pytest.mark.parametrize("name", MULTI)
def test_shipped_cascades_are_hurwitz(name: str) -> None:
    # the whole cascaded vertical loop (Theorem 3 does not cover leaders that follow leaders)
    sc = load_scenario(name)
    A, order = cascade_matrix(sc.formation_set(), sc.vertical.gamma0, sc.vertical.gamma1)
    assert len(order) == len(sc.uav_ids) - len(sc.formation_set().groups())
    assert is_hurwitz(A)


def _early(sc, *, climb_s: float, turn_s: float, duration_s: float):
    """sc with its climb and turn commands moved earlier, judged from settle 3 s."""
    cmds = []
    for c in sc.commands:
        at = climb_s if c.message.altitude_m is not None else turn_s
        cmds.append(dataclasses.replace(c, at_s=at))
    return dataclasses.replace(sc, commands=tuple(cmds), duration_s=duration_s,
                               safety=dataclasses.replace(sc.safety, settle_time_s=3.0))


def test_three_triangles_keep_their_places_through_a_climb_and_a_turn() -> None:
    # GIVEN three triangles side by side (B 40 m right of A, C 40 m left) climbing 30 m at 4 s
    # and turning 60 degrees at 10 s
    sc = _early(load_scenario("three_triangles"), climb_s=4.0, turn_s=10.0, duration_s=32.0)
    h = Harness(sc)
    d = h.run().summary()
    # THEN nobody touches, the formations stay apart and each keeps its slots
    assert d["contacts"] == 0
    assert d["min_distance_between_formations_m"] > 20.0
    for fid, f in d["formations"].items():
        assert f["max_formation_error_m"] <= sc.safety.max_formation_error_m, (fid, f)
        assert f["rms_formation_error_m"] < 4.0, (fid, f)
    # the leaders' graph carried the climb: every UAV near 630 m at the end (D = d = 0)
    alts = [a.own.h_m for a in h.agents.values()]
    assert max(abs(z - 630.0) for z in alts) < 2.0, alts
    # B's and C's leaders follow A's leader by the leaders' graph; their followers their own
    assert h.agents[4].leader_id == h.agents[7].leader_id == 1
    assert h.agents[5].leader_id == 4 and h.agents[9].leader_id == 7
    assert d["passed"], d["safety_failures"]


def _crossing(**kw):
    """crossing_triangles with the groups 700 m from the crossing point (CPA at ~12.5 s):
    A flies north, B east, 79 m/s closing."""
    sc = load_scenario("crossing_triangles")
    fs = sc.formation_set()
    shift = 2500.0 - 700.0
    uavs = []
    for u in sc.uavs:
        if fs.formation_of(u.id).id == "A":
            uavs.append(dataclasses.replace(u, y_m=u.y_m + shift))
        else:
            uavs.append(dataclasses.replace(u, x_m=u.x_m + shift))
    return dataclasses.replace(sc, uavs=tuple(uavs), duration_s=22.0, **kw)


def test_crossing_groups_take_layers_and_pass() -> None:
    sc = _crossing()
    h = Harness(sc)
    d = h.run().summary()
    assert d["contacts"] == 0
    # vertical layers: 15 m apart (each group half of it), minus the formations' own spread
    assert d["min_distance_between_formations_m"] >= 10.0, d["min_distance_between_formations_m"]
    c = d["counters"]
    assert c["1"]["deconfliction_ticks"] > 0 and c["4"]["deconfliction_ticks"] > 0
    assert d["passed"], d["safety_failures"]


@pytest.mark.parametrize("how", ["no deconfliction", "avoidance off"])
def test_crossing_groups_collide_without_deconfliction(how: str) -> None:
    # the vertical APF alone (Eq. 9) acts while the safe regions overlap: under 0.1 s at 79 m/s
    if how == "no deconfliction":
        sc = _crossing(deconfliction=dataclasses.replace(load_scenario("crossing_triangles").deconfliction,
                                                         enabled=False))
        avoidance = "composite"
    else:
        sc, avoidance = _crossing(), "off"
    d = Harness(sc, avoidance=avoidance).run().summary()
    assert d["contacts"] >= 1, d["min_distance_m"]
    assert d["counters"]["1"]["deconfliction_ticks"] == 0


def _lose(name: str, uav: int, at_s: float, duration_s: float):
    sc = load_scenario(name)
    return dataclasses.replace(sc, faults=(FaultSpec(kind="agent_lost", uav=uav, at_s=at_s),),
                               duration_s=duration_s, commands=())


def test_lead_leader_lost_passes_the_group_lead_to_the_next_formation() -> None:
    # GIVEN three triangles; A's leader (the group's lead) loses its agent at 5 s
    h = Harness(_lose("three_triangles", 1, 5.0, 20.0))
    d = h.run().summary()
    # THEN B's leader leads the group, A's lowest live member leads A and follows B, and
    # nobody flies into the lost airframe (which holds its course in A's old place)
    fs = h.agents[4].formations
    assert fs.groups()[0][0] == "B" and fs.get("A").follows == "B" and fs.get("A").leader_id == 2
    assert all(a.formations == fs for a in h.agents.values())  # every agent took the same set
    assert h.agents[4].is_leader and h.agents[4].serves_leader_key
    assert h.agents[2].leader_id == 4 and h.agents[3].leader_id == 2 and h.agents[7].leader_id == 4
    assert d["contacts"] == 0
    assert d["passed"], d["safety_failures"]


def test_following_leader_lost_hands_its_formation_to_its_lowest_member() -> None:
    h = Harness(_lose("three_triangles", 4, 5.0, 20.0))
    d = h.run().summary()
    fs = h.agents[1].formations
    assert fs.get("B").leader_id == 5 and fs.get("B").follows == "A"
    assert h.agents[5].leader_id == 1 and h.agents[6].leader_id == 5  # 5 follows A's leader now
    assert not h.agents[5].is_leader  # it follows the lead leader by the leaders' graph
    assert h.agents[1].formations.groups()[0][0] == "A"
    assert d["contacts"] == 0
    assert d["passed"], d["safety_failures"]
