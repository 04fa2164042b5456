"""Measured delay tolerance against `zenflock margin` (issue 4), on the in-process harness
with the lockstep delay model (deterministic; it models delay, it is not the network).

The pass criteria are fixed before any run: they come from `zenflock margin --json` (the
effective loop margin) and from zenflock.sweep's convergence test (altitude consensus
error within the paper's 1.2 m over the final third, no contact)."""

from __future__ import annotations

import contextlib
import io
import json
import math
from pathlib import Path

import pytest

from onboard.core.delay import DelayModel
from zenflock import cli
from zenflock.config import load_scenario
from zenflock.sweep import (
    SETTLE_BAND_M,
    SweepPoint,
    find_breakdown,
    loop_point,
    parse_range,
    run_point,
    sweep,
)


@pytest.fixture(scope="module")
def margin() -> dict:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert cli.main(["margin", "--json"]) == 0
    return json.loads(buf.getvalue())


@pytest.fixture(scope="module")
def runs() -> dict[int, dict]:
    return {}


def _loop_run(n: int, runs: dict[int, dict]) -> dict:
    sc = load_scenario("default")
    if n not in runs:
        dt = 1.0 / sc.control_rate_hz
        runs[n] = run_point(sc, loop_point(n * dt, dt_s=dt))
    return runs[n]


def _ticks(delay_s: float) -> int:
    return math.floor(delay_s / 0.02 + 0.5)


def test_loop_delay_at_0p8_margin_converges(margin: dict, runs: dict) -> None:
    # GIVEN the same one-way delay on every agent-bridge link, loop = 0.8 x effective margin
    n = _ticks(0.8 * margin["loop_delay_margin_effective_s"])
    row = _loop_run(n, runs)
    # THEN the formation converges, without contact
    assert row["converged"], row
    assert row["contacts"] == 0


def test_loop_delay_at_1p3_margin_does_not_converge(margin: dict, runs: dict) -> None:
    n = _ticks(1.3 * margin["loop_delay_margin_effective_s"])
    row = _loop_run(n, runs)
    assert not row["converged"], row
    # the vertical oscillation is what failed: it stays above the settling band
    assert row["vertical_osc_max_m"] > 1.2


def test_measured_breakdown_within_20_percent_of_prediction(margin: dict, runs: dict) -> None:
    pred = margin["loop_delay_margin_effective_s"]
    lo, hi = _ticks(0.8 * pred), _ticks(1.3 * pred)
    assert _loop_run(lo, runs)["converged"] and not _loop_run(hi, runs)["converged"]
    first_fail = find_breakdown(lambda n: _loop_run(n, runs)["converged"], lo, hi)
    measured = (first_fail - 0.5) * 0.02  # between the last converged and the first failing tick
    print(f"\nloop delay breakdown: measured {measured * 1000:.0f} ms; predicted effective {pred * 1000:.0f} ms "
          f"(agent's filter predicts with its own setpoints), continuous law on fresh-looking state "
          f"{margin['loop_delay_margin_s'] * 1000:.0f} ms (no such compensation)")
    assert abs(measured / pred - 1.0) <= 0.20


def test_neighbour_delay_below_max_age_converges_with_and_without_prediction(margin: dict) -> None:
    # GIVEN the theory: no crossing for neighbour-only delay (with or without the agent's prediction)
    assert margin["neighbour_delay_margin_s"] is None
    assert margin["neighbour_delay_margin_effective_s"] is None
    assert margin["neighbour_delay_margin_effective_uncompensated_s"] is None
    sc = load_scenario("default")
    n = _ticks(0.9 * sc.neighbour_max_age_s)
    for predict in (True, False):
        pt = SweepPoint("mesh", n * 0.02, 0.0, DelayModel(neighbour_ticks=n, predict_neighbours=predict), n * 0.02)
        row = run_point(sc, pt)
        # THEN the formation converges at 0.9 x the largest age the law accepts
        assert row["converged"], (predict, row)


def test_sweep_writes_table_plot_and_breakdown(tmp_path: Path, margin: dict) -> None:
    sc = load_scenario("default")
    lines: list[str] = []
    res = sweep(sc, link="mavlink", delays_s=[0.0, 0.25], losses=[0.0], out=tmp_path, duration_s=45.0,
                progress=lines.append)
    for f in ("sweep.csv", "sweep.png", "sweep.json"):
        assert (tmp_path / f).stat().st_size > 0
    assert res["predicted_breakdown_s"] == pytest.approx(margin["loop_delay_margin_effective_s"])
    assert res["measured_breakdown"]["0"]["first_failed_s"] == pytest.approx(0.5)
    assert any("measured breakdown" in x for x in lines)
    rows = (tmp_path / "sweep.csv").read_text().splitlines()
    assert len(rows) == 3 and "vertical_osc_rms_m" in rows[0]


def test_parse_range() -> None:
    assert parse_range("0:100:25ms", unit="ms") == pytest.approx([0.0, 0.025, 0.05, 0.075, 0.1])
    assert parse_range("0,5,10%", unit="%") == pytest.approx([0.0, 0.05, 0.1])
    assert parse_range("0.1:0.2:0.1s", unit="ms") == pytest.approx([0.1, 0.2])
    from zenflock.errors import ConfigError

    with pytest.raises(ConfigError):
        parse_range("0:10", unit="ms")
    with pytest.raises(ConfigError):
        parse_range("0:200:50%", unit="%")


def test_real_process_lockstep_run_with_loop_delay_matches_the_harness(tmp_path: Path, margin: dict) -> None:
    """One short lockstep run on real processes (router, bridge with --loop-delay-ticks, three
    agents over MAVLink and Zenoh) at 1.3 x the effective loop margin: the followers' altitude
    error grows as it does in the harness with the same delay model."""
    import numpy as np

    from sim_bridge.harness import Harness
    from tests.helpers_procs import free_port, free_port_offset, router, running
    from zenflock.launch import read_truth_csv

    sc = load_scenario("default")
    n = _ticks(1.3 * margin["loop_delay_margin_effective_s"])
    dur = 15.0
    ep = f"tls/127.0.0.1:{free_port()}"  # secure, the session's keys (tests/helpers_procs.py)
    common = ["--scenario", "default", "--swarm", "loopdelay", "--clock", "lockstep", "--router", ep,
              "--port-offset", str(free_port_offset())]
    with router(ep, swarm="loopdelay"):
        with running("sim_bridge", *common, "--duration", str(dur), "--loop-delay-ticks", str(n), "--lockstep-timeout",
                     "5", "--exit-at-end", "--out", str(tmp_path), ready="BRIDGE READY", timeout_s=30) as bridge:
            agents = [running("onboard", "--uav", str(u), *common, "--lockstep-timeout", "4", "--out", str(tmp_path),
                              ready="AGENT READY", timeout_s=60) for u in sc.uav_ids]
            try:
                for a in agents:
                    a.__enter__()
                assert bridge.popen.wait(timeout=240) == 0
            finally:
                for a in agents:
                    a.__exit__(None, None, None)
    t, ids, pos, _ = read_truth_csv(tmp_path / "truth.csv")
    res = Harness(sc, delay=DelayModel.loop(n), sample_every=1).run(dur)

    def alt_err(ts: np.ndarray, p: np.ndarray, order: list[int]) -> np.ndarray:
        lead = order.index(sc.leader_id)
        return np.max(np.abs(np.delete(p[:, :, 2], lead, axis=1) - p[:, lead:lead + 1, 2]), axis=1)

    e_proc = alt_err(t, pos, list(ids))
    e_h = alt_err(res.truth.t_s, res.truth.pos_m, list(res.truth.ids))
    late_p, late_h = e_proc[t >= dur - 5.0], e_h[res.truth.t_s >= dur - 5.0]
    # THEN the unstable loop shows on real processes as in the harness: the altitude error
    # stays outside the settling band, about as large as in the harness
    print(f"\nloop delay {n} ticks, last 5 s: max altitude error {late_p.max():.2f} m (processes), "
          f"{late_h.max():.2f} m (harness)")
    assert late_p.max() > SETTLE_BAND_M and late_h.max() > SETTLE_BAND_M
    assert abs(late_p.max() / late_h.max() - 1.0) < 0.10, (late_p.max(), late_h.max())
