"""A stand-in swarm for the ground-station tests: ``python -m tests.fake_swarm [options]``.

NOT the real agents: one Zenoh peer process that plays N UAVs in a triangle/V flying
north at 56 m/s at 600 m (ENU), with what the ground station sees of real agents: a
liveliness token `uav/<id>/alive`, a State at --rate Hz on `uav/<id>/state`, Truth on
`sim/truth/<id>`, a `uav/<id>/status` queryable, one `cmd/formation` and `cmd/swarm`
queryable per UAV (each replies for itself), `cmd/leader` on the leader only, and (unless
--no-bridge) `sim/cmd` keeping a list of obstacles, published on `sim/obstacle/<oid>`.

Leader commands are checked with `zenflock.validate` (as the real agent does), or
refused with --reject-leader REASON. Repeated seqs get the first answer, duplicate=true.

Stdout: ``FAKE SWARM READY`` once declared; ``QUERY <leaf> <seq>`` for every command
received (leaf: leader, formation, swarm, sim; logged by the first UAV). SIGTERM/SIGINT
end it (exit 0). --late-swarm UAV: that UAV misses the first cmd/swarm query (its queryable
is declared when the query reaches the first UAV), as a queryable not yet routed would.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import signal
import sys
import time
from collections.abc import Callable, Iterator

from onboard.core import horizontal as hz
from onboard.core.types import KinematicState
from tests.helpers_procs import Proc, running
from zenflock import keys
from zenflock import messages as m
from zenflock.errors import CommandRejectedError, SchemaError
from zenflock.net import ZenohNode, peer_settings
from zenflock.validate import Limits

SPEED_MPS = 56.0
ALT_M = 600.0


def _pose(uav_id: int, leader_id: int, ids: list[int], t_s: float, spacing_m: float) -> KinematicState:
    leader = KinematicState(leader_id, t_s, 0.0, SPEED_MPS * t_s, ALT_M, 0.0, SPEED_MPS, 0.0)
    if uav_id == leader_id:
        return leader
    slots = hz.slot_offsets([u for u in ids if u != leader_id], shape="v", spacing_m=spacing_m)
    x, y = hz.slot_position(leader, slots[uav_id])
    return KinematicState(uav_id, t_s, x + 0.3 * math.sin(t_s + uav_id), y, ALT_M + 0.1 * uav_id,
                          0.0, SPEED_MPS, 0.0)


class FakeSwarm:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.swarm = args.swarm
        self.ids = sorted(args.uavs)
        self.leader_id = args.leader if args.leader is not None else self.ids[0]
        self.limits = Limits(uav_ids=tuple(self.ids))
        self.spacing_m = 10.0
        self.t0 = time.time()
        self.seen: dict[tuple[str, str, int, int], bytes] = {}  # (leaf, sender, seq, uav) -> reply
        self.obstacles: dict[str, m.ObstacleSpec] = {}
        self._late: Callable[[], None] | None = None  # declares --late-swarm's cmd/swarm queryable

    def _log(self, leaf: str, seq: object) -> None:
        print(f"QUERY {leaf} {seq}", flush=True)

    def _reply(self, uav_id: int, seq: int, accepted: bool, reason: str) -> bytes:
        return m.encode(m.CommandReply(seq=seq, stamp_s=time.time(), uav_id=uav_id,
                                       accepted=accepted, reason=reason))

    def _dedup(self, leaf: str, uav_id: int, msg: m.Message, fresh: bytes) -> bytes:
        key = (leaf, msg.sender, msg.seq, uav_id)  # type: ignore[attr-defined]
        if key in self.seen:
            old = m.decode(self.seen[key], m.CommandReply)
            return m.encode(m.CommandReply(seq=old.seq, stamp_s=time.time(), uav_id=uav_id,
                                           accepted=old.accepted, reason=old.reason, duplicate=True))
        self.seen[key] = fresh
        return fresh

    def leader_handler(self):
        async def handle(_key: str, payload: bytes) -> bytes:
            try:
                msg = m.decode(payload, m.LeaderCommand)
            except SchemaError as e:
                self._log("leader", "?")
                return self._reply(self.leader_id, 0, False, f"schema: {e}")
            self._log("leader", msg.seq)
            if self.args.reject_leader:
                fresh = self._reply(self.leader_id, msg.seq, False, self.args.reject_leader)
            else:
                try:
                    self.limits.check(msg)
                    fresh = self._reply(self.leader_id, msg.seq, True, "ok")
                except CommandRejectedError as e:
                    fresh = self._reply(self.leader_id, msg.seq, False, e.reason)
            return self._dedup("leader", self.leader_id, msg, fresh)
        return handle

    def all_handler(self, leaf: str, cls: type[m.Message], uav_id: int):
        async def handle(_key: str, payload: bytes) -> bytes:
            try:
                msg = m.decode(payload, cls)
            except SchemaError as e:
                return self._reply(uav_id, 0, False, f"schema: {e}")
            if uav_id == self.ids[0]:
                self._log(leaf, msg.seq)  # type: ignore[attr-defined]
                if leaf == "swarm" and self._late is not None:
                    self._late()  # this query was routed without it: it misses this one
            try:
                self.limits.check(msg)
                if isinstance(msg, m.FormationCommand):
                    self.spacing_m = msg.spacing_m
                fresh = self._reply(uav_id, msg.seq, True, "ok")  # type: ignore[attr-defined]
            except CommandRejectedError as e:
                fresh = self._reply(uav_id, msg.seq, False, e.reason)  # type: ignore[attr-defined]
            return self._dedup(leaf, uav_id, msg, fresh)
        return handle

    def status_handler(self, uav_id: int):
        async def handle(_key: str, _payload: bytes) -> bytes:
            ages = {u: 0.05 for u in self.ids if u != uav_id}
            if self.args.stale and uav_id == self.ids[-1]:
                ages[self.ids[0]] = 2.5
            return m.encode(m.Status(
                uav_id=uav_id, stamp_s=time.time(),
                role="leader" if uav_id == self.leader_id else "follower",
                health="degraded" if (self.args.stale and uav_id == self.ids[-1]) else "ok",
                loop=m.LoopStats(rate_hz=50.0, period_mean_s=0.02, period_max_s=0.021, compute_mean_s=0.001,
                                 compute_max_s=0.002, overruns=0, ticks=100),
                links=m.LinkFlags(autopilot=True, ground=True, leader_path=True),
                neighbour_ages_s=ages, leader_id=self.leader_id,
            ))
        return handle

    async def sim_handler(self, _key: str, payload: bytes) -> bytes:
        try:
            msg = m.decode(payload, m.SimCommand)
        except SchemaError as e:
            return m.encode(m.SimReply(seq=0, stamp_s=time.time(), accepted=False, reason=str(e)))
        self._log("sim", msg.seq)
        obstacles = None
        accepted, reason = True, "ok"
        if msg.action == "add_obstacle" and msg.obstacle is not None:
            self.obstacles[msg.obstacle.oid] = msg.obstacle
        elif msg.action == "remove_obstacle":
            if self.obstacles.pop(msg.oid or "", None) is None:
                accepted, reason = False, f"no obstacle {msg.oid!r}"
        elif msg.action == "list_obstacles":
            obstacles = tuple(self.obstacles.values())
        return m.encode(m.SimReply(seq=msg.seq, stamp_s=time.time(), accepted=accepted, reason=reason,
                                   obstacles=obstacles))

    async def run(self, stop: asyncio.Event) -> None:
        settings = peer_settings(connect=[self.args.connect], retry_max_ms=500)
        async with ZenohNode(settings, name="fake-swarm") as node:
            s = self.swarm
            for u in self.ids:
                node.liveliness_token(keys.alive(s, u))
                node.declare_queryable(keys.status(s, u), self.status_handler(u))
                node.declare_queryable(keys.cmd_formation(s), self.all_handler("formation", m.FormationCommand, u))
                if u != self.args.late_swarm:
                    node.declare_queryable(keys.cmd_swarm(s), self.all_handler("swarm", m.SwarmCommand, u))
            if self.args.late_swarm is not None:
                late = self.args.late_swarm

                def declare_late() -> None:
                    self._late = None
                    node.declare_queryable(keys.cmd_swarm(s), self.all_handler("swarm", m.SwarmCommand, late))
                self._late = declare_late
            node.declare_queryable(keys.cmd_leader(s), self.leader_handler())
            if not self.args.no_bridge:
                node.declare_queryable(keys.sim_cmd(s), self.sim_handler)
            pubs = {u: node.publisher(keys.state(s, u)) for u in self.ids}
            truth = {u: node.publisher(keys.sim_truth(s, u)) for u in self.ids}
            await asyncio.sleep(0.3)
            print("FAKE SWARM READY", flush=True)
            period = 1.0 / self.args.rate
            n = 0
            while not stop.is_set():
                t = time.time() - self.t0
                for u in self.ids:
                    ks = _pose(u, self.leader_id, self.ids, t, self.spacing_m)
                    role = "leader" if u == self.leader_id else "follower"
                    st = m.from_kinematic(ks, role=role, cov_diag=(1, 1, 1, 0.1, 0.1, 0.1, 0.01), seq=n,
                                          leader_id=self.leader_id, heading_deg=0.0, airspeed_mps=SPEED_MPS)
                    pubs[u].put(m.encode(st))
                    truth[u].put(m.encode(m.Truth(uav_id=u, stamp_s=t, x_m=ks.x_m, y_m=ks.y_m, h_m=ks.h_m,
                                                  vx_mps=0.0, vy_mps=SPEED_MPS, vh_mps=0.0, heading_deg=0.0,
                                                  airspeed_mps=SPEED_MPS, flight_path_deg=0.0)))
                if self.args.garbage and n % 10 == 0:
                    node.put(f"zenflock/{s}/uav/{self.ids[0]}/state", b"\xffnot json")
                for ob in self.obstacles.values():
                    node.put(keys.sim_obstacle(s, ob.oid), m.encode(m.ObstacleMsg(
                        oid=ob.oid, stamp_s=t, x_m=ob.x_m, y_m=ob.y_m, vx_mps=ob.vx_mps, vy_mps=ob.vy_mps,
                        radius_m=ob.radius_m, base_m=ob.base_m, height_m=ob.height_m)))
                n += 1
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), period)


@contextlib.contextmanager
def running_fake_swarm(endpoint: str, *args: str) -> Iterator[Proc]:
    """A fake swarm process on router `endpoint`, ready when entered, stopped on exit."""
    with running("tests.fake_swarm", "--connect", endpoint, *args, ready="FAKE SWARM READY",
                 timeout_s=20.0) as proc:
        yield proc


def queries(proc: Proc, leaf: str) -> list[int]:
    """The seqs of the `leaf` commands the fake swarm received so far."""
    out = []
    for line in list(proc.lines):
        parts = line.split()
        if len(parts) == 3 and parts[0] == "QUERY" and parts[1] == leaf and parts[2].isdigit():
            out.append(int(parts[2]))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.fake_swarm")
    p.add_argument("--connect", required=True)
    p.add_argument("--swarm", default="demo")
    p.add_argument("--uavs", type=lambda s: [int(x) for x in s.split(",")], default=[1, 2, 3])
    p.add_argument("--leader", type=int, default=None)
    p.add_argument("--rate", type=float, default=20.0)
    p.add_argument("--reject-leader", default=None, metavar="REASON")
    p.add_argument("--no-bridge", action="store_true")
    p.add_argument("--stale", action="store_true", help="last UAV reports a stale neighbour, degraded")
    p.add_argument("--garbage", action="store_true", help="also publish undecodable payloads")
    p.add_argument("--late-swarm", type=int, default=None, metavar="UAV",
                   help="UAV's cmd/swarm queryable is declared only when the first cmd/swarm query "
                        "reaches the first UAV: it misses that query (a queryable not yet routed)")
    args = p.parse_args(argv)

    async def body() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        await FakeSwarm(args).run(stop)

    asyncio.run(body())
    return 0


if __name__ == "__main__":
    sys.exit(main())
