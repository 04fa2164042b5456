"""`zenflock up` end to end: every process of a run is real (router, bridge, three agents,
recorder, scripted ground commands), started by the `zenflock up` command line as a
subprocess on loopback, each run on its own router port and MAVLink port offset.

The run is a black box: the test reads what it leaves in DIR (summary.json, truth.csv,
bridge.json, agent<k>.json) and talks to it as any ground tool would, through the
zenoh-client.json5 the run writes. Every process of the run is stopped in `finally`,
also when the test fails or times out.

Frame: local ENU metres (x east, y north, h up); headings degrees clockwise from north.
"""

from __future__ import annotations

import asyncio
import json
import math
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from ground_station.client import GroundStation
from sim_bridge.harness import Harness
from tests.helpers_procs import REPO_ROOT, free_port_offset, wait_until
from tests.helpers_up import (
    LEADER,
    SWARM,
    UAVS,
    UpRun,
    assert_clean_exit,
    read_truth,
    zenflock_up,
)
from zenflock import keys
from zenflock import messages as msgs
from zenflock.config import load_scenario
from zenflock.errors import CommandRejectedError

CONTROL_RATE_HZ = 50.0
# Regular triangle of side 10 m, leader in front: UAV 2 on the right, UAV 3 on the left.
SLOTS = {2: (-10.0 * math.cos(math.radians(30.0)), 5.0), 3: (-10.0 * math.cos(math.radians(30.0)), -5.0)}


# ---------------------------------------------------------------------- reading a run


@dataclass
class Track:
    """One UAV's ground truth from truth.csv (run time t_s from 0)."""

    t_s: list[float] = field(default_factory=list)
    x_m: list[float] = field(default_factory=list)
    y_m: list[float] = field(default_factory=list)
    h_m: list[float] = field(default_factory=list)
    heading_deg: list[float] = field(default_factory=list)


def formation_errors(truth: dict[float, dict[int, dict[str, float]]], *, since_s: float,
                     until_s: float = math.inf) -> tuple[float, float]:
    """Worst horizontal slot error (m) of the followers in the leader's frame, and worst
    |h_follower - h_leader| (m), over samples with since_s <= t <= until_s."""
    slot_max = gap_max = 0.0
    for t, per in truth.items():
        if not since_s <= t <= until_s or len(per) < len(UAVS):
            continue
        lead = per[LEADER]
        psi = math.radians(lead["heading_deg"])
        fwd, right = (math.sin(psi), math.cos(psi)), (math.cos(psi), -math.sin(psi))
        for u, (along, side) in SLOTS.items():
            sx = lead["x_m"] + along * fwd[0] + side * right[0]
            sy = lead["y_m"] + along * fwd[1] + side * right[1]
            slot_max = max(slot_max, math.hypot(per[u]["x_m"] - sx, per[u]["y_m"] - sy))
            gap_max = max(gap_max, abs(per[u]["h_m"] - lead["h_m"]))
    return slot_max, gap_max


def min_distance(truth: dict[float, dict[int, dict[str, float]]]) -> float:
    """Smallest 3D distance (m) between any two UAVs over the run."""
    best = math.inf
    for per in truth.values():
        ids = sorted(per)
        for i, a in enumerate(ids):
            for b in ids[i + 1:]:
                pa, pb = per[a], per[b]
                best = min(best, math.dist((pa["x_m"], pa["y_m"], pa["h_m"]), (pb["x_m"], pb["y_m"], pb["h_m"])))
    return best


def assert_peers_exchanged(run: UpRun, *, at_least: Callable[[int], int]) -> None:
    """Every agent received states from every other UAV (at_least(k) of them)."""
    for k in UAVS:
        rec = run.agent(k)["states_received"]
        for j in UAVS:
            if j != k:
                assert rec.get(str(j), 0) >= at_least(k), f"agent {k} got {rec.get(str(j))} states from {j}"


def ids_of(rows: Iterable[dict[str, Any]]) -> list[int]:
    return sorted(int(r["uav_id"]) for r in rows)


# ---------------------------------------------------------------------- 1. lockstep


@pytest.mark.timeout(170)
async def test_lockstep_default_converges_and_reruns_bit_identical(tmp_path: Path) -> None:
    """GIVEN the default scenario (triangle at 600 m, scripted climb to 630 m at 20 s) in
    lockstep for 35 s, seed 7, run by `zenflock up`
    WHEN the run ends
    THEN it exits 0 with no contact, the formation has converged and followed the climb,
    the bridge reports it deterministic, every agent used every neighbour's state at every
    tick, and truth.csv is byte-identical to the in-process harness's for the same scenario
    and seed (the harness is pure, so a rerun gives it again: one run proves both)."""
    duration_s, seed = 35.0, 7
    ticks = round(duration_s * CONTROL_RATE_HZ)
    walls = []
    for name in ("a",):
        t0 = time.monotonic()
        async with zenflock_up(tmp_path / name, clock="lockstep", duration_s=duration_s,
                               port_offset=free_port_offset(), seed=seed) as run:
            rc = await run.wait_exit(120)
            walls.append(time.monotonic() - t0)
            s = assert_clean_exit(run, rc)
        assert s["clock"] == "lockstep" and s["duration_s"] == pytest.approx(duration_s)
        assert s["contacts"] == 0 and s["min_distance_m"] > 5.0
        assert s["max_formation_error_m"] is not None and s["max_formation_error_m"] < 2.0
        # the bridge: every tick ran, every setpoint came in, no timeout, deterministic
        b = run.read_json("bridge.json")
        assert b["deterministic"] is True and b["nondeterminism"] == []
        assert b["ticks"] == ticks
        assert b["setpoints_received"] == {str(k): ticks for k in UAVS}
        assert b["timeouts"] == {str(k): 0 for k in UAVS}
        # the agents: a tick for every bridge tick, all of them with every neighbour's state
        for k in UAVS:
            a = run.agent(k)
            c = a["counters"]
            assert c["ticks"] == ticks, (k, c)
            assert c["ticks_with_all_neighbours"] == c["ticks"], (k, c)
            assert a["lockstep_timeouts"] == 0
            assert a["neighbour_counters"]["stale_excluded"] == 0
            assert a["neighbour_age_used_s"]["max"] == 0.0  # states stamped t_k, used at t_k
            for j in UAVS:
                if j != k:
                    # one state per tick from every peer, plus at most its final
                    # "valid: false" goodbye state when it stops first
                    got = a["states_received"].get(str(j), 0)
                    assert ticks <= got <= ticks + 1, f"agent {k} got {got} states from {j}, {ticks} ticks"
        # converged: independent check on the truth, after the start-up transient
        truth = read_truth(run.out / "truth.csv")
        slot_m, gap_m = formation_errors(truth, since_s=10.0)
        assert slot_m < 2.0, f"slot error {slot_m:.2f} m after 10 s"
        assert gap_m <= 1.2, f"altitude gap {gap_m:.3f} m (the paper's bound: 1.2 m)"
        # the scripted climb (630 m at 20 s) was flown by the leader and followed
        last = truth[max(truth)]
        assert all(abs(last[k]["h_m"] - 630.0) < 2.0 for k in UAVS), {k: last[k]["h_m"] for k in UAVS}
        before = truth[min(truth, key=lambda t: abs(t - 19.0))]
        assert abs(before[LEADER]["h_m"] - 600.0) < 1.5
        print(f"run {name}: wall {walls[-1]:.1f} s, max formation error {s['max_formation_error_m']:.3f} m, "
              f"slot {slot_m:.3f} m, altitude gap {gap_m:.3f} m, min distance {s['min_distance_m']:.2f} m, "
              f"rtf {b['rtf']:.2f}")
    # bit-identical trajectories: the run and the harness (same scenario, same seed)
    Harness(load_scenario("default"), seed=seed).run(duration_s, truth_csv=tmp_path / "harness.csv")
    a_csv = (tmp_path / "a" / "truth.csv").read_bytes()
    b_csv = (tmp_path / "harness.csv").read_bytes()
    assert len(a_csv.splitlines()) > 1 + (duration_s * 20 - 1) * len(UAVS)
    assert a_csv == b_csv, "the run and the harness gave different trajectories for the same scenario and seed"


# ---------------------------------------------------------------------- 2. realtime


@pytest.mark.timeout(90)
async def test_realtime_default_flies_in_formation_with_fresh_neighbours(tmp_path: Path) -> None:
    """GIVEN the default scenario in realtime for 20 s
    WHEN `zenflock up` runs it
    THEN it exits 0, no contact, the formation stays tight, every agent received states
    from every peer and used them fresh (p95 age < 0.2 s)."""
    duration_s = 20.0
    async with zenflock_up(tmp_path / "rt", clock="realtime", duration_s=duration_s, port_offset=free_port_offset()) as run:
        ready_s = await run.wait_ready()
        rc = await run.wait_exit(duration_s + 30)
        s = assert_clean_exit(run, rc)
    assert s["clock"] == "realtime" and s["deterministic"] is False
    assert s["contacts"] == 0 and s["min_distance_m"] > 5.0
    truth = read_truth(run.out / "truth.csv")
    assert min_distance(truth) == pytest.approx(s["min_distance_m"], abs=1e-6)
    slot_m, gap_m = formation_errors(truth, since_s=8.0)
    assert slot_m < 2.0 and gap_m < 1.5, (slot_m, gap_m)
    # flown time with agents ~ duration - start-up; states at 20 Hz: at least a few per second
    assert_peers_exchanged(run, at_least=lambda _k: 100)
    for k in UAVS:
        a = run.agent(k)
        p95 = s["neighbour_age_used_s"][str(k)]["p95"]
        assert p95 is not None and p95 < 0.2, (k, s["neighbour_age_used_s"][str(k)])
        assert a["counters"]["ticks"] > 0.5 * (duration_s - ready_s) * CONTROL_RATE_HZ
        assert a["loop"]["rate_hz"] == pytest.approx(CONTROL_RATE_HZ, rel=0.1)
    print(f"realtime: agents ready after {ready_s:.1f} s, slot {slot_m:.3f} m, gap {gap_m:.3f} m, "
          f"ages used {s['neighbour_age_used_s']}, states received {s['states_received']}")


# ---------------------------------------------------------------------- 3. leader commands


def scenario_without_scripted_commands(tmp_path: Path) -> Path:
    """The default scenario minus its [[command]] blocks (so nothing but the test commands
    the leader)."""
    src = (REPO_ROOT / "zenflock" / "scenarios" / "default.toml").read_text(encoding="utf-8")
    out, skipping = [], False
    for line in src.splitlines():
        if line.strip().startswith("["):
            skipping = line.strip() == "[[command]]"
        if not skipping:
            out.append(line)
    text = "\n".join(out) + "\n"
    assert "[[command]]" not in text and "[leader_command]" in text
    path = tmp_path / "quiet_default.toml"
    path.write_text(text.replace('name = "default"', 'name = "quiet_default"'), encoding="utf-8")
    return path


@pytest.mark.timeout(120)
async def test_ground_commands_reach_the_leader_and_bad_ones_are_refused(tmp_path: Path) -> None:
    """GIVEN a realtime run of the default scenario without scripted commands and a
    ground station on the run's zenoh-gcs.json5
    WHEN it commands altitudes and airspeeds outside the envelope
    THEN the ground station refuses them locally naming the field and sends nothing; sent
    anyway (no local check), the leader's agent refuses them naming the field, counts them,
    and the leader's altitude and airspeed do not change
    WHEN it commands altitude 640 m
    THEN the leader accepts it and climbs to 640 m, the followers with it.
    AND before the commands `zenflock-gcs status` shows the swarm (`check_gcs_status`)."""
    scen = scenario_without_scripted_commands(tmp_path)
    duration_s = 30.0
    async with zenflock_up(tmp_path / "cmd", clock="realtime", duration_s=duration_s, port_offset=free_port_offset(),
                           scenario=str(scen)) as run:
        await run.wait_ready()
        async with GroundStation(swarm=SWARM, config_file=run.gcs_json, reply_timeout_s=3.0) as gs:
            await wait_until(lambda: all(gs.view.uav(k).truth is not None and gs.view.uav(k).state is not None
                                         for k in UAVS), 15, "truth and states of every UAV")
            await check_gcs_status(run)

            def truth(k: int) -> msgs.Truth:
                t = gs.view.uav(k).truth
                assert t is not None
                return t

            # local validation: refused before anything goes out, the field named
            for kw, fld in (({"altitude_m": 99999.0}, "altitude_m"), ({"airspeed_mps": 10.0}, "airspeed_mps")):
                with pytest.raises(CommandRejectedError) as ei:
                    await gs.leader(**kw)
                assert ei.value.reason.startswith(fld), ei.value.reason
            assert gs.sent == []

            # check bypassed: the message built by hand and queried on cmd/leader directly
            before = truth(LEADER)
            for seq, kw, fld in ((gs.next_seq(), {"altitude_m": 99999.0}, "altitude_m"),
                                 (gs.next_seq(), {"airspeed_mps": 10.0}, "airspeed_mps")):
                cmd = msgs.LeaderCommand(seq=seq, stamp_s=time.time(), sender="test", **kw)
                replies = await gs.node.get(keys.cmd_leader(SWARM), msgs.encode(cmd), timeout_s=3.0)
                assert len(replies) == 1 and replies[0].ok, replies
                rep = msgs.decode(replies[0].payload, msgs.CommandReply)
                assert isinstance(rep, msgs.CommandReply)
                assert rep.uav_id == LEADER and rep.seq == seq and rep.accepted is False
                assert rep.reason.startswith(fld), rep.reason
            status = await gs.query_status(timeout_s=2.0)
            assert status[LEADER].rejected.get("command_out_of_envelope") == 2, status[LEADER].rejected
            await asyncio.sleep(3.0)
            after = truth(LEADER)
            assert after.stamp_s - before.stamp_s > 2.5  # truth kept coming
            assert abs(after.h_m - before.h_m) < 1.0 and abs(after.h_m - 600.0) < 1.5, (before.h_m, after.h_m)
            assert abs(after.airspeed_mps - before.airspeed_mps) < 1.0 and abs(after.airspeed_mps - 56.0) < 2.0

            # a good command: accepted by the leader, and flown
            replies = await gs.leader(altitude_m=640.0)
            assert [(r.uav_id, r.accepted) for r in replies] == [(LEADER, True)], replies
            t_cmd = time.monotonic()
            took = await wait_until(lambda: truth(LEADER).h_m > 638.0, 20.0, "leader at 640 m")
            await wait_until(lambda: all(abs(truth(k).h_m - truth(LEADER).h_m) < 1.5 for k in UAVS), 5.0,
                             "followers with the leader")
            assert truth(LEADER).h_m < 642.0  # no overshoot worth the name
            print(f"leader reached 638 m {took:.1f} s after the command "
                  f"(h now {[round(truth(k).h_m, 2) for k in UAVS]})")
            assert time.monotonic() - t_cmd < 20.0
        rc = await run.wait_exit(duration_s + 30)
        s = assert_clean_exit(run, rc)
    assert s["contacts"] == 0
    assert run.agent(LEADER)["rejected"] == {"command_out_of_envelope": 2}


# ---------------------------------------------------------------------- 4. zenflock-gcs status


async def check_gcs_status(run: Any) -> None:
    """`zenflock-gcs --config DIR/zenoh-client.json5 status` (as JSON and as a table) on a
    running realtime swarm at 600 m: exit 0, UAVs 1, 2, 3 alive at about 600 m, UAV 1 the
    leader every UAV follows (run inside test_ground_commands_..., before its commands:
    one swarm start fewer for the suite)."""
    gcs = Path(sys.executable).parent / "zenflock-gcs"
    assert gcs.exists()

    async def status(*extra: str) -> tuple[int, str, str]:
        p = await asyncio.create_subprocess_exec(
            str(gcs), "--config", str(run.client_json), "--swarm", SWARM, "status", *extra,
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE, cwd=str(REPO_ROOT))
        try:
            out, err = await asyncio.wait_for(p.communicate(), 20.0)
        finally:
            if p.returncode is None:
                p.kill()
                await p.wait()
        return int(p.returncode or 0), out.decode(), err.decode()

    # the status replies are a 1 s query (the CLI's default): right after the swarm starts a
    # queryable can still be on its way to the router (a CI run saw the leader's health
    # missing once), so a row without health is asked again, at most 3 times in all
    for attempt in range(3):
        rc, out, err = await status("--json")
        assert rc == 0, err
        rows = json.loads(out)
        if all(r.get("health") is not None for r in rows) and len(rows) == len(UAVS):
            break
        print(f"[status] attempt {attempt + 1}: a UAV without a status reply: {out}")
    assert ids_of(rows) == list(UAVS), out
    by_id = {r["uav_id"]: r for r in rows}
    assert by_id[LEADER]["role"] == "leader"
    assert all(by_id[k]["role"] == "follower" for k in UAVS if k != LEADER)
    for k in UAVS:
        r = by_id[k]
        assert r["alive"] is True and r["leader_id"] == LEADER and r["valid"] is True, r
        assert abs(r["h_m"] - 600.0) < 5.0, r
        assert r["health"] in ("ok", "degraded") and r["mode"] == "formation", r
        assert r["state_age_s"] is not None and r["state_age_s"] < 1.0, r
    rc, out, err = await status()
    assert rc == 0, err
    lines = out.splitlines()
    assert lines[0].split()[:4] == ["id", "role", "alive", "leader"], out
    table = {int(ln.split()[0]): ln.split() for ln in lines[1:]}
    assert sorted(table) == list(UAVS)
    assert table[LEADER][1] == "leader" and all(table[k][1] == "follower" for k in (2, 3))
    assert all(table[k][2] == "yes" and table[k][3] == str(LEADER) for k in UAVS), out
    assert "Traceback" not in err
    print(out)
