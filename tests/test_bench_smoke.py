"""Smoke test of zenflock.bench: every benchmark function at a tiny size, JSON shapes.

GIVEN tiny sizes WHEN each benchmark runs THEN its figures have the keys and types the
bench JSON promises. No timing is asserted (a shared machine makes times meaningless
here); the full run is `make bench`.
"""

from __future__ import annotations

import json
import math

import pytest

from zenflock.bench import mesh, micro, runner, scenarios, sim, swarm
from zenflock.config import load_scenario, loads_scenario
from zenflock.jsonio import jsonable


def _num(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def test_control_step_keys() -> None:
    r = micro.control_step(2, iterations=20, warmup=2)
    for k in ("p50_us", "p99_us", "mean_us", "estimate_p50_us", "control_p50_us"):
        assert _num(r[k]) and r[k] > 0, k
    assert r["neighbours"] == 2 and r["n"] == 20


def test_estimator_filterpy_equals_minimal_numpy() -> None:
    r = micro.estimator(steps=30, blocks=1)
    assert r["outputs_equal"] is True
    assert r["max_abs_diff_x"] <= 1e-9
    for k in ("filterpy_us_p50", "numpy_us_p50", "ratio_filterpy_vs_numpy", "agent_wrapper_us_p50"):
        assert _num(r[k]) and r[k] > 0, k


def test_messages_keys() -> None:
    r = micro.messages(iterations=20)
    assert isinstance(r["state_bytes"], int) and 200 < r["state_bytes"] < 1000
    for k in ("encode_us_p50", "decode_us_p50", "json_dumps_us_p50", "json_loads_us_p50", "agent_receive_us_p50"):
        assert _num(r[k]), k


def test_harness_rtf_keys() -> None:
    r = sim.harness_rtf(3, 0.1)
    assert _num(r["rtf"]) and r["rtf"] > 0
    assert r["ticks"] == 6 and r["min_distance_m"] > 5.0


def test_v_scenarios_load_and_scale() -> None:
    d = scenarios.v_dict(12, clock="realtime", control_rate_hz=20.0)
    sc = loads_scenario(scenarios.to_toml(d), source="<bench>")
    assert len(sc.uavs) == 12 and sc.clock == "realtime" and sc.control_rate_hz == 20.0
    big = scenarios.v_scenario(300)  # beyond MAVLink ids: harness only
    assert len(big.uavs) == 300 and big.leader_id == 1


@pytest.mark.timeout(60)
@pytest.mark.parametrize("secure", [False, True], ids=["tcp", "mtls-acl"])
def test_mesh_latency_keys(secure: bool) -> None:
    r = mesh.run(rounds=20, block=10, timeout_s=45.0, secure=secure)
    for k in ("mesh_latency_us_p50", "mesh_latency_us_p99", "raw_zenoh_latency_us_p50",
              "raw_zenoh_blocking_latency_us_p50", "mesh_latency_ratio_vs_raw", "udp_async_latency_us_p50",
              "raw_zenoh_task_latency_us_p50", "mesh_latency_ratio_vs_raw_task"):
        assert _num(r[k]) and r[k] > 0, k
    assert r["detail"]["rounds"]["mesh"] == r["detail"]["rounds"]["raw_task"] == 20  # plus one warm-up block
    assert sum(r["detail"]["lost"].values()) == 0
    # the codec floor: raw_task plus the State's encode and decode, measured as many rounds
    assert r["detail"]["rounds"]["raw_codec"] == 20 and _num(r["raw_zenoh_codec_latency_us_p50"])


def test_memory_floor_keys() -> None:
    r = swarm.memory_floor(forked=0, sets=("python",))
    assert set(r) == {"python"}
    assert all(_num(r["python"][k]) for k in ("rss_mb", "pss_mb", "uss_mb"))


def test_memory_floor_of_a_secure_mesh() -> None:
    # two forked peers of a secure zenoh mesh: both measured, each above the bare interpreter
    r = swarm.memory_floor(forked=0, sets=("python",), mesh=2)
    m = r["forked_secure_mesh"]
    assert m["peers"] == 2
    assert m["rss_mb"] > r["python"]["rss_mb"] and _num(m["pss_mb"]) and _num(m["uss_mb"])


def test_window_loop_stats_counts_missed_ticks() -> None:
    from zenflock.messages import LoopStats

    # GIVEN an agent that ran 90 of 100 ticks (20 Hz, 5 s) with 2 overruns
    def stats(period_mean_s: float, ticks: int, overruns: int) -> LoopStats:
        return LoopStats(rate_hz=1.0 / period_mean_s, period_mean_s=period_mean_s, period_max_s=0.06,
                         compute_mean_s=0.001, compute_max_s=0.002, overruns=overruns, ticks=ticks)

    a = {2: stats(0.05, 101, 1)}
    b = {2: stats((0.05 * 100 + 5.0) / 190, 191, 3)}
    w = swarm._window_loop_stats(a, b, 5.0, 20.0)
    # THEN 2 overruns + 10 ticks short of 100 expected
    assert w["per_agent"]["2"]["expected"] == 100
    assert w["miss_rate"] == pytest.approx(0.12)


def test_runner_table_and_goals_on_quick_doc(tmp_path) -> None:
    doc = {"machine": {"cpu_model": "x", "cores": 2}, "control_step": {"10": micro.control_step(10, iterations=10)},
           "control_step_us_p50": {}, "harness_rtf": {"3": 60.0}, "harness_best_rtf": {"3": 60.0},
           "realtime_max_agents_20hz": 12,
           "agent_rss_mb": 120.0, "agent_pss_mb": 40.0, "errors": {},
           "memory_floor_mb": {"agent_imports": {"rss_mb": 101.0, "pss_mb": 37.5}}}
    doc["control_step_us_p50"] = {"10": doc["control_step"]["10"]["p50_us"]}
    doc["goals"] = g = runner.goals(doc)
    # THEN issue 15's goals: harness 3 >= 100 (60 misses), 30 agents, PSS <= 40 MB
    assert set(g) == set(runner.GOALS)
    assert g["harness_best_rtf@3"]["met"] is False and g["realtime_max_agents_20hz"]["met"] is False
    assert g["agent_pss_mb"]["met"] is True and g["agent_rss_mb"]["met"] is False and g["lockstep_rtf@3"]["met"] is None
    # AND each figure is shown beside the floor measured for it
    assert g["agent_pss_mb"]["floor"] == 37.5 and "37.5" in g["agent_pss_mb"]["floor_text"]
    text = runner.table(doc)
    assert "control step, 10 neighbours" in text
    line = next(ln for ln in text.splitlines() if "(agent_rss_mb)" in ln)
    assert "<= 110" in line and "120.0 MB" in line and "MISSED" in line and "101.0 MB" in line
    json.dumps(jsonable(doc), allow_nan=False)


def _fake_harness(rtf_by_n: dict[int, float], kind: str | None = None):  # type: ignore[no-untyped-def]
    def run(n: int, duration_s: float) -> dict[str, object]:
        r: dict[str, object] = {"uavs": n, "sim_s": duration_s, "ticks": round(duration_s * 50) + 1,
                                "rtf": rtf_by_n[n], "us_per_uav_tick": 20000.0 / rtf_by_n[n] / n,
                                "wall_s": duration_s / rtf_by_n[n]}
        if kind:
            r["kind"] = kind
        return r
    return run


def test_harness_goals_are_judged_on_the_best_of_exact_and_array(monkeypatch) -> None:
    # GIVEN an exact harness at 0.8x / 0.004x and an array harness at 6x / 0.3x for 100 / 1000 UAVs
    monkeypatch.setattr(sim, "harness_rtf", _fake_harness({3: 120.0, 100: 0.8, 1000: 0.004}))
    monkeypatch.setattr(sim, "array_harness_rtf", _fake_harness({3: 90.0, 100: 6.0, 1000: 0.3}, "array"),
                        raising=False)
    sizes = runner.Sizes(harness=((3, 1.0), (100, 0.1), (1000, 0.02)), harness_array=((3, 1.0), (100, 1.0), (1000, 1.0)))
    out: dict[str, object] = {}
    errors: dict[str, str] = {}
    runner._harness_part(out, sizes, errors)
    # THEN the best per N names its harness, and the goals are judged on it
    assert errors == {}
    assert out["harness_best_kind"] == {"3": "exact", "100": "array", "1000": "array"}
    assert out["harness_array_rtf"] == {"3": 90.0, "100": 6.0, "1000": 0.3}
    g = runner.goals(out)
    assert g["harness_best_rtf@3"]["met"] is True and g["harness_best_rtf@100"]["met"] is True
    assert "exact" in g["harness_best_rtf@3"]["measured"] and "array 90x" in g["harness_best_rtf@3"]["measured"]
    assert g["harness_best_rtf@1000"]["met"] is False and "array" in g["harness_best_rtf@1000"]["measured"]
    # AND the growth of both harnesses is fitted (us per tick = 20 ms / rtf)
    from zenflock.bench import growth

    gr = growth.growth(out)
    assert gr["harness_exact_us_per_tick"]["points"] == 3 and "b" in gr["harness_array_us_per_tick"]


def test_without_the_array_harness_its_section_fails_clearly(monkeypatch) -> None:
    # GIVEN zenflock.bench.sim without array_harness_rtf
    monkeypatch.setattr(sim, "harness_rtf", _fake_harness({3: 50.0, 10: 20.0}))
    monkeypatch.delattr(sim, "array_harness_rtf", raising=False)
    sizes = runner.Sizes(harness=((3, 0.1), (10, 0.1)), harness_array=((3, 0.1), (100, 0.1)))
    out: dict[str, object] = {"errors": {}}
    errors: dict[str, str] = out["errors"]  # type: ignore[assignment]
    # WHEN the harness part runs THEN no crash: the exact figures are there, the array
    # section's error names the missing function, its figures are MISSING with that error
    runner._harness_part(out, sizes, errors)
    assert out["harness_rtf"] == {"3": 50.0, "10": 20.0} and out["harness_array_rtf"] == {}
    assert "array_harness_rtf does not exist" in errors["harness, array"]
    assert out["harness_best_kind"] == {"3": "exact", "10": "exact"}
    miss = runner.missing_figures(out, sizes, parts=("harness",))
    assert set(miss) == {"harness_array_rtf@3", "harness_array_rtf@100", "growth_exponent@harness_array_us_per_tick",
                         "growth_exponent@harness_exact_us_per_tick"}
    assert "array_harness_rtf does not exist" in miss["harness_array_rtf@100"]
    assert "section 'harness, array' failed" in miss["growth_exponent@harness_array_us_per_tick"]


def test_mesh_runs_interleave_and_report_medians(monkeypatch) -> None:
    # GIVEN 5 plain / 5 secure mesh runs whose latency drifts up run by run
    calls: list[bool] = []

    def fake(*, rounds: int, block: int, secure: bool) -> dict[str, object]:
        calls.append(secure)
        i = (len(calls) - 1) // 2  # the pair index (drift)
        raw = 100.0 + 10 * i + (5.0 if secure else 0.0)
        m = (220.0 if not secure else 231.0) + 20 * i
        return {"mesh_latency_us_p50": m, "mesh_latency_us_p99": 2 * m, "raw_zenoh_latency_us_p50": raw,
                "raw_zenoh_blocking_latency_us_p50": raw / 2, "udp_async_latency_us_p50": 20.0,
                "mesh_latency_ratio_vs_raw": m / raw, "mesh_latency_ratio_vs_raw_blocking": 2 * m / raw,
                "raw_zenoh_codec_latency_us_p50": 1.25 * raw, "raw_codec_ratio_vs_raw": 1.25,
                "mesh_latency_ratio_vs_raw_codec": m / (1.25 * raw), "detail": {"i": i}}

    monkeypatch.setattr(mesh, "run", fake)
    out: dict[str, object] = {}
    errors: dict[str, str] = {}
    runner._mesh_part(out, runner.Sizes(mesh_repeats=5), errors)
    # THEN plain and secure alternate, and each figure is the median of its runs
    assert calls == [False, True] * 5 and errors == {}
    assert out["mesh_latency_us_p50"] == pytest.approx(220.0 + 20 * 2)
    ratios = [(231.0 + 20 * i) / (220.0 + 20 * i) for i in range(5)]
    assert out["mesh_latency_secure_vs_insecure"] == pytest.approx(sorted(ratios)[2])
    assert out["raw_zenoh_secure_vs_insecure"] == pytest.approx(sorted((105 + 10 * i) / (100 + 10 * i)
                                                                       for i in range(5))[2])
    assert len(out["mesh_runs"]["secure"]) == 5 and out["mesh_runs"]["repeats"] == 5  # type: ignore[index]
    g = runner.goals(out)
    assert g["mesh_latency_secure_vs_insecure"]["met"] is True and "median of 5" in g["mesh_latency_ratio_vs_raw"]["measured"]
    # the floor: raw zenoh with the State's validated JSON codec per hop, as a ratio to raw
    assert g["mesh_latency_ratio_vs_raw"]["floor"] == pytest.approx(1.25)
    assert "raw_codec" in g["mesh_latency_ratio_vs_raw"]["floor_text"]


def _fake_lockstep(rtfs: dict[tuple[int, bool], list[float]]):  # type: ignore[no-untyped-def]
    seen: list[tuple[int, bool]] = []

    def run(n: int, *, duration_s: float, workdir: object, secure: bool = True) -> dict[str, object]:
        k = sum(1 for x in seen if x == (n, secure))
        seen.append((n, secure))
        rtf = rtfs[(n, secure)][k]
        ticks = round(duration_s * 50)
        wall = duration_s / rtf
        return {"uavs": n, "clock": "lockstep", "secure": secure, "rtf": rtf, "ticks": ticks, "bridge_wall_s": wall,
                "cpu": {"cpu_ms_per_tick": 3.0 * n ** 1.2, "cores": 2, "machine_busy_cores": 1.5},
                "memory": {"rss_mb": 100.0, "pss_mb": 30.0}}
    return run, seen


def test_lockstep_repeats_are_interleaved_and_their_median_is_the_figure(monkeypatch, tmp_path) -> None:
    # GIVEN 5 secure and 5 insecure runs of 3 agents, one of 10 agents each
    run, seen = _fake_lockstep({(3, True): [3.0, 9.0, 4.0, 5.0, 1.0], (3, False): [3.2, 9.5, 4.0, 5.0, 1.0],
                                (10, True): [0.7], (10, False): [0.8]})
    monkeypatch.setattr(swarm, "lockstep", run)
    sizes = runner.Sizes(lockstep=((3, 10.0), (10, 4.0)), lockstep_insecure=((3, 10.0), (10, 4.0)),
                         lockstep_repeats=((3, 5),), realtime_steps=(), skeleton_lockstep=(), skeleton_realtime=())
    out: dict[str, object] = {}
    errors: dict[str, str] = {}
    runner.swarm_part(out, sizes, errors, workdir=tmp_path)
    # THEN secure and insecure alternate; the figure is the median, the pair ratio the median of pairs
    assert seen == [(3, True), (3, False)] * 5 + [(10, True), (10, False)]
    assert out["lockstep_rtf"] == {"3": 4.0, "10": 0.7}
    assert out["lockstep_rtf_secure_vs_insecure"]["3"] == pytest.approx(  # type: ignore[index]
        sorted([3.0 / 3.2, 9.0 / 9.5, 1.0, 1.0, 1.0])[2])
    assert out["lockstep"]["3"]["repeats"]["rtf"] == [1.0, 3.0, 4.0, 5.0, 9.0]  # type: ignore[index]
    # AND the CPU bound beside it: 2 cores x 20 ms per tick / CPU per tick
    g = runner.goals(out)
    cpu3 = 3.0 * 3 ** 1.2
    assert g["lockstep_rtf@3"]["floor"] == pytest.approx(2 * 20.0 / cpu3) and "median of 5" in g["lockstep_rtf@3"]["measured"]
    assert "run 1 of 5" in runner.expected_figures(out, sizes, parts=("swarm",))["lockstep_rtf@3"]
    text = runner.table({**out, "goals": g})
    assert "median of 5: 1, 3, 4, 5, 9" in text and "median of 5 pairs" in text and "CPU bound" in text


def _fake_realtime(miss_by_n: dict[int, float]):  # type: ignore[no-untyped-def]
    flown: list[int] = []

    def run(n: int, *, duration_s: float, workdir: object, secure: bool = True) -> dict[str, object]:
        flown.append(n)
        busy = min(2.0, 0.07 * n)
        return {"uavs": n, "clock": "realtime", "secure": True, "sustained": miss_by_n[n] < 0.01,
                "window": {"miss_rate": miss_by_n[n], "agents_reporting": n, "min_rate_hz": 19.5,
                           "per_agent": {"2": {}}},
                "cpu": {"agents_cores": 0.06 * n, "machine_busy_cores": busy, "cores": 2, "agent_core_mean": 0.06},
                "contacts": 0, "min_distance_m": 9.2, "overlap_time_s": 0.0, "separation_ok": True,
                "memory": {"rss_mb": 100.0, "pss_mb": 30.0}}
    return run, flown


def test_realtime_goal_run_is_flown_after_a_search_that_stopped_below_it(monkeypatch, tmp_path) -> None:
    # GIVEN a search 5, 10, 15 that misses at 10, and the goal of 30 agents
    run, flown = _fake_realtime({5: 0.0, 10: 0.05, 15: 0.2, 30: 0.4})
    monkeypatch.setattr(swarm, "realtime", run)
    sizes = runner.Sizes(lockstep=(), lockstep_insecure=(), realtime_steps=(5, 10, 15), realtime_goal_agents=30,
                         skeleton_lockstep=(), skeleton_realtime=())
    out: dict[str, object] = {}
    errors: dict[str, str] = {}
    runner.swarm_part(out, sizes, errors, workdir=tmp_path)
    # THEN the search stops at 10, the 30-agent run is flown and carries its row
    assert flown == [5, 10, 30] and out["realtime_max_agents_20hz"] == 5
    row = out["realtime"]["runs"]["30"]["row"]  # type: ignore[index]
    assert row["in_search"] is False and row["miss_rate"] == 0.4 and row["contacts"] == 0
    assert row["min_distance_m"] == 9.2 and row["cores_per_agent"] == pytest.approx(0.06)
    assert row["agent_cpu_ms_per_s"] == pytest.approx(60.0)
    assert "per_agent" not in out["realtime"]["runs"]["30"]["window"]  # type: ignore[index]
    assert out["realtime_at_goal"]["agents"] == 30  # type: ignore[index]
    g = runner.goals(out)
    text = runner.table({**out, "goals": g})
    assert "realtime 30 agents at 20 Hz (goal run)" in text and "contacts 0, min sep 9.2 m" in text
    # AND beside the figure the CPU bound of the largest run that did not saturate the machine (10:
    # 0.6 cores for 10 agents -> 2 cores hold ~33), the 30-agent run (2.0 of 2 cores busy) not used
    assert g["realtime_max_agents_20hz"]["floor"] == pytest.approx(10 * 2 / 0.6)
    assert "goal run 30: 40.00 % missed, contacts 0" in g["realtime_max_agents_20hz"]["measured"]
    # AND the budget: with room for one small run besides the goal run's, the search yields to the goal
    run, flown = _fake_realtime({5: 0.0, 10: 0.0, 15: 0.0, 30: 0.0})
    monkeypatch.setattr(swarm, "realtime", run)
    budget = runner._realtime_cost_s(sizes, 5) + runner._realtime_cost_s(sizes, 30) + 5.0
    out = {}
    runner.swarm_part(out, sizes, errors, workdir=tmp_path, budget_s=budget)
    assert flown == [5, 30] and out["realtime"]["stopped_by_budget"] is True  # type: ignore[index]


def test_skeleton_is_the_floor_beside_the_lockstep_and_realtime_goals(monkeypatch, tmp_path) -> None:
    # GIVEN lockstep 3 (secure) at 2.0x, and skeleton runs: lockstep 3 plain UDP 6.5x, with
    # MAVLink 5.0x, and a realtime skeleton of 30 agents at 40 ms CPU per agent-second
    from zenflock.bench import skeleton

    run, _ = _fake_lockstep({(3, True): [2.0]})
    monkeypatch.setattr(swarm, "lockstep", run)
    calls: list[tuple[str, int, str]] = []

    def sk_ls(n: int, *, secure: bool, duration_s: float, workdir: object, mav: str = "udp") -> dict[str, object]:
        calls.append(("lockstep", n, mav))
        assert secure
        rate = 6.5 if mav == "udp" else 5.0
        return {"kind": "skeleton_lockstep", "n": n, "mav": mav, "sim_rate": rate,
                "cpu": {"cpu_ms_per_tick": 6.0, "cpu_bound_sim_rate": 6.7, "machine_busy_cores": 1.9,
                        "per_role_ms_per_tick": {"router": 0.4, "bridge": 1.0, "agent_mean": 1.2}}}

    def sk_rt(n: int, *, secure: bool, duration_s: float, workdir: object) -> dict[str, object]:
        calls.append(("realtime", n, "udp"))
        return {"kind": "skeleton_realtime", "n": n, "agents": {"miss_rate": 0.002},
                "cpu": {"cpu_ms_per_agent_s": 40.0, "cpu_bound_agents": 50.0, "per_role_cores": {"router": 0.1}}}

    monkeypatch.setattr(skeleton, "skeleton_lockstep", sk_ls)
    monkeypatch.setattr(skeleton, "skeleton_realtime", sk_rt)
    sizes = runner.Sizes(lockstep=((3, 10.0),), lockstep_insecure=(), lockstep_repeats=(), realtime_steps=(),
                         skeleton_lockstep=((3, 6.0, "udp"), (3, 6.0, "mavlink")), skeleton_realtime=((30, 6.0),))
    out: dict[str, object] = {}
    errors: dict[str, str] = {}
    runner.swarm_part(out, sizes, errors, workdir=tmp_path)
    assert calls == [("lockstep", 3, "udp"), ("lockstep", 3, "mavlink"), ("realtime", 30, "udp")] and not errors
    assert out["skeleton_lockstep_sim_rate"] == {"3": 6.5, "3_mavlink": 5.0}
    assert out["skeleton_realtime_cpu_ms_per_agent_s"] == {"30": 40.0}
    # THEN the lockstep goal's floor is the skeleton's rate, with its breakdown and the MAVLink variant
    g = runner.goals(out)
    assert g["lockstep_rtf@3"]["floor"] == 6.5 and g["lockstep_rtf@3"]["met"] is False
    ft = g["lockstep_rtf@3"]["floor_text"]
    assert "transport skeleton (no computation) 6.5x" in ft and "with MAVLink messages 5x" in ft and "bridge 1.00" in ft
    # AND the skeleton figures are expected ones (MISSING when a run fails) and rows of the table
    exp = runner.expected_figures(out, sizes, parts=("swarm",))
    assert exp["skeleton_lockstep_sim_rate@3_mavlink"] == "skeleton lockstep 3 (mavlink)"
    assert exp["skeleton_realtime_cpu_ms_per_agent_s@30"] == "skeleton realtime 30"
    assert not runner.missing_figures(out, sizes, parts=("swarm",)).get("skeleton_lockstep_sim_rate@3")
    text = runner.table({**out, "goals": g})
    assert "skeleton lockstep 3 (transport floor, udp, secure)" in text and "CPU bound ~50 agents" in text


def test_cli_has_bench() -> None:
    from zenflock.cli import build_parser

    ns = build_parser().parse_args(["bench", "--quick", "--out", "x.json"])
    assert ns.quick and ns.out == "x.json" and ns.func is runner.bench_main


def test_port_offset_is_free() -> None:
    sc = load_scenario("default")
    off = swarm.pick_port_offset(sc.uav_ids)
    assert 2000 <= off < 40000


def _pos(v: object) -> bool:
    return _num(v) and v > 0  # type: ignore[operator]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_whole_swarm_figures_secure_lockstep_insecure_pair_and_realtime(tmp_path) -> None:
    """The swarm part of `make bench` for real, at small sizes (about 30 s on 2 cores)."""
    # GIVEN lockstep 3 agents secure (the default), the same --insecure, realtime 3 agents 4 s
    sizes = runner.Sizes(lockstep=((3, 3.0),), lockstep_insecure=((3, 3.0),), lockstep_repeats=(), realtime_steps=(3,),
                         realtime_duration_s=4.0, realtime_goal_agents=0)
    # WHEN the bench's own code runs them
    doc = runner.run_all(sizes, budget_s=600.0, workdir=tmp_path, parts=("swarm",))
    # THEN no section failed and every figure of these sizes is there and finite
    assert doc["errors"] == {}
    assert doc["missing"] == {}
    for mode, runs in (("secure", doc["lockstep"]), ("insecure", doc["lockstep_insecure"])):
        r = runs["3"]
        assert r["secure"] is (mode == "secure")
        assert _pos(r["rtf"]) and _pos(r["ticks"]), mode
        assert _pos(r["cpu"]["cpu_ms_per_tick"]) and _pos(r["cpu"]["agent_cpu_ms_per_tick"]), mode
        assert _num(r["cpu"]["machine_busy_cores"]), mode
        m = r["memory"]
        assert m["agents"] == 3 and _pos(m["rss_mb"]) and _pos(m["pss_mb"]) and m["pss_mb"] <= m["rss_mb"], mode
        assert set(r["exit_codes"].values()) == {0}, (mode, r["exit_codes"])
        assert r["contacts"] == 0 and r["separation_ok"] is True, mode
        assert r["deterministic"] is True, mode
        # the mode really differs: secure nodes count ACL refusals, insecure ones have no ACL
        counted = {k: v for k, v in r["acl_refused"].items() if v is not None}
        assert (set(counted) == set(r["acl_refused"])) if mode == "secure" else not counted, r["acl_refused"]
    assert _pos(doc["lockstep_rtf"]["3"]) and _pos(doc["lockstep_rtf_insecure"]["3"])
    assert _pos(doc["lockstep_rtf_secure_vs_insecure"]["3"])
    assert _pos(doc["lockstep_cpu_ms_per_tick"]["3"]) and _pos(doc["lockstep_cpu_ms_per_tick_insecure"]["3"])
    rt = doc["realtime"]["runs"]["3"]
    w = rt["window"]
    assert rt["secure"] is True and set(rt["exit_codes"].values()) == {0}, rt["exit_codes"]
    assert w["agents_reporting"] == 3 and _num(w["miss_rate"]) and 0.0 <= w["miss_rate"] <= 1.0
    assert _pos(w["min_rate_hz"]) and _pos(w["window_s"])
    assert _pos(rt["cpu"]["agents_cores"]) and _num(rt["cpu"]["machine_busy_cores"])
    assert rt["contacts"] == 0 and rt["separation_ok"] is True
    assert doc["realtime_max_agents_20hz"] in (0, 3)  # 0: missed deadlines on a busy machine, not a failure
    if doc["realtime_max_agents_20hz"] == 3:
        assert _num(doc["realtime_deadline_miss_rate"]) and _num(doc["realtime_cpu_load_cores"])
    assert _pos(doc["agent_rss_mb"]) and _pos(doc["agent_pss_mb"]) and doc["agent_memory_at_uavs"] == 3
    assert set(doc["agent_memory_by_run"]) == {"lockstep3", "lockstep3_insecure", "realtime3"}
    g = doc["goals"]
    assert g["lockstep_rtf@3"]["met"] is not None and g["agent_rss_mb"]["met"] is not None
    text = runner.table(doc)
    assert "(lockstep_rtf)" in text and "(lockstep_rtf_insecure)" in text and "secure rtf / insecure rtf" in text
    assert "MISSING" not in text and "FAILED" not in text and "INCOMPLETE" not in text
    json.dumps(jsonable(doc), allow_nan=False)


def test_failed_swarm_sections_are_missing_figures_and_exit_1(tmp_path, monkeypatch) -> None:
    from zenflock.errors import ConfigError

    # GIVEN every whole-swarm run failing the way issue 11 saw (a tcp/ endpoint in secure mode)
    def broken(n: int, **_kw: object) -> dict[str, object]:
        raise ConfigError("connect/endpoints", "'tcp/127.0.0.1:1' is not a tls/ endpoint (secure mode)")

    monkeypatch.setattr(swarm, "lockstep", broken)
    monkeypatch.setattr(swarm, "realtime", broken)
    # (the transport skeleton, which does not fail here, is not flown: 80 s of the suite)
    sizes = runner.Sizes(lockstep=((3, 1.0),), lockstep_insecure=((3, 1.0),), lockstep_repeats=(), realtime_steps=(3,),
                         realtime_goal_agents=0, skeleton_lockstep=(), skeleton_realtime=())
    # WHEN the swarm part runs
    doc = runner.run_all(sizes, budget_s=600.0, workdir=tmp_path, parts=("swarm",))
    # THEN each figure is named missing with the error of the section that should make it
    assert set(doc["errors"]) == {"lockstep 3 agents", "lockstep 3 agents, insecure", "realtime 3 agents at 20 Hz"}
    for key in ("lockstep_rtf@3", "lockstep_cpu_ms_per_tick@3", "lockstep_rtf_insecure@3",
                "lockstep_rtf_secure_vs_insecure@3", "realtime_max_agents_20hz", "agent_rss_mb", "agent_pss_mb"):
        assert key in doc["missing"], key
    assert "not a tls/ endpoint" in doc["missing"]["lockstep_rtf@3"]
    text = runner.table(doc)
    assert text.count("MISSING") >= 7 and "INCOMPLETE" in text and "FAILED" in text
    # AND `zenflock bench` writes the JSON with them, then exits 1
    monkeypatch.setattr(runner, "run_all", lambda *_a, **_k: doc)
    from zenflock.cli import build_parser

    out = tmp_path / "bench.json"
    ns = build_parser().parse_args(["bench", "--quick", "--out", str(out)])
    assert runner.bench_main(ns) == 1
    written = json.loads(out.read_text())
    assert written["errors"] == doc["errors"] and "lockstep_rtf@3" in written["missing"]


def test_missing_figures_flags_non_finite_and_accepts_a_complete_quick_doc() -> None:
    doc = {"harness_rtf": {"3": float("nan")}, "memory_floor_mb": {}, "errors": {}}
    sizes = runner.Sizes(harness=((3, 0.1),), harness_array=())
    miss = runner.missing_figures(doc, sizes, parts=("harness", "memory"))
    assert "not a finite number" in miss["harness_rtf@3"] and "absent" in miss["memory_floor_mb"]
    doc = {"harness_rtf": {"3": 40.0}, "memory_floor_mb": {"python": {"rss_mb": 9.0}}, "errors": {}}
    assert runner.missing_figures(doc, sizes, parts=("harness", "memory")) == {}
    # the quick sizes ask no whole-swarm figure
    quick = runner.expected_figures({}, runner.QUICK)
    assert quick and not [k for k, sec in quick.items() if sec.startswith(("lockstep", "realtime"))]


def test_lockstep_plan_pairs_each_insecure_run_after_its_secure_run() -> None:
    plan = runner.lockstep_plan(runner.FULL)
    # the 5 repeats of 3 agents alternate secure / --insecure, then 10 agents' pair, then 20 and 30 secure
    assert plan[:12] == [(3, 10.0, True, i // 2, 5) if k % 2 == 0 else (3, 10.0, False, i // 2, 5)
                         for k, i in enumerate(range(10))] + [(10, 4.0, True, 0, 1), (10, 4.0, False, 0, 1)]
    assert [(p.n, p.secure) for p in plan[12:]] == [(20, True), (30, True)]
    assert plan[1].section == "lockstep 3 agents, insecure, run 1 of 5" and plan[10].section == "lockstep 10 agents"
    assert runner.lockstep_plan(runner.Sizes(lockstep=(), lockstep_insecure=((5, 1.0),))) == [(5, 1.0, False, 0, 1)]


def test_life_loop_stats_from_the_agents_final_books(tmp_path) -> None:
    # GIVEN two agents' final books: 2 lived 10 s at 20 Hz with 3 overruns and every tick
    # (201 ticks, mean period 0.05 s); 3 lived as long but ticked only 181 times; 4 wrote none
    for uid, ticks, over in ((2, 201, 3), (3, 181, 0)):
        loop = {"ticks": ticks, "overruns": over, "period_mean_s": 10.0 / (ticks - 1), "period_max_s": 0.2,
                "compute_max_s": 0.1, "rate_hz": 20.0, "compute_mean_s": 0.01}
        (tmp_path / f"agent{uid}.json").write_text(json.dumps({"loop": loop}))
    # WHEN the whole lives are judged at 20 Hz
    r = swarm._life_loop_stats(tmp_path, (2, 3, 4), 20.0)
    # THEN 200 expected each: 2 missed 3 (its overruns), 3 missed the 19 ticks it never ran
    assert r["agents_reporting"] == 2 and r["per_agent"]["2"]["expected"] == 200
    assert r["per_agent"]["2"]["miss_rate"] == pytest.approx(3 / 200)
    assert r["per_agent"]["3"]["miss_rate"] == pytest.approx(19 / 200)
    assert r["miss_rate"] == pytest.approx(22 / 400) and r["worst_agent_miss_rate"] == pytest.approx(19 / 200)
    assert swarm._life_loop_stats(tmp_path / "none", (2,), 20.0)["miss_rate"] is None
