"""What an agent takes from its autopilot's MAVLink stream: the one input path of the
onboard agent process and of the in-process harness.

Frame: the messages carry NED / WGS-84 (see `zenflock.mav.codec`); what reaches the core
is local ENU metres. Times: lockstep keeps the stamps the bridge sent (sim time); realtime
stamps each measurement on receipt with the agent's clock (`now_s`), the link's own
stamps being the bridge's clock.

HIL_GPS, ALTITUDE, ATTITUDE and VFR_HUD become the estimator's measurements (VFR_HUD has no
stamp: lockstep gives it the batch's last stamp); ADSB_VEHICLE (another airframe's own
broadcast) becomes a TrafficReport (lockstep: kept until SYSTEM_TIME closes the batch and
stamped with its tick less its time since last contact); SYSTEM_TIME (lockstep) ends the
tick's batch: `on_tick(t_k)`. A message that fails its checks is refused, counted by type
in `rejected` (``mavlink_<type>``) and reported to `warn`, never raised.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Callable, Collection, MutableMapping
from typing import Any

from zenflock.errors import SchemaError
from zenflock.frames import GeodeticOrigin
from zenflock.mav import codec
from zenflock.params import SensorParams

__all__ = ["SensorInput"]


class SensorInput:
    """One agent's MAVLink input. `core` takes `on_measurement(m)` and `on_traffic(rep)`;
    `on_tick(t_s)` hears the end of a lockstep batch; `warn(key, text)` a refusal."""

    def __init__(self, core: Any, *, origin: GeodeticOrigin, sensors: SensorParams, uav_ids: Collection[int],
                 lockstep: bool, now_s: Callable[[], float], on_tick: Callable[[float], None] | None = None,
                 warn: Callable[[str, str], None] | None = None, rejected: MutableMapping[str, int] | None = None) -> None:
        """rejected: where the refusals are counted (the agent passes its own counters)."""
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

    def feed(self, msg: Any) -> None:
        """One decoded MAVLink message from the autopilot."""
        t = msg.get_type()
        sens = self.sensors
        origin = self.origin
        try:
            if t == "HIL_GPS":
                m: Any = codec.parse_hil_gps(msg, origin, sacc_mps=sens.gps_vel_sigma_mps)
            elif t == "ALTITUDE":
                m = codec.parse_altitude(msg, origin, sigma_m=sens.baro_sigma_m)
            elif t == "ATTITUDE":
                m = codec.parse_attitude(msg, sigma_deg=sens.heading_sigma_deg)
            elif t == "VFR_HUD":
                stamp = self._pending_stamp if self.lockstep and self._pending_stamp is not None else self.now_s()
                m = codec.parse_vfr_hud(msg, stamp_s=stamp, sigma_mps=sens.airspeed_sigma_mps)
            elif t == "ADSB_VEHICLE":
                self._on_adsb_vehicle(msg)
                return
            elif t == "SYSTEM_TIME":
                if self.lockstep:
                    tick_s = msg.time_boot_ms / 1000.0
                    self._flush_traffic(tick_s)
                    if self.on_tick is not None:
                        self.on_tick(tick_s)
                return
            else:
                return
        except SchemaError as e:
            self.rejected[f"mavlink_{t.lower()}"] += 1
            if self.warn is not None:
                self.warn(f"mav-{t}", f"rejected {t}: {e}")
            return
        if self.lockstep:
            self._pending_stamp = m.stamp_s
        else:
            m = dataclasses.replace(m, stamp_s=self.now_s())
        self.core.on_measurement(m)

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
