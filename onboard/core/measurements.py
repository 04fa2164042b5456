"""What the onboard sensors deliver to the agent (over MAVLink in the full system).

Frame: local ENU metres (x east, y north, h up), velocities m/s ENU, heading degrees
clockwise from north in [0, 360). Every measurement carries stamp_s (s, run clock) and its
own 1-sigma accuracy. Flat dataclasses of floats; values are *not* validated on
construction (a decoder may hand over a NaN): consumers call `is_finite()` and reject.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from operator import attrgetter

from onboard.core.types import KinematicState


class _Finite:
    __slots__ = ()

    def is_finite(self) -> bool:
        """True when every numeric field is a finite number (a bool counts as one, anything
        that is not a real number, None or a string, as not finite)."""
        get = _FIELD_GETTERS.get(type(self))
        if get is None:
            get = _FIELD_GETTERS[type(self)] = attrgetter(*(f.name for f in fields(self)))  # type: ignore[arg-type]
        try:
            return all(map(math.isfinite, get(self)))
        except TypeError:
            return False


#: one getter of every field per measurement class (dataclasses.fields() and a loop of
#: getattr are slow to run on every check; every class has more than one field, so the
#: getter returns a tuple)
_FIELD_GETTERS: dict[type, attrgetter] = {}


@dataclass(frozen=True, slots=True)
class GpsFix(_Finite):
    """GPS fix in ENU.

    x_m, y_m, h_m: position (m); vx_mps, vy_mps, vh_mps: ground velocity (m/s);
    hacc_m: horizontal position accuracy, 1 sigma per axis (m); vacc_m: altitude accuracy,
    1 sigma (m); sacc_mps: velocity accuracy, 1 sigma per axis (m/s); fix_ok: 3D fix.
    """

    stamp_s: float
    x_m: float
    y_m: float
    h_m: float
    vx_mps: float
    vy_mps: float
    vh_mps: float
    hacc_m: float
    vacc_m: float
    sacc_mps: float
    fix_ok: bool = True


@dataclass(frozen=True, slots=True)
class BaroAltitude(_Finite):
    """Barometric altitude h_m (m, ENU up; true altitude + slowly drifting bias + noise),
    white-noise sigma_m (m, 1 sigma)."""

    stamp_s: float
    h_m: float
    sigma_m: float


@dataclass(frozen=True, slots=True)
class HeadingMeas(_Finite):
    """Heading heading_deg (deg cw from north, [0, 360), of the airframe's nose / air
    velocity), sigma_deg (deg, 1 sigma)."""

    stamp_s: float
    heading_deg: float
    sigma_deg: float


@dataclass(frozen=True, slots=True)
class AirspeedMeas(_Finite):
    """Airspeed airspeed_mps (m/s, true airspeed), sigma_mps (m/s, 1 sigma)."""

    stamp_s: float
    airspeed_mps: float
    sigma_mps: float


Measurement = GpsFix | BaroAltitude | HeadingMeas | AirspeedMeas


@dataclass(frozen=True, slots=True, kw_only=True)
class TrafficReport(KinematicState, _Finite):
    """Another aircraft's own position broadcast (ADS-B out / Remote ID style), as this
    UAV's autopilot receives and forwards it (MAVLink ADSB_VEHICLE).

    It comes from that aircraft's autopilot and its own GPS, not from its onboard agent,
    so it keeps coming when the agent is dead. The kinematic block of `KinematicState`
    (uav_id: the broadcaster; position m ENU, ground velocity m/s, stamp_s) plus
    pos_sigma_m: horizontal accuracy, 1 sigma per axis (m); alt_sigma_m: altitude
    accuracy (m)."""

    pos_sigma_m: float
    alt_sigma_m: float
