"""The JSBSim plant (sim_bridge.jsbsim_plant) and its aircraft (sim_bridge/aircraft), on
real JSBSim: air start and trim, the step contract, determinism, wind, the aircraft's
envelope, aircraft resolution.

Frame: ENU metres (x east, y north, h up), headings degrees clockwise from north; one
tick = 0.02 s = 3 physics steps at 150 Hz.
"""

from __future__ import annotations

import math
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from onboard.core.types import AccelSetpoint
from sim_bridge.arduplane import PlaneMode
from sim_bridge.jsbsim_plant import SHIPPED_AIRCRAFT_DIR, JsbsimAirframe, resolve_aircraft
from sim_bridge.plant import AirframeState
from zenflock.frames import GeodeticOrigin
from zenflock.params import AirframeParams

DT_S = 0.02
AP = AirframeParams()
ORIGIN = GeodeticOrigin()
UAV_XML = SHIPPED_AIRCRAFT_DIR / "zenflock_uav" / "zenflock_uav.xml"


def airframe(heading_deg: float = 0.0, v_mps: float = 56.0, h_m: float = 600.0, gamma_deg: float = 0.0,
             **kw) -> JsbsimAirframe:
    return JsbsimAirframe(AP, AirframeState(x_m=0.0, y_m=0.0, h_m=h_m, airspeed_mps=v_mps, heading_deg=heading_deg,
                                            flight_path_deg=gamma_deg), origin=ORIGIN, **kw)


def straight_ahead(af: JsbsimAirframe, wind=None) -> None:
    """One tick (the autopilot becomes ready, GUIDED), then a guided point 30 km ahead."""
    af.step(DT_S, wind)
    psi = math.radians(af.state.heading_deg)
    ap = af.autopilot
    assert ap.guided_point(ap.t_s, 30000.0 * math.sin(psi), 30000.0 * math.cos(psi))


def fly(af: JsbsimAirframe, seconds: float, wind=None) -> list[AirframeState]:
    return [af.step(DT_S, wind) for _ in range(round(seconds / DT_S))]


# ---------------------------------------------------------------------- air start, trim
def test_trimmed_level_flight_holds_altitude_and_airspeed_for_20_s():
    # GIVEN the air start at 56 m/s, 600 m, heading 30 deg, flying to a point straight ahead
    af = airframe(heading_deg=30.0)
    straight_ahead(af)
    # WHEN it flies 20 s
    states = fly(af, 20.0)
    # THEN altitude within 0.5 m and airspeed within 0.5 m/s of the start, heading kept
    h = np.array([s.h_m for s in states])
    v = np.array([s.airspeed_mps for s in states])
    assert np.max(np.abs(h - 600.0)) < 0.5
    assert np.max(np.abs(v - 56.0)) < 0.5
    assert abs(states[-1].heading_deg - 30.0) < 1.0
    assert af.autopilot.mode == PlaneMode.GUIDED


def test_air_start_is_trimmed_no_transient_in_the_first_seconds():
    # GIVEN an air start left to GUIDED's own loiter at the start point
    af = airframe(heading_deg=250.0)
    trim = af.trim
    # THEN the trim is converged, with the throttle and elevator within their ranges
    assert trim.residual < 1e-6
    assert 0.05 < trim.surfaces.throttle < 0.95
    assert -1.0 < trim.surfaces.elevator < 1.0
    assert abs(math.degrees(trim.alpha_rad)) < 5.0
    # WHEN it flies its first 3 s, THEN altitude and airspeed stay (no transient > 0.5 m)
    states = fly(af, 3.0)
    assert max(abs(s.h_m - 600.0) for s in states) < 0.5
    assert max(abs(s.airspeed_mps - 56.0) for s in states) < 0.5
    print(f"trim at 56 m/s: alpha {math.degrees(trim.alpha_rad):.3f} deg, elevator {trim.surfaces.elevator:.4f} "
          f"({math.degrees(trim.elevator_rad):.2f} deg), throttle {trim.surfaces.throttle:.4f}")


def test_state_and_truth_at_the_start_are_the_requested_ones():
    af = airframe(heading_deg=123.0, v_mps=50.0, h_m=450.0)
    st = af.state
    assert (st.x_m, st.y_m) == pytest.approx((0.0, 0.0), abs=1e-6)
    assert st.h_m == pytest.approx(450.0, abs=1e-6)
    assert st.airspeed_mps == pytest.approx(50.0, abs=1e-9)
    assert st.heading_deg == pytest.approx(123.0, abs=1e-9)
    assert st.flight_path_deg == pytest.approx(0.0, abs=1e-9)
    ks = af.true_state(7, 0.0)
    assert (ks.uav_id, ks.stamp_s) == (7, 0.0)
    assert math.hypot(ks.vx_mps, ks.vy_mps) == pytest.approx(50.0, abs=1e-9)
    assert ks.heading_deg == pytest.approx(123.0, abs=1e-9)


def test_airspeed_outside_the_envelope_is_clamped_at_the_air_start():
    assert airframe(v_mps=30.0).state.airspeed_mps == pytest.approx(AP.airspeed_min_mps, abs=1e-9)
    assert airframe(v_mps=90.0).state.airspeed_mps == pytest.approx(AP.airspeed_max_mps, abs=1e-9)


# ---------------------------------------------------------------------- the step contract
def test_step_refuses_a_non_integer_number_of_physics_steps():
    af = airframe()
    with pytest.raises(ValueError, match="physics steps"):
        af.step(0.015)  # 2.25 steps of 1/150 s
    with pytest.raises(ValueError, match="physics steps"):
        af.step(0.001)  # 0.15 step
    with pytest.raises(ValueError):
        af.step(0.0)
    with pytest.raises(ValueError):
        af.step(float("nan"))
    with pytest.raises(ValueError, match="wind"):
        af.step(DT_S, np.array([1.0, 2.0]))
    assert af.sim_time_s == 0.0  # nothing flown
    af.step(DT_S)
    af.step(0.1)
    assert af.sim_time_s == pytest.approx(0.12, abs=1e-12)
    # another physics rate: 0.02 s = 2 steps at 100 Hz
    af100 = airframe(physics_hz=100.0)
    af100.step(DT_S)
    with pytest.raises(ValueError):
        af100.step(1.0 / 150.0)


def test_two_instances_with_the_same_inputs_give_bit_identical_states():
    def run(interleave: JsbsimAirframe | None) -> list[tuple]:
        af = airframe(heading_deg=10.0)
        wind = np.array([3.0, -2.0, 0.0])
        out = []
        for k in range(400):
            if k == 10:
                af.autopilot.attitude_target(af.autopilot.t_s, math.radians(20.0), math.radians(3.0), 60.0)
            if k == 250:
                af.autopilot.change_altitude(af.autopilot.t_s, 620.0)
            st = af.step(DT_S, wind)
            if interleave is not None:  # another airframe stepped in between: must not interfere
                interleave.step(DT_S, -wind)
            ks = af.true_state(1, k * DT_S)
            out.append((st.x_m, st.y_m, st.h_m, st.airspeed_mps, st.heading_deg, st.flight_path_deg,
                        ks.vx_mps, ks.vy_mps, ks.vh_mps, *af.attitude))
        return out

    a = run(None)
    b = run(airframe(heading_deg=200.0, v_mps=45.0))
    assert a == b  # bit-identical, element by element


def test_accel_setpoints_are_ignored_and_counted():
    af = airframe()
    af.step(DT_S)
    before = af.autopilot.surfaces
    for k in range(5):
        af.command(AccelSetpoint(stamp_s=k * DT_S, ax_mps2=5.0, ay_mps2=-5.0, ah_mps2=3.0))
    assert af.autopilot.counters["accel_setpoints_ignored"] == 5
    assert af.autopilot.surfaces == before


def test_hold_is_loiter_here_and_resume_is_guided():
    af = airframe(heading_deg=90.0)
    straight_ahead(af)
    fly(af, 2.0)
    here = af.state
    af.hold()
    ap = af.autopilot
    assert ap.mode == PlaneMode.LOITER and ap.holding
    x, y, r, direction = ap.loiter
    assert (x, y) == pytest.approx((here.x_m, here.y_m), abs=1e-6)
    assert r == ap.params()["WP_LOITER_RAD"] and direction == 1
    hdg, alt, v = ap.hold_target
    assert alt == pytest.approx(here.h_m, abs=1e-6)
    assert hdg == pytest.approx(90.0, abs=1.0)
    assert v == ap.params()["AIRSPEED_CRUISE"]
    af.resume()
    assert ap.mode == PlaneMode.GUIDED and not ap.holding and ap.hold_target is None


# ---------------------------------------------------------------------- wind
def test_steady_crosswind_moves_the_ground_track_not_the_airspeed():
    # GIVEN a 10 m/s wind towards east, the airframe flying north to a point 30 km ahead
    wind = np.array([10.0, 0.0, 0.0])
    af = airframe(heading_deg=0.0)
    straight_ahead(af, wind)
    states = fly(af, 20.0, wind)
    # THEN the airspeed stays, the heading crabs into the wind, the ground velocity is
    # the air velocity plus the wind
    assert max(abs(s.airspeed_mps - 56.0) for s in states) < 0.5
    assert states[-1].heading_deg == pytest.approx(360.0 - math.degrees(math.asin(10.0 / 56.0)), abs=1.5)
    ks = af.true_state(1, af.sim_time_s, wind)
    vg = np.array([ks.vx_mps, ks.vy_mps, ks.vh_mps])
    assert np.max(np.abs(vg - (states[-1].air_velocity_enu + wind))) < 0.2
    assert np.array_equal(af.wind_enu_mps, wind)
    # and the track is held over ground: the drift is corrected, east offset bounded
    assert abs(states[-1].x_m) < 60.0
    # mean air-relative acceleration of a steady leg is small
    assert np.linalg.norm(af.actual_accel_enu()) < 0.2


def test_the_first_wind_is_the_air_start_s_the_airspeed_is_the_requested_one():
    wind = np.array([0.0, -12.0, 0.0])  # a 12 m/s headwind for a northbound start
    af = airframe(heading_deg=0.0)
    ks = af.true_state(1, 0.0, wind)  # the world's truth before the first step
    assert ks.vy_mps == pytest.approx(56.0 - 12.0, abs=1e-6)
    st = af.step(DT_S, wind)
    assert st.airspeed_mps == pytest.approx(56.0, abs=0.05)
    assert st.heading_deg == pytest.approx(0.0, abs=0.1)


def test_a_gust_changes_the_air_velocity_then_the_autopilot_recovers():
    af = airframe()
    straight_ahead(af)
    fly(af, 1.0)
    gust = np.array([0.0, 0.0, 2.0])  # 2 m/s updraft from now on
    fly(af, 1.0, gust)
    acc = af.actual_accel_enu()
    assert np.all(np.isfinite(acc))
    states = fly(af, 30.0, gust)
    assert abs(states[-1].h_m - 600.0) < 1.0  # TECS holds the altitude in the updraft
    assert abs(states[-1].airspeed_mps - 56.0) < 0.5


# ---------------------------------------------------------------------- the aircraft
def test_the_shipped_aircraft_mass_span_and_envelope():
    # mass and span from the XML and from JSBSim's properties
    root = ET.parse(UAV_XML).getroot()
    span = root.find("metrics/wingspan")
    assert span is not None and span.get("unit") == "M"
    mass = root.find("mass_balance/emptywt")
    assert mass is not None and mass.get("unit") == "KG"
    assert 50.0 <= float(mass.text) <= 150.0
    assert float(span.text) <= 7.0
    af = airframe()
    assert af.mass_kg == pytest.approx(float(mass.text), rel=1e-6)
    assert af.wingspan_m == pytest.approx(float(span.text), rel=1e-4)
    # aspect ratio of the Aerosonde kept (b^2 / S = 2.8956^2 / 0.55)
    assert af.wingspan_m ** 2 / af.wing_area_m2 == pytest.approx(2.8956 ** 2 / 0.55, rel=1e-4)
    # trimmed level over the whole envelope 40-72 m/s, cruise 56 m/s inside it
    for v in (AP.airspeed_min_mps, AP.airspeed_nominal_mps, AP.airspeed_max_mps):
        trim = airframe(v_mps=v).trim
        assert trim.residual < 1e-6
        assert 0.0 < trim.surfaces.throttle < 1.0
        assert abs(trim.surfaces.elevator) < 0.5
    # a steady 20 deg climb at 56 m/s is within the thrust
    climb = airframe(gamma_deg=20.0).trim
    assert climb.residual < 1e-6 and climb.surfaces.throttle < 1.0
    assert climb.gamma_rad == pytest.approx(math.radians(20.0))


def test_a_12_deg_per_s_turn_keeps_a_stall_margin():
    # GIVEN level flight at 56 m/s, WHEN turning 90 deg at the heading-rate limit
    af = airframe()
    straight_ahead(af)
    ap = af.autopilot
    assert ap.change_heading(ap.t_s, 90.0)
    alphas, loads, rolls = [], [], []
    for _ in range(round(12.0 / DT_S)):
        af.step(DT_S)
        alphas.append(af.fdm["aero/alpha-rad"])
        loads.append(af.fdm["forces/load-factor"])
        rolls.append(af.attitude[0])
    # THEN the bank is ~50 deg, the load factor ~1/cos(50 deg) = 1.56 and alpha stays far
    # below the stall of the model (C_L max at 24 deg)
    assert math.degrees(max(rolls)) == pytest.approx(50.0, abs=1.5)
    assert max(loads) == pytest.approx(1.0 / math.cos(math.radians(50.0)), abs=0.1)
    assert math.degrees(max(alphas)) < 4.0


def test_c172p_of_the_jsbsim_wheel_loads_trims_and_flies():
    af = JsbsimAirframe(AirframeParams(airspeed_nominal_mps=50.0, airspeed_min_mps=30.0, airspeed_max_mps=60.0),
                        AirframeState(0.0, 0.0, 600.0, 50.0, 0.0), origin=ORIGIN, aircraft="c172p")
    assert af.trim.method == "jsbsim" and 0.0 < af.trim.surfaces.throttle <= 1.0
    states = fly(af, 3.0)
    assert all(math.isfinite(s.h_m) for s in states)
    assert abs(states[-1].h_m - 600.0) < 5.0
    assert af.mass_kg > 500.0


# ---------------------------------------------------------------------- aircraft names
def test_a_bad_aircraft_name_is_named_with_what_exists():
    with pytest.raises(ValueError, match="no_such_plane") as e:
        airframe(aircraft="no_such_plane")
    assert "zenflock_uav" in str(e.value) and "c172p" in str(e.value)
    with pytest.raises(ValueError, match="no_such"):
        resolve_aircraft(Path("/nonexistent/no_such"))


def test_a_users_own_aircraft_folder(tmp_path: Path):
    own = tmp_path / "myuav"
    own.mkdir()
    shutil.copy(UAV_XML, own / "myuav.xml")
    # the folder holding NAME/NAME.xml, the NAME folder itself, and the file
    assert resolve_aircraft(tmp_path) == (tmp_path.resolve(), "myuav")
    assert resolve_aircraft(own) == (tmp_path.resolve(), "myuav")
    assert resolve_aircraft(own / "myuav.xml") == (tmp_path.resolve(), "myuav")
    af = airframe(aircraft=tmp_path)
    assert af.aircraft == "myuav" and af.mass_kg == pytest.approx(90.0)
    (tmp_path / "other").mkdir()
    shutil.copy(UAV_XML, tmp_path / "other" / "other.xml")
    with pytest.raises(ValueError, match="several"):
        resolve_aircraft(tmp_path)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match=r"no NAME/NAME\.xml"):
        resolve_aircraft(empty)
