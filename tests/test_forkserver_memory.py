"""The memory side of the fork server and of the memory benchmark: the per-mapping breakdown
of /proc/PID/smaps (`zenflock.bench.measure.smaps_breakdown_mb`), glibc's malloc arenas
limited for the server and so for its children (`zenflock.forkserver.tune_malloc`), and the
report a forked child writes on its own memory (`ZENFLOCK_FORKSERVER_MEMORY`).
"""

from __future__ import annotations

import asyncio
import os
import platform
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from zenflock.bench.measure import (
    SMAPS_CATEGORIES,
    smaps_breakdown_mb,
    smaps_category,
    smaps_rollup_mb,
)
from zenflock.forkserver import MALLOC_ARENA_MAX, MALLOC_ENV, MEMORY_ENV
from zenflock.launch import spawn, start_fork_server, stop_child, stop_fork_server

GLIBC = platform.libc_ver()[0] == "glibc"

FAKE_AGENT = '''
import asyncio, os, signal

def main(argv):
    async def run():
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        loop.add_signal_handler(signal.SIGINT, stop.set)
        print(f"AGENT READY pid={os.getpid()}", flush=True)
        await stop.wait()
        return 0
    return asyncio.run(run())
'''

#: 8 threads that each hold small malloc'd blocks (bytes of 600 B: above pymalloc's 512 B)
#: at the same time, then the count of glibc thread arenas in /proc/self/maps: an arena is an
#: anonymous rw-p mapping followed by the ---p rest of its 64 MiB reservation.
ARENAS = """
import sys, threading
from zenflock.forkserver import tune_malloc
print(tune_malloc())
barrier = threading.Barrier(9)
def work():
    held = [bytes(600) for _ in range(2000)]
    barrier.wait()
    barrier.wait()
ts = [threading.Thread(target=work) for _ in range(8)]
for t in ts:
    t.start()
barrier.wait()
maps = []
for line in open("/proc/self/maps"):
    f = line.split()
    a, b = (int(x, 16) for x in f[0].split("-"))
    maps.append((a, b, f[1], len(f) > 5))
arenas = sum(1 for (a, b, p, named), (a2, b2, p2, named2) in zip(maps, maps[1:])
             if p.startswith("rw") and p2.startswith("---") and not named and not named2
             and b == a2 and b2 - a == 64 << 20)
barrier.wait()
for t in ts:
    t.join()
print(arenas)
"""


def _arenas(env: dict[str, str]) -> tuple[str, int]:
    base = {k: v for k, v in os.environ.items() if k not in ("MALLOC_ARENA_MAX", "GLIBC_TUNABLES", MALLOC_ENV)}
    r = subprocess.run([sys.executable, "-c", ARENAS], capture_output=True, text=True, timeout=60,
                       env={**base, **env})
    assert r.returncode == 0, r.stderr
    said, count = r.stdout.split("\n")[:2]
    return said, int(count)


def test_smaps_breakdown_adds_up_to_the_rollup() -> None:
    """GIVEN this process WHEN its smaps is broken down by kind of mapping THEN the kinds'
    RSS add up to smaps_rollup's (within what the process allocates between the two reads),
    every kind is a known one and the anonymous memory and the heap are among them."""
    pid = os.getpid()
    b = smaps_breakdown_mb(pid)
    r = smaps_rollup_mb(pid)
    assert b is not None and r is not None
    total = b.pop("total")
    assert abs(total["rss_mb"] - r["rss_mb"]) < 1.0
    assert abs(sum(v["rss_mb"] for v in b.values()) - total["rss_mb"]) < 1e-6
    assert set(b) <= {c for c, _ in SMAPS_CATEGORIES} | {"anon", "other"}
    assert "anon" in b and b["anon"]["mappings"] > 0
    for v in b.values():
        assert 0 <= v["private_mb"] <= v["rss_mb"] + 1e-9 and v["private_dirty_mb"] <= v["private_mb"] + 1e-9


def test_smaps_category_names_the_mappings_the_agent_is_made_of() -> None:
    assert smaps_category("") == "anon"
    assert smaps_category("[heap]") == "heap"
    assert smaps_category("[vdso]") == "kernel"
    assert smaps_category("/x/site-packages/zenoh/zenoh.abi3.so") == "zenoh"
    assert smaps_category("/x/site-packages/numpy.libs/libscipy_openblas64_-ff651d7f.so") == "openblas"
    assert smaps_category("/x/site-packages/scipy/linalg/_flapack.cpython-311-x86_64-linux-gnu.so") == "scipy"
    assert smaps_category("/usr/lib/x86_64-linux-gnu/libcrypto.so.3") == "crypto"
    assert smaps_category("/root/.pyenv/versions/3.11.7/lib/libpython3.11.so.1.0") == "libpython"
    assert smaps_category("/usr/lib/locale/C.utf8/LC_CTYPE") == "other"
    assert smaps_breakdown_mb(2**22 + 12345) is None  # no such process


@pytest.mark.skipif(not GLIBC, reason="glibc's malloc arenas")
@pytest.mark.timeout(120)
def test_tune_malloc_limits_the_arenas_of_the_threads() -> None:
    """GIVEN 8 threads holding malloc'd memory at once
    WHEN the process tuned malloc as the fork server does
    THEN they share the MALLOC_ARENA_MAX arenas (the main one and at most one more), where
    glibc alone gives each thread its own (ZENFLOCK_FORKSERVER_MALLOC=0), and a limit the
    environment sets (MALLOC_ARENA_MAX) is left as it is."""
    said, tuned = _arenas({MALLOC_ENV: "1"})
    assert said == f"arena_max={MALLOC_ARENA_MAX}"
    assert tuned <= MALLOC_ARENA_MAX - 1, tuned
    said, plain = _arenas({MALLOC_ENV: "0"})
    assert said.startswith("glibc defaults") and plain >= 4, plain
    said, by_env = _arenas({MALLOC_ENV: "1", "MALLOC_ARENA_MAX": "8"})
    assert said == "arenas as the environment sets them" and by_env >= 4, by_env


@pytest.mark.timeout(60)
async def test_a_forked_child_reports_its_memory_and_inherits_the_arena_limit(tmp_path: Path, subreaper: None) -> None:
    """GIVEN a fork server (its ready line says how malloc is set)
    WHEN it forks a child with ZENFLOCK_FORKSERVER_MEMORY=0.2 in its environment
    THEN 0.2 s later the child's log has one line on its memory: RSS, PSS, anonymous and
    private MB, Python's blocks since the fork, malloc's use and its threads."""
    (tmp_path / "fake_agent.py").write_text(textwrap.dedent(FAKE_AGENT))
    logs = tmp_path / "logs"
    logs.mkdir()
    env = {"PYTHONPATH": os.pathsep.join([str(tmp_path), *filter(None, [os.environ.get("PYTHONPATH")])])}
    server, client = await start_fork_server(logs=logs, preload=("fake_agent",),
                                             entries={"fake_agent": "fake_agent:main"}, env=env, timeout_s=30)
    try:
        if GLIBC and "MALLOC_ARENA_MAX" not in os.environ and MALLOC_ENV not in os.environ:
            assert f"malloc=arena_max={MALLOC_ARENA_MAX}" in server.ready_line, server.ready_line
        child = await spawn("agent1", [sys.executable, "-m", "fake_agent"], logs=logs, ready_prefix="AGENT READY",
                            timeout_s=20, env={**env, MEMORY_ENV: "0.2"}, via=client)
        text = ""
        for _ in range(100):
            text = (logs / "agent1.log").read_text()
            if "after the fork" in text:
                break
            await asyncio.sleep(0.1)
        line = next((ln for ln in text.splitlines() if "memory 0.2 s after the fork" in ln), None)
        assert line is not None, text
        assert "rss " in line and " pss " in line and " anon " in line and " private " in line
        assert "since the fork)" in line and "threads " in line
        if GLIBC:
            assert "malloc in use " in line
        assert await stop_child(child, sig=signal.SIGINT, grace_s=10) == 0
    finally:
        assert await stop_fork_server(server, client, grace_s=10) == 0
