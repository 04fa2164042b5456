"""Pure build/parse between zenflock's types and MAVLink 2 messages (pymavlink `common`).

Frames: zenflock values are local ENU metres (x east, y north, h up), heading degrees
clockwise from north; MAVLink carries NED (north, east, down), yaw in radians and
geodetic WGS-84 positions (through `zenflock.frames.GeodeticOrigin`). Times: the run's
clock (sim time in lockstep) travels in `time_boot_ms` (ms, rounded) or `time_usec` (us),
so a receiver gets back the stamp the sender meant. No I/O here: builders return message
objects, `pack()` turns one into bytes, `decode()` turns a datagram back into messages.

Noise figures that MAVLink has no field for (baro, heading and airspeed sigma, GPS speed
accuracy, the traffic broadcast's accuracies) are the receiver's configuration
(`zenflock.params.SensorParams`) and are passed to the parse functions, as an estimator
takes its R from parameters.

Two autopilot profiles share this module. The point-mass stand-in ("stand-in") takes
acceleration setpoints (SET_POSITION_TARGET_LOCAL_NED) and sends HIL_GPS, ALTITUDE,
ATTITUDE and VFR_HUD. A real ArduPlane ("arduplane") takes SET_ATTITUDE_TARGET in GUIDED
(roll, pitch, yaw from the quaternion's Euler angles, throttle = 100 thrust: type_mask
TYPE_MASK_ATTITUDE_THRUST) and sends what it streams on request (MAV_CMD_SET_MESSAGE_INTERVAL):
GPS_RAW_INT, GLOBAL_POSITION_INT, ATTITUDE, VFR_HUD, with a HEARTBEAT of
MAV_AUTOPILOT_ARDUPILOTMEGA whose custom_mode is the ArduPlane mode (`ArduPlaneMode`).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from onboard.core.measurements import (
    AirspeedMeas,
    BaroAltitude,
    GpsFix,
    HeadingMeas,
    TrafficReport,
)
from onboard.core.output_profile import AttitudeTarget
from onboard.core.types import AccelSetpoint, KinematicState
from zenflock.errors import SchemaError
from zenflock.frames import (
    GeodeticOrigin,
    course_deg_from_enu_velocity,
    enu_to_ned,
    heading_deg_to_yaw_rad,
    ned_to_enu,
    yaw_rad_to_heading_deg,
)
from zenflock.mav.ports import COMP_AUTOPILOT

MAVLinkMessage = mavlink2.MAVLink_message

G_MPS2 = 9.80665

# POSITION_TARGET_TYPEMASK: position 1|2|4, velocity 8|16|32, yaw 1024, yaw rate 2048
# ignored; acceleration (64|128|256) used; force (512) off.
TYPE_MASK_ACCEL_ONLY = 3135
# ATTITUDE_TARGET_TYPEMASK: the three body rates ignored (1|2|4 = 7); quaternion and thrust
# used. ArduPlane inverts it: attitude_mask = ~7 & 0b10000111 = 0b10000000, "all angles".
TYPE_MASK_ATTITUDE_THRUST = (
    mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
)
#: Largest deviation of a received quaternion's norm from 1 (float32 on the wire).
_QUAT_NORM_TOL = 1e-3

# The sensors the simulated autopilot reports in SYS_STATUS: present, enabled and healthy
# are kept the same set (MAVProxy's fence module says "fence breach" the first time a
# SYS_STATUS health field lacks the GEOFENCE bit: the ArduPlane identity,
# `ardupilot.build_plane_sys_status`, reports the fence present, enabled and healthy).
SYS_STATUS_SENSORS = (
    mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink2.MAV_SYS_STATUS_SENSOR_GPS
)

_UINT16_MAX = 65535
_UINT32_MAX = 2**32 - 1
_UINT64_MAX = 2**64 - 1
_FIX_OK_TYPES = (
    mavlink2.GPS_FIX_TYPE_3D_FIX,
    mavlink2.GPS_FIX_TYPE_DGPS,
    mavlink2.GPS_FIX_TYPE_RTK_FLOAT,
    mavlink2.GPS_FIX_TYPE_RTK_FIXED,
)


class MavlinkError(SchemaError):
    """A MAVLink message failed validation (wrong type, target, frame, mask, non-finite
    or out-of-range value); `schema` is the message type, `field` the offending field."""


class VehicleMode(IntEnum):
    """custom_mode of the bridge's HEARTBEAT (autopilot MAV_AUTOPILOT_GENERIC).

    BOOT: not flying setpoints yet; OFFBOARD: following the agent's setpoints;
    HOLD: failsafe, the agent link is lost and the autopilot holds heading, altitude and
    airspeed (system_status MAV_STATE_CRITICAL, so any GCS shows it).
    """

    BOOT = 0
    OFFBOARD = 1
    HOLD = 2


_MODE_BASE = {
    VehicleMode.BOOT: mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    VehicleMode.OFFBOARD: mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    | mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED,
    VehicleMode.HOLD: mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    | mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    | mavlink2.MAV_MODE_FLAG_AUTO_ENABLED,
}
_MODE_STATE = {
    VehicleMode.BOOT: mavlink2.MAV_STATE_STANDBY,
    VehicleMode.OFFBOARD: mavlink2.MAV_STATE_ACTIVE,
    VehicleMode.HOLD: mavlink2.MAV_STATE_CRITICAL,
}


class ArduPlaneMode(IntEnum):
    """custom_mode of an ArduPlane HEARTBEAT (MAV_AUTOPILOT_ARDUPILOTMEGA): ArduPlane's
    `Mode::Number` (ArduPlane/mode.h), every mode. SET_ATTITUDE_TARGET is obeyed only in
    GUIDED. (The autopilot side builds its heartbeat in `zenflock.mav.ardupilot`.)"""

    MANUAL = 0
    CIRCLE = 1
    STABILIZE = 2
    TRAINING = 3
    ACRO = 4
    FLY_BY_WIRE_A = 5
    FLY_BY_WIRE_B = 6
    CRUISE = 7
    AUTOTUNE = 8
    AUTO = 10
    RTL = 11
    LOITER = 12
    TAKEOFF = 13
    AVOID_ADSB = 14
    GUIDED = 15
    INITIALISING = 16
    QSTABILIZE = 17
    QHOVER = 18
    QLOITER = 19
    QLAND = 20
    QRTL = 21
    QAUTOTUNE = 22
    QACRO = 23
    THERMAL = 24
    LOITER_ALT_QLAND = 25


@dataclass(frozen=True, slots=True)
class HeartbeatInfo:
    """A parsed HEARTBEAT: MAV_TYPE, MAV_AUTOPILOT, base_mode flags, custom_mode,
    MAV_STATE."""

    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def vehicle_mode(self) -> VehicleMode | None:
        """The zenflock mode of a bridge heartbeat, None for any other sender."""
        if self.mav_type != mavlink2.MAV_TYPE_FIXED_WING:
            return None
        if self.autopilot != mavlink2.MAV_AUTOPILOT_GENERIC:
            return None
        if not self.base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        try:
            return VehicleMode(self.custom_mode)
        except ValueError:
            return None

    @property
    def is_onboard_controller(self) -> bool:
        return self.mav_type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER

    @property
    def is_arduplane(self) -> bool:
        """An ArduPilot fixed-wing autopilot (MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_TYPE_FIXED_WING)."""
        return (self.autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
                and self.mav_type == mavlink2.MAV_TYPE_FIXED_WING)

    @property
    def arduplane_mode(self) -> ArduPlaneMode | None:
        """The ArduPlane mode of an ArduPlane heartbeat, None for any other sender or an
        unknown mode number."""
        if not self.is_arduplane or not self.base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        try:
            return ArduPlaneMode(self.custom_mode)
        except ValueError:
            return None

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)


# ---------------------------------------------------------------- helpers


def _fail(msg_type: str, field: str, reason: str) -> MavlinkError:
    return MavlinkError(field, reason, schema=msg_type)


def _finite(msg_type: str, **values: float) -> None:
    for name, v in values.items():
        if not math.isfinite(v):
            raise _fail(msg_type, name, f"not finite: {v!r}")


def _int_in(msg_type: str, field: str, value: float, lo: int, hi: int) -> int:
    """Round value to the nearest int and check it fits the field's range."""
    if not math.isfinite(value):
        raise _fail(msg_type, field, f"not finite: {value!r}")
    i = round(value)
    if not lo <= i <= hi:
        raise _fail(msg_type, field, f"{i} outside {lo}..{hi}")
    return i


def _expect_type(msg: Any, msg_type: str) -> None:
    got = msg.get_type() if hasattr(msg, "get_type") else type(msg).__name__
    if got != msg_type:
        raise _fail(msg_type, "mavpackettype", f"expected {msg_type}, got {got}")


def time_boot_ms(stamp_s: float, *, msg_type: str = "time_boot_ms") -> int:
    """The run's clock (s) -> uint32 milliseconds, rounded."""
    return _int_in(msg_type, "time_boot_ms", stamp_s * 1000.0, 0, _UINT32_MAX)


def time_usec(stamp_s: float, *, msg_type: str = "time_usec") -> int:
    """The run's clock (s) -> uint64 microseconds, rounded."""
    return _int_in(msg_type, "time_usec", stamp_s * 1e6, 0, _UINT64_MAX)


def _check_target(msg: Any, msg_type: str, own_system: int, own_component: int) -> None:
    if msg.target_system != own_system:
        raise _fail(
            msg_type, "target_system", f"{msg.target_system} is not this vehicle ({own_system})"
        )
    if msg.target_component not in (own_component, 0):  # 0 = every component
        raise _fail(
            msg_type, "target_component", f"{msg.target_component} is not {own_component} (or 0)"
        )


# ---------------------------------------------------------------- wire helpers


class _NullFile:
    def write(self, buf: bytes) -> None:
        pass


def new_mavlink(system_id: int, component_id: int) -> mavlink2.MAVLink:
    """A MAVLink 2 protocol object that does no I/O (pack with it, parse into it)."""
    mav = mavlink2.MAVLink(_NullFile(), srcSystem=system_id, srcComponent=component_id)
    mav.robust_parsing = True
    return mav


def pack(msg: MAVLinkMessage, mav: mavlink2.MAVLink) -> bytes:
    """Serialise msg with mav's ids, sequence number and signing; advances mav.seq."""
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return buf


def decode(datagram: bytes, mav: mavlink2.MAVLink | None = None) -> list[MAVLinkMessage]:
    """Every complete message in one datagram (BAD_DATA items for garbage), never raises
    on malformed input. Uses a fresh parser unless mav is given."""
    mav = mav or new_mavlink(0, 0)
    try:
        return list(mav.parse_buffer(datagram) or [])
    except Exception as exc:  # malformed input must never escape
        return [mavlink2.MAVLink_bad_data(bytearray(datagram), str(exc))]


# ---------------------------------------------------------------- heartbeats


_F32 = struct.Struct("<f")


_FLOAT_FIELDS: dict[type, tuple[tuple[str, int], ...]] = {}


def as_received(msg: MAVLinkMessage) -> MAVLinkMessage:
    """A built message as its receiver decodes it, without packing: every `float` field
    (and float array) rounded to IEEE single precision as MAVLink's wire format carries
    it; integers, doubles and strings pass as built (the builders range-check them). The
    in-process harness sends its sensor data, broadcasts and setpoints through this, so
    its agents see the very numbers the agent processes get from pymavlink's unpack
    (tests/test_mav_as_received.py compares it with pack/decode), at a fraction of the
    cost and for any system id. In place (the rounding is idempotent: a message fed to
    several receivers is rounded once); returns `msg`."""
    cls = type(msg)
    fields = _FLOAT_FIELDS.get(cls)
    if fields is None:
        # fieldtypes follow fieldnames (declaration order), array_lengths the wire order
        lengths = dict(zip(msg.ordered_fieldnames, msg.array_lengths, strict=True))
        fields = _FLOAT_FIELDS[cls] = tuple(
            (name, lengths[name]) for name, ftype in zip(msg.fieldnames, msg.fieldtypes, strict=True)
            if ftype == "float")
    pack, unpack = _F32.pack, _F32.unpack
    for name, n in fields:
        v = getattr(msg, name)
        setattr(msg, name, [unpack(pack(x))[0] for x in v] if n else unpack(pack(v))[0])
    return msg


def build_agent_heartbeat(*, system_status: int = mavlink2.MAV_STATE_ACTIVE) -> MAVLinkMessage:
    """The agent's 1 Hz HEARTBEAT: MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID."""
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
        mavlink2.MAV_AUTOPILOT_INVALID,
        0,
        0,
        system_status,
        3,
    )


def build_vehicle_heartbeat(mode: VehicleMode) -> MAVLinkMessage:
    """The bridge's (component 1) HEARTBEAT: MAV_TYPE_FIXED_WING, MAV_AUTOPILOT_GENERIC,
    custom_mode = mode, base_mode/system_status telling normal from failsafe hold."""
    mode = VehicleMode(mode)
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_FIXED_WING,
        mavlink2.MAV_AUTOPILOT_GENERIC,
        _MODE_BASE[mode],
        int(mode),
        _MODE_STATE[mode],
        3,
    )


def parse_heartbeat(msg: Any) -> HeartbeatInfo:
    """Any HEARTBEAT: the bridge's (MAV_AUTOPILOT_GENERIC, `HeartbeatInfo.vehicle_mode`), an
    ArduPlane's (MAV_AUTOPILOT_ARDUPILOTMEGA, `HeartbeatInfo.arduplane_mode`), an agent's."""
    _expect_type(msg, "HEARTBEAT")
    return HeartbeatInfo(
        mav_type=msg.type,
        autopilot=msg.autopilot,
        base_mode=msg.base_mode,
        custom_mode=msg.custom_mode,
        system_status=msg.system_status,
    )


# ---------------------------------------------------------------- agent -> bridge


def build_accel_setpoint(
    sp: AccelSetpoint, *, target_system: int, target_component: int = COMP_AUTOPILOT
) -> MAVLinkMessage:
    """AccelSetpoint (ENU) -> SET_POSITION_TARGET_LOCAL_NED, acceleration only
    (type_mask 3135, MAV_FRAME_LOCAL_NED): afx = north = ay, afy = east = ax, afz = -ah."""
    t = "SET_POSITION_TARGET_LOCAL_NED"
    _finite(t, ax_mps2=sp.ax_mps2, ay_mps2=sp.ay_mps2, ah_mps2=sp.ah_mps2)
    an, ae, ad = enu_to_ned(sp.ax_mps2, sp.ay_mps2, sp.ah_mps2)
    return mavlink2.MAVLink_set_position_target_local_ned_message(
        time_boot_ms(sp.stamp_s, msg_type=t),
        target_system,
        target_component,
        mavlink2.MAV_FRAME_LOCAL_NED,
        TYPE_MASK_ACCEL_ONLY,
        0.0, 0.0, 0.0,
        0.0, 0.0, 0.0,
        an, ae, ad,
        0.0, 0.0,
    )  # fmt: skip


def parse_accel_setpoint(
    msg: Any, *, own_system: int, own_component: int = COMP_AUTOPILOT
) -> AccelSetpoint:
    """SET_POSITION_TARGET_LOCAL_NED -> AccelSetpoint (ENU), checking the target, frame
    (MAV_FRAME_LOCAL_NED), type_mask (exactly acceleration only, 3135) and finiteness."""
    t = "SET_POSITION_TARGET_LOCAL_NED"
    _expect_type(msg, t)
    _check_target(msg, t, own_system, own_component)
    if msg.coordinate_frame != mavlink2.MAV_FRAME_LOCAL_NED:
        raise _fail(t, "coordinate_frame", f"{msg.coordinate_frame} is not MAV_FRAME_LOCAL_NED (1)")
    if msg.type_mask != TYPE_MASK_ACCEL_ONLY:
        raise _fail(
            t, "type_mask", f"{msg.type_mask} is not acceleration only ({TYPE_MASK_ACCEL_ONLY})"
        )
    _finite(t, afx=msg.afx, afy=msg.afy, afz=msg.afz)
    ax, ay, ah = ned_to_enu(msg.afx, msg.afy, msg.afz)
    return AccelSetpoint(stamp_s=msg.time_boot_ms / 1000.0, ax_mps2=ax, ay_mps2=ay, ah_mps2=ah)


def quaternion_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of the Euler 3-2-1 rotation NED -> body (yaw, then pitch, then roll),
    as ArduPilot's Quaternion::from_euler."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_from_quaternion(q: Iterable[float]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) rad of a unit quaternion (w, x, y, z), Euler 3-2-1, as ArduPilot's
    get_euler_roll / get_euler_pitch (asin clamped) / get_euler_yaw read it."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def build_attitude_target(
    target: AttitudeTarget, *, target_system: int, target_component: int = COMP_AUTOPILOT
) -> MAVLinkMessage:
    """An attitude target (the "arduplane" profile) -> SET_ATTITUDE_TARGET: q =
    `quaternion_from_euler(roll, pitch, yaw)` (yaw = the heading; ArduPlane ignores it in
    fixed-wing flight), body rates 0, type_mask TYPE_MASK_ATTITUDE_THRUST (7: the three
    body rates ignored, attitude and thrust used). No body-rate form: ArduPlane reads the
    quaternion whatever the mask says of it (a rate target with type_mask 128 and the
    identity quaternion flies wings level at zero pitch). Thrust must be in [0, 1];
    time_boot_ms = the target's stamp."""
    t = "SET_ATTITUDE_TARGET"
    _finite(t, roll_deg=target.roll_deg, pitch_deg=target.pitch_deg, yaw_deg=target.yaw_deg,
            thrust=target.thrust)  # fmt: skip
    if not -90.0 < target.pitch_deg < 90.0:
        raise _fail(t, "pitch_deg", f"{target.pitch_deg} outside (-90, 90)")
    mask = TYPE_MASK_ATTITUDE_THRUST
    q = list(quaternion_from_euler(math.radians(target.roll_deg), math.radians(target.pitch_deg),
                                   heading_deg_to_yaw_rad(target.yaw_deg)))
    p_rate = q_rate = r_rate = 0.0
    if not 0.0 <= target.thrust <= 1.0:
        raise _fail(t, "thrust", f"{target.thrust} outside [0, 1]")
    return mavlink2.MAVLink_set_attitude_target_message(
        time_boot_ms(target.stamp_s, msg_type=t),
        target_system,
        target_component,
        mask,
        q,
        p_rate,
        q_rate,
        r_rate,
        target.thrust,
    )


def parse_attitude_target(
    msg: Any, *, own_system: int, own_component: int = COMP_AUTOPILOT
) -> AttitudeTarget:
    """SET_ATTITUDE_TARGET (type_mask 7) -> AttitudeTarget: the quaternion's Euler angles in
    degrees, yaw as a heading in [0, 360), as ArduPlane reads them. Checks the target, the
    mask, finiteness, a unit quaternion (within 1e-3) and thrust in [0, 1]."""
    t = "SET_ATTITUDE_TARGET"
    _expect_type(msg, t)
    _check_target(msg, t, own_system, own_component)
    if msg.type_mask != TYPE_MASK_ATTITUDE_THRUST:
        raise _fail(t, "type_mask", f"{msg.type_mask} is not attitude + thrust ({TYPE_MASK_ATTITUDE_THRUST})")
    _finite(
        t,
        body_roll_rate=msg.body_roll_rate,
        body_pitch_rate=msg.body_pitch_rate,
        body_yaw_rate=msg.body_yaw_rate,
        thrust=msg.thrust,
    )
    if not 0.0 <= msg.thrust <= 1.0:
        raise _fail(t, "thrust", f"{msg.thrust} outside [0, 1]")
    q = list(msg.q)
    if len(q) != 4 or not all(math.isfinite(c) for c in q):
        raise _fail(t, "q", f"not a finite quaternion: {q!r}")
    norm = math.sqrt(sum(c * c for c in q))
    if abs(norm - 1.0) > _QUAT_NORM_TOL:
        raise _fail(t, "q", f"norm {norm:.6g} is not 1")
    roll, pitch, yaw = euler_from_quaternion(c / norm for c in q)
    return AttitudeTarget(
        stamp_s=msg.time_boot_ms / 1000.0,
        roll_deg=math.degrees(roll),
        pitch_deg=math.degrees(pitch),
        yaw_deg=yaw_rad_to_heading_deg(yaw),
        thrust=msg.thrust,
    )


#: What the "arduplane" profile asks its autopilot to stream (MAV_CMD_SET_MESSAGE_INTERVAL).
ARDUPLANE_STREAM = ("GPS_RAW_INT", "GLOBAL_POSITION_INT", "ATTITUDE", "VFR_HUD")
_MESSAGE_IDS = {
    "GPS_RAW_INT": mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT,
    "GLOBAL_POSITION_INT": mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "ATTITUDE": mavlink2.MAVLINK_MSG_ID_ATTITUDE,
    "VFR_HUD": mavlink2.MAVLINK_MSG_ID_VFR_HUD,
}


def build_message_interval_request(
    msg_type: str, rate_hz: float, *, target_system: int, target_component: int = COMP_AUTOPILOT
) -> MAVLinkMessage:
    """COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL (511): param1 = the message id of
    msg_type (one of ARDUPLANE_STREAM), param2 = the interval in us (1e6 / rate_hz,
    rounded), param7 = 0 (to the requester's link); confirmation 0."""
    t = "COMMAND_LONG"
    if msg_type not in _MESSAGE_IDS:
        raise _fail(t, "param1", f"{msg_type!r} is not one of {', '.join(ARDUPLANE_STREAM)}")
    if not (math.isfinite(rate_hz) and rate_hz > 0.0):
        raise _fail(t, "param2", f"rate {rate_hz!r} Hz is not > 0")
    interval_us = _int_in(t, "param2", 1e6 / rate_hz, 1, 2**24)  # float32 holds it exactly
    return mavlink2.MAVLink_command_long_message(
        target_system, target_component, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
        float(_MESSAGE_IDS[msg_type]), float(interval_us), 0.0, 0.0, 0.0, 0.0, 0.0,
    )  # fmt: skip


def build_mode_request(custom_mode: int, *, target_system: int,
                       target_component: int = COMP_AUTOPILOT) -> MAVLinkMessage:
    """COMMAND_LONG MAV_CMD_DO_SET_MODE: param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 =
    the autopilot's custom mode (ArduPlane's mode number, `ArduPlaneMode`); confirmation 0."""
    return mavlink2.MAVLink_command_long_message(
        target_system, target_component, mavlink2.MAV_CMD_DO_SET_MODE, 0,
        float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(int(custom_mode)), 0.0, 0.0, 0.0, 0.0, 0.0,
    )  # fmt: skip


def build_reposition(x_m: float, y_m: float, h_m: float, origin: GeodeticOrigin, *, target_system: int,
                     target_component: int = COMP_AUTOPILOT) -> MAVLinkMessage:
    """COMMAND_INT MAV_CMD_DO_REPOSITION to the local ENU point (x_m, y_m) at h_m (m above
    the origin: MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, home = the origin): ArduPlane's guided
    point in GUIDED (param1 -1: default speed, param2 0: no mode change, param3 0: the
    default loiter radius, param4 NaN: clockwise)."""
    t = "COMMAND_INT"
    _finite(t, x_m=x_m, y_m=y_m, h_m=h_m)
    lat, lon, _ = origin.local_to_geodetic(x_m, y_m, h_m)
    return mavlink2.MAVLink_command_int_message(
        target_system, target_component, mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink2.MAV_CMD_DO_REPOSITION, 0, 0, -1.0, 0.0, 0.0, math.nan,
        _int_in(t, "x", lat * 1e7, -900_000_000, 900_000_000), _int_in(t, "y", lon * 1e7, -1_800_000_000, 1_800_000_000),
        float(h_m),
    )  # fmt: skip


def parse_message_interval_request(
    msg: Any, *, own_system: int, own_component: int = COMP_AUTOPILOT
) -> tuple[int, int]:
    """COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL -> (message id, interval us; -1 stops
    the stream, 0 the default rate), checking the target and the command."""
    t = "COMMAND_LONG"
    _expect_type(msg, t)
    _check_target(msg, t, own_system, own_component)
    if msg.command != mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
        raise _fail(t, "command", f"{msg.command} is not MAV_CMD_SET_MESSAGE_INTERVAL (511)")
    _finite(t, param1=msg.param1, param2=msg.param2)
    if msg.param1 != int(msg.param1) or not 0 <= msg.param1 < 2**24:
        raise _fail(t, "param1", f"{msg.param1} is not a message id")
    if msg.param2 != int(msg.param2) or msg.param2 < -1:
        raise _fail(t, "param2", f"{msg.param2} is not an interval (us, -1 or >= 0)")
    return int(msg.param1), int(msg.param2)


# ---------------------------------------------------------------- bridge -> agent


def build_hil_gps(fix: GpsFix, origin: GeodeticOrigin, *, satellites: int = 12) -> MAVLinkMessage:
    """GpsFix (ENU) -> HIL_GPS: lat/lon (1e-7 deg), alt (mm MSL), NED velocity (cm/s),
    eph/epv = hacc/vacc in cm (PX4's SITL reading), fix_type 3, or 0 with no satellites
    in a dropout (fix_ok False), time_usec = stamp."""
    t = "HIL_GPS"
    usec = time_usec(fix.stamp_s, msg_type=t)
    values = (fix.x_m, fix.y_m, fix.h_m, fix.vx_mps, fix.vy_mps, fix.vh_mps, fix.hacc_m, fix.vacc_m)
    if not fix.fix_ok and not all(math.isfinite(v) for v in values):
        # a dropout carries no position: send zeros and unknown accuracies
        return mavlink2.MAVLink_hil_gps_message(
            usec, mavlink2.GPS_FIX_TYPE_NO_GPS, 0, 0, 0,
            _UINT16_MAX, _UINT16_MAX, _UINT16_MAX, 0, 0, 0, _UINT16_MAX, 0,
        )  # fmt: skip
    _finite(t, x_m=fix.x_m, y_m=fix.y_m, h_m=fix.h_m, vx_mps=fix.vx_mps, vy_mps=fix.vy_mps,
            vh_mps=fix.vh_mps, hacc_m=fix.hacc_m, vacc_m=fix.vacc_m)  # fmt: skip
    lat, lon, alt = origin.local_to_geodetic(fix.x_m, fix.y_m, fix.h_m)
    vn, ve, vd = enu_to_ned(fix.vx_mps, fix.vy_mps, fix.vh_mps)
    ground_cms = math.hypot(vn, ve) * 100.0
    cog = (
        _int_in(t, "cog", course_deg_from_enu_velocity(fix.vx_mps, fix.vy_mps) * 100.0, 0, 36000)
        % 36000
        if ground_cms >= 1.0
        else _UINT16_MAX
    )
    return mavlink2.MAVLink_hil_gps_message(
        usec,
        mavlink2.GPS_FIX_TYPE_3D_FIX if fix.fix_ok else mavlink2.GPS_FIX_TYPE_NO_GPS,
        _int_in(t, "lat", lat * 1e7, -900_000_000, 900_000_000),
        _int_in(t, "lon", lon * 1e7, -1_800_000_000, 1_800_000_000),
        _int_in(t, "alt", alt * 1000.0, -(2**31), 2**31 - 1),
        _int_in(t, "eph", fix.hacc_m * 100.0, 0, _UINT16_MAX - 1),
        _int_in(t, "epv", fix.vacc_m * 100.0, 0, _UINT16_MAX - 1),
        _int_in(t, "vel", ground_cms, 0, _UINT16_MAX - 1),
        _int_in(t, "vn", vn * 100.0, -32768, 32767),
        _int_in(t, "ve", ve * 100.0, -32768, 32767),
        _int_in(t, "vd", vd * 100.0, -32768, 32767),
        cog,
        satellites if fix.fix_ok else 0,
    )


def parse_hil_gps(msg: Any, origin: GeodeticOrigin, *, sacc_mps: float) -> GpsFix:
    """HIL_GPS -> GpsFix (ENU). fix_ok is fix_type >= 3 (3D, DGPS, RTK); a fix that is
    not ok carries whatever position was sent (zeros in a dropout) and no information.
    sacc_mps: speed accuracy (m/s), which HIL_GPS has no field for."""
    t = "HIL_GPS"
    _expect_type(msg, t)
    fix_ok = msg.fix_type in _FIX_OK_TYPES
    if fix_ok:
        if not (
            -900_000_000 <= msg.lat <= 900_000_000 and -1_800_000_000 <= msg.lon <= 1_800_000_000
        ):
            raise _fail(t, "lat/lon", f"({msg.lat}, {msg.lon}) out of range")
        if msg.eph == _UINT16_MAX or msg.epv == _UINT16_MAX:
            raise _fail(t, "eph/epv", "accuracy unknown on a 3D fix")
    x, y, h = origin.geodetic_to_local(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt / 1000.0)
    vx, vy, vh = ned_to_enu(msg.vn / 100.0, msg.ve / 100.0, msg.vd / 100.0)
    hacc = msg.eph / 100.0 if msg.eph != _UINT16_MAX else math.inf
    vacc = msg.epv / 100.0 if msg.epv != _UINT16_MAX else math.inf
    return GpsFix(
        stamp_s=msg.time_usec / 1e6,
        x_m=x,
        y_m=y,
        h_m=h,
        vx_mps=vx,
        vy_mps=vy,
        vh_mps=vh,
        hacc_m=hacc,
        vacc_m=vacc,
        sacc_mps=sacc_mps,
        fix_ok=fix_ok,
    )


def build_altitude(baro: BaroAltitude, origin: GeodeticOrigin) -> MAVLinkMessage:
    """BaroAltitude -> ALTITUDE: altitude_amsl = alt0 + h, altitude_local =
    altitude_relative = altitude_monotonic = h (home = origin), terrain and bottom
    clearance unknown (NaN), time_usec = stamp."""
    t = "ALTITUDE"
    _finite(t, h_m=baro.h_m)
    return mavlink2.MAVLink_altitude_message(
        time_usec(baro.stamp_s, msg_type=t),
        baro.h_m,
        origin.alt_m + baro.h_m,
        baro.h_m,
        baro.h_m,
        math.nan,
        math.nan,
    )


def parse_altitude(msg: Any, origin: GeodeticOrigin, *, sigma_m: float) -> BaroAltitude:
    """ALTITUDE -> BaroAltitude from altitude_amsl (h = amsl - alt0); sigma_m is the
    receiver's baro noise figure."""
    t = "ALTITUDE"
    _expect_type(msg, t)
    _finite(t, altitude_amsl=msg.altitude_amsl)
    return BaroAltitude(
        stamp_s=msg.time_usec / 1e6, h_m=msg.altitude_amsl - origin.alt_m, sigma_m=sigma_m
    )


def fixed_wing_roll_rad(airspeed_mps: float, heading_rate_dps: float) -> float:
    """Bank angle of a coordinated turn: phi = atan(V * psi_dot / g) (rad, right wing
    down positive for a clockwise turn)."""
    return math.atan(airspeed_mps * math.radians(heading_rate_dps) / G_MPS2)


def flight_path_rad(vh_mps: float, ground_speed_mps: float) -> float:
    """Flight-path angle gamma = atan2(vh, V_ground) (rad), the pitch of a point mass."""
    return math.atan2(vh_mps, ground_speed_mps)


def build_attitude(
    heading: HeadingMeas,
    *,
    roll_rad: float = 0.0,
    pitch_rad: float = 0.0,
    roll_rate_rps: float = 0.0,
    pitch_rate_rps: float = 0.0,
    yaw_rate_rps: float = 0.0,
) -> MAVLinkMessage:
    """HeadingMeas -> ATTITUDE: yaw = heading (rad, NED), roll/pitch as given (see
    fixed_wing_roll_rad and flight_path_rad), body rates (rad/s), time_boot_ms = stamp."""
    t = "ATTITUDE"
    _finite(t, heading_deg=heading.heading_deg, roll_rad=roll_rad, pitch_rad=pitch_rad,
            roll_rate_rps=roll_rate_rps, pitch_rate_rps=pitch_rate_rps, yaw_rate_rps=yaw_rate_rps)  # fmt: skip
    return mavlink2.MAVLink_attitude_message(
        time_boot_ms(heading.stamp_s, msg_type=t),
        roll_rad,
        pitch_rad,
        heading_deg_to_yaw_rad(heading.heading_deg),
        roll_rate_rps,
        pitch_rate_rps,
        yaw_rate_rps,
    )


def parse_attitude(msg: Any, *, sigma_deg: float) -> HeadingMeas:
    """ATTITUDE -> HeadingMeas (yaw -> heading deg in [0, 360)); sigma_deg is the
    receiver's heading noise figure."""
    t = "ATTITUDE"
    _expect_type(msg, t)
    _finite(t, yaw=msg.yaw, roll=msg.roll, pitch=msg.pitch)
    return HeadingMeas(
        stamp_s=msg.time_boot_ms / 1000.0,
        heading_deg=yaw_rad_to_heading_deg(msg.yaw),
        sigma_deg=sigma_deg,
    )


def build_vfr_hud(
    airspeed: AirspeedMeas,
    *,
    groundspeed_mps: float,
    heading_deg: float,
    alt_m: float,
    climb_mps: float,
    throttle_pct: int = 0,
) -> MAVLinkMessage:
    """AirspeedMeas -> VFR_HUD (alt_m MSL). VFR_HUD has no timestamp: the receiver stamps
    it with the tick it came with (see parse_vfr_hud)."""
    t = "VFR_HUD"
    _finite(t, airspeed_mps=airspeed.airspeed_mps, groundspeed_mps=groundspeed_mps,
            heading_deg=heading_deg, alt_m=alt_m, climb_mps=climb_mps)  # fmt: skip
    return mavlink2.MAVLink_vfr_hud_message(
        airspeed.airspeed_mps,
        groundspeed_mps,
        round(heading_deg) % 360,
        _int_in(t, "throttle", throttle_pct, 0, 100),
        alt_m,
        climb_mps,
    )


def parse_vfr_hud(msg: Any, *, stamp_s: float, sigma_mps: float) -> AirspeedMeas:
    """VFR_HUD -> AirspeedMeas stamped stamp_s (the sensor tick it arrived with, e.g.
    the preceding ATTITUDE's); airspeed must be finite and >= 0."""
    t = "VFR_HUD"
    _expect_type(msg, t)
    _finite(t, airspeed=msg.airspeed)
    if msg.airspeed < 0.0:
        raise _fail(t, "airspeed", f"{msg.airspeed} < 0")
    return AirspeedMeas(stamp_s=stamp_s, airspeed_mps=msg.airspeed, sigma_mps=sigma_mps)


# ---------------------------------------------------------------- ArduPlane -> agent


@dataclass(frozen=True, slots=True)
class GlobalPosition:
    """A parsed GLOBAL_POSITION_INT (an ArduPlane's EKF estimate) in ENU: stamp_s (s,
    time_boot_ms); x_m, y_m (m, from lat/lon), h_m (m, from alt MSL: alt - alt0),
    rel_h_m (m, relative_alt: above home); vx_mps, vy_mps, vh_mps (m/s, ENU, from the
    NED vx/vy/vz); heading_deg (deg cw from north, [0, 360); None when unknown)."""

    stamp_s: float
    x_m: float
    y_m: float
    h_m: float
    rel_h_m: float
    vx_mps: float
    vy_mps: float
    vh_mps: float
    heading_deg: float | None

    def baro_altitude(self, *, sigma_m: float) -> BaroAltitude:
        """The altitude as the estimator's baro measurement (sigma_m: the receiver's
        figure; ArduPlane's EKF altitude is baro-based)."""
        return BaroAltitude(stamp_s=self.stamp_s, h_m=self.h_m, sigma_m=sigma_m)


def parse_global_position_int(msg: Any, origin: GeodeticOrigin) -> GlobalPosition:
    """GLOBAL_POSITION_INT -> GlobalPosition (ENU): lat/lon 1e-7 deg, alt and relative_alt
    mm, vx/vy/vz cm/s NED, hdg cdeg (UINT16_MAX: unknown), time_boot_ms. Refused
    (MavlinkError): lat/lon out of range, hdg above 35999 and not UINT16_MAX."""
    t = "GLOBAL_POSITION_INT"
    _expect_type(msg, t)
    _finite(t, lat=msg.lat, lon=msg.lon, alt=msg.alt, relative_alt=msg.relative_alt,
            vx=msg.vx, vy=msg.vy, vz=msg.vz, hdg=msg.hdg)  # fmt: skip
    if not (-900_000_000 <= msg.lat <= 900_000_000 and -1_800_000_000 <= msg.lon <= 1_800_000_000):
        raise _fail(t, "lat/lon", f"({msg.lat}, {msg.lon}) out of range")
    if not (0 <= msg.hdg < 36000 or msg.hdg == _UINT16_MAX):
        raise _fail(t, "hdg", f"{msg.hdg} outside 0..35999 cdeg (or UINT16_MAX)")
    x, y, h = origin.geodetic_to_local(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt / 1000.0)
    vx, vy, vh = ned_to_enu(msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0)
    return GlobalPosition(
        stamp_s=msg.time_boot_ms / 1000.0, x_m=x, y_m=y, h_m=h, rel_h_m=msg.relative_alt / 1000.0,
        vx_mps=vx, vy_mps=vy, vh_mps=vh, heading_deg=None if msg.hdg == _UINT16_MAX else msg.hdg / 100.0,
    )


def parse_gps_raw_int(msg: Any, origin: GeodeticOrigin, *, vh_mps: float, hacc_m: float, vacc_m: float,
                      sacc_mps: float) -> GpsFix:
    """GPS_RAW_INT -> GpsFix (ENU), what a real ArduPlane reports of its GPS.

    Position from lat/lon (1e-7 deg) and alt (mm MSL); horizontal ground velocity from
    vel (cm/s) along cog (cdeg; UINT16_MAX, not moving, only with vel < 1 cm/s);
    GPS_RAW_INT has no vertical velocity: vh_mps is the caller's (the vz of the latest
    GLOBAL_POSITION_INT, the EKF's). Accuracies from h_acc / v_acc (mm) and vel_acc (mm/s);
    a 0 there (not reported: a MAVLink 1 sender, a receiver without it) takes the
    receiver's figure hacc_m / vacc_m / sacc_mps. eph / epv are dilutions of precision,
    not accuracies, and are not used. fix_ok = fix_type >= 3 (3D, DGPS, RTK); a fix that
    is not ok carries whatever was sent and no information. time_usec = stamp."""
    t = "GPS_RAW_INT"
    _expect_type(msg, t)
    fix_ok = msg.fix_type in _FIX_OK_TYPES
    _finite(t, vh_mps=vh_mps, lat=msg.lat, lon=msg.lon, alt=msg.alt, vel=msg.vel, cog=msg.cog)
    if fix_ok:
        if not (-900_000_000 <= msg.lat <= 900_000_000 and -1_800_000_000 <= msg.lon <= 1_800_000_000):
            raise _fail(t, "lat/lon", f"({msg.lat}, {msg.lon}) out of range")
        if msg.vel == _UINT16_MAX:
            raise _fail(t, "vel", "ground speed unknown on a 3D fix")
        if msg.cog == _UINT16_MAX and msg.vel >= 1:
            raise _fail(t, "cog", f"course unknown at {msg.vel} cm/s")
        if msg.cog != _UINT16_MAX and not 0 <= msg.cog < 36000:
            raise _fail(t, "cog", f"{msg.cog} outside 0..35999 cdeg")
    x, y, h = origin.geodetic_to_local(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt / 1000.0)
    speed = msg.vel / 100.0 if msg.vel != _UINT16_MAX else 0.0
    course = math.radians(msg.cog / 100.0) if msg.cog != _UINT16_MAX else 0.0
    h_acc, v_acc, vel_acc = (getattr(msg, f, 0) or 0 for f in ("h_acc", "v_acc", "vel_acc"))
    return GpsFix(
        stamp_s=msg.time_usec / 1e6,
        x_m=x,
        y_m=y,
        h_m=h,
        vx_mps=speed * math.sin(course),
        vy_mps=speed * math.cos(course),
        vh_mps=vh_mps,
        hacc_m=h_acc / 1000.0 if h_acc > 0 else hacc_m,
        vacc_m=v_acc / 1000.0 if v_acc > 0 else vacc_m,
        sacc_mps=vel_acc / 1000.0 if vel_acc > 0 else sacc_mps,
        fix_ok=fix_ok,
    )


# ---------------------------------------------------------------- traffic (ADS-B style)

#: ADSB_VEHICLE flags the bridge sets; a parsed report must carry the ADSB_REQUIRED ones.
ADSB_FLAGS_SENT = (
    mavlink2.ADSB_FLAGS_VALID_COORDS
    | mavlink2.ADSB_FLAGS_VALID_ALTITUDE
    | mavlink2.ADSB_FLAGS_VALID_HEADING
    | mavlink2.ADSB_FLAGS_VALID_VELOCITY
    | mavlink2.ADSB_FLAGS_VALID_CALLSIGN
)
ADSB_FLAGS_REQUIRED = (
    mavlink2.ADSB_FLAGS_VALID_COORDS
    | mavlink2.ADSB_FLAGS_VALID_ALTITUDE
    | mavlink2.ADSB_FLAGS_VALID_HEADING
    | mavlink2.ADSB_FLAGS_VALID_VELOCITY
)
#: zenflock UAV ids are MAVLink system ids (1..254); ICAO_address carries one.
_UAV_ID_MIN, _UAV_ID_MAX = 1, 254


def adsb_callsign(uav_id: int) -> str:
    """The callsign of UAV uav_id's broadcast: "UAV<k>" (at most 8 characters)."""
    return f"UAV{uav_id}"


def build_adsb_vehicle(report: TrafficReport, origin: GeodeticOrigin) -> MAVLinkMessage:
    """TrafficReport (ENU) -> ADSB_VEHICLE, what an autopilot forwards from its ADS-B
    receiver: ICAO_address = the broadcaster's UAV id, callsign "UAV<k>", lat/lon
    (1e-7 deg), altitude (mm MSL, ADSB_ALTITUDE_TYPE_GEOMETRIC: from GNSS), heading =
    course over ground (cdeg), hor_velocity (cm/s), ver_velocity (cm/s, up +), emitter
    ADSB_EMITTER_TYPE_UAV, tslc 0, flags ADSB_FLAGS_SENT. ADSB_VEHICLE has no
    timestamp and no accuracy fields: the receiver stamps it on arrival and takes the
    accuracies from its configuration (see parse_adsb_vehicle)."""
    t = "ADSB_VEHICLE"
    icao = _int_in(t, "ICAO_address", report.uav_id, _UAV_ID_MIN, _UAV_ID_MAX)
    _finite(t, x_m=report.x_m, y_m=report.y_m, h_m=report.h_m, vx_mps=report.vx_mps,
            vy_mps=report.vy_mps, vh_mps=report.vh_mps)  # fmt: skip
    lat, lon, alt = origin.local_to_geodetic(report.x_m, report.y_m, report.h_m)
    speed_cms = math.hypot(report.vx_mps, report.vy_mps) * 100.0
    course_cdeg = course_deg_from_enu_velocity(report.vx_mps, report.vy_mps) * 100.0
    return mavlink2.MAVLink_adsb_vehicle_message(
        icao,
        _int_in(t, "lat", lat * 1e7, -900_000_000, 900_000_000),
        _int_in(t, "lon", lon * 1e7, -1_800_000_000, 1_800_000_000),
        mavlink2.ADSB_ALTITUDE_TYPE_GEOMETRIC,
        _int_in(t, "altitude", alt * 1000.0, -(2**31), 2**31 - 1),
        _int_in(t, "heading", course_cdeg, 0, 36000) % 36000,
        _int_in(t, "hor_velocity", speed_cms, 0, _UINT16_MAX - 1),
        _int_in(t, "ver_velocity", report.vh_mps * 100.0, -32768, 32767),
        adsb_callsign(icao).encode("ascii"),
        mavlink2.ADSB_EMITTER_TYPE_UAV,
        0,
        ADSB_FLAGS_SENT,
        0,
    )


def parse_adsb_vehicle(
    msg: Any,
    origin: GeodeticOrigin,
    *,
    stamp_s: float,
    pos_sigma_m: float,
    alt_sigma_m: float,
) -> TrafficReport:
    """ADSB_VEHICLE -> TrafficReport (ENU) of UAV ICAO_address (1..254), stamped
    stamp_s - tslc (stamp_s: when the receiver got it, e.g. its sensor tick; tslc: how
    old the autopilot says it is). pos_sigma_m / alt_sigma_m: the broadcast's accuracies,
    which ADSB_VEHICLE has no field for (the scenario's sensors.transponder_pos_sigma_m /
    transponder_alt_sigma_m). Refused (MavlinkError naming the field): an id that is not
    a UAV's, flags without valid coordinates, altitude, heading and velocity, an altitude
    that is not geometric (GNSS), a callsign (when flagged valid) that is not "UAV<k>",
    non-finite or out-of-range values."""
    t = "ADSB_VEHICLE"
    _expect_type(msg, t)
    _finite(t, stamp_s=stamp_s, tslc=msg.tslc, ICAO_address=msg.ICAO_address, lat=msg.lat,
            lon=msg.lon, altitude=msg.altitude, heading=msg.heading,
            hor_velocity=msg.hor_velocity, ver_velocity=msg.ver_velocity)  # fmt: skip
    flags = int(msg.flags)
    missing = ADSB_FLAGS_REQUIRED & ~flags
    if missing:
        raise _fail(
            t,
            "flags",
            f"{flags:#x} lacks {missing:#x} (coords, altitude, heading and velocity valid)",
        )
    if not _UAV_ID_MIN <= msg.ICAO_address <= _UAV_ID_MAX:
        raise _fail(
            t, "ICAO_address", f"{msg.ICAO_address} is not a UAV id ({_UAV_ID_MIN}..{_UAV_ID_MAX})"
        )
    uav_id = int(msg.ICAO_address)
    if msg.altitude_type != mavlink2.ADSB_ALTITUDE_TYPE_GEOMETRIC:
        raise _fail(
            t, "altitude_type", f"{msg.altitude_type} is not ADSB_ALTITUDE_TYPE_GEOMETRIC (1)"
        )
    if flags & mavlink2.ADSB_FLAGS_VALID_CALLSIGN and msg.callsign != adsb_callsign(uav_id):
        raise _fail(
            t,
            "callsign",
            f"{msg.callsign!r} is not {adsb_callsign(uav_id)!r} (ICAO_address {uav_id})",
        )
    if not (-900_000_000 <= msg.lat <= 900_000_000 and -1_800_000_000 <= msg.lon <= 1_800_000_000):
        raise _fail(t, "lat/lon", f"({msg.lat}, {msg.lon}) out of range")
    if not 0 <= msg.heading < 36000:
        raise _fail(t, "heading", f"{msg.heading} outside 0..35999 cdeg")
    if not 0 <= msg.hor_velocity < _UINT16_MAX:
        raise _fail(t, "hor_velocity", f"{msg.hor_velocity} outside 0..{_UINT16_MAX - 1} cm/s")
    x, y, h = origin.geodetic_to_local(msg.lat * 1e-7, msg.lon * 1e-7, msg.altitude / 1000.0)
    course = math.radians(msg.heading / 100.0)
    speed = msg.hor_velocity / 100.0
    return TrafficReport(
        uav_id=uav_id,
        stamp_s=stamp_s - msg.tslc,
        x_m=x,
        y_m=y,
        h_m=h,
        vx_mps=speed * math.sin(course),
        vy_mps=speed * math.cos(course),
        vh_mps=msg.ver_velocity / 100.0,
        pos_sigma_m=pos_sigma_m,
        alt_sigma_m=alt_sigma_m,
    )


# ---------------------------------------------------------------- bridge -> GCS


def build_global_position_int(state: KinematicState, origin: GeodeticOrigin) -> MAVLinkMessage:
    """KinematicState (ENU) -> GLOBAL_POSITION_INT: lat/lon 1e-7 deg, alt mm MSL,
    relative_alt mm above the origin (home), NED velocity cm/s, hdg = course cdeg
    (UINT16_MAX when not moving)."""
    t = "GLOBAL_POSITION_INT"
    _finite(t, x_m=state.x_m, y_m=state.y_m, h_m=state.h_m, vx_mps=state.vx_mps,
            vy_mps=state.vy_mps, vh_mps=state.vh_mps)  # fmt: skip
    lat, lon, alt = origin.local_to_geodetic(state.x_m, state.y_m, state.h_m)
    vn, ve, vd = enu_to_ned(state.vx_mps, state.vy_mps, state.vh_mps)
    hdg = (
        _int_in(t, "hdg", state.heading_deg * 100.0, 0, 36000) % 36000
        if state.ground_speed_mps >= 0.01
        else _UINT16_MAX
    )
    return mavlink2.MAVLink_global_position_int_message(
        time_boot_ms(state.stamp_s, msg_type=t),
        _int_in(t, "lat", lat * 1e7, -900_000_000, 900_000_000),
        _int_in(t, "lon", lon * 1e7, -1_800_000_000, 1_800_000_000),
        _int_in(t, "alt", alt * 1000.0, -(2**31), 2**31 - 1),
        _int_in(t, "relative_alt", state.h_m * 1000.0, -(2**31), 2**31 - 1),
        _int_in(t, "vx", vn * 100.0, -32768, 32767),
        _int_in(t, "vy", ve * 100.0, -32768, 32767),
        _int_in(t, "vz", vd * 100.0, -32768, 32767),
        hdg,
    )


def build_gps_raw_int(
    fix: GpsFix, origin: GeodeticOrigin, *, satellites: int = 12
) -> MAVLinkMessage:
    """GpsFix -> GPS_RAW_INT for the GCS: lat/lon/alt, ground speed and course, h_acc /
    v_acc (mm), vel_acc (mm/s); fix_type 3, or 1 (no fix) with zeros in a dropout."""
    t = "GPS_RAW_INT"
    usec = time_usec(fix.stamp_s, msg_type=t)
    values = (
        fix.x_m,
        fix.y_m,
        fix.h_m,
        fix.vx_mps,
        fix.vy_mps,
        fix.hacc_m,
        fix.vacc_m,
        fix.sacc_mps,
    )
    if not fix.fix_ok or not all(math.isfinite(v) for v in values):
        return mavlink2.MAVLink_gps_raw_int_message(
            usec, mavlink2.GPS_FIX_TYPE_NO_FIX, 0, 0, 0,
            _UINT16_MAX, _UINT16_MAX, _UINT16_MAX, _UINT16_MAX, 0,
        )  # fmt: skip
    lat, lon, alt = origin.local_to_geodetic(fix.x_m, fix.y_m, fix.h_m)
    speed_cms = math.hypot(fix.vx_mps, fix.vy_mps) * 100.0
    cog = (
        _int_in(t, "cog", course_deg_from_enu_velocity(fix.vx_mps, fix.vy_mps) * 100.0, 0, 36000)
        % 36000
        if speed_cms >= 1.0
        else _UINT16_MAX
    )
    return mavlink2.MAVLink_gps_raw_int_message(
        usec,
        mavlink2.GPS_FIX_TYPE_3D_FIX,
        _int_in(t, "lat", lat * 1e7, -900_000_000, 900_000_000),
        _int_in(t, "lon", lon * 1e7, -1_800_000_000, 1_800_000_000),
        _int_in(t, "alt", alt * 1000.0, -(2**31), 2**31 - 1),
        _int_in(t, "eph", fix.hacc_m * 100.0, 0, _UINT16_MAX - 1),
        _int_in(t, "epv", fix.vacc_m * 100.0, 0, _UINT16_MAX - 1),
        _int_in(t, "vel", speed_cms, 0, _UINT16_MAX - 1),
        cog,
        satellites,
        0,  # alt_ellipsoid: not modelled
        _int_in(t, "h_acc", fix.hacc_m * 1000.0, 0, _UINT32_MAX),
        _int_in(t, "v_acc", fix.vacc_m * 1000.0, 0, _UINT32_MAX),
        _int_in(t, "vel_acc", fix.sacc_mps * 1000.0, 0, _UINT32_MAX),
        0,
        0,
    )


def build_sys_status(*, gps_healthy: bool = True, load_permille: int = 0) -> MAVLinkMessage:
    """SYS_STATUS with consistent sensor bits: present = enabled = SYS_STATUS_SENSORS
    (gyro, accel, mag, abs pressure, GPS); health the same set, less GPS in a dropout.
    No battery modelled (voltage UINT16_MAX, current -1, remaining -1)."""
    health = (
        SYS_STATUS_SENSORS
        if gps_healthy
        else SYS_STATUS_SENSORS & ~mavlink2.MAV_SYS_STATUS_SENSOR_GPS
    )
    return mavlink2.MAVLink_sys_status_message(
        SYS_STATUS_SENSORS,
        SYS_STATUS_SENSORS,
        health,
        _int_in("SYS_STATUS", "load", load_permille, 0, 1000),
        _UINT16_MAX,
        -1,
        -1,
        0, 0, 0, 0, 0, 0,
    )  # fmt: skip


def sensor_bits_consistent(msg: Any) -> bool:
    """True if SYS_STATUS's bit sets nest (health <= enabled <= present) and are not
    empty: what a GCS needs not to raise false alarms."""
    _expect_type(msg, "SYS_STATUS")
    p = msg.onboard_control_sensors_present
    e = msg.onboard_control_sensors_enabled
    h = msg.onboard_control_sensors_health
    return p != 0 and e != 0 and (e & ~p) == 0 and (h & ~e) == 0


def message_types(msgs: Iterable[Any]) -> list[str]:
    """The MAVLink type names of msgs, in order (tests, logs)."""
    return [m.get_type() for m in msgs]
