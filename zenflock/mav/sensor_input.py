"""What an agent takes from its autopilot's MAVLink stream: the one input path of the
onboard agent process and of the in-process harness.

Frame: the messages carry NED / WGS-84 (see `zenflock.mav.codec`); what reaches the core
is local ENU metres. Times: lockstep keeps the stamps the bridge sent (sim time); realtime
stamps each measurement on receipt with the agent's clock (`now_s`), the link's own
stamps being the bridge's clock.

Two input profiles, one per autopilot (`codec`'s module doc):
- "stand-in" (the default, the point-mass autopilot stand-in): HIL_GPS, ALTITUDE, ATTITUDE
  and VFR_HUD become the estimator's measurements;
- "arduplane" (what a real ArduPlane streams): GPS_RAW_INT -> GpsFix (its vertical speed
  is the vz of the latest GLOBAL_POSITION_INT: a GPS_RAW_INT is held until the next
  GLOBAL_POSITION_INT, GPS_RAW_INT or SYSTEM_TIME, so a fix gets the EKF's vz of its own
  batch where the batch has one, else the latest before it (never a later batch's: the
  fix would reach the filter late); refused, counted in ``gps_raw_int_no_vz``, when no vz
  within GPS_VZ_MAX_AGE_S of it is known), GLOBAL_POSITION_INT -> BaroAltitude (its alt, ArduPlane's EKF altitude),
  ATTITUDE -> HeadingMeas, VFR_HUD -> AirspeedMeas. HIL_GPS and ALTITUDE are refused and
  counted (``refused_hil_gps``, ``refused_altitude``): they are inputs of an autopilot, a
  real ArduPlane never sends them.
In both, VFR_HUD has no stamp: lockstep gives it the batch's last stamp; ADSB_VEHICLE (another airframe's own
broadcast) becomes a TrafficReport (lockstep: kept until SYSTEM_TIME closes the batch and
stamped with its tick less its time since last contact); SYSTEM_TIME (lockstep) ends the
tick's batch: `on_tick(t_k)`. A message that fails its checks is refused, counted by type
in `rejected` (``mavlink_<type>``) and reported to `warn`, never raised.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Callable, Collection, MutableMapping
from typing import Any, Literal

from zenflock.errors import SchemaError
from zenflock.frames import GeodeticOrigin
from zenflock.mav import codec
from zenflock.params import SensorParams

__all__ = ["PROFILES", "SensorInput"]

Profile = Literal["stand-in", "arduplane"]
#: The autopilot profiles (`onboard.agent --autopilot`).
PROFILES: tuple[Profile, ...] = ("stand-in", "arduplane")
#: Largest distance in time (s) between a GPS_RAW_INT and the GLOBAL_POSITION_INT whose vz
#: completes its fix.
GPS_VZ_MAX_AGE_S = 1.0
#: What the "arduplane" profile refuses: inputs of an autopilot, never sent by one.
_AUTOPILOT_INPUTS = frozenset({"HIL_GPS", "ALTITUDE"})


class SensorInput:
    """One agent's MAVLink input. `core` takes `on_measurement(m)` and `on_traffic(rep)`;
    `on_tick(t_s)` hears the end of a lockstep batch; `warn(key, text)` a refusal.
    `received` counts the messages taken in, by type (the agent's stream requests stop
    once each has come)."""

    def __init__(self, core: Any, *, origin: GeodeticOrigin, sensors: SensorParams, uav_ids: Collection[int],
                 lockstep: bool, now_s: Callable[[], float], on_tick: Callable[[float], None] | None = None,
                 warn: Callable[[str, str], None] | None = None, rejected: MutableMapping[str, int] | None = None,
                 profile: Profile = "stand-in") -> None:
        """rejected: where the refusals are counted (the agent passes its own counters);
        profile: the autopilot's ("stand-in" or "arduplane", module doc)."""
        if profile not in PROFILES:
            raise ValueError(f"unknown autopilot profile {profile!r}; known: {', '.join(PROFILES)}")
        self.profile = profile
        self.core = core
        self.origin = origin
        self.sensors = sensors
        self.uav_ids = frozenset(uav_ids)
        self.lockstep = lockstep
        self.now_s = now_s
        self.on_tick = on_tick
        self.warn = warn
        self.rejected: MutableMapping[str, int] = rejected if rejected is not None else Counter()
        self.traffic_received: Counter[int] = Counter()
        self._pending_stamp: float | None = None
        self._pending_traffic: list[Any] = []
        self.received: Counter[str] = Counter()
        # arduplane: the GPS_RAW_INT waiting for its vz (message, receipt time in realtime)
        # and the latest GLOBAL_POSITION_INT's (vz m/s up, its stamp: own in lockstep, receipt)
        self._pending_gps: tuple[Any, float] | None = None
        self._vz: tuple[float, float] | None = None

    def feed(self, msg: Any) -> None:
        """One decoded MAVLink message from the autopilot."""
        if self.profile == "arduplane":
            self._feed_arduplane(msg)
            return
        t = msg.get_type()
        sens = self.sensors
        origin = self.origin
        try:
            if self._tick_or_traffic(msg, t):
                return
            if t == "HIL_GPS":
                m: Any = codec.parse_hil_gps(msg, origin, sacc_mps=sens.gps_vel_sigma_mps)
            elif t == "ALTITUDE":
                m = codec.parse_altitude(msg, origin, sigma_m=sens.baro_sigma_m)
            elif t == "ATTITUDE":
                m = codec.parse_attitude(msg, sigma_deg=sens.heading_sigma_deg)
            elif t == "VFR_HUD":
                stamp = self._pending_stamp if self.lockstep and self._pending_stamp is not None else self.now_s()
                m = codec.parse_vfr_hud(msg, stamp_s=stamp, sigma_mps=sens.airspeed_sigma_mps)
            else:
                return
        except SchemaError as e:
            self.rejected[f"mavlink_{t.lower()}"] += 1
            if self.warn is not None:
                self.warn(f"mav-{t}", f"rejected {t}: {e}")
            return
        self.received[t] += 1
        self._measure(m)

    def _measure(self, m: Any) -> None:
        """A measurement to the core: lockstep keeps its stamp (and notes it for VFR_HUD),
        realtime stamps it now."""
        if self.lockstep:
            self._pending_stamp = m.stamp_s
        else:
            m = dataclasses.replace(m, stamp_s=self.now_s())
        self.core.on_measurement(m)

    def _refuse(self, t: str, e: SchemaError) -> None:
        self.rejected[f"mavlink_{t.lower()}"] += 1
        if self.warn is not None:
            self.warn(f"mav-{t}", f"rejected {t}: {e}")

    def _feed_arduplane(self, msg: Any) -> None:
        """One message of a real ArduPlane's stream (module doc)."""
        t = msg.get_type()
        sens = self.sensors
        if t in _AUTOPILOT_INPUTS:
            self.rejected[f"refused_{t.lower()}"] += 1
            if self.warn is not None:
                self.warn(f"mav-{t}", f"refused {t}: an autopilot input, which a real ArduPlane never sends")
            return
        if t in ("GLOBAL_POSITION_INT", "GPS_RAW_INT", "SYSTEM_TIME"):
            # each of these completes a waiting GPS_RAW_INT (GLOBAL_POSITION_INT with its own vz)
            if t == "GLOBAL_POSITION_INT":
                try:
                    gp = codec.parse_global_position_int(msg, self.origin)
                except SchemaError as e:
                    self._refuse(t, e)
                    gp = None
                if gp is not None:
                    self._vz = (gp.vh_mps, gp.stamp_s if self.lockstep else self.now_s())
            self._flush_gps()
            if t == "GLOBAL_POSITION_INT":
                if gp is not None:
                    self.received[t] += 1
                    self._measure(gp.baro_altitude(sigma_m=sens.baro_sigma_m))
                return
            if t == "GPS_RAW_INT":
                self._pending_gps = (msg, 0.0 if self.lockstep else self.now_s())  # realtime: its receipt
                return
        try:
            if self._tick_or_traffic(msg, t):
                return
            if t == "ATTITUDE":
                m: Any = codec.parse_attitude(msg, sigma_deg=sens.heading_sigma_deg)
            elif t == "VFR_HUD":
                stamp = self._pending_stamp if self.lockstep and self._pending_stamp is not None else self.now_s()
                m = codec.parse_vfr_hud(msg, stamp_s=stamp, sigma_mps=sens.airspeed_sigma_mps)
            else:
                return
        except SchemaError as e:
            self._refuse(t, e)
            return
        self.received[t] += 1
        self._measure(m)

    def _flush_gps(self) -> None:
        """The waiting GPS_RAW_INT as a GpsFix with the latest vz (refused and counted
        without a vz within GPS_VZ_MAX_AGE_S of it)."""
        if self._pending_gps is None:
            return
        msg, rx_s = self._pending_gps
        self._pending_gps = None
        t = "GPS_RAW_INT"
        sens = self.sensors
        when = msg.time_usec / 1e6 if self.lockstep else rx_s
        if self._vz is None or not abs(self._vz[1] - when) <= GPS_VZ_MAX_AGE_S:
            self.rejected["gps_raw_int_no_vz"] += 1
            if self.warn is not None:
                self.warn("mav-gps-vz", "GPS_RAW_INT refused: no GLOBAL_POSITION_INT vertical speed near it")
            return
        try:
            fix = codec.parse_gps_raw_int(msg, self.origin, vh_mps=self._vz[0], hacc_m=sens.gps_pos_sigma_m,
                                          vacc_m=sens.gps_alt_sigma_m, sacc_mps=sens.gps_vel_sigma_mps)
        except SchemaError as e:
            self._refuse(t, e)
            return
        self.received[t] += 1
        if self.lockstep:
            self._measure(fix)
        else:  # stamped on the GPS_RAW_INT's receipt, not on its completion
            self.core.on_measurement(dataclasses.replace(fix, stamp_s=rx_s))

    def _tick_or_traffic(self, msg: Any, t: str) -> bool:
        """SYSTEM_TIME (lockstep: the batch's end, `on_tick`) and ADSB_VEHICLE, the same in
        both profiles; True when msg was one of them. Raises SchemaError for a malformed one
        (the caller counts it)."""
        if t == "SYSTEM_TIME":
            if self.lockstep:
                tick_s = msg.time_boot_ms / 1000.0
                self._flush_traffic(tick_s)
                if self.on_tick is not None:
                    self.on_tick(tick_s)
            return True
        if t == "ADSB_VEHICLE":
            self._on_adsb_vehicle(msg)
            return True
        return False

    def _on_adsb_vehicle(self, msg: Any) -> None:
        """Another airframe's own broadcast, forwarded by our autopilot (ADSB_VEHICLE). It
        has no timestamp: lockstep keeps it for the tick its batch closes with (after the
        batch's sensor data); realtime stamps it on receipt."""
        sens = self.sensors
        # lockstep: parsed with stamp 0 (stamp_s = -tslc) until the tick is known
        rep = codec.parse_adsb_vehicle(msg, self.origin, stamp_s=0.0 if self.lockstep else self.now_s(),
                                       pos_sigma_m=sens.transponder_pos_sigma_m,
                                       alt_sigma_m=sens.transponder_alt_sigma_m)
        if rep.uav_id not in self.uav_ids:
            self.rejected["traffic_unknown_uav"] += 1
            if self.warn is not None:
                self.warn("adsb-unknown", f"ADSB_VEHICLE of UAV {rep.uav_id}, not in the scenario")
            return
        self.traffic_received[rep.uav_id] += 1
        if self.lockstep:
            self._pending_traffic.append(rep)
            return
        self.core.on_traffic(rep)

    def _flush_traffic(self, tick_s: float) -> None:
        """Lockstep: the batch's traffic reports, stamped with its tick (less their tslc)."""
        pending, self._pending_traffic = self._pending_traffic, []
        for rep in pending:
            self.core.on_traffic(dataclasses.replace(rep, stamp_s=tick_s + rep.stamp_s))
