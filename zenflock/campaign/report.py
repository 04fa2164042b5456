"""The campaign's tables and plots, from the per-encounter rows.

Writes into the campaign folder:

* `campaign.csv`: one row per encounter (COLUMNS; no wall time, so the same seed gives
  the same file whatever the executor);
* `summary.json`: counts (real, avoidable, cleared, failed, unavoidable), success rate
  by family and by formation size, clearance statistics, the failure list, wall time;
* `failures/NNNNN.toml` for every encounter not cleared (the generated scenario, which
  `zenflock sim` and `zenflock up` replay exactly) and `failures/NNNNN.png`, its map;
* `clearance_hist.png` (min obstacle clearance with and without avoidance, avoidable and
  unavoidable apart), `success_by_family.png` (success rate by family and by formation
  size, counts on the bars).

Frame of the maps: local ENU metres.
"""

from __future__ import annotations

import csv
import io
import math
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from zenflock.campaign.fly import scenario_toml
from zenflock.campaign.generate import Options, generate

COLUMNS = ("index", "family", "n_uavs", "n_obstacles", "t_meet_s", "radius_m", "obstacle_speed_mps", "wind_mps",
           "threatened", "avoidable", "maneuver", "real", "cleared", "failed", "min_obstacle_clearance_m",
           "min_uav_distance_m", "uav_contacts", "theorem1_margin_m", "theorem2_margin_m", "recovery_s",
           "max_slot_error_m", "off_min_obstacle_clearance_m", "off_uav_contacts", "cause", "feasibility")


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.3f}"
    return str(v)


def table_csv(rows: Sequence[dict[str, Any]]) -> str:
    """CSV text of the rows (COLUMNS, floats to the mm)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for r in sorted(rows, key=lambda r: r["index"]):
        w.writerow([_cell(r.get(c)) for c in COLUMNS])
    return buf.getvalue()


def _rate(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    judged = [r for r in rows if r["avoidable"]]
    ok = sum(1 for r in judged if r["cleared"])
    return {"encounters": len(rows), "avoidable": len(judged), "cleared": ok,
            "success_rate": ok / len(judged) if judged else None,
            "unavoidable": len(rows) - len(judged),
            "unavoidable_cleared": sum(1 for r in rows if not r["avoidable"] and r["cleared"])}


def summarize(rows: Sequence[dict[str, Any]], *, seed: int, options: Options, wall_s: float | None = None
              ) -> dict[str, Any]:
    """The campaign's totals (see the module docstring)."""
    by_family: dict[str, list] = defaultdict(list)
    by_size: dict[int, list] = defaultdict(list)
    for r in rows:
        by_family[r["family"]].append(r)
        by_size[r["n_uavs"]].append(r)
    clear = [r["min_obstacle_clearance_m"] for r in rows if r["min_obstacle_clearance_m"] is not None]
    total = _rate(rows)
    return {
        "seed": seed,
        "options": options.as_dict(),
        "count": len(rows),
        "real": sum(1 for r in rows if r["real"]),
        "not_real": sum(1 for r in rows if not r["real"]),
        **{k: v for k, v in total.items() if k != "encounters"},
        "failed": [{"index": r["index"], "family": r["family"], "n_uavs": r["n_uavs"], "cause": r["cause"]}
                   for r in rows if r["failed"]],
        "unavoidable_not_cleared": [{"index": r["index"], "family": r["family"], "n_uavs": r["n_uavs"],
                                     "feasibility": r["feasibility"], "cause": r["cause"]}
                                    for r in rows if not r["avoidable"] and not r["cleared"]],
        "uav_contacts": sum(r["uav_contacts"] for r in rows),
        "min_obstacle_clearance_avoidable_m": min((r["min_obstacle_clearance_m"] for r in rows if r["avoidable"]
                                                   and r["min_obstacle_clearance_m"] is not None), default=None),
        **{f"{th}_margin_avoidable": {
            "min_m": min((r[f"{th}_margin_m"] for r in rows if r["avoidable"] and r[f"{th}_margin_m"] is not None),
                         default=None),
            "negative": sum(1 for r in rows if r["avoidable"] and (r[f"{th}_margin_m"] or 0.0) < 0.0),
            "of": sum(1 for r in rows if r["avoidable"] and r[f"{th}_margin_m"] is not None)}
           for th in ("theorem1", "theorem2")},
        "min_obstacle_clearance_m": min(clear, default=None),
        "median_obstacle_clearance_m": float(np.median(clear)) if clear else None,
        "min_uav_distance_m": min((r["min_uav_distance_m"] for r in rows if r["min_uav_distance_m"] is not None),
                                  default=None),
        "recovered": sum(1 for r in rows if r["recovery_s"] is not None),
        "median_recovery_s": (float(np.median([r["recovery_s"] for r in rows if r["recovery_s"] is not None]))
                              if any(r["recovery_s"] is not None for r in rows) else None),
        "by_family": {f: _rate(v) for f, v in sorted(by_family.items())},
        "by_size": {str(n): _rate(v) for n, v in sorted(by_size.items())},
        "wall_s": wall_s,
        "cpu_s_flown": round(sum(r.get("wall_s", 0.0) for r in rows), 1),
    }


def plot_clearance(rows: Sequence[dict[str, Any]], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(8, 4.5))
    on_a = [r["min_obstacle_clearance_m"] for r in rows if r["avoidable"] and r["min_obstacle_clearance_m"] is not None]
    on_u = [r["min_obstacle_clearance_m"] for r in rows if not r["avoidable"]
            and r["min_obstacle_clearance_m"] is not None]
    off = [r["off_min_obstacle_clearance_m"] for r in rows if r["off_min_obstacle_clearance_m"] is not None]
    vals = on_a + on_u + off
    bins = np.linspace(min([*vals, -10.0]), max([*vals, 60.0]), 40) if vals else 10
    ax.hist(off, bins=bins, color="tab:gray", alpha=0.45, label=f"without avoidance ({len(off)})")
    ax.hist(on_a, bins=bins, color="tab:blue", alpha=0.75, label=f"with avoidance, avoidable ({len(on_a)})")
    if on_u:
        ax.hist(on_u, bins=bins, color="tab:orange", alpha=0.85, label=f"with avoidance, unavoidable ({len(on_u)})")
    ax.axvline(0.0, color="tab:red", lw=1.0, label="cylinder surface")
    ax.set_xlabel("min clearance of the formation to an obstacle's surface (m)")
    ax.set_ylabel("encounters")
    ax.set_title("Encounter campaign: minimum obstacle clearance")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_success(summary: dict[str, Any], path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    for ax, key, label in ((axes[0], "by_family", "family"), (axes[1], "by_size", "formation size (UAVs)")):
        groups = summary[key]
        names = list(groups)
        rates = [100.0 * (g["success_rate"] if g["success_rate"] is not None else float("nan")) for g in groups.values()]
        bars = ax.bar(range(len(names)), rates, color="tab:green", alpha=0.8)
        ax.set_xticks(range(len(names)), names)
        for b, g in zip(bars, groups.values(), strict=True):
            ax.annotate(f"{g['cleared']}/{g['avoidable']}" + (f"\n+{g['unavoidable']} unav." if g["unavoidable"] else ""),
                        (b.get_x() + b.get_width() / 2, min(b.get_height() if math.isfinite(b.get_height()) else 0, 100)),
                        ha="center", va="bottom", fontsize=7)
        ax.set_xlabel(label)
        ax.set_ylim(0, 118)
        ax.grid(True, axis="y", alpha=0.3)
        ax.tick_params(axis="x", labelrotation=30)
    axes[0].set_ylabel("avoidable encounters cleared (%)")
    fig.suptitle("Encounter campaign: success rate (cleared / avoidable)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_failure_map(row: dict[str, Any], path: Path) -> None:
    """Map of one encounter not cleared, from its row's `map` (`fly.map_data`):
    trajectories with and without avoidance, the obstacles' paths and their discs when the
    formation was nearest."""
    m = row["map"]
    on, off = m["on"], m["off"]
    fig, ax = plt.subplots(figsize=(7, 8))
    for n, xy in enumerate(off["xy_m"]):
        a = np.array(xy)
        ax.plot(a[:, 0], a[:, 1], color="0.7", lw=0.8, ls="--", label="without avoidance" if n == 0 else None)
    pos = np.array(on["xy_m"])  # (N, T, 2)
    for n, uid in enumerate(m["ids"]):
        ax.plot(pos[n, :, 0], pos[n, :, 1], lw=1.1, label=f"UAV {uid}")
    for oid, series in on["obstacles"].items():
        ks = [k for k, ob in enumerate(series) if ob is not None]
        if not ks:
            continue
        xy = np.array([series[k][:2] for k in ks])
        ax.plot(xy[:, 0], xy[:, 1], "k:", lw=0.8)
        d = [float(np.min(np.hypot(pos[:, k, 0] - series[k][0], pos[:, k, 1] - series[k][1]))) for k in ks]
        k = ks[int(np.argmin(d))]
        x, y, r = series[k]
        ax.add_patch(plt.Circle((x, y), r, color="tab:red", alpha=0.3))
        ax.annotate(f"{oid} at {on['t_s'][k]:.1f} s", (x, y), fontsize=8)
        ax.plot(pos[:, k, 0], pos[:, k, 1], "k.", ms=3)
        ax.set_xlim(x - 250, x + 250)
        ax.set_ylim(y - 350, y + 250)
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    verdict = "FAILED (avoidable)" if row["failed"] else "unavoidable"
    ax.set_title(f"encounter {row['index']}: {row['family']}, {row['n_uavs']} UAVs, {verdict}\n{row['cause']}",
                 fontsize=8)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=6, loc="lower left", ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_failures(out: Path, rows: Sequence[dict[str, Any]], *, seed: int, options: Options,
                   maps: bool = True) -> list[Path]:
    """failures/NNNNN.toml (and .png) for every encounter not cleared."""
    paths = []
    for r in rows:
        if r["cleared"]:
            continue
        d = out / "failures"
        d.mkdir(parents=True, exist_ok=True)
        p = d / f"{r['index']:05d}.toml"
        p.write_text(scenario_toml(generate(seed, r["index"], options)))
        paths.append(p)
        if maps and r.get("map"):
            plot_failure_map(r, p.with_suffix(".png"))
    return paths
