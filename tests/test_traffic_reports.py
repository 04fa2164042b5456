"""The autopilots' own broadcasts (ADS-B out / Remote ID style) over MAVLink ADSB_VEHICLE:
the bridge's World draws them as the harness does, a real bridge process forwards every
other airframe's broadcast to each agent (lockstep and realtime, also the airframe of a UAV
whose agent is missing), and the agent decodes them into the core.

Zenoh runs ``--insecure`` here, as in tests/test_bridge.py and for the same reason (the
stub agents of one test hold their liveliness tokens on ONE node).

Frame: local ENU metres (x east, y north, h up).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
import time
from collections import defaultdict
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest

from onboard.agent import OnboardAgent, build_parser, options_from_args
from onboard.core.measurements import TrafficReport
from sim_bridge.bridge import World
from sim_bridge.harness import Harness
from tests.helpers_bridge import bridge, read_json, swarm_id
from tests.helpers_procs import free_port_offset, wait_exit, wait_until
from tests.mav_agent_stub import StubAgent
from zenflock import keys
from zenflock import messages as msgs
from zenflock.config import load_scenario
from zenflock.frames import GeodeticOrigin
from zenflock.mav import codec
from zenflock.mav.ports import PortPlan
from zenflock.net import ZenohNode, peer_settings

pytestmark = pytest.mark.timeout(60)

SCENARIO = load_scenario("default")
SENS = SCENARIO.sensors
ORIGIN = GeodeticOrigin(lat_deg=SCENARIO.origin.lat_deg, lon_deg=SCENARIO.origin.lon_deg,
                        alt_m=SCENARIO.origin.alt_m)
N_SIGMA = 5.0


def parse(m: Any, stamp_s: float = 0.0) -> TrafficReport:
    return codec.parse_adsb_vehicle(m, ORIGIN, stamp_s=stamp_s, pos_sigma_m=SENS.transponder_pos_sigma_m,
                                    alt_sigma_m=SENS.transponder_alt_sigma_m)


class TrafficStub(StubAgent):
    """A stub agent that also keeps every ADSB_VEHICLE it receives: with its arrival
    (monotonic) time, and in lockstep with the time_boot_ms of the SYSTEM_TIME that closes
    its batch."""

    def __init__(self, uav_id: int, **kw: Any) -> None:
        super().__init__(uav_id, **kw)
        self.arrived: list[tuple[float, TrafficReport]] = []
        self.by_tick: list[tuple[int, TrafficReport]] = []
        self._open: list[TrafficReport] = []

    def _on_message(self, m: Any) -> None:
        mtype = m.get_type()
        if mtype == "ADSB_VEHICLE":
            rep = parse(m)
            self.arrived.append((time.monotonic(), rep))
            self._open.append(rep)
        elif mtype == "SYSTEM_TIME":
            self.by_tick += [(m.time_boot_ms, rep) for rep in self._open]
            self._open.clear()
        super()._on_message(m)

    def senders(self) -> dict[int, int]:
        out: dict[int, int] = defaultdict(int)
        for _, rep in self.arrived:
            out[rep.uav_id] += 1
        return dict(out)


@contextlib.asynccontextmanager
async def traffic_stubs(node: ZenohNode, swarm: str, offset: int, uavs: tuple[int, ...],
                        **kw: Any) -> AsyncIterator[dict[int, TrafficStub]]:
    agents = {k: TrafficStub(k, plan=PortPlan(port_offset=offset), **kw) for k in uavs}
    try:
        for a in agents.values():
            await a.start(node, swarm)
        yield agents
    finally:
        for a in agents.values():
            await a.aclose()


# ---------------------------------------------------------------------- pure


def test_world_transponders_draw_the_harness_reports() -> None:
    """GIVEN the World (the bridge's and the harness's) for the default scenario and seed
    WHEN every airframe's transponder is sampled each tick for 3.1 s (after the sensors)
    THEN the reports are reproducible from the seed, one per airframe per second
    (transponder_rate_hz), in ascending id."""
    world = World(SCENARIO, seed=SCENARIO.seed)
    again = Harness(SCENARIO).world
    got: list[TrafficReport] = []
    for k in range(155):
        t = k * 0.02
        for uid in SCENARIO.uav_ids:
            world.sample(uid, t, world.truth(uid, t))
            again.sample(uid, t, again.truth(uid, t))
        reps = world.traffic(t)
        assert reps == again.traffic(t)
        assert [r.uav_id for r in reps] == sorted(r.uav_id for r in reps)
        got += reps
        world.step(0.02)
        again.step(0.02)
    assert SENS.transponder_rate_hz == 1.0
    assert sorted((r.stamp_s, r.uav_id) for r in got) == [(float(s), u) for s in range(4) for u in (1, 2, 3)]


def _agent(uav: int, clock: str) -> OnboardAgent:
    # not started: no session opens (--insecure keeps the key check quiet)
    return OnboardAgent(options_from_args(build_parser().parse_args(
        ["--uav", str(uav), "--insecure", "--clock", clock])))


def _adsb(uav_id: int, **kw: float) -> Any:
    rep = TrafficReport(uav_id=uav_id, stamp_s=0.0, x_m=kw.get("x_m", 10.0), y_m=200.0, h_m=600.0, vx_mps=0.0,
                        vy_mps=56.0, vh_mps=0.0, pos_sigma_m=1.5, alt_sigma_m=3.0)
    buf = codec.pack(codec.build_adsb_vehicle(rep, ORIGIN), codec.new_mavlink(2, 1))
    return codec.decode(buf)[0]


def test_agent_takes_adsb_vehicle_into_the_core_stamped_with_its_tick() -> None:
    """GIVEN a lockstep agent of UAV 2 (not started: its MAVLink handler called directly)
    WHEN ADSB_VEHICLE reports of UAVs 1 and 3 arrive, then the SYSTEM_TIME closing tick
    1.5 s, and then a malformed one, one of an id outside the scenario, and one of its own
    THEN the core gets 1 and 3 stamped 1.5 s, the malformed one is rejected and counted
    (mavlink_adsb_vehicle), the unknown id too (traffic_unknown_uav), its own by the core;
    the counters show in its Status; nothing raises."""
    a = _agent(2, "lockstep")
    a.on_mavlink(_adsb(1))
    a.on_mavlink(_adsb(3, x_m=-10.0))
    assert a.core.traffic == {}  # held until the tick is known
    a.on_mavlink(codec.mavlink2.MAVLink_system_time_message(0, 1500))
    assert sorted(a.core.traffic) == [1, 3]
    assert all(r.stamp_s == 1.5 for r in a.core.traffic.values())
    assert a.core.traffic[3].x_m == pytest.approx(-10.0, abs=0.01)
    assert a.core.counters["traffic_reports"] == 2
    bad = _adsb(3)
    bad.flags = 0
    a.on_mavlink(bad)
    nan = _adsb(1)
    nan.lat = math.nan
    a.on_mavlink(nan)
    a.on_mavlink(_adsb(77))
    a.on_mavlink(_adsb(2))
    a.on_mavlink(codec.mavlink2.MAVLink_system_time_message(0, 1520))
    assert a.rejected["mavlink_adsb_vehicle"] == 2 and a.rejected["traffic_unknown_uav"] == 1
    assert a.core.counters["rejected_traffic"] == 1 and a.core.counters["traffic_reports"] == 2
    st = a.status()
    assert st.rejected["mavlink_adsb_vehicle"] == 2 and st.rejected["traffic_unknown_uav"] == 1
    assert st.rejected["traffic_rejected"] == 1
    assert dict(a.traffic_received) == {1: 1, 2: 1, 3: 1}


def test_realtime_agent_stamps_adsb_vehicle_on_receipt() -> None:
    """GIVEN a realtime agent WHEN an ADSB_VEHICLE arrives THEN the core has it at once,
    stamped with the agent's clock."""
    a = _agent(1, "realtime")
    before = a.now_s()
    a.on_mavlink(_adsb(2))
    assert before <= a.core.traffic[2].stamp_s <= a.now_s()


# ---------------------------------------------------------------------- real bridge


async def test_lockstep_bridge_forwards_the_others_broadcasts_at_1hz(router_ep: str, tmp_path: Path) -> None:
    """GIVEN a real lockstep bridge (default scenario, 3.1 s) and stub agents 1, 2, 3
    WHEN the run goes
    THEN UAV 2's agent gets ADSB_VEHICLE of UAVs 1 and 3, never of itself, one each per
    second of sim time (ticks 0, 1, 2, 3 s), each in the batch of its tick (before the
    SYSTEM_TIME that closes it), within 5 sigma of the truth the bridge published for that
    tick; bridge.json counts them; the run stays deterministic."""
    swarm, off = swarm_id("adsb"), free_port_offset()
    duration_s = 3.1
    with bridge(router_ep, swarm, off, "--clock", "lockstep", "--duration", str(duration_s), "--out",
                str(tmp_path), "--exit-at-end") as proc:
        async with ZenohNode(peer_settings(connect=[router_ep]), name="stubs") as node:
            truth_sub = node.subscribe(keys.all_truth(swarm), maxsize=10000)
            async with traffic_stubs(node, swarm, off, (1, 2, 3)) as agents:
                assert await wait_exit(proc, 30) == 0, proc.stderr_text()
                await asyncio.sleep(0.1)
                truth: dict[tuple[int, int], msgs.Truth] = {}
                for s in truth_sub.drain():
                    tr = msgs.decode(s.payload, msgs.Truth)
                    assert isinstance(tr, msgs.Truth)
                    truth[(tr.uav_id, round(tr.stamp_s * 1000.0))] = tr
    a2 = agents[2]
    assert a2.ticks == round(duration_s * 50)
    assert a2.senders() == {1: 4, 3: 4}
    assert agents[1].senders() == {2: 4, 3: 4} and agents[3].senders() == {1: 4, 2: 4}
    assert a2.received["ADSB_VEHICLE"] == 8
    assert sorted((ms, r.uav_id) for ms, r in a2.by_tick) == [(ms, u) for ms in (0, 1000, 2000, 3000) for u in (1, 3)]
    worst = 0.0
    for ms, rep in a2.by_tick:
        tr = truth[(rep.uav_id, ms)]
        errs = ((rep.x_m - tr.x_m) / SENS.transponder_pos_sigma_m, (rep.y_m - tr.y_m) / SENS.transponder_pos_sigma_m,
                (rep.h_m - tr.h_m) / SENS.transponder_alt_sigma_m, (rep.vx_mps - tr.vx_mps) / SENS.gps_vel_sigma_mps,
                (rep.vy_mps - tr.vy_mps) / SENS.gps_vel_sigma_mps)
        worst = max(worst, *map(abs, errs))
        assert all(abs(e) < N_SIGMA for e in errs), (ms, rep, tr)
        assert math.hypot(rep.x_m - tr.x_m, rep.y_m - tr.y_m) > 0.0  # noisy, never truth
    s = read_json(tmp_path / "bridge.json")
    assert s["deterministic"] is True
    assert s["traffic_reports_sent"] == {"1": 8, "2": 8, "3": 8}
    assert s["traffic_broadcasts"] == {"1": 4, "2": 4, "3": 4} and s["traffic_unencodable"] == 0
    print(f"lockstep: UAV 2 got {a2.senders()}, worst error {worst:.2f} sigma")


async def test_realtime_bridge_forwards_the_broadcast_of_an_airframe_without_agent(
        router_ep: str, tmp_path: Path) -> None:
    """GIVEN a real realtime bridge started without waiting, stub agents 1 and 2 only (UAV 3
    has no agent: its autopilot holds)
    WHEN it runs a few seconds
    THEN UAV 2's agent gets the broadcasts of UAV 1 and of the agentless UAV 3, none of
    its own; bridge.json: about one broadcast per airframe per second of sim time, every
    one sent to both other vehicles' links, UAV 3 holding."""
    swarm, off = swarm_id("adsbrt"), free_port_offset()
    with bridge(router_ep, swarm, off, "--clock", "realtime", "--duration", "60", "--start-timeout", "0",
                "--out", str(tmp_path)) as proc:
        async with ZenohNode(peer_settings(connect=[router_ep]), name="stubs") as node:
            async with traffic_stubs(node, swarm, off, (1, 2), clock="realtime") as agents:
                a2 = agents[2]
                await wait_until(lambda: a2.senders().get(1, 0) >= 3 and a2.senders().get(3, 0) >= 3, 20,
                                 "3 broadcasts each of UAVs 1 and 3 at UAV 2")
                proc.signal(signal.SIGTERM)
                assert await wait_exit(proc, 10) == 0
    assert set(a2.senders()) == {1, 3}
    assert set(agents[1].senders()) == {2, 3}
    for _, rep in a2.arrived:
        assert rep.is_finite() and abs(rep.h_m - 600.0) < 50.0
    s = read_json(tmp_path / "bridge.json")
    b = s["traffic_broadcasts"]
    for uid in ("1", "2", "3"):
        assert abs(b[uid] - (math.floor(s["t_end_s"]) + 1)) <= 1, (b, s["t_end_s"])
    assert s["traffic_reports_sent"] == {"1": b["2"] + b["3"], "2": b["1"] + b["3"], "3": b["1"] + b["2"]}
    assert 3 in s["holding_at_end"]
    print(f"realtime: {s['t_end_s']:.1f} s sim, broadcasts {b}, UAV 2 got {a2.senders()}")
