"""The agent's Zenoh boundary as pure functions: its own state out, a peer's state in.

The onboard agent process and the in-process harness build and read `uav/<id>/state`
with these, through the same JSON encode/decode (`zenflock.messages`), so nothing differs
between them but the transport. Frame: local ENU metres and m/s; times on the run clock.
"""

from __future__ import annotations

import math
from typing import Any

# imported here, not in core_for: `onboard.agent` imports this module, and the fork server
# preloads `onboard.agent`, so the core, filterpy and scipy are shared by every forked agent
from onboard.core.agent_core import AgentCore
from onboard.core.graph import FormationGraph
from onboard.core.types import KinematicState
from zenflock import messages as msgs

__all__ = ["core_for", "own_state_message", "peer_input"]


def core_for(sc: Any, uav_id: int, **kw: Any) -> Any:
    """The AgentCore of UAV uav_id in scenario sc, as the onboard agent and the harness
    both build it: the scenario's graph, parameter groups and formations; its initial
    command the one of its formation's lead (`Scenario.initial_command_of`: the scenario's
    leader_command for the first lead formation). `kw`: AgentCore's run options
    (avoidance, neighbour_delay_ticks, predict_neighbours, peer_failsafe_delay_s)."""
    fs = sc.formation_set()
    cmd = sc.leader_command
    if not fs.is_single:
        lead = fs.lead_of(fs.formation_of(uav_id).id)
        cmd = sc.initial_command_of(lead.id)
    return AgentCore(
        uav_id=uav_id, graph=FormationGraph(sc.leader_id, sc.uav_ids, sc.edges), vertical=sc.vertical,
        formation=sc.formation, guidance=sc.guidance, safety=sc.safety, airframe=sc.airframe, sensors=sc.sensors,
        wind=sc.wind, initial_command=cmd.to_core(), control_period_s=1.0 / sc.control_rate_hz,
        neighbour_max_age_s=sc.neighbour_max_age_s, formations=fs, deconfliction=sc.deconfliction, **kw,
    )


def own_state_message(core: Any, *, seq: int, valid: bool = True) -> msgs.State:
    """The State an agent publishes after its estimate: the core's own estimate (invalid
    when `valid` is False or the estimate is), its role, covariance diagonal, heading and
    airspeed estimates where finite, whom it takes for the leader and, in a swarm of several
    formations, its formation's id (None in a single-formation swarm: today's payload)."""
    own = core.own
    est = core.estimator
    return msgs.from_kinematic(
        own, role="leader" if core.is_leader else "follower", valid=valid and own.valid,
        cov_diag=est.covariance_diag(),  # type: ignore[arg-type]
        heading_deg=est.heading_deg if math.isfinite(est.heading_deg) else None,
        airspeed_mps=est.airspeed_mps if math.isfinite(est.airspeed_mps) and est.airspeed_mps >= 0 else None,
        seq=seq, leader_id=core.leader_id, formation=None if core.formations is None else core.formation_id,
    )


def peer_input(st: msgs.State) -> tuple[KinematicState, str, int | None]:
    """A decoded peer State -> (its kinematic state, its role, whom it takes for the leader),
    what `AgentCore.on_peer_state` takes."""
    return msgs.to_kinematic(st), st.role, st.leader_id
