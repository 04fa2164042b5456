"""In-process harness speed: simulated seconds per wall-clock second.

`sim_bridge.harness.Harness(scenario).run(duration)` steps every UAV's AgentCore, sensors
and airframe in one process (no network), in the lockstep order. The wall time counts
`run()` only (not building the harness). The shipped `default` scenario flies for 3 UAVs,
generated V formations (`zenflock.bench.scenarios`) for larger N; durations are short for
big N (the law is O(N) per UAV, so a tick is O(N^2)). Each figure comes with the cost per
UAV and tick, to hold against the control step of `zenflock.bench.micro`.

`array_harness_rtf` measures the same for `sim_bridge.array_harness.ArrayHarness`, the fast
path that steps all UAVs as numpy arrays with the avoidance pairs from a spatial grid
(O(N) per tick under the default "and" overlap test).
"""

from __future__ import annotations

import time
from typing import Any

from sim_bridge.array_harness import ArrayHarness
from sim_bridge.harness import Harness
from zenflock.bench.scenarios import v_scenario
from zenflock.config import load_scenario


def _scenario(n_uavs: int) -> Any:
    return load_scenario("default") if n_uavs == 3 else v_scenario(n_uavs)


def _rtf(kind: str, make: Any, sc: Any, n_uavs: int, duration_s: float) -> dict[str, Any]:
    t0 = time.perf_counter()
    h = make(sc, sample_every=5)
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = h.run(duration_s)
    wall = time.perf_counter() - t0
    ticks = round(duration_s * sc.control_rate_hz) + 1
    return {
        "uavs": n_uavs,
        "scenario": sc.name,
        "sim_s": duration_s,
        "wall_s": wall,
        "rtf": duration_s / wall,
        "ticks": ticks,
        "us_per_uav_tick": wall / ticks / n_uavs * 1e6,
        "build_s": t_build,
        "min_distance_m": float(res.truth.pos_m.shape[0] and _min_distance(res)),
        "kind": kind,
    }


def harness_rtf(n_uavs: int, duration_s: float) -> dict[str, Any]:
    """Speed of a harness run of n_uavs UAVs over duration_s of simulated time."""
    return _rtf("exact", Harness, _scenario(n_uavs), n_uavs, duration_s)


def array_harness_rtf(n_uavs: int, duration_s: float) -> dict[str, Any]:
    """Speed of an array-harness run (`ArrayHarness`) of n_uavs UAVs over duration_s of
    simulated time: the keys of `harness_rtf`, with "kind": "array"."""
    return _rtf("array", ArrayHarness, _scenario(n_uavs), n_uavs, duration_s)


def _min_distance(res: Any) -> float:
    """Smallest 3D distance (m) between any two UAVs over the samples: per sample the
    nearest neighbour of each UAV from a KD-tree (O(T N log N) time, O(N) memory, not the
    O(T N^2) of a distance matrix)."""
    import numpy as np
    from scipy.spatial import cKDTree

    p = res.truth.pos_m  # (T, N, 3)
    if p.shape[1] < 2:
        return float("inf")
    best = np.inf
    for frame in p:
        d, _ = cKDTree(frame).query(frame, k=2)
        best = min(best, float(d[:, 1].min()))
    return best
