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
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from onboard.core.output_profile import AttitudeOuterLoop, OuterLoopGains
from onboard.core.types import AccelSetpoint
from zenflock.mav import codec
from zenflock.mav.ports import COMP_AUTOPILOT
from zenflock.params import AirframeParams

__all__ = ["PROFILES", "SetpointOutput"]

PROFILES = ("stand-in", "arduplane")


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

    def message(self, core: Any, sp: AccelSetpoint, *, stamp_s: float) -> Any:
        """The message carrying setpoint sp, stamped stamp_s (s). arduplane: the outer loop
        takes the estimator's airspeed and heading and the own estimate's vertical speed."""
        if self.outer is None:
            return codec.build_accel_setpoint(dataclasses.replace(sp, stamp_s=stamp_s), target_system=self.uav_id,
                                              target_component=COMP_AUTOPILOT)
        est = core.estimator
        own = core.own
        tgt = self.outer.step(sp, airspeed_mps=est.airspeed_mps, heading_deg=est.heading_deg,
                              vh_mps=own.vh_mps if own is not None else math.nan)
        return codec.build_attitude_target(dataclasses.replace(tgt, stamp_s=stamp_s), target_system=self.uav_id,
                                           target_component=COMP_AUTOPILOT)
