"""Start and stop Python subprocesses for tests, and never leave one running.

``with running("zenflock.net.router", "--listen", ep, ready="ROUTER READY") as p:`` starts
``sys.executable -m MODULE ARGS``, waits (bounded) for a stdout line containing `ready`,
and on exit terminates the process (SIGTERM, then SIGKILL after a grace period), even
when the test fails. Stdout lines are collected by a reader thread; stderr goes to a
temp file that is quoted in error messages.

Security, as in production: every child gets ``$ZENFLOCK_KEYS`` = one key folder for the
whole test session (`swarm_keys`, UAVs 1..10), so agents, bridge and ground tools open
mutual TLS with the swarm's access control unless a test passes ``--insecure``;
`secure_endpoint` gives a free ``tls/`` endpoint, `security(swarm)` the in-process
settings. `loopback_endpoint` (plain ``tcp/``) is for the tests of the Zenoh layer itself.

`wait_exit(proc)` and `wait_until(pred)` wait (bounded, in a running event loop) and say
how long it took; `run_into_closed_pipe` runs a command line whose stdout reader is gone.

Ports: `free_port` (TCP) and `free_udp_port` give one port that was free a moment ago;
`free_port_offset` a MAVLink port offset whose whole UDP block was free a moment ago and
shares no port with any other block handed out in this test session.
"""

from __future__ import annotations

import asyncio
import atexit
import contextlib
import functools
import os
import queue
import random
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

from zenflock.mav.ports import PortPlan
from zenflock.security import pki
from zenflock.security.runtime import KEYS_ENV, NetSecurity

REPO_ROOT = Path(__file__).resolve().parent.parent
#: the UAVs the test session's keys are issued for (every shipped scenario fits)
TEST_UAV_IDS = tuple(range(1, 11))


@functools.cache
def swarm_keys() -> Path:
    """The test session's key folder (made once per test process, removed at exit)."""
    d = Path(tempfile.mkdtemp(prefix="zenflock-test-keys-"))
    pki.init_keys(d, uav_ids=TEST_UAV_IDS)
    atexit.register(shutil.rmtree, d, True)
    return d


def security(swarm: str) -> NetSecurity:
    """Secure settings of the test session's keys for `swarm` (``.client("gcs", ...)``)."""
    return NetSecurity.secure(swarm_keys(), swarm)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


#: lowest offset `free_port_offset` draws: clear of the unshifted plan (14550..15854), which
#: PX4 SITL or a `zenflock up` without --port-offset on this host may hold
PORT_OFFSET_MIN = 1400
_offset_rng = random.Random()  # seeded from the OS: parallel sessions draw differently
_offset_lock = threading.Lock()
_ports_handed_out: set[int] = set()  # every port of every block handed out in this session


def mav_ports(port_offset: int, *, n_uavs: int = len(TEST_UAV_IDS)) -> set[int]:
    """The UDP ports of `PortPlan(port_offset=port_offset)` for UAVs 1..n_uavs: the GCS
    stream, each bridge (autopilot) side and each agent side."""
    plan = PortPlan(port_offset=port_offset)
    ids = range(1, n_uavs + 1)
    return {plan.gcs_stream_port, *map(plan.vehicle_port, ids), *map(plan.agent_port, ids)}


def _udp_port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # no SO_REUSEADDR: a held port fails
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _ephemeral_port_min() -> int:
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def free_port_offset(*, n_uavs: int = len(TEST_UAV_IDS), shifts: Sequence[int] = (0,), tries: int = 500) -> int:
    """A MAVLink port offset (``--port-offset``) whose whole block was free a moment ago.

    The block of offset o is every port of `mav_ports(o + s, n_uavs=n_uavs)` for s in
    `shifts`: 14550+o (GCS stream), 14600+k+o (bridge side), 15600+k+o (agent side) for
    k = 1..n_uavs, UDP on 127.0.0.1. Pass ``shifts=(0, AGENT_PORT_SHIFT)`` for a ``--net``
    run, whose agents sit at o + AGENT_PORT_SHIFT behind the relays
    (zenflock/netem/runplan.py).

    Every port of a candidate is bound and released again, so "free" only means that
    nobody held it a moment ago: another program may take one before the test's processes
    bind it (they then fail with a bind error, not with crossed links). Within this test
    session no two blocks handed out share a port, so tests running side by side in one
    session never collide. Candidates are drawn at random from PORT_OFFSET_MIN up to where
    the block would reach the kernel's ephemeral range (where `free_port` ports and unbound
    client sockets land), so that parallel test sessions rarely try the same block.
    """
    top = _ephemeral_port_min() - 1 - (PortPlan().agent_base + n_uavs + max(shifts))
    if top < PORT_OFFSET_MIN or min(shifts) < 0:
        raise ValueError(f"no room for a MAVLink block of {n_uavs} UAVs with shifts {tuple(shifts)}")
    with _offset_lock:
        for _ in range(tries):
            offset = _offset_rng.randint(PORT_OFFSET_MIN, top)
            block = set().union(*(mav_ports(offset + s, n_uavs=n_uavs) for s in shifts))
            if block.isdisjoint(_ports_handed_out) and all(map(_udp_port_free, sorted(block))):
                _ports_handed_out.update(block)
                return offset
    raise RuntimeError(f"no MAVLink port offset with a free block of {n_uavs} UAVs in {tries} tries")


def loopback_endpoint() -> str:
    """A free plain ``tcp/`` endpoint (Zenoh-layer tests; insecure)."""
    return f"tcp/127.0.0.1:{free_port()}"


def secure_endpoint() -> str:
    """A free ``tls/`` endpoint (the swarm's processes, secure by default)."""
    return f"tls/127.0.0.1:{free_port()}"


class Proc:
    """A started Python subprocess with line access to its stdout."""

    def __init__(self, args: Sequence[str], *, env: dict[str, str] | None = None) -> None:
        self.args = list(args)
        self._stderr = tempfile.TemporaryFile(mode="w+b")
        full_env = dict(os.environ)
        full_env["PYTHONUNBUFFERED"] = "1"
        full_env.setdefault(KEYS_ENV, str(swarm_keys()))
        full_env["PYTHONPATH"] = os.pathsep.join(
            [str(REPO_ROOT), *filter(None, [full_env.get("PYTHONPATH")])]
        )
        full_env.update(env or {})
        self.popen = subprocess.Popen(
            self.args,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=self._stderr,
            cwd=str(REPO_ROOT),
            env=full_env,
            text=True,
            bufsize=1,
        )
        self.lines: list[str] = []
        self._new: queue.Queue[str | None] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    @property
    def pid(self) -> int:
        return self.popen.pid

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            line = line.rstrip("\n")
            self.lines.append(line)
            self._new.put(line)
        self._new.put(None)

    def stderr_text(self) -> str:
        self._stderr.flush()
        self._stderr.seek(0)
        return self._stderr.read().decode(errors="replace")[-4000:]

    def wait_line(self, contains: str, timeout_s: float) -> str:
        """The next stdout line containing `contains` (TimeoutError / RuntimeError on
        timeout / exit, with the process's stderr in the message)."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(
                    f"no line with {contains!r} from {self.args} within {timeout_s} s; "
                    f"stdout={self.lines[-10:]} stderr={self.stderr_text()}"
                )
            try:
                line = self._new.get(timeout=left)
            except queue.Empty:
                continue
            if line is None:
                self._new.put(None)  # keep the end marker for later callers
                raise RuntimeError(
                    f"{self.args} exited (rc={self.popen.wait()}) before {contains!r}; "
                    f"stdout={self.lines[-10:]} stderr={self.stderr_text()}"
                )
            if contains in line:
                return line

    def signal(self, sig: int) -> None:
        if self.popen.poll() is None:
            os.kill(self.popen.pid, sig)

    def kill(self) -> None:
        """SIGKILL and reap."""
        if self.popen.poll() is None:
            self.popen.kill()
        self.popen.wait(timeout=5)

    def stop(self, grace_s: float = 3.0) -> int:
        """SIGCONT (in case it was stopped), SIGTERM, SIGKILL after `grace_s`; the rc."""
        if self.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.popen.pid, signal.SIGCONT)
                self.popen.terminate()
            try:
                self.popen.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(timeout=5)
        self._reader.join(timeout=2)
        return int(self.popen.returncode)

    def close(self) -> None:
        try:
            self.stop()
        finally:
            if self.popen.stdout is not None:
                self.popen.stdout.close()
            self._stderr.close()


def start_module(
    module: str,
    *args: str,
    ready: str | None = None,
    timeout_s: float = 15.0,
    env: dict[str, str] | None = None,
) -> Proc:
    """Start ``sys.executable -m module args``; wait for a `ready` line if given.

    The process is killed if it does not get ready in time.
    """
    proc = Proc([sys.executable, "-m", module, *args], env=env)
    if ready is not None:
        try:
            proc.wait_line(ready, timeout_s)
        except BaseException:
            proc.close()
            raise
    return proc


@contextlib.contextmanager
def running(
    module: str,
    *args: str,
    ready: str | None = None,
    timeout_s: float = 15.0,
    env: dict[str, str] | None = None,
) -> Iterator[Proc]:
    """`start_module` as a context manager that always stops the process."""
    proc = start_module(module, *args, ready=ready, timeout_s=timeout_s, env=env)
    try:
        yield proc
    finally:
        proc.close()


@contextlib.contextmanager
def router(endpoint: str, *extra: str, swarm: str = "demo", timeout_s: float = 15.0) -> Iterator[Proc]:
    """A `zenflock.net.router` process listening on `endpoint`: secure (the session's
    keys, the access control of `swarm`) for a ``tls/`` endpoint, ``--insecure`` for
    ``tcp/``."""
    mode = ["--insecure"] if endpoint.startswith("tcp/") else ["--keys", str(swarm_keys()), "--swarm", swarm]
    with running(
        "zenflock.net.router",
        "--listen",
        endpoint,
        *mode,
        *extra,
        ready="ROUTER READY",
        timeout_s=timeout_s,
    ) as proc:
        yield proc


async def wait_exit(proc: Proc, timeout_s: float) -> int:
    """The exit code of `proc` (AssertionError if it still runs after timeout_s)."""
    deadline = time.monotonic() + timeout_s
    while proc.popen.poll() is None:
        if time.monotonic() > deadline:
            raise AssertionError(f"{proc.args} still running after {timeout_s} s: {proc.stderr_text()}")
        await asyncio.sleep(0.02)
    return int(proc.popen.returncode)


async def wait_until(pred: Callable[[], bool], timeout_s: float, what: str) -> float:
    """Wait for pred (polled every 10 ms); the seconds it took (AssertionError on timeout)."""
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"not within {timeout_s} s: {what}")
        await asyncio.sleep(0.01)
    return time.monotonic() - t0


def run_into_closed_pipe(*argv: str) -> subprocess.CompletedProcess[str]:
    """``sys.executable ARGV`` with stdout into a pipe whose read end is already closed."""
    r, w = os.pipe()
    os.close(r)
    try:
        return subprocess.run([sys.executable, *argv], stdout=w, stderr=subprocess.PIPE, text=True, cwd=REPO_ROOT,
                              env={**os.environ, "PYTHONPATH": str(REPO_ROOT)}, timeout=45)
    finally:
        os.close(w)
