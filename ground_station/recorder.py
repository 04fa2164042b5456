"""Record every sample of a swarm into an MCAP file, and read such files back.

One MCAP channel per Zenoh key (topic = the key, e.g. ``zenflock/demo/uav/2/state``),
message encoding "json" (the payload bytes exactly as received), and a "jsonschema" schema
per message type, generated from the dataclasses of `zenflock.messages` (schema name =
the message's SCHEMA, e.g. ``zenflock.State/1``), which is what Foxglove needs to browse
and plot JSON channels. Liveliness events of `uav/*/alive` get their own channel per key
(schema ``zenflock.gcs.Liveliness/1``: kind put/delete); Zenoh DELETE samples go to
``<key>`` with schema ``zenflock.gcs.Delete/1``. The agents' `uav/<id>/status` queryables
are polled every `status_period_s` and the replies recorded on their keys. A payload that
does not decode is still recorded, on a schema-less channel of its key ("json" if it is
JSON, else encoding "application/octet-stream"), and counted in `stats.undecodable`.

Times: log_time = receive time (UNIX ns of the recorder's wall clock); publish_time = the
message's `stamp_s` in ns (sim time in lockstep), or log_time when it has none.

Crash safety: the file is written without chunks (records go straight to the file), and
flushed every `flush_interval_s`, so a recorder killed with SIGKILL leaves a file whose
records are all readable up to the last flush; `iter_mcap` reads such a truncated file
(mcap's own reader needs the footer). A clean stop (`stop` event, SIGINT/SIGTERM in the
CLI) writes the summary, and the file is a complete, indexed MCAP.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import logging
import time
import types
import typing
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Literal

from mcap.exceptions import McapError
from mcap.reader import StreamReader, make_reader
from mcap.records import Channel, Schema
from mcap.records import Message as McapMessage
from mcap.writer import CompressionType, Writer

from zenflock import keys
from zenflock.errors import SchemaError, ZenflockError
from zenflock.messages import Message, decode, message_types
from zenflock.net import ZenohNode

log = logging.getLogger(__name__)

JSON = "json"
JSONSCHEMA = "jsonschema"
RAW_ENCODING = "application/octet-stream"
LIVELINESS_SCHEMA = "zenflock.gcs.Liveliness/1"
DELETE_SCHEMA = "zenflock.gcs.Delete/1"
PROFILE = ""
LIBRARY = "zenflock ground_station.recorder"


class RecordingError(ZenflockError, OSError):
    """The recording file cannot be written or read."""


# ---------------------------------------------------------------------------------------
# JSON schemas from the message dataclasses
# ---------------------------------------------------------------------------------------

def _json_type(tp: Any) -> dict[str, Any]:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is float:
        return {"type": "number"}
    if tp is int:
        return {"type": "integer"}
    if tp is bool:
        return {"type": "boolean"}
    if tp is str:
        return {"type": "string"}
    if origin is Literal:
        return {"type": "string", "enum": list(args)}
    if origin in (types.UnionType, typing.Union):
        inner = [a for a in args if a is not type(None)]
        sub = _json_type(inner[0]) if len(inner) == 1 else {"anyOf": [_json_type(a) for a in inner]}
        return {"anyOf": [sub, {"type": "null"}]}
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return {"type": "array", "items": _json_type(args[0])}
        return {"type": "array", "items": _json_type(args[0]) if len(set(args)) == 1 else {},
                "minItems": len(args), "maxItems": len(args)}
    if origin is list:
        return {"type": "array", "items": _json_type(args[0]) if args else {}}
    if origin is dict:
        return {"type": "object", "additionalProperties": _json_type(args[1]) if args else {}}
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return _object_schema(tp)
    return {}


def _object_schema(cls: type) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    props: dict[str, Any] = {}
    required: list[str] = []
    for f in dataclasses.fields(cls):
        sub = _json_type(hints[f.name])
        lo, hi = f.metadata.get("lo"), f.metadata.get("hi")
        if sub.get("type") in ("number", "integer"):
            if lo is not None:
                sub["minimum"] = lo
            if hi is not None:
                sub["maximum"] = hi
        props[f.metadata.get("key", f.name)] = sub
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            required.append(f.name)
    out: dict[str, Any] = {"type": "object", "title": cls.__name__, "properties": props}
    if required:
        out["required"] = required
    return out


def message_json_schema(cls: type[Message]) -> dict[str, Any]:
    """A JSON Schema (draft 2020-12) of a wire message: its fields with types, bounds
    and required members, plus the constant `schema` member."""
    sch = _object_schema(cls)
    sch["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    sch["properties"] = {"schema": {"type": "string", "const": cls.SCHEMA}, **sch["properties"]}
    sch["required"] = ["schema", *sch.get("required", [])]
    return sch


LIVELINESS_JSON_SCHEMA: dict[str, Any] = {
    "type": "object", "title": "Liveliness",
    "properties": {
        "schema": {"type": "string", "const": LIVELINESS_SCHEMA},
        "kind": {"type": "string", "enum": ["put", "delete"]},
        "key": {"type": "string"}, "uav_id": {"type": ["integer", "null"]},
        "stamp_s": {"type": "number"},
    },
    "required": ["schema", "kind", "key", "stamp_s"],
}
DELETE_JSON_SCHEMA: dict[str, Any] = {
    "type": "object", "title": "Delete",
    "properties": {"schema": {"type": "string", "const": DELETE_SCHEMA}, "key": {"type": "string"},
                   "stamp_s": {"type": "number"}},
    "required": ["schema", "key", "stamp_s"],
}


# ---------------------------------------------------------------------------------------
# The file writer (synchronous, no network)
# ---------------------------------------------------------------------------------------

@dataclass
class RecordStats:
    """Counters of a recording."""

    messages: int = 0
    undecodable: int = 0
    liveliness_events: int = 0
    deletes: int = 0
    status_replies: int = 0
    dropped: int = 0  # samples lost in the recorder's own queues (consumer too slow)
    channels: int = 0
    by_schema: dict[str, int] = field(default_factory=dict)


class McapSink:
    """An unchunked MCAP writer keyed by Zenoh key; `write_*` are synchronous.

    Channels are registered on first use: (key, schema name) -> channel id.
    """

    def __init__(self, path: str | Path, *, flush_interval_s: float = 0.2) -> None:
        self.path = Path(path)
        try:
            self._file: IO[bytes] = open(self.path, "wb")
        except OSError as e:
            raise RecordingError(f"{self.path}: cannot write: {e.strerror or e}") from None
        self._writer = Writer(self._file, use_chunking=False, compression=CompressionType.NONE)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self._closed = False
        self.stats = RecordStats()
        self._types = message_types()

    def _schema_id(self, name: str) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            if name == LIVELINESS_SCHEMA:
                body = LIVELINESS_JSON_SCHEMA
            elif name == DELETE_SCHEMA:
                body = DELETE_JSON_SCHEMA
            else:
                body = message_json_schema(self._types[name])
            sid = self._writer.register_schema(name=name, encoding=JSONSCHEMA,
                                               data=json.dumps(body, separators=(",", ":")).encode())
            self._schemas[name] = sid
        return sid

    def _channel_id(self, key: str, schema: str, encoding: str = JSON) -> int:
        cid = self._channels.get((key, schema))
        if cid is None:
            sid = self._schema_id(schema) if schema else 0
            cid = self._writer.register_channel(topic=key, message_encoding=encoding, schema_id=sid)
            self._channels[(key, schema)] = cid
            self.stats.channels += 1
        return cid

    def _add(self, cid: int, data: bytes, log_ns: int, pub_ns: int, schema: str) -> None:
        if self._closed:
            return
        self._writer.add_message(channel_id=cid, log_time=log_ns, data=data, publish_time=pub_ns)
        self.stats.messages += 1
        self.stats.by_schema[schema] = self.stats.by_schema.get(schema, 0) + 1
        self._maybe_flush()

    def write_sample(self, key: str, payload: bytes, *, log_time_ns: int | None = None) -> Message | None:
        """Record one PUT sample; returns the decoded message (None if undecodable)."""
        log_ns = time.time_ns() if log_time_ns is None else log_time_ns
        try:
            msg = decode(payload)
        except SchemaError:
            self.stats.undecodable += 1
            try:
                json.loads(payload)
                enc = JSON
            except (ValueError, UnicodeDecodeError):
                enc = RAW_ENCODING
            self._add(self._raw_channel(key, enc), payload, log_ns, log_ns, "<undecodable>")
            return None
        stamp = getattr(msg, "stamp_s", None)
        pub_ns = int(stamp * 1e9) if isinstance(stamp, float) and stamp >= 0.0 else log_ns
        self._add(self._channel_id(key, msg.SCHEMA), payload, log_ns, pub_ns, msg.SCHEMA)
        return msg

    def _raw_channel(self, key: str, encoding: str) -> int:
        tag = f"<raw:{encoding}>"
        cid = self._channels.get((key, tag))
        if cid is None:
            cid = self._writer.register_channel(topic=key, message_encoding=encoding, schema_id=0)
            self._channels[(key, tag)] = cid
            self.stats.channels += 1
        return cid

    def write_delete(self, key: str, *, log_time_ns: int | None = None) -> None:
        """Record a Zenoh DELETE sample of `key`."""
        log_ns = time.time_ns() if log_time_ns is None else log_time_ns
        body = {"schema": DELETE_SCHEMA, "key": key, "stamp_s": log_ns / 1e9}
        self.stats.deletes += 1
        self._add(self._channel_id(key, DELETE_SCHEMA), json.dumps(body).encode(), log_ns, log_ns, DELETE_SCHEMA)

    def write_liveliness(self, kind: str, key: str, *, log_time_ns: int | None = None) -> None:
        """Record a liveliness token appearing ("put") or disappearing ("delete")."""
        log_ns = time.time_ns() if log_time_ns is None else log_time_ns
        try:
            uid: int | None = keys.uav_id_from_key(key)
        except SchemaError:
            uid = None
        body = {"schema": LIVELINESS_SCHEMA, "kind": kind, "key": key, "uav_id": uid, "stamp_s": log_ns / 1e9}
        self.stats.liveliness_events += 1
        self._add(self._channel_id(key, LIVELINESS_SCHEMA), json.dumps(body).encode(), log_ns, log_ns,
                  LIVELINESS_SCHEMA)

    def _maybe_flush(self) -> None:
        now = time.monotonic()
        if now - self._last_flush >= self._flush_interval_s:
            self.flush()

    def flush(self) -> None:
        if not self._closed:
            self._file.flush()
            self._last_flush = time.monotonic()

    def close(self) -> None:
        """Write the summary and close the file (a complete MCAP); safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()


# ---------------------------------------------------------------------------------------
# The recorder (asyncio, over a ZenohNode)
# ---------------------------------------------------------------------------------------

class Recorder:
    """Record `zenflock/<swarm>/**`, liveliness of `uav/*/alive` and polled status replies
    of a swarm into `path` until `stop` is set or `duration_s` passed.

        settings = NetSecurity.secure(keys_dir, "demo").client("observer", connect=[ep])
        async with ZenohNode(settings) as node:
            stats = await Recorder("run.mcap", swarm="demo").run(node, stop=event)

    `progress(stats)` is called about once a second (the CLI prints it to stderr).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        swarm: str,
        status_period_s: float | None = 1.0,
        flush_interval_s: float = 0.2,
        queue_size: int = 65536,
    ) -> None:
        self.path = Path(path)
        self.swarm = keys.validate_swarm(swarm)
        self.status_period_s = status_period_s
        self.flush_interval_s = flush_interval_s
        self.queue_size = queue_size
        self.stats = RecordStats()
        self.ready = asyncio.Event()  # set once subscribed

    async def run(
        self,
        node: ZenohNode,
        *,
        stop: asyncio.Event | None = None,
        duration_s: float | None = None,
        progress: Callable[[RecordStats], None] | None = None,
    ) -> RecordStats:
        sink = McapSink(self.path, flush_interval_s=self.flush_interval_s)
        self.stats = sink.stats
        stop = stop or asyncio.Event()
        data = node.subscribe(keys.everything(self.swarm), maxsize=self.queue_size)
        alive = node.liveliness_subscribe(keys.all_alive(self.swarm), history=True, maxsize=4096)
        tasks: list[asyncio.Task[None]] = []

        async def pump_data() -> None:
            async for s in data:
                if s.kind == "delete":
                    sink.write_delete(s.key)
                else:
                    sink.write_sample(s.key, s.payload)

        async def pump_alive() -> None:
            async for ev in alive:
                sink.write_liveliness(ev.kind, ev.key)

        async def poll_status() -> None:
            assert self.status_period_s is not None
            selector = f"{keys.all_status(self.swarm)}?_time=[..]"
            while True:
                try:
                    replies = await node.get(selector, timeout_s=min(1.0, self.status_period_s))
                except ZenflockError as e:
                    log.debug("status poll failed: %s", e)
                    replies = []
                for r in replies:
                    if r.ok:
                        sink.write_sample(r.key, r.payload)
                        sink.stats.status_replies += 1
                await asyncio.sleep(self.status_period_s)

        async def report() -> None:
            while True:
                await asyncio.sleep(1.0)
                sink.stats.dropped = data.dropped + alive.dropped
                if progress is not None:
                    progress(sink.stats)

        try:
            tasks = [asyncio.create_task(pump_data()), asyncio.create_task(pump_alive()),
                     asyncio.create_task(report())]
            if self.status_period_s:
                tasks.append(asyncio.create_task(poll_status()))
            self.ready.set()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), duration_s)
        finally:
            data.close()
            alive.close()
            for t in tasks:
                t.cancel()
            for t in tasks:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await t
            # what was queued before the stop is still written
            for s in data.drain():
                if s.kind == "delete":
                    sink.write_delete(s.key)
                else:
                    sink.write_sample(s.key, s.payload)
            for ev in alive.drain():
                sink.write_liveliness(ev.kind, ev.key)
            sink.stats.dropped = data.dropped + alive.dropped
            sink.close()
        return sink.stats


# ---------------------------------------------------------------------------------------
# Reading back
# ---------------------------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class RecordedMessage:
    """One recorded message: topic (Zenoh key), schema name ('' if schema-less), message
    encoding, times (ns), payload bytes."""

    topic: str
    schema: str
    encoding: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes

    def json(self) -> Any:
        return json.loads(self.data)


def iter_mcap(path: str | Path) -> Iterator[RecordedMessage]:
    """Every message of an MCAP file in file order, also of a file cut short by a crash
    (reading stops at the first incomplete record)."""
    try:
        f = open(path, "rb")
    except OSError as e:
        raise RecordingError(f"{path}: cannot read: {e.strerror or e}") from None
    with f:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, McapMessage):
                    ch = channels.get(rec.channel_id)
                    if ch is None:
                        continue
                    sch = schemas.get(ch.schema_id)
                    yield RecordedMessage(ch.topic, sch.name if sch else "", ch.message_encoding,
                                          rec.log_time, rec.publish_time, rec.data)
        except (McapError, EOFError, ValueError, OSError) as e:
            log.info("%s: stopped reading at a truncated record (%s)", path, type(e).__name__)
        except Exception as e:  # the mcap stream reader raises assorted errors on a cut tail
            log.info("%s: stopped reading (%r)", path, e)


def is_complete_mcap(path: str | Path) -> bool:
    """True when mcap's indexed reader accepts the file (it has its summary/footer)."""
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            reader.get_summary()
            for _ in reader.iter_messages():
                pass
        return True
    except Exception:
        return False


def decoded_messages(path: str | Path) -> Iterator[tuple[RecordedMessage, Message]]:
    """(record, typed message) for every recorded zenflock message that decodes."""
    for rec in iter_mcap(path):
        if rec.encoding != JSON or not rec.schema or rec.schema.startswith("zenflock.gcs."):
            continue
        try:
            yield rec, decode(rec.data)
        except SchemaError:
            continue
