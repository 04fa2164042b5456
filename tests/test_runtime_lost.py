"""A dead onboard computer in a real `zenflock up` run: `--kill-agent K@T` SIGKILLs agent
K's process when the run's clock reaches T, never restarts it, and summary.json keeps the
books (faults, the leader of the moment, the lost airframe's separations, exit codes).

The real-process test asserts the bookkeeping, not collision outcomes (the avoidance is
tuned elsewhere). The other tests are pure: the --kill-agent validation and the leader
timeline from the agents' recorded states.

Frame: local ENU metres; times are the run's clock (sim seconds in lockstep).
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.helpers_procs import REPO_ROOT
from tests.helpers_up import zenflock_up_killing
from zenflock.config import FaultSpec, load_scenario
from zenflock.errors import ConfigError
from zenflock.launch import (
    add_kill_faults,
    leader_at,
    leader_claims_from_recording,
    leader_timeline,
    parse_kill_agent,
)

CONTROL_DT_S = 0.02  # the default scenario's control period (50 Hz)

# ---------------------------------------------------------------------- --kill-agent validation


def test_kill_agent_values_become_faults_of_the_scenario() -> None:
    """GIVEN the default scenario (UAVs 1-3) WHEN --kill-agent 3@20 and 1@30.5 are added
    THEN the scenario's faults are agent_lost 3 at 20 s and 1 at 30.5 s, sorted by time,
    and both are reported as coming from --kill-agent."""
    sc = load_scenario("default")
    out, added = add_kill_faults(sc, ["1@30.5", " 3 @ 20 "], duration_s=45.0)
    assert out.faults == (FaultSpec(kind="agent_lost", uav=3, at_s=20.0), FaultSpec(kind="agent_lost", uav=1, at_s=30.5))
    assert set(added) == set(out.faults)
    assert parse_kill_agent("2@0") == (2, 0.0)


@pytest.mark.parametrize(("values", "says"), [
    (["3"], "expected K@T"),
    (["x@20"], "expected K@T"),
    (["3@soon"], "expected K@T"),
    (["0@5"], "not in 1..254"),
    (["3@-1"], "not in 0..1e6"),
    (["3@inf"], "not in 0..1e6"),
    (["7@5"], "unknown UAV id 7"),
    (["3@50"], "after the end of the run (45 s)"),
    (["3@5", "3@6"], "already lost"),
    (["1@5", "2@5", "3@5"], "every agent is lost"),
])
def test_bad_kill_agent_values_are_refused_naming_the_option(values: list[str], says: str) -> None:
    """GIVEN a bad --kill-agent value WHEN it is added THEN a ConfigError names
    --kill-agent and says what is wrong."""
    with pytest.raises(ConfigError) as e:
        add_kill_faults(load_scenario("default"), values, duration_s=45.0)
    assert e.value.field == "--kill-agent"
    assert says in str(e.value)


def test_zenflock_up_with_a_bad_kill_agent_exits_2_before_starting_anything(tmp_path: Path) -> None:
    """GIVEN `zenflock up --kill-agent 9@20` (no UAV 9 in the default scenario)
    WHEN it runs THEN it exits 2 with a message naming --kill-agent, and no report folder."""
    out = tmp_path / "run"
    p = subprocess.run([sys.executable, "-m", "zenflock.cli", "up", "--kill-agent", "9@20", "--insecure",
                        "--out", str(out)], cwd=REPO_ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    assert "--kill-agent" in p.stderr and "unknown UAV id 9" in p.stderr
    assert not out.exists()


# ---------------------------------------------------------------------- leader of the moment


def test_leader_timeline_follows_what_the_live_agents_name() -> None:
    """GIVEN claims of three agents (leader 1 lost at 10.0 s; 2 names itself from 10.04 s,
    3 names 2 from 10.06 s; 1's own claims end at 9.98 s)
    WHEN the timeline is built with 1 lost at 10.0 s
    THEN 1 leads from 0, 2 from 10.04 s (a tie between 2's and 3's claims goes to the
    lowest claimant, 2, which names itself); samples map onto it."""
    claims = {
        1: [(round(k * 0.02, 6), 1) for k in range(500)],
        2: [(round(k * 0.02, 6), 1 if k < 502 else 2) for k in range(600)],
        3: [(round(k * 0.02, 6), 1 if k < 503 else 2) for k in range(600)],
    }
    tl = leader_timeline(claims, lost_at_s={1: 10.0}, initial=1)
    assert tl == [(0.0, 1), (pytest.approx(10.04), 2)]
    ts = np.array([0.0, 10.0, 10.02, 10.04, 11.0])
    assert leader_at(tl, ts).tolist() == [1, 1, 1, 2, 2]
    # without the loss, agent 1's claims would keep it in the lead until they end
    assert leader_timeline(claims, lost_at_s={}, initial=1)[-1] == (pytest.approx(10.06), 2)


# ---------------------------------------------------------------------- the real run


@pytest.mark.timeout(240)
async def test_kill_agent_sigkills_agent_3_at_20s_and_the_summary_keeps_the_books(tmp_path: Path) -> None:
    """GIVEN `zenflock up --clock lockstep --duration 45 --kill-agent 3@20 --insecure`
    (default scenario: leader 1, followers 2 and 3)
    WHEN the run ends
    THEN agent 3's process (the pid in summary.json's fault entry, started with --uav 3)
    was SIGKILLed at ~20 s run time and never came back (exit code -9, no state of it
    after the kill in run.mcap, the bridge saw its liveliness end and held its airframe);
    the progress log says so; summary.json has the fault (planned and actual time, pid),
    the leaders (1 throughout), the lost airframe's separations from UAVs 1 and 2 as
    numbers, the formation judged from 20 s after the loss; the planned kill is no
    unplanned exit, and the exit code is the safety verdict's (0 passed, 1 failed)."""
    duration_s, kill_s = 45.0, 20.0
    out = tmp_path / "lost"
    async with zenflock_up_killing(out, kill=f"3@{kill_s:g}", duration_s=duration_s) as (run, cmdlines):
        rc = await run.wait_exit(200)
    s = run.summary()
    log = run.log_path.read_text(errors="replace")
    print(f"rc {rc}; faults {s['faults']}; leaders {s['leaders']}; lost_airframes {s['lost_airframes']}; "
          f"max formation error {s['max_formation_error_m']}; failures {s['safety_failures']}")

    # the kill: once, agent 3's process, at ~20 s of run time, SIGKILL
    assert len(s["faults"]) == 1
    f = s["faults"][0]
    assert (f["kind"], f["uav"], f["at_s"], f["source"]) == ("agent_lost", 3, kill_s, "--kill-agent")
    assert kill_s <= f["killed_at_s"] <= kill_s + 0.5, f
    assert f["exit_code"] == -9
    assert "--uav 3 " in cmdlines.get(f["pid"], "") + " ", (f["pid"], cmdlines)
    assert f"t={f['killed_at_s']:.1f} s: fault agent_lost: killed agent 3 (SIGKILL)" in log
    # ... and never restarted: one agent-3 process only, none of its states after the kill
    agent3_pids = [pid for pid, cmd in cmdlines.items() if "-m onboard" in cmd and "--uav 3 " in cmd + " "]
    assert agent3_pids == [f["pid"]], cmdlines
    claims = leader_claims_from_recording(out / "run.mcap")
    assert max(t for t, _ in claims[3]) <= f["killed_at_s"] + CONTROL_DT_S
    assert max(t for t, _ in claims[3]) >= kill_s - 1.0
    for k in (1, 2):
        assert max(t for t, _ in claims[k]) >= duration_s - 1.0, f"agent {k} stopped early"
    b = run.read_json("bridge.json")
    lost_events = [e for e in b["liveliness_events"] if e["uav_id"] == 3 and e["kind"] == "delete"]
    assert len(lost_events) == 1 and kill_s <= lost_events[0]["t_s"] <= kill_s + 1.0, b["liveliness_events"]
    assert not [e for e in b["liveliness_events"] if e["uav_id"] == 3 and e["kind"] == "put"]
    assert b["failsafe_entries"]["3"] >= 1 and 3 in b["holding_at_end"]

    # exit codes: the planned kill listed, not a failure
    assert s["exit_codes"]["agent3"] == -9
    assert {k: v for k, v in s["exit_codes"].items() if k != "agent3"} == {
        "agent1": 0, "agent2": 0, "bridge": 0, "recorder": 0, "router": 0}
    assert s["unplanned_exits"] == {}
    assert not any("exit" in x or "agent3" in x for x in s["safety_failures"])

    # the leader of the moment, from the agents' recorded states: 1 throughout
    assert s["leaders"] == [{"from_s": 0.0, "uav": 1}]
    assert s["leader_source"] == "agent states (run.mcap)"

    # the loss, and the formation judged settle_time_s after it
    lost_at = s["lost_at_s"]["3"]
    assert f["killed_at_s"] <= lost_at <= f["killed_at_s"] + CONTROL_DT_S
    assert s["formation_events_s"] == [lost_at]
    settle = load_scenario("default").safety.settle_time_s
    assert lost_at + settle < duration_s  # something is judged: the last 5 s
    assert s["max_formation_error_m"] is not None and math.isfinite(s["max_formation_error_m"])

    # the lost airframe against the live UAVs, as numbers
    la = s["lost_airframes"]
    assert set(la) == {"3"}
    rec = la["3"]
    assert rec["lost_at_s"] == lost_at
    assert set(rec["per_pair"]) == {"1", "2"}
    for p in (rec, *rec["per_pair"].values()):
        assert isinstance(p["min_distance_m"], float) and 0.0 < p["min_distance_m"] < 1e4
        assert isinstance(p["overlap_s"], float) and p["overlap_s"] >= 0.0
        assert isinstance(p["contacts"], int) and p["contacts"] >= 0
    assert rec["min_distance_m"] == min(p["min_distance_m"] for p in rec["per_pair"].values())
    assert rec["overlap_s"] == pytest.approx(sum(p["overlap_s"] for p in rec["per_pair"].values()))
    overlap_failures = [x for x in s["safety_failures"] if "lost airframe 3" in x]
    assert len(overlap_failures) == sum(1 for p in rec["per_pair"].values() if p["overlap_s"] > 0.0)

    # the run's exit code is the verdict's
    assert s["duration_s"] == pytest.approx(duration_s)
    assert s["interrupted"] is False
    assert s["passed"] is (not s["safety_failures"])
    assert rc == (0 if s["passed"] else 1), log[-3000:]
