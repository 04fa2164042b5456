"""Plots of a recorded run (MCAP from the recorder, or the bridge's truth.csv).

Frame: local ENU (x east, y north, h up), metres; time axis in seconds from the first
sample (message stamps: sim time in lockstep, wall time in realtime). Uses ground truth
(`sim/truth/<id>`) when the recording has it, else the agents' estimates (`uav/<id>/state`).
The leader at each instant comes from the states (role / leader_id), else the scenario.

Figures (PNG): trajectories (x/y plane and altitude vs time), separations (3D distance
with the contact radius and 2 r, vertical gap with dh, drawn bold while the pair's
cylinders overlap horizontally, l < 2 r), formation (slot error in the leader's frame and
altitude consensus error against d_i, `zenflock.evaluation.formation_errors`), and
neighbour ages when Status samples were recorded. `figures.json` lists them with the
run's separation and formation measures. Matplotlib is used without pyplot (Agg canvas).

A swarm of several formations (issue 16; the scenario's formations, else the recorded
states' `formation` member): trajectories and altitudes are coloured by formation (one
colour per formation, `ground_station.formation_view.FORMATION_COLOURS`; the leader solid
and wide, its followers dashed or dotted), and the formation figure has one row per
formation: slot and altitude errors of its UAVs (`zenflock.evaluation.formation_set_errors`,
which needs the scenario), or, from a recording without the scenario, the slot errors its
agents reported in Status (`slot_error_m`). figures.json gains `formations` (per
formation: leader, members, follows, colour, largest errors). Formation events (split,
merge: `events`, (t_s, label) on the run's clock) are marked on every time axis.
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ground_station.formation_view import FORMATION_COLOURS, colour_of
from ground_station.recorder import decoded_messages
from onboard.core.formations import MAIN, FormationSet
from onboard.core.types import Obstacle
from zenflock.errors import ZenflockError
from zenflock.evaluation import (
    Trajectories,
    formation_errors,
    formation_set_errors,
    pair_separations,
)
from zenflock.jsonio import jsonable
from zenflock.messages import ObstacleMsg, State, Status, Truth
from zenflock.params import FormationParams, SafetyParams, VerticalParams


class PlotError(ZenflockError, ValueError):
    """Nothing to plot (no State or Truth samples) or an unreadable input."""


@dataclass
class Series:
    """Samples of one UAV: rows of (t_s, x, y, h, vx, vy, vh); roles from states."""

    rows: list[tuple[float, ...]] = field(default_factory=list)
    role_t: list[float] = field(default_factory=list)
    is_leader: list[bool] = field(default_factory=list)
    leader_id: list[int | None] = field(default_factory=list)
    formation: str | None = None  # the latest state's `formation` (None: single formation)


@dataclass
class RunData:
    truth: dict[int, Series] = field(default_factory=lambda: defaultdict(Series))
    states: dict[int, Series] = field(default_factory=lambda: defaultdict(Series))
    status: dict[int, list[tuple[float, dict[int, float]]]] = field(default_factory=lambda: defaultdict(list))
    obstacles: dict[str, ObstacleMsg] = field(default_factory=dict)
    slot_reports: dict[int, list[tuple[float, float]]] = field(default_factory=lambda: defaultdict(list))

    def formation_of(self) -> dict[int, str] | None:
        """Each recorded UAV's formation from its states, None when no state names one."""
        named = {u: s.formation for u, s in self.states.items() if s.formation is not None}
        if not named:
            return None
        return {u: named.get(u, MAIN) for u in sorted(set(self.states) | set(self.truth))}


def _params(scenario: Any) -> tuple[VerticalParams, SafetyParams, FormationParams, int | None]:
    if scenario is None:
        return VerticalParams(), SafetyParams(), FormationParams(), None
    return scenario.vertical, scenario.safety, scenario.formation, scenario.leader_id


def load_mcap(path: str | Path) -> RunData:
    """The State, Truth, Status and obstacle samples of a recording."""
    data = RunData()
    for _rec, msg in decoded_messages(path):
        if isinstance(msg, Truth):
            data.truth[msg.uav_id].rows.append((msg.stamp_s, msg.x_m, msg.y_m, msg.h_m,
                                                msg.vx_mps, msg.vy_mps, msg.vh_mps))
        elif isinstance(msg, State):
            s = data.states[msg.uav_id]
            if msg.valid:
                s.rows.append((msg.stamp_s, msg.x_m, msg.y_m, msg.h_m, msg.vx_mps, msg.vy_mps, msg.vh_mps))
            s.role_t.append(msg.stamp_s)
            s.is_leader.append(msg.role == "leader")
            s.leader_id.append(msg.leader_id)
            if msg.formation is not None:
                s.formation = msg.formation
        elif isinstance(msg, Status):
            data.status[msg.uav_id].append((msg.stamp_s, dict(msg.neighbour_ages_s)))
            if msg.slot_error_m is not None:
                data.slot_reports[msg.uav_id].append((msg.stamp_s, msg.slot_error_m))
        elif isinstance(msg, ObstacleMsg):
            data.obstacles[msg.oid] = msg
    return data


def _grid(series: dict[int, Series]) -> tuple[np.ndarray, list[int], np.ndarray, np.ndarray]:
    """Common time base over the union of spans; NaN outside a UAV's own span."""
    ids = sorted(u for u, s in series.items() if len(s.rows) >= 2)
    if not ids:
        raise PlotError("no UAV has two or more State/Truth samples")
    arrs = {u: np.array(sorted(series[u].rows)) for u in ids}
    t0 = min(a[0, 0] for a in arrs.values())
    t1 = max(a[-1, 0] for a in arrs.values())
    dts = [float(np.median(np.diff(a[:, 0]))) for a in arrs.values()]
    dt = max(min(d for d in dts if d > 0) if any(d > 0 for d in dts) else 0.05, 0.005)
    n = min(int((t1 - t0) / dt) + 1, 200_000)
    t = t0 + dt * np.arange(n)
    pos = np.full((n, len(ids), 3), np.nan)
    vel = np.full((n, len(ids), 3), np.nan)
    for j, u in enumerate(ids):
        a = arrs[u]
        inside = (t >= a[0, 0]) & (t <= a[-1, 0])
        for c in range(3):
            pos[inside, j, c] = np.interp(t[inside], a[:, 0], a[:, 1 + c])
            vel[inside, j, c] = np.interp(t[inside], a[:, 0], a[:, 4 + c])
    return t, ids, pos, vel


def _leaders(t: np.ndarray, ids: list[int], states: dict[int, Series], default: int | None) -> np.ndarray:
    """Leader id at each grid time: lowest id whose latest state says role leader, else
    the leader most latest states name, else `default` (or the lowest id)."""
    fallback = default if default is not None else ids[0]
    out = np.full(len(t), fallback, dtype=int)
    srt = {u: (np.array(s.role_t), np.array(s.is_leader, dtype=bool), s.leader_id)
           for u, s in states.items() if s.role_t}
    if not srt:
        return out
    order = {u: np.argsort(v[0], kind="stable") for u, v in srt.items()}
    for k, tk in enumerate(t):
        leaders, named = [], []
        for u, (rt, isl, lids) in srt.items():
            o = order[u]
            i = int(np.searchsorted(rt[o], tk, side="right")) - 1
            if i < 0:
                continue
            idx = o[i]
            if isl[idx]:
                leaders.append(u)
            if lids[idx] is not None:
                named.append(lids[idx])
        if leaders:
            out[k] = min(leaders)
        elif named:
            out[k] = max(set(named), key=named.count)
    return out


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _figure(nrows: int, *, height: float = 3.2) -> Any:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, height * nrows), constrained_layout=True)
    axes = fig.subplots(nrows, 1, squeeze=False)[:, 0]
    return fig, axes


def plot_trajectories(
    tr: Trajectories,
    out_dir: str | Path,
    *,
    source: str,
    vertical: VerticalParams | None = None,
    safety: SafetyParams | None = None,
    formation: FormationParams | None = None,
    status: dict[int, list[tuple[float, dict[int, float]]]] | None = None,
    obstacles: dict[str, ObstacleMsg] | None = None,
    formations: FormationSet | None = None,
    formation_of: Mapping[int, str] | None = None,
    slot_reports: Mapping[int, Sequence[tuple[float, float]]] | None = None,
    events: Sequence[tuple[float, str]] | None = None,
) -> dict[str, Any]:
    """Write the PNGs and figures.json for sampled trajectories; returns the JSON dict.

    formations: the scenario's set of several formations; formation_of: each UAV's
    formation otherwise known (a recording's states); slot_reports: per UAV the (t_s,
    slot_error_m) its Status reported; events: (t_s, label) of formation events (split,
    merge) on the trajectories' clock, marked on every time axis."""
    vertical = vertical or VerticalParams()
    safety = safety or SafetyParams()
    formation = formation or FormationParams()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_rel = tr.t_s - tr.t_s[0]
    figures: dict[str, str] = {}
    r2, dh_safe = 2 * vertical.safe_radius_m, vertical.safe_height_m
    if formations is not None and formations.is_single:
        formations = None
    of = _formation_of(tr.ids, formations, formation_of)
    marks = [(float(t) - float(tr.t_s[0]), str(label)) for t, label in (events or ())]

    # trajectories
    fig, (ax_xy, ax_h) = _figure(2, height=4.0)
    for j, u in enumerate(tr.ids):
        style = _style(u, of, formations)
        lw = style.pop("lw", None)
        ax_xy.plot(tr.pos_m[:, j, 0], tr.pos_m[:, j, 1], lw=1.2 if lw is None else lw, **style)
        ax_h.plot(t_rel, tr.pos_m[:, j, 2], lw=1.0 if lw is None else min(lw, 1.6), **style)
    _mark_events(ax_h, marks)
    for ob in (obstacles or {}).values():
        from matplotlib.patches import Circle

        ax_xy.add_patch(Circle((ob.x_m, ob.y_m), ob.radius_m, color="grey", alpha=0.4))
        ax_xy.annotate(ob.oid, (ob.x_m, ob.y_m), fontsize=8)
    ax_xy.set(xlabel="x east (m)", ylabel="y north (m)",
              title=f"Trajectories ({source}" + (", coloured by formation)" if of else ")"))
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.legend(fontsize=8)
    ax_h.set(xlabel="t (s)", ylabel="h (m)", title="Altitude")
    ax_h.grid(True, alpha=0.3)
    figures["trajectories"] = "trajectories.png"
    fig.savefig(out / figures["trajectories"], dpi=110)

    # separations
    pairs: dict[str, dict[str, np.ndarray]] = {}
    n = len(tr.ids)
    for a in range(n):
        for b in range(a + 1, n):
            d = tr.pos_m[:, a] - tr.pos_m[:, b]
            pairs[f"{tr.ids[a]}-{tr.ids[b]}"] = {
                "d3": np.linalg.norm(d, axis=1), "l": np.linalg.norm(d[:, :2], axis=1), "dh": np.abs(d[:, 2]),
            }
    sep_summary: dict[str, Any] = {}
    if pairs:
        fig, (ax_d, ax_v) = _figure(2)
        for name, p in pairs.items():
            (line,) = ax_d.plot(t_rel, p["d3"], label=name, lw=1.0)
            ax_v.plot(t_rel, p["dh"], color=line.get_color(), lw=0.6, alpha=0.5)
            bold = np.where(p["l"] < r2, p["dh"], np.nan)
            ax_v.plot(t_rel, bold, color=line.get_color(), lw=2.0, label=f"{name} (l < 2r)")
        ax_d.axhline(safety.contact_radius_m, color="red", ls="--", lw=0.8, label="contact radius")
        ax_d.axhline(r2, color="orange", ls=":", lw=0.8, label="2r")
        ax_d.set(xlabel="t (s)", ylabel="3D distance (m)", title="Pair separations")
        ax_d.set_ylim(bottom=0.0)
        ax_d.legend(fontsize=8)
        ax_v.axhline(dh_safe, color="red", ls="--", lw=0.8, label="dh (safe height)")
        ax_v.set(xlabel="t (s)", ylabel="|vertical gap| (m)",
                 title=f"Vertical gaps (bold while the cylinders overlap horizontally, 2r = {r2:g} m)")
        ax_v.legend(fontsize=8)
        figures["separations"] = "separations.png"
        fig.savefig(out / figures["separations"], dpi=110)
        ok = ~np.isnan(tr.pos_m).any(axis=(1, 2))
        if ok.sum() >= 1:
            sub = Trajectories(tr.t_s[ok], tr.ids, tr.pos_m[ok], tr.vel_mps[ok], tr.leader_id[ok])
            sep_summary = pair_separations(sub, safe_radius_m=vertical.safe_radius_m,
                                           safe_height_m=dh_safe, contact_radius_m=safety.contact_radius_m)

    # formation
    form_summary: dict[str, Any] = {}
    forms_summary: dict[str, Any] = {}
    if of:
        form_summary, forms_summary = _plot_formations(tr, t_rel, out, figures, of=of, formations=formations,
                                                       slot_reports=slot_reports, marks=marks,
                                                       settle_time_s=safety.settle_time_s)
    elif n >= 2:
        fe = formation_errors(tr, shape=formation.shape, spacing_m=formation.spacing_m,
                              altitude_offsets_m=formation.altitude_offsets_m)
        fig, (ax_s, ax_a) = _figure(2)
        for j, u in enumerate(tr.ids):
            es, ea = fe["slot_error_m"][:, j], fe["altitude_error_m"][:, j]
            if np.all(np.isnan(es)):
                continue
            ax_s.plot(t_rel, es, label=f"UAV {u}", lw=1.0)
            ax_a.plot(t_rel, ea, label=f"UAV {u}", lw=1.0)
            settled = t_rel >= safety.settle_time_s
            form_summary[str(u)] = {
                "max_slot_error_m": _finite_or_none(float(np.nanmax(es))),
                "final_slot_error_m": _finite_or_none(float(es[~np.isnan(es)][-1])),
                "max_slot_error_after_settle_m": _finite_or_none(float(np.nanmax(es[settled])))
                if settled.any() and not np.all(np.isnan(es[settled])) else None,
                "max_abs_altitude_error_m": _finite_or_none(float(np.nanmax(np.abs(ea)))),
            }
        ax_s.set(xlabel="t (s)", ylabel="slot error (m)",
                 title=f"Formation error ({formation.shape}, spacing {formation.spacing_m:g} m, leader frame)")
        ax_s.grid(True, alpha=0.3)
        ax_s.legend(fontsize=8)
        ax_a.axhline(0.0, color="black", lw=0.5)
        ax_a.set(xlabel="t (s)", ylabel="h_i - (h_L + d_i) (m)", title="Altitude consensus error")
        ax_a.grid(True, alpha=0.3)
        ax_a.legend(fontsize=8)
        _mark_events(ax_s, marks)
        _mark_events(ax_a, marks)
        figures["formation"] = "formation.png"
        fig.savefig(out / figures["formation"], dpi=110)

    # neighbour ages
    if status:
        fig, (ax,) = _figure(1)
        for u, rows in sorted(status.items()):
            per: dict[int, list[tuple[float, float]]] = defaultdict(list)
            for ts, ages in rows:
                for nb, age in ages.items():
                    per[nb].append((ts - tr.t_s[0], age))
            for nb, pts in sorted(per.items()):
                pts.sort()
                ax.plot([p[0] for p in pts], [p[1] for p in pts], marker=".", lw=0.8, label=f"{u} <- {nb}")
        ax.set(xlabel="t (s)", ylabel="age (s)", title="Age of neighbours' latest state (from Status)")
        ax.set_yscale("log")
        if ax.lines:
            ax.legend(fontsize=7, ncol=3)
        figures["neighbour_ages"] = "neighbour_ages.png"
        fig.savefig(out / figures["neighbour_ages"], dpi=110)

    summary = jsonable({
        "source": source,
        "uavs": tr.ids,
        "samples": len(tr.t_s),
        "duration_s": float(t_rel[-1]) if len(t_rel) else 0.0,
        "leaders": sorted({int(x) for x in tr.leader_id}),
        "figures": figures,
        "separations": sep_summary,
        "formation": form_summary,
        **({"formations": forms_summary} if of else {}),
        **({"events": [{"t_s": t + float(tr.t_s[0]), "label": label} for t, label in marks]} if marks else {}),
        "params": {"safe_radius_m": vertical.safe_radius_m, "safe_height_m": dh_safe,
                   "contact_radius_m": safety.contact_radius_m, "shape": formation.shape,
                   "spacing_m": formation.spacing_m},
    })
    (out / "figures.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return summary


def _formation_of(ids: Sequence[int], formations: FormationSet | None,
                  formation_of: Mapping[int, str] | None) -> dict[int, str] | None:
    """Each plotted UAV's formation (the scenario's, else `formation_of`), None for a
    swarm of one formation (plotted as before formations existed)."""
    if formations is not None:
        known = set(formations.uav_ids)
        return {u: formations.formation_of(u).id if u in known else MAIN for u in ids}
    if formation_of and set(formation_of.values()) != {MAIN}:
        return {u: formation_of.get(u, MAIN) for u in ids}
    return None


_FOLLOWER_STYLES = ("--", ":", "-.", (0, (5, 1, 1, 1)), (0, (1, 3)))


def _style(u: int, of: Mapping[int, str] | None, formations: FormationSet | None) -> dict[str, Any]:
    """Line style of UAV u: its formation's colour, the leader solid and wide, the
    followers dashed or dotted by their place in the formation."""
    if not of:
        return {"label": f"UAV {u}"}
    fid = of[u]
    colour = FORMATION_COLOURS[colour_of(fid, of.values())]
    members = sorted(v for v, g in of.items() if g == fid)
    leader = formations.get(fid).leader_id if formations is not None and fid in {f.id for f in formations.formations} \
        else members[0]
    if u == leader:
        return {"color": colour, "ls": "-", "lw": 2.2, "label": f"{fid}: UAV {u} (leader)"}
    k = [v for v in members if v != leader].index(u)
    return {"color": colour, "ls": _FOLLOWER_STYLES[k % len(_FOLLOWER_STYLES)], "lw": 1.1, "label": f"{fid}: UAV {u}"}


def _mark_events(ax: Any, marks: Sequence[tuple[float, str]]) -> None:
    """Formation events (t from the first sample, label) as labelled vertical lines."""
    for t, label in marks:
        ax.axvline(t, color="black", ls="--", lw=0.8, alpha=0.7)
        ax.annotate(label, (t, 1.0), xycoords=("data", "axes fraction"), xytext=(2, -10),
                    textcoords="offset points", fontsize=7, rotation=90, va="top")


def _plot_formations(tr: Trajectories, t_rel: np.ndarray, out: Path, figures: dict[str, str], *,
                     of: Mapping[int, str], formations: FormationSet | None,
                     slot_reports: Mapping[int, Sequence[tuple[float, float]]] | None,
                     marks: Sequence[tuple[float, str]], settle_time_s: float) -> tuple[dict[str, Any], dict[str, Any]]:
    """The formation figure of a swarm of several formations, one row per formation (see
    the module docstring); (per-UAV summary, per-formation summary)."""
    fids = sorted(set(of.values()))
    fe = formation_set_errors(tr, formations) if formations is not None else None
    settled = t_rel >= settle_time_s
    per_uav: dict[str, Any] = {}
    per_f: dict[str, Any] = {}
    ncols = 2 if fe is not None else 1
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9 if ncols == 1 else 12, 2.8 * len(fids)), constrained_layout=True)
    axes = fig.subplots(len(fids), ncols, squeeze=False)
    t0 = float(tr.t_s[0])
    for row, fid in enumerate(fids):
        colour = FORMATION_COLOURS[colour_of(fid, fids)]
        f = formations.get(fid) if formations is not None else None
        members = [u for u in tr.ids if of[u] == fid]
        ax_s = axes[row, 0]
        worst: list[float] = []
        worst_settled: list[float] = []
        worst_alt: list[float] = []
        for u in members:
            style = _style(u, of, formations)
            if fe is not None:
                j = tr.index(u)
                es, ea = fe["slot_error_m"][:, j], fe["altitude_error_m"][:, j]
                if np.all(np.isnan(es)):
                    continue
                ax_s.plot(t_rel, es, **style)
                axes[row, 1].plot(t_rel, ea, **_style(u, of, formations))
                rec = {
                    "formation": fid,
                    "max_slot_error_m": _finite_or_none(float(np.nanmax(es))),
                    "final_slot_error_m": _finite_or_none(float(es[~np.isnan(es)][-1])),
                    "max_slot_error_after_settle_m": _finite_or_none(float(np.nanmax(es[settled])))
                    if settled.any() and not np.all(np.isnan(es[settled])) else None,
                    "max_abs_altitude_error_m": _finite_or_none(float(np.nanmax(np.abs(ea)))),
                }
            else:
                pts = sorted((slot_reports or {}).get(u, ()))
                if not pts:
                    continue
                ts = np.array([p[0] - t0 for p in pts])
                es = np.array([p[1] for p in pts])
                ax_s.plot(ts, es, marker=".", **style)
                after = es[ts >= settle_time_s]
                rec = {"formation": fid, "max_slot_error_m": float(es.max()), "final_slot_error_m": float(es[-1]),
                       "max_slot_error_after_settle_m": float(after.max()) if after.size else None,
                       "max_abs_altitude_error_m": None, "reported": True}
            per_uav[str(u)] = rec
            worst += [rec["max_slot_error_m"]] if rec["max_slot_error_m"] is not None else []
            worst_settled += [rec["max_slot_error_after_settle_m"]] \
                if rec["max_slot_error_after_settle_m"] is not None else []
            worst_alt += [rec["max_abs_altitude_error_m"]] if rec["max_abs_altitude_error_m"] is not None else []
        follows = f", follows {f.follows}" if f is not None and f.follows else ""
        leader = f.leader_id if f is not None else None
        what = "slot error in its leader's frame" if fe is not None else "slot error reported by the agents (Status)"
        ax_s.set(xlabel="t (s)", ylabel="slot error (m)",
                 title=f"Formation {fid} (leader {leader if leader is not None else '?'}{follows}): {what}")
        ax_s.title.set_color(colour)
        ax_s.grid(True, alpha=0.3)
        if ax_s.lines:
            ax_s.legend(fontsize=7)
        _mark_events(ax_s, marks)
        if fe is not None:
            ax_a = axes[row, 1]
            ax_a.axhline(0.0, color="black", lw=0.5)
            ax_a.set(xlabel="t (s)", ylabel="h - (h_ref + d) (m)", title=f"Formation {fid}: altitude error")
            ax_a.title.set_color(colour)
            ax_a.grid(True, alpha=0.3)
            _mark_events(ax_a, marks)
        per_f[fid] = {
            "leader": leader, "members": members, "follows": f.follows if f is not None else None, "colour": colour,
            "max_slot_error_m": max(worst, default=None),
            "max_slot_error_after_settle_m": max(worst_settled, default=None),
            "max_abs_altitude_error_m": max(worst_alt, default=None),
        }
    figures["formation"] = "formation.png"
    fig.savefig(out / figures["formation"], dpi=110)
    return per_uav, per_f


def _trajectories(data: RunData, *, default_leader: int | None) -> tuple[Trajectories, str]:
    truth_ok = any(len(s.rows) >= 2 for s in data.truth.values())
    series, source = (data.truth, "truth") if truth_ok else (data.states, "state")
    t, ids, pos, vel = _grid(series)
    lead = _leaders(t, ids, data.states, default_leader)
    obstacles: dict[str, list[Obstacle | None]] = {}
    return Trajectories(t, ids, pos, vel, lead, obstacles), source


def _formation_set(scenario: Any) -> FormationSet | None:
    """The scenario's formations when it has several, else None."""
    if scenario is None:
        return None
    fs = scenario.formation_set()
    return None if fs.is_single else fs


def plot_mcap(path: str | Path, out_dir: str | Path, *, scenario: Any = None,
              events: Sequence[tuple[float, str]] | None = None) -> dict[str, Any]:
    """Plot a recording (see the module doc); returns the figures.json content.
    `scenario`: a loaded Scenario for r, dh, contact radius, formation(s) and leader;
    `events`: formation events (t_s, label) to mark."""
    vertical, safety, formation, leader = _params(scenario)
    data = load_mcap(path)
    tr, source = _trajectories(data, default_leader=leader)
    return plot_trajectories(tr, out_dir, source=source, vertical=vertical, safety=safety,
                             formation=formation, status=dict(data.status), obstacles=data.obstacles,
                             formations=_formation_set(scenario), formation_of=data.formation_of(),
                             slot_reports=dict(data.slot_reports), events=events)


def scripted_marks(scenario: Any) -> list[tuple[float, str]]:
    """The scenario's scripted splits and merges as plot marks [(at_s, "split" | "merge")]
    (run time, s): what `zenflock up` and `zenflock sim` mark on their figures."""
    return [(c.at_s, c.message.action) for c in scenario.commands
            if c.kind == "swarm" and c.message.action in ("split", "merge")]


TRUTH_COLUMNS = ("t_s", "uav_id", "x_m", "y_m", "h_m", "vx_mps", "vy_mps", "vh_mps")


def plot_truth_csv(truth_csv: str | Path, out_dir: str | Path, *, scenario: Any = None,
                   leader_id: int | None = None, events: Sequence[tuple[float, str]] | None = None) -> dict[str, Any]:
    """Plot the bridge's long-format truth.csv (t_s, uav_id, x_m, y_m, h_m, vx_mps, vy_mps,
    vh_mps, ...); the leader is `leader_id`, else the scenario's, else the lowest id; the
    scenario's formations, when it has several, colour and split the figures."""
    vertical, safety, formation, sc_leader = _params(scenario)
    data = RunData()
    try:
        with open(truth_csv, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            missing = [c for c in TRUTH_COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise PlotError(f"{truth_csv}: missing column(s) {', '.join(missing)}")
            for line, row in enumerate(reader, start=2):
                try:
                    data.truth[int(row["uav_id"])].rows.append(tuple(float(row[c]) for c in TRUTH_COLUMNS
                                                                     if c != "uav_id"))
                except (TypeError, ValueError) as e:
                    raise PlotError(f"{truth_csv}:{line}: {e}") from None
    except OSError as e:
        raise PlotError(f"{truth_csv}: cannot read: {e.strerror or e}") from None
    lead = leader_id if leader_id is not None else sc_leader
    tr, source = _trajectories(data, default_leader=lead)
    return plot_trajectories(tr, out_dir, source=source, vertical=vertical, safety=safety, formation=formation,
                             formations=_formation_set(scenario), events=events)
