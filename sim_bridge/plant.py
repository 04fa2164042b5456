"""Point-mass fixed-wing airframe and the autopilot stand-in that flies it.

Frame: local ENU metres (x east, y north, h up). Heading psi in degrees clockwise from
north (the direction of the *air* velocity), flight-path angle gamma in degrees, positive
climbing. Air velocity v_a = V (cos g sin psi, cos g cos psi, sin g); ground velocity =
v_a + wind. Pure math: no asyncio, Zenoh or MAVLink import, no randomness.

The stand-in turns an ENU acceleration setpoint a = (ax, ay, ah) into the three rates the
airframe has, each clamped to its limit (AirframeParams, Sec. VI-A):

    Vdot  = a . u_a                                   (along the air velocity, 3D)
    psi'  = (a . n) / (V cos g)                       (n = right of track: (cos psi, -sin psi))
    g'    = (ah - Vdot sin g) / (V cos g)

so that, while nothing saturates, the air-relative acceleration equals a; in particular
h'' = ah, the paper's double integrator of Eq. 6 (h_i'' = T_i / m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from onboard.core.types import AccelSetpoint, KinematicState
from zenflock.frames import wrap_pi
from zenflock.params import AirframeParams

#: Largest integration sub-step (s).
MAX_SUBSTEP_S = 0.005

# Hold-mode (offboard-loss failsafe) gains: heading 1st order, airspeed 1st order,
# altitude PD with critical damping (omega 0.5 rad/s).
_HOLD_HEADING_GAIN_PER_S = 0.5
_HOLD_AIRSPEED_GAIN_PER_S = 0.3
_HOLD_ALT_KP_PER_S2 = 0.25
_HOLD_ALT_KD_PER_S = 1.0


def _clamp(v: float, lim: float) -> float:
    return lim if v > lim else (-lim if v < -lim else v)


@dataclass(frozen=True, slots=True)
class AirframeState:
    """Airframe state: position (m, ENU), airspeed (m/s), heading (deg cw from north,
    of the air velocity), flight-path angle (deg, climb positive)."""

    x_m: float
    y_m: float
    h_m: float
    airspeed_mps: float
    heading_deg: float
    flight_path_deg: float = 0.0

    @property
    def air_velocity_enu(self) -> np.ndarray:
        """Air velocity (3,) in ENU (m/s)."""
        psi = math.radians(self.heading_deg)
        g = math.radians(self.flight_path_deg)
        vh = self.airspeed_mps * math.cos(g)
        return np.array([vh * math.sin(psi), vh * math.cos(psi), self.airspeed_mps * math.sin(g)])

    def ground_velocity_enu(self, wind_enu_mps: np.ndarray | None = None) -> np.ndarray:
        """Ground velocity (3,) in ENU (m/s): air velocity + wind."""
        v = self.air_velocity_enu
        if wind_enu_mps is not None:
            v = v + np.asarray(wind_enu_mps, dtype=float)
        return v


class AutopilotStandIn:
    """Turns ENU acceleration setpoints into heading, airspeed and flight-path rates.

    Two modes: following setpoints (default; zero acceleration until the first one) and
    hold (PX4-like offboard-loss failsafe: heading, altitude and airspeed captured when
    `hold` is called, flown with a simple hold law under the same limits).
    """

    def __init__(self, params: AirframeParams) -> None:
        self.params = params
        self._setpoint = (0.0, 0.0, 0.0)
        self._hold: tuple[float, float, float] | None = None  # (psi_rad, h_m, V_mps)
        self._yaw_lim = math.radians(params.yaw_rate_limit_dps)
        self._pitch_lim = math.radians(params.pitch_rate_limit_dps)
        self._gamma_lim = math.radians(params.flight_path_limit_deg)

    @property
    def holding(self) -> bool:
        """True while in hold mode."""
        return self._hold is not None

    @property
    def hold_target(self) -> tuple[float, float, float] | None:
        """(heading_deg, altitude_m, airspeed_mps) held, or None when not holding."""
        if self._hold is None:
            return None
        psi, h, v = self._hold
        return (math.degrees(psi) % 360.0, h, v)

    def set_setpoint(self, sp: AccelSetpoint) -> None:
        """Latch an ENU acceleration setpoint (m/s^2); non-finite components read as 0."""
        vals = (sp.ax_mps2, sp.ay_mps2, sp.ah_mps2)
        self._setpoint = tuple(v if math.isfinite(v) else 0.0 for v in vals)  # type: ignore[assignment]

    def hold(self, state: AirframeState) -> None:
        """Enter hold mode: keep the heading, altitude and airspeed of `state`."""
        v = min(max(state.airspeed_mps, self.params.airspeed_min_mps), self.params.airspeed_max_mps)
        self._hold = (math.radians(state.heading_deg), state.h_m, v)

    def resume(self) -> None:
        """Leave hold mode; follow setpoints again (zero acceleration until a new one)."""
        self._hold = None
        self._setpoint = (0.0, 0.0, 0.0)

    def rates(
        self, v_mps: float, psi_rad: float, gamma_rad: float, h_m: float, wind_up_mps: float
    ) -> tuple[float, float, float]:
        """(Vdot m/s^2, psi' rad/s, gamma' rad/s) after limits, for the current state."""
        p = self.params
        cg, sg = math.cos(gamma_rad), math.sin(gamma_rad)
        sp, cp = math.sin(psi_rad), math.cos(psi_rad)
        vcg = max(v_mps * cg, 1e-3)
        if self._hold is None:
            ax, ay, ah = self._setpoint
            # Vdot = a . u_a
            vdot = (ax * sp + ay * cp) * cg + ah * sg
            # psi' = a . n / (V cos g), n = (cos psi, -sin psi)
            psi_dot = (ax * cp - ay * sp) / vcg
        else:
            psi0, h0, v0 = self._hold
            psi_dot = _HOLD_HEADING_GAIN_PER_S * wrap_pi(psi0 - psi_rad)
            vdot = _HOLD_AIRSPEED_GAIN_PER_S * (v0 - v_mps)
            vh_ground = v_mps * sg + wind_up_mps
            ah = _HOLD_ALT_KP_PER_S2 * (h0 - h_m) - _HOLD_ALT_KD_PER_S * vh_ground
        vdot = _clamp(vdot, p.accel_along_limit_mps2)
        # envelope: no acceleration out of [airspeed_min, airspeed_max]
        if (v_mps >= p.airspeed_max_mps and vdot > 0.0) or (v_mps <= p.airspeed_min_mps and vdot < 0.0):
            vdot = 0.0
        psi_dot = _clamp(psi_dot, self._yaw_lim)
        # gamma' = (ah - Vdot sin g) / (V cos g)   (gives h'' = ah, Eq. 6)
        gamma_dot = _clamp((ah - vdot * sg) / vcg, self._pitch_lim)
        if (gamma_rad >= self._gamma_lim and gamma_dot > 0.0) or (gamma_rad <= -self._gamma_lim and gamma_dot < 0.0):
            gamma_dot = 0.0
        return vdot, psi_dot, gamma_dot


class Airframe:
    """One point-mass fixed-wing airframe with its autopilot stand-in.

    `command(sp)` latches a setpoint, `hold()` / `resume()` switch the failsafe,
    `step(dt_s, wind_enu_mps)` integrates (semi-implicit Euler on V, psi, gamma with
    trapezoidal position, sub-steps <= 5 ms; wind held over the step). Deterministic.
    """

    def __init__(self, params: AirframeParams, state: AirframeState) -> None:
        self.params = params
        self.autopilot = AutopilotStandIn(params)
        self._x = state.x_m
        self._y = state.y_m
        self._h = state.h_m
        self._v = min(max(state.airspeed_mps, params.airspeed_min_mps), params.airspeed_max_mps)
        self._psi = math.radians(state.heading_deg)
        lim = math.radians(params.flight_path_limit_deg)
        self._gamma = min(max(math.radians(state.flight_path_deg), -lim), lim)
        self._wind = np.zeros(3)
        self._last_accel = np.zeros(3)

    @property
    def state(self) -> AirframeState:
        """The current airframe state."""
        return AirframeState(
            x_m=self._x,
            y_m=self._y,
            h_m=self._h,
            airspeed_mps=self._v,
            heading_deg=math.degrees(self._psi) % 360.0,
            flight_path_deg=math.degrees(self._gamma),
        )

    @property
    def wind_enu_mps(self) -> np.ndarray:
        """Wind (3,) used by the last step (m/s, ENU)."""
        return self._wind.copy()

    def command(self, sp: AccelSetpoint) -> None:
        """Hand an ENU acceleration setpoint to the autopilot stand-in."""
        self.autopilot.set_setpoint(sp)

    def hold(self) -> None:
        """Failsafe: hold heading, altitude and airspeed of this moment."""
        self.autopilot.hold(self.state)

    def resume(self) -> None:
        """Back to following setpoints."""
        self.autopilot.resume()

    def _air_velocity(self) -> tuple[float, float, float]:
        cg = math.cos(self._gamma)
        return (
            self._v * cg * math.sin(self._psi),
            self._v * cg * math.cos(self._psi),
            self._v * math.sin(self._gamma),
        )

    def step(self, dt_s: float, wind_enu_mps: np.ndarray | None = None) -> AirframeState:
        """Integrate over dt_s (s) with the wind (3,) m/s ENU held constant; returns the state."""
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s}")
        if wind_enu_mps is not None:
            w = np.asarray(wind_enu_mps, dtype=float)
            if w.shape != (3,) or not np.all(np.isfinite(w)):
                raise ValueError("wind_enu_mps must be a finite (3,) vector")
            self._wind = w.copy()
        we, wn, wu = (float(c) for c in self._wind)
        p = self.params
        n = max(1, math.ceil(dt_s / MAX_SUBSTEP_S - 1e-9))
        h = dt_s / n
        glim = math.radians(p.flight_path_limit_deg)
        v_start = self._air_velocity()
        va = v_start
        for _ in range(n):
            vdot, psi_dot, gamma_dot = self.autopilot.rates(self._v, self._psi, self._gamma, self._h, wu)
            self._v = min(max(self._v + vdot * h, p.airspeed_min_mps), p.airspeed_max_mps)
            self._psi = (self._psi + psi_dot * h) % (2.0 * math.pi)
            self._gamma = min(max(self._gamma + gamma_dot * h, -glim), glim)
            vb = self._air_velocity()
            # trapezoidal position: exact for constant acceleration
            self._x += (0.5 * (va[0] + vb[0]) + we) * h
            self._y += (0.5 * (va[1] + vb[1]) + wn) * h
            self._h += (0.5 * (va[2] + vb[2]) + wu) * h
            va = vb
        self._last_accel = (np.array(va) - np.array(v_start)) / dt_s
        return self.state

    def actual_accel_enu(self) -> np.ndarray:
        """Mean air-relative acceleration (3,) m/s^2 ENU the airframe produced over the last step."""
        return self._last_accel.copy()

    def true_state(self, uav_id: int, t_s: float, wind_enu_mps: np.ndarray | None = None) -> KinematicState:
        """Ground truth as a KinematicState: ground velocity = air velocity + wind
        (the given wind, else the one used by the last step)."""
        w = self._wind if wind_enu_mps is None else np.asarray(wind_enu_mps, dtype=float)
        va = self._air_velocity()
        return KinematicState(
            uav_id=uav_id,
            stamp_s=t_s,
            x_m=self._x,
            y_m=self._y,
            h_m=self._h,
            vx_mps=va[0] + float(w[0]),
            vy_mps=va[1] + float(w[1]),
            vh_mps=va[2] + float(w[2]),
        )
