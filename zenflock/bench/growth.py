"""Cost growth of the bench figures with the number of UAVs: cost = a N^b, b fitted.

The model is a power law, fitted by linear least squares on log-log axes (numpy.polyfit,
degree 1, natural logarithms, every point weighted alike):

    ln cost = ln a + b ln N        =>  b = slope, a = exp(intercept)

b is the figure to read: 1 is linear growth (the work of each UAV independent of N), 2 is
quadratic (every UAV's work grows with N, as an all-pairs law). Three series come from a
bench document (`series_from_bench`):

- lockstep: CPU milliseconds per lockstep tick of every process of the run (agents,
  bridge, router, recorder, ground station) against the number of agent processes
  (`lockstep_cpu_ms_per_tick`, secure runs);
- realtime: cores (CPU seconds per wall second) used by the agent processes of a 20 Hz
  realtime run against agents (`realtime.runs.*.cpu.agents_cores`). A run whose machine was
  saturated (busy cores >= `SATURATED_FRACTION` of the machine's cores) is excluded from the
  fit: it cannot use more CPU than the machine has, so it would bend the curve down; it is
  kept in the points (`excluded`) and drawn hollow;
- harness: wall microseconds per harness tick (all UAVs stepped once) against N, one series
  for the exact harness (`harness`) and one for the array harness (`harness_array`).

Every function here is pure except `plot_growth`, which writes a PNG (matplotlib, Agg).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

#: a realtime run with at least this fraction of the machine's cores busy is saturated
SATURATED_FRACTION = 0.9


@dataclass(frozen=True, slots=True)
class PowerFit:
    """cost = a N^b fitted on `n` points; `r2` is the coefficient of determination of the
    log-log line (1 = every point on it)."""

    a: float
    b: float
    r2: float
    n: int

    def predict(self, n_uavs: float | np.ndarray) -> float | np.ndarray:
        """a N^b at `n_uavs` (same unit as the costs fitted)."""
        return self.a * np.power(n_uavs, self.b)


def fit_power_law(n_uavs: Sequence[float], cost: Sequence[float]) -> PowerFit:
    """Least-squares fit of ln cost = ln a + b ln N (numpy.polyfit, degree 1).

    `n_uavs`, `cost`: equal-length sequences of positive finite numbers, at least two
    distinct N. ValueError naming what is wrong otherwise."""
    x = np.asarray(n_uavs, dtype=float)
    y = np.asarray(cost, dtype=float)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"n_uavs and cost must be 1-D of one length, got {x.shape} and {y.shape}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y)) and np.all(x > 0) and np.all(y > 0)):
        raise ValueError("n_uavs and cost must be positive and finite (log-log fit)")
    if np.unique(x).size < 2:
        raise ValueError(f"a power-law fit needs at least 2 distinct N, got {np.unique(x).tolist()}")
    lx, ly = np.log(x), np.log(y)
    # ln cost = b ln N + ln a
    b, ln_a = np.polyfit(lx, ly, 1)
    resid = ly - (b * lx + ln_a)
    ss_tot = float(np.sum((ly - ly.mean()) ** 2))
    r2 = 1.0 - float(np.sum(resid ** 2)) / ss_tot if ss_tot > 0 else 1.0
    return PowerFit(a=float(math.exp(ln_a)), b=float(b), r2=r2, n=int(x.size))


@dataclass(frozen=True)
class Series:
    """Points of one cost against N; `excluded`: points shown but not fitted, with why."""

    name: str
    title: str
    unit: str
    points: dict[int, float] = field(default_factory=dict)
    excluded: dict[int, tuple[float, str]] = field(default_factory=dict)


def _pos(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v > 0


def series_from_bench(doc: Mapping[str, Any]) -> list[Series]:
    """The growth series of a bench document (see the module docstring), in plot order:
    lockstep, realtime, harness exact, harness array. Points without a positive finite
    figure are left out."""
    lock = Series("lockstep_cpu_ms_per_tick", "lockstep: CPU per tick (all processes)", "ms")
    for n, v in (doc.get("lockstep_cpu_ms_per_tick") or {}).items():
        if _pos(v):
            lock.points[int(n)] = float(v)

    rt = Series("realtime_agents_cores", "realtime 20 Hz: CPU of the agents", "cores")
    for n, r in (((doc.get("realtime") or {}).get("runs")) or {}).items():
        c = r.get("cpu") or {}
        v = c.get("agents_cores")
        if not _pos(v):
            continue
        busy, cores = c.get("machine_busy_cores"), c.get("cores")
        if _pos(busy) and _pos(cores) and busy >= SATURATED_FRACTION * cores:
            rt.excluded[int(n)] = (float(v), f"machine saturated ({busy:.2f} of {cores} cores busy)")
        else:
            rt.points[int(n)] = float(v)

    out = [lock, rt]
    for key, label in (("harness", "exact"), ("harness_array", "array")):
        s = Series(f"harness_{label}_us_per_tick", f"harness ({label}): wall time per tick", "us")
        for n, r in (doc.get(key) or {}).items():
            per_uav = r.get("us_per_uav_tick")
            if _pos(per_uav):
                s.points[int(n)] = float(per_uav) * int(n)
        out.append(s)
    return out


def growth(doc: Mapping[str, Any]) -> dict[str, Any]:
    """The fitted exponent of every series of `doc`: name -> {"title", "unit", "n", "cost",
    "a", "b", "r2", "points", "excluded"}; "error" instead of a, b, r2 when fewer than two
    distinct N could be fitted."""
    out: dict[str, Any] = {}
    for s in series_from_bench(doc):
        ns = sorted(s.points)
        row: dict[str, Any] = {"title": s.title, "unit": s.unit, "n": ns, "cost": [s.points[n] for n in ns],
                               "points": len(ns),
                               "excluded": {str(n): {"cost": c, "why": why} for n, (c, why) in sorted(s.excluded.items())}}
        try:
            f = fit_power_law(ns, row["cost"])
        except ValueError as e:
            row["error"] = str(e)
        else:
            row.update(a=f.a, b=f.b, r2=f.r2)
        out[s.name] = row
    return out


def plot_growth(g: Mapping[str, Any], path: Path) -> Path:
    """Three log-log panels (lockstep, realtime, harness exact + array) of `growth()`'s
    result: points, the fitted line and its exponent in the legend. Writes `path` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("lockstep_cpu_ms_per_tick",), ("realtime_agents_cores",),
              ("harness_exact_us_per_tick", "harness_array_us_per_tick")]
    ylabels = ["CPU ms per tick", "agent cores (CPU s per s)", "wall us per tick"]
    titles = ["lockstep (zenflock up)", "realtime 20 Hz (zenflock up)", "in-process harness"]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    for ax, names, ylabel, title in zip(axes, panels, ylabels, titles, strict=True):
        drawn = False
        for name, colour in zip(names, ("tab:blue", "tab:orange"), strict=False):
            row = g.get(name)
            if not row:
                continue
            label = name.split("_")[1] if name.startswith("harness") else "measured"
            if row["n"]:
                ax.plot(row["n"], row["cost"], "o", color=colour, label=f"{label} ({row['points']} points)")
                drawn = True
            for n, ex in (row.get("excluded") or {}).items():
                ax.plot([int(n)], [ex["cost"]], "o", mfc="none", color=colour, label=f"N={n}: not fitted, saturated")
                drawn = True
            if "b" in row:
                xs = np.geomspace(min(row["n"]), max(row["n"]), 50)
                ax.plot(xs, row["a"] * xs ** row["b"], "-", color=colour,
                        label=f"{label}: {row['a']:.3g} N^{row['b']:.2f} (R2 {row['r2']:.3f})")
        if not drawn:
            ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
        else:
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.legend(fontsize=8)
        ax.set_xlabel("UAVs (agents)")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle("zenflock bench: cost growth, cost = a N^b (least squares on log-log)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
