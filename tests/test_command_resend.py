"""A scheduled leader command survives its leader's loss (`zenflock.command_path.ScheduleWatch`).

A scripted leader command is sent COMMAND_LEAD_S = 2 s ahead and scheduled by the leader
that accepts it; if that leader is lost before the command is due, the sender resends it
(same seq) to the same key, which the successor serves by then, until a live UAV accepts
it or its time has passed (then it is reported lost). First the bookkeeping alone, then
the in-process harness (the real-process run is tests/test_runtime_command_resend.py).

Frame: local ENU metres (h up); times are run time in seconds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sim_bridge.harness import Harness
from zenflock import config
from zenflock.command_path import ScheduleWatch

SCENARIOS = Path(config.__file__).parent / "scenarios"


# ---------------------------------------------------------------------- the bookkeeping

def test_an_accepted_command_whose_holder_lives_is_never_resent() -> None:
    """GIVEN a command accepted by UAV 1 at 8 s for 10 s WHEN another UAV is lost, and time
    passes THEN nothing is resent, nothing reported lost."""
    w = ScheduleWatch()
    assert w.accepted(7, effective_s=10.0, now_s=8.0, by=[1], message=b"m") is not None
    assert w.on_lost(2, now_s=9.0) == []
    assert w.waiting(now_s=9.5) == [] and w.expire(now_s=11.0) == [] and w.resent_commands == []


def test_holder_lost_before_due_is_resent_until_a_live_uav_accepts() -> None:
    """GIVEN a command for 10 s held by UAV 1 WHEN 1 is lost at 9 s THEN it is to be resent
    (the same message), stays waiting while nobody accepts, and is held by 2 once 2 accepts;
    the record names the loss, the attempts and who accepted it."""
    w = ScheduleWatch()
    w.accepted(7, effective_s=10.0, now_s=8.0, by=[1], message=b"m", to="B")
    (c,) = w.on_lost(1, now_s=9.0)
    assert (c.seq, c.message, c.to, c.holders) == (7, b"m", "B", set())
    assert w.waiting(now_s=9.0) == [c]
    w.resent(7, now_s=9.0, by=[], reply="no reply")
    assert w.waiting(now_s=9.02) == [c]
    w.resent(7, now_s=9.04, by=[2], reply="uav 2: accepted for t = 10.000 s")
    assert w.waiting(now_s=9.06) == [] and c.holders == {2}
    assert c.resends == [{"after_loss_of": 1, "lost_at_s": 9.0, "attempts": 2, "accepted_by": 2,
                          "accepted_at_s": 9.04, "reply": "uav 2: accepted for t = 10.000 s"}]
    assert w.expire(now_s=11.0) == [] and not c.lost
    # AND the new holder's loss starts a second resend
    assert w.on_lost(2, now_s=9.5) == [c] and len(c.resends) == 2


def test_holder_lost_on_or_after_due() -> None:
    """GIVEN a command for 10 s held by UAV 1 WHEN 1 is lost at 10 s (the tick's losses come
    before its scheduled commands run) THEN it is resent; lost at 10.02 s (it ran) THEN not."""
    on_due, after = ScheduleWatch(), ScheduleWatch()
    for w in (on_due, after):
        w.accepted(7, effective_s=10.0, now_s=8.0, by=[1], message=b"m")
    assert len(on_due.on_lost(1, now_s=10.0)) == 1
    assert after.on_lost(1, now_s=10.02) == [] and after.waiting(now_s=10.02) == []
    assert after.expire(now_s=20.0) == [] and after.resent_commands == []


def test_no_live_server_before_due_is_reported_lost_once() -> None:
    """GIVEN a command for 10 s whose holder 1 is lost at 9 s WHEN no resend is accepted
    (a refusal from a lost UAV does not count either) THEN at 10 s it is still waiting, after
    10 s it is reported lost, once, and no longer waiting."""
    w = ScheduleWatch()
    w.accepted(7, effective_s=10.0, now_s=8.0, by=[1], message=b"m")
    w.on_lost(1, now_s=9.0)
    w.resent(7, now_s=9.0, by=[1])  # a reply of the lost UAV (in flight) is no holder
    assert w.expire(now_s=10.0) == [] and len(w.waiting(now_s=10.0)) == 1
    (lost,) = w.expire(now_s=10.02)
    assert lost.lost and lost.resends[-1]["accepted_by"] is None
    assert w.expire(now_s=10.04) == [] and w.waiting(now_s=10.04) == []


def test_accepted_by_a_uav_already_lost_is_waiting_at_once() -> None:
    """GIVEN UAV 1 lost at 8.5 s WHEN its acceptance (sent before) is read at 8.6 s THEN the
    command is waiting for a resend at once; a command already due is not watched."""
    w = ScheduleWatch()
    w.on_lost(1, now_s=8.5)
    c = w.accepted(7, effective_s=10.0, now_s=8.6, by=[1], message=b"m")
    assert c is not None and w.waiting(now_s=8.6) == [c] and c.resends[0]["after_loss_of"] == 1
    assert w.accepted(8, effective_s=8.0, now_s=8.6, by=[2], message=b"m") is None


# ---------------------------------------------------------------------- the harness

def _scenario(tmp_path: Path, name: str, extra: str) -> config.Scenario:
    p = tmp_path / f"{name}_resend.toml"
    p.write_text((SCENARIOS / f"{name}.toml").read_text() + "\n" + extra)
    return config.load_scenario(str(p))


def _leader_case(t_s: float, lost: int, *, to: str | None = None, altitude_m: float = 620.0) -> str:
    to_line = f'to = "{to}"\n' if to else ""
    return (f'[[command]]\nat_s = {t_s}\nkind = "leader"\n{to_line}altitude_m = {altitude_m}\n\n'
            f'[[fault]]\nkind = "agent_lost"\nuav = {lost}\nat_s = {t_s - 1.0}\n')


def test_harness_successor_executes_the_climb_its_lost_leader_had_scheduled(tmp_path: Path) -> None:
    """GIVEN the default triangle with a climb to 620 m at 2.4 s (sent at 0.4 s, accepted by
    leader 1) WHEN 1 is lost at 1.4 s THEN the harness resends it on that tick, 2 (the new
    leader) accepts it for 2.4 s and flies it: its commanded altitude is 620 m and it climbs
    after 2.4 s; the result lists the resend."""
    sc = _scenario(tmp_path, "default", _leader_case(2.4, 1))
    h = Harness(sc)
    r = h.run(3.4)
    (accepted,) = [rs for at, kind, rs in h.replies if kind == "leader"]
    assert [x.uav_id for x in accepted] == [1] and accepted[0].reason.startswith("accepted for t = 2.400")
    (res,) = r.command_resends
    assert res["at_s"] == 2.4 and not res["lost"]
    (rec,) = res["resends"]
    assert (rec["after_loss_of"], rec["accepted_by"]) == (1, 2)
    assert rec["lost_at_s"] == rec["accepted_at_s"] == pytest.approx(1.4)
    assert rec["attempts"] == 1 and "uav 2: accepted for t = 2.400 s" in rec["reply"]
    assert h.agents[2].is_leader and h.agents[2].command.altitude_m == 620.0
    k2 = r.truth.ids.index(2)
    t = r.truth.t_s
    vh = r.truth.vel_mps[:, k2, 2]
    assert np.all(np.abs(vh[t <= 2.4]) < 1.0) and vh[-1] > 2.0, vh[t > 2.0]
    assert r.summary()["command_resends"] == r.command_resends


def test_harness_formation_command_to_b_is_taken_by_bs_successor(tmp_path: Path) -> None:
    """GIVEN crossing_triangles (A and B lead formations) with a climb on formation/B/cmd/
    leader at 2.4 s WHEN B's leader 4 is lost at 1.4 s THEN the resend goes to the same key,
    which 5 (B's new leader) serves: accepted by 5."""
    sc = _scenario(tmp_path, "crossing_triangles", _leader_case(2.4, 4, to="B"))
    h = Harness(sc)
    r = h.run(2.5)
    (res,) = r.command_resends
    assert res["to"] == "B" and res["resends"][0]["accepted_by"] == 5 and not res["lost"]
    assert h.agents[5].command.altitude_m == 620.0 and h.agents[1].command.altitude_m != 620.0


def test_harness_reports_a_command_lost_when_no_live_uav_serves_its_key(tmp_path: Path) -> None:
    """GIVEN three_triangles with a climb on formation/A/cmd/leader at 2.4 s WHEN A's leader
    1 is lost at 1.4 s (A then follows B: nobody serves formation/A/cmd/leader) THEN it is
    resent every tick until 2.4 s and reported lost after it, with nobody accepting."""
    sc = _scenario(tmp_path, "three_triangles", _leader_case(2.4, 1, to="A"))
    r = Harness(sc).run(2.5)
    (res,) = r.command_resends
    rec = res["resends"][0]
    assert res["lost"] and rec["accepted_by"] is None and rec["reply"] == "no server"
    assert rec["attempts"] == 51  # every tick from 1.4 s to 2.4 s


def test_every_holder_lost_before_its_reply_arrived_is_one_resend() -> None:
    """GIVEN UAVs 3 and 4 lost at 8.5 s WHEN their replies accepting the command for 10 s
    arrive at 8.6 s THEN it is held by nobody and waits for one resend (one record), not one
    per lost holder."""
    w = ScheduleWatch()
    w.on_lost(3, now_s=8.5)
    w.on_lost(4, now_s=8.5)
    c = w.accepted(7, effective_s=10.0, now_s=8.6, by=[3, 4], message=b"m")
    assert c is not None and c.holders == set()
    assert [r["after_loss_of"] for r in c.resends] == [3] and w.waiting(now_s=8.6) == [c]
