"""`zenflock plants`: the shipped scenarios on the point mass and on the 6-DoF plant, side by side.

    zenflock plants --out out/plants                 default, v5 and the encounters
    zenflock plants --scenarios default --no-up      harness only (no process runs)

For each scenario and plant ("point-mass": the autopilot stand-in taking acceleration
setpoints; "jsbsim": the zenflock_uav JSBSim airframe behind the ArduPlane-like autopilot,
the agents on the arduplane profile) it flies, in the in-process harness (the one system
`zenflock up --clock lockstep` flies to the bit, tests/test_one_system.py):

- the scenario with the default avoidance: contacts (0 is the safety criterion), the
  minimum separation of any pair (m), the largest slot error of a follower and the largest
  altitude consensus error |(h_i - d_i) - (h_j - d_j)| judged after `safety.settle_time_s`
  (m; the paper's bound is 1.2 m), the smallest obstacle clearance (m, to the cylinder's
  surface, negative = inside) and the harness's speed (simulated s per wall s);
- a scenario with obstacles once more without avoidance: its contacts with the
  obstacles and between UAVs (an encounter scenario that makes none without avoidance
  proves nothing: that fails the command; the default scenario's crosser meets the
  formation only if it arrives on time, which a plant with another turn does not);
- unless `--no-up`: `zenflock up --clock lockstep --insecure` (router, bridge, one agent
  process per UAV) for `--up-duration` s: simulated s per wall s of the real processes
  (bridge.json `rtf`).

Writes OUT/plants.json (every figure), OUT/plants.md (the README's table) and
OUT/plants.png (the figures per scenario, both plants side by side); prints the table.
Exit 0, or 1 when a run with avoidance made contact or an encounter scenario made none
without.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from zenflock.config import load_scenario
from zenflock.errors import ConfigError
from zenflock.jsonio import write_json

PLANTS = ("point-mass", "jsbsim")
SCENARIOS = ("default", "v5", "encounter_headon", "encounter_crossing", "encounter_static")
COLUMNS = (
    ("contacts", "contacts", "{:d}"),
    ("min_distance_m", "min separation (m)", "{:.2f}"),
    ("max_formation_error_m", "formation error after settling (m)", "{:.2f}"),
    ("max_altitude_consensus_error_m", "altitude consensus error (m)", "{:.2f}"),
    ("min_obstacle_clearance_m", "obstacle clearance (m)", "{:.1f}"),
    ("contacts_without_avoidance", "obstacle contacts without avoidance", "{:d}"),
    ("harness_rtf", "harness sim s / wall s", "{:.1f}"),
    ("lockstep_rtf", "lockstep processes sim s / wall s", "{:.2f}"),
)


def fly(name: str, plant: str) -> dict[str, Any]:
    """The harness figures of scenario `name` on `plant` (module docstring)."""
    from sim_bridge.harness import Harness

    sc = load_scenario(name)
    sc = dataclasses.replace(sc, plant=plant, uavs=tuple(dataclasses.replace(u, plant=None) for u in sc.uavs))
    t0 = time.perf_counter()
    s = Harness(sc).run().summary()
    wall = time.perf_counter() - t0
    row: dict[str, Any] = {k: s.get(k) for k, _, _ in COLUMNS if k in s}
    row["harness_rtf"] = sc.duration_s / wall
    row["obstacle_contacts"] = s.get("obstacle_contacts", 0)
    if sc.obstacles:
        off = Harness(sc, avoidance="off").run().summary()
        row["contacts_without_avoidance"] = int(off.get("obstacle_contacts", 0)) + int(off.get("contacts", 0))
    return row


def lockstep_rtf(name: str, plant: str, duration_s: float, workdir: Path) -> float | None:
    """Simulated s per wall s of `zenflock up --clock lockstep --insecure --plant P` (None
    when the run failed; its log tail is printed)."""
    out = workdir / f"{name}-{plant}"
    cmd = [sys.executable, "-m", "zenflock.cli", "up", "--scenario", name, "--plant", plant, "--clock", "lockstep",
           "--duration", f"{duration_s:g}", "--insecure", "--quiet", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False)
    try:
        return float(json.loads((out / "bridge.json").read_text())["rtf"])
    except (OSError, KeyError, ValueError):
        print(f"[plants] {name} on {plant}: zenflock up failed (rc {proc.returncode}):\n{proc.stderr[-1500:]}",
              file=sys.stderr)
        return None


def table(rows: dict[str, dict[str, dict[str, Any]]]) -> str:
    """The markdown table: one row per scenario and plant."""
    head = "| scenario | plant | " + " | ".join(t for _, t, _ in COLUMNS) + " |"
    lines = [head, "|" + "---|" * (len(COLUMNS) + 2)]
    for name, per in rows.items():
        for plant, row in per.items():
            cells = []
            for key, _, fmt in COLUMNS:
                v = row.get(key)
                cells.append("-" if v is None else fmt.format(v))
            lines.append(f"| {name} | {plant} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(rows: dict[str, dict[str, dict[str, Any]]], path: Path) -> None:
    """Four panels (min separation, formation error, consensus error with the paper's 1.2 m,
    obstacle clearance), one group of bars per scenario, one bar per plant."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = list(rows)
    keys = ("min_distance_m", "max_formation_error_m", "max_altitude_consensus_error_m", "min_obstacle_clearance_m")
    titles = ("min separation (m)", "formation error after settling (m)", "altitude consensus error (m)",
              "obstacle clearance (m)")
    fig, axes = plt.subplots(2, 2, figsize=(12, 7))
    x = np.arange(len(names))
    for ax, key, title in zip(axes.flat, keys, titles, strict=True):
        for k, plant in enumerate(PLANTS):
            vals = [rows[n].get(plant, {}).get(key) for n in names]
            vals = [np.nan if v is None or not np.isfinite(v) else v for v in vals]
            ax.bar(x + (k - 0.5) * 0.38, vals, 0.38, label=plant)
        if key == "max_altitude_consensus_error_m":
            ax.axhline(1.2, color="k", lw=0.8, ls="--", label="paper: 1.2 m")
        ax.set_xticks(x, names, rotation=15, fontsize=8)
        ax.set_title(title, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Point mass vs 6-DoF JSBSim airframe behind the ArduPlane-like autopilot (harness)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plants_main(ns: argparse.Namespace) -> int:
    names = [n.strip() for n in ns.scenarios.split(",") if n.strip()]
    for n in names:
        load_scenario(n)  # a bad name fails here, naming it
    if ns.up_duration <= 0:
        raise ConfigError("--up-duration", f"must be > 0, got {ns.up_duration}")
    out = Path(ns.out)
    out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, dict[str, dict[str, Any]]] = {}
    with tempfile.TemporaryDirectory(prefix="zenflock-plants-") as tmp:
        for name in names:
            rows[name] = {}
            for plant in PLANTS:
                print(f"[plants] {name} on {plant} ...", file=sys.stderr, flush=True)
                row = fly(name, plant)
                if not ns.no_up:
                    row["lockstep_rtf"] = lockstep_rtf(name, plant, ns.up_duration, Path(tmp))
                rows[name][plant] = row
    md = table(rows)
    (out / "plants.md").write_text(md + "\n", encoding="utf-8")
    write_json(out / "plants.json", rows)
    plot(rows, out / "plants.png")
    print(md)
    print(f"[plants] wrote {out / 'plants.json'}, {out / 'plants.md'}, {out / 'plants.png'}", file=sys.stderr)
    bad = [f"{n} on {p}: {r['contacts']} contact(s)" for n, per in rows.items() for p, r in per.items()
           if r.get("contacts")]
    bad += [f"{n} on {p}: no contact without avoidance" for n, per in rows.items() for p, r in per.items()
            if n.startswith("encounter") and r.get("contacts_without_avoidance") == 0]
    for b in bad:
        print(f"[plants] FAILED: {b}", file=sys.stderr)
    return 1 if bad else 0


def add_parser(sub: Any) -> None:
    p = sub.add_parser("plants", help="the shipped scenarios on the point mass and the 6-DoF JSBSim plant, side by side")
    p.add_argument("--out", default="out/plants", help="folder for plants.json/.md/.png (default out/plants)")
    p.add_argument("--scenarios", default=",".join(SCENARIOS), help=f"comma-separated (default {','.join(SCENARIOS)})")
    p.add_argument("--no-up", action="store_true", help="harness only: no zenflock up lockstep speed runs")
    p.add_argument("--up-duration", type=float, default=30.0, help="simulated s of each lockstep speed run (default 30)")
    p.set_defaults(func=plants_main)
