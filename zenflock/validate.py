"""Checks of ground commands against the flight envelope and the geofence; pure, no I/O.

Frame: local ENU (x east, y north, h up) in metres; headings in degrees clockwise from
north; airspeeds in m/s. The ground station runs these before sending a command, and the
agent runs the same functions again on receipt (the geofence is enforced onboard, not only
at the ground), so they take plain parameter groups as keyword arguments and never touch
the network.

Every failure raises `zenflock.errors.CommandRejectedError` whose reason starts with the
offending field, e.g. ``altitude_m: 99999 m is above the ceiling 1500 m
(safety.altitude_ceiling_m)``. `field_of(err)` returns that field.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Collection
from dataclasses import dataclass, field

from onboard.core.formations import FormationSet
from zenflock import keys
from zenflock.errors import CommandRejectedError, SchemaError
from zenflock.messages import (
    FormationCommand,
    LeaderCommand,
    ObstacleSpec,
    SimCommand,
    SwarmAction,
    SwarmCommand,
)
from zenflock.params import (
    AirframeParams,
    FormationParams,
    FormationShape,
    SafetyParams,
    VerticalParams,
)

HEADING_MIN_DEG = -360.0
HEADING_MAX_DEG = 360.0
SHAPES: tuple[str, ...] = typing.get_args(FormationShape)
SWARM_ACTIONS: tuple[str, ...] = typing.get_args(SwarmAction)


def _fmt(x: float) -> str:
    return f"{x:g}"


def _reject(field_name: str, reason: str) -> CommandRejectedError:
    return CommandRejectedError(f"{field_name}: {reason}")


def field_of(err: CommandRejectedError) -> str:
    """The field a rejection names (the text before the first ': ')."""
    return err.reason.split(": ", 1)[0]


def _finite(field_name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _reject(field_name, f"expected a number, got {type(value).__name__}")
    if not math.isfinite(value):
        raise _reject(field_name, f"{value!r} is not a finite number")
    return float(value)


def _bounds_of(group: type, name: str) -> tuple[float | None, float | None]:
    f = next(f for f in dataclasses.fields(group) if f.name == name)
    return f.metadata.get("lo"), f.metadata.get("hi")


def validate_leader_command(
    msg: LeaderCommand, *, safety: SafetyParams, airframe: AirframeParams
) -> None:
    """A leader command's targets inside the envelope, else CommandRejectedError.

    altitude_m in [safety.altitude_floor_m, safety.altitude_ceiling_m];
    airspeed_mps in [airframe.airspeed_min_mps, airframe.airspeed_max_mps];
    heading_deg in [-360, 360]; waypoint (x_m, y_m) inside the geofence circle
    sqrt(x^2 + y^2) <= safety.geofence_radius_m; at least one target set.
    """
    if not isinstance(msg, LeaderCommand):
        raise _reject("<command>", f"expected a LeaderCommand, got {type(msg).__name__}")
    if msg.altitude_m is None and msg.heading_deg is None and msg.airspeed_mps is None and msg.waypoint is None:
        raise _reject("<command>", "no target set (altitude_m, heading_deg, airspeed_mps or waypoint)")
    if msg.altitude_m is not None:
        alt = _finite("altitude_m", msg.altitude_m)
        if alt < safety.altitude_floor_m:
            raise _reject("altitude_m", f"{_fmt(alt)} m is below the floor {_fmt(safety.altitude_floor_m)} m "
                          "(safety.altitude_floor_m)")
        if alt > safety.altitude_ceiling_m:
            raise _reject("altitude_m", f"{_fmt(alt)} m is above the ceiling {_fmt(safety.altitude_ceiling_m)} m "
                          "(safety.altitude_ceiling_m)")
    if msg.heading_deg is not None:
        hdg = _finite("heading_deg", msg.heading_deg)
        if not HEADING_MIN_DEG <= hdg <= HEADING_MAX_DEG:
            raise _reject("heading_deg", f"{_fmt(hdg)} deg is outside [{_fmt(HEADING_MIN_DEG)}, "
                          f"{_fmt(HEADING_MAX_DEG)}]")
    if msg.airspeed_mps is not None:
        v = _finite("airspeed_mps", msg.airspeed_mps)
        if v < airframe.airspeed_min_mps:
            raise _reject("airspeed_mps", f"{_fmt(v)} m/s is below the envelope minimum "
                          f"{_fmt(airframe.airspeed_min_mps)} m/s (airframe.airspeed_min_mps)")
        if v > airframe.airspeed_max_mps:
            raise _reject("airspeed_mps", f"{_fmt(v)} m/s is above the envelope maximum "
                          f"{_fmt(airframe.airspeed_max_mps)} m/s (airframe.airspeed_max_mps)")
    if msg.waypoint is not None:
        if len(msg.waypoint) != 2:
            raise _reject("waypoint", f"expected (x_m, y_m), got {len(msg.waypoint)} value(s)")
        x = _finite("waypoint[0]", msg.waypoint[0])
        y = _finite("waypoint[1]", msg.waypoint[1])
        r = math.hypot(x, y)
        if r > safety.geofence_radius_m:
            raise _reject("waypoint", f"({_fmt(x)}, {_fmt(y)}) is {_fmt(round(r, 1))} m from the origin, "
                          f"outside the geofence radius {_fmt(safety.geofence_radius_m)} m "
                          "(safety.geofence_radius_m)")


def validate_formation_command(
    msg: FormationCommand,
    *,
    uav_ids: Collection[int] | None = None,
    safety: SafetyParams | None = None,
    min_spacing_m: float | None = None,
) -> None:
    """A formation command's shape and geometry, else CommandRejectedError.

    shape in FormationShape ("triangle" needs exactly 3 UAVs when `uav_ids` is given);
    spacing_m within the bounds declared on FormationParams.spacing_m and, when given,
    >= min_spacing_m (e.g. 2 r, so that slots keep the safe regions apart);
    altitude_offsets_m keyed by known UAV ids, each |d_i| below the altitude band
    (ceiling - floor) when `safety` is given.
    """
    if not isinstance(msg, FormationCommand):
        raise _reject("<command>", f"expected a FormationCommand, got {type(msg).__name__}")
    if msg.shape not in SHAPES:
        raise _reject("shape", f"{msg.shape!r} is not one of {', '.join(map(repr, SHAPES))}")
    if uav_ids is not None and msg.shape == "triangle" and len(uav_ids) != 3:
        raise _reject("shape", f"'triangle' needs 3 UAVs, the swarm has {len(uav_ids)} (use 'v')")
    spacing = _finite("spacing_m", msg.spacing_m)
    lo, hi = _bounds_of(FormationParams, "spacing_m")
    if lo is not None and spacing < lo:
        raise _reject("spacing_m", f"{_fmt(spacing)} m is below the minimum {_fmt(lo)} m")
    if hi is not None and spacing > hi:
        raise _reject("spacing_m", f"{_fmt(spacing)} m is above the maximum {_fmt(hi)} m")
    if min_spacing_m is not None and spacing < min_spacing_m:
        raise _reject("spacing_m", f"{_fmt(spacing)} m is below {_fmt(min_spacing_m)} m: "
                      "neighbouring slots would overlap the safe regions")
    for uid, d in (msg.altitude_offsets_m or {}).items():
        name = f"altitude_offsets_m.{uid}"
        d = _finite(name, d)
        if uav_ids is not None and uid not in uav_ids:
            raise _reject(name, f"unknown UAV id {uid} (ids: {sorted(uav_ids)})")
        if safety is not None and abs(d) > safety.altitude_ceiling_m - safety.altitude_floor_m:
            raise _reject(name, f"{_fmt(d)} m is larger than the altitude band "
                          f"[{_fmt(safety.altitude_floor_m)}, {_fmt(safety.altitude_ceiling_m)}] m")


def validate_swarm_command(msg: SwarmCommand) -> None:
    """A swarm command's action is one of hold, rtl, resume, else CommandRejectedError."""
    if not isinstance(msg, SwarmCommand):
        raise _reject("<command>", f"expected a SwarmCommand, got {type(msg).__name__}")
    if msg.action not in SWARM_ACTIONS:
        raise _reject("action", f"{msg.action!r} is not one of {', '.join(map(repr, SWARM_ACTIONS))}")


def validate_obstacle_spec(spec: ObstacleSpec, *, safety: SafetyParams | None = None) -> None:
    """An obstacle to add: a valid key chunk as oid, finite numbers, radius and height
    > 0, centre inside a circle of 10x the geofence radius (when `safety` is given)."""
    try:
        keys.validate_oid(spec.oid)
    except SchemaError as e:
        raise _reject("oid", e.reason) from None
    for name in ("x_m", "y_m", "vx_mps", "vy_mps", "radius_m", "base_m", "height_m"):
        _finite(name, getattr(spec, name))
    if spec.radius_m <= 0.0:
        raise _reject("radius_m", f"{_fmt(spec.radius_m)} m must be > 0")
    if spec.height_m <= 0.0:
        raise _reject("height_m", f"{_fmt(spec.height_m)} m must be > 0")
    if safety is not None and math.hypot(spec.x_m, spec.y_m) > 10.0 * safety.geofence_radius_m:
        raise _reject("x_m", f"({_fmt(spec.x_m)}, {_fmt(spec.y_m)}) is far outside the geofence "
                      f"(radius {_fmt(safety.geofence_radius_m)} m)")


def validate_sim_command(msg: SimCommand, *, safety: SafetyParams | None = None) -> None:
    """A simulation command: its argument present and, for add_obstacle, a valid obstacle."""
    if not isinstance(msg, SimCommand):
        raise _reject("<command>", f"expected a SimCommand, got {type(msg).__name__}")
    if msg.action == "add_obstacle":
        if msg.obstacle is None:
            raise _reject("obstacle", "required by action 'add_obstacle'")
        validate_obstacle_spec(msg.obstacle, safety=safety)
    elif msg.action == "remove_obstacle":
        if msg.oid is None:
            raise _reject("oid", "required by action 'remove_obstacle'")
        try:
            keys.validate_oid(msg.oid)
        except SchemaError as e:
            raise _reject("oid", e.reason) from None


@dataclass(frozen=True, slots=True)
class Limits:
    """The parameter groups the checks need, with the scenario's values (or defaults).

    uav_ids: the swarm's UAVs when known (enables the triangle and offset-key checks).
    formations: the swarm's `onboard.core.formations.FormationSet` when it has several
    formations (the ground station's grouping and slot errors), else None.
    """

    safety: SafetyParams = field(default_factory=SafetyParams)
    airframe: AirframeParams = field(default_factory=AirframeParams)
    formation: FormationParams = field(default_factory=FormationParams)
    vertical: VerticalParams = field(default_factory=VerticalParams)
    uav_ids: tuple[int, ...] | None = None
    neighbour_max_age_s: float = 0.5
    formations: FormationSet | None = None

    @classmethod
    def from_scenario(cls, sc: object) -> Limits:
        """The limits of a loaded `zenflock.config.Scenario`."""
        fs = sc.formation_set()  # type: ignore[attr-defined]
        return cls(
            safety=sc.safety, airframe=sc.airframe, formation=sc.formation,  # type: ignore[attr-defined]
            vertical=sc.vertical, uav_ids=tuple(sc.uav_ids),  # type: ignore[attr-defined]
            neighbour_max_age_s=sc.neighbour_max_age_s,  # type: ignore[attr-defined]
            formations=None if fs.is_single else fs,
        )

    def check(self, msg: object) -> None:
        """Run the check that fits the message type (CommandRejectedError on failure)."""
        if isinstance(msg, LeaderCommand):
            validate_leader_command(msg, safety=self.safety, airframe=self.airframe)
        elif isinstance(msg, FormationCommand):
            # several formations: a triangle fits a formation of 3, whatever the swarm's size;
            # the agents check each formation (FormationSet.reshaped)
            validate_formation_command(msg, uav_ids=None if self.formations is not None else self.uav_ids,
                                       safety=self.safety)
        elif isinstance(msg, SwarmCommand):
            validate_swarm_command(msg)
        elif isinstance(msg, SimCommand):
            validate_sim_command(msg, safety=self.safety)
        else:
            raise _reject("<command>", f"no check for {type(msg).__name__}")
