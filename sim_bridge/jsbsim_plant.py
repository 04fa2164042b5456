"""A 6-DoF JSBSim airframe behind the ArduPlane-like autopilot, in place of `plant.Airframe`.

Frames: zenflock's local ENU (x east, y north, h up, m; headings deg clockwise from
north) outside; JSBSim's geodetic position and NED velocities inside, converted through
the scenario's `GeodeticOrigin` (`local_to_geodetic` / `geodetic_to_local`) and
`zenflock.frames.ned_to_enu`. JSBSim works in feet: FT_M converts. Body axes FRD.

`JsbsimAirframe` has `plant.Airframe`'s duck-typed interface (`params`, `autopilot`,
`state`, `step`, `wind_enu_mps`, `true_state`, `actual_accel_enu`, `command`, `hold`,
`resume`), so `world.World` holds either:

* `state`: position from JSBSim's geodetic position; airspeed = true airspeed
  (velocities/vt-fps); heading_deg and flight_path_deg are those of the AIR velocity
  (ground velocity minus wind), as the point mass defines them; in still air, of the
  ground velocity.
* `step(dt_s, wind)`: an integer number of physics steps of 1/physics_hz (else
  ValueError); the wind (ENU, m/s) is JSBSim's atmosphere/wind-{north,east,down}-fps,
  held over the call. The autopilot runs once every round(physics_hz / SCHED_LOOP_RATE)
  physics steps (50 Hz: every 3rd step at 150 Hz), independent of the call's length, on
  a clock of whole physics steps. JSBSim's turbulence is off: the same inputs give
  bit-identical states; each instance owns its FGFDMExec (no shared state but JSBSim's
  log sink, routed to Python's logging once per thread).
* `true_state`: ground velocity from JSBSim's own NED velocity (velocities/v-*-fps); the
  wind argument is accepted for the interface and used only before the first step (below).
* `actual_accel_enu()`: the mean air-relative acceleration over the last step (ENU).
* `command(AccelSetpoint)`: ignored, as ArduPlane ignores acceleration setpoints
  (counted in autopilot.counters["accel_setpoints_ignored"]); `hold()`: LOITER at the
  current position and altitude, as a GCS mode change to LOITER; `resume()`: GUIDED.

Air start: at the AirframeState's position, airspeed (clamped to the envelope) and
heading, wings level, trimmed at its flight-path angle (0: level). Aircraft without JSBSim
engines (zenflock_uav: thrust as an external force) are trimmed here: Newton on
(alpha, elevator, throttle) to udot = wdot = qdot = 0 with JSBSim's trim status set so that
actuators start at their inputs; aircraft with engines (c172p) by JSBSim's own FGTrim
(full). The trim is in still air; if the first step (or a true_state before it) brings a
wind, the air start is repeated in that wind with the same air-relative state, so that
the airspeed and heading are the requested ones (a vertical wind is applied after JSBSim's
initialisation, which holds only a horizontal one). Aircraft with engines start in still
air and meet the first wind as a gust.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import jsbsim
import numpy as np

from onboard.core.types import AccelSetpoint, KinematicState
from sim_bridge.arduplane import (
    ArduPlaneAutopilot,
    ArduPlaneParams,
    PlaneMode,
    PlaneState,
    Surfaces,
)
from sim_bridge.plant import AirframeState
from zenflock.frames import GeodeticOrigin, wrap_deg_360
from zenflock.params import AirframeParams

__all__ = [
    "FT_M",
    "SHIPPED_AIRCRAFT_DIR",
    "JsbsimAirframe",
    "TrimResult",
    "available_aircraft",
    "resolve_aircraft",
]

FT_M = 0.3048  # m per ft
LBS_N = 4.4482216152605  # N per lbf
SHIPPED_AIRCRAFT_DIR = Path(__file__).resolve().parent / "aircraft"
_TRIM_TOL = 1e-7  # udot, wdot (m/s^2) and qdot (rad/s^2) at the trim
_STEP_TOL = 1e-6  # dt_s * physics_hz must be an integer within this

log = logging.getLogger("sim_bridge.jsbsim")


# ---------------------------------------------------------------------- JSBSim's log sink
class _LogToPython(jsbsim.FGLogger):
    """JSBSim's log records to Python's logging (below WARN at DEBUG); the last WARN+
    records kept for error messages."""

    def __init__(self) -> None:
        super().__init__()
        self._level = jsbsim.LogLevel.INFO
        self._parts: list[str] = []
        self.recent: deque[str] = deque(maxlen=8)

    def set_level(self, level: jsbsim.LogLevel) -> None:
        self._level = level
        self._parts = []

    def file_location(self, filename: str, line: int) -> None:
        self._parts.append(f"{filename}:{line}: ")

    def message(self, message: str) -> None:
        self._parts.append(message)

    def format(self, format: jsbsim.LogFormat) -> None:
        pass

    def flush(self) -> None:
        text = "".join(self._parts).strip()
        self._parts = []
        if not text:
            return
        if self._level >= jsbsim.LogLevel.WARN:
            self.recent.append(text)
            log.warning("%s", text)
        else:
            log.debug("%s", text)


_tls = threading.local()


def _jsbsim_log() -> _LogToPython | None:
    """Route this thread's JSBSim log to Python's logging (once), unless the caller set a
    logger of their own; returns ours, or None."""
    ours = getattr(_tls, "logger", None)
    if ours is None:
        current = jsbsim.get_logger()
        if type(current) is not jsbsim.DefaultLogger:
            return None
        ours = _LogToPython()
        jsbsim.set_logger(ours)
        _tls.logger = ours
    return ours


# ---------------------------------------------------------------------- aircraft
def _wheel_aircraft_dir() -> Path:
    return Path(jsbsim.get_default_root_dir()) / "aircraft"


def _models_in(folder: Path) -> list[str]:
    if not folder.is_dir():
        return []
    return sorted(d.name for d in folder.iterdir() if (d / f"{d.name}.xml").is_file())


def available_aircraft() -> dict[str, list[str]]:
    """The aircraft that can be named: {"zenflock": [...], "jsbsim": [...]}."""
    return {"zenflock": _models_in(SHIPPED_AIRCRAFT_DIR), "jsbsim": _models_in(_wheel_aircraft_dir())}


def resolve_aircraft(aircraft: str | Path) -> tuple[Path, str]:
    """(JSBSim aircraft path, model name) of `aircraft`: a name shipped in
    sim_bridge/aircraft, a name shipped with the jsbsim wheel, a folder NAME holding
    NAME.xml, a folder holding one NAME/NAME.xml, or a NAME/NAME.xml file. ValueError
    names it and lists what exists."""
    text = str(aircraft)
    as_path = isinstance(aircraft, Path) or "/" in text or "\\" in text or text.endswith(".xml")
    if not as_path and text:
        for folder in (SHIPPED_AIRCRAFT_DIR, _wheel_aircraft_dir()):
            if (folder / text / f"{text}.xml").is_file():
                return folder, text
    p = Path(aircraft).expanduser()
    if p.is_file() and p.suffix == ".xml":
        if p.parent.name == p.stem:
            return p.parent.parent.resolve(), p.stem
        raise ValueError(f"aircraft {text!r}: JSBSim needs NAME/NAME.xml, got {p.parent.name}/{p.name}")
    if p.is_dir():
        if (p / f"{p.name}.xml").is_file():
            return p.parent.resolve(), p.name
        models = _models_in(p)
        if len(models) == 1:
            return p.resolve(), models[0]
        if models:
            raise ValueError(f"aircraft folder {text!r} holds several aircraft ({', '.join(models)}): name one, "
                             f"e.g. {str(p / models[0])!r}")
        raise ValueError(f"aircraft folder {text!r} holds no NAME/NAME.xml")
    have = available_aircraft()
    raise ValueError(f"aircraft {text!r} not found: not a folder holding NAME/NAME.xml, nor one of "
                     f"zenflock's ({', '.join(have['zenflock'])}) or the jsbsim wheel's "
                     f"({', '.join(have['jsbsim'])})")


@dataclass(frozen=True, slots=True)
class TrimResult:
    """The air start's trim: airspeed (m/s), flight path (rad), alpha (rad), pitch (rad),
    the surfaces (normalised, `Surfaces` signs), elevator deflection (rad, JSBSim's
    fcs/elevator-pos-rad), the residual max(|udot|, |wdot|, |qdot|) (SI), and the method."""

    airspeed_mps: float
    gamma_rad: float
    alpha_rad: float
    pitch_rad: float
    surfaces: Surfaces
    elevator_rad: float
    residual: float
    method: str


# ---------------------------------------------------------------------- the airframe
class JsbsimAirframe:
    """One JSBSim airframe with its ArduPlane-like autopilot (see the module docstring).

    autopilot_params: ArduPlane parameters to override, by name (`ArduPlaneParams`);
    ValueError for a name it does not have.
    """

    def __init__(self, params: AirframeParams, state: AirframeState, *, origin: GeodeticOrigin,
                 aircraft: str | Path = "zenflock_uav", physics_hz: float = 150.0,
                 autopilot_params: Mapping[str, float] | None = None) -> None:
        if not (math.isfinite(physics_hz) and physics_hz > 0.0):
            raise ValueError(f"physics_hz must be finite and > 0, got {physics_hz}")
        for name in ("x_m", "y_m", "h_m", "airspeed_mps", "heading_deg", "flight_path_deg"):
            if not math.isfinite(getattr(state, name)):
                raise ValueError(f"state.{name} must be finite, got {getattr(state, name)}")
        self.params = params
        self.origin = origin
        self.physics_hz = float(physics_hz)
        aircraft_dir, self.aircraft = resolve_aircraft(aircraft)
        self._log = _jsbsim_log()
        fdm = jsbsim.FGFDMExec(jsbsim.get_default_root_dir())
        fdm.set_debug_level(0)
        fdm.set_aircraft_path(str(aircraft_dir))
        if not fdm.load_model(self.aircraft):
            why = "; ".join(self._log.recent) if self._log is not None else "see JSBSim's output"
            raise ValueError(f"JSBSim could not load aircraft {self.aircraft!r} from {aircraft_dir}: {why}")
        fdm.set_dt(1.0 / self.physics_hz)
        fdm["atmosphere/turb-type"] = 0  # no turbulence: deterministic, no random source
        self._fdm = fdm
        self._engines = fdm.get_propulsion().get_num_engines()
        self._nodes: dict[str, jsbsim.FGPropertyNode] = {}
        # the air start, in still air
        v = min(max(state.airspeed_mps, params.airspeed_min_mps), params.airspeed_max_mps)
        lim = math.radians(params.flight_path_limit_deg)
        gamma = min(max(math.radians(state.flight_path_deg), -lim), lim)
        self._start = (state.x_m, state.y_m, state.h_m, v, math.radians(state.heading_deg), gamma)
        self._wind = np.zeros(3)
        self._start_wind = np.zeros(3)
        self.trim = self._air_start(np.zeros(3))
        ap_params = ArduPlaneParams.for_airframe(params, trim_throttle_pct=100.0 * self.trim.surfaces.throttle,
                                                 **dict(autopilot_params or {}))
        self.autopilot = ArduPlaneAutopilot(params, trim=self.trim.surfaces, params=ap_params)
        self._ap_every = max(1, round(self.physics_hz / ap_params.SCHED_LOOP_RATE))
        self._steps = 0
        self._last_accel = np.zeros(3)
        self._state: AirframeState | None = None

    # ------------------------------------------------------------------ properties
    def _node(self, name: str) -> jsbsim.FGPropertyNode:
        node = self._nodes.get(name)
        if node is None:
            node = self._fdm.get_property_manager().get_node(name)
            if node is None:
                raise KeyError(f"aircraft {self.aircraft!r} has no property {name}")
            self._nodes[name] = node
        return node

    def _get(self, name: str) -> float:
        return self._node(name).get_double_value()

    def _set(self, name: str, value: float) -> None:
        self._node(name).set_double_value(value)

    @property
    def fdm(self) -> jsbsim.FGFDMExec:
        """The JSBSim executive (for inspection; stepping it directly bypasses the autopilot)."""
        return self._fdm

    @property
    def sim_time_s(self) -> float:
        """Time flown (s): whole physics steps since the air start."""
        return self._steps / self.physics_hz

    @property
    def mass_kg(self) -> float:
        """The aircraft's mass (kg), from JSBSim (inertia/weight-lbs)."""
        return self._get("inertia/weight-lbs") * LBS_N / 9.80665

    @property
    def wingspan_m(self) -> float:
        """Wing span (m), from JSBSim (metrics/bw-ft)."""
        return self._get("metrics/bw-ft") * FT_M

    @property
    def wing_area_m2(self) -> float:
        """Wing area (m^2), from JSBSim (metrics/Sw-sqft)."""
        return self._get("metrics/Sw-sqft") * FT_M * FT_M

    # ------------------------------------------------------------------ air start
    def _set_ic(self, alpha: float, wind_ned: np.ndarray) -> None:
        """JSBSim's initial condition: the start position, the air velocity of airspeed V
        along heading psi at flight path gamma, pitch = gamma + alpha, wings level, no
        rates; ground velocity = air velocity + wind (IC wind: its horizontal part)."""
        x, y, h, v, psi, gamma = self._start
        lat, lon, alt = self.origin.local_to_geodetic(x, y, h)
        f = self._fdm
        wn, we, wd = (float(c) for c in wind_ned)
        f["ic/vw-mag-fps"] = math.hypot(wn, we) / FT_M
        f["ic/vw-dir-deg"] = math.degrees(math.atan2(we, wn)) if (wn or we) else 0.0
        f["ic/lat-geod-deg"] = lat
        f["ic/long-gc-deg"] = lon
        f["ic/h-sl-ft"] = alt / FT_M
        f["ic/vn-fps"] = (v * math.cos(gamma) * math.cos(psi) + wn) / FT_M
        f["ic/ve-fps"] = (v * math.cos(gamma) * math.sin(psi) + we) / FT_M
        f["ic/vd-fps"] = (-v * math.sin(gamma) + wd) / FT_M
        f["ic/psi-true-rad"] = psi
        f["ic/theta-rad"] = gamma + alpha
        f["ic/phi-rad"] = 0.0
        f["ic/p-rad_sec"] = 0.0
        f["ic/q-rad_sec"] = 0.0
        f["ic/r-rad_sec"] = 0.0

    def _controls(self, s: Surfaces) -> None:
        self._set("fcs/aileron-cmd-norm", s.aileron)
        self._set("fcs/elevator-cmd-norm", s.elevator)
        self._set("fcs/rudder-cmd-norm", s.rudder)
        self._set("fcs/throttle-cmd-norm", s.throttle)

    def _run_ic(self, alpha: float, s: Surfaces, wind_ned: np.ndarray) -> np.ndarray:
        """(udot, wdot, qdot) in m/s^2, m/s^2, rad/s^2 at the IC with these controls."""
        self._set_ic(alpha, wind_ned)
        self._controls(s)
        self._fdm.run_ic()
        return np.array([self._get("accelerations/udot-ft_sec2") * FT_M,
                         self._get("accelerations/wdot-ft_sec2") * FT_M,
                         self._get("accelerations/qdot-rad_sec2")])

    def _air_start(self, wind_enu: np.ndarray, trim: TrimResult | None = None) -> TrimResult:
        """Initialise JSBSim at the start in the wind wind_enu (ENU, m/s) with `trim`, or
        trim first (in still air) when None; returns the trim."""
        f = self._fdm
        wind_ned = np.array([wind_enu[1], wind_enu[0], -wind_enu[2]], dtype=float)
        f.set_trim_status(True)  # actuators and lags start at their inputs
        try:
            if trim is None and self._engines:
                trim = self._trim_jsbsim()  # leaves JSBSim trimmed at the start, in still air
            else:
                if trim is None:
                    trim = self._trim_newton()
                self._run_ic(trim.alpha_rad, trim.surfaces, wind_ned)
        finally:
            f.set_trim_status(False)
        # JSBSim's IC holds a horizontal wind only: the full wind from here on
        f["atmosphere/wind-north-fps"] = wind_ned[0] / FT_M
        f["atmosphere/wind-east-fps"] = wind_ned[1] / FT_M
        f["atmosphere/wind-down-fps"] = wind_ned[2] / FT_M
        self._start_wind = np.asarray(wind_enu, dtype=float).copy()
        self._wind = self._start_wind.copy()
        self._state = None
        return trim

    def _trim_newton(self) -> TrimResult:
        """Newton on x = (alpha rad, elevator, throttle) to r(x) = (udot, wdot, qdot) = 0,
        Jacobian by forward differences (1e-6), steps clipped to the controls' ranges."""
        x = np.array([0.02, 0.0, 0.4])
        lo, hi = np.array([-0.3, -1.0, 0.0]), np.array([0.3, 1.0, 1.0])
        zero = np.zeros(3)

        def r(xx: np.ndarray) -> np.ndarray:
            return self._run_ic(float(xx[0]), Surfaces(elevator=float(xx[1]), throttle=float(xx[2])), zero)

        res = r(x)
        for _ in range(30):
            if float(np.max(np.abs(res))) < _TRIM_TOL:
                break
            jac = np.empty((3, 3))
            for k in range(3):
                xp = x.copy()
                xp[k] += 1e-6
                jac[:, k] = (r(xp) - res) / 1e-6
            try:
                dx = np.linalg.solve(jac, -res)
            except np.linalg.LinAlgError:
                break
            x = np.clip(x + dx, lo, hi)
            res = r(x)
        resid = float(np.max(np.abs(res)))
        v, gamma = self._start[3], self._start[5]
        if not resid < 1e-5:
            raise RuntimeError(f"cannot trim {self.aircraft!r} at {v:.1f} m/s, flight path "
                               f"{math.degrees(gamma):.1f} deg: residual {resid:.3g} at alpha "
                               f"{math.degrees(x[0]):.2f} deg, elevator {x[1]:.3f}, throttle {x[2]:.3f}")
        s = Surfaces(elevator=float(x[1]), throttle=float(x[2]))
        return TrimResult(airspeed_mps=v, gamma_rad=gamma, alpha_rad=float(x[0]), pitch_rad=gamma + float(x[0]),
                          surfaces=s, elevator_rad=self._get("fcs/elevator-pos-rad"), residual=resid, method="newton")

    def _trim_jsbsim(self) -> TrimResult:
        """JSBSim's FGTrim (full) for aircraft with engines: it sets the throttle, aileron
        and rudder commands, which become the autopilot's trims, and the pitch trim
        (fcs/pitch-trim-cmd-norm), which stays."""
        f = self._fdm
        self._set_ic(0.05, np.zeros(3))
        self._controls(Surfaces(throttle=0.7))
        f.get_propulsion().init_running(-1)
        f.run_ic()
        v, gamma = self._start[3], self._start[5]
        try:
            f.do_trim(1)
        except jsbsim.TrimFailureError as e:
            raise RuntimeError(f"JSBSim cannot trim {self.aircraft!r} at {v:.1f} m/s: {e}") from None
        trimmed = Surfaces(aileron=self._get("fcs/aileron-cmd-norm"), elevator=self._get("fcs/elevator-cmd-norm"),
                           rudder=self._get("fcs/rudder-cmd-norm"), throttle=self._get("fcs/throttle-cmd-norm"))
        res = max(abs(self._get("accelerations/udot-ft_sec2") * FT_M), abs(self._get("accelerations/wdot-ft_sec2") * FT_M),
                  abs(self._get("accelerations/qdot-rad_sec2")))
        return TrimResult(airspeed_mps=v, gamma_rad=gamma, alpha_rad=self._get("aero/alpha-rad"),
                          pitch_rad=self._get("attitude/theta-rad"), surfaces=trimmed,
                          elevator_rad=self._get("fcs/elevator-pos-rad"), residual=res, method="jsbsim")

    def _start_in(self, wind_enu: np.ndarray) -> None:
        """Before the first step: repeat the air start in the first wind (engine-less
        aircraft; those with engines keep their still-air start)."""
        if self._steps == 0 and not np.array_equal(wind_enu, self._start_wind) and not self._engines:
            self._air_start(wind_enu, self.trim)

    # ------------------------------------------------------------------ readings
    def _air_velocity_ned(self) -> np.ndarray:
        g = self._ground_velocity_ned()
        w = np.array([self._get("atmosphere/wind-north-fps"), self._get("atmosphere/wind-east-fps"),
                      self._get("atmosphere/wind-down-fps")]) * FT_M
        return g - w

    def _ground_velocity_ned(self) -> np.ndarray:
        return np.array([self._get("velocities/v-north-fps"), self._get("velocities/v-east-fps"),
                         self._get("velocities/v-down-fps")]) * FT_M

    def _position_enu(self) -> tuple[float, float, float]:
        return self.origin.geodetic_to_local(self._get("position/lat-geod-deg"), self._get("position/long-gc-deg"),
                                             self._get("position/h-sl-ft") * FT_M)

    def _plane_state(self) -> PlaneState:
        x, y, h = self._position_enu()
        vn, ve, vd = self._ground_velocity_ned()
        return PlaneState(
            x_m=x, y_m=y, h_m=h, vx_mps=float(ve), vy_mps=float(vn), vh_mps=float(-vd),
            airspeed_mps=self._get("velocities/vt-fps") * FT_M,
            roll_rad=self._get("attitude/phi-rad"), pitch_rad=self._get("attitude/theta-rad"),
            yaw_rad=self._get("attitude/psi-rad"),
            p_rps=self._get("velocities/p-rad_sec"), q_rps=self._get("velocities/q-rad_sec"),
            r_rps=self._get("velocities/r-rad_sec"), beta_rad=self._get("aero/beta-rad"))

    @property
    def state(self) -> AirframeState:
        """Position (ENU), true airspeed, heading and flight path of the air velocity."""
        if self._state is None:
            x, y, h = self._position_enu()
            an, ae, ad = (float(c) for c in self._air_velocity_ned())
            va = math.sqrt(an * an + ae * ae + ad * ad)
            self._state = AirframeState(
                x_m=x, y_m=y, h_m=h, airspeed_mps=self._get("velocities/vt-fps") * FT_M,
                heading_deg=wrap_deg_360(math.degrees(math.atan2(ae, an))),
                flight_path_deg=math.degrees(math.asin(max(-1.0, min(1.0, -ad / va)))) if va > 0.0 else 0.0)
        return self._state

    @property
    def attitude(self) -> tuple[float, float, float, float, float, float]:
        """(roll, pitch, yaw rad; p, q, r rad/s): 3-2-1 Euler angles (yaw clockwise from
        north) and FRD body rates (velocities/{p,q,r}-rad_sec)."""
        return (self._get("attitude/phi-rad"), self._get("attitude/theta-rad"), self._get("attitude/psi-rad"),
                self._get("velocities/p-rad_sec"), self._get("velocities/q-rad_sec"),
                self._get("velocities/r-rad_sec"))

    @property
    def wind_enu_mps(self) -> np.ndarray:
        """Wind (3,) used by the last step (m/s, ENU)."""
        return self._wind.copy()

    # ------------------------------------------------------------------ commands
    def command(self, sp: AccelSetpoint) -> None:
        """An acceleration setpoint: ArduPlane ignores it (counted by the autopilot)."""
        self.autopilot.accel_setpoint()

    def hold(self) -> None:
        """LOITER at the current position and altitude (a GCS mode change to LOITER)."""
        self.autopilot.set_mode(PlaneMode.LOITER, self.autopilot.t_s, st=self._plane_state())

    def resume(self) -> None:
        """Back to GUIDED (its guided point: the position of this moment)."""
        self.autopilot.set_mode(PlaneMode.GUIDED, self.autopilot.t_s, st=self._plane_state())

    # ------------------------------------------------------------------ integration
    def step(self, dt_s: float, wind_enu_mps: np.ndarray | None = None) -> AirframeState:
        """Fly dt_s (s) = an integer number of physics steps, with the wind (3,) m/s ENU
        held (None: the last one); returns the state."""
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s}")
        n_f = dt_s * self.physics_hz
        n = round(n_f)
        if n < 1 or abs(n_f - n) > _STEP_TOL:
            raise ValueError(f"dt_s {dt_s!r} s is not a whole number of physics steps of 1/{self.physics_hz:g} s "
                             f"({n_f:.6g} steps)")
        if wind_enu_mps is not None:
            w = np.asarray(wind_enu_mps, dtype=float)
            if w.shape != (3,) or not np.all(np.isfinite(w)):
                raise ValueError("wind_enu_mps must be a finite (3,) vector")
            self._start_in(w)
            self._wind = w.copy()
            self._set("atmosphere/wind-north-fps", float(w[1]) / FT_M)
            self._set("atmosphere/wind-east-fps", float(w[0]) / FT_M)
            self._set("atmosphere/wind-down-fps", float(-w[2]) / FT_M)
        va0 = self._air_velocity_ned()
        ap_dt = self._ap_every / self.physics_hz
        fdm = self._fdm
        for _ in range(n):
            if self._steps % self._ap_every == 0:
                self._controls(self.autopilot.update(ap_dt, self._plane_state()))
            fdm.run()
            self._steps += 1
        self._state = None
        va1 = self._air_velocity_ned()
        an, ae, ad = (va1 - va0) / dt_s
        self._last_accel = np.array([ae, an, -ad])
        return self.state

    def actual_accel_enu(self) -> np.ndarray:
        """Mean air-relative acceleration (3,) m/s^2 ENU over the last step."""
        return self._last_accel.copy()

    def true_state(self, uav_id: int, t_s: float, wind_enu_mps: np.ndarray | None = None) -> KinematicState:
        """Ground truth: position and JSBSim's own ground velocity (NED -> ENU). Before the
        first step a given wind starts the airframe in it (module docstring)."""
        if wind_enu_mps is not None and self._steps == 0:
            w = np.asarray(wind_enu_mps, dtype=float)
            if w.shape == (3,) and np.all(np.isfinite(w)):
                self._start_in(w)
                self._wind = w.copy()
        x, y, h = self._position_enu()
        vn, ve, vd = self._ground_velocity_ned()
        return KinematicState(uav_id=uav_id, stamp_s=t_s, x_m=x, y_m=y, h_m=h,
                              vx_mps=float(ve), vy_mps=float(vn), vh_mps=float(-vd))
