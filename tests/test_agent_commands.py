"""The agent's command queryables, called directly (no network): decode, dedupe, refuse."""

from __future__ import annotations

from onboard.agent import OnboardAgent, build_parser, options_from_args
from zenflock import messages as msgs


def agent(uav: int) -> OnboardAgent:
    # not started: no session opens, so no keys are needed (--insecure keeps the check quiet)
    return OnboardAgent(options_from_args(build_parser().parse_args(["--uav", str(uav), "--insecure"])))


def reply(raw: bytes) -> msgs.CommandReply:
    r = msgs.decode(raw, msgs.CommandReply)
    assert isinstance(r, msgs.CommandReply)
    return r


async def test_a_repeated_seq_is_answered_not_executed_twice() -> None:
    """GIVEN a follower WHEN it gets "hold" with seq 7 and then "resume" with the same seq
    from the same sender THEN the second is answered as a duplicate of the first and the
    UAV keeps holding."""
    a = agent(2)
    hold = msgs.encode(msgs.SwarmCommand(seq=7, stamp_s=0.0, sender="gcs", action="hold"))
    resume = msgs.encode(msgs.SwarmCommand(seq=7, stamp_s=0.0, sender="gcs", action="resume"))
    first = reply(await a._on_swarm_cmd("k", hold))
    assert first.accepted and not first.duplicate and a.core.mode == "hold"
    second = reply(await a._on_swarm_cmd("k", resume))
    assert second.duplicate and second.reason == first.reason
    assert a.core.mode == "hold"
    fresh = reply(await a._on_swarm_cmd("k", msgs.encode(msgs.SwarmCommand(seq=8, stamp_s=0.0, sender="gcs",
                                                                            action="resume"))))
    assert fresh.accepted and a.core.mode == "formation"


async def test_malformed_out_of_envelope_and_not_leading_are_refused_and_counted() -> None:
    """GIVEN the leader and a follower WHEN they get garbage, a climb to 99999 m, and (the
    follower) a valid leader command THEN each is refused with its reason, counted under
    its own key, and the leader's command is unchanged."""
    lead, foll = agent(1), agent(2)
    assert not reply(await lead._on_leader_cmd("k", b"{not json")).accepted
    assert lead.rejected["command_malformed"] == 1
    before = lead.core.command
    high = msgs.encode(msgs.LeaderCommand(seq=1, stamp_s=0.0, sender="gcs", altitude_m=99999.0))
    r = reply(await lead._on_leader_cmd("k", high))
    assert not r.accepted and "altitude_m" in r.reason
    assert lead.rejected["command_out_of_envelope"] == 1 and lead.core.command == before
    ok = msgs.encode(msgs.LeaderCommand(seq=2, stamp_s=0.0, sender="gcs", altitude_m=640.0))
    r = reply(await foll._on_leader_cmd("k", ok))
    assert not r.accepted and "does not lead" in r.reason and foll.rejected["command_not_leader"] == 1
    assert reply(await lead._on_leader_cmd("k", ok)).accepted and lead.core.command.altitude_m == 640.0


async def test_a_command_flood_is_rate_limited_and_counted() -> None:
    """GIVEN a follower WHEN 60 distinct commands arrive at once THEN the first 40 (the
    burst) are served and the other 20 answered "rate limited" unread and counted."""
    a = agent(3)
    replies = [reply(await a._on_swarm_cmd("k", msgs.encode(
        msgs.SwarmCommand(seq=100 + i, stamp_s=0.0, sender="gcs", action="hold")))) for i in range(60)]
    limited = [r for r in replies if "rate limited" in r.reason]
    assert len(limited) == 20 and all(not r.accepted for r in limited)
    assert all(r.accepted for r in replies[:40])
    assert a.rejected["command_rate_limited"] == 20
