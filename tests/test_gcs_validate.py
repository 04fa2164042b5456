"""Ground-station command checks (pure, no I/O): every out-of-envelope command is refused
with the field named in the reason; in-envelope commands pass."""

from __future__ import annotations

import math

import pytest

from zenflock import messages as m
from zenflock.config import load_scenario
from zenflock.errors import CommandRejectedError
from zenflock.params import AirframeParams, SafetyParams
from zenflock.validate import (
    Limits,
    field_of,
    validate_formation_command,
    validate_leader_command,
    validate_obstacle_spec,
    validate_swarm_command,
)

SAFETY = SafetyParams(altitude_floor_m=100.0, altitude_ceiling_m=1500.0, geofence_radius_m=20000.0)
AIRFRAME = AirframeParams(airspeed_min_mps=40.0, airspeed_max_mps=72.0)


def leader(**kw: object) -> m.LeaderCommand:
    return m.LeaderCommand(seq=1, stamp_s=0.0, sender="gcs", **kw)  # type: ignore[arg-type]


def formation(**kw: object) -> m.FormationCommand:
    args = {"shape": "triangle", "spacing_m": 10.0} | kw
    return m.FormationCommand(seq=1, stamp_s=0.0, sender="gcs", **args)  # type: ignore[arg-type]


def rejected_field(fn, *args, **kw) -> str:
    with pytest.raises(CommandRejectedError) as ei:
        fn(*args, **kw)
    return field_of(ei.value)


@pytest.mark.parametrize(("kw", "field"), [
    ({"altitude_m": 99999.0}, "altitude_m"),
    ({"altitude_m": 99.9}, "altitude_m"),
    ({"altitude_m": math.nan}, "altitude_m"),
    ({"airspeed_mps": 39.9}, "airspeed_mps"),
    ({"airspeed_mps": 72.1}, "airspeed_mps"),
    ({"heading_deg": 361.0}, "heading_deg"),
    ({"heading_deg": math.inf}, "heading_deg"),
    ({"waypoint": (20000.0, 1.0)}, "waypoint"),
    ({"waypoint": (0.0, math.nan)}, "waypoint[1]"),
    ({}, "<command>"),
])
def test_leader_out_of_envelope_is_rejected_naming_the_field(kw: dict, field: str) -> None:
    """GIVEN the default envelope (h 100..1500 m, airspeed 40..72 m/s, geofence 20 km)
    WHEN a leader command leaves it (or sets nothing)
    THEN CommandRejectedError names the field first in its reason."""
    assert rejected_field(validate_leader_command, leader(**kw), safety=SAFETY, airframe=AIRFRAME) == field


def test_leader_reason_says_limit_and_parameter() -> None:
    """GIVEN the ceiling 1500 m WHEN 99999 m is asked THEN the reason gives value, limit and
    the parameter that sets it."""
    with pytest.raises(CommandRejectedError) as ei:
        validate_leader_command(leader(altitude_m=99999.0), safety=SAFETY, airframe=AIRFRAME)
    assert "99999" in ei.value.reason and "1500" in ei.value.reason
    assert "safety.altitude_ceiling_m" in ei.value.reason


@pytest.mark.parametrize("kw", [
    {"altitude_m": 100.0}, {"altitude_m": 1500.0}, {"airspeed_mps": 40.0}, {"airspeed_mps": 72.0},
    {"heading_deg": -360.0}, {"heading_deg": 359.9}, {"waypoint": (12000.0, -15999.0)},
    {"altitude_m": 620.0, "heading_deg": 90.0, "airspeed_mps": 56.0, "waypoint": (0.0, 0.0)},
])
def test_leader_inside_envelope_passes(kw: dict) -> None:
    """GIVEN the envelope WHEN every target is inside (bounds inclusive) THEN no error."""
    validate_leader_command(leader(**kw), safety=SAFETY, airframe=AIRFRAME)


@pytest.mark.parametrize(("cmd", "ids", "field"), [
    (formation(shape="square"), None, "shape"),
    (formation(shape="triangle"), (1, 2, 3, 4, 5), "shape"),
    (formation(spacing_m=1.0), None, "spacing_m"),
    (formation(spacing_m=501.0), None, "spacing_m"),
    (formation(spacing_m=math.nan), None, "spacing_m"),
    (formation(altitude_offsets_m={9: 1.0}), (1, 2, 3), "altitude_offsets_m.9"),
    (formation(altitude_offsets_m={2: 5000.0}), (1, 2, 3), "altitude_offsets_m.2"),
])
def test_formation_out_of_bounds_is_rejected(cmd: m.FormationCommand, ids: tuple | None, field: str) -> None:
    """GIVEN the formation bounds (shapes triangle/v, spacing 2..500 m) WHEN a command
    leaves them THEN the field is named."""
    assert rejected_field(validate_formation_command, cmd, uav_ids=ids, safety=SAFETY) == field


def test_formation_min_spacing_and_valid_v() -> None:
    """GIVEN a minimum spacing of 2r = 7 m WHEN 6 m is asked THEN spacing_m is refused;
    a V of 5 UAVs at 12 m with known offsets passes."""
    assert rejected_field(validate_formation_command, formation(spacing_m=6.0), min_spacing_m=7.0) == "spacing_m"
    validate_formation_command(formation(shape="v", spacing_m=12.0, altitude_offsets_m={2: 1.5}),
                               uav_ids=(1, 2, 3, 4, 5), safety=SAFETY, min_spacing_m=7.0)


def test_swarm_actions() -> None:
    """GIVEN the actions hold, rtl, resume WHEN each is sent THEN it passes; another
    action is refused naming `action`."""
    for action in ("hold", "rtl", "resume"):
        validate_swarm_command(m.SwarmCommand(seq=1, stamp_s=0.0, sender="gcs", action=action))  # type: ignore[arg-type]
    bad = m.SwarmCommand(seq=1, stamp_s=0.0, sender="gcs", action="land")  # type: ignore[arg-type]
    assert rejected_field(validate_swarm_command, bad) == "action"


@pytest.mark.parametrize(("kw", "field"), [
    ({"oid": "a/b"}, "oid"), ({"oid": ""}, "oid"), ({"radius_m": 0.0}, "radius_m"),
    ({"height_m": -1.0}, "height_m"), ({"x_m": math.inf}, "x_m"),
])
def test_obstacle_spec(kw: dict, field: str) -> None:
    """GIVEN an obstacle spec WHEN its id is not one key chunk or a size is not positive
    THEN the field is named."""
    spec = m.ObstacleSpec(**({"oid": "o1", "x_m": 10.0, "y_m": 20.0} | kw))  # type: ignore[arg-type]
    assert rejected_field(validate_obstacle_spec, spec, safety=SAFETY) == field


def test_limits_from_scenario_use_its_values() -> None:
    """GIVEN the shipped default scenario WHEN Limits are built from it THEN they carry its
    groups and UAV ids, and `check` dispatches by message type."""
    sc = load_scenario("default")
    lim = Limits.from_scenario(sc)
    assert lim.safety == sc.safety and lim.airframe == sc.airframe and lim.uav_ids == sc.uav_ids
    lim.check(leader(altitude_m=sc.safety.altitude_floor_m))
    with pytest.raises(CommandRejectedError):
        lim.check(leader(altitude_m=sc.safety.altitude_ceiling_m + 1.0))
    with pytest.raises(CommandRejectedError):
        lim.check(formation(shape="triangle") if len(sc.uav_ids) != 3 else formation(spacing_m=0.5))
