"""Republish a recording into another swarm id, on its original timing (or faster).

Keys are rewritten ``zenflock/<orig>/<rest>`` -> ``zenflock/<target>/<rest>`` (default
target ``<orig>-replay``, so a replay never mixes with a live swarm); payloads are sent
byte for byte as recorded (stamps included). Liveliness is recreated: a token
``uav/<id>/alive`` is declared for every UAV of the recording from the start, then the
recorded liveliness events are replayed (a recorded loss undeclares it, a reappearance
declares it again). Recorded Status replies are not republished as samples: a queryable
on ``uav/*/status`` answers with the latest replayed one, so `watch` and `status` work
against a replay. Zenoh DELETE samples are replayed as deletes.

Timing: the sample at recorded receive time T goes out at start + (T - T0) / speed.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ground_station.recorder import DELETE_SCHEMA, LIVELINESS_SCHEMA, RecordedMessage, iter_mcap
from zenflock import keys
from zenflock.errors import SchemaError, ZenflockError
from zenflock.messages import Status
from zenflock.net import Publisher, ZenohNode

log = logging.getLogger(__name__)
STATUS_SCHEMA = Status.SCHEMA


class ReplayError(ZenflockError, ValueError):
    """The recording cannot be replayed (empty, no zenflock keys, bad target)."""


@dataclass
class ReplayStats:
    published: int = 0
    deletes: int = 0
    liveliness_events: int = 0
    status_updates: int = 0
    skipped: int = 0
    uavs: tuple[int, ...] = ()
    source_swarm: str = ""
    target_swarm: str = ""


def rewrite_key(key: str, source: str, target: str) -> str | None:
    """`key` moved from swarm `source` to `target`, or None if it is not under it."""
    prefix = f"{keys.ROOT}/{source}/"
    if not key.startswith(prefix):
        return None
    return f"{keys.ROOT}/{target}/{key[len(prefix):]}"


def source_swarm(messages: list[RecordedMessage]) -> str:
    """The swarm id of a recording (the most frequent `zenflock/<swarm>/` prefix)."""
    counts: dict[str, int] = {}
    for m in messages:
        try:
            s = keys.swarm_from_key(m.topic)
        except SchemaError:
            continue
        counts[s] = counts.get(s, 0) + 1
    if not counts:
        raise ReplayError("the recording has no zenflock/<swarm>/... channels")
    return max(counts, key=lambda s: counts[s])


async def replay(
    node: ZenohNode,
    path: str | Path,
    *,
    target_swarm: str | None = None,
    speed: float = 1.0,
    stop: asyncio.Event | None = None,
    on_ready: Callable[[ReplayStats], None] | None = None,
    lead_in_s: float = 0.3,
    messages: list[RecordedMessage] | None = None,
) -> ReplayStats:
    """Replay `path` through `node` (see the module doc). `lead_in_s`: pause after the
    tokens are declared, so subscribers see the UAVs before their first states.
    `messages`: the recording already read from `path` (`iter_mcap`), not read again."""
    if not speed > 0:
        raise ReplayError(f"speed must be > 0, got {speed}")
    messages = sorted(iter_mcap(path) if messages is None else messages, key=lambda m: m.log_time_ns)
    if not messages:
        raise ReplayError(f"{path}: no messages")
    src = source_swarm(messages)
    dst = keys.validate_swarm(target_swarm if target_swarm is not None else f"{src}-replay")
    if dst == src:
        raise ReplayError(f"target swarm {dst!r} is the recording's own swarm; choose another")
    stats = ReplayStats(source_swarm=src, target_swarm=dst)
    uavs: set[int] = set()
    for m in messages:
        if m.topic.startswith(f"{keys.ROOT}/{src}/uav/"):
            with contextlib.suppress(SchemaError):
                uavs.add(keys.uav_id_from_key(m.topic))
    stats.uavs = tuple(sorted(uavs))
    stop = stop or asyncio.Event()
    tokens: dict[int, Any] = {u: node.liveliness_token(keys.alive(dst, u)) for u in stats.uavs}
    latest_status: dict[int, bytes] = {}
    pubs: dict[str, Publisher] = {}

    def status_handler(uid: int) -> Callable[[str, bytes], Awaitable[bytes]]:
        # The handler gets the query's key (often the wildcard uav/*/status): bind the id.
        async def answer(_key: str, _payload: bytes) -> bytes:
            if uid not in latest_status:
                raise LookupError(f"no recorded status of UAV {uid} yet")
            return latest_status[uid]
        return answer

    for u in stats.uavs:
        node.declare_queryable(keys.status(dst, u), status_handler(u))
    if on_ready is not None:
        on_ready(stats)
    await asyncio.sleep(lead_in_s)
    t0_ns = messages[0].log_time_ns
    start = time.monotonic()
    try:
        for m in messages:
            if stop.is_set():
                break
            due = start + (m.log_time_ns - t0_ns) / 1e9 / speed
            delay = due - time.monotonic()
            if delay > 0:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), delay)
                if stop.is_set():
                    break
            key = rewrite_key(m.topic, src, dst)
            if key is None:
                stats.skipped += 1
                continue
            if m.schema == LIVELINESS_SCHEMA:
                stats.liveliness_events += 1
                try:
                    ev = json.loads(m.data)
                    uid = keys.uav_id_from_key(key)
                except (ValueError, SchemaError):
                    continue
                if ev.get("kind") == "delete" and uid in tokens:
                    with contextlib.suppress(Exception):
                        tokens.pop(uid).undeclare()
                elif ev.get("kind") == "put" and uid not in tokens:
                    tokens[uid] = node.liveliness_token(key)
                continue
            if m.schema == STATUS_SCHEMA and key.endswith("/status"):
                with contextlib.suppress(SchemaError):
                    latest_status[keys.uav_id_from_key(key)] = m.data
                    stats.status_updates += 1
                continue
            pub = pubs.get(key)
            if pub is None:
                pub = pubs[key] = node.publisher(key, congestion="block")
            if m.schema == DELETE_SCHEMA:
                pub.delete()
                stats.deletes += 1
                continue
            pub.put(m.data)
            stats.published += 1
    finally:
        for tok in tokens.values():
            with contextlib.suppress(Exception):
                tok.undeclare()
    return stats
