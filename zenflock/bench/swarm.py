"""Whole-swarm benchmarks through `zenflock up`'s own orchestration (`zenflock.launch.Run`).

Every run starts what `zenflock up` starts (router, recorder, bridge, one agent process per
UAV, the ground station in this process), on loopback, on a free router port and a free
MAVLink port offset, and stops all of it, also on error. Plots are not drawn.

- `lockstep(n)`: simulated seconds per wall second of a lockstep run, as the bridge
  measures it from the first tick to the last (`bridge.json` "rtf"; start-up excluded);
  beside it the CPU each kind of process burnt per tick, and the machine's busy cores.
- `realtime(n)`: a realtime run at 20 Hz control (generated V scenario, control and state
  rate 20 Hz). Deadline misses are counted over a window that starts 1 s after the
  bridge's first truth sample and ends 1 s before its last, from two snapshots of every
  agent's status queryable (loop ticks, overruns, mean period): a tick is missed when
  its computation overran the period (`loop.overruns`) or when the loop ran fewer ticks
  than 20 Hz asks (it skips ahead when far behind). Separation: no contact and no time
  with two safe-region cylinders overlapping (`summary.json` pairs). Each run carries the
  CPU per agent: `cpu.agent_core_mean` (cores, CPU s per wall s) and
  `cpu.agent_cpu_ms_per_s` (ms of CPU per agent per wall second), over the window.
- `memory`: RSS / PSS / USS of each agent from /proc/<pid>/smaps_rollup during the run
  (medians over the agents), and `by_mapping`: the same split by kind of mapping
  (`zenflock.bench.measure.smaps_breakdown_mb`: heap, anonymous, zenoh's, numpy's... .so);
  `memory_floor()`: the same for bare interpreters importing parts of the agent's stack,
  for processes forked from one preloaded parent, and for forked peers of a secure zenoh
  mesh (with `by_mapping` too, to hold against the agent's).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from zenflock.bench.measure import (
    CpuWindow,
    free_tcp_port,
    proc_cpu_s,
    smaps_breakdown_mb,
    smaps_rollup_mb,
    udp_ports_free,
)
from zenflock.bench.scenarios import write_v
from zenflock.config import Scenario, load_scenario
from zenflock.mav.ports import PortPlan

log = logging.getLogger("zenflock.bench")

RT_RATE_HZ = 20.0


def pick_port_offset(ids: tuple[int, ...], *, tries: int = 50) -> int:
    """A MAVLink port offset whose UDP ports (both sides, GCS stream) are free now."""
    rng = random.Random()
    base = PortPlan()
    for _ in range(tries):
        off = rng.randrange(2000, 40000, 7)
        ports = [base.gcs_port + off] + [b + u + off for u in ids for b in (base.vehicle_base, base.agent_base)]
        if all(1024 < p < 65535 for p in ports) and udp_ports_free(ports):
            return off
    raise RuntimeError("no free MAVLink port offset found")


def scenario_for(n: int, workdir: Path, *, clock: str) -> tuple[Scenario, str]:
    """Shipped default (3) / v10 (10) in lockstep; a generated V otherwise."""
    if clock == "lockstep" and n in (3, 10):
        name = "default" if n == 3 else "v10"
        return load_scenario(name), name
    rate = RT_RATE_HZ if clock == "realtime" else 50.0
    path = write_v(workdir / f"bench_v{n}_{clock}.toml", n, clock=clock, control_rate_hz=rate, state_rate_hz=20.0)
    return load_scenario(str(path)), str(path.resolve())


class _Sampler:
    """Samples the CPU seconds of the run's processes (and agents' memory) periodically."""

    def __init__(self, pids: dict[str, int], period_s: float) -> None:
        self.pids = pids
        self.period_s = period_s
        self.cpu: dict[str, list[tuple[float, float]]] = {n: [] for n in pids}
        self.mem: dict[str, dict[str, float]] = {}
        #: the last /proc/PID/smaps breakdown of each agent (`smaps_breakdown_mb`)
        self.mappings: dict[str, dict[str, dict[str, float]]] = {}
        self.cpu["bench"] = []

    def sample(self, *, memory: bool) -> None:
        now = time.monotonic()
        for name, pid in self.pids.items():
            c = proc_cpu_s(pid)
            if c is not None:
                self.cpu[name].append((now, c))
            if memory and name.startswith("agent"):
                m = smaps_rollup_mb(pid)
                if m is not None:
                    self.mem[name] = m
                b = smaps_breakdown_mb(pid)
                if b is not None:
                    self.mappings[name] = b
        t = os.times()
        self.cpu["bench"].append((now, t.user + t.system))

    def cores_between(self, t0: float, t1: float) -> dict[str, float]:
        """CPU seconds per wall second of each process over [t0, t1] (nearest samples)."""
        out = {}
        for name, s in self.cpu.items():
            inside = [x for x in s if t0 - 1e-6 <= x[0] <= t1 + 1e-6]
            if len(inside) >= 2 and inside[-1][0] > inside[0][0]:
                out[name] = (inside[-1][1] - inside[0][1]) / (inside[-1][0] - inside[0][0])
        return out

    async def loop(self, stop: asyncio.Event) -> None:
        k = 0
        while not stop.is_set():
            self.sample(memory=k % 4 == 0)
            k += 1
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), self.period_s)
        self.sample(memory=True)


async def _status_snapshot(node: Any, swarm: str) -> dict[int, Any]:
    from zenflock import keys
    from zenflock import messages as msgs

    out: dict[int, Any] = {}
    for r in await node.get(keys.all_status(swarm), timeout_s=3.0):
        if not r.ok:
            continue
        try:
            st = msgs.decode(r.payload, msgs.Status)
        except Exception:  # a malformed reply is just not counted
            continue
        out[st.uav_id] = st.loop
    return out


def _window_loop_stats(a: dict[int, Any], b: dict[int, Any], window_s: float, rate_hz: float) -> dict[str, Any]:
    """Missed deadlines per agent between two status snapshots."""
    per: dict[str, Any] = {}
    for uid, lb in b.items():
        la = a.get(uid)
        if la is None:
            continue
        dticks = lb.ticks - la.ticks
        dover = lb.overruns - la.overruns
        psum_a = la.period_mean_s * max(la.ticks - 1, 0)
        psum_b = lb.period_mean_s * max(lb.ticks - 1, 0)
        rate = dticks / (psum_b - psum_a) if psum_b > psum_a else 0.0
        expected = max(1, round(window_s * rate_hz))
        missed = dover + max(0, expected - dticks)
        per[str(uid)] = {"ticks": dticks, "expected": expected, "overruns": dover, "rate_hz": rate,
                         "miss_rate": missed / expected, "compute_max_ms": lb.compute_max_s * 1e3,
                         "period_max_ms": lb.period_max_s * 1e3}
    return _loop_totals(per)


def _loop_totals(per: dict[str, Any]) -> dict[str, Any]:
    """The swarm's figures of per-agent missed-tick books (`_window_loop_stats`)."""
    total_exp = sum(p["expected"] for p in per.values())
    total_miss = sum(p["miss_rate"] * p["expected"] for p in per.values())
    return {"agents_reporting": len(per), "miss_rate": total_miss / total_exp if total_exp else None,
            "worst_agent_miss_rate": max((p["miss_rate"] for p in per.values()), default=None),
            "overruns": sum(p["overruns"] for p in per.values()),
            "min_rate_hz": min((p["rate_hz"] for p in per.values()), default=None),
            "per_agent": per}


def _life_loop_stats(out: Path, uav_ids: Sequence[int], rate_hz: float) -> dict[str, Any]:
    """`_window_loop_stats` over each agent's whole life, from the loop figures of its
    final `agent<k>.json` (ticks, overruns, mean period): expected ticks = its life (mean
    period x (ticks - 1)) x rate_hz. Agents without the file are not reporting."""
    from types import SimpleNamespace

    finals: dict[int, Any] = {}
    for uid in uav_ids:
        try:
            loop = json.loads((out / f"agent{uid}.json").read_text())["loop"]
            finals[uid] = SimpleNamespace(**loop)
        except (OSError, ValueError, KeyError, TypeError):
            continue
    if not finals:
        return {"agents_reporting": 0, "miss_rate": None}
    zero = SimpleNamespace(ticks=0, overruns=0, period_mean_s=0.0)
    life_s = max(f.period_mean_s * max(f.ticks - 1, 0) for f in finals.values())
    per = {}
    for uid, f in finals.items():  # each agent against its own life, not the longest one
        own_s = f.period_mean_s * max(f.ticks - 1, 0)
        per.update(_window_loop_stats({uid: zero}, {uid: f}, own_s, rate_hz)["per_agent"])
    return {**_loop_totals(per), "window_s": life_s}


async def fly(sc: Scenario, scenario_arg: str, *, clock: str, duration_s: float, out: Path,
              realtime_window: bool = False, lockstep_timeout_s: float = 2.0, secure: bool = True) -> dict[str, Any]:
    """One `zenflock up` run; returns timing, CPU, memory, loop and separation figures.

    `secure` (the default, as `zenflock up`'s): a tls/ router endpoint on a free port, the
    swarm's keys made for this run in `out`/keys, mutual TLS + access control and signed
    MAVLink; False = ``--insecure`` (plain tcp/)."""
    from zenflock import keys
    from zenflock.launch import Run, UpOptions, summarise
    from zenflock.net.node import ZenohNode
    from zenflock.security import pki
    from zenflock.security.runtime import check_endpoints

    proto = "tls" if secure else "tcp"
    router = check_endpoints("router", [f"{proto}/127.0.0.1:{free_tcp_port()}"], secure=secure)[0]
    opts = UpOptions(scenario=sc, scenario_arg=scenario_arg, clock=clock, duration_s=duration_s, out=out.resolve(),
                     router=router, port_offset=pick_port_offset(sc.uav_ids), seed=None,
                     lockstep_timeout_s=lockstep_timeout_s, quiet=True, secure=secure)
    run = Run(opts)
    t_spawn = time.monotonic()
    codes: dict[str, int | None] = {}
    res: dict[str, Any] = {"uavs": len(sc.uav_ids), "scenario": sc.name, "clock": clock, "duration_s": duration_s,
                           "secure": secure}
    stop = asyncio.Event()
    cpu = CpuWindow()
    window: dict[str, Any] = {}
    window_error: str | None = None
    watcher: asyncio.Task[None] | None = None
    try:
        await run.start()
        t_ready = time.monotonic()
        res["startup_s"] = t_ready - t_spawn
        pids = {name: ch.proc.pid for name, ch in run.children.items()}
        sampler = _Sampler(pids, period_s=0.25)
        sampling = asyncio.create_task(sampler.loop(stop))
        if realtime_window:  # the read-only observer identity, as any tool joining the run
            watch_settings = run.security.client(pki.OBSERVER, connect=[router])
            watcher = asyncio.create_task(_realtime_window(watch_settings, sc, duration_s,
                                                           cpu, window, sampler, ZenohNode, keys))
        cpu.start()
        t_fly = time.monotonic()
        await run.fly()
        t_end = time.monotonic()
        if not realtime_window:
            cpu.stop()
        if watcher is not None:
            try:
                await asyncio.wait_for(watcher, timeout=5.0)
            except Exception as e:  # no window: realtime() reports it as the run's error
                window_error = f"{type(e).__name__}: {e}"
        stop.set()
        await sampling
    finally:
        stop.set()
        if watcher is not None and not watcher.done():
            watcher.cancel()
        codes = await run.stop()
    res["exit_codes"] = codes
    bridge = json.loads((out / "bridge.json").read_text()) if (out / "bridge.json").exists() else {}
    res["rtf"] = bridge.get("rtf")
    res["ticks"] = bridge.get("ticks")
    res["bridge_wall_s"] = bridge.get("wall_time_s")
    res["deterministic"] = bridge.get("deterministic")
    res["bridge_realtime_overruns"] = bridge.get("realtime_overruns")
    res["lockstep_timeouts"] = sum((bridge.get("timeouts") or {}).values()) if isinstance(bridge.get("timeouts"), dict) else None
    # CPU: over the bridge's run (lockstep) or the measured window (realtime)
    if realtime_window and window.get("t0") is not None:
        t0, t1 = window["t0"], window["t1"]
    else:
        t1 = t_end
        t0 = t_end - (res["bridge_wall_s"] or (t_end - t_fly))
    cores = sampler.cores_between(t0, t1)
    agents = [v for k, v in cores.items() if k.startswith("agent")]
    res["cpu"] = {
        "machine_busy_cores": cpu.cores_busy,
        "agents_cores": sum(agents),
        "agent_core_mean": sum(agents) / len(agents) if agents else None,
        "bridge_cores": cores.get("bridge"),
        "router_cores": cores.get("router"),
        "recorder_cores": cores.get("recorder"),
        "ground_station_cores": cores.get("bench"),
        "cores": os.cpu_count(),
    }
    # per agent: cores (CPU s per wall s) and ms of CPU per agent per wall second
    res["cpu"]["agent_cpu_ms_per_s"] = (res["cpu"]["agent_core_mean"] * 1e3
                                        if res["cpu"]["agent_core_mean"] is not None else None)
    ours = sum(cores.values())
    res["cpu"]["other_cores"] = cpu.cores_busy - ours if cpu.cores_busy == cpu.cores_busy else None
    if res["ticks"] and res["bridge_wall_s"] and not realtime_window:
        res["cpu"]["cpu_ms_per_tick"] = ours * res["bridge_wall_s"] / res["ticks"] * 1e3
        res["cpu"]["agent_cpu_ms_per_tick"] = (sum(agents) / max(1, len(agents))) * res["bridge_wall_s"] / res["ticks"] * 1e3
    mem = list(sampler.mem.values())
    if mem:
        res["memory"] = {k: _median([m[k] for m in mem]) for k in ("rss_mb", "pss_mb", "uss_mb")}
        res["memory"]["max_rss_mb"] = max(m["rss_mb"] for m in mem)
        res["memory"]["agents"] = len(mem)
        res["memory"]["by_mapping"] = mapping_medians(list(sampler.mappings.values()))
    if realtime_window:
        res["window"] = {k: v for k, v in window.items() if k not in ("t0", "t1")}
        if window_error is not None:
            res["window_error"] = window_error
    try:
        summary = summarise(opts, run, codes)
        pairs = summary.get("pairs", {})
        res["contacts"] = summary.get("contacts")
        res["min_distance_m"] = summary.get("min_distance_m")
        res["overlap_time_s"] = sum(p.get("overlap_time_s", 0.0) for p in pairs.values())
        res["separation_ok"] = res["contacts"] == 0 and res["overlap_time_s"] == 0.0
        res["max_formation_error_m"] = summary.get("max_formation_error_m")
        res["acl_refused"] = (summary.get("zenoh_security") or {}).get("acl_refused")
    except Exception as e:  # no truth: the run failed before the first tick
        res["separation_ok"] = None
        res["summary_error"] = repr(e)
    return res


async def _realtime_window(settings: dict[str, Any], sc: Scenario, duration_s: float, cpu: CpuWindow,
                           window: dict[str, Any], sampler: _Sampler, node_cls: Any, keys: Any) -> None:
    """Snapshot the agents' loop stats 1 s after the flight's start and 1 s before its end.

    The start is the first truth sample, or the watcher's own start when none comes within
    TRUTH_ANCHOR_WAIT_S (`window["anchor"]` says which): this runs after `zenflock up`'s
    start has seen every agent ready, so the bridge flies by then, but an overloaded router
    drops the truth (congestion control "drop": a 15-agent run on a slow hour of these VMs
    delivered 62 of ~2400 truth samples to the recorder and none to this watcher, and the
    window, so the figure, was lost)."""
    async with node_cls(settings, name="bench-watch") as node:
        sub = node.subscribe(keys.all_truth(sc.swarm), maxsize=64)
        t_first = time.monotonic()
        try:
            await asyncio.wait_for(sub.get(), timeout=TRUTH_ANCHOR_WAIT_S)
            window["anchor"] = "first truth"
            t_first = time.monotonic()
        except TimeoutError:
            window["anchor"] = f"watcher start (no truth within {TRUTH_ANCHOR_WAIT_S:g} s)"
        sub.close()
        await asyncio.sleep(max(0.0, t_first + 1.0 - time.monotonic()))
        a = await _status_snapshot(node, sc.swarm)
        t0 = time.monotonic()
        cpu.start()
        sampler.sample(memory=False)
        await asyncio.sleep(max(0.5, t_first + duration_s - 1.0 - time.monotonic()))
        b = await _status_snapshot(node, sc.swarm)
        t1 = time.monotonic()
        cpu.stop()
        sampler.sample(memory=False)
        window.update(t0=t0, t1=t1, window_s=t1 - t0,
                      **_window_loop_stats(a, b, t1 - t0, sc.control_rate_hz))


def mapping_medians(breakdowns: list[dict[str, dict[str, float]]]) -> dict[str, dict[str, float]]:
    """Per category of mapping (`smaps_breakdown_mb`): the median over processes of its
    RSS, PSS and private MB (0 where a process has none of that category)."""
    cats = sorted({c for b in breakdowns for c in b})
    return {c: {k: round(_median([b.get(c, {}).get(k, 0.0) for b in breakdowns]), 2)
                for k in ("rss_mb", "pss_mb", "private_mb")} for c in cats} if breakdowns else {}


def _median(v: list[float]) -> float:
    s = sorted(v)
    return s[len(s) // 2] if len(s) % 2 else 0.5 * (s[len(s) // 2 - 1] + s[len(s) // 2])


#: wall seconds the realtime window waits for the first truth before it anchors on itself
TRUTH_ANCHOR_WAIT_S = 3.0


class BenchRunError(RuntimeError):
    """A whole-swarm run ended without the figures it exists for (the bench records it)."""


def _log_tail(out: Path, name: str, lines: int = 3) -> str:
    p = out / "logs" / f"{name}.log"
    if not p.exists():
        return ""
    tail = [ln for ln in p.read_text(errors="replace").splitlines() if ln.strip()][-lines:]
    return f"; {name}.log: " + " | ".join(tail) if tail else ""


def _run_dir(workdir: Path, clock: str, n: int, secure: bool) -> Path:
    return workdir / f"{clock}{n}{'' if secure else '_insecure'}"


def lockstep(n: int, *, duration_s: float, workdir: Path, secure: bool = True) -> dict[str, Any]:
    """A lockstep `zenflock up` run of n agents (secure by default, as `zenflock up`);
    BenchRunError when the bridge reported no rtf."""
    sc, arg = scenario_for(n, workdir, clock="lockstep")
    out = _run_dir(workdir, "lockstep", n, secure)
    res = asyncio.run(fly(sc, arg, clock="lockstep", duration_s=duration_s, out=out, secure=secure))
    rtf = res.get("rtf")
    if not (isinstance(rtf, int | float) and rtf > 0):
        raise BenchRunError(f"lockstep {n} ({'secure' if secure else 'insecure'}): no rtf from the bridge "
                            f"(exit codes {res.get('exit_codes')}){_log_tail(out, 'bridge')}")
    return res


def realtime(n: int, *, duration_s: float, workdir: Path, secure: bool = True) -> dict[str, Any]:
    """A realtime 20 Hz run of n agents (secure by default); `sustained`: < 1 % deadlines
    missed by every agent reporting, separation kept. BenchRunError when no deadline window
    could be measured (the status snapshots failed): that is a broken run, not a miss."""
    sc, arg = scenario_for(n, workdir, clock="realtime")
    out = _run_dir(workdir, "realtime", n, secure)
    res = asyncio.run(fly(sc, arg, clock="realtime", duration_s=duration_s, out=out,
                          realtime_window=True, secure=secure))
    w = res.get("window", {})
    miss = w.get("miss_rate")
    if miss is None and res.get("window_error"):
        # the live window was lost (an overloaded machine starves the watcher, which shares
        # the launcher's loop): the agents' own books of their whole lives instead, said so
        life = _life_loop_stats(out, sc.uav_ids, sc.control_rate_hz)
        if life.get("miss_rate") is not None:
            life["anchor"] = f"whole agent lives (agent<k>.json): the live window failed ({res['window_error']})"
            res["window"] = w = {k: v for k, v in life.items() if k != "per_agent"} | {"per_agent": life["per_agent"]}
            miss = w["miss_rate"]
    if miss is None:
        raise BenchRunError(f"realtime {n} ({'secure' if secure else 'insecure'}): no deadline window "
                            f"({res.get('window_error') or 'no agent status'}; exit codes {res.get('exit_codes')})"
                            f"{_log_tail(out, 'bridge')}")
    res["sustained"] = bool(miss < 0.01 and w.get("agents_reporting") == n and res.get("separation_ok"))
    return res


# ---------------------------------------------------------------------- memory floor

_FLOOR_SETS = {
    "python": "",
    "numpy": "import numpy",
    "numpy_zenoh_pymavlink": "import numpy, zenoh; from pymavlink.dialects.v20 import common",
    "scipy_filterpy": "import numpy, scipy.stats, filterpy.kalman",
    "agent_imports": "import onboard.agent",
}

_PROBE = """
import sys, time
{imports}
sys.stdout.write("UP\\n"); sys.stdout.flush()
sys.stdin.readline()
"""

_FORKED = r"""
import gc, os, signal, sys, time
import onboard.agent
from zenflock.bench.micro import control_step
gc.freeze()
kids = []
for _ in range({n}):
    pid = os.fork()
    if pid == 0:
        control_step(10, iterations=300, warmup=10)  # run the law: touch what an agent touches
        os.write(1, b"K\n")
        signal.pause()
        os._exit(0)
    kids.append(pid)
print(" ".join(map(str, kids)), flush=True)
sys.stdin.readline()
for k in kids:
    os.kill(k, signal.SIGKILL)
    os.waitpid(k, 0)
"""


#: N children forked like `_FORKED`, each then a secure zenoh peer of a full mesh of N (its
#: UAV identity, mTLS, listening and connected to the earlier ones), subscribed to every
#: key and publishing a State-sized sample at 20 Hz for a few seconds: the interpreter,
#: the imports and the transport of an agent in an N-agent swarm, none of its own work.
_FORKED_MESH = r"""
import gc, os, signal, sys, time
import onboard.agent, zenoh
from zenflock.bench.micro import control_step
from zenflock.net.zconfig import to_config
from zenflock.security.pki import uav_identity
from zenflock.security.runtime import NetSecurity
ports = {ports!r}
keys_dir = {keys_dir!r}
gc.freeze()
kids = []
for i, port in enumerate(ports):
    pid = os.fork()
    if pid == 0:
        control_step(10, iterations=300, warmup=10)
        st = NetSecurity.secure(keys_dir, "zfmem").peer(
            uav_identity(i + 1), listen=[f"tls/127.0.0.1:{{port}}"],
            connect=[f"tls/127.0.0.1:{{p}}" for p in ports[:i]], acl=False)
        s = zenoh.open(to_config(st))
        sub = s.declare_subscriber("zfmem/**", lambda _s: None)
        pub = s.declare_publisher(f"zfmem/uav/{{i + 1}}/state")
        t_end = time.time() + 6.0
        while time.time() < t_end:
            pub.put(bytes(491))
            time.sleep(0.05)
        os.write(1, b"K\n")
        signal.pause()
        os._exit(0)
    kids.append(pid)
print(" ".join(map(str, kids)), flush=True)
sys.stdin.readline()
for k in kids:
    os.kill(k, signal.SIGKILL)
    os.waitpid(k, 0)
"""


def _probe_memory(code: str, *, expect_lines: int = 1, kids: bool = False,
                  mappings: list[dict[str, dict[str, float]]] | None = None) -> list[dict[str, float]]:
    """RSS/PSS/USS of the process running `code` (or of the children it names on its first
    line, `kids`), once it is up; each one's `smaps_breakdown_mb` appended to `mappings`."""
    p = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         stderr=subprocess.DEVNULL, text=True, start_new_session=True)
    try:
        assert p.stdout is not None and p.stdin is not None
        first = p.stdout.readline().strip()
        pids = [int(x) for x in first.split()] if kids else [p.pid]
        for _ in range(expect_lines - 1 if not kids else len(pids)):
            p.stdout.readline()
        time.sleep(0.2)
        out = []
        for pid in pids:
            m = smaps_rollup_mb(pid)
            if m is not None:
                out.append(m)
                if mappings is not None:
                    b = smaps_breakdown_mb(pid)
                    if b is not None:
                        mappings.append(b)
        p.stdin.write("\n")
        p.stdin.flush()
        p.wait(timeout=20)
        return out
    finally:
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def memory_floor(*, forked: int = 3, sets: tuple[str, ...] = tuple(_FLOOR_SETS), mesh: int = 0) -> dict[str, Any]:
    """RSS/PSS/USS (MB) of bare interpreters importing parts of the agent's stack (`sets`
    of `_FLOOR_SETS`), of `forked` processes (0: none) forked from one parent that
    imported the agent and ran `gc.freeze()`, each then running the control law, and of
    `mesh` such processes joined in a secure zenoh full mesh (`_FORKED_MESH`; 0: none)."""
    out: dict[str, Any] = {}
    for name in sets:
        imports = _FLOOR_SETS[name]
        m = _probe_memory(_PROBE.format(imports=imports))
        if m:
            out[name] = m[0]
    kids = _probe_memory(_FORKED.format(n=forked), kids=True) if forked > 0 else []
    if kids:
        out["forked_from_preloaded_parent"] = {k: _median([m[k] for m in kids]) for k in ("rss_mb", "pss_mb", "uss_mb")}
        out["forked_from_preloaded_parent"]["children"] = len(kids)
    if mesh > 0:
        import shutil
        import tempfile

        from zenflock.bench.measure import free_tcp_port
        from zenflock.security.pki import init_keys

        keys_dir = tempfile.mkdtemp(prefix="zfmem-keys-")
        mesh_maps: list[dict[str, dict[str, float]]] = []
        try:
            init_keys(keys_dir, uav_ids=list(range(1, mesh + 1)))
            ports = [free_tcp_port() for _ in range(mesh)]
            peers = _probe_memory(_FORKED_MESH.format(ports=ports, keys_dir=keys_dir), kids=True,
                                  mappings=mesh_maps)
        finally:
            shutil.rmtree(keys_dir, ignore_errors=True)
        if peers:
            out["forked_secure_mesh"] = {k: _median([m[k] for m in peers]) for k in ("rss_mb", "pss_mb", "uss_mb")}
            out["forked_secure_mesh"]["peers"] = len(peers)
            out["forked_secure_mesh"]["by_mapping"] = mapping_medians(mesh_maps)
    return out
