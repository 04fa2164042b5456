"""zenflock-bridge as a real process: real Zenoh (router + peers) and UDP MAVLink on
loopback, with stub agents (tests/mav_agent_stub.py) in this process.

Each test gets its own swarm id and MAVLink port offset; every process is stopped at the
end, also when the test fails.

Zenoh runs ``--insecure`` here, on purpose: the stub agents of one test are three UAVs on
ONE Zenoh node (their liveliness tokens), which the swarm's access control forbids (uav<k>
holds tokens only under uav/k/), and each test has its own swarm id on one module router.
The MAVLink links are signed where a test says so. The bridge under mutual TLS and access
control runs in every `zenflock up` test (tests/test_runtime_*.py, tests/test_security_runtime.py).
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import os
import signal
import subprocess
import sys
import time
from collections.abc import AsyncIterator
from pathlib import Path

import numpy as np
import pytest

from sim_bridge.bridge import World
from sim_bridge.harness import Harness
from tests.helpers_bridge import bridge, read_json, swarm_id
from tests.helpers_procs import (
    REPO_ROOT,
    free_port_offset,
    free_udp_port,
    start_module,
    wait_exit,
    wait_until,
)
from tests.mav_agent_stub import StubAgent
from zenflock import keys
from zenflock import messages as msgs
from zenflock.config import load_scenario
from zenflock.mav import codec
from zenflock.mav.link import signing_key_from_passphrase
from zenflock.mav.ports import PortPlan
from zenflock.net import ZenohNode, client_settings, peer_settings

pytestmark = pytest.mark.timeout(60)

UAVS = (1, 2, 3)


@contextlib.asynccontextmanager
async def stubs(router_ep: str, swarm: str, offset: int, **kw) -> AsyncIterator[tuple[ZenohNode, dict[int, StubAgent]]]:
    """Three stub agents (liveliness tokens on one peer node of this process)."""
    per_uav = kw.pop("per_uav", {})
    async with ZenohNode(peer_settings(connect=[router_ep]), name="stubs") as node:
        agents = {k: StubAgent(k, plan=PortPlan(port_offset=offset), **{**kw, **per_uav.get(k, {})})
                  for k in UAVS}
        try:
            for a in agents.values():
                await a.start(node, swarm)
            yield node, agents
        finally:
            for a in agents.values():
                await a.aclose()


# ---------------------------------------------------------------------- command line


def run_cli(*args: str, insecure: bool = True) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != "ZENFLOCK_KEYS"}
    return subprocess.run([sys.executable, "-m", "sim_bridge", *args, *(["--insecure"] if insecure else [])],
                          capture_output=True, text=True, timeout=30, cwd=str(REPO_ROOT), env=env)


@pytest.mark.parametrize(("args", "named"), [
    (("--scenario", "default", "--clock", "bogus"), "--clock"),
    (("--scenario", "default", "--lockstep-timeout", "-1"), "--lockstep-timeout"),
    (("--scenario", "default", "--duration", "abc"), "--duration"),
    (("--scenario", "default", "--router", "nonsense"), "--router"),
    (("--scenario", "default", "--port-offset", "60000"), "--port-offset"),
    (("--scenario", "default", "--signing-key-file", "/nonexistent/key"), "--signing-key-file"),
    (("--clock", "lockstep"), "--scenario"),
    (("--scenario", "default", "--router", "tls/127.0.0.1:7447"), "--router"),  # tls/ needs keys
    (("--scenario", "default", "--keys", "/nonexistent/keys"), "--keys"),
    (("--scenario", "default", "--await-loss", "2"), "--await-loss"),
    (("--scenario", "default", "--await-loss", "x@3"), "--await-loss"),
    (("--scenario", "default", "--await-loss", "2@-1"), "--await-loss"),
])
def test_bad_argument_exits_2_naming_it(args: tuple[str, ...], named: str) -> None:
    # GIVEN a bad command line WHEN the bridge starts THEN exit 2, the argument named
    res = run_cli(*args, insecure="--keys" not in args)
    assert res.returncode == 2, res.stderr
    assert named in res.stderr
    assert "Traceback" not in res.stderr
    assert "BRIDGE READY" not in res.stdout


def test_bad_scenario_exits_2_with_the_config_error(tmp_path: Path) -> None:
    # GIVEN a scenario with a misspelt field, and a name that is not shipped
    bad = tmp_path / "bad.toml"
    bad.write_text('[[uav]]\nid = 1\nrole = "leader"\nx_m = 0.0\ny_m = 0.0\nh_m = 600.0\n'
                   "[vertical]\ngama0 = 1.0\n", encoding="utf-8")
    # WHEN the bridge loads them THEN exit 2 with the ConfigError naming file and field
    res = run_cli("--scenario", str(bad))
    assert res.returncode == 2
    assert "bad.toml" in res.stderr and "gama0" in res.stderr and "gamma0" in res.stderr
    assert "Traceback" not in res.stderr
    res = run_cli("--scenario", "no_such_scenario")
    assert res.returncode == 2
    assert "no_such_scenario" in res.stderr and "Traceback" not in res.stderr


# ---------------------------------------------------------------------- seeding


def test_the_harness_steps_the_bridges_world() -> None:
    """GIVEN the bridge and the in-process harness THEN both step the one World class
    (sim_bridge.world), and two Worlds of one scenario and seed draw bit-identical noise."""
    import sim_bridge.bridge as bridge_mod
    import sim_bridge.world as world_mod

    sc = load_scenario("default")
    assert bridge_mod.World is world_mod.World
    assert type(Harness(sc).world) is world_mod.World
    a_w, b_w = World(sc, seed=sc.seed), Harness(sc).world
    for k in range(60):
        t = k * 0.02
        for uid in sc.uav_ids:
            assert a_w.sample(uid, t, a_w.truth(uid, t)) == b_w.sample(uid, t, b_w.truth(uid, t))
        a_w.step(0.02)
        b_w.step(0.02)
    np.testing.assert_array_equal(a_w.wind.current(), b_w.wind.current())


# ---------------------------------------------------------------------- lockstep


async def _lockstep_run(router_ep: str, out: Path, *, duration_s: float,
                        truth_counts: dict[int, int] | None = None) -> tuple[dict, float]:
    swarm, off = swarm_id("ls"), free_port_offset()
    with bridge(router_ep, swarm, off, "--clock", "lockstep", "--duration", str(duration_s),
                "--out", str(out), "--exit-at-end", "--lockstep-timeout", "2") as proc:
        async with stubs(router_ep, swarm, off) as (node, agents):
            truth_sub = node.subscribe(keys.all_truth(swarm), maxsize=10000)
            clock_sub = node.subscribe(keys.sim_clock(swarm), maxsize=10000)
            t0 = time.monotonic()
            rc = await wait_exit(proc, 30)
            wall = time.monotonic() - t0
            assert rc == 0, proc.stderr_text()
            await asyncio.sleep(0.1)
            if truth_counts is not None:
                for s in truth_sub.drain():
                    tr = msgs.decode(s.payload, msgs.Truth)
                    truth_counts[tr.uav_id] = truth_counts.get(tr.uav_id, 0) + 1
                ticks = [msgs.decode(s.payload, msgs.ClockTick) for s in clock_sub.drain()]
                assert ticks and ticks[-1].stamp_s == pytest.approx(duration_s)
            for a in agents.values():
                assert a.ticks == round(duration_s * 50)
    return read_json(out / "bridge.json"), wall


async def test_lockstep_three_agents_faster_than_realtime_and_reproducible(router_ep: str, tmp_path: Path) -> None:
    # GIVEN the default 3-UAV scenario and three stub agents answering every tick
    duration_s = 3.0
    counts: dict[int, int] = {}
    # WHEN the bridge runs it in lockstep twice with the same seed
    s1, wall1 = await _lockstep_run(router_ep, tmp_path / "a", duration_s=duration_s, truth_counts=counts)
    s2, _ = await _lockstep_run(router_ep, tmp_path / "b", duration_s=duration_s)
    assert s2["deterministic"] is True
    # THEN every tick ran, faster than real time, deterministically
    assert s1["ticks"] == 150 and s1["t_end_s"] == pytest.approx(duration_s)
    assert s1["deterministic"] is True and s1["nondeterminism"] == []
    assert s1["timeouts"] == {"1": 0, "2": 0, "3": 0}
    assert s1["setpoints_received"] == {"1": 150, "2": 150, "3": 150}
    assert s1["rtf"] > 1.0 and s1["wall_time_s"] < duration_s
    print(f"lockstep: {s1['ticks_per_s']:.0f} ticks/s, rtf {s1['rtf']:.1f}, process wall {wall1:.2f} s")
    # truth came out on sim/truth at 20 Hz of sim time (61 samples in 3 s, block congestion)
    assert counts == {1: 61, 2: 61, 3: 61}
    # the same seed gives bit-identical trajectories
    a = (tmp_path / "a" / "truth.csv").read_text()
    assert a == (tmp_path / "b" / "truth.csv").read_text()
    assert len(a.splitlines()) == 1 + 151 * 3


async def test_lockstep_silent_agent_times_out_holds_and_run_goes_on(router_ep: str, tmp_path: Path) -> None:
    # GIVEN a lockstep run of 50 ticks whose UAV 3 stops answering from tick 30
    swarm, off = swarm_id("silent"), free_port_offset()
    timeout_s = 0.1
    with bridge(router_ep, swarm, off, "--clock", "lockstep", "--duration", "1.0", "--out", str(tmp_path),
                "--exit-at-end", "--lockstep-timeout", str(timeout_s)) as proc:
        async with stubs(router_ep, swarm, off, per_uav={3: {"silent_from_tick": 30}}) as (_node, agents):
            t0 = time.monotonic()
            # WHEN the run goes on
            rc = await wait_exit(proc, 30)
            wall = time.monotonic() - t0
            assert rc == 0, proc.stderr_text()
            await asyncio.sleep(0.1)
            # THEN the bridge kept sending ticks to the silent agent and told it HOLD
            assert agents[3].ticks == 50
            assert codec.VehicleMode.HOLD in agents[3].modes
            assert codec.VehicleMode.HOLD not in agents[1].modes
    s = read_json(tmp_path / "bridge.json")
    # each of its 20 silent ticks timed out within the bound; the others never did
    assert s["ticks"] == 50
    assert s["timeouts"] == {"1": 0, "2": 0, "3": 20}
    assert 20 * timeout_s <= wall < 20 * timeout_s + 4.0
    assert s["failsafe_entries"] == {"1": 0, "2": 0, "3": 1}
    assert s["holding_at_end"] == [3]
    assert s["deterministic"] is False and any("timeout" in r for r in s["nondeterminism"])


async def test_lockstep_lost_liveliness_ends_the_wait_at_once(router_ep: str, tmp_path: Path) -> None:
    # GIVEN a lockstep run with a long timeout (5 s), and UAV 2 silent from tick 20
    swarm, off = swarm_id("lost"), free_port_offset()
    with bridge(router_ep, swarm, off, "--clock", "lockstep", "--duration", "1.0", "--out", str(tmp_path),
                "--exit-at-end", "--lockstep-timeout", "5") as proc:
        async with stubs(router_ep, swarm, off, per_uav={2: {"silent_from_tick": 20}}) as (_node, agents):
            await wait_until(lambda: agents[2].ticks > 20, 20, "tick 20 reached")
            # WHEN its liveliness token disappears while the bridge waits for it
            t_drop = time.monotonic()
            agents[2].drop_token()
            rc = await wait_exit(proc, 30)
            after_drop = time.monotonic() - t_drop
            assert rc == 0, proc.stderr_text()
    s = read_json(tmp_path / "bridge.json")
    # THEN the wait ended without the timeout, UAV 2 holds, the run is not deterministic
    assert after_drop < 3.0
    assert s["ticks"] == 50 and s["timeouts"]["2"] == 0
    assert s["failsafe_entries"]["2"] == 1 and 2 in s["holding_at_end"]
    assert {"uav_id": 2, "kind": "delete"}.items() <= s["liveliness_events"][0].items()
    assert s["deterministic"] is False


async def test_lockstep_announced_loss_holds_the_tick_until_the_liveliness_ends(router_ep: str,
                                                                                 tmp_path: Path) -> None:
    # GIVEN a lockstep run told that UAV 2 is lost at 0.4 s (`--await-loss 2@0.4`, as `zenflock
    # up` passes an agent_lost fault), UAV 2's stub silent from that tick as a killed agent
    swarm, off = swarm_id("await"), free_port_offset()
    with bridge(router_ep, swarm, off, "--clock", "lockstep", "--duration", "1.0", "--out", str(tmp_path),
                "--exit-at-end", "--lockstep-timeout", "5", "--await-loss", "2@0.4") as proc:
        async with stubs(router_ep, swarm, off, per_uav={2: {"silent_from_tick": 20}}) as (_node, agents):
            await wait_until(lambda: agents[1].ticks >= 20, 20, "tick 19 done")
            # WHEN its liveliness lasts 1 s beyond the tick of the loss
            await asyncio.sleep(1.0)
            # THEN no UAV has had tick 20's MAVLink (the tick waits for the loss to be seen) ...
            held = {u: a.ticks for u, a in agents.items()}
            agents[2].drop_token()
            rc = await wait_exit(proc, 30)
            assert rc == 0, proc.stderr_text()
    assert held == {1: 20, 2: 20, 3: 20}, held
    s = read_json(tmp_path / "bridge.json")
    # ... and once it is, the run goes on without a timeout, UAV 2's airframe held from the
    # tick of its loss, the run still deterministic (the loss fell on its announced tick)
    assert s["ticks"] == 50 and s["timeouts"] == {"1": 0, "2": 0, "3": 0}
    assert s["failsafe_entries"] == {"1": 0, "2": 1, "3": 0} and s["holding_at_end"] == [2]
    assert s["deterministic"] is True, s.get("nondeterminism")


async def test_lockstep_signed_links(router_ep: str, tmp_path: Path) -> None:
    # GIVEN a signing key file for the bridge, and agents signing with the same key
    key_file = tmp_path / "swarm.key"
    key_file.write_text("zenflock-test-swarm\n", encoding="utf-8")
    key = signing_key_from_passphrase("zenflock-test-swarm")
    swarm, off = swarm_id("sig"), free_port_offset()
    with bridge(router_ep, swarm, off, "--clock", "lockstep", "--duration", "0.5", "--out", str(tmp_path),
                "--exit-at-end", "--signing-key-file", str(key_file)) as proc:
        async with stubs(router_ep, swarm, off, signing_key=key) as (_node, agents):
            # WHEN the run goes
            assert await wait_exit(proc, 30) == 0, proc.stderr_text()
            # THEN every signed message passed, both ways
            assert all(a.ticks == 25 and a.ep.counters["rx_ok"] > 25 for a in agents.values())
    s = read_json(tmp_path / "bridge.json")
    assert s["signing"] is True and s["deterministic"] is True
    assert all(c["rx_unsigned"] == 0 and c["rx_bad_signature"] == 0 for c in s["mavlink"].values())
    assert s["setpoints_received"] == {"1": 25, "2": 25, "3": 25}


# ---------------------------------------------------------------------- realtime


async def test_realtime_offboard_loss_holds_then_resumes(router_ep: str, tmp_path: Path) -> None:
    # GIVEN a realtime run and three agents streaming setpoints at 25 Hz
    swarm, off = swarm_id("rt"), free_port_offset()
    with bridge(router_ep, swarm, off, "--clock", "realtime", "--duration", "30", "--out", str(tmp_path)) as proc:
        async with stubs(router_ep, swarm, off, clock="realtime") as (node, agents):
            a2 = agents[2]
            await wait_until(lambda: all(a.vehicle_mode == codec.VehicleMode.OFFBOARD for a in agents.values()),
                             10, "every vehicle OFFBOARD")
            # WHEN UAV 2's setpoints stop
            a2.silent = True
            await wait_until(lambda: a2.vehicle_mode == codec.VehicleMode.HOLD, 4, "UAV 2 in HOLD")
            # THEN more than 1 s after its last setpoint its autopilot holds (heartbeat mode
            # HOLD, sent at once on the change), the others fly on
            assert a2.last_setpoint_mono is not None
            assert 1.0 <= time.monotonic() - a2.last_setpoint_mono < 1.5
            assert agents[1].vehicle_mode == codec.VehicleMode.OFFBOARD
            # WHEN the setpoints come back THEN it resumes at once
            a2.silent = False
            took = await wait_until(lambda: a2.vehicle_mode == codec.VehicleMode.OFFBOARD, 2, "UAV 2 OFFBOARD")
            assert took < 0.5
            # WHEN the autopilot link of UAV 1 is cut by a sim/cmd fault THEN it holds at once
            # although its setpoints keep coming; once cleared it resumes on the next one
            fault = msgs.FaultSpec(uav_id=1, kind="autopilot_link_loss")
            for seq, action in ((1, "inject_fault"), (2, "clear_fault")):
                body = msgs.encode(msgs.SimCommand(seq=seq, stamp_s=time.time(), sender="test",
                                                   action=action, fault=fault))
                replies = await node.get(keys.sim_cmd(swarm), payload=body, timeout_s=2.0)
                assert msgs.decode(replies[0].payload, msgs.SimReply).accepted
                want = codec.VehicleMode.HOLD if action == "inject_fault" else codec.VehicleMode.OFFBOARD
                took = await wait_until(lambda want=want: agents[1].vehicle_mode == want, 2, f"UAV 1 {want.name}")
                assert took < 0.5
                if action == "inject_fault":
                    await asyncio.sleep(0.3)  # setpoints arrive and are not honoured
            proc.signal(signal.SIGTERM)
            assert await wait_exit(proc, 10) == 0
    s = read_json(tmp_path / "bridge.json")
    assert s["clock"] == "realtime" and s["deterministic"] is False
    assert s["setpoints_ignored"]["1"] > 3
    assert s["failsafe_entries"] == {"1": 1, "2": 1, "3": 0}
    assert s["holding_at_end"] == []
    assert all(s["heartbeat"][str(k)]["peer_alive"] for k in UAVS)


async def test_sim_cmd_obstacles_round_trip_and_seq_dedupe(router_ep: str, tmp_path: Path) -> None:
    # GIVEN a running bridge (no agents needed) and a ground client
    swarm, off = swarm_id("cmd"), free_port_offset()
    with bridge(router_ep, swarm, off, "--clock", "realtime", "--duration", "60", "--start-timeout", "0"):
        async with ZenohNode(client_settings(connect=[router_ep]), name="gcs") as gcs:
            obs_sub = gcs.subscribe(keys.all_obstacles(swarm), maxsize=1000)

            async def cmd(seq: int, action: str, **kw) -> tuple[bytes, msgs.SimReply]:
                body = msgs.encode(msgs.SimCommand(seq=seq, stamp_s=time.time(), sender="test", action=action, **kw))
                for _ in range(50):  # until the queryable is reachable
                    replies = await gcs.get(keys.sim_cmd(swarm), payload=body, timeout_s=2.0)
                    if replies:
                        break
                    await asyncio.sleep(0.1)
                assert len(replies) == 1 and replies[0].ok, replies
                rep = msgs.decode(replies[0].payload, msgs.SimReply)
                assert isinstance(rep, msgs.SimReply) and rep.seq == seq
                return replies[0].payload, rep

            box = msgs.ObstacleSpec(oid="box", x_m=100.0, y_m=2000.0, radius_m=20.0, base_m=550.0, height_m=100.0)
            # WHEN an obstacle is added, and the same seq is sent again
            raw1, r1 = await cmd(1, "add_obstacle", obstacle=box)
            raw2, _ = await cmd(1, "add_obstacle", obstacle=box)
            # THEN it is accepted once; the repeat gets the original reply (a second execution
            # would have been rejected as a duplicate oid)
            assert r1.accepted, r1.reason
            assert raw2 == raw1
            _, listed = await cmd(2, "list_obstacles")
            assert listed.accepted and listed.obstacles is not None
            assert sorted(o.oid for o in listed.obstacles) == ["box", "crosser"]
            await wait_until(lambda: any(s.key.endswith("/box") and s.kind == "put" for s in list(obs_sub._items)),
                             3, "box published on sim/obstacle/box")
            put = next(s for s in obs_sub.drain() if s.key.endswith("/box"))
            ob = msgs.decode(put.payload, msgs.ObstacleMsg)
            assert (ob.x_m, ob.y_m, ob.radius_m) == (100.0, 2000.0, 20.0)
            # WHEN it is removed THEN a delete comes on its key and it is gone from the list
            _, rm = await cmd(3, "remove_obstacle", oid="box")
            assert rm.accepted
            await wait_until(lambda: any(s.key.endswith("/box") and s.kind == "delete" for s in list(obs_sub._items)),
                             3, "delete on sim/obstacle/box")
            _, listed = await cmd(4, "list_obstacles")
            assert [o.oid for o in listed.obstacles or ()] == ["crosser"]
            _, again = await cmd(5, "remove_obstacle", oid="box")
            assert not again.accepted and "box" in again.reason
            # faults: the bridge's own are accepted, the others refused with a reason
            _, f1 = await cmd(6, "inject_fault", fault=msgs.FaultSpec(uav_id=1, kind="gps_loss", duration_s=1.0))
            assert f1.accepted, f1.reason
            _, f2 = await cmd(7, "inject_fault", fault=msgs.FaultSpec(uav_id=1, kind="kill"))
            assert not f2.accepted and "kill" in f2.reason
            _, f3 = await cmd(8, "inject_fault", fault=msgs.FaultSpec(uav_id=9, kind="baro_bias"))
            assert not f3.accepted and "9" in f3.reason
            _, w = await cmd(9, "set_wind", wind=msgs.WindSpec(east_mps=5.0, north_mps=-2.0))
            assert w.accepted
            replies = await gcs.get(keys.sim_cmd(swarm), payload=b'{"schema": "zenflock.SimCommand/1"}', timeout_s=2.0)
            bad = msgs.decode(replies[0].payload, msgs.SimReply)
            assert not bad.accepted and "seq" in bad.reason


def _read_gcs(port: int, timeout_s: float) -> dict[tuple[str, int], object]:
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    seen: dict[tuple[str, int], object] = {}
    want = {(t, k) for t in ("HEARTBEAT", "GLOBAL_POSITION_INT", "ATTITUDE", "SYS_STATUS", "GPS_RAW_INT") for k in UAVS}
    try:
        deadline = time.monotonic() + timeout_s
        while not want <= seen.keys() and time.monotonic() < deadline:
            m = conn.recv_match(blocking=True, timeout=0.5)
            if m is not None and m.get_type() != "BAD_DATA":
                seen.setdefault((m.get_type(), m.get_srcSystem()), m)
    finally:
        conn.close()
    return seen


async def test_gcs_stream_shows_every_vehicle(router_ep: str) -> None:
    # GIVEN a ground station listening on the GCS port
    swarm, off, port = swarm_id("gcs"), free_port_offset(), free_udp_port()
    reader = asyncio.create_task(asyncio.to_thread(_read_gcs, port, 8.0))
    await asyncio.sleep(0.2)
    # WHEN the bridge runs (GCS stream to that port)
    proc = start_module("sim_bridge", "--scenario", "default", "--swarm", swarm, "--router", router_ep, "--insecure",
                        "--port-offset", str(off), "--gcs-port", str(port), "--clock", "realtime",
                        "--start-timeout", "0", "--duration", "60", ready="BRIDGE READY", timeout_s=20)
    try:
        seen = await reader
    finally:
        proc.close()
    # THEN every vehicle shows up with its own system id, as a fixed-wing from component 1
    for k in UAVS:
        for t in ("HEARTBEAT", "GLOBAL_POSITION_INT", "ATTITUDE", "SYS_STATUS", "GPS_RAW_INT"):
            assert (t, k) in seen, f"no {t} from system {k}: {sorted(seen)}"
        hb = seen[("HEARTBEAT", k)]
        assert hb.type == codec.mavlink2.MAV_TYPE_FIXED_WING and hb.get_srcComponent() == 1
        assert codec.sensor_bits_consistent(seen[("SYS_STATUS", k)])
        gp = seen[("GLOBAL_POSITION_INT", k)]
        assert abs(gp.relative_alt / 1000.0 - 600.0) < 50.0
        assert abs(gp.lat * 1e-7 - 47.397742) < 0.1


async def test_sigterm_exits_0_and_leaves_readable_files(router_ep: str, tmp_path: Path) -> None:
    # GIVEN a realtime bridge writing to --out
    swarm, off = swarm_id("term"), free_port_offset()
    with bridge(router_ep, swarm, off, "--clock", "realtime", "--duration", "60", "--start-timeout", "0",
                "--out", str(tmp_path)) as proc:
        await asyncio.sleep(1.5)
        # WHEN it gets SIGTERM
        proc.signal(signal.SIGTERM)
        rc = await wait_exit(proc, 10)
    # THEN it exits 0 and truth.csv, obstacles.csv and bridge.json are complete and readable
    assert rc == 0
    with (tmp_path / "truth.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["t_s", "uav_id", "x_m", "y_m", "h_m", "vx_mps", "vy_mps", "vh_mps",
                             "heading_deg", "airspeed_mps"]
    assert {r["uav_id"] for r in rows} == {"1", "2", "3"}
    assert len(rows) >= 3 * 15  # ~20 Hz for > 1 s
    assert abs(float(rows[0]["t_s"]) - time.time()) < 60  # realtime stamps: the wall clock
    with (tmp_path / "obstacles.csv").open(newline="") as f:
        assert {r["oid"] for r in csv.DictReader(f)} == {"crosser"}
    s = read_json(tmp_path / "bridge.json")
    assert s["clock"] == "realtime" and s["ticks"] > 50
