"""Runtime faults on a real swarm: router, recorder, bridge and three agent processes of the
default scenario (leader 1, followers 2 and 3, triangle of side 10 m at 600 m, 56 m/s) in
the realtime clock, started by `zenflock.launch.Run`, observed by a real `GroundStation`
client (and, while the router is down, by a Zenoh peer of the mesh).

Faults: SIGKILL of a follower and its restart, SIGKILL of the leader (succession), SIGSTOP
of a follower with a 1 s lease, SIGKILL of the router and a new router on its endpoint.
Figures are printed (`pytest -s`). Every process is stopped at the end, also on failure;
each test has its own router endpoint and MAVLink port offset.

Frame: local ENU metres; slots are those of `onboard.core.horizontal.slot_offsets` (after a
succession: the agents' least-travel plan, `onboard.core.slots`) around
the leader's true position and course; times are wall-clock / monotonic seconds.
"""

from __future__ import annotations

import asyncio
import json
import math
import signal
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ground_station.client import GroundStation
from onboard.core.types import KinematicState
from tests.helpers_procs import free_port_offset
from tests.runtime_fixtures import (
    TruthMonitor,
    argv_of,
    kill_group,
    live_run,
    log_times,
    respawn_agent,
    restart_router,
    slot_errors_m,
    slots_after,
    stop_clean,
    up_options,
    wait_log,
    wait_until,
    watch,
)
from zenflock import keys
from zenflock import messages as msgs
from zenflock.config import load_scenario
from zenflock.launch import Run
from zenflock.net import ZenohNode
from zenflock.security import pki

pytestmark = pytest.mark.timeout(90)

SC = load_scenario("default")
IDS = tuple(SC.uav_ids)
CONTACT_M = SC.safety.contact_radius_m
SHAPE, SPACING_M = SC.formation.shape, SC.formation.spacing_m
MAX_AGE_S = SC.neighbour_max_age_s
#: "Below a few metres": a follower counts as in its slot within this distance (m).
SLOT_OK_M = 3.0
#: Wall seconds each test body may take (inside the pytest timeout).
BODY_TIMEOUT_S = 80.0


def monitor(gs: GroundStation) -> TruthMonitor:
    return TruthMonitor(gs.view, IDS, shape=SHAPE, spacing_m=SPACING_M)


async def settled(mon: TruthMonitor) -> None:
    """GIVEN part of every test: the triangle flies with both followers in their slots."""
    mon.mark(leader_id=SC.leader_id, followers=[u for u in IDS if u != SC.leader_id])
    t0 = time.monotonic()
    await mon.wait_slots(SLOT_OK_M, hold_s=1.0, timeout_s=15.0, what="triangle settled before the fault")
    print(f"\n[faults] formation settled {time.monotonic() - t0:.2f} s after the first states; "
          f"slot errors {fmt(mon.last_slot_err_m)} m")


def fmt(d: dict[Any, float]) -> str:
    return "{" + ", ".join(f"{k}: {v:.2f}" for k, v in sorted(d.items())) + "}"


async def first_times(conds: dict[str, Callable[[], bool]], *, timeout_s: float,
                      extra: dict[str, Awaitable[float]] | None = None) -> dict[str, float]:
    """Monotonic time each condition first held (polled every 5 ms), and the results of
    `extra` awaitables, all at once; AssertionError naming what never held."""
    seen: dict[str, float] = {}
    deadline = time.monotonic() + timeout_s

    async def poll() -> None:
        while len(seen) < len(conds):
            now = time.monotonic()
            for name, pred in conds.items():
                if name not in seen and pred():
                    seen[name] = now
            if now > deadline:
                missing = sorted(set(conds) - set(seen))
                raise AssertionError(f"not within {timeout_s:g} s: {missing}")
            await asyncio.sleep(0.005)

    names = list((extra or {}).keys())
    results = await asyncio.gather(poll(), *(extra or {}).values())
    seen.update(dict(zip(names, results[1:], strict=True)))
    return seen


async def status_until(gs: GroundStation, pred: Callable[[dict[int, msgs.Status]], bool], *,
                       timeout_s: float, what: str) -> tuple[float, dict[int, msgs.Status]]:
    """Query every agent's status queryable until pred(replies); (monotonic time, replies)."""
    deadline = time.monotonic() + timeout_s
    while True:
        replies = await gs.query_status(timeout_s=0.3)
        if pred(replies):
            return time.monotonic(), replies
        if time.monotonic() > deadline:
            raise AssertionError(f"status never showed {what} within {timeout_s:g} s: "
                                 f"{ {u: dict(s.neighbour_ages_s) for u, s in replies.items()} }")
        await asyncio.sleep(0.01)


def agent_log(run: Run, uav_id: int) -> Path:
    return run.logs / f"agent{uav_id}.log"


def fresh_states(gs: GroundStation, ids: tuple[int, ...], *, since: float) -> bool:
    return all(u in gs.view.uavs and (gs.view.uavs[u].state_rx or -math.inf) > since for u in ids)


# ---------------------------------------------------------------------- 1. follower SIGKILL

async def test_follower_sigkill_is_seen_gone_within_1s_others_fly_on_and_restart_rejoins(tmp_path: Path) -> None:
    """GIVEN the default triangle flying in realtime, watched by a ground station
    WHEN follower 3's agent is SIGKILLed, and later started again with the same arguments
    THEN the ground station (liveliness) and agents 1 and 2 (their log's liveliness event,
    their status queryable's neighbour table) see it gone within 1 s of the kill; while it
    is gone 1 and 2 keep publishing and flying, follower 2 keeps its slot and no pair
    comes within the contact radius; the restarted agent is seen alive again and flies
    back into its slot (< 3 m) within 15 s of being ready."""
    async def body() -> None:
        opts = up_options(tmp_path, port_offset=free_port_offset(), duration_s=70.0)
        async with live_run(opts) as run, watch(run) as gs:
            with monitor(gs) as mon:
                await settled(mon)
                _, st = await status_until(gs, lambda r: all(3 in r[u].neighbour_ages_s for u in (1, 2) if u in r)
                                           and {1, 2} <= set(r), timeout_s=5.0, what="3 in the neighbour tables")
                argv = argv_of(run.children["agent3"])

                # WHEN: SIGKILL follower 3
                wall_kill, t_kill = time.time(), time.monotonic()
                kill_group(run.children["agent3"].proc.pid)
                mon.mark(leader_id=1, followers=(2,))
                seen = await first_times(
                    {"gcs_liveliness": lambda: gs.view.uavs[3].alive is False},
                    timeout_s=3.0,
                    extra={
                        "status_1_and_2": _status_time(gs, lambda r: {1, 2} <= set(r) and all(
                            3 not in r[u].neighbour_ages_s for u in (1, 2))),
                    })
                await asyncio.wait_for(run.children["agent3"].proc.wait(), 5.0)
                log_s = {u: await wait_log(agent_log(run, u), "UAV 3 lost (liveliness)", after_wall_s=wall_kill,
                                           timeout_s=3.0) - wall_kill for u in (1, 2)}
                gcs_s = seen["gcs_liveliness"] - t_kill
                status_s = seen["status_1_and_2"] - t_kill
                print(f"[faults] follower SIGKILL: gone at the ground station after {gcs_s * 1e3:.1f} ms, "
                      f"in agents' logs after {fmt({u: v * 1e3 for u, v in log_s.items()})} ms, "
                      f"out of 1 and 2's status neighbour tables after {status_s * 1e3:.1f} ms")
                assert gcs_s < 1.0
                assert all(v < 1.0 for v in log_s.values()), log_s
                assert status_s < 1.0

                # THEN, while it is gone: 1 and 2 fly on, 2 in its slot, no contact
                gone_from = time.monotonic()
                await asyncio.sleep(4.0)
                now = time.monotonic()
                v = gs.view
                ages = {u: now - (v.uavs[u].state_rx or -math.inf) for u in (1, 2)}
                print(f"[faults] 4 s without 3: min 3D distance {mon.min_dist_m:.2f} m over {mon.samples} truth "
                      f"samples, max slot error of 2 {mon.max_slot_err_m.get(2, math.nan):.2f} m, "
                      f"state ages of 1/2 {fmt(ages)} s, airspeeds "
                      f"{fmt({u: v.uavs[u].truth.airspeed_mps for u in (1, 2)})} m/s")  # type: ignore[union-attr]
                assert mon.samples >= 40, "truth stopped while 3 was gone"
                assert mon.min_dist_m > CONTACT_M
                assert mon.max_slot_err_m[2] < SLOT_OK_M
                assert all(a < 0.5 for a in ages.values()), ages
                assert v.uavs[1].alive and v.uavs[2].alive
                for u in (1, 2):
                    t = v.uavs[u].truth
                    assert t is not None and abs(t.airspeed_mps - 56.0) < 5.0 and abs(t.h_m - 600.0) < 10.0
                _, st = await status_until(gs, lambda r: {1, 2} <= set(r), timeout_s=3.0, what="1 and 2 answering")
                assert st[1].leader_id == 1 and st[2].leader_id == 1

                # WHEN: start agent 3 again with the same arguments
                t_restart = time.monotonic()
                await respawn_agent(run, 3, argv)
                t_ready = time.monotonic()
                t_alive = await wait_until(lambda: gs.view.uavs[3].alive is True, 5.0, "3 alive again")
                mon.mark(leader_id=1, followers=(2, 3))
                in_slot = await mon.wait_slots(SLOT_OK_M, hold_s=1.0, timeout_s=15.0, what="3 back in its slot")
                _, st = await status_until(gs, lambda r: set(IDS) <= set(r) and all(
                    3 in r[u].neighbour_ages_s and r[u].neighbour_ages_s[3] < MAX_AGE_S for u in (1, 2)),
                    timeout_s=3.0, what="3 fresh in 1 and 2's tables")
                print(f"[faults] restart: agent 3 ready {t_ready - t_restart:.2f} s after the spawn, alive at the "
                      f"ground station {t_alive - t_ready:.3f} s after ready, in its slot (< {SLOT_OK_M} m for 1 s) "
                      f"{max(0.0, in_slot - t_ready):.2f} s after ready; max slot errors since "
                      f"{fmt(mon.max_slot_err_m)} m, min 3D distance {mon.min_dist_m:.2f} m; "
                      f"3's age in 1/2 {fmt({u: st[u].neighbour_ages_s[3] for u in (1, 2)})} s; "
                      f"gone for {t_restart - gone_from:.1f} s in all")
                assert mon.min_dist_m > CONTACT_M
                assert st[3].leader_id == 1 and st[3].role == "follower"

    await asyncio.wait_for(body(), BODY_TIMEOUT_S)


async def _status_time(gs: GroundStation, pred: Callable[[dict[int, msgs.Status]], bool],
                       timeout_s: float = 3.0) -> float:
    t, _ = await status_until(gs, pred, timeout_s=timeout_s, what="the expected neighbour tables")
    return t


# ---------------------------------------------------------------------- 2. leader SIGKILL

async def test_leader_sigkill_lowest_live_follower_leads_within_2s_and_formation_reforms(tmp_path: Path) -> None:
    """GIVEN the default triangle flying in realtime, watched by a ground station
    WHEN the leader's agent (UAV 1) is SIGKILLed
    THEN within 2 s the ground station's view names UAV 2 (the lowest live follower id) as
    leader, from its LeaderAnnouncement and its State role; 2 and 3 both report leader 2
    in their status, 2 answers cmd/leader; the formation re-forms around 2: follower 3
    is re-slotted as the only follower (right slot of the V) and gets there (< 3 m)
    within 15 s, with no pair (the dead leader, held by its autopilot, included) within
    the contact radius; UAV 1 stays out of the survivors' neighbour tables."""
    async def body() -> None:
        opts = up_options(tmp_path, port_offset=free_port_offset(), duration_s=60.0)
        async with live_run(opts) as run, watch(run) as gs:
            with monitor(gs) as mon:
                await settled(mon)
                assert gs.view.leader_id() == 1
                before = mon.last_slot_err_m

                wall_kill, t_kill = time.time(), time.monotonic()
                kill_group(run.children["agent1"].proc.pid)
                # 3 (10 m left of 2) takes 2's left slot: least travel (onboard.core.slots)
                mon.mark(leader_id=2, followers=(3,),
                         slots=slots_after([(1, (2, 3)), (2, (3,))], spacing_m=SC.formation.spacing_m))
                v = gs.view
                seen = await first_times({
                    "gcs_liveliness": lambda: v.uavs[1].alive is False,
                    "view_leader_2": lambda: v.leader_id() == 2,
                    "announcement": lambda: v.uavs[2].announcement is not None,
                    "state_role": lambda: v.uavs[2].state is not None and v.uavs[2].state.role == "leader",
                }, timeout_s=5.0)
                log_s = {u: await wait_log(agent_log(run, u), "UAV 2 leads now", after_wall_s=wall_kill,
                                           timeout_s=3.0) - wall_kill for u in (2, 3)}
                rel = {k: t - t_kill for k, t in seen.items()}
                ann = v.uavs[2].announcement
                print(f"[faults] leader SIGKILL: {fmt({k: x * 1e3 for k, x in rel.items()})} ms after the kill; "
                      f"succession in agents' logs after {fmt({u: x * 1e3 for u, x in log_s.items()})} ms; "
                      f"announcement {ann}")
                assert rel["view_leader_2"] < 2.0
                assert ann is not None and ann.leader_id == 2 and ann.previous_leader_id == 1
                _, st = await status_until(gs, lambda r: {2, 3} <= set(r) and r[2].leader_id == 2
                                           and r[3].leader_id == 2, timeout_s=3.0, what="leader 2 in 2 and 3")
                assert st[2].role == "leader" and st[3].role == "follower"
                replies = await gs.leader(altitude_m=600.0)
                assert [r.uav_id for r in replies] == [2], replies

                in_slot = await mon.wait_slots(SLOT_OK_M, hold_s=1.0, timeout_s=15.0,
                                               what="3 in its new slot around leader 2")
                print(f"[faults] re-formed: 3 within {SLOT_OK_M} m of its new slot (left of 2) for 1 s "
                      f"{in_slot - t_kill:.2f} s after the kill (slot errors before the kill {fmt(before)} m, "
                      f"max while re-forming {fmt(mon.max_slot_err_m)} m); min 3D distance (1 included) "
                      f"{mon.min_dist_m:.2f} m over {mon.samples} truth samples")
                assert mon.min_dist_m > CONTACT_M
                _, st = await status_until(gs, lambda r: {2, 3} <= set(r), timeout_s=3.0, what="2 and 3 answering")
                tables = {u: dict(st[u].neighbour_ages_s) for u in (2, 3)}
                print(f"[faults] neighbour tables after the succession: {tables}")
                assert all(1 not in t for t in tables.values()), f"dead leader back in a neighbour table: {tables}"
                assert st[2].leader_id == 2 and st[3].leader_id == 2

    await asyncio.wait_for(body(), BODY_TIMEOUT_S)


# ---------------------------------------------------------------------- 3. follower SIGSTOP

LEASE_S = 1.0


async def test_follower_sigstop_with_short_lease_is_seen_gone_within_2_leases(tmp_path: Path) -> None:
    """GIVEN the default triangle flying in realtime with every agent announcing a 1 s
    Zenoh lease (--lease 1.0), watched by a ground station
    WHEN follower 3's agent is SIGSTOPped (silent, its links open)
    THEN the ground station and agents 1 and 2 see it gone within 2 x lease, and no pair
    comes within the contact radius while it is frozen (its autopilot holds); after
    SIGCONT it stops cleanly on SIGINT (exit code 0, report written)."""
    async def body() -> None:
        opts = up_options(tmp_path, port_offset=free_port_offset(), duration_s=60.0,
                          extra_agent_args=("--lease", str(LEASE_S)))
        async with live_run(opts) as run, watch(run) as gs:
            with monitor(gs) as mon:
                await settled(mon)
                agent3 = run.children["agent3"]
                wall_stop, t_stop = time.time(), time.monotonic()
                kill_group(agent3.proc.pid, signal.SIGSTOP)
                mon.mark(leader_id=1, followers=(2,))
                try:
                    seen = await first_times(
                        {"gcs_liveliness": lambda: gs.view.uavs[3].alive is False},
                        timeout_s=4.0 * LEASE_S,
                        extra={"status_1_and_2": _status_time(gs, lambda r: {1, 2} <= set(r) and all(
                            3 not in r[u].neighbour_ages_s for u in (1, 2)), timeout_s=4.0 * LEASE_S)})
                    log_s = {u: await wait_log(agent_log(run, u), "UAV 3 lost (liveliness)", after_wall_s=wall_stop,
                                               timeout_s=3.0) - wall_stop for u in (1, 2)}
                    rel = {k: t - t_stop for k, t in seen.items()}
                    print(f"\n[faults] follower SIGSTOP, lease {LEASE_S:g} s: gone {fmt(rel)} s after the stop; "
                          f"in agents' logs after {fmt(log_s)} s")
                    assert rel["gcs_liveliness"] < 2.0 * LEASE_S
                    assert all(x < 2.0 * LEASE_S for x in log_s.values()), log_s
                    await asyncio.sleep(max(0.0, t_stop + 3.0 - time.monotonic()))
                    print(f"[faults] frozen 3 s: min 3D distance {mon.min_dist_m:.2f} m over {mon.samples} truth "
                          f"samples, max slot error of 2 {mon.max_slot_err_m.get(2, math.nan):.2f} m")
                    assert mon.min_dist_m > CONTACT_M
                finally:
                    kill_group(agent3.proc.pid, signal.SIGCONT)
                t_cont = time.monotonic()
                back: float | None = None
                try:
                    back = await wait_until(lambda: gs.view.uavs[3].alive is True, 6.0, "3 alive after SIGCONT") - t_cont
                except AssertionError:
                    back = None
                t0 = time.monotonic()
                rc = await stop_clean(agent3, grace_s=5.0)
                print(f"[faults] after SIGCONT: alive again at the ground station after "
                      f"{'never (6 s)' if back is None else f'{back:.3f} s'}; SIGINT -> exit code {rc} "
                      f"in {time.monotonic() - t0:.2f} s")
                assert rc == 0
                report = json.loads((tmp_path / "agent3.json").read_text())
                assert report["uav_id"] == 3

    await asyncio.wait_for(body(), BODY_TIMEOUT_S)


# ---------------------------------------------------------------------- 4. router SIGKILL

async def peer_status(node: ZenohNode, swarm: str) -> dict[int, msgs.Status]:
    replies = await node.get(f"{keys.all_status(swarm)}?_time=[..]", timeout_s=0.4)
    out: dict[int, msgs.Status] = {}
    for r in replies:
        if r.ok:
            st = msgs.decode(r.payload, msgs.Status)
            assert isinstance(st, msgs.Status)
            out[st.uav_id] = st
    return out


OUTAGE_S = 4.0


async def test_router_sigkill_mesh_keeps_flying_and_ground_station_reconnects(tmp_path: Path) -> None:
    """GIVEN the default triangle flying in realtime, a ground station (Zenoh client) and
    an observer that is a Zenoh peer of the mesh
    WHEN the router is SIGKILLed for 4 s, then a new router starts on the same endpoint
    THEN during the outage the agents still answer the observer's status queries over the
    direct mesh with every neighbour fresh (< neighbour_max_age_s), no agent reports a
    liveliness loss and UAV 1 still leads, the ground station receives nothing; once the
    new router is up the ground station gets fresh states of all three within 5 s; no
    agent excluded a stale neighbour state meanwhile; in the final reports each agent's
    states_received from each other one is >= 90 % of the sender's rate times the time
    both ran (the outage is about half of it); the bridge's truth.csv shows no contact and both
    followers within 3 m of their slots during the outage."""
    swarm = SC.swarm
    marks: dict[str, float] = {}

    async def body() -> None:
        opts = up_options(tmp_path, port_offset=free_port_offset(), duration_s=60.0)
        async with live_run(opts) as run, watch(run) as gs, \
                ZenohNode(run.security.peer(pki.OBSERVER, listen=["tls/127.0.0.1:0"], connect=[run.o.router]),
                          name="observer") as obs:
            with monitor(gs) as mon:
                await settled(mon)
            await wait_until(lambda: len(obs.info().peers) >= 4, 5.0, "observer linked to agents and bridge",
                             poll_s=0.05)
            pre = await peer_status(obs, swarm)
            assert set(pre) == set(IDS), pre

            marks["wall_kill"] = time.time()
            t_kill = time.monotonic()
            kill_group(run.children["router"].proc.pid)
            await asyncio.wait_for(run.children["router"].proc.wait(), 5.0)
            max_age = 0.0
            polls, answered = 0, 0
            leaders: set[int | None] = set()
            while time.monotonic() - t_kill < OUTAGE_S:
                st = await peer_status(obs, swarm)
                polls += 1
                answered += len(st) == len(IDS)
                for s in st.values():
                    leaders.add(s.leader_id)
                    if s.neighbour_ages_s:
                        max_age = max(max_age, *s.neighbour_ages_s.values())
                await asyncio.sleep(0.25)
            post = await peer_status(obs, swarm)
            stale = {u: post[u].dropped.get("neighbours_stale_excluded", 0) - pre[u].dropped.get(
                "neighbours_stale_excluded", 0) for u in IDS if u in post}
            gcs_last = {u: (gs.view.uavs[u].state_rx or -math.inf) - t_kill for u in IDS}
            lost_lines = {u: len(log_times(agent_log(run, u), "lost (liveliness)", after_wall_s=marks["wall_kill"]))
                          for u in IDS}
            print(f"\n[faults] router down {OUTAGE_S:g} s: {answered}/{polls} status polls over the mesh answered "
                  f"by all 3, max neighbour age {max_age * 1e3:.1f} ms, stale neighbour states excluded "
                  f"from the law meanwhile {stale}, leaders reported {leaders}, "
                  f"liveliness losses in agents' logs {lost_lines}, ground station's last state "
                  f"{fmt(gcs_last)} s after the kill")
            assert answered >= polls - 1 and polls >= 8
            assert max_age < MAX_AGE_S
            assert set(stale) == set(IDS) and all(n == 0 for n in stale.values()), stale
            assert leaders == {1}
            assert all(n == 0 for n in lost_lines.values()), lost_lines
            assert all(x < 0.5 for x in gcs_last.values()), "the ground station kept receiving without a router?"

            _, t_ready = await restart_router(run)
            marks["wall_ready"] = time.time()
            t_fresh = await wait_until(lambda: fresh_states(gs, IDS, since=t_ready), 10.0,
                                       "fresh states at the ground station after the new router")
            t_truth = await wait_until(lambda: all((gs.view.uavs[u].truth_rx or -math.inf) > t_ready for u in IDS),
                                       5.0, "fresh truth at the ground station")
            st = await gs.query_status(timeout_s=1.0)
            print(f"[faults] new router ready {t_ready - t_kill:.2f} s after the kill; ground station: fresh states "
                  f"of all 3 {(t_fresh - t_ready) * 1e3:.0f} ms and truth {(t_truth - t_ready) * 1e3:.0f} ms after "
                  f"ROUTER READY; status answered by {sorted(st)}")
            assert t_fresh - t_ready < 5.0
            assert set(st) == set(IDS)
            await asyncio.sleep(1.0)
        # the run is stopped: the agents' final reports and the bridge's truth.csv are written

    await asyncio.wait_for(body(), BODY_TIMEOUT_S)
    reps = {u: json.loads((tmp_path / f"agent{u}.json").read_text()) for u in IDS}
    # each agent started and stopped at its own time: expect the states sent while both ran
    life = {u: (log_times(tmp_path / "logs" / f"agent{u}.log", f"UAV {u} up:")[-1],
                log_times(tmp_path / "logs" / f"agent{u}.log", f"UAV {u} stopping")[-1]) for u in IDS}
    rate = {j: reps[j]["states_sent"] / (life[j][1] - life[j][0]) for j in IDS}  # the sender's actual rate
    expected = {(u, j): rate[j] * (min(life[u][1], life[j][1]) - max(life[u][0], life[j][0]))
                for u in IDS for j in IDS if j != u}
    ratios = {f"{u}<-{j}": reps[u]["states_received"][str(j)] / n for (u, j), n in expected.items()}
    t, dmin, slot = truth_window(tmp_path / "truth.csv", marks["wall_kill"], marks["wall_ready"])
    print(f"[faults] reports: states_received { {u: reps[u]['states_received'] for u in IDS} }, "
          f"states_sent { {u: reps[u]['states_sent'] for u in IDS} } (rates {fmt(rate)} Hz), received / expected "
          f"over the common life (~{min(n / rate[j] for (_, j), n in expected.items()):.1f} s, outage "
          f"{marks['wall_ready'] - marks['wall_kill']:.1f} s) "
          f"{fmt(ratios)}; truth.csv over the {t:.2f} s outage: min 3D distance {dmin:.2f} m, "
          f"max slot errors {fmt(slot)} m")
    assert all(r >= 0.9 for r in ratios.values()), ratios
    assert dmin > CONTACT_M
    assert all(e < SLOT_OK_M for e in slot.values()), slot


def truth_window(path: Path, t0_wall: float, t1_wall: float) -> tuple[float, float, dict[int, float]]:
    """From the bridge's truth.csv (realtime: wall-clock stamps): the window's length (s),
    its minimum pair 3D distance (m) and each follower's max slot error (m)."""
    rows: dict[float, dict[int, KinematicState]] = {}
    with path.open() as f:
        next(f)
        for line in f:
            p = line.strip().split(",")
            if len(p) < 8:
                continue
            ts = float(p[0])
            if t0_wall <= ts <= t1_wall:
                u = int(p[1])
                x, y, h, vx, vy, vh = (float(v) for v in p[2:8])
                rows.setdefault(ts, {})[u] = KinematicState(uav_id=u, stamp_s=ts, x_m=x, y_m=y, h_m=h,
                                                            vx_mps=vx, vy_mps=vy, vh_mps=vh)
    full = {ts: per for ts, per in rows.items() if set(per) == set(IDS)}
    assert len(full) > 10, f"truth.csv has {len(full)} complete rows in the window"
    dmin = math.inf
    slot: dict[int, float] = {}
    for per in full.values():
        pts = np.array([(s.x_m, s.y_m, s.h_m) for s in per.values()])
        d = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=-1)
        dmin = min(dmin, float(np.min(d[np.triu_indices(len(pts), 1)])))
        errs = slot_errors_m(per, leader_id=SC.leader_id, followers=[u for u in IDS if u != SC.leader_id],
                             shape=SHAPE, spacing_m=SPACING_M)
        for u, e in errs.items():
            slot[u] = max(slot.get(u, 0.0), e)
    return max(full) - min(full), dmin, slot


# ---------------------------------------------------------------------- 5. restarts after a succession

async def test_agents_restarted_after_a_succession_follow_the_new_leader(tmp_path: Path) -> None:
    """GIVEN the triangle after leader 1 was SIGKILLed and follower 2 took the lead
    WHEN follower 3 is SIGKILLed and started again with its original arguments, and then
    agent 1 (the old leader) is started again with its original arguments
    THEN the lead stays with 2 (sticky: it passes only on a loss, never back): the
    restarted 3 follows 2 (its status names leader 2, it has a path to the leader), the
    restarted 1 comes back as a follower of 2, only 2 answers cmd/leader, and the ground
    station's view names 2."""
    async def body() -> dict[str, Any]:
        obs: dict[str, Any] = {}
        opts = up_options(tmp_path, port_offset=free_port_offset(), duration_s=60.0)
        async with live_run(opts) as run, watch(run) as gs:
            with monitor(gs) as mon:
                await settled(mon)
                argv1, argv3 = argv_of(run.children["agent1"]), argv_of(run.children["agent3"])
                kill_group(run.children["agent1"].proc.pid)
                await wait_until(lambda: gs.view.leader_id() == 2, 3.0, "2 leads after the kill")
                await status_until(gs, lambda r: {2, 3} <= set(r) and r[3].leader_id == 2, timeout_s=3.0,
                                   what="3 follows 2")

                kill_group(run.children["agent3"].proc.pid)
                await asyncio.wait_for(run.children["agent3"].proc.wait(), 5.0)
                await wait_until(lambda: gs.view.uavs[3].alive is False, 3.0, "3 gone")
                await respawn_agent(run, 3, argv3)
                await asyncio.sleep(3.0)
                _, st = await status_until(gs, lambda r: {2, 3} <= set(r), timeout_s=3.0, what="2 and 3 answering")
                snap = mon.last_slot_err_m
                obs["restarted_3"] = {"leader_id": st[3].leader_id, "leader_path": st[3].links.leader_path,
                                      "notes": st[3].notes, "leader_of_2": st[2].leader_id}
                mon.mark(leader_id=2, followers=(3,))
                await asyncio.sleep(0.5)
                obs["restarted_3"]["slot_error_m"] = mon.last_slot_err_m.get(3, snap.get(3))

                await respawn_agent(run, 1, argv1)
                await asyncio.sleep(3.0)
                _, st = await status_until(gs, lambda r: set(IDS) <= set(r), timeout_s=3.0, what="all answering")
                replies = await gs.leader(altitude_m=600.0, check=False)
                s1 = gs.view.uavs[1].state
                obs["restarted_1"] = {
                    "status": {u: (st[u].role, st[u].leader_id) for u in IDS},
                    "state_role_1": s1.role if s1 else None,
                    "cmd_leader_answered_by": sorted(r.uav_id for r in replies),
                    "view_leader": gs.view.leader_id(),
                }
        return obs

    obs = await asyncio.wait_for(body(), BODY_TIMEOUT_S)
    print(f"\n[faults] restarts after the succession: {obs}")
    r3, r1 = obs["restarted_3"], obs["restarted_1"]
    problems = []
    if r3["leader_id"] != 2 or not r3["leader_path"]:
        problems.append(f"restarted follower 3 does not follow the new leader 2: {r3}")
    if r1["status"][1] != ("follower", 2) or r1["state_role_1"] != "follower":
        problems.append(f"restarted ex-leader 1 does not come back as a follower of 2: {r1}")
    if r1["cmd_leader_answered_by"] != [2]:
        problems.append(f"cmd/leader answered by {r1['cmd_leader_answered_by']}, expected [2] only")
    if r1["view_leader"] != 2:
        problems.append(f"ground station's view names leader {r1['view_leader']}, expected 2")
    assert not problems, "\n".join(problems)


# ---------------------------------------------------------------------- 6. late state after a loss

def test_state_in_flight_at_a_loss_does_not_bring_the_lost_uav_back() -> None:
    """GIVEN follower 3's decision core (default scenario) holding fresh states of 1 and 2
    WHEN the liveliness loss of leader 1 is handled, and a state of 1 stamped before the
    loss is delivered after it (it was in flight on the states subscription, which the
    agent drains in another task than the liveliness events)
    THEN 1 stays out of the live set and of the slotted followers: 2 leads and 3 is the
    only follower, in the single-follower slot (right of 2)."""
    from onboard.agent import AgentOptions, OnboardAgent
    from zenflock.mav.ports import PortPlan

    opts = AgentOptions(uav_id=3, scenario=SC, swarm=SC.swarm, clock="realtime", router=(), listen=(),
                        port_plan=PortPlan(port_offset=0), out_dir=None, signing_key=None, lockstep_timeout_s=2.0,
                        clock_offset_s=0.0, lease_s=None, avoidance="composite", ground_timeout_s=0.0)
    core = OnboardAgent(opts).core
    t = 1000.0

    def st(u: int, x: float, y: float, stamp: float) -> KinematicState:
        return KinematicState(uav_id=u, stamp_s=stamp, x_m=x, y_m=y, h_m=600.0, vx_mps=0.0, vy_mps=56.0, vh_mps=0.0)

    core.on_peer_state(st(1, 0.0, 0.0, t), role="leader")
    core.on_peer_state(st(2, 5.0, -8.66, t), role="follower")
    core.on_peer_lost(1)
    assert core.leader_id == 2
    core.on_peer_state(st(1, 0.0, 0.0, t - 0.02), role="leader")  # sent before the kill, handled after
    live_followers = [u for u in core.live_ids() if u != core.leader_id and u not in core.neighbours.lost]
    print(f"\n[faults] after a late state of the lost leader: live ids {core.live_ids()}, "
          f"slotted followers {live_followers}, lost {sorted(core.neighbours.lost)}")
    assert core.leader_id == 2
    assert 1 not in core.live_ids(), "a state in flight at the loss brought the lost UAV back into the live set"
    assert live_followers == [3]


# ---------------------------------------------------------------------- 7. state rate

async def test_agents_publish_their_state_at_the_configured_state_rate(tmp_path: Path) -> None:
    """GIVEN the default scenario (control_rate_hz = 50, state_rate_hz = 20) in realtime
    WHEN the ground station counts each agent's state publications (State.seq) over 3 s
    THEN each agent publishes at 20 Hz (within 10 %), as docs/runtime.md says ("publishes
    its state at the state rate (default 20 Hz)"); the neighbour-age and lockstep
    budgets are sized on that rate."""
    async def body() -> dict[int, float]:
        opts = up_options(tmp_path, port_offset=free_port_offset(), duration_s=30.0)
        async with live_run(opts) as run, watch(run) as gs:
            await asyncio.sleep(1.0)
            s0 = {u: (gs.view.uavs[u].state, gs.view.uavs[u].state_rx) for u in IDS}
            await asyncio.sleep(3.0)
            s1 = {u: (gs.view.uavs[u].state, gs.view.uavs[u].state_rx) for u in IDS}
        rates = {}
        for u in IDS:
            (a, ta), (b, tb) = s0[u], s1[u]
            assert a is not None and b is not None and a.seq is not None and b.seq is not None
            assert ta is not None and tb is not None
            rates[u] = (b.seq - a.seq) / (tb - ta)
        return rates

    rates = await asyncio.wait_for(body(), BODY_TIMEOUT_S)
    print(f"\n[faults] state publication rates {fmt(rates)} Hz (configured {SC.state_rate_hz:g} Hz, control "
          f"{SC.control_rate_hz:g} Hz)")
    assert all(abs(r - SC.state_rate_hz) < 0.1 * SC.state_rate_hz for r in rates.values()), rates
