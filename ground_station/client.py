"""The ground station as a library: a Zenoh client of the router that watches the swarm and
sends validated commands (`zenflock-gcs` and `zenflock up` both use it).

Frame: local ENU (x east, y north, h up), metres, m/s; headings degrees clockwise from
north. Ages are seconds of the ground station's monotonic clock since a sample arrived
(stamps may be sim time in lockstep, so they are not compared with the wall clock).

    sec = NetSecurity.secure("out/run/keys", "demo")      # or NetSecurity.insecure("demo")
    async with GroundStation(swarm="demo", security=sec) as gs:
        rows = await gs.status(timeout_s=1.0)
        replies = await gs.leader(altitude_m=620.0)      # CommandRejectedError on reject

Commands carry a fresh `seq` (microseconds of the wall clock at the first command, then
+1, so a restarted ground station never reuses one) and sender "gcs"; they are checked by
`zenflock.validate` BEFORE anything is sent. A rejection by an agent, an error
reply, or no reply at all raises (`AgentRejectedError`, `NoReplyError`), unless
``check=False`` asks for the replies as they are.

Queries are sent without consolidation (`ZenohNode.get`'s default): zenoh's default
(auto) consolidation would keep ONE reply per key, and every agent answers
`cmd/formation` on the same key.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ground_station.formation_view import formation_table, is_multi_formation
from onboard.core.formations import FormationSet
from zenflock import keys
from zenflock.command_path import command_key, expected_repliers
from zenflock.errors import CommandRejectedError, ConfigError, SchemaError, ZenflockError
from zenflock.messages import (
    CommandReply,
    FormationCommand,
    Gains,
    LeaderAnnouncement,
    LeaderCommand,
    Message,
    ObstacleMsg,
    ObstacleSpec,
    SimCommand,
    SimReply,
    State,
    Status,
    SwarmCommand,
    Truth,
    decode,
    encode,
    replace,
)
from zenflock.net import Reply, ZenohNode
from zenflock.security.pki import GCS
from zenflock.security.runtime import NetSecurity
from zenflock.validate import Limits

log = logging.getLogger(__name__)

SENDER = "gcs"
#: sends in all of a cmd/formation or cmd/swarm command while a live UAV that serves its key
#: has not answered (`GroundStation.formation`, `.swarm`; same seq each time)
COMMAND_ATTEMPTS = 3
class NoReplyError(ZenflockError):
    """Nobody answered a command within the timeout (no leader, agents down, no router)."""


class AgentRejectedError(CommandRejectedError):
    """A receiver refused the command; `replies` holds every reply (CommandReply/SimReply
    or an error text for error replies)."""

    def __init__(self, reason: str, replies: Sequence[object]) -> None:
        super().__init__(reason)
        self.replies = list(replies)


class SeqSource:
    """Monotonic command sequence numbers: the wall clock in microseconds at the first
    call, then +1 (or the clock, if it ran ahead), so a restart never reuses a seq."""

    def __init__(self) -> None:
        self._last = 0
        self._lock = threading.Lock()

    def next(self) -> int:
        with self._lock:
            self._last = max(self._last + 1, time.time_ns() // 1000)
            return self._last


def _wall_s() -> float:
    return time.time()


@dataclass
class UavView:
    """What the ground station knows of one UAV; `*_rx` are monotonic receive times."""

    uav_id: int
    alive: bool | None = None  # None: never seen by liveliness
    state: State | None = None
    state_rx: float | None = None
    truth: Truth | None = None
    truth_rx: float | None = None
    status: Status | None = None
    status_rx: float | None = None
    announcement: LeaderAnnouncement | None = None


@dataclass
class SwarmView:
    """Latest samples of the whole swarm, updated by `GroundStation`'s subscriptions."""

    uavs: dict[int, UavView] = field(default_factory=dict)
    obstacles: dict[str, ObstacleMsg] = field(default_factory=dict)
    rejected_samples: int = 0

    def uav(self, uav_id: int) -> UavView:
        v = self.uavs.get(uav_id)
        if v is None:
            v = self.uavs[uav_id] = UavView(uav_id)
        return v

    def ids(self) -> list[int]:
        return sorted(self.uavs)

    def alive_ids(self) -> list[int]:
        return sorted(u for u, v in self.uavs.items() if v.alive)

    def leader_id(self) -> int | None:
        """Who leads: the freshest announcement (highest epoch), else the UAV whose state
        says role "leader", else the leader most followers' states name."""
        anns = [v.announcement for v in self.uavs.values() if v.announcement is not None and v.alive is not False]
        if anns:
            return max(anns, key=lambda a: (a.epoch, a.stamp_s)).leader_id
        leaders = sorted(u for u, v in self.uavs.items() if v.state is not None and v.state.role == "leader"
                         and v.alive is not False)
        if leaders:
            return leaders[0]
        named = [v.state.leader_id for v in self.uavs.values() if v.state is not None and v.state.leader_id]
        if named:
            return max(set(named), key=named.count)
        return None


@dataclass(frozen=True, slots=True)
class StatusRow:
    """One line of `status`: identity, presence, state, health (None = unknown)."""

    uav_id: int
    role: str | None
    alive: bool | None
    leader_id: int | None
    x_m: float | None
    y_m: float | None
    h_m: float | None
    airspeed_mps: float | None
    heading_deg: float | None
    state_age_s: float | None
    valid: bool | None
    health: str | None
    mode: str | None
    neighbour_ages_s: Mapping[int, float]
    notes: tuple[str, ...]
    formation: str | None = None  # its formation (None: a single-formation swarm)
    formation_leader_id: int | None = None  # its formation's leader (`formation_view`)
    slot_error_m: float | None = None  # from its slot (m): computed with the scenario, else its Status's

    @property
    def position(self) -> tuple[float, float, float] | None:
        if self.x_m is None or self.y_m is None or self.h_m is None:
            return None
        return (self.x_m, self.y_m, self.h_m)

    @property
    def altitude_m(self) -> float | None:
        return self.h_m


def status_rows(view: SwarmView, *, now: float | None = None,
                formations: FormationSet | None = None) -> list[StatusRow]:
    """The `status` table of a view (pure); `formations`: the scenario's set of several
    formations, if known (the slot errors, `ground_station.formation_view`)."""
    now = time.monotonic() if now is None else now
    table = formation_table({u: v.state for u, v in view.uavs.items()},
                            statuses={u: v.status for u, v in view.uavs.items()},
                            alive={u: v.alive for u, v in view.uavs.items()}, formations=formations)
    multi = is_multi_formation(table)
    of = {u: r for r in table for u in r.members}
    rows = []
    for uid in view.ids():
        v = view.uavs[uid]
        s, st = v.state, v.status
        role = st.role if st is not None else (s.role if s is not None else None)
        leader = st.leader_id if st is not None and st.leader_id is not None else (s.leader_id if s else None)
        rows.append(StatusRow(
            uav_id=uid, role=role, alive=v.alive, leader_id=leader,
            x_m=s.x_m if s else None, y_m=s.y_m if s else None, h_m=s.h_m if s else None,
            airspeed_mps=s.airspeed_mps if s else None, heading_deg=s.heading_deg if s else None,
            state_age_s=(now - v.state_rx) if v.state_rx is not None else None,
            valid=s.valid if s else None,
            health=st.health if st else None, mode=st.mode if st else None,
            neighbour_ages_s=dict(st.neighbour_ages_s) if st else {},
            notes=tuple(st.notes) if st else (),
            formation=of[uid].id if multi and uid in of else None,
            formation_leader_id=of[uid].leader_id if uid in of else None,
            slot_error_m=of[uid].slot_error_m.get(uid) if uid in of else None,
        ))
    return rows


def _decode_replies(replies: Sequence[Reply], expected: type[Message]) -> tuple[list[Any], list[str]]:
    """(decoded replies, problems) of a get: error replies and bad payloads are problems."""
    good: list[Any] = []
    problems: list[str] = []
    for r in replies:
        if not r.ok:
            problems.append(f"error reply: {r.payload.decode('utf-8', 'replace')}")
            continue
        try:
            good.append(decode(r.payload, expected))
        except SchemaError as e:
            problems.append(f"undecodable reply on {r.key}: {e}")
    return good, problems


class GroundStation:
    """A Zenoh client session on the swarm `swarm`, as an async context manager.

    `connect`: router endpoint (default tcp/127.0.0.1:7447); `config_file`: a Zenoh JSON5
    file (e.g. `zenoh-client.json5` written by `zenflock up`) used instead; `settings`: a
    ready settings dict / JSON5 text / zenoh.Config (overrides both). `limits`: envelope
    and geofence for the checks before sending (defaults: the parameter defaults).
    `reply_timeout_s`: how long a command waits for replies. `watch`: keep subscriptions
    on states, truth, obstacles, liveliness and leader announcements in `view`, and (when
    `ground_link`) hold the swarm's ground-link liveliness token, which only the ``gcs``
    identity may hold (default: unless `security` is secure and `identity` another one).
    """

    def __init__(
        self,
        *,
        swarm: str = "demo",
        security: NetSecurity | None = None,
        connect: str | None = None,
        config_file: str | Path | None = None,
        settings: Any = None,
        identity: str = GCS,
        limits: Limits | None = None,
        sender: str = SENDER,
        reply_timeout_s: float = 2.0,
        open_timeout_s: float = 10.0,
        watch: bool = True,
        ground_link: bool | None = None,
    ) -> None:
        """Zenoh settings, first given wins: `settings` (a dict or JSON5 text),
        `config_file` (e.g. a run's ``zenoh-gcs.json5``), or `security` (a client as
        `identity` of `security`'s key folder, or insecure) towards `connect` (default: the
        local router, tls/ or tcp/ by mode). ConfigError when none of them is given."""
        self.swarm_id = keys.validate_swarm(swarm)
        if settings is None:
            if config_file is not None:
                try:
                    settings = Path(config_file).read_text(encoding="utf-8")
                except OSError as e:
                    raise ConfigError("config", f"cannot read: {e.strerror or e}", source=str(config_file)) from None
            elif security is not None:
                eps = security.check_endpoints("connect", [connect or security.default_router])
                settings = security.client(identity, connect=eps)
            else:
                raise ConfigError("security", "give settings, config_file or security "
                                              "(NetSecurity.secure(keys_dir, swarm) or NetSecurity.insecure(swarm))")
        self.limits = limits or Limits()
        self.sender = sender
        self.reply_timeout_s = reply_timeout_s
        self.view = SwarmView()
        self.sent: list[Message] = []  # every command that went out (for tests and logs)
        self._watch = watch
        if ground_link is None:
            ground_link = not (security is not None and security.is_secure and identity != GCS)
        self._ground_link = ground_link
        self._seq = SeqSource()
        self._node = ZenohNode(settings, name="gcs", open_timeout_s=open_timeout_s)
        self._tasks: list[asyncio.Task[None]] = []
        self._have_alive = asyncio.Event()
        self._loss_listeners: list[Callable[[int], None]] = []

    @property
    def node(self) -> ZenohNode:
        return self._node

    async def __aenter__(self) -> GroundStation:
        await self._node.open()
        try:
            if self._watch and self._ground_link:
                # a ground station that watches holds the swarm's ground link open
                self._token = self._node.liveliness_token(
                    keys.gcs_alive(self.swarm_id, f"{self.sender}-{os.getpid()}"))
            if self._watch:
                self._start_watching()
        except BaseException:
            await self._node.aclose()
            raise
        return self

    async def __aexit__(self, *_exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        self._tasks.clear()
        await self._node.aclose()

    # ------------------------------------------------------------------ watching
    def _start_watching(self) -> None:
        node, s = self._node, self.swarm_id
        subs = [
            (node.subscribe(keys.all_states(s), maxsize=1024), self._on_state),
            (node.subscribe(keys.all_truth(s), maxsize=1024), self._on_truth),
            (node.subscribe(keys.all_obstacles(s), maxsize=256), self._on_obstacle),
            (node.subscribe(keys.all_leader_announcements(s), maxsize=64), self._on_announcement),
        ]
        alive = node.liveliness_subscribe(keys.all_alive(s), history=True)
        for sub, handler in subs:
            self._tasks.append(asyncio.create_task(self._pump(sub, handler)))
        self._tasks.append(asyncio.create_task(self._pump_alive(alive)))

    async def _pump(self, sub: Any, handler: Any) -> None:
        async for sample in sub:
            if sample.kind != "put":
                continue
            try:
                handler(sample.key, decode(sample.payload))
            except (SchemaError, TypeError):
                self.view.rejected_samples += 1

    def on_uav_lost(self, listener: Callable[[int], None]) -> None:
        """Call listener(uav_id) on the event loop when a live agent's liveliness token
        disappears (e.g. to resend what it had scheduled); it must not block."""
        self._loss_listeners.append(listener)

    async def _pump_alive(self, sub: Any) -> None:
        async for ev in sub:
            try:
                uid = keys.uav_id_from_key(ev.key)
            except SchemaError:
                continue
            v = self.view.uav(uid)
            was_alive, v.alive = v.alive, ev.kind == "put"
            self._have_alive.set()
            if was_alive and not v.alive:
                for listener in self._loss_listeners:
                    try:
                        listener(uid)
                    except Exception:  # a listener's bug must not end the watch
                        log.exception("loss listener failed for UAV %d", uid)

    def _on_state(self, key: str, msg: Message) -> None:
        if not isinstance(msg, State) or keys.uav_id_from_key(key) != msg.uav_id:
            raise TypeError("not a State of this key")
        v = self.view.uav(msg.uav_id)
        v.state, v.state_rx = msg, time.monotonic()

    def _on_truth(self, key: str, msg: Message) -> None:
        if not isinstance(msg, Truth) or keys.uav_id_from_key(key) != msg.uav_id:
            raise TypeError("not a Truth of this key")
        v = self.view.uav(msg.uav_id)
        v.truth, v.truth_rx = msg, time.monotonic()

    def _on_obstacle(self, key: str, msg: Message) -> None:
        if not isinstance(msg, ObstacleMsg):
            raise TypeError("not an obstacle")
        self.view.obstacles[msg.oid] = msg

    def _on_announcement(self, key: str, msg: Message) -> None:
        if not isinstance(msg, LeaderAnnouncement):
            raise TypeError("not a leader announcement")
        v = self.view.uav(msg.uav_id)
        if v.announcement is None or msg.epoch >= v.announcement.epoch:
            v.announcement = msg

    async def wait_for_states(self, timeout_s: float) -> None:
        """Until every live UAV has a state (or `timeout_s` passed; never raises)."""
        deadline = time.monotonic() + timeout_s
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._have_alive.wait(), max(0.0, timeout_s))
        while time.monotonic() < deadline:
            alive = self.view.alive_ids()
            if alive and all(self.view.uavs[u].state is not None for u in alive):
                return
            await asyncio.sleep(0.02)

    async def query_status(self, timeout_s: float | None = None) -> dict[int, Status]:
        """Ask every agent's `uav/<id>/status` queryable; the decoded answers by UAV id."""
        replies = await self._node.get(keys.all_status(self.swarm_id),
                                       timeout_s=self.reply_timeout_s if timeout_s is None else timeout_s)
        good, problems = _decode_replies(replies, Status)
        for p in problems:
            log.warning("status: %s", p)
        now = time.monotonic()
        out: dict[int, Status] = {}
        for st in good:
            out[st.uav_id] = st
            v = self.view.uav(st.uav_id)
            v.status, v.status_rx = st, now
        return out

    async def status(self, timeout_s: float = 1.0) -> list[StatusRow]:
        """One row per UAV known from liveliness, states or status replies: waits (at most
        `timeout_s`) for the live UAVs' states while querying their status."""
        await asyncio.gather(self.wait_for_states(timeout_s), self.query_status(timeout_s))
        return status_rows(self.view, formations=self.limits.formations)

    # ------------------------------------------------------------------ commands
    def next_seq(self) -> int:
        return self._seq.next()

    def _encode(self, msg: Message) -> bytes:
        self.limits.check(msg)
        try:
            return encode(msg)
        except SchemaError as e:
            raise CommandRejectedError(f"{e.field}: {e.reason}") from None

    async def _command(self, key: str, msg: Message, reply_type: type[Message], *,
                       check: bool, timeout_s: float | None) -> list[Any]:
        payload = self._encode(msg)  # raises before anything is sent
        self.sent.append(msg)
        replies = await self._node.get(key, payload,
                                       timeout_s=self.reply_timeout_s if timeout_s is None else timeout_s)
        good, problems = _decode_replies(replies, reply_type)
        seq = msg.seq  # type: ignore[attr-defined]
        stray = [r for r in good if r.seq != seq]
        for r in stray:
            problems.append(f"reply with seq {r.seq}, expected {seq}")
        good = [r for r in good if r.seq == seq]
        if not check:
            return good
        if not good and not problems:
            raise NoReplyError(f"no reply on {key} within "
                               f"{self.reply_timeout_s if timeout_s is None else timeout_s:g} s")
        refused = [r for r in good if not r.accepted]
        if refused or problems:
            parts = [f"{_who(r)}: {r.reason}" for r in refused] + problems
            raise AgentRejectedError("; ".join(parts), [*good, *problems])
        return good

    async def send_until_answered(self, msg: Message, first: Sequence[CommandReply], *,
                                  expected: Callable[[], set[int] | None],
                                  keep_on: Callable[[], bool] = lambda: True,
                                  formation: str | None = None, attempts: int = 10,
                                  retry_s: float = 0.02) -> Answered:
        """`msg` (a command every receiver answers for itself, already sent once and
        answered by `first`) sent again, unchanged (same seq: a receiver that had it
        answers with its first reply, marked duplicate, and does not execute it again),
        while a UAV of expected() (`command_path.expected_repliers` of the live UAVs) has
        not answered, keep_on() holds (e.g. the command is not due yet) and fewer than
        `attempts` were made in all, `retry_s` apart. A query can miss a queryable (one
        declared after the query was routed; a clean-clone run saw 2 of 10 agents' replies
        to a split missing at a lockstep start, no error reply among the rest).
        A refusal in a later reply is kept like an acceptance (the caller reads `replies`);
        an error of a resend is logged and the next attempt made."""
        out = Answered(replies={r.uav_id: r for r in first})
        while True:
            missing = sorted((expected() or set()) - set(out.replies))
            out.missing = missing
            if not missing or out.attempts >= attempts or not keep_on():
                return out
            out.attempts += 1
            out.resent_for.append(missing)
            await asyncio.sleep(retry_s)
            try:
                again = await self.send(msg, check=False, formation=formation, restamp=False)
            except ZenflockError as e:
                log.warning("resend of seq %s to %s: %s", getattr(msg, "seq", "?"), missing, e)
                continue
            for r in again:
                out.replies.setdefault(r.uav_id, r)

    async def leader(
        self,
        *,
        altitude_m: float | None = None,
        heading_deg: float | None = None,
        airspeed_mps: float | None = None,
        waypoint: tuple[float, float] | None = None,
        check: bool = True,
        timeout_s: float | None = None,
        formation: str | None = None,
    ) -> list[CommandReply]:
        """Send a LeaderCommand to `cmd/leader` (answered by the current leader only), or
        with `formation` to that formation's `formation/<id>/cmd/leader` (its leader, when
        it flies its own command)."""
        msg = LeaderCommand(
            seq=self.next_seq(), stamp_s=_wall_s(), sender=self.sender, altitude_m=altitude_m,
            heading_deg=heading_deg, airspeed_mps=airspeed_mps,
            waypoint=None if waypoint is None else (float(waypoint[0]), float(waypoint[1])),
        )
        key = command_key(self.swarm_id, "leader", formation)
        return await self._command(key, msg, CommandReply, check=check, timeout_s=timeout_s)

    async def formation(
        self,
        shape: str,
        spacing_m: float,
        offsets: Mapping[int, float] | None = None,
        *,
        gains: Gains | None = None,
        check: bool = True,
        timeout_s: float | None = None,
        only: str | None = None,
    ) -> list[CommandReply]:
        """Send a FormationCommand to `cmd/formation` (every agent replies for itself).
        `offsets`: desired altitude offsets d_i (m) by UAV id; `only`: that formation alone
        (`formation/<only>/cmd/formation`, every agent replies: all keep the same formations)."""
        msg = FormationCommand(
            seq=self.next_seq(), stamp_s=_wall_s(), sender=self.sender, shape=shape,  # type: ignore[arg-type]
            spacing_m=float(spacing_m), gains=gains,
            altitude_offsets_m=None if offsets is None else {int(k): float(v) for k, v in offsets.items()},
        )
        key = command_key(self.swarm_id, "formation", only)
        replies = await self._command(key, msg, CommandReply, check=check, timeout_s=timeout_s)
        return await self._answered_by_all(msg, replies, "formation", only, check=check)

    async def swarm(self, action: str, *, check: bool = True, timeout_s: float | None = None,
                    only: str | None = None, **structure: Any) -> list[CommandReply]:
        """Send hold / rtl / resume, or split / merge with their arguments (`structure`:
        formation, members, new_formation, leader / formation, into), to `cmd/swarm`
        (every agent replies for itself); `only`: hold / rtl / resume of that formation
        alone, on `formation/<id>/cmd/swarm` (its members reply)."""
        msg = SwarmCommand(seq=self.next_seq(), stamp_s=_wall_s(), sender=self.sender, action=action,  # type: ignore[arg-type]
                           **structure)
        key = command_key(self.swarm_id, "swarm", only)
        replies = await self._command(key, msg, CommandReply, check=check, timeout_s=timeout_s)
        return await self._answered_by_all(msg, replies, "swarm", only, check=check)

    async def _answered_by_all(self, msg: Message, replies: list[CommandReply], kind: str, to: str | None, *,
                               check: bool) -> list[CommandReply]:
        """`replies` of a command every receiver answers for itself, completed by
        `send_until_answered` (at most COMMAND_ATTEMPTS sends in all) from the live UAVs this
        station knows (`view`: liveliness, and the formation each one's state names) that
        serve its key; who is still silent is warned about. check: a refusal among the
        later replies raises AgentRejectedError like one among the first."""
        if not self.view.alive_ids():
            return replies  # nobody known (no watch): nothing to expect
        got = await self.send_until_answered(
            msg, replies, formation=to, attempts=COMMAND_ATTEMPTS,
            expected=lambda: expected_repliers(kind, to, self.view.alive_ids(), self.formation_of))
        out = sorted(got.replies.values(), key=lambda r: r.uav_id)
        if got.missing:
            log.warning("no reply from live UAV(s) %s after %d attempt(s)", ", ".join(map(str, got.missing)),
                        got.attempts)
        refused = [r for r in out if not r.accepted]
        if check and refused:
            raise AgentRejectedError("; ".join(f"{_who(r)}: {r.reason}" for r in refused), out)
        return out

    def formation_of(self, uav_id: int) -> str | None:
        """The formation UAV uav_id's latest state names (None: no state, or one formation)."""
        v = self.view.uavs.get(uav_id)
        return None if v is None or v.state is None else v.state.formation

    async def _sim(self, msg: SimCommand, *, check: bool, timeout_s: float | None) -> SimReply:
        replies = await self._command(keys.sim_cmd(self.swarm_id), msg, SimReply, check=check, timeout_s=timeout_s)
        if not replies:
            raise NoReplyError(f"no reply on {keys.sim_cmd(self.swarm_id)} (is the bridge running?)")
        return replies[0]

    async def obstacle_add(self, spec: ObstacleSpec, *, check: bool = True, timeout_s: float | None = None) -> SimReply:
        """Ask the bridge to add a cylindrical obstacle."""
        msg = SimCommand(seq=self.next_seq(), stamp_s=_wall_s(), sender=self.sender,
                         action="add_obstacle", obstacle=spec)
        return await self._sim(msg, check=check, timeout_s=timeout_s)

    async def obstacle_remove(self, oid: str, *, check: bool = True, timeout_s: float | None = None) -> SimReply:
        """Ask the bridge to remove obstacle `oid`."""
        msg = SimCommand(seq=self.next_seq(), stamp_s=_wall_s(), sender=self.sender, action="remove_obstacle", oid=oid)
        return await self._sim(msg, check=check, timeout_s=timeout_s)

    async def obstacle_list(self, *, check: bool = True, timeout_s: float | None = None) -> SimReply:
        """The bridge's obstacles (SimReply.obstacles)."""
        msg = SimCommand(seq=self.next_seq(), stamp_s=_wall_s(), sender=self.sender, action="list_obstacles")
        return await self._sim(msg, check=check, timeout_s=timeout_s)

    def stamped(self, msg: Message) -> Message:
        """msg with a fresh seq, the wall clock and this sender (what `send` sends)."""
        return replace(msg, seq=self.next_seq(), stamp_s=_wall_s(), sender=self.sender)

    async def send(self, msg: Message, *, check: bool = True, timeout_s: float | None = None,
                   formation: str | None = None, restamp: bool = True) -> list[Any]:
        """Send a ready message (e.g. a scenario's scripted command), re-stamped with a
        fresh seq, the wall clock and this sender; routed by its type, a leader, formation
        or swarm command with `formation` to that formation's
        `formation/<id>/cmd/leader | formation | swarm` (a scripted command's `to`).
        restamp=False: sent as it is (`stamped` made it; a resend keeps its seq, so a receiver
        that did get it answers with its first reply and does not execute it again)."""
        if restamp:
            msg = self.stamped(msg)
        kinds: dict[type, tuple[str, type[Message]]] = {
            LeaderCommand: ("leader", CommandReply), FormationCommand: ("formation", CommandReply),
            SwarmCommand: ("swarm", CommandReply), SimCommand: ("sim", SimReply)}
        if type(msg) not in kinds:
            raise CommandRejectedError(f"<command>: cannot send a {type(msg).__name__}")
        kind, reply_type = kinds[type(msg)]
        if formation is not None and kind == "sim":
            raise CommandRejectedError(f"<command>: a {type(msg).__name__} has no per-formation key")
        return await self._command(command_key(self.swarm_id, kind, formation), msg, reply_type,
                                   check=check, timeout_s=timeout_s)

@dataclass
class Answered:
    """What `GroundStation.send_until_answered` heard: the first reply of each UAV by id,
    the attempts made (1: no resend), each resend's run of the `missing` UAVs, and the
    UAVs still silent at the end (empty: everyone expected answered)."""

    replies: dict[int, CommandReply] = field(default_factory=dict)
    attempts: int = 1
    resent_for: list[list[int]] = field(default_factory=list)
    missing: list[int] = field(default_factory=list)


def _who(r: object) -> str:
    uid = getattr(r, "uav_id", None)
    return f"uav {uid}" if uid is not None else "bridge"


def fmt_opt(x: float | None, spec: str = ".1f", none: str = "-") -> str:
    """A number for tables, or `none`."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return none
    return format(x, spec)
