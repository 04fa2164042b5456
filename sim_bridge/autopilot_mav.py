"""The autopilot stand-in's MAVLink output: what one tick of the World sends each agent.

Frame: the World's local ENU metres; the builders (`zenflock.mav.codec`) convert to NED /
WGS-84. Pure: returns message objects; the bridge sends them over UDP, the in-process
harness hands them to its agents through `codec.as_received` (what the receiver decodes).

Per UAV and tick, in this order: its sensor messages due at t (HIL_GPS, ALTITUDE,
ATTITUDE, VFR_HUD, in the order `World.sample` draws them), then every other airframe's
broadcast due at t (ADSB_VEHICLE, ascending id), then SYSTEM_TIME in lockstep (it closes
the batch: the agent runs the tick on it).

`arduplane_sensor_messages` builds, from the same World samples (no draw more, none
less), what a real ArduPlane streams its companion computer instead (the agent's
"arduplane" profile): GPS_RAW_INT for each GPS fix, GLOBAL_POSITION_INT for each baro
sample, ATTITUDE, VFR_HUD, in the same order.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from onboard.core.measurements import AirspeedMeas, BaroAltitude, GpsFix, HeadingMeas, TrafficReport
from onboard.core.types import KinematicState
from sim_bridge.world import World
from zenflock.frames import GeodeticOrigin
from zenflock.mav import ardupilot, codec

__all__ = ["arduplane_sensor_messages", "autopilot_input", "sensor_messages", "system_time", "traffic_messages"]


def _attitude_or_hud(world: World, uid: int, m: HeadingMeas | AirspeedMeas, truth: Any, st: Any, *,
                     boot_s: float, origin: GeodeticOrigin) -> Any:
    """ATTITUDE of a heading sample (roll and pitch of the airframe, the measured yaw, the
    heading rate; time_boot_ms = boot_s) or VFR_HUD of an airspeed sample: the same in both
    profiles."""
    if isinstance(m, HeadingMeas):
        roll, pitch = world.roll_pitch_rad(uid)
        return codec.build_attitude(dataclasses.replace(m, stamp_s=boot_s), roll_rad=roll, pitch_rad=pitch,
                                    yaw_rate_rps=math.radians(world.heading_rate_dps[uid]))
    return codec.build_vfr_hud(m, groundspeed_mps=truth.ground_speed_mps, heading_deg=st.heading_deg,
                               alt_m=origin.alt_m + truth.h_m, climb_mps=truth.vh_mps)


def sensor_messages(world: World, uid: int, t_s: float, *, stamp_s: float, boot_s: float,
                    origin: GeodeticOrigin) -> tuple[list[Any], GpsFix | None]:
    """The sensor messages of uid due at run time t_s (s), stamped stamp_s (s: the run
    clock's stamp of t_s) and, for ATTITUDE, boot_s (s since boot as time_boot_ms carries
    it); also the GPS fix sent (None if none was due). Raises SchemaError when a value
    does not fit its MAVLink field."""
    truth = world.truth(uid, t_s)
    st = world.airframes[uid].state
    batch: list[Any] = []
    last_gps: GpsFix | None = None
    for m in world.sample(uid, t_s, truth):
        if isinstance(m, GpsFix):
            last_gps = dataclasses.replace(m, stamp_s=stamp_s)
            batch.append(codec.build_hil_gps(last_gps, origin))
        elif isinstance(m, BaroAltitude):
            batch.append(codec.build_altitude(dataclasses.replace(m, stamp_s=stamp_s), origin))
        elif isinstance(m, HeadingMeas | AirspeedMeas):
            batch.append(_attitude_or_hud(world, uid, m, truth, st, boot_s=boot_s, origin=origin))
    return batch, last_gps


def arduplane_sensor_messages(world: World, uid: int, t_s: float, *, stamp_s: float, boot_s: float,
                              origin: GeodeticOrigin, last_fix: GpsFix | None = None) -> tuple[list[Any], GpsFix | None]:
    """What a real ArduPlane sends uid's agent for the samples `sensor_messages` would
    send at run time t_s (s), from the same `World.sample` draws and in their order:

    - GpsFix -> GPS_RAW_INT (`codec.build_gps_raw_int`: lat/lon/alt, vel/cog, h_acc /
      v_acc / vel_acc; time_usec = stamp_s);
    - BaroAltitude -> GLOBAL_POSITION_INT (`codec.build_global_position_int`, the EKF's
      report): lat/lon and velocities of the latest fix (this tick's if one came before
      it, else last_fix), alt = the baro altitude, time_boot_ms = boot_s; left out while
      no fix is known (an EKF without a position reports none);
    - HeadingMeas -> ATTITUDE (roll, pitch from `World.roll_pitch_rad`, yaw = the
      measured heading, time_boot_ms = boot_s), as `sensor_messages`;
    - AirspeedMeas -> VFR_HUD, as `sensor_messages`.

    stamp_s / boot_s as for `sensor_messages` (lockstep: both the tick). last_fix: the
    second item an earlier call returned for uid (the bridge keeps it per link). Returns
    (messages, the GPS fix sent, None if none was due). Raises SchemaError when a value
    does not fit its MAVLink field."""
    truth = world.truth(uid, t_s)
    st = world.airframes[uid].state
    batch: list[Any] = []
    sent: GpsFix | None = None
    fix = last_fix if last_fix is not None and last_fix.fix_ok and last_fix.is_finite() else None
    for m in world.sample(uid, t_s, truth):
        if isinstance(m, GpsFix):
            sent = dataclasses.replace(m, stamp_s=stamp_s)
            batch.append(codec.build_gps_raw_int(sent, origin))
            if sent.fix_ok and sent.is_finite():
                fix = sent
        elif isinstance(m, BaroAltitude):
            if fix is None:
                continue
            batch.append(codec.build_global_position_int(KinematicState(
                uav_id=uid, stamp_s=boot_s, x_m=fix.x_m, y_m=fix.y_m, h_m=m.h_m,
                vx_mps=fix.vx_mps, vy_mps=fix.vy_mps, vh_mps=fix.vh_mps), origin))
        elif isinstance(m, HeadingMeas | AirspeedMeas):
            batch.append(_attitude_or_hud(world, uid, m, truth, st, boot_s=boot_s, origin=origin))
    return batch, sent


def traffic_messages(reports: list[TrafficReport], origin: GeodeticOrigin) -> list[tuple[int, Any]]:
    """(broadcaster id, ADSB_VEHICLE) of each report; raises SchemaError for a report
    whose values do not fit (the caller counts it and goes on with the others)."""
    return [(rep.uav_id, codec.build_adsb_vehicle(rep, origin)) for rep in reports]


def system_time(t_s: float, *, unix_usec: int = 0) -> Any:
    """SYSTEM_TIME of the lockstep tick t_s: time_boot_ms = round(t_s * 1000)
    (time_unix_usec: informative only, the bridge's wall clock)."""
    return mavlink2.MAVLink_system_time_message(unix_usec, round(t_s * 1000.0))


def autopilot_input(world: World, uid: int, msg: Any) -> Any:
    """The tick's setpoint message of uid's agent, read as uid's autopilot reads it: an
    acceleration setpoint (SET_POSITION_TARGET_LOCAL_NED) for the stand-in, an
    `ardupilot.AttitudeCommand` (SET_ATTITUDE_TARGET decoded as ArduPlane does) for an
    ArduPlane; what `World.apply_setpoints` takes. Raises SchemaError (MavlinkError) for
    a message the autopilot refuses."""
    if world.autopilot_kind[uid] == "arduplane":
        if msg.get_type() != "SET_ATTITUDE_TARGET":
            raise codec.MavlinkError("type", "an ArduPlane takes SET_ATTITUDE_TARGET as its setpoint", schema=msg.get_type())
        if msg.target_system != uid:  # MAVLink routing: not for this vehicle
            raise codec.MavlinkError("target_system", f"{msg.target_system} is not this vehicle ({uid})",
                                     schema=msg.get_type())
        return ardupilot.decode_set_attitude_target(msg)
    return codec.parse_accel_setpoint(msg, own_system=uid)
