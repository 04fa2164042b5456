"""The one command path: how every command queryable serves a command.

The agents' `cmd/leader`, `cmd/formation`, `cmd/swarm`, the bridge's `sim/cmd` and the
in-process harness (which feeds a scenario's scripted commands through the very same
objects) all serve a command in the same steps, in this order:

1. rate limit: a token bucket over all of a node's command queryables refuses a flood
   unread (`zenflock.ratelimit`, counted as `command_rate_limited`);
2. decode: a malformed payload is refused with the field named (`command_malformed`);
3. dedupe: a repeated (kind, sender, seq) is answered with its first reply, marked
   duplicate, and not executed again (the last SEQ_MEMORY seqs per sender and kind);
4. check: `check(cmd)` raising CommandRejectedError refuses it (`command_not_leader` for
   NotLeadingError, `command_out_of_envelope` otherwise) and the refusal is remembered;
5. schedule: with `effective_s` (run clock, s) the command is applied on the first tick
   at or after it (`apply_due(t)` at the start of each tick, before the estimate); a
   command whose time has passed, or without one, is applied at once (late ones counted).

Who serves a command (`command_key`, `serves`): the one rule the agents' queryables, the
harness's routing of scripted commands and the ground station's choice of key follow.
A scheduled leader command outlives its leader (`ScheduleWatch`): the sender remembers
which UAV accepted it for a future time and resends it (same seq) when that UAV is lost
before it is due, to the same key, which the successor serves by then.

Pure of I/O: times come from the caller (the run clock for scheduling, a monotonic clock
for the rate limit), replies are built by a callback. Frames: none; times in seconds.
"""

from __future__ import annotations

import heapq
import itertools
from collections import defaultdict
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from onboard.core.formations import FormationError
from zenflock import keys
from zenflock import messages as msgs
from zenflock.errors import CommandRejectedError, SchemaError
from zenflock.ratelimit import TokenBucket
from zenflock.validate import (
    validate_formation_command,
    validate_leader_command,
    validate_swarm_command,
)

__all__ = ["COMMAND_KINDS", "COMMAND_LEAD_S", "SEQ_MEMORY", "AgentCommands", "CommandServer", "NotLeadingError",
           "ScheduleWatch", "WatchedCommand", "command_key", "expected_repliers", "mark_duplicate", "resend_record", "serves"]

#: How far ahead of its time (s of run clock) a scripted command is sent with effective_s
#: = its at_s (`zenflock up` and the harness alike).
COMMAND_LEAD_S = 2.0
#: Replies remembered per (kind, sender) for the dedupe of repeated seqs.
SEQ_MEMORY = 256
_EPS_S = 1e-9
#: The command kinds the agents serve (`sim` is the bridge's, on sim/cmd only).
COMMAND_KINDS = ("leader", "formation", "swarm")

#: reply(seq, accepted, reason, duplicate, extra) -> the encoded reply
ReplyFn = Callable[[int, bool, str, bool, Any], bytes]


class NotLeadingError(CommandRejectedError):
    """A leader command reached an agent that no longer leads."""


class CommandServer:
    """Serves commands by the module's steps; `rejected` counts every refusal by reason,
    `late` the commands applied after their effective_s."""

    def __init__(self, *, bucket: TokenBucket | None = None, memory: int = SEQ_MEMORY,
                 duplicate_of: Callable[[bytes], bytes] | None = None) -> None:
        """duplicate_of(first_reply) -> the reply to a repeated seq (default: the first
        reply as it was; the agents mark it `duplicate`, `mark_duplicate`)."""
        self.bucket = bucket if bucket is not None else TokenBucket()
        self.duplicate_of = duplicate_of if duplicate_of is not None else (lambda b: b)
        self.memory = memory
        self.rejected: dict[str, int] = defaultdict(int)
        self.late = 0
        self._seen: dict[tuple[str, str], dict[int, bytes]] = defaultdict(dict)
        self._pending: list[tuple[float, int, Callable[[], Any]]] = []
        self._order = itertools.count()

    # ------------------------------------------------------------------ serving
    def serve(self, kind: str, cls: type[msgs.Message], payload: bytes | bytearray | memoryview, *,
              now_s: float, monotonic_s: float, check: Callable[[Any], None], apply: Callable[[Any], Any],
              reply: ReplyFn, describe: Callable[[Any], str] | None = None,
              on_refused: Callable[[str], None] | None = None) -> bytes:
        """Serve one encoded command of type `cls` arriving at run time now_s (s) and
        monotonic time monotonic_s (s, the rate limit's clock); returns the encoded reply.
        `apply(cmd)` runs now or at the command's effective_s (`apply_due`); its return
        value, if a (accepted, reason, extra) triple, shapes the reply of an immediate one."""
        if not self.bucket.allow(monotonic_s):
            self._refuse("command_rate_limited", on_refused)
            b = self.bucket
            return reply(0, False, f"rate limited: more than {b.burst} commands at once or "
                                   f"{b.rate_per_s:g}/s on average", False, None)
        try:
            cmd = msgs.decode(payload, cls)
        except SchemaError as e:
            self._refuse("command_malformed", on_refused)
            return reply(0, False, f"malformed command: {e}", False, None)
        return self._serve_decoded(kind, cmd, now_s=now_s, check=check, apply=apply, reply=reply,
                                   describe=describe, on_refused=on_refused)

    def _serve_decoded(self, kind: str, cmd: Any, *, now_s: float, check: Callable[[Any], None],
                       apply: Callable[[Any], Any], reply: ReplyFn, describe: Callable[[Any], str] | None,
                       on_refused: Callable[[str], None] | None) -> bytes:
        """Steps 3-5 of the module docstring for a decoded command."""
        seen = self._seen[(kind, cmd.sender)]
        old = seen.get(cmd.seq)
        if old is not None:
            return self.duplicate_of(old)
        try:
            check(cmd)
        except CommandRejectedError as e:
            self._refuse("command_not_leader" if isinstance(e, NotLeadingError) else "command_out_of_envelope",
                         on_refused)
            return self._remember(seen, cmd.seq, reply(cmd.seq, False, e.reason, False, None))
        effective = getattr(cmd, "effective_s", None)
        extra: Any = None
        if effective is not None and effective > now_s + _EPS_S:
            heapq.heappush(self._pending, (effective, next(self._order), lambda: apply(cmd)))
            verdict = f"accepted for t = {effective:.3f} s"
        else:
            if effective is not None:
                self.late += 1
            out = apply(cmd)
            if isinstance(out, tuple) and len(out) == 3:
                accepted, reason, extra = out
                if not accepted:
                    self._refuse("command_failed", on_refused)
                    return self._remember(seen, cmd.seq, reply(cmd.seq, False, reason, False, extra))
                verdict = reason
            else:
                verdict = "accepted (late: executed on receipt)" if effective is not None else "accepted"
        if describe is not None:
            verdict = f"{verdict}: {describe(cmd)}"
        return self._remember(seen, cmd.seq, reply(cmd.seq, True, verdict, False, extra))

    def apply_due(self, t_s: float) -> None:
        """Apply every scheduled command due at t_s (s, run clock), in effective_s order
        then arrival order."""
        while self._pending and self._pending[0][0] <= t_s + _EPS_S:
            _, _, run = heapq.heappop(self._pending)
            out = run()
            if isinstance(out, tuple) and len(out) == 3 and not out[0]:
                # accepted on receipt, failed when due (the formations changed since): counted
                self.rejected["command_failed_when_due"] += 1

    # ------------------------------------------------------------------ internals
    def _refuse(self, reason: str, on_refused: Callable[[str], None] | None) -> None:
        self.rejected[reason] += 1
        if on_refused is not None:
            on_refused(reason)

    def _remember(self, seen: dict[int, bytes], seq: int, encoded: bytes) -> bytes:
        seen[seq] = encoded
        if len(seen) > self.memory:
            for k in sorted(seen)[:-self.memory]:
                del seen[k]
        return encoded


def mark_duplicate(first_reply: bytes) -> bytes:
    """A CommandReply again with duplicate=True (the agents' answer to a repeated seq)."""
    rep = msgs.decode(first_reply, msgs.CommandReply)
    return msgs.encode(msgs.replace(rep, duplicate=True))


class AgentCommands:
    """One UAV's command queryables (`cmd/leader`, `cmd/formation`, `cmd/swarm`) over its
    AgentCore: the agent process serves its Zenoh queries with these, the harness its
    scenario's scripted commands, so both check and apply a command in the same way.

    `now_s()` is the run clock the replies are stamped with (s); `last_t()` the time of
    the core's last tick (s), which decides whether a command's effective_s has passed."""

    def __init__(self, core: Any, *, scenario: Any, now_s: Callable[[], float], last_t: Callable[[], float],
                 bucket: TokenBucket | None = None, on_refused: Callable[[str], None] | None = None,
                 on_heard: Callable[[], None] | None = None, log: Any = None) -> None:
        self.core = core
        self.sc = scenario
        self.now_s = now_s
        self.last_t = last_t
        self.on_refused = on_refused
        self.on_heard = on_heard  # a well-formed, new command arrived (the ground link is up)
        self.log = log
        self.server = CommandServer(bucket=bucket, duplicate_of=mark_duplicate)

    def _reply(self, seq: int, accepted: bool, reason: str, duplicate: bool, _extra: Any) -> bytes:
        return msgs.encode(msgs.CommandReply(seq=seq, stamp_s=self.now_s(), uav_id=self.core.uav_id,
                                             accepted=accepted, reason=reason, duplicate=duplicate))

    def _serve(self, kind: str, cls: type[msgs.Message], payload: Any, monotonic_s: float, check: Any,
               apply: Any, describe: Any = None) -> bytes:
        def heard_then_check(cmd: Any) -> None:
            if self.on_heard is not None:
                self.on_heard()
            check(cmd)

        return self.server.serve(kind, cls, payload, now_s=self.last_t(), monotonic_s=monotonic_s,
                                 check=heard_then_check, apply=apply, reply=self._reply, describe=describe,
                                 on_refused=self.on_refused)

    def apply_due(self, t_s: float) -> None:
        """At the start of the tick of t_s: apply what is scheduled for it."""
        self.server.apply_due(t_s)

    # ------------------------------------------------------------------ the three kinds
    def leader(self, payload: Any, *, monotonic_s: float) -> bytes:
        core, sc = self.core, self.sc

        def check(cmd: msgs.LeaderCommand) -> None:
            if not core.is_leader:
                raise NotLeadingError(f"UAV {core.uav_id} does not lead (leader is {core.leader_id})")
            validate_leader_command(cmd, safety=sc.safety, airframe=sc.airframe)

        def apply(cmd: msgs.LeaderCommand) -> None:
            core.set_command(cmd.applied_to(core.command))
            if self.log is not None:
                self.log.info("leader command %d from %s executed: %s", cmd.seq, cmd.sender, core.command)

        return self._serve("leader", msgs.LeaderCommand, payload, monotonic_s, check, apply)

    def formation(self, payload: Any, *, monotonic_s: float, only: str | None = None) -> bytes:
        """cmd/formation; `only`: formation/<only>/cmd/formation (every agent serves it and
        reshapes that formation alone, so all keep the same formations)."""
        core, sc = self.core, self.sc
        kind = "formation" if only is None else f"formation/{only}"  # separate dedupe per key

        def check(cmd: msgs.FormationCommand) -> None:
            if core.formations is None and only in (None, "main"):
                validate_formation_command(cmd, uav_ids=sc.uav_ids, safety=sc.safety)
                return
            validate_formation_command(cmd, safety=sc.safety)  # the shape is checked per formation
            try:
                core.formations_now().reshaped(cmd.shape, cmd.spacing_m, cmd.altitude_offsets_m, only=only)
            except FormationError as e:
                raise CommandRejectedError(f"shape: {e}") from None

        def apply(cmd: msgs.FormationCommand) -> None:
            g = cmd.gains
            core.set_formation(shape=cmd.shape, spacing_m=cmd.spacing_m, altitude_offsets_m=cmd.altitude_offsets_m,
                               gamma0=None if g is None else g.gamma0, gamma1=None if g is None else g.gamma1,
                               k_h=None if g is None else g.k_h, only=only)
            if self.log is not None:
                self.log.info("formation command %d executed: %s %.1f m", cmd.seq, cmd.shape, cmd.spacing_m)

        return self._serve(kind, msgs.FormationCommand, payload, monotonic_s, check, apply)

    def swarm(self, payload: Any, *, monotonic_s: float) -> bytes:
        core = self.core

        def structure(cmd: msgs.SwarmCommand) -> dict[str, Any]:
            return {"formation": cmd.formation, "members": cmd.members, "new_formation": cmd.new_formation,
                    "leader": cmd.leader, "into": cmd.into} if cmd.action == "split" else \
                {"formation": cmd.formation, "into": cmd.into}

        def check(cmd: msgs.SwarmCommand) -> None:
            validate_swarm_command(cmd)
            if cmd.action in ("split", "merge"):
                try:
                    core.restructured(cmd.action, **structure(cmd))
                except FormationError as e:
                    raise CommandRejectedError(f"{cmd.action}: {e}") from None

        def apply(cmd: msgs.SwarmCommand) -> Any:
            if cmd.action in ("split", "merge"):
                try:  # checked on receipt; the formations may have changed since (a loss)
                    core.restructure(cmd.action, **structure(cmd))
                except FormationError as e:
                    return (False, str(e), None)
            else:
                core.set_mode(cmd.action)
            if self.log is not None:
                self.log.info("swarm command %d executed: %s", cmd.seq, cmd.action)
            return None

        return self._serve("swarm", msgs.SwarmCommand, payload, monotonic_s, check, apply,
                           describe=lambda cmd: cmd.action)

    def by_kind(self, kind: str) -> Callable[..., bytes]:
        """The server of a scripted command's kind ("leader", "formation", "swarm")."""
        return {"leader": self.leader, "formation": self.formation, "swarm": self.swarm}[kind]


# ---------------------------------------------------------------------- who serves what

def command_key(swarm: str, kind: str, to: str | None = None) -> str:
    """The key a command of `kind` ("leader", "formation", "swarm"; "sim" swarm-wide
    only) addressed to formation `to` goes to: `cmd/<kind>` (`sim/cmd`) when `to` is None,
    else `formation/<to>/cmd/<kind>`. SchemaError naming the kind or the formation."""
    if to is None:
        builders = {"leader": keys.cmd_leader, "formation": keys.cmd_formation, "swarm": keys.cmd_swarm,
                    "sim": keys.sim_cmd}
        if kind not in builders:
            raise SchemaError("kind", f"{kind!r} is not one of {tuple(builders)}")
        return builders[kind](swarm)
    return keys.formation_cmd(swarm, to, kind)


def serves(core: Any, kind: str, to: str | None = None) -> bool:
    """Whether the UAV of `core` (an AgentCore) answers a command of `kind` addressed to
    formation `to` (None: the swarm-wide key), as its queryables are declared now:

    | key                         | served by                                                      |
    |-----------------------------|----------------------------------------------------------------|
    | cmd/leader                  | the leader of the first lead formation (`serves_leader_key`)   |
    | cmd/formation, cmd/swarm    | every agent                                                    |
    | formation/<to>/cmd/formation| every agent (all keep the same formations)                     |
    | formation/<to>/cmd/swarm    | every member of formation <to> (several formations only)       |
    | formation/<to>/cmd/leader   | <to>'s leader while <to> is a lead formation (several only)    |
    """
    if kind not in COMMAND_KINDS:
        raise SchemaError("kind", f"{kind!r} is not one of {COMMAND_KINDS}")
    if to is None:
        return core.serves_leader_key if kind == "leader" else True
    if kind == "formation":
        return True
    fs = core.formations
    if fs is None or core.formation_id != to:
        return False
    return kind == "swarm" or (core.is_leader and fs.formation_of(core.uav_id).is_lead)


def expected_repliers(kind: str, to: str | None, live: Iterable[int],
                      formation_of: Callable[[int], str | None]) -> set[int] | None:
    """The live UAVs that each answer a command of `kind` addressed to formation `to` (the
    table of `serves`, seen from the sender): every live UAV on `cmd/formation`,
    `cmd/swarm` and `formation/<to>/cmd/formation`; the live UAVs whose latest state names
    formation `to` on `formation/<to>/cmd/swarm`; None for the leader keys, answered by
    one UAV (whoever leads: the sender cannot know it before the reply).
    formation_of(uav_id): the formation the UAV's latest state names (None: not known).
    A sender resends (same seq: dedupe makes it safe) to a UAV of this set that did not
    answer: a query can miss a queryable (dropped on a congested link, or declared after
    the query was routed)."""
    if kind not in COMMAND_KINDS:
        raise SchemaError("kind", f"{kind!r} is not one of {COMMAND_KINDS}")
    if kind == "leader":
        return None
    live = set(live)
    if to is None or kind == "formation":
        return live
    return {u for u in live if formation_of(u) == to}


# ---------------------------------------------------------------------- scheduled commands

@dataclass
class WatchedCommand:
    """A leader command accepted for a future time, as its sender watches it.

    `message` is what is resent unchanged (same seq), `to` its formation (None: cmd/leader),
    `effective_s` its time (s, run clock), `holders` the UAVs that accepted it and hold it
    scheduled; `resends` one record per loss of every holder: `after_loss_of` (the UAV),
    `lost_at_s`, `attempts` (resends sent), `accepted_by` / `accepted_at_s` (None: no live
    UAV accepted it yet), `reply`; `lost` once its time passed with no holder."""

    seq: int
    effective_s: float
    message: Any
    to: str | None = None
    holders: set[int] = field(default_factory=set)
    resends: list[dict[str, Any]] = field(default_factory=list)
    lost: bool = False


class ScheduleWatch:
    """The sender's book of the leader commands it scheduled (what a ground station watches).

    A command accepted for a future time runs on the tick of its effective_s on the UAV
    that accepted it; if every UAV holding it is lost at a time t <= effective_s (a loss on
    the tick of effective_s comes before the tick's scheduled commands run), nobody runs
    it: it is to be resent, the same message to the same key, until one live UAV accepts
    it or its time has passed, then it is reported lost (`expire`). A loss after
    effective_s changes nothing (it ran). Pure: times are the caller's run clock (s)."""

    def __init__(self) -> None:
        self.commands: dict[int, WatchedCommand] = {}  # seq -> every command ever watched
        self.lost_uavs: set[int] = set()

    def accepted(self, seq: int, *, effective_s: float, now_s: float, by: Iterable[int], message: Any,
                 to: str | None = None) -> WatchedCommand | None:
        """The command `seq` was accepted by the UAVs `by` at now_s for effective_s: watched
        when that is still ahead; a holder already lost is not one (its reply was in flight)."""
        by = set(by)
        if effective_s < now_s - _EPS_S or not by:
            return None
        w = WatchedCommand(seq=seq, effective_s=effective_s, message=message, to=to, holders=by - self.lost_uavs)
        self.commands[seq] = w
        gone = sorted(by & self.lost_uavs)
        if gone and not w.holders:  # every holder lost while its reply was on the way: one resend
            self._unheld(w, gone[0], now_s)
        return w

    def on_lost(self, uav_id: int, *, now_s: float) -> list[WatchedCommand]:
        """UAV uav_id was lost at now_s: the commands it was the last holder of that were
        not due yet (to be resent now)."""
        self.lost_uavs.add(uav_id)
        out = []
        for w in self.commands.values():
            if uav_id not in w.holders:
                continue
            w.holders.discard(uav_id)
            if not w.holders and w.effective_s >= now_s - _EPS_S:
                self._unheld(w, uav_id, now_s)
                out.append(w)
        return out

    def waiting(self, *, now_s: float) -> list[WatchedCommand]:
        """The commands without a live holder whose time has not passed (to be sent again)."""
        return [w for w in self.commands.values() if self._is_waiting(w) and w.effective_s >= now_s - _EPS_S]

    def resent(self, seq: int, *, now_s: float, by: Iterable[int], reply: str | None = None) -> None:
        """The answer to a resend of `seq` at now_s: accepted by the UAVs `by` (empty: by
        none), `reply` the reason said, for the record."""
        w = self.commands[seq]
        rec = w.resends[-1]
        rec["attempts"] += 1
        by = set(by) - self.lost_uavs
        if reply is not None:
            rec["reply"] = reply
        if by and self._is_waiting(w):
            w.holders = by
            rec["accepted_by"] = min(by) if len(by) == 1 else sorted(by)
            rec["accepted_at_s"] = now_s

    def expire(self, *, now_s: float) -> list[WatchedCommand]:
        """The commands whose time has passed (effective_s < now_s) without a holder, each
        once: reported lost."""
        out = []
        for w in self.commands.values():
            if self._is_waiting(w) and w.effective_s < now_s - _EPS_S:
                w.lost = True
                out.append(w)
        return out

    @property
    def resent_commands(self) -> list[WatchedCommand]:
        """Every command that had to be resent, by seq."""
        return [w for _, w in sorted(self.commands.items()) if w.resends]

    def _is_waiting(self, w: WatchedCommand) -> bool:
        return not w.holders and not w.lost and bool(w.resends)

    @staticmethod
    def _unheld(w: WatchedCommand, uav_id: int, now_s: float) -> None:
        w.resends.append({"after_loss_of": uav_id, "lost_at_s": now_s, "attempts": 0, "accepted_by": None,
                          "accepted_at_s": None})


def resend_record(w: WatchedCommand) -> dict[str, Any]:
    """A resent command as the run reports list it (JSON-able): at_s (its effective_s),
    to, seq, resends, lost."""
    return {"at_s": w.effective_s, "kind": "leader", **({"to": w.to} if w.to is not None else {}), "seq": w.seq,
            "resends": [dict(r) for r in w.resends], "lost": w.lost}
