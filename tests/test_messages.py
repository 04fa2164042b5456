"""Typed messages and key space: round trips, every kind of bad payload, fuzzing."""

from __future__ import annotations

import json
import math
import time
from dataclasses import fields

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from onboard.core.measurements import TrafficReport
from onboard.core.types import KINEMATIC_FIELDS, KinematicState, Obstacle
from onboard.core.types import LeaderCommand as CoreLeaderCommand
from tests.strategies import SAMPLES, STATE, valid
from zenflock import keys
from zenflock import messages as m
from zenflock.errors import SchemaError


def _wire(msg: m.Message) -> dict:
    return json.loads(m.encode(msg))


def _bad(obj: dict | str | bytes) -> SchemaError:
    payload = obj if isinstance(obj, (str, bytes)) else json.dumps(obj)
    with pytest.raises(SchemaError) as info:
        m.decode(payload)
    return info.value


# --- round trips ---------------------------------------------------------------------


def test_every_registered_type_has_a_sample():
    """GIVEN the registry WHEN listing the sample types THEN every message type is covered."""
    assert {type(s) for s in SAMPLES} == set(m.message_types().values())


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda s: type(s).__name__)
def test_round_trip(msg: m.Message):
    """GIVEN a message WHEN encoded and decoded THEN it is equal, with its schema on the wire."""
    payload = m.encode(msg)
    assert isinstance(payload, bytes)
    obj = json.loads(payload.decode("utf-8"))
    assert obj["schema"] == m.schema_of(msg)
    assert "stamp_s" in obj
    back = m.decode(payload, expected=type(msg))
    assert back == msg
    assert m.decode(payload.decode("utf-8")) == msg


def test_int_accepted_for_float_and_converted():
    """GIVEN an integer in a float field WHEN decoded THEN it becomes a float."""
    obj = _wire(STATE)
    obj["h_m"] = 600
    back = m.decode(json.dumps(obj))
    assert back.h_m == 600.0 and type(back.h_m) is float


def test_unknown_extra_fields_are_ignored():
    """GIVEN a newer sender adding a member WHEN decoded THEN the member is ignored."""
    obj = _wire(STATE)
    obj["future_thing"] = {"a": [1, 2.5, "x"]}
    assert m.decode(json.dumps(obj)) == STATE


def test_optional_fields_may_be_absent_or_null():
    """GIVEN a State without seq and with leader_id null WHEN decoded THEN both are None."""
    obj = _wire(STATE)
    del obj["seq"]
    obj["leader_id"] = None
    back = m.decode(json.dumps(obj))
    assert back.seq is None and back.leader_id is None


# --- bad payloads ----------------------------------------------------------------------


def test_garbage_bytes():
    """GIVEN random bytes WHEN decoded THEN SchemaError on the payload."""
    err = _bad(b"\x00\x01garbage")
    assert err.field == "<payload>" and "invalid JSON" in err.reason


def test_truncated_json():
    """GIVEN a payload cut short WHEN decoded THEN SchemaError saying where JSON broke."""
    err = _bad(m.encode(STATE)[:-10])
    assert err.field == "<payload>" and "line 1" in err.reason


def test_bad_utf8():
    """GIVEN bytes that are not UTF-8 inside a string WHEN decoded THEN SchemaError."""
    payload = m.encode(STATE).replace(b'"follower"', b'"follow\xff\xfe"')
    err = _bad(payload)
    assert err.field == "<payload>" and "UTF-8" in err.reason


@pytest.mark.parametrize("payload", ["[1, 2]", "42", '"state"', "null", "true"])
def test_non_object_json(payload: str):
    """GIVEN JSON that is not an object WHEN decoded THEN SchemaError on the payload."""
    err = _bad(payload)
    assert err.field == "<payload>" and "expected a JSON object" in err.reason


def test_unknown_schema():
    """GIVEN an unknown schema name or version WHEN decoded THEN SchemaError on 'schema'."""
    for name in ("zenflock.Nope/1", "zenflock.State/2"):
        obj = _wire(STATE) | {"schema": name}
        err = _bad(obj)
        assert err.field == "schema" and "unknown schema" in err.reason


def test_missing_schema():
    """GIVEN an object without schema WHEN decoded THEN SchemaError on 'schema'."""
    obj = _wire(STATE)
    del obj["schema"]
    assert _bad(obj).field == "schema"


def test_wrong_expected_schema():
    """GIVEN a Truth payload WHEN decoded expecting a State THEN SchemaError on 'schema'."""
    truth = next(s for s in SAMPLES if isinstance(s, m.Truth))
    with pytest.raises(SchemaError) as info:
        m.decode(m.encode(truth), expected=m.State)
    assert info.value.field == "schema" and "zenflock.State/1" in info.value.reason


def test_missing_field():
    """GIVEN a State without h_m WHEN decoded THEN SchemaError naming h_m."""
    obj = _wire(STATE)
    del obj["h_m"]
    err = _bad(obj)
    assert err.field == "h_m" and "missing" in err.reason and err.schema == "zenflock.State/1"


@pytest.mark.parametrize(
    ("name", "value", "expect"),
    [
        ("h_m", "600", "expected a number, got string '600'"),
        ("h_m", True, "expected a number, got boolean true"),
        ("uav_id", 2.0, "expected an integer, got number 2.0"),
        ("uav_id", False, "expected an integer, got boolean false"),
        ("valid", 1, "expected a boolean, got integer 1"),
        ("role", "wingman", "'wingman' is not one of 'leader', 'follower'"),
        ("uav_id", 255, "above the maximum 254"),
        ("cov_diag", [1.0] * 6, "expected an array of 7, got 6"),
        ("cov_diag", {"x": 1}, "expected an array of 7, got object"),
        ("h_m", None, "expected a number, got null"),
    ],
)
def test_wrong_type(name: str, value: object, expect: str):
    """GIVEN a member of the wrong type WHEN decoded THEN SchemaError naming it, saying why."""
    err = _bad(_wire(STATE) | {name: value})
    assert err.field == name
    assert expect in err.reason


def test_nested_paths_are_dotted():
    """GIVEN bad values deep inside WHEN decoded THEN the field is the dotted path."""
    status = _wire(SAMPLES[3])
    status["loop"]["period_max_s"] = "slow"
    assert _bad(status).field == "loop.period_max_s"
    status = _wire(SAMPLES[3])
    status["neighbour_ages_s"]["x"] = 0.1
    assert _bad(status).field == "neighbour_ages_s.x"
    cmd = _wire(SAMPLES[6])
    cmd["gains"]["gamma1"] = -1
    assert _bad(cmd).field == "gains.gamma1"
    reply = _wire(next(s for s in SAMPLES if isinstance(s, m.SimReply)))
    reply["obstacles"][0]["radius_m"] = []
    assert _bad(reply).field == "obstacles[0].radius_m"


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity", "1e999"])
def test_non_finite_tokens(token: str):
    """GIVEN a NaN/Infinity token (or an overflowing literal) WHEN decoded THEN SchemaError."""
    payload = m.encode(STATE).decode().replace('"h_m":601.2', f'"h_m":{token}')
    err = _bad(payload)
    assert err.field == "h_m" and "non-finite" in err.reason


def test_non_finite_in_nested_list():
    """GIVEN NaN inside cov_diag WHEN decoded THEN SchemaError naming the element."""
    payload = m.encode(STATE).decode().replace("[1.0,1.0,0.25", "[1.0,1.0,0.25,NaN", 1)
    payload = payload.replace(",0.001]", "]")
    err = _bad(payload)
    assert err.field == "cov_diag[3]"


def test_non_finite_in_ignored_member():
    """GIVEN NaN inside an unknown member WHEN decoded THEN still refused."""
    payload = m.encode(STATE).decode()[:-1] + ',"extra":{"a":[0,NaN]}}'
    assert _bad(payload).field == "extra.a[1]"


def test_action_needs_its_argument():
    """GIVEN add_obstacle without an obstacle WHEN decoded THEN SchemaError on 'obstacle'."""
    obj = _wire(SAMPLES[10])
    del obj["obstacle"]
    err = _bad(obj)
    assert err.field == "obstacle" and "add_obstacle" in err.reason


def test_out_of_range_enum():
    """GIVEN a swarm action outside the enum WHEN decoded THEN SchemaError on 'action'."""
    err = _bad(_wire(SAMPLES[8]) | {"action": "land"})
    assert err.field == "action"


def test_encode_refuses_non_finite_and_wrong_types():
    """GIVEN messages built with NaN, a string or None in a number WHEN encoded THEN SchemaError."""
    with pytest.raises(SchemaError, match="h_m"):
        m.encode(msgspec.structs.replace(STATE, h_m=math.nan))
    with pytest.raises(SchemaError, match=r"cov_diag\[6\]"):
        m.encode(msgspec.structs.replace(STATE, cov_diag=(0.0,) * 6 + (math.inf,)))
    with pytest.raises(SchemaError, match="x_m"):
        m.encode(msgspec.structs.replace(STATE, x_m="0"))  # type: ignore[arg-type]
    with pytest.raises(SchemaError, match="valid"):
        m.encode(msgspec.structs.replace(STATE, valid=None))  # type: ignore[arg-type]


def test_schema_error_is_value_error():
    """GIVEN any bad payload WHEN caught as ValueError THEN it is caught."""
    with pytest.raises(ValueError):
        m.decode(b"{")


# --- fuzz ------------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_fuzz_any_bytes(payload: bytes):
    """GIVEN any bytes WHEN decoded THEN a message or a SchemaError, never another exception."""
    try:
        assert isinstance(m.decode(payload), m.Message)
    except SchemaError:
        pass


_json = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12,
)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(SAMPLES), st.sampled_from(range(20)), _json)
def test_fuzz_mutated_members(msg: m.Message, which: int, value: object):
    """GIVEN a valid payload with one member replaced by any JSON WHEN decoded THEN a valid
    message that re-encodes, or a SchemaError naming a field."""
    obj = _wire(msg)
    names = sorted(k for k in obj if k != "schema")
    obj[names[which % len(names)]] = value
    try:
        back = m.decode(json.dumps(obj, allow_nan=True))
    except SchemaError as e:
        assert e.field
    else:
        assert m.decode(m.encode(back)) == back


@pytest.mark.parametrize("cls", sorted(set(m.message_types().values()), key=lambda c: c.__name__),
                         ids=lambda c: c.__name__)
@settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_generated_messages_round_trip(cls: type[m.Message], data: st.DataObject):
    """GIVEN any valid message of a type (drawn from its declared fields, bounds and
    literals) WHEN encoded and decoded THEN the same message, and the same bytes again."""
    msg = data.draw(valid(cls))
    try:
        m.check(msg)
    except SchemaError:
        return  # an action without its argument: refused by encode, tested apart
    payload = m.encode(msg)
    back = m.decode(payload, cls)
    assert back == msg
    assert m.encode(back) == payload
    assert json.loads(payload)["schema"] == m.schema_of(msg)


# --- schema versions --------------------------------------------------------------------


def test_sim_command_without_effective_s_is_version_1():
    """GIVEN a SimCommand without effective_s WHEN encoded THEN it is a SimCommand/1 (what
    /1 readers know), and a /1 payload decodes to a SimCommand that encodes to the same bytes."""
    cmd = m.SimCommand(seq=1, stamp_s=2.0, sender="gcs", action="remove_obstacle", oid="o1")
    payload = m.encode(cmd)
    assert json.loads(payload)["schema"] == "zenflock.SimCommand/1" and b"effective_s" not in payload
    back = m.decode(payload, m.SimCommand)
    assert back == cmd and type(back) is m.SimCommand and m.encode(back) == payload


def test_sim_command_with_effective_s_is_version_2():
    """GIVEN a SimCommand with effective_s WHEN encoded THEN a SimCommand/2 carrying it; a
    /1 payload with an effective_s member (not a /1 field) decodes with the member ignored."""
    cmd = m.SimCommand(seq=1, stamp_s=2.0, sender="gcs", action="list_obstacles", effective_s=7.25)
    payload = m.encode(cmd)
    assert json.loads(payload)["schema"] == m.SimCommand.SCHEMA == "zenflock.SimCommand/2"
    assert m.decode(payload, m.SimCommand).effective_s == 7.25
    old = json.loads(payload) | {"schema": "zenflock.SimCommand/1"}
    assert m.decode(json.dumps(old), m.SimCommand).effective_s is None
    assert m.message_types()["zenflock.SimCommand/1"] is m.message_types()["zenflock.SimCommand/2"] is m.SimCommand


def test_units_and_bounds_are_declared_on_the_types():
    """GIVEN the message types WHEN inspected THEN units and bounds sit on the fields, the
    parameters' ones taken from zenflock.params, and the JSON schema carries them."""
    def meta(cls: type, name: str) -> msgspec.inspect.Metadata:
        (f,) = [f for f in msgspec.inspect.type_info(cls).fields if f.name == name]
        t = f.type
        return t.types[0] if isinstance(t, msgspec.inspect.UnionType) else t
    assert meta(m.State, "x_m").extra == {"unit": "m"}
    assert meta(m.Gains, "gamma1").type.le == 100.0
    assert meta(m.FormationCommand, "spacing_m").type.ge == 2.0
    sch = m.json_schema("zenflock.State/1")
    assert sch["properties"]["vh_mps"]["unit"] == "m/s" and sch["properties"]["uav_id"]["maximum"] == 254
    assert "$defs" not in json.dumps(m.json_schema(m.Status)) and "$ref" not in json.dumps(m.json_schema(m.Status))
    assert "effective_s" not in m.json_schema("zenflock.SimCommand/1")["properties"]
    assert "effective_s" in m.json_schema("zenflock.SimCommand/2")["properties"]


def test_kinematic_block_is_declared_once():
    """GIVEN the core KinematicState WHEN compared with the wire's block and the traffic
    report THEN they share its fields, in order."""
    assert tuple(m.Kinematic.__struct_fields__) == KINEMATIC_FIELDS
    assert m.State.__struct_fields__[:len(KINEMATIC_FIELDS)] == KINEMATIC_FIELDS
    assert m.Truth.__struct_fields__[:len(KINEMATIC_FIELDS)] == KINEMATIC_FIELDS
    assert tuple(f.name for f in fields(TrafficReport))[:len(KINEMATIC_FIELDS)] == KINEMATIC_FIELDS
    assert issubclass(TrafficReport, KinematicState)


def test_obstacle_is_declared_once():
    """GIVEN the core Obstacle, the sensed ObstacleMsg and the ObstacleSpec of sim/cmd and
    scenario files WHEN compared THEN the message carries exactly the core's fields and both
    wire forms take each quantity (unit, bounds) from one declaration."""
    assert set(m.ObstacleMsg.__struct_fields__) == {f.name for f in fields(Obstacle)}
    spec = {f.name: f.type for f in msgspec.structs.fields(m.ObstacleSpec)}
    sensed = {f.name: f.type for f in msgspec.structs.fields(m.ObstacleMsg)}
    assert set(spec) == set(sensed) - {"stamp_s"}
    assert all(spec[k] == sensed[k] for k in spec)
    ob = Obstacle(oid="o", x_m=1.0, y_m=2.0, radius_m=15.0, base_m=0.0, height_m=60.0, stamp_s=3.0)
    assert m.to_obstacle(m.decode(m.encode(m.from_obstacle(ob)), m.ObstacleMsg)) == ob
    spec_ob = m.ObstacleSpec(oid="o", x_m=1.0, y_m=2.0, base_m=0.0)
    assert spec_ob.to_obstacle(3.0) == ob


# --- conversions -----------------------------------------------------------------------


def test_kinematic_conversion_round_trip():
    """GIVEN a KinematicState WHEN converted to State and back THEN equal; heading from course."""
    ks = KinematicState(uav_id=3, stamp_s=1.0, x_m=1.0, y_m=2.0, h_m=600.0,
                        vx_mps=56.0, vy_mps=0.0, vh_mps=0.5)
    msg = m.from_kinematic(ks, role="follower", seq=1)
    assert msg.heading_deg == pytest.approx(90.0) and msg.airspeed_mps == pytest.approx(56.0)
    assert m.to_kinematic(m.decode(m.encode(msg), m.State)) == ks


def test_obstacle_conversion_round_trip():
    """GIVEN a core Obstacle WHEN converted to a message and back THEN equal."""
    ob = Obstacle(oid="o1", x_m=1.0, y_m=2.0, radius_m=15.0, base_m=570.0, height_m=60.0,
                  vx_mps=-56.0, stamp_s=3.0)
    assert m.to_obstacle(m.from_obstacle(ob)) == ob


def test_leader_command_applies_only_set_targets():
    """GIVEN a previous command WHEN a message sets only altitude THEN the rest is kept."""
    prev = CoreLeaderCommand(altitude_m=600.0, heading_deg=0.0, airspeed_mps=56.0)
    cmd = m.LeaderCommand(seq=1, stamp_s=0.0, sender="gcs", altitude_m=630.0)
    assert cmd.applied_to(prev) == CoreLeaderCommand(altitude_m=630.0, heading_deg=0.0, airspeed_mps=56.0)


def test_decode_cost_is_small():
    """GIVEN a State payload WHEN decoded many times THEN each decode is well under 100 us."""
    payload = m.encode(STATE)
    n = 2000
    t0 = time.perf_counter()
    for _ in range(n):
        m.decode(payload, m.State)
    per_call_us = (time.perf_counter() - t0) / n * 1e6
    assert per_call_us < 100.0


# --- keys ------------------------------------------------------------------------------


def test_key_builders_follow_the_brief():
    """GIVEN swarm 'demo' WHEN building every key THEN they match the brief's table."""
    assert keys.state("demo", 3) == "zenflock/demo/uav/3/state"
    assert keys.alive("demo", 3) == "zenflock/demo/uav/3/alive"
    assert keys.status("demo", 3) == "zenflock/demo/uav/3/status"
    assert keys.cmd_leader("demo") == "zenflock/demo/cmd/leader"
    assert keys.cmd_formation("demo") == "zenflock/demo/cmd/formation"
    assert keys.cmd_swarm("demo") == "zenflock/demo/cmd/swarm"
    assert keys.sim_cmd("demo") == "zenflock/demo/sim/cmd"
    assert keys.sim_truth("demo", 3) == "zenflock/demo/sim/truth/3"
    assert keys.sim_obstacle("demo", "o1") == "zenflock/demo/sim/obstacle/o1"
    assert keys.sim_clock("demo") == "zenflock/demo/sim/clock"
    assert keys.all_states("demo") == "zenflock/demo/uav/*/state"
    assert keys.all_alive("demo") == "zenflock/demo/uav/*/alive"
    assert keys.all_truth("demo") == "zenflock/demo/sim/truth/*"
    assert keys.all_obstacles("demo") == "zenflock/demo/sim/obstacle/*"
    assert keys.everything("demo") == "zenflock/demo/**"


@pytest.mark.parametrize("swarm", ["", "a/b", "a*", "$x", "a#", "q?", 5])
def test_bad_swarm_ids_refused(swarm: object):
    """GIVEN an invalid swarm id WHEN building a key THEN SchemaError on 'swarm'."""
    with pytest.raises(SchemaError) as info:
        keys.state(swarm, 1)  # type: ignore[arg-type]
    assert info.value.field == "swarm"


def test_uav_ids_parse_and_refuse():
    """GIVEN keys WHEN parsing the UAV id THEN the id, or SchemaError for non-UAV keys."""
    assert keys.uav_id_from_key("zenflock/demo/uav/17/state") == 17
    assert keys.uav_id_from_key("zenflock/demo/sim/truth/4") == 4
    assert keys.oid_from_key("zenflock/demo/sim/obstacle/o9") == "o9"
    assert m.Alive.from_key(keys.alive("demo", 5)).uav_id == 5
    for key in ("zenflock/demo/uav/x/state", "zenflock/demo/uav/0/state",
                "zenflock/demo/uav/07/state", "zenflock/demo/cmd/leader", "other/demo/uav/1/state"):
        with pytest.raises(SchemaError):
            keys.uav_id_from_key(key)
    with pytest.raises(SchemaError):
        keys.state("demo", 255)
