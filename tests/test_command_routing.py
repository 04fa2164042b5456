"""Who serves which command key: the one rule (`zenflock.command_path.command_key`,
`serves`) and the three places that follow it (the agent's queryables, the harness's
routing of scripted commands, the ground station's choice of key), on the shipped
scenarios, before and after a succession and a split.

No network: the agent's queryables are declared on a recording stand-in for its Zenoh node
(the methods `_sync_leader_role` / `_sync_formation_keys` run as in a tick), the harness
routes an encoded command through its agents' command servers, the ground station's
`send` is stopped at the query (`_command`) to read its key.
"""

from __future__ import annotations

from typing import Any

import pytest

from ground_station.client import GroundStation
from onboard.agent import OnboardAgent, build_parser, options_from_args
from sim_bridge.harness import Harness
from zenflock import config
from zenflock import messages as msgs
from zenflock.agent_io import core_for
from zenflock.command_path import COMMAND_KINDS, command_key, expected_repliers, serves
from zenflock.errors import SchemaError

SWARM = "demo"
ALL3, ALL6, ALL9, ALL10 = {1, 2, 3}, set(range(1, 7)), set(range(1, 10)), set(range(1, 11))

#: scenario -> {(kind, to): the UAVs that serve it}; kinds not listed for a `to` are served
#: by every agent (cmd/formation, cmd/swarm, formation/<to>/cmd/formation)
EXPECTED: dict[str, tuple[set[int], dict[tuple[str, str | None], set[int]]]] = {
    # one formation: cmd/leader by the leader; no formation/<id>/cmd/leader|swarm queryable
    "default": (ALL3, {("leader", None): {1}, ("leader", "main"): set(), ("swarm", "main"): set()}),
    "v10_split_merge": (ALL10, {("leader", None): {1}, ("leader", "main"): set(), ("swarm", "main"): set()}),
    # B follows A: only A's leader flies its own command
    "two_triangles": (ALL6, {("leader", None): {1}, ("leader", "A"): {1}, ("leader", "B"): set(),
                             ("swarm", "A"): {1, 2, 3}, ("swarm", "B"): {4, 5, 6}}),
    "three_triangles": (ALL9, {("leader", None): {1}, ("leader", "A"): {1}, ("leader", "B"): set(),
                               ("leader", "C"): set(), ("swarm", "A"): {1, 2, 3}, ("swarm", "B"): {4, 5, 6},
                               ("swarm", "C"): {7, 8, 9}}),
    # two lead formations: cmd/leader is the first one's (A, ids sorted)
    "crossing_triangles": (ALL6, {("leader", None): {1}, ("leader", "A"): {1}, ("leader", "B"): {4},
                                  ("swarm", "A"): {1, 2, 3}, ("swarm", "B"): {4, 5, 6}}),
}


def _targets(sc: config.Scenario) -> list[str | None]:
    return [None, *sorted({f.id for f in sc.formations} or {"main"})]


def _table(cores: dict[int, Any], targets: list[str | None]) -> dict[tuple[str, str | None], set[int]]:
    return {(kind, to): {u for u, c in cores.items() if serves(c, kind, to)} for kind in COMMAND_KINDS for to in targets}


def _expected(name: str, targets: list[str | None]) -> dict[tuple[str, str | None], set[int]]:
    everyone, special = EXPECTED[name]
    return {(kind, to): special.get((kind, to), everyone) for kind in COMMAND_KINDS for to in targets}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_each_key_is_served_by_exactly_the_uavs_the_docs_name(name: str) -> None:
    """GIVEN a shipped scenario's cores as built at the start WHEN every kind is addressed
    swarm-wide and to every formation THEN exactly the UAVs of the docs' table serve it."""
    sc = config.load_scenario(name)
    cores = {u: core_for(sc, u) for u in sc.uav_ids}
    targets = _targets(sc)
    assert _table(cores, targets) == _expected(name, targets)


def test_after_the_lead_leader_is_lost_the_group_lead_serves_cmd_leader_and_nobody_formation_a() -> None:
    """GIVEN three_triangles WHEN A's leader 1 is lost (every core's succession) THEN B's
    leader 4 serves cmd/leader and formation/B/cmd/leader, A (now following B, led by 2)
    has no formation/A/cmd/leader server, and A's swarm key is served by 2 and 3."""
    sc = config.load_scenario("three_triangles")
    cores = {u: core_for(sc, u) for u in sc.uav_ids if u != 1}
    for c in cores.values():
        c.on_peer_lost(1)
    t = _table(cores, _targets(sc))
    assert t[("leader", None)] == {4} and t[("leader", "B")] == {4}
    assert t[("leader", "A")] == set() and t[("leader", "C")] == set()
    assert t[("swarm", "A")] == {2, 3} and t[("formation", "A")] == set(cores)


def test_after_a_split_the_new_formation_has_its_own_leader_key() -> None:
    """GIVEN v10_split_merge WHEN every core applies its split (rear = 6..10) THEN cmd/leader
    stays with 1 (main < rear), formation/rear/cmd/leader is 6's, rear's swarm key its
    members', main's the others'."""
    sc = config.load_scenario("v10_split_merge")
    cores = {u: core_for(sc, u) for u in sc.uav_ids}
    for c in cores.values():
        c.restructure("split", formation="main", members=(6, 7, 8, 9, 10), new_formation="rear", leader=None)
    t = _table(cores, [None, "main", "rear"])
    assert t[("leader", None)] == {1} and t[("leader", "main")] == {1} and t[("leader", "rear")] == {6}
    assert t[("swarm", "rear")] == {6, 7, 8, 9, 10} and t[("swarm", "main")] == {1, 2, 3, 4, 5}


def _sender_expects(cores: dict[int, Any], targets: list[str | None], live: set[int]) -> dict[tuple[str, str | None],
                                                                                              set[int] | None]:
    def formation_of(u: int) -> str | None:  # what the UAV's state names (None in one formation)
        return cores[u].formation_id if cores[u].formations is not None else None
    return {(kind, to): expected_repliers(kind, to, live, formation_of) for kind in COMMAND_KINDS for to in targets}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_the_sender_expects_a_reply_from_every_live_uav_that_serves_the_key(name: str) -> None:
    """GIVEN a shipped scenario's cores, all live and then with UAV 2 lost WHEN the sender
    asks whom it must hear on each key (`expected_repliers`, from the UAVs' states) THEN it
    is exactly the live UAVs that serve it, except the leader keys (one reply, from whoever
    leads: None)."""
    sc = config.load_scenario(name)
    cores = {u: core_for(sc, u) for u in sc.uav_ids}
    targets = _targets(sc)
    for live in (set(cores), set(cores) - {2}):
        served = _table({u: c for u, c in cores.items() if u in live}, targets)
        expects = _sender_expects(cores, targets, live)
        for (kind, to), who in expects.items():
            assert who == (None if kind == "leader" else served[(kind, to)]), (kind, to, sorted(live))


def test_after_a_split_the_sender_expects_each_formation_s_members_on_its_swarm_key() -> None:
    """GIVEN v10_split_merge after every core's split WHEN the sender asks THEN
    formation/rear/cmd/swarm expects 6..10, cmd/swarm all ten, formation/main/cmd/formation all."""
    sc = config.load_scenario("v10_split_merge")
    cores = {u: core_for(sc, u) for u in sc.uav_ids}
    for c in cores.values():
        c.restructure("split", formation="main", members=(6, 7, 8, 9, 10), new_formation="rear", leader=None)
    e = _sender_expects(cores, [None, "main", "rear"], set(cores))
    assert e[("swarm", "rear")] == {6, 7, 8, 9, 10} and e[("swarm", "main")] == {1, 2, 3, 4, 5}
    assert e[("swarm", None)] == set(range(1, 11)) == e[("formation", "main")]
    with pytest.raises(SchemaError, match="kind"):
        expected_repliers("sim", None, {1}, lambda u: None)


def test_command_key_names_the_swarm_wide_and_the_formation_keys() -> None:
    assert command_key(SWARM, "leader") == "zenflock/demo/cmd/leader"
    assert command_key(SWARM, "formation") == "zenflock/demo/cmd/formation"
    assert command_key(SWARM, "swarm") == "zenflock/demo/cmd/swarm"
    assert command_key(SWARM, "sim") == "zenflock/demo/sim/cmd"
    assert command_key(SWARM, "leader", "B") == "zenflock/demo/formation/B/cmd/leader"
    assert command_key(SWARM, "swarm", "rear") == "zenflock/demo/formation/rear/cmd/swarm"
    with pytest.raises(SchemaError):
        command_key(SWARM, "sim", "B")
    with pytest.raises(SchemaError):
        command_key(SWARM, "leader", "a/b")


# ---------------------------------------------------------------------- the three places


class _Queryable:
    def __init__(self, declared: set[str], key: str) -> None:
        self.declared, self.key = declared, key
        declared.add(key)

    def close(self) -> None:
        self.declared.discard(self.key)


class _Node:
    """Records the queryables an agent declares and withdraws."""

    def __init__(self) -> None:
        self.declared: set[str] = set()
        self.puts: list[str] = []

    def put(self, key: str, _payload: bytes) -> None:
        self.puts.append(key)

    def declare_queryable(self, key: str, _handler: Any) -> _Queryable:
        return _Queryable(self.declared, key)


def _agent(name: str, uav: int) -> OnboardAgent:
    a = OnboardAgent(options_from_args(build_parser().parse_args(["--uav", str(uav), "--scenario", name,
                                                                   "--insecure"])))
    a.node = _Node()  # type: ignore[assignment]
    return a


def _message(kind: str) -> msgs.Message:
    if kind == "leader":
        return msgs.LeaderCommand(seq=1, stamp_s=0.0, sender="t", altitude_m=610.0, effective_s=50.0)
    if kind == "swarm":
        return msgs.SwarmCommand(seq=1, stamp_s=0.0, sender="t", action="hold", effective_s=50.0)
    return msgs.FormationCommand(seq=1, stamp_s=0.0, sender="t", shape="triangle", spacing_m=12.0, effective_s=50.0)


@pytest.mark.parametrize("name", ["default", "two_triangles", "crossing_triangles"])
def test_agent_queryables_and_harness_routing_follow_the_rule(name: str) -> None:
    """GIVEN a shipped scenario WHEN each agent syncs its queryables (as on every tick) and
    the harness routes a command of each kind to each key THEN every agent declares
    cmd/leader and formation/<id>/cmd/leader|swarm exactly where `serves` says, and the
    harness's replies come from exactly the UAVs `serves` names."""
    sc = config.load_scenario(name)
    targets = _targets(sc)
    expected = _expected(name, targets)
    for uav in sc.uav_ids:
        a = _agent(name, uav)
        a._sync_leader_role()
        dynamic = {command_key(SWARM, kind, to) for (kind, to), who in expected.items()
                   if uav in who and (kind == "leader" or (kind == "swarm" and to is not None))}
        assert a.node.declared == dynamic, uav  # type: ignore[union-attr]
    h = Harness(sc)
    for kind in COMMAND_KINDS:
        for to in targets:
            payload = msgs.encode(msgs.replace(_message(kind), seq=h._seq + 1))
            h._seq += 1
            assert {r.uav_id for r in h._route(kind, to, payload, 0.0)} == expected[(kind, to)], (kind, to)


def test_agent_that_takes_the_lead_of_a_second_lead_formation_does_not_declare_cmd_leader() -> None:
    """GIVEN crossing_triangles (two lead formations) WHEN B's leader 4 is lost and 5 takes
    B's lead THEN 5 declares formation/B/cmd/leader and /swarm, never cmd/leader (A's
    leader's), also not on the liveliness path (`_on_leader_change`, before the next tick)."""
    a = _agent("crossing_triangles", 5)
    a._sync_leader_role()
    was = a.core.leader_id
    a.core.on_peer_lost(4)
    assert a.core.is_leader and was == 4
    a._on_leader_change(was)
    assert "zenflock/demo/cmd/leader" not in a.node.declared  # type: ignore[union-attr]
    a._sync_leader_role()
    assert a.node.declared == {"zenflock/demo/formation/B/cmd/swarm",  # type: ignore[union-attr]
                               "zenflock/demo/formation/B/cmd/leader"}


@pytest.mark.parametrize("kind,to,key", [
    ("leader", None, "zenflock/demo/cmd/leader"), ("leader", "B", "zenflock/demo/formation/B/cmd/leader"),
    ("formation", None, "zenflock/demo/cmd/formation"), ("formation", "B", "zenflock/demo/formation/B/cmd/formation"),
    ("swarm", None, "zenflock/demo/cmd/swarm"), ("swarm", "B", "zenflock/demo/formation/B/cmd/swarm"),
])
async def test_ground_station_sends_to_the_rules_key(kind: str, to: str | None, key: str) -> None:
    """GIVEN a ground station (not opened) WHEN it sends a command of each kind, with and
    without a formation THEN the query goes to `command_key(swarm, kind, to)`."""
    gs = GroundStation(swarm=SWARM, settings={}, watch=False)
    seen: list[str] = []

    async def command(k: str, *_a: Any, **_kw: Any) -> list[Any]:
        seen.append(k)
        return []

    gs._command = command  # type: ignore[method-assign]
    await gs.send(_message(kind), formation=to)
    assert seen == [key] == [command_key(SWARM, kind, to)]
