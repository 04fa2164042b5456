"""`zenflock paper` and `zenflock sim`: the paper's Sec. VI reproduced, and harness runs.

`zenflock paper --out DIR` writes
* the vertical scenario on the paper's own model with exact states (Figs. 7 and 8):
  `vertical_no_ca.csv`, `vertical_ca.csv`, `fig7_vertical.png`, `fig8_vertical_gaps.png`,
  `fig_lyapunov.png` (sim_bridge.paper_vertical);
* the same vertical scenario with the estimator in the loop on the point-mass plant, in
  files of its own: `vertical_ca_estimated.csv`, `fig7_vertical_estimated.png`;
* that scenario on three plants from the same initial conditions: the paper's linear model
  (Eq. 6, exact states, the scenario's horizontal layout frozen), the point mass and the
  6-DoF JSBSim airframe behind the ArduPlane-like autopilot (both with Kalman estimates):
  `vertical_plants.csv`, `fig7_vertical_plants.png` (sim_bridge.paper_vertical.plot_plants);
* the formation meeting a moving obstacle at 56 m/s head-on ("the enemy ahead", Theorem 2),
  flown with the classic APF (Khatib, the baseline), the improved APF and the
  three-dimensional composite law, plus a run without avoidance (Fig. 10):
  `fig10_avoidance.png`, `fig8_obstacle_distance.png`, `encounter_<method>.csv`;
* `summary.json` with every figure's numbers.

Frame: local ENU metres; times in seconds of simulated time.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from onboard.core.graph import FormationGraph
from sim_bridge.harness import Harness, HarnessResult
from sim_bridge.paper_vertical import (
    PAPER_MAX_ALT_GAP_M,
    AltitudeTrace,
    altitude_difference,
    plant_figures,
    plot_plants,
    run_paper_vertical,
    simulate_vertical,
    trace_of_run,
    write_plants_csv,
)
from zenflock.config import Scenario, load_scenario
from zenflock.errors import ConfigError
from zenflock.jsonio import jsonable, write_json

log = logging.getLogger("zenflock.paper")

METHODS = ("classic", "improved", "composite", "off")
METHOD_LABEL = {
    "classic": "classic APF (Khatib)",
    "improved": "improved APF",
    "composite": "3D composite (consensus+APF)",
    "off": "no avoidance",
}

#: the harness plants the vertical scenario flies on, beside the linear model
VERTICAL_PLANTS = ("point-mass", "jsbsim")
PLANT_LABEL = {
    "linear": "linear model (Eq. 6, exact states)",
    "point-mass": "point mass, Kalman estimates",
    "jsbsim": "JSBSim zenflock_uav + ArduPlane-like, Kalman estimates",
}
#: settling band of the consensus error (m): 25 % of the initial 1.2 m, above the
#: estimate-driven wander of the harness plants in steady flight (~0.1 m rms)
SETTLE_BAND_M = 0.3


def write_trajectory_csv(path: Path, res: HarnessResult) -> None:
    """Long format, one row per UAV per sample: truth, estimate and setpoint (ENU)."""
    tr = res.truth
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "uav_id", "role", "x_m", "y_m", "h_m", "vx_mps", "vy_mps", "vh_mps",
                    "est_x_m", "est_y_m", "est_h_m", "ax_cmd_mps2", "ay_cmd_mps2", "ah_cmd_mps2", "f_ca_mps2"])
        for k in range(len(tr.t_s)):
            for n, uid in enumerate(tr.ids):
                role = "leader" if uid == tr.leader_id[k] else "follower"
                w.writerow([f"{tr.t_s[k]:.3f}", uid, role, *(f"{v:.4f}" for v in tr.pos_m[k, n]),
                            *(f"{v:.4f}" for v in tr.vel_mps[k, n]), *(f"{v:.4f}" for v in res.est_pos_m[k, n]),
                            *(f"{v:.4f}" for v in res.accel_cmd[k, n]), f"{res.f_ca[k, n]:.5f}"])


def run_encounters(scenario: Scenario, out: Path, *, duration_s: float | None = None) -> dict[str, HarnessResult]:
    """The head-on encounter under every avoidance method."""
    results: dict[str, HarnessResult] = {}
    for m in METHODS:
        t0 = time.perf_counter()
        res = Harness(scenario, avoidance=m).run(duration_s)
        log.info("encounter %s: %.1f s simulated in %.1f s", m, res.truth.t_s[-1], time.perf_counter() - t0)
        write_trajectory_csv(out / f"encounter_{m}.csv", res)
        results[m] = res
    return results


def plot_fig10(results: dict[str, HarnessResult], path: Path) -> None:
    """Horizontal trajectories of every method around the moving obstacle (Fig. 10)."""
    fig, axes = plt.subplots(1, len(results), figsize=(4.2 * len(results), 6), sharey=True)
    for ax, (_m, res) in zip(np.atleast_1d(axes), results.items(), strict=True):
        tr = res.truth
        for n, uid in enumerate(tr.ids):
            ax.plot(tr.pos_m[:, n, 0], tr.pos_m[:, n, 1], lw=1.2, label=f"UAV {uid}")
        for oid, series in tr.obstacles.items():
            pts = [(ob.x_m, ob.y_m) for ob in series if ob is not None]
            if not pts:
                continue
            xy = np.array(pts)
            ax.plot(xy[:, 0], xy[:, 1], "k--", lw=0.8, label=f"obstacle {oid} path")
            # obstacle disc at the leader's closest approach
            li = tr.index(int(tr.leader_id[0]))
            k_best, best = 0, math.inf
            for k, ob in enumerate(series):
                if ob is None:
                    continue
                d = math.hypot(tr.pos_m[k, li, 0] - ob.x_m, tr.pos_m[k, li, 1] - ob.y_m)
                if d < best:
                    k_best, best = k, d
            ob = series[k_best]
            if ob is not None:
                ax.add_patch(plt.Circle((ob.x_m, ob.y_m), ob.radius_m, color="tab:red", alpha=0.35,
                                        label="obstacle at closest approach"))
                for n in range(len(tr.ids)):
                    ax.plot(*tr.pos_m[k_best, n, :2], "k.", ms=4)
                # zoom on the encounter: +-600 m along the path, +-150 m across
                ax.set_ylim(ob.y_m - 600.0, ob.y_m + 600.0)
                ax.set_xlim(ob.x_m - 150.0, ob.x_m + 150.0)
        s = res.summary()
        ax.set_title(f"{METHOD_LABEL[res.avoidance]}\nmin clearance {s['min_obstacle_clearance_m']:.1f} m, "
                     f"min sep {s['min_distance_m']:.1f} m", fontsize=9)
        ax.set_xlabel("x east (m)")
        ax.grid(True, alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("y north (m)")
    np.atleast_1d(axes)[0].legend(fontsize=7, loc="lower left")
    fig.suptitle("Fig. 10 analogue: formation meets an obstacle moving head-on at 56 m/s")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_obstacle_distance(results: dict[str, HarnessResult], path: Path) -> None:
    """Fig. 8 analogue for the encounter: the formation's clearance from the obstacle
    (nearest UAV to the obstacle's surface) over time, per method, with Theorem 2's zeta."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    zeta = None
    for m, res in results.items():
        tr = res.truth
        zeta = res.scenario.safety.zeta_m
        for oid, series in tr.obstacles.items():
            d = np.full(len(tr.t_s), np.nan)
            for k, ob in enumerate(series):
                if ob is None:
                    continue
                dx = tr.pos_m[k, :, 0] - ob.x_m
                dy = tr.pos_m[k, :, 1] - ob.y_m
                d[k] = float(np.min(np.hypot(dx, dy))) - ob.radius_m
            ax.plot(tr.t_s, d, label=f"{METHOD_LABEL[m]} ({oid})")
    ax.axhline(0.0, color="k", lw=0.8)
    if zeta is not None:
        ax.axhline(zeta, color="tab:red", ls="--", lw=0.8, label=f"zeta = {zeta:g} m (Theorem 2)")
    ax.set_ylim(-20, 150)
    t_cpa = [float(r.truth.t_s[np.nanargmin(_nearest_clearance(r))]) for r in results.values()]
    if t_cpa:
        ax.set_xlim(min(t_cpa) - 8.0, max(t_cpa) + 8.0)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("nearest UAV to obstacle surface (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Formation-obstacle clearance, with and without avoidance")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _nearest_clearance(res: HarnessResult) -> np.ndarray:
    """Clearance (m) of the UAV nearest to any obstacle's surface, per sample."""
    tr = res.truth
    d = np.full(len(tr.t_s), np.inf)
    for series in tr.obstacles.values():
        for k, ob in enumerate(series):
            if ob is not None:
                dd = np.hypot(tr.pos_m[k, :, 0] - ob.x_m, tr.pos_m[k, :, 1] - ob.y_m) - ob.radius_m
                d[k] = min(d[k], float(dd.min()))
    return d


def paper_main(ns: argparse.Namespace) -> int:
    out = Path(ns.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    print(f"[paper] vertical scenario (exact states, Eq. 6 + Eq. 21) -> {out}", flush=True)
    summary: dict = {"vertical": run_paper_vertical(out)}
    print("[paper] vertical scenario with the estimator in the loop", flush=True)
    sc_v = load_scenario("paper_vertical")
    flown = {p: fly_vertical(sc_v, plant=p) for p in VERTICAL_PLANTS}
    summary["vertical_estimated"] = run_vertical_estimated(out, flown["point-mass"].result)
    print("[paper] vertical scenario on three plants: linear model, point mass, JSBSim", flush=True)
    summary["vertical_plants"] = run_vertical_plants(sc_v, flown, out)
    print("[paper] head-on moving obstacle under 4 avoidance methods (Fig. 10)", flush=True)
    enc = load_scenario("encounter_headon")
    results = run_encounters(enc, out, duration_s=35.0 if ns.quick else None)
    plot_fig10({m: results[m] for m in ("classic", "improved", "composite")}, out / "fig10_avoidance.png")
    plot_obstacle_distance(results, out / "fig8_obstacle_distance.png")
    summary["encounter_headon"] = {m: _encounter_summary(r) for m, r in results.items()}
    summary["wall_time_s"] = time.perf_counter() - t0
    write_json(out / "summary.json", summary)
    v = summary["vertical"]
    print(f"[paper] done in {summary['wall_time_s']:.1f} s; files in {out}", flush=True)
    for m, s in summary["encounter_headon"].items():
        print(f"  {METHOD_LABEL[m]:32s} min obstacle clearance {s['min_obstacle_clearance_m']:8.2f} m, "
              f"min UAV distance {s['min_distance_m']:6.2f} m, contacts {s['contacts']}", flush=True)
    if isinstance(v, dict):
        print(f"  vertical summary keys: {', '.join(sorted(v))}", flush=True)
    for p, fig in summary["vertical_plants"]["plants"].items():
        f = fig["followers"]
        print(f"  vertical on {p:10s} steady |e| max {fig['max_abs_consensus_error_steady_m']:5.2f} m "
              f"(paper {PAPER_MAX_ALT_GAP_M:g} m), overshoot "
              + ", ".join(f"UAV {u} {s['overshoot_m']:.2f} m" for u, s in f.items())
              + ", settled (+-" + f"{SETTLE_BAND_M:g} m) "
              + ", ".join(f"UAV {u} {_fmt_s(s['settling_time_s'])}" for u, s in f.items()), flush=True)
    return 0


def _fmt_s(t: float | None) -> str:
    return "never" if t is None else f"{t:.1f} s"


def _encounter_summary(res: HarnessResult) -> dict:
    s = res.summary()
    keep = ("min_obstacle_clearance_m", "obstacle_contacts", "min_distance_m", "contacts",
            "max_formation_error_m", "theorem1_min_margin_m", "theorem2_min_margin_m", "obstacle_clearance_m")
    return {k: s[k] for k in keep}


@dataclass(frozen=True)
class FlownVertical:
    """One harness flight of the vertical scenario: the result, the ArduPlane outer loop's
    counters per UAV (`AttitudeOuterLoop.counters`: steps, sat_<limit> ticks; empty for a
    point mass) and the wall time it took (s)."""

    plant: str
    result: HarnessResult
    outer_counters: dict[int, dict[str, int]]
    wall_s: float


def fly_vertical(sc: Scenario, *, plant: str) -> FlownVertical:
    """The scenario flown in the harness on `plant` (every UAV), composite law, sampled
    every tick."""
    t0 = time.perf_counter()
    h = Harness(replace(sc, plant=plant), avoidance="composite", sample_every=1)
    res = h.run()
    wall = time.perf_counter() - t0
    log.info("vertical on %s: %.1f s simulated in %.1f s", plant, res.truth.t_s[-1], wall)
    counters = {uid: dict(o.outer.counters) for uid, o in h.outputs.items() if o.outer is not None}
    return FlownVertical(plant=plant, result=res, outer_counters=counters, wall_s=wall)


def trace_of_harness(res: HarnessResult, *, plant: str) -> AltitudeTrace:
    """A harness flight as an AltitudeTrace (truth; the law's vertical setpoint)."""
    sc, tr = res.scenario, res.truth
    offsets = tuple(0.0 if u == sc.leader_id else float(sc.formation.altitude_offsets_m.get(u, 0.0)) for u in tr.ids)
    return AltitudeTrace(plant=plant, label=PLANT_LABEL[plant], t_s=tr.t_s, ids=tuple(tr.ids), leader_id=sc.leader_id,
                         h_m=tr.pos_m[:, :, 2], vh_mps=tr.vel_mps[:, :, 2], ah_cmd_mps2=res.accel_cmd[:, :, 2],
                         xy_m=tr.pos_m[:, :, :2], offsets_m=offsets)


def linear_trace(sc: Scenario, *, sample_dt_s: float) -> AltitudeTrace:
    """The scenario on the paper's linear model (sim_bridge.paper_vertical.simulate_vertical):
    its gains, graph, initial altitudes (level start) and offsets, its initial horizontal
    positions frozen, CA on (Eq. 21). RK4 at 5 ms: 1/80 of the fastest time constant of
    Eq. 27 with the paper's gains (0.42 s), a fifth of the 1 ms runs' cost."""
    uavs = sorted(sc.uavs, key=lambda u: u.id)
    ids = [u.id for u in uavs]
    xy = [(u.x_m, u.y_m) for u in uavs]
    run = simulate_vertical(
        with_ca=True, params=sc.vertical, duration_s=sc.duration_s, dt_s=5e-3, sample_dt_s=sample_dt_s,
        h0=[u.h_m for u in uavs], vh0=[0.0] * len(uavs),
        offsets=[0.0 if u == sc.leader_id else float(sc.formation.altitude_offsets_m.get(u, 0.0)) for u in ids],
        graph=FormationGraph(sc.leader_id, ids, sc.edges), xy_m=xy,
    )
    return trace_of_run(run, xy_m=xy, plant="linear", label=PLANT_LABEL["linear"])


def run_vertical_plants(sc: Scenario, flown: dict[str, FlownVertical], out: Path) -> dict:
    """The vertical scenario on the linear model and on every flown harness plant, from the
    same initial conditions: `vertical_plants.csv`, `fig7_vertical_plants.png`, and the
    measures of `paper_vertical.plant_figures` per plant (steady flight from the
    scenario's safety.settle_time_s), JSBSim against the point mass, the outer loop's
    saturation counters."""
    dt = float(next(iter(flown.values())).result.truth.t_s[1])
    traces = [linear_trace(sc, sample_dt_s=dt)] + [trace_of_harness(f.result, plant=p) for p, f in flown.items()]
    steady_from = sc.safety.settle_time_s
    write_plants_csv(out / "vertical_plants.csv", traces)
    plot_plants(traces, out / "fig7_vertical_plants.png", params=sc.vertical, steady_from_s=steady_from,
                settle_band_m=SETTLE_BAND_M)
    by_plant = {tr.plant: tr for tr in traces}
    summary: dict = {
        "scenario": sc.name,
        "steady_from_s": steady_from,
        "settle_band_m": SETTLE_BAND_M,
        "paper_max_altitude_gap_m": PAPER_MAX_ALT_GAP_M,
        "sample_dt_s": dt,
        "plants": {tr.plant: plant_figures(tr, params=sc.vertical, steady_from_s=steady_from,
                                           settle_band_m=SETTLE_BAND_M) for tr in traces},
        "outer_loop_counters": {p: {str(u): c for u, c in f.outer_counters.items()} for p, f in flown.items()
                                if f.outer_counters},
        "wall_time_s": {p: f.wall_s for p, f in flown.items()},
        "files": ["vertical_plants.csv", "fig7_vertical_plants.png"],
    }
    if "jsbsim" in by_plant and "point-mass" in by_plant:
        summary["jsbsim_vs_point_mass_max_altitude_difference_m"] = altitude_difference(by_plant["jsbsim"],
                                                                                        by_plant["point-mass"])
    return summary


def run_vertical_estimated(out: Path, res: HarnessResult | None = None) -> dict:
    """The paper's vertical scenario on the point-mass plant with each agent's Kalman
    estimate in the loop (an extra figure, in files of its own); res: that flight when
    already flown (`fly_vertical`), else it is flown here."""
    sc = load_scenario("paper_vertical")
    if res is None:
        res = fly_vertical(sc, plant="point-mass").result
    tr = res.truth
    li = tr.index(sc.leader_id)
    with (out / "vertical_ca_estimated.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "uav_id", "role", "h_m", "vh_mps", "est_h_m"])
        for k in range(len(tr.t_s)):
            for n, uid in enumerate(tr.ids):
                w.writerow([f"{tr.t_s[k]:.3f}", uid, "leader" if uid == sc.leader_id else "follower",
                            f"{tr.pos_m[k, n, 2]:.5f}", f"{tr.vel_mps[k, n, 2]:.5f}", f"{res.est_pos_m[k, n, 2]:.5f}"])
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for n, uid in enumerate(tr.ids):
        ax.plot(tr.t_s, tr.pos_m[:, n, 2] - tr.pos_m[:, li, 2], label=f"UAV {uid} (truth)")
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("h - h_leader (m)")
    ax.set_title("Vertical scenario with CA, Kalman estimates in the loop, point-mass plant")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "fig7_vertical_estimated.png", dpi=120)
    plt.close(fig)
    s = res.summary()
    last = tr.t_s >= tr.t_s[-1] - 10.0
    gaps = {}
    for a in range(len(tr.ids)):
        for b in range(a + 1, len(tr.ids)):
            g = tr.pos_m[last, a, 2] - tr.pos_m[last, b, 2]
            gaps[f"{tr.ids[a]}-{tr.ids[b]}"] = {"mean_m": float(np.mean(g)), "std_m": float(np.std(g))}
    return {"contacts": s["contacts"], "min_distance_m": s["min_distance_m"], "final_gaps_last_10s": gaps,
            "estimation": s["estimation"]}


def sim_scenario(ns: argparse.Namespace, generated: Scenario | None = None) -> Scenario:
    """The scenario `zenflock sim` flies: `generated` (the CLI's V of --uavs N) or --scenario
    (default "default"); --plant applied to every UAV. ConfigError naming what is wrong."""
    if generated is not None:
        if ns.scenario is not None:
            raise ConfigError("--uavs", "give --uavs N or --scenario, not both")
        sc = generated
    else:
        sc = load_scenario(ns.scenario or "default")
    if getattr(ns, "plant", None) is not None:  # every UAV on that plant
        sc = replace(sc, plant=ns.plant, uavs=tuple(replace(u, plant=None) for u in sc.uavs))
    return sc


def sim_main(ns: argparse.Namespace, *, generated: Scenario | None = None) -> int:
    """`zenflock sim`; generated: a scenario the CLI built (`--uavs N`)."""
    try:
        sc = sim_scenario(ns, generated)
        kind = getattr(ns, "harness", "exact")
        if kind == "array":
            from sim_bridge.array_harness import ArrayHarness

            harness: Harness | ArrayHarness = ArrayHarness(sc, avoidance=ns.avoidance, seed=ns.seed)
        else:
            harness = Harness(sc, avoidance=ns.avoidance, seed=ns.seed)
    except ValueError as e:  # ConfigError is one; the array harness refuses what it does not fly
        print(f"zenflock sim: error: {e}", file=sys.stderr)
        return 2
    out = Path(ns.out)
    out.mkdir(parents=True, exist_ok=True)
    last = [0.0, time.monotonic()]

    def progress(t: float, dur: float) -> None:
        # every 5 s simulated or 2 s of wall time (a large swarm flies slower than real time)
        if t - last[0] >= 5.0 or t >= dur or time.monotonic() - last[1] >= 2.0:
            last[0], last[1] = t, time.monotonic()
            print(f"\r[sim] {sc.name}: t = {t:6.1f} / {dur:.0f} s", end="", file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    if isinstance(harness, Harness):
        res = harness.run(ns.duration, progress=progress, truth_csv=out / "truth.csv",
                          obstacles_csv=out / "obstacles.csv")
    else:  # the array harness keeps its samples in memory only (truth.csv: the exact one's)
        res = harness.run(ns.duration, progress=progress)
    wall_s = time.perf_counter() - t0
    print(file=sys.stderr)
    write_trajectory_csv(out / "trajectories.csv", res)
    s = res.summary()
    flown_s = ns.duration if ns.duration is not None else sc.duration_s
    s = {**s, "harness": kind, "uavs": len(sc.uavs), "wall_s": wall_s, "rtf": flown_s / wall_s if wall_s > 0 else None}
    if isinstance(harness, Harness) and not getattr(ns, "no_plots", False):
        # the figures `zenflock up` draws of a run, from the same truth.csv format
        from ground_station.plot import plot_truth_csv, scripted_marks

        t_plot = time.perf_counter()
        marks = scripted_marks(sc)
        s["plots"] = plot_truth_csv(out / "truth.csv", out, scenario=sc, events=marks or None)
        print(f"[sim] plots in {time.perf_counter() - t_plot:.1f} s: "
              f"{', '.join(sorted(str(v) for v in s['plots'].get('figures', {}).values())) or 'none'}",
              file=sys.stderr)
    write_json(out / "summary.json", s)
    print(json.dumps(jsonable({k: s[k] for k in ("min_distance_m", "contacts", "min_obstacle_clearance_m",
                                                 "max_formation_error_m", "harness", "uavs", "rtf")}), indent=2))
    return 0
