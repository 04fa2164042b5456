"""One encounter flown in the harness, with the default avoidance and without it, measured.

The scenario flown is the one its TOML text loads to (`scenario_toml`, then
`zenflock.config.loads_scenario`), so a failure's file replays exactly under
`zenflock sim --scenario FILE` and `zenflock up --scenario FILE` (lockstep).

Measures (ENU metres, seconds of simulated time), per encounter:

* real: the run without avoidance made contact (a UAV inside an obstacle's cylinder,
  or two UAVs closer than the contact radius);
* cleared: with avoidance, no UAV entered a cylinder (clearance >= 0) and no two UAVs
  touched;
* min clearance to every obstacle (UAV position to the cylinder's surface while the
  heights overlap, `zenflock.evaluation.obstacle_clearances`) and the min distance
  between UAVs;
* the Theorem 1 (Eq. 15, static obstacles: min of the leader's L - r0 - xi and the
  followers' d_f - r0) and Theorem 2 (Eq. 16, moving obstacles: d - r0 - zeta) margins
  over the run, as the harness monitors them (`onboard.core.monitors`);
* recovery: seconds from the end of the encounter (the last sample with a UAV within
  `guidance.obstacle_influence_m` of an obstacle's surface) until every follower's slot
  error stays within RECOVERED_M to the end (None: not re-formed within the run);
* the cause of a failure, in words: who entered what, by how much, when, and where in
  the formation it flies.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import tomli_w

from sim_bridge.harness import Harness, HarnessResult
from zenflock.campaign.feasibility import classify
from zenflock.campaign.generate import Encounter, Options, generate
from zenflock.config import Scenario, loads_scenario
from zenflock.evaluation import formation_errors

RECOVERED_M = 3.0  # slot error (m) within which the formation counts as re-formed


def scenario_toml(enc: Encounter) -> str:
    """The encounter's scenario file (TOML), as written for a failure."""
    head = (f"# zenflock campaign encounter {enc.index}: {enc.family}, {enc.n_uavs} UAVs.\n"
            "# Replay: zenflock sim --scenario THIS_FILE --out DIR (or zenflock up --scenario THIS_FILE).\n"
            "# Frame: local ENU (x east, y north, h up), metres; obstacle positions at t = 0.\n")
    return head + tomli_w.dumps(enc.scenario)


def encounter_scenario(enc: Encounter) -> Scenario:
    return loads_scenario(scenario_toml(enc), source=f"campaign encounter {enc.index}",
                          default_name=enc.scenario["name"])


def _min_over(d: dict[str, float | None]) -> float | None:
    vals = [v for v in d.values() if v is not None and math.isfinite(v)]
    return min(vals) if vals else None


def _finite(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def _surface_distances(res: HarnessResult) -> np.ndarray:
    """(T, N) horizontal distance of each UAV to the nearest obstacle surface while the
    heights overlap (inf otherwise)."""
    tr = res.truth
    out = np.full(tr.pos_m.shape[:2], np.inf)
    for series in tr.obstacles.values():
        for k, ob in enumerate(series):
            if ob is None:
                continue
            p = tr.pos_m[k]
            inside = (p[:, 2] >= ob.base_m) & (p[:, 2] <= ob.top_m)
            d = np.hypot(p[:, 0] - ob.x_m, p[:, 1] - ob.y_m) - ob.radius_m
            out[k] = np.where(inside, np.minimum(out[k], d), out[k])
    return out


def recovery_s(res: HarnessResult) -> tuple[float | None, float | None]:
    """(recovery time s, max slot error m after the encounter's start): see the module docstring."""
    sc = res.scenario
    tr = res.truth
    fe = formation_errors(tr, shape=sc.formation.shape, spacing_m=sc.formation.spacing_m,
                          altitude_offsets_m=sc.formation.altitude_offsets_m)["slot_error_m"]
    worst = np.nanmax(np.where(np.isnan(fe), -np.inf, fe), axis=1)  # over followers
    near = np.any(_surface_distances(res) < sc.guidance.obstacle_influence_m, axis=1)
    if not near.any():
        return 0.0, float(worst.max()) if len(worst) else None
    k_start = int(np.argmax(near))
    k_end = int(len(near) - 1 - np.argmax(near[::-1]))
    max_err = float(worst[k_start:].max())
    bad = np.nonzero(worst[k_end:] > RECOVERED_M)[0]
    if len(bad) == 0:
        return 0.0, max_err
    last_bad = k_end + int(bad[-1])
    if last_bad >= len(worst) - 1:
        return None, max_err
    return float(tr.t_s[last_bad + 1] - tr.t_s[k_end]), max_err


def _slot_words(uid: int, leader: int, n: int) -> str:
    if uid == leader:
        return "the leader"
    k = uid - 2  # slot index of followers 2..n (sorted ids)
    rank, side = k // 2 + 1, ("right" if k % 2 == 0 else "left")
    last = " (the trailing rank)" if rank == (n - 2) // 2 + 1 else ""
    return f"rank {rank} {side}, {rank * 8.66:.0f} m behind the leader{last}"


def failure_cause(res: HarnessResult) -> str:
    """Words for what went wrong with avoidance (empty when cleared)."""
    s = res.summary()
    tr = res.truth
    causes = []
    for uid, per in s["obstacle_clearance_m"].items():
        for oid, c in per.items():
            if c < 0.0:
                n = tr.index(int(uid))
                series = tr.obstacles[oid]
                ks = [k for k, ob in enumerate(series) if ob is not None
                      and ob.base_m <= tr.pos_m[k, n, 2] <= ob.top_m
                      and math.hypot(tr.pos_m[k, n, 0] - ob.x_m, tr.pos_m[k, n, 1] - ob.y_m) < ob.radius_m]
                t0 = float(tr.t_s[ks[0]]) if ks else float("nan")
                causes.append(f"UAV {uid} ({_slot_words(int(uid), int(tr.leader_id[0]), len(tr.ids))}) entered "
                              f"{oid} by {-c:.1f} m at {t0:.1f} s")
    for pair, p in s["pairs"].items():
        if p["contacts"] > 0:
            causes.append(f"UAVs {pair} touched (min distance {p['min_distance_m']:.2f} m)")
    return "; ".join(causes)


MAP_EVERY_S = 0.2  # sampling of a failure's map (s)


def map_data(on: HarnessResult, off: HarnessResult) -> dict[str, Any]:
    """What a failure's map draws (ENU metres, every MAP_EVERY_S): the horizontal tracks
    of every UAV with and without avoidance, and each obstacle's centre and radius."""
    def tracks(res: HarnessResult) -> dict[str, Any]:
        tr = res.truth
        step = max(1, round(MAP_EVERY_S / max(float(tr.t_s[1] - tr.t_s[0]), 1e-9))) if len(tr.t_s) > 1 else 1
        ks = range(0, len(tr.t_s), step)
        return {"t_s": [round(float(tr.t_s[k]), 3) for k in ks],
                "xy_m": [[[round(float(tr.pos_m[k, n, 0]), 2), round(float(tr.pos_m[k, n, 1]), 2)] for k in ks]
                         for n in range(len(tr.ids))],
                "obstacles": {oid: [None if (ob := series[k]) is None else
                                    [round(ob.x_m, 2), round(ob.y_m, 2), ob.radius_m] for k in ks]
                              for oid, series in tr.obstacles.items()}}
    return {"ids": list(on.truth.ids), "on": tracks(on), "off": tracks(off)}


def fly(seed: int, index: int, options: Options | None = None, avoidance: str = "composite") -> dict[str, Any]:
    """Generate, classify and fly encounter `index` of campaign `seed`; one table row
    (plain JSON values; `wall_s` is the only field that differs between runs)."""
    t0 = time.perf_counter()
    enc = generate(seed, index, options or Options())
    sc = encounter_scenario(enc)
    feas = classify(sc)
    on = Harness(sc, avoidance=avoidance).run(enc.duration_s)
    off = Harness(sc, avoidance="off").run(enc.off_duration_s)
    s_on, s_off = on.summary(), off.summary()
    real = s_off["obstacle_contacts"] > 0 or s_off["contacts"] > 0
    cleared = s_on["min_obstacle_clearance_m"] >= 0.0 and s_on["contacts"] == 0
    per_obstacle = {oid: min((per[oid] for per in s_on["obstacle_clearance_m"].values()), default=math.inf)
                    for oid in (ob.oid for ob in sc.obstacles)}
    moving = {ob.oid for ob in sc.obstacles if math.hypot(ob.vx_mps, ob.vy_mps) > 0.0}
    th1 = _min_over({o: m for o, m in s_on["theorem1_min_margin_m"].items() if o not in moving})
    th2 = _min_over({o: m for o, m in s_on["theorem2_min_margin_m"].items() if o in moving})
    rec, max_err = recovery_s(on)
    obs = sc.obstacles
    return {
        "index": index,
        "family": enc.family,
        "n_uavs": enc.n_uavs,
        "n_obstacles": len(obs),
        "t_meet_s": enc.t_meet_s,
        "radius_m": max(ob.radius_m for ob in obs),
        "obstacle_speed_mps": round(max(math.hypot(ob.vx_mps, ob.vy_mps) for ob in obs), 3),
        "wind_mps": round(math.hypot(sc.wind.east_mps, sc.wind.north_mps), 3),
        "avoidable": feas.avoidable,
        "threatened": feas.threatened,
        "maneuver": feas.maneuver,
        "feasibility": feas.reason,
        "real": real,
        "cleared": cleared,
        "failed": bool(feas.avoidable and not cleared),
        "min_obstacle_clearance_m": _finite(s_on["min_obstacle_clearance_m"]),
        "obstacle_clearance_m": {o: _finite(c) for o, c in per_obstacle.items()},
        "min_uav_distance_m": _finite(s_on["min_distance_m"]),
        "uav_contacts": int(s_on["contacts"]),
        "theorem1_margin_m": th1,
        "theorem2_margin_m": th2,
        "recovery_s": rec,
        "max_slot_error_m": max_err,
        "off_min_obstacle_clearance_m": _finite(s_off["min_obstacle_clearance_m"]),
        "off_uav_contacts": int(s_off["contacts"]),
        "cause": "" if cleared else failure_cause(on),
        "map": None if cleared else map_data(on, off),
        "wall_s": round(time.perf_counter() - t0, 3),
    }
