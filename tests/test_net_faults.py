"""Network faults on a real swarm (router, recorder, bridge, three agents of the default
scenario in the realtime clock), every UAV-UAV Zenoh link and every agent-bridge MAVLink
link through the link shaper of `zenflock up --net` (relays; loss on the TCP mesh links
from NFQUEUE at the packet level, so these tests need root + netfilterqueue and fail
without them).

Frame: local ENU metres; times wall/monotonic seconds. Figures are printed (`pytest -s`).
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
import time
from pathlib import Path

import pytest

from tests.helpers_procs import free_port_offset
from tests.runtime_fixtures import TruthMonitor, _my_children, live_run, up_options, watch
from zenflock.config import load_scenario
from zenflock.launch import up
from zenflock.netem.nfqueue import zf_chains
from zenflock.netem.runplan import AGENT_PORT_SHIFT
from zenflock.netem.shaper import ShaperClient

pytestmark = pytest.mark.timeout(90)
SC = load_scenario("default")
IDS = tuple(SC.uav_ids)
SLOT_OK_M = 3.0


def net_port_offset() -> int:
    """A free MAVLink port offset for a ``--net`` run: the bridge's block and its agents'
    (AGENT_PORT_SHIFT above it, behind the relays)."""
    return free_port_offset(shifts=(0, AGENT_PORT_SHIFT))


@pytest.mark.usefixtures("nfqueue_required")
async def test_triangle_converges_under_200ms_mesh_latency_20ms_jitter_10pct_loss(tmp_path: Path) -> None:
    """GIVEN the default triangle in realtime with every mesh link at 200 ms one-way
    delay, 20 ms jitter (relays) and 10 % packet loss (NFQUEUE on the relays' TCP ports:
    TCP retransmits), MAVLink links at 5 ms
    WHEN `zenflock up --net ...` flies 22 s (through the 630 m climb command at 20 s)
    THEN the run passes its safety checks: no contact, formation error after the settle
    time within the scenario's limit; the summary shows the neighbour ages the agents
    actually used (median >= the 200 ms delay, below neighbour_max_age_s) and the shaper's
    counters: every mesh link carried the traffic and ~10 % of its packets were dropped."""
    spec = "mesh:delay=200ms,jitter=20ms,loss=10%;mavlink:delay=5ms"
    opts = dataclasses.replace(up_options(tmp_path, port_offset=net_port_offset(), duration_s=22.0), net=spec, seed=4)
    t0 = time.monotonic()
    rc = await asyncio.wait_for(up(opts), 80.0)
    s = json.loads((tmp_path / "summary.json").read_text())
    ages = s["neighbour_age_used_s"]
    links = s["net"]["links"]
    drop = {n: v["packet_level"]["dropped_loss"] / v["packet_level"]["packets"] for n, v in links.items()
            if n.startswith("mesh/")}
    print(f"\n[net] {spec}: rc {rc} in {time.monotonic() - t0:.1f} s wall; contacts {s['contacts']}, min distance "
          f"{s['min_distance_m']:.2f} m, max formation error after settling {s['max_formation_error_m']:.2f} m, "
          f"max altitude consensus error {s['max_altitude_consensus_error_m']:.2f} m; neighbour ages used "
          f"{ages}; mesh packets dropped {({n: round(f * 100, 1) for n, f in drop.items()})} %; relay bytes "
          f"{({n: v['fwd'].get('bytes_out', 0) + v['rev'].get('bytes_out', 0) for n, v in links.items()})}")
    assert rc == 0, s["safety_failures"]
    assert s["contacts"] == 0 and s["passed"]
    assert all(c == 0 for c in s["exit_codes"].values()), s["exit_codes"]
    for u in IDS:
        a = ages[str(u)]
        # every state crossed a 200 ms link: an age below that is not the age the state had
        # (e.g. a one-way clock-offset estimate that absorbed the link's delay)
        assert 0.2 <= a["p50"] < SC.neighbour_max_age_s, f"UAV {u} used neighbour ages {a} over 200 ms links"

    assert all(0.06 < f < 0.14 for f in drop.values()), drop
    assert all(links[f"mesh/{i}-{j}"]["fwd"]["bytes_out"] > 50_000 for i in IDS for j in IDS if i < j)


async def test_partitioned_follower_flies_the_fallback_and_rejoins_its_slot(tmp_path: Path) -> None:
    """GIVEN the default triangle in realtime flying straight and level with the mesh and
    MAVLink links through relays (20 ms / 5 ms), follower 3 in its slot
    WHEN both of 3's mesh links (mesh/1-3, mesh/2-3) are partitioned for 5 s, then healed
    THEN (the relays' byte counters) nothing crosses them during the partition while 1-2
    keeps flowing; 1 and 2 stop receiving 3's states and 3 theirs (ages > the 0.5 s limit
    in the status tables); 3 reports no path to the leader and flies the documented
    fallback: the last leader command (altitude, heading, airspeed) held, avoidance on, so
    it stays at 600 m +- 5 m and 56 m/s +- 3 m/s with no pair within the contact radius;
    no liveliness loss and no leader change; after the heal 3 is fresh again in 1 and 2's
    tables and back in its slot (< 3 m for 1 s) within 10 s; at the end every process
    exits 0 and nothing of the run (processes, NFQUEUE rules) is left."""
    before = _my_children()
    codes: dict[str, int | None] = {}
    opts = dataclasses.replace(up_options(tmp_path, port_offset=net_port_offset(), duration_s=60.0),
                               net="mesh:delay=20ms;mavlink:delay=5ms")

    async def body() -> None:
        async with live_run(opts) as run, watch(run) as gs, ShaperClient(run.net.control_port) as shaper:
            with TruthMonitor(gs.view, IDS, shape=SC.formation.shape, spacing_m=SC.formation.spacing_m) as mon:
                mon.mark(leader_id=1, followers=(2, 3))
                await mon.wait_slots(SLOT_OK_M, hold_s=1.0, timeout_s=15.0, what="triangle settled")
                s0 = await shaper.stats()

                t_cut = time.monotonic()
                await shaper.partition("mesh/1-3", True)
                await shaper.partition("mesh/2-3", True)
                mon.mark()
                await asyncio.sleep(1.0)
                s1 = await shaper.stats()
                st = await gs.query_status(timeout_s=1.0)
                mid = {u: dict(st[u].neighbour_ages_s) for u in st}
                notes3 = st[3].notes if 3 in st else ()
                alt_air: list[tuple[float, float]] = []
                while time.monotonic() - t_cut < 5.0:
                    t3 = gs.view.uavs[3].truth
                    if t3 is not None:
                        alt_air.append((t3.h_m, t3.airspeed_mps))
                    await asyncio.sleep(0.1)
                s2 = await shaper.stats()
                st_end = await gs.query_status(timeout_s=1.0)
                lead_during = {u: st_end[u].leader_id for u in st_end}
                dmin_part, slot_part = mon.min_dist_m, dict(mon.max_slot_err_m)

                await shaper.partition("mesh/1-3", False)
                await shaper.partition("mesh/2-3", False)
                t_heal = time.monotonic()
                mon.mark()
                back = await mon.wait_slots(SLOT_OK_M, hold_s=1.0, timeout_s=10.0, what="3 back in its slot")

                async def fresh() -> bool:
                    r = await gs.query_status(timeout_s=0.5)
                    return all(3 in r.get(u, st_end[u]).neighbour_ages_s
                               and r[u].neighbour_ages_s[3] < SC.neighbour_max_age_s for u in (1, 2) if u in r) \
                        and {1, 2, 3} <= set(r) and all(r[3].neighbour_ages_s.get(u, 9) < SC.neighbour_max_age_s
                                                       for u in (1, 2))
                deadline = time.monotonic() + 5.0
                while not await fresh():
                    assert time.monotonic() < deadline, "3 not fresh again in the neighbour tables"
                    await asyncio.sleep(0.1)
                lost_lines = sum((run.logs / f"agent{u}.log").read_text().count("lost (liveliness)") for u in IDS)

                def moved(a: dict, b: dict, link: str) -> int:
                    return sum(b[link][d].get("bytes_out", 0) - a[link][d].get("bytes_out", 0) for d in ("fwd", "rev"))

                cut = {lk: moved(s1, s2, lk) for lk in ("mesh/1-3", "mesh/2-3", "mesh/1-2")}
                before_cut = {lk: moved({lk: {"fwd": {}, "rev": {}}}, s0, lk) for lk in ("mesh/1-3", "mesh/2-3")}
                hs = [h for h, _ in alt_air]
                vs = [v for _, v in alt_air]
                print(f"\n[net] partition of 3 for 5 s: bytes through the relays while cut {cut} (before: "
                      f"{before_cut}); ages 1 s in {mid}; 3's notes {notes3}; 3 flew h {min(hs):.1f}..{max(hs):.1f} m, "
                      f"airspeed {min(vs):.1f}..{max(vs):.1f} m/s, max slot errors {slot_part} m, min 3D distance "
                      f"{dmin_part:.2f} m; leaders reported {lead_during}; liveliness losses {lost_lines}; back in "
                      f"its slot {back - t_heal:.2f} s after the heal")
                assert all(v > 10_000 for v in before_cut.values()), "mesh traffic did not flow through the relays"
                assert cut["mesh/1-3"] == 0 and cut["mesh/2-3"] == 0 and cut["mesh/1-2"] > 1000
                assert all(mid[u].get(3, math.inf) > SC.neighbour_max_age_s for u in (1, 2) if 3 in mid[u]), mid
                assert all(mid[3].get(u, math.inf) > SC.neighbour_max_age_s for u in (1, 2) if u in mid[3]), mid
                assert any("no path to the leader" in n for n in notes3), notes3
                assert max(abs(h - 600.0) for h in hs) < 5.0 and max(abs(v - 56.0) for v in vs) < 3.0
                assert dmin_part > SC.safety.contact_radius_m
                assert set(lead_during.values()) == {1} and lost_lines == 0
            codes.update(await run.stop())

    await asyncio.wait_for(body(), 85.0)
    print(f"[net] exit codes {codes}")
    assert codes and all(c == 0 for c in codes.values()), codes
    assert not (_my_children() - before), "a process of the run is still running"
    assert not zf_chains(), "NFQUEUE rules were left"
