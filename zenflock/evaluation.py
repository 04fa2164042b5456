"""The measures every run reports (brief, "Measures every run reports"), from sampled
trajectories: separations, obstacle clearances, Theorem 1/2 margins, formation and
altitude-consensus errors, estimation error and consistency.

Frame: local ENU, metres, seconds. Pure numpy; no I/O. Inputs are arrays sampled on a
common time base: t (T,), ids (N,), pos (T, N, 3) as x, y, h, vel (T, N, 3).

Lost agents (scenario ``[[fault]] kind = "agent_lost"``): `lost_at_s` {uav: t} says from
which sample on a UAV is an airframe without its onboard computer (flying its autopilot's
failsafe hold). Such a UAV leaves the formation measures from the sample its agent was lost
on (`formation_errors`), and is measured as a hazard against every live UAV
(`lost_airframe_separations`). `Trajectories.leader_id` is the leader of the moment, so the
formation is judged around whoever leads at each sample (`leader_segments`), and
`judged_samples` leaves out the settling transient after the start and after every loss
or succession. Several formations: `formation_set_errors` measures every UAV against the
formations flown at each sample, the successions after each loss included
(`structures_in_force`, by the agents' own succession rule `formations.after_leader_loss`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from onboard.core import horizontal as hz
from onboard.core.slots import slot_offset
from onboard.core.types import KinematicState, Obstacle

#: Two sample times closer than this are the same instant (stamps are rounded to 1 us).
_T_EPS = 1e-6


@dataclass
class Trajectories:
    """Sampled trajectories of N UAVs (truth or estimates) and the leader id over time."""

    t_s: np.ndarray
    ids: list[int]
    pos_m: np.ndarray
    vel_mps: np.ndarray
    leader_id: np.ndarray  # (T,) who led at each sample
    obstacles: dict[str, list[Obstacle | None]] = field(default_factory=dict)  # per sample

    def index(self, uav_id: int) -> int:
        return self.ids.index(uav_id)

    def state(self, k: int, n: int) -> KinematicState:
        p, v = self.pos_m[k, n], self.vel_mps[k, n]
        return KinematicState(self.ids[n], float(self.t_s[k]), *map(float, p), *map(float, v))


def _sample_dt(t_s: np.ndarray) -> np.ndarray:
    """Seconds each sample stands for (the last one as long as the one before it)."""
    return np.diff(t_s, append=t_s[-1] if len(t_s) < 2 else 2 * t_s[-1] - t_s[-2])


def _pair_measures(d: np.ndarray, dt: np.ndarray, mask: np.ndarray, *, safe_radius_m: float,
                   safe_height_m: float, contact_radius_m: float) -> tuple[float, float, float, int]:
    """Of the relative positions d (T, 3) over the samples in mask: min 3D distance, min
    vertical gap while within 2r horizontally, seconds with both cylinders overlapping,
    contact episodes (inf, inf, 0, 0 over no samples)."""
    d3 = np.linalg.norm(d, axis=1)
    dh = np.abs(d[:, 2])
    dl = np.linalg.norm(d[:, :2], axis=1)
    horiz = (dl < 2 * safe_radius_m) & mask
    both = horiz & (dh <= safe_height_m)
    contact = (d3 < contact_radius_m) & mask
    episodes = int(np.count_nonzero(contact[1:] & ~contact[:-1]) + (1 if contact[0] else 0)) if len(contact) else 0
    return (float(d3[mask].min()) if mask.any() else math.inf,
            float(dh[horiz].min()) if horiz.any() else math.inf,
            float(dt[both].sum()),
            episodes)


def pair_separations(tr: Trajectories, *, safe_radius_m: float, safe_height_m: float,
                     contact_radius_m: float) -> dict[str, dict[str, float]]:
    """Per pair "i-j": min 3D distance, min vertical gap while the cylinders overlap
    horizontally (< 2r), time (s) with both cylinders overlapping, and contact episodes
    (3D distance below the contact radius)."""
    out: dict[str, dict[str, float]] = {}
    dt = _sample_dt(tr.t_s)
    every = np.ones(len(tr.t_s), dtype=bool)
    n = len(tr.ids)
    for a in range(n):
        for b in range(a + 1, n):
            dmin, gap, overlap, episodes = _pair_measures(
                tr.pos_m[:, a] - tr.pos_m[:, b], dt, every, safe_radius_m=safe_radius_m,
                safe_height_m=safe_height_m, contact_radius_m=contact_radius_m)
            out[f"{tr.ids[a]}-{tr.ids[b]}"] = {
                "min_distance_m": dmin,
                "min_vertical_gap_overlapping_m": gap,
                "overlap_time_s": overlap,
                "contacts": episodes,
            }
    return out


def lost_airframe_separations(tr: Trajectories, lost_at_s: Mapping[int, float] | None, *, safe_radius_m: float,
                              safe_height_m: float, contact_radius_m: float) -> dict[str, dict[str, Any]]:
    """The hazard a lost airframe was to the live UAVs: for every lost UAV L (str key),
    against every UAV j while j's agent is live, over the samples from L's loss on (the
    sample of the loss included, j's own loss sample and after excluded):

    ``lost_at_s``; ``min_distance_m`` (3D); ``min_vertical_gap_overlapping_m`` (vertical
    gap while within 2r horizontally); ``overlap_s`` (seconds with both safe-region
    cylinders overlapping); ``contacts`` (episodes of 3D distance below the contact
    radius); and ``per_pair`` {str(j): the same four measures} (a UAV never live while L
    was lost has no row). A loss after the last sample gives inf/0 (no samples)."""
    lost = {int(u): float(t) for u, t in (lost_at_s or {}).items() if int(u) in tr.ids}
    dt = _sample_dt(tr.t_s)
    out: dict[str, dict[str, Any]] = {}
    for uid, t_lost in sorted(lost.items()):
        a = tr.index(uid)
        since = tr.t_s >= t_lost - _T_EPS
        per_pair: dict[str, dict[str, float]] = {}
        for b, other in enumerate(tr.ids):
            if other == uid:
                continue
            mask = since & (tr.t_s < lost.get(other, math.inf) - _T_EPS)
            if not mask.any():  # never live while this one was lost
                continue
            dmin, gap, overlap, episodes = _pair_measures(
                tr.pos_m[:, b] - tr.pos_m[:, a], dt, mask, safe_radius_m=safe_radius_m,
                safe_height_m=safe_height_m, contact_radius_m=contact_radius_m)
            per_pair[str(other)] = {"min_distance_m": dmin, "min_vertical_gap_overlapping_m": gap,
                                    "overlap_s": overlap, "contacts": episodes}
        rows = per_pair.values()
        out[str(uid)] = {
            "lost_at_s": t_lost,
            "min_distance_m": min((p["min_distance_m"] for p in rows), default=math.inf),
            "min_vertical_gap_overlapping_m": min((p["min_vertical_gap_overlapping_m"] for p in rows),
                                                  default=math.inf),
            "overlap_s": float(sum(p["overlap_s"] for p in rows)),
            "contacts": int(sum(p["contacts"] for p in rows)),
            "per_pair": per_pair,
        }
    return out


def lost_airframe_failures(lost_airframes: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """Safety failures of `lost_airframe_separations`' result: every live UAV whose safe
    region overlapped a lost airframe's ("safe regions of UAV 3 and lost airframe 2
    overlapped 0.40 s"). Contacts are counted by `pair_separations` as for any pair."""
    out = []
    for lost_id, rec in lost_airframes.items():
        for other, p in rec["per_pair"].items():
            if p["overlap_s"] > 0.0:
                out.append(f"safe regions of UAV {other} and lost airframe {lost_id} overlapped {p['overlap_s']:.2f} s")
    return out


def obstacle_clearances(tr: Trajectories) -> dict[str, dict[str, float]]:
    """Per UAV, per obstacle: min horizontal distance (m) to the obstacle's surface while
    their heights overlap (inf when they never do); negative = inside the obstacle."""
    out: dict[str, dict[str, float]] = {}
    for n, uid in enumerate(tr.ids):
        per: dict[str, float] = {}
        for oid, series in tr.obstacles.items():
            best = math.inf
            for k, ob in enumerate(series):
                if ob is None:
                    continue
                x, y, h = tr.pos_m[k, n]
                if ob.base_m <= h <= ob.top_m:
                    best = min(best, math.hypot(x - ob.x_m, y - ob.y_m) - ob.radius_m)
            per[oid] = best
        out[str(uid)] = per
    return out


def formation_errors(tr: Trajectories, *, shape: str, spacing_m: float,
                     altitude_offsets_m: dict | None = None,
                     lost_at_s: Mapping[int, float] | None = None,
                     spare_slots_per_loss: int = 1) -> dict[str, np.ndarray]:
    """Slot error (m, horizontal) and altitude consensus error (m) of every follower over
    time, in the frame of the leader of each sample (`tr.leader_id`; NaN while the UAV
    leads).

    Until the first loss or succession (`formation_events`), followers are slotted by
    sorted ids (`hz.slot_offsets`), as the agents start. From that sample on, the followers
    are the live UAVs other than the leader of the moment (a UAV in `lost_at_s` is left out
    from the sample its agent was lost on: NaN), and the slot error is that of the best
    matching of the m live followers onto m of the first m + n_lost canonical slots
    (`onboard.core.slots.slot_offset`; n_lost = UAVs lost at the sample), the matching of
    least summed distance (`scipy.optimize.linear_sum_assignment`): after a loss the
    agents re-slot by least travel and may leave a slot that a lost airframe blocks open
    (`onboard.core.slots`), so no fixed slot of theirs can be assumed. While the leader of
    the moment is itself lost (the succession not yet announced), no slot is defined:
    NaN. The altitude error is against the leader of the moment plus the desired offset.

    spare_slots_per_loss: canonical slots offered per lost UAV beyond the m (1: the lost
    follower's own slot may stay empty). Agents that also block a neighbouring slot a lost
    airframe is predicted near, and keep the hole after the block is released, fly further
    back than that; 2 offers one more slot per loss."""
    offsets = altitude_offsets_m or {}
    slot_err = np.full((len(tr.t_s), len(tr.ids)), np.nan)
    alt_err = np.full((len(tr.t_s), len(tr.ids)), np.nan)
    lost = {int(u): float(t) for u, t in (lost_at_s or {}).items() if int(u) in tr.ids}
    events = formation_events(tr, lost)
    first_event = events[0] if events else math.inf
    for k in range(len(tr.t_s)):
        lid = int(tr.leader_id[k])
        if lid not in tr.ids:
            continue
        t = float(tr.t_s[k])
        if t >= first_event - _T_EPS:
            _matched_errors(tr, k, lid, lost, shape=shape, spacing_m=spacing_m, offsets=offsets,
                            spare=spare_slots_per_loss, slot_err=slot_err, alt_err=alt_err)
            continue
        li = tr.index(lid)
        leader = tr.state(k, li)
        followers = [u for u in tr.ids if u != lid]
        slots = hz.slot_offsets(followers, shape=shape, spacing_m=spacing_m)
        for u in followers:
            n = tr.index(u)
            sx, sy = hz.slot_position(leader, slots[u])
            slot_err[k, n] = math.hypot(tr.pos_m[k, n, 0] - sx, tr.pos_m[k, n, 1] - sy)
            d = float(offsets.get(u, offsets.get(str(u), 0.0)))
            alt_err[k, n] = tr.pos_m[k, n, 2] - (leader.h_m + d)
    return {"slot_error_m": slot_err, "altitude_error_m": alt_err}


def structures_in_force(fs: Any, *, lost_at_s: Mapping[int, float] | None = None,
                        structures: Sequence[tuple[float, Any]] = ()) -> list[tuple[float, Any, str]]:
    """The formations flown over a run: [(from_s, FormationSet, cause), ...], the first
    (-inf, fs, "start"), then one entry per change in time order. cause "loss": a loss of
    `lost_at_s` {uav: t_s}, as `formations.after_leader_loss` of the set in force (a lost follower
    too: its formation re-slots, the set stays); "structure": a given (from_s, FormationSet)
    of `structures` (a split or merge), which replaces the set in force. Merged in time
    order, a loss before a structure given at the same time (the harness applies faults
    before commands within a tick); losses at the same time in `lost_at_s`'s order (the
    harness' `lost_at_s` is in the order the agents saw them).

    A structure given after a loss is what the agents fly when it was recorded from them
    (`HarnessResult.structures`, which holds the successions too): a given set equal to the
    set in force after a loss is no change and is left out. A structure computed without
    the losses (`scripted_structures`, `zenflock up`) may still name a lost UAV as a leader:
    the losses so far are then applied to it again, in order (`formations.after_leader_loss`, the
    anchor from that set; where the agents applied the split to the succeeded set it can
    differ). A set the recorded cores flew is unchanged by that (a UAV no longer leading
    changes nothing)."""
    from onboard.core.formations import after_leader_loss

    lost = [(float(t), int(u)) for u, t in (lost_at_s or {}).items()]
    losses = sorted(lost, key=lambda e: e[0])  # stable: ties keep lost_at_s' order
    given = sorted(structures, key=lambda x: x[0])
    out: list[tuple[float, Any, str]] = [(-math.inf, fs, "start")]
    cur, seen, derived = fs, [], False
    i = j = 0
    while i < len(losses) or j < len(given):
        if j >= len(given) or (i < len(losses) and losses[i][0] <= float(given[j][0]) + _T_EPS):
            t, uid = losses[i]
            i += 1
            seen.append(uid)
            cur, derived = after_leader_loss(cur, uid, lost=set(seen)), True
            out.append((t, cur, "loss"))
            continue
        t, st = float(given[j][0]), given[j][1]
        j += 1
        if derived and st == cur:
            continue  # the cores' own record of a succession already applied
        for k, uid in enumerate(seen):
            st = after_leader_loss(st, uid, lost=set(seen[: k + 1]))
        cur, derived = st, False
        out.append((t, cur, "structure"))
    return out


def formation_set_errors(tr: Trajectories, fs: Any, *,
                         lost_at_s: Mapping[int, float] | None = None,
                         structures: Sequence[tuple[float, Any]] = ()) -> dict[str, np.ndarray]:
    """Slot error (m, horizontal, local ENU) and altitude error (m, up) of every UAV of a
    multi-formation swarm over time (`onboard.core.formations`), each sample against the
    formations flown then (`structures_in_force`: `fs` at the start, each loss of
    `lost_at_s` {uav: t_s} and each given (from_s, FormationSet) of `structures`, a split
    or a merge, from its time on).

    Against the set in force (`law_terms`; slots (along_m, right_m) in the reference UAV's
    frame, its heading degrees clockwise from north, `horizontal.slot_position`): a
    following formation's leader against its formation-level slot around the lead
    leader and the lead leader's altitude plus D_F; a follower against its slot around its
    own formation's leader (the start assignment, followers by ascending id) and that
    leader's altitude plus d_i. After a change inside a formation the agents re-slot its
    followers by least travel (`onboard.core.slots`), so no fixed slot of theirs can be
    assumed: from a given structure on (every formation), or from a loss of one of its
    followers (the lost leader of a succession is a follower of the new set), its live
    followers are measured by the best matching (least summed distance,
    `scipy.optimize.linear_sum_assignment`) onto its canonical slots (`slot_offset`): the
    first m (m live followers) after a split or merge; after a loss the first m + n_lost
    completed to a full rank (a lost follower's slot may stay a hole, and a half rank's
    follower takes the side of least travel).

    So a formation's leader lost: its successor flies the formation's slot (anchored where
    its start slot was, `formations.after_leader_loss`), measured against it, or NaN when its
    formation now leads the group; its followers around it. The group's lead leader lost:
    every other formation of the group against the new lead formation. NaN only where
    there is nothing to measure: lead leaders, a UAV from the sample its agent was lost on,
    a UAV while its reference UAV is lost (a formation with no live member to lead it).

    Where this may differ from what the agents fly: the successor and the order of
    simultaneous losses are those of lost_at_s (an agent that saw a loss late, or two
    losses in another order, may have chosen another; the harness' are the cores'); the
    anchor is the successor's start slot, as the core takes it, not where it really flew at
    the loss (off its slot while settling or turning, or re-slotted by an earlier loss in
    its formation): the difference shows as the new leader's error, as it does in flight;
    slots blocked by a lost airframe (`AgentCore._update_blocks`) are not modelled beyond
    the spare slots above. Without losses the result is that of the set in force alone
    (the start set, then the given structures) as before."""
    from onboard.core.formations import law_terms

    slot_err = np.full((len(tr.t_s), len(tr.ids)), np.nan)
    alt_err = np.full((len(tr.t_s), len(tr.ids)), np.nan)
    lost = {int(u): float(t) for u, t in (lost_at_s or {}).items() if int(u) in tr.ids}
    segs = structures_in_force(fs, lost_at_s=lost, structures=structures)
    restructured = False  # a given structure took effect: every formation re-slotted
    for i, (t0, seg_fs, cause) in enumerate(segs):
        restructured = restructured or cause == "structure"
        t1 = segs[i + 1][0] if i + 1 < len(segs) else math.inf
        ks = [k for k in range(len(tr.t_s)) if t0 - _T_EPS <= float(tr.t_s[k]) < t1 - _T_EPS]
        # formations whose followers re-slotted: all after a split or merge, else those
        # with a follower lost by now
        reslotted = {f.id for f in seg_fs.formations
                     if restructured or any(lost.get(u, math.inf) <= t0 + _T_EPS for u in f.followers)}
        for uid in tr.ids:
            if uid not in seg_fs.uav_ids:
                continue
            terms = law_terms(seg_fs, uid)
            if terms is None:
                continue
            n, ref = tr.index(uid), tr.index(terms.leader_id)
            gone = min(lost.get(uid, math.inf), lost.get(terms.leader_id, math.inf))
            matched = terms.level == "follower" and seg_fs.formation_of(uid).id in reslotted  # see below
            for k in ks:
                if float(tr.t_s[k]) >= gone - _T_EPS:
                    break
                leader = tr.state(k, ref)
                alt_err[k, n] = tr.pos_m[k, n, 2] - (leader.h_m + terms.d_m)
                if matched:
                    continue
                sx, sy = hz.slot_position(leader, terms.slot_m)
                slot_err[k, n] = math.hypot(tr.pos_m[k, n, 0] - sx, tr.pos_m[k, n, 1] - sy)
        for f in seg_fs.formations:
            if f.id not in reslotted:
                continue
            # the best matching of the live followers onto the formation's canonical slots
            fol = [u for u in f.followers if u in tr.ids]
            if not fol or f.leader_id not in tr.ids:
                continue
            li, cols = tr.index(f.leader_id), [tr.index(u) for u in fol]
            for k in ks:
                t = float(tr.t_s[k])
                live = [c for c, u in zip(cols, fol, strict=True)
                        if t < min(lost.get(u, math.inf), lost.get(f.leader_id, math.inf)) - _T_EPS]
                if not live:
                    continue
                n_lost = sum(1 for u in fol if t >= lost.get(u, math.inf) - _T_EPS)
                n_slots = len(live) if n_lost == 0 else 2 * math.ceil((len(live) + n_lost) / 2)
                leader = tr.state(k, li)
                slots = [hz.slot_position(leader, slot_offset(j, f.spacing_m)) for j in range(n_slots)]
                cost = np.array([[math.hypot(tr.pos_m[k, c, 0] - sx, tr.pos_m[k, c, 1] - sy) for sx, sy in slots]
                                 for c in live])
                rows, cs = linear_sum_assignment(cost)
                for r, c in zip(rows, cs, strict=True):
                    slot_err[k, live[r]] = cost[r, c]
    return {"slot_error_m": slot_err, "altitude_error_m": alt_err}


def scripted_structures(sc: Any) -> list[tuple[float, Any]]:
    """(at_s, FormationSet) after each scripted split or merge of scenario sc, applied in
    order to its formations (`FormationSet.split` / `merged`): what the agents fly if every
    one of them took the command (one that does not fit is left out here as the agents
    refuse it). The timeline a run report measures against when it has no agent cores to
    ask (`zenflock up`); the harness records the cores' own (`HarnessResult.structures`)."""
    from onboard.core.formations import FormationError

    fs = sc.formation_set()
    out: list[tuple[float, Any]] = []
    for c in sorted(sc.commands, key=lambda c: c.at_s):
        m = c.message
        if c.kind != "swarm" or m.action not in ("split", "merge"):
            continue
        try:
            fs = (fs.split(m.formation, m.members, m.new_formation, leader=m.leader) if m.action == "split"
                  else fs.merged(m.formation, m.into))
        except FormationError:
            continue
        out.append((float(c.at_s), fs))
    return out


def reform_times(t_s: np.ndarray, slot_err: np.ndarray, events_s: Sequence[float], *,
                 threshold_m: float = 2.0, hold_s: float = 3.0) -> list[dict[str, float | None]]:
    """Time (s) each event (a split, a merge) took to re-form: from the event to the first
    sample from which every UAV's slot error (m, NaN ignored) stays <= threshold_m for
    hold_s (or up to the next event or the end); None if it never did."""
    out: list[dict[str, float | None]] = []
    worst = np.where(np.isfinite(slot_err), slot_err, 0.0).max(axis=1) if slot_err.size else np.zeros(len(t_s))
    evs = sorted(events_s)
    for i, e in enumerate(evs):
        end = evs[i + 1] if i + 1 < len(evs) else math.inf
        idx = [k for k in range(len(t_s)) if e - _T_EPS <= t_s[k] < end - _T_EPS]
        found = None
        for j, k in enumerate(idx):
            if worst[k] > threshold_m:
                continue
            stay = [m for m in idx[j:] if t_s[m] < t_s[k] + hold_s]
            if all(worst[m] <= threshold_m for m in stay) and (t_s[idx[-1]] >= t_s[k] + hold_s - _T_EPS
                                                                or end == math.inf or stay == idx[j:]):
                found = float(t_s[k] - e)
                break
        out.append({"at_s": float(e), "reform_s": found})
    return out


def structure_events(t_s: np.ndarray, slot_err: np.ndarray, fs: Any, *,
                     lost_at_s: Mapping[int, float] | None = None,
                     structures: Sequence[tuple[float, Any]] = ()) -> list[dict[str, Any]]:
    """Each change of the formations flown (`structures_in_force`) with how long the
    formations took to re-form after it (`reform_times`, s): {"at_s", "reform_s",
    "cause": "split/merge" | "succession", "formations": the ids in force after it}. A
    split or merge is a given structure; a succession a formation leader's loss that changed
    the set (a lost follower changes none and is no event here). The harness's recorded
    structures (which hold the successions too) and `zenflock up`'s scripted ones give the
    same events."""
    changes: list[tuple[float, Any, str]] = []
    prev = fs
    for t, st, cause in structures_in_force(fs, lost_at_s=lost_at_s, structures=structures)[1:]:
        if cause == "loss" and st is prev:
            continue
        changes.append((t, st, "split/merge" if cause == "structure" else "succession"))
        prev = st
    times = reform_times(t_s, slot_err, [t for t, _, _ in changes])
    return [{**r, "cause": cause, "formations": sorted(f.id for f in st.formations)}
            for r, (_, st, cause) in zip(times, changes, strict=True)]


def final_formations(fs: Any, *, lost_at_s: Mapping[int, float] | None = None,
                     structures: Sequence[tuple[float, Any]] = ()) -> Any:
    """The formations in force at the end of a run (`structures_in_force`'s last)."""
    return structures_in_force(fs, lost_at_s=lost_at_s, structures=structures)[-1][1]


def formation_summaries(tr: Trajectories, fs: Any, fe: Mapping[str, np.ndarray], settled: np.ndarray,
                        pairs: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """Per formation of a multi-formation swarm: its leader, members, what it follows, the
    largest and RMS slot error and the largest altitude error of its UAVs over the `settled`
    samples (its followers', and its leader's formation-level slot if it follows), and the
    smallest 3D distance inside it; beside them the smallest distance between two UAVs
    of different formations."""
    out: dict[str, Any] = {}
    of = {u: fs.formation_of(u).id for u in tr.ids}

    def mins(same: bool, fid: str | None = None) -> float:
        ds = [p["min_distance_m"] for key, p in pairs.items()
              for a, b in [map(int, key.split("-"))]
              if (of[a] == of[b]) == same and (fid is None or of[a] == fid)]
        return min(ds, default=math.inf)

    for f in fs.formations:
        cols = [tr.index(u) for u in f.members if u in tr.ids]
        slot = fe["slot_error_m"][settled][:, cols]
        alt = fe["altitude_error_m"][settled][:, cols]
        ok = np.isfinite(slot).any()
        out[f.id] = {
            "leader": f.leader_id, "members": list(f.members), "follows": f.follows,
            "max_formation_error_m": float(np.nanmax(slot)) if ok else None,
            "rms_formation_error_m": float(np.sqrt(np.nanmean(slot**2))) if ok else None,
            "max_altitude_error_m": float(np.nanmax(np.abs(alt))) if np.isfinite(alt).any() else None,
            "min_distance_inside_m": mins(True, f.id),
        }
    return {"formations": out, "min_distance_between_formations_m": mins(False),
            "min_distance_inside_formations_m": mins(True)}


def _matched_errors(tr: Trajectories, k: int, lid: int, lost: Mapping[int, float], *, shape: str,
                    spacing_m: float, offsets: Mapping, spare: int, slot_err: np.ndarray,
                    alt_err: np.ndarray) -> None:
    """Sample k of `formation_errors` after a loss or succession (see there)."""
    if shape not in ("triangle", "v"):
        raise ValueError(f"unknown formation shape {shape!r}")
    t = float(tr.t_s[k])
    gone = {u for u, tl in lost.items() if t >= tl - _T_EPS}
    if lid in gone:
        return
    leader = tr.state(k, tr.index(lid))
    followers = [u for u in tr.ids if u != lid and u not in gone]
    if not followers:
        return
    n_slots = len(followers) + max(0, spare) * len(gone)
    slots = [hz.slot_position(leader, slot_offset(j, spacing_m)) for j in range(n_slots)]
    rows = [tr.index(u) for u in followers]
    cost = np.array([[math.hypot(tr.pos_m[k, n, 0] - sx, tr.pos_m[k, n, 1] - sy) for sx, sy in slots]
                     for n in rows])
    r_idx, c_idx = linear_sum_assignment(cost)
    for r, c in zip(r_idx, c_idx, strict=True):
        slot_err[k, rows[r]] = cost[r, c]
    for u, n in zip(followers, rows, strict=True):
        d = float(offsets.get(u, offsets.get(str(u), 0.0)))
        alt_err[k, n] = tr.pos_m[k, n, 2] - (leader.h_m + d)


def leader_segments(t_s: np.ndarray, leader_id: np.ndarray) -> list[dict[str, Any]]:
    """Who led when: [{"from_s": t, "uav": id}, ...], one entry per change of `leader_id`
    over the samples (the first from the first sample)."""
    out: list[dict[str, Any]] = []
    for t, lid in zip(t_s, leader_id, strict=True):
        if not out or out[-1]["uav"] != int(lid):
            out.append({"from_s": float(t), "uav": int(lid)})
    return out


def formation_events(tr: Trajectories, lost_at_s: Mapping[int, float] | None = None) -> list[float]:
    """Sorted times (s) at which the formation has to re-form: every loss in lost_at_s
    (within the samples) and every change of the leader of the moment."""
    t_end = float(tr.t_s[-1]) if len(tr.t_s) else -math.inf
    ev = {float(t) for u, t in (lost_at_s or {}).items() if int(u) in tr.ids and float(t) <= t_end + _T_EPS}
    ev |= {s["from_s"] for s in leader_segments(tr.t_s, tr.leader_id)[1:]}
    return sorted(ev)


def judged_samples(t_s: np.ndarray, *, settle_time_s: float, events_s: Sequence[float] = ()) -> np.ndarray:
    """Samples on which the formation error is judged: settle_time_s after the start, and
    settle_time_s after the last loss or succession event before the sample (each event
    opens a new settling window [e, e + settle_time_s) that is not judged)."""
    ok = t_s >= settle_time_s
    for e in events_s:
        ok &= ~((t_s >= e - _T_EPS) & (t_s < e + settle_time_s))
    return ok


def safety_failures(summary: Mapping[str, Any], *, expect: Any, max_formation_error_m: float) -> list[str]:
    """The safety verdict of a run's summary (empty = passed): contacts (when the scenario
    expects none), minimum separation and obstacle clearance against `expect`, the formation
    error after settling against expect's or the safety limit, and every safe-region
    overlap with a lost airframe (`lost_airframe_failures`)."""
    failures = []
    if summary["contacts"] > 0 and expect.no_contact:
        failures.append(f"{summary['contacts']} contact(s) between UAVs")
    e = expect
    if e.min_separation_m is not None and summary["min_distance_m"] < e.min_separation_m:
        failures.append(f"min distance {summary['min_distance_m']:.2f} m < {e.min_separation_m} m")
    if e.min_obstacle_clearance_m is not None and summary["min_obstacle_clearance_m"] < e.min_obstacle_clearance_m:
        failures.append(f"obstacle clearance {summary['min_obstacle_clearance_m']:.2f} m < {e.min_obstacle_clearance_m} m")
    limit = e.max_formation_error_m if e.max_formation_error_m is not None else max_formation_error_m
    if summary["max_formation_error_m"] is not None and summary["max_formation_error_m"] > limit:
        failures.append(f"formation error {summary['max_formation_error_m']:.2f} m > {limit} m")
    failures += lost_airframe_failures(summary.get("lost_airframes") or {})
    return failures


def estimation_errors(truth: Trajectories, est_pos: np.ndarray, est_vel: np.ndarray,
                      cov_diag: np.ndarray | None = None) -> dict[str, dict[str, float]]:
    """RMS position/altitude/velocity error of every agent's estimate against truth and,
    given the covariance diagonal (T, N, >= 6), the mean NEES of the 6 kinematic states
    with a diagonal approximation of P."""
    out: dict[str, dict[str, float]] = {}
    for n, uid in enumerate(truth.ids):
        ep = est_pos[:, n] - truth.pos_m[:, n]
        ev = est_vel[:, n] - truth.vel_mps[:, n]
        row = {
            "rms_horizontal_m": float(np.sqrt(np.mean(np.sum(ep[:, :2] ** 2, axis=1)))),
            "rms_altitude_m": float(np.sqrt(np.mean(ep[:, 2] ** 2))),
            "rms_velocity_mps": float(np.sqrt(np.mean(np.sum(ev**2, axis=1)))),
        }
        if cov_diag is not None:
            e = np.concatenate([ep, ev], axis=1)
            var = np.maximum(cov_diag[:, n, :6], 1e-12)
            row["mean_nees_diag"] = float(np.mean(np.sum(e * e / var, axis=1)))
        out[str(uid)] = row
    return out
