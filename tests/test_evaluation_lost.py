"""The run measures with lost agents (zenflock.evaluation), on constructed trajectories:
the formation error of the live followers around the leader of the moment (best matching
onto canonical slots), the separations of every lost airframe from the live UAVs, the
settling windows after losses and successions, and the harness's summary of them.

Frame: local ENU metres (x east, y north, h up); every formation here flies north
(heading 0), so a slot (along, right) of the leader's frame is (x, y) = (right, along).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.core import horizontal as hz
from onboard.core.slots import slot_offset
from sim_bridge.harness import HarnessResult
from zenflock.config import Expectations, load_scenario
from zenflock.evaluation import (
    Trajectories,
    formation_errors,
    formation_events,
    judged_samples,
    leader_segments,
    lost_airframe_failures,
    lost_airframe_separations,
    pair_separations,
    safety_failures,
)

V = 56.0  # m/s, north
SPACING = 10.0
R, DH, CONTACT = 3.5, 3.0, 1.0  # safe radius, safe height, contact radius (m)


def formation_track(t_s: np.ndarray, offsets: dict[int, tuple[float, float, float]]) -> np.ndarray:
    """(T, N, 3) positions of UAVs flying north at V, each at a fixed (x, y, h) offset
    from a reference point at (0, V t, 600)."""
    pos = np.zeros((len(t_s), len(offsets), 3))
    for n, (dx, dy, h) in enumerate(offsets.values()):
        pos[:, n, 0] = dx
        pos[:, n, 1] = V * t_s + dy
        pos[:, n, 2] = h
    return pos


def trajectories(t_s: np.ndarray, pos: np.ndarray, ids: list[int], leader: np.ndarray | int) -> Trajectories:
    vel = np.zeros_like(pos)
    vel[:, :, 1] = V
    lead = np.full(len(t_s), leader) if np.isscalar(leader) else np.asarray(leader)
    return Trajectories(t_s=t_s, ids=ids, pos_m=pos, vel_mps=vel, leader_id=lead)


def slot_xy(k: int) -> tuple[float, float]:
    """(x, y) of canonical slot k relative to a leader flying north."""
    along, right = slot_offset(k, SPACING)
    return right, along


def old_formation_errors(tr: Trajectories, *, shape: str, spacing_m: float, altitude_offsets_m=None):
    """formation_errors as it was before lost agents (the reference it must still equal)."""
    offsets = altitude_offsets_m or {}
    slot_err = np.full((len(tr.t_s), len(tr.ids)), np.nan)
    alt_err = np.full((len(tr.t_s), len(tr.ids)), np.nan)
    for k in range(len(tr.t_s)):
        lid = int(tr.leader_id[k])
        if lid not in tr.ids:
            continue
        leader = tr.state(k, tr.index(lid))
        followers = [u for u in tr.ids if u != lid]
        slots = hz.slot_offsets(followers, shape=shape, spacing_m=spacing_m)
        for u in followers:
            n = tr.index(u)
            sx, sy = hz.slot_position(leader, slots[u])
            slot_err[k, n] = math.hypot(tr.pos_m[k, n, 0] - sx, tr.pos_m[k, n, 1] - sy)
            d = float(offsets.get(u, offsets.get(str(u), 0.0)))
            alt_err[k, n] = tr.pos_m[k, n, 2] - (leader.h_m + d)
    return {"slot_error_m": slot_err, "altitude_error_m": alt_err}


def noisy_v(n_followers: int, *, seed: int, samples: int = 60) -> Trajectories:
    """A V (leader 1 + followers 2..) flying north with random position noise (m)."""
    rng = np.random.default_rng(seed)
    t = np.arange(samples) * 0.1
    offs = {1: (0.0, 0.0, 600.0)} | {u: (*slot_xy(u - 2), 600.0) for u in range(2, n_followers + 2)}
    pos = formation_track(t, offs) + rng.normal(0.0, 1.5, size=(samples, n_followers + 1, 3))
    tr = trajectories(t, pos, list(offs), 1)
    tr.vel_mps += rng.normal(0.0, 2.0, size=tr.vel_mps.shape)  # headings off north a little
    return tr


# ---------------------------------------------------------------------- no loss: unchanged


@pytest.mark.parametrize("n_followers", [2, 4, 9])
def test_without_losses_or_successions_formation_errors_are_exactly_as_before(n_followers: int) -> None:
    """GIVEN noisy V formations (3, 5, 10 UAVs), no lost agent, one leader throughout
    WHEN formation_errors runs with lost_at_s None or {}
    THEN slot and altitude errors equal the former computation bit for bit."""
    tr = noisy_v(n_followers, seed=n_followers)
    shape = "triangle" if n_followers == 2 else "v"
    offsets = {3: 1.0}
    ref = old_formation_errors(tr, shape=shape, spacing_m=SPACING, altitude_offsets_m=offsets)
    for lost in (None, {}):
        got = formation_errors(tr, shape=shape, spacing_m=SPACING, altitude_offsets_m=offsets, lost_at_s=lost)
        for key in ("slot_error_m", "altitude_error_m"):
            np.testing.assert_array_equal(got[key], ref[key])


def test_pair_separations_are_exactly_as_before() -> None:
    """GIVEN noisy trajectories WHEN pair_separations runs THEN every figure equals the
    former per-pair computation (it now shares its kernel with the lost-airframe one)."""
    tr = noisy_v(4, seed=11, samples=200)
    tr.pos_m[50:60, 1] = tr.pos_m[50:60, 0] + np.array([0.3, 0.0, 0.5])  # 2 close by 1
    got = pair_separations(tr, safe_radius_m=R, safe_height_m=DH, contact_radius_m=CONTACT)
    dt = np.diff(tr.t_s, append=2 * tr.t_s[-1] - tr.t_s[-2])
    for a in range(len(tr.ids)):
        for b in range(a + 1, len(tr.ids)):
            d = tr.pos_m[:, a] - tr.pos_m[:, b]
            d3, dh, dl = np.linalg.norm(d, axis=1), np.abs(d[:, 2]), np.linalg.norm(d[:, :2], axis=1)
            horiz = dl < 2 * R
            contact = d3 < CONTACT
            g = got[f"{tr.ids[a]}-{tr.ids[b]}"]
            assert g["min_distance_m"] == float(d3.min())
            assert g["min_vertical_gap_overlapping_m"] == (float(dh[horiz].min()) if horiz.any() else math.inf)
            assert g["overlap_time_s"] == float(dt[horiz & (dh <= DH)].sum())
            assert g["contacts"] == int(np.count_nonzero(contact[1:] & ~contact[:-1]) + (1 if contact[0] else 0))
    assert got["1-2"]["contacts"] == 1 and got["1-2"]["overlap_time_s"] > 0.0


# ---------------------------------------------------------------------- follower lost


def five_uav_v_with_follower_3_lost() -> tuple[Trajectories, dict[int, float]]:
    """Leader 1 and followers 2..5 in canonical slots 0..3; UAV 3 (slot 1, rank 1 left) is
    lost at t = 1.0 s and from then on drops back 20 m outside the formation; the others
    keep their slots (the least-travel re-slotting leaves slot 1 empty)."""
    t = np.round(np.arange(30) * 0.1, 6)
    offs = {1: (0.0, 0.0, 600.0)} | {u: (*slot_xy(u - 2), 600.0) for u in (2, 3, 4, 5)}
    pos = formation_track(t, offs)
    after = t >= 1.0
    pos[after, 2, 1] -= 20.0  # UAV 3 (index 2) drops back
    return trajectories(t, pos, [1, 2, 3, 4, 5], 1), {3: 1.0}


def test_after_a_follower_loss_live_followers_are_matched_onto_slots_and_the_lost_one_left_out() -> None:
    """GIVEN a 5-UAV V whose follower 3 (slot 1) is lost at 1.0 s, the others staying in
    slots 0, 2, 3
    WHEN formation_errors runs with lost_at_s = {3: 1.0}
    THEN before the loss every error is the sorted-id one (0 here); from the loss sample on
    UAV 3 has no error (NaN) and 2, 4, 5 are 0 m from their slots (any 3 of the first
    3 + 1 slots), while a sorted-id slotting would have put 4 and 5 17 and 20 m off."""
    tr, lost = five_uav_v_with_follower_3_lost()
    fe = formation_errors(tr, shape="v", spacing_m=SPACING, lost_at_s=lost)
    se = fe["slot_error_m"]
    k_loss = int(np.searchsorted(tr.t_s, 1.0))
    assert np.all(np.isnan(se[:, 0]))  # the leader
    np.testing.assert_allclose(se[:k_loss, 1:], 0.0, atol=1e-9)
    assert np.all(np.isnan(se[k_loss:, 2])), "the lost UAV 3 is left out from the sample of its loss"
    np.testing.assert_allclose(se[k_loss:, [1, 3, 4]], 0.0, atol=1e-9)
    np.testing.assert_allclose(fe["altitude_error_m"][k_loss:, [1, 3, 4]], 0.0, atol=1e-9)
    # what a slotting by sorted live ids (2, 4, 5 -> slots 0, 1, 2) would measure for 4 and 5
    assert math.dist(slot_xy(2), slot_xy(1)) == pytest.approx(17.32, abs=0.01)
    assert math.dist(slot_xy(3), slot_xy(2)) == pytest.approx(20.0)


def test_a_follower_displaced_from_its_matched_slot_shows_its_distance() -> None:
    """GIVEN the 5-UAV V after 3's loss, UAV 4 2.0 m east and 5 1.5 m south of their slots
    WHEN formation_errors runs THEN their errors are 2.0 m and 1.5 m, UAV 2's is 0."""
    tr, lost = five_uav_v_with_follower_3_lost()
    k_loss = int(np.searchsorted(tr.t_s, 1.0))
    tr.pos_m[k_loss:, 3, 0] += 2.0
    tr.pos_m[k_loss:, 4, 1] -= 1.5
    se = formation_errors(tr, shape="v", spacing_m=SPACING, lost_at_s=lost)["slot_error_m"]
    np.testing.assert_allclose(se[k_loss:, 1], 0.0, atol=1e-9)
    np.testing.assert_allclose(se[k_loss:, 3], 2.0, atol=1e-9)
    np.testing.assert_allclose(se[k_loss:, 4], 1.5, atol=1e-9)


def test_spare_slots_per_loss_offers_the_slot_behind_a_blocked_neighbour() -> None:
    """GIVEN a triangle whose follower 3 (slot 1) is lost at 1 s and whose follower 2 then
    flies canonical slot 2 (rank 2 right: agents that blocked slot 0 too)
    WHEN formation_errors runs with the default (1 spare slot per loss) and with 2
    THEN the default measures 2 against slots 0/1 (10 m), 2 spare slots measure 0."""
    t = np.round(np.arange(20) * 0.1, 6)
    pos = formation_track(t, {1: (0.0, 0.0, 600.0), 2: (*slot_xy(0), 600.0), 3: (*slot_xy(1), 600.0)})
    after = t >= 1.0
    pos[after, 1, 0], pos[after, 1, 1] = slot_xy(2)[0], V * t[after] + slot_xy(2)[1]
    tr = trajectories(t, pos, [1, 2, 3], 1)
    one = formation_errors(tr, shape="triangle", spacing_m=SPACING, lost_at_s={3: 1.0})["slot_error_m"]
    two = formation_errors(tr, shape="triangle", spacing_m=SPACING, lost_at_s={3: 1.0},
                           spare_slots_per_loss=2)["slot_error_m"]
    np.testing.assert_allclose(one[after, 1], math.dist(slot_xy(2), slot_xy(0)), atol=1e-9)
    np.testing.assert_allclose(two[after, 1], 0.0, atol=1e-9)


# ---------------------------------------------------------------------- leader lost


def triangle_with_leader_1_lost() -> tuple[Trajectories, dict[int, float]]:
    """Leader 1 lost at 1.0 s; the live agents name 2 the leader from 1.2 s; UAV 3 is at
    slot 1 of leader 2 (5 m left and 8.66 m behind it) from 2.0 s, 10 m left of it before;
    UAV 3 flies 0.5 m above UAV 2 throughout after the loss."""
    t = np.round(np.arange(40) * 0.1, 6)
    pos = formation_track(t, {1: (0.0, 0.0, 600.0), 2: (*slot_xy(0), 600.0), 3: (*slot_xy(1), 600.0)})
    leader = np.where(t >= 1.2, 2, 1)
    late = t >= 2.0
    x2, y2 = slot_xy(0)
    sx, sy = slot_xy(1)
    pos[late, 2, 0] = x2 + sx
    pos[late, 2, 1] = V * t[late] + y2 + sy
    pos[t >= 1.0, 2, 2] = 600.5
    return trajectories(t, pos, [1, 2, 3], leader), {1: 1.0}


def test_after_a_succession_the_formation_is_measured_around_the_new_leader() -> None:
    """GIVEN a triangle whose leader 1 is lost at 1.0 s and whose agents name UAV 2 the
    leader from 1.2 s
    WHEN formation_errors runs
    THEN from 1.0 s to 1.2 s (the leader of the moment is the lost airframe) nothing is
    measured; from 1.2 s UAV 2 leads (NaN) and UAV 3 is measured against leader 2's
    slots: 10 m abeam it is hypot(5, 8.66) = 10 m from the nearer slot, in slot 1 from
    2.0 s: 0 m; its altitude error is 0.5 m against the new leader."""
    tr, lost = triangle_with_leader_1_lost()
    fe = formation_errors(tr, shape="triangle", spacing_m=SPACING, lost_at_s=lost)
    se, ae = fe["slot_error_m"], fe["altitude_error_m"]
    t = tr.t_s
    gap = (t >= 1.0) & (t < 1.2)
    assert np.all(np.isnan(se[gap])) and np.all(np.isnan(ae[gap]))
    after = t >= 1.2
    assert np.all(np.isnan(se[after, 0])) and np.all(np.isnan(se[after, 1]))
    np.testing.assert_allclose(se[after & (t < 2.0), 2], math.hypot(5.0, 10.0 * math.cos(math.radians(30))), atol=1e-9)
    np.testing.assert_allclose(se[t >= 2.0, 2], 0.0, atol=1e-9)
    np.testing.assert_allclose(ae[after, 2], 0.5, atol=1e-9)


def test_leader_segments_events_and_judged_samples() -> None:
    """GIVEN the succession above and a settle time of 1.0 s
    WHEN the leader segments, the events and the judged samples are computed
    THEN leaders are [{0, 1}, {1.2, 2}], the events the loss (1.0) and the succession
    (1.2), and judged are the samples from 1.0 s that are >= 1.0 s after the last event
    before them: t in [2.2, end] (the window [1.0, 2.0) of the loss, [1.2, 2.2) of the
    succession)."""
    tr, lost = triangle_with_leader_1_lost()
    assert leader_segments(tr.t_s, tr.leader_id) == [{"from_s": 0.0, "uav": 1}, {"from_s": 1.2, "uav": 2}]
    events = formation_events(tr, lost)
    assert events == pytest.approx([1.0, 1.2])
    ok = judged_samples(tr.t_s, settle_time_s=1.0, events_s=events)
    np.testing.assert_array_equal(ok, tr.t_s >= 2.2 - 1e-9)
    ok_start = judged_samples(tr.t_s, settle_time_s=0.5, events_s=events)
    expected = (tr.t_s >= 0.5) & ~((tr.t_s >= 1.0) & (tr.t_s < 1.7 - 1e-9))
    np.testing.assert_array_equal(ok_start, expected)
    assert formation_events(trajectories(tr.t_s, tr.pos_m, tr.ids, 1), {}) == []


# ---------------------------------------------------------------------- lost airframes


def lost_airframe_encounters() -> Trajectories:
    """Three UAVs flying north side by side 20 m apart at 600 m (dt 0.1 s). UAV 2 is lost
    at 2.0 s; UAV 3 at 5.0 s. Close approaches to UAV 2's airframe:
      * UAV 1 at 1.0-1.4 s, before the loss (not counted);
      * UAV 1 at 3.0-3.4 s: 2 m east, 1 m above (overlap, 5 samples = 0.5 s); at 3.2 s
        0.5 m from it (a contact);
      * UAV 3 at 6.0-6.4 s, after its own loss (not counted)."""
    t = np.round(np.arange(80) * 0.1, 6)
    pos = formation_track(t, {1: (-20.0, 0.0, 600.0), 2: (0.0, 0.0, 600.0), 3: (20.0, 0.0, 600.0)})

    def beside(mask: np.ndarray, n: int, dx: float, dh: float) -> None:
        pos[mask, n, 0] = pos[mask, 1, 0] + dx
        pos[mask, n, 1] = pos[mask, 1, 1]
        pos[mask, n, 2] = pos[mask, 1, 2] + dh

    win = lambda a, b: (t >= a - 1e-9) & (t < b - 1e-9)  # noqa: E731
    beside(win(1.0, 1.5), 0, 2.0, 1.0)
    beside(win(3.0, 3.5), 0, 2.0, 1.0)
    k = int(np.searchsorted(t, 3.2 - 1e-9))
    pos[k, 0] = pos[k, 1] + np.array([0.3, 0.0, 0.4])
    beside(win(6.0, 6.5), 2, -2.0, 0.5)
    return trajectories(t, pos, [1, 2, 3], 1)


def test_lost_airframe_separations_count_only_live_uavs_from_the_loss_on() -> None:
    """GIVEN UAV 2 lost at 2.0 s and UAV 3 at 5.0 s, with close approaches to 2's airframe
    before its loss (UAV 1), after it (UAV 1) and after 3's own loss (UAV 3)
    WHEN lost_airframe_separations runs
    THEN for lost airframe 2: against UAV 1 the overlap is 0.5 s with one contact and a
    minimum distance of 0.5 m; against UAV 3 only its live time counts (2.0-5.0 s: 20 m
    apart, no overlap); the totals add up; lost airframe 3 is measured too."""
    tr = lost_airframe_encounters()
    out = lost_airframe_separations(tr, {2: 2.0, 3: 5.0}, safe_radius_m=R, safe_height_m=DH,
                                    contact_radius_m=CONTACT)
    assert set(out) == {"2", "3"}
    two = out["2"]
    assert two["lost_at_s"] == 2.0
    assert set(two["per_pair"]) == {"1", "3"}
    p1, p3 = two["per_pair"]["1"], two["per_pair"]["3"]
    assert p1["overlap_s"] == pytest.approx(0.5)
    assert p1["contacts"] == 1
    assert p1["min_distance_m"] == pytest.approx(0.5)
    assert p1["min_vertical_gap_overlapping_m"] == pytest.approx(0.4)
    assert p3["overlap_s"] == 0.0 and p3["contacts"] == 0
    assert p3["min_distance_m"] == pytest.approx(20.0)
    assert p3["min_vertical_gap_overlapping_m"] == math.inf
    assert two["overlap_s"] == pytest.approx(0.5) and two["contacts"] == 1
    assert two["min_distance_m"] == pytest.approx(0.5)
    # lost airframe 3 (from 5.0 s) against UAV 1 (live): 18 m east, 0.5 m up at closest (while
    # beside 2's airframe); UAV 2 was lost before: no row
    three = out["3"]
    assert set(three["per_pair"]) == {"1"}
    assert three["min_distance_m"] == pytest.approx(math.hypot(18.0, 0.5)) and three["overlap_s"] == 0.0


def test_lost_airframe_failures_name_both_uavs_and_the_verdict_fails_on_them() -> None:
    """GIVEN the encounters above WHEN the safety verdict is computed THEN it names UAV 1
    and lost airframe 2 with 0.50 s of overlap; without lost airframes it passes."""
    tr = lost_airframe_encounters()
    lost = lost_airframe_separations(tr, {2: 2.0, 3: 5.0}, safe_radius_m=R, safe_height_m=DH,
                                     contact_radius_m=CONTACT)
    assert lost_airframe_failures(lost) == ["safe regions of UAV 1 and lost airframe 2 overlapped 0.50 s"]
    base = {"contacts": 0, "min_distance_m": 20.0, "min_obstacle_clearance_m": math.inf,
            "max_formation_error_m": 1.0}
    assert safety_failures(base, expect=Expectations(), max_formation_error_m=15.0) == []
    failed = safety_failures({**base, "lost_airframes": lost}, expect=Expectations(), max_formation_error_m=15.0)
    assert failed == ["safe regions of UAV 1 and lost airframe 2 overlapped 0.50 s"]


def test_a_loss_after_the_last_sample_measures_nothing() -> None:
    """GIVEN a loss after the last sample WHEN measured THEN inf distance, no overlap."""
    tr = lost_airframe_encounters()
    out = lost_airframe_separations(tr, {2: 100.0}, safe_radius_m=R, safe_height_m=DH, contact_radius_m=CONTACT)
    assert out["2"]["min_distance_m"] == math.inf and out["2"]["overlap_s"] == 0.0
    assert formation_events(tr, {2: 100.0}) == []


# ---------------------------------------------------------------------- the harness's summary


def test_harness_summary_reports_leaders_lost_airframes_and_judges_after_the_loss() -> None:
    """GIVEN a HarnessResult (default scenario: settle time 20 s) built from trajectories:
    a triangle flying north for 40 s, UAV 3 lost at 25 s and then drifting to 30 m behind
    slot 1, UAV 2 in slot 0 throughout, except 6 m off its slot at 30 s (inside the
    settling window after the loss)
    WHEN summary() runs
    THEN it lists lost_at_s, leaders [{0, 1}], lost_airframes for UAV 3, the event at 25 s,
    max_formation_error_m ~0 (the 6 m at 30 s is in the window [25, 45) not judged, the
    lost UAV is left out), and passes."""
    sc = load_scenario("default")
    t = np.round(np.arange(0, 40.0001, 0.1), 6)
    pos = formation_track(t, {1: (0.0, 0.0, 600.0), 2: (*slot_xy(0), 600.0), 3: (*slot_xy(1), 600.0)})
    after = t >= 25.0
    pos[after, 2, 1] -= np.minimum(30.0, (t[after] - 25.0) * 5.0)
    pos[np.abs(t - 30.0) < 1e-9, 1, 0] += 6.0
    tr = trajectories(t, pos, [1, 2, 3], 1)
    nan = np.full((len(t), 3, 3), np.nan)
    res = HarnessResult(scenario=sc, avoidance="composite", truth=tr, est_pos_m=pos.copy(), est_vel_mps=tr.vel_mps.copy(),
                        est_cov=np.ones((len(t), 3, 7)), accel_cmd=nan, f_ca=np.full((len(t), 3), np.nan),
                        lost_at_s={3: 25.0})
    s = res.summary()
    assert s["lost_at_s"] == {"3": 25.0}
    assert s["leaders"] == [{"from_s": 0.0, "uav": 1}]
    assert s["formation_events_s"] == [25.0]
    assert set(s["lost_airframes"]) == {"3"} and set(s["lost_airframes"]["3"]["per_pair"]) == {"1", "2"}
    assert s["lost_airframes"]["3"]["overlap_s"] == 0.0
    # judged: [20, 25) and nothing after (the window after the loss runs to 45 s)
    assert s["max_formation_error_m"] == pytest.approx(0.0, abs=1e-9)
    assert s["safety_failures"] == [] and s["passed"] is True
    # the same run judged without the loss would have seen UAV 3 drift and UAV 2's 6 m
    fe = formation_errors(tr, shape="triangle", spacing_m=SPACING)
    assert np.nanmax(fe["slot_error_m"][t >= 20.0]) > 6.0
