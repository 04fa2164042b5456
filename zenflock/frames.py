"""Frame conversions used at the MAVLink boundary, and the angle wrapping every layer uses.

Pure (no I/O), at the bottom of the layers with the core: the control law, the plant and
the codec wrap angles with `wrap_deg_180`, `wrap_deg_360` and `wrap_pi`, defined here only.

Conventions: zenflock's local frame is ENU in metres (x east, y north, h up); MAVLink's
local frame is NED (north, east, down). Heading is degrees, 0 = north, clockwise, in
[0, 360); MAVLink yaw is radians about the NED down axis (0 = north, clockwise seen
from above), wrapped to (-pi, pi]. Geodetic coordinates are WGS-84 latitude/longitude in
degrees and altitude in metres above mean sea level (the origin's altitude datum).

Local <-> geodetic is a flat-earth (local-level) projection about a configurable origin:
north metres map to latitude through the WGS-84 meridian radius of curvature M at the
origin, east metres to longitude through the prime-vertical radius N times cos(lat0),
and h maps one-to-one to altitude (alt = alt0 + h), so GPS altitude, baro altitude and the
plant's h all agree. The map is linear, so local -> geodetic -> local is exact to float
rounding. Accuracy against true geodesy: distances are preserved to a relative error of
about tan(lat0) * dnorth / R (dnorth = northing from the origin, R ~ 6371 km) plus the
curvature drop d^2 / (2 R) not modelled in altitude: at 45 deg latitude and 10 km from the
origin that is ~0.16 % (~16 m) horizontally and ~8 m vertically; at 1 km, ~16 cm and ~8 cm.
Good for a display at a GCS and for a flat-earth simulation; not a survey-grade transform.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from zenflock.errors import ConfigError
from zenflock.params import param

# WGS-84 ellipsoid
WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)

Vec3 = tuple[float, float, float]


def enu_to_ned(x_east: float, y_north: float, h_up: float) -> Vec3:
    """ENU (x east, y north, h up) -> NED (north, east, down). Works for positions,
    velocities and accelerations alike."""
    return (y_north, x_east, -h_up)


def ned_to_enu(north: float, east: float, down: float) -> Vec3:
    """NED (north, east, down) -> ENU (x east, y north, h up)."""
    return (east, north, -down)


def wrap_deg_180(angle_deg: float) -> float:
    """Wrap an angle to (-180, 180] degrees (a heading difference: the shorter turn,
    positive clockwise). Exact: fmod, then at most one addition of 360."""
    a = math.fmod(angle_deg + 180.0, 360.0)
    if a <= 0.0:
        a += 360.0
    return a - 180.0


def wrap_deg_360(angle_deg: float) -> float:
    """Wrap an angle to [0, 360) degrees."""
    a = math.fmod(angle_deg, 360.0)
    if a < 0.0:
        a += 360.0
    # fmod of a tiny negative number plus 360 can round to exactly 360.0
    return 0.0 if a >= 360.0 else a


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to (-pi, pi] radians (exact: IEEE remainder)."""
    a = math.remainder(angle_rad, 2.0 * math.pi)
    return math.pi if a == -math.pi else a


def heading_deg_to_yaw_rad(heading_deg: float) -> float:
    """Heading (deg, 0 = north, clockwise) -> NED yaw (rad, (-pi, pi])."""
    return wrap_pi(math.radians(heading_deg))


def yaw_rad_to_heading_deg(yaw_rad: float) -> float:
    """NED yaw (rad) -> heading (deg, 0 = north, clockwise, [0, 360)). Wrapped in radians
    first (exact, the identity for a yaw in (-pi, pi]), so no finite yaw overflows."""
    return wrap_deg_360(math.degrees(wrap_pi(yaw_rad)))


def course_deg_from_enu_velocity(vx_mps: float, vy_mps: float) -> float:
    """Course over ground (deg cw from north, [0, 360)) of an ENU horizontal velocity."""
    return wrap_deg_360(math.degrees(math.atan2(vx_mps, vy_mps)))


@dataclass(frozen=True, slots=True)
class GeodeticOrigin:
    """The geodetic point that local ENU (0, 0, 0) sits on, declared once (the scenario's
    `[origin]` table is this type): WGS-84 latitude and longitude (deg), altitude above
    mean sea level of h = 0 (m). Default: the PX4 SITL field. Out-of-range or non-finite
    values raise ConfigError naming the field, here and when a scenario is loaded."""

    lat_deg: float = param(47.397742, unit="deg", lo=-89.0, hi=89.0,
                           doc="latitude (default: the PX4 SITL field); the flat-earth projection degenerates at the poles")
    lon_deg: float = param(8.545594, unit="deg", lo=-180.0, hi=180.0, doc="longitude")
    alt_m: float = param(488.0, unit="m", lo=-1000.0, hi=20000.0, doc="altitude above mean sea level of h = 0")

    def __post_init__(self) -> None:
        for f in fields(self):
            v, lo, hi = getattr(self, f.name), f.metadata["lo"], f.metadata["hi"]
            if not math.isfinite(v):
                raise ConfigError(f.name, "must be finite")
            if not lo <= v <= hi:
                raise ConfigError(f.name, f"{v} outside [{lo:g}, {hi:g}]")

    @property
    def meridian_radius_m(self) -> float:
        """M: WGS-84 radius of curvature in the meridian at the origin (m)."""
        s = math.sin(math.radians(self.lat_deg))
        return WGS84_A_M * (1.0 - WGS84_E2) / (1.0 - WGS84_E2 * s * s) ** 1.5

    @property
    def prime_vertical_radius_m(self) -> float:
        """N: WGS-84 radius of curvature in the prime vertical at the origin (m)."""
        s = math.sin(math.radians(self.lat_deg))
        return WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * s * s)

    def _m_per_deg(self) -> tuple[float, float]:
        """(metres per degree of latitude, metres per degree of longitude) at the origin."""
        m_per_deg_lat = math.radians(self.meridian_radius_m + self.alt_m)
        m_per_deg_lon = math.radians(
            (self.prime_vertical_radius_m + self.alt_m) * math.cos(math.radians(self.lat_deg))
        )
        return m_per_deg_lat, m_per_deg_lon

    def local_to_geodetic(self, x_m: float, y_m: float, h_m: float) -> Vec3:
        """Local ENU (m) -> (lat_deg, lon_deg, alt_m MSL); longitude wrapped to [-180, 180)."""
        m_lat, m_lon = self._m_per_deg()
        lat = self.lat_deg + y_m / m_lat
        lon = self.lon_deg + x_m / m_lon
        lon = (lon + 180.0) % 360.0 - 180.0
        return (lat, lon, self.alt_m + h_m)

    def geodetic_to_local(self, lat_deg: float, lon_deg: float, alt_m: float) -> Vec3:
        """(lat_deg, lon_deg, alt_m MSL) -> local ENU (x_m, y_m, h_m)."""
        m_lat, m_lon = self._m_per_deg()
        dlon = (lon_deg - self.lon_deg + 180.0) % 360.0 - 180.0  # shortest way round
        return (dlon * m_lon, (lat_deg - self.lat_deg) * m_lat, alt_m - self.alt_m)
