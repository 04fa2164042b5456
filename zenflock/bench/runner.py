"""`zenflock bench`: every benchmark of `zenflock.bench`, a table on stdout, JSON on disk.

    zenflock bench --out out/bench.json        the full set (about 10 minutes on 2 cores)
    zenflock bench --quick --out FILE.json     tiny sizes, seconds (smoke test)

Sections run in a fixed order (micro, mesh, harness, memory floor, lockstep, realtime);
one that fails is recorded with its error (`errors`) and the rest still run. The whole-swarm
runs are `zenflock up`'s default, secure (mutual TLS + access control, signed MAVLink, keys
made per run); the lockstep runs of `Sizes.lockstep_insecure` are repeated with
``--insecure`` right after (`lockstep_rtf_insecure`, `lockstep_rtf_secure_vs_insecure`),
the cost of security. Every figure the sizes ask for is checked at the end (`missing`:
absent or not finite, with the failed section's error): the table shows MISSING / FAILED
rows and `zenflock bench` exits 1, after writing the JSON, naming them. The realtime capacity
search steps N up until a run misses >= 1 % of its deadlines or loses separation, or the
time budget (`--budget`, wall seconds for the whole bench) is spent; the figure is then
the largest N that passed, with `search_complete` saying whether the search ended on a
failing N. Goals (issue 6) are reported as met / missed next to each figure, never
asserted. Every process a section starts is stopped by that section.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from zenflock.bench import measure
from zenflock.jsonio import dumps

log = logging.getLogger("zenflock.bench")


@dataclass(frozen=True)
class Sizes:
    """How big each benchmark runs."""

    control_neighbours: tuple[int, ...] = (2, 5, 10, 50)
    control_iterations: int = 2000
    estimator_steps: int = 2000
    message_iterations: int = 5000
    mesh_rounds: int = 2000
    mesh_block: int = 200
    harness: tuple[tuple[int, float], ...] = ((3, 20.0), (100, 1.0), (1000, 0.02))
    lockstep: tuple[tuple[int, float], ...] = ((3, 10.0), (10, 4.0), (30, 1.0))
    realtime_steps: tuple[int, ...] = (5, 10, 15, 20, 25, 30, 40, 50)
    realtime_duration_s: float = 8.0
    memory_forked: int = 3
    #: lockstep runs repeated with --insecure (plain tcp/, no ACL, unsigned MAVLink), each
    #: right after the secure run of its size: the cost of security
    lockstep_insecure: tuple[tuple[int, float], ...] = ((3, 10.0), (10, 4.0))


FULL = Sizes()
QUICK = Sizes(control_neighbours=(2, 5), control_iterations=50, estimator_steps=50, message_iterations=50,
              mesh_rounds=40, mesh_block=20, harness=((3, 0.2),), lockstep=(), realtime_steps=(),
              memory_forked=1, lockstep_insecure=())

GOALS = {
    "control_step_us_p50@10": ("<=", 100.0),
    "mesh_latency_ratio_vs_raw": ("<=", 1.2),
    "lockstep_rtf@3": (">=", 10.0),
    "harness_rtf@3": (">=", 50.0),
    "harness_rtf@100": (">=", 2.0),
    "realtime_max_agents_20hz": (">=", 30),
    "agent_rss_mb": ("<=", 110.0),
    "agent_pss_mb": ("<=", 50.0),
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
    the top level), with `errors` (section -> error) and `missing` (figure -> why).
    `partial`: a file rewritten before every section with the figures so far."""
    global _checkpoint

    t_start = time.monotonic()
    errors: dict[str, str] = {}
    out: dict[str, Any] = {"schema": "zenflock.Bench/1", "machine": measure.machine(),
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
            out["memory_floor_mb"] = _section("memory floor", lambda: swarm.memory_floor(forked=sizes.memory_forked),
                                              errors)
        if "swarm" in parts:
            swarm_part(out, sizes, errors, workdir=workdir, t_start=t_start, budget_s=budget_s)
    finally:
        _checkpoint = None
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


def _mesh_part(out: dict[str, Any], sizes: Sizes, errors: dict[str, str]) -> None:
    from zenflock.bench import mesh

    # 3. mesh latency
    m = _section("mesh latency", lambda: mesh.run(rounds=sizes.mesh_rounds, block=sizes.mesh_block), errors)
    if m:
        out.update({k: v for k, v in m.items() if k != "detail"})
        out["mesh"] = m["detail"]
    # 3b. the same over mutual TLS + access control (the default of every run)
    ms = _section("mesh latency, secure", lambda: mesh.run(rounds=sizes.mesh_rounds, block=sizes.mesh_block,
                                                           secure=True), errors)
    if ms:
        out["mesh_secure"] = {k: v for k, v in ms.items() if k != "detail"}
        out["mesh_secure"]["detail"] = ms["detail"]
        out["mesh_latency_secure_us_p50"] = ms["mesh_latency_us_p50"]
        if m:
            out["mesh_latency_secure_vs_insecure"] = ms["mesh_latency_us_p50"] / m["mesh_latency_us_p50"]


def _harness_part(out: dict[str, Any], sizes: Sizes, errors: dict[str, str]) -> None:
    from zenflock.bench import sim

    # 5. harness
    hr = _section("harness", lambda: {n: sim.harness_rtf(n, d) for n, d in sizes.harness}, errors) or {}
    out["harness_rtf"] = {str(n): r["rtf"] for n, r in hr.items()}
    out["harness"] = {str(n): r for n, r in hr.items()}


def lockstep_section(n: int, *, secure: bool) -> str:
    """The section name of a lockstep run (its key in `errors`)."""
    return f"lockstep {n} agents" + ("" if secure else ", insecure")


def realtime_section(n: int) -> str:
    return f"realtime {n} agents at 20 Hz"


def lockstep_plan(sizes: Sizes) -> list[tuple[int, float, bool]]:
    """(agents, duration, secure) of every lockstep run, each --insecure run right after
    the secure run of its size (so the pair sees the same machine)."""
    insecure = dict(sizes.lockstep_insecure)
    plan: list[tuple[int, float, bool]] = []
    for n, d in sizes.lockstep:
        plan.append((n, d, True))
        if n in insecure:
            plan.append((n, insecure.pop(n), False))
    return plan + [(n, d, False) for n, d in insecure.items()]


def _num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def swarm_part(out: dict[str, Any], sizes: Sizes, errors: dict[str, str], *, workdir: Path,
               t_start: float | None = None, budget_s: float = math.inf) -> None:
    """The whole-swarm figures (`zenflock up` runs, secure by default, and the --insecure
    lockstep pairs) into `out`; a failed run's error into `errors`. `budget_s`: wall seconds
    since `t_start` (default: now) the realtime search may not exceed."""
    from zenflock.bench import swarm

    t_start = time.monotonic() if t_start is None else t_start
    # 4. lockstep via zenflock up: secure (the default), and --insecure beside it
    ls: dict[str, Any] = {}
    li: dict[str, Any] = {}
    for n, dur, secure in lockstep_plan(sizes):
        r = _section(lockstep_section(n, secure=secure),
                     lambda n=n, dur=dur, secure=secure: swarm.lockstep(n, duration_s=dur, workdir=workdir,
                                                                         secure=secure), errors)
        if r is not None:
            (ls if secure else li)[str(n)] = r
    for suffix, runs in (("", ls), ("_insecure", li)):
        out[f"lockstep_rtf{suffix}"] = {n: r.get("rtf") for n, r in runs.items()}
        out[f"lockstep_cpu_ms_per_tick{suffix}"] = {n: (r.get("cpu") or {}).get("cpu_ms_per_tick")
                                                    for n, r in runs.items()}
    out["lockstep"] = ls
    out["lockstep_insecure"] = li
    out["lockstep_rtf_secure_vs_insecure"] = {
        n: ls[n]["rtf"] / li[n]["rtf"] for n in ls if n in li and _num(ls[n].get("rtf")) and _num(li[n].get("rtf"))}

    # 6. realtime capacity at 20 Hz
    rt: dict[str, Any] = {}
    best: int | None = None
    failed_at: int | None = None
    budget_hit = False
    for n in sizes.realtime_steps:
        elapsed = time.monotonic() - t_start
        # a run costs roughly its duration plus ~1.2 s of start-up per agent on 2 cores
        if elapsed + sizes.realtime_duration_s + 1.2 * n + 15 > budget_s:
            budget_hit = True
            break
        r = _section(realtime_section(n),
                     lambda n=n: swarm.realtime(n, duration_s=sizes.realtime_duration_s, workdir=workdir), errors)
        if r is None:
            failed_at = n
            break
        if isinstance(r.get("window"), dict):
            r["window"].pop("per_agent", None)
        rt[str(n)] = r
        if r.get("sustained"):
            best = n
        else:
            failed_at = n
            break
    if best is None and failed_at is not None and str(failed_at) in rt:
        best = 0  # the smallest N ran and missed: no N sustained (None: no figure, a run failed)
    out["realtime_max_agents_20hz"] = best
    out["realtime"] = {"runs": rt, "failed_at": failed_at, "search_complete": failed_at is not None,
                       "stopped_by_budget": budget_hit}
    at = rt.get(str(best)) if best else None
    if at is not None:
        w = at.get("window", {})
        out["realtime_deadline_miss_rate"] = w.get("miss_rate")
        out["realtime_cpu_load_cores"] = at["cpu"].get("machine_busy_cores")
        out["realtime_cpu_agents_cores"] = at["cpu"].get("agents_cores")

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
        for k in ("mesh_latency_us_p50", "mesh_latency_us_p99", "raw_zenoh_latency_us_p50", "mesh_latency_ratio_vs_raw"):
            exp[k] = "mesh latency"
        exp["mesh_latency_secure_us_p50"] = "mesh latency, secure"
        exp["mesh_latency_secure_vs_insecure"] = "mesh latency, secure"
    if "harness" in parts:
        for n, _ in sizes.harness:
            exp[f"harness_rtf@{n}"] = "harness"
    if "memory" in parts:
        exp["memory_floor_mb"] = "memory floor"
    if "swarm" in parts:
        for n, _, secure in lockstep_plan(sizes):
            suffix = "" if secure else "_insecure"
            exp[f"lockstep_rtf{suffix}@{n}"] = exp[f"lockstep_cpu_ms_per_tick{suffix}@{n}"] = \
                lockstep_section(n, secure=secure)
        secure_n = {n for n, _ in sizes.lockstep}
        for n, _ in sizes.lockstep_insecure:
            if n in secure_n:
                exp[f"lockstep_rtf_secure_vs_insecure@{n}"] = lockstep_section(n, secure=False)
        if sizes.realtime_steps:
            first = realtime_section(sizes.realtime_steps[0])
            exp["realtime_max_agents_20hz"] = first
            if doc.get("realtime_max_agents_20hz"):
                at = realtime_section(doc["realtime_max_agents_20hz"])
                for k in ("realtime_deadline_miss_rate", "realtime_cpu_load_cores", "realtime_cpu_agents_cores"):
                    exp[k] = at
        if sizes.lockstep or sizes.realtime_steps:
            first = (lockstep_section(sizes.lockstep[0][0], secure=True) if sizes.lockstep
                     else realtime_section(sizes.realtime_steps[0]))
            exp["agent_rss_mb"] = exp["agent_pss_mb"] = first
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
        out[key] = f"{why}: section '{section}' " + (f"failed: {err}" if err else "did not produce it")
    return out


def _figure(doc: dict[str, Any], key: str) -> Any:
    if "@" in key:
        k, n = key.split("@")
        return (doc.get(k) or {}).get(n)
    return doc.get(key)


def goals(doc: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for key, (op, target) in GOALS.items():
        v = _figure(doc, key)
        met = None if v is None else (v <= target if op == "<=" else v >= target)
        out[key] = {"value": v, "goal": f"{op} {target:g}", "met": met}
    return out


def _f(v: Any, fmt: str = ".1f") -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan"
    return format(v, fmt) if isinstance(v, int | float) else str(v)


def table(doc: dict[str, Any]) -> str:
    """The human-readable table of a bench document."""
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
    if doc.get("mesh_latency_us_p50") is not None:
        add("mesh latency one-way p50 / p99 us", f"{_f(doc['mesh_latency_us_p50'])} / {_f(doc['mesh_latency_us_p99'])}",
            f"raw zenoh asyncio {_f(doc['raw_zenoh_latency_us_p50'])}, blocking {_f(doc['raw_zenoh_blocking_latency_us_p50'])}, "
            f"UDP {_f(doc['udp_async_latency_us_p50'])}")
        add("mesh latency ratio vs raw (asyncio)", _f(doc["mesh_latency_ratio_vs_raw"], ".2f"),
            f"vs blocking {_f(doc['mesh_latency_ratio_vs_raw_blocking'], '.2f')}")
    sm = doc.get("mesh_secure")
    if sm:
        add("secure mesh (mTLS + ACL) one-way p50 / p99 us",
            f"{_f(sm['mesh_latency_us_p50'])} / {_f(sm['mesh_latency_us_p99'])}",
            f"x{_f(doc.get('mesh_latency_secure_vs_insecure'), '.2f')} of insecure; raw zenoh mTLS "
            f"{_f(sm['raw_zenoh_latency_us_p50'])}, blocking {_f(sm['raw_zenoh_blocking_latency_us_p50'])}")
    for n, r in (doc.get("harness") or {}).items():
        add(f"harness {n} UAVs: sim s / wall s", _f(r["rtf"], ".3g"),
            f"{_f(r['us_per_uav_tick'], '.0f')} us per UAV-tick, {r['sim_s']:g} s simulated")
    ls, li = doc.get("lockstep") or {}, doc.get("lockstep_insecure") or {}
    for n in sorted({*ls, *li}, key=int):
        for r, mode, key in ((ls.get(n), "secure", "lockstep_rtf"), (li.get(n), "--insecure", "lockstep_rtf_insecure")):
            if r is None:
                continue
            c = r.get("cpu", {})
            add(f"lockstep {n} agent processes, {mode} ({key}): sim s / wall s", _f(r.get("rtf"), ".3g"),
                f"CPU {_f(c.get('cpu_ms_per_tick'), '.1f')} ms/tick ({_f(c.get('agent_cpu_ms_per_tick'), '.2f')} per agent), "
                f"machine {_f(c.get('machine_busy_cores'), '.2f')} cores busy (others {_f(c.get('other_cores'), '.2f')})")
        ratio = (doc.get("lockstep_rtf_secure_vs_insecure") or {}).get(n)
        if ratio is not None:
            cs = (doc.get("lockstep_cpu_ms_per_tick") or {}).get(n)
            ci = (doc.get("lockstep_cpu_ms_per_tick_insecure") or {}).get(n)
            add(f"lockstep {n} agents: secure rtf / insecure rtf", _f(ratio, ".2f"),
                f"CPU per tick {_f(cs, '.1f')} ms secure vs {_f(ci, '.1f')} ms insecure")
    for n, r in ((doc.get("realtime") or {}).get("runs") or {}).items():
        w, c = r.get("window", {}), r.get("cpu", {})
        add(f"realtime {n} agents at 20 Hz{'' if r.get('secure', True) else ' --insecure'}: miss rate / sustained",
            f"{_f(100 * w['miss_rate'] if w.get('miss_rate') is not None else None, '.2f')} % / {r.get('sustained')}",
            f"min {_f(w.get('min_rate_hz'), '.1f')} Hz, CPU agents {_f(c.get('agents_cores'), '.2f')} of "
            f"{_f(c.get('machine_busy_cores'), '.2f')} busy cores, sep ok {r.get('separation_ok')}")
    rt = doc.get("realtime") or {}
    add("realtime_max_agents_20hz", _f(doc.get("realtime_max_agents_20hz"), "d"),
        f"failed at {rt.get('failed_at')}, budget stop {rt.get('stopped_by_budget')}")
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
    w1 = max(len(r[0]) for r in rows)
    w2 = max(len(r[1]) for r in rows)
    lines = [f"zenflock bench on {mc.get('cpu_model')} x{mc.get('cores')}, Python {mc.get('python')}, "
             f"zenoh {mc.get('zenoh')}, load {mc.get('loadavg_at_start')} -> {mc.get('loadavg_at_end')}"]
    if missing or doc.get("errors"):
        lines.append(f"INCOMPLETE: {len(missing)} figure(s) missing, {len(doc.get('errors') or {})} section(s) failed "
                     "(rows MISSING / FAILED below)")
    lines += [f"{'figure':<{w1}}  {'value':<{w2}}  beside it (floor, breakdown)", "-" * (w1 + w2 + 40)]
    lines += [f"{a:<{w1}}  {b:<{w2}}  {c}" for a, b, c in rows]
    lines.append("goals: " + ", ".join(
        f"{k} {g['goal']}: {_f(g['value'], '.3g')} {'met' if g['met'] else ('MISSED' if g['met'] is False else 'n/a')}"
        for k, g in (doc.get("goals") or {}).items()))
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
    out_path.write_text(dumps(doc), encoding="utf-8")
    print(table(doc))
    print(f"[bench] figures in {out_path} ({doc['wall_s']:.0f} s)", file=sys.stderr)
    missing, errors = doc.get("missing") or {}, doc.get("errors") or {}
    if missing or errors:
        print(f"[bench] FAILED: {len(missing)} figure(s) missing: {', '.join(missing) or '-'}; "
              f"{len(errors)} section(s) failed: {', '.join(errors) or '-'}", file=sys.stderr)
        return 1
    return 0


def add_parser(sub: Any) -> None:
    p = sub.add_parser("bench", help="benchmarks: cost of every layer against its floor (table + JSON)")
    p.add_argument("--out", default="out/bench.json", help="JSON file to write (default out/bench.json)")
    p.add_argument("--quick", action="store_true", help="tiny sizes, no process swarms (smoke test)")
    p.add_argument("--budget", type=float, default=600.0,
                   help="wall seconds for the whole run; the realtime search stops before exceeding it")
    p.set_defaults(func=bench_main)
