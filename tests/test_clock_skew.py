"""Neighbour ages across processes whose clocks differ (issue 4, item 5), on real
processes in realtime: a router, the bridge and three agents with +-200 ms of injected
clock skew (--clock-offset). The agents estimate each peer's offset (windowed minimum of
receive time - stamp) and report ages on their own clock; the true age is the one on the
host's single unskewed clock (the sender's Zenoh HLC stamp, the same host clock for all)."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path

from tests.helpers_procs import free_port, free_port_offset, router, running, security
from zenflock import keys
from zenflock import messages as msgs
from zenflock.net.node import ZenohNode

#: injected skew per process (s): agents +0.2, -0.2 and 0, the bridge -0.1
OFFSETS_S = {1: 0.2, 2: -0.2, 3: 0.0}
BRIDGE_OFFSET_S = -0.1
TOL_S = 0.020
RUN_S = 8.0


async def _statuses(node: ZenohNode, swarm: str) -> dict[int, msgs.Status]:
    out: dict[int, msgs.Status] = {}
    for u in OFFSETS_S:
        for r in await node.get(keys.status(swarm, u), timeout_s=1.0):
            if r.ok:
                st = msgs.decode(r.payload, msgs.Status)
                assert isinstance(st, msgs.Status)
                out[u] = st
    return out


def test_reported_ages_within_20ms_under_400ms_skew(tmp_path: Path) -> None:
    ep = f"tls/127.0.0.1:{free_port()}"  # secure, the session's keys (tests/helpers_procs.py)
    swarm = "skew"
    common = ["--scenario", "default", "--swarm", swarm, "--clock", "realtime", "--router", ep,
              "--port-offset", str(free_port_offset())]
    with router(ep, swarm=swarm), running("sim_bridge", *common, "--duration", str(RUN_S + 20.0), "--clock-offset",
                               str(BRIDGE_OFFSET_S), "--out", str(tmp_path), ready="BRIDGE READY", timeout_s=30):
        agents = [running("onboard", "--uav", str(u), *common, "--clock-offset", str(off), "--out", str(tmp_path),
                          ready="AGENT READY", timeout_s=60) for u, off in OFFSETS_S.items()]
        procs = [a.__enter__() for a in agents]
        try:
            samples = asyncio.run(_watch(ep, swarm))
        finally:
            for a in agents:
                a.__exit__(None, None, None)
        assert all(p.popen.poll() is not None for p in procs)

    # THEN in every status polled, every reported age is right within 20 ms: the true age
    # (on one unskewed clock) is the reported age + (offset estimate - injected difference),
    # since reported = t_i - stamp_j - offset_estimate and true = (t_i - s_i) - (stamp_j - s_j)
    errs = []
    for snap in samples:
        for u, st in snap.items():
            assert set(st.clock_offsets_s) == set(OFFSETS_S) - {u}
            for j in st.neighbour_ages_s:
                err = (OFFSETS_S[u] - OFFSETS_S[int(j)]) - st.clock_offsets_s[j]
                errs.append(abs(err))
    assert len(errs) >= 6 * 3
    assert max(errs) < TOL_S, max(errs)
    # AND the ages are plausible (20 Hz states, fresh): the uncorrected ones would be 400 ms off
    ages = [a for snap in samples for st in snap.values() for a in st.neighbour_ages_s.values()]
    assert ages and max(ages) < 0.2, max(ages)
    # AND the agents' own age-error report (against the sender's HLC send stamp, which also
    # counts the sender's stamp-to-publish latency) is within 20 ms for almost every use
    hlc = [abs(e) for snap in samples for st in snap.values() for e in st.neighbour_age_errors_s.values()]
    assert sorted(hlc)[int(0.9 * len(hlc))] < TOL_S
    for u in OFFSETS_S:
        rep = json.loads((tmp_path / f"agent{u}.json").read_text())
        ae = rep["clock_sync"]["age_error_s"]
        assert ae["samples"] > 50 and ae["p95_abs"] < TOL_S, (u, ae)
        assert rep["clock_sync"]["clock_offset_s"] == OFFSETS_S[u]


async def _watch(ep: str, swarm: str) -> list[dict[int, msgs.Status]]:
    """Poll the agents' status for RUN_S once all three report every peer."""
    out: list[dict[int, msgs.Status]] = []
    async with ZenohNode(security(swarm).client("observer", connect=[ep]), name="skew-test") as node:
        t_end = time.monotonic() + 30.0
        t_stop: float | None = None
        while time.monotonic() < t_end:
            snap = await _statuses(node, swarm)
            full = len(snap) == 3 and all(len(st.neighbour_age_errors_s) == 2 for st in snap.values())
            if full:
                if t_stop is None:
                    t_stop = time.monotonic() + RUN_S
                out.append(snap)
                if time.monotonic() > t_stop:
                    break
            await asyncio.sleep(0.5)
    assert out, "agents never reported ages of both peers"
    return out
