"""Live terminal view of a swarm: positions, pair separations, formation error, neighbour
ages, alerts; plain ANSI redraw at 2-5 Hz.

Frame: local ENU (x east, y north, h up), metres; headings degrees clockwise from north.
Separations: 3D distance, horizontal distance l and vertical gap dh of every pair; the
safe regions are cylinders of radius r and height dh_safe (VerticalParams), so "overlap"
means l < 2 r and |dh| <= dh_safe (both cylinders intersect: a near miss), "contact" a 3D
distance below safety.contact_radius_m. Formation error: each follower's horizontal
distance from its slot (`onboard.core.horizontal.slot_offsets`) in the leader's frame.

A swarm of several formations (states carrying `formation`, or a scenario with several):
the UAV table is grouped by formation, each group headed by its leader, with each UAV's
slot error, and coloured by formation on a terminal; the formation section gives every
formation's leader and its UAVs' slot and altitude errors (`ground_station.formation_view`);
leader disagreement is judged inside each formation. One formation shows as before.

`render_frame` is pure (view in, text out); `watch` is the loop around it.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import sys
import time
from typing import TextIO

from ground_station.client import GroundStation, StatusRow, SwarmView, fmt_opt, status_rows
from ground_station.formation_view import (
    FormationRow,
    ansi_colour,
    formation_table,
    is_multi_formation,
)
from onboard.core import horizontal as hz
from onboard.core.types import KinematicState
from zenflock.validate import Limits

CLEAR = "\x1b[H\x1b[2J"
STATE_STALE_S = 1.0


def _ks(v: object) -> KinematicState | None:
    s = getattr(v, "state", None)
    if s is None:
        return None
    return KinematicState(s.uav_id, s.stamp_s, s.x_m, s.y_m, s.h_m, s.vx_mps, s.vy_mps, s.vh_mps, s.valid)


def pair_rows(view: SwarmView, limits: Limits) -> list[tuple[str, float, float, float, str]]:
    """(pair, d3_m, l_m, dh_m, flag) of every pair of UAVs with a state."""
    r = limits.vertical.safe_radius_m
    dh_safe = limits.vertical.safe_height_m
    contact = limits.safety.contact_radius_m
    ids = [u for u in view.ids() if view.uavs[u].state is not None]
    out = []
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            sa, sb = view.uavs[a].state, view.uavs[b].state
            assert sa is not None and sb is not None
            dx, dy, dh = sa.x_m - sb.x_m, sa.y_m - sb.y_m, sa.h_m - sb.h_m
            lr = math.hypot(dx, dy)
            d3 = math.sqrt(lr * lr + dh * dh)
            flag = ""
            if d3 < contact:
                flag = "CONTACT"
            elif lr < 2 * r and abs(dh) <= dh_safe:
                flag = "NEAR-MISS"
            elif lr < 2 * r:
                flag = "stacked"
            out.append((f"{a}-{b}", d3, lr, dh, flag))
    return out


def formation_rows(view: SwarmView, limits: Limits) -> dict[int, tuple[float, float]]:
    """Follower id -> (slot error m, altitude error m) against the leader's state."""
    lid = view.leader_id()
    if lid is None or lid not in view.uavs:
        return {}
    leader = view.uavs[lid].state
    if leader is None:
        return {}
    lks = KinematicState(lid, leader.stamp_s, leader.x_m, leader.y_m, leader.h_m,
                         leader.vx_mps, leader.vy_mps, leader.vh_mps)
    followers = [u for u in view.ids() if u != lid and view.uavs[u].alive is not False
                 and view.uavs[u].state is not None]
    slots = hz.slot_offsets(followers, shape=limits.formation.shape, spacing_m=limits.formation.spacing_m)
    offsets = limits.formation.altitude_offsets_m or {}
    out = {}
    for u in followers:
        s = view.uavs[u].state
        assert s is not None
        sx, sy = hz.slot_position(lks, slots[u])
        d = float(offsets.get(u, offsets.get(str(u), 0.0)))
        out[u] = (math.hypot(s.x_m - sx, s.y_m - sy), s.h_m - (leader.h_m + d))
    return out


def formations_of(view: SwarmView, limits: Limits) -> list[FormationRow]:
    """The formations of a view (`formation_view.formation_table`), with the scenario's
    formations when `limits` carries them."""
    return formation_table({u: v.state for u, v in view.uavs.items()},
                           statuses={u: v.status for u, v in view.uavs.items()},
                           alive={u: v.alive for u, v in view.uavs.items()}, formations=limits.formations)


def _leader_disagreements(view: SwarmView, groups: list[FormationRow]) -> list[str]:
    """Inside each formation, the distinct leaders its live members' Status name (a
    following formation's leader names the lead leader, outside it: not counted)."""
    out = []
    multi = is_multi_formation(groups)
    for g in groups:
        named = {st.leader_id for u in g.members if (v := view.uavs.get(u)) is not None and v.alive is not False
                 and (st := v.status) is not None and st.leader_id is not None
                 and (not multi or st.leader_id in g.members)}
        if len(named) > 1:
            out.append(f"LEADER DISAGREEMENT{f' in formation {g.id}' if multi else ''}: {sorted(named)}")
    return out


def alerts(view: SwarmView, limits: Limits, *, now: float) -> list[str]:
    """Human-readable alerts of a view, most severe first."""
    out: list[str] = []
    for pair, d3, _l, dh, flag in pair_rows(view, limits):
        if flag == "CONTACT":
            out.append(f"CONTACT {pair}: {d3:.2f} m < {limits.safety.contact_radius_m:g} m")
        elif flag == "NEAR-MISS":
            out.append(f"NEAR-MISS {pair}: safe regions overlap (dh {dh:+.2f} m)")
    for uid in view.ids():
        v = view.uavs[uid]
        if v.alive is False:
            out.append(f"LOST uav {uid}: liveliness token gone")
        elif v.state_rx is not None and now - v.state_rx > STATE_STALE_S:
            out.append(f"STALE uav {uid}: no state for {now - v.state_rx:.1f} s")
        elif v.alive and v.state is None:
            out.append(f"NO STATE uav {uid}")
        if v.state is not None and not v.state.valid:
            out.append(f"INVALID uav {uid}: estimate flagged invalid")
        st = v.status
        if st is None:
            continue
        if st.health != "ok":
            why = f" ({'; '.join(st.notes)})" if st.notes else ""
            out.append(f"{st.health.upper()} uav {uid}{why}")
        stale = [f"{n}:{a:.2f}s" for n, a in sorted(st.neighbour_ages_s.items()) if a > limits.neighbour_max_age_s]
        if stale:
            out.append(f"STALE NEIGHBOURS at uav {uid}: {', '.join(stale)}")
        if st.mode not in ("formation", ""):
            out.append(f"MODE uav {uid}: {st.mode}")
    out += _leader_disagreements(view, formations_of(view, limits))
    return out


def render_frame(view: SwarmView, *, swarm: str, limits: Limits, now: float | None = None,
                 ansi: bool = True) -> str:
    """One frame of the watch view as text (with an ANSI clear-screen prefix if `ansi`)."""
    now = time.monotonic() if now is None else now
    lid = view.leader_id()
    groups = formations_of(view, limits)
    multi = is_multi_formation(groups)
    fids = [g.id for g in groups]
    leaders = ("leaders=" + " ".join(f"{g.id}:{g.leader_id if g.leader_id is not None else '?'}" for g in groups)
               if multi else f"leader={lid if lid is not None else '?'}")
    lines = [f"zenflock watch  swarm={swarm}  {time.strftime('%H:%M:%S')}  "
             f"{leaders}  uavs={len(view.ids())} alive={len(view.alive_ids())}"]
    lines.append("")
    lines.append(f"{'id':>3} {'role':<8} {'alive':<5} {'x_m':>9} {'y_m':>9} {'h_m':>7} {'hdg':>5} "
                 f"{'v_mps':>5} {'age_s':>5} {'health':<8} {'mode':<10} "
                 + (f"{'slot_m':>6} " if multi else "") + "neighbour ages (s)")
    rows = {r.uav_id: r for r in status_rows(view, now=now, formations=limits.formations)}
    if not multi:
        lines += [_uav_line(r, slot=False) for r in rows.values()]
    for g in groups if multi else ():
        follows = f", follows {g.follows}" if g.follows else ""
        title = f"formation {g.id} (leader {g.leader_id if g.leader_id is not None else '?'}{follows})"
        lines.append(ansi_colour(title, g.id, fids) if ansi else title)
        for u in g.members:
            if u in rows:
                line = _uav_line(rows[u], slot=True)
                lines.append(ansi_colour(line, g.id, fids) if ansi else line)
    pairs = pair_rows(view, limits)
    if pairs:
        lines.append("")
        lines.append(f"pairs (2r = {2 * limits.vertical.safe_radius_m:g} m, dh = {limits.vertical.safe_height_m:g} m, "
                     f"contact < {limits.safety.contact_radius_m:g} m)")
        lines.append(f"{'pair':>7} {'d3_m':>8} {'l_m':>8} {'dh_m':>7}")
        for pair, d3, lr, dh, flag in pairs:
            lines.append(f"{pair:>7} {d3:>8.2f} {lr:>8.2f} {dh:>+7.2f}  {flag}")
    form = {} if multi else formation_rows(view, limits)
    for g in groups if multi else ():
        if not g.slot_error_m:
            continue
        lines.append("")
        follows = f", follows {g.follows}" if g.follows else ""
        title = (f"formation {g.id} (leader {g.leader_id if g.leader_id is not None else '?'}{follows}): "
                 "slot error / altitude error")
        lines.append(ansi_colour(title, g.id, fids) if ansi else title)
        for u, e_slot in sorted(g.slot_error_m.items()):
            e_alt = g.altitude_error_m.get(u)
            mark = " (reported)" if u in g.reported else ""
            lines.append(f"{u:>7} {e_slot:>8.2f} m " + (f"{e_alt:>+7.2f} m" if e_alt is not None else f"{'-':>7}  ")
                         + mark)
    if form:
        lines.append("")
        lines.append(f"formation {limits.formation.shape} spacing {limits.formation.spacing_m:g} m "
                     f"(leader {lid}): slot error / altitude error")
        for u, (e_slot, e_alt) in sorted(form.items()):
            lines.append(f"{u:>7} {e_slot:>8.2f} m {e_alt:>+7.2f} m")
    if view.obstacles:
        lines.append("")
        lines.append("obstacles: " + ", ".join(
            f"{o.oid} ({o.x_m:.0f}, {o.y_m:.0f}) r={o.radius_m:g}" for o in view.obstacles.values()))
    al = alerts(view, limits, now=now)
    lines.append("")
    lines.append("alerts: " + ("none" if not al else ""))
    lines.extend(f"  ! {a}" for a in al)
    text = "\n".join(lines) + "\n"
    return (CLEAR + text) if ansi else text


def _uav_line(row: StatusRow, *, slot: bool) -> str:
    ages = " ".join(f"{n}:{a:.2f}" for n, a in sorted(row.neighbour_ages_s.items())) or "-"
    alive = "?" if row.alive is None else ("yes" if row.alive else "NO")
    role = "leader" if slot and row.formation_leader_id == row.uav_id else row.role  # its formation's
    return (f"{row.uav_id:>3} {role or '-':<8} {alive:<5} {fmt_opt(row.x_m):>9} {fmt_opt(row.y_m):>9} "
            f"{fmt_opt(row.h_m):>7} {fmt_opt(row.heading_deg, '.0f'):>5} {fmt_opt(row.airspeed_mps):>5} "
            f"{fmt_opt(row.state_age_s, '.2f'):>5} {row.health or '-':<8} {row.mode or '-':<10} "
            + (f"{fmt_opt(row.slot_error_m, '.2f'):>6} " if slot else "") + ages)


async def watch(gs: GroundStation, *, rate_hz: float = 4.0, once: bool = False,
                out: TextIO | None = None, stop: asyncio.Event | None = None,
                status_period_s: float = 1.0) -> None:
    """Redraw at `rate_hz` (clamped to 2..5) until `stop`; `once`: wait (bounded) for the
    swarm's states and status, print one frame without ANSI codes, return."""
    out = out or sys.stdout
    stop = stop or asyncio.Event()
    if once:
        await gs.status(timeout_s=2.0)
        out.write(render_frame(gs.view, swarm=gs.swarm_id, limits=gs.limits, ansi=False))
        out.flush()
        return
    period = 1.0 / min(5.0, max(2.0, rate_hz))

    async def poll() -> None:
        while not stop.is_set():
            with contextlib.suppress(Exception):
                await gs.query_status(timeout_s=min(1.0, status_period_s))
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), status_period_s)

    poller = asyncio.create_task(poll())
    try:
        while not stop.is_set():
            out.write(render_frame(gs.view, swarm=gs.swarm_id, limits=gs.limits, ansi=out.isatty()))
            out.flush()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), period)
    finally:
        poller.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await poller
