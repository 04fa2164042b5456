"""zenflock.mav.ardupilot: the ArduPlane dialect, pure (no sockets). Every message is built
with pymavlink, packed by a GCS identity (system 255, component 190) and decoded again, so
the decoders see what a link delivers; a small fake stands in for the autopilot.
"""

from __future__ import annotations

import collections
import math
from types import SimpleNamespace
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as m

from zenflock.frames import GeodeticOrigin
from zenflock.mav import ardupilot as ap
from zenflock.mav.codec import decode, new_mavlink, pack, sensor_bits_consistent

ORIGIN = GeodeticOrigin(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)
GCS = (255, 190)
T_S = 12.5


class FakePlane:
    """The ArduPlaneLike contract, recording every call; `ok` is what commands answer."""

    def __init__(self, mode: int = ap.PlaneMode.GUIDED, *, ok: bool = True) -> None:
        self.mode = int(mode)
        self.armed = True
        self.ok = ok
        self.calls: list[tuple[Any, ...]] = []
        self.counters: dict[str, int] = {}
        self.extra: dict[str, Any] = {}  # the keyword arguments of the last command

    def set_mode(self, mode: int, t_s: float) -> tuple[bool, str]:
        self.calls.append(("set_mode", mode, t_s))
        if self.ok:
            self.mode = mode
        return self.ok, "ok" if self.ok else "refused"

    def attitude_target(self, t_s, roll_rad, pitch_rad, throttle_pct) -> bool:
        self.calls.append(("attitude_target", t_s, roll_rad, pitch_rad, throttle_pct))
        return self.ok

    def change_speed(self, t_s, airspeed_mps, *, accel_mps2=None) -> bool:
        self.calls.append(("change_speed", t_s, airspeed_mps))
        self.extra = {"accel_mps2": accel_mps2}
        return self.ok

    def change_altitude(self, t_s, h_m, *, rate_mps=None) -> bool:
        self.calls.append(("change_altitude", t_s, h_m))
        self.extra = {"rate_mps": rate_mps}
        return self.ok

    def change_heading(self, t_s, heading_deg, *, heading_type="heading", accel_limit_mps2=None) -> bool:
        self.calls.append(("change_heading", t_s, heading_deg))
        self.extra = {"heading_type": heading_type, "accel_limit_mps2": accel_limit_mps2}
        return self.ok

    def guided_point(self, t_s, x_m, y_m, h_m=None, *, radius_m=None) -> bool:
        self.calls.append(("guided_point", t_s, x_m, y_m, h_m))
        self.extra = {"radius_m": radius_m}
        return self.ok

    def params(self) -> dict[str, float]:
        return {"ARSPD_FBW_MIN": 40.0}


def received(msg: Any) -> Any:
    """msg as a link delivers it: packed by the GCS identity, decoded again."""
    (out,) = decode(pack(msg, new_mavlink(*GCS)))
    return out


def run(msg: Any, plane: FakePlane) -> tuple[list[Any], collections.Counter[str]]:
    counters: collections.Counter[str] = collections.Counter()
    replies = ap.dispatch(received(msg), plane, ORIGIN, T_S, counters=counters)
    return replies, counters


def cmd_int(command: int, *, frame: int = m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, p: tuple[float, ...] = (0, 0, 0, 0),
            x: int = 0, y: int = 0, z: float = 0.0) -> Any:
    return m.MAVLink_command_int_message(1, 1, frame, command, 0, 0, *p, x, y, z)


def cmd_long(command: int, *params: float) -> Any:
    p = (list(params) + [0.0] * 7)[:7]
    return m.MAVLink_command_long_message(1, 1, command, 0, *p)


def only_ack(replies: list[Any], command: int) -> int:
    (ack,) = replies
    assert ack.get_type() == "COMMAND_ACK" and ack.command == command
    assert (ack.target_system, ack.target_component) == GCS  # answered to the sender
    return int(ack.result)


def quat(roll_deg: float, pitch_deg: float, yaw_deg: float) -> list[float]:
    """(w, x, y, z) of a ZYX Euler rotation."""
    r, p, y = (math.radians(a) / 2 for a in (roll_deg, pitch_deg, yaw_deg))
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


def attitude_target(type_mask: int, q: list[float], thrust: float = 0.6) -> Any:
    return m.MAVLink_set_attitude_target_message(1000, 1, 1, type_mask, q, 0.3, 0.2, 0.1, thrust)


# ---------------------------------------------------------------- vehicle -> GCS


def test_heartbeat_is_an_arduplane_that_a_gcs_names_by_ardupilots_table() -> None:
    """GIVEN GUIDED armed, LOITER disarmed, INITIALISING armed WHEN the heartbeats are built
    THEN they are fixed-wing ArduPilotMega with base_mode as ArduPlane's base_mode()
    (GUIDED | STABILIZE | MANUAL_INPUT (stick mixing) | CUSTOM, + SAFETY_ARMED) and
    pymavlink names the modes as MAVProxy prints them."""
    hb = received(ap.build_plane_heartbeat(ap.PlaneMode.GUIDED, armed=True))
    assert (hb.type, hb.autopilot, hb.custom_mode) == (m.MAV_TYPE_FIXED_WING, m.MAV_AUTOPILOT_ARDUPILOTMEGA, 15)
    assert hb.base_mode == 217 == (m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | m.MAV_MODE_FLAG_GUIDED_ENABLED
                                   | m.MAV_MODE_FLAG_STABILIZE_ENABLED | m.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
                                   | m.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb.system_status == m.MAV_STATE_ACTIVE
    assert mavutil.mode_string_v10(hb) == "GUIDED"
    loiter = received(ap.build_plane_heartbeat(ap.PlaneMode.LOITER, armed=False, flying=False))
    assert (loiter.base_mode, loiter.system_status) == (89, m.MAV_STATE_STANDBY)
    assert mavutil.mode_string_v10(loiter) == "LOITER"
    init = received(ap.build_plane_heartbeat(ap.PlaneMode.INITIALISING, armed=True))
    assert not init.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED  # never armed while initialising
    assert init.system_status == m.MAV_STATE_CALIBRATING
    assert ap.plane_system_status(ap.PlaneMode.GUIDED, failsafe=True) == m.MAV_STATE_CRITICAL
    manual = ap.plane_base_mode(ap.PlaneMode.MANUAL, armed=False, stick_mixing=False)
    assert manual == m.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | m.MAV_MODE_FLAG_STABILIZE_ENABLED | 1


def test_sys_status_geofence_present_enabled_and_healthy_inside_the_fence() -> None:
    """GIVEN inside / outside the fence WHEN SYS_STATUS is built THEN GEOFENCE is present and
    enabled in both and healthy only inside (what MAVProxy's fence module reads), the bit
    sets nest, and a GPS dropout clears only the GPS health bit."""
    fence = m.MAV_SYS_STATUS_GEOFENCE
    inside = received(ap.build_plane_sys_status(ap.PlaneMode.GUIDED, inside_fence=True))
    assert inside.onboard_control_sensors_present & fence
    assert inside.onboard_control_sensors_enabled & fence
    assert inside.onboard_control_sensors_health & fence
    assert sensor_bits_consistent(inside)
    assert inside.errors_count1 == inside.errors_count2 == 0
    assert not inside.onboard_control_sensors_present & m.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
    outside = received(ap.build_plane_sys_status(ap.PlaneMode.GUIDED, inside_fence=False))
    assert outside.onboard_control_sensors_health == inside.onboard_control_sensors_health & ~fence
    assert outside.onboard_control_sensors_enabled & fence
    no_gps = received(ap.build_plane_sys_status(ap.PlaneMode.GUIDED, inside_fence=True, gps_healthy=False))
    assert no_gps.onboard_control_sensors_health == inside.onboard_control_sensors_health & ~m.MAV_SYS_STATUS_SENSOR_GPS
    manual = received(ap.build_plane_sys_status(ap.PlaneMode.MANUAL, inside_fence=True))
    assert not manual.onboard_control_sensors_enabled & m.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    for mode in ap.PlaneMode:
        assert sensor_bits_consistent(ap.build_plane_sys_status(mode, inside_fence=True)), mode.name
    off = received(ap.build_plane_sys_status(ap.PlaneMode.GUIDED, inside_fence=True, fence_enabled=False))
    assert not off.onboard_control_sensors_enabled & fence and off.onboard_control_sensors_health & fence
    assert inside.onboard_control_sensors_enabled & m.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL


# ---------------------------------------------------------------- SET_ATTITUDE_TARGET


def test_attitude_ignored_mask_128_with_identity_quaternion_forces_wings_level() -> None:
    """GIVEN type_mask 128 (attitude ignored: the rates + thrust message) and the identity
    quaternion WHEN ArduPlane decodes it THEN the rate bits that are not ignored select
    roll, pitch and yaw from the quaternion: roll = pitch = 0 (not "no command"), and the
    throttle is thrust * 100."""
    cmd = ap.decode_set_attitude_target(received(attitude_target(128, [1.0, 0.0, 0.0, 0.0], 0.6)))
    assert (cmd.roll_rad, cmd.pitch_rad, cmd.yaw_rad) == (0.0, 0.0, 0.0)
    assert cmd.throttle_pct == pytest.approx(60.0, abs=1e-4)
    plane = FakePlane()
    replies, counters = run(attitude_target(128, [1.0, 0.0, 0.0, 0.0], 0.6), plane)
    assert replies == []  # ArduPlane answers SET_ATTITUDE_TARGET with nothing
    ((name, t, roll, pitch, thr),) = plane.calls
    assert (name, t, roll, pitch) == ("attitude_target", T_S, 0.0, 0.0)
    assert thr == pytest.approx(60.0, abs=1e-4)
    assert counters["accepted"] == 1


def test_three_body_rate_ignore_bits_fly_the_full_attitude_to_the_centidegree() -> None:
    """GIVEN type_mask 7 (the three body rates ignored) and roll 20, pitch 5, yaw 30 deg
    WHEN decoded THEN roll, pitch and yaw come from the quaternion's Euler angles, as int32
    centidegrees (truncated toward zero) like ArduPlane's forced_rpy_cd."""
    cmd = ap.decode_set_attitude_target(received(attitude_target(7, quat(20.0, 5.0, 30.0))))
    assert cmd.roll_rad is not None and cmd.pitch_rad is not None and cmd.yaw_rad is not None
    assert math.degrees(cmd.roll_rad) == pytest.approx(20.0, abs=0.011)
    assert math.degrees(cmd.pitch_rad) == pytest.approx(5.0, abs=0.011)
    assert math.degrees(cmd.yaw_rad) == pytest.approx(30.0, abs=0.011)
    cd = math.degrees(cmd.roll_rad) * 100.0
    assert abs(cd - round(cd)) < 1e-6  # whole centidegrees


def test_throttle_ignore_bit_and_partial_masks() -> None:
    """GIVEN the throttle ignore bit (64) THEN no throttle; GIVEN attitude ignored and the
    roll rate ignored (128 | 1) THEN roll is left to navigation (None) while pitch and yaw
    still come from the quaternion (ArduPlane's attitude_mask logic, literally)."""
    no_thr = ap.decode_set_attitude_target(received(attitude_target(7 | 64, quat(10.0, 0.0, 0.0))))
    assert no_thr.throttle_pct is None and no_thr.roll_rad is not None
    partial = ap.decode_set_attitude_target(received(attitude_target(128 | 1, quat(10.0, 4.0, 0.0))))
    assert partial.roll_rad is None
    assert partial.pitch_rad is not None and math.degrees(partial.pitch_rad) == pytest.approx(4.0, abs=0.011)
    assert partial.yaw_rad is not None
    every_rate_and_attitude_ignored = ap.decode_set_attitude_target(received(attitude_target(128 | 7, quat(10, 4, 0))))
    assert (every_rate_and_attitude_ignored.roll_rad, every_rate_and_attitude_ignored.pitch_rad) == (None, None)


def test_attitude_target_outside_guided_is_ignored_and_counted() -> None:
    """GIVEN LOITER WHEN a SET_ATTITUDE_TARGET comes THEN the autopilot is not called and it
    is counted not_guided (ArduPlane: 'don't screw up failsafes')."""
    plane = FakePlane(ap.PlaneMode.LOITER)
    replies, counters = run(attitude_target(7, quat(10, 0, 0)), plane)
    assert replies == [] and plane.calls == []
    assert counters["not_guided"] == 1 and counters["SET_ATTITUDE_TARGET:not_guided"] == 1


# ---------------------------------------------------------------- guided slew commands


@pytest.mark.parametrize("z", [0.0, -1.0])
def test_change_altitude_refuses_zero_and_minus_one(z: float) -> None:
    """GIVEN GUIDED_CHANGE_ALTITUDE with z = 0 ("dangerous") or -1 (the default) WHEN
    dispatched THEN DENIED, counted bad_altitude, the autopilot untouched."""
    plane = FakePlane()
    replies, counters = run(cmd_int(m.MAV_CMD_GUIDED_CHANGE_ALTITUDE, z=z), plane)
    assert only_ack(replies, m.MAV_CMD_GUIDED_CHANGE_ALTITUDE) == m.MAV_RESULT_DENIED
    assert plane.calls == [] and counters["bad_altitude"] == 1


@pytest.mark.parametrize("frame,z,h", [
    (m.MAV_FRAME_GLOBAL_RELATIVE_ALT, 120.0, 120.0),
    (m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 600.25, 600.25),
    (m.MAV_FRAME_GLOBAL, 488.0 + 150.0, 150.0),
    (m.MAV_FRAME_GLOBAL_INT, 488.0 + 600.0, 600.0),
])
def test_change_altitude_frames_to_local_h(frame: int, z: float, h: float) -> None:
    """GIVEN an altitude above home (relative frames) or MSL (global frames) WHEN
    dispatched in GUIDED THEN the autopilot gets h above the origin (home), ACCEPTED."""
    plane = FakePlane()
    replies, _ = run(cmd_int(m.MAV_CMD_GUIDED_CHANGE_ALTITUDE, frame=frame, z=z), plane)
    assert only_ack(replies, m.MAV_CMD_GUIDED_CHANGE_ALTITUDE) == m.MAV_RESULT_ACCEPTED
    ((name, t, h_m),) = plane.calls
    assert (name, t) == ("change_altitude", T_S)
    assert h_m == pytest.approx(h, abs=0.011)


@pytest.mark.parametrize("frame", [m.MAV_FRAME_LOCAL_NED, m.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, m.MAV_FRAME_MISSION])
def test_change_altitude_bad_frame_denied(frame: int) -> None:
    """GIVEN a frame that is not GLOBAL(_INT) / GLOBAL_RELATIVE_ALT(_INT) (terrain too: no
    terrain model) THEN DENIED, counted bad_frame."""
    plane = FakePlane()
    replies, counters = run(cmd_int(m.MAV_CMD_GUIDED_CHANGE_ALTITUDE, frame=frame, z=100.0), plane)
    assert only_ack(replies, m.MAV_CMD_GUIDED_CHANGE_ALTITUDE) == m.MAV_RESULT_DENIED
    assert plane.calls == [] and counters["bad_frame"] == 1


def test_guided_commands_outside_guided_fail() -> None:
    """GIVEN RTL WHEN each guided slew command comes THEN FAILED, counted not_guided."""
    plane = FakePlane(ap.PlaneMode.RTL)
    for command, kw in ((m.MAV_CMD_GUIDED_CHANGE_SPEED, {"p": (0, 30, 0, 0)}),
                        (m.MAV_CMD_GUIDED_CHANGE_ALTITUDE, {"z": 100.0}),
                        (m.MAV_CMD_GUIDED_CHANGE_HEADING, {"p": (1, 90, 0, 0)})):
        replies, counters = run(cmd_int(command, **kw), plane)
        assert only_ack(replies, command) == m.MAV_RESULT_FAILED
        assert counters["not_guided"] == 1
    assert plane.calls == []


def test_change_altitude_as_command_long_runs_in_the_relative_frame() -> None:
    """GIVEN GUIDED_CHANGE_ALTITUDE as COMMAND_LONG (param7 = 250) WHEN dispatched THEN it
    runs as a COMMAND_INT in MAV_FRAME_GLOBAL_RELATIVE_ALT (try_command_long_as_command_int):
    h = 250."""
    plane = FakePlane()
    replies, _ = run(cmd_long(m.MAV_CMD_GUIDED_CHANGE_ALTITUDE, 0, 0, 0, 0, 0, 0, 250.0), plane)
    assert only_ack(replies, m.MAV_CMD_GUIDED_CHANGE_ALTITUDE) == m.MAV_RESULT_ACCEPTED
    assert plane.calls == [("change_altitude", T_S, 250.0)] and plane.extra == {"rate_mps": 0.0}


def test_change_speed_airspeed_only_and_the_autopilots_envelope() -> None:
    """GIVEN GUIDED_CHANGE_SPEED: airspeed type 30 m/s -> change_speed(30), ACCEPTED; ground
    speed type -> DENIED; the autopilot refusing (its envelope) -> FAILED."""
    plane = FakePlane()
    replies, _ = run(cmd_int(m.MAV_CMD_GUIDED_CHANGE_SPEED, p=(m.SPEED_TYPE_AIRSPEED, 30.0, 0, 0)), plane)
    assert only_ack(replies, m.MAV_CMD_GUIDED_CHANGE_SPEED) == m.MAV_RESULT_ACCEPTED
    assert plane.calls == [("change_speed", T_S, 30.0)] and plane.extra == {"accel_mps2": 0.0}
    replies, counters = run(cmd_int(m.MAV_CMD_GUIDED_CHANGE_SPEED, p=(m.SPEED_TYPE_GROUNDSPEED, 30.0, 0, 0)), plane)
    assert only_ack(replies, m.MAV_CMD_GUIDED_CHANGE_SPEED) == m.MAV_RESULT_DENIED and counters["bad_param"] == 1
    plane.ok = False
    replies, counters = run(cmd_int(m.MAV_CMD_GUIDED_CHANGE_SPEED, p=(0, 99.0, 0, 0)), plane)
    assert only_ack(replies, m.MAV_CMD_GUIDED_CHANGE_SPEED) == m.MAV_RESULT_FAILED and counters["refused"] == 1
    replies, counters = run(cmd_int(m.MAV_CMD_GUIDED_CHANGE_SPEED, p=(0, math.nan, 0, 0)), plane)
    assert only_ack(replies, m.MAV_CMD_GUIDED_CHANGE_SPEED) == m.MAV_RESULT_DENIED and counters["bad_param"] == 1


def test_change_heading_range_and_types() -> None:
    """GIVEN GUIDED_CHANGE_HEADING: heading type, 90 deg, param3 2 m/s^2 -> change_heading(90,
    "heading", 2); course type -> "course"; 360 -> DENIED (outside [0, 360));
    HEADING_TYPE_DEFAULT (release) -> UNSUPPORTED (no release in the API); type 7 -> DENIED."""
    plane = FakePlane()
    replies, _ = run(cmd_int(m.MAV_CMD_GUIDED_CHANGE_HEADING, p=(m.HEADING_TYPE_HEADING, 90.0, 2.0, 0)), plane)
    assert only_ack(replies, m.MAV_CMD_GUIDED_CHANGE_HEADING) == m.MAV_RESULT_ACCEPTED
    assert plane.extra == {"heading_type": "heading", "accel_limit_mps2": 2.0}
    replies, _ = run(cmd_int(m.MAV_CMD_GUIDED_CHANGE_HEADING, p=(m.HEADING_TYPE_COURSE_OVER_GROUND, 270.0, 0, 0)),
                     plane)
    assert only_ack(replies, m.MAV_CMD_GUIDED_CHANGE_HEADING) == m.MAV_RESULT_ACCEPTED
    assert plane.extra["heading_type"] == "course"
    replies, _ = run(cmd_int(m.MAV_CMD_GUIDED_CHANGE_HEADING, p=(m.HEADING_TYPE_HEADING, 360.0, 0, 0)), plane)
    assert only_ack(replies, m.MAV_CMD_GUIDED_CHANGE_HEADING) == m.MAV_RESULT_DENIED
    replies, counters = run(cmd_int(m.MAV_CMD_GUIDED_CHANGE_HEADING, p=(m.HEADING_TYPE_DEFAULT, 0.0, 0, 0)), plane)
    assert only_ack(replies, m.MAV_CMD_GUIDED_CHANGE_HEADING) == m.MAV_RESULT_UNSUPPORTED
    assert counters["unsupported"] == 1
    replies, _ = run(cmd_int(m.MAV_CMD_GUIDED_CHANGE_HEADING, p=(7, 10.0, 0, 0)), plane)
    assert only_ack(replies, m.MAV_CMD_GUIDED_CHANGE_HEADING) == m.MAV_RESULT_DENIED
    assert plane.calls == [("change_heading", T_S, 90.0), ("change_heading", T_S, 270.0)]


# ---------------------------------------------------------------- reposition, guided item


def _latlon_e7(x_m: float, y_m: float) -> tuple[int, int]:
    lat, lon, _ = ORIGIN.local_to_geodetic(x_m, y_m, 0.0)
    return round(lat * 1e7), round(lon * 1e7)


def test_do_reposition_in_guided_goes_to_the_local_point() -> None:
    """GIVEN DO_REPOSITION (COMMAND_INT, lat/lon 1e7 of local (300, -200), 150 m above home)
    in GUIDED THEN guided_point(300, -200, 150) to the cm, ACCEPTED."""
    plane = FakePlane()
    lat, lon = _latlon_e7(300.0, -200.0)
    replies, _ = run(cmd_int(m.MAV_CMD_DO_REPOSITION, p=(-1, 0, 0, 0), x=lat, y=lon, z=150.0), plane)
    assert only_ack(replies, m.MAV_CMD_DO_REPOSITION) == m.MAV_RESULT_ACCEPTED
    ((name, t, x, y, h),) = plane.calls
    assert (name, t) == ("guided_point", T_S)
    assert (x, y, h) == pytest.approx((300.0, -200.0, 150.0), abs=0.02)
    assert plane.extra == {"radius_m": None}
    replies, _ = run(cmd_int(m.MAV_CMD_DO_REPOSITION, p=(-1, 0, 250.0, 1.0), x=lat, y=lon, z=150.0), plane)
    assert only_ack(replies, m.MAV_CMD_DO_REPOSITION) == m.MAV_RESULT_ACCEPTED
    assert plane.extra == {"radius_m": -250.0}  # param3 radius, param4 != 0: counter-clockwise


def test_do_reposition_mode_flag_zero_point_zero_altitude_and_command_long() -> None:
    """GIVEN LOITER: DO_REPOSITION without the change-mode flag -> FAILED (not_guided); with
    MAV_DO_REPOSITION_FLAGS_CHANGE_MODE -> GUIDED first, then the point. lat = lon = 0 or a
    relative altitude of 0 -> DENIED (Location::sanitize). As COMMAND_LONG (no frame for a
    location) -> UNSUPPORTED."""
    lat, lon = _latlon_e7(100.0, 100.0)
    plane = FakePlane(ap.PlaneMode.LOITER)
    replies, counters = run(cmd_int(m.MAV_CMD_DO_REPOSITION, x=lat, y=lon, z=100.0), plane)
    assert only_ack(replies, m.MAV_CMD_DO_REPOSITION) == m.MAV_RESULT_FAILED and counters["not_guided"] == 1
    flag = float(m.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE)
    replies, _ = run(cmd_int(m.MAV_CMD_DO_REPOSITION, p=(-1, flag, 0, 0), x=lat, y=lon, z=100.0), plane)
    assert only_ack(replies, m.MAV_CMD_DO_REPOSITION) == m.MAV_RESULT_ACCEPTED
    assert [c[0] for c in plane.calls] == ["set_mode", "guided_point"] and plane.calls[0][1] == 15
    replies, counters = run(cmd_int(m.MAV_CMD_DO_REPOSITION, x=0, y=0, z=100.0), plane)
    assert only_ack(replies, m.MAV_CMD_DO_REPOSITION) == m.MAV_RESULT_DENIED
    replies, counters = run(cmd_int(m.MAV_CMD_DO_REPOSITION, x=lat, y=lon, z=0.0), plane)
    assert only_ack(replies, m.MAV_CMD_DO_REPOSITION) == m.MAV_RESULT_DENIED and counters["bad_altitude"] == 1
    replies, counters = run(cmd_long(m.MAV_CMD_DO_REPOSITION, -1, 0, 0, 0, 47.4, 8.5, 100.0), plane)
    assert only_ack(replies, m.MAV_CMD_DO_REPOSITION) == m.MAV_RESULT_UNSUPPORTED
    assert len(plane.calls) == 2


def mission_item(current: int, *, frame: int = m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, x: int = 0, y: int = 0,
                 z: float = 100.0, command: int = m.MAV_CMD_NAV_WAYPOINT) -> Any:
    return m.MAVLink_mission_item_int_message(1, 1, 0, frame, command, current, 0, 0, 0, 0, 0, x, y, z,
                                              m.MAV_MISSION_TYPE_MISSION)


def only_mission_ack(replies: list[Any]) -> int:
    (ack,) = replies
    assert ack.get_type() == "MISSION_ACK" and ack.mission_type == m.MAV_MISSION_TYPE_MISSION
    assert (ack.target_system, ack.target_component) == GCS
    return int(ack.type)


def test_mission_item_int_current_2_is_a_guided_waypoint() -> None:
    """GIVEN MISSION_ITEM_INT current = 2 (what MAVProxy's `guided` sends) in GUIDED THEN
    guided_point at the local position, MISSION_ACK ACCEPTED; in LOITER -> MAV_MISSION_ERROR
    and not_guided; in a local frame -> UNSUPPORTED_FRAME; current = 3 -> change_altitude."""
    lat, lon = _latlon_e7(-50.0, 400.0)
    plane = FakePlane()
    assert only_mission_ack(run(mission_item(2, x=lat, y=lon, z=600.0), plane)[0]) == m.MAV_MISSION_ACCEPTED
    ((name, _t, x, y, h),) = plane.calls
    assert name == "guided_point" and (x, y, h) == pytest.approx((-50.0, 400.0, 600.0), abs=0.02)
    loiter = FakePlane(ap.PlaneMode.LOITER)
    replies, counters = run(mission_item(2, x=lat, y=lon), loiter)
    assert only_mission_ack(replies) == m.MAV_MISSION_ERROR and counters["not_guided"] == 1
    replies, counters = run(mission_item(2, frame=m.MAV_FRAME_LOCAL_NED, x=lat, y=lon), plane)
    assert only_mission_ack(replies) == m.MAV_MISSION_UNSUPPORTED_FRAME and counters["bad_frame"] == 1
    replies, _ = run(mission_item(2, frame=m.MAV_FRAME_GLOBAL, x=lat, y=lon, z=488.0 + 50.0), plane)
    assert only_mission_ack(replies) == m.MAV_MISSION_ACCEPTED and plane.calls[-1][4] == pytest.approx(50.0, abs=0.01)
    replies, _ = run(mission_item(3, z=321.0), loiter)
    assert only_mission_ack(replies) == m.MAV_MISSION_ACCEPTED
    assert loiter.calls == [("change_altitude", T_S, 321.0)]
    replies, _ = run(mission_item(2, x=95 * 10**7, y=lon), plane)
    assert only_mission_ack(replies) == m.MAV_MISSION_INVALID_PARAM5_X


# ---------------------------------------------------------------- modes


def test_do_set_mode_custom_mode_and_refusals() -> None:
    """GIVEN DO_SET_MODE param1 = CUSTOM_MODE_ENABLED, param2 = 12 (what `mode LOITER`
    sends) THEN set_mode(12), ACCEPTED; the autopilot refusing -> FAILED; a base mode without
    the custom flag -> DENIED; the SET_MODE message -> the same, acked as command 11."""
    plane = FakePlane()
    replies, counters = run(cmd_long(m.MAV_CMD_DO_SET_MODE, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 12), plane)
    assert only_ack(replies, m.MAV_CMD_DO_SET_MODE) == m.MAV_RESULT_ACCEPTED
    assert plane.calls == [("set_mode", 12, T_S)] and plane.mode == 12 and counters["accepted"] == 1
    replies, _ = run(cmd_int(m.MAV_CMD_DO_SET_MODE, p=(1, 15, 0, 0)), plane)
    assert only_ack(replies, m.MAV_CMD_DO_SET_MODE) == m.MAV_RESULT_ACCEPTED and plane.mode == 15
    plane.ok = False
    replies, counters = run(cmd_long(m.MAV_CMD_DO_SET_MODE, 1, 99), plane)
    assert only_ack(replies, m.MAV_CMD_DO_SET_MODE) == m.MAV_RESULT_FAILED and counters["refused"] == 1
    replies, _ = run(cmd_long(m.MAV_CMD_DO_SET_MODE, m.MAV_MODE_GUIDED_ARMED, 0), plane)
    assert only_ack(replies, m.MAV_CMD_DO_SET_MODE) == m.MAV_RESULT_DENIED
    plane.ok = True
    replies, _ = run(m.MAVLink_set_mode_message(1, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 11), plane)
    assert only_ack(replies, m.MAVLINK_MSG_ID_SET_MODE) == m.MAV_RESULT_ACCEPTED and plane.mode == 11


def test_loiter_unlim_and_rtl_commands_set_their_modes_and_others_are_unsupported() -> None:
    """GIVEN NAV_LOITER_UNLIM, NAV_RETURN_TO_LAUNCH THEN LOITER, RTL; GIVEN DO_SET_SERVO
    THEN UNSUPPORTED, nothing called."""
    plane = FakePlane()
    assert only_ack(run(cmd_long(m.MAV_CMD_NAV_LOITER_UNLIM), plane)[0], m.MAV_CMD_NAV_LOITER_UNLIM) == 0
    assert only_ack(run(cmd_long(m.MAV_CMD_NAV_RETURN_TO_LAUNCH), plane)[0], m.MAV_CMD_NAV_RETURN_TO_LAUNCH) == 0
    assert [c[1] for c in plane.calls] == [12, 11]
    replies, counters = run(cmd_long(m.MAV_CMD_DO_SET_SERVO, 5, 1500), plane)
    assert only_ack(replies, m.MAV_CMD_DO_SET_SERVO) == m.MAV_RESULT_UNSUPPORTED and counters["unsupported"] == 1
    assert len(plane.calls) == 2


# ---------------------------------------------------------------- malformed input


def test_malformed_messages_are_counted_never_raised() -> None:
    """GIVEN a COMMAND_INT-looking object without fields, a SET_ATTITUDE_TARGET with a NaN
    quaternion, a BAD_DATA item and a HEARTBEAT WHEN dispatched THEN no exception, no reply,
    each counted (malformed / ignored) and the autopilot untouched."""
    plane = FakePlane()
    counters: collections.Counter[str] = collections.Counter()
    hollow = SimpleNamespace(get_type=lambda: "COMMAND_INT")
    nan_q = received(attitude_target(7, [math.nan, 0.0, 0.0, 0.0]))
    bad = m.MAVLink_bad_data(bytearray(b"\xfd\x09garbage"), "invalid MAVLink CRC")
    for msg in (hollow, nan_q, bad, received(ap.build_plane_heartbeat(15, armed=True))):
        assert ap.dispatch(msg, plane, ORIGIN, T_S, counters=counters) == []
    assert counters["malformed"] == 2 and counters["ignored"] == 2
    assert counters["COMMAND_INT:malformed"] == 1 and counters["SET_ATTITUDE_TARGET:malformed"] == 1
    assert plane.calls == []
    assert ap.counted(counters)["malformed"] == 2


def test_the_bridges_arduplane_autopilot_has_the_api_dispatch_calls() -> None:
    """GIVEN sim_bridge.arduplane.ArduPlaneAutopilot (when it is there) THEN every method of
    the ArduPlaneLike protocol exists with the protocol's parameters (same names, kinds and
    order) and any parameter of its own has a default, so what dispatch passes reaches it
    (a guard against the two drifting apart)."""
    import inspect

    arduplane = pytest.importorskip("sim_bridge.arduplane")
    real = arduplane.ArduPlaneAutopilot
    for name in ("set_mode", "attitude_target", "change_speed", "change_altitude", "change_heading",
                 "guided_point", "params"):
        want = [(p.name, p.kind) for p in inspect.signature(getattr(ap.ArduPlaneLike, name)).parameters.values()]
        params = list(inspect.signature(getattr(real, name)).parameters.values())
        got = [(p.name, p.kind) for p in params if (p.name, p.kind) in want]
        assert got == want, name
        extra = [p for p in params if (p.name, p.kind) not in want]
        assert all(p.default is not inspect.Parameter.empty for p in extra), (name, extra)
    assert int(arduplane.PlaneMode.GUIDED) == int(ap.PlaneMode.GUIDED) == 15
