"""The autopilot stand-in's MAVLink output: what one tick of the World sends each agent.

Frame: the World's local ENU metres; the builders (`zenflock.mav.codec`) convert to NED /
WGS-84. Pure: returns message objects; the bridge sends them over UDP, the in-process
harness hands them to its agents through `codec.as_received` (what the receiver decodes).

Per UAV and tick, in this order: its sensor messages due at t (HIL_GPS, ALTITUDE,
ATTITUDE, VFR_HUD, in the order `World.sample` draws them), then every other airframe's
broadcast due at t (ADSB_VEHICLE, ascending id), then SYSTEM_TIME in lockstep (it closes
the batch: the agent runs the tick on it).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from onboard.core.measurements import AirspeedMeas, BaroAltitude, GpsFix, HeadingMeas, TrafficReport
from sim_bridge.world import World
from zenflock.frames import GeodeticOrigin
from zenflock.mav import codec

__all__ = ["sensor_messages", "system_time", "traffic_messages"]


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
        elif isinstance(m, HeadingMeas):
            roll, pitch = world.roll_pitch_rad(uid)
            batch.append(codec.build_attitude(
                dataclasses.replace(m, stamp_s=boot_s), roll_rad=roll, pitch_rad=pitch,
                yaw_rate_rps=math.radians(world.heading_rate_dps[uid])))
        elif isinstance(m, AirspeedMeas):
            batch.append(codec.build_vfr_hud(
                m, groundspeed_mps=truth.ground_speed_mps, heading_deg=st.heading_deg,
                alt_m=origin.alt_m + truth.h_m, climb_mps=truth.vh_mps))
    return batch, last_gps


def traffic_messages(reports: list[TrafficReport], origin: GeodeticOrigin) -> list[tuple[int, Any]]:
    """(broadcaster id, ADSB_VEHICLE) of each report; raises SchemaError for a report
    whose values do not fit (the caller counts it and goes on with the others)."""
    return [(rep.uav_id, codec.build_adsb_vehicle(rep, origin)) for rep in reports]


def system_time(t_s: float, *, unix_usec: int = 0) -> Any:
    """SYSTEM_TIME of the lockstep tick t_s: time_boot_ms = round(t_s * 1000)
    (time_unix_usec: informative only, the bridge's wall clock)."""
    return mavlink2.MAVLink_system_time_message(unix_usec, round(t_s * 1000.0))
