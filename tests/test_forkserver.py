"""The fork server (zenflock/forkserver.py) with real processes: a preloaded parent forks a
child that this process adopts, signals and waits for; a running thread is a refusal that
names it; `zenflock up` forks its agents from it, and --kill-agent still kills one.
"""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tests.helpers_procs import free_port_offset
from tests.helpers_up import zenflock_up, zenflock_up_killing
from zenflock.forkserver import parent_of
from zenflock.launch import spawn, start_fork_server, stop_child, stop_fork_server

FAKE_AGENT = '''
"""A stand-in agent: ready line on stdout, a word on stderr, exits with argv[0] at SIGINT."""
import asyncio, os, signal, sys

def main(argv):
    async def run():
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        print(f"AGENT READY pid={os.getpid()} argv={argv} env={os.environ.get('FAKE_MARK')}", flush=True)
        print("fake agent on stderr", file=sys.stderr, flush=True)
        await stop.wait()
        print("got the signal", flush=True)
        return int(argv[0])
    return asyncio.run(run())
'''

THREADED = '''
import threading, time

def keep_busy():
    time.sleep(60)

threading.Thread(target=keep_busy, name="busy-bee", daemon=True).start()
'''


def _env_with(path: Path) -> dict[str, str]:
    return {"PYTHONPATH": os.pathsep.join([str(path), *filter(None, [os.environ.get("PYTHONPATH")])])}


@pytest.mark.timeout(60)
async def test_forked_child_is_ready_adopted_signalled_and_exits_with_the_agents_code(
        tmp_path: Path, subreaper: None) -> None:
    """GIVEN a fork server that preloaded a stand-in agent module
    WHEN it is asked (as `zenflock up` asks) for `python -m fake_agent 7`
    THEN the child prints its ready line on the pipe spawn reads, its stderr is in its log,
    it is a child of this process (not of the server), in its own session and process
    group, shows the requested command line and environment; SIGINT to its pid stops it
    and its exit code is the 7 its main returned."""
    (tmp_path / "fake_agent.py").write_text(textwrap.dedent(FAKE_AGENT))
    logs = tmp_path / "logs"
    logs.mkdir()
    env = _env_with(tmp_path)
    server, client = await start_fork_server(logs=logs, preload=("fake_agent",),
                                             entries={"fake_agent": "fake_agent:main"}, env=env, timeout_s=30)
    try:
        argv = [sys.executable, "-m", "fake_agent", "7", "--mark"]
        child = await spawn("agent9", argv, logs=logs, ready_prefix="AGENT READY", timeout_s=20,
                            env={**env, "FAKE_MARK": "m42"}, via=client)
        pid = child.proc.pid
        assert child.ready_line.startswith(f"AGENT READY pid={pid} argv=['7', '--mark'] env=m42"), child.ready_line
        assert pid != server.proc.pid
        assert parent_of(pid) == os.getpid()
        assert os.getpgid(pid) == pid and os.getsid(pid) == pid
        cmdline = [a.decode() for a in Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0") if a]
        assert cmdline == argv
        assert child.running

        code = await stop_child(child, sig=signal.SIGINT, grace_s=10)
        assert code == 7 and child.proc.returncode == 7
        text = (logs / "agent9.log").read_text()
        assert "fake agent on stderr" in text and "got the signal" in text and "AGENT READY" in text
        assert f"pid {pid}" in (logs / "forkserver.log").read_text()

        # a second child: the server forks again from the same preloaded state, and a
        # SIGKILL to its process group is an exit code of -9, as for an exec'd child
        child2 = await spawn("agent10", [sys.executable, "-m", "fake_agent", "0"], logs=logs,
                             ready_prefix="AGENT READY", timeout_s=20, env=env, via=client)
        os.killpg(child2.proc.pid, signal.SIGKILL)
        assert await asyncio.wait_for(child2.proc.wait(), 5) == -9
    finally:
        assert await stop_fork_server(server, client, grace_s=10) == 0


@pytest.mark.timeout(60)
async def test_a_thread_running_after_the_preload_is_a_refusal_naming_it(tmp_path: Path) -> None:
    """GIVEN a module whose import starts a thread
    WHEN the fork server preloads it
    THEN it refuses to serve (exit 2 before ready) and its log names the thread, its target
    and the import that started it; and in process, check_fork_safe names a running thread."""
    (tmp_path / "threaded_mod.py").write_text(textwrap.dedent(THREADED))
    logs = tmp_path / "logs"
    logs.mkdir()
    with pytest.raises(Exception, match="exited with code 2 before it was ready"):
        await start_fork_server(logs=logs, preload=("threaded_mod",), env=_env_with(tmp_path), timeout_s=30)
    text = (logs / "forkserver.log").read_text()
    assert "refused" in text and "'busy-bee' (threaded_mod.keep_busy), started while importing threaded_mod" in text

    # in a fresh interpreter: the test process itself may hold threads of earlier tests
    r = subprocess.run([sys.executable, "-c", CHECK_IN_PROCESS], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["refused", "ok"], r.stdout


CHECK_IN_PROCESS = """
import re, threading
from zenflock.forkserver import ForkRefusedError, check_fork_safe
stop = threading.Event()
t = threading.Thread(target=stop.wait, name="lingering", daemon=True)
t.start()
try:
    check_fork_safe()
except ForkRefusedError as e:
    assert re.search(r"2 threads running.*'lingering'", str(e)), str(e)
    print("refused")
stop.set()
t.join()
check_fork_safe()  # one thread again: no refusal
print("ok")
"""


@pytest.mark.timeout(120)
async def test_up_forks_its_agents_and_kill_agent_still_kills_one(tmp_path: Path) -> None:
    """GIVEN `zenflock up --clock lockstep --duration 6 --kill-agent 3@3 --insecure` (the
    fork server is the default)
    WHEN the run ends
    THEN the agents were forked by the fork server (its log names every agent's pid, none is
    the server), each was a child of `up` with the agent's command line; agent 3's pid (the
    fault's) was SIGKILLed (-9), the others exited 0; the summary says how they were started."""
    out = tmp_path / "fs"
    async with zenflock_up_killing(out, kill="3@3", duration_s=6.0) as (run, cmdlines):
        rc = await run.wait_exit(100)
    s = run.summary()
    assert rc in (0, 1), run.log_tail()
    launch = s["agent_launch"]
    assert launch["mode"] == "fork server" and launch["exec_fallbacks"] == {}, launch
    assert launch["server_exit_code"] == 0
    server_pid = launch["server_pid"]
    forked = (out / "logs" / "forkserver.log").read_text()
    agent_pids = {int(cmd.split("--uav ")[1].split()[0]): pid for pid, cmd in cmdlines.items()
                  if "-m onboard" in cmd and "--uav " in cmd}
    assert set(agent_pids) == {1, 2, 3}, cmdlines  # seen as children of `up`
    for u, pid in agent_pids.items():
        assert pid != server_pid
        assert f"forked onboard.agent:main pid {pid}: --uav {u} " in forked, forked
    f = s["faults"][0]
    assert (f["uav"], f["exit_code"], f["pid"]) == (3, -9, agent_pids[3])
    assert s["exit_codes"] == {"agent1": 0, "agent2": 0, "agent3": -9, "bridge": 0, "recorder": 0, "router": 0}
    assert s["unplanned_exits"] == {}
    for k in (1, 2, 3):
        assert "AGENT READY" in (out / "logs" / f"agent{k}.log").read_text()


@pytest.mark.timeout(120)
async def test_no_fork_server_execs_the_agents_as_before(tmp_path: Path) -> None:
    """GIVEN `zenflock up --no-fork-server --clock lockstep --duration 3 --insecure`
    WHEN the run ends THEN no fork server ran (no logs/forkserver.log), the summary says the
    agents were exec'd and why, and every process exited 0."""
    out = tmp_path / "exec"
    async with zenflock_up(out, clock="lockstep", duration_s=3.0, insecure=True, port_offset=free_port_offset(),
                           extra_args=("--no-fork-server",)) as run:
        rc = await run.wait_exit(100)
    s = run.summary()
    assert rc == 0, run.log_tail()
    assert s["agent_launch"] == {"mode": "exec", "reason": "fork server off (--no-fork-server or ZENFLOCK_FORK_SERVER=0)"}
    assert not (out / "logs" / "forkserver.log").exists()
    assert s["exit_codes"] == {"agent1": 0, "agent2": 0, "agent3": 0, "bridge": 0, "recorder": 0, "router": 0}


def test_the_agent_preload_holds_the_whole_core_stack() -> None:
    """The fork server preloads `zenflock.launch.AGENT_PRELOAD`; what those imports load is
    shared by every forked agent, what an agent imports after the fork is its own. Importing
    them must load the decision core, filterpy and scipy (a lazy import of AgentCore once
    made every agent import 210 modules after the fork, ~30 MB each)."""
    from zenflock.launch import AGENT_PRELOAD

    code = ("import importlib, sys\n"
            f"for m in {AGENT_PRELOAD!r}: importlib.import_module(m)\n"
            "need = ('onboard.core.agent_core', 'onboard.core.formations', 'filterpy.kalman', 'scipy.optimize',"
            " 'zenoh', 'pymavlink.dialects.v20.common')\n"
            "missing = [m for m in need if m not in sys.modules]\n"
            "print(missing); sys.exit(1 if missing else 0)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
