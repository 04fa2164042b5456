"""`evaluation.formation_set_errors` follows the successions the agents fly (docs/formations.md,
"Degraded modes"): a formation's leader lost, the group's lead leader lost, a lost follower;
and a run without losses is measured bit for bit as before.

The harness steps the very AgentCore the agents fly; runs are shortened to 10 s or less (the shipped
two_triangles / three_triangles geometry, no commands: straight and level at 600 m, 56 m/s
north). Frame: local ENU (x east, y north, h up), metres; slots (along_m, right_m) in the
reference UAV's frame.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from onboard.core import horizontal as hz
from onboard.core.slots import slot_offset
from sim_bridge.harness import Harness, HarnessResult
from zenflock.config import FaultSpec, load_scenario
from zenflock.evaluation import Trajectories, formation_set_errors, structures_in_force

_T_EPS = 1e-6  # two sample times closer than this are the same instant (as in evaluation)
LOSS_S = 2.0
RUN_S = 10.0
SPACING_M = 10.0
ANCHOR_M = slot_offset(0, SPACING_M)  # the successor 5 / 2 flew slot 0 (right, 8.66 m behind)


def _fly(name: str, lost: int | None, duration_s: float = RUN_S) -> tuple[Harness, HarnessResult]:
    sc = load_scenario(name)
    faults = () if lost is None else (FaultSpec(kind="agent_lost", uav=lost, at_s=LOSS_S),)
    h = Harness(dataclasses.replace(sc, faults=faults, duration_s=duration_s, commands=()))
    return h, h.run()


def _errors(r: HarnessResult) -> dict[str, np.ndarray]:
    return formation_set_errors(r.truth, r.scenario.formation_set(), lost_at_s=r.lost_at_s,
                                structures=r.structures)


def _same_without_recorded_structures(r: HarnessResult, fe: dict[str, np.ndarray]) -> None:
    """The successions derived from lost_at_s alone (as `zenflock up` measures, with no
    cores to record them) give the figures measured with the harness' record, bit for bit."""
    up = formation_set_errors(r.truth, r.scenario.formation_set(), lost_at_s=r.lost_at_s)
    assert r.structures  # the harness recorded the succession
    for key in ("slot_error_m", "altitude_error_m"):
        np.testing.assert_array_equal(up[key], fe[key], strict=True)


def _slot_error(tr: Trajectories, k: int, uav: int, ref: int, slot_m: tuple[float, float]) -> float:
    """Horizontal distance (m) of uav from slot_m around ref at sample k, computed here."""
    sx, sy = hz.slot_position(tr.state(k, tr.index(ref)), slot_m)
    x, y = tr.pos_m[k, tr.index(uav), :2]
    return math.hypot(x - sx, y - sy)


def _col(fe: dict[str, np.ndarray], tr: Trajectories, uav: int, key: str = "slot_error_m") -> np.ndarray:
    return fe[key][:, tr.index(uav)]


@pytest.fixture(scope="module")
def b_leader_lost() -> tuple[Harness, HarnessResult]:
    return _fly("two_triangles", 4)


@pytest.fixture(scope="module")
def lead_leader_lost() -> tuple[Harness, HarnessResult]:
    return _fly("three_triangles", 1)


def test_a_following_formations_leader_lost_its_successor_and_follower_are_judged(b_leader_lost) -> None:
    # GIVEN two triangles; B's leader 4 loses its agent at 2 s
    h, r = b_leader_lost
    tr, fe = r.truth, _errors(r)
    after = tr.t_s >= LOSS_S - _T_EPS
    # THEN the set measured against is the one every agent flies: 5 leads B, anchored where it flew
    fs = structures_in_force(r.scenario.formation_set(), lost_at_s=r.lost_at_s, structures=r.structures)[-1][1]
    assert all(a.formations == fs for a in h.agents.values())
    b = fs.get("B")
    assert b.leader_id == 5 and b.follows == "A"
    _same_without_recorded_structures(r, fe)
    np.testing.assert_allclose(b.slot_m, (ANCHOR_M[0], 40.0 + ANCHOR_M[1]))  # (-8.66, 45)
    # the lost UAV is not judged from its loss on; 5 and 6 are, at every sample after it
    assert np.isnan(_col(fe, tr, 4)[after]).all()
    for u in (5, 6):
        assert np.isfinite(_col(fe, tr, u)[after]).all(), u
        assert np.isfinite(_col(fe, tr, u, "altitude_error_m")[after]).all(), u
    # 5 against its formation-level slot around A's leader (computed here); measured <= 0.29 m
    ks = np.flatnonzero(after)
    want5 = [_slot_error(tr, k, 5, 1, b.slot_m) for k in ks]
    np.testing.assert_allclose(_col(fe, tr, 5)[ks], want5, rtol=0, atol=1e-9)
    assert max(want5) < 1.0, max(want5)
    # 6 against the nearer slot of B's first rank around 5: 10 m off at the loss (it flew
    # 10 m left of 5), then it moves in: measured 0.68 m at 8 s, 0.16 m at 10 s
    want6 = [min(_slot_error(tr, k, 6, 5, slot_offset(j, SPACING_M)) for j in (0, 1)) for k in ks]
    np.testing.assert_allclose(_col(fe, tr, 6)[ks], want6, rtol=0, atol=1e-9)
    assert 9.0 < want6[0] < 11.0, want6[0]
    late = tr.t_s >= 8.0 - _T_EPS
    assert np.nanmax(_col(fe, tr, 6)[late]) < 2.0, np.nanmax(_col(fe, tr, 6)[late])
    # 6's altitude against its new leader's (d = 0)
    k = ks[-1]
    assert _col(fe, tr, 6, "altitude_error_m")[k] == pytest.approx(tr.pos_m[k, tr.index(6), 2]
                                                                    - tr.pos_m[k, tr.index(5), 2])


def test_the_lead_leader_lost_every_formation_is_judged_against_the_new_lead(lead_leader_lost) -> None:
    # GIVEN three triangles (B 40 m right of A, C 40 m left); A's leader 1, the group's lead, lost at 2 s
    h, r = lead_leader_lost
    tr, fe = r.truth, _errors(r)
    after = tr.t_s >= LOSS_S - _T_EPS
    ks = np.flatnonzero(after)
    fs = structures_in_force(r.scenario.formation_set(), lost_at_s=r.lost_at_s, structures=r.structures)[-1][1]
    assert all(a.formations == fs for a in h.agents.values())
    # THEN 4 leads the group (its own command: nothing to measure), A follows it led by 2
    assert fs.groups()[0][0] == "B" and fs.get("A").follows == "B" and fs.get("A").leader_id == 2
    _same_without_recorded_structures(r, fe)
    assert np.isnan(_col(fe, tr, 1)[after]).all() and np.isnan(_col(fe, tr, 4)[after]).all()
    # A's new leader 2 against its formation-level slot around 4: A's old place seen from B
    # (40 m left) moved by 2's start slot
    slot_a = fs.get("A").slot_m
    np.testing.assert_allclose(slot_a, (ANCHOR_M[0], ANCHOR_M[1] - 40.0))
    want2 = [_slot_error(tr, k, 2, 4, slot_a) for k in ks]
    np.testing.assert_allclose(_col(fe, tr, 2)[ks], want2, rtol=0, atol=1e-9)
    assert max(want2) < 1.0, max(want2)  # measured <= 0.48 m
    # C now follows 4 too: 80 m to its left
    np.testing.assert_allclose(fs.get("C").slot_m, (0.0, -80.0))
    np.testing.assert_allclose(_col(fe, tr, 7)[ks], [_slot_error(tr, k, 7, 4, (0.0, -80.0)) for k in ks],
                               rtol=0, atol=1e-9)
    # every follower against its own formation's reference: 3 around 2 (best of A's first
    # rank), 5 and 6 around 4, 8 and 9 around 7 (their start slots)
    np.testing.assert_allclose(
        _col(fe, tr, 3)[ks], [min(_slot_error(tr, k, 3, 2, slot_offset(j, SPACING_M)) for j in (0, 1)) for k in ks],
        rtol=0, atol=1e-9)
    for u, ref, j in ((5, 4, 0), (6, 4, 1), (8, 7, 0), (9, 7, 1)):
        np.testing.assert_allclose(_col(fe, tr, u)[ks], [_slot_error(tr, k, u, ref, slot_offset(j, SPACING_M))
                                                          for k in ks], rtol=0, atol=1e-9)
    for u in (2, 3, 5, 6, 7, 8, 9):
        assert np.isfinite(_col(fe, tr, u)[after]).all(), u
        assert np.isfinite(_col(fe, tr, u, "altitude_error_m")[after]).all(), u
    # 3 starts 10 m from its new slot and moves in (measured 0.55 m at 8 s, 0.02 m at 10 s);
    # the other formations kept their places (measured <= 0.55 m)
    late = tr.t_s >= 8.0 - _T_EPS
    assert _col(fe, tr, 3)[ks[0]] > 9.0
    assert np.nanmax(_col(fe, tr, 3)[late]) < 2.0
    others = [tr.index(u) for u in (5, 6, 7, 8, 9)]
    assert np.nanmax(fe["slot_error_m"][after][:, others]) < 1.5


def test_a_lost_follower_leaves_the_others_judged_in_the_slots_they_keep() -> None:
    # GIVEN two triangles; B's follower 5 (slot 0, right) lost at 2 s (the measure before
    # judged 6 in its start slot already: this holds the re-slot matching to that)
    h, r = _fly("two_triangles", 5, duration_s=6.0)
    tr, fe = r.truth, _errors(r)
    after = tr.t_s >= LOSS_S - _T_EPS
    ks = np.flatnonzero(after)
    # THEN B keeps its leader (the set is unchanged), 5 is not judged, 6 is, by the best
    # slot of B's first rank around 4 (it keeps its own, the left one: measured <= 0.24 m)
    assert all(a.formations == r.scenario.formation_set() for a in h.agents.values())
    assert np.isnan(_col(fe, tr, 5)[after]).all()
    got = _col(fe, tr, 6)[ks]
    assert np.isfinite(got).all()
    np.testing.assert_allclose(
        got, [min(_slot_error(tr, k, 6, 4, slot_offset(j, SPACING_M)) for j in (0, 1)) for k in ks], rtol=0, atol=1e-9)
    assert got.max() < 1.0, got.max()
    assert np.isfinite(_col(fe, tr, 4)[after]).all()  # B's leader still judged in its slot
    assert np.isfinite(_col(fe, tr, 6, "altitude_error_m")[after]).all()


def test_a_scripted_split_after_a_loss_keeps_the_succession() -> None:
    # GIVEN a split computed from the scenario's formations (as `scripted_structures` does
    # for `zenflock up`, not knowing that B's leader 4 was lost at 2 s)
    fs = load_scenario("two_triangles").formation_set()
    split = fs.split("A", [3], "C")
    segs = structures_in_force(fs, lost_at_s={4: 2.0}, structures=[(5.0, split)])
    # THEN the succession is applied to it as well: B led by 5, anchored, C split off A
    assert [(t, c) for t, _, c in segs] == [(-math.inf, "start"), (2.0, "loss"), (5.0, "structure")]
    last = segs[-1][1]
    assert last == split.with_leader("B", 5, anchor_m=ANCHOR_M)
    assert last.get("C").members == (3,) and last.get("B").leader_id == 5
    # and a set recorded from the cores after the loss (the succession itself) is no change
    recorded = segs[1][1]
    again = structures_in_force(fs, lost_at_s={4: 2.0}, structures=[(2.1, recorded)])
    assert [(t, c) for t, _, c in again] == [(-math.inf, "start"), (2.0, "loss")]


# ---------------------------------------------------------------- without losses: as before

def _formation_set_errors_before(tr: Trajectories, fs: Any, *, lost_at_s=None, structures=()) -> dict[str, np.ndarray]:
    """`formation_set_errors` as it was before it followed successions (commit 8c75fe0),
    copied verbatim: the reference the no-loss results must equal bit for bit."""
    from onboard.core.formations import law_terms

    slot_err = np.full((len(tr.t_s), len(tr.ids)), np.nan)
    alt_err = np.full((len(tr.t_s), len(tr.ids)), np.nan)
    lost = {int(u): float(t) for u, t in (lost_at_s or {}).items() if int(u) in tr.ids}
    segs = [(-math.inf, fs), *sorted(structures, key=lambda x: x[0])]
    for i, (t0, seg_fs) in enumerate(segs):
        t1 = segs[i + 1][0] if i + 1 < len(segs) else math.inf
        ks = [k for k in range(len(tr.t_s)) if t0 - _T_EPS <= float(tr.t_s[k]) < t1 - _T_EPS]
        for uid in tr.ids:
            terms = law_terms(seg_fs, uid)
            if terms is None:
                continue
            n, ref = tr.index(uid), tr.index(terms.leader_id)
            gone = min(lost.get(uid, math.inf), lost.get(terms.leader_id, math.inf))
            matched = i > 0 and terms.level == "follower"
            for k in ks:
                if float(tr.t_s[k]) >= gone - _T_EPS:
                    break
                leader = tr.state(k, ref)
                alt_err[k, n] = tr.pos_m[k, n, 2] - (leader.h_m + terms.d_m)
                if matched:
                    continue
                sx, sy = hz.slot_position(leader, terms.slot_m)
                slot_err[k, n] = math.hypot(tr.pos_m[k, n, 0] - sx, tr.pos_m[k, n, 1] - sy)
        if i > 0:
            for f in seg_fs.formations:
                fol = [u for u in f.followers if u in tr.ids]
                if not fol or f.leader_id not in tr.ids:
                    continue
                li, cols = tr.index(f.leader_id), [tr.index(u) for u in fol]
                for k in ks:
                    live = [c for c, u in zip(cols, fol, strict=True)
                            if float(tr.t_s[k]) < min(lost.get(u, math.inf), lost.get(f.leader_id, math.inf)) - _T_EPS]
                    if not live:
                        continue
                    leader = tr.state(k, li)
                    slots = [hz.slot_position(leader, slot_offset(j, f.spacing_m)) for j in range(len(live))]
                    cost = np.array([[math.hypot(tr.pos_m[k, c, 0] - sx, tr.pos_m[k, c, 1] - sy) for sx, sy in slots]
                                     for c in live])
                    rows, cs = linear_sum_assignment(cost)
                    for r, c in zip(rows, cs, strict=True):
                        slot_err[k, live[r]] = cost[r, c]
    return {"slot_error_m": slot_err, "altitude_error_m": alt_err}


def test_without_losses_the_errors_are_bit_identical_to_before() -> None:
    # GIVEN two triangles flown 3 s without a loss, measured as recorded and against a
    # split (6 leaves B at 1 s) and a merge back (2 s) laid over the same trajectories
    _, r = _fly("two_triangles", None, duration_s=3.0)
    fs = r.scenario.formation_set()
    split = fs.split("B", [6], "C")
    timelines = [r.structures, [(1.0, split), (2.0, split.merged("C", "B"))]]
    assert r.structures == [] and r.lost_at_s == {}
    measured = []
    for st in timelines:
        new = formation_set_errors(r.truth, fs, lost_at_s=r.lost_at_s, structures=st)
        old = _formation_set_errors_before(r.truth, fs, lost_at_s=r.lost_at_s, structures=st)
        # THEN every figure is the same to the last bit (NaN where it was NaN)
        for key in ("slot_error_m", "altitude_error_m"):
            np.testing.assert_array_equal(new[key], old[key], strict=True)
            assert new[key].tobytes() == old[key].tobytes(), key
        measured.append(int(np.isfinite(new["slot_error_m"]).sum()))
    # something was measured: everyone but the lead leader 1 as recorded; after the split
    # C's leader 6 leads its own formation (NaN) until the merge
    n_samples = len(r.truth.t_s)
    assert measured[0] == 5 * n_samples
    assert 4 * n_samples < measured[1] < 5 * n_samples


def test_a_succession_is_a_structure_event_and_the_summary_names_the_new_leader(b_leader_lost) -> None:
    """GIVEN B's leader 4 lost at 2 s (harness) THEN the summary's structure_events hold the
    succession (cause "succession", at the loss, re-formed within the run) and the
    per-formation figures name B's leader of the end, 5; a lost follower is no event; the
    launcher's way (losses alone, no recorded structures) gives the same events."""
    from zenflock.evaluation import structure_events

    _, r = b_leader_lost
    s = r.summary()
    ev = s["structure_events"]
    assert [(e["cause"], e["at_s"]) for e in ev] == [("succession", pytest.approx(LOSS_S, abs=0.05))], ev
    assert ev[0]["reform_s"] is not None and ev[0]["reform_s"] < RUN_S - LOSS_S
    assert s["formations"]["B"]["leader"] == 5, s["formations"]["B"]
    fe = _errors(r)
    assert structure_events(r.truth.t_s, fe["slot_error_m"], r.scenario.formation_set(),
                            lost_at_s=r.lost_at_s) == ev
    _, rf = _fly("two_triangles", 5, duration_s=4.0)
    assert rf.summary()["structure_events"] == []
