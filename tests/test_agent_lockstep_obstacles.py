"""A lockstep agent's tick and the obstacles of that tick, called directly (no network).

The bridge publishes tick k's obstacle samples before its ClockTick on one session and one
priority, but zenoh hands each subscription over on a thread of its own, so the ClockTick
can reach the agent's loop first (a clean-clone run of tests/test_one_system.py flew an
obstacle added at 2 s one tick late). The ClockTick counts the tick's obstacle samples; the
tick waits for them, and an obstacle the bridge no longer publishes is dropped that tick,
as the harness drops it.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

from onboard.agent import OnboardAgent, build_parser, options_from_args
from zenflock import keys
from zenflock import messages as msgs
from zenflock.net.node import Sample

T = 2.0  # the tick's stamp, s


def agent(timeout_s: float = 2.0) -> OnboardAgent:
    # not started: no session opens; no neighbour to wait for, only the bridge's clock
    a = OnboardAgent(options_from_args(build_parser().parse_args(
        ["--uav", "2", "--insecure", "--clock", "lockstep", "--lockstep-timeout", str(timeout_s)])))
    a.not_seen_yet.clear()
    return a


def obstacle(a: OnboardAgent, oid: str, stamp_s: float) -> Sample:
    ob = msgs.ObstacleMsg(oid=oid, stamp_s=stamp_s, x_m=40.0, y_m=600.0, vx_mps=0.0, vy_mps=0.0,
                          radius_m=10.0, base_m=560.0, height_m=80.0)
    return Sample(keys.sim_obstacle(a.swarm, oid), msgs.encode(ob), None, "put")


async def clock_tick(a: OnboardAgent, obstacles: int | None) -> None:
    async def one() -> AsyncIterator[Sample]:
        yield Sample(keys.sim_clock(a.swarm), msgs.encode(msgs.ClockTick(tick=100, stamp_s=T, dt_s=0.02,
                                                                         obstacles=obstacles)), None, "put")
    await a._clock_task(one())


async def test_the_tick_waits_for_an_obstacle_that_comes_after_its_clock_tick() -> None:
    """GIVEN an agent holding obstacle "old" from the tick before WHEN the ClockTick of t
    (one obstacle) comes before that tick's sample of "late" THEN the tick waits; once
    "late" is in it runs with "late" and without "old" (not published at t: removed)."""
    a = agent()
    a._on_obstacle(obstacle(a, "old", T - 0.02))
    await clock_tick(a, obstacles=1)
    tick = asyncio.create_task(a._wait_for_neighbours(T))
    await asyncio.sleep(0.1)
    assert not tick.done()
    a._on_obstacle(obstacle(a, "late", T))
    await asyncio.wait_for(tick, 1.0)
    assert set(a.core.obstacles) == {"late"}
    assert a.lockstep_timeouts == 0


async def test_a_clock_tick_without_a_count_takes_what_has_come() -> None:
    """GIVEN a ClockTick from a bridge that does not count its obstacles THEN the tick runs
    at once and keeps every obstacle it holds."""
    a = agent()
    a._on_obstacle(obstacle(a, "old", T - 0.02))
    await clock_tick(a, obstacles=None)
    await asyncio.wait_for(a._wait_for_neighbours(T), 0.5)
    assert set(a.core.obstacles) == {"old"} and a.lockstep_timeouts == 0


async def test_an_obstacle_sample_that_never_comes_costs_one_timeout_and_drops_nothing() -> None:
    """GIVEN a ClockTick of two obstacles of which one sample is lost WHEN the timeout
    passes THEN the tick runs, counted as a lockstep timeout, still holding every obstacle
    it knows (a lost sample is not a removed obstacle)."""
    a = agent(timeout_s=0.2)
    a._on_obstacle(obstacle(a, "old", T - 0.02))
    await clock_tick(a, obstacles=2)
    a._on_obstacle(obstacle(a, "late", T))
    await asyncio.wait_for(a._wait_for_neighbours(T), 2.0)
    assert a.lockstep_timeouts == 1
    assert set(a.core.obstacles) == {"old", "late"}
