"""Noisy sensor suite of one airframe: GPS, barometer, heading, airspeed.

Frame: local ENU metres (x east, y north, h up), velocities m/s ENU, heading degrees
clockwise from north in [0, 360). Measurements are what the agent receives; never truth.

Schedule: sensor s is due at t = k / rate_s for k = 0, 1, 2, ... (from t = 0); a call to
`sample(t_s, ...)` emits every sensor whose next due time is <= t_s (within 1 us, so an
accumulated float clock still hits every instant) and stamps it t_s. At most one sample
per sensor and call: a rate above the call rate is capped at the call rate (counted in
`missed`). Airspeed shares the barometer's rate (same pressure board; SensorParams has no
airspeed rate of its own).

Noise (SensorParams): white Gaussian on GPS position/altitude/velocity, baro = h + b + n
with the bias b a random walk (intensity baro_drift_sigma_m_per_sqrt_s, starting at 0),
heading noise wrapped to [0, 360), airspeed noise. GPS gives no fix inside any
[start_s, end_s] of gps_dropouts_s. Run-time faults: `inject(name, **kw)` / `clear(name)`.
"""

from __future__ import annotations

import math

import numpy as np

from onboard.core.measurements import (
    AirspeedMeas,
    BaroAltitude,
    GpsFix,
    HeadingMeas,
    Measurement,
    TrafficReport,
)
from onboard.core.types import KinematicState
from sim_bridge.plant import AirframeState
from zenflock.params import SensorParams

#: Tolerance on due times (s), absorbs float accumulation in the caller's clock.
SCHEDULE_EPS_S = 1e-6

FAULTS = ("gps_dropout", "baro_bias_step", "gps_noise_scale")


class SampleSchedule:
    """Due instants k / rate_hz, k = 0, 1, ...; integer counter, so no drift."""

    __slots__ = ("k", "missed", "rate_hz")

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = float(rate_hz)
        self.k = 0
        self.missed = 0

    def due(self, t_s: float) -> bool:
        if self.k / self.rate_hz > t_s + SCHEDULE_EPS_S:
            return False
        # advance past every instant <= t_s; extra ones are missed (rate > call rate)
        k_last = math.floor((t_s + SCHEDULE_EPS_S) * self.rate_hz)
        while (k_last + 1) / self.rate_hz <= t_s + SCHEDULE_EPS_S:
            k_last += 1
        while k_last / self.rate_hz > t_s + SCHEDULE_EPS_S:
            k_last -= 1
        self.missed += max(0, k_last - self.k)
        self.k = k_last + 1
        return True


class SensorSuite:
    """Sensors of one UAV; `sample(t_s, truth, airframe_state)` -> list of measurements due."""

    def __init__(self, params: SensorParams, rng: np.random.Generator) -> None:
        self.params = params
        self._rng = rng
        self._gps = SampleSchedule(params.gps_rate_hz)
        self._baro = SampleSchedule(params.baro_rate_hz)
        self._heading = SampleSchedule(params.heading_rate_hz)
        self._airspeed = SampleSchedule(params.baro_rate_hz)
        self._dropouts = [(float(a), float(b)) for a, b in params.gps_dropouts_s]
        self._baro_bias_m = 0.0
        self._baro_bias_t_s: float | None = None
        self._faults: dict[str, dict[str, float]] = {}

    # ---- faults -----------------------------------------------------------------
    def inject(self, fault: str, **kw: float) -> None:
        """Start a run-time fault.

        "gps_dropout": no GPS fix until cleared (or until `until_s`, if given).
        "baro_bias_step": add `step_m` (m) to the baro bias until cleared.
        "gps_noise_scale": multiply GPS noise by `scale`; the reported accuracies stay
        nominal (a receiver that under-reports, which the estimator's NIS should show).
        """
        if fault not in FAULTS:
            raise ValueError(f"unknown fault {fault!r}; known: {', '.join(FAULTS)}")
        for k, v in kw.items():
            if not math.isfinite(float(v)):
                raise ValueError(f"fault {fault}: {k} must be finite")
        if fault == "baro_bias_step":
            kw = {"step_m": float(kw.get("step_m", 5.0))}
        elif fault == "gps_noise_scale":
            scale = float(kw.get("scale", 5.0))
            if scale < 0.0:
                raise ValueError("fault gps_noise_scale: scale must be >= 0")
            kw = {"scale": scale}
        elif fault == "gps_dropout":
            kw = {"until_s": float(kw["until_s"])} if "until_s" in kw else {}
        self._faults[fault] = dict(kw)

    def clear(self, fault: str) -> None:
        """End a run-time fault (no-op if not active)."""
        if fault not in FAULTS:
            raise ValueError(f"unknown fault {fault!r}; known: {', '.join(FAULTS)}")
        self._faults.pop(fault, None)

    @property
    def active_faults(self) -> dict[str, dict[str, float]]:
        """Active faults and their arguments."""
        return {k: dict(v) for k, v in self._faults.items()}

    # ---- state --------------------------------------------------------------------
    @property
    def baro_bias_m(self) -> float:
        """Current baro bias (m): random-walk drift plus any injected step."""
        return self._baro_bias_m + self._faults.get("baro_bias_step", {}).get("step_m", 0.0)

    @property
    def missed(self) -> dict[str, int]:
        """Due instants skipped because the caller sampled slower than the sensor rate."""
        return {"gps": self._gps.missed, "baro": self._baro.missed, "heading": self._heading.missed, "airspeed": self._airspeed.missed}

    def gps_available(self, t_s: float) -> bool:
        """False inside a scheduled dropout or while a gps_dropout fault is active."""
        for a, b in self._dropouts:
            if a <= t_s <= b:
                return False
        f = self._faults.get("gps_dropout")
        return not (f is not None and ("until_s" not in f or t_s <= f["until_s"]))

    # ---- sampling -----------------------------------------------------------------
    def sample(self, t_s: float, truth: KinematicState, airframe_state: AirframeState) -> list[Measurement]:
        """Measurements due at t_s (s) of the given truth (ground kinematics + airframe)."""
        p = self.params
        rng = self._rng
        out: list[Measurement] = []
        if self._gps.due(t_s) and self.gps_available(t_s):
            scale = self._faults.get("gps_noise_scale", {}).get("scale", 1.0)
            n = rng.standard_normal(6) * scale
            out.append(
                GpsFix(
                    stamp_s=t_s,
                    x_m=truth.x_m + p.gps_pos_sigma_m * float(n[0]),
                    y_m=truth.y_m + p.gps_pos_sigma_m * float(n[1]),
                    h_m=truth.h_m + p.gps_alt_sigma_m * float(n[2]),
                    vx_mps=truth.vx_mps + p.gps_vel_sigma_mps * float(n[3]),
                    vy_mps=truth.vy_mps + p.gps_vel_sigma_mps * float(n[4]),
                    vh_mps=truth.vh_mps + p.gps_vel_sigma_mps * float(n[5]),
                    hacc_m=p.gps_pos_sigma_m,
                    vacc_m=p.gps_alt_sigma_m,
                    sacc_mps=p.gps_vel_sigma_mps,
                )
            )
        if self._baro.due(t_s):
            n = rng.standard_normal(2)
            if self._baro_bias_t_s is not None:
                dt = max(0.0, t_s - self._baro_bias_t_s)
                # b_{k+1} = b_k + q sqrt(dt) n   (random walk)
                self._baro_bias_m += p.baro_drift_sigma_m_per_sqrt_s * math.sqrt(dt) * float(n[0])
            self._baro_bias_t_s = t_s
            out.append(BaroAltitude(stamp_s=t_s, h_m=truth.h_m + self.baro_bias_m + p.baro_sigma_m * float(n[1]), sigma_m=p.baro_sigma_m))
        if self._heading.due(t_s):
            hdg = (airframe_state.heading_deg + p.heading_sigma_deg * float(rng.standard_normal())) % 360.0
            out.append(HeadingMeas(stamp_s=t_s, heading_deg=hdg, sigma_deg=p.heading_sigma_deg))
        if self._airspeed.due(t_s):
            tas = airframe_state.airspeed_mps + p.airspeed_sigma_mps * float(rng.standard_normal())
            out.append(AirspeedMeas(stamp_s=t_s, airspeed_mps=tas, sigma_mps=p.airspeed_sigma_mps))
        return out


#: Stream key of the transponders' noise (kept apart from the sensor streams, so adding a
#: transponder changed no existing sensor sequence).
TRANSPONDER_STREAM = 0x7A5


def transponder_rng(seed: int, uav_id: int) -> np.random.Generator:
    """The noise stream of UAV uav_id's transponder for the run seed `seed` (the bridge's
    World and the harness use this same function, so both draw the same reports)."""
    return np.random.default_rng([int(seed), TRANSPONDER_STREAM, int(uav_id)])


class Transponder:
    """One autopilot's own position broadcast (ADS-B out / Remote ID style).

    It comes from the autopilot and its own GPS, independent of the onboard agent: a
    UAV whose agent is dead keeps broadcasting. Due at k / transponder_rate_hz (k = 0,
    1, ...; rate 0 = none); position noise transponder_pos_sigma_m per horizontal axis,
    altitude noise transponder_alt_sigma_m, velocity noise gps_vel_sigma_mps. The other
    UAVs' autopilots receive it and forward it to their agents (MAVLink ADSB_VEHICLE)."""

    def __init__(self, uav_id: int, params: SensorParams, rng: np.random.Generator) -> None:
        self.uav_id = uav_id
        self.params = params
        self._rng = rng
        self._due = SampleSchedule(params.transponder_rate_hz) if params.transponder_rate_hz > 0.0 else None

    def sample(self, t_s: float, truth: KinematicState) -> TrafficReport | None:
        """The broadcast due at t_s (s) of the given truth, or None."""
        if self._due is None or not self._due.due(t_s):
            return None
        p = self.params
        n = self._rng.standard_normal(6)
        return TrafficReport(
            uav_id=self.uav_id, stamp_s=t_s,
            x_m=truth.x_m + p.transponder_pos_sigma_m * float(n[0]),
            y_m=truth.y_m + p.transponder_pos_sigma_m * float(n[1]),
            h_m=truth.h_m + p.transponder_alt_sigma_m * float(n[2]),
            vx_mps=truth.vx_mps + p.gps_vel_sigma_mps * float(n[3]),
            vy_mps=truth.vy_mps + p.gps_vel_sigma_mps * float(n[4]),
            vh_mps=truth.vh_mps + p.gps_vel_sigma_mps * float(n[5]),
            pos_sigma_m=p.transponder_pos_sigma_m, alt_sigma_m=p.transponder_alt_sigma_m,
        )
