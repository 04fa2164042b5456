"""Value types shared by the control core, the plant and the harness.

Frame: local ENU, metres (x east, y north, h up); velocities m/s; accelerations m/s^2;
heading degrees, 0 = north, clockwise; times in seconds of the run's clock.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Literal

Role = Literal["leader", "follower"]


@dataclass(frozen=True, slots=True)
class KinematicState:
    """A UAV's kinematic state in ENU (estimated or true).

    x_m, y_m, h_m: position (m); vx_mps, vy_mps, vh_mps: velocity (m/s);
    stamp_s: time the state refers to (s); valid: False once the source says it is not
    to be trusted (a final state on shutdown, an estimator without a fix).
    """

    uav_id: int
    stamp_s: float
    x_m: float
    y_m: float
    h_m: float
    vx_mps: float
    vy_mps: float
    vh_mps: float
    valid: bool = True

    @property
    def heading_deg(self) -> float:
        """Course over ground, degrees clockwise from north in [0, 360)."""
        return math.degrees(math.atan2(self.vx_mps, self.vy_mps)) % 360.0

    @property
    def ground_speed_mps(self) -> float:
        """Horizontal ground speed (m/s)."""
        return math.hypot(self.vx_mps, self.vy_mps)

    def restamped(self, stamp_s: float) -> KinematicState:
        """The same kinematic state stamped stamp_s (s): the realtime agent moves every
        received peer state onto its own clock this way (`_kinematic_state`, as `predicted`)."""
        return _kinematic_state(self.uav_id, stamp_s, self.x_m, self.y_m, self.h_m, self.vx_mps, self.vy_mps,
                                self.vh_mps, self.valid)

    def predicted(self, t_s: float) -> KinematicState:
        """Constant-velocity prediction to time t_s (bridges short gaps of a neighbour)."""
        dt = t_s - self.stamp_s
        # called for every neighbour on every tick: built by `_kinematic_state` (the frozen
        # __init__, an object.__setattr__ per field, costs ~70 % more)
        return _kinematic_state(self.uav_id, t_s, self.x_m + self.vx_mps * dt, self.y_m + self.vy_mps * dt,
                                self.h_m + self.vh_mps * dt, self.vx_mps, self.vy_mps, self.vh_mps, self.valid)


#: The kinematic field block (every UAV state carries it: the wire's State and Truth, the
#: traffic reports of other airframes), in order.
KINEMATIC_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(KinematicState) if f.name != "valid")


def _kinematic_state_builder() -> Callable[[int, float, float, float, float, float, float, float, bool], KinematicState]:
    """A positional KinematicState(uav_id, stamp_s, x_m, y_m, h_m, vx_mps, vy_mps, vh_mps,
    valid): the same object, its slots filled through their descriptors instead of the
    frozen __init__ (checked here: those fields, in that order, and no __post_init__)."""
    names = ("uav_id", "stamp_s", "x_m", "y_m", "h_m", "vx_mps", "vy_mps", "vh_mps", "valid")
    if tuple(f.name for f in fields(KinematicState)) != names or hasattr(KinematicState, "__post_init__"):
        raise TypeError("KinematicState's fields changed: update _kinematic_state_builder")
    new = object.__new__
    s_id, s_t, s_x, s_y, s_h, s_vx, s_vy, s_vh, s_ok = (KinematicState.__dict__[n].__set__ for n in names)

    def build(uav_id: int, stamp_s: float, x_m: float, y_m: float, h_m: float, vx_mps: float, vy_mps: float,
              vh_mps: float, valid: bool) -> KinematicState:
        s = new(KinematicState)
        s_id(s, uav_id)
        s_t(s, stamp_s)
        s_x(s, x_m)
        s_y(s, y_m)
        s_h(s, h_m)
        s_vx(s, vx_mps)
        s_vy(s, vy_mps)
        s_vh(s, vh_mps)
        s_ok(s, valid)
        return s

    return build


_kinematic_state = _kinematic_state_builder()
#: Public name of the positional builder: decoders of the wire's states build them this way.
kinematic_state = _kinematic_state


@dataclass(frozen=True, slots=True)
class Obstacle:
    """A cylindrical obstacle: centre (x_m, y_m) at stamp_s moving with (vx_mps, vy_mps),
    radius_m, occupying altitudes [base_m, base_m + height_m]."""

    oid: str
    x_m: float
    y_m: float
    radius_m: float
    base_m: float
    height_m: float
    vx_mps: float = 0.0
    vy_mps: float = 0.0
    stamp_s: float = 0.0

    def at(self, t_s: float) -> Obstacle:
        """The obstacle's constant-velocity position at t_s."""
        dt = t_s - self.stamp_s
        return Obstacle(
            oid=self.oid,
            x_m=self.x_m + self.vx_mps * dt,
            y_m=self.y_m + self.vy_mps * dt,
            radius_m=self.radius_m,
            base_m=self.base_m,
            height_m=self.height_m,
            vx_mps=self.vx_mps,
            vy_mps=self.vy_mps,
            stamp_s=t_s,
        )

    @property
    def top_m(self) -> float:
        return self.base_m + self.height_m


@dataclass(frozen=True, slots=True)
class LeaderCommand:
    """What the ground station asks of the leader.

    altitude_m: target altitude (ENU h, m); heading_deg: course to hold (deg, cw from
    north); airspeed_mps: target airspeed (m/s); waypoint: optional (x_m, y_m) to fly to,
    which overrides heading while set.
    """

    altitude_m: float
    heading_deg: float
    airspeed_mps: float
    waypoint: tuple[float, float] | None = None


@dataclass(frozen=True, slots=True)
class AccelSetpoint:
    """Acceleration setpoint in ENU (m/s^2) for the autopilot stand-in, stamped stamp_s."""

    stamp_s: float
    ax_mps2: float
    ay_mps2: float
    ah_mps2: float
