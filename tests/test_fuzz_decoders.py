"""Every decoder of outside input, fuzzed: a value or its typed error, never another exception.

Decoders: `zenflock.messages.decode` (every message type: garbage bytes, arbitrary JSON, and
valid messages with one field replaced, removed or added), `zenflock.config.loads_scenario`
and `scenario_from_dict` (garbage, and the shipped scenario with one value replaced),
`zenflock.mav.codec`'s parse functions (pymavlink messages built from fuzzed field values,
fed directly and through real bytes -> `codec.decode`; garbage and bit-flipped datagrams),
the MAVLink signature check, and the `zenflock.keys` parsers.

Whatever decodes must also round-trip: a decoded message encodes and decodes to itself
(the same bytes the second time), a loaded scenario goes through `scenario_to_dict` and
back unchanged, and every SchemaError/ConfigError names a field. Valid messages drawn
from the types themselves (tests/strategies.py) round-trip exactly.

Seeded (``derandomize=True``) and bounded, so a run is the same every time and takes a few
seconds. A failure names the decoder and the input: a decoder bug to fix, not to hide.
"""

from __future__ import annotations

import copy
import json
import math
import struct
import tomllib
from collections.abc import Callable
from importlib import resources
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from onboard.core.measurements import AirspeedMeas, BaroAltitude, GpsFix, HeadingMeas
from onboard.core.output_profile import AttitudeTarget
from onboard.core.types import AccelSetpoint
from tests.strategies import SAMPLES, valid
from zenflock import keys
from zenflock import messages as m
from zenflock.config import Scenario, loads_scenario, scenario_from_dict, scenario_to_dict
from zenflock.errors import ConfigError, SchemaError
from zenflock.frames import GeodeticOrigin
from zenflock.mav import codec
from zenflock.mav.codec import MavlinkError
from zenflock.mav.link import SignatureVerdict, SignatureVerifier

FUZZ = settings(derandomize=True, max_examples=200, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
FEW = settings(derandomize=True, max_examples=60, deadline=None,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

ORIGIN = GeodeticOrigin(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)

json_scalars = (st.none() | st.booleans() | st.integers(min_value=-(2**70), max_value=2**70)
                | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=20))
json_values = st.recursive(
    json_scalars,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)
SCHEMAS = sorted(m.message_types())
ENCODED: dict[str, dict[str, Any]] = {}
for _msg in SAMPLES:
    ENCODED.setdefault(m.schema_of(_msg), json.loads(m.encode(_msg)))
assert set(ENCODED) == set(SCHEMAS), "every message type needs a sample in tests.test_messages.SAMPLES"


def decodes_or_schema_error(fn: Callable[[], Any]) -> None:
    """`fn` returns a message that round-trips, or raises a SchemaError naming a field."""
    try:
        msg = fn()
    except SchemaError as e:
        assert e.field and e.reason
        return
    assert isinstance(msg, m.Message)
    payload = m.encode(msg)
    assert m.decode(payload, type(msg)) == msg
    assert m.encode(m.decode(payload)) == payload


# ------------------------------------------------------------------------- messages
@FUZZ
@given(st.binary(max_size=300))
def test_messages_decode_garbage_bytes(payload: bytes) -> None:
    # GIVEN any bytes WHEN decoded THEN a message or SchemaError
    decodes_or_schema_error(lambda: m.decode(payload))


@FUZZ
@given(json_values, st.sampled_from([*SCHEMAS, None]))
def test_messages_decode_any_json(value: Any, schema: str | None) -> None:
    # GIVEN any JSON value, optionally an object claiming a real schema
    if schema is not None and isinstance(value, dict):
        value["schema"] = schema
    text = json.dumps(value)
    decodes_or_schema_error(lambda: m.decode(text))
    decodes_or_schema_error(lambda: m.decode(text, expected=m.State))


def _paths(obj: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix] if prefix else []
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _paths(v, (*prefix, i))
    return out


@FUZZ
@given(st.sampled_from(SCHEMAS), st.data())
def test_messages_decode_one_field_mutated(schema: str, data: st.DataObject) -> None:
    # GIVEN a valid message of each type with one field replaced, removed, or a field added
    obj = copy.deepcopy(ENCODED[schema])
    paths = _paths(obj)
    path = data.draw(st.sampled_from(paths))
    parent = obj
    for p in path[:-1]:
        parent = parent[p]
    action = data.draw(st.sampled_from(["replace", "remove", "add", "nan"]))
    if action == "replace":
        parent[path[-1]] = data.draw(json_values)
    elif action == "remove" and isinstance(parent, dict):
        del parent[path[-1]]
    elif action == "add" and isinstance(parent, dict):
        parent[data.draw(st.text(max_size=8))] = data.draw(json_values)
    elif action == "nan":
        parent[path[-1]] = data.draw(st.sampled_from([math.nan, math.inf, -math.inf, 1e308 * 10]))
    text = json.dumps(obj)  # NaN/Infinity tokens on purpose: the decoder must refuse them
    # WHEN decoded THEN a message or SchemaError
    decodes_or_schema_error(lambda: m.decode(text))


@FUZZ
@given(st.sampled_from(sorted(set(m.message_types().values()), key=lambda c: c.__name__)), st.data())
def test_messages_generated_valid_round_trip(cls: type[m.Message], data: st.DataObject) -> None:
    # GIVEN a valid message of any type drawn from its declaration (bounds, literals, lengths)
    msg = data.draw(valid(cls))
    try:
        m.check(msg)
    except SchemaError:
        return  # an action without its argument
    # WHEN encoded and decoded THEN the same message; the same bytes again; its schema version
    decodes_or_schema_error(lambda: m.decode(m.encode(msg)))
    assert m.decode(m.encode(msg)) == msg
    assert json.loads(m.encode(msg))["schema"] == m.schema_of(msg)


@FUZZ
@given(st.sampled_from(SCHEMAS), st.data())
def test_messages_generated_valid_with_one_byte_changed(schema: str, data: st.DataObject) -> None:
    # GIVEN the bytes of a valid message with one byte replaced
    cls = m.message_types()[schema]
    msg = data.draw(valid(cls))
    try:
        payload = bytearray(m.encode(msg))
    except SchemaError:
        return
    i = data.draw(st.integers(0, len(payload) - 1))
    payload[i] = data.draw(st.integers(0, 255))
    # WHEN decoded THEN a message that round-trips, or a SchemaError naming a field
    decodes_or_schema_error(lambda: m.decode(bytes(payload)))


# --------------------------------------------------------------------------- scenario
SHIPPED = resources.files("zenflock").joinpath("scenarios/default.toml").read_text(encoding="utf-8")
SHIPPED_DICT = tomllib.loads(SHIPPED)
_VALUE_LINES = [i for i, line in enumerate(SHIPPED.splitlines()) if "=" in line and not line.lstrip().startswith("#")]
TOML_TOKENS = ["nan", "inf", "-inf", "-1", "0", "1e400", "99999999999999999999", '"x"', '""', "[]",
               "[1, 2]", "{}", "{ a = 1 }", "true", "1979-05-27T07:32:00Z", "'''", "[[", "= =", "-0.0"]


def config_or_error(fn: Callable[[], Any]) -> None:
    """`fn` returns a Scenario that round-trips through its dict, or raises a ConfigError
    naming a field."""
    try:
        sc = fn()
    except ConfigError as e:
        assert e.field and e.reason
        return
    assert isinstance(sc, Scenario)
    assert scenario_from_dict(scenario_to_dict(sc)) == sc


@FUZZ
@given(st.binary(max_size=300) | st.text(max_size=300))
def test_scenario_garbage(raw: bytes | str) -> None:
    # GIVEN any bytes or text WHEN loaded as a scenario THEN a Scenario or ConfigError
    config_or_error(lambda: loads_scenario(raw, source="fuzz"))


@FUZZ
@given(st.sampled_from(_VALUE_LINES), st.sampled_from(TOML_TOKENS) | st.text(max_size=12))
def test_scenario_shipped_with_one_value_replaced(line_no: int, token: str) -> None:
    # GIVEN the shipped scenario with the value of one `key = value` line replaced
    lines = SHIPPED.splitlines()
    key = lines[line_no].split("=", 1)[0]
    lines[line_no] = f"{key}= {token}"
    # WHEN loaded THEN a Scenario or ConfigError
    config_or_error(lambda: loads_scenario("\n".join(lines), source="fuzz"))


@FUZZ
@given(st.data())
def test_scenario_dict_one_value_replaced(data: st.DataObject) -> None:
    # GIVEN the shipped scenario's table with one leaf replaced by any JSON-like value
    obj = copy.deepcopy(SHIPPED_DICT)
    path = data.draw(st.sampled_from(_paths(obj)))
    parent = obj
    for p in path[:-1]:
        parent = parent[p]
    parent[path[-1]] = data.draw(json_values | st.sampled_from([math.nan, math.inf]))
    # WHEN validated THEN a Scenario or ConfigError
    config_or_error(lambda: scenario_from_dict(obj, source="fuzz"))


# ---------------------------------------------------------------------------- MAVLink
PARSERS: dict[str, Callable[[Any], Any]] = {
    "HEARTBEAT": codec.parse_heartbeat,
    "SET_POSITION_TARGET_LOCAL_NED": lambda msg: codec.parse_accel_setpoint(msg, own_system=3),
    "SET_ATTITUDE_TARGET": lambda msg: codec.parse_attitude_target(msg, own_system=3),
    "HIL_GPS": lambda msg: codec.parse_hil_gps(msg, ORIGIN, sacc_mps=0.5),
    "ALTITUDE": lambda msg: codec.parse_altitude(msg, ORIGIN, sigma_m=1.0),
    "ATTITUDE": lambda msg: codec.parse_attitude(msg, sigma_deg=1.0),
    "VFR_HUD": lambda msg: codec.parse_vfr_hud(msg, stamp_s=12.0, sigma_mps=0.5),
}
CLASSES = {
    "HEARTBEAT": mavlink2.MAVLink_heartbeat_message,
    "SET_POSITION_TARGET_LOCAL_NED": mavlink2.MAVLink_set_position_target_local_ned_message,
    "SET_ATTITUDE_TARGET": mavlink2.MAVLink_set_attitude_target_message,
    "HIL_GPS": mavlink2.MAVLink_hil_gps_message,
    "ALTITUDE": mavlink2.MAVLink_altitude_message,
    "ATTITUDE": mavlink2.MAVLink_attitude_message,
    "VFR_HUD": mavlink2.MAVLink_vfr_hud_message,
    "SYSTEM_TIME": mavlink2.MAVLink_system_time_message,
}
_INT_RANGES = {
    "uint8_t": (0, 2**8 - 1), "int8_t": (-(2**7), 2**7 - 1), "uint16_t": (0, 2**16 - 1),
    "int16_t": (-(2**15), 2**15 - 1), "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1), "int64_t": (-(2**63), 2**63 - 1),
}


def _field(ftype: str, packable: bool) -> st.SearchStrategy[Any]:
    if ftype in _INT_RANGES:
        lo, hi = _INT_RANGES[ftype]
        # Edge values are where overflow and sign bugs live.
        return st.integers(lo, hi) | st.sampled_from([lo, hi, 0, 1])
    if ftype in ("float", "double"):
        specials = st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0])
        finite = st.floats(width=32, allow_nan=False, allow_infinity=False) if packable and ftype == "float" \
            else st.floats(allow_nan=False, allow_infinity=False)
        return finite | specials
    if ftype == "char":
        return st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126), max_size=8)
    raise AssertionError(f"no strategy for MAVLink field type {ftype}")


@st.composite
def mav_messages(draw: st.DrawFn, *, packable: bool) -> Any:
    name = draw(st.sampled_from(sorted(CLASSES)))
    cls = CLASSES[name]
    # fieldtypes follow fieldnames; array_lengths follow the wire order (ordered_fieldnames)
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    values = []
    for fname, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        alen = lengths[fname]
        if alen and ftype != "char":
            values.append(draw(st.lists(_field(ftype, packable), min_size=alen, max_size=alen)))
        else:
            values.append(draw(_field(ftype, packable)))
    return cls(*values)


def parse_all(msg: Any) -> None:
    """Every parser on `msg` (most get the wrong type): a value or MavlinkError."""
    for name, parse in PARSERS.items():
        try:
            parse(msg)
        except MavlinkError:
            pass
        except Exception as exc:
            raise AssertionError(f"{name} parser raised {type(exc).__name__}: {exc} on {msg}") from exc


@FUZZ
@given(mav_messages(packable=False), st.integers(1, 254), st.integers(0, 255))
def test_mav_parsers_on_fuzzed_field_values(msg: Any, sysid: int, compid: int) -> None:
    # GIVEN a pymavlink message of a parsed type (or another) with fuzzed fields, from any
    # system/component WHEN every parser reads it THEN a value or MavlinkError
    msg._header = mavlink2.MAVLink_header(msg.id, srcSystem=sysid, srcComponent=compid)
    parse_all(msg)


@FUZZ
@given(mav_messages(packable=True), st.integers(1, 254), st.sampled_from([1, 191, 0]))
def test_mav_parsers_through_real_bytes(msg: Any, sysid: int, compid: int) -> None:
    # GIVEN the fuzzed message packed to real bytes by its sender
    sender = codec.new_mavlink(sysid, compid)
    try:
        datagram = codec.pack(msg, sender)
    except (struct.error, OverflowError, ValueError):  # not representable on the wire
        return
    # WHEN decoded and parsed THEN a value or MavlinkError
    for decoded in codec.decode(datagram):
        parse_all(decoded)


@FUZZ
@given(st.binary(max_size=280))
def test_mav_decode_garbage(datagram: bytes) -> None:
    # GIVEN any datagram WHEN decoded THEN a list (BAD_DATA entries), each parsed safely
    for decoded in codec.decode(datagram):
        parse_all(decoded)


def _valid_messages() -> dict[str, Any]:
    """One valid message of each parsed type, from the codec's own builders."""
    return {
        "HEARTBEAT": codec.build_agent_heartbeat(),
        "SET_POSITION_TARGET_LOCAL_NED": codec.build_accel_setpoint(
            AccelSetpoint(stamp_s=1.0, ax_mps2=1.0, ay_mps2=2.0, ah_mps2=0.5), target_system=3),
        "SET_ATTITUDE_TARGET": codec.build_attitude_target(
            AttitudeTarget(stamp_s=12.3, roll_deg=-20.0, pitch_deg=5.5, yaw_deg=12.0, thrust=0.62), target_system=3),
        "HIL_GPS": codec.build_hil_gps(
            GpsFix(stamp_s=1.0, x_m=10.0, y_m=-20.0, h_m=600.0, vx_mps=0.0, vy_mps=56.0, vh_mps=0.0,
                   hacc_m=1.2, vacc_m=2.5, sacc_mps=0.1), ORIGIN),
        "ALTITUDE": codec.build_altitude(BaroAltitude(stamp_s=3.25, h_m=600.1, sigma_m=0.1), ORIGIN),
        "ATTITUDE": codec.build_attitude(HeadingMeas(stamp_s=7.5, heading_deg=45.0, sigma_deg=1.0),
                                         roll_rad=0.2, pitch_rad=0.01, yaw_rate_rps=0.2),
        "VFR_HUD": codec.build_vfr_hud(AirspeedMeas(stamp_s=4.0, airspeed_mps=56.4, sigma_mps=0.3),
                                       groundspeed_mps=55.0, heading_deg=359.7, alt_m=1088.0, climb_mps=0.5),
    }


VALID = _valid_messages()


@FUZZ
@given(st.sampled_from(sorted(VALID)), st.data())
def test_mav_parsers_on_valid_messages_with_one_field_fuzzed(name: str, data: st.DataObject) -> None:
    # GIVEN a valid message of a parsed type (its parser accepts it) with one field fuzzed
    msg = copy.copy(VALID[name])
    PARSERS[name](msg)
    cls = CLASSES[name]
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    i = data.draw(st.integers(0, len(cls.fieldnames) - 1))
    fname, ftype = cls.fieldnames[i], cls.fieldtypes[i]
    strat = _field(ftype, packable=False)
    if lengths[fname] and ftype != "char":
        strat = st.lists(strat, min_size=lengths[fname], max_size=lengths[fname])
    setattr(msg, fname, data.draw(strat))
    # WHEN every parser reads it THEN a value or MavlinkError
    parse_all(msg)


GOOD_DATAGRAM = codec.pack(codec.build_agent_heartbeat(), codec.new_mavlink(3, 191)) + codec.pack(
    mavlink2.MAVLink_hil_gps_message(1, 3, 473977420, 85455940, 488000, 100, 100, 5600, 5600, 0, 0, 0, 12, 0, 0),
    codec.new_mavlink(3, 1),
)


@FUZZ
@given(st.lists(st.tuples(st.integers(0, len(GOOD_DATAGRAM) - 1), st.integers(0, 255)), min_size=1, max_size=4),
       st.integers(0, len(GOOD_DATAGRAM)))
def test_mav_decode_bit_flipped_and_truncated(flips: list[tuple[int, int]], cut: int) -> None:
    # GIVEN real datagrams with bytes changed and cut short
    buf = bytearray(GOOD_DATAGRAM)
    for pos, val in flips:
        buf[pos] = val
    # WHEN decoded and parsed THEN never another exception
    for decoded in codec.decode(bytes(buf[:cut])):
        parse_all(decoded)


@FEW
@given(st.binary(max_size=300))
def test_signature_verifier_on_garbage(packet: bytes) -> None:
    # GIVEN any packet WHEN its signature is checked THEN a verdict, never an exception
    verifier = SignatureVerifier(b"k" * 32, now=lambda: 10**12)
    assert verifier.verify(packet) in set(SignatureVerdict)


# ------------------------------------------------------------------------------- keys
key_texts = st.text(max_size=40) | st.builds(
    "/".join, st.lists(st.sampled_from(["zenflock", "s", "uav", "sim", "truth", "obstacle", "07", "3", "",
                                        "*", "**", "0", "255", "1", "-1", "+1", " 2", "o$"]), max_size=6))


@FUZZ
@given(key_texts | st.integers() | st.none() | st.binary(max_size=8))
def test_key_parsers(key: Any) -> None:
    # GIVEN any key (or not even a string) WHEN parsed THEN the ids or SchemaError
    for parse in (keys.swarm_from_key, keys.uav_id_from_key, keys.oid_from_key,
                  keys.validate_swarm, keys.validate_oid, keys.validate_uav_id):
        try:
            out = parse(key)
        except SchemaError:
            continue
        if parse is keys.uav_id_from_key:
            assert 1 <= out <= 254
            assert keys.uav_id_from_key(keys.state("s", out)) == out  # a parsed id builds a key again
