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
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import os
import queue
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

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
