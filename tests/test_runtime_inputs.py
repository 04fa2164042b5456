"""What a real `zenflock up` run does with bad input on its public interfaces, and what it
shows on its MAVLink ones.

- Bad Zenoh input: a test peer joins the run's mesh and publishes garbage, truncated JSON,
  valid messages of another type, NaN and impostor states on every key the agents
  subscribe to, and sends the same as queries to the command queryables. The agents must
  drop and count every one (their `status` replies and final reports), and fly on.
- MAVLink: a standard ground station (pymavlink `udpin`) on the GCS port sees every
  vehicle; the agents' tlogs read back with pymavlink.

Each run has its own router port and MAVLink port offset (tests/helpers_up.py);
every process is stopped in `finally`.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pytest

from tests.helpers_procs import free_port_offset, wait_until
from tests.helpers_up import LEADER, SWARM, UAVS, assert_clean_exit, read_truth, zenflock_up
from zenflock import keys
from zenflock import messages as msgs
from zenflock.errors import SchemaError
from zenflock.net import ZenohNode, peer_settings

FAKE_ID = 77  # a valid UAV id that is not in the scenario
FAKE_OID = "junk"
NO_CONSOLIDATION = "_time=[..]"  # every agent answers cmd/formation and cmd/swarm on one key


def _state(uav_id: int, stamp_s: float) -> msgs.State:
    return msgs.State(uav_id=uav_id, role="follower", stamp_s=stamp_s, x_m=0.0, y_m=0.0, h_m=600.0,
                      vx_mps=0.0, vy_mps=56.0, vh_mps=0.0, heading_deg=0.0, airspeed_mps=56.0, valid=True,
                      cov_diag=(1.0,) * 7)


def _with_nan(msg: msgs.Message, field_name: str) -> bytes:
    """A message's JSON with one numeric member replaced by the (non-JSON) literal NaN,
    as Python's json.dumps writes it."""
    text = msgs.encode(msg).decode()
    marker = f'"{field_name}":'
    start = text.index(marker) + len(marker)
    end = min(i for i in (text.find(",", start), text.find("}", start)) if i >= 0)
    out = text[:start] + "NaN" + text[end:]
    assert "NaN" in out
    return out.encode()


GARBAGE = b"\x00\xff\xfe not json at all \x80"


def _truncated(msg: msgs.Message) -> bytes:
    raw = msgs.encode(msg)
    return raw[: len(raw) // 2]


def bad_state_payloads(stamp_s: float, key_id: int) -> dict[str, bytes]:
    """Malformed payloads for a `uav/<key_id>/state` key (each must be dropped as malformed)."""
    good = _state(key_id, stamp_s)
    truth = msgs.Truth(uav_id=key_id, stamp_s=stamp_s, x_m=0.0, y_m=0.0, h_m=600.0, vx_mps=0.0, vy_mps=56.0,
                       vh_mps=0.0, heading_deg=0.0, airspeed_mps=56.0, flight_path_deg=0.0)
    return {"empty": b"", "garbage": GARBAGE, "truncated": _truncated(good), "wrong_schema": msgs.encode(truth),
            "nan": _with_nan(good, "x_m")}


def bad_obstacle_payloads(stamp_s: float) -> dict[str, bytes]:
    ob = msgs.ObstacleMsg(oid=FAKE_OID, stamp_s=stamp_s, x_m=0.0, y_m=300.0, vx_mps=0.0, vy_mps=0.0,
                          radius_m=15.0, base_m=590.0, height_m=60.0)
    return {"empty": b"", "garbage": GARBAGE, "truncated": _truncated(ob),
            "wrong_schema": msgs.encode(_state(2, stamp_s)), "nan": _with_nan(ob, "y_m")}


def bad_command_payloads(kind: str, seq: int) -> dict[str, tuple[bytes, str]]:
    """(payload, text the refusal must contain) for a command queryable. The wrong-schema
    payloads are valid commands of another kind that would change the flight if executed."""
    now = time.time()
    leader = msgs.LeaderCommand(seq=seq, stamp_s=now, sender="test", altitude_m=700.0)
    formation = msgs.FormationCommand(seq=seq + 1, stamp_s=now, sender="test", shape="triangle", spacing_m=40.0)
    swarm = msgs.SwarmCommand(seq=seq + 2, stamp_s=now, sender="test", action="rtl")
    own, other, nan_field = {
        "leader": (leader, swarm, "altitude_m"),
        "formation": (formation, leader, "spacing_m"),
        "swarm": (swarm, formation, "stamp_s"),
    }[kind]
    return {"empty": (b"", "malformed"), "garbage": (GARBAGE, "malformed"), "truncated": (_truncated(own), "malformed"),
            "wrong_schema": (msgs.encode(other), "schema"), "nan": (_with_nan(own, nan_field), nan_field)}


_PUBLISHERS: dict[tuple[int, str], object] = {}


def put(node: ZenohNode, key: str, payload: bytes) -> None:
    """Publish with congestion control BLOCK: zenoh's default (DROP) may drop a burst of
    samples at the sender, which would make the exact counts below flaky."""
    pub = _PUBLISHERS.get((id(node), key))
    if pub is None:
        pub = _PUBLISHERS[(id(node), key)] = node.publisher(key, congestion="block", express=False)
    pub.put(payload)  # type: ignore[attr-defined]


async def query_status(node: ZenohNode) -> dict[int, msgs.Status]:
    out: dict[int, msgs.Status] = {}
    for k in UAVS:
        replies = await node.get(keys.status(SWARM, k), timeout_s=2.0)
        assert len(replies) == 1 and replies[0].ok, (k, replies)
        st = msgs.decode(replies[0].payload, msgs.Status)
        assert isinstance(st, msgs.Status)
        out[k] = st
    return out


def delta(after: Mapping[str, int], before: Mapping[str, int]) -> dict[str, int]:
    return {k: v - before.get(k, 0) for k, v in after.items() if v - before.get(k, 0)}


# ---------------------------------------------------------------------- 5. bad input


@pytest.mark.timeout(90)
async def test_agents_drop_and_count_bad_input_and_fly_on(tmp_path: Path) -> None:
    """Defence in depth: the agents' own checks, with the access control out of the way.

    GIVEN a realtime run of the default scenario with --insecure (no TLS, no access
    control: in a secure run this peer could not even join, tests/test_security_runtime.py)
    and a test Zenoh peer in its mesh
    WHEN the peer publishes garbage, truncated JSON, another message type and NaN on
    uav/77/state, uav/2/state and sim/obstacle/junk, impostor states (uav_id not the
    key's), a state of a UAV not in the scenario, and sends the same kinds of payload as
    queries to cmd/leader, cmd/formation and cmd/swarm
    THEN every query is refused with a reason, every agent counts every bad input by
    reason in its status, and the swarm flies on: truth advancing, formation mode, no
    contact, every process exits 0."""
    duration_s = 18.0
    async with zenflock_up(tmp_path / "bad", clock="realtime", duration_s=duration_s, port_offset=free_port_offset(),
                           insecure=True) as run:
        await run.wait_ready()
        async with ZenohNode(peer_settings(connect=[run.router]), name="intruder") as node:
            states = node.subscribe(keys.all_states(SWARM), maxsize=4096)
            truth_sub = node.subscribe(keys.all_truth(SWARM), maxsize=4096)
            latest: dict[int, msgs.Truth] = {}
            seen_states: set[int] = set()

            async def pump() -> None:
                async for s in truth_sub:
                    tr = msgs.decode(s.payload, msgs.Truth)
                    assert isinstance(tr, msgs.Truth)
                    latest[tr.uav_id] = tr

            own_states: dict[int, msgs.State] = {}

            async def pump_states() -> None:
                async for s in states:  # also this peer's own bad puts: keep the agents' states only
                    with contextlib.suppress(SchemaError):
                        st = msgs.decode(s.payload, msgs.State)
                        uid = keys.uav_id_from_key(s.key)
                        if isinstance(st, msgs.State) and st.uav_id == uid and uid in UAVS:
                            seen_states.add(uid)
                            own_states[uid] = st

            tasks = [asyncio.create_task(pump()), asyncio.create_task(pump_states())]
            try:
                # direct links to every agent: their states reach this peer
                await wait_until(lambda: seen_states >= set(UAVS) and set(latest) >= set(UAVS), 15,
                                 "states and truth of every UAV at the test peer")
                await asyncio.sleep(0.5)
                before = await query_status(node)
                assert all(st.mode == "formation" for st in before.values())
                t_before = {k: latest[k] for k in UAVS}
                stamp = t_before[LEADER].stamp_s

                # WHEN: bad samples on every subscribed key
                n_state_bad = 0
                for key_id in (FAKE_ID, 2):
                    for payload in bad_state_payloads(stamp, key_id).values():
                        put(node, keys.state(SWARM, key_id), payload)
                        n_state_bad += 1
                put(node, keys.state(SWARM, FAKE_ID), msgs.encode(_state(2, stamp)))  # impostor of UAV 2
                put(node, keys.state(SWARM, 2), msgs.encode(_state(3, stamp)))  # UAV 3 on UAV 2's key
                put(node, keys.state(SWARM, FAKE_ID), msgs.encode(_state(FAKE_ID, stamp)))  # not in the scenario
                n_obstacle_bad = 0
                for payload in bad_obstacle_payloads(stamp).values():
                    put(node, keys.sim_obstacle(SWARM, FAKE_OID), payload)
                    n_obstacle_bad += 1
                # an obstacle whose oid is not its key's (far away: harmless if taken)
                ghost = msgs.ObstacleMsg(oid="ghost", stamp_s=stamp, x_m=-50_000.0, y_m=0.0, vx_mps=0.0,
                                         vy_mps=0.0, radius_m=15.0, base_m=590.0, height_m=60.0)
                put(node, keys.sim_obstacle(SWARM, FAKE_OID), msgs.encode(ghost))

                # WHEN: bad queries to every command queryable
                seq = int(time.time() * 1e3)
                answered: dict[str, set[int]] = {}
                n_cmd = {k: 0 for k in UAVS}
                for kind, key, expect in (("leader", keys.cmd_leader(SWARM), {LEADER}),
                                          ("formation", keys.cmd_formation(SWARM), set(UAVS)),
                                          ("swarm", keys.cmd_swarm(SWARM), set(UAVS))):
                    for what, (payload, must_say) in bad_command_payloads(kind, seq).items():
                        seq += 10
                        replies = await node.get(f"{key}?{NO_CONSOLIDATION}", payload, timeout_s=3.0)
                        assert all(r.ok for r in replies), (kind, what, replies)
                        reps = [msgs.decode(r.payload, msgs.CommandReply) for r in replies]
                        assert {r.uav_id for r in reps} == expect, (kind, what, reps)
                        for r in reps:
                            assert isinstance(r, msgs.CommandReply)
                            assert r.accepted is False and must_say in r.reason, (kind, what, r)
                            n_cmd[r.uav_id] += 1
                        answered[f"{kind}/{what}"] = {r.uav_id for r in reps}

                # THEN: counted by reason, in every agent's status
                await asyncio.sleep(1.0)
                after = await query_status(node)
                got: dict[int, dict[str, dict[str, int]]] = {}
                mismatches: dict[int, int] = {}
                obstacle_counted: dict[int, int] = {}
                for k in UAVS:
                    d_drop = delta(after[k].dropped, before[k].dropped)
                    d_rej = delta(after[k].rejected, before[k].rejected)
                    got[k] = {"dropped": d_drop, "rejected": d_rej}
                    assert d_drop.get("state_malformed") == n_state_bad, (k, got[k])
                    assert d_drop.get("obstacle_malformed") == n_obstacle_bad, (k, got[k])
                    obstacle_counted[k] = sum(v for c in (d_drop, d_rej) for r, v in c.items() if "obstacle" in r)
                    assert d_rej.get("state_unknown_uav") == 1, (k, got[k])
                    # two impostor states: on uav/77/state claiming UAV 2, and on UAV 2's own key
                    # claiming UAV 3; UAV 2's own count is checked at the very end
                    mismatches[k] = d_rej.get("state_id_mismatch", 0)
                    if k != 2:
                        assert mismatches[k] == 2, (k, got[k])
                    n_kinds = len(bad_command_payloads("leader", 0))
                    assert n_cmd[k] == (3 if k == LEADER else 2) * n_kinds, (k, n_cmd)
                    assert d_rej.get("command_malformed") == n_cmd[k], (k, got[k])
                    # nothing else was touched by the bad input
                    assert set(d_drop) - {"state_malformed", "state_invalid_flag"} <= {"obstacle_malformed"} | {
                        r for r in d_drop if "obstacle" in r}, (k, got[k])
                    assert set(d_rej) <= {"state_unknown_uav", "state_id_mismatch", "command_malformed"} | {
                        r for r in d_rej if "obstacle" in r}, (k, got[k])
                    assert after[k].mode == "formation" and after[k].leader_id == LEADER, after[k]
                    assert after[k].links.autopilot and after[k].links.mesh, after[k]
                print(f"counted by the agents: {got}")

                # THEN: the swarm flies on (truth advances at ~56 m/s, formation kept)
                await asyncio.sleep(2.0)
                for k in UAVS:
                    a, b = t_before[k], latest[k]
                    assert b.stamp_s - a.stamp_s > 2.5, (k, a.stamp_s, b.stamp_s)
                    v = (b.y_m - a.y_m) / (b.stamp_s - a.stamp_s)
                    assert 50.0 < v < 62.0, (k, v)
                    assert abs(b.h_m - 600.0) < 2.0 and abs(b.airspeed_mps - 56.0) < 2.0, b
                    st = own_states[k]  # the agents' estimates stay valid and current
                    assert st.valid and st.stamp_s > stamp + 2.5 and abs(st.h_m - 600.0) < 3.0, st
                assert run.proc.returncode is None
            finally:
                for t in tasks:
                    t.cancel()
                await asyncio.gather(*tasks, return_exceptions=True)
        rc = await run.wait_exit(duration_s + 30)
        s = assert_clean_exit(run, rc)
    assert s["contacts"] == 0 and s["min_distance_m"] > 5.0
    # the final reports hold the same counts
    for k in UAVS:
        a = run.agent(k)
        assert a["dropped"].get("state_malformed", 0) >= n_state_bad
        assert a["dropped"].get("obstacle_malformed", 0) >= n_obstacle_bad
        assert a["rejected"].get("command_malformed", 0) == n_cmd[k]
        assert a["counters"]["rejected_measurements"] == 0
    truth = read_truth(run.out / "truth.csv")
    assert max(truth) > duration_s - 1.0
    # A state on UAV 2's own key that claims to be UAV 3 is an impostor; UAV 2 drops it
    # silently (onboard/agent.py skips its own key before the uav_id check), so the one
    # agent that knows for sure the sample is not its own does not count it.
    problems = []
    if mismatches[2] != 2:
        problems.append(f"UAV 2 counted {mismatches[2]} of the 2 impostor states (the one on its own key not)")
    # An obstacle on sim/obstacle/junk whose payload says oid "ghost": the key and the
    # payload disagree, as with a state's uav_id; it must be refused and counted, not stored
    # under the payload's oid (where a later delete on its key would never remove it).
    if any(obstacle_counted[k] != n_obstacle_bad + 1 for k in UAVS):
        problems.append(f"obstacle inputs counted {obstacle_counted}, sent {n_obstacle_bad + 1} bad "
                        "(the one whose oid is not its key's was taken)")
    assert not problems, "; ".join(problems)


# ---------------------------------------------------------------------- 6. MAVLink


def _listen_gcs(port: int, stop: threading.Event, seen: dict[tuple[str, int], Any]) -> None:
    """pymavlink as a ground station on udpin:127.0.0.1:port until stop is set."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    try:
        while not stop.is_set():
            m = conn.recv_match(blocking=True, timeout=0.2)
            if m is not None and m.get_type() != "BAD_DATA":
                seen.setdefault((m.get_type(), m.get_srcSystem()), m)
    finally:
        conn.close()


def _read_tlog(path: Path) -> list[Any]:
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path))
    out = []
    try:
        while True:
            m = conn.recv_match()
            if m is None:
                return out
            if m.get_type() != "BAD_DATA":
                out.append(m)
    finally:
        conn.close()


@pytest.mark.timeout(90)
async def test_gcs_stream_shows_every_vehicle_and_tlogs_read_back(tmp_path: Path) -> None:
    """GIVEN a pymavlink ground station on udpin:127.0.0.1:(14550 + port offset)
    WHEN `zenflock up` runs the default scenario (lockstep, 10 s)
    THEN it sees a HEARTBEAT (fixed-wing, component 1) and a GLOBAL_POSITION_INT of every
    vehicle; after the run each agent's tlog reads back with pymavlink and holds the
    agent's acceleration setpoints and the bridge's HIL_GPS."""
    from pymavlink.dialects.v20 import common as mav

    offset = free_port_offset()
    gcs_port = 14550 + offset
    stop = threading.Event()
    seen: dict[tuple[str, int], Any] = {}
    listener = asyncio.create_task(asyncio.to_thread(_listen_gcs, gcs_port, stop, seen))
    duration_s = 10.0
    try:
        await asyncio.sleep(0.3)
        async with zenflock_up(tmp_path / "mav", clock="lockstep", duration_s=duration_s, port_offset=offset) as run:
            want = {(t, k) for t in ("HEARTBEAT", "GLOBAL_POSITION_INT") for k in UAVS}
            await wait_until(lambda: want <= seen.keys(), 40, f"GCS stream of every vehicle (seen {sorted(seen)})")
            rc = await run.wait_exit(60)
            assert_clean_exit(run, rc)
    finally:
        stop.set()
        await asyncio.wait_for(listener, 5.0)
    for k in UAVS:
        hb = seen[("HEARTBEAT", k)]
        assert hb.type == mav.MAV_TYPE_FIXED_WING and hb.get_srcComponent() == 1, hb
        assert hb.autopilot != mav.MAV_AUTOPILOT_INVALID
        gp = seen[("GLOBAL_POSITION_INT", k)]
        assert gp.get_srcComponent() == 1
        assert abs(gp.relative_alt / 1000.0 - 600.0) < 20.0, gp
        assert gp.lat != 0 and gp.lon != 0
    ticks = round(duration_s * 50)
    accel_only = 1 | 2 | 4 | 8 | 16 | 32 | 1024 | 2048  # position, velocity, yaw, yaw rate masked
    for k in UAVS:
        path = run.out / f"uav{k}.tlog"
        assert path.stat().st_size > 0
        msgs_k = _read_tlog(path)
        sps = [m for m in msgs_k if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
        gps = [m for m in msgs_k if m.get_type() == "HIL_GPS"]
        assert sps and gps, (k, sorted({m.get_type() for m in msgs_k}))
        assert all(m.get_srcSystem() == k and m.get_srcComponent() == 191 for m in sps)
        assert all(m.target_system == k and m.target_component == 1 for m in sps)
        assert all(m.type_mask & accel_only == accel_only and m.type_mask & (64 | 128 | 256) == 0 for m in sps), \
            {m.type_mask for m in sps}
        assert len(sps) == ticks, (k, len(sps))  # one setpoint per lockstep tick
        assert all(m.get_srcSystem() == k and m.get_srcComponent() == 1 for m in gps)
        assert len(gps) >= duration_s * 5
        assert all(abs(m.alt / 1000.0 - gps[0].alt / 1000.0) < 50.0 for m in gps)
        print(f"uav{k}.tlog: {len(msgs_k)} messages, {len(sps)} setpoints, {len(gps)} HIL_GPS")
