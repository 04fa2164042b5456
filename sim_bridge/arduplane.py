"""An ArduPlane-like autopilot: GUIDED, LOITER and RTL over L1, TECS and attitude loops.

Frames and signs: positions and velocities in the local ENU frame (x east, y north, h up,
m and m/s); the navigation maths is written, as ArduPilot writes it, on (north, east)
vectors. Angles in rad unless a name says deg: roll right-wing-down positive, pitch nose-up
positive, yaw and headings clockwise from north; body rates p, q, r in the FRD body frame.
Surfaces come out in JSBSim's normalised convention (`Surfaces`). Pure maths: no I/O, no
MAVLink (the MAVLink decoding is the bridge's: it calls this API with decoded values).

What follows ArduPlane, and from where (ArduPilot master, read for this module):

* Modes: the numbers of ArduPlane's `Mode::Number` (`PlaneMode`). INITIALISING until the
  first valid state, then GUIDED (the companion-computer mode). `set_mode` takes GUIDED,
  LOITER and RTL; a change to the current mode is accepted and does nothing
  (`Plane::set_mode`).
* GUIDED entry (`ModeGuided::_enter`, `Plane::set_guided_WP`): the guided point is the
  current position; the aircraft loiters around it at WP_LOITER_RAD (L1 `update_loiter`,
  clockwise for a positive radius).
* SET_ATTITUDE_TARGET (`GCS_MAVLINK_Plane::handle_set_attitude_target`): only in GUIDED;
  roll, pitch and throttle are forced independently, each stamped with its own time.
  `ModeGuided::update`: a forced roll is used while `now - t_roll < GUIDED_TIMEOUT`,
  limited to the roll limit (`update_load_factor`); a forced pitch likewise, limited to
  [PTCH_LIM_MIN_DEG, PTCH_LIM_MAX_DEG]; a forced throttle likewise (TRIM_THROTTLE > 1).
  Otherwise roll comes from the navigation controller (`calc_nav_roll`), pitch and
  throttle from TECS (`calc_nav_pitch`, `calc_throttle`). The timeout: older
  mode_guided.cpp hard-codes 3000 ms ("in the last 3 seconds"); master compares with
  `plane.g2.guided_timeout * 1000`, a ParametersG2 member whose name in Parameters.cpp is
  GUIDED_TIMEOUT (s, default 3.0; as read in a tree tracking master). Copter's parameter
  is GUID_TIMEOUT: a different name.
* MAV_CMD_GUIDED_CHANGE_SPEED / _ALTITUDE / _HEADING
  (`handle_command_int_guided_slew_commands`, AP_PLANE_OFFBOARD_GUIDED_SLEW_ENABLED):
  GUIDED only (else MAV_RESULT_FAILED); a speed outside [AIRSPEED_MIN, AIRSPEED_MAX] is
  refused (`ModeGuided::handle_change_airspeed`); a heading outside [0, 360) is refused;
  the heading is held by the guidedHeading P controller (GUIDED_P, centidegrees of bank
  per rad of error) with the bank limited to atan(a_lim / g) (param3, >= 0.05 m/s^2).
* DO_REPOSITION / MISSION_ITEM_INT current=2 (`handle_command_int_do_reposition`): GUIDED
  only here, sets the guided point, clears the heading hold, loiters at WP_LOITER_RAD.
* LOITER (`ModeLoiter::_enter`, `do_loiter_at_location`): loiter at the current position
  and altitude. RTL (`do_RTL`): loiter at home (the first valid position) at RTL_ALTITUDE
  m above home, RTL_RADIUS (0: WP_LOITER_RAD). Both fly AIRSPEED_CRUISE.
* `update_load_factor` (Attitude.cpp): aerodynamic load factor n = 1 / sqrt(cos(roll));
  with max_load_factor = V / AIRSPEED_MIN the roll is limited to acos((1/n_max)^2)
  (at least 25 deg), or to 25 deg when V <= AIRSPEED_MIN.
* L1 (`AP_L1_Control::update_loiter`), TECS (`AP_TECS::_update_*`) and the attitude
  loops: see `l1_loiter`, `Tecs` and `AttitudeLoops`.

What is zenflock's, not ArduPlane's (the paper's limits, AirframeParams; Sec. VI-A):

* Bank limited so that the coordinated heading rate g tan(roll) / V stays within
  ZF_HDG_RATE_MAX (12 deg/s): |roll| <= atan(ZF_HDG_RATE_MAX V / g), V the true airspeed.
* The pitch demand, forced or from TECS, slews at most ZF_PTCH_SLEW (10 deg/s): in
  quasi-steady flight the pitch angle and the flight-path angle change at the same rate.
  TECS_VERT_ACC / V (7 / 40 = 10 deg/s at AIRSPEED_MIN) limits TECS's own pitch demand.
* PTCH_LIM_MAX_DEG = -PTCH_LIM_MIN_DEG = the flight-path limit (20 deg): pitch = flight
  path + alpha, so the flight path stays within 20 deg - alpha.

Readings chosen where ArduPlane gives no rule for this use:

* The loops (navigation, TECS, attitude) all run once per `update` at SCHED_LOOP_RATE
  (ArduPlane's default plane loop rate, 50 Hz); ArduPlane runs the L1 update at 10 Hz.
* A loiter entered at its centre flies out straight (`l1_loiter`: ArduPlane's law turns
  on the sign of a rounding error there).
* GUIDED_CHANGE_HEADING without an acceleration limit (None) uses the lateral
  acceleration of the heading-rate limit at AIRSPEED_CRUISE; 0 is ArduPlane's 0.05 m/s^2.
* Gains: the attitude, TECS and L1 values are tuned for zenflock_uav (ArduPlaneParams),
  where they differ from ArduPlane's defaults the default is named beside them.
* The air start: TECS's pitch integrator is initialised so that the first pitch demand is
  the trimmed pitch (ArduPlane starts on the ground, with zero integrators); the plant's
  trimmed surfaces are the servo trims (SERVOn_TRIM) the attitude loops add to.
* `change_altitude(..., rate_mps)` ramps the altitude demand at rate_mps (ArduPlane's
  `update_target_altitude` bounds the demand around the current altitude instead).
* Entering GUIDED clears a heading hold of GUIDED_CHANGE_HEADING (ArduPlane keeps it), so
  that GUIDED after LOITER loiters at its guided point as the contract of this module asks.
* The state is the plant's truth (ArduPlane's EKF and airspeed estimates are not modelled):
  TAS = EAS (EAS2TAS = 1), sideslip from the plant (ArduPlane: lateral accelerometer).
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter, deque
from dataclasses import dataclass
from enum import IntEnum

from zenflock.frames import wrap_deg_360, wrap_pi
from zenflock.params import AirframeParams

__all__ = [
    "ArduPlaneAutopilot",
    "ArduPlaneParams",
    "AttitudeLoops",
    "PlaneMode",
    "PlaneState",
    "Surfaces",
    "Tecs",
    "l1_loiter",
]

GRAVITY_MSS = 9.80665
_EPS_S = 1e-9  # clock tolerance of the guided timeouts (s)
_ALT_RATE_UNLIMITED_MPS = 1000.0  # ArduPlane's "maximum rate" for param3 = 0


class PlaneMode(IntEnum):
    """ArduPlane's mode numbers (ArduPlane/mode.h, `Mode::Number`)."""

    MANUAL = 0
    CIRCLE = 1
    STABILIZE = 2
    FBWA = 5
    AUTO = 10
    RTL = 11
    LOITER = 12
    GUIDED = 15
    INITIALISING = 16


#: the modes `set_mode` accepts (an air-started airframe with no pilot)
ACCEPTED_MODES = (PlaneMode.GUIDED, PlaneMode.LOITER, PlaneMode.RTL)


@dataclass(frozen=True, slots=True)
class PlaneState:
    """What the autopilot reads each loop (ArduPlane: its AHRS/EKF solution).

    x_m, y_m, h_m: position (m, ENU); vx_mps, vy_mps, vh_mps: ground velocity (m/s, ENU);
    airspeed_mps: true airspeed (m/s); roll_rad, pitch_rad, yaw_rad: 3-2-1 Euler angles
    (rad; yaw clockwise from north, the nose's heading); p_rps, q_rps, r_rps: body rates
    (rad/s, FRD); beta_rad: sideslip (rad, positive with the air coming from the right).
    """

    x_m: float
    y_m: float
    h_m: float
    vx_mps: float
    vy_mps: float
    vh_mps: float
    airspeed_mps: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    p_rps: float = 0.0
    q_rps: float = 0.0
    r_rps: float = 0.0
    beta_rad: float = 0.0

    def is_valid(self) -> bool:
        """True when every field is finite and the airspeed positive."""
        return all(math.isfinite(getattr(self, f.name)) for f in dataclasses.fields(self)) and self.airspeed_mps > 0.0


@dataclass(frozen=True, slots=True)
class Surfaces:
    """Normalised commands, JSBSim's convention (fcs/*-cmd-norm, as c172p): aileron in
    [-1, 1] (+ = right roll), elevator in [-1, 1] (+ = trailing edge down, nose down),
    rudder in [-1, 1] (+ = trailing edge left, nose left), throttle in [0, 1]."""

    aileron: float = 0.0
    elevator: float = 0.0
    rudder: float = 0.0
    throttle: float = 0.0


@dataclass(frozen=True, slots=True)
class ArduPlaneParams:
    """The parameters this autopilot uses, by their ArduPlane names (ZF_*: zenflock's).

    Units are ArduPlane's where it has the parameter (deg, m, m/s, %, s), except the rate
    loop gains: ArduPlane's RLL_RATE_* / PTCH_RATE_* act on deg/s and output centidegrees;
    here they act on rad/s and output a normalised surface at SCALING_SPEED (FF scaled by
    SCALING_SPEED / V, P, I, D by its square). Defaults are tuned for zenflock_uav.
    """

    ROLL_LIMIT_DEG: float = 50.0  # deg, bank limit
    PTCH_LIM_MAX_DEG: float = 20.0  # deg, pitch-up limit (= the flight-path limit)
    PTCH_LIM_MIN_DEG: float = -20.0  # deg, pitch-down limit
    AIRSPEED_CRUISE: float = 56.0  # m/s, target airspeed of the auto modes
    AIRSPEED_MIN: float = 40.0  # m/s
    AIRSPEED_MAX: float = 72.0  # m/s
    TRIM_THROTTLE: float = 30.0  # %, cruise throttle (the plant's trim at the air start)
    THR_MAX: float = 100.0  # %
    THR_MIN: float = 0.0  # %
    THR_SLEWRATE: float = 100.0  # %/s, throttle slew limit (TECS)
    WP_LOITER_RAD: float = 400.0  # m, loiter radius (> 0: clockwise)
    RTL_RADIUS: float = 0.0  # m, RTL loiter radius (0: WP_LOITER_RAD)
    RTL_ALTITUDE: float = 0.0  # m above home (home = the first valid position)
    NAVL1_PERIOD: float = 20.0  # s
    NAVL1_DAMPING: float = 0.75
    GUIDED_TIMEOUT: float = 3.0  # s, lapse of a forced roll / pitch / throttle
    GUIDED_P: float = 5000.0  # cdeg of bank per rad of heading error (GUIDED_CHANGE_HEADING)
    STALL_PREVENTION: float = 1.0  # 1: roll limited by the load factor, TECS min speed raised
    TECS_CLMB_MAX: float = 12.0  # m/s, demanded climb-rate limit
    TECS_SINK_MIN: float = 9.5  # m/s, sink at THR_MIN and AIRSPEED_CRUISE (draggy airframe)
    TECS_SINK_MAX: float = 12.0  # m/s, demanded sink-rate limit
    TECS_TIME_CONST: float = 3.0  # s (ArduPlane default 5: 3 halves the height lost entering a 50 deg bank)
    TECS_THR_DAMP: float = 0.5
    TECS_INTEG_GAIN: float = 0.3  # 1/s (ArduPlane default 0.1)
    TECS_VERT_ACC: float = 7.0  # m/s^2, pitch-demand slew = VERT_ACC / V
    TECS_RLL2THR: float = 10.0  # (m/s)^2/s of energy rate per (1/cos^2(roll) - 1)
    TECS_SPDWEIGHT: float = 1.0
    TECS_PTCH_DAMP: float = 1.0  # (ArduPlane default 0: 1 halves the overshoot of a 20 m step)
    RLL2SRV_TCONST: float = 0.5  # s, roll angle -> roll rate
    RLL_RATE_MAX: float = 60.0  # deg/s
    RLL_RATE_FF: float = 0.36  # per rad/s
    RLL_RATE_P: float = 0.3  # per rad/s
    RLL_RATE_I: float = 0.6  # per rad
    RLL_RATE_D: float = 0.0  # per rad/s^2
    RLL_RATE_IMAX: float = 0.3
    PTCH2SRV_TCONST: float = 0.5  # s, pitch angle -> pitch rate
    PTCH2SRV_RLL: float = 1.0  # turn-coordination pitch-rate gain
    PTCH_RATE_MAX: float = 30.0  # deg/s
    PTCH_RATE_FF: float = 0.8  # per rad/s
    PTCH_RATE_P: float = 0.4  # per rad/s
    PTCH_RATE_I: float = 0.6  # per rad
    PTCH_RATE_D: float = 0.0  # per rad/s^2
    PTCH_RATE_IMAX: float = 0.6
    YAW2SRV_DAMP: float = 0.3  # rudder per rad/s of yaw-rate error
    YAW2SRV_SLIP: float = 0.5  # rudder per rad of sideslip
    YAW2SRV_INT: float = 0.2  # rudder per rad*s of sideslip
    YAW2SRV_IMAX: float = 0.3
    KFF_RDDRMIX: float = 0.0  # rudder per aileron (the Aerosonde has proverse yaw)
    SCALING_SPEED: float = 56.0  # m/s, speed of the rate-loop gains
    SCHED_LOOP_RATE: float = 50.0  # Hz
    ZF_HDG_RATE_MAX: float = 12.0  # deg/s, the paper's yaw-rate limit
    ZF_PTCH_SLEW: float = 10.0  # deg/s, the paper's pitch-rate limit

    @classmethod
    def for_airframe(cls, af: AirframeParams, *, trim_throttle_pct: float | None = None,
                     **overrides: float) -> ArduPlaneParams:
        """The defaults with the airframe's envelope and limits (AirframeParams), the trim
        throttle (%) of the plant, then `overrides` by ArduPlane name."""
        base = {
            "AIRSPEED_CRUISE": af.airspeed_nominal_mps,
            "AIRSPEED_MIN": af.airspeed_min_mps,
            "AIRSPEED_MAX": af.airspeed_max_mps,
            "PTCH_LIM_MAX_DEG": af.flight_path_limit_deg,
            "PTCH_LIM_MIN_DEG": -af.flight_path_limit_deg,
            "ZF_HDG_RATE_MAX": af.yaw_rate_limit_dps,
            "ZF_PTCH_SLEW": af.pitch_rate_limit_dps,
            "SCALING_SPEED": af.airspeed_nominal_mps,
        }
        if trim_throttle_pct is not None:
            base["TRIM_THROTTLE"] = trim_throttle_pct
        names = {f.name for f in dataclasses.fields(cls)}
        for k in overrides:
            if k not in names:
                raise ValueError(f"no parameter {k!r} in ArduPlaneParams")
        base.update(overrides)
        return cls(**base)

    def as_dict(self) -> dict[str, float]:
        """{ArduPlane name: value}."""
        return {f.name: float(getattr(self, f.name)) for f in dataclasses.fields(self)}


def _clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else (hi if v > hi else v)


def l1_loiter(pos_ne: tuple[float, float], vel_ne: tuple[float, float], yaw_rad: float,
              center_ne: tuple[float, float], radius_m: float, direction: int, *,
              period_s: float, damping: float) -> float:
    """Lateral acceleration demand (m/s^2, + = to the right) of AP_L1_Control::update_loiter.

    Vectors are (north, east) in m and m/s; a % b = a_n b_e - a_e b_n. With
    omega = 2 pi / period, Kx = omega^2, Kv = 2 damping omega, K_L1 = 4 damping^2,
    L1 = damping period |v_g| / pi, A = pos - centre, a = A / |A|:

        capture:  Nu = atan2(a % v_g, -(v_g . a)),   a_cap = K_L1 |v_g|^2 / L1 sin(Nu)
        circle:   e = |A| - R, e' = v_g . a,  v_t = (a % v_g) dir
                  a_circ = dir (Kx e + Kv e' + v_t^2 / max(R/2, R + e))

    Moving outward with v_t < 0.05 |v_g|, the PD part is kept >= 0 (ArduPlane: v_t < 0).
    The capture law is flown outside the circle while dir a_cap < dir a_circ (the
    switch-over of update_loiter); `direction` is +1 clockwise, -1 counter-clockwise.
    """
    omega = 2.0 * math.pi / period_s
    kx = omega * omega
    kv = 2.0 * damping * omega
    k_l1 = 4.0 * damping * damping
    vn, ve = vel_ne
    gs = max(math.hypot(vn, ve), 1.0)
    l1_dist = damping * period_s * gs / math.pi
    an, ae = pos_ne[0] - center_ne[0], pos_ne[1] - center_ne[1]
    dist = math.hypot(an, ae)
    if dist > 0.1:
        un, ue = an / dist, ae / dist
    elif math.hypot(vn, ve) >= 0.1:
        s = math.hypot(vn, ve)
        un, ue = vn / s, ve / s
    else:
        un, ue = math.cos(yaw_rad), math.sin(yaw_rad)
    xtrack_vel_cap = un * ve - ue * vn  # a % v_g
    ltrack_vel_cap = -(vn * un + ve * ue)  # radial inbound velocity
    nu = _clamp(math.atan2(xtrack_vel_cap, ltrack_vel_cap), -0.5 * math.pi, 0.5 * math.pi)
    lat_acc_cap = k_l1 * gs * gs / l1_dist * math.sin(nu)
    xtrack_vel_circ = -ltrack_vel_cap
    xtrack_err_circ = dist - radius_m
    lat_acc_pd = xtrack_err_circ * kx + xtrack_vel_circ * kv
    vel_tangent = xtrack_vel_cap * direction
    # do not let PD turn the wrong way; a radial outbound leg (|v_t| < 5 % of |v_g|) counts
    # as the wrong way, so that a loiter entered at its centre flies out straight rather
    # than on the sign of a rounding error (ArduPlane: v_t < 0)
    if ltrack_vel_cap < 0.0 and vel_tangent < 0.05 * gs:
        lat_acc_pd = max(lat_acc_pd, 0.0)
    lat_acc_ctr = vel_tangent * vel_tangent / max(0.5 * radius_m, radius_m + xtrack_err_circ)
    lat_acc_circ = direction * (lat_acc_pd + lat_acc_ctr)
    if xtrack_err_circ > 0.0 and direction * lat_acc_cap < direction * lat_acc_circ:
        return lat_acc_cap
    return lat_acc_circ


class Tecs:
    """Total energy control (AP_TECS.cpp, Riseborough 2013): throttle from the total
    energy error, pitch from the energy balance error. Specific energies (m^2/s^2):

        SPE = g h,  SKE = V^2 / 2;  STE = SPE + SKE;  SEB = SPE w_P - SKE w_K
        (w_K = TECS_SPDWEIGHT, 2 under underspeed; w_P = 2 - w_K)

    Throttle (fraction): with T = TECS_TIME_CONST, STEdot_max = CLMB_MAX g,
    STEdot_min = -SINK_MIN g, K = (THR_MAX - THR_MIN) / (T (STEdot_max - STEdot_min)):

        thr = (STE_err + STEdot_err THR_DAMP) K + thr_trim
              + STEdot_dem (THR_MAX - THR_MIN) / (STEdot_max - STEdot_min) + I_thr,
        I_thr' = STE_err INTEG_GAIN K;  STEdot_dem += RLL2THR (1/cos^2(roll) - 1)

    Pitch (rad): pitch = (SEB_err + SEBdot_dem T + SEBdot_err PTCH_DAMP + I_seb)
    / (V T g), I_seb' = SEB_err INTEG_GAIN, limited to the pitch limits and slewed at
    VERT_ACC / V. (The feed-forward SEBdot_dem T is the earlier AP_TECS's; master halves
    it, which here overshoots a 20 m step by a further ~1 m.) Demands: height rate-limited at CLMB_MAX / SINK_MAX, then a first-order
    lag of 1.9 s (ArduPlane's 0.05 / 0.95 at 10 Hz); airspeed slewed at 0.5 STEdot / V.
    Runs at the caller's dt (ArduPlane hard-codes 10 Hz in places: written here per dt).
    """

    _HGT_LAG_S = 1.9
    _STEDOT_ERR_LAG_S = 0.4

    def __init__(self, p: ArduPlaneParams) -> None:
        self.p = p
        self.started = False
        self.underspeed = False
        self.pitch_dem = 0.0
        self.throttle_dem = p.TRIM_THROTTLE / 100.0
        self.pitch_dem_unc = 0.0
        self._clip = 0  # +1 at THR_MAX, -1 at THR_MIN

    def start(self, h_m: float, tas_mps: float, pitch_rad: float, tas_dem_mps: float) -> None:
        """Initialise the states at an air start (`_initialise_states`), with the pitch
        integrator set so that the first pitch demand is the current pitch."""
        p = self.p
        self._hgt_dem_in_old = self._hgt_dem_prev = h_m
        self._hgt_dem_adj = self._hgt_dem_adj_last = h_m
        self._tas_dem_adj = _clamp(tas_dem_mps, p.AIRSPEED_MIN, p.AIRSPEED_MAX)
        self._integ_thr = 0.0
        self._last_thr = p.TRIM_THROTTLE / 100.0
        self._stedot_err_last = 0.0
        self._last_pitch = pitch_rad
        self._integ_seb = pitch_rad * tas_mps * p.TECS_TIME_CONST * GRAVITY_MSS
        self.underspeed = False
        self.started = True

    def update(self, dt: float, *, h_m: float, climb_mps: float, tas_mps: float, vdot_mps2: float,
               hgt_dem_m: float, tas_dem_mps: float, load_factor: float, roll_rad: float) -> tuple[float, float]:
        """(pitch demand rad, throttle demand fraction) for one loop of dt (s)."""
        p = self.p
        g = GRAVITY_MSS
        tc = max(p.TECS_TIME_CONST, 0.1)
        tas = max(tas_mps, 3.0)
        stedot_max = p.TECS_CLMB_MAX * g
        stedot_min = -p.TECS_SINK_MIN * g
        thr_max, thr_min = p.THR_MAX / 100.0, p.THR_MIN / 100.0
        # _update_speed: limits, raised by the load factor (stall prevention)
        tas_max = p.AIRSPEED_MAX
        tas_min = p.AIRSPEED_MIN * (load_factor if p.STALL_PREVENTION else 1.0)
        tas_max = max(tas_max, tas_min)
        tas_min = min(tas_min, tas_dem_mps)
        # _update_speed_demand
        tas_dem = tas_min if self.underspeed else tas_dem_mps
        tas_dem = _clamp(tas_dem, tas_min, tas_max)
        vel_rate_max = 0.5 * stedot_max / tas
        vel_rate_min = 0.5 * stedot_min / tas
        d = tas_dem - self._tas_dem_adj
        if d > vel_rate_max * dt:
            self._tas_dem_adj += vel_rate_max * dt
            tas_rate_dem = vel_rate_max
        elif d < vel_rate_min * dt:
            self._tas_dem_adj += vel_rate_min * dt
            tas_rate_dem = vel_rate_min
        else:
            tas_rate_dem = d / dt
            self._tas_dem_adj = tas_dem
        self._tas_dem_adj = _clamp(self._tas_dem_adj, tas_min, tas_max)
        # _update_height_demand: 2-point average, rate limit, first-order lag
        hgt_dem = 0.5 * (hgt_dem_m + self._hgt_dem_in_old)
        self._hgt_dem_in_old = hgt_dem
        hgt_dem = _clamp(hgt_dem, self._hgt_dem_prev - p.TECS_SINK_MAX * dt, self._hgt_dem_prev + p.TECS_CLMB_MAX * dt)
        a = dt / (self._HGT_LAG_S + dt)
        self._hgt_dem_adj = a * hgt_dem + (1.0 - a) * self._hgt_dem_adj_last
        hgt_rate_dem = (self._hgt_dem_adj - self._hgt_dem_adj_last) / dt
        # do not let the demand run away from a vehicle that cannot follow it
        if (self.pitch_dem_unc > math.radians(p.PTCH_LIM_MAX_DEG) or self._clip > 0) and hgt_dem > self._hgt_dem_prev:
            hgt_dem = self._hgt_dem_prev
        elif (self.pitch_dem_unc < math.radians(p.PTCH_LIM_MIN_DEG) or self._clip < 0) and hgt_dem < self._hgt_dem_prev:
            hgt_dem = self._hgt_dem_prev
        self._hgt_dem_prev = hgt_dem
        self._hgt_dem_adj_last = self._hgt_dem_adj
        # _detect_underspeed
        if (tas < tas_min * 0.9 and self.throttle_dem >= thr_max * 0.95) or (h_m < self._hgt_dem_adj and self.underspeed):
            self.underspeed = True
        elif not (self.underspeed and tas < tas_min * 1.15):
            self.underspeed = False
        # _update_energies
        spe_dem, ske_dem = self._hgt_dem_adj * g, 0.5 * self._tas_dem_adj ** 2
        spedot_dem, skedot_dem = hgt_rate_dem * g, tas * tas_rate_dem
        spe_est, ske_est = h_m * g, 0.5 * tas * tas
        spedot, skedot = climb_mps * g, tas * vdot_mps2
        # _update_throttle_with_airspeed
        spe_err_max = 0.5 * tas_max * tas_max - ske_dem
        spe_err_min = 0.5 * tas_min * tas_min - ske_dem
        ste_err = _clamp(spe_dem - spe_est, spe_err_min, spe_err_max) + ske_dem - ske_est
        stedot_dem = _clamp(spedot_dem + skedot_dem, stedot_min, stedot_max)
        stedot_err = stedot_dem - spedot - skedot
        b = dt / (self._STEDOT_ERR_LAG_S + dt)
        stedot_err = b * stedot_err + (1.0 - b) * self._stedot_err_last
        self._stedot_err_last = stedot_err
        if self.underspeed:
            thr = 1.0
        else:
            k_ste2thr = 1.0 / (tc * (stedot_max - stedot_min) / (thr_max - thr_min))
            cos_phi = math.cos(roll_rad)
            stedot_dem += p.TECS_RLL2THR * (1.0 / _clamp(cos_phi * cos_phi, 0.1, 1.0) - 1.0)
            ff = p.TRIM_THROTTLE / 100.0 + stedot_dem / (stedot_max - stedot_min) * (thr_max - thr_min)
            thr = (ste_err + stedot_err * p.TECS_THR_DAMP) * k_ste2thr + ff
            thr_min0 = _clamp(thr_min, 0.0, thr_max)
            max_amp = 0.5 * (thr_max - thr_min0)
            integ_max = _clamp(thr_max - thr + 0.1, -max_amp, max_amp)
            integ_min = _clamp(thr_min - thr - 0.1, -max_amp, max_amp)
            self._integ_thr = _clamp(self._integ_thr + ste_err * p.TECS_INTEG_GAIN * dt * k_ste2thr, integ_min, integ_max)
            if p.THR_SLEWRATE > 0.0:
                incr = dt * (thr_max - thr_min0) * p.THR_SLEWRATE * 0.01
                thr = _clamp(thr, self._last_thr - incr, self._last_thr + incr)
                self._last_thr = thr
            thr += self._integ_thr
        self._clip = 1 if thr > thr_max else (-1 if thr < thr_min else 0)
        self.throttle_dem = _clamp(thr, thr_min, thr_max)
        # _update_pitch
        ske_w = 2.0 if self.underspeed else _clamp(p.TECS_SPDWEIGHT, 0.0, 2.0)
        spe_w = 2.0 - ske_w
        seb_dem = spe_dem * spe_w - ske_dem * ske_w
        sebdot_dem = spedot_dem * spe_w - skedot_dem * ske_w
        seb_err = seb_dem - (spe_est * spe_w - ske_est * ske_w)
        sebdot_err = sebdot_dem - (spedot * spe_w - skedot * ske_w)
        pmax, pmin = math.radians(p.PTCH_LIM_MAX_DEG), math.radians(p.PTCH_LIM_MIN_DEG)
        integ_in = seb_err * p.TECS_INTEG_GAIN
        if self.pitch_dem > pmax:
            integ_in = min(integ_in, pmax - self.pitch_dem)
        elif self.pitch_dem < pmin:
            integ_in = max(integ_in, pmin - self.pitch_dem)
        gain_inv = tas * tc * g
        temp = seb_err + sebdot_dem * tc + sebdot_err * p.TECS_PTCH_DAMP
        integ_min = gain_inv * (pmin - 0.0783) - temp
        integ_max = gain_inv * (pmax + 0.0783) - temp
        rng = integ_max - integ_min
        delta = _clamp(integ_in * dt, -0.1 * rng, 0.1 * rng)
        integ_min, integ_max = min(integ_min, self._integ_seb), max(integ_max, self._integ_seb)
        self._integ_seb = _clamp(self._integ_seb + delta, integ_min, integ_max)
        self.pitch_dem_unc = (temp + self._integ_seb) / gain_inv
        pitch = _clamp(self.pitch_dem_unc, pmin, pmax)
        incr = dt * p.TECS_VERT_ACC / tas
        pitch = _clamp(pitch, self._last_pitch - incr, self._last_pitch + incr)
        self.pitch_dem = _clamp(pitch, pmin, pmax)
        self._last_pitch = self.pitch_dem
        return self.pitch_dem, self.throttle_dem


class AttitudeLoops:
    """Roll, pitch and yaw loops to surfaces (APM_Control AP_RollController,
    AP_PitchController, AP_YawController), with s = SCALING_SPEED / V (clamped to
    [0.5, 2]), angle errors in rad, rates in rad/s:

        roll:   p_dem = (roll_dem - roll) / RLL2SRV_TCONST, |p_dem| <= RLL_RATE_MAX
                u_a = FF p_dem s + (P (p_dem - p) + I int(p_dem - p) + D d(p_dem - p)/dt) s^2
        pitch:  q_dem = (pitch_dem - pitch) / PTCH2SRV_TCONST
                        + PTCH2SRV_RLL cos(pitch) g / V tan(roll) sin(roll)   (turn coordination)
                u_e = FF q_dem s + (P (q_dem - q) + I int(q_dem - q) + D ...) s^2   (nose up)
        yaw:    r_c = g / V tan(roll) cos(pitch)
                u_r = KFF_RDDRMIX u_a + DAMP (r_c - r) s^2 + SLIP beta s^2 + INT int(beta)   (nose right)

    Outputs: aileron = u_a + trim, elevator = -u_e + trim, rudder = -u_r + trim (JSBSim
    signs, `Surfaces`; the trim is the plant's trimmed surface at the air start, as the
    servo trims SERVOn_TRIM), each clipped to [-1, 1]; the integrators clipped to IMAX.
    """

    def __init__(self, p: ArduPlaneParams, trim: Surfaces) -> None:
        self.p = p
        self.trim = trim
        self._i_roll = 0.0
        self._i_pitch = 0.0
        self._i_yaw = 0.0
        self._e_roll_prev = 0.0
        self._e_pitch_prev = 0.0

    def update(self, dt: float, st: PlaneState, roll_dem: float, pitch_dem: float) -> tuple[float, float, float]:
        """(aileron, elevator, rudder) in JSBSim's normalised signs for one loop of dt (s)."""
        p = self.p
        g = GRAVITY_MSS
        v = max(st.airspeed_mps, 1.0)
        s = _clamp(p.SCALING_SPEED / v, 0.5, 2.0)
        s2 = s * s
        # roll
        p_dem = _clamp((roll_dem - st.roll_rad) / p.RLL2SRV_TCONST,
                       -math.radians(p.RLL_RATE_MAX), math.radians(p.RLL_RATE_MAX))
        e_r = p_dem - st.p_rps
        self._i_roll = _clamp(self._i_roll + p.RLL_RATE_I * e_r * dt, -p.RLL_RATE_IMAX, p.RLL_RATE_IMAX)
        u_a = p.RLL_RATE_FF * p_dem * s + (p.RLL_RATE_P * e_r + self._i_roll
                                            + p.RLL_RATE_D * (e_r - self._e_roll_prev) / dt) * s2
        self._e_roll_prev = e_r
        # pitch (nose-up positive)
        q_turn = p.PTCH2SRV_RLL * math.cos(st.pitch_rad) * g / v * math.tan(st.roll_rad) * math.sin(st.roll_rad)
        q_dem = (pitch_dem - st.pitch_rad) / p.PTCH2SRV_TCONST + q_turn
        q_dem = _clamp(q_dem, -math.radians(p.PTCH_RATE_MAX), math.radians(p.PTCH_RATE_MAX))
        e_p = q_dem - st.q_rps
        self._i_pitch = _clamp(self._i_pitch + p.PTCH_RATE_I * e_p * dt, -p.PTCH_RATE_IMAX, p.PTCH_RATE_IMAX)
        u_e = p.PTCH_RATE_FF * q_dem * s + (p.PTCH_RATE_P * e_p + self._i_pitch
                                             + p.PTCH_RATE_D * (e_p - self._e_pitch_prev) / dt) * s2
        self._e_pitch_prev = e_p
        # yaw: damper on the yaw rate beyond the coordinated turn's, sideslip to zero
        r_coord = g / v * math.tan(st.roll_rad) * math.cos(st.pitch_rad)
        self._i_yaw = _clamp(self._i_yaw + p.YAW2SRV_INT * st.beta_rad * dt, -p.YAW2SRV_IMAX, p.YAW2SRV_IMAX)
        u_r = p.KFF_RDDRMIX * u_a + (p.YAW2SRV_DAMP * (r_coord - st.r_rps) + p.YAW2SRV_SLIP * st.beta_rad) * s2 + self._i_yaw
        t = self.trim
        return (_clamp(u_a + t.aileron, -1.0, 1.0), _clamp(-u_e + t.elevator, -1.0, 1.0),
                _clamp(-u_r + t.rudder, -1.0, 1.0))


@dataclass
class _Forced:
    """One forced input of SET_ATTITUDE_TARGET: value and the time of its last update."""

    value: float = 0.0
    t_s: float | None = None

    def active(self, now_s: float, timeout_s: float) -> bool:
        return self.t_s is not None and now_s - self.t_s < timeout_s - _EPS_S


class ArduPlaneAutopilot:
    """ArduPlane-like autopilot of one air-started airframe (see the module docstring).

    `update(dt_s, st)` runs one loop and returns the `Surfaces`; the command methods take
    the caller's time t_s (s, the same clock as the loops': `t_s` starts at t0_s and
    advances by each update's dt) and return True when accepted, as ArduPlane's
    MAV_RESULT_ACCEPTED. Every command and refusal is counted in `counters`.
    """

    def __init__(self, airframe: AirframeParams, *, trim: Surfaces | None = None,
                 params: ArduPlaneParams | None = None, t0_s: float = 0.0) -> None:
        self.airframe = airframe
        self.trim = trim if trim is not None else Surfaces(throttle=0.3)
        if params is None:
            params = ArduPlaneParams.for_airframe(airframe, trim_throttle_pct=100.0 * self.trim.throttle)
        self.p = params
        self.mode = PlaneMode.INITIALISING
        self.armed = True  # air start: armed from the start
        self.ready = False
        self.counters: Counter[str] = Counter()
        self._t = float(t0_s)
        self._tecs = Tecs(params)
        self._loops = AttitudeLoops(params, self.trim)
        self._roll = _Forced()
        self._pitch = _Forced()
        self._throttle = _Forced()
        self._home: tuple[float, float, float] | None = None
        # the navigation target: loiter centre (x, y), radius (m), direction, altitude (m)
        self._center = (0.0, 0.0)
        self._radius_m = params.WP_LOITER_RAD
        self._direction = 1
        self._nav_alt_m = 0.0
        self._guided_alt_m: float | None = None  # last commanded altitude (GUIDED)
        self._guided_alt_target_m: float | None = None
        self._guided_alt_rate_mps = _ALT_RATE_UNLIMITED_MPS
        self._guided_speed_mps: float | None = None  # last commanded airspeed (GUIDED)
        self._guided_speed_target_mps: float | None = None
        self._guided_speed_accel = math.inf
        self._heading: tuple[float, str, float] | None = None  # (target rad, "heading"|"course", accel m/s^2)
        self._hold_heading_deg = 0.0
        self._nav_roll = 0.0
        self._nav_pitch = 0.0
        self._out = self.trim
        self._tas_prev: float | None = None
        self._vdot: deque[float] = deque(maxlen=5)
        self._last_st: PlaneState | None = None  # the last valid state (mode entries between loops)

    # ------------------------------------------------------------------ read-only views
    @property
    def t_s(self) -> float:
        """The autopilot's clock (s): t0_s plus the dt of every update so far."""
        return self._t

    def params(self) -> dict[str, float]:
        """The parameters in use, {ArduPlane name: value} (a copy: read-only)."""
        return self.p.as_dict()

    @property
    def holding(self) -> bool:
        """True in LOITER or RTL (the failsafe-like modes)."""
        return self.mode in (PlaneMode.LOITER, PlaneMode.RTL)

    @property
    def hold_target(self) -> tuple[float, float, float] | None:
        """(heading_deg at the hold's entry, loiter altitude m, target airspeed m/s) while
        holding, else None (the shape of AutopilotStandIn.hold_target)."""
        if not self.holding:
            return None
        return (self._hold_heading_deg, self._nav_alt_m, self.p.AIRSPEED_CRUISE)

    @property
    def loiter(self) -> tuple[float, float, float, int]:
        """The loiter the navigation flies: (centre x_m, y_m, radius_m, +1 cw / -1 ccw)."""
        return (self._center[0], self._center[1], self._radius_m, self._direction)

    @property
    def target_altitude_m(self) -> float:
        """The altitude demand (m, ENU h) handed to TECS."""
        return self._nav_alt_m

    @property
    def target_airspeed_mps(self) -> float:
        """The airspeed demand (m/s) handed to TECS."""
        return self._speed_demand()

    @property
    def surfaces(self) -> Surfaces:
        """The surfaces of the last loop (the plant holds them until the next)."""
        return self._out

    @property
    def nav_demands(self) -> tuple[float, float]:
        """(roll, pitch) demands of the last loop (rad), after every limit."""
        return (self._nav_roll, self._nav_pitch)

    def forced(self, now_s: float | None = None) -> dict[str, bool]:
        """Which SET_ATTITUDE_TARGET inputs are in force at now_s (default: the clock)."""
        now = self._t if now_s is None else now_s
        to = self.p.GUIDED_TIMEOUT
        return {"roll": self._roll.active(now, to), "pitch": self._pitch.active(now, to),
                "throttle": self._throttle.active(now, to)}

    # ------------------------------------------------------------------ commands
    def set_mode(self, mode: int, t_s: float, *, st: PlaneState | None = None) -> tuple[bool, str]:
        """A mode change (MAV_CMD_DO_SET_MODE / SET_MODE): GUIDED, LOITER, RTL accepted;
        (accepted, reason). st: the state at the change (default: the last loop's), where
        GUIDED and LOITER put their point."""
        try:
            m = PlaneMode(int(mode))
        except ValueError:
            self.counters["mode_changes_refused"] += 1
            return False, f"unknown mode {mode}"
        if not self.ready:
            self.counters["mode_changes_refused"] += 1
            return False, "initialising: no valid state yet"
        if m not in ACCEPTED_MODES:
            self.counters["mode_changes_refused"] += 1
            return False, f"mode {m.name} not available (air start, no pilot: GUIDED, LOITER, RTL)"
        if m == self.mode:
            return True, f"already in {m.name}"
        if st is not None and st.is_valid():
            self._last_st = st
        self._enter(m)
        self.counters["mode_changes"] += 1
        return True, f"mode {m.name} at t={t_s:.3f} s"

    def attitude_target(self, t_s: float, roll_rad: float | None, pitch_rad: float | None,
                        throttle_pct: float | None) -> bool:
        """SET_ATTITUDE_TARGET as ArduPlane decodes it (None = that input not set):
        GUIDED only; each given input is forced from t_s for GUIDED_TIMEOUT."""
        if self.mode != PlaneMode.GUIDED:
            self.counters["attitude_targets_refused_not_guided"] += 1
            return False
        vals = [v for v in (roll_rad, pitch_rad, throttle_pct) if v is not None]
        if not all(math.isfinite(v) for v in vals):
            self.counters["attitude_targets_refused_not_finite"] += 1
            return False
        self.counters["attitude_targets"] += 1
        if roll_rad is not None:
            self._roll = _Forced(roll_rad, t_s)
        if pitch_rad is not None:
            self._pitch = _Forced(pitch_rad, t_s)
        if throttle_pct is not None:
            self._throttle = _Forced(throttle_pct, t_s)
        return True

    def change_speed(self, t_s: float, airspeed_mps: float, *, accel_mps2: float | None = None) -> bool:
        """MAV_CMD_GUIDED_CHANGE_SPEED (airspeed, m/s; accel m/s^2, None = at once)."""
        p = self.p
        if self.mode != PlaneMode.GUIDED or not math.isfinite(airspeed_mps) \
                or not p.AIRSPEED_MIN <= airspeed_mps <= p.AIRSPEED_MAX:
            self.counters["change_speed_refused"] += 1
            return False
        self.counters["change_speed"] += 1
        self._guided_speed_target_mps = airspeed_mps
        self._guided_speed_accel = math.inf if not accel_mps2 else abs(accel_mps2)
        return True

    def change_altitude(self, t_s: float, h_m: float, *, rate_mps: float | None = None) -> bool:
        """MAV_CMD_GUIDED_CHANGE_ALTITUDE (h_m: ENU h, m; rate_mps: demand ramp, None = at once)."""
        if self.mode != PlaneMode.GUIDED or not math.isfinite(h_m):
            self.counters["change_altitude_refused"] += 1
            return False
        self.counters["change_altitude"] += 1
        self._guided_alt_target_m = h_m
        self._guided_alt_rate_mps = _ALT_RATE_UNLIMITED_MPS if not rate_mps else abs(rate_mps)
        return True

    def change_heading(self, t_s: float, heading_deg: float, *, heading_type: str = "heading",
                       accel_limit_mps2: float | None = None) -> bool:
        """MAV_CMD_GUIDED_CHANGE_HEADING: hold heading_deg in [0, 360) (clockwise from
        north), of the nose ("heading", HEADING_TYPE_HEADING) or of the ground track
        ("course", HEADING_TYPE_COURSE_OVER_GROUND); the bank is limited to
        atan(accel_limit / g), accel_limit >= 0.05 m/s^2 (param3). None: the lateral
        acceleration of the heading-rate limit at AIRSPEED_CRUISE (V ZF_HDG_RATE_MAX).
        heading_type "default" (HEADING_TYPE_DEFAULT) releases the hold: back to the
        guided point's loiter."""
        if self.mode != PlaneMode.GUIDED or not math.isfinite(heading_deg) \
                or not 0.0 <= heading_deg < 360.0 or heading_type not in ("heading", "course", "default"):
            self.counters["change_heading_refused"] += 1
            return False
        self.counters["change_heading"] += 1
        if heading_type == "default":
            self._heading = None
            return True
        if accel_limit_mps2 is None:
            accel_limit_mps2 = self.p.AIRSPEED_CRUISE * math.radians(self.p.ZF_HDG_RATE_MAX)
        self._heading = (wrap_pi(math.radians(heading_deg)), heading_type, max(accel_limit_mps2, 0.05))
        return True

    def guided_point(self, t_s: float, x_m: float, y_m: float, h_m: float | None = None, *,
                     radius_m: float | None = None) -> bool:
        """MISSION_ITEM_INT current=2 / DO_REPOSITION: fly to (x_m, y_m) (ENU) and loiter
        around it at WP_LOITER_RAD (or radius_m; < 0 counter-clockwise), at h_m if given."""
        vals = [x_m, y_m] + ([] if h_m is None else [h_m]) + ([] if radius_m is None else [radius_m])
        if self.mode != PlaneMode.GUIDED or not all(math.isfinite(v) for v in vals):
            self.counters["guided_point_refused"] += 1
            return False
        self.counters["guided_point"] += 1
        self._heading = None
        r = self.p.WP_LOITER_RAD if radius_m is None or radius_m == 0.0 else radius_m
        self._set_loiter((x_m, y_m), r)
        if h_m is not None:
            self._guided_alt_m = self._guided_alt_target_m = h_m
            self._guided_alt_rate_mps = _ALT_RATE_UNLIMITED_MPS
        return True

    def accel_setpoint(self) -> bool:
        """An acceleration setpoint (SET_POSITION_TARGET_LOCAL_NED with only the
        acceleration): ArduPlane ignores it; counted, always False."""
        self.counters["accel_setpoints_ignored"] += 1
        return False

    # ------------------------------------------------------------------ the loop
    def update(self, dt_s: float, st: PlaneState) -> Surfaces:
        """One loop of dt_s (s) on the state st: the surfaces to hold until the next loop.
        An invalid state (not finite) holds the last surfaces and is counted."""
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s}")
        now = self._t
        self._t = now + dt_s
        if not st.is_valid():
            self.counters["invalid_states"] += 1
            return self._out
        p = self.p
        self._last_st = st
        if not self.ready:
            self._become_ready(st)
        # airspeed rate: 5-point moving average of the finite difference (AP_TECS's vdot filter)
        if self._tas_prev is not None:
            self._vdot.append((st.airspeed_mps - self._tas_prev) / dt_s)
        self._tas_prev = st.airspeed_mps
        vdot = sum(self._vdot) / len(self._vdot) if self._vdot else 0.0
        self._slew_guided_demands(dt_s)
        self._nav_alt_m = self._altitude_demand()
        tas_dem = self._speed_demand()
        # roll limit: ArduPlane's load factor (stall) and the paper's heading rate
        roll_limit = self._roll_limit(st.airspeed_mps)
        guided = self.mode == PlaneMode.GUIDED
        to = p.GUIDED_TIMEOUT
        if guided and self._roll.active(now, to):
            nav_roll = self._roll.value
        elif guided and self._heading is not None:
            nav_roll = self._heading_roll(st, roll_limit)
        else:
            lat_acc = l1_loiter((st.y_m, st.x_m), (st.vy_mps, st.vx_mps), st.yaw_rad,
                                (self._center[1], self._center[0]), abs(self._radius_m), self._direction,
                                period_s=p.NAVL1_PERIOD, damping=p.NAVL1_DAMPING)
            pitch_l1 = _clamp(st.pitch_rad, -math.radians(60.0), math.radians(60.0))
            nav_roll = math.atan(lat_acc / (GRAVITY_MSS * math.cos(pitch_l1)))
        nav_roll = _clamp(nav_roll, -roll_limit, roll_limit)
        # TECS runs every loop (update_speed_height) while any of its outputs is used; while
        # both pitch and throttle are forced it tracks the airframe instead (re-initialised
        # each loop, zenflock's deviation), so the handover when they lapse is bumpless: an
        # untracked TECS, wound up over the forced flight, dived 29 m below its demand when
        # a climbing agent died (default scenario, leader lost at 22 s)
        load_factor = 1.0 / math.sqrt(max(math.cos(min(abs(nav_roll), math.radians(85.0))), 1e-6))
        both_forced = (guided and self._pitch.active(now, to) and p.TRIM_THROTTLE > 1.0
                       and self._throttle.active(now, to))
        if not self._tecs.started or both_forced:
            self._tecs.start(st.h_m, st.airspeed_mps, st.pitch_rad, tas_dem)
        if both_forced:
            tecs_pitch, tecs_thr = st.pitch_rad, self._throttle.value / 100.0
        else:
            tecs_pitch, tecs_thr = self._tecs.update(
                dt_s, h_m=st.h_m, climb_mps=st.vh_mps, tas_mps=st.airspeed_mps, vdot_mps2=vdot,
                hgt_dem_m=self._nav_alt_m, tas_dem_mps=tas_dem, load_factor=load_factor, roll_rad=st.roll_rad)
        pmin, pmax = math.radians(p.PTCH_LIM_MIN_DEG), math.radians(p.PTCH_LIM_MAX_DEG)
        pitch_target = _clamp(self._pitch.value, pmin, pmax) if guided and self._pitch.active(now, to) else tecs_pitch
        # the paper's pitch-rate limit on the pitch demand, whatever its source
        slew = math.radians(p.ZF_PTCH_SLEW) * dt_s
        nav_pitch = _clamp(pitch_target, self._nav_pitch - slew, self._nav_pitch + slew)
        if guided and p.TRIM_THROTTLE > 1.0 and self._throttle.active(now, to):
            throttle = _clamp(self._throttle.value / 100.0, 0.0, 1.0)
        else:
            throttle = tecs_thr
        self._nav_roll, self._nav_pitch = nav_roll, nav_pitch
        ail, elev, rud = self._loops.update(dt_s, st, nav_roll, nav_pitch)
        self._out = Surfaces(aileron=ail, elevator=elev, rudder=rud, throttle=_clamp(throttle, 0.0, 1.0))
        return self._out

    # ------------------------------------------------------------------ internals
    def _become_ready(self, st: PlaneState) -> None:
        self.ready = True
        self._home = (st.x_m, st.y_m, st.h_m)
        self._nav_pitch = st.pitch_rad
        self._enter(PlaneMode.GUIDED, st)

    def _set_loiter(self, center: tuple[float, float], radius_m: float) -> None:
        self._center = center
        self._radius_m = abs(radius_m)
        self._direction = -1 if radius_m < 0.0 else 1

    def _enter(self, m: PlaneMode, st: PlaneState | None = None) -> None:
        """Mode entry: GUIDED (guided point here), LOITER (here), RTL (home)."""
        st = st if st is not None else self._last_st
        assert st is not None  # set_mode refuses before the first valid state
        x, y, h = st.x_m, st.y_m, st.h_m
        heading = wrap_deg_360(math.degrees(st.yaw_rad))
        self.mode = m
        if m == PlaneMode.GUIDED:
            self._heading = None
            self._set_loiter((x, y), self.p.WP_LOITER_RAD)
            if self._guided_alt_m is None:
                self._guided_alt_m = self._guided_alt_target_m = h
            if self._guided_speed_mps is None:
                self._guided_speed_mps = self._guided_speed_target_mps = self.p.AIRSPEED_CRUISE
        elif m == PlaneMode.LOITER:
            self._set_loiter((x, y), self.p.WP_LOITER_RAD)
            self._nav_alt_m = h
            self._hold_heading_deg = heading
        elif m == PlaneMode.RTL:
            assert self._home is not None
            hx, hy, hh = self._home
            self._set_loiter((hx, hy), self.p.RTL_RADIUS or self.p.WP_LOITER_RAD)
            self._nav_alt_m = hh + self.p.RTL_ALTITUDE
            self._hold_heading_deg = heading

    def _slew_guided_demands(self, dt: float) -> None:
        if self._guided_alt_m is not None and self._guided_alt_target_m is not None:
            step = self._guided_alt_rate_mps * dt
            self._guided_alt_m = _clamp(self._guided_alt_target_m, self._guided_alt_m - step, self._guided_alt_m + step)
        if self._guided_speed_mps is not None and self._guided_speed_target_mps is not None:
            step = self._guided_speed_accel * dt
            self._guided_speed_mps = _clamp(self._guided_speed_target_mps,
                                            self._guided_speed_mps - step, self._guided_speed_mps + step)

    def _altitude_demand(self) -> float:
        if self.mode == PlaneMode.GUIDED and self._guided_alt_m is not None:
            return self._guided_alt_m
        return self._nav_alt_m

    def _speed_demand(self) -> float:
        if self.mode == PlaneMode.GUIDED and self._guided_speed_mps is not None:
            return self._guided_speed_mps
        return self.p.AIRSPEED_CRUISE

    def _roll_limit(self, tas_mps: float) -> float:
        """min(ROLL_LIMIT_DEG, the load-factor limit of update_load_factor, the paper's
        heading-rate limit atan(ZF_HDG_RATE_MAX V / g)) (rad)."""
        p = self.p
        lim = math.radians(p.ROLL_LIMIT_DEG)
        if p.STALL_PREVENTION:
            max_load = tas_mps / max(p.AIRSPEED_MIN, 1.0)
            if max_load <= 1.0:
                lim = min(lim, math.radians(25.0))
            else:
                lf_lim = math.acos(min(1.0, (1.0 / max_load) ** 2))
                lim = min(lim, max(lf_lim, math.radians(25.0)))
        hdg_lim = math.atan(math.radians(p.ZF_HDG_RATE_MAX) * max(tas_mps, 0.0) / GRAVITY_MSS)
        return min(lim, hdg_lim)

    def _heading_roll(self, st: PlaneState, roll_limit: float) -> float:
        """ModeGuided::update's heading hold: bank = GUIDED_P (cdeg/rad) x error, limited
        to atan(accel_limit / g) and the roll limit."""
        assert self._heading is not None
        target, kind, accel = self._heading
        if kind == "heading":
            err = wrap_pi(target - st.yaw_rad)
        else:
            err = wrap_pi(target - math.atan2(st.vx_mps, st.vy_mps))
        bank_limit = min(math.atan(accel / GRAVITY_MSS), roll_limit)
        return _clamp(math.radians(self.p.GUIDED_P * err / 100.0), -bank_limit, bank_limit)
