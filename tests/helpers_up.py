"""`zenflock up` as a subprocess for the end-to-end tests (tests/test_runtime_runs.py,
tests/test_runtime_inputs.py), and what a run leaves behind.

``async with zenflock_up(out, clock="lockstep", duration_s=10, port_offset=free_port_offset()) as run:``
runs ``python -m zenflock.cli up ... --quiet`` on a free router port (secure unless
``insecure=True``) and the given MAVLink port offset; `run` (an `UpRun`) waits for the
agents, reads the reports in OUT and, in `finally`, stops `up` and every child of the run,
also when `up` itself has to be killed. `read_truth` reads truth.csv, `assert_clean_exit`
checks that the run and every process of it exited 0.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import json
import os
import signal
import sys
import time
from collections import defaultdict
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tests.helpers_procs import REPO_ROOT, free_port, free_port_offset

SWARM = "demo"  # the default scenario's swarm id
UAVS = (1, 2, 3)
LEADER = 1


def _children_of(pid: int) -> list[int]:
    """Direct children of `pid` (from /proc)."""
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid:
            out.append(int(d))
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode("utf-8", "replace")
    except OSError:
        return ""


@dataclass
class UpRun:
    """A `zenflock up` subprocess and its report folder."""

    proc: asyncio.subprocess.Process
    out: Path
    router: str
    port_offset: int
    log_path: Path
    children: set[int] = field(default_factory=set)

    @property
    def client_json(self) -> Path:
        """The observer's config (read only)."""
        return self.out / "zenoh-client.json5"

    @property
    def gcs_json(self) -> Path:
        """The ground station's config (the identity that commands)."""
        return self.out / "zenoh-gcs.json5"

    def log_tail(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-3000:]
        except OSError:
            return ""

    def read_json(self, name: str) -> dict[str, Any]:
        return json.loads((self.out / name).read_text(encoding="utf-8"))

    def summary(self) -> dict[str, Any]:
        return self.read_json("summary.json")

    def agent(self, k: int) -> dict[str, Any]:
        return self.read_json(f"agent{k}.json")

    def _ours(self, pid: int) -> bool:
        """Whether pid is still a process of this run (not a reused pid)."""
        cmd = _cmdline(pid)
        return bool(cmd) and (self.router in cmd or str(self.out) in cmd)

    def remember_children(self) -> None:
        # `zenflock up` starts its children in their own sessions: remember them by id,
        # so that they can be killed even if `up` itself has to be killed
        if self.proc.returncode is None:
            self.children.update(_children_of(self.proc.pid))

    async def wait_exit(self, timeout_s: float) -> int:
        """The exit code of `zenflock up` (AssertionError if it runs longer than timeout_s)."""
        try:
            return await asyncio.wait_for(self.proc.wait(), timeout_s)
        except TimeoutError:
            raise AssertionError(f"zenflock up still running after {timeout_s} s:\n{self.log_tail()}") from None

    async def wait_ready(self, timeout_s: float = 40.0) -> float:
        """Until every agent printed AGENT READY (logs/agent<k>.log); the seconds it took."""
        t0 = time.monotonic()
        logs = self.out / "logs"
        while True:
            ready = 0
            for k in UAVS:
                p = logs / f"agent{k}.log"
                if p.exists() and "AGENT READY" in p.read_text(errors="replace"):
                    ready += 1
            if ready == len(UAVS):
                return time.monotonic() - t0
            if self.proc.returncode is not None:
                raise AssertionError(f"zenflock up exited ({self.proc.returncode}) before the agents were ready:\n"
                                     f"{self.log_tail()}")
            if time.monotonic() - t0 > timeout_s:
                raise AssertionError(f"agents not ready within {timeout_s} s:\n{self.log_tail()}")
            await asyncio.sleep(0.1)

    async def stop(self) -> None:
        """SIGINT to `up` (it stops its children), SIGKILL after a grace period; then
        SIGKILL any child of the run still alive."""
        self.remember_children()
        if self.proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.proc.pid, signal.SIGINT)
            try:
                await asyncio.wait_for(self.proc.wait(), 20.0)
            except TimeoutError:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(self.proc.pid, signal.SIGKILL)
                await asyncio.wait_for(self.proc.wait(), 5.0)
        for pid in sorted(self.children):
            if self._ours(pid):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)


@contextlib.asynccontextmanager
async def zenflock_up(out: Path, *, clock: str, duration_s: float, port_offset: int,
                      seed: int | None = None, scenario: str = "default", insecure: bool = False,
                      extra_args: Sequence[str] = (), cmdlines: dict[int, str] | None = None) -> AsyncIterator[UpRun]:
    """`python -m zenflock.cli up ... --quiet` on its own router port and port offset;
    secure (its keys in OUT/keys) unless `insecure`; `extra_args` go on the command line.
    With `cmdlines`, the command line of every child seen while it ran is put there
    ({pid: command line}). Everything of the run is stopped in `finally`."""
    router = f"{'tcp' if insecure else 'tls'}/127.0.0.1:{free_port()}"
    argv = [sys.executable, "-m", "zenflock.cli", "up", "--scenario", scenario, "--clock", clock,
            "--duration", f"{duration_s:g}", "--out", str(out), "--router", router,
            "--port-offset", str(port_offset), "--quiet", *(["--insecure"] if insecure else []), *extra_args]
    if seed is not None:
        argv += ["--seed", str(seed)]
    log_path = out.parent / f"{out.name}-up.log"
    env = {**os.environ, "PYTHONUNBUFFERED": "1",
           "PYTHONPATH": os.pathsep.join([str(REPO_ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    with log_path.open("wb") as fh:
        proc = await asyncio.create_subprocess_exec(*argv, stdin=asyncio.subprocess.DEVNULL, stdout=fh, stderr=fh,
                                                    cwd=str(REPO_ROOT), env=env, start_new_session=True)
    run = UpRun(proc=proc, out=out, router=router, port_offset=port_offset, log_path=log_path)

    async def watch_children() -> None:
        while proc.returncode is None:
            run.remember_children()
            if cmdlines is not None:
                for pid in run.children:
                    if pid not in cmdlines and (cmd := _cmdline(pid)):
                        cmdlines[pid] = cmd
            await asyncio.sleep(0.5 if cmdlines is None else 0.2)

    watcher = asyncio.create_task(watch_children())
    try:
        yield run
    finally:
        watcher.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await watcher
        await run.stop()


# ---------------------------------------------------------------------- reading a run


def read_truth(path: Path) -> dict[float, dict[int, dict[str, float]]]:
    """truth.csv -> {run time (s): {uav_id: row}}; realtime stamps are shifted to start at 0."""
    rows: dict[float, dict[int, dict[str, float]]] = defaultdict(dict)
    with path.open(newline="") as f:
        for r in csv.DictReader(f):
            rows[float(r["t_s"])][int(r["uav_id"])] = {k: float(v) for k, v in r.items() if k != "uav_id"}
    t_first = min(rows)
    t0 = t_first if t_first > 1e6 else 0.0
    return {round(t - t0, 6): per for t, per in sorted(rows.items())}


def assert_clean_exit(run: UpRun, rc: int) -> dict[str, Any]:
    """`up` exited 0 and every process of the run exited 0; the summary."""
    assert rc == 0, run.log_tail()
    s = run.summary()
    assert s["exit_codes"] == {"agent1": 0, "agent2": 0, "agent3": 0, "bridge": 0, "recorder": 0, "router": 0}
    assert s["passed"] is True and s["safety_failures"] == []
    assert s["interrupted"] is False
    return s


@contextlib.asynccontextmanager
async def zenflock_up_killing(out: Path, *, kill: str, duration_s: float, scenario: str = "default",
                              clock: str = "lockstep", secure: bool = False,
                              port_offset: int | None = None) -> AsyncIterator[tuple[UpRun, dict[int, str]]]:
    """`zenflock_up` with `--kill-agent KILL` (insecure unless `secure`); yields the run and
    {pid: command line} of every child seen while it ran. port_offset: the MAVLink offset
    (default: a free block, `free_port_offset`)."""
    cmdlines: dict[int, str] = {}
    async with zenflock_up(out, clock=clock, duration_s=duration_s, scenario=scenario, insecure=not secure,
                           port_offset=free_port_offset() if port_offset is None else port_offset,
                           extra_args=("--kill-agent", kill), cmdlines=cmdlines) as run:
        yield run, cmdlines


def truth_series(path: Path) -> dict[int, Any]:
    """truth.csv -> {uav: (T, 5) array of t_s, x_m, y_m, h_m, heading_deg}."""
    import numpy as np

    rows: dict[int, list[tuple[float, ...]]] = {}
    with path.open(newline="") as f:
        for r in csv.DictReader(f):
            rows.setdefault(int(r["uav_id"]), []).append(
                (float(r["t_s"]), float(r["x_m"]), float(r["y_m"]), float(r["h_m"]), float(r["heading_deg"])))
    return {u: np.array(v) for u, v in rows.items()}
