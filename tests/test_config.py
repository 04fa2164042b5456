"""Scenario files: shipped ones load, bad ones fail with the file and the field named."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from onboard.core.types import LeaderCommand as CoreLeaderCommand
from zenflock import config
from zenflock import messages as m
from zenflock.errors import ConfigError

SHIPPED = {"default", "paper_vertical", "v5", "v10", "encounter_static", "encounter_headon",
           "encounter_crossing"}

MINIMAL = """\
name = "mini"
duration_s = 30.0

[[uav]]
id = 1
role = "leader"
x_m = 0.0
y_m = 0.0
h_m = 600.0

[[uav]]
id = 2
x_m = 5.0
y_m = -8.66
h_m = 600.0

[[uav]]
id = 3
x_m = -5.0
y_m = -8.66
h_m = 600.0
"""


def _write(tmp_path: Path, text: str, name: str = "case.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _fails(tmp_path: Path, text: str) -> ConfigError:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        config.load_scenario(path)
    err = info.value
    assert err.source == str(path) and str(path) in str(err)
    return err


# --- shipped scenarios -----------------------------------------------------------------


def test_list_shipped():
    """GIVEN the package WHEN listing shipped scenarios THEN all seven are there."""
    assert SHIPPED <= set(config.list_shipped())


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_every_shipped_scenario_loads_and_round_trips(name: str):
    """GIVEN a shipped scenario WHEN loaded by name THEN valid; to_dict/from_dict gives it back."""
    sc = config.load_scenario(name)
    assert sc.name == name
    assert sc.leader_id not in sc.follower_ids
    assert set(sc.follower_ids) | {sc.leader_id} == set(sc.uav_ids)
    assert all(i < j for i, j in sc.edges)
    assert config.scenario_from_dict(config.scenario_to_dict(sc)) == sc


def test_default_scenario_geometry():
    """GIVEN default.toml WHEN loaded THEN the triangle, commands and obstacle of the brief."""
    sc = config.load_scenario("default")
    assert (sc.leader_id, sc.follower_ids, sc.swarm, sc.clock) == (1, (2, 3), "demo", "lockstep")
    assert sc.edges == ((1, 2), (1, 3), (2, 3))
    lead, f2, f3 = (sc.uav(i) for i in (1, 2, 3))
    assert lead.h_m == 600.0 and lead.airspeed_mps == 56.0 and lead.heading_deg == 0.0
    assert (f2.x_m - lead.x_m, f2.y_m - lead.y_m) == pytest.approx((5.0, -8.66))
    assert (f3.x_m - lead.x_m, f3.y_m - lead.y_m) == pytest.approx((-5.0, -8.66))
    climb, turn = sc.commands
    assert (climb.at_s, climb.kind, climb.altitude_m, climb.heading_deg) == (20.0, "leader", 630.0, None)
    assert (turn.at_s, turn.heading_deg) == (40.0, 60.0)
    assert isinstance(turn.message, m.LeaderCommand)
    (ob,) = sc.obstacles
    assert ob.to_obstacle().at(0.0).x_m == ob.x_m
    assert (ob.vx_mps**2 + ob.vy_mps**2) ** 0.5 == pytest.approx(56.0, abs=0.01)
    assert sc.leader_command.to_core() == CoreLeaderCommand(600.0, 0.0, 56.0)
    assert sc.control_rate_hz == 50.0 and sc.state_rate_hz == 20.0 and sc.neighbour_max_age_s == 0.5


def test_v_scenarios_have_a_spanning_tree():
    """GIVEN v5/v10 WHEN loaded THEN every follower is linked to the leader."""
    for name, n in (("v5", 5), ("v10", 10)):
        sc = config.load_scenario(name)
        assert len(sc.uavs) == n and sc.formation.shape == "v"
        assert set(sc.neighbours(sc.leader_id)) == set(sc.follower_ids)


def test_paper_vertical_offsets():
    """GIVEN paper_vertical WHEN loaded THEN followers at +-1.2 m, integer-keyed offsets 0."""
    sc = config.load_scenario("paper_vertical")
    assert sorted(u.h_m - 600.0 for u in sc.uavs) == pytest.approx([-1.2, 0.0, 1.2])
    assert sc.formation.altitude_offsets_m == {2: 0.0, 3: 0.0}
    assert sc.duration_s == 60.0


# --- defaults --------------------------------------------------------------------------


def test_minimal_file_gets_defaults(tmp_path: Path):
    """GIVEN a file with UAVs only WHEN loaded THEN complete graph, params and leader command defaults."""
    sc = config.load_scenario(_write(tmp_path, MINIMAL))
    assert sc.edges == ((1, 2), (1, 3), (2, 3))
    assert sc.vertical.gamma0 == 1.5 and sc.swarm == "demo" and sc.clock == "lockstep"
    assert (sc.leader_command.altitude_m, sc.leader_command.heading_deg, sc.leader_command.airspeed_mps) == (600.0, 0.0, 56.0)
    assert sc.uav(2).role == "follower"


# --- bad files -------------------------------------------------------------------------


def test_wrong_type(tmp_path: Path):
    """GIVEN a string altitude on the third UAV WHEN loaded THEN 'uav[2].h_m' is named."""
    err = _fails(tmp_path, MINIMAL.replace(
        "x_m = -5.0\ny_m = -8.66\nh_m = 600.0", "x_m = -5.0\ny_m = -8.66\nh_m = \"abc\""))
    assert err.field == "uav[2].h_m"
    assert err.reason == "expected a number, got string 'abc'"


def test_out_of_range(tmp_path: Path):
    """GIVEN gamma0 = 200 WHEN loaded THEN 'vertical.gamma0' above the maximum 100."""
    err = _fails(tmp_path, MINIMAL + "\n[vertical]\ngamma0 = 200\n")
    assert err.field == "vertical.gamma0" and err.reason == "200 is above the maximum 100"


def test_unknown_field_with_suggestion(tmp_path: Path):
    """GIVEN a misspelt key WHEN loaded THEN unknown field with a did-you-mean."""
    err = _fails(tmp_path, MINIMAL + "\n[vertical]\ngama0 = 2.0\n")
    assert err.field == "vertical.gama0"
    assert err.reason == "unknown field 'gama0' in [vertical] (did you mean 'gamma0'?)"
    err = _fails(tmp_path, "nme = 'x'\n" + MINIMAL)
    assert "did you mean 'name'?" in err.reason


def test_bool_is_not_a_number_and_choices(tmp_path: Path):
    """GIVEN a boolean seed or an unknown clock WHEN loaded THEN the field is named."""
    assert _fails(tmp_path, "seed = true\n" + MINIMAL).field == "seed"
    err = _fails(tmp_path, "clock = 'fast'\n" + MINIMAL)
    assert err.field == "clock" and "'realtime', 'lockstep'" in err.reason
    assert _fails(tmp_path, "duration_s = nan\n" + MINIMAL.replace("duration_s = 30.0\n", "")).field == "duration_s"


def test_two_leaders(tmp_path: Path):
    """GIVEN two UAVs with role leader WHEN loaded THEN the second leader's role is named."""
    text = MINIMAL.replace('id = 2\n', 'id = 2\nrole = "leader"\n')
    err = _fails(tmp_path, text)
    assert err.field == "uav[1].role" and "exactly one" in err.reason


def test_duplicate_id_and_missing_field(tmp_path: Path):
    """GIVEN a repeated UAV id, or a UAV without y_m WHEN loaded THEN named."""
    err = _fails(tmp_path, MINIMAL.replace("id = 3", "id = 2"))
    assert err.field == "uav[2].id" and "duplicate" in err.reason
    err = _fails(tmp_path, MINIMAL.replace("y_m = -8.66\nh_m = 600.0\n\n[[uav]]\nid = 3", "h_m = 600.0\n\n[[uav]]\nid = 3"))
    assert err.field == "uav[1].y_m" and "missing" in err.reason


def test_unknown_edge_id(tmp_path: Path):
    """GIVEN an edge to UAV 7 WHEN loaded THEN that edge is named."""
    err = _fails(tmp_path, "edges = [[1, 2], [2, 7]]\n" + MINIMAL)
    assert err.field == "edges[1]" and "unknown UAV id 7" in err.reason


def test_no_spanning_tree(tmp_path: Path):
    """GIVEN UAV 3 linked to nobody WHEN loaded THEN no spanning tree rooted at the leader."""
    err = _fails(tmp_path, "edges = [[1, 2]]\n" + MINIMAL)
    assert err.field == "edges" and "spanning tree" in err.reason and "3" in err.reason


def test_malformed_toml_gives_line(tmp_path: Path):
    """GIVEN broken TOML on line 3 WHEN loaded THEN the message names the line."""
    err = _fails(tmp_path, 'name = "x"\nseed = 1\nduration_s = = 3\n')
    assert err.field == "<file>" and "line 3" in err.reason


def test_bad_commands(tmp_path: Path):
    """GIVEN scripted commands with a typo, a bad kind, a bad value, or after the end WHEN
    loaded THEN the command and its field are named."""
    err = _fails(tmp_path, MINIMAL + '\n[[command]]\nat_s = 5\nkind = "leader"\naltitud_m = 630\n')
    assert err.field == "command[0].altitud_m" and "did you mean 'altitude_m'?" in err.reason
    err = _fails(tmp_path, MINIMAL + '\n[[command]]\nat_s = 5\nkind = "land"\n')
    assert err.field == "command[0].kind"
    err = _fails(tmp_path, MINIMAL + '\n[[command]]\nat_s = 5\nkind = "swarm"\naction = "land"\n')
    assert err.field == "command[0].action"
    err = _fails(tmp_path, MINIMAL + '\n[[command]]\nat_s = 5\nkind = "sim"\naction = "add_obstacle"\n')
    assert err.field == "command[0].obstacle"
    err = _fails(tmp_path, MINIMAL + '\n[[command]]\nat_s = 99\nkind = "swarm"\naction = "hold"\n')
    assert err.field == "command[0].at_s" and "after the end" in err.reason
    # one formation: nobody serves formation/main/cmd/leader|swarm, so 'to' would reach no agent
    for kind, body in (("leader", "altitude_m = 620"), ("swarm", 'action = "hold"')):
        err = _fails(tmp_path, MINIMAL + f'\n[[command]]\nat_s = 5\nkind = "{kind}"\nto = "main"\n{body}\n')
        assert err.field == "command[0].to" and "one formation" in err.reason and "leave out 'to'" in err.reason
    ok = MINIMAL + '\n[[command]]\nat_s = 5\nkind = "formation"\nto = "main"\nshape = "v"\nspacing_m = 12\n'
    (tmp_path / "ok.toml").write_text(ok)
    assert config.load_scenario(str(tmp_path / "ok.toml")).commands[0].to == "main"  # every agent serves it


def test_sim_command_loads(tmp_path: Path):
    """GIVEN a scripted add_obstacle WHEN loaded THEN a validated SimCommand with its spec."""
    text = MINIMAL + ('\n[[command]]\nat_s = 5\nkind = "sim"\naction = "add_obstacle"\n'
                      'obstacle = { oid = "late", x_m = 0, y_m = 900, base_m = 570 }\n')
    (cmd,) = config.load_scenario(_write(tmp_path, text)).commands
    assert isinstance(cmd.message, m.SimCommand) and cmd.obstacle.radius_m == 15.0


def test_bad_obstacle_id_and_offsets(tmp_path: Path):
    """GIVEN an obstacle id with a '/' or an offset for an unknown UAV WHEN loaded THEN named."""
    err = _fails(tmp_path, MINIMAL + '\n[[obstacle]]\noid = "a/b"\nx_m = 0\ny_m = 0\nbase_m = 0\n')
    assert err.field == "obstacle[0].oid"
    err = _fails(tmp_path, MINIMAL + "\n[formation.altitude_offsets_m]\n9 = 1.0\n")
    assert err.field == "formation.altitude_offsets_m.9"
    err = _fails(tmp_path, MINIMAL + "\n[formation.altitude_offsets_m]\nx = 1.0\n")
    assert err.field == "formation.altitude_offsets_m.x"


def test_unknown_name_and_missing_file(tmp_path: Path):
    """GIVEN a name that is not shipped, or a path that does not exist WHEN loaded THEN ConfigError."""
    with pytest.raises(ConfigError, match="no shipped scenario 'nope'"):
        config.load_scenario("nope")
    with pytest.raises(ConfigError, match="cannot read"):
        config.load_scenario(tmp_path / "absent.toml")


# --- the CLI entry ---------------------------------------------------------------------


def test_check_main_prints_error_exit_2_no_traceback(tmp_path: Path):
    """GIVEN a bad file WHEN `python -m zenflock.config FILE` runs THEN exit 2, the field and
    file in the message, no traceback."""
    path = _write(tmp_path, MINIMAL + "\n[vertical]\ngama0 = 2.0\n")
    proc = subprocess.run([sys.executable, "-m", "zenflock.config", str(path)],
                          capture_output=True, text=True, timeout=30, check=False)
    assert proc.returncode == 2
    assert "vertical.gama0" in proc.stderr and str(path) in proc.stderr
    assert "did you mean 'gamma0'" in proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout


def test_check_main_in_process(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    """GIVEN a good name and a bad file WHEN check_scenario_main runs THEN 0 then 2."""
    assert config.check_scenario_main(["default"]) == 0
    assert "ok" in capsys.readouterr().out
    assert config.check_scenario_main([str(_write(tmp_path, "seed = -1\n" + MINIMAL))]) == 2
    assert "seed" in capsys.readouterr().err


def test_file_format_is_derived_from_the_declarations():
    """GIVEN the scenario declarations WHEN the file's JSON schema is generated THEN the
    params' bounds, units and sentences are in it, unknown keys are refused, and a scripted
    sim command and an [[obstacle]] are the wire's types."""
    sch = config.scenario_json_schema()["$defs"]
    k_h = sch["VerticalParamsFile"]["properties"]["k_h"]
    assert k_h["maximum"] == 1000.0 and k_h["unit"] == "m^4/s^2" and "Eq. 9" in k_h["description"]
    assert sch["ScenarioFile"]["additionalProperties"] is False
    assert issubclass(config.ScenarioObstacle, m.ObstacleSpec)
    sc = config.load_scenario("default")
    (ob,) = sc.obstacles
    assert ob.to_obstacle().stamp_s == 0.0 and ob.appear_s == 0.0


def test_scripted_command_tables_are_wire_commands(tmp_path: Path):
    """GIVEN a [[command]] table with a runner field, or an obstacle without base_m WHEN
    loaded THEN the runner field is refused by name; base_m takes the wire default 0."""
    err = _fails(tmp_path, MINIMAL + '\n[[command]]\nat_s = 5\nkind = "swarm"\naction = "hold"\nseq = 3\n')
    assert err.field == "command[0].seq" and "runner" in err.reason
    text = MINIMAL + '\n[[obstacle]]\noid = "o"\nx_m = 0\ny_m = 100\n'
    (ob,) = config.load_scenario(_write(tmp_path, text)).obstacles
    assert ob.base_m == 0.0 and ob.radius_m == 15.0
