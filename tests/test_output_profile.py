"""The outer loop to an ArduPlane attitude target (onboard/core/output_profile.py): known
answers in level flight and turns, the pitch rate limit, saturations, the safe output on
non-finite input, and the integral that makes the along-track acceleration exact."""

from __future__ import annotations

import itertools
import math

import pytest
from numpy.testing import assert_allclose

from onboard.core.output_profile import G_MPS2, AttitudeOuterLoop, OuterLoopGains
from onboard.core.types import AccelSetpoint
from zenflock.errors import ConfigError
from zenflock.params import AirframeParams

V0 = 56.0
K = OuterLoopGains()
DT = 0.02  # 50 Hz, the scenario's control rate


def accel(t_s: float, *, lateral: float = 0.0, along: float = 0.0, up: float = 0.0,
          heading_deg: float = 0.0) -> AccelSetpoint:
    """An ENU setpoint from track components: `lateral` to the right of the heading,
    `along` it, `up` vertical (m/s^2)."""
    psi = math.radians(heading_deg)
    ax = along * math.sin(psi) + lateral * math.cos(psi)
    ay = along * math.cos(psi) - lateral * math.sin(psi)
    return AccelSetpoint(stamp_s=t_s, ax_mps2=ax, ay_mps2=ay, ah_mps2=up)


def test_model_defaults_are_the_documented_trim() -> None:
    """GIVEN the default airframe model (zenflock_uav's) WHEN asked for level trim at 56 m/s
    THEN alpha -0.30 deg, thrust 0.277 (drag ~152 N of 550 N), T_g 0.43 s (the module doc's
    numbers), from the formulas."""
    ws = 90.0 * G_MPS2 / 1.94821
    q = 0.5 * 1.102 * V0**2
    cl = ws / q
    assert K.wing_loading_npm2 == pytest.approx(ws, rel=1e-4)
    assert_allclose(K.trim_alpha_rad(V0), (cl - 0.28) / 3.45, rtol=1e-4)
    assert math.degrees(K.trim_alpha_rad(V0)) == pytest.approx(-0.30, abs=0.005)
    assert K.drag_n(V0) == pytest.approx(q * 1.94821 * (0.0437 + 0.0232 * cl**2), rel=1e-4)
    assert K.drag_n(V0) == pytest.approx(152.5, abs=0.5)
    assert K.trim_thrust(V0) == pytest.approx(0.277, abs=0.001)
    assert K.path_time_constant_s(V0) == pytest.approx(0.434, abs=0.001)


@pytest.mark.parametrize("heading_deg", [0.0, 37.0, 180.0, 271.5])
def test_level_flight_is_wings_level_at_trim(heading_deg: float) -> None:
    """GIVEN level flight at 56 m/s on any heading and a zero setpoint
    WHEN the outer loop steps THEN roll 0, pitch = trim alpha, thrust = trim, yaw = heading."""
    loop = AttitudeOuterLoop()
    for k in range(3):
        tgt = loop.step(accel(k * DT, heading_deg=heading_deg), airspeed_mps=V0, heading_deg=heading_deg, vh_mps=0.0)
        assert tgt.roll_deg == pytest.approx(0.0, abs=1e-12)
        assert tgt.pitch_deg == pytest.approx(math.degrees(K.trim_alpha_rad(V0)), abs=1e-12)
        assert tgt.thrust == pytest.approx(K.trim_thrust(V0), abs=1e-9)
        assert tgt.yaw_deg == pytest.approx(heading_deg)
    assert loop.last is not None and not loop.last.saturated and loop.counters["invalid_input"] == 0


@pytest.mark.parametrize("heading_deg", [0.0, 90.0, 225.0])
def test_one_g_lateral_is_a_45_degree_coordinated_bank(heading_deg: float) -> None:
    """GIVEN level flight at 56 m/s, a roll limit of 60 deg and a_lat = g to the right
    WHEN the loop steps THEN bank = atan(a_lat / g) = 45 deg (below the 50.1 deg the
    12 deg/s turn-rate limit allows), load factor sqrt 2, alpha at n = sqrt 2; to the left -45."""
    loop = AttitudeOuterLoop(OuterLoopGains(roll_limit_deg=60.0))
    right = loop.step(accel(0.0, lateral=G_MPS2, heading_deg=heading_deg), airspeed_mps=V0,
                      heading_deg=heading_deg, vh_mps=0.0)
    assert right.roll_deg == pytest.approx(45.0, abs=1e-9)
    assert loop.last is not None and loop.last.load_factor == pytest.approx(math.sqrt(2.0))
    alpha = K.trim_alpha_rad(V0, math.sqrt(2.0))
    assert right.pitch_deg == pytest.approx(math.degrees(alpha * math.cos(math.radians(45.0))), abs=1e-9)
    # thrust: the drag at n = sqrt 2
    assert right.thrust == pytest.approx(K.trim_thrust(V0, 0.0, math.sqrt(2.0)), abs=1e-9)
    left = AttitudeOuterLoop(OuterLoopGains(roll_limit_deg=60.0)).step(
        accel(0.0, lateral=-G_MPS2, heading_deg=heading_deg), airspeed_mps=V0, heading_deg=heading_deg, vh_mps=0.0)
    assert left.roll_deg == pytest.approx(-45.0, abs=1e-9)
    assert left.pitch_deg == pytest.approx(right.pitch_deg) and left.thrust == pytest.approx(right.thrust)


def test_bank_limits_roll_limit_and_turn_rate() -> None:
    """GIVEN a_lat = 2 g WHEN the loop steps THEN the bank stops at the roll limit (50 deg
    by default, the leader's 40 deg) or, with a 60 deg roll limit, at atan(V psi'_max / g)
    where the turn rate g tan(phi) / V is exactly 12 deg/s; at 40 m/s that bound is 40.5 deg."""
    tgt = AttitudeOuterLoop().step(accel(0.0, lateral=2 * G_MPS2), airspeed_mps=V0, heading_deg=0.0, vh_mps=0.0)
    assert tgt.roll_deg == pytest.approx(50.0)
    tgt = AttitudeOuterLoop().step(accel(0.0, lateral=2 * G_MPS2), airspeed_mps=V0, heading_deg=0.0, vh_mps=0.0,
                                   leader=True)
    assert tgt.roll_deg == pytest.approx(40.0)
    for v in (V0, 40.0):
        loop = AttitudeOuterLoop(OuterLoopGains(roll_limit_deg=60.0))
        tgt = loop.step(accel(0.0, lateral=-2 * G_MPS2), airspeed_mps=v, heading_deg=0.0, vh_mps=0.0)
        phi = math.radians(-tgt.roll_deg)
        assert math.degrees(G_MPS2 * math.tan(phi) / v) == pytest.approx(12.0, rel=1e-9)
        assert loop.last is not None and "roll" in loop.last.saturated and loop.counters["sat_roll"] == 1
    assert tgt.roll_deg == pytest.approx(-40.5, abs=0.05)


def test_climb_command_pitches_up_within_the_rate_limit() -> None:
    """GIVEN level trim, then ah = 9 m/s^2 WHEN the loop steps at 50 Hz THEN pitch rises by
    at most 10 deg/s * dt per step and settles at gamma_c + alpha with
    gamma_c = T_g (ah / V) (the flight-path rate within its 10 deg/s limit). (Open loop: the
    vertical speed does not follow, so the vertical integral is off.)"""
    loop = AttitudeOuterLoop(OuterLoopGains(vertical_integral_gain_per_s=0.0))
    p0 = loop.step(accel(0.0), airspeed_mps=V0, heading_deg=0.0, vh_mps=0.0).pitch_deg
    pitches = [p0]
    for k in range(1, 80):
        pitches.append(loop.step(accel(k * DT, up=9.0), airspeed_mps=V0, heading_deg=0.0, vh_mps=0.0).pitch_deg)
    steps = [b - a for a, b in itertools.pairwise(pitches)]
    assert steps[0] == pytest.approx(10.0 * DT, rel=1e-9)  # rate-limited from the first climbing step
    assert max(steps) <= 10.0 * DT * (1 + 1e-9) and min(steps) >= -1e-12
    gamma_c = (K.path_time_constant_s(V0) + K.pitch_lead_s) * 9.0 / V0
    assert pitches[-1] == pytest.approx(math.degrees(gamma_c + K.trim_alpha_rad(V0)), abs=1e-9)
    assert loop.counters["sat_pitch_rate"] > 5


def test_flight_path_rate_and_angle_limits() -> None:
    """GIVEN ah far beyond what 10 deg/s of flight-path rate gives WHEN the loop steps THEN
    gamma'_c = 10 deg/s (saturated); GIVEN a climb at the 20 deg flight-path limit THEN
    gamma_c stays at 20 deg and the pitch at gamma_c + alpha cos(phi), or at the pitch
    limit (PTCH_LIM_MAX_DEG) where that is lower."""
    loop = AttitudeOuterLoop()
    loop.step(accel(0.0, up=30.0), airspeed_mps=V0, heading_deg=0.0, vh_mps=0.0)
    assert loop.last is not None and "flight_path_rate" in loop.last.saturated
    gamma_c = (K.path_time_constant_s(V0) + K.pitch_lead_s) * math.radians(10.0)
    assert loop.last.gamma_cmd_rad == pytest.approx(gamma_c)
    vh = V0 * math.sin(math.radians(20.0))
    for pitch_max, expected in ((20.0, 20.0 + math.degrees(K.trim_alpha_rad(V0, math.cos(math.radians(20.0))))),
                                (15.0, 15.0)):
        loop = AttitudeOuterLoop(OuterLoopGains(pitch_max_deg=pitch_max))
        for k in range(300):
            tgt = loop.step(accel(k * DT, up=2.0), airspeed_mps=V0, heading_deg=0.0, vh_mps=vh)
        assert loop.last is not None and math.degrees(loop.last.gamma_cmd_rad) == pytest.approx(20.0)
        assert "flight_path" in loop.last.saturated
        assert ("pitch" in loop.last.saturated) == (pitch_max == 15.0)
        assert tgt.pitch_deg == pytest.approx(expected)


def test_thrust_model_and_its_saturations() -> None:
    """GIVEN along-track commands at 56 m/s WHEN the loop steps THEN thrust = (m Vdot + D +
    m g sin gamma) / T_max; 3 m/s^2 in a 10 deg climb saturates at 1, -3 m/s^2 at 0; the
    along-track command is clamped to 3 m/s^2."""
    loop = AttitudeOuterLoop()
    tgt = loop.step(accel(0.0, along=1.0), airspeed_mps=V0, heading_deg=0.0, vh_mps=0.0)
    assert tgt.thrust == pytest.approx(K.trim_thrust(V0) + 90.0 * 1.0 / 550.0, abs=1e-9)
    vh = V0 * math.sin(math.radians(10.0))
    loop = AttitudeOuterLoop()
    assert loop.step(accel(0.0, along=5.0), airspeed_mps=V0, heading_deg=0.0, vh_mps=vh).thrust == 1.0
    assert loop.last is not None and {"along", "thrust"} <= loop.last.saturated
    assert loop.last.vdot_cmd_mps2 == pytest.approx(3.0)
    loop = AttitudeOuterLoop()
    assert loop.step(accel(0.0, along=-3.0), airspeed_mps=V0, heading_deg=0.0, vh_mps=0.0).thrust == 0.0


def test_airspeed_envelope_pushes_back_inside() -> None:
    """GIVEN an airspeed below V_min (or above V_max) and a command that would leave the
    envelope further WHEN the loop steps THEN the along-track command is k_env (V_min - V)
    (k_env (V_max - V)) instead."""
    loop = AttitudeOuterLoop()
    loop.step(accel(0.0, along=-1.0), airspeed_mps=38.0, heading_deg=0.0, vh_mps=0.0)
    assert loop.last is not None and loop.last.vdot_cmd_mps2 == pytest.approx(0.5 * 2.0)
    loop.step(accel(DT, along=1.0), airspeed_mps=74.0, heading_deg=0.0, vh_mps=0.0)
    assert loop.last.vdot_cmd_mps2 == pytest.approx(0.5 * -2.0) and "envelope" in loop.last.saturated


@pytest.mark.parametrize("bad", [
    {"sp": AccelSetpoint(stamp_s=0.1, ax_mps2=math.nan, ay_mps2=0.0, ah_mps2=0.0)},
    {"sp": AccelSetpoint(stamp_s=0.1, ax_mps2=0.0, ay_mps2=0.0, ah_mps2=math.inf)},
    {"airspeed_mps": math.nan}, {"airspeed_mps": 0.0}, {"heading_deg": math.inf}, {"vh_mps": -math.inf},
])
def test_non_finite_input_gives_the_safe_output_counted(bad: dict) -> None:
    """GIVEN one non-finite or unusable input WHEN the loop steps THEN wings level, the
    pitch and thrust of level trim at the nominal airspeed, a finite target, counted in
    invalid_input; the next valid input flies again."""
    loop = AttitudeOuterLoop()
    loop.step(accel(0.0), airspeed_mps=V0, heading_deg=10.0, vh_mps=0.0)
    args = {"sp": accel(0.1, lateral=3.0, heading_deg=10.0), "airspeed_mps": V0, "heading_deg": 10.0, "vh_mps": 0.0, **bad}
    sp = args.pop("sp")
    tgt = loop.step(sp, **args)
    assert tgt.roll_deg == 0.0 and tgt.thrust == pytest.approx(K.trim_thrust(V0))
    assert tgt.pitch_deg == pytest.approx(math.degrees(K.trim_alpha_rad(V0)))
    assert all(math.isfinite(v) for v in (tgt.stamp_s, tgt.roll_deg, tgt.pitch_deg, tgt.yaw_deg, tgt.thrust))
    assert tgt.yaw_deg == pytest.approx(10.0)
    assert loop.counters["invalid_input"] == 1 and loop.last is not None and loop.last.safe
    again = loop.step(accel(0.2, lateral=3.0, heading_deg=10.0), airspeed_mps=V0, heading_deg=10.0, vh_mps=0.0)
    assert again.roll_deg == pytest.approx(math.degrees(math.atan(3.0 / G_MPS2)))


def _fly_speed_loop(k_i: float, *, drag_error: float, seconds: float = 120.0) -> float:
    """A 1-D airspeed plant whose true drag is (1 + drag_error) times the model's, under
    the law's speed loop Vdot_c = 0.5 (V_cmd - V) with V_cmd = 56 m/s, from 50 m/s; the
    final airspeed (m/s)."""
    gains = OuterLoopGains(accel_integral_gain_per_s=k_i)
    loop = AttitudeOuterLoop(gains)
    v = 50.0
    for k in range(round(seconds / DT)):
        tgt = loop.step(accel(k * DT, along=0.5 * (V0 - v)), airspeed_mps=v, heading_deg=0.0, vh_mps=0.0)
        vdot = (tgt.thrust * gains.thrust_max_n - (1.0 + drag_error) * gains.drag_n(v)) / gains.mass_kg
        v += vdot * DT
    return v


def test_the_acceleration_integral_makes_the_steady_state_exact() -> None:
    """GIVEN a drag model 20 % low WHEN the law's speed loop flies through the outer loop
    THEN without the integral the airspeed settles short of the command (by the model's
    error over the speed gain), with it on the command (within 1 cm/s)."""
    without = _fly_speed_loop(0.0, drag_error=0.2)
    with_i = _fly_speed_loop(0.5, drag_error=0.2)
    assert V0 - without > 0.3
    assert with_i == pytest.approx(V0, abs=0.01)
    assert _fly_speed_loop(0.5, drag_error=0.0) == pytest.approx(V0, abs=0.01)


def _fly_consensus_follower(k_v: float, *, lift_error: float, seconds: float = 120.0) -> float:
    """A longitudinal plant (pitch following its command with a 0.3 s lag, alpha = theta -
    gamma, lift (1 + lift_error) times the model's) under the consensus law of Eq. 18 for
    one follower and a leader held at 10 m (gamma0 1.5, gamma1 3, d = 0), from 0 m; the
    final altitude (m)."""
    gains = OuterLoopGains(vertical_integral_gain_per_s=k_v)
    loop = AttitudeOuterLoop(gains)
    area = gains.mass_kg * G_MPS2 / gains.wing_loading_npm2
    v, gamma, h, theta = V0, 0.0, 0.0, gains.trim_alpha_rad(V0)
    for k in range(round(seconds / DT)):
        vh = v * math.sin(gamma)
        ah = -(1.5 * (h - 10.0) + 3.0 * vh)
        tgt = loop.step(accel(k * DT, along=0.5 * (V0 - v), up=ah), airspeed_mps=v, heading_deg=0.0, vh_mps=vh)
        theta += (math.radians(tgt.pitch_deg) - theta) * DT / 0.3
        q = gains.dynamic_pressure_pa(v)
        cl = (1.0 + lift_error) * (gains.cl0 + gains.cl_alpha_per_rad * (theta - gamma))
        drag = q * area * (gains.cd0 + gains.induced_drag_k * cl * cl)
        v += (tgt.thrust * gains.thrust_max_n - drag - gains.mass_kg * G_MPS2 * math.sin(gamma)) / gains.mass_kg * DT
        gamma += (q * area * cl - gains.mass_kg * G_MPS2 * math.cos(gamma)) / (gains.mass_kg * v) * DT
        h += v * math.sin(gamma) * DT
    return h


def test_the_vertical_integral_keeps_the_consensus_without_offset() -> None:
    """GIVEN a lift model 10 % optimistic (the airframe lifts 10 % less) WHEN a follower's
    consensus law (Eq. 18) flies through the outer loop and a lagging pitch loop THEN
    without the vertical integral it settles below the leader by b / gamma0 (b, the
    vertical acceleration the missing lift costs: ~0.6 m), with it on the leader's altitude
    (within 1 cm); with an exact model both settle there."""
    without = _fly_consensus_follower(0.0, lift_error=-0.1)
    assert 10.0 - without > 0.3
    assert _fly_consensus_follower(0.5, lift_error=-0.1) == pytest.approx(10.0, abs=0.01)
    assert _fly_consensus_follower(0.5, lift_error=0.0) == pytest.approx(10.0, abs=0.01)
    assert _fly_consensus_follower(0.0, lift_error=0.0) == pytest.approx(10.0, abs=0.01)


def test_a_stamp_going_back_or_a_gap_restarts_the_memory() -> None:
    """GIVEN a step at t = 1 s WHEN the next comes at 0.5 s or at 3 s THEN the rate limit
    and the integral restart (counted in dt_resets): the pitch jumps to its command."""
    loop = AttitudeOuterLoop(OuterLoopGains(vertical_integral_gain_per_s=0.0))
    loop.step(accel(1.0), airspeed_mps=V0, heading_deg=0.0, vh_mps=0.0)
    for t in (0.5, 3.0):
        tgt = loop.step(accel(t, up=9.0), airspeed_mps=V0, heading_deg=0.0, vh_mps=0.0)
        gamma_c = (K.path_time_constant_s(V0) + K.pitch_lead_s) * 9.0 / V0
        assert tgt.pitch_deg == pytest.approx(math.degrees(gamma_c + K.trim_alpha_rad(V0)))
        loop.step(accel(t + 0.1), airspeed_mps=V0, heading_deg=0.0, vh_mps=0.0)
    assert loop.counters["dt_resets"] == 2


def test_gains_validated_and_taken_from_the_airframe() -> None:
    """GIVEN out-of-range or non-finite gains THEN ConfigError naming the field; GIVEN an
    airframe THEN its rate, flight-path, envelope, acceleration limits and mass are used."""
    with pytest.raises(ConfigError, match="roll_limit_deg"):
        OuterLoopGains(roll_limit_deg=95.0)
    with pytest.raises(ConfigError, match="thrust_max_n"):
        OuterLoopGains(thrust_max_n=math.nan)
    with pytest.raises(ConfigError, match="airspeed_min_mps"):
        OuterLoopGains(airspeed_min_mps=60.0, airspeed_max_mps=50.0)
    af = AirframeParams(yaw_rate_limit_dps=8.0, pitch_rate_limit_dps=5.0, flight_path_limit_deg=15.0,
                        airspeed_min_mps=35.0, airspeed_max_mps=60.0, accel_along_limit_mps2=2.0, mass_kg=80.0)
    g = OuterLoopGains.for_airframe(af, roll_limit_deg=30.0)
    assert (g.yaw_rate_limit_dps, g.pitch_rate_limit_dps, g.flight_path_limit_deg, g.airspeed_min_mps,
            g.airspeed_max_mps, g.accel_along_limit_mps2, g.mass_kg, g.roll_limit_deg) == (
        8.0, 5.0, 15.0, 35.0, 60.0, 2.0, 80.0, 30.0)
