"""Formations of formations, degraded modes and commands, with real processes (issue 16,
docs/formations.md: "each shown by an integration test with real processes").

Every run is `zenflock up` (router, bridge, one agent process per UAV, recorder; Zenoh and
MAVLink) read as a black box from its report folder: summary.json, truth.csv and the
agents' states recorded in run.mcap (`State.role`, `.leader_id`, `.formation`). The
lockstep runs are also flown by the in-process harness (the same AgentCore and World) and
their truth.csv compared to the last bit (tests/test_one_system.py's proof): a fault
`agent_lost` at a sim time is applied by the launcher at that tick (the bridge's
liveliness delete lands on it), so the harness's loss at at_s is the same flight.

The scenarios are the shipped ones, shortened (a few seconds; their scripted climb and
turn at 20 s and 40 s never come due) with the faults and commands of each case appended:

- a following formation's leader lost (two_triangles, B's leader 4 at 2 s): B's lowest live
  member 5 leads B within one tick, follows A's leader by the leaders' graph, 6 follows 5;
- the lead formation's leader lost (three_triangles, 1 at 2 s): B's leader 4 leads the
  group (it alone answers cmd/leader: a climb to 620 m), A is led by 2 which follows 4;
- a formation cut off from every other leader (two_triangles, realtime, the link shaper
  partitions every mesh link between B and A): B flies on holding its last command,
  avoidance on, and rejoins its slot on the heal;
- per-formation commands (crossing_triangles_short, two lead formations):
  formation/B/cmd/leader (scripted `to = "B"`, then live `zenflock-gcs leader --formation B`)
  answered by B's leader only and B alone turns; formation/B/cmd/swarm hold / resume
  answered by B's members only; and split / merge on cmd/swarm (v10_split_merge shortened)
  answered by every agent, the formations re-forming (times from the run's truth).

Wall time here (2 cores, Dec 2026): about 3.5 min for the five, the V of ten's 16 s the
longest (~75 s); every run pays ~10-15 s to start and stop its processes.

Frame: local ENU metres (x east, y north, h up); headings degrees clockwise from north.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from onboard.core.horizontal import slot_offsets, slot_position
from onboard.core.types import KinematicState
from sim_bridge.harness import Harness
from tests.helpers_procs import REPO_ROOT, free_port_offset
from tests.helpers_up import SWARM, UpRun, zenflock_up
from tests.helpers_up import truth_series as _truth
from tests.runtime_fixtures import live_run, min_distance_m, truth_snapshot, up_options, watch
from zenflock import config
from zenflock.netem.runplan import AGENT_PORT_SHIFT
from zenflock.netem.shaper import ShaperClient

SCENARIOS = Path(config.__file__).parent / "scenarios"
DT_S = 0.02  # the shipped scenarios' control period (50 Hz)


# ---------------------------------------------------------------------- helpers

def _scenario(tmp_path: Path, name: str, extra: str, *, base: Path | None = None) -> Path:
    """The shipped scenario `name` (or the file `base`) with `extra` TOML appended."""
    src = base if base is not None else SCENARIOS / f"{name}.toml"
    p = tmp_path / f"{src.stem}_case.toml"
    p.write_text(src.read_text() + "\n" + extra)
    config.load_scenario(str(p))  # valid
    return p


def _states(run: UpRun) -> dict[int, list[tuple[float, str, int | None, str | None]]]:
    """Every valid state each agent published (recorded in run.mcap):
    {uav: [(stamp_s, role, leader_id, formation), ...]} sorted by stamp."""
    from ground_station.recorder import iter_mcap
    from zenflock.messages import State

    out: dict[int, list[tuple[float, str, int | None, str | None]]] = {}
    for rec in iter_mcap(run.out / "run.mcap"):
        if rec.schema != State.SCHEMA:
            continue
        o = json.loads(rec.data)
        if o.get("valid") is False:
            continue
        out.setdefault(int(o["uav_id"]), []).append((float(o["stamp_s"]), o["role"], o.get("leader_id"),
                                                     o.get("formation")))
    return {u: sorted(v) for u, v in out.items()}


def _first(states: list[tuple[float, str, int | None, str | None]], pred, after_s: float) -> float | None:
    """Stamp of the first state at or after after_s for which pred(role, leader_id, formation)."""
    return next((t for t, r, lead, f in states if t >= after_s - 1e-9 and pred(r, lead, f)), None)


def _holds_from(states, pred, from_s: float, until_s: float) -> bool:
    """pred holds for every state stamped in [from_s, until_s]."""
    seen = [pred(r, lead, f) for t, r, lead, f in states if from_s - 1e-9 <= t <= until_s + 1e-9]
    return bool(seen) and all(seen)


def _same_truth(harness_csv: Path, up_csv: Path, n_uavs: int, duration_s: float) -> None:
    a = harness_csv.read_text().splitlines()
    b = up_csv.read_text().splitlines()
    assert len(a) == len(b) == 1 + n_uavs * (round(duration_s / DT_S) + 1)
    first = next((i for i, (x, y) in enumerate(zip(a, b, strict=True)) if x != y), None)
    assert first is None, f"first difference at line {first + 1}:\nharness {a[first]}\nup      {b[first]}"


def _at_rate(toml: str, rate_hz: float) -> str:
    """A scenario's TOML with its control rate set to rate_hz (Hz)."""
    lines = toml.splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("control_rate_hz"))
    lines[k] = f"control_rate_hz = {rate_hz}"
    return "\n".join(lines) + "\n"


def _wrap(deg: np.ndarray | float) -> np.ndarray:
    return (np.asarray(deg) + 180.0) % 360.0 - 180.0


async def _fly_lockstep(tmp_path: Path, scenario: Path, duration_s: float) -> UpRun:
    """`zenflock up --clock lockstep` (insecure: the keys cost start-up time, the security
    is tested elsewhere) of the scenario; the run, exited."""
    async with zenflock_up(tmp_path / "up", clock="lockstep", duration_s=duration_s,
                           port_offset=free_port_offset(), scenario=str(scenario), insecure=True) as run:
        rc = await run.wait_exit(240)
    assert rc == 0, run.log_tail()  # the safety verdict passed
    return run


# ---------------------------------------------------------------------- 1. a following leader lost

LOST_AT_S = 2.0


@pytest.mark.slow
@pytest.mark.timeout(300)
async def test_following_formation_leader_lost_its_lowest_member_leads_it_within_a_tick(tmp_path: Path) -> None:
    """GIVEN two_triangles (B = 4, 5, 6 following A 40 m to its right) WHEN B's leader 4's
    agent is SIGKILLed at 2 s THEN B's lowest live member 5 leads B (following A's leader
    1 by the leaders' graph) and 6 follows 5 within 2 s (measured: one tick), no contact,
    no safe-region overlap with 4's airframe, and the truth is the harness's to the bit."""
    duration_s = 6.0
    sc_path = _scenario(tmp_path, "two_triangles",
                        f'[[fault]]\nkind = "agent_lost"\nuav = 4\nat_s = {LOST_AT_S}\n')
    h = Harness(config.load_scenario(str(sc_path)))
    hd = h.run(duration_s, truth_csv=tmp_path / "harness_truth.csv").summary()
    run = await _fly_lockstep(tmp_path, sc_path, duration_s)
    s = run.summary()
    st = _states(run)
    t6 = _first(st[6], lambda r, lead, f: lead == 5, LOST_AT_S)
    t5 = _first(st[5], lambda r, lead, f: lead == 1, LOST_AT_S)
    print(f"\nlost 4 at {s['faults'][0]['killed_at_s']} s; 6 follows 5 from {t6} s, 5 follows 1 from {t5} s; "
          f"contacts {s['contacts']}, min distance {s['min_distance_m']:.2f} m, lost airframe "
          f"{s['lost_airframes']['4']['min_distance_m']:.2f} m; wall {s['wall_time_s']:.1f} s")
    f = s["faults"][0]
    assert (f["uav"], f["exit_code"], f["killed_at_s"]) == (4, -9, LOST_AT_S)
    assert s["exit_codes"] == {**{f"agent{u}": 0 for u in (1, 2, 3, 5, 6)}, "agent4": -9,
                               "bridge": 0, "recorder": 0, "router": 0}
    # THEN B's succession, within 2 s of the fault (and held to the end)
    assert t6 is not None and t6 - LOST_AT_S <= 2.0, st[6][-3:]
    assert t5 is not None and t5 - LOST_AT_S <= 2.0, st[5][-3:]
    end = duration_s - 0.5  # states of agents stopping at the end are no flight
    assert _holds_from(st[6], lambda r, lead, f: lead == 5 and f == "B", t6, end)
    assert _holds_from(st[5], lambda r, lead, f: lead == 1 and f == "B" and r == "follower", t5, end)
    # A is untouched
    assert _holds_from(st[2], lambda r, lead, f: lead == 1 and f == "A", 0.0, end)
    assert _holds_from(st[1], lambda r, lead, f: r == "leader", 0.0, end)
    # the harness took the same set
    fs = h.agents[1].formations
    assert fs.get("B").leader_id == 5 and fs.get("B").follows == "A"
    # no contact, no overlap with the lost airframe, verdict passed
    assert s["contacts"] == 0 and s["passed"] and hd["contacts"] == 0
    lost = s["lost_airframes"]["4"]
    assert lost["overlap_s"] == 0.0 and lost["contacts"] == 0, lost
    assert all(p["overlap_time_s"] == 0.0 for p in s["pairs"].values())
    # AND the processes flew the harness's flight, to the last bit
    # the bridge saw the announced loss on its tick (--await-loss): the run stays deterministic
    assert [(e["uav_id"], e["kind"], e["tick"]) for e in s["bridge"]["liveliness_events"]] == [(4, "delete", 100)]
    assert s["bridge"]["deterministic"] is True, s["bridge"]["nondeterminism"]
    _same_truth(tmp_path / "harness_truth.csv", run.out / "truth.csv", 6, duration_s)


# ---------------------------------------------------------------------- 2. the lead leader lost

@pytest.mark.slow
@pytest.mark.timeout(300)
async def test_lead_leader_lost_the_next_formation_leads_the_group_and_answers_cmd_leader(tmp_path: Path) -> None:
    """GIVEN three_triangles (A leads; B right, C left, the leaders' star on A) WHEN A's
    leader 1 is lost at 2 s THEN B's leader 4 leads the group: its state says leader, it
    alone answers cmd/leader (a climb to 620 m at 4.5 s, sent 2 s ahead: after the loss),
    which the whole group flies, A is
    led by 2 which follows 4, 3 follows 2, C's leader 7 follows 4; no contact, no overlap
    with 1's airframe, the harness's truth to the bit."""
    duration_s = 8.0
    sc_path = _scenario(tmp_path, "three_triangles",
                        f'[[fault]]\nkind = "agent_lost"\nuav = 1\nat_s = {LOST_AT_S}\n\n'
                        '[[command]]\nat_s = 4.5\nkind = "leader"\naltitude_m = 620.0\n')
    h = Harness(config.load_scenario(str(sc_path)))
    hd = h.run(duration_s, truth_csv=tmp_path / "harness_truth.csv").summary()
    run = await _fly_lockstep(tmp_path, sc_path, duration_s)
    s = run.summary()
    st = _states(run)
    t4 = _first(st[4], lambda r, lead, f: r == "leader", LOST_AT_S)
    t2 = _first(st[2], lambda r, lead, f: lead == 4, LOST_AT_S)
    climb = [c for c in s["commands"] if c["sent"]]
    tr = _truth(run.out / "truth.csv")
    print(f"\nlost 1; 4 leads from {t4} s, 2 follows 4 from {t2} s; climb replied by {climb[0].get('replied_by')}; "
          f"h at end {[round(float(tr[u][-1, 3]), 1) for u in sorted(tr)]}; leaders {s['leaders']}; "
          f"contacts {s['contacts']}; wall {s['wall_time_s']:.1f} s")
    assert s["faults"][0]["exit_code"] == -9 and s["faults"][0]["killed_at_s"] == LOST_AT_S
    # THEN 4 leads the group within 2 s, and A / C follow it
    assert t4 is not None and t4 - LOST_AT_S <= 2.0 and t2 is not None and t2 - LOST_AT_S <= 2.0
    end = duration_s - 0.5
    assert _holds_from(st[4], lambda r, lead, f: r == "leader" and f == "B", t4, end)
    assert _holds_from(st[2], lambda r, lead, f: lead == 4 and f == "A" and r == "follower", t2, end)
    assert _holds_from(st[3], lambda r, lead, f: lead == 2 and f == "A", t2 + 0.1, end)
    assert _holds_from(st[7], lambda r, lead, f: lead == 4 and f == "C", t2 + 0.1, end)
    assert _holds_from(st[5], lambda r, lead, f: lead == 4, 0.0, end)
    fs = h.agents[4].formations
    assert fs.groups()[0][0] == "B" and fs.get("A").follows == "B" and fs.get("A").leader_id == 2
    # it answered cmd/leader alone, and the group climbs behind it
    assert len(climb) == 1 and climb[0]["accepted"] and climb[0]["replied_by"] == [4], climb
    assert [r.uav_id for _, _, rs in h.replies for r in rs] == [4]
    # (without it the group levels off near 604 m: the separation from 1's airframe)
    assert tr[4][-1, 3] > 608.0 and all(tr[u][-1, 3] > 606.0 for u in (2, 3, 5, 6, 7, 8, 9))
    assert abs(tr[1][-1, 3] - 600.0) < 1.0  # the lost airframe holds
    assert s["contacts"] == 0 and s["passed"] and hd["contacts"] == 0
    lost = s["lost_airframes"]["1"]
    assert lost["overlap_s"] == 0.0 and lost["contacts"] == 0, lost
    _same_truth(tmp_path / "harness_truth.csv", run.out / "truth.csv", 9, duration_s)


# ---------------------------------------------------------------------- 4. per-formation commands

CLI_AT_S = 6.5  # the live `zenflock-gcs leader --formation B` goes out once the run is past this


async def _gcs_cli(run: UpRun, *args: str) -> tuple[int, str]:
    """`zenflock-gcs --config OUT/zenoh-gcs.json5 ARGS` against the run: (exit code, stdout + stderr)."""
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "ground_station", "--config", str(run.gcs_json), "--swarm", SWARM, "--timeout", "5",
        *args, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT, cwd=str(REPO_ROOT))
    out, _ = await asyncio.wait_for(proc.communicate(), 60.0)
    return proc.returncode or 0, out.decode(errors="replace")


@pytest.mark.slow
@pytest.mark.timeout(300)
async def test_per_formation_leader_and_swarm_commands_reach_that_formation_only(tmp_path: Path) -> None:
    """GIVEN crossing_triangles_short (two lead formations: A north, B east) WHEN the
    ground station sends formation/B/cmd/leader heading 120 at 1 s, formation/B/cmd/swarm
    hold at 4 s and resume at 6 s (scripted), and then, live, `zenflock-gcs leader
    --formation B --heading 90` THEN each leader command is answered by B's leader 4 alone
    and B alone turns (to 120, then back to 90) while A flies on north; hold and resume are
    answered by B's members 4, 5, 6 only and B loiters meanwhile; no contact; until the
    live command the truth is the harness's to the bit."""
    from ground_station.client import GroundStation

    # the CLI takes a few seconds to start (its command lands some 5 s of sim time after
    # CLI_AT_S at this machine's speed): room for it and the turn after it
    duration_s = 20.0
    extra = "".join(
        f'[[command]]\nat_s = {at}\nkind = "{kind}"\nto = "B"\n{body}\n'
        for at, kind, body in ((1.0, "leader", "heading_deg = 120.0"), (4.0, "swarm", 'action = "hold"'),
                               (6.0, "swarm", 'action = "resume"')))
    sc_path = _scenario(tmp_path, "", extra, base=Path(__file__).parent / "data" / "crossing_triangles_short.toml")
    h = Harness(config.load_scenario(str(sc_path)))
    h.run(CLI_AT_S, truth_csv=tmp_path / "harness_truth.csv")
    async with zenflock_up(tmp_path / "up", clock="lockstep", duration_s=duration_s, port_offset=free_port_offset(),
                           scenario=str(sc_path), insecure=True) as run:
        await run.wait_ready(120.0)  # (agents 1-3; the configs are written by then)
        async with GroundStation(swarm=SWARM, config_file=run.gcs_json, watch=True, reply_timeout_s=2.0) as gs:
            deadline = time.monotonic() + 120.0
            while max((u.truth.stamp_s for u in gs.view.uavs.values() if u.truth is not None), default=-1.0) \
                    < CLI_AT_S:
                assert time.monotonic() < deadline and run.proc.returncode is None, run.log_tail()
                await asyncio.sleep(0.05)
        rc_cli, cli_out = await _gcs_cli(run, "leader", "--formation", "B", "--heading", "90")
        rc = await run.wait_exit(240)
    assert rc == 0, run.log_tail()
    s = run.summary()
    sent = [c for c in s["commands"] if c["sent"]]
    tr = _truth(run.out / "truth.csv")
    t = tr[4][:, 0]
    # when the live command came: B's leader turns left from its course back to 120 (the
    # resume) past about 120 towards 090
    k90 = next((k for k in range(int(t.searchsorted(CLI_AT_S)), len(t)) if tr[4][k, 4] < 115.0), None)
    print(f"\nreplies {[(c['at_s'], c['kind'], c.get('replied_by')) for c in sent]}; cli rc {rc_cli}: "
          f"{cli_out.strip().splitlines()[-1:]}; 4's heading at 4 s {tr[4][t.searchsorted(4.0), 4]:.1f}, "
          f"6 s {tr[4][t.searchsorted(6.0), 4]:.1f}, end {tr[4][-1, 4]:.1f}; 1's heading max |dev| "
          f"{np.abs(_wrap(tr[1][:, 4])).max():.2f}; below 115 from {t[k90] if k90 else None} s; wall "
          f"{s['wall_time_s']:.1f} s")
    assert [(c["at_s"], c["kind"], c.get("to"), c["accepted"], c["replied_by"]) for c in sent] == [
        (1.0, "leader", "B", True, [4]), (4.0, "swarm", "B", True, [4, 5, 6]), (6.0, "swarm", "B", True, [4, 5, 6])]
    assert [sorted(r.uav_id for r in rs) for _, _, rs in h.replies] == [[4], [4, 5, 6], [4, 5, 6]]
    # the live command: one reply, from B's leader
    assert rc_cli == 0, cli_out
    replies = [ln for ln in cli_out.splitlines() if ln.startswith(("ACCEPTED", "REJECTED"))]
    assert len(replies) == 1 and replies[0].startswith("ACCEPTED uav 4:"), cli_out
    # B turned from 090 toward 120 (the group's turn-rate limit: 117 at 4 s) and its
    # followers with it; on hold it loiters (turning on, past 130 by 6 s); on resume it
    # turns back toward 120, on the live command to 090; A never left north (and the
    # groups took their layers: B below)
    k = int(t.searchsorted(3.9))
    assert 105.0 < tr[4][k, 4] < 125.0, tr[4][k]
    assert all(abs(_wrap(tr[u][k, 4] - tr[4][k, 4])) < 5.0 for u in (5, 6))
    assert tr[4][int(t.searchsorted(6.0)), 4] > 130.0
    assert k90 is not None
    assert abs(_wrap(tr[4][-1, 4] - 90.0)) < 5.0, tr[4][-1]
    assert all(abs(_wrap(tr[u][-1, 4] - 90.0)) < 10.0 for u in (5, 6))
    assert all(np.abs(_wrap(tr[u][:, 4])).max() < 3.0 for u in (1, 2, 3))
    assert s["contacts"] == 0 and s["passed"]
    # until the live command (sent past CLI_AT_S) the processes flew the harness's flight
    a = (tmp_path / "harness_truth.csv").read_text().splitlines()
    b = (run.out / "truth.csv").read_text().splitlines()
    assert len(a) == 1 + 6 * (round(CLI_AT_S / DT_S) + 1) and len(b) == 1 + 6 * (round(duration_s / DT_S) + 1)
    first = next((i for i, (x, y) in enumerate(zip(a, b, strict=False)) if x != y), None)
    assert first is None, f"first difference at line {first + 1}:\nharness {a[first]}\nup      {b[first]}"


# ---------------------------------------------------------------------- 3. a formation cut off

CUT_S = 4.0  # shorter than the Zenoh lease (10 s): no liveliness loss, no succession
#: The cut-off run's control rate: six realtime agents at the shipped 50 Hz sit near what 2
#: cores carry (issue 15: ~15 agents at 20 Hz), so any other load on the machine made them
#: miss ticks and the run fail; at 20 Hz (the benchmark's realtime rate) they use ~40 %.
CUT_RATE_HZ = 20.0
SLOT_OK_M = 3.0
ALT_OK_M = 1.2  # the paper's altitude-gap bound


def _b_errors(snap: dict[int, KinematicState]) -> tuple[float, float]:
    """(B's leader 4 from its formation-level slot [0, 40] in A's leader 1's frame, the
    larger of B's followers 5, 6 from their slots around 4), horizontal metres."""
    sx, sy = slot_position(snap[1], (0.0, 40.0))
    e4 = math.hypot(snap[4].x_m - sx, snap[4].y_m - sy)
    e56 = 0.0
    for u, off in slot_offsets((5, 6), shape="triangle", spacing_m=10.0).items():
        fx, fy = slot_position(snap[4], off)
        e56 = max(e56, math.hypot(snap[u].x_m - fx, snap[u].y_m - fy))
    return e4, e56


async def _b_settled(gs, *, hold_s: float, timeout_s: float, what: str) -> tuple[float, list]:
    """Until B's leader and followers are within SLOT_OK_M of their slots for hold_s on end
    and B's leader within ALT_OK_M of A's leader's altitude (D_B = 0) (truth, one bridge
    tick); (monotonic time the stretch began, samples (t, e4, e56, |h4 - h1|) meanwhile)."""
    deadline = time.monotonic() + timeout_s
    since: float | None = None
    seen: list[tuple[float, float, float, float]] = []
    while True:
        snap = truth_snapshot(gs.view, range(1, 7))
        if snap is not None:
            e4, e56 = _b_errors(snap)
            gap = abs(snap[4].h_m - snap[1].h_m)
            seen.append((time.monotonic(), e4, e56, gap))
            if max(e4, e56) < SLOT_OK_M and gap < ALT_OK_M:
                since = time.monotonic() if since is None else since
                if time.monotonic() - since >= hold_s:
                    return since, seen
            else:
                since = None
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout_s:g} s: {what} (last {seen[-3:]})")
        await asyncio.sleep(0.02)


@pytest.mark.slow
@pytest.mark.timeout(150)
async def test_formation_cut_off_from_the_lead_holds_its_command_and_rejoins_on_the_heal(tmp_path: Path) -> None:
    """GIVEN two_triangles in realtime at 20 Hz (CUT_RATE_HZ), every UAV-UAV Zenoh link through the link shaper
    (20 ms; MAVLink 5 ms), B in its slot 40 m right of A's leader
    WHEN every mesh link between A (1, 2, 3) and B (4, 5, 6) is partitioned for 4 s
    THEN nothing crosses them; B's leader 4 has no path to its leader, says so, and holds
    the last leader command (A's altitude and heading, 56 m/s) with avoidance on: 600 m
    +- 3 m, heading 0 +- 5 deg, no pair within the contact radius; B's followers keep their
    slots around 4; no liveliness loss and no succession; after the heal 4 and its
    followers are back in their slots (< 3 m) and 4 at A's altitude (< 1.2 m) for 1 s within
    15 s. Meanwhile A's leader avoids B's silent airframes but does not climb over them
    (`AgentCore.separation_hazards`: they follow its altitude, a climb would be a chase):
    it holds 600 m +- 3 m too."""
    case = tmp_path / "two_triangles_20hz.toml"
    case.write_text(_at_rate((SCENARIOS / "two_triangles.toml").read_text(), CUT_RATE_HZ))
    sc = config.load_scenario(str(case))
    opts = dataclasses.replace(
        up_options(tmp_path, port_offset=free_port_offset(shifts=(0, AGENT_PORT_SHIFT)), duration_s=60.0,
                   scenario=str(case)),
        net="mesh:delay=20ms;mavlink:delay=5ms")
    cut_links = [f"mesh/{a}-{b}" for a in (1, 2, 3) for b in (4, 5, 6)]
    async with live_run(opts) as run, watch(run) as gs, ShaperClient(run.net.control_port) as shaper:
        t_start = time.monotonic()
        await _b_settled(gs, hold_s=1.0, timeout_s=20.0, what="B in its slot")
        s0 = await shaper.stats()
        for lk in cut_links:
            await shaper.partition(lk, True)
        t_cut = time.monotonic()
        s_cut = await shaper.stats()
        flown: list[tuple[float, ...]] = []  # 4's h, heading, airspeed; min 3D; e56; 1's heading; 4's error
        status = None
        while time.monotonic() - t_cut < CUT_S:
            snap = truth_snapshot(gs.view, range(1, 7))
            t4 = gs.view.uavs[4].truth
            if snap is not None and t4 is not None:
                flown.append((t4.h_m, t4.heading_deg, t4.airspeed_mps, min_distance_m(snap), _b_errors(snap)[1],
                              snap[1].heading_deg, _b_errors(snap)[0], snap[1].h_m))
            if status is None and time.monotonic() - t_cut > 1.5:
                status = await gs.query_status(timeout_s=1.0)
            await asyncio.sleep(0.05)
        s1 = await shaper.stats()
        for lk in cut_links:
            await shaper.partition(lk, False)
        t_heal = time.monotonic()
        back, seen = await _b_settled(gs, hold_s=1.0, timeout_s=15.0, what="B back in its slot")
        worst_after = max(max(e4, e56) for _, e4, e56, _ in seen)
        leaders = {u: st.leader_id for u, st in (await gs.query_status(timeout_s=1.0)).items()}
        lost_lines = sum((run.logs / f"agent{u}.log").read_text().count("lost (liveliness)") for u in range(1, 7))
        moved = {lk: sum(s1[lk][d].get("bytes_out", 0) - s_cut[lk][d].get("bytes_out", 0) for d in ("fwd", "rev"))
                 for lk in [*cut_links, "mesh/1-2", "mesh/4-5"]}
        before = {lk: sum(s0[lk][d].get("bytes_out", 0) for d in ("fwd", "rev")) for lk in cut_links}
        hs = [f[0] for f in flown]
        h1s = [f[7] for f in flown]
        hd = [float(_wrap(f[1])) for f in flown]
        vs = [f[2] for f in flown]
        notes4 = status[4].notes if status and 4 in status else ()
        e_cut = max(e4 for t, e4, _, _ in seen if t < t_heal + 0.5)
        gap_cut = max(g for t, _, _, g in seen if t < t_heal + 0.5)
        print(f"\n[cut] settled {t_cut - t_start:.1f} s after start; "
              f"B cut off {CUT_S:g} s: bytes across "
              f"{ {k: v for k, v in moved.items() if v} }; 4 flew h {min(hs):.2f}..{max(hs):.2f} m, heading "
              f"{min(hd):.2f}..{max(hd):.2f} deg (1's h {min(h1s):.2f}..{max(h1s):.2f} m, 1's {flown[0][5]:.1f}..{flown[-1][5]:.1f}, 4's slot error "
              f"{flown[0][6]:.1f}..{flown[-1][6]:.1f} m), airspeed {min(vs):.1f}..{max(vs):.1f} m/s; B's followers max slot "
              f"error {max(f[4] for f in flown):.2f} m; min 3D {min(f[3] for f in flown):.2f} m; 4's notes {notes4}; "
              f"at the heal 4's slot error {e_cut:.2f} m, |h4 - h1| {gap_cut:.2f} m; back in slot {back - t_heal:.2f} s after the heal (worst "
              f"error meanwhile {worst_after:.2f} m); "
              f"leaders {leaders}; liveliness losses {lost_lines}")
        assert len(flown) > 20
        assert all(v > 5_000 for v in before.values()), before  # the mesh went through the relays
        assert all(moved[lk] == 0 for lk in cut_links), moved
        assert moved["mesh/1-2"] > 1000 and moved["mesh/4-5"] > 1000
        assert any("no path to the leader" in n for n in notes4), notes4
        assert max(abs(h - 600.0) for h in hs) < 3.0 and max(abs(h) for h in hd) < 5.0
        assert max(abs(v - 56.0) for v in vs) < 3.0
        assert min(f[3] for f in flown) > sc.safety.contact_radius_m
        assert max(f[4] for f in flown) < SLOT_OK_M  # B flies on in shape around its leader
        assert max(abs(h - 600.0) for h in h1s) < 3.0  # A does not climb over B's silent airframes
        assert back - t_heal < 15.0  # B in its slot, at A's altitude, after the heal
        assert lost_lines == 0 and leaders == {1: 1, 2: 1, 3: 1, 4: 1, 5: 4, 6: 4}, leaders
        codes = await run.stop()
    assert codes and all(c == 0 for c in codes.values()), codes


#: v10_split_merge's 15 s and 45 s, shortened; sent 2 s ahead (at 0.5 s). Two clean-clone runs
#: saw 3 and 2 of 10 agents' replies to the split missing (nobody's error reply): `zenflock up`
#: now resends a cmd/swarm command while a live agent has not answered (`resent_for`)
SPLIT_S, MERGE_S = 2.5, 9.5


@pytest.mark.slow
@pytest.mark.timeout(300)
async def test_split_and_merge_on_cmd_swarm_answered_by_every_agent_and_the_formations_reform(
        tmp_path: Path) -> None:
    """GIVEN v10_split_merge (a V of ten) with its split at 2.5 s and its merge at 9.5 s
    WHEN `zenflock up` flies it (cmd/swarm, scripted) THEN every agent answers both; every
    agent's state names the formations of the moment (6-10 in "rear" led by 6 from the
    split's tick, all in "main" led by 1 from the merge's); each change re-forms (every
    slot error <= 2 m for 3 s, `evaluation.reform_times` on the run's truth) within 10 s;
    no contact, > 5 m between any two; the harness's truth to the bit."""
    from onboard.core.formations import FormationSet
    from zenflock.evaluation import Trajectories, formation_set_errors, reform_times
    from zenflock.launch import read_truth_csv

    duration_s = 17.0  # each change re-forms in about 6.5 s (the split's must fit before the merge)
    base = config.load_scenario("v10_split_merge")
    text = (SCENARIOS / "v10_split_merge.toml").read_text().replace("at_s = 15.0", f"at_s = {SPLIT_S}") \
        .replace("at_s = 45.0", f"at_s = {MERGE_S}")
    sc_path = tmp_path / "v10_split_merge_short.toml"
    sc_path.write_text(text)
    sc = config.load_scenario(str(sc_path))
    assert [(c.at_s, c.message.action) for c in sc.commands] == [(SPLIT_S, "split"), (MERGE_S, "merge")]
    h = Harness(sc)
    hd = h.run(duration_s, truth_csv=tmp_path / "harness_truth.csv").summary()
    run = await _fly_lockstep(tmp_path, sc_path, duration_s)
    s = run.summary()
    st = _states(run)
    ids = list(base.uav_ids)
    rear = (6, 7, 8, 9, 10)
    # the formations of the moment, as every agent's state names them
    main = ("main", None)  # a single formation's state names none
    t_split = max(_first(st[u], lambda r, lead, f: f == "rear", 0.1) for u in rear)
    t_merge = max(_first(st[u], lambda r, lead, f: f in main, t_split + 0.1) for u in rear)
    fs0: FormationSet = sc.formation_set()
    fs1 = fs0.split("main", rear, "rear")
    fs2 = fs1.merged("rear", "main")
    ts, tids, pos, vel = read_truth_csv(run.out / "truth.csv")
    tr = Trajectories(t_s=ts, ids=tids, pos_m=pos, vel_mps=vel, leader_id=np.ones(len(ts), dtype=int))
    fe = formation_set_errors(tr, fs0, structures=[(t_split, fs1), (t_merge, fs2)])
    reform = reform_times(ts, fe["slot_error_m"], [t_split, t_merge])
    sent = [c for c in s["commands"] if c["sent"]]
    print(f"\nsplit took effect {t_split:.2f} s, merge {t_merge:.2f} s (states); re-formed {reform} (harness "
          f"{hd['structure_events']}); replies {[(c['at_s'], len(c['replied_by']), c.get('resent_for')) for c in sent]}; min distance "
          f"{s['min_distance_m']:.2f} m, contacts {s['contacts']}; wall {s['wall_time_s']:.1f} s")
    # THEN every agent answered both, on cmd/swarm
    assert [(c["at_s"], c["kind"], c["accepted"], c["replied_by"]) for c in sent] == [
        (SPLIT_S, "swarm", True, ids), (MERGE_S, "swarm", True, ids)]
    # each took effect at its tick, in every agent alike (the state after the tick says so)
    assert abs(t_split - SPLIT_S) <= DT_S + 1e-9 and abs(t_merge - MERGE_S) <= DT_S + 1e-9, (t_split, t_merge)
    for u in ids:
        fid, lid = ("rear", 6) if u in rear else ("main", 1)
        assert _holds_from(st[u], lambda r, lead, f, fid=fid, lid=lid, u=u: f == fid and
                           (lead == lid or (u == lid and r == "leader")), t_split + 0.1, t_merge - 0.1), st[u][::50]
        assert _holds_from(st[u], lambda r, lead, f, u=u: f in main and (lead == 1 or (u == 1 and r == "leader")),
                           t_merge + 0.1, duration_s - 0.5), st[u][::50]
    # each change re-formed within 10 s, as in the harness
    assert all(r["reform_s"] is not None and r["reform_s"] < 10.0 for r in reform), reform
    # (the harness's summary samples every 0.1 s, the run's truth.csv every tick)
    assert all(abs(r["reform_s"] - e["reform_s"]) <= 0.1 + 1e-9 for r, e in zip(reform, hd["structure_events"],
                                                                               strict=True))
    assert s["contacts"] == 0 and s["min_distance_m"] > 5.0 and s["passed"]
    _same_truth(tmp_path / "harness_truth.csv", run.out / "truth.csv", 10, duration_s)
