"""Feasibility of an encounter before it is flown (zenflock.campaign.feasibility, issue 13).

Constructed cases, each one failing if a part of the rule were wrong: the threat test on
the nominal path (straight, turned by a scripted command, climbed, timed by the wind), the
detection from the sensing range and an obstacle's appear_s, the escapes' kinematic
limits (a late wide cylinder cannot be turned around but a thin one can be climbed over),
the monotonic effect of the reaction time, and the exact min clearance against a brute
force over every UAV and sample.

Frame: ENU metres (x east, y north, h up), headings deg clockwise from north. The base
case is the paper's triangle (leader 1 at (0, 0, 600 m), followers 2 right, 3 left, side
10 m) heading north at 56 m/s.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose

from onboard.core.horizontal import slot_offsets
from zenflock.campaign import feasibility as fz
from zenflock.campaign.feasibility import (
    ESCAPES,
    MANEUVER_ORDER,
    NONE_NEEDED,
    Feasibility,
    classify,
)
from zenflock.config import Scenario, load_scenario, scenario_from_dict

V_MPS = 56.0
DT_S = 0.02
HEADON_SURFACE_S = (3000.0 - 15.0) / (2 * V_MPS)  # head-on at 3 km, r 15 m: leader on its surface


def triangle(obstacles: list[dict[str, Any]], **over: Any) -> Scenario:
    """The paper's triangle heading north at 56 m/s, 600 m, 60 s, with these obstacles;
    `over` replaces top-level keys or (dict values) updates tables."""
    d: dict[str, Any] = {
        "name": "feasibility_case", "duration_s": 60.0,
        "formation": {"shape": "triangle", "spacing_m": 10.0},
        "uav": [{"id": 1, "role": "leader", "x_m": 0.0, "y_m": 0.0, "h_m": 600.0},
                {"id": 2, "x_m": 5.0, "y_m": -8.66, "h_m": 600.0},
                {"id": 3, "x_m": -5.0, "y_m": -8.66, "h_m": 600.0}],
        "leader_command": {"altitude_m": 600.0, "heading_deg": 0.0, "airspeed_mps": V_MPS},
        "obstacle": obstacles,
    }
    for k, v in over.items():
        d[k] = {**d[k], **v} if isinstance(v, dict) and isinstance(d.get(k), dict) else v
    return scenario_from_dict(d)


def cylinder(oid: str = "o", *, x: float = 0.0, y: float = 1500.0, vx: float = 0.0, vy: float = 0.0,
             r: float = 15.0, base: float = 570.0, height: float = 60.0, appear: float = 0.0) -> dict[str, Any]:
    return {"oid": oid, "x_m": x, "y_m": y, "vx_mps": vx, "vy_mps": vy, "radius_m": r,
            "base_m": base, "height_m": height, "appear_s": appear}


def headon(appear_s: float = 0.0, **over: Any) -> Scenario:
    """A cylinder 3 km ahead closing at 112 m/s: the leader meets its surface at 26.6 s."""
    return triangle([cylinder("enemy", y=3000.0, vy=-V_MPS, appear=appear_s)], **over)


# --- the threat, on the nominal path -------------------------------------------------------

def test_a_static_obstacle_far_off_the_path_is_no_threat() -> None:
    """GIVEN a cylinder 2 km east of a path flown north WHEN classified
    THEN not threatened, avoidable with no maneuver, nothing detected; the nominal min
    clearance is the right follower's (x = 5 m): 2000 - 5 - 15 m."""
    f = classify(triangle([cylinder(x=2000.0)]))
    assert (f.threatened, f.avoidable, f.maneuver) == (False, True, NONE_NEEDED)
    assert f.detect_s is None and f.react_s is None and f.first_entry_s is None
    assert_allclose(f.nominal_min_clearance_m, 1980.0, atol=1e-3)
    assert f.best_clearance_m == f.nominal_min_clearance_m
    assert "no maneuver needed" in f.reason


def test_no_obstacle_at_the_formations_heights_is_no_threat() -> None:
    """GIVEN a cylinder on the path but below the formation (0..500 m) THEN its clearance
    is never counted (+inf): not threatened."""
    f = classify(triangle([cylinder(base=0.0, height=500.0)]))
    assert not f.threatened and f.nominal_min_clearance_m == math.inf


def test_nominal_min_clearance_is_the_brute_force_one_over_every_uav_and_sample() -> None:
    """GIVEN a V of 5 flying a straight line (closed form) on heading 020 with altitude
    offsets, so a 6 m tall obstacle's band (597..603 m) holds the leader and UAV 5 only, and
    a cylinder crossing the path of UAV 2 (at 608 m, out of the band) WHEN classified THEN
    nominal_min_clearance_m equals the brute-force min over the UAVs in the band and every
    sample of |p_i - c| - r (evaluation.obstacle_clearances' definition), not the closer
    pass of UAV 2."""
    offsets = {"2": 8.0, "3": 8.0, "4": -8.0, "5": 0.0}
    ob = cylinder(x=804.7, y=982.6, vx=-21.0, vy=3.0, r=6.0, base=597.0, height=6.0)
    uavs = [{"id": 1, "role": "leader", "x_m": 0.0, "y_m": 0.0, "h_m": 600.0, "heading_deg": 20.0}]
    uavs += [{"id": i, "x_m": 0.0, "y_m": 0.0, "h_m": 600.0, "heading_deg": 20.0} for i in (2, 3, 4, 5)]
    sc = triangle([ob], uav=uavs, formation={"shape": "v", "altitude_offsets_m": offsets},
                  leader_command={"heading_deg": 20.0}, duration_s=40.0)
    f = classify(sc, dt_s=DT_S)
    t = np.arange(2001) * DT_S
    psi = math.radians(20.0)
    fwd, right = np.array([math.sin(psi), math.cos(psi)]), np.array([math.cos(psi), -math.sin(psi)])
    slots = {1: (0.0, 0.0), **slot_offsets((2, 3, 4, 5), shape="v", spacing_m=10.0)}
    c = np.stack([804.7 - 21.0 * t, 982.6 + 3.0 * t], axis=1)
    per: dict[int, float] = {}
    for uid, (a, r) in slots.items():
        p = (a * fwd + r * right)[None, :] + V_MPS * t[:, None] * fwd[None, :]
        per[uid] = float(np.min(np.hypot(*(p - c).T) - 6.0))
    in_band = min(per[1], per[5])
    assert per[2] < in_band - 1.0  # the height test matters here
    assert_allclose(f.nominal_min_clearance_m, in_band, atol=1e-6)


def test_a_scripted_turn_is_flown_at_the_turn_rate_limit() -> None:
    """GIVEN a command to turn east at 20 s and a cylinder on the line flown after the turn
    WHEN classified THEN threatened, first entry when the leader (ahead of the followers)
    is 18.5 m from its centre: a 90 deg turn at omega = deg(11/56) = 11.25 deg/s takes 8 s
    on a radius 56/omega = 285.2 m, from (0, 1120) to (285.2, 1405.2), then east at 56 m/s.
    Without the command the same cylinder is no threat."""
    radius = V_MPS / math.radians(math.degrees(11.0 / V_MPS))
    ob = cylinder(x=radius + 1000.0, y=1120.0 + radius, base=0.0, height=1000.0)
    turned = triangle([ob], command=[{"at_s": 20.0, "kind": "leader", "heading_deg": 90.0}])
    f = classify(turned)
    assert f.threatened
    assert_allclose(f.first_entry_s, 28.0 + (1000.0 - 18.5) / V_MPS, atol=0.05)
    assert not classify(triangle([ob])).threatened


@pytest.mark.parametrize("y_m,threat", [(280.0, False), (1500.0, True)])
def test_a_commanded_climb_is_flown_at_the_climb_rate_limit(y_m: float, threat: bool) -> None:
    """GIVEN a climb to 700 m commanded at t = 0 (5 m/s: 650 m, the obstacle's base, at
    10 s) WHEN the cylinder is on the path 280 m ahead (5 s: 625 m) THEN no threat; 1500 m
    ahead (26.8 s: 700 m) THEN a threat."""
    sc = triangle([cylinder(y=y_m, base=650.0, height=100.0)], leader_command={"altitude_m": 700.0})
    assert classify(sc).threatened is threat


@pytest.mark.parametrize("east_mps", [0.0, 8.0, -8.0])
def test_a_crosswind_does_not_drift_the_course_held(east_mps: float) -> None:
    """GIVEN a cylinder 100 m east of the path, 1.5 km ahead (80 m clear without wind)
    WHEN an 8 m/s crosswind blows either way THEN still no threat, at the same clearance:
    the leader holds its course over ground and crabs into the wind (hz.leader_accel)."""
    f = classify(triangle([cylinder(x=100.0)], wind={"east_mps": east_mps}))
    assert not f.threatened
    assert_allclose(f.nominal_min_clearance_m, 100.0 - 5.0 - 15.0, atol=1e-3)


@pytest.mark.parametrize("north_mps,threat", [(0.0, True), (6.0, False), (-6.0, False)])
def test_a_head_or_tailwind_changes_when_the_formation_arrives(north_mps: float, threat: bool) -> None:
    """GIVEN a cylinder (r 10 m) crossing the path westward at 30 m/s, timed to be on the
    leader at 20 s in still air WHEN the wind along the path is 0 THEN a threat; with 6 m/s
    of tail- or headwind the formation is there 120 m early or late THEN it misses."""
    ob = cylinder(x=600.0, y=20.0 * V_MPS, vx=-30.0, r=10.0)
    assert classify(triangle([ob], wind={"north_mps": north_mps})).threatened is threat


# --- the shipped encounters ------------------------------------------------------------------

@pytest.mark.parametrize("name,detect_s", [
    ("encounter_static", (1500.0 - 15.0 - 500.0) / V_MPS),  # the leader 500 m from the surface
    ("encounter_headon", (3000.0 - 15.0 - 500.0) / (2 * V_MPS)),
    ("encounter_crossing", None),
])
def test_the_shipped_encounters_are_threatened_and_avoidable(name: str, detect_s: float | None) -> None:
    """GIVEN each shipped encounter WHEN classified with the defaults THEN threatened and
    avoidable by a turn, detected when the obstacle comes within the 500 m sensing range,
    reacting 1 s later, before the nominal entry; the named escape is one of ESCAPES."""
    f = classify(load_scenario(name))
    assert f.threatened and f.avoidable, f.reason
    assert f.maneuver in MANEUVER_ORDER and f.maneuver.startswith("turn")
    assert f.nominal_min_clearance_m < 0.0 <= 3.5 <= f.best_clearance_m
    assert f.detect_s is not None and f.react_s is not None and f.first_entry_s is not None
    assert_allclose(f.react_s, f.detect_s + fz.REACTION_S)
    assert f.react_s < f.first_entry_s
    if detect_s is not None:
        assert_allclose(f.detect_s, detect_s, atol=DT_S + 1e-9)
    assert repr(f.maneuver) in f.reason


# --- detection and the escapes' limits -------------------------------------------------------

def test_a_headon_obstacle_appearing_1_5_s_before_impact_is_unavoidable() -> None:
    """GIVEN the head-on cylinder (112 m/s closing) appearing 1.5 s before the leader meets
    its surface WHEN classified THEN detected at once (168 m < 500 m sensing), reacting
    0.5 s before impact, too late for any escape: unavoidable, the best named."""
    f = classify(headon(appear_s=HEADON_SURFACE_S - 1.5), reaction_s=1.0)
    assert f.threatened and not f.avoidable and f.maneuver is None
    assert_allclose(f.detect_s, HEADON_SURFACE_S - 1.5, atol=DT_S + 1e-9)
    assert f.best_clearance_m < 3.5
    best = next(e.name for e in ESCAPES if repr(e.name) in f.reason)
    assert best in MANEUVER_ORDER and "no maneuver from" in f.reason


def test_the_same_obstacle_appearing_10_s_before_is_avoidable() -> None:
    """GIVEN the same cylinder appearing 10 s before impact (1.1 km away) WHEN classified
    THEN detected only inside the sensing range (4.5 s before), still avoidable."""
    f = classify(headon(appear_s=HEADON_SURFACE_S - 10.0))
    assert f.threatened and f.avoidable, f.reason
    assert_allclose(f.detect_s, (3000.0 - 15.0 - 500.0) / (2 * V_MPS), atol=DT_S + 1e-9)


@pytest.mark.parametrize("sensing_m,avoidable", [(50.0, False), (2000.0, True)])
def test_a_wide_cylinder_ahead_needs_an_early_detection(sensing_m: float, avoidable: bool) -> None:
    """GIVEN a static cylinder of radius 400 m dead ahead (surface 2.6 km away), taller
    than the ceiling (no vertical escape) WHEN sensed from 50 m THEN the reaction 1 s later
    comes after the entry: unavoidable; WHEN sensed from 2 km THEN a turn clears it."""
    ob = cylinder(y=3000.0, r=400.0, base=0.0, height=3000.0)
    f = classify(triangle([ob], safety={"sensing_range_m": sensing_m}), reaction_s=1.0)
    assert f.threatened and f.avoidable is avoidable, f.reason
    if avoidable:
        assert f.maneuver is not None and f.maneuver.startswith("turn")
    else:
        assert f.react_s is not None and f.first_entry_s is not None and f.first_entry_s < f.react_s
        assert "after the entry" in f.reason


def test_only_a_climb_clears_a_thin_wide_cylinder_seen_late() -> None:
    """GIVEN a cylinder of radius 400 m dead ahead but only 10 m tall (595..605 m, the
    formation at 600 m) sensed from 200 m: the reaction (0.5 s) is 172 m before its surface
    WHEN classified THEN no turn or speed change clears its radius, but climbing 5 m (the
    flight-path angle ramping at 10 deg/s) does: avoidable by "climb". With a ceiling at
    603 m the climb stops inside the band and "descend" is the escape."""
    ob = cylinder(y=3000.0, r=400.0, base=595.0, height=10.0)
    f = classify(triangle([ob], safety={"sensing_range_m": 200.0}))
    assert f.threatened and f.avoidable and f.maneuver == "climb", f.reason
    g = classify(triangle([ob], safety={"sensing_range_m": 200.0, "altitude_ceiling_m": 603.0}))
    assert g.avoidable and g.maneuver == "descend", g.reason
    h = classify(triangle([cylinder(y=3000.0, r=400.0, base=0.0, height=3000.0)],
                          safety={"sensing_range_m": 200.0}))
    assert not h.avoidable, "a turn must not clear the same radius from 144 m"


def test_reacting_later_never_turns_unavoidable_into_avoidable() -> None:
    """GIVEN the shipped head-on encounter WHEN classified with reaction times 0..5 s
    THEN detection does not move, react_s = detect_s + reaction_s, and once unavoidable it
    stays unavoidable; the sweep crosses from avoidable to unavoidable."""
    sc = load_scenario("encounter_headon")
    results = [classify(sc, reaction_s=r) for r in np.arange(0.0, 5.01, 0.25)]
    assert len({f.detect_s for f in results}) == 1
    for r, f in zip(np.arange(0.0, 5.01, 0.25), results, strict=True):
        assert_allclose(f.react_s, f.detect_s + r)
    flags = [f.avoidable for f in results]
    assert flags[0] and not flags[-1], flags
    first_no = flags.index(False)
    assert not any(flags[first_no:]), flags


# --- the bound-and-refine evaluation is exact ------------------------------------------------

def _brute_force(sc: Scenario, f: Feasibility) -> tuple[np.ndarray, float]:
    """Min clearance of every escape over every UAV, obstacle and sample, and the
    nominal's, without the bounds."""
    model = fz._Model(sc, DT_S)
    fm = fz._formation(sc)
    n = fz._step_index(sc.duration_s, DT_S)
    ob = fz._obstacles(sc, np.arange(n + 1) * DT_S)
    nom, in_force = fz._nominal(sc, model, n)
    assert f.react_s is not None
    r = fz._step_index(f.react_s, DT_S)

    def every(p: fz._Path, obs: fz._Obstacles) -> np.ndarray:
        m, o, k = (a.ravel() for a in np.meshgrid(np.arange(p.x_m.shape[0]), np.arange(len(obs.oid)),
                                                   np.arange(p.x_m.shape[1]), indexing="ij"))
        return fz._clearance_at(p, fm, obs, m, o, k).reshape(p.x_m.shape[0], -1).min(axis=1)

    prefix = every(fz._Path(*(a[:, :r] for a in nom.arrays())), fz._Obstacles(
        ob.oid, ob.cx_m[:, :r], ob.cy_m[:, :r], ob.radius_m, ob.base_m, ob.top_m, ob.exists[:, :r]))[0]
    esc = fz._escape_paths(nom, model, r, n - r, fz._in_force(in_force, r))
    return np.minimum(prefix, every(esc, ob.since(r))), float(every(nom, ob)[0])


@pytest.mark.parametrize("case", ["crossing", "v10_three", "late"])
def test_min_clearances_equal_the_brute_force_ones(case: str) -> None:
    """GIVEN a crossing encounter, a V of 10 with three obstacles (one flying alongside at
    the formation's speed, where the bounds prune nothing) and a late, unavoidable one
    WHEN classified THEN the nominal and best clearances and the named escape are those of
    a brute force over every UAV, obstacle and sample of every escape."""
    if case == "crossing":
        sc = load_scenario("encounter_crossing")
    elif case == "late":
        sc = headon(appear_s=HEADON_SURFACE_S - 1.5)
    else:
        uavs = [{"id": 1, "role": "leader", "x_m": 0.0, "y_m": 0.0, "h_m": 600.0}]
        uavs += [{"id": i, "x_m": 0.0, "y_m": 0.0, "h_m": 600.0} for i in range(2, 11)]
        sc = triangle([cylinder("a", y=1500.0), cylinder("b", x=1500.0, y=1400.0, vx=-V_MPS, r=20.0),
                       cylinder("c", x=120.0, y=-200.0, vy=V_MPS)],
                      uav=uavs, formation={"shape": "v"}, duration_s=40.0)
    f = classify(sc, dt_s=DT_S)
    per, nominal = _brute_force(sc, f)
    assert_allclose(f.nominal_min_clearance_m, nominal, atol=1e-9)
    assert_allclose(f.best_clearance_m, per.max(), atol=1e-9)
    clears = np.nonzero(per >= 3.5)[0]
    assert f.maneuver == (MANEUVER_ORDER[clears[0]] if clears.size else None)
    assert f.avoidable is bool(clears.size)


def test_inputs_out_of_range_are_refused() -> None:
    """GIVEN a scenario WHEN dt_s <= 0, a negative reaction time or a non-finite margin
    THEN ValueError naming the argument."""
    sc = load_scenario("encounter_static")
    for kw, name in (({"dt_s": 0.0}, "dt_s"), ({"reaction_s": -1.0}, "reaction_s"),
                     ({"margin_m": math.nan}, "margin_m"), ({"horizon_s": -5.0}, "horizon_s")):
        with pytest.raises(ValueError, match=name):
            classify(sc, **kw)
