"""A dead onboard computer on the 6-DoF plant: its ArduPlane flies on, still avoided.

GIVEN the default scenario on JSBSim behind the ArduPlane-like autopilot (the agents on the
arduplane profile) WHEN follower 3's agent dies at 15 s (before the climb) or follower 2's
at 39 s (1 s before the turn) THEN the lost airframe's autopilot stays in GUIDED (ArduPlane
does not watch its companion: the world's stand-in failsafe is not applied to it; it used
to be put in LOITER, which circled it back through the formation: 0.6 s of safe-region
overlap, 3.35 m), its forced attitude lapses after GUIDED_TIMEOUT and it flies on to the
guided point 2 km ahead; no live UAV's safe region overlaps it and there is no contact.
GIVEN the leader's agent dying at 22 s, mid-climb THEN the same: its guided point (refreshed
every 0.2 s at h + 3 vh) holds it where its peers predict it (3 s of the last climb, then
level); with the point refreshed every 1 s it settled 10 m below that and UAV 2, passing
under the prediction, overlapped it for 5.6 s.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from sim_bridge.harness import Harness
from zenflock import config


def _scenario(uav: int, at_s: float) -> config.Scenario:
    text = (Path(config.__file__).parent / "scenarios" / "default.toml").read_text()
    text = 'plant = "jsbsim"\n' + text + f'\n[[fault]]\nkind = "agent_lost"\nuav = {uav}\nat_s = {at_s}\n'
    return config.loads_scenario(text, source="default_jsbsim_lost.toml")


@pytest.mark.parametrize("uav,at_s", [(3, 15.0), (2, 39.0), (1, 22.0)])
def test_a_lost_arduplane_flies_on_and_is_avoided(uav: int, at_s: float) -> None:
    h = Harness(_scenario(uav, at_s))
    s = h.run(55.0).summary()
    lost = s["lost_airframes"][str(uav)]
    assert lost["overlap_s"] == 0.0 and lost["contacts"] == 0, lost
    assert s["contacts"] == 0
    ap = h.world.airframes[uav].autopilot
    assert ap.mode.name == "GUIDED"
    assert not ap.forced()["roll"]  # lapsed: it flies to its guided point
    assert h.world.autopilots[uav].failsafe_entries == 0
