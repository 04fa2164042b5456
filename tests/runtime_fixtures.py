"""Real zenflock runs for the runtime fault tests (tests/test_runtime_faults.py).

`live_run(opts)` starts router, recorder, bridge and one agent per UAV through
`zenflock.launch.Run` and always stops them (Run.stop, then SIGKILL to the process group of
anything of this run still alive, including processes a failed start left behind).
`watch(run)` is a real `GroundStation` client of the run's router. The helpers measure
what the tests assert: truth-based separation and slot errors (local ENU metres, slots in
the leader's frame from `onboard.core.horizontal`), liveliness events in the agents' logs
(wall-clock seconds), and waits that return how long they took.

Frame: local ENU (x east, y north, h up), metres; times are wall/monotonic seconds.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import re
import signal
import time
from collections.abc import AsyncIterator, Callable, Iterable, Mapping
from datetime import datetime
from pathlib import Path

from ground_station.client import GroundStation, SwarmView
from onboard.core.horizontal import slot_offsets, slot_position
from onboard.core.slots import SlotPlan, slot_offset
from onboard.core.types import KinematicState
from tests.helpers_procs import secure_endpoint
from zenflock.config import load_scenario
from zenflock.launch import Child, Run, UpOptions, spawn, stop_child
from zenflock.messages import Truth

#: Wall seconds any run may take to start (router, recorder, bridge, three agents).
START_TIMEOUT_S = 60.0
#: Wall seconds Run.stop may take before everything left is SIGKILLed.
STOP_TIMEOUT_S = 30.0


def up_options(out: Path, *, port_offset: int, duration_s: float, scenario: str = "default",
               extra_agent_args: Iterable[str] = ()) -> UpOptions:
    """Options of a quiet, secure realtime run on a fresh loopback router endpoint."""
    sc = load_scenario(scenario)
    return UpOptions(scenario=sc, scenario_arg=scenario, clock="realtime", duration_s=duration_s,
                     out=out, router=secure_endpoint(), port_offset=port_offset, seed=None,
                     lockstep_timeout_s=2.0, quiet=True, extra_agent_args=tuple(extra_agent_args))


def _my_children() -> set[int]:
    """Pids of the live direct children of this (pytest) process."""
    me = os.getpid()
    out: set[int] = set()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        # pid (comm) state ppid ...: comm may hold spaces, so split after the last ')'
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[1]) == me and fields[0] != "Z":
            out.add(int(d.name))
    return out


def kill_group(pid: int, sig: int = signal.SIGKILL) -> None:
    """Signal the process group of a child started with start_new_session (pgid = pid)."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pid, sig)


@contextlib.asynccontextmanager
async def live_run(opts: UpOptions) -> AsyncIterator[Run]:
    """A started `Run`; stopped on exit, whatever happened."""
    before = _my_children()
    run = Run(opts)
    try:
        await asyncio.wait_for(run.start(), START_TIMEOUT_S)
        yield run
    finally:
        for child in run.children.values():
            if child.running:
                kill_group(child.proc.pid, signal.SIGCONT)  # a SIGSTOPped child cannot stop itself
        try:
            await asyncio.wait_for(run.stop(), STOP_TIMEOUT_S)
        finally:
            for child in run.children.values():
                if child.running:
                    kill_group(child.proc.pid)
            ours = {c.proc.pid for c in run.children.values()}
            for pid in _my_children() - before - ours:  # e.g. agents of a start that failed half-way
                kill_group(pid)
                with contextlib.suppress(ChildProcessError):
                    os.waitpid(pid, 0)


def argv_of(child: Child) -> list[str]:
    """The exact command line a child runs (to start it again with the same args)."""
    raw = Path(f"/proc/{child.proc.pid}/cmdline").read_bytes()
    return [a.decode() for a in raw.split(b"\0") if a]


async def respawn_agent(run: Run, uav_id: int, argv: list[str]) -> Child:
    """Start agent `uav_id` again with `argv` (its log appended); Run.stop stops it."""
    child = await spawn(f"agent{uav_id}", argv, logs=run.logs, ready_prefix="AGENT READY", timeout_s=30)
    run.children[f"agent{uav_id}"] = child
    return child


async def restart_router(run: Run) -> tuple[Child, float]:
    """A new router on the run's endpoint (replacing the dead one in Run.children);
    returns it and the monotonic time it printed ROUTER READY."""
    child = await spawn("router", run.router_argv(), logs=run.logs, ready_prefix="ROUTER READY", timeout_s=20)
    ready = time.monotonic()
    run.children["router"] = child
    return child, ready


async def kill_child(child: Child, sig: int = signal.SIGKILL) -> float:
    """Send sig to the child's process group; returns the monotonic time it was sent."""
    t = time.monotonic()
    kill_group(child.proc.pid, sig)
    if sig == signal.SIGKILL:
        await asyncio.wait_for(child.proc.wait(), 5.0)
    return t


async def stop_clean(child: Child, grace_s: float = 5.0) -> int | None:
    """SIGINT and wait (SIGKILL after grace_s, which makes the code negative)."""
    return await stop_child(child, grace_s=grace_s)


@contextlib.asynccontextmanager
async def watch(run: Run) -> AsyncIterator[GroundStation]:
    """A real ground station client of the run's router, watching the swarm."""
    async with GroundStation(swarm=run.o.scenario.swarm, config_file=run.gcs_json, watch=True,
                             reply_timeout_s=1.0) as gs:
        await gs.wait_for_states(10.0)
        yield gs


async def wait_until(pred: Callable[[], bool], timeout_s: float, what: str, *, poll_s: float = 0.005) -> float:
    """Wait for pred(); the monotonic time it first held (AssertionError on timeout)."""
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout_s:g} s: {what}")
        await asyncio.sleep(poll_s)
    return time.monotonic()


# ---------------------------------------------------------------------- truth measures

def kinematic(t: Truth) -> KinematicState:
    return KinematicState(uav_id=t.uav_id, stamp_s=t.stamp_s, x_m=t.x_m, y_m=t.y_m, h_m=t.h_m,
                          vx_mps=t.vx_mps, vy_mps=t.vy_mps, vh_mps=t.vh_mps)


def truth_snapshot(view: SwarmView, ids: Iterable[int]) -> dict[int, KinematicState] | None:
    """The truth of every UAV in ids from ONE bridge tick (same stamp), else None: at
    56 m/s a 50 ms mismatch is 2.8 m of error."""
    ts = [view.uavs[u].truth if u in view.uavs else None for u in ids]
    if any(t is None for t in ts):
        return None
    stamps = {t.stamp_s for t in ts if t is not None}
    if max(stamps) - min(stamps) > 1e-6:
        return None
    return {t.uav_id: kinematic(t) for t in ts if t is not None}


def min_distance_m(states: dict[int, KinematicState]) -> float:
    """Minimum 3D distance over every pair (m)."""
    pts = list(states.values())
    d = math.inf
    for i in range(len(pts)):
        for j in range(i + 1, len(pts)):
            a, b = pts[i], pts[j]
            d = min(d, math.dist((a.x_m, a.y_m, a.h_m), (b.x_m, b.y_m, b.h_m)))
    return d


def slot_errors_m(states: dict[int, KinematicState], *, leader_id: int, followers: Iterable[int],
                  shape: str, spacing_m: float, slots: Mapping[int, int] | None = None) -> dict[int, float]:
    """Horizontal distance (m) of each follower from its slot around the leader's truth;
    slots by sorted follower ids (onboard.core.horizontal.slot_offsets), or `slots`
    (follower -> canonical slot index, onboard.core.slots) after a loss or a succession,
    where the agents' slot plan assigns them by least travel."""
    if slots is not None:
        offs = {u: slot_offset(k, spacing_m) for u, k in slots.items()}
    else:
        offs = slot_offsets(sorted(followers), shape=shape, spacing_m=spacing_m)
    lead = states[leader_id]
    out = {}
    for u, off in offs.items():
        sx, sy = slot_position(lead, off)
        out[u] = math.hypot(states[u].x_m - sx, states[u].y_m - sy)
    return out


def slots_after(events: Iterable[tuple[int, Iterable[int]]], *, spacing_m: float) -> dict[int, int]:
    """The slot plan the agents compute after a sequence of (leader, live followers) events
    (onboard.core.slots.SlotPlan, least travel; the first event is the start)."""
    plan = SlotPlan()
    out: dict[int, int] = {}
    for leader_id, followers in events:
        out = dict(plan.update(leader_id=leader_id, followers=followers, spacing_m=spacing_m))
    return out


class TruthMonitor:
    """Samples the ground station's truth view in the background (every 20 ms): the
    minimum pair distance and the slot errors, between `mark()`s."""

    def __init__(self, view: SwarmView, ids: Iterable[int], *, shape: str, spacing_m: float) -> None:
        self.view = view
        self.ids = tuple(ids)
        self.shape = shape
        self.spacing_m = spacing_m
        self.leader_id = 1
        self.followers: tuple[int, ...] = ()
        self.slots: dict[int, int] | None = None
        self.min_dist_m = math.inf
        self.max_slot_err_m: dict[int, float] = {}
        self.last_slot_err_m: dict[int, float] = {}
        self.last_stamp_s = -math.inf
        self.samples = 0
        self._task: asyncio.Task[None] | None = None

    def mark(self, *, leader_id: int | None = None, followers: Iterable[int] | None = None,
             slots: Mapping[int, int] | None = None) -> None:
        """Start a new window (and set who leads, which followers are slotted and, after a
        loss or succession, which slot each holds: `slot_errors_m`)."""
        if leader_id is not None:
            self.leader_id = leader_id
        if followers is not None:
            self.followers = tuple(followers)
            self.slots = dict(slots) if slots is not None else None
        self.min_dist_m = math.inf
        self.max_slot_err_m = {}
        self.samples = 0

    def _sample(self) -> None:
        snap = truth_snapshot(self.view, self.ids)
        if snap is None:
            return
        stamp = next(iter(snap.values())).stamp_s
        if stamp <= self.last_stamp_s:
            return
        self.last_stamp_s = stamp
        self.samples += 1
        self.min_dist_m = min(self.min_dist_m, min_distance_m(snap))
        if self.followers:
            errs = slot_errors_m(snap, leader_id=self.leader_id, followers=self.followers,
                                 shape=self.shape, spacing_m=self.spacing_m, slots=self.slots)
            self.last_slot_err_m = errs
            for u, e in errs.items():
                self.max_slot_err_m[u] = max(self.max_slot_err_m.get(u, 0.0), e)

    async def _loop(self) -> None:
        while True:
            self._sample()
            await asyncio.sleep(0.02)

    def __enter__(self) -> TruthMonitor:
        self._task = asyncio.get_running_loop().create_task(self._loop())
        return self

    def __exit__(self, *_exc: object) -> None:
        if self._task is not None:
            self._task.cancel()

    async def wait_slots(self, limit_m: float, *, hold_s: float, timeout_s: float, what: str) -> float:
        """Until every slotted follower is within limit_m of its slot for hold_s on end;
        returns the monotonic time the holding stretch began."""
        deadline = time.monotonic() + timeout_s
        since: float | None = None
        while True:
            now = time.monotonic()
            errs = self.last_slot_err_m
            ok = bool(errs) and set(errs) == set(self.followers) and max(errs.values()) < limit_m
            if ok:
                since = now if since is None else since
                if now - since >= hold_s:
                    return since
            else:
                since = None
            if now > deadline:
                raise AssertionError(f"not within {timeout_s:g} s: {what} (last slot errors {errs})")
            await asyncio.sleep(0.02)


# ---------------------------------------------------------------------- agents' logs

_LOG_TIME = re.compile(r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) ")


def log_times(path: Path, contains: str, *, after_wall_s: float = -math.inf) -> list[float]:
    """Wall-clock times (s, ms resolution) of the log lines containing `contains`."""
    out = []
    if not path.exists():
        return out
    for line in path.read_text(errors="replace").splitlines():
        m = _LOG_TIME.match(line)
        if m and contains in line:
            t = datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()
            if t >= after_wall_s - 0.002:
                out.append(t)
    return out


async def wait_log(path: Path, contains: str, *, after_wall_s: float, timeout_s: float) -> float:
    """The wall time of the first such line at or after after_wall_s (waits for it)."""
    deadline = time.monotonic() + timeout_s
    while True:
        ts = log_times(path, contains, after_wall_s=after_wall_s)
        if ts:
            return ts[0]
        if time.monotonic() > deadline:
            raise AssertionError(f"no {contains!r} in {path} within {timeout_s:g} s")
        await asyncio.sleep(0.05)
