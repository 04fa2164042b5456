"""The outer loop to a real fixed-wing autopilot: the law's ENU acceleration setpoint ->
an ArduPlane attitude target (roll, pitch, thrust), what SET_ATTITUDE_TARGET carries.

Frames and signs: the setpoint is ENU (ax east, ay north, ah up, m/s^2); heading psi is
degrees clockwise from north; the target's angles are ArduPlane's Euler 3-2-1 angles in
NED: roll phi right wing down +, pitch theta nose up +, yaw = heading; thrust is
normalised to [0, 1] (ArduPlane takes throttle % = 100 thrust). Pure math: no I/O.

Inputs, and where the agent takes them (`onboard.core.agent_core.AgentCore`):
- a = (ax, ay, ah): `ControlOutput.setpoint` of the law (Eq. 18-21 vertically, the
  horizontal APF guidance), an acceleration of the air-relative velocity (as the
  point-mass stand-in reads it, `sim_bridge.plant`);
- V: airspeed (m/s), `OwnStateEstimator.airspeed_mps` (smoothed VFR_HUD airspeed);
- psi: heading of the air velocity (deg), `OwnStateEstimator.heading_deg` (smoothed
  ATTITUDE yaw: the nose, equal to the air velocity's heading at small sideslip);
- vh: vertical speed (m/s, up +), the estimate's `KinematicState.vh_mps`;
  the flight-path angle is gamma = asin(vh / V) (no vertical wind).

The loop (u = (sin psi, cos psi) along the heading, n = (cos psi, -sin psi) to its right):

    a_lat  = a . n = ax cos psi - ay sin psi                    (horizontal, normal to track)
    Vdot_c = (a . u) cos gamma + ah sin gamma                   (along the air velocity, 3D)
             clamped to +-accel_along_limit; outside [V_min, V_max] at least
             k_env (V_min - V) / at most k_env (V_max - V) (back into the envelope)
    g'_c   = (ah + a_v - Vdot_c sin gamma) / (V cos gamma)      (clamped to the pitch-rate limit)

so that, realised, h'' = ah: the paper's double integrator of Eq. 6 (h_i'' = T_i / m),
as the stand-in gives it. Then:

    roll      phi  = atan(a_lat / (g cos gamma))        (coordinated turn; atan(a_lat / g) level)
              |phi| <= min(roll_limit, atan(V psi'_max / g))  (psi' = g tan(phi) / V <= 12 deg/s;
              the leader's roll_limit 10 deg below the followers': their turn authority)
    lift      n = cos gamma / cos phi                   (load factor of the turn)
              C_L = n (W/S) / q,  q = rho V^2 / 2
              alpha = (C_L - C_L0) / C_La               (quasi-steady, linear lift; clamped)
    path      T_g = V (W/S) / (g q C_La)                (the lift model's flight-path time
                                                          constant: the horizon)
              gamma_c = gamma + (T_g + tau_theta) g'_c  (clamped to +-flight_path_limit; tau_theta
                                                        the lead for the pitch loop's lag)
    pitch     theta_c = gamma_c + alpha cos phi         (small alpha, no sideslip)
              theta moves to theta_c at most pitch_rate_limit (10 deg/s), inside
              [pitch_min, pitch_max]
    thrust    T = m (Vdot_c + a_I) + D + m g sin gamma,  D = (m g / (W/S)) q (C_D0 + k C_L^2)
              thrust = T / T_max, clamped to [0, 1]     (static linear thrust model)
    integral  a_I += k_I (Vdot_c,prev dt - (V - V_prev))      (the along-track acceleration
              error integrated, with no derivative of V; frozen while the thrust saturates
              in its direction, clamped to +-a_I,max)
    integral  a_v += k_v (ah_prev dt - (vh - vh_prev))        (the same for the vertical
              acceleration; frozen after a step whose vertical channel saturated, clamped
              to +-a_v,max)

The horizon T_g is the one at which gamma_c - gamma is exactly the extra angle of attack
that the lift model says produces V g'_c (T_g g'_c C_La q = V g'_c (W/S) / g): with the
horizon stated so, the path command and the angle of attack are one consistent model.
The integral makes the realised along-track acceleration equal the commanded one in the
steady state whatever the error of the drag and thrust model (a constant bias b in the
realised Vdot = Vdot_c + a_I + b drives a_I to -b, and Vdot to Vdot_c), so the law sees the airframe
the stand-in gives it; it is not an integral on an airspeed error, which would fight a
follower's slot keeping. The vertical integral a_v does the same for h'' = ah (Eq. 6): an
error of the lift model (C_L0, C_La, W/S, rho) is a constant vertical acceleration error
b, which the consensus law would otherwise hold against with an altitude offset of
b / gamma0 (Eq. 18; b / altitude_kp at the leader): with 10 % too little lift, b ~ 0.1 g,
that is ~0.65 m at every follower (~4 m at the leader); with a_v, none.

Assumptions: coordinated turn (no sideslip, the lift in the plane of symmetry), thrust
along the flight path (alpha small: T cos alpha ~ T, T sin alpha left out of the lift),
quasi-steady alpha (the short period is fast against this loop), small flight-path and
attack angles in theta = gamma + alpha cos phi, still air vertically, a constant air
density. What ArduPlane does with the target (GCS_Mavlink.cpp, mode GUIDED): roll and
pitch (and yaw, ignored in fixed-wing flight) from the quaternion's Euler angles,
throttle = 100 thrust, each forced for 3 s; its own roll limit (ROLL_LIMIT_DEG) and
pitch limits (PTCH_LIM_MAX_DEG / PTCH_LIM_MIN_DEG) clamp again, so the defaults here are
those parameters' defaults.

Defaults of the airframe model: the project's 90 kg UAV (paper, Sec. VI-A) as its JSBSim
model `zenflock_uav` has it (the Aerosonde of Beard and McLain, Appendix E, scaled to
90 kg): wing area 1.94821 m^2 (W/S = 453.0 N/m^2), the linear part of its lift C_L0 =
0.28, C_La = 3.45 /rad, drag C_D_p = 0.0437 with k = 1 / (pi e AR) = 0.0232 (e 0.9, AR
15.245), T_max = 550 N, rho = 1.102 kg/m^3 (ISA at 1088 m MSL, the paper's 600 m above
the default origin at 488 m): trim at 56 m/s is alpha = -0.30 deg, thrust 0.277,
T_g = 0.43 s. They are not the paper's (it gives only the mass); another airframe needs
its own, and the two integrals absorb what the model misses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from onboard.core.types import AccelSetpoint
from zenflock.errors import ConfigError
from zenflock.params import AirframeParams, param

G_MPS2 = 9.80665


@dataclass(frozen=True, slots=True)
class AttitudeTarget:
    """An ArduPlane attitude target (SET_ATTITUDE_TARGET, body-rate bits ignored).

    stamp_s: the run's clock (s); roll_deg: right wing down + (deg); pitch_deg: nose up +
    (deg); yaw_deg: heading (deg cw from north = NED yaw; ArduPlane ignores it in
    fixed-wing flight, the current heading is sent); thrust: normalised [0, 1]."""

    stamp_s: float
    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    thrust: float


@dataclass(frozen=True, slots=True)
class OuterLoopGains:
    """Limits, airframe model and gains of the outer loop (see the module doc).

    Limits come from `AirframeParams` (`for_airframe`) where the project declares them;
    the roll and pitch limits default to ArduPlane's parameters of the same meaning; the
    airframe model to the project's ~90 kg UAV (zenflock's choice)."""

    roll_limit_deg: float = param(50.0, unit="deg", lo=1.0, hi=80.0, doc="largest bank commanded of a follower (zenflock_uav's ROLL_LIMIT_DEG: the paper's 12 deg/s at 56 m/s needs 50 deg)")
    leader_roll_limit_deg: float = param(40.0, unit="deg", lo=1.0, hi=80.0, doc="largest bank commanded of the leader: 10 deg below the followers', the authority a follower on the outside of a turn needs to hold its slot (tuned on the default scenario's 60 deg turn: 9.5 m slot error with 45/45, 2.2 m with 40/50)")
    yaw_rate_limit_dps: float = param(12.0, unit="deg/s", lo=0.1, hi=90.0, doc="turn-rate limit: g tan(phi) / V never above it (paper)")
    pitch_rate_limit_dps: float = param(10.0, unit="deg/s", lo=0.1, hi=90.0, doc="rate limit of the pitch command and of the flight-path rate (paper)")
    flight_path_limit_deg: float = param(20.0, unit="deg", lo=1.0, hi=60.0, doc="largest flight-path angle commanded")
    pitch_max_deg: float = param(20.0, unit="deg", lo=0.0, hi=60.0, doc="largest pitch commanded (ArduPlane PTCH_LIM_MAX_DEG default)")
    pitch_min_deg: float = param(-25.0, unit="deg", lo=-60.0, hi=0.0, doc="lowest pitch commanded (ArduPlane PTCH_LIM_MIN_DEG default)")
    airspeed_min_mps: float = param(40.0, unit="m/s", lo=1.0, hi=200.0, doc="lower edge of the airspeed envelope")
    airspeed_max_mps: float = param(72.0, unit="m/s", lo=1.0, hi=300.0, doc="upper edge of the airspeed envelope")
    airspeed_nominal_mps: float = param(56.0, unit="m/s", lo=1.0, hi=200.0, doc="airspeed of the safe output's trim (no valid estimate)")
    accel_along_limit_mps2: float = param(3.0, unit="m/s^2", lo=0.01, hi=30.0, doc="largest along-track acceleration commanded")
    envelope_gain_per_s: float = param(0.5, unit="1/s", lo=0.0, hi=10.0, doc="k_env: acceleration back into the airspeed envelope per m/s outside it")
    mass_kg: float = param(90.0, unit="kg", lo=0.1, hi=10000.0, doc="mass m (paper)")
    wing_loading_npm2: float = param(453.03, unit="N/m^2", lo=1.0, hi=10000.0, doc="W/S: weight over wing area (90 kg on 1.94821 m^2, zenflock_uav)")
    air_density_kgpm3: float = param(1.102, unit="kg/m^3", lo=0.1, hi=1.5, doc="rho (ISA at 1088 m MSL: 600 m above the default origin)")
    cl0: float = param(0.28, unit="", lo=-1.0, hi=2.0, doc="C_L0: lift coefficient at zero angle of attack (zenflock_uav)")
    cl_alpha_per_rad: float = param(3.45, unit="1/rad", lo=0.5, hi=10.0, doc="C_La: lift-curve slope (zenflock_uav)")
    alpha_min_deg: float = param(-5.0, unit="deg", lo=-20.0, hi=0.0, doc="lowest angle of attack the model gives")
    alpha_max_deg: float = param(12.0, unit="deg", lo=0.0, hi=30.0, doc="highest angle of attack the model gives (below stall)")
    cd0: float = param(0.0437, unit="", lo=0.0, hi=1.0, doc="C_D0: zero-lift (parasitic) drag coefficient (zenflock_uav's C_D_p)")
    induced_drag_k: float = param(0.0232, unit="", lo=0.0, hi=1.0, doc="k of C_D = C_D0 + k C_L^2: 1 / (pi e AR), e 0.9, AR 15.245 (zenflock_uav)")
    thrust_max_n: float = param(550.0, unit="N", lo=1.0, hi=1e6, doc="T_max: thrust at full throttle, thrust = T / T_max (zenflock_uav)")
    accel_integral_gain_per_s: float = param(0.5, unit="1/s", lo=0.0, hi=10.0, doc="k_I of the along-track acceleration-error integral")
    accel_integral_limit_mps2: float = param(2.0, unit="m/s^2", lo=0.0, hi=30.0, doc="a_I,max: clamp of the integral's acceleration")
    vertical_integral_gain_per_s: float = param(0.5, unit="1/s", lo=0.0, hi=10.0, doc="k_v of the vertical acceleration-error integral")
    vertical_integral_limit_mps2: float = param(2.0, unit="m/s^2", lo=0.0, hi=30.0, doc="a_v,max: clamp of the vertical integral's acceleration")
    pitch_lead_s: float = param(0.45, unit="s", lo=0.0, hi=5.0, doc="tau_theta: lead added to T_g for the lag of the autopilot's pitch loop and of the airframe's alpha (tuned on the 6-DoF plant: the default scenario's climb leaves 1.66 / 1.30 / 1.18 / 1.17 m of altitude consensus error with 0 / 0.3 / 0.45 / 0.6 s, but the lead also passes the estimate's noise on to the pitch: the paper's vertical experiment hits the pitch-rate limit on 1 / 6 / 11 / 24 % of its ticks)")
    max_dt_s: float = param(1.0, unit="s", lo=0.001, hi=60.0, doc="a longer gap between steps restarts the rate limit and the integral")

    def __post_init__(self) -> None:
        for f in fields(self):
            v, lo, hi = getattr(self, f.name), f.metadata["lo"], f.metadata["hi"]
            if not math.isfinite(v):
                raise ConfigError(f.name, "must be finite")
            if not lo <= v <= hi:
                raise ConfigError(f.name, f"{v} outside [{lo:g}, {hi:g}]")
        if self.airspeed_min_mps >= self.airspeed_max_mps:
            raise ConfigError("airspeed_min_mps", f"{self.airspeed_min_mps} is not below airspeed_max_mps {self.airspeed_max_mps}")

    @classmethod
    def for_airframe(cls, airframe: AirframeParams, **overrides: float) -> OuterLoopGains:
        """Gains with the airframe's declared limits (rates, flight path, envelope, along-
        track acceleration, mass); keyword arguments override any field."""
        kw: dict[str, float] = {
            "yaw_rate_limit_dps": airframe.yaw_rate_limit_dps,
            "pitch_rate_limit_dps": airframe.pitch_rate_limit_dps,
            "flight_path_limit_deg": airframe.flight_path_limit_deg,
            "airspeed_min_mps": airframe.airspeed_min_mps,
            "airspeed_max_mps": airframe.airspeed_max_mps,
            "airspeed_nominal_mps": airframe.airspeed_nominal_mps,
            "accel_along_limit_mps2": airframe.accel_along_limit_mps2,
            "mass_kg": airframe.mass_kg,
        }
        kw.update(overrides)
        return cls(**kw)

    # ---- the airframe model ---------------------------------------------------------
    def dynamic_pressure_pa(self, airspeed_mps: float) -> float:
        """q = rho V^2 / 2 (Pa)."""
        return 0.5 * self.air_density_kgpm3 * airspeed_mps * airspeed_mps

    def lift_coefficient(self, airspeed_mps: float, load_factor: float) -> float:
        """C_L = n (W/S) / q: the lift coefficient that carries n times the weight."""
        return load_factor * self.wing_loading_npm2 / self.dynamic_pressure_pa(airspeed_mps)

    def trim_alpha_rad(self, airspeed_mps: float, load_factor: float = 1.0) -> float:
        """alpha = (C_L - C_L0) / C_La (rad), clamped to [alpha_min, alpha_max]."""
        alpha = (self.lift_coefficient(airspeed_mps, load_factor) - self.cl0) / self.cl_alpha_per_rad
        return min(max(alpha, math.radians(self.alpha_min_deg)), math.radians(self.alpha_max_deg))

    def drag_n(self, airspeed_mps: float, load_factor: float = 1.0) -> float:
        """D = (m g / (W/S)) q (C_D0 + k C_L^2) (N)."""
        cl = self.lift_coefficient(airspeed_mps, load_factor)
        area_m2 = self.mass_kg * G_MPS2 / self.wing_loading_npm2
        return self.dynamic_pressure_pa(airspeed_mps) * area_m2 * (self.cd0 + self.induced_drag_k * cl * cl)

    def trim_thrust(self, airspeed_mps: float, flight_path_rad: float = 0.0, load_factor: float = 1.0) -> float:
        """Thrust (normalised, unclamped) of steady flight: (D + m g sin gamma) / T_max."""
        return (self.drag_n(airspeed_mps, load_factor) + self.mass_kg * G_MPS2 * math.sin(flight_path_rad)) / self.thrust_max_n

    def path_time_constant_s(self, airspeed_mps: float) -> float:
        """T_g = V (W/S) / (g q C_La) (s): the horizon of the flight-path command."""
        return airspeed_mps * self.wing_loading_npm2 / (G_MPS2 * self.dynamic_pressure_pa(airspeed_mps) * self.cl_alpha_per_rad)


@dataclass(frozen=True, slots=True)
class OuterLoopTrace:
    """What the last step computed (for logs and tests): a_lat_mps2 and vdot_cmd_mps2
    (m/s^2), gamma_rad / gamma_cmd_rad (rad), alpha_rad (rad), load_factor (-),
    accel_integral_mps2 (a_I, m/s^2), vertical_integral_mps2 (a_v, m/s^2), saturated: the
    limits that bound this step
    ("roll", "flight_path_rate", "flight_path", "pitch_rate", "pitch", "along", "envelope",
    "thrust"), safe: True when the safe output was sent."""

    a_lat_mps2: float
    vdot_cmd_mps2: float
    gamma_rad: float
    gamma_cmd_rad: float
    alpha_rad: float
    load_factor: float
    accel_integral_mps2: float
    vertical_integral_mps2: float
    saturated: frozenset[str]
    safe: bool = False


def _clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else (hi if v > hi else v)


class AttitudeOuterLoop:
    """The outer loop of one UAV (module doc): `step` once per control tick.

    State: the pitch command's rate-limit memory, the acceleration-error integrals a_I
    and a_v, the previous airspeed, vertical speed and commands they integrate against,
    the last stamp.
    `counters`: steps, invalid_input (non-finite or unusable input: the safe output),
    dt_resets (a gap or a stamp going back restarted the memory), and per limit
    sat_<name> (ticks it bound)."""

    def __init__(self, gains: OuterLoopGains | None = None) -> None:
        self.gains = gains or OuterLoopGains()
        self.counters: dict[str, int] = {"steps": 0, "invalid_input": 0, "dt_resets": 0}
        self.last: OuterLoopTrace | None = None
        self._t_s: float | None = None
        self._pitch_rad: float | None = None
        self._thrust_sat = 0  # +1 saturated high, -1 low, 0 not, at the last step
        self._accel_i = 0.0
        self._vert_i = 0.0
        self._vert_sat = False  # the last step's vertical channel saturated
        self._prev: tuple[float, float, float, float] | None = None  # (V, Vdot_c, vh, ah) of the last valid step
        self._yaw_deg = 0.0

    def reset(self) -> None:
        """Forget the rate-limit memory and the integral (a new flight)."""
        self._t_s = None
        self._pitch_rad = None
        self._thrust_sat = 0
        self._accel_i = 0.0
        self._vert_i = 0.0
        self._vert_sat = False
        self._prev = None

    def _dt(self, t_s: float) -> float | None:
        """dt since the last step (s); None restarts the memory (first step, a gap longer
        than max_dt_s or a stamp going back: counted)."""
        last, self._t_s = self._t_s, t_s
        if last is None:
            return None
        dt = t_s - last
        if not (0.0 <= dt <= self.gains.max_dt_s):
            self.counters["dt_resets"] += 1
            self._pitch_rad = None
            self._prev = None
            return None
        return dt

    def _limit_pitch(self, pitch_cmd_rad: float, dt: float | None, sat: set[str]) -> float:
        """Rate-limit theta toward pitch_cmd (pitch_rate_limit), inside [pitch_min, pitch_max]."""
        k = self.gains
        lo, hi = math.radians(k.pitch_min_deg), math.radians(k.pitch_max_deg)
        cmd = _clamp(pitch_cmd_rad, lo, hi)
        if cmd != pitch_cmd_rad:
            sat.add("pitch")
        prev = self._pitch_rad
        if prev is not None and dt is not None:
            step = math.radians(k.pitch_rate_limit_dps) * dt
            limited = _clamp(cmd, prev - step, prev + step)
            if limited != cmd:
                sat.add("pitch_rate")
            cmd = limited
        self._pitch_rad = cmd
        return cmd

    def _count(self, sat: set[str]) -> None:
        for s in sat:
            key = f"sat_{s}"
            self.counters[key] = self.counters.get(key, 0) + 1

    def safe_output(self, t_s: float, *, heading_deg: float | None = None) -> AttitudeTarget:
        """Wings level at the trim pitch and thrust of level flight at the nominal airspeed
        (pitch still rate-limited), heading_deg if finite, else the last one sent."""
        k = self.gains
        dt = self._dt(t_s) if math.isfinite(t_s) else None
        v0 = k.airspeed_nominal_mps
        alpha = k.trim_alpha_rad(v0)
        sat: set[str] = set()
        pitch = self._limit_pitch(alpha, dt, sat)
        thrust = _clamp(k.trim_thrust(v0), 0.0, 1.0)
        if heading_deg is not None and math.isfinite(heading_deg):
            self._yaw_deg = heading_deg % 360.0
        self._prev = None  # no integration across invalid input
        self._thrust_sat = 0
        self.last = OuterLoopTrace(a_lat_mps2=0.0, vdot_cmd_mps2=0.0, gamma_rad=0.0, gamma_cmd_rad=0.0, alpha_rad=alpha,
                                   load_factor=1.0, accel_integral_mps2=self._accel_i,
                                   vertical_integral_mps2=self._vert_i, saturated=frozenset(sat), safe=True)
        return AttitudeTarget(stamp_s=t_s if math.isfinite(t_s) else 0.0, roll_deg=0.0, pitch_deg=math.degrees(pitch),
                              yaw_deg=self._yaw_deg, thrust=thrust)

    def step(self, sp: AccelSetpoint, *, airspeed_mps: float, heading_deg: float, vh_mps: float,
             leader: bool = False) -> AttitudeTarget:
        """The attitude target for the law's setpoint sp (ENU m/s^2, stamped sp.stamp_s)
        given the airspeed (m/s), air-velocity heading (deg cw from north) and vertical
        speed (m/s, up +) of the own estimate; `leader`: the leader's bank limit applies. Non-finite input, an airspeed below 1 m/s or
        a non-finite stamp give `safe_output` (counted in invalid_input)."""
        k = self.gains
        self.counters["steps"] += 1
        values = (sp.stamp_s, sp.ax_mps2, sp.ay_mps2, sp.ah_mps2, airspeed_mps, heading_deg, vh_mps)
        if not all(math.isfinite(v) for v in values) or airspeed_mps < 1.0:
            self.counters["invalid_input"] += 1
            return self.safe_output(sp.stamp_s, heading_deg=heading_deg)
        dt = self._dt(sp.stamp_s)
        sat: set[str] = set()
        v = airspeed_mps
        psi = math.radians(heading_deg)
        sp_, cp_ = math.sin(psi), math.cos(psi)
        # gamma = asin(vh / V)
        gamma = math.asin(_clamp(vh_mps / v, -1.0, 1.0))
        sg, cg = math.sin(gamma), math.cos(gamma)

        # a_lat = a . n, n = (cos psi, -sin psi)
        a_lat = sp.ax_mps2 * cp_ - sp.ay_mps2 * sp_
        # Vdot_c = (a . u) cos gamma + ah sin gamma, u = (sin psi, cos psi)
        vdot = (sp.ax_mps2 * sp_ + sp.ay_mps2 * cp_) * cg + sp.ah_mps2 * sg
        lim = k.accel_along_limit_mps2
        if abs(vdot) > lim:
            sat.add("along")
            vdot = _clamp(vdot, -lim, lim)
        if v < k.airspeed_min_mps and vdot < k.envelope_gain_per_s * (k.airspeed_min_mps - v):
            sat.add("envelope")
            vdot = min(lim, k.envelope_gain_per_s * (k.airspeed_min_mps - v))
        elif v > k.airspeed_max_mps and vdot > k.envelope_gain_per_s * (k.airspeed_max_mps - v):
            sat.add("envelope")
            vdot = max(-lim, k.envelope_gain_per_s * (k.airspeed_max_mps - v))

        # a_v += k_v (ah_prev dt - (vh - vh_prev)), frozen after a vertical saturation
        if dt is not None and dt > 0.0 and self._prev is not None and not self._vert_sat:
            _, _, vh_prev, ah_prev = self._prev
            av_lim = k.vertical_integral_limit_mps2
            err_v = ah_prev * dt - (vh_mps - vh_prev)
            self._vert_i = _clamp(self._vert_i + k.vertical_integral_gain_per_s * err_v, -av_lim, av_lim)
        # gamma'_c = (ah + a_v - Vdot_c sin gamma) / (V cos gamma), within the pitch-rate limit
        gdot_lim = math.radians(k.pitch_rate_limit_dps)
        gdot = (sp.ah_mps2 + self._vert_i - vdot * sg) / max(v * cg, 1e-3)
        if abs(gdot) > gdot_lim:
            sat.add("flight_path_rate")
            gdot = _clamp(gdot, -gdot_lim, gdot_lim)

        # phi = atan(a_lat / (g cos gamma)), |phi| <= min(roll limit, atan(V psi'_max / g))
        roll_lim = k.leader_roll_limit_deg if leader else k.roll_limit_deg
        phi_lim = min(math.radians(roll_lim), math.atan(v * math.radians(k.yaw_rate_limit_dps) / G_MPS2))
        phi = math.atan(a_lat / (G_MPS2 * cg))
        if abs(phi) > phi_lim:
            sat.add("roll")
            phi = _clamp(phi, -phi_lim, phi_lim)

        # n = cos gamma / cos phi ; alpha = (n (W/S) / q - C_L0) / C_La
        n = cg / math.cos(phi)
        alpha = k.trim_alpha_rad(v, n)
        # gamma_c = gamma + T_g gamma'_c
        gam_lim = math.radians(k.flight_path_limit_deg)
        gamma_cmd = gamma + (k.path_time_constant_s(v) + k.pitch_lead_s) * gdot
        if abs(gamma_cmd) > gam_lim:
            sat.add("flight_path")
            gamma_cmd = _clamp(gamma_cmd, -gam_lim, gam_lim)
        # theta_c = gamma_c + alpha cos phi, rate- and range-limited
        pitch = self._limit_pitch(gamma_cmd + alpha * math.cos(phi), dt, sat)

        # a_I += k_I (Vdot_c,prev dt - (V - V_prev)), frozen while the thrust saturates its way
        if dt is not None and dt > 0.0 and self._prev is not None:
            v_prev, vdot_prev, _, _ = self._prev
            err = vdot_prev * dt - (v - v_prev)
            if not ((self._thrust_sat > 0 and err > 0.0) or (self._thrust_sat < 0 and err < 0.0)):
                ai_lim = k.accel_integral_limit_mps2
                self._accel_i = _clamp(self._accel_i + k.accel_integral_gain_per_s * err, -ai_lim, ai_lim)
        # T = m (Vdot_c + a_I) + D + m g sin gamma ; thrust = T / T_max
        thrust_n = k.mass_kg * (vdot + self._accel_i) + k.drag_n(v, n) + k.mass_kg * G_MPS2 * sg
        thrust = thrust_n / k.thrust_max_n
        self._thrust_sat = 1 if thrust > 1.0 else (-1 if thrust < 0.0 else 0)
        if self._thrust_sat:
            sat.add("thrust")
            thrust = _clamp(thrust, 0.0, 1.0)
        self._prev = (v, vdot, vh_mps, sp.ah_mps2)
        self._vert_sat = bool(sat & {"flight_path_rate", "flight_path", "pitch_rate", "pitch"})
        self._yaw_deg = heading_deg % 360.0
        self._count(sat)
        self.last = OuterLoopTrace(a_lat_mps2=a_lat, vdot_cmd_mps2=vdot, gamma_rad=gamma, gamma_cmd_rad=gamma_cmd,
                                   alpha_rad=alpha, load_factor=n, accel_integral_mps2=self._accel_i,
                                   vertical_integral_mps2=self._vert_i, saturated=frozenset(sat))
        return AttitudeTarget(stamp_s=sp.stamp_s, roll_deg=math.degrees(phi), pitch_deg=math.degrees(pitch),
                              yaw_deg=self._yaw_deg, thrust=thrust)

