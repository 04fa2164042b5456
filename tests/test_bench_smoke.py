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
              "raw_zenoh_blocking_latency_us_p50", "mesh_latency_ratio_vs_raw", "udp_async_latency_us_p50"):
        assert _num(r[k]) and r[k] > 0, k
    assert r["detail"]["rounds"]["mesh"] == 20  # plus one warm-up block, not counted
    assert sum(r["detail"]["lost"].values()) == 0


def test_memory_floor_keys() -> None:
    r = swarm.memory_floor(forked=0, sets=("python",))
    assert set(r) == {"python"}
    assert all(_num(r["python"][k]) for k in ("rss_mb", "pss_mb", "uss_mb"))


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
           "control_step_us_p50": {}, "harness_rtf": {"3": 60.0}, "realtime_max_agents_20hz": 12,
           "agent_rss_mb": 120.0, "agent_pss_mb": 40.0, "errors": {}}
    doc["control_step_us_p50"] = {"10": doc["control_step"]["10"]["p50_us"]}
    g = runner.goals(doc)
    assert g["harness_rtf@3"]["met"] is True and g["realtime_max_agents_20hz"]["met"] is False
    assert g["agent_pss_mb"]["met"] is True and g["lockstep_rtf@3"]["met"] is None
    text = runner.table(doc)
    assert "control step, 10 neighbours" in text
    json.dumps(jsonable(doc), allow_nan=False)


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
    sizes = runner.Sizes(lockstep=((3, 3.0),), lockstep_insecure=((3, 3.0),), realtime_steps=(3,),
                         realtime_duration_s=4.0)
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
    sizes = runner.Sizes(lockstep=((3, 1.0),), lockstep_insecure=((3, 1.0),), realtime_steps=(3,))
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
    sizes = runner.Sizes(harness=((3, 0.1),))
    miss = runner.missing_figures(doc, sizes, parts=("harness", "memory"))
    assert "not a finite number" in miss["harness_rtf@3"] and "absent" in miss["memory_floor_mb"]
    doc = {"harness_rtf": {"3": 40.0}, "memory_floor_mb": {"python": {"rss_mb": 9.0}}, "errors": {}}
    assert runner.missing_figures(doc, sizes, parts=("harness", "memory")) == {}
    # the quick sizes ask no whole-swarm figure
    quick = runner.expected_figures({}, runner.QUICK)
    assert quick and not [k for k, sec in quick.items() if sec.startswith(("lockstep", "realtime"))]


def test_lockstep_plan_pairs_each_insecure_run_after_its_secure_run() -> None:
    assert runner.lockstep_plan(runner.FULL)[:4] == [(3, 10.0, True), (3, 10.0, False), (10, 4.0, True),
                                                     (10, 4.0, False)]
    assert runner.lockstep_plan(runner.Sizes(lockstep=(), lockstep_insecure=((5, 1.0),))) == [(5, 1.0, False)]
