"""The codec's ArduPlane profile, through real bytes: SET_ATTITUDE_TARGET with the body-rate
bits set (what ArduPlane reads as "all angles" plus throttle), the ArduPilot HEARTBEAT,
MAV_CMD_SET_MESSAGE_INTERVAL, and the decoders of what an ArduPlane streams
(GLOBAL_POSITION_INT, GPS_RAW_INT) into the estimator's measurements."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from onboard.core.measurements import GpsFix
from onboard.core.output_profile import AttitudeTarget
from onboard.core.types import KinematicState
from zenflock.frames import GeodeticOrigin
from zenflock.mav import ardupilot, codec
from zenflock.mav.codec import ArduPlaneMode, MavlinkError, VehicleMode
from zenflock.mav.ports import COMP_AUTOPILOT, COMP_ONBOARD

ORIGIN = GeodeticOrigin(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)
F32 = 2.0**-23


def wire(msg, *, sysid: int = 3, compid: int = COMP_AUTOPILOT):
    """Pack msg as (sysid, compid) and decode the bytes with a fresh parser."""
    out = codec.decode(codec.pack(msg, codec.new_mavlink(sysid, compid)))
    assert len(out) == 1 and out[0].get_type() == msg.get_type()
    return out[0]


# ------------------------------------------------------------------ SET_ATTITUDE_TARGET


def test_quaternion_known_answers() -> None:
    """GIVEN single-axis rotations WHEN turned into quaternions (3-2-1, NED) THEN the
    textbook half-angle forms; AND back to Euler angles exactly."""
    c, s = math.cos(math.radians(15.0)), math.sin(math.radians(15.0))
    np.testing.assert_allclose(codec.quaternion_from_euler(math.radians(30.0), 0.0, 0.0), (c, s, 0.0, 0.0), atol=1e-15)
    np.testing.assert_allclose(codec.quaternion_from_euler(0.0, math.radians(30.0), 0.0), (c, 0.0, s, 0.0), atol=1e-15)
    h = math.sqrt(0.5)
    np.testing.assert_allclose(codec.quaternion_from_euler(0.0, 0.0, math.pi / 2), (h, 0.0, 0.0, h), atol=1e-15)
    rng = np.random.default_rng(3)
    for _ in range(200):
        r, p, y = rng.uniform(-3.1, 3.1), rng.uniform(-1.5, 1.5), rng.uniform(-3.1, 3.1)
        q = codec.quaternion_from_euler(r, p, y)
        assert math.fsum(v * v for v in q) == pytest.approx(1.0, abs=1e-14)
        np.testing.assert_allclose(codec.euler_from_quaternion(q), (r, p, y), atol=1e-9)


@pytest.mark.parametrize(("roll", "pitch", "heading"), [(0.0, 0.64, 0.0), (-45.0, 3.2, 359.5),
                                                        (30.0, -12.0, 181.0), (12.3, 19.9, 90.0)])
def test_attitude_target_round_trip(roll: float, pitch: float, heading: float) -> None:
    """GIVEN an attitude target WHEN SET_ATTITUDE_TARGET over the wire THEN type_mask 7 (the
    three body rates ignored), body rates 0, angles and thrust back within float32
    precision, the heading as a yaw in [0, 360), time_boot_ms the stamp."""
    tgt = AttitudeTarget(stamp_s=12.34, roll_deg=roll, pitch_deg=pitch, yaw_deg=heading, thrust=0.42)
    m = wire(codec.build_attitude_target(tgt, target_system=2), sysid=2, compid=COMP_ONBOARD)
    assert m.type_mask == 7 and m.time_boot_ms == 12340
    assert (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate) == (0.0, 0.0, 0.0)
    back = codec.parse_attitude_target(m, own_system=2)
    assert isinstance(back, AttitudeTarget)
    assert back.roll_deg == pytest.approx(roll, abs=1e-4)
    assert back.pitch_deg == pytest.approx(pitch, abs=1e-4)
    assert (back.yaw_deg - heading + 180.0) % 360.0 - 180.0 == pytest.approx(0.0, abs=1e-4)
    assert back.thrust == pytest.approx(0.42, rel=F32)


def test_the_autopilot_side_decodes_what_the_agent_sends() -> None:
    """GIVEN attitude targets built by the agent's codec WHEN decoded as ArduPlane does
    (zenflock.mav.ardupilot.decode_set_attitude_target) THEN roll, pitch and yaw all forced,
    to their int32 centidegrees, and throttle = 100 thrust."""
    for roll, pitch, heading, thrust in ((-33.3, 4.56, 270.0, 0.61), (0.0, 0.64, 10.0, 0.25), (45.0, -20.0, 359.9, 1.0)):
        tgt = AttitudeTarget(stamp_s=3.0, roll_deg=roll, pitch_deg=pitch, yaw_deg=heading, thrust=thrust)
        cmd = ardupilot.decode_set_attitude_target(wire(codec.build_attitude_target(tgt, target_system=3),
                                                        compid=COMP_ONBOARD))
        assert cmd.roll_rad is not None and cmd.pitch_rad is not None and cmd.yaw_rad is not None
        assert math.degrees(cmd.roll_rad) == pytest.approx(roll, abs=0.011)
        assert math.degrees(cmd.pitch_rad) == pytest.approx(pitch, abs=0.011)
        assert (math.degrees(cmd.yaw_rad) - heading + 180.0) % 360.0 - 180.0 == pytest.approx(0.0, abs=0.011)
        assert cmd.throttle_pct == pytest.approx(100.0 * thrust, rel=1e-6)


def test_arduplane_reads_the_mask_as_all_angles_and_throttle() -> None:
    """GIVEN the mask sent WHEN read as ArduPlane's GCS_Mavlink.cpp does (inverted, then &
    0b10000111) THEN attitude_mask == 0b10000000 ("all angles": roll, pitch, yaw from the
    quaternion) and the throttle bit (64) is set in the inverted mask (throttle used)."""
    inverted = codec.TYPE_MASK_ATTITUDE_THRUST ^ 0xFF
    assert inverted & 0b10000111 == 0b10000000
    assert inverted & 0b01000000
    # the rate form (mask 128, gone from the codec): inverted 0b01111111 -> attitude_mask
    # 0b111, "partial": roll, pitch and yaw from its identity quaternion: wings level, zero pitch
    assert (128 ^ 0xFF) & 0b10000111 == 0b00000111


def test_rate_target_form_is_refused() -> None:
    """GIVEN a SET_ATTITUDE_TARGET of the body-rate form (type_mask 128, identity quaternion)
    WHEN the codec parses it THEN it is refused naming type_mask: ArduPlane would fly it as
    wings level at zero pitch, so nothing in zenflock builds or takes it."""
    m = mavlink2.MAVLink_set_attitude_target_message(1000, 3, 1, 128, [1.0, 0.0, 0.0, 0.0], 0.1, 0.0, 0.0, 0.5)
    with pytest.raises(MavlinkError, match="type_mask"):
        codec.parse_attitude_target(wire(m, compid=COMP_ONBOARD), own_system=3)


@pytest.mark.parametrize(("field", "kw"), [
    ("thrust", {"thrust": 1.5}), ("thrust", {"thrust": -0.1}), ("roll_deg", {"roll_deg": math.nan}),
    ("pitch_deg", {"pitch_deg": 90.0}), ("yaw_deg", {"yaw_deg": math.inf}),
])
def test_attitude_target_refuses_bad_values(field: str, kw: dict) -> None:
    """GIVEN a target with a value out of range or not finite THEN MavlinkError naming it."""
    base = {"stamp_s": 1.0, "roll_deg": 0.0, "pitch_deg": 0.0, "yaw_deg": 0.0, "thrust": 0.5}
    with pytest.raises(MavlinkError, match=field):
        codec.build_attitude_target(AttitudeTarget(**{**base, **kw}), target_system=3)


def test_attitude_target_parse_checks_mask_quaternion_and_target() -> None:
    """GIVEN SET_ATTITUDE_TARGET with another mask, a quaternion that is not a unit one, or
    another target system WHEN parsed THEN MavlinkError naming the field."""
    tgt = AttitudeTarget(stamp_s=1.0, roll_deg=10.0, pitch_deg=2.0, yaw_deg=30.0, thrust=0.3)
    good = codec.build_attitude_target(tgt, target_system=3)
    for mask in (0, 135, 64):
        m = codec.build_attitude_target(tgt, target_system=3)
        m.type_mask = mask
        with pytest.raises(MavlinkError, match="type_mask"):
            codec.parse_attitude_target(m, own_system=3)
    m = codec.build_attitude_target(tgt, target_system=3)
    m.q = [2.0 * c for c in m.q]
    with pytest.raises(MavlinkError, match="'q'"):
        codec.parse_attitude_target(m, own_system=3)
    with pytest.raises(MavlinkError, match="target_system"):
        codec.parse_attitude_target(good, own_system=4)


# ------------------------------------------------------------------ HEARTBEAT


def test_arduplane_heartbeat_beside_the_generic_one() -> None:
    """GIVEN an ArduPlane HEARTBEAT in GUIDED, armed WHEN parsed THEN it is an ArduPlane
    (MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_TYPE_FIXED_WING), mode GUIDED (15), armed, and no
    zenflock VehicleMode; the bridge's GENERIC heartbeat has no ArduPlane mode. (The
    ArduPlane heartbeats come from the autopilot side's builder, zenflock.mav.ardupilot.)"""
    hb = codec.parse_heartbeat(wire(ardupilot.build_plane_heartbeat(ArduPlaneMode.GUIDED, armed=True)))
    assert hb.is_arduplane and hb.arduplane_mode is ArduPlaneMode.GUIDED and hb.armed
    assert hb.custom_mode == 15 and hb.vehicle_mode is None
    assert hb.base_mode & mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
    fbwa = codec.parse_heartbeat(wire(ardupilot.build_plane_heartbeat(ArduPlaneMode.FLY_BY_WIRE_A, armed=False)))
    assert fbwa.arduplane_mode is ArduPlaneMode.FLY_BY_WIRE_A and not fbwa.armed
    assert not fbwa.base_mode & mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
    generic = codec.parse_heartbeat(wire(codec.build_vehicle_heartbeat(VehicleMode.OFFBOARD)))
    assert generic.vehicle_mode is VehicleMode.OFFBOARD and generic.arduplane_mode is None and not generic.is_arduplane
    unknown = wire(ardupilot.build_plane_heartbeat(ArduPlaneMode.GUIDED, armed=True))
    unknown.custom_mode = 9  # no ArduPlane mode 9
    assert codec.parse_heartbeat(unknown).arduplane_mode is None
    assert [m.value for m in (ArduPlaneMode.MANUAL, ArduPlaneMode.AUTO, ArduPlaneMode.RTL, ArduPlaneMode.LOITER,
                              ArduPlaneMode.INITIALISING)] == [0, 10, 11, 12, 16]


# ------------------------------------------------------------------ SET_MESSAGE_INTERVAL


@pytest.mark.parametrize(("name", "rate", "msg_id", "interval"), [
    ("GPS_RAW_INT", 10.0, 24, 100_000), ("GLOBAL_POSITION_INT", 25.0, 33, 40_000),
    ("ATTITUDE", 25.0, 30, 40_000), ("VFR_HUD", 3.0, 74, 333_333),
])
def test_message_interval_request(name: str, rate: float, msg_id: int, interval: int) -> None:
    """GIVEN a stream message and a rate WHEN the request goes over the wire THEN
    COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL (511) to component 1, param1 the message id,
    param2 the interval (us), back through the parser."""
    m = wire(codec.build_message_interval_request(name, rate, target_system=3), compid=COMP_ONBOARD)
    assert m.command == 511 and m.target_component == COMP_AUTOPILOT and m.confirmation == 0
    assert codec.parse_message_interval_request(m, own_system=3) == (msg_id, interval)


def test_message_interval_request_refuses() -> None:
    """GIVEN a message outside the stream, or a rate <= 0 THEN MavlinkError."""
    with pytest.raises(MavlinkError, match="param1"):
        codec.build_message_interval_request("HIL_GPS", 10.0, target_system=3)
    with pytest.raises(MavlinkError, match="param2"):
        codec.build_message_interval_request("ATTITUDE", 0.0, target_system=3)


# ------------------------------------------------------------------ ArduPlane -> agent


def test_global_position_int_to_baro_altitude_and_vz() -> None:
    """GIVEN an EKF state up to 10 km out WHEN GLOBAL_POSITION_INT over the wire and parsed
    THEN position within the 1e-7 deg / mm quantisation, velocity within 0.5 cm/s, the
    altitude as a BaroAltitude (h = alt - alt0) with the receiver's sigma, stamp to the ms."""
    rng = np.random.default_rng(11)
    for _ in range(50):
        ks = KinematicState(uav_id=3, stamp_s=round(rng.uniform(0, 1e3), 3), x_m=rng.uniform(-1e4, 1e4),
                            y_m=rng.uniform(-1e4, 1e4), h_m=rng.uniform(0, 1500), vx_mps=rng.uniform(-70, 70),
                            vy_mps=rng.uniform(-70, 70), vh_mps=rng.uniform(-10, 10))
        gp = codec.parse_global_position_int(wire(codec.build_global_position_int(ks, ORIGIN)), ORIGIN)
        assert gp.stamp_s == pytest.approx(ks.stamp_s, abs=5e-4)
        assert abs(gp.x_m - ks.x_m) < 0.01 and abs(gp.y_m - ks.y_m) < 0.01
        assert abs(gp.h_m - ks.h_m) <= 0.0005 + 1e-9 and abs(gp.rel_h_m - ks.h_m) <= 0.0005 + 1e-9
        for a, b in ((gp.vx_mps, ks.vx_mps), (gp.vy_mps, ks.vy_mps), (gp.vh_mps, ks.vh_mps)):
            assert abs(a - b) <= 0.005 + 1e-9
        assert gp.heading_deg == pytest.approx(ks.heading_deg, abs=0.01)
        baro = gp.baro_altitude(sigma_m=0.1)
        assert (baro.stamp_s, baro.h_m, baro.sigma_m) == (gp.stamp_s, gp.h_m, 0.1)


def test_global_position_int_refuses() -> None:
    """GIVEN latitude or heading out of range THEN MavlinkError naming the field."""
    ks = KinematicState(uav_id=3, stamp_s=1.0, x_m=0.0, y_m=0.0, h_m=600.0, vx_mps=0.0, vy_mps=56.0, vh_mps=0.0)
    m = codec.build_global_position_int(ks, ORIGIN)
    m.lat = 900_000_001
    with pytest.raises(MavlinkError, match="lat/lon"):
        codec.parse_global_position_int(m, ORIGIN)
    m = codec.build_global_position_int(ks, ORIGIN)
    m.hdg = 36000
    with pytest.raises(MavlinkError, match="hdg"):
        codec.parse_global_position_int(m, ORIGIN)


def _fix(**kw: float) -> GpsFix:
    base = {"stamp_s": 2.5, "x_m": 120.0, "y_m": -340.0, "h_m": 600.3, "vx_mps": 3.2, "vy_mps": 55.1, "vh_mps": -0.7,
            "hacc_m": 1.0, "vacc_m": 2.0, "sacc_mps": 0.1}
    return GpsFix(**{**base, **kw})


def test_gps_raw_int_to_gps_fix() -> None:
    """GIVEN fixes WHEN GPS_RAW_INT over the wire and parsed with the vz of the EKF THEN
    position within the quantisation, ground velocity from vel / cog within 1 cm/s, the
    vertical speed the one given, accuracies from h_acc / v_acc / vel_acc (mm), stamp to the us."""
    rng = np.random.default_rng(5)
    for _ in range(50):
        fix = _fix(x_m=rng.uniform(-1e4, 1e4), y_m=rng.uniform(-1e4, 1e4), vx_mps=rng.uniform(-60, 60),
                   vy_mps=rng.uniform(-60, 60), hacc_m=rng.uniform(0.5, 5), vacc_m=rng.uniform(0.5, 5),
                   sacc_mps=rng.uniform(0.05, 1))
        back = codec.parse_gps_raw_int(wire(codec.build_gps_raw_int(fix, ORIGIN)), ORIGIN, vh_mps=-0.69,
                                       hacc_m=9.0, vacc_m=9.0, sacc_mps=9.0)
        assert back.fix_ok and back.stamp_s == pytest.approx(fix.stamp_s, abs=1e-6)
        assert abs(back.x_m - fix.x_m) < 0.01 and abs(back.y_m - fix.y_m) < 0.01 and abs(back.h_m - fix.h_m) < 6e-4
        speed = math.hypot(fix.vx_mps, fix.vy_mps)
        # vel rounded to 1 cm/s, cog to 0.01 deg: speed * 1.75e-4 rad across the track
        tol = 0.005 + speed * math.radians(0.005) + 1e-9
        assert abs(back.vx_mps - fix.vx_mps) <= tol and abs(back.vy_mps - fix.vy_mps) <= tol
        assert back.vh_mps == -0.69
        assert back.hacc_m == pytest.approx(fix.hacc_m, abs=5e-4) and back.vacc_m == pytest.approx(fix.vacc_m, abs=5e-4)
        assert back.sacc_mps == pytest.approx(fix.sacc_mps, abs=5e-4)


def test_gps_raw_int_without_accuracies_takes_the_receivers_figures() -> None:
    """GIVEN GPS_RAW_INT with h_acc / v_acc / vel_acc 0 (not reported) WHEN parsed THEN the
    receiver's hacc_m / vacc_m / sacc_mps; GIVEN no fix THEN fix_ok False."""
    m = codec.build_gps_raw_int(_fix(), ORIGIN)
    m.h_acc = m.v_acc = m.vel_acc = 0
    back = codec.parse_gps_raw_int(m, ORIGIN, vh_mps=0.0, hacc_m=1.5, vacc_m=2.5, sacc_mps=0.2)
    assert (back.hacc_m, back.vacc_m, back.sacc_mps) == (1.5, 2.5, 0.2)
    nofix = codec.build_gps_raw_int(_fix(fix_ok=False), ORIGIN)
    assert nofix.fix_type == mavlink2.GPS_FIX_TYPE_NO_FIX
    assert not codec.parse_gps_raw_int(nofix, ORIGIN, vh_mps=0.0, hacc_m=1.5, vacc_m=2.5, sacc_mps=0.2).fix_ok


@pytest.mark.parametrize(("field", "value"), [("vel", 65535), ("cog", 65535), ("cog", 36000), ("lat", -900_000_001)])
def test_gps_raw_int_refuses(field: str, value: int) -> None:
    """GIVEN a 3D fix with an unknown speed, an unknown course while moving, a course or a
    latitude out of range THEN MavlinkError naming the field."""
    m = codec.build_gps_raw_int(_fix(), ORIGIN)
    setattr(m, field, value)
    with pytest.raises(MavlinkError, match=field):
        codec.parse_gps_raw_int(m, ORIGIN, vh_mps=0.0, hacc_m=1.0, vacc_m=1.0, sacc_mps=0.1)
    with pytest.raises(MavlinkError, match="vh_mps"):
        codec.parse_gps_raw_int(codec.build_gps_raw_int(_fix(), ORIGIN), ORIGIN, vh_mps=math.nan, hacc_m=1.0,
                                vacc_m=1.0, sacc_mps=0.1)
