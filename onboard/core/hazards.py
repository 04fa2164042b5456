"""Airframes whose onboard agent is silent: still in the sky, still avoided.

Frame: local ENU (x east, y north, h up), metres, m/s, seconds of the run's clock.

When a peer's agent is lost (its liveliness ends) or silent (its states stop arriving),
its airframe flies on under its autopilot's lost-link behaviour. zenflock's autopilot
stand-in (and PX4's offboard-loss failsafe) keeps the last setpoint for
`failsafe_delay_s` (1 s), then holds heading, altitude and airspeed. So the airframe is
predicted forward from the last thing known of it, its `base` state (its agent's last
published estimate, or a traffic report from its own autopilot):

    p(t) = p_b + v_b (t - t_b)                    (heading and airspeed held: straight flight)
    h(t) = h_b + vh_b * min(t - t_b, t_hold - t_b)  (the altitude is captured when the hold begins)

with t_hold = t_b + failsafe_delay_s for an agent state (the hold has not begun when it
was sent) and t_hold = t_b for a traffic report received after the hold began. The
horizontal uncertainty radius grows with the time since the base:

    u(t) = u_b + drift_mps * (t - t_b) + 1/2 a_max * min(t - t_b, t_hold - t_b)^2

(u_b: the base's own 2-sigma accuracy; drift_mps: what a held heading and airspeed lose to
gusts and autopilot error, per second; a_max: the last setpoint's worst case until the
hold). A traffic report resets the base, so with the autopilot's broadcast at 1 Hz the
radius stays within a few metres; without it, it grows without bound and the track's
influence grows with it (capped at `max_uncertainty_m`, where it stops carrying
information but is never dropped). A broadcast corrects the track by a fixed-gain filter
(TRAFFIC_GAIN of the innovation), so its noise does not jitter the track; the base's
uncertainty is then 2 sigma of the filtered noise plus 1 m.

Assumptions, stated once: the wind is steady over the prediction (a held heading in a
steady wind is a straight ground track at the last ground velocity); the lost airframe
does not react to anyone (it is not avoided by it: every live UAV does the avoiding); the
hold begins at most `failsafe_delay_s` after the last setpoint. A lost peer leaves the
consensus law (Eqs. 18-21: its state is not a neighbour's estimate any more) but never
the avoidance (Eqs. 9-14 and the horizontal repulsion take its predicted position).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from onboard.core.measurements import TrafficReport
from onboard.core.types import KinematicState

#: Gain of the alpha filter that corrects a track with a broadcast (`AirframeTrack.correct`).
TRAFFIC_GAIN = 0.3


@dataclass(frozen=True, slots=True)
class LostLinkModel:
    """How a silent peer's airframe is predicted (see the module docstring)."""

    failsafe_delay_s: float = 1.0  # the autopilot keeps the last setpoint this long, then holds
    drift_mps: float = 1.0  # growth of the horizontal uncertainty radius (m/s)
    max_accel_mps2: float = 3.0  # worst-case horizontal acceleration of the last setpoint until the hold
    state_uncertainty_m: float = 1.0  # 2-sigma radius of an agent's own published estimate
    max_uncertainty_m: float = 60.0


@dataclass(frozen=True, slots=True)
class Hazard:
    """A silent peer's airframe predicted to `state.stamp_s`, with its horizontal
    uncertainty radius (m) and where its base came from ("state" or "traffic")."""

    state: KinematicState
    uncertainty_m: float
    source: str
    silent_since_s: float


@dataclass(slots=True)
class AirframeTrack:
    """What is known of one silent peer's airframe (the base of its prediction)."""

    uav_id: int
    base: KinematicState
    base_uncertainty_m: float
    hold_from_s: float
    source: str
    silent_since_s: float
    held_h_m: float | None = None  # the altitude captured at the hold, from the agent's last state

    @classmethod
    def from_state(cls, state: KinematicState, *, silent_since_s: float, model: LostLinkModel) -> AirframeTrack:
        return cls(uav_id=state.uav_id, base=state, base_uncertainty_m=model.state_uncertainty_m,
                   hold_from_s=state.stamp_s + model.failsafe_delay_s, source="state",
                   silent_since_s=silent_since_s)

    @classmethod
    def from_report(cls, report: TrafficReport) -> AirframeTrack:
        """A track from a broadcast alone (a peer lost before any of its states arrived)."""
        base = KinematicState(uav_id=report.uav_id, stamp_s=report.stamp_s, x_m=report.x_m, y_m=report.y_m,
                              h_m=report.h_m, vx_mps=report.vx_mps, vy_mps=report.vy_mps, vh_mps=0.0)
        return cls(uav_id=report.uav_id, base=base, base_uncertainty_m=2.0 * report.pos_sigma_m,
                   hold_from_s=report.stamp_s, source="traffic", silent_since_s=report.stamp_s)

    def correct(self, report: TrafficReport) -> bool:
        """Take a newer traffic report as the base; False for an older one (kept as is)."""
        if report.stamp_s < self.base.stamp_s:
            return False
        if self.source == "state":
            # the altitude the autopilot holds is known better from the agent's last state
            # (baro-aided; the hold captures it) than from a broadcast GPS altitude: keep it
            h = self.base.h_m + self.base.vh_mps * max(0.0, self.hold_from_s - self.base.stamp_s)
            self.held_h_m = h
        elif self.held_h_m is not None:
            h = self.held_h_m
        else:  # only broadcasts known: low-pass their noisy altitude
            h = self.base.h_m + 0.2 * (report.h_m - self.base.h_m)
        # a fixed-gain (alpha) filter: the prediction moved a fraction TRAFFIC_GAIN toward the
        # broadcast, so its noise (1.5 m per axis) is cut to sqrt(g / (2 - g)) of it
        g = TRAFFIC_GAIN
        pred = self.predict(report.stamp_s, LostLinkModel()).state  # the position; the model only sets u
        self.base = KinematicState(
            uav_id=self.uav_id, stamp_s=report.stamp_s,
            x_m=pred.x_m + g * (report.x_m - pred.x_m), y_m=pred.y_m + g * (report.y_m - pred.y_m), h_m=h,
            vx_mps=pred.vx_mps + g * (report.vx_mps - pred.vx_mps), vy_mps=pred.vy_mps + g * (report.vy_mps - pred.vy_mps),
            vh_mps=0.0)
        self.base_uncertainty_m = 2.0 * report.pos_sigma_m * math.sqrt(g / (2.0 - g)) + 1.0
        self.hold_from_s = min(self.hold_from_s, report.stamp_s)
        self.source = "traffic"
        return True

    def predict(self, t_s: float, model: LostLinkModel) -> Hazard:
        """The airframe at t_s under the lost-link behaviour, and its uncertainty."""
        b = self.base
        tau = max(0.0, t_s - b.stamp_s)
        tau_fs = max(0.0, min(tau, self.hold_from_s - b.stamp_s))
        holding = tau >= tau_fs
        unc = self.base_uncertainty_m + model.drift_mps * tau + 0.5 * model.max_accel_mps2 * tau_fs * tau_fs
        st = KinematicState(
            uav_id=self.uav_id, stamp_s=t_s,
            x_m=b.x_m + b.vx_mps * tau, y_m=b.y_m + b.vy_mps * tau, h_m=b.h_m + b.vh_mps * tau_fs,
            vx_mps=b.vx_mps, vy_mps=b.vy_mps, vh_mps=0.0 if holding else b.vh_mps,
        )
        return Hazard(state=st, uncertainty_m=min(unc, model.max_uncertainty_m), source=self.source,
                      silent_since_s=self.silent_since_s)
