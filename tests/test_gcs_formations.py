"""Formations on the wire and at the ground station (issue 16): State's optional
`formation`, Status's optional `slot_error_m`, the ground station's grouping, leaders and
slot errors (`ground_station.formation_view`), the status table and the watch frame
grouped and coloured by formation, and the plots of a multi-formation run. No network.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from ground_station.cli import status_table
from ground_station.client import SwarmView, status_rows
from ground_station.formation_view import (
    ANSI_COLOURS,
    colour_of,
    formation_ids,
    formation_table,
    is_multi_formation,
)
from ground_station.plot import plot_mcap, plot_trajectories, plot_truth_csv
from ground_station.recorder import McapSink
from ground_station.watch import alerts, render_frame
from onboard.core import horizontal as hz
from onboard.core.formations import MAIN, law_terms
from onboard.core.types import KinematicState
from tests.strategies import STATE
from zenflock import keys
from zenflock import messages as m
from zenflock.agent_io import core_for, own_state_message
from zenflock.config import load_scenario
from zenflock.errors import SchemaError
from zenflock.evaluation import Trajectories
from zenflock.validate import Limits

#: tests.strategies.STATE as zenflock wrote it before State had `formation` (main at f83669f)
STATE_BEFORE = (b'{"schema":"zenflock.State/1","uav_id":2,"stamp_s":12.5,"x_m":-5.0,"y_m":-8.66,"h_m":601.2,'
                b'"vx_mps":0.0,"vy_mps":56.0,"vh_mps":-0.1,"role":"follower","heading_deg":0.0,"airspeed_mps":56.0,'
                b'"valid":true,"cov_diag":[1.0,1.0,0.25,0.01,0.01,0.02,0.001],"seq":250,"leader_id":1}')


@pytest.fixture(scope="module")
def two() -> object:
    return load_scenario("two_triangles")


# ------------------------------------------------------------------ wire

def test_single_formation_state_is_byte_identical_to_before() -> None:
    """GIVEN a State without a formation (a single-formation swarm) WHEN encoded THEN the
    payload is byte for byte the one of before, without a `formation` member, and the
    payload of before decodes to formation None."""
    assert STATE.formation is None
    assert m.encode(STATE) == STATE_BEFORE
    assert m.decode(STATE_BEFORE, m.State) == STATE


def test_state_with_formation_round_trips_under_the_same_schema() -> None:
    """GIVEN a State of formation "B" WHEN encoded and decoded THEN the same State, still
    zenflock.State/1, the formation member last; a reader that ignores it reads the rest."""
    st = m.replace(STATE, formation="B")
    payload = m.encode(st)
    assert payload == STATE_BEFORE[:-1] + b',"formation":"B"}'
    assert m.decode(payload, m.State) == st
    obj = json.loads(payload)
    assert obj["schema"] == "zenflock.State/1"
    del obj["formation"]
    assert m.decode(json.dumps(obj), m.State) == STATE


@pytest.mark.parametrize("bad", ["a/b", "", "x" * 33, "A B", 7, True])
def test_a_bad_formation_id_is_refused_naming_the_field(bad: object) -> None:
    """GIVEN a State payload whose formation is not an id ([A-Za-z0-9_-]{1,32}) WHEN
    decoded THEN a SchemaError on field "formation" naming the value."""
    obj = json.loads(m.encode(STATE)) | {"formation": bad}
    with pytest.raises(SchemaError) as info:
        m.decode(json.dumps(obj), m.State)
    assert info.value.field == "formation"
    if isinstance(bad, str):
        assert repr(bad[:60]) in info.value.reason and "does not match" in info.value.reason


def test_status_slot_error_is_optional_and_bounded() -> None:
    """GIVEN a Status with slot_error_m WHEN encoded THEN it round-trips; without it the
    member is absent; a negative one is refused naming the field."""
    st = m.Status(uav_id=5, stamp_s=1.0, role="follower", health="ok", loop=m.LoopStats(),
                  links=m.LinkFlags(autopilot=True, ground=True, leader_path=True), slot_error_m=0.5)
    assert m.decode(m.encode(st), m.Status) == st
    assert b"slot_error_m" not in m.encode(m.replace(st, slot_error_m=None))
    with pytest.raises(SchemaError) as info:
        m.decode(json.dumps(json.loads(m.encode(st)) | {"slot_error_m": -1.0}), m.Status)
    assert info.value.field == "slot_error_m"


@pytest.mark.parametrize("name,uav,formation,leader", [
    ("two_triangles", 2, "A", 1), ("two_triangles", 4, "B", 1), ("two_triangles", 6, "B", 4),
    ("default", 2, None, 1),
])
def test_own_state_message_names_the_formation(name: str, uav: int, formation: str | None, leader: int) -> None:
    """GIVEN the core of a UAV (agent_io.core_for) WHEN its own State is built THEN it
    carries its formation's id in a swarm of several formations, none in a single one
    (whose payload then has no `formation` member at all)."""
    core = core_for(load_scenario(name), uav)
    core.own = KinematicState(uav, 1.0, 0.0, 0.0, 600.0, 0.0, 56.0, 0.0)
    st = own_state_message(core, seq=1)
    assert (st.formation, st.leader_id) == (formation, leader)
    assert (b'"formation"' in m.encode(st)) == (formation is not None)


# ------------------------------------------------------------------ ground station (pure)

def _state(uid: int, x: float, y: float, h: float = 600.0, *, role: str = "follower", leader: int | None = None,
           formation: str | None = None) -> m.State:
    return m.State(uav_id=uid, role=role, stamp_s=10.0, x_m=x, y_m=y, h_m=h, vx_mps=0.0, vy_mps=56.0, vh_mps=0.0,
                   heading_deg=0.0, airspeed_mps=56.0, valid=True, cov_diag=(0.0,) * 7, leader_id=leader,
                   formation=formation)


def _on_slots(sc: object, *, displaced: dict[int, tuple[float, float]] | None = None) -> dict[int, m.State]:
    """Every UAV of a multi-formation scenario exactly on its slot (heading north), lead
    leaders at their start, states as its agent publishes them; `displaced`: (dx, dy) m."""
    fs = sc.formation_set()  # type: ignore[attr-defined]
    pos: dict[int, tuple[float, float]] = {}
    for f in fs.formations:  # lead formations first, following leaders, then followers
        if f.is_lead:
            u = next(u for u in sc.uavs if u.id == f.leader_id)  # type: ignore[attr-defined]
            pos[f.leader_id] = (u.x_m, u.y_m)
    for stage in ("leader", "follower"):
        for uid in fs.uav_ids:
            t = law_terms(fs, uid)
            if t is None or t.level != stage:
                continue
            rx, ry = pos[t.leader_id]
            pos[uid] = hz.slot_position(KinematicState(t.leader_id, 10.0, rx, ry, 600.0, 0.0, 56.0, 0.0), t.slot_m)
    out = {}
    for uid, (x, y) in pos.items():
        dx, dy = (displaced or {}).get(uid, (0.0, 0.0))
        f = fs.formation_of(uid)
        terms = law_terms(fs, uid)
        lead = uid if terms is None else (f.leader_id if uid != f.leader_id else terms.leader_id)
        out[uid] = _state(uid, x + dx, y + dy, role="leader" if terms is None else "follower", leader=lead,
                          formation=f.id)
    return out


def test_formation_table_groups_leaders_and_slot_errors(two: object) -> None:
    """GIVEN the six states of two_triangles on their slots but UAV 5 3 m east and 4 m
    north of it, and UAV 4 (B's leader) 1 m above its altitude WHEN tabled with the
    scenario THEN formations A and B with leaders 1 and 4 (B's leader names A's: not
    counted), B follows A, lead leader 1 without a slot, every slot error 0 but UAV 5's
    5 m, UAV 4's altitude error +1 m against A's leader and UAV 5's -1 m against UAV 4."""
    states = _on_slots(two, displaced={5: (3.0, 4.0)})
    states[4] = m.replace(states[4], h_m=601.0)
    rows = formation_table(states, formations=two.formation_set())  # type: ignore[attr-defined]
    assert [(r.id, r.leader_id, r.follows, r.members) for r in rows] == [
        ("A", 1, None, (1, 2, 3)), ("B", 4, "A", (4, 5, 6))]
    assert is_multi_formation(rows)
    a, b = rows
    assert set(a.slot_error_m) == {2, 3} and set(b.slot_error_m) == {4, 5, 6}  # lead leader 1: no slot
    np.testing.assert_allclose([a.slot_error_m[2], a.slot_error_m[3], b.slot_error_m[4], b.slot_error_m[6]],
                               0.0, atol=1e-9)
    np.testing.assert_allclose(b.slot_error_m[5], 5.0, atol=1e-9)
    np.testing.assert_allclose([b.altitude_error_m[4], b.altitude_error_m[5]], [1.0, -1.0], atol=1e-9)
    assert not a.reported and not b.reported


def test_formation_table_after_a_succession_and_without_the_scenario(two: object) -> None:
    """GIVEN B's leader 4 gone and 5, 6 naming 5 WHEN tabled THEN B's leader is 5 and 6's
    slot is judged against 5 (the set re-led, `FormationSet.with_leader`). AND GIVEN no
    scenario but a Status of UAV 6 reporting 0.7 m THEN formations still come from the
    states and 6's slot error is its report, marked as reported; with the scenario the
    report goes first after the succession, not while the scenario's leaders lead."""
    states = _on_slots(two)
    states[5] = m.replace(states[5], leader_id=5, role="follower")
    states[6] = m.replace(states[6], leader_id=5)
    fs = two.formation_set()  # type: ignore[attr-defined]
    rows = formation_table(states, alive={4: False}, formations=fs)
    b = rows[1]
    assert b.leader_id == 5
    t = law_terms(fs.with_leader("B", 5), 6)
    assert t is not None and t.leader_id == 5
    sx, sy = hz.slot_position(m.to_kinematic(states[5]), t.slot_m)
    assert b.slot_error_m[6] == pytest.approx(math.hypot(states[6].x_m - sx, states[6].y_m - sy))
    status = m.Status(uav_id=6, stamp_s=10.0, role="follower", health="ok", loop=m.LoopStats(),
                      links=m.LinkFlags(autopilot=True, ground=True, leader_path=True), slot_error_m=0.7)
    # after the succession the agent's own report goes first (it re-planned its slot)
    assert formation_table(states, statuses={6: status}, alive={4: False}, formations=fs)[1].slot_error_m[6] == 0.7
    # with the scenario's leaders in place the ground station's value stands
    assert formation_table(_on_slots(two), statuses={6: status}, formations=fs)[1].slot_error_m[6] == \
        pytest.approx(0.0, abs=1e-9)
    bare = formation_table(states, statuses={6: status})
    assert [r.id for r in bare] == ["A", "B"] and bare[1].slot_error_m == {6: 0.7} and bare[1].reported == {6}


def test_a_single_formation_is_one_main_row_shown_as_before() -> None:
    """GIVEN states without formation (a single-formation swarm) WHEN tabled THEN one
    formation MAIN led by the UAV the states name, and not a multi-formation view."""
    states = {1: _state(1, 0, 0, role="leader", leader=1), 2: _state(2, 5, -8.66, leader=1),
              3: _state(3, -5, -8.66, leader=1)}
    rows = formation_table(states)
    assert [(r.id, r.leader_id, r.members) for r in rows] == [(MAIN, 1, (1, 2, 3))]
    assert not is_multi_formation(rows)
    assert formation_ids(states) == {1: MAIN, 2: MAIN, 3: MAIN}


def _view(states: dict[int, m.State]) -> SwarmView:
    v = SwarmView()
    for u, s in states.items():
        uv = v.uav(u)
        uv.state, uv.state_rx, uv.alive = s, 100.0, True
        uv.status = m.Status(uav_id=u, stamp_s=10.0, role=s.role, health="ok", loop=m.LoopStats(),
                             links=m.LinkFlags(autopilot=True, ground=True, leader_path=True), leader_id=s.leader_id)
    return v


def test_watch_and_status_group_and_colour_by_formation(two: object) -> None:
    """GIVEN a view of two_triangles (UAV 5 5 m off its slot) and the scenario's limits
    WHEN a watch frame and the status table are rendered THEN the UAVs are grouped under
    "formation A (leader 1)" and "formation B (leader 4, follows A)" with their slot
    errors, leaders per formation in the header, no leader disagreement although A and B
    have different leaders; with ANSI each formation in its own colour."""
    view = _view(_on_slots(two, displaced={5: (3.0, 4.0)}))
    limits = Limits.from_scenario(two)
    assert limits.formations == two.formation_set()  # type: ignore[attr-defined]
    text = render_frame(view, swarm="two", limits=limits, now=100.1, ansi=False)
    assert "leaders=A:1 B:4" in text
    assert "formation A (leader 1)" in text and "formation B (leader 4, follows A)" in text
    lines = text.splitlines()
    b_at = lines.index("formation B (leader 4, follows A)")
    assert [ln.split()[0] for ln in lines[b_at + 1:b_at + 4]] == ["4", "5", "6"]
    assert " 5.00 " in lines[b_at + 2]
    assert not any("LEADER DISAGREEMENT" in a for a in alerts(view, limits, now=100.1))
    coloured = render_frame(view, swarm="two", limits=limits, now=100.1, ansi=True)
    fids = ["A", "B"]
    for fid in fids:
        assert f"\x1b[{ANSI_COLOURS[colour_of(fid, fids)]}mformation {fid}" in coloured
    rows = status_rows(view, now=100.1, formations=limits.formations)
    assert {r.uav_id: (r.formation, r.formation_leader_id) for r in rows} == {
        1: ("A", 1), 2: ("A", 1), 3: ("A", 1), 4: ("B", 4), 5: ("B", 4), 6: ("B", 4)}
    assert rows[4].slot_error_m == pytest.approx(5.0)
    table = status_table(rows, formations=limits.formations).splitlines()
    assert table[0].split()[-1] == "slot_m"
    assert "formation A  leader 1  (lead)" in table and "formation B  leader 4  (follows A)" in table


def test_single_formation_watch_frame_is_as_before() -> None:
    """GIVEN a single-formation view WHEN rendered THEN no formation grouping, the one
    "leader=" header and the formation section of before."""
    states = {1: _state(1, 0, 0, role="leader", leader=1), 2: _state(2, 5, -8.66, leader=1),
              3: _state(3, -5, -8.66, leader=1)}
    text = render_frame(_view(states), swarm="demo", limits=Limits(), now=100.1, ansi=False)
    assert "leader=1 " in text and "leaders=" not in text and "formation A" not in text
    assert "formation triangle spacing 10 m (leader 1): slot error / altitude error" in text
    rows = status_rows(_view(states), now=100.1)
    assert all(r.formation is None for r in rows)
    assert "slot_m" not in status_table(rows)


# ------------------------------------------------------------------ plots

@pytest.fixture(scope="module")
def flown(two: object, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """truth.csv of two_triangles flown 5 s by the harness (what `zenflock sim` writes)."""
    from sim_bridge.harness import Harness

    out = tmp_path_factory.mktemp("two") / "truth.csv"
    Harness(two).run(5.0, truth_csv=out)  # type: ignore[arg-type]
    return out


def test_plots_of_a_multi_formation_run_colour_and_split_by_formation(two: object, flown: Path,
                                                                      tmp_path: Path) -> None:
    """GIVEN the harness' truth.csv of two_triangles and the scenario WHEN plotted (as
    `zenflock up` plots its truth.csv) with a split and a merge event THEN trajectories,
    separations and a formation figure per formation are written; figures.json has A and
    B with their leaders, members, what they follow, distinct colours and finite errors
    below 10 m, per UAV its formation, and the events."""
    summary = plot_truth_csv(flown, tmp_path, scenario=two, events=[(2.0, "split B"), (4.0, "merge B")])
    for name in ("trajectories.png", "separations.png", "formation.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    forms = summary["formations"]
    assert {f: (v["leader"], v["members"], v["follows"]) for f, v in forms.items()} == {
        "A": (1, [1, 2, 3], None), "B": (4, [4, 5, 6], "A")}
    assert forms["A"]["colour"] != forms["B"]["colour"]
    assert all(0.0 <= v["max_slot_error_m"] < 10.0 for v in forms.values())
    assert {u: r["formation"] for u, r in summary["formation"].items()} == {
        "2": "A", "3": "A", "4": "B", "5": "B", "6": "B"}
    assert [e["label"] for e in summary["events"]] == ["split B", "merge B"]
    assert json.loads((tmp_path / "figures.json").read_text())["formations"] == forms


def test_plot_of_a_recording_takes_formations_from_the_states(two: object, flown: Path, tmp_path: Path) -> None:
    """GIVEN an MCAP of the run's states carrying `formation` and Status replies with
    slot_error_m, and no scenario WHEN plotted THEN the figures are grouped by the
    recorded formations, with the slot errors the agents reported."""
    import csv

    path = tmp_path / "run.mcap"
    sink = McapSink(path)
    fs = two.formation_set()  # type: ignore[attr-defined]
    seen: dict[int, int] = {}
    with flown.open() as f:
        for row in csv.DictReader(f):
            uid = int(row["uav_id"])
            k = seen[uid] = seen.get(uid, -1) + 1
            st = _state(uid, float(row["x_m"]), float(row["y_m"]), float(row["h_m"]), formation=fs.formation_of(uid).id)
            st = m.replace(st, stamp_s=float(row["t_s"]))
            sink.write_sample(keys.state("two", uid), m.encode(st))
            if k % 50 == 0 and law_terms(fs, uid) is not None:
                status = m.Status(uav_id=uid, stamp_s=st.stamp_s, role="follower", health="ok", loop=m.LoopStats(),
                                  links=m.LinkFlags(autopilot=True, ground=True, leader_path=True),
                                  slot_error_m=0.25)
                sink.write_sample(keys.status("two", uid), m.encode(status))
    sink.close()
    summary = plot_mcap(path, tmp_path / "plots")
    assert summary["source"] == "state"
    assert set(summary["formations"]) == {"A", "B"}
    assert (tmp_path / "plots" / "formation.png").stat().st_size > 10_000
    reported = {u: r for u, r in summary["formation"].items()}
    assert reported and all(r["reported"] and r["max_slot_error_m"] == 0.25 for r in reported.values())


def test_plot_trajectories_without_formations_is_as_before(tmp_path: Path) -> None:
    """GIVEN trajectories of one formation (no formation known) WHEN plotted THEN no
    `formations` in figures.json and the formation figure of before."""
    t = np.arange(0.0, 5.0, 0.1)
    pos = np.zeros((len(t), 2, 3))
    pos[:, 0, 1] = 56.0 * t
    pos[:, 1, 0], pos[:, 1, 1] = 5.0, 56.0 * t - 8.66
    pos[:, :, 2] = 600.0
    vel = np.zeros_like(pos)
    vel[:, :, 1] = 56.0
    tr = Trajectories(t, [1, 2], pos, vel, np.ones(len(t), dtype=int))
    summary = plot_trajectories(tr, tmp_path, source="truth", formation_of={1: MAIN, 2: MAIN})
    assert "formations" not in summary and "events" not in summary
    assert summary["formation"]["2"]["max_slot_error_m"] == pytest.approx(0.0, abs=1e-3)
