"""Multi-formation scenarios (issue 16): `[[formations]]` and `leader_edges` in the loader.

The shipped files load into the FormationSet they say; every refusal is a ConfigError
naming the field and the formation; single-formation scenarios are one formation "main".
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import tomli_w

from onboard.core.formations import MAIN, FormationError
from zenflock import config
from zenflock.errors import ConfigError

NEW = ("two_triangles", "three_triangles", "crossing_triangles")


def _uavs(n: int) -> str:
    """n [[uav]] tables, ids 1..n, 30 m apart east, no role."""
    return "".join(f"\n[[uav]]\nid = {i}\nx_m = {30.0 * i}\ny_m = 0.0\nh_m = 600.0\n" for i in range(1, n + 1))


def _swarm(formations: str, *, n: int = 6, top: str = 'leader_edges = [["A", "B"]]\n', uavs: str | None = None) -> str:
    """A scenario: top-level lines, then the [[formations]] tables, then the UAVs."""
    return f'name = "case"\nduration_s = 30.0\n{top}\n{formations}\n{_uavs(n) if uavs is None else uavs}'


TWO = """\
[[formations]]
id = "A"
members = [1, 2, 3]
leader = 1

[[formations]]
id = "B"
members = [4, 5, 6]
leader = 4
follows = "A"
slot_m = [0.0, 40.0]
"""


def _refused(text: str) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        config.loads_scenario(text, source="case.toml")
    return info.value


# --- the shipped multi-formation scenarios ---------------------------------------------


def test_new_scenarios_are_shipped():
    """GIVEN the package WHEN listing shipped scenarios THEN the three multi-formation ones are there."""
    assert set(NEW) <= set(config.list_shipped())


def test_two_triangles_is_what_the_file_says():
    """GIVEN two_triangles.toml WHEN loaded THEN A (1, 2, 3) leads, B (4, 5, 6) follows A 40 m
    to its right, one leaders' link; roles derived; edges = the swarm's communication graph;
    the UAVs start in their slots."""
    sc = config.load_scenario("two_triangles")
    fs = sc.formation_set()
    assert sc.is_multi_formation and not fs.is_single
    a, b = fs.get("A"), fs.get("B")
    assert (a.members, a.leader_id, a.follows, a.shape, a.spacing_m) == ((1, 2, 3), 1, None, "triangle", 10.0)
    assert (b.members, b.leader_id, b.follows, b.slot_m, b.altitude_offset_m) == ((4, 5, 6), 4, "A", (0.0, 40.0), 0.0)
    assert a.edges == {(1, 2), (1, 3), (2, 3)} and b.edges == {(4, 5), (4, 6), (5, 6)}
    assert fs.leader_edges == {("A", "B")} and fs.groups() == (("A", "B"),)
    assert sc.leader_edges == (("A", "B"),)
    assert sc.leader_id == 1 and sc.follower_ids == (2, 3, 5, 6)
    assert {u.id for u in sc.uavs if u.role == "leader"} == {1, 4}
    assert sc.edges == ((1, 2), (1, 3), (1, 4), (2, 3), (4, 5), (4, 6), (5, 6))
    assert sc.neighbours(1) == (2, 3, 4) and sc.neighbours(4) == (1, 5, 6) and sc.neighbours(5) == (4, 6)
    lead, b_lead = sc.uav(1), sc.uav(4)
    assert (b_lead.x_m - lead.x_m, b_lead.y_m - lead.y_m) == pytest.approx((40.0, 0.0))
    for u in sc.uavs:
        assert (u.h_m, u.heading_deg, u.airspeed_mps) == (600.0, 0.0, 56.0)
    assert (sc.uav(5).x_m - 40.0, sc.uav(5).y_m) == pytest.approx((5.0, -8.66))
    assert (sc.uav(6).x_m - 40.0, sc.uav(6).y_m) == pytest.approx((-5.0, -8.66))
    climb, turn = sc.commands
    assert (climb.at_s, climb.altitude_m, turn.at_s, turn.heading_deg) == (20.0, 630.0, 40.0, 60.0)
    assert sc.clock == "lockstep" and 60.0 <= sc.duration_s <= 90.0 and sc.expect.no_contact


def test_three_triangles_is_what_the_file_says():
    """GIVEN three_triangles.toml WHEN loaded THEN B 40 m right and C 40 m left of A's
    leader, a star of leaders' links on A, one group."""
    sc = config.load_scenario("three_triangles")
    fs = sc.formation_set()
    assert [(f.id, f.members, f.leader_id, f.follows, f.slot_m) for f in fs.formations] == [
        ("A", (1, 2, 3), 1, None, (0.0, 0.0)), ("B", (4, 5, 6), 4, "A", (0.0, 40.0)),
        ("C", (7, 8, 9), 7, "A", (0.0, -40.0))]
    assert fs.leader_edges == {("A", "B"), ("A", "C")} and fs.groups() == (("A", "B", "C"),)
    assert fs.leaders_graph("A").has_spanning_tree_from_leader()
    assert sc.leader_id == 1 and sc.neighbours(1) == (2, 3, 4, 7)
    assert (sc.uav(7).x_m, sc.uav(7).y_m) == (-40.0, 0.0) and (sc.uav(4).x_m, sc.uav(4).y_m) == (40.0, 0.0)
    assert len(sc.commands) == 2 and sc.expect.no_contact


def test_crossing_triangles_is_what_the_file_says():
    """GIVEN crossing_triangles.toml WHEN loaded THEN two lead formations, A north from
    y = -2500, B east from x = -2500, meeting at the origin near 45 s at 79 m/s closing;
    the leaders' link between the groups; each lead leader's initial command its heading."""
    sc = config.load_scenario("crossing_triangles")
    fs = sc.formation_set()
    assert fs.groups() == (("A",), ("B",)) and fs.leader_edges == {("A", "B")}
    a, b = sc.uav(fs.get("A").leader_id), sc.uav(fs.get("B").leader_id)
    assert (a.x_m, a.y_m, a.heading_deg) == (0.0, -2500.0, 0.0)
    assert (b.x_m, b.y_m, b.heading_deg) == (-2500.0, 0.0, 90.0)
    assert 2500.0 / a.airspeed_mps == pytest.approx(44.6, abs=0.1) == 2500.0 / b.airspeed_mps
    assert (a.airspeed_mps**2 + b.airspeed_mps**2) ** 0.5 == pytest.approx(79.2, abs=0.1)
    assert not sc.obstacles and not sc.commands and sc.duration_s == 80.0 and sc.expect.no_contact
    assert sc.initial_command_of("A").to_core().heading_deg == 0.0
    assert sc.initial_command_of("B").to_core().heading_deg == 90.0
    # B's followers behind (west of) its leader, 5 on its right (south)
    assert (sc.uav(5).x_m, sc.uav(5).y_m) == pytest.approx((-2508.66, -5.0))


def test_initial_command_of_a_following_formation_is_refused():
    """GIVEN two_triangles WHEN asking for B's initial command THEN FormationError naming B."""
    sc = config.load_scenario("two_triangles")
    with pytest.raises(FormationError) as info:
        sc.initial_command_of("B")
    assert info.value.formation == "B"
    assert sc.initial_command_of("A") == sc.leader_command


@pytest.mark.parametrize("name", NEW)
def test_round_trip_is_identity(name: str, tmp_path: Path):
    """GIVEN a new scenario WHEN scenario_to_dict -> scenario_from_dict (also through TOML
    text, as `zenflock up` writes it) THEN the same Scenario; no `edges` or `role` written."""
    sc = config.load_scenario(name)
    d = config.scenario_to_dict(sc)
    assert "edges" not in d and all("role" not in u for u in d["uav"])
    assert config.scenario_from_dict(d) == sc
    assert config.loads_scenario(tomli_w.dumps(d)) == sc


def test_legacy_scenario_is_one_formation_main():
    """GIVEN default.toml (no [[formations]]) WHEN loaded THEN one formation 'main' from its
    edges, leader and [formation] table; its dict has no formation keys."""
    sc = config.load_scenario("default")
    fs = sc.formation_set()
    assert not sc.is_multi_formation and fs.is_single
    (f,) = fs.formations
    assert (f.id, f.members, f.leader_id, f.edges, f.shape) == (MAIN, (1, 2, 3), 1, frozenset(sc.edges), "triangle")
    assert sc.initial_command_of(MAIN) == sc.leader_command
    d = config.scenario_to_dict(sc)
    assert "formations" not in d and "leader_edges" not in d


@pytest.mark.parametrize("name", sorted(set(config.list_shipped()) - set(NEW)))
def test_every_legacy_shipped_scenario_gives_its_formation_set(name: str):
    """GIVEN a shipped single-formation scenario WHEN formation_set() THEN 'main' with its graph."""
    sc = config.load_scenario(name)
    (f,) = sc.formation_set().formations
    assert f.id == MAIN and f.members == sc.uav_ids and f.edges == frozenset(sc.edges)


def test_formation_defaults_come_from_the_formation_table():
    """GIVEN [formation] shape 'v', spacing 20 m and offsets, and formations without their
    own WHEN loaded THEN each formation resolves to them (its followers' offsets only)."""
    forms = TWO.replace('id = "B"', 'id = "B"\nshape = "triangle"\nspacing_m = 12.0\naltitude_offsets_m = { 5 = 2.0 }')
    text = _swarm(forms) + "\n[formation]\nshape = \"v\"\nspacing_m = 20.0\n[formation.altitude_offsets_m]\n2 = 1.5\n5 = 3.0\n"
    sc = config.loads_scenario(text)
    a, b = sc.formations
    assert (a.shape, a.spacing_m, a.altitude_offsets_m) == ("v", 20.0, {2: 1.5})
    assert (b.shape, b.spacing_m, b.altitude_offsets_m) == ("triangle", 12.0, {5: 2.0})
    assert sc.formation_set().get("A").offset_of(2) == 1.5


def test_formations_sorted_by_id_and_explicit_edges_normalised():
    """GIVEN B declared before A and B's edges as a path WHEN loaded THEN sorted by id, edges (i < j)."""
    b_first = TWO.split("[[formations]]\n")
    forms = "[[formations]]\n" + b_first[2] + "\n[[formations]]\n" + b_first[1]
    forms = forms.replace("leader = 4\n", "leader = 4\nedges = [[5, 4], [6, 5]]\n")
    sc = config.loads_scenario(_swarm(forms))
    assert [f.id for f in sc.formations] == ["A", "B"]
    assert sc.formations[1].edges == ((4, 5), (5, 6))
    assert sc.neighbours(6) == (5,)


# --- refusals: each names the field and the formation ----------------------------------


def test_member_not_a_declared_uav():
    """GIVEN B listing UAV 9, not a [[uav]] WHEN loaded THEN formations[1].members, B and 9 named."""
    err = _refused(_swarm(TWO.replace("members = [4, 5, 6]", "members = [4, 5, 6, 9]")))
    assert err.field == "formations[1].members" and "'B'" in err.reason and "UAV 9" in err.reason


def test_uav_in_two_formations():
    """GIVEN UAV 3 in A and in B WHEN loaded THEN formations[1].members names both formations."""
    err = _refused(_swarm(TWO.replace("members = [4, 5, 6]", "members = [3, 4, 5, 6]")))
    assert err.field == "formations[1].members"
    assert "'B'" in err.reason and "UAV 3" in err.reason and "'A'" in err.reason


def test_uav_in_no_formation():
    """GIVEN a seventh [[uav]] in no formation WHEN loaded THEN its id is named."""
    err = _refused(_swarm(TWO, n=7))
    assert err.field == "uav[6].id" and "UAV 7" in err.reason and "no formation" in err.reason


def test_top_level_edges_refused():
    """GIVEN top-level edges with [[formations]] WHEN loaded THEN 'edges': the formations declare their own."""
    err = _refused(_swarm(TWO, top='edges = [[1, 2]]\nleader_edges = [["A", "B"]]\n'))
    assert err.field == "edges" and "each formation declares its own" in err.reason


def test_role_in_uav_refused():
    """GIVEN role = 'leader' on a [[uav]] with [[formations]] WHEN loaded THEN uav[0].role."""
    uavs = _uavs(6).replace("id = 1\n", 'id = 1\nrole = "leader"\n')
    err = _refused(_swarm(TWO, uavs=uavs))
    assert err.field == "uav[0].role" and "`leader`" in err.reason


def test_duplicate_formation_id():
    """GIVEN two formations with id A WHEN loaded THEN formations[1].id."""
    err = _refused(_swarm(TWO.replace('id = "B"', 'id = "A"').replace('follows = "A"\nslot_m = [0.0, 40.0]\n', ""),
                          top=""))
    assert err.field == "formations[1].id" and "'A'" in err.reason


def test_bad_formation_id():
    """GIVEN an id with a '/' WHEN loaded THEN formations[1].id from the core's rule."""
    err = _refused(_swarm(TWO.replace('id = "B"', 'id = "B/1"'), top=""))
    assert err.field == "formations[1].id" and "'B/1'" in err.reason


def test_leader_not_a_member():
    """GIVEN B's leader 1 (a member of A) WHEN loaded THEN formations[1].leader naming B."""
    err = _refused(_swarm(TWO.replace("leader = 4", "leader = 1")))
    assert err.field == "formations[1].leader" and "'B'" in err.reason


def test_followers_graph_without_spanning_tree():
    """GIVEN B's edges leaving UAV 6 unlinked WHEN loaded THEN formations[1].edges naming B and 6."""
    err = _refused(_swarm(TWO.replace("leader = 4", "leader = 4\nedges = [[4, 5]]")))
    assert err.field == "formations[1].edges" and "'B'" in err.reason and "6" in err.reason.split("'B'", 1)[1]


def test_edge_outside_the_members():
    """GIVEN an edge of A to UAV 4 (a member of B) WHEN loaded THEN formations[0].edges naming A."""
    err = _refused(_swarm(TWO.replace("leader = 1", "leader = 1\nedges = [[1, 2], [1, 3], [3, 4]]")))
    assert err.field == "formations[0].edges" and "'A'" in err.reason


def test_triangle_of_four():
    """GIVEN formation B of 4 UAVs with the default shape 'triangle' WHEN loaded THEN formations[1].shape."""
    err = _refused(_swarm(TWO.replace("members = [4, 5, 6]", "members = [4, 5, 6, 7]"), n=7))
    assert err.field == "formations[1].shape" and "'B'" in err.reason and "'v'" in err.reason


def test_offset_of_a_non_member():
    """GIVEN an altitude offset in A for UAV 5 (of B) WHEN loaded THEN formations[0].altitude_offsets_m."""
    err = _refused(_swarm(TWO.replace("leader = 1", "leader = 1\naltitude_offsets_m = { 5 = 1.0 }")))
    assert err.field == "formations[0].altitude_offsets_m" and "'A'" in err.reason and "5" in err.reason


def test_lead_formation_with_a_slot():
    """GIVEN a slot on A, which follows nobody WHEN loaded THEN formations[0].slot_m naming A."""
    err = _refused(_swarm(TWO.replace("leader = 1", "leader = 1\nslot_m = [0.0, 10.0]")))
    assert err.field == "formations[0].slot_m" and "'A'" in err.reason


def test_follows_an_unknown_formation():
    """GIVEN B following Z WHEN loaded THEN formations[1].follows naming B and Z."""
    err = _refused(_swarm(TWO.replace('follows = "A"', 'follows = "Z"')))
    assert err.field == "formations[1].follows" and "'B'" in err.reason and "'Z'" in err.reason


def test_follows_itself():
    """GIVEN B following B WHEN loaded THEN formations[1].follows."""
    err = _refused(_swarm(TWO.replace('follows = "A"', 'follows = "B"')))
    assert err.field == "formations[1].follows" and "'B'" in err.reason


def test_follows_a_following_formation():
    """GIVEN C following B, which follows A WHEN loaded THEN formations[2].follows naming C."""
    forms = TWO + '\n[[formations]]\nid = "C"\nmembers = [7, 8, 9]\nleader = 7\nfollows = "B"\nslot_m = [0.0, 80.0]\n'
    err = _refused(_swarm(forms, n=9, top='leader_edges = [["A", "B"], ["B", "C"]]\n'))
    assert err.field == "formations[2].follows" and "'C'" in err.reason and "'B'" in err.reason


def test_leader_edge_to_an_unknown_formation():
    """GIVEN a leaders' link to formation Z WHEN loaded THEN leader_edges[1] naming Z."""
    err = _refused(_swarm(TWO, top='leader_edges = [["A", "B"], ["A", "Z"]]\n'))
    assert err.field == "leader_edges[1]" and "'Z'" in err.reason


def test_leaders_graph_without_spanning_tree():
    """GIVEN B following A and no leaders' link WHEN loaded THEN leader_edges, B unreachable from A."""
    err = _refused(_swarm(TWO, top=""))
    assert err.field == "leader_edges" and "'B'" in err.reason and "spanning tree" in err.reason


def test_leaders_graph_missing_one_follower_formation():
    """GIVEN three_triangles with the A-C link removed WHEN loaded THEN leader_edges naming C."""
    text = config._shipped_dir().joinpath("three_triangles.toml").read_text(encoding="utf-8")
    err = _refused(text.replace('leader_edges = [["A", "B"], ["A", "C"]]', 'leader_edges = [["A", "B"]]'))
    assert err.field == "leader_edges" and "'C'" in err.reason


def test_leader_edges_without_formations():
    """GIVEN leader_edges in a single-formation file WHEN loaded THEN refused by name."""
    text = _swarm("", n=3, top='leader_edges = [["A", "B"]]\n').replace("id = 1\n", 'id = 1\nrole = "leader"\n')
    err = _refused(text + "\n")
    assert err.field == "leader_edges" and "[[formations]]" in err.reason


def test_typo_and_wrong_type_in_a_formation_table():
    """GIVEN a misspelt key, or members as a string WHEN loaded THEN the schema names the field."""
    err = _refused(_swarm(TWO.replace("leader = 4", "leadr = 4")))
    assert err.field == "formations[1].leadr" and "did you mean 'leader'?" in err.reason
    err = _refused(_swarm(TWO.replace("members = [4, 5, 6]", 'members = "4, 5, 6"')))
    assert err.field == "formations[1].members"


# --- schema and CLI --------------------------------------------------------------------


def test_json_schema_has_the_formations():
    """GIVEN the declarations WHEN the file's JSON schema is generated THEN formations and
    leader_edges are in it with their units and sentences, unknown keys refused."""
    sch = config.scenario_json_schema()["$defs"]
    top = sch["ScenarioFile"]["properties"]
    assert "formations" in top and "leader_edges" in top and "Assumption 2" in top["leader_edges"]["description"]
    decl = sch["FormationDeclFile"]
    assert decl["additionalProperties"] is False
    assert set(decl["required"]) == {"id", "members", "leader"}
    assert decl["properties"]["slot_m"]["unit"] == "m" and "along_m" in decl["properties"]["slot_m"]["description"]
    assert decl["properties"]["altitude_offset_m"]["unit"] == "m"


@pytest.mark.parametrize("name", NEW)
def test_check_scenario_cli_accepts_each_new_file(name: str):
    """GIVEN a new shipped file WHEN `python -m zenflock.config FILE` runs THEN exit 0, its formations listed."""
    path = config._shipped_dir().joinpath(f"{name}.toml")
    proc = subprocess.run([sys.executable, "-m", "zenflock.config", str(path)],
                          capture_output=True, text=True, timeout=120, check=False)  # a loaded CI host
    assert proc.returncode == 0, proc.stderr
    assert "ok" in proc.stdout and "formations (A, B" in proc.stdout


def test_check_scenario_cli_refuses_a_bad_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    """GIVEN a file whose B follows Z WHEN check_scenario_main runs on it THEN non-zero, the field named."""
    bad = tmp_path / "bad.toml"
    bad.write_text(_swarm(TWO.replace('follows = "A"', 'follows = "Z"')), encoding="utf-8")
    assert config.check_scenario_main([str(bad)]) != 0
    err = capsys.readouterr().err
    assert "formations[1].follows" in err and str(bad) in err
