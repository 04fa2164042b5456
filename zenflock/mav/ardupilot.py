"""The ArduPilot (ArduPlane) dialect of the MAVLink boundary: what an ArduPlane sends to a
ground station and how it decodes the guided-mode commands it is sent. Pure (no I/O):
builders return message objects, decoders turn messages into typed requests (or raise
MavlinkError), and `dispatch` routes one received message to an autopilot API and
returns the replies.

Frames. zenflock's local frame is ENU (x east, y north, h up, metres) about a
`GeodeticOrigin`, which is also the vehicles' home: h = altitude above home =
altitude AMSL - origin.alt_m. MAVLink carries WGS-84 latitude/longitude (1e-7 deg in the
_INT messages), altitudes in the message's MAV_FRAME (MSL for GLOBAL(_INT), above home
for GLOBAL_RELATIVE_ALT(_INT)), NED attitude quaternions (w, x, y, z), headings in degrees
clockwise from north. Angles handed to the autopilot are radians (roll right wing down +,
pitch nose up +), throttle in percent, airspeed m/s.

Followed sources (ArduPilot master, the files named as they are in the tree today):
- ArduPlane/GCS_MAVLink_Plane.cpp (formerly GCS_Mavlink.cpp): `base_mode()`,
  `vehicle_system_status()`, `handle_set_attitude_target()`,
  `handle_command_int_do_reposition()`, `handle_command_int_guided_slew_commands()`
  (MAV_CMD_GUIDED_CHANGE_SPEED / _ALTITUDE / _HEADING, AP_PLANE_OFFBOARD_GUIDED_SLEW_ENABLED),
  `handle_command_int_packet()` (NAV_LOITER_UNLIM, NAV_RETURN_TO_LAUNCH),
  `handle_guided_request()`.
- ArduPlane/mode_guided.cpp: `ModeGuided::handle_guided_request()` (only GUIDED accepts
  a guided waypoint: `Mode::handle_guided_request` is false elsewhere),
  `handle_change_airspeed()` (the airspeed envelope: the autopilot's `change_speed`).
- libraries/GCS_MAVLink/GCS_Common.cpp: `_set_mode_common()`, `handle_command_do_set_mode()`,
  `handle_set_mode()` (SET_MODE is acked as command 11), `try_command_long_as_command_int()`
  and `convert_COMMAND_LONG_to_COMMAND_INT()` (COMMAND_LONG runs as COMMAND_INT in
  MAV_FRAME_GLOBAL_RELATIVE_ALT; a location command without a known frame, such as
  DO_REPOSITION, is UNSUPPORTED), `location_from_command_t()`, `handle_mission_item()`
  (MISSION_ITEM_INT current = 2: guided waypoint, 3: altitude change; answered by MISSION_ACK).
- libraries/AP_Mission/AP_Mission.cpp `mavlink_int_to_mission_cmd()` (the frames and the
  MAV_MISSION_INVALID_PARAM5_X / 6_Y / 7 checks), libraries/AP_Common/Location.cpp
  `sanitize()` (lat = lon = 0, or a relative altitude of 0, mean "here": DO_REPOSITION is
  then DENIED), libraries/AP_Math/quaternion.cpp (`get_euler_roll/pitch/yaw`).
- ArduPlane/sensors.cpp `update_sensor_status_flags()` (SYS_STATUS bits; GEOFENCE
  present when a fence exists, enabled when it is on, healthy unless breached).

Where the stand-in differs from ArduPlane (each on purpose, each stated where it happens):
terrain frames are refused (zenflock has no terrain model); non-finite parameters are
refused as DENIED instead of being passed on; a refusal by the autopilot API (which
answers bool) becomes FAILED/DENIED/MAV_MISSION_ERROR where ArduPlane would not check;
the guided waypoint must be MAV_CMD_NAV_WAYPOINT; GUIDED_CHANGE_HEADING with
HEADING_TYPE_DEFAULT (release the heading) is UNSUPPORTED, the autopilot API having no
release; DO_SET_MODE's safety-switch form is UNSUPPORTED (no safety switch).
"""

from __future__ import annotations

import collections
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink2

from zenflock.frames import GeodeticOrigin
from zenflock.mav.codec import (
    ArduPlaneMode,
    MavlinkError,
    MAVLinkMessage,
    _expect_type,
    _fail,
    _finite,
)

_FLT_EPSILON = 1.1920929e-07  # ArduPilot is_equal(float, float) tolerance
_UINT16_MAX = 65535
_LOCATION_ALT_MAX_M = 83000.0  # AP_Common/Location.h: what Location's int32 cm alt can hold
_LAT_MAX_E7 = 900_000_000
_LON_MAX_E7 = 1_800_000_000


#: ArduPlane's flight modes (Mode::Number, ArduPlane/mode.h): the HEARTBEAT's custom_mode.
#: Declared once, in the codec (`ArduPlaneMode`); names as pymavlink's `mode_mapping_apm`
#: (what MAVProxy prints and accepts in `mode NAME`).
PlaneMode = ArduPlaneMode


# ArduPlane's base_mode() groups (GCS_MAVLink_Plane.cpp), by Mode::Number, for every
# fixed-wing and Q mode; a build with HAL_QUADPLANE_ENABLED (SITL and most boards).
_MANUAL_INPUT_MODES = frozenset({0, 3, 4, 23})  # MANUAL, TRAINING, ACRO, QACRO
_STABILIZE_MODES = frozenset({2, 5, 6, 7, 8, 17, 18, 19, 20, 22})  # STABILIZE..QAUTOTUNE, CRUISE
_GUIDED_MODES = frozenset({1, 10, 11, 12, 13, 14, 15, 21, 24, 25, 26})  # CIRCLE, AUTO, RTL, ...
_INITIALISING = int(PlaneMode.INITIALISING)
_TRAINING = 3


class ArduPlaneLike(Protocol):
    """The autopilot API `dispatch` drives, as sim_bridge/arduplane.py `ArduPlaneAutopilot`
    has it: t_s the run's clock (s); angles rad, heights local ENU h (m above the
    origin/home), headings deg clockwise from north, airspeed m/s, throttle percent; the
    keyword-only arguments carry ArduPlane's optional command parameters (param3/param4).
    Every command returns whether the autopilot took it (its own checks: mode, envelope)."""

    @property
    def mode(self) -> int: ...

    @property
    def armed(self) -> bool: ...

    @property
    def counters(self) -> Mapping[str, int]: ...

    def set_mode(self, mode: int, t_s: float) -> tuple[bool, str]: ...

    def attitude_target(
        self, t_s: float, roll_rad: float | None, pitch_rad: float | None, throttle_pct: float | None
    ) -> bool: ...

    def change_speed(self, t_s: float, airspeed_mps: float, *, accel_mps2: float | None = None) -> bool:
        """accel_mps2: the slew (None = at once; ArduPlane's param3, 0 = maximum)."""
        ...

    def change_altitude(self, t_s: float, h_m: float, *, rate_mps: float | None = None) -> bool:
        """rate_mps: climb/sink rate of the demand (None = at once; param3, 0 = maximum)."""
        ...

    def change_heading(self, t_s: float, heading_deg: float, *, heading_type: str = "heading",
                       accel_limit_mps2: float | None = None) -> bool:
        """heading_type "heading" (nose) or "course" (ground track); accel_limit_mps2: the
        lateral acceleration that limits the bank (param3; None = the autopilot's own)."""
        ...

    def guided_point(self, t_s: float, x_m: float, y_m: float, h_m: float | None = None, *,
                     radius_m: float | None = None) -> bool:
        """radius_m: loiter radius (m, < 0 counter-clockwise; None = WP_LOITER_RAD)."""
        ...

    def params(self) -> dict[str, float]: ...


# ---------------------------------------------------------------- vehicle -> GCS


def plane_base_mode(mode: int, *, armed: bool, stick_mixing: bool = True) -> int:
    """ArduPlane's HEARTBEAT base_mode (GCS_MAVLink_Plane.cpp `base_mode()`):
    MANUAL_INPUT for MANUAL/TRAINING/ACRO, STABILIZE for the FBW-like modes,
    GUIDED | STABILIZE for AUTO, RTL, LOITER, GUIDED, CIRCLE and the other navigating
    modes, nothing for INITIALISING; then STABILIZE in every mode but TRAINING (the
    `!training_manual_pitch || !training_manual_roll` test is true outside TRAINING),
    MANUAL_INPUT in every mode but INITIALISING when stick mixing is on (STICK_MIXING
    default 1), SAFETY_ARMED when armed and not INITIALISING, and always
    CUSTOM_MODE_ENABLED. GUIDED armed: 217 (0xD9); LOITER disarmed: 89."""
    f = mavlink2
    if mode in _MANUAL_INPUT_MODES:
        base = f.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    elif mode in _STABILIZE_MODES:
        base = f.MAV_MODE_FLAG_STABILIZE_ENABLED
    elif mode in _GUIDED_MODES:
        base = f.MAV_MODE_FLAG_GUIDED_ENABLED | f.MAV_MODE_FLAG_STABILIZE_ENABLED
    else:
        base = 0
    if mode != _TRAINING:
        base |= f.MAV_MODE_FLAG_STABILIZE_ENABLED
    if stick_mixing and mode != _INITIALISING:
        base |= f.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if armed and mode != _INITIALISING:
        base |= f.MAV_MODE_FLAG_SAFETY_ARMED
    return base | f.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def plane_system_status(mode: int, *, failsafe: bool = False, crashed: bool = False,
                        flying: bool = True) -> int:
    """ArduPlane's MAV_STATE (`vehicle_system_status()`): CALIBRATING in INITIALISING,
    CRITICAL in a failsafe, EMERGENCY when crashed, ACTIVE when flying, else STANDBY."""
    if mode == _INITIALISING:
        return mavlink2.MAV_STATE_CALIBRATING
    if failsafe:
        return mavlink2.MAV_STATE_CRITICAL
    if crashed:
        return mavlink2.MAV_STATE_EMERGENCY
    return mavlink2.MAV_STATE_ACTIVE if flying else mavlink2.MAV_STATE_STANDBY


def build_plane_heartbeat(mode: int, *, armed: bool, failsafe: bool = False, crashed: bool = False,
                          flying: bool = True, stick_mixing: bool = True) -> MAVLinkMessage:
    """An ArduPlane HEARTBEAT: MAV_TYPE_FIXED_WING, MAV_AUTOPILOT_ARDUPILOTMEGA, base_mode as
    `plane_base_mode`, custom_mode = the Mode::Number, system_status as
    `plane_system_status`. A GCS names the mode from ArduPlane's table (15 = GUIDED)."""
    mode = int(mode)
    if not 0 <= mode <= 0xFFFF_FFFF:
        raise _fail("HEARTBEAT", "custom_mode", f"{mode} is not a uint32")
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_FIXED_WING,
        mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
        plane_base_mode(mode, armed=armed, stick_mixing=stick_mixing),
        mode,
        plane_system_status(mode, failsafe=failsafe, crashed=crashed, flying=flying),
        3,
    )


#: The sensors the stand-in reports (its sensor models and the plant's point-mass
#: attitude): gyro, accel, mag, baro, airspeed (differential pressure), GPS, AHRS; the
#: geofence (onboard, brief "Degraded modes"); the controllers ArduPlane lists in
#: MAVLINK_SENSOR_PRESENT_DEFAULT; motor outputs. No RC receiver (MAVProxy would say
#: "RC fail"), no battery.
PLANE_SENSORS_PRESENT = (
    mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink2.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
    | mavlink2.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink2.MAV_SYS_STATUS_AHRS
    | mavlink2.MAV_SYS_STATUS_GEOFENCE
    | mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink2.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink2.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)
_CONTROL_BITS = (
    mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink2.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink2.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
)
_RATE_ATT = mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | mavlink2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION


def _mode_control_bits(mode: int) -> int:
    """The controller bits ArduPlane enables in a mode (update_sensor_status_flags)."""
    if mode in _GUIDED_MODES:
        return _CONTROL_BITS
    if mode in _STABILIZE_MODES or mode == 4:  # ACRO: rate control only
        return _RATE_ATT if mode != 4 else mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    return 0  # MANUAL, TRAINING (with manual axes), INITIALISING


def build_plane_sys_status(mode: int, *, inside_fence: bool, gps_healthy: bool = True,
                           fence_enabled: bool = True, load_permille: int = 0) -> MAVLinkMessage:
    """ArduPlane's SYS_STATUS for the stand-in: present = PLANE_SENSORS_PRESENT; enabled =
    the sensors, the motor outputs (no safety switch), GEOFENCE when fence_enabled, and
    the controllers of `mode`; health = present (the controllers only while enabled), less
    GPS without a 3D fix and less GEOFENCE while breached (inside_fence False); GEOFENCE
    stays healthy when the fence is disabled, as in ArduPlane ("GEOFENCE always defaults
    to healthy"), or MAVProxy would announce a breach. A GCS (MAVProxy's fence module) reads
    the GEOFENCE health bit: present-and-healthy is "fence OK", health without it is
    "fence breach". No battery (voltage UINT16_MAX, current -1, remaining -1), no
    errors_count (MAVProxy reports any as a "Critical failure")."""
    sensors = PLANE_SENSORS_PRESENT & ~(_CONTROL_BITS | mavlink2.MAV_SYS_STATUS_GEOFENCE)
    enabled = sensors | _mode_control_bits(int(mode))
    if fence_enabled:
        enabled |= mavlink2.MAV_SYS_STATUS_GEOFENCE
    # ArduPlane reports the controllers healthy even while not enabled; here they are
    # healthy while enabled, so that health stays within enabled (codec.sensor_bits_consistent)
    health = (PLANE_SENSORS_PRESENT & ~_CONTROL_BITS) | (enabled & _CONTROL_BITS)
    if not gps_healthy:
        health &= ~mavlink2.MAV_SYS_STATUS_SENSOR_GPS
    if not inside_fence:
        health &= ~mavlink2.MAV_SYS_STATUS_GEOFENCE
    if not 0 <= load_permille <= 1000:
        raise _fail("SYS_STATUS", "load", f"{load_permille} outside 0..1000")
    return mavlink2.MAVLink_sys_status_message(
        PLANE_SENSORS_PRESENT, enabled, health, int(load_permille),
        _UINT16_MAX, -1, -1, 0, 0, 0, 0, 0, 0,
    )  # fmt: skip


# ---------------------------------------------------------------- decoders


@dataclass(frozen=True, slots=True)
class AttitudeCommand:
    """SET_ATTITUDE_TARGET as ArduPlane reads it: each angle (rad) from the quaternion's
    Euler angles, or None where ArduPlane leaves that axis to its own navigation;
    throttle_pct = thrust * 100, or None when the throttle bit says ignore. yaw_rad is
    decoded as ArduPlane does (guided_state.forced_rpy_cd.z) but ModeGuided::update()
    never flies it; body rates are never used."""

    roll_rad: float | None
    pitch_rad: float | None
    yaw_rad: float | None
    throttle_pct: float | None


def _euler_from_quaternion(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) rad of q = (w, x, y, z) exactly as AP_Math quaternion.cpp:
    roll = atan2(2(q1 q2 + q3 q4), 1 - 2(q2^2 + q3^2)), pitch = safe_asin(2(q1 q3 - q4 q2)),
    yaw = atan2(2(q1 q4 + q2 q3), 1 - 2(q3^2 + q4^2)); no normalisation (ArduPlane does
    not check the norm)."""
    q1, q2, q3, q4 = q
    roll = math.atan2(2.0 * (q1 * q2 + q3 * q4), 1.0 - 2.0 * (q2 * q2 + q3 * q3))
    s = 2.0 * (q1 * q3 - q4 * q2)
    pitch = math.copysign(math.pi / 2, s) if abs(s) >= 1.0 else math.asin(s)  # safe_asin
    yaw = math.atan2(2.0 * (q1 * q4 + q2 * q3), 1.0 - 2.0 * (q3 * q3 + q4 * q4))
    return roll, pitch, yaw


def _as_int32_cd(angle_rad: float) -> float:
    """An angle as ArduPlane stores it: int32 centidegrees (Plane.h guided_state
    forced_rpy_cd = degrees(x) * 100, truncated toward zero), back in radians."""
    return math.radians(math.trunc(math.degrees(angle_rad) * 100.0) / 100.0)


def decode_set_attitude_target(msg: Any) -> AttitudeCommand:
    """SET_ATTITUDE_TARGET -> AttitudeCommand, as handle_set_attitude_target():
    m = type_mask ^ 0xFF (a set bit now means "use"), a = m & 0b1000_0111 (attitude and
    the three body-rate bits);
    roll from q if (a & 0b1000_0001) or a == 0b1000_0000, pitch if (a & 0b1000_0010) or
    a == 0b1000_0000, yaw if (a & 0b1000_0100) or a == 0b1000_0000; throttle = thrust * 100
    if m & 0b0100_0000. So a rate bit that is NOT ignored selects its angle: type_mask 128
    (attitude ignored, rates used, the rates+thrust message) forces roll = pitch = yaw
    from the quaternion, i.e. 0 with the identity quaternion; type_mask 7 (rates ignored)
    flies the full attitude. Non-finite q or thrust: MavlinkError (ArduPlane would fly a
    NaN; the stand-in refuses)."""
    t = "SET_ATTITUDE_TARGET"
    _expect_type(msg, t)
    q = tuple(float(v) for v in msg.q)
    if len(q) != 4:
        raise _fail(t, "q", f"{len(q)} elements, not 4")
    _finite(t, q_w=q[0], q_x=q[1], q_y=q[2], q_z=q[3], thrust=float(msg.thrust))
    mask = (int(msg.type_mask) & 0xFF) ^ 0xFF
    att = mask & 0b1000_0111
    every = att == 0b1000_0000
    roll, pitch, yaw = _euler_from_quaternion(q)  # type: ignore[arg-type]
    return AttitudeCommand(
        roll_rad=_as_int32_cd(roll) if (att & 0b1000_0001 or every) else None,
        pitch_rad=_as_int32_cd(pitch) if (att & 0b1000_0010 or every) else None,
        yaw_rad=_as_int32_cd(yaw) if (att & 0b1000_0100 or every) else None,
        throttle_pct=float(msg.thrust) * 100.0 if mask & 0b0100_0000 else None,
    )


@dataclass(frozen=True, slots=True)
class CommandInt:
    """A command as ArduPilot handles it: COMMAND_INT as received, or COMMAND_LONG
    converted as `convert_COMMAND_LONG_to_COMMAND_INT` (frame GLOBAL_RELATIVE_ALT; x, y =
    param5, param6, times 1e7 for a location command, NaN -> 0; z = param7).
    location_frame_unknown: a COMMAND_LONG location command with no assumed frame
    (`mav_frame_for_command_long` false): ArduPilot answers UNSUPPORTED."""

    command: int
    frame: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    from_long: bool = False
    location_frame_unknown: bool = False


# GCS_Common.cpp command_long_stores_location()
_LOCATION_COMMANDS = frozenset({
    mavlink2.MAV_CMD_DO_SET_HOME, mavlink2.MAV_CMD_DO_SET_ROI, mavlink2.MAV_CMD_DO_SET_ROI_LOCATION,
    mavlink2.MAV_CMD_DO_REPOSITION, mavlink2.MAV_CMD_EXTERNAL_POSITION_ESTIMATE,
    611,  # MAV_CMD_DO_SET_GLOBAL_ORIGIN (newer than pymavlink 2.4.50's common.xml)
})
# GCS_Common.cpp mav_frame_for_command_long()
_LONG_LOCATION_FRAMES = {
    mavlink2.MAV_CMD_FIXED_MAG_CAL_YAW: mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink2.MAV_CMD_DO_SET_ROI: mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink2.MAV_CMD_DO_SET_ROI_LOCATION: mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink2.MAV_CMD_DO_SET_HOME: mavlink2.MAV_FRAME_GLOBAL,
}
_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1


def _long_loc_param(value: float, stores_location: bool) -> int:
    """COMMAND_LONG param5/6 -> COMMAND_INT x/y (convert_COMMAND_LONG_loc_param): NaN -> 0,
    degrees * 1e7 for a location, else the value truncated (saturated to int32)."""
    if math.isnan(value):
        return 0
    v = value * 1e7 if stores_location else value
    if math.isinf(v):
        return _INT32_MAX if v > 0 else _INT32_MIN
    return max(_INT32_MIN, min(_INT32_MAX, math.trunc(v)))


def decode_command(msg: Any) -> CommandInt:
    """COMMAND_INT or COMMAND_LONG -> CommandInt (see CommandInt). MavlinkError for any
    other message type."""
    mtype = msg.get_type() if hasattr(msg, "get_type") else type(msg).__name__
    p = (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4))
    if mtype == "COMMAND_INT":
        return CommandInt(int(msg.command), int(msg.frame), *p, int(msg.x), int(msg.y), float(msg.z))
    if mtype == "COMMAND_LONG":
        cmd = int(msg.command)
        stores = cmd in _LOCATION_COMMANDS
        frame = _LONG_LOCATION_FRAMES.get(cmd) if stores else mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT
        return CommandInt(
            cmd, mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT if frame is None else frame, *p,
            _long_loc_param(float(msg.param5), stores), _long_loc_param(float(msg.param6), stores),
            float(msg.param7), from_long=True, location_frame_unknown=stores and frame is None,
        )
    raise _fail("COMMAND_INT", "mavpackettype", f"expected COMMAND_INT or COMMAND_LONG, got {mtype}")


_ABSOLUTE_FRAMES = frozenset({mavlink2.MAV_FRAME_GLOBAL, mavlink2.MAV_FRAME_GLOBAL_INT})
_RELATIVE_FRAMES = frozenset({mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
_TERRAIN_FRAMES = frozenset({mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})


def _alt_cm(alt_m: float) -> int:
    """Location's int32 centimetres (ArduPilot `int32_t(alt * 100)`: truncation)."""
    return math.trunc(alt_m * 100.0)


def frame_alt_to_h_m(frame: int, alt_m: float, origin: GeodeticOrigin) -> float | None:
    """An altitude in MAV_FRAME `frame` -> local ENU h (m), as ArduPlane's
    `mavlink_coordinate_frame_to_location_alt_frame` maps frames: GLOBAL(_INT) is MSL
    (h = alt - origin.alt_m), GLOBAL_RELATIVE_ALT(_INT) is above home (h = alt; home is
    the origin). The altitude is first truncated to whole cm, as Location stores it.
    None for every other frame (ArduPlane DENIES them), and for the terrain frames, which
    ArduPlane takes as above terrain: zenflock has no terrain model, so they are refused."""
    if frame in _ABSOLUTE_FRAMES:
        return _alt_cm(alt_m) / 100.0 - origin.alt_m
    if frame in _RELATIVE_FRAMES:
        return _alt_cm(alt_m) / 100.0
    return None


@dataclass(frozen=True, slots=True)
class GuidedItem:
    """MISSION_ITEM_INT with current = 2 (guided waypoint) or 3 (altitude change only):
    the target in local ENU (m); x_m/y_m None for current = 3."""

    current: int
    x_m: float | None
    y_m: float | None
    h_m: float


class MissionItemRefusedError(MavlinkError):
    """A guided MISSION_ITEM_INT that AP_Mission refuses: `result` is the MAV_MISSION_RESULT
    it answers, `field` the offending field."""

    def __init__(self, result: int, field: str, reason: str) -> None:
        super().__init__(field, reason, schema="MISSION_ITEM_INT")
        self.result = result


def decode_guided_mission_item(msg: Any, origin: GeodeticOrigin) -> GuidedItem:
    """MISSION_ITEM_INT (mission_type MISSION, current 2 or 3) -> GuidedItem, with
    AP_Mission's checks: lat outside +-90 deg -> MAV_MISSION_INVALID_PARAM5_X, lon outside
    +-180 -> INVALID_PARAM6_Y, z NaN or |z| >= 83 km -> INVALID_PARAM7, frame other than
    MISSION / GLOBAL(_INT) (MSL) / GLOBAL_RELATIVE_ALT(_INT) -> UNSUPPORTED_FRAME (terrain
    frames too: no terrain model), a command other than MAV_CMD_NAV_WAYPOINT ->
    MAV_MISSION_UNSUPPORTED (the stand-in's restriction; MAVProxy's `guided` sends
    NAV_WAYPOINT). These raise MissionItemRefusedError; a message that is not such an item
    raises MavlinkError."""
    t = "MISSION_ITEM_INT"
    _expect_type(msg, t)
    current = int(msg.current)
    if current not in (2, 3) or int(getattr(msg, "mission_type", 0)) != mavlink2.MAV_MISSION_TYPE_MISSION:
        raise _fail(t, "current", f"{current} (mission_type {getattr(msg, 'mission_type', 0)}) is not a guided item")
    x, y, z, frame = int(msg.x), int(msg.y), float(msg.z), int(msg.frame)
    if int(msg.command) != mavlink2.MAV_CMD_NAV_WAYPOINT:
        raise MissionItemRefusedError(mavlink2.MAV_MISSION_UNSUPPORTED, "command", f"command {msg.command} is not NAV_WAYPOINT")
    if not -_LAT_MAX_E7 <= x <= _LAT_MAX_E7:
        raise MissionItemRefusedError(mavlink2.MAV_MISSION_INVALID_PARAM5_X, "x", f"latitude {x} out of range")
    if not -_LON_MAX_E7 <= y <= _LON_MAX_E7:
        raise MissionItemRefusedError(mavlink2.MAV_MISSION_INVALID_PARAM6_Y, "y", f"longitude {y} out of range")
    if math.isnan(z) or abs(z) >= _LOCATION_ALT_MAX_M:
        raise MissionItemRefusedError(mavlink2.MAV_MISSION_INVALID_PARAM7, "z", f"altitude {z} out of range")
    if frame == mavlink2.MAV_FRAME_MISSION:
        frame = mavlink2.MAV_FRAME_GLOBAL
    h = frame_alt_to_h_m(frame, z, origin)
    if h is None:
        raise MissionItemRefusedError(mavlink2.MAV_MISSION_UNSUPPORTED_FRAME, "frame", f"frame {frame}")
    if current == 3:
        return GuidedItem(current=3, x_m=None, y_m=None, h_m=h)
    xm, ym, _ = origin.geodetic_to_local(x * 1e-7, y * 1e-7, 0.0)
    return GuidedItem(current=2, x_m=xm, y_m=ym, h_m=h)


# ---------------------------------------------------------------- replies


def command_ack(command: int, result: int, msg: Any) -> MAVLinkMessage:
    """COMMAND_ACK to the sender of msg (target = its system and component), progress 0."""
    return mavlink2.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())


def mission_ack(result: int, msg: Any, mission_type: int = mavlink2.MAV_MISSION_TYPE_MISSION) -> MAVLinkMessage:
    """MISSION_ACK to the sender of msg."""
    return mavlink2.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), result, mission_type)


# ---------------------------------------------------------------- dispatch

#: Commands `dispatch` executes (COMMAND_INT or COMMAND_LONG); every other command is
#: answered MAV_RESULT_UNSUPPORTED by it (a link serves its own REQUEST_MESSAGE etc. first).
DISPATCH_COMMANDS = frozenset({
    mavlink2.MAV_CMD_DO_SET_MODE,
    mavlink2.MAV_CMD_DO_REPOSITION,
    mavlink2.MAV_CMD_GUIDED_CHANGE_SPEED,
    mavlink2.MAV_CMD_GUIDED_CHANGE_ALTITUDE,
    mavlink2.MAV_CMD_GUIDED_CHANGE_HEADING,
    mavlink2.MAV_CMD_NAV_LOITER_UNLIM,
    mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH,
})
#: Message types `dispatch` handles.
DISPATCH_MESSAGES = frozenset({"SET_ATTITUDE_TARGET", "COMMAND_INT", "COMMAND_LONG", "MISSION_ITEM_INT", "SET_MODE"})

#: What `dispatch` counts (each also as "<what>:<reason>"): accepted, malformed (no
#: reply), not_guided, bad_frame, bad_altitude, bad_param, refused (the autopilot said
#: no), unsupported, ignored (a message type dispatch does not handle).
DISPATCH_COUNTERS = ("accepted", "malformed", "not_guided", "bad_frame", "bad_altitude", "bad_param",
                     "refused", "unsupported", "ignored")


def command_name(command: int) -> str:
    """MAV_CMD name without its prefix ("GUIDED_CHANGE_ALTITUDE"), or the number."""
    e = mavlink2.enums.get("MAV_CMD", {}).get(command)
    return e.name.removeprefix("MAV_CMD_") if e is not None else str(command)


def _optional(value: float) -> float | None:
    """An optional float command parameter: NaN = not given."""
    return None if math.isnan(value) else value


def _is_equal(a: float, b: float) -> bool:
    return abs(a - b) < _FLT_EPSILON


class _Outcome:
    """Collects the counted outcome of one message."""

    __slots__ = ("counters", "what")

    def __init__(self, counters: collections.Counter[str], what: str) -> None:
        self.counters = counters
        self.what = what

    def count(self, reason: str) -> None:
        self.counters[reason] += 1
        self.counters[f"{self.what}:{reason}"] += 1


def _guided(ap: ArduPlaneLike) -> bool:
    return int(ap.mode) == PlaneMode.GUIDED


def _set_mode_result(ap: ArduPlaneLike, base_mode: float, custom_mode: float, t_s: float,
                     out: _Outcome) -> int:
    """GCS_Common.cpp _set_mode_common(): CUSTOM_MODE_ENABLED in base_mode -> set_mode
    (ACCEPTED, else FAILED); the safety-switch form (base_mode == DECODE_POSITION_SAFETY)
    -> UNSUPPORTED (the stand-in has no safety switch; ArduPilot would act on it);
    anything else DENIED. A custom mode that is not a finite uint32 is DENIED
    (ArduPilot casts whatever float it gets)."""
    if not (math.isfinite(base_mode) and math.isfinite(custom_mode)):
        out.count("bad_param")
        return mavlink2.MAV_RESULT_DENIED
    base = int(base_mode) & 0xFF
    if base & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        if not 0 <= custom_mode <= 0xFFFF_FFFF:
            out.count("bad_param")
            return mavlink2.MAV_RESULT_DENIED
        ok, _reason = ap.set_mode(int(custom_mode), t_s)
        out.count("accepted" if ok else "refused")
        return mavlink2.MAV_RESULT_ACCEPTED if ok else mavlink2.MAV_RESULT_FAILED
    if base == mavlink2.MAV_MODE_FLAG_DECODE_POSITION_SAFETY:
        out.count("unsupported")
        return mavlink2.MAV_RESULT_UNSUPPORTED
    out.count("bad_param")
    return mavlink2.MAV_RESULT_DENIED


def _reposition(ap: ArduPlaneLike, c: CommandInt, origin: GeodeticOrigin, t_s: float, out: _Outcome) -> int:
    """handle_command_int_do_reposition(): lat/lon (x, y: 1e-7 deg) must be valid and not
    both 0 (Location::sanitize: "here" is DENIED), z (m in c.frame) not NaN nor beyond
    83 km, a relative altitude of 0 cm DENIED (sanitize again); frame as
    frame_alt_to_h_m, else DENIED; then only in GUIDED, or with
    MAV_DO_REPOSITION_FLAGS_CHANGE_MODE in param2 (mode set to GUIDED first), else FAILED.
    param3 > 0 is the loiter radius (m), param4 non-zero makes it counter-clockwise
    (radius_m < 0); without a radius the autopilot's default loiter (clockwise). The autopilot refusing the point -> DENIED (ArduPlane's remaining check is the fence:
    DENIED); refusing the mode change -> FAILED (ArduPlane would ignore it)."""
    if not (-_LAT_MAX_E7 <= c.x <= _LAT_MAX_E7 and -_LON_MAX_E7 <= c.y <= _LON_MAX_E7):
        out.count("bad_param")
        return mavlink2.MAV_RESULT_DENIED
    if math.isnan(c.z) or abs(c.z) > _LOCATION_ALT_MAX_M:
        out.count("bad_altitude")
        return mavlink2.MAV_RESULT_DENIED
    h = frame_alt_to_h_m(c.frame, c.z, origin)
    if h is None:
        out.count("bad_frame")
        return mavlink2.MAV_RESULT_DENIED
    if c.x == 0 and c.y == 0:
        out.count("bad_param")
        return mavlink2.MAV_RESULT_DENIED
    if c.frame in _RELATIVE_FRAMES and _alt_cm(c.z) == 0:
        out.count("bad_altitude")
        return mavlink2.MAV_RESULT_DENIED
    change_mode = math.isfinite(c.param2) and int(c.param2) & mavlink2.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
    if not change_mode and not _guided(ap):
        out.count("not_guided")
        return mavlink2.MAV_RESULT_FAILED
    if not _guided(ap):
        ok, _reason = ap.set_mode(int(PlaneMode.GUIDED), t_s)
        if not ok:
            out.count("refused")
            return mavlink2.MAV_RESULT_FAILED
    x_m, y_m, _ = origin.geodetic_to_local(c.x * 1e-7, c.y * 1e-7, 0.0)
    ccw = math.isfinite(c.param4) and c.param4 != 0.0  # ArduPlane: NaN or 0 = clockwise
    radius = c.param3 if math.isfinite(c.param3) and c.param3 > 0.0 else None
    if not ap.guided_point(t_s, x_m, y_m, h, radius_m=None if radius is None else (-radius if ccw else radius)):
        out.count("refused")
        return mavlink2.MAV_RESULT_DENIED
    out.count("accepted")
    return mavlink2.MAV_RESULT_ACCEPTED


def _guided_slew(ap: ArduPlaneLike, c: CommandInt, origin: GeodeticOrigin, t_s: float, out: _Outcome) -> int:
    """handle_command_int_guided_slew_commands(): only in GUIDED (else FAILED).
    CHANGE_SPEED: param1 must be SPEED_TYPE_AIRSPEED (else DENIED), param2 the airspeed
    (m/s; the envelope is the autopilot's: refused -> FAILED), param3 the acceleration
    (m/s^2, 0 = maximum). CHANGE_ALTITUDE: z (m in c.frame) must not be -1 (the default)
    nor 0 ("dangerous") -> DENIED, frame as frame_alt_to_h_m else DENIED, param3 the
    climb rate (m/s, 0 = maximum); refused -> FAILED. CHANGE_HEADING: param2 in [0, 360)
    else DENIED; param1 HEADING_TYPE_HEADING (nose) or _COURSE_OVER_GROUND (track) -> hold
    param2 with param3 as the lateral-acceleration limit (m/s^2); HEADING_TYPE_DEFAULT
    (ArduPlane: release the heading, ACCEPTED) -> UNSUPPORTED, as the autopilot API has no
    release; any other type DENIED. A NaN param3 counts as not given."""
    if not _guided(ap):
        out.count("not_guided")
        return mavlink2.MAV_RESULT_FAILED
    if c.command == mavlink2.MAV_CMD_GUIDED_CHANGE_SPEED:
        if not math.isfinite(c.param1) or int(c.param1) != mavlink2.SPEED_TYPE_AIRSPEED:
            out.count("bad_param")
            return mavlink2.MAV_RESULT_DENIED
        if not math.isfinite(c.param2):
            out.count("bad_param")
            return mavlink2.MAV_RESULT_DENIED
        ok = ap.change_speed(t_s, c.param2, accel_mps2=_optional(c.param3))
    elif c.command == mavlink2.MAV_CMD_GUIDED_CHANGE_ALTITUDE:
        if math.isnan(c.z) or _is_equal(c.z, -1.0) or _is_equal(c.z, 0.0):
            out.count("bad_altitude")
            return mavlink2.MAV_RESULT_DENIED
        h = frame_alt_to_h_m(c.frame, c.z, origin)
        if h is None or not math.isfinite(h):
            out.count("bad_frame" if h is None else "bad_altitude")
            return mavlink2.MAV_RESULT_DENIED
        ok = ap.change_altitude(t_s, h, rate_mps=_optional(c.param3))
    else:  # MAV_CMD_GUIDED_CHANGE_HEADING
        if not (math.isfinite(c.param2) and 0.0 <= c.param2 < 360.0):
            out.count("bad_param")
            return mavlink2.MAV_RESULT_DENIED
        kind = int(c.param1) if math.isfinite(c.param1) else -1
        if kind == mavlink2.HEADING_TYPE_DEFAULT:
            # ArduPlane: GUIDED_HEADING_NONE (back to guided navigation), ACCEPTED; the
            # autopilot API has no release, so the stand-in says so instead of pretending
            out.count("unsupported")
            return mavlink2.MAV_RESULT_UNSUPPORTED
        if kind not in (mavlink2.HEADING_TYPE_COURSE_OVER_GROUND, mavlink2.HEADING_TYPE_HEADING):
            out.count("bad_param")
            return mavlink2.MAV_RESULT_DENIED
        ok = ap.change_heading(t_s, c.param2,
                               heading_type="course" if kind == mavlink2.HEADING_TYPE_COURSE_OVER_GROUND else "heading",
                               accel_limit_mps2=_optional(c.param3))
    out.count("accepted" if ok else "refused")
    return mavlink2.MAV_RESULT_ACCEPTED if ok else mavlink2.MAV_RESULT_FAILED


def _command(ap: ArduPlaneLike, c: CommandInt, origin: GeodeticOrigin, t_s: float, out: _Outcome) -> int:
    if c.location_frame_unknown:  # try_command_long_as_command_int()
        out.count("unsupported")
        return mavlink2.MAV_RESULT_UNSUPPORTED
    if c.command == mavlink2.MAV_CMD_DO_SET_MODE:
        return _set_mode_result(ap, c.param1, c.param2, t_s, out)
    if c.command == mavlink2.MAV_CMD_DO_REPOSITION:
        return _reposition(ap, c, origin, t_s, out)
    if c.command in (mavlink2.MAV_CMD_GUIDED_CHANGE_SPEED, mavlink2.MAV_CMD_GUIDED_CHANGE_ALTITUDE,
                     mavlink2.MAV_CMD_GUIDED_CHANGE_HEADING):
        return _guided_slew(ap, c, origin, t_s, out)
    if c.command in (mavlink2.MAV_CMD_NAV_LOITER_UNLIM, mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH):
        # handle_command_int_packet(): set_mode(LOITER / RTL) and ACCEPTED (ArduPlane does
        # not look at set_mode's result; the stand-in answers FAILED when it is refused)
        mode = PlaneMode.LOITER if c.command == mavlink2.MAV_CMD_NAV_LOITER_UNLIM else PlaneMode.RTL
        ok, _reason = ap.set_mode(int(mode), t_s)
        out.count("accepted" if ok else "refused")
        return mavlink2.MAV_RESULT_ACCEPTED if ok else mavlink2.MAV_RESULT_FAILED
    out.count("unsupported")
    return mavlink2.MAV_RESULT_UNSUPPORTED


def _mission_item(ap: ArduPlaneLike, msg: Any, origin: GeodeticOrigin, t_s: float,
                  counters: collections.Counter[str]) -> list[MAVLinkMessage]:
    """handle_mission_item() for current = 2 / 3: MISSION_ACK ACCEPTED, or AP_Mission's
    refusal (decode_guided_mission_item), or MAV_MISSION_ERROR when not in GUIDED
    (current 2: Mode::handle_guided_request is false outside GUIDED) or when the
    autopilot refuses. current = 3 (handle_change_alt_request, any mode in ArduPlane)
    goes to change_altitude. Other items (a mission upload): MAV_MISSION_ERROR, as
    ArduPilot answers an item it did not ask for."""
    out = _Outcome(counters, "MISSION_ITEM_INT")
    if int(getattr(msg, "mission_type", 0)) != mavlink2.MAV_MISSION_TYPE_MISSION or int(msg.current) not in (2, 3):
        out.count("unsupported")
        return [mission_ack(mavlink2.MAV_MISSION_ERROR, msg, int(getattr(msg, "mission_type", 0)))]
    try:
        item = decode_guided_mission_item(msg, origin)
    except MissionItemRefusedError as exc:
        out.count("bad_frame" if exc.result == mavlink2.MAV_MISSION_UNSUPPORTED_FRAME
                  else "bad_altitude" if exc.result == mavlink2.MAV_MISSION_INVALID_PARAM7
                  else "unsupported" if exc.result == mavlink2.MAV_MISSION_UNSUPPORTED else "bad_param")
        return [mission_ack(exc.result, msg)]
    if item.current == 3:
        ok = ap.change_altitude(t_s, item.h_m)
    elif not _guided(ap):
        out.count("not_guided")
        return [mission_ack(mavlink2.MAV_MISSION_ERROR, msg)]
    else:
        assert item.x_m is not None and item.y_m is not None
        ok = ap.guided_point(t_s, item.x_m, item.y_m, item.h_m)
    out.count("accepted" if ok else "refused")
    return [mission_ack(mavlink2.MAV_MISSION_ACCEPTED if ok else mavlink2.MAV_MISSION_ERROR, msg)]


def dispatch(msg: Any, autopilot: ArduPlaneLike, origin: GeodeticOrigin, t_s: float, *,
             counters: collections.Counter[str]) -> list[MAVLinkMessage]:
    """Route one received message to `autopilot` as ArduPlane would and return the replies
    (to be sent as the vehicle, to the sender):
    - SET_ATTITUDE_TARGET: only in GUIDED (ArduPlane returns silently otherwise),
      decode_set_attitude_target -> attitude_target(t_s, roll, pitch, throttle); no reply
      (ArduPlane sends none).
    - COMMAND_INT / COMMAND_LONG: DISPATCH_COMMANDS as documented on the helpers above,
      every other command COMMAND_ACK UNSUPPORTED; always one COMMAND_ACK.
    - SET_MODE (the message): as DO_SET_MODE, acked as command 11 (MAVLINK_MSG_ID_SET_MODE).
    - MISSION_ITEM_INT with current 2 / 3: one MISSION_ACK.
    The caller routes by target_system / target_component. Outcomes are counted in
    `counters` (DISPATCH_COUNTERS). A malformed message (wrong fields, undecodable) is
    counted "malformed" and answered with nothing; it never raises. Errors raised by the
    autopilot itself propagate (they are bugs of the autopilot, not of the input)."""
    mtype = msg.get_type() if hasattr(msg, "get_type") else type(msg).__name__
    if mtype not in DISPATCH_MESSAGES:
        _Outcome(counters, mtype).count("ignored")
        return []
    if mtype == "SET_ATTITUDE_TARGET":
        out = _Outcome(counters, mtype)
        try:
            att = decode_set_attitude_target(msg)
        except (MavlinkError, AttributeError, TypeError, ValueError):
            out.count("malformed")
            return []
        if not _guided(autopilot):
            out.count("not_guided")
            return []
        ok = autopilot.attitude_target(t_s, att.roll_rad, att.pitch_rad, att.throttle_pct)
        out.count("accepted" if ok else "refused")
        return []
    if mtype == "MISSION_ITEM_INT":
        try:
            int(msg.current), int(msg.x), int(msg.y), float(msg.z), int(msg.frame), int(msg.command)
            msg.get_srcSystem(), msg.get_srcComponent()
        except (AttributeError, TypeError, ValueError):
            _Outcome(counters, mtype).count("malformed")
            return []
        return _mission_item(autopilot, msg, origin, t_s, counters)
    if mtype == "SET_MODE":
        out = _Outcome(counters, "SET_MODE")
        try:
            base, custom = float(msg.base_mode), float(msg.custom_mode)
            msg.get_srcSystem(), msg.get_srcComponent()
        except (AttributeError, TypeError, ValueError):
            out.count("malformed")
            return []
        result = _set_mode_result(autopilot, base, custom, t_s, out)
        return [command_ack(mavlink2.MAVLINK_MSG_ID_SET_MODE, result, msg)]
    try:
        c = decode_command(msg)
        msg.get_srcSystem(), msg.get_srcComponent()
    except (MavlinkError, AttributeError, TypeError, ValueError, OverflowError):
        _Outcome(counters, mtype).count("malformed")
        return []
    out = _Outcome(counters, command_name(c.command))
    return [command_ack(c.command, _command(autopilot, c, origin, t_s, out), msg)]


def counted(counters: Mapping[str, int], reasons: Iterable[str] = DISPATCH_COUNTERS) -> dict[str, int]:
    """The totals of `counters` by reason (tests, status reports)."""
    return {r: int(counters.get(r, 0)) for r in reasons}
