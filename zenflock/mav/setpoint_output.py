"""What an agent sends its autopilot each tick: the one output path of the onboard agent
process and of the in-process harness (the counterpart of `zenflock.mav.sensor_input`).

Frame: the core's setpoint is an ENU acceleration (m/s^2, `AccelSetpoint`); the messages
carry NED. Two profiles (`onboard.agent --autopilot`):

- "stand-in": SET_POSITION_TARGET_LOCAL_NED with the acceleration bits (the point-mass
  autopilot stand-in flies it, Eq. 6's double integrator);
- "arduplane": SET_ATTITUDE_TARGET (quaternion + thrust, the three body-rate-ignore bits
  set) from the outer loop of `onboard.core.output_profile` (coordinated turn, climb from
  the flight-path angle), what ArduPlane takes in GUIDED.

`time_boot_ms` carries `stamp_s`: the tick's stamp in lockstep (the bridge matches it to
the tick), the agent's time since start in realtime.

The arduplane profile also keeps what ArduPlane decides on its own in agreement with the
agent (`messages`):
- the swarm's mode: each swarm mode command the core takes (hold, rtl, resume) asks the
  autopilot for the matching mode (MAV_CMD_DO_SET_MODE: hold -> LOITER, rtl -> RTL,
  resume / formation -> GUIDED; and GUIDED at the first tick), again every MODE_RETRY_S
  while the autopilot refuses it (COMMAND_ACK not ACCEPTED: `on_ack`; an ArduPlane
  still INITIALISING at the first tick). Edge-triggered otherwise: a mode a GCS sets on
  one vehicle stands until the swarm's next mode command; outside GUIDED the
  autopilot refuses the attitude targets (ArduPlane flies its own LOITER / RTL), which
  keep coming once per tick so the lockstep bridge still closes each tick on them.
- the guided point: every GUIDED_POINT_PERIOD_S in GUIDED, MAV_CMD_DO_REPOSITION to a
  point GUIDED_POINT_AHEAD_M ahead on the estimated course at the estimated altitude.
  ArduPlane flies to its guided point once the forced attitude lapses (GUIDED_TIMEOUT,
  3 s): so an agent that dies leaves its airframe flying straight on and level, what
  `onboard.core.hazards` predicts for a lost peer (with a failsafe delay of 3 s for an
  ArduPlane peer, `arduplane_failsafe_delays`), instead of turning back to where GUIDED
  was entered. Its altitude is where the last forced pitch takes the airframe by the
  lapse (h + vh * 3 s), so a climb cut short is held where the prediction holds it
  (refreshed every 0.2 s: at 1 s, a leader lost mid-climb settled 10 m below its
  prediction and a follower passing under that overlapped it, tests/test_jsbsim_lost.py).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from onboard.core.output_profile import AttitudeOuterLoop, OuterLoopGains
from onboard.core.types import AccelSetpoint
from zenflock.frames import GeodeticOrigin
from zenflock.mav import codec
from zenflock.mav.ports import COMP_AUTOPILOT
from zenflock.params import AirframeParams

__all__ = ["ARDUPLANE_GUIDED_TIMEOUT_S", "GUIDED_POINT_AHEAD_M", "GUIDED_POINT_PERIOD_S", "MODE_OF_SWARM", "PROFILES", "SetpointOutput", "arduplane_failsafe_delays"]

PROFILES = ("stand-in", "arduplane")
#: the ArduPlane mode each swarm mode of the core asks for
MODE_OF_SWARM = {"formation": codec.ArduPlaneMode.GUIDED, "hold": codec.ArduPlaneMode.LOITER,
                 "rtl": codec.ArduPlaneMode.RTL}
#: ArduPlane's GUIDED_TIMEOUT (s): a forced attitude and throttle are flown this long after
#: the last SET_ATTITUDE_TARGET; what a peer's lost-link prediction takes for an ArduPlane
#: (`arduplane_failsafe_delays`) and where the guided point's altitude is taken
ARDUPLANE_GUIDED_TIMEOUT_S = 3.0
GUIDED_POINT_AHEAD_M = 2000.0  # m along the course: ~36 s of straight flight at 56 m/s
GUIDED_POINT_PERIOD_S = 0.2  # s: the guided altitude within ~1 m of where a climb cut short ends
MODE_RETRY_S = 1.0  # a refused mode request is asked again this long after it was sent


class SetpointOutput:
    """One agent's setpoint output. `message(core, sp, stamp_s=)` builds the tick's
    message (raises SchemaError when a value does not fit its field); the outer loop of
    the arduplane profile keeps its state (rate limits, integrals) between ticks."""

    def __init__(self, profile: str, *, uav_id: int, airframe: AirframeParams) -> None:
        if profile not in PROFILES:
            raise ValueError(f"autopilot profile {profile!r} is not one of {', '.join(PROFILES)}")
        self.profile = profile
        self.uav_id = uav_id
        self.outer = AttitudeOuterLoop(OuterLoopGains.for_airframe(airframe)) if profile == "arduplane" else None
        self._mode_asked: tuple[str, int] | None = None  # (core mode, its epoch) last asked for
        self._mode_asked_t = -math.inf  # stamp of the last mode request (s)
        self._mode_retry_at: float | None = None  # a refused request is asked again then (s)
        self.mode_refusals = 0
        self._point_t = -math.inf  # stamp of the last guided point (s)
        self.mode_requests = 0
        self.guided_points = 0

    def messages(self, core: Any, sp: AccelSetpoint, *, stamp_s: float, origin: GeodeticOrigin) -> list[Any]:
        """Every message of the tick, in the order sent: (arduplane) a mode request when the
        core's swarm mode changed, a guided point when one is due, then the setpoint
        (`message`). Raises SchemaError when a value does not fit its field."""
        out: list[Any] = []
        if self.outer is not None:
            asked = (core.mode, core.mode_epoch)
            retry = self._mode_retry_at is not None and sp.stamp_s >= self._mode_retry_at - 1e-9
            if asked != self._mode_asked or retry:
                out.append(codec.build_mode_request(MODE_OF_SWARM.get(core.mode, codec.ArduPlaneMode.GUIDED),
                                                    target_system=self.uav_id))
                self._mode_asked = asked
                self._mode_asked_t = sp.stamp_s
                self._mode_retry_at = None
                self.mode_requests += 1
            own = core.own
            if (core.mode == "formation" and own is not None and own.valid
                    and sp.stamp_s - self._point_t >= GUIDED_POINT_PERIOD_S - 1e-9):
                vx, vy = own.vx_mps, own.vy_mps
                speed = math.hypot(vx, vy)
                if math.isfinite(speed) and speed > 1.0:
                    k = GUIDED_POINT_AHEAD_M / speed
                    h = own.h_m + own.vh_mps * ARDUPLANE_GUIDED_TIMEOUT_S  # where the forced pitch ends
                    out.append(codec.build_reposition(own.x_m + k * vx, own.y_m + k * vy, h, origin,
                                                      target_system=self.uav_id))
                    self._point_t = sp.stamp_s
                    self.guided_points += 1
        out.append(self.message(core, sp, stamp_s=stamp_s))
        return out

    def on_ack(self, msg: Any) -> None:
        """A COMMAND_ACK from the autopilot: a refused mode request (anything but ACCEPTED,
        e.g. FAILED while the autopilot is INITIALISING) is asked again MODE_RETRY_S after
        it was sent, until taken; other acks are not acted on."""
        if self.outer is None or getattr(msg, "command", None) != mavlink2.MAV_CMD_DO_SET_MODE:
            return
        if msg.result != mavlink2.MAV_RESULT_ACCEPTED:
            self.mode_refusals += 1
            self._mode_retry_at = self._mode_asked_t + MODE_RETRY_S

    def message(self, core: Any, sp: AccelSetpoint, *, stamp_s: float) -> Any:
        """The message carrying setpoint sp, stamped stamp_s (s). arduplane: the outer loop
        takes the estimator's airspeed and heading and the own estimate's vertical speed."""
        if self.outer is None:
            return codec.build_accel_setpoint(dataclasses.replace(sp, stamp_s=stamp_s), target_system=self.uav_id,
                                              target_component=COMP_AUTOPILOT)
        est = core.estimator
        own = core.own
        tgt = self.outer.step(sp, airspeed_mps=est.airspeed_mps, heading_deg=est.heading_deg,
                              vh_mps=own.vh_mps if own is not None else math.nan, leader=core.is_leader)
        return codec.build_attitude_target(dataclasses.replace(tgt, stamp_s=stamp_s), target_system=self.uav_id,
                                           target_component=COMP_AUTOPILOT)


def arduplane_failsafe_delays(autopilot_of: Any, uav_ids: Any) -> dict[int, float]:
    """{peer: ARDUPLANE_GUIDED_TIMEOUT_S} for every UAV whose autopilot is an ArduPlane
    (`autopilot_of(uid)` == "arduplane"): `AgentCore`'s peer_failsafe_delay_s (the others
    keep the stand-in's 1 s)."""
    return {u: ARDUPLANE_GUIDED_TIMEOUT_S for u in uav_ids if autopilot_of(u) == "arduplane"}
