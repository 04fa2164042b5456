"""The ArduPlane-like autopilot (sim_bridge.arduplane) flying the JSBSim plant: forced
attitude and throttle with their guided timeouts, the GUIDED slew commands within the
paper's rate limits, modes and refusals, parameters. Real JSBSim (zenflock_uav), no mocks.

Frame: ENU metres (x east, y north, h up), headings degrees clockwise from north; one
tick = 0.02 s (the autopilot's 50 Hz loop).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge.arduplane import (
    ArduPlaneAutopilot,
    ArduPlaneParams,
    PlaneMode,
    PlaneState,
    l1_loiter,
)
from sim_bridge.jsbsim_plant import JsbsimAirframe
from sim_bridge.plant import AirframeState
from zenflock.frames import GeodeticOrigin
from zenflock.params import AirframeParams

DT_S = 0.02
AP = AirframeParams()
ORIGIN = GeodeticOrigin()
HDG_RATE_TOL_DPS = 0.5
GAMMA_RATE_TOL_DPS = 0.5


def ready_airframe(heading_deg: float = 0.0, ahead_m: float | None = 30000.0) -> JsbsimAirframe:
    """An air start at 56 m/s, 600 m, after one tick (GUIDED), flying to a point ahead
    (None: left at GUIDED's loiter around the start point)."""
    af = JsbsimAirframe(AP, AirframeState(0.0, 0.0, 600.0, 56.0, heading_deg), origin=ORIGIN)
    af.step(DT_S)
    if ahead_m is not None:
        psi = math.radians(heading_deg)
        assert af.autopilot.guided_point(af.autopilot.t_s, ahead_m * math.sin(psi), ahead_m * math.cos(psi))
    return af


def rate_dps(series_deg: list[float]) -> np.ndarray:
    """Rate (deg/s) of an angle sampled every tick, unwrapped."""
    return np.degrees(np.diff(np.unwrap(np.radians(series_deg)))) / DT_S


def level_state(**kw) -> PlaneState:
    base = dict(x_m=0.0, y_m=0.0, h_m=600.0, vx_mps=0.0, vy_mps=56.0, vh_mps=0.0, airspeed_mps=56.0,
                roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0)
    base.update(kw)
    return PlaneState(**base)


# ---------------------------------------------------------------------- forced attitude
def test_forced_roll_is_flown_then_lapses_into_the_loiter_at_the_guided_point():
    # GIVEN GUIDED just entered at the start point (its guided point)
    af = ready_airframe(ahead_m=None)
    ap = af.autopilot
    gx, gy, radius, direction = ap.loiter
    assert (gx, gy) == pytest.approx((0.0, 0.0), abs=1.0) and radius == ap.params()["WP_LOITER_RAD"]
    assert direction == 1  # WP_LOITER_RAD > 0: clockwise
    t0 = ap.t_s
    # WHEN a roll of 30 deg is forced once
    assert ap.attitude_target(t0, math.radians(30.0), None, None)
    rolls = []
    while ap.t_s < t0 + 2.98:
        af.step(DT_S)
        rolls.append(math.degrees(af.attitude[0]))
    # THEN it is flown within ~3 s, and still forced just before the timeout
    assert rolls[-1] == pytest.approx(30.0, abs=1.0)
    assert max(rolls) < 31.0
    assert ap.forced()["roll"]
    # AND it lapses GUIDED_TIMEOUT (3 s) after it was set
    af.step(DT_S)
    assert ap.t_s == pytest.approx(t0 + 3.0, abs=1e-9)
    assert not ap.forced()["roll"]
    # AND the airframe then circles its guided point at WP_LOITER_RAD, clockwise
    for _ in range(round(110.0 / DT_S)):
        af.step(DT_S)
    dist, hdg = [], []
    for _ in range(round(50.0 / DT_S)):  # more than one circle (2 pi 400 / 56 = 45 s)
        st = af.step(DT_S)
        dist.append(math.hypot(st.x_m - gx, st.y_m - gy))
        hdg.append(st.heading_deg)
    assert min(dist) > radius - 15.0 and max(dist) < radius + 15.0
    assert np.all(rate_dps(hdg) > 0.0)  # turning right all the way: clockwise
    assert abs(af.state.h_m - 600.0) < 1.0 and abs(af.state.airspeed_mps - 56.0) < 1.0
    assert ap.counters["attitude_targets"] == 1


def test_forced_pitch_and_throttle_lapse_independently():
    af = ready_airframe()
    ap = af.autopilot
    to = ap.params()["GUIDED_TIMEOUT"]
    t_pitch = ap.t_s
    assert ap.attitude_target(t_pitch, None, math.radians(4.0), None)
    for _ in range(50):
        af.step(DT_S)
    t_thr = ap.t_s  # 1 s later
    assert ap.attitude_target(t_thr, None, None, 80.0)
    assert ap.forced() == {"roll": False, "pitch": True, "throttle": True}
    pitches = []
    while ap.t_s < t_pitch + to - 1e-9:
        af.step(DT_S)
        pitches.append(math.degrees(af.attitude[1]))
        assert ap.surfaces.throttle == pytest.approx(0.8)  # the forced throttle, as sent
    # the forced pitch was flown (slewed at <= 10 deg/s) and lapses first
    assert pitches[-1] == pytest.approx(4.0, abs=0.75)
    assert np.max(np.abs(np.diff(pitches))) / DT_S < 10.0 + GAMMA_RATE_TOL_DPS
    af.step(DT_S)
    assert ap.forced() == {"roll": False, "pitch": False, "throttle": True}
    while ap.t_s < t_thr + to - 1e-9:
        af.step(DT_S)
        assert ap.surfaces.throttle == pytest.approx(0.8)
    af.step(DT_S)
    assert ap.forced() == {"roll": False, "pitch": False, "throttle": False}
    assert ap.surfaces.throttle != pytest.approx(0.8)  # TECS's again
    # TECS brings altitude and airspeed back
    for _ in range(round(40.0 / DT_S)):
        af.step(DT_S)
    assert abs(af.state.h_m - 600.0) < 1.5 and abs(af.state.airspeed_mps - 56.0) < 1.0


def test_forced_roll_is_limited_to_the_roll_limit_and_the_heading_rate_limit():
    af = ready_airframe()
    ap = af.autopilot
    hdg, rolls = [], []
    for k in range(round(8.0 / DT_S)):
        if k % 25 == 0:  # refreshed at 2 Hz, well within the timeout
            assert ap.attitude_target(ap.t_s, math.radians(80.0), None, None)
        st = af.step(DT_S)
        hdg.append(st.heading_deg)
        rolls.append(af.attitude[0])
    # bank such that g tan(roll) / V <= 12 deg/s: ~50 deg at 56 m/s (ROLL_LIMIT_DEG 50)
    assert math.degrees(ap.nav_demands[0]) <= 50.0 + 1e-9
    assert math.degrees(max(rolls)) < 51.0
    assert np.max(rate_dps(hdg)) <= 12.0 + HDG_RATE_TOL_DPS


# ---------------------------------------------------------------------- GUIDED slew commands
def test_change_altitude_plus_20_m_within_the_flight_path_rate_limit():
    af = ready_airframe()
    ap = af.autopilot
    for _ in range(50):
        af.step(DT_S)
    assert ap.change_altitude(ap.t_s, 620.0)
    states = [af.step(DT_S) for _ in range(round(30.0 / DT_S))]
    h = np.array([s.h_m for s in states])
    gamma = [s.flight_path_deg for s in states]
    # reached (and held) ...
    assert np.all(np.abs(h[-250:] - 620.0) < 0.5)
    assert h.max() < 620.0 + 3.0
    # ... with the flight path within 20 deg and changing at <= 10 deg/s
    assert max(abs(g) for g in gamma) < 20.0
    assert np.max(np.abs(np.diff(gamma))) / DT_S <= 10.0 + GAMMA_RATE_TOL_DPS
    assert ap.counters["change_altitude"] == 1


def test_change_altitude_with_a_rate_ramps_the_demand():
    af = ready_airframe()
    ap = af.autopilot
    assert ap.change_altitude(ap.t_s, 610.0, rate_mps=2.0)
    for _ in range(100):  # 2 s
        af.step(DT_S)
    assert ap.target_altitude_m == pytest.approx(604.0, abs=0.05)
    for _ in range(round(25.0 / DT_S)):
        af.step(DT_S)
    assert af.state.h_m == pytest.approx(610.0, abs=0.5)


def test_change_heading_90_deg_within_the_heading_rate_limit():
    af = ready_airframe(heading_deg=0.0)
    ap = af.autopilot
    assert ap.change_heading(ap.t_s, 90.0)
    states = [af.step(DT_S) for _ in range(round(25.0 / DT_S))]
    hdg = [s.heading_deg for s in states]
    assert np.max(np.abs(rate_dps(hdg))) <= 12.0 + HDG_RATE_TOL_DPS
    # GUIDED_P (ArduPlane's 5000 cdeg/rad) closes the last degrees with a ~6 s time constant
    assert hdg[-1] == pytest.approx(90.0, abs=2.5)
    assert max(abs(s.h_m - 600.0) for s in states) < 1.5
    for _ in range(round(25.0 / DT_S)):
        af.step(DT_S)
    assert af.state.heading_deg == pytest.approx(90.0, abs=0.5)
    # HEADING_TYPE_DEFAULT releases the hold: back to the guided point's loiter
    assert ap.change_heading(ap.t_s, 0.0, heading_type="default")
    assert not ap.change_heading(ap.t_s, 360.0) and not ap.change_heading(ap.t_s, 10.0, heading_type="x")


def test_change_speed_within_the_envelope_only():
    af = ready_airframe()
    ap = af.autopilot
    assert not ap.change_speed(ap.t_s, 39.0) and not ap.change_speed(ap.t_s, 73.0)
    assert ap.counters["change_speed_refused"] == 2
    assert ap.change_speed(ap.t_s, 64.0)
    states = [af.step(DT_S) for _ in range(round(40.0 / DT_S))]
    assert states[-1].airspeed_mps == pytest.approx(64.0, abs=0.5)
    # TECS trades height for speed on the way (SPDWEIGHT 1), then holds both
    assert max(abs(s.h_m - 600.0) for s in states) < 5.0
    assert abs(states[-1].h_m - 600.0) < 0.5
    accel = np.diff([s.airspeed_mps for s in states]) / DT_S
    assert np.max(np.abs(accel)) < AP.accel_along_limit_mps2


def test_guided_point_is_flown_to_and_loitered_around():
    af = ready_airframe(heading_deg=0.0, ahead_m=None)
    ap = af.autopilot
    assert ap.guided_point(ap.t_s, 2000.0, 2000.0, 630.0)
    for _ in range(round(150.0 / DT_S)):
        af.step(DT_S)
    dist = []
    for _ in range(round(46.0 / DT_S)):
        st = af.step(DT_S)
        dist.append(math.hypot(st.x_m - 2000.0, st.y_m - 2000.0))
    assert ap.params()["WP_LOITER_RAD"] - 15.0 < min(dist) and max(dist) < ap.params()["WP_LOITER_RAD"] + 15.0
    assert af.state.h_m == pytest.approx(630.0, abs=1.0)


# ---------------------------------------------------------------------- modes, refusals
def test_commands_are_refused_outside_guided_and_accepted_after_resume():
    af = ready_airframe()
    ap = af.autopilot
    af.hold()
    assert ap.mode == PlaneMode.LOITER
    t = ap.t_s
    assert not ap.attitude_target(t, 0.3, None, None)
    assert not ap.change_speed(t, 50.0)
    assert not ap.change_altitude(t, 650.0)
    assert not ap.change_heading(t, 90.0)
    assert not ap.guided_point(t, 100.0, 100.0)
    c = ap.counters
    assert c["attitude_targets_refused_not_guided"] == 1
    assert (c["change_speed_refused"], c["change_altitude_refused"], c["change_heading_refused"],
            c["guided_point_refused"]) == (1, 1, 1, 1)
    af.resume()
    assert ap.mode == PlaneMode.GUIDED
    assert ap.attitude_target(t, 0.3, None, None) and ap.change_altitude(t, 650.0)


def test_set_mode_accepts_guided_loiter_rtl_only():
    af = ready_airframe()
    ap = af.autopilot
    for m in (PlaneMode.MANUAL, PlaneMode.FBWA, PlaneMode.AUTO, PlaneMode.CIRCLE, PlaneMode.STABILIZE,
              PlaneMode.INITIALISING, 99):
        ok, why = ap.set_mode(m, ap.t_s)
        assert not ok and why
    assert ap.mode == PlaneMode.GUIDED
    assert ap.set_mode(PlaneMode.GUIDED, ap.t_s) == (True, "already in GUIDED")
    for _ in range(round(10.0 / DT_S)):
        af.step(DT_S)
    ok, _ = ap.set_mode(PlaneMode.RTL, ap.t_s)
    assert ok and ap.mode == PlaneMode.RTL and ap.holding
    x, y, r, _ = ap.loiter
    assert (x, y) == pytest.approx((0.0, 0.0), abs=2.0)  # home: the first valid position
    assert r == ap.params()["WP_LOITER_RAD"]  # RTL_RADIUS 0
    assert ap.target_altitude_m == pytest.approx(600.0 + ap.params()["RTL_ALTITUDE"], abs=0.1)
    ok, _ = ap.set_mode(PlaneMode.LOITER, ap.t_s)
    assert ok and ap.mode == PlaneMode.LOITER


def test_initialising_until_the_first_valid_state():
    ap = ArduPlaneAutopilot(AP)
    assert ap.mode == PlaneMode.INITIALISING and not ap.ready and ap.armed
    assert not ap.attitude_target(0.0, 0.1, None, None)
    assert ap.set_mode(PlaneMode.LOITER, 0.0)[0] is False
    ap.update(DT_S, level_state(h_m=float("nan")))
    assert ap.mode == PlaneMode.INITIALISING and ap.counters["invalid_states"] == 1
    ap.update(DT_S, level_state())
    assert ap.ready and ap.mode == PlaneMode.GUIDED
    with pytest.raises(ValueError):
        ap.update(0.0, level_state())


def test_params_are_ardupilots_names_and_read_only():
    af = ready_airframe()
    p = af.autopilot.params()
    for name in ("ROLL_LIMIT_DEG", "PTCH_LIM_MAX_DEG", "PTCH_LIM_MIN_DEG", "AIRSPEED_CRUISE", "AIRSPEED_MIN",
                 "AIRSPEED_MAX", "TRIM_THROTTLE", "THR_MAX", "WP_LOITER_RAD", "NAVL1_PERIOD", "TECS_CLMB_MAX",
                 "TECS_SINK_MAX", "TECS_TIME_CONST", "GUIDED_TIMEOUT", "RTL_ALTITUDE"):
        assert name in p
    # MAVLink PARAM_VALUE ids: at most 16 characters
    assert all(len(n) <= 16 and n.replace("_", "").isalnum() and n.isupper() for n in p)
    assert p["GUIDED_TIMEOUT"] == 3.0
    assert (p["AIRSPEED_MIN"], p["AIRSPEED_CRUISE"], p["AIRSPEED_MAX"]) == (40.0, 56.0, 72.0)
    assert p["PTCH_LIM_MAX_DEG"] == 20.0 and p["PTCH_LIM_MIN_DEG"] == -20.0
    assert p["TRIM_THROTTLE"] == pytest.approx(100.0 * af.trim.surfaces.throttle)
    p["GUIDED_TIMEOUT"] = 99.0
    assert af.autopilot.params()["GUIDED_TIMEOUT"] == 3.0
    with pytest.raises(ValueError, match="NO_SUCH"):
        ArduPlaneParams.for_airframe(AP, NO_SUCH=1.0)


def test_guided_timeout_parameter_is_used():
    ap = ArduPlaneAutopilot(AP, params=ArduPlaneParams.for_airframe(AP, GUIDED_TIMEOUT=1.0))
    ap.update(DT_S, level_state())
    t0 = ap.t_s
    assert ap.attitude_target(t0, 0.2, 0.05, 50.0)
    while ap.t_s < t0 + 1.0 - 1e-9:
        assert all(ap.forced().values())
        ap.update(DT_S, level_state())
    assert not any(ap.forced().values())


def test_l1_loiter_signs_and_circle():
    kw = dict(period_s=20.0, damping=0.75)
    # flying north with the centre 400 m east: clockwise circle, turn right by V^2 / R
    a = l1_loiter((0.0, 0.0), (56.0, 0.0), 0.0, (0.0, 400.0), 400.0, 1, **kw)
    assert a == pytest.approx(56.0 ** 2 / 400.0, rel=1e-9)
    # counter-clockwise on the same circle position would fly south
    a = l1_loiter((0.0, 0.0), (-56.0, 0.0), math.pi, (0.0, 400.0), 400.0, -1, **kw)
    assert a == pytest.approx(-56.0 ** 2 / 400.0, rel=1e-9)
    # far outside, heading straight at the centre: no turn
    assert l1_loiter((-5000.0, 0.0), (56.0, 0.0), 0.0, (0.0, 0.0), 400.0, 1, **kw) == pytest.approx(0.0, abs=1e-9)
    # at the centre, flying out radially: straight out (no turn on a rounding error)
    assert l1_loiter((1e-3, 0.0), (56.0, 1e-12), 0.0, (0.0, 0.0), 400.0, 1, **kw) >= 0.0
