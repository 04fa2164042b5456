"""Frames at the MAVLink boundary: ENU <-> NED, heading <-> yaw, local <-> geodetic."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from zenflock.errors import ConfigError
from zenflock.frames import (
    GeodeticOrigin,
    course_deg_from_enu_velocity,
    enu_to_ned,
    heading_deg_to_yaw_rad,
    ned_to_enu,
    wrap_deg_180,
    wrap_deg_360,
    wrap_pi,
    yaw_rad_to_heading_deg,
)


def test_enu_ned_axes_and_round_trip() -> None:
    """GIVEN unit vectors and random ENU vectors
    WHEN converted to NED and back
    THEN east/north swap, up becomes -down, and the round trip is exact."""
    assert enu_to_ned(1.0, 0.0, 0.0) == (0.0, 1.0, 0.0)  # east
    assert enu_to_ned(0.0, 1.0, 0.0) == (1.0, 0.0, 0.0)  # north
    assert enu_to_ned(0.0, 0.0, 1.0) == (0.0, 0.0, -1.0)  # up
    rng = np.random.default_rng(7)
    for v in rng.normal(0.0, 100.0, size=(200, 3)):
        x, y, h = (float(c) for c in v)
        assert ned_to_enu(*enu_to_ned(x, y, h)) == (x, y, h)


@pytest.mark.parametrize(
    ("heading_deg", "yaw_rad"),
    [
        (0.0, 0.0),
        (90.0, math.pi / 2),
        (180.0, math.pi),
        (270.0, -math.pi / 2),
        (359.0, math.radians(-1.0)),
    ],
)
def test_heading_yaw_known_answers(heading_deg: float, yaw_rad: float) -> None:
    """GIVEN a heading (deg cw from north)
    WHEN converted to NED yaw
    THEN it is the same angle in radians wrapped to (-pi, pi], and converts back."""
    assert heading_deg_to_yaw_rad(heading_deg) == pytest.approx(yaw_rad, abs=1e-12)
    assert yaw_rad_to_heading_deg(yaw_rad) == pytest.approx(heading_deg, abs=1e-9)


def test_heading_yaw_round_trip_and_wrap() -> None:
    """GIVEN headings over many turns, negative included
    WHEN heading -> yaw -> heading
    THEN the result is the heading wrapped to [0, 360)."""
    for hdg in np.linspace(-720.0, 720.0, 1441):
        back = yaw_rad_to_heading_deg(heading_deg_to_yaw_rad(float(hdg)))
        assert 0.0 <= back < 360.0
        diff = (back - wrap_deg_360(float(hdg)) + 180.0) % 360.0 - 180.0
        assert abs(diff) < 1e-9
    assert wrap_deg_360(-1e-17) == 0.0


def test_course_from_enu_velocity() -> None:
    """GIVEN ENU velocities toward the four quarters
    WHEN the course is taken
    THEN north = 0, east = 90, south = 180, west = 270."""
    assert course_deg_from_enu_velocity(0.0, 1.0) == 0.0
    assert course_deg_from_enu_velocity(1.0, 0.0) == pytest.approx(90.0)
    assert course_deg_from_enu_velocity(0.0, -1.0) == pytest.approx(180.0)
    assert course_deg_from_enu_velocity(-1.0, 0.0) == pytest.approx(270.0)


def test_one_degree_of_latitude_known_answer() -> None:
    """GIVEN an origin at 45 deg N, sea level
    WHEN moving 1 deg of latitude and of longitude
    THEN the distances follow the WGS-84 radii of curvature at 45 deg (M = 6 367 381.8 m,
    N = 6 388 838.3 m): 111 131.8 m per degree north, 78 846.8 m per degree east."""
    o = GeodeticOrigin(lat_deg=45.0, lon_deg=0.0, alt_m=0.0)
    assert o.meridian_radius_m == pytest.approx(6_367_381.8, abs=0.1)
    assert o.prime_vertical_radius_m == pytest.approx(6_388_838.3, abs=0.1)
    x, y, _ = o.geodetic_to_local(46.0, 0.0, 0.0)
    assert y == pytest.approx(111_131.8, abs=0.05)
    x, y, _ = o.geodetic_to_local(45.0, 1.0, 0.0)
    assert x == pytest.approx(78_846.8, abs=0.1)


@pytest.mark.parametrize("lat0", [-60.0, 0.0, 47.397742, 80.0])
def test_local_geodetic_round_trip_within_1cm_at_10km(lat0: float) -> None:
    """GIVEN origins at several latitudes and points up to 10 km away, 0-3 km up
    WHEN local -> geodetic -> local
    THEN the point comes back within 1 cm, and altitude = alt0 + h."""
    o = GeodeticOrigin(lat_deg=lat0, lon_deg=179.99, alt_m=488.0)  # near the date line
    rng = np.random.default_rng(11)
    pts = rng.uniform(-10_000.0, 10_000.0, size=(300, 3))
    pts[:, 2] = rng.uniform(0.0, 3000.0, size=300)
    for x, y, h in pts:
        lat, lon, alt = o.local_to_geodetic(float(x), float(y), float(h))
        assert -180.0 <= lon < 180.0
        assert alt == pytest.approx(488.0 + h)
        assert_allclose(o.geodetic_to_local(lat, lon, alt), (x, y, h), atol=0.01)


def test_origin_validation() -> None:
    """GIVEN origins at a pole, off the map or non-finite
    WHEN constructed
    THEN ConfigError names the field."""
    with pytest.raises(ConfigError, match="lat_deg"):
        GeodeticOrigin(lat_deg=90.0, lon_deg=0.0)
    with pytest.raises(ConfigError, match="lon_deg"):
        GeodeticOrigin(lat_deg=0.0, lon_deg=200.0)
    with pytest.raises(ConfigError, match="alt_m"):
        GeodeticOrigin(lat_deg=0.0, lon_deg=0.0, alt_m=math.nan)


@settings(derandomize=True, max_examples=300, deadline=None)
@given(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False))
def test_wrap_functions_ranges_and_congruence(a: float) -> None:
    """GIVEN any angle WHEN wrapped THEN inside its range and congruent to the input; the
    signed degree wrap equals the `% 360` form it replaced except at the +-180 boundary."""
    d = wrap_deg_180(a)
    assert -180.0 < d <= 180.0
    assert math.isclose(math.remainder(d - a, 360.0), 0.0, abs_tol=1e-6)
    old = (a + 180.0) % 360.0 - 180.0  # sim_bridge's and the estimator's former [-180, 180)
    assert d == old or (d == 180.0 and old == -180.0)
    assert 0.0 <= wrap_deg_360(a) < 360.0
    r = wrap_pi(math.radians(a))
    assert -math.pi < r <= math.pi


def test_angle_wrapping_is_defined_once() -> None:
    """GIVEN the control law, the plant and the world WHEN they wrap angles THEN with the
    functions of zenflock.frames."""
    from onboard.core import horizontal
    from sim_bridge import plant, world

    assert horizontal.wrap_deg is wrap_deg_180
    assert plant.wrap_pi is wrap_pi and not hasattr(plant, "_wrap_pi")
    assert world.wrap_deg_180 is wrap_deg_180 and not hasattr(world, "wrap_deg180")
    assert wrap_deg_180(180.0) == 180.0 and wrap_deg_180(-180.0) == 180.0 and wrap_deg_180(-190.0) == 170.0


def test_origin_declared_once_with_the_scenario_default() -> None:
    """GIVEN the scenario format and the MAVLink boundary WHEN they take a geodetic origin
    THEN the same type, with one default (the PX4 SITL field at 488 m MSL)."""
    from zenflock import config

    assert config.GeodeticOrigin is GeodeticOrigin
    assert config.load_scenario("default").origin == GeodeticOrigin() == GeodeticOrigin(
        lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)
