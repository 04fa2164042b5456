"""A dead onboard computer must not cause a collision: real processes (`zenflock up`).

GIVEN `zenflock up` (router, bridge, one agent process per UAV, recorder; Zenoh, MAVLink)
WHEN an agent is SIGKILLed for good (`--kill-agent K@T`; its airframe flies on under the
autopilot's failsafe hold) in steady flight, during the climb or just before the leader's
turn, in the triangle, lockstep and realtime (every UAV of the triangle and of the V of five
at every timing is flown in the harness, tests/test_lost_agents.py, and by hand in real
processes: issue 17's closing note)
THEN no contact, no safe-region overlap involving the lost airframe or between live UAVs,
the live formation re-formed around the leader of the moment, and exit code 0.
AND the same kill of follower 2 in the triangle with the old policy (lost peers dropped from
avoidance, re-slot by sorted ids: `safety.lost_peer_policy = "drop"`) makes contact, so the
case is real.

The rest of the matrix (every UAV, every timing) is flown in the harness
(tests/test_lost_agents.py), which runs the same AgentCore.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.helpers_up import zenflock_up_killing
from zenflock import config


def _drop_policy_scenario(tmp_path: Path) -> str:
    """The shipped default scenario with `[safety] lost_peer_policy = "drop"` (it has no
    [safety] table of its own, so one is appended)."""
    text = (Path(config.__file__).parent / "scenarios" / "default.toml").read_text()
    assert "[safety]" not in text
    p = tmp_path / "default_drop.toml"
    p.write_text(text + '\n[safety]\nlost_peer_policy = "drop"\n')
    assert config.load_scenario(str(p)).safety.lost_peer_policy == "drop"
    return str(p)


CASES = [
    # (scenario, clock, kill, secure)
    ("default", "lockstep", "2@39", True),   # follower 2 just before the turn (the reported collision)
    # the leader just before the turn (2 leads, 3 re-slots) is flown in the harness
    # (tests/test_lost_agents.py, the same AgentCore and World) and its succession in real
    # processes by tests/test_runtime_faults.py: off this list for suite time
    # follower 2 just before the turn, wall clock: agents see peers (and a peer's invalid
    # start-up estimate) at different times; this case once let the turn go unheld (1.6 s overlap)
    ("default", "realtime", "2@39", False),
]


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("scenario,clock,kill,secure", CASES)
async def test_kill_an_agent_no_overlap_formation_reformed(tmp_path: Path, scenario: str, clock: str,
                                                           kill: str, secure: bool) -> None:
    out = tmp_path / "run"
    # long enough to judge the formation after the loss and, for a kill at 39 s, through the
    # turn at 40 s; realtime costs its duration in wall time
    duration_s = 50.0 if clock == "realtime" else 65.0
    async with zenflock_up_killing(out, kill=kill, duration_s=duration_s, scenario=scenario, clock=clock,
                                   secure=secure) as (run, _):
        rc = await run.wait_exit(260)
    s = run.summary()
    uav = int(kill.split("@")[0])
    print(f"{scenario} {clock} kill {kill}: rc {rc}, min distance {s['min_distance_m']:.2f} m, "
          f"lost {s['lost_airframes']}, leaders {s['leaders']}, formation {s['max_formation_error_m']}, "
          f"failures {s['safety_failures']}")
    assert s["faults"][0]["exit_code"] == -9
    assert s["contacts"] == 0
    overlaps = {k: p["overlap_time_s"] for k, p in s["pairs"].items() if p["overlap_time_s"] > 0.0}
    assert not overlaps, overlaps
    lost = s["lost_airframes"][str(uav)]
    assert lost["overlap_s"] == 0.0 and lost["contacts"] == 0, lost
    assert s["leaders"][-1]["uav"] == (2 if uav == 1 else 1), s["leaders"]
    assert s["max_formation_error_m"] is not None and s["max_formation_error_m"] < 5.0
    assert s["safety_failures"] == [] and rc == 0, run.log_tail()


@pytest.mark.slow
@pytest.mark.timeout(300)
async def test_the_old_policy_collides_with_the_lost_airframe(tmp_path: Path) -> None:
    """GIVEN the old policy WHEN follower 2's agent dies just before the turn THEN UAV 3 makes
    contact with 2's airframe, the run fails its safety verdict and exits non-zero."""
    out = tmp_path / "run"
    async with zenflock_up_killing(out, kill="2@39", duration_s=46.0,
                                   scenario=_drop_policy_scenario(tmp_path)) as (run, _):
        rc = await run.wait_exit(260)
    s = run.summary()
    print(f"drop policy: rc {rc}, pair 2-3 {s['pairs']['2-3']}, failures {s['safety_failures']}")
    assert s["pairs"]["2-3"]["contacts"] >= 1, s["pairs"]["2-3"]
    assert s["lost_airframes"]["2"]["overlap_s"] > 0.5
    assert rc != 0 and s["safety_failures"]
