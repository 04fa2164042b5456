"""Hypothesis strategies of valid values of any msgspec type, read from the type itself.

`valid(tp)` draws values that satisfy every declared constraint (bounds, literals, array
lengths, required members; optional members set or left at their default), so a property
such as decode(encode(m)) == m is tested on the whole declared space of a message, not on
a few hand-written samples. Cross-field rules the types cannot state (a SimCommand's
action needs its argument) are left to the caller (`zenflock.messages.check`).
"""

from __future__ import annotations

from functools import cache
from typing import Any

import msgspec
from hypothesis import strategies as st

from zenflock import messages as m

FLOAT_LIMIT = 1e300  # beyond float32-ish concerns; any finite double round-trips in JSON
INT_LIMIT = 2**53


def _bounds(t: Any, limit: float) -> tuple[Any, Any]:
    lo = t.ge if t.ge is not None else t.gt
    hi = t.le if t.le is not None else t.lt
    return (-limit if lo is None else lo), (limit if hi is None else hi)


def _strategy(t: msgspec.inspect.Type) -> st.SearchStrategy[Any]:
    ins = msgspec.inspect
    if isinstance(t, ins.Metadata):
        return _strategy(t.type)
    if isinstance(t, ins.NoneType):
        return st.none()
    if isinstance(t, ins.BoolType):
        return st.booleans()
    if isinstance(t, ins.IntType):
        lo, hi = _bounds(t, INT_LIMIT)
        return st.integers(min_value=int(lo), max_value=int(hi))
    if isinstance(t, ins.FloatType):
        lo, hi = _bounds(t, FLOAT_LIMIT)
        return st.floats(min_value=lo, max_value=hi, allow_nan=False, allow_infinity=False)
    if isinstance(t, ins.StrType):
        if t.pattern is not None:  # e.g. a formation id
            return st.from_regex(t.pattern, fullmatch=True)
        return st.text(max_size=12)
    if isinstance(t, ins.LiteralType):
        return st.sampled_from(t.values)
    if isinstance(t, ins.UnionType):
        return st.one_of([_strategy(u) for u in t.types])
    if isinstance(t, ins.TupleType):
        return st.tuples(*[_strategy(u) for u in t.item_types])
    if isinstance(t, ins.VarTupleType):
        return st.lists(_strategy(t.item_type), max_size=3).map(tuple)
    if isinstance(t, ins.ListType):
        return st.lists(_strategy(t.item_type), max_size=3)
    if isinstance(t, ins.DictType):
        return st.dictionaries(_strategy(t.key_type), _strategy(t.value_type), max_size=3)
    if isinstance(t, ins.StructType):
        required = {f.name: _strategy(f.type) for f in t.fields if f.required}
        optional = {f.name: _strategy(f.type) for f in t.fields if not f.required}
        return st.fixed_dictionaries(required, optional=optional).map(lambda kw: t.cls(**kw))
    raise TypeError(f"no strategy for {t!r}")


@cache
def valid(tp: Any) -> st.SearchStrategy[Any]:
    """Valid values of the msgspec type `tp` (a Struct class, a container, a scalar)."""
    return _strategy(msgspec.inspect.type_info(tp))


# One hand-written example of every message type (and of optional members set and unset),
# shared by the message and fuzz tests.
STATE = m.State(
    uav_id=2, role="follower", stamp_s=12.5, x_m=-5.0, y_m=-8.66, h_m=601.2,
    vx_mps=0.0, vy_mps=56.0, vh_mps=-0.1, heading_deg=0.0, airspeed_mps=56.0, valid=True,
    cov_diag=(1.0, 1.0, 0.25, 0.01, 0.01, 0.02, 0.001), seq=250, leader_id=1,
)

SAMPLES: list[m.Message] = [
    STATE,
    msgspec.structs.replace(STATE, seq=None, leader_id=None, valid=False),
    m.Alive(uav_id=3, stamp_s=1.0),
    m.Status(
        uav_id=1, stamp_s=3.0, role="leader", health="degraded",
        loop=m.LoopStats(rate_hz=49.9, period_mean_s=0.02, period_max_s=0.031,
                         compute_mean_s=0.001, compute_max_s=0.004, overruns=1, ticks=150),
        links=m.LinkFlags(autopilot=True, ground=False, leader_path=True),
        neighbour_ages_s={2: 0.05, 3: 0.61}, dropped={"queue_full": 2},
        rejected={"schema": 1, "stale": 4}, leader_id=1, mode="last_command",
        notes=("ground link lost",),
    ),
    m.LeaderCommand(seq=1, stamp_s=20.0, sender="gcs", altitude_m=630.0),
    m.LeaderCommand(seq=2, stamp_s=40.0, sender="gcs", heading_deg=60, airspeed_mps=56.0,
                    waypoint=(100.0, 2500.0)),
    m.FormationCommand(seq=3, stamp_s=0.0, sender="gcs", shape="v", spacing_m=12.0,
                       gains=m.Gains(gamma0=1.5, k_h=5.5), altitude_offsets_m={2: 1.2, 3: -1.2}),
    m.FormationCommand(seq=4, stamp_s=0.0, sender="gcs", shape="triangle", spacing_m=10.0),
    m.SwarmCommand(seq=5, stamp_s=1.0, sender="gcs", action="rtl"),
    m.CommandReply(seq=5, stamp_s=1.01, uav_id=1, accepted=False, reason="duplicate seq",
                   duplicate=True),
    m.SimCommand(seq=6, stamp_s=2.0, sender="gcs", action="add_obstacle",
                 obstacle=m.ObstacleSpec(oid="o1", x_m=0.0, y_m=1500.0, base_m=570.0)),
    m.SimCommand(seq=7, stamp_s=2.0, sender="gcs", action="remove_obstacle", oid="o1"),
    m.SimCommand(seq=8, stamp_s=2.0, sender="gcs", action="list_obstacles"),
    m.SimCommand(seq=9, stamp_s=2.0, sender="gcs", action="set_wind",
                 wind=m.WindSpec(east_mps=3.0, gust_sigma_mps=0.5)),
    m.SimCommand(seq=10, stamp_s=2.0, sender="gcs", action="inject_fault",
                 fault=m.FaultSpec(uav_id=2, kind="baro_bias", duration_s=10.0, magnitude=5.0)),
    m.SimCommand(seq=11, stamp_s=2.0, sender="gcs", action="clear_fault"),
    m.SimCommand(seq=12, stamp_s=2.0, sender="gcs", action="remove_obstacle", oid="o1", effective_s=2.5),
    m.SimReply(seq=8, stamp_s=2.0, accepted=True, reason="",
               obstacles=(m.ObstacleSpec(oid="o1", x_m=0.0, y_m=1500.0),)),
    m.Truth(uav_id=1, stamp_s=4.0, x_m=1.0, y_m=2.0, h_m=600.0, vx_mps=0.0, vy_mps=56.0,
            vh_mps=0.0, heading_deg=0.0, airspeed_mps=56.0, flight_path_deg=0.0),
    m.ObstacleMsg(oid="enemy-1", stamp_s=4.0, x_m=0.0, y_m=3000.0, vx_mps=0.0, vy_mps=-56.0,
                  radius_m=15.0, base_m=570.0, height_m=60.0),
    m.ClockTick(tick=42, stamp_s=0.84, dt_s=0.02),
    m.ClockPong(uav_id=2, stamp_s=1797000000.25, t1_s=1797000000.125),
    m.LeaderAnnouncement(uav_id=2, stamp_s=30.0, leader_id=2, rule="lowest_live_id", epoch=1,
                         previous_leader_id=1),
    # issue 16: a State of a swarm of several formations, a Status with the agent's slot error
    msgspec.structs.replace(STATE, uav_id=5, leader_id=4, formation="B"),
    m.Status(uav_id=5, stamp_s=3.0, role="follower", health="ok", loop=m.LoopStats(),
             links=m.LinkFlags(autopilot=True, ground=True, leader_path=True), leader_id=4, slot_error_m=0.42),
]
