"""Formations of formations with real processes (issue 16, docs/formations.md): two lead
formations on crossing paths, flown by `zenflock up --clock lockstep` (router, bridge, six
agent processes forked from the fork server, recorder; Zenoh and MAVLink), the run a black
box read from its report folder.

GIVEN tests/data/crossing_triangles_short.toml: the shipped crossing_triangles 1200 m out
instead of 2500 m (the same 79 m/s closing speed, the leaders meeting at the origin near
1200 / 56 = 21.4 s): formation A (UAVs 1, 2, 3, leader 1) north, formation B (UAVs 4, 5,
6, leader 4) east, each leader its own command (A's the scenario's leader command, B's its
initial state: `Scenario.initial_command_of`), the leaders' link A-B between the groups
WHEN it is flown with the default avoidance (secure)
THEN the lead leaders deconflict the groups by altitude layers (A, the lower formation id,
above B by about the 15 m gap at the leaders' closest approach): no contact, >= 10 m between
the formations, each formation in shape, B's leader on its own course; and the truth is
the harness's to the last bit (tests/test_one_system.py's proof, for the crossing)
WHEN it is flown with `--avoidance off` (insecure)
THEN no lead leader deconflicts and the crossing makes contact (or comes within 2 m): the
issue's "the same without avoidance for the crossing scenario (it must make contact)".

Frame: local ENU metres (x east, y north, h up); headings degrees clockwise from north.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sim_bridge.harness import Harness
from tests.helpers_procs import free_port_offset
from tests.helpers_up import truth_series as _truth
from tests.helpers_up import zenflock_up
from zenflock import config

CROSSING = Path(__file__).parent / "data" / "crossing_triangles_short.toml"
#: past the closest approach of every pair (the leaders' at ~21.4 s, the followers' by 21.7 s)
DURATION_S = 23.0
LEADS = (1, 4)  # the lead leaders of A and B
GAP_M = 15.0  # DeconflictionParams.vertical_gap_m (default)


def _leaders_closest(tr: dict[int, np.ndarray]) -> tuple[float, float, float]:
    """(time s, horizontal distance m, h_1 - h_4 m) at the lead leaders' closest horizontal approach."""
    a, b = tr[LEADS[0]], tr[LEADS[1]]
    d = np.hypot(a[:, 1] - b[:, 1], a[:, 2] - b[:, 2])
    k = int(np.argmin(d))
    return float(a[k, 0]), float(d[k]), float(a[k, 3] - b[k, 3])


@pytest.mark.slow
@pytest.mark.timeout(300)
async def test_crossing_formations_pass_in_altitude_layers_and_fly_the_harness_truth(tmp_path: Path) -> None:
    sc = config.load_scenario(str(CROSSING))
    assert sc.is_multi_formation and [g[0] for g in sc.formation_set().groups()] == ["A", "B"]
    Harness(sc).run(DURATION_S, truth_csv=tmp_path / "harness_truth.csv")
    out = tmp_path / "up"
    async with zenflock_up(out, clock="lockstep", duration_s=DURATION_S, port_offset=free_port_offset(),
                           scenario=str(CROSSING)) as run:
        rc = await run.wait_exit(240)
    assert rc == 0, run.log_tail()  # the safety verdict passed (no contact expected)
    s = run.summary()
    f = s["formations"]
    print(f"contacts {s['contacts']}; min distance between formations {s['min_distance_between_formations_m']:.2f} m, "
          f"inside {s['min_distance_inside_formations_m']:.2f} m; per formation {f}; wall {s['wall_time_s']:.1f} s")
    assert s["zenoh_security"]["secure"] is True and s["avoidance"] == "composite"
    assert s["exit_codes"] == {**{f"agent{u}": 0 for u in range(1, 7)}, "bridge": 0, "recorder": 0, "router": 0}
    assert run.read_json("bridge.json")["deterministic"] is True

    # THEN the groups pass in layers: no contact, >= 10 m apart, each formation in shape
    assert s["contacts"] == 0 and s["safety_failures"] == []
    assert s["min_distance_between_formations_m"] >= 10.0
    assert set(f) == {"A", "B"} and f["A"]["follows"] is None and f["B"]["follows"] is None
    for fid in ("A", "B"):
        assert f[fid]["max_formation_error_m"] < 2.0 and f[fid]["max_altitude_error_m"] < 1.2, f[fid]
        assert f[fid]["min_distance_inside_m"] > 2 * sc.vertical.safe_radius_m, f[fid]
    tr = _truth(out / "truth.csv")
    t_cpa, d_cpa, gap = _leaders_closest(tr)
    assert 20.5 <= t_cpa <= 22.5 and d_cpa < 5.0, (t_cpa, d_cpa)  # the paths do cross ...
    assert 0.67 * GAP_M <= gap <= 1.33 * GAP_M, (t_cpa, gap)  # ... A above B
    # each lead leader flew its own command: A north, B east (its initial state), and
    # deconflicted (the lead leaders only)
    assert np.all(np.abs(((tr[1][:, 4] + 180.0) % 360.0) - 180.0) < 3.0)
    assert np.all(np.abs(tr[4][:, 4] - 90.0) < 3.0)
    for u in range(1, 7):
        ticks = run.agent(u)["counters"]["deconfliction_ticks"]
        assert (ticks > 0) == (u in LEADS), (u, ticks)

    # AND the processes flew the harness's flight, to the last bit
    a = (tmp_path / "harness_truth.csv").read_text().splitlines()
    b = (out / "truth.csv").read_text().splitlines()
    assert len(a) == len(b) == 1 + 6 * (round(DURATION_S * sc.control_rate_hz) + 1)
    first = next((i for i, (x, y) in enumerate(zip(a, b, strict=True)) if x != y), None)
    assert first is None, f"first difference at line {first + 1}:\nharness {a[first]}\nup      {b[first]}"


@pytest.mark.slow
@pytest.mark.timeout(300)
async def test_crossing_formations_collide_without_avoidance(tmp_path: Path) -> None:
    out = tmp_path / "off"
    async with zenflock_up(out, clock="lockstep", duration_s=DURATION_S, port_offset=free_port_offset(),
                           scenario=str(CROSSING), insecure=True, extra_args=("--avoidance", "off")) as run:
        rc = await run.wait_exit(240)
    s = run.summary()
    print(f"contacts {s['contacts']}; min distance between formations {s['min_distance_between_formations_m']:.2f} m; "
          f"failures {s['safety_failures']}; wall {s['wall_time_s']:.1f} s")
    assert s["avoidance"] == "off"
    assert s["exit_codes"] == {**{f"agent{u}": 0 for u in range(1, 7)}, "bridge": 0, "recorder": 0, "router": 0}
    # THEN nobody deconflicted and the crossing makes contact (or comes within 2 m) ...
    assert all(run.agent(u)["counters"]["deconfliction_ticks"] == 0 for u in range(1, 7))
    assert s["contacts"] >= 1 or s["min_distance_between_formations_m"] < 2.0, s["formations"]
    t_cpa, d_cpa, gap = _leaders_closest(_truth(out / "truth.csv"))
    assert d_cpa < 5.0 and abs(gap) < 2.0, (t_cpa, d_cpa, gap)  # ... at one altitude
    # ... which the verdict reports (the scenario expects no contact): exit 1
    if s["contacts"] >= 1:
        assert rc == 1 and any("contact" in x for x in s["safety_failures"]), (rc, s["safety_failures"])
    assert math.isfinite(s["min_distance_m"])
