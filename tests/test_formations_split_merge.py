"""Split and merge (issue 16): `FormationSet.split` / `merged`, the `SwarmCommand` that
carries them, its check and application by the one command path, and the V of ten that
splits into two V of five and merges again, flown in the harness."""

from __future__ import annotations

import dataclasses

import pytest

from onboard.core.formations import FormationError
from sim_bridge.harness import Harness
from zenflock import messages as msgs
from zenflock.agent_io import core_for
from zenflock.command_path import AgentCommands
from zenflock.config import load_scenario
from zenflock.errors import SchemaError


def _v10():
    return load_scenario("v10").formation_set()


def test_split_takes_the_members_with_the_lowest_as_leader_and_links_the_leaders() -> None:
    fs = _v10().split("main", [6, 7, 8, 9, 10], "rear")
    rear, main = fs.get("rear"), fs.get("main")
    assert rear.members == (6, 7, 8, 9, 10) and rear.leader_id == 6 and rear.follows is None
    assert main.members == (1, 2, 3, 4, 5) and main.leader_id == 1
    # every member keeps a path to its leader (7 and 9 were linked to 1 and 5 only: repaired)
    assert rear.graph().has_spanning_tree_from_leader() and main.graph().has_spanning_tree_from_leader()
    assert ("main", "rear") in fs.leader_edges and fs.groups() == (("main",), ("rear",))
    assert _v10().split("main", [8, 9], "x", leader=9).get("x").leader_id == 9  # a named leader


@pytest.mark.parametrize(("args", "names"), [
    (("nope", [6], "x"), "nope"),
    (("main", [1, 2], "x"), "main"),  # the leader cannot leave
    (("main", [11], "x"), "main"),  # not a member
    (("main", [6], "main"), "main"),  # id taken
    (("main", [6, 7], "a/b"), "a/b"),  # not a formation id
])
def test_a_bad_split_is_refused_naming_the_formation(args, names) -> None:
    with pytest.raises(FormationError) as e:
        _v10().split(*args)
    assert names in str(e.value)


def test_merge_joins_the_members_behind_the_leader_and_passes_the_links() -> None:
    fs = _v10().split("main", [6, 7, 8, 9, 10], "rear")
    back = fs.merged("rear", "main")
    assert [f.id for f in back.formations] == ["main"]
    assert back.get("main").members == tuple(range(1, 11)) and back.get("main").leader_id == 1
    assert back.get("main").graph().has_spanning_tree_from_leader()
    with pytest.raises(FormationError, match="itself"):
        fs.merged("rear", "rear")


def test_swarm_command_split_and_merge_arguments_are_checked_by_name() -> None:
    ok = msgs.SwarmCommand(seq=1, stamp_s=0.0, sender="gcs", action="split", formation="main", members=(6, 7),
                           new_formation="rear")
    assert msgs.decode(msgs.encode(ok)) == ok
    with pytest.raises(SchemaError, match="members"):
        msgs.encode(msgs.SwarmCommand(seq=1, stamp_s=0.0, sender="gcs", action="split", formation="main",
                                      new_formation="rear"))
    with pytest.raises(SchemaError, match="into"):
        msgs.decode(b'{"schema":"zenflock.SwarmCommand/1","seq":1,"stamp_s":0,"sender":"g","action":"hold","into":"A"}')
    # a hold is written as before: no new members on the wire
    hold = msgs.encode(msgs.SwarmCommand(seq=2, stamp_s=0.0, sender="gcs", action="hold"))
    assert hold == b'{"schema":"zenflock.SwarmCommand/1","seq":2,"stamp_s":0.0,"sender":"gcs","action":"hold"}'


def test_the_command_path_refuses_a_split_that_does_not_fit_and_applies_one_that_does() -> None:
    sc = load_scenario("v10")
    core = core_for(sc, 7)
    cmds = AgentCommands(core, scenario=sc, now_s=lambda: 0.0, last_t=lambda: 0.0)

    def send(seq: int, **kw) -> msgs.CommandReply:
        cmd = msgs.SwarmCommand(seq=seq, stamp_s=0.0, sender="gcs", **kw)
        reply = msgs.decode(cmds.swarm(msgs.encode(cmd), monotonic_s=0.0))
        assert isinstance(reply, msgs.CommandReply)
        return reply

    bad = send(1, action="split", formation="main", members=(1, 6), new_formation="rear")
    assert not bad.accepted and "cannot leave" in bad.reason and core.formations is None
    good = send(2, action="split", formation="main", members=(6, 7, 8, 9, 10), new_formation="rear")
    assert good.accepted, good.reason
    assert core.formation_id == "rear" and core.leader_id == 6 and core.formations is not None
    assert send(2, action="split", formation="main", members=(6,), new_formation="x").duplicate  # seq seen
    merged = send(3, action="merge", formation="rear", into="main")
    assert merged.accepted and core.formation_id == "main" and core.leader_id == 1


def test_v10_splits_into_two_v5_and_merges_again() -> None:
    # GIVEN the shipped V of ten, split at 3 s and merged at 15 s (times shortened)
    sc = load_scenario("v10_split_merge")
    early = tuple(dataclasses.replace(c, at_s=3.0 if c.message.action == "split" else 15.0) for c in sc.commands)
    sc = dataclasses.replace(sc, commands=early, duration_s=24.0)
    h = Harness(sc)
    d = h.run().summary()
    # THEN every command was accepted by every agent, nobody touched, and both halves
    # re-formed (slot errors <= 2 m) within 10 s of each change
    assert all(r.accepted for _, _, replies in h.replies for r in replies)
    assert d["contacts"] == 0 and d["min_distance_m"] > 5.0
    ev = d["structure_events"]
    assert [e["formations"] for e in ev] == [["main", "rear"], ["main"]]
    assert all(e["reform_s"] is not None and e["reform_s"] < 10.0 for e in ev), ev
    assert all(a.formation_id == "main" and a.leader_id in (1, a.uav_id) for a in h.agents.values())
    # the two V of five, nose to tail, flew on vertical layers (the deconfliction) while apart
    assert d["counters"]["1"]["deconfliction_ticks"] > 0 and d["counters"]["6"]["deconfliction_ticks"] > 0


def test_formation_keys_and_grants() -> None:
    from zenflock import keys
    from zenflock.security.zenoh_secure import grants

    assert keys.formation_cmd("demo", "B", "leader") == "zenflock/demo/formation/B/cmd/leader"
    with pytest.raises(SchemaError, match="formation"):
        keys.formation_cmd("demo", "a/b", "swarm")
    with pytest.raises(SchemaError, match="kind"):
        keys.formation_cmd("demo", "B", "sim")
    # agents serve every formation's keys, the ground station may query them; nobody else
    wild = {keys.formation_cmd("demo", "*", k) for k in keys.FORMATION_COMMANDS}
    assert wild <= set(grants("uav4", "demo").serve) and wild <= set(grants("gcs", "demo").query)
    assert not wild & set(grants("observer", "demo").query)


def test_a_following_formation_on_hold_flies_alone_and_rejoins_on_resume() -> None:
    from onboard.core.types import KinematicState

    sc = load_scenario("two_triangles")
    core = core_for(sc, 4)  # B's leader: follows A's leader 1 by the leaders' graph
    states = {u.id: KinematicState(u.id, 0.0, u.x_m, u.y_m, u.h_m, 0.0, 56.0, 0.0) for u in sc.uavs}
    for uid, st in states.items():
        if uid != 4:
            core.on_peer_state(st, received_s=0.0)
    core.estimate(0.0)
    assert not core.control(0.0).diagnostics.holding_last_command
    core.set_mode("hold")  # formation/B/cmd/swarm hold
    out = core.control(0.02)
    assert out.diagnostics.holding_last_command and core.leader_id == 1  # detached, still in the group
    core.set_mode("resume")
    assert not core.control(0.04).diagnostics.holding_last_command


def _with_commands(name: str, toml_commands: str, **kw):
    import tomli_w

    from zenflock.config import loads_scenario, scenario_to_dict

    d = scenario_to_dict(load_scenario(name))
    d.pop("command", None)
    return loads_scenario(tomli_w.dumps(d) + toml_commands, **kw)


def test_scripted_commands_address_one_formation() -> None:
    # GIVEN the two crossing formations WHEN B alone is told to turn to 045 at 1 s
    sc = _with_commands("crossing_triangles", """
[[command]]
at_s = 1.0
kind = "leader"
to = "B"
heading_deg = 45.0
""")
    sc = dataclasses.replace(sc, duration_s=12.0)
    h = Harness(sc)
    h.run()
    # THEN B's leader answered it (one reply) and turned, A's leader did not
    (_, _, replies), = h.replies
    assert [r.uav_id for r in replies] == [4] and replies[0].accepted
    assert abs(h.agents[4].own.heading_deg - 45.0) < 5.0
    assert abs((h.agents[1].own.heading_deg + 180.0) % 360.0 - 180.0) < 2.0  # still north


@pytest.mark.parametrize(("body", "field"), [
    ('kind = "leader"\nto = "Z"\nheading_deg = 45.0', "command[0].to"),
    ('kind = "swarm"\nto = "A"\naction = "merge"\nformation = "B"\ninto = "A"', "command[0].to"),
])
def test_a_scripted_command_to_a_formation_that_cannot_take_it_is_refused(body: str, field: str) -> None:
    from zenflock.errors import ConfigError

    with pytest.raises(ConfigError) as e:
        _with_commands("crossing_triangles", f"\n[[command]]\nat_s = 1.0\n{body}\n")
    assert e.value.field == field


def test_scripted_structures_follow_the_script_as_the_harness_records_them() -> None:
    from zenflock.evaluation import scripted_structures

    sc = load_scenario("v10_split_merge")
    st = scripted_structures(sc)
    assert [t for t, _ in st] == [15.0, 45.0]
    assert [sorted(f.id for f in fs.formations) for _, fs in st] == [["main", "rear"], ["main"]]
    early = tuple(dataclasses.replace(c, at_s=2.0 if c.message.action == "split" else 6.0) for c in sc.commands)
    short = dataclasses.replace(sc, commands=early, duration_s=8.0)
    rec = Harness(short).run().structures
    assert [fs for _, fs in rec] == [fs for _, fs in scripted_structures(short)]


def test_a_formation_command_reshapes_every_formation_or_is_refused_naming_one() -> None:
    sc = load_scenario("two_triangles")
    core = core_for(sc, 5)
    cmds = AgentCommands(core, scenario=sc, now_s=lambda: 0.0, last_t=lambda: 0.0)

    def send(seq: int, shape: str, spacing: float) -> msgs.CommandReply:
        cmd = msgs.FormationCommand(seq=seq, stamp_s=0.0, sender="gcs", shape=shape, spacing_m=spacing)
        return msgs.decode(cmds.formation(msgs.encode(cmd), monotonic_s=0.0))

    ok = send(1, "v", 14.0)  # the swarm has 6 UAVs, each formation 3: a V of each
    assert ok.accepted, ok.reason
    assert all(f.shape == "v" and f.spacing_m == 14.0 for f in core.formations.formations)
    assert core.controller.formation.spacing_m == 14.0 and core.leader_id == 4
    assert send(2, "triangle", 10.0).accepted  # a triangle fits formations of 3
    split = core.restructure("split", formation="B", members=(6,), new_formation="C")
    assert "C" in [f.id for f in split.formations]
    bad = send(3, "triangle", 10.0)  # B has 2 members now, C one
    assert not bad.accepted and "'B'" in bad.reason


def test_a_formation_command_to_one_formation_reshapes_it_alone_for_everyone() -> None:
    sc = load_scenario("two_triangles")
    cores = {u: core_for(sc, u) for u in (1, 5)}  # A's leader and one of B's followers
    for core in cores.values():
        cmds = AgentCommands(core, scenario=sc, now_s=lambda: 0.0, last_t=lambda: 0.0)
        cmd = msgs.FormationCommand(seq=1, stamp_s=0.0, sender="gcs", shape="v", spacing_m=16.0)
        reply = msgs.decode(cmds.formation(msgs.encode(cmd), monotonic_s=0.0, only="B"))
        assert reply.accepted, reply.reason
        bad = msgs.decode(cmds.formation(msgs.encode(msgs.replace(cmd, seq=2)), monotonic_s=0.0, only="Z"))
        assert not bad.accepted and "'Z'" in bad.reason
    # both agents hold the same formations: B reshaped, A as it was
    assert cores[1].formations == cores[5].formations
    assert cores[1].formations.get("B").spacing_m == 16.0 and cores[1].formations.get("A").spacing_m == 10.0
    assert cores[5].controller.formation.spacing_m == 16.0 and cores[1].controller.formation.spacing_m == 10.0
    # the key names the formation; the agents parse it back
    from zenflock import keys

    assert keys.formation_of_cmd_key(keys.formation_cmd("demo", "B", "formation")) == "B"
    with pytest.raises(SchemaError):
        keys.formation_of_cmd_key("zenflock/demo/formation/*/cmd/formation")
