"""The one simulated world: what the bridge process and the in-process harness both step.

Frame: local ENU metres (x east, y north, h up), m/s, headings degrees clockwise from
north; t is the run time (s). Pure: no asyncio, Zenoh or MAVLink.

`World` holds one airframe per scenario UAV — the point mass `plant.Airframe` with its
autopilot stand-in, or, for a UAV whose plant is "jsbsim", `jsbsim_plant.JsbsimAirframe`
(6-DoF JSBSim behind the ArduPlane-like autopilot of `sim_bridge.arduplane`) — one
`SensorSuite` and one `Transponder` per scenario UAV, one `WindModel` and the obstacles, and is seeded in one
way: `SeedSequence(seed)` spawned into the wind + one child per UAV in ascending id, each
transponder its own `transponder_rng(seed, id)`. A tick k at t_k = k dt is, in this order:

1. `apply_due(t_k)`: the sim commands scheduled for t_k (`sim/cmd` with effective_s);
   `expire_faults(t_k)`;
2. `truth(uid, t_k)` with the current wind; `sample(uid, t_k, truth)`: each UAV's sensor
   data due at t_k (ascending id); `traffic(t_k)`: every airframe's broadcast due at t_k;
3. (the agents decide) `apply_setpoints(t_k, ...)`: each autopilot latches its UAV's
   setpoint of the tick or enters its hold (`OFFBOARD_LOSS_S` without one, a lost agent,
   a lockstep timeout, an autopilot_link_loss fault); an ArduPlane-like autopilot takes
   its `AttitudeCommand` in GUIDED and keeps no such failsafe of the world's: as
   ArduPlane, its forced attitude and throttle lapse on its own guided timeout;
4. `step(dt)`: wind.step(dt), then every airframe with that wind.

The autopilot stand-in's failsafe (docs/runtime.md; PX4's offboard loss): the last
setpoint is flown for OFFBOARD_LOSS_S, then heading, altitude and airspeed are held until
a setpoint arrives again. `execute(cmd, t)` performs every `sim/cmd` action on the world.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from onboard.core.measurements import TrafficReport
from onboard.core.types import AccelSetpoint, KinematicState, Obstacle
from sim_bridge.plant import Airframe, AirframeState
from sim_bridge.sensors import SensorSuite, Transponder, transponder_rng
from sim_bridge.wind import WindModel
from zenflock import keys
from zenflock import messages as msgs
from zenflock.command_path import CommandServer
from zenflock.config import Scenario
from zenflock.errors import CommandRejectedError, SchemaError
from zenflock.frames import wrap_deg_180, wrap_deg_360
from zenflock.mav import codec
from zenflock.mav.ardupilot import AttitudeCommand, dispatch

__all__ = [
    "BRIDGE_FAULTS",
    "OBSTACLES_HEADER",
    "OFFBOARD_LOSS_S",
    "TRUTH_HEADER",
    "AutopilotState",
    "World",
    "encode_sim_reply",
    "make_airframe",
    "obstacle_rows",
]

OFFBOARD_LOSS_S = 1.0  # no setpoint for longer than this -> hold (runtime.md)
BRIDGE_FAULTS = ("gps_loss", "baro_bias", "autopilot_link_loss")
DEFAULT_BARO_BIAS_M = 5.0
WIND_LIMITS_MPS = {"east_mps": 60.0, "north_mps": 60.0, "up_mps": 10.0, "gust_sigma_mps": 20.0}
_EPS_S = 1e-9
#: truth.csv and obstacles.csv, as the bridge and `zenflock sim` write them (every tick in
#: lockstep; floats as repr, so a file compares to the last bit)
TRUTH_HEADER = "t_s,uav_id,x_m,y_m,h_m,vx_mps,vy_mps,vh_mps,heading_deg,airspeed_mps"
OBSTACLES_HEADER = "t_s,oid,x_m,y_m,radius_m,base_m,height_m"

#: on_mode(uid, holding, reason): an autopilot entered (True) or left (False) its hold
ModeHook = Callable[[int, bool, str], None]


def encode_sim_reply(stamp_s: float, seq: int, accepted: bool, reason: str, _duplicate: bool,
                     obstacles: tuple[msgs.ObstacleSpec, ...] | None) -> bytes:
    """The encoded SimReply of a served sim command, stamped stamp_s (the command path's
    reply callback with the stamp bound; a repeated seq gets its first reply again)."""
    return msgs.encode(msgs.SimReply(seq=seq, stamp_s=stamp_s, accepted=accepted, reason=reason, obstacles=obstacles))


def obstacle_rows(obstacles: Iterable[Obstacle], stamp_s: float) -> str:
    """obstacles.csv rows of the given obstacles, stamped stamp_s."""
    return "".join(f"{stamp_s!r},{ob.oid},{ob.x_m!r},{ob.y_m!r},{ob.radius_m!r},{ob.base_m!r},{ob.height_m!r}\n"
                   for ob in obstacles)


def make_airframe(scenario: Scenario, uid: int) -> Any:
    """The airframe of UAV uid at its initial state: the point mass, or the JSBSim
    airframe (imported only when a scenario has one)."""
    u = scenario.uav(uid)
    st = AirframeState(x_m=u.x_m, y_m=u.y_m, h_m=u.h_m, airspeed_mps=u.airspeed_mps, heading_deg=u.heading_deg)
    plant, aircraft = scenario.plant_of(uid)
    if plant == "jsbsim":
        from sim_bridge.jsbsim_plant import JsbsimAirframe

        return JsbsimAirframe(scenario.airframe, st, origin=scenario.origin, aircraft=aircraft,
                              physics_hz=scenario.physics_hz)
    return Airframe(scenario.airframe, st)


@dataclass
class AutopilotState:
    """One UAV's autopilot stand-in: its failsafe, faults and setpoint counters."""

    failsafe: bool = False
    failsafe_reason: str = ""
    failsafe_entries: int = 0
    link_fault: bool = False  # autopilot_link_loss: setpoints are not heard
    fault_until: dict[str, float | None] = field(default_factory=dict)  # kind -> end (s) or None
    last_sp_t: float = 0.0  # run time of the last applied setpoint (s)
    setpoints_applied: int = 0
    setpoints_ignored: int = 0  # while autopilot_link_loss is active


class World:
    """Airframes, autopilots, sensors, wind and obstacles of a scenario; pure and seeded
    (see the module docstring for the tick order). `on_mode` hears every hold entry/exit."""

    def __init__(self, scenario: Scenario, *, seed: int, on_mode: ModeHook | None = None) -> None:
        self.scenario = scenario
        self.ids: tuple[int, ...] = scenario.uav_ids
        ss = np.random.SeedSequence(seed)
        children = ss.spawn(len(self.ids) + 1)
        self.wind = WindModel(scenario.wind, np.random.default_rng(children[0]))
        self.airframes: dict[int, Airframe] = {}
        self.sensors: dict[int, SensorSuite] = {}
        #: the MAVLink profile of each UAV's autopilot: "stand-in" or "arduplane"
        self.autopilot_kind: dict[int, str] = {uid: scenario.autopilot_of(uid) for uid in self.ids}
        for n, u in enumerate(sorted(scenario.uavs, key=lambda u: u.id)):
            self.airframes[u.id] = make_airframe(scenario, u.id)
            self.sensors[u.id] = SensorSuite(scenario.sensors, np.random.default_rng(children[n + 1]))
        # every autopilot's own broadcast (its own noise stream)
        self.transponders: dict[int, Transponder] = {
            uid: Transponder(uid, scenario.sensors, transponder_rng(seed, uid)) for uid in sorted(self.ids)}
        self.autopilots: dict[int, AutopilotState] = {uid: AutopilotState() for uid in self.ids}
        self.heading_rate_dps: dict[int, float] = dict.fromkeys(self.ids, 0.0)
        #: ArduPlane-like autopilots: outcomes of the command messages they took (ardupilot.dispatch)
        self.dispatched: dict[int, Counter[str]] = {uid: Counter() for uid in self.ids}
        # oid -> (appear_s, obstacle as of its stamp_s)
        self.obstacles: dict[str, tuple[float, Obstacle]] = {
            ob.oid: (ob.appear_s, ob.to_obstacle()) for ob in scenario.obstacles
        }
        self.on_mode = on_mode
        # sim/cmd: the one command path, scheduled on this world's ticks
        self.commands = CommandServer()
        self.tick_t = 0.0  # the tick being run (s): commands applied on receipt take effect at it

    # ------------------------------------------------------------------ sensing
    def truth(self, uid: int, t_s: float) -> KinematicState:
        """Ground truth of uid at t_s: ground velocity = air velocity + current wind."""
        return self.airframes[uid].true_state(uid, t_s, self.wind.current())

    def sample(self, uid: int, t_s: float, truth: KinematicState) -> list:
        """The measurements of uid due at t_s (noisy, never truth)."""
        return self.sensors[uid].sample(t_s, truth, self.airframes[uid].state)

    def traffic(self, t_s: float) -> list[TrafficReport]:
        """The autopilots' broadcasts due at t_s, in ascending UAV id: every airframe's,
        whether its agent lives or not (after the sensors of t_s)."""
        out = []
        for uid in sorted(self.transponders):
            rep = self.transponders[uid].sample(t_s, self.truth(uid, t_s))
            if rep is not None:
                out.append(rep)
        return out

    def truth_rows(self, t_s: float, stamp_s: float) -> str:
        """truth.csv rows of every airframe at t_s (ascending id), stamped stamp_s."""
        wind = self.wind.current()
        rows = []
        for uid in sorted(self.airframes):
            af = self.airframes[uid]
            ks, st = af.true_state(uid, t_s, wind), af.state
            rows.append(f"{stamp_s!r},{uid},{ks.x_m!r},{ks.y_m!r},{ks.h_m!r},{ks.vx_mps!r},"
                        f"{ks.vy_mps!r},{ks.vh_mps!r},{wrap_deg_360(st.heading_deg)!r},{st.airspeed_mps!r}\n")
        return "".join(rows)

    def roll_pitch_rad(self, uid: int) -> tuple[float, float]:
        """Roll and pitch (rad): a 6-DoF airframe's own; for the point mass, the bank of a
        coordinated turn at the last heading rate and the flight-path angle."""
        af = self.airframes[uid]
        if hasattr(af, "attitude"):
            roll, pitch = af.attitude[:2]
            return roll, pitch
        st = af.state
        roll = codec.fixed_wing_roll_rad(st.airspeed_mps, self.heading_rate_dps[uid])
        return roll, math.radians(st.flight_path_deg)

    # ------------------------------------------------------------------ integration
    def step(self, dt_s: float) -> None:
        """wind.step(dt), then every airframe steps with that wind."""
        before = {uid: af.state.heading_deg for uid, af in self.airframes.items()}
        wind = self.wind.step(dt_s)
        for uid, af in self.airframes.items():
            st = af.step(dt_s, wind)
            self.heading_rate_dps[uid] = wrap_deg_180(st.heading_deg - before[uid]) / dt_s

    # ------------------------------------------------------------------ autopilots
    def hold(self, uid: int, reason: str) -> bool:
        """uid's autopilot enters its hold (heading, altitude, airspeed); False if it holds
        already, and always for an ArduPlane-like autopilot: every reason the world has (a
        lost or late agent, no setpoint, a broken agent link) is the companion's, which
        ArduPlane does not watch; its forced attitude lapses on its own guided timeout and it
        flies on to its guided point (the agent keeps that 2 km ahead on the course)."""
        ap = self.autopilots[uid]
        if ap.failsafe or self.autopilot_kind[uid] == "arduplane":
            return False
        self.airframes[uid].hold()
        ap.failsafe, ap.failsafe_reason = True, reason
        ap.failsafe_entries += 1
        if self.on_mode is not None:
            self.on_mode(uid, True, reason)
        return True

    def resume(self, uid: int) -> bool:
        """uid's autopilot flies setpoints again; False if it was not holding."""
        ap = self.autopilots[uid]
        if not ap.failsafe:
            return False
        self.airframes[uid].resume()
        ap.failsafe = False
        if self.on_mode is not None:
            self.on_mode(uid, False, "setpoints again")
        return True

    def command(self, uid: int, sp: AccelSetpoint | AttitudeCommand, t_s: float) -> bool:
        """One setpoint reaches uid's autopilot at t_s: latched (resuming from a hold)
        unless an autopilot_link_loss fault is active (then ignored, False). An
        ArduPlane-like autopilot takes an AttitudeCommand (in GUIDED; it counts an
        acceleration setpoint as ignored); the stand-in takes an AccelSetpoint."""
        ap = self.autopilots[uid]
        if ap.link_fault:
            ap.setpoints_ignored += 1
            self.hold(uid, "autopilot_link_loss fault")
            return False
        af = self.airframes[uid]
        if isinstance(sp, AttitudeCommand):
            if self.autopilot_kind[uid] != "arduplane":
                ap.setpoints_ignored += 1  # the stand-in takes acceleration setpoints only
                return False
            self.resume(uid)
            af.autopilot.attitude_target(t_s, sp.roll_rad, sp.pitch_rad, sp.throttle_pct)
            ap.setpoints_applied += 1
            ap.last_sp_t = t_s
            return True
        self.resume(uid)
        af.command(sp)
        ap.setpoints_applied += 1
        ap.last_sp_t = t_s
        return True

    def autopilot_message(self, uid: int, msg: Any, t_s: float) -> list[Any]:
        """A command message for uid's ArduPlane-like autopilot (COMMAND_LONG / COMMAND_INT,
        MISSION_ITEM_INT, SET_MODE) at t_s, taken as ArduPlane takes it
        (`ardupilot.dispatch`, outcomes counted in `dispatched[uid]`); returns the replies.
        The stand-in takes none: counted in its setpoints_ignored."""
        if self.autopilot_kind[uid] != "arduplane":
            self.autopilots[uid].setpoints_ignored += 1
            return []
        if self.autopilots[uid].link_fault:
            return []  # autopilot_link_loss: nothing is heard
        return dispatch(msg, self.airframes[uid].autopilot, self.scenario.origin, t_s, counters=self.dispatched[uid])

    def apply_setpoints(self, t_s: float, setpoints: Mapping[int, AccelSetpoint | None], *,
                        timed_out: Iterable[int] = (), lost: Iterable[int] = (),
                        timeout_s: float | None = None) -> None:
        """The setpoints of tick t_s (None: none arrived), in ascending id: latched, or
        the hold when the agent is lost, timed out (lockstep), or silent for more than
        OFFBOARD_LOSS_S of run time; a UAV absent from `setpoints` is treated as None."""
        timed_out, lost = set(timed_out), set(lost)
        for uid in self.ids:
            ap = self.autopilots[uid]
            sp = setpoints.get(uid)
            if ap.link_fault:
                ap.setpoints_ignored += sp is not None
                self.hold(uid, "autopilot_link_loss fault")
            elif sp is not None:
                self.command(uid, sp, t_s)
            elif self.autopilot_kind[uid] == "arduplane":
                pass  # ArduPlane: forced attitude and throttle lapse on its own guided timeout
            elif uid in timed_out:
                self.hold(uid, "lockstep timeout" + ("" if timeout_s is None else f" ({timeout_s:g} s)"))
            elif uid in lost:
                self.hold(uid, "agent liveliness lost")
            elif t_s - ap.last_sp_t > OFFBOARD_LOSS_S + _EPS_S:
                self.hold(uid, f"no setpoint for {t_s - ap.last_sp_t:.3g} s of sim time")

    # ------------------------------------------------------------------ faults
    def inject_fault(self, uid: int, kind: str, *, t_s: float, magnitude: float | None = None,
                     duration_s: float | None = None) -> None:
        """Fault `kind` (BRIDGE_FAULTS) on uid from t_s, for duration_s (None: until cleared)."""
        sensors = self.sensors[uid]
        if kind == "gps_loss":
            sensors.inject("gps_dropout")
        elif kind == "baro_bias":
            sensors.inject("baro_bias_step", step_m=DEFAULT_BARO_BIAS_M if magnitude is None else magnitude)
        elif kind == "autopilot_link_loss":
            self.autopilots[uid].link_fault = True
            self.hold(uid, "autopilot_link_loss fault")
        else:
            raise ValueError(f"fault {kind!r} is not the world's (it handles {', '.join(BRIDGE_FAULTS)})")
        self.autopilots[uid].fault_until[kind] = None if duration_s is None else t_s + duration_s

    def clear_fault(self, uid: int, kind: str) -> None:
        sensors = self.sensors[uid]
        if kind == "gps_loss":
            sensors.clear("gps_dropout")
        elif kind == "baro_bias":
            sensors.clear("baro_bias_step")
        elif kind == "autopilot_link_loss":
            self.autopilots[uid].link_fault = False  # resume on the next setpoint
        self.autopilots[uid].fault_until.pop(kind, None)

    def expire_faults(self, t_s: float) -> list[tuple[int, str]]:
        """End every fault whose duration is over at t_s; returns the (uid, kind) ended."""
        ended = []
        for uid, ap in self.autopilots.items():
            for kind, until in list(ap.fault_until.items()):
                if until is not None and t_s >= until - _EPS_S:
                    self.clear_fault(uid, kind)
                    ended.append((uid, kind))
        return ended

    # ------------------------------------------------------------------ obstacles
    def live_obstacles(self, t_s: float) -> list[Obstacle]:
        """Obstacles that exist at t_s, moved to t_s (sorted by oid)."""
        return [ob.at(t_s) for oid, (t0, ob) in sorted(self.obstacles.items()) if t_s >= t0 - _EPS_S]

    def add_obstacle(self, ob: Obstacle, *, appear_s: float) -> None:
        if ob.oid in self.obstacles:
            raise ValueError(f"obstacle {ob.oid!r} already exists")
        self.obstacles[ob.oid] = (appear_s, ob)

    def remove_obstacle(self, oid: str) -> None:
        if oid not in self.obstacles:
            raise KeyError(oid)
        del self.obstacles[oid]

    # ------------------------------------------------------------------ sim/cmd
    def check(self, cmd: msgs.SimCommand) -> None:
        """What can be refused before the command's time (CommandRejectedError)."""
        if cmd.action == "add_obstacle":
            spec = cmd.obstacle
            assert spec is not None
            try:
                keys.validate_oid(spec.oid)
            except SchemaError as exc:
                raise CommandRejectedError(f"bad oid: {exc.reason}") from None
            if spec.radius_m <= 0.0 or spec.height_m <= 0.0:
                raise CommandRejectedError("radius_m and height_m must be > 0")
        elif cmd.action == "set_wind":
            ws = cmd.wind
            assert ws is not None
            for name, lim in WIND_LIMITS_MPS.items():
                if abs(getattr(ws, name)) > lim:
                    raise CommandRejectedError(f"wind.{name} {getattr(ws, name)} outside +-{lim:g}")
        elif cmd.action in ("inject_fault", "clear_fault") and cmd.fault is not None:
            fs = cmd.fault
            if cmd.action == "inject_fault" and fs.kind not in BRIDGE_FAULTS:
                raise CommandRejectedError(
                    f"fault {fs.kind!r} is not the bridge's (it handles {', '.join(BRIDGE_FAULTS)})")
            if fs.uav_id not in self.autopilots:
                raise CommandRejectedError(f"no UAV {fs.uav_id} in the scenario")

    def execute(self, cmd: msgs.SimCommand, t: float) -> tuple[bool, str, tuple[msgs.ObstacleSpec, ...] | None]:
        """Perform a sim command at t (s): (accepted, reason, obstacles of list_obstacles).
        Obstacles added appear at t, their position given at t."""
        try:
            self.check(cmd)
        except CommandRejectedError as e:
            return False, e.reason, None
        if cmd.action == "add_obstacle":
            spec = cmd.obstacle
            assert spec is not None
            if spec.oid in self.obstacles:
                return False, f"obstacle {spec.oid!r} already exists", None
            self.add_obstacle(spec.to_obstacle(t), appear_s=t)
            return True, f"obstacle {spec.oid!r} added at t={t:.3f} s", None
        if cmd.action == "remove_obstacle":
            oid = cmd.oid
            assert oid is not None
            if oid not in self.obstacles:
                return False, f"no obstacle {oid!r}", None
            self.remove_obstacle(oid)
            return True, f"obstacle {oid!r} removed", None
        if cmd.action == "list_obstacles":
            obs = tuple(
                msgs.ObstacleSpec.from_obstacle(o) for o in self.live_obstacles(t))
            pending = sum(1 for t0, _ in self.obstacles.values() if t < t0 - _EPS_S)
            return True, f"{len(obs)} obstacle(s) at t={t:.3f} s, {pending} yet to appear", obs
        if cmd.action == "set_wind":
            ws = cmd.wind
            assert ws is not None
            self.wind.set_constant(ws.east_mps, ws.north_mps, ws.up_mps)
            self.wind.set_gusts(ws.gust_sigma_mps)
            return True, (f"wind set to ({ws.east_mps:g}, {ws.north_mps:g}, {ws.up_mps:g}) m/s, "
                          f"gusts {ws.gust_sigma_mps:g} m/s"), None
        if cmd.action == "inject_fault":
            fs = cmd.fault
            assert fs is not None
            self.inject_fault(fs.uav_id, fs.kind, t_s=t, magnitude=fs.magnitude, duration_s=fs.duration_s)
            until = "until cleared" if fs.duration_s is None else f"for {fs.duration_s:g} s"
            return True, f"fault {fs.kind} on uav {fs.uav_id} {until}", None
        if cmd.action == "clear_fault":
            fs = cmd.fault
            if fs is None:
                n = 0
                for uid, ap in self.autopilots.items():
                    for kind in list(ap.fault_until):
                        self.clear_fault(uid, kind)
                        n += 1
                return True, f"{n} fault(s) cleared", None
            if fs.kind not in self.autopilots[fs.uav_id].fault_until:
                return False, f"no active fault {fs.kind!r} on uav {fs.uav_id}", None
            self.clear_fault(fs.uav_id, fs.kind)
            return True, f"fault {fs.kind} on uav {fs.uav_id} cleared", None
        return False, f"unknown action {cmd.action!r}", None

    def serve(self, payload: bytes, *, now_s: float, monotonic_s: float, reply: Callable[..., bytes],
              on_applied: Callable[[msgs.SimCommand, tuple], None] | None = None) -> bytes:
        """sim/cmd through the one command path: rate limit, decode, dedupe, check, then
        executed at once or on the first tick at or after its effective_s (`apply_due`).
        `on_applied(cmd, result)` hears each execution (the bridge publishes/deletes then)."""
        def apply(cmd: msgs.SimCommand) -> tuple:
            out = self.execute(cmd, self.tick_t)
            if on_applied is not None:
                on_applied(cmd, out)
            return out

        return self.commands.serve("sim", msgs.SimCommand, payload, now_s=now_s, monotonic_s=monotonic_s,
                                   check=self.check, apply=apply, reply=reply)

    def apply_due(self, t_s: float) -> list[tuple[int, str]]:
        """Start of tick t_s: the faults that end at t_s, then the sim commands scheduled
        for it; returns the (uid, kind) of the faults ended."""
        self.tick_t = t_s
        ended = self.expire_faults(t_s)
        self.commands.apply_due(t_s)
        return ended
