"""`zenflock-gcs` against a real router and real Zenoh sessions, with tests/fake_swarm.py
standing in for the agents (and the bridge's sim/cmd).

The CLI runs in-process (`ground_station.cli.main`, its own asyncio.run) for speed, and as
`python -m ground_station` where the exit code and the absence of tracebacks matter.

Zenoh runs ``--insecure`` here, on purpose: the fake swarm plays several UAVs on ONE Zenoh
node, which the swarm's access control forbids (uav<k> may speak only as k), and two
swarms share the module's router. The CLI's secure path (``--config OUT/zenoh-*.json5``,
``--keys``) runs against real agents in tests/test_runtime_runs.py and
tests/test_security_runtime.py.
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Iterator

import pytest

from ground_station.cli import main
from tests.fake_swarm import queries, running_fake_swarm
from tests.helpers_procs import REPO_ROOT, Proc, free_port

pytestmark = pytest.mark.timeout(60)

REJECT_REASON = "leader busy: test says no"


@pytest.fixture(scope="module")
def swarm(router_ep: str) -> Iterator[Proc]:
    """Swarm 'demo': UAVs 1 (leader), 2, 3 accepting valid commands."""
    with running_fake_swarm(router_ep, "--swarm", "demo") as proc:
        yield proc


@pytest.fixture(scope="module")
def refusing(router_ep: str) -> Iterator[Proc]:
    """Swarm 'nay': UAVs 4 (leader), 5, whose leader refuses every command; 5 is degraded
    with a stale neighbour."""
    with running_fake_swarm(router_ep, "--swarm", "nay", "--uavs", "4,5", "--leader", "4",
                            "--reject-leader", REJECT_REASON, "--stale", "--no-bridge") as proc:
        yield proc


def gcs(capsys: pytest.CaptureFixture[str], ep: str, *args: str) -> tuple[int, str, str]:
    rc = main(["--insecure", "--connect", ep, *args])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_status_lists_every_uav(capsys: pytest.CaptureFixture[str], router_ep: str, swarm: Proc) -> None:
    """GIVEN a swarm of 3 live UAVs WHEN `status` runs THEN it exits 0 and prints one row
    per UAV with its role, liveliness, altitude and health."""
    rc, out, _ = gcs(capsys, router_ep, "--swarm", "demo", "status")
    assert rc == 0, out
    rows = [line.split() for line in out.splitlines()[1:]]
    assert [r[0] for r in rows] == ["1", "2", "3"]
    assert [r[1] for r in rows] == ["leader", "follower", "follower"]
    assert all(r[2] == "yes" and r[10] == "ok" for r in rows)
    assert all(abs(float(r[6]) - 600.0) < 1.0 for r in rows)


def test_status_json(capsys: pytest.CaptureFixture[str], router_ep: str, swarm: Proc) -> None:
    """GIVEN the swarm WHEN `status --json` runs THEN the rows parse as JSON with ids and
    neighbour ages."""
    import json

    rc, out, _ = gcs(capsys, router_ep, "--swarm", "demo", "status", "--json")
    rows = json.loads(out)
    assert rc == 0 and [r["uav_id"] for r in rows] == [1, 2, 3]
    assert rows[0]["neighbour_ages_s"] == {"2": 0.05, "3": 0.05}


def test_leader_accepted_exits_0(capsys: pytest.CaptureFixture[str], router_ep: str, swarm: Proc) -> None:
    """GIVEN a leader that accepts valid commands WHEN `leader --altitude 650 --goto 100,200`
    runs THEN the leader saw it once, the CLI shows ACCEPTED and exits 0."""
    before = len(queries(swarm, "leader"))
    rc, out, err = gcs(capsys, router_ep, "--swarm", "demo", "leader", "--altitude", "650", "--goto", "100,200")
    assert rc == 0, (out, err)
    assert "ACCEPTED uav 1" in out
    assert len(queries(swarm, "leader")) == before + 1


def test_leader_rejected_by_agent_exits_1_with_reason(
    capsys: pytest.CaptureFixture[str], router_ep: str, refusing: Proc
) -> None:
    """GIVEN a leader that refuses WHEN a valid leader command is sent THEN the CLI exits 1
    and shows the agent's reason."""
    rc, out, _ = gcs(capsys, router_ep, "--swarm", "nay", "leader", "--heading", "90")
    assert rc == 1
    assert "REJECTED" in out and REJECT_REASON in out and "uav 4" in out


def test_out_of_envelope_rejected_locally_nothing_sent(
    capsys: pytest.CaptureFixture[str], router_ep: str, refusing: Proc
) -> None:
    """GIVEN a live leader WHEN `leader --altitude 99999` runs THEN it is rejected before
    sending (exit 1, reason names altitude_m) and the agent receives no query."""
    before = len(queries(refusing, "leader"))
    rc, out, _ = gcs(capsys, router_ep, "--swarm", "nay", "leader", "--altitude", "99999")
    assert rc == 1
    assert "REJECTED: altitude_m" in out and "1500" in out
    time.sleep(0.3)
    assert len(queries(refusing, "leader")) == before


def test_scenario_limits_apply(capsys: pytest.CaptureFixture[str], router_ep: str, swarm: Proc) -> None:
    """GIVEN --scenario default WHEN an airspeed above its envelope is asked THEN it is
    refused locally naming airspeed_mps."""
    rc, out, _ = gcs(capsys, router_ep, "--swarm", "demo", "--scenario", "default", "leader", "--airspeed", "500")
    assert rc == 1 and "REJECTED: airspeed_mps" in out


def test_formation_and_swarm_commands_reach_every_agent(
    capsys: pytest.CaptureFixture[str], router_ep: str, swarm: Proc
) -> None:
    """GIVEN 3 agents each answering for itself WHEN `formation` and `hold` run THEN all
    three replies are shown (no reply lost to consolidation) and the CLI exits 0."""
    rc, out, err = gcs(capsys, router_ep, "--swarm", "demo", "formation", "--shape", "v", "--spacing", "10")
    assert rc == 0, (out, err)
    assert [line.split()[2] for line in out.splitlines()] == ["1:", "2:", "3:"]
    rc, out, _ = gcs(capsys, router_ep, "--swarm", "demo", "hold")
    assert rc == 0 and out.count("ACCEPTED") == 3
    rc, out, _ = gcs(capsys, router_ep, "--swarm", "demo", "resume")
    assert rc == 0 and out.count("ACCEPTED") == 3


def test_split_and_merge_reach_every_agent(capsys: pytest.CaptureFixture[str], router_ep: str, swarm: Proc) -> None:
    """GIVEN 3 agents WHEN `split` and `merge` run THEN every agent answers each (exit 0);
    a malformed member list is refused by the CLI naming it, nothing sent."""
    before = len(queries(swarm, "swarm"))
    rc, out, err = gcs(capsys, router_ep, "--swarm", "demo", "split", "--formation", "main", "--members", "3",
                       "--new", "solo")
    assert rc == 0 and out.count("ACCEPTED") == 3, (out, err)
    rc, out, _ = gcs(capsys, router_ep, "--swarm", "demo", "merge", "--formation", "solo", "--into", "main")
    assert rc == 0 and out.count("ACCEPTED") == 3
    assert len(queries(swarm, "swarm")) == before + 2
    with pytest.raises(SystemExit) as e:
        gcs(capsys, router_ep, "--swarm", "demo", "split", "--formation", "main", "--members", "x", "--new", "b")
    assert e.value.code == 2 and "UAV ids" in capsys.readouterr().err


def test_obstacle_commands(capsys: pytest.CaptureFixture[str], router_ep: str, swarm: Proc) -> None:
    """GIVEN the (fake) bridge WHEN an obstacle is added, listed, removed and removed again
    THEN the first three are accepted (exit 0) and the last refused (exit 1)."""
    base = ["--swarm", "demo", "obstacle"]
    assert gcs(capsys, router_ep, *base, "add", "--id", "t1", "--x", "100", "--y", "500", "--radius", "20")[0] == 0
    rc, out, _ = gcs(capsys, router_ep, *base, "list")
    assert rc == 0 and "t1: centre (100, 500) m" in out and "radius 20 m" in out
    assert gcs(capsys, router_ep, *base, "remove", "--id", "t1")[0] == 0
    rc, out, _ = gcs(capsys, router_ep, *base, "remove", "--id", "t1")
    assert rc == 1 and "REJECTED" in out


def test_no_reply_exits_1(capsys: pytest.CaptureFixture[str], router_ep: str) -> None:
    """GIVEN a swarm id nobody serves WHEN a leader command is sent THEN NO REPLY, exit 1."""
    rc, out, _ = gcs(capsys, router_ep, "--swarm", "nobody", "--timeout", "0.5", "leader", "--altitude", "600")
    assert rc == 1 and "NO REPLY" in out


def test_watch_once_prints_every_uav_and_alerts(
    capsys: pytest.CaptureFixture[str], router_ep: str, swarm: Proc, refusing: Proc
) -> None:
    """GIVEN swarms 'demo' (healthy) and 'nay' (UAV 5 degraded, stale neighbour 4)
    WHEN `watch --once` runs on each THEN every UAV has a row, pairs and formation errors
    are shown, and the alerts name the degraded UAV and its stale neighbour."""
    rc, out, _ = gcs(capsys, router_ep, "--swarm", "demo", "watch", "--once")
    assert rc == 0
    assert "\x1b[" not in out
    for uid in ("1", "2", "3"):
        assert any(line.split()[:1] == [uid] for line in out.splitlines())
    assert "1-2" in out and "2-3" in out and "leader=1" in out
    assert "alerts: none" in out
    rc, out, _ = gcs(capsys, router_ep, "--swarm", "nay", "watch", "--once")
    assert rc == 0
    assert "DEGRADED uav 5" in out and "STALE NEIGHBOURS at uav 5: 4:2.50s" in out


@pytest.mark.parametrize(("args", "needle"), [
    (["leader", "--altitude", "high"], "argument --altitude"),
    (["leader", "--goto", "1,2,3"], "argument --goto"),
    (["leader"], "at least one of"),
    (["formation", "--shape", "v"], "--spacing"),
    (["watch", "--rate", "50"], "argument --rate"),
    (["--swarm", "a/b", "status"], "argument swarm"),
    (["--scenario", "/nonexistent.toml", "status"], "/nonexistent.toml"),
    (["bogus"], "invalid choice"),
])
def test_bad_arguments_exit_2_naming_them(capsys: pytest.CaptureFixture[str], args: list[str], needle: str) -> None:
    """GIVEN a bad argument WHEN the CLI parses it THEN exit 2 and stderr names it."""
    with pytest.raises(SystemExit) as ei:
        rc = main(["--insecure", "--connect", "tcp/127.0.0.1:1", *args])
        raise SystemExit(rc)
    assert ei.value.code == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def _run_module(*args: str, timeout_s: float = 30.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "ground_station", "--insecure", *args], cwd=REPO_ROOT,
                          capture_output=True, text=True, timeout=timeout_s)


def test_entry_point_exit_codes_without_tracebacks(router_ep: str, refusing: Proc) -> None:
    """GIVEN `python -m ground_station` WHEN it is refused by the agent, finds no router,
    or gets a bad argument THEN it exits 1, 1, 2 with one-line messages, no traceback."""
    p = _run_module("--connect", router_ep, "--swarm", "nay", "leader", "--altitude", "620")
    assert p.returncode == 1 and REJECT_REASON in p.stdout and "Traceback" not in p.stderr
    p = _run_module("--connect", f"tcp/127.0.0.1:{free_port()}", "status")
    assert p.returncode == 1 and "cannot reach the swarm" in p.stderr and "Traceback" not in p.stderr
    p = _run_module("leader", "--heading", "north")
    assert p.returncode == 2 and "argument --heading" in p.stderr and "Traceback" not in p.stderr


def test_watch_redraws_until_sigint_then_exits_0(router_ep: str, swarm: Proc) -> None:
    """GIVEN `watch --rate 5` running WHEN a few frames were drawn and SIGINT arrives
    THEN it exits 0 without a traceback."""
    import signal

    from tests.helpers_procs import start_module

    proc = start_module("ground_station", "--insecure", "--connect", router_ep, "--swarm", "demo", "watch", "--rate", "5",
                        ready="zenflock watch")
    try:
        proc.wait_line("zenflock watch", 5.0)  # a second frame: it redraws
        proc.signal(signal.SIGINT)
        assert proc.popen.wait(timeout=10) == 0
        err = proc.stderr_text()
    finally:
        proc.close()
    assert "Traceback" not in err


async def test_ground_station_api(router_ep: str, swarm: Proc, refusing: Proc) -> None:
    """GIVEN the library API WHEN commands are sent THEN seqs grow across instances and
    are echoed, a refusal raises AgentRejectedError carrying the replies (check=False
    returns them instead), and a local rejection raises before sending."""
    from ground_station.client import AgentRejectedError, GroundStation
    from zenflock.errors import CommandRejectedError
    from zenflock.security.runtime import NetSecurity

    async with GroundStation(swarm="demo", security=NetSecurity.insecure("demo"), connect=router_ep) as gs:
        replies = await gs.leader(airspeed_mps=60.0)
        assert [r.uav_id for r in replies] == [1] and replies[0].seq == gs.sent[-1].seq
        rows = await gs.formation("v", 15.0, {2: 1.0})
        assert sorted(r.uav_id for r in rows) == [1, 2, 3]
        first_seq = gs.sent[0].seq
    async with GroundStation(swarm="nay", security=NetSecurity.insecure("nay"), connect=router_ep) as gs2:
        with pytest.raises(AgentRejectedError) as ei:
            await gs2.leader(altitude_m=620.0)
        assert REJECT_REASON in ei.value.reason and ei.value.replies[0].uav_id == 4
        assert gs2.sent[0].seq > first_seq
        replies = await gs2.leader(altitude_m=630.0, check=False)
        assert not replies[0].accepted
        n_sent = len(gs2.sent)
        with pytest.raises(CommandRejectedError):
            await gs2.leader(waypoint=(1e7, 0.0))
        assert len(gs2.sent) == n_sent


@pytest.fixture(scope="module")
def late(router_ep: str) -> Iterator[Proc]:
    """Swarm 'late': UAVs 7, 8, 9; 9 misses the first cmd/swarm query (`--late-swarm`)."""
    with running_fake_swarm(router_ep, "--swarm", "late", "--uavs", "7,8,9", "--late-swarm", "9",
                            "--no-bridge") as proc:
        yield proc


async def test_a_receiver_that_missed_a_swarm_command_gets_it_again_with_the_same_seq(
        router_ep: str, late: Proc) -> None:
    """GIVEN swarm 'late' whose UAV 9 misses the first cmd/swarm query (no reply, no error)
    WHEN a hold is sent and then `send_until_answered` expects 7, 8, 9 THEN the first send
    hears 7 and 8 only; the resend (same seq) brings 9's acceptance after 2 attempts, and 7
    (which had it) is asked again but executes it once (one seq, two receipts, the second a
    duplicate); a UAV that never answers (10) is reported `missing` after the attempts."""
    from ground_station.client import GroundStation
    from zenflock import messages as msgs
    from zenflock.security.runtime import NetSecurity

    async with GroundStation(swarm="late", security=NetSecurity.insecure("late"), connect=router_ep) as gs:
        msg = gs.stamped(msgs.SwarmCommand(seq=0, stamp_s=0.0, sender="x", action="hold"))
        first = await gs.send(msg, restamp=False)
        assert sorted(r.uav_id for r in first) == [7, 8]
        got = await gs.send_until_answered(msg, first, expected=lambda: {7, 8, 9}, keep_on=lambda: True)
        assert sorted(got.replies) == [7, 8, 9] and got.replies[9].accepted and got.replies[9].seq == msg.seq
        assert got.attempts == 2 and got.resent_for == [[9]] and got.missing == []
        assert queries(late, "swarm") == [msg.seq, msg.seq]
        again = await gs.send(msg, check=False, restamp=False)  # every receiver had it: duplicates
        assert sorted(r.uav_id for r in again) == [7, 8, 9] and all(r.duplicate for r in again)
        msg2 = gs.stamped(msgs.SwarmCommand(seq=0, stamp_s=0.0, sender="x", action="resume"))
        first2 = await gs.send(msg2, restamp=False)
        got2 = await gs.send_until_answered(msg2, first2, expected=lambda: {7, 8, 9, 10}, keep_on=lambda: True,
                                            attempts=3)
        assert got2.attempts == 3 and got2.missing == [10] and sorted(got2.replies) == [7, 8, 9]
        stopped = await gs.send_until_answered(msg2, first2, expected=lambda: {10}, keep_on=lambda: False)
        assert stopped.attempts == 1 and stopped.missing == [10]  # not resent once it is due


async def test_the_swarm_command_of_a_watching_station_reaches_the_receiver_that_missed_it(
        router_ep: str) -> None:
    """GIVEN a fresh swarm whose UAV 9 misses the first cmd/swarm query, and a ground
    station that watches it (as `zenflock-gcs hold` does: it waits for states first) WHEN
    `hold` is sent THEN the station's own resend (same seq) gets 9's reply too: the command
    returns the replies of 7, 8 and 9."""
    from ground_station.client import GroundStation
    from zenflock.security.runtime import NetSecurity

    with running_fake_swarm(router_ep, "--swarm", "late2", "--uavs", "7,8,9", "--late-swarm", "9", "--no-bridge") as p:
        async with GroundStation(swarm="late2", security=NetSecurity.insecure("late2"), connect=router_ep) as gs:
            await gs.wait_for_states(2.0)
            assert gs.view.alive_ids() == [7, 8, 9]
            replies = await gs.swarm("hold")
            assert [r.uav_id for r in replies] == [7, 8, 9] and all(r.accepted for r in replies)
            seq = gs.sent[-1].seq
            assert queries(p, "swarm") == [seq, seq]  # asked twice, the same seq
