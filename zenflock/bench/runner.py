"""`zenflock bench`: every benchmark of `zenflock.bench`, a table on stdout, JSON on disk.

    zenflock bench --out out/bench.json        the full set (about 15 minutes on 2 cores)
    zenflock bench --quick --out FILE.json     tiny sizes, seconds (smoke test)

Sections run in a fixed order (micro, mesh, harness exact and array, memory floor,
lockstep, realtime); one that fails is recorded with its error (`errors`) and the rest
still run. The whole-swarm runs are `zenflock up`'s default, secure (mutual TLS + access
control, signed MAVLink, keys made per run); the lockstep runs of `Sizes.lockstep_insecure`
are repeated with ``--insecure`` right after (`lockstep_rtf_insecure`,
`lockstep_rtf_secure_vs_insecure`), the cost of security. Noisy figures are medians of
interleaved repeats: the mesh latency pair (`Sizes.mesh_repeats`, plain and secure runs
alternating, each ratio taken within its run or its pair) and the lockstep sizes of
`Sizes.lockstep_repeats` (secure and --insecure alternating). Every figure the sizes ask
for is checked at the end (`missing`: absent or not finite, with the failed section's
error): the table shows MISSING / FAILED rows and `zenflock bench` exits 1, after writing
the JSON, naming them.

The realtime capacity search steps N up until a run misses >= 1 % of its deadlines or
loses separation, or the time budget (`--budget`, wall seconds for the whole bench) is
spent; the figure is then the largest N that passed, with `search_complete` saying whether
the search ended on a failing N. The goal's N (`Sizes.realtime_goal_agents`) is flown
even when the search stopped below it (its time is reserved in the budget), so its missed
ticks, contacts and CPU per agent are always on record (`realtime_at_goal`).

Goals (issue 15, `GOALS`) are reported as met / missed next to each figure and to the
floor the bench measured for it (raw Zenoh for the mesh, the CPU bound for lockstep and
realtime, the control law alone for the harness, the bare interpreter for memory), never
asserted. The cost growth with N (`zenflock.bench.growth`) is fitted as a N^b and drawn
to `bench_growth.png` next to the JSON. Every process a section starts is stopped by that
section.
"""

from __future__ import annotations

import argparse
import logging
import math
import statistics
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from zenflock.bench import measure
from zenflock.errors import ZenflockError
from zenflock.jsonio import dumps

log = logging.getLogger("zenflock.bench")


@dataclass(frozen=True)
class Sizes:
    """How big each benchmark runs (durations in simulated seconds)."""

    control_neighbours: tuple[int, ...] = (2, 5, 10, 50, 99)
    control_iterations: int = 2000
    estimator_steps: int = 2000
    message_iterations: int = 5000
    mesh_rounds: int = 1000
    mesh_block: int = 200
    #: mesh latency pairs (plain, then mTLS + ACL), interleaved; figures are medians
    mesh_repeats: int = 5
    #: exact harness (`sim.harness_rtf`), (UAVs, simulated s): the 1000-UAV run is kept to
    #: 6 ticks (~20-30 s of wall time on 2 cores)
    harness: tuple[tuple[int, float], ...] = ((3, 20.0), (10, 10.0), (30, 5.0), (100, 1.0), (300, 0.2),
                                              (1000, 0.1))
    #: array harness (`sim.array_harness_rtf`), (UAVs, simulated s)
    harness_array: tuple[tuple[int, float], ...] = ((3, 20.0), (10, 10.0), (30, 5.0), (100, 3.0), (300, 1.0),
                                                    (1000, 1.0))
    lockstep: tuple[tuple[int, float], ...] = ((3, 10.0), (10, 4.0), (20, 2.0), (30, 1.0))
    #: (agents, runs): lockstep sizes run several times (secure and --insecure alternating);
    #: their figures are medians
    lockstep_repeats: tuple[tuple[int, int], ...] = ((3, 5),)
    realtime_steps: tuple[int, ...] = (5, 10, 15, 20, 25, 30, 40, 50)
    realtime_duration_s: float = 8.0
    #: agents of the realtime goal: flown even when the search stopped below it (0: never)
    realtime_goal_agents: int = 30
    memory_forked: int = 3
    #: peers of the memory floor's secure zenoh mesh (`swarm.memory_floor(mesh=)`): the
    #: realtime goal's agents, the size the agent RSS goal is read at (0: none)
    memory_mesh: int = 30
    #: the bare-interpreter import sets of the memory floor (`swarm._FLOOR_SETS`; () = all)
    memory_sets: tuple[str, ...] = ()
    #: lockstep runs repeated with --insecure (plain tcp/, no ACL, unsigned MAVLink), each
    #: right after the secure run of its size: the cost of security
    lockstep_insecure: tuple[tuple[int, float], ...] = ((3, 10.0), (10, 4.0))
    #: the transport floor (`skeleton`): zenflock up's processes and traffic without its
    #: computation, secure; (agents, measured s, "udp" | "mavlink")
    skeleton_lockstep: tuple[tuple[int, float, str], ...] = ((3, 6.0, "udp"), (3, 6.0, "mavlink"), (10, 5.0, "udp"))
    #: (agents, measured s): the realtime skeleton at the goal's agents
    skeleton_realtime: tuple[tuple[int, float], ...] = ((30, 6.0),)


FULL = Sizes()
QUICK = Sizes(control_neighbours=(2, 5), control_iterations=50, estimator_steps=50, message_iterations=50,
              mesh_rounds=40, mesh_block=20, mesh_repeats=1, harness=((3, 0.2), (10, 0.1)),
              harness_array=((3, 0.2), (10, 0.1)), lockstep=(), lockstep_repeats=(), realtime_steps=(),
              realtime_goal_agents=0, memory_forked=1, memory_sets=("python", "agent_imports"), memory_mesh=0,
              lockstep_insecure=(),
              skeleton_lockstep=(), skeleton_realtime=())

#: issue 15's table: figure key -> (comparison, goal, what it is)
GOALS: dict[str, tuple[str, float, str]] = {
    "control_step_us_p50@10": ("<=", 60.0, "control step p50 at 10 neighbours, us"),
    "mesh_latency_ratio_vs_raw": ("<=", 1.2, "mesh one-way p50 / raw zenoh (same asyncio hand-off)"),
    "mesh_latency_secure_vs_insecure": ("<=", 1.1, "secure mesh / insecure mesh (one-way p50)"),
    "lockstep_rtf@3": (">=", 10.0, "lockstep 3 agent processes, sim s per wall s"),
    "lockstep_rtf@10": (">=", 3.0, "lockstep 10 agent processes, sim s per wall s"),
    "realtime_max_agents_20hz": (">=", 30, "realtime 20 Hz agents (< 1 % missed, no contact)"),
    "harness_best_rtf@3": (">=", 100.0, "harness 3 UAVs (best of exact, array), sim s per wall s"),
    "harness_best_rtf@100": (">=", 5.0, "harness 100 UAVs (best of exact, array), sim s per wall s"),
    "harness_best_rtf@1000": (">=", 0.5, "harness 1000 UAVs (best of exact, array), sim s per wall s"),
    "agent_rss_mb": ("<=", 110.0, "agent RSS as zenflock up launches it, MB"),
    "agent_pss_mb": ("<=", 40.0, "agent PSS as zenflock up launches it, MB"),
}


def _section(name: str, fn: Callable[[], Any], errors: dict[str, str]) -> Any:
    if _checkpoint is not None:
        _checkpoint()
    t0 = time.monotonic()
    print(f"[bench] {name} ...", file=sys.stderr, flush=True)
    try:
        return fn()
    except Exception as e:  # one broken section must not lose the others' figures
        errors[name] = f"{type(e).__name__}: {e}"
        log.debug("section %s failed", name, exc_info=True)
        print(f"[bench] {name} FAILED: {errors[name]}\n{traceback.format_exc(limit=3)}", file=sys.stderr)
        return None
    finally:
        print(f"[bench] {name} done in {time.monotonic() - t0:.1f} s", file=sys.stderr, flush=True)


_checkpoint: Callable[[], None] | None = None


#: the parts of a bench run, in their order (`run_all(parts=...)`, `missing_figures`)
PARTS = ("micro", "mesh", "harness", "memory", "swarm")


def run_all(sizes: Sizes, *, budget_s: float, workdir: Path, partial: Path | None = None,
            parts: tuple[str, ...] = PARTS) -> dict[str, Any]:
    """Run every benchmark (or those of `parts`); the JSON document (the issue's keys at
    the top level), with `errors` (section -> error), `missing` (figure -> why), `goals`
    and `growth` (the fitted exponents). `partial`: a file rewritten before every section
    with the figures so far. `budget_s`: wall seconds for the whole run (realtime search)."""
    global _checkpoint

    t_start = time.monotonic()
    errors: dict[str, str] = {}
    out: dict[str, Any] = {"schema": "zenflock.Bench/2", "machine": measure.machine(),
                           "started_unix_s": time.time(), "partial": True}
    if partial is not None:
        def _write() -> None:
            partial.write_text(dumps(out), encoding="utf-8")

        _checkpoint = _write
    try:
        if "micro" in parts:
            _micro_part(out, sizes, errors)
        if "mesh" in parts:
            _mesh_part(out, sizes, errors)
        if "harness" in parts:
            _harness_part(out, sizes, errors)
        if "memory" in parts:
            from zenflock.bench import swarm

            # 6b. memory floor
            sets = {"sets": sizes.memory_sets} if sizes.memory_sets else {}
            out["memory_floor_mb"] = _section("memory floor", lambda: swarm.memory_floor(forked=sizes.memory_forked,
                                                                                         mesh=sizes.memory_mesh,
                                                                                         **sets), errors)
        if "swarm" in parts:
            swarm_part(out, sizes, errors, workdir=workdir, t_start=t_start, budget_s=budget_s)
    finally:
        _checkpoint = None
    from zenflock.bench import growth

    g = _section("growth", lambda: growth.growth(out), errors) or {}
    out["growth"] = g
    out["growth_exponent"] = {name: row["b"] for name, row in g.items() if "b" in row}
    out["partial"] = False
    out["errors"] = errors
    out["missing"] = missing_figures(out, sizes, parts=parts)
    out["machine"]["loadavg_at_end"] = measure.loadavg()
    out["wall_s"] = time.monotonic() - t_start
    out["goals"] = goals(out)
    return out


def _micro_part(out: dict[str, Any], sizes: Sizes, errors: dict[str, str]) -> None:
    from zenflock.bench import micro

    # 1. control step by neighbour count
    ctl = _section("control step", lambda: {n: micro.control_step(n, iterations=sizes.control_iterations)
                                            for n in sizes.control_neighbours}, errors) or {}
    out["control_step_us_p50"] = {str(n): r["p50_us"] for n, r in ctl.items()}
    out["control_step_us_p99"] = {str(n): r["p99_us"] for n, r in ctl.items()}
    out["control_step"] = {str(n): r for n, r in ctl.items()}

    # 2. estimator
    out["estimator"] = _section("estimator", lambda: micro.estimator(steps=sizes.estimator_steps), errors)

    # 7. messages (cheap, in-process: next to the other micro figures)
    out["messages"] = _section("messages", lambda: micro.messages(iterations=sizes.message_iterations), errors)


def _median(values: list[float]) -> float:
    return float(statistics.median(values))


def _median_of_runs(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Each numeric top-level key of mesh.run()'s result: the median over `runs`."""
    keys = [k for k, v in runs[0].items() if _num(v)]
    return {k: _median([r[k] for r in runs if _num(r.get(k))]) for k in keys}


def mesh_section(*, secure: bool, run: int = 0, runs: int = 1) -> str:
    """The section name of a mesh latency run (its key in `errors`)."""
    return "mesh latency" + (", secure" if secure else "") + (f", run {run + 1} of {runs}" if runs > 1 else "")


def _mesh_part(out: dict[str, Any], sizes: Sizes, errors: dict[str, str]) -> None:
    """Mesh latency, plain and secure (mTLS + ACL) runs alternating `mesh_repeats` times:
    every figure the median over the runs; a ratio within a run (mesh / raw) or within a
    pair (secure run i / plain run i) before the median, so slow drift of the machine
    cancels."""
    from zenflock.bench import mesh

    k = max(1, sizes.mesh_repeats)
    pairs: list[dict[bool, dict[str, Any] | None]] = []
    for i in range(k):
        pair: dict[bool, dict[str, Any] | None] = {}
        for secure in (False, True):  # 3. mesh latency; 3b. the same over mTLS + ACL (every run's default)
            pair[secure] = _section(mesh_section(secure=secure, run=i, runs=k),
                                    lambda secure=secure: mesh.run(rounds=sizes.mesh_rounds, block=sizes.mesh_block,
                                                                   secure=secure), errors)
        pairs.append(pair)
    plain = [p[False] for p in pairs if p[False]]
    sec = [p[True] for p in pairs if p[True]]

    def strip(r: dict[str, Any]) -> dict[str, Any]:
        return {kk: v for kk, v in r.items() if kk != "detail"}

    def nearest_median(runs: list[dict[str, Any]], key: str) -> dict[str, Any]:
        med = _median([r[key] for r in runs])
        return min(runs, key=lambda r: abs(r[key] - med))

    out["mesh_runs"] = {"plain": [strip(r) if r else None for r in (p[False] for p in pairs)],
                        "secure": [strip(r) if r else None for r in (p[True] for p in pairs)], "repeats": k}
    if plain:
        out.update(_median_of_runs([strip(r) for r in plain]))
        out["mesh"] = nearest_median(plain, "mesh_latency_ratio_vs_raw")["detail"]
    if sec:
        out["mesh_secure"] = _median_of_runs([strip(r) for r in sec])
        out["mesh_secure"]["detail"] = nearest_median(sec, "mesh_latency_us_p50")["detail"]
        out["mesh_latency_secure_us_p50"] = out["mesh_secure"]["mesh_latency_us_p50"]
    both = [(p[True], p[False]) for p in pairs if p[True] and p[False]]
    if both:
        out["mesh_latency_secure_vs_insecure"] = _median([s["mesh_latency_us_p50"] / i["mesh_latency_us_p50"]
                                                          for s, i in both])
        # the floor of that ratio: raw zenoh over mTLS / raw zenoh over tcp, same pairs
        out["raw_zenoh_secure_vs_insecure"] = _median([s["raw_zenoh_latency_us_p50"] / i["raw_zenoh_latency_us_p50"]
                                                       for s, i in both])


class ArrayHarnessMissingError(ZenflockError, NotImplementedError):
    """`zenflock.bench.sim.array_harness_rtf` does not exist (yet)."""


def _harness_part(out: dict[str, Any], sizes: Sizes, errors: dict[str, str]) -> None:
    """5. harness, exact (`sim.harness_rtf`) and array (`sim.array_harness_rtf`), and the
    best of both per N (`harness_best_rtf`, `harness_best_kind`)."""
    from zenflock.bench import sim

    hr = _section("harness", lambda: {n: sim.harness_rtf(n, d) for n, d in sizes.harness}, errors) or {}
    out["harness_rtf"] = {str(n): r["rtf"] for n, r in hr.items()}
    out["harness"] = {str(n): r for n, r in hr.items()}

    array_fn = getattr(sim, "array_harness_rtf", None)

    def array_runs() -> dict[int, dict[str, Any]]:
        if array_fn is None:
            raise ArrayHarnessMissingError("zenflock.bench.sim.array_harness_rtf does not exist in this tree (the array "
                                       "harness of issue 15 has not landed): no array figures")
        return {n: array_fn(n, d) for n, d in sizes.harness_array}

    ha = (_section("harness, array", array_runs, errors) or {}) if sizes.harness_array else {}
    out["harness_array_rtf"] = {str(n): r["rtf"] for n, r in ha.items()}
    out["harness_array"] = {str(n): r for n, r in ha.items()}
    best: dict[str, float] = {}
    kind: dict[str, str] = {}
    for label, rtfs in (("exact", out["harness_rtf"]), ("array", out["harness_array_rtf"])):
        for n, v in rtfs.items():
            if _num(v) and (n not in best or v > best[n]):
                best[n], kind[n] = v, label
    out["harness_best_rtf"] = best
    out["harness_best_kind"] = kind


def lockstep_section(n: int, *, secure: bool, run: int = 0, runs: int = 1) -> str:
    """The section name of a lockstep run (its key in `errors`)."""
    return (f"lockstep {n} agents" + ("" if secure else ", insecure")
            + (f", run {run + 1} of {runs}" if runs > 1 else ""))


def realtime_section(n: int) -> str:
    return f"realtime {n} agents at 20 Hz"


class LockstepRun(NamedTuple):
    """One planned lockstep run: `run` of `runs` of its size and mode."""

    n: int
    duration_s: float
    secure: bool
    run: int = 0
    runs: int = 1

    @property
    def section(self) -> str:
        return lockstep_section(self.n, secure=self.secure, run=self.run, runs=self.runs)


def lockstep_plan(sizes: Sizes) -> list[LockstepRun]:
    """Every lockstep run in order: each --insecure run right after the secure run of its
    size (so the pair sees the same machine), a size of `lockstep_repeats` alternating
    secure / --insecure its number of times."""
    insecure = dict(sizes.lockstep_insecure)
    reps = dict(sizes.lockstep_repeats)
    plan: list[LockstepRun] = []
    for n, d in sizes.lockstep:
        k = max(1, reps.get(n, 1))
        d_ins = insecure.pop(n, None)
        for i in range(k):
            plan.append(LockstepRun(n, d, True, i, k))
            if d_ins is not None:
                plan.append(LockstepRun(n, d_ins, False, i, k))
    for n, d in insecure.items():
        k = max(1, reps.get(n, 1))
        plan += [LockstepRun(n, d, False, i, k) for i in range(k)]
    return plan


def _num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _lockstep_figures(runs: list[dict[str, Any]]) -> tuple[dict[str, Any], float, float | None]:
    """(the run of median rtf, median rtf, median CPU ms per tick) of one size and mode;
    the run carries `repeats` (every run's rtf and CPU per tick) when there were several."""
    runs = sorted(runs, key=lambda r: r["rtf"])
    rep = runs[(len(runs) - 1) // 2]  # lower median: a real run
    cpus = [c for c in ((r.get("cpu") or {}).get("cpu_ms_per_tick") for r in runs) if _num(c)]
    if len(runs) > 1:
        rep = {**rep, "repeats": {"runs": len(runs), "rtf": [r["rtf"] for r in runs],
                                  "cpu_ms_per_tick": [(r.get("cpu") or {}).get("cpu_ms_per_tick") for r in runs]}}
    return rep, _median([r["rtf"] for r in runs]), (_median(cpus) if cpus else None)


def _realtime_cost_s(sizes: Sizes, n: int) -> float:
    # a run costs roughly its duration plus ~1.2 s of start-up per agent on 2 cores
    return sizes.realtime_duration_s + 1.2 * n + 15


def swarm_part(out: dict[str, Any], sizes: Sizes, errors: dict[str, str], *, workdir: Path,
               t_start: float | None = None, budget_s: float = math.inf) -> None:
    """The whole-swarm figures (`zenflock up` runs, secure by default, and the --insecure
    lockstep pairs) into `out`; a failed run's error into `errors`. `budget_s`: wall seconds
    since `t_start` (default: now) the realtime search may not exceed."""
    from zenflock.bench import swarm

    t_start = time.monotonic() if t_start is None else t_start
    # 4. lockstep via zenflock up: secure (the default), and --insecure beside it
    raw: dict[bool, dict[str, list[dict[str, Any]]]] = {True: {}, False: {}}
    by_index: dict[tuple[int, int, bool], dict[str, Any]] = {}
    for p in lockstep_plan(sizes):
        r = _section(p.section, lambda p=p: swarm.lockstep(p.n, duration_s=p.duration_s, workdir=workdir,
                                                             secure=p.secure), errors)
        if r is not None:
            raw[p.secure].setdefault(str(p.n), []).append(r)
            by_index[(p.n, p.run, p.secure)] = r
    ls: dict[str, Any] = {}
    li: dict[str, Any] = {}
    for secure, dest, suffix in ((True, ls, ""), (False, li, "_insecure")):
        rtf: dict[str, float] = {}
        cpu: dict[str, float | None] = {}
        for n, runs in raw[secure].items():
            dest[n], rtf[n], cpu[n] = _lockstep_figures(runs)
        out[f"lockstep_rtf{suffix}"] = rtf
        out[f"lockstep_cpu_ms_per_tick{suffix}"] = cpu
    out["lockstep"] = ls
    out["lockstep_insecure"] = li
    # secure / insecure within each interleaved pair, then the median of the pairs
    ratios: dict[str, list[float]] = {}
    for (n, i, secure), r in by_index.items():
        other = by_index.get((n, i, False))
        if secure and other is not None and _num(r.get("rtf")) and _num(other.get("rtf")):
            ratios.setdefault(str(n), []).append(r["rtf"] / other["rtf"])
    out["lockstep_rtf_secure_vs_insecure"] = {n: _median(v) for n, v in ratios.items()}
    out["lockstep_rtf_secure_vs_insecure_pairs"] = ratios

    # 6. realtime capacity at 20 Hz, then the goal's N if the search did not fly it
    rt: dict[str, Any] = {}
    best: int | None = None
    failed_at: int | None = None
    budget_hit = False
    goal_n = sizes.realtime_goal_agents if sizes.realtime_steps else 0
    for n in sizes.realtime_steps:
        elapsed = time.monotonic() - t_start
        # the goal run's time stays reserved while the search is below it
        reserve = _realtime_cost_s(sizes, goal_n) if goal_n and n != goal_n and str(goal_n) not in rt else 0.0
        if elapsed + _realtime_cost_s(sizes, n) + reserve > budget_s:
            budget_hit = True
            break
        r = _section(realtime_section(n),
                     lambda n=n: swarm.realtime(n, duration_s=sizes.realtime_duration_s, workdir=workdir), errors)
        if r is None:
            failed_at = n
            break
        _realtime_row(r, in_search=True)
        rt[str(n)] = r
        if r.get("sustained"):
            best = n
        else:
            failed_at = n
            break
    goal_skipped: str | None = None
    if goal_n and str(goal_n) not in rt and realtime_section(goal_n) not in errors:
        if time.monotonic() - t_start + _realtime_cost_s(sizes, goal_n) > budget_s:
            goal_skipped = (f"the time budget (--budget {budget_s:g} s) was spent before the realtime run of the "
                            f"goal's {goal_n} agents")
        else:
            r = _section(realtime_section(goal_n),
                         lambda: swarm.realtime(goal_n, duration_s=sizes.realtime_duration_s, workdir=workdir), errors)
            if r is not None:
                _realtime_row(r, in_search=False)
                rt[str(goal_n)] = r
    if best is None and failed_at is not None and str(failed_at) in rt:
        best = 0  # the smallest N ran and missed: no N sustained (None: no figure, a run failed)
    out["realtime_max_agents_20hz"] = best
    out["realtime"] = {"runs": rt, "failed_at": failed_at, "search_complete": failed_at is not None,
                       "stopped_by_budget": budget_hit, "goal_agents": goal_n or None,
                       "goal_run_skipped": goal_skipped}
    at = rt.get(str(best)) if best else None
    if at is not None:
        w = at.get("window", {})
        out["realtime_deadline_miss_rate"] = w.get("miss_rate")
        out["realtime_cpu_load_cores"] = at["cpu"].get("machine_busy_cores")
        out["realtime_cpu_agents_cores"] = at["cpu"].get("agents_cores")
    g = rt.get(str(goal_n)) if goal_n else None
    if g is not None:
        out["realtime_at_goal"] = {k: g["row"].get(k) for k in (
            "agents", "miss_rate", "sustained", "contacts", "min_distance_m", "overlap_time_s",
            "cores_per_agent", "agent_cpu_ms_per_s", "agents_cores", "machine_busy_cores", "in_search")}

    # memory per agent as launched by zenflock up (secure, the default): the largest run
    # that reported it; the --insecure runs' only in agent_memory_by_run
    mem_runs = [(f"{r['clock']}{r['uavs']}{'' if r.get('secure', True) else '_insecure'}", r["uavs"],
                 r["memory"], r.get("secure", True))
                for r in [*ls.values(), *li.values(), *rt.values()] if r.get("memory")]
    secure_mem = [x for x in mem_runs if x[3]]
    if secure_mem:
        _, n_mem, mem, _ = max(secure_mem, key=lambda x: x[1])
        out["agent_rss_mb"] = mem["rss_mb"]
        out["agent_pss_mb"] = mem["pss_mb"]
        out["agent_memory_at_uavs"] = n_mem
    if mem_runs:
        out["agent_memory_by_run"] = {name: mm for name, _, mm, _ in mem_runs}
    skeleton_part(out, sizes, errors, workdir=workdir)


def skeleton_part(out: dict[str, Any], sizes: Sizes, errors: dict[str, str], *, workdir: Path) -> None:
    """The transport floor of the whole-swarm goals (`zenflock.bench.skeleton`): the same
    processes, keys, QoS, security and datagram sizes as the `zenflock up` runs above, and
    none of zenflock's computation. out["skeleton"] = {"lockstep": {"3": ..., "3_mavlink": ...},
    "realtime": {"30": ...}}."""
    from zenflock.bench import skeleton

    sk: dict[str, dict[str, Any]] = {"lockstep": {}, "realtime": {}}
    for n, dur, mav in sizes.skeleton_lockstep:
        r = _section(f"skeleton lockstep {n} ({mav})",
                     lambda n=n, dur=dur, mav=mav: skeleton.skeleton_lockstep(
                         n, secure=True, duration_s=dur, workdir=workdir / "skeleton", mav=mav), errors)
        if r is not None:
            sk["lockstep"][str(n) if mav == "udp" else f"{n}_{mav}"] = r
    for n, dur in sizes.skeleton_realtime:
        r = _section(f"skeleton realtime {n}",
                     lambda n=n, dur=dur: skeleton.skeleton_realtime(n, secure=True, duration_s=dur,
                                                                     workdir=workdir / "skeleton"), errors)
        if r is not None:
            sk["realtime"][str(n)] = r
    out["skeleton"] = sk
    out["skeleton_lockstep_sim_rate"] = {k: r.get("sim_rate") for k, r in sk["lockstep"].items()}
    out["skeleton_lockstep_cpu_ms_per_tick"] = {k: (r.get("cpu") or {}).get("cpu_ms_per_tick")
                                                for k, r in sk["lockstep"].items()}
    out["skeleton_realtime_cpu_ms_per_agent_s"] = {k: (r.get("cpu") or {}).get("cpu_ms_per_agent_s")
                                                   for k, r in sk["realtime"].items()}


def _realtime_row(r: dict[str, Any], *, in_search: bool) -> None:
    """Put the figures of a realtime run's table row into r["row"]: missed-tick rate,
    contacts and minimum separation (m), CPU per agent (cores, and ms per agent per wall
    second); drops the per-agent window detail."""
    if isinstance(r.get("window"), dict):
        r["window"].pop("per_agent", None)
    w, c = r.get("window") or {}, r.get("cpu") or {}
    n = r.get("uavs") or 0
    agents_cores = c.get("agents_cores")
    per = agents_cores / n if _num(agents_cores) and n else None
    r["in_search"] = in_search
    r["row"] = {"agents": n, "miss_rate": w.get("miss_rate"), "worst_agent_miss_rate": w.get("worst_agent_miss_rate"),
                "sustained": r.get("sustained"), "contacts": r.get("contacts"),
                "min_distance_m": r.get("min_distance_m"), "overlap_time_s": r.get("overlap_time_s"),
                "cores_per_agent": per, "agent_cpu_ms_per_s": per * 1e3 if per is not None else None,
                "agents_cores": agents_cores, "machine_busy_cores": c.get("machine_busy_cores"),
                "in_search": in_search}


#: growth series the sizes can promise a fit for (>= 2 sizes): series -> (part, Sizes field,
#: the section its points come from, None: the first lockstep run's)
_GROWTH_EXPECTED = {"lockstep_cpu_ms_per_tick": ("swarm", "lockstep", None),
                    "harness_exact_us_per_tick": ("harness", "harness", "harness"),
                    "harness_array_us_per_tick": ("harness", "harness_array", "harness, array")}


def expected_figures(doc: dict[str, Any], sizes: Sizes, *, parts: tuple[str, ...] = PARTS) -> dict[str, str]:
    """Every figure a run of `sizes` (its `parts`) must produce -> the section making it."""
    exp: dict[str, str] = {}
    if "micro" in parts:
        for n in sizes.control_neighbours:
            exp[f"control_step_us_p50@{n}"] = exp[f"control_step_us_p99@{n}"] = "control step"
        for k in ("filterpy_us_p50", "numpy_us_p50", "agent_wrapper_us_p50"):
            exp[f"estimator@{k}"] = "estimator"
        for k in ("encode_us_p50", "decode_us_p50"):
            exp[f"messages@{k}"] = "messages"
    if "mesh" in parts:
        runs = max(1, sizes.mesh_repeats)
        for k in ("mesh_latency_us_p50", "mesh_latency_us_p99", "raw_zenoh_latency_us_p50", "mesh_latency_ratio_vs_raw"):
            exp[k] = mesh_section(secure=False, runs=runs)
        for k in ("mesh_latency_secure_us_p50", "mesh_latency_secure_vs_insecure", "raw_zenoh_secure_vs_insecure"):
            exp[k] = mesh_section(secure=True, runs=runs)
    if "harness" in parts:
        for n, _ in sizes.harness:
            exp[f"harness_rtf@{n}"] = "harness"
        for n, _ in sizes.harness_array:
            exp[f"harness_array_rtf@{n}"] = "harness, array"
    if "memory" in parts:
        exp["memory_floor_mb"] = "memory floor"
    if "swarm" in parts:
        for p in lockstep_plan(sizes):
            if p.run:
                continue
            suffix = "" if p.secure else "_insecure"
            exp[f"lockstep_rtf{suffix}@{p.n}"] = exp[f"lockstep_cpu_ms_per_tick{suffix}@{p.n}"] = p.section
        secure_n = {n for n, _ in sizes.lockstep}
        reps = dict(sizes.lockstep_repeats)
        for n, _ in sizes.lockstep_insecure:
            if n in secure_n:
                exp[f"lockstep_rtf_secure_vs_insecure@{n}"] = lockstep_section(n, secure=False, runs=max(1, reps.get(n, 1)))
        if sizes.realtime_steps:
            first = realtime_section(sizes.realtime_steps[0])
            exp["realtime_max_agents_20hz"] = first
            if doc.get("realtime_max_agents_20hz"):
                at = realtime_section(doc["realtime_max_agents_20hz"])
                for k in ("realtime_deadline_miss_rate", "realtime_cpu_load_cores", "realtime_cpu_agents_cores"):
                    exp[k] = at
            if sizes.realtime_goal_agents:
                exp["realtime_at_goal"] = realtime_section(sizes.realtime_goal_agents)
        if sizes.lockstep or sizes.realtime_steps:
            first = (lockstep_section(sizes.lockstep[0][0], secure=True, runs=max(1, reps.get(sizes.lockstep[0][0], 1)))
                     if sizes.lockstep else realtime_section(sizes.realtime_steps[0]))
            exp["agent_rss_mb"] = exp["agent_pss_mb"] = first
        for n, _, mav in sizes.skeleton_lockstep:
            exp[f"skeleton_lockstep_sim_rate@{n if mav == 'udp' else f'{n}_{mav}'}"] = f"skeleton lockstep {n} ({mav})"
        for n, _ in sizes.skeleton_realtime:
            exp[f"skeleton_realtime_cpu_ms_per_agent_s@{n}"] = f"skeleton realtime {n}"
    for name, (part, field, _source) in _GROWTH_EXPECTED.items():
        if part in parts and len({n for n, _ in getattr(sizes, field)}) >= 2:
            exp[f"growth_exponent@{name}"] = "growth"
    return exp


def missing_figures(doc: dict[str, Any], sizes: Sizes, *, parts: tuple[str, ...] = PARTS) -> dict[str, str]:
    """Figures of `expected_figures` that are absent or not finite -> why (the section's
    error when it failed)."""
    errors = doc.get("errors") or {}
    out: dict[str, str] = {}
    for key, section in expected_figures(doc, sizes, parts=parts).items():
        v = _figure(doc, key)
        if isinstance(v, dict) and v:
            continue
        if _num(v):
            continue
        if v is None or isinstance(v, dict):
            why = "absent"
        else:
            why = f"not a finite number ({v!r})"
        err = errors.get(section)
        if section.startswith("realtime") and err is None:
            rt = doc.get("realtime") or {}
            if rt.get("stopped_by_budget") and not (rt.get("runs") or {}):
                err = "the time budget (--budget) was spent before the first realtime run"
            elif key == "realtime_at_goal" and rt.get("goal_run_skipped"):
                err = rt["goal_run_skipped"]
        if section == "growth" and err is None:
            name = key.split("@", 1)[1]
            source = _GROWTH_EXPECTED[name][2] or lockstep_section(
                sizes.lockstep[0][0], secure=True, runs=max(1, dict(sizes.lockstep_repeats).get(sizes.lockstep[0][0], 1)))
            fit_error = ((doc.get("growth") or {}).get(name) or {}).get("error", "no fit")
            src_err = errors.get(source)
            out[key] = f"{why}: no fit ({fit_error})" + (f"; section '{source}' failed: {src_err}" if src_err else "")
            continue
        out[key] = f"{why}: section '{section}' " + (f"failed: {err}" if err else "did not produce it")
    return out


def _figure(doc: dict[str, Any], key: str) -> Any:
    if "@" in key:
        k, n = key.split("@")
        return (doc.get(k) or {}).get(n)
    return doc.get(key)


# ---------------------------------------------------------------------- goals and floors

def _lockstep_cpu_bound(doc: dict[str, Any], n: str) -> tuple[float | None, str]:
    """The rtf the lockstep run of n agents would reach if its CPU per tick were the only
    limit and every core were busy: cores x simulated s per tick / CPU s per tick."""
    r = (doc.get("lockstep") or {}).get(n) or {}
    cpu_ms = (doc.get("lockstep_cpu_ms_per_tick") or {}).get(n)
    cores = (r.get("cpu") or {}).get("cores") or (doc.get("machine") or {}).get("cores")
    rtf, wall, ticks = r.get("rtf"), r.get("bridge_wall_s"), r.get("ticks")
    if not all(_num(v) and v > 0 for v in (cpu_ms, cores, rtf, wall, ticks)):
        return None, "-"
    sim_ms_per_tick = rtf * wall / ticks * 1e3
    bound = cores * sim_ms_per_tick / cpu_ms
    return bound, (f"CPU bound {bound:.3g}x: {cpu_ms:.1f} ms CPU per {sim_ms_per_tick:.0f} ms tick on {cores} cores"
                   f" (busy {_f((r.get('cpu') or {}).get('machine_busy_cores'), '.2f')})")


def _roles_text(roles: dict[str, Any]) -> str:
    """'agents 1.23, bridge 0.45, ...' of a per-role figure dict (numbers only)."""
    return ", ".join(f"{k} {_f(v, '.2f')}" for k, v in roles.items() if _num(v))


def _skeleton_lockstep_floor(doc: dict[str, Any], n: str) -> tuple[float | None, str]:
    """The lockstep transport floor of n agents: the skeleton's simulated s per wall s (the
    same processes and traffic with zenflock's computation taken out), its CPU per tick by
    role, and the same with the project's MAVLink endpoint where it ran."""
    sk = (doc.get("skeleton") or {}).get("lockstep") or {}
    r = sk.get(n)
    if not r or not _num(r.get("sim_rate")):
        return None, "-"
    c = r.get("cpu") or {}
    roles = c.get("per_role_ms_per_tick") or {}
    text = (f"transport skeleton (no computation) {r['sim_rate']:.3g}x: {_f(c.get('cpu_ms_per_tick'), '.1f')} ms CPU "
            f"per tick ({_roles_text(roles)}), CPU bound "
            f"{_f(c.get('cpu_bound_sim_rate'), '.3g')}x")
    m = sk.get(f"{n}_mavlink")
    if m and _num(m.get("sim_rate")):
        text += (f"; with MAVLink messages {m['sim_rate']:.3g}x, "
                 f"{_f((m.get('cpu') or {}).get('cpu_ms_per_tick'), '.1f')} ms per tick")
    return float(r["sim_rate"]), text


def _harness_law_bound(doc: dict[str, Any], n: str) -> tuple[float | None, str]:
    """The exact harness' rtf if a tick cost only N control steps (estimate + control at
    N-1 neighbours, `control_step_us_p50`): simulated s per tick / (N x step)."""
    step = (doc.get("control_step_us_p50") or {}).get(str(int(n) - 1))
    r = (doc.get("harness") or {}).get(n) or {}
    sim_s, ticks = r.get("sim_s"), r.get("ticks")
    if not (_num(step) and _num(sim_s) and _num(ticks) and ticks > 1):
        return None, "-"
    tick_s = sim_s / (ticks - 1)
    bound = tick_s / (int(n) * step * 1e-6)
    text = f"exact path's law alone {bound:.3g}x ({n} x {step:.0f} us control step per {tick_s * 1e3:.0f} ms tick)"
    fp_ms = (doc.get("estimator") or {}).get("filterpy_ms_per_sim_s")
    if _num(fp_ms) and fp_ms > 0:
        # the floor outside zenflock's code: filterpy's own calls for N UAVs' estimates
        fp_bound = 1e3 / (int(n) * fp_ms)
        return fp_bound, (f"filterpy alone {fp_bound:.3g}x ({n} x {fp_ms:.2f} ms of predicts and updates per "
                          f"simulated s); {text}")
    return bound, text


def _of_runs(k: int, what: str = "runs") -> str:
    return f"median of {k} {what}" if k > 1 else f"{k} {what.split()[-1][:-1]}"


def _goal_detail(doc: dict[str, Any], key: str) -> tuple[str, float | None, str]:
    """(measured text, floor value, floor text) of one goal."""
    v = _figure(doc, key)
    if key == "control_step_us_p50@10":
        r = (doc.get("control_step") or {}).get("10") or {}
        e = doc.get("estimator") or {}
        # the floor: the estimator the project names (filterpy) doing a predict and a GPS
        # update alone, the 7-state filter's own arithmetic in plain numpy beside it
        return (f"{_f(v)} us (p99 {_f(r.get('p99_us'))})", e.get("filterpy_us_p50"),
                f"estimate {_f(r.get('estimate_p50_us'))} + control {_f(r.get('control_p50_us'))} us; "
                f"filterpy predict+GPS update alone {_f(e.get('filterpy_us_p50'))} us (plain numpy "
                f"{_f(e.get('numpy_us_p50'))} us, the agent's wrapper {_f(e.get('agent_wrapper_us_p50'))} us)")
    if key == "mesh_latency_ratio_vs_raw":
        runs = len([x for x in (doc.get("mesh_runs") or {}).get("plain") or [] if x])
        return (f"{_f(v, '.2f')} ({_f(doc.get('mesh_latency_us_p50'), '.0f')} / "
                f"{_f(doc.get('raw_zenoh_latency_us_p50'), '.0f')} us; {_of_runs(runs)})",
                doc.get("raw_codec_ratio_vs_raw"),
                f"with the State's validated JSON encode + decode per hop (raw_codec) "
                f"{_f(doc.get('raw_zenoh_codec_latency_us_p50'), '.0f')} us = "
                f"{_f(doc.get('raw_codec_ratio_vs_raw'), '.2f')} x raw (mesh / that "
                f"{_f(doc.get('mesh_latency_ratio_vs_raw_codec'), '.2f')}); "
                f"raw zenoh asyncio {_f(doc.get('raw_zenoh_latency_us_p50'), '.0f')} us, the same + the echo "
                f"by a woken task (the agent's structure) {_f(doc.get('raw_zenoh_task_latency_us_p50'), '.0f')} us "
                f"(mesh / that {_f(doc.get('mesh_latency_ratio_vs_raw_task'), '.2f')}), blocking "
                f"{_f(doc.get('raw_zenoh_blocking_latency_us_p50'), '.0f')} us, raw UDP "
                f"{_f(doc.get('udp_async_latency_us_p50'), '.0f')} us")
    if key == "mesh_latency_secure_vs_insecure":
        runs = len([x for x in (doc.get("mesh_runs") or {}).get("secure") or [] if x])
        return (f"{_f(v, '.2f')} ({_f(doc.get('mesh_latency_secure_us_p50'), '.0f')} / "
                f"{_f(doc.get('mesh_latency_us_p50'), '.0f')} us; {_of_runs(runs, 'interleaved pairs')})",
                doc.get("raw_zenoh_secure_vs_insecure"),
                f"raw zenoh mTLS / tcp {_f(doc.get('raw_zenoh_secure_vs_insecure'), '.2f')} "
                f"({_f((doc.get('mesh_secure') or {}).get('raw_zenoh_latency_us_p50'), '.0f')} / "
                f"{_f(doc.get('raw_zenoh_latency_us_p50'), '.0f')} us)")
    if key.startswith("lockstep_rtf@"):
        n = key.split("@")[1]
        rep = ((doc.get("lockstep") or {}).get(n) or {}).get("repeats")
        how = f"median of {rep['runs']} runs, {min(rep['rtf']):.3g}-{max(rep['rtf']):.3g}" if rep else "1 run"
        bound, text = _lockstep_cpu_bound(doc, n)
        sk_bound, sk_text = _skeleton_lockstep_floor(doc, n)
        if sk_bound is not None:
            return f"{_f(v, '.3g')}x ({how})", sk_bound, f"{sk_text}; the real run's {text}"
        return f"{_f(v, '.3g')}x ({how})", bound, text
    if key == "realtime_max_agents_20hz":
        rt = doc.get("realtime") or {}
        runs = rt.get("runs") or {}
        fail = runs.get(str(rt.get("failed_at"))) or {}
        measured = (f"{_f(v, 'd')} agents (failed at {rt.get('failed_at')}: "
                    f"{_f(100 * fail['row']['miss_rate'], '.1f') if _num((fail.get('row') or {}).get('miss_rate')) else '-'}"
                    f" % missed; budget stop {rt.get('stopped_by_budget')})")
        g = doc.get("realtime_at_goal")
        if g:
            measured += (f"; goal run {g['agents']}: {_f(100 * g['miss_rate'] if _num(g.get('miss_rate')) else None, '.2f')}"
                         f" % missed, contacts {g.get('contacts')}")
        # CPU bound: the agents the machine's cores would hold at the CPU the run's own
        # processes (agents, bridge, router, recorder, ground station) used per agent, from
        # the largest run whose machine was not saturated (growth.SATURATED_FRACTION)
        from zenflock.bench.growth import SATURATED_FRACTION

        def own_cores(c: dict[str, Any]) -> float:
            return sum(c.get(k) or 0.0 for k in ("agents_cores", "bridge_cores", "router_cores", "recorder_cores",
                                                 "ground_station_cores"))

        sk = ((doc.get("skeleton") or {}).get("realtime") or {}).get(str(rt.get("goal_agents") or 30))
        sk_text = ""
        if sk and _num((sk.get("cpu") or {}).get("cpu_ms_per_agent_s")):
            c = sk["cpu"]
            roles = c.get("per_role_cores") or {}
            sk_text = (f"; transport skeleton of {sk['n']} agents (no computation): {c['cpu_ms_per_agent_s']:.0f} ms "
                       f"CPU per agent per s, CPU bound ~{c['cpu_bound_agents']:.0f} agents, "
                       f"{_f(100 * (sk.get('agents') or {}).get('miss_rate') if _num((sk.get('agents') or {}).get('miss_rate')) else None, '.1f')}"
                       f" % missed ({_roles_text(roles)} cores)")
        cand = [r for r in runs.values() if _num((r.get("cpu") or {}).get("machine_busy_cores"))
                and r["cpu"]["machine_busy_cores"] < SATURATED_FRACTION * (r["cpu"].get("cores") or 1)
                and own_cores(r["cpu"]) > 0]
        if not cand:
            sk_bound = (sk or {}).get("cpu", {}).get("cpu_bound_agents") if sk_text else None
            return (measured, sk_bound, ("- (every realtime run saturated the machine, or none ran)" if runs else "-")
                    + sk_text)
        r = max(cand, key=lambda r: r["uavs"])
        c = r["cpu"]
        ours = own_cores(c)
        bound = r["uavs"] * c["cores"] / ours
        return (measured, bound, f"CPU bound ~{bound:.0f} agents ({r['uavs']} agents: the run's processes "
                f"{ours:.2f} cores, machine {c['machine_busy_cores']:.2f} of {c['cores']} busy; agents "
                f"{_f(1e3 * c['agents_cores'] / r['uavs'] if _num(c.get('agents_cores')) else None, '.0f')} ms CPU "
                "per agent per s)" + sk_text)
    if key.startswith("harness_best_rtf@"):
        n = key.split("@")[1]
        ex = (doc.get("harness_rtf") or {}).get(n)
        arr = (doc.get("harness_array_rtf") or {}).get(n)
        which = (doc.get("harness_best_kind") or {}).get(n)
        bound, text = _harness_law_bound(doc, n)
        ex_txt = _f(ex, ".3g") + "x" if ex is not None else "not run"
        arr_txt = _f(arr, ".3g") + "x" if arr is not None else "not run"
        return (f"{_f(v, '.3g')}x {which or ''} (exact {ex_txt}, array {arr_txt})", bound,
                f"the exact path: {text}" if bound is not None else "-")
    if key in ("agent_rss_mb", "agent_pss_mb"):
        kind = key.split("_")[1]
        fl = doc.get("memory_floor_mb") or {}
        imp = (fl.get("agent_imports") or {}).get(f"{kind}_mb")
        fk = (fl.get("forked_from_preloaded_parent") or {}).get(f"{kind}_mb")
        py = (fl.get("python") or {}).get(f"{kind}_mb")
        mesh = fl.get("forked_secure_mesh") or {}
        mv = mesh.get(f"{kind}_mb")
        floor = mv if _num(mv) else imp
        return (f"{_f(v)} MB ({doc.get('agent_memory_at_uavs')} agents)", floor,
                (f"forked + secure zenoh mesh of {mesh.get('peers')} {_f(mv)} MB; " if _num(mv) else "")
                + f"bare interpreter with the agent's imports {_f(imp)} MB (python alone {_f(py)}; "
                f"forked from a preloaded parent {_f(fk)})")
    return _f(v, ".3g"), None, "-"


def goals(doc: dict[str, Any]) -> dict[str, Any]:
    """Every goal of `GOALS`: {"what", "value", "goal", "met" (None: no figure),
    "measured" (text), "floor" (value the bench measured beside it, or None),
    "floor_text"}."""
    out = {}
    for key, (op, target, what) in GOALS.items():
        v = _figure(doc, key)
        met = None if not _num(v) else (v <= target if op == "<=" else v >= target)
        try:
            measured, floor, floor_text = _goal_detail(doc, key)
        except Exception as e:  # a half-filled document still gets its goals judged
            measured, floor, floor_text = _f(v, ".3g"), None, f"(floor not computed: {type(e).__name__}: {e})"
        if not _num(v):
            measured = "-"
        out[key] = {"what": what, "value": v, "goal": f"{op} {target:g}", "met": met, "measured": measured,
                    "floor": floor, "floor_text": floor_text}
    return out


def _f(v: Any, fmt: str = ".1f") -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan"
    return format(v, fmt) if isinstance(v, int | float) else str(v)


def _columns(header: tuple[str, ...], rows: list[tuple[str, ...]]) -> list[str]:
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header) - 1)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths) + "  {}"
    return [fmt.format(*header), "-" * (sum(widths) + 2 * len(widths) + 30), *(fmt.format(*r) for r in rows)]


def goals_table(doc: dict[str, Any]) -> list[str]:
    """Issue 15's goals side by side: figure, goal, measured, floor, met / missed."""
    rows = []
    for key, g in (doc.get("goals") or {}).items():
        status = "met" if g["met"] else ("MISSED" if g["met"] is False else "n/a")
        rows.append((f"{g['what']} ({key})", g["goal"], g["measured"], status, g["floor_text"]))
    return _columns(("goal figure (key)", "goal", "measured", "status", "floor / bound (measured beside it)"), rows)


def growth_table(doc: dict[str, Any]) -> list[str]:
    """The fitted exponents b of cost = a N^b (`zenflock.bench.growth`)."""
    rows = []
    for name, row in (doc.get("growth") or {}).items():
        ns = ", ".join(str(n) for n in row["n"]) or "-"
        ex = "; not fitted: " + ", ".join(f"N={n} ({e['why']})" for n, e in row["excluded"].items()) \
            if row.get("excluded") else ""
        fit = f"b = {row['b']:.2f}" if "b" in row else "no fit"
        detail = (f"a = {row['a']:.3g} {row['unit']}, R2 {row['r2']:.3f}" if "b" in row else row.get("error", "")) + ex
        rows.append((f"{row['title']} ({row['unit']}) ~ N^b ({name})", fit, f"N = {ns}", detail))
    return _columns(("growth (growth_exponent key)", "exponent", "points", "fit"), rows) if rows else []


def table(doc: dict[str, Any]) -> str:
    """The human-readable tables of a bench document: every figure beside its floor and
    breakdown, then the goals (measured, floor, met / missed), then the growth exponents."""
    mc = doc.get("machine", {})
    rows: list[tuple[str, str, str]] = []

    def add(what: str, value: str, floor: str = "") -> None:
        rows.append((what, value, floor))

    for n, r in (doc.get("control_step") or {}).items():
        add(f"control step, {n} neighbours: p50 / p99 us", f"{_f(r['p50_us'])} / {_f(r['p99_us'])}",
            f"estimate {_f(r['estimate_p50_us'])} + control {_f(r['control_p50_us'])}")
    e = doc.get("estimator")
    if e:
        add("estimator predict+GPS update p50 us: filterpy / numpy", f"{_f(e['filterpy_us_p50'])} / {_f(e['numpy_us_p50'])}",
            f"ratio {_f(e['ratio_filterpy_vs_numpy'], '.2f')}, equal={e['outputs_equal']}, agent wrapper {_f(e['agent_wrapper_us_p50'])}")
    m = doc.get("messages")
    if m:
        add("State encode / decode p50 us", f"{_f(m['encode_us_p50'])} / {_f(m['decode_us_p50'])}",
            f"json {_f(m['json_dumps_us_p50'])} / {_f(m['json_loads_us_p50'])}; {m['state_bytes']} B")
    runs = (doc.get("mesh_runs") or {}).get("repeats") or 1
    med = f", median of {runs} runs" if runs > 1 else ""
    if doc.get("mesh_latency_us_p50") is not None:
        add(f"mesh latency one-way p50 / p99 us{med}", f"{_f(doc['mesh_latency_us_p50'])} / {_f(doc['mesh_latency_us_p99'])}",
            f"raw zenoh asyncio {_f(doc['raw_zenoh_latency_us_p50'])}, with a task wake "
            f"{_f(doc.get('raw_zenoh_task_latency_us_p50'))}, blocking {_f(doc['raw_zenoh_blocking_latency_us_p50'])}, "
            f"UDP {_f(doc['udp_async_latency_us_p50'])}")
        per_run = [r["mesh_latency_ratio_vs_raw"] for r in (doc.get("mesh_runs") or {}).get("plain") or [] if r]
        add("mesh latency ratio vs raw (asyncio)", _f(doc["mesh_latency_ratio_vs_raw"], ".2f"),
            f"vs blocking {_f(doc['mesh_latency_ratio_vs_raw_blocking'], '.2f')}"
            + (f"; runs {', '.join(f'{x:.2f}' for x in per_run)}" if len(per_run) > 1 else ""))
    sm = doc.get("mesh_secure")
    if sm:
        add(f"secure mesh (mTLS + ACL) one-way p50 / p99 us{med}",
            f"{_f(sm['mesh_latency_us_p50'])} / {_f(sm['mesh_latency_us_p99'])}",
            f"x{_f(doc.get('mesh_latency_secure_vs_insecure'), '.2f')} of insecure; raw zenoh mTLS "
            f"{_f(sm['raw_zenoh_latency_us_p50'])} (x{_f(doc.get('raw_zenoh_secure_vs_insecure'), '.2f')} of tcp), "
            f"blocking {_f(sm['raw_zenoh_blocking_latency_us_p50'])}")
    for kind, key in (("exact", "harness"), ("array", "harness_array")):
        for n, r in (doc.get(key) or {}).items():
            add(f"harness ({kind}) {n} UAVs: sim s / wall s", _f(r["rtf"], ".3g"),
                f"{_f(r['us_per_uav_tick'], '.0f')} us per UAV-tick, {_f(r['us_per_uav_tick'] * int(n) / 1e3, '.2f')} "
                f"ms per tick, {r['sim_s']:g} s simulated")
    for n, kind in (doc.get("harness_best_kind") or {}).items():
        add(f"harness {n} UAVs, best (harness_best_rtf)", _f(doc["harness_best_rtf"][n], ".3g"), f"the {kind} harness")
    ls, li = doc.get("lockstep") or {}, doc.get("lockstep_insecure") or {}
    for n in sorted({*ls, *li}, key=int):
        for r, mode, key in ((ls.get(n), "secure", "lockstep_rtf"), (li.get(n), "--insecure", "lockstep_rtf_insecure")):
            if r is None:
                continue
            c = r.get("cpu", {})
            rep = r.get("repeats")
            suffix = "" if key == "lockstep_rtf" else "_insecure"
            fig = (doc.get(key) or {}).get(n)
            cpu = (doc.get(f"lockstep_cpu_ms_per_tick{suffix}") or {}).get(n)
            how = f"median of {rep['runs']}: {', '.join(f'{x:.3g}' for x in rep['rtf'])}; " if rep else ""
            add(f"lockstep {n} agent processes, {mode} ({key}): sim s / wall s", _f(fig, ".3g"),
                f"{how}CPU {_f(cpu, '.1f')} ms/tick ({_f(c.get('agent_cpu_ms_per_tick'), '.2f')} per agent), "
                f"machine {_f(c.get('machine_busy_cores'), '.2f')} cores busy (others {_f(c.get('other_cores'), '.2f')})")
        ratio = (doc.get("lockstep_rtf_secure_vs_insecure") or {}).get(n)
        if ratio is not None:
            cs = (doc.get("lockstep_cpu_ms_per_tick") or {}).get(n)
            ci = (doc.get("lockstep_cpu_ms_per_tick_insecure") or {}).get(n)
            pairs = (doc.get("lockstep_rtf_secure_vs_insecure_pairs") or {}).get(n) or []
            add(f"lockstep {n} agents: secure rtf / insecure rtf", _f(ratio, ".2f"),
                (f"median of {len(pairs)} pairs; " if len(pairs) > 1 else "")
                + f"CPU per tick {_f(cs, '.1f')} ms secure vs {_f(ci, '.1f')} ms insecure")
    for n, r in sorted(((doc.get("realtime") or {}).get("runs") or {}).items(), key=lambda x: int(x[0])):
        w = r.get("row") or {}
        role = "search" if w.get("in_search", True) else "goal run"
        add(f"realtime {n} agents at 20 Hz{'' if r.get('secure', True) else ' --insecure'} ({role}): missed / sustained",
            f"{_f(100 * w['miss_rate'] if _num(w.get('miss_rate')) else None, '.2f')} % / {w.get('sustained')}",
            f"contacts {w.get('contacts')}, min sep {_f(w.get('min_distance_m'), '.1f')} m; CPU per agent "
            f"{_f(w.get('cores_per_agent'), '.3f')} cores = {_f(w.get('agent_cpu_ms_per_s'), '.0f')} ms/s "
            f"(agents {_f(w.get('agents_cores'), '.2f')} of {_f(w.get('machine_busy_cores'), '.2f')} busy cores); "
            f"min {_f((r.get('window') or {}).get('min_rate_hz'), '.1f')} Hz")
    rt = doc.get("realtime") or {}
    if rt:
        add("realtime_max_agents_20hz", _f(doc.get("realtime_max_agents_20hz"), "d"),
            f"failed at {rt.get('failed_at')}, budget stop {rt.get('stopped_by_budget')}"
            + (f"; goal run skipped: {rt['goal_run_skipped']}" if rt.get("goal_run_skipped") else ""))
    sk = doc.get("skeleton") or {}
    for n, r in (sk.get("lockstep") or {}).items():
        c = r.get("cpu") or {}
        add(f"skeleton lockstep {n} (transport floor, {r.get('mav')}, secure): sim s / wall s", _f(r.get("sim_rate"), ".3g"),
            f"CPU {_f(c.get('cpu_ms_per_tick'), '.1f')} ms/tick ({_roles_text(c.get('per_role_ms_per_tick') or {})}); "
            f"CPU bound {_f(c.get('cpu_bound_sim_rate'), '.3g')}x; machine {_f(c.get('machine_busy_cores'), '.2f')} "
            f"cores busy")
    for n, r in (sk.get("realtime") or {}).items():
        c = r.get("cpu") or {}
        a = r.get("agents") or {}
        add(f"skeleton realtime {n} agents (transport floor, secure): CPU ms per agent-s",
            _f(c.get("cpu_ms_per_agent_s"), ".0f"),
            f"CPU bound ~{_f(c.get('cpu_bound_agents'), '.0f')} agents; missed "
            f"{_f(100 * a['miss_rate'] if _num(a.get('miss_rate')) else None, '.1f')} %; cores "
            f"{_roles_text(c.get('per_role_cores') or {})}")
    if doc.get("agent_rss_mb") is not None:
        fl = doc.get("memory_floor_mb") or {}
        fk = fl.get("forked_from_preloaded_parent") or {}
        add(f"agent RSS / PSS MB (zenflock up, {doc.get('agent_memory_at_uavs')} agents)",
            f"{_f(doc['agent_rss_mb'])} / {_f(doc['agent_pss_mb'])}",
            f"imports alone {_f((fl.get('agent_imports') or {}).get('rss_mb'))} RSS; numpy+zenoh+pymavlink "
            f"{_f((fl.get('numpy_zenoh_pymavlink') or {}).get('rss_mb'))}; forked {_f(fk.get('rss_mb'))} / {_f(fk.get('pss_mb'))}")
    missing = doc.get("missing") or {}
    for key in missing:
        add(key, "MISSING", missing[key])
    for name, err in (doc.get("errors") or {}).items():
        add(f"section {name}", "FAILED", err)
    lines = [f"zenflock bench on {mc.get('cpu_model')} x{mc.get('cores')}, Python {mc.get('python')}, "
             f"zenoh {mc.get('zenoh')}, load {mc.get('loadavg_at_start')} -> {mc.get('loadavg_at_end')}"]
    if missing or doc.get("errors"):
        lines.append(f"INCOMPLETE: {len(missing)} figure(s) missing, {len(doc.get('errors') or {})} section(s) failed "
                     "(rows MISSING / FAILED below)")
    if rows:
        lines += _columns(("figure", "value", "beside it (floor, breakdown)"), rows)
    lines += ["", "goals (issue 15): each figure beside its goal and the floor measured in this run", *goals_table(doc)]
    gt = growth_table(doc)
    if gt:
        lines += ["", "cost growth, cost = a N^b fitted on log-log (plot: bench_growth.png beside the JSON)", *gt]
    return "\n".join(lines)


def bench_main(ns: argparse.Namespace) -> int:
    for name in ("zenflock", "zenflock.net.node", "zenflock.up"):
        logging.getLogger(name).setLevel(logging.WARNING)
    sizes = QUICK if ns.quick else FULL
    out_path = Path(ns.out)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="zenflock-bench-") as tmp:
        doc = run_all(sizes, budget_s=ns.budget, workdir=Path(tmp), partial=out_path)
    doc["quick"] = bool(ns.quick)
    from zenflock.bench import growth

    png = out_path.with_name("bench_growth.png")
    try:
        doc["growth_plot"] = str(growth.plot_growth(doc.get("growth") or {}, png))
    except Exception as e:  # the figures are still worth writing
        doc.setdefault("errors", {})["growth plot"] = f"{type(e).__name__}: {e}"
        log.debug("growth plot failed", exc_info=True)
    out_path.write_text(dumps(doc), encoding="utf-8")
    print(table(doc))
    print(f"[bench] figures in {out_path}, growth plot {doc.get('growth_plot', '-')} ({doc['wall_s']:.0f} s)",
          file=sys.stderr)
    missing, errors = doc.get("missing") or {}, doc.get("errors") or {}
    if missing or errors:
        print(f"[bench] FAILED: {len(missing)} figure(s) missing: {', '.join(missing) or '-'}; "
              f"{len(errors)} section(s) failed: {', '.join(errors) or '-'}", file=sys.stderr)
        return 1
    return 0


def add_parser(sub: Any) -> None:
    p = sub.add_parser("bench", help="benchmarks: cost of every layer against its floor (table + JSON)")
    p.add_argument("--out", default="out/bench.json",
                   help="JSON file to write (default out/bench.json); bench_growth.png is written beside it")
    p.add_argument("--quick", action="store_true", help="tiny sizes, no process swarms (smoke test)")
    p.add_argument("--budget", type=float, default=900.0,
                   help="wall seconds for the whole run (default 900); the realtime search stops before exceeding "
                        "it, keeping the time of the goal's realtime run")
    p.set_defaults(func=bench_main)
