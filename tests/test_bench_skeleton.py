"""The skeleton benchmark (issue 15's transport floor) with real processes and real Zenoh.

GIVEN a lockstep skeleton of 3 agents, insecure, measured for 2 s after a 1 s warm-up
WHEN it runs THEN the bridge's ticks advanced at a plausible rate, every agent held every
tick's states of the others (no barrier timeout), the CPU of every process (router, bridge,
3 agents, recorder, ground station) was read at both ends of the window, the recorder
stored what was published, every process exited cleanly, and every figure is finite and
consistent (the per-role figures add up to the total).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from zenflock.bench import skeleton

pytestmark = pytest.mark.timeout(60)


def test_lockstep_skeleton_of_3_agents_ticks_and_counts_every_process(tmp_path: Path) -> None:
    res = skeleton.skeleton_lockstep(3, secure=False, duration_s=2.0, warmup_s=1.0, workdir=tmp_path)

    assert res["kind"] == "skeleton_lockstep" and res["n"] == 3 and res["obstacles"] == 1
    assert set(res["counted"]) == {"router", "bridge", "recorder", "ground", "agent1", "agent2", "agent3"}
    assert all(res["counted"].values()), res["counted"]
    assert all(code == 0 for code in res["exit_codes"].values()), res["exit_codes"]
    # at least 5 ticks per wall second (a real run does hundreds): the ticks advanced
    assert res["ticks"] >= 10 and res["ticks_per_s"] >= 5.0
    assert res["bridge_timeouts_in_window"] == 0 and res["agent_timeouts_in_window"] == 0
    assert math.isclose(res["sim_rate"], res["ticks_per_s"] / skeleton.LOCKSTEP_RATE_HZ)

    cpu = res["cpu"]
    roles = cpu["per_role_ms_per_tick"]
    for v in (cpu["cpu_ms_per_tick"], cpu["cores_ours"], cpu["cpu_bound_sim_rate"], *roles.values()):
        assert isinstance(v, float) and math.isfinite(v) and v >= 0.0, (v, cpu)
    assert cpu["cpu_ms_per_tick"] > 0.0
    parts = roles["router"] + roles["bridge"] + roles["recorder"] + roles["ground"] + roles["agents_total"]
    assert math.isclose(parts, cpu["cpu_ms_per_tick"], rel_tol=1e-9)
    assert math.isclose(roles["agent_mean"] * 3, roles["agents_total"], rel_tol=1e-9)

    # the traffic was the real one: 3 states and one ClockTick per tick reached the recorder
    run_dir = Path(res["run_dir"])
    recorder = json.loads((run_dir / "recorder.json").read_text())
    bridge = json.loads((run_dir / "bridge.json").read_text())
    assert recorder["samples"] >= 4 * bridge["ticks"] - 4 * 10  # states + clock (+ obstacle, truth)
    assert recorder["bytes"] >= bridge["ticks"] * 3 * skeleton.SIZES[("lockstep", False)].state * 0.9


def test_payload_carries_its_tick_in_the_real_size() -> None:
    p = skeleton.payload(123456, 491)
    assert len(p) == 491 and skeleton.tick_of(p) == 123456


def test_rate_due_fires_at_20_hz_of_a_50_hz_tick_clock() -> None:
    due = skeleton.RateDue(20.0)
    fired = [k for k in range(50) if due.due(k / 50.0)]
    assert len(fired) == 20 and fired[:3] == [0, 3, 5]
