"""asyncio boundary over a Zenoh session (zenoh-python has no asyncio API).

Threading model, in the aiomqtt manner:
- Zenoh calls our callbacks on its own threads. A callback only converts the sample to
  plain Python values and hands it to the event loop with ``loop.call_soon_threadsafe``;
  everything else (queues, counters of a subscription, query handlers) lives on the loop.
- Queues are bounded: when a consumer is slow the OLDEST item is dropped and counted.
- A callback that fires after the loop is closed is counted (``late_callbacks``), never
  raised into zenoh (which would only print it).
- Blocking zenoh calls (``zenoh.open``, undeclare + ``session.close``) run in a worker
  thread; the session is closed on ``__aexit__`` even when the task is cancelled, and
  before the loop can end (a process with an unclosed session hangs at exit).

Payloads are bytes in and out; key expressions are strings. Timestamps are the HLC
stamp of the sample as UNIX seconds (float), or None when the sender did not stamp.
"""

from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import logging
import os
import threading
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Mapping
from typing import Any, Generic, Literal, NamedTuple, TypeVar

import zenoh

from zenflock.errors import ZenflockError
from zenflock.net.zconfig import to_config

log = logging.getLogger(__name__)

T = TypeVar("T")

#: ``ZENFLOCK_ZENOH_CALLBACKS=direct`` runs the subscriptions' callbacks on zenoh's own
#: receive thread (`zenoh.handlers.Callback(indirect=False)`, unstable in zenoh-python 1.x)
#: instead of one Python thread per subscriber (the default, "thread"): one thread hop less
#: per sample; the callback only converts and queues, it never blocks. A measured option
#: (issue 15), not the default.
CALLBACKS_ENV = "ZENFLOCK_ZENOH_CALLBACKS"


def _handler(fn: Callable[[Any], None]) -> Any:
    """The zenoh handler of a subscription callback, as CALLBACKS_ENV asks."""
    mode = os.environ.get(CALLBACKS_ENV, "thread")
    if mode == "thread":
        return fn
    if mode == "direct":
        return zenoh.handlers.Callback(fn, indirect=False)
    raise ZenflockError(f"{CALLBACKS_ENV}={mode!r}: expected 'thread' or 'direct'")

QueryHandler = Callable[[str, bytes], Awaitable[bytes]]

_PRIORITIES: dict[str, zenoh.Priority] = {
    "real_time": zenoh.Priority.REAL_TIME,
    "interactive_high": zenoh.Priority.INTERACTIVE_HIGH,
    "interactive_low": zenoh.Priority.INTERACTIVE_LOW,
    "data_high": zenoh.Priority.DATA_HIGH,
    "data": zenoh.Priority.DATA,
    "data_low": zenoh.Priority.DATA_LOW,
    "background": zenoh.Priority.BACKGROUND,
}
_CONGESTION: dict[str, zenoh.CongestionControl] = {
    "drop": zenoh.CongestionControl.DROP,
    "block": zenoh.CongestionControl.BLOCK,
}


class NetError(ZenflockError, ConnectionError):
    """A Zenoh operation failed (translated from ``zenoh.ZError``)."""


class NodeClosedError(NetError):
    """The node (or the subscription) is closed or not open yet."""


class Sample(NamedTuple):
    """One received sample. `timestamp`: HLC stamp in UNIX seconds, or None."""

    key: str
    payload: bytes
    timestamp: float | None
    kind: Literal["put", "delete"]


class LivelinessEvent(NamedTuple):
    """A liveliness token appeared ("put") or disappeared ("delete")."""

    kind: Literal["put", "delete"]
    key: str


class Reply(NamedTuple):
    """One reply to a get. `ok` False: an error reply, `payload` is its message."""

    key: str
    payload: bytes
    ok: bool


class NodeInfo(NamedTuple):
    """Who this session is and whom it is linked to (ids as hex strings)."""

    zid: str
    routers: list[str]
    peers: list[str]


class _Counters:
    """Counters updated from the loop and from zenoh threads (so behind a lock)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._values: collections.Counter[str] = collections.Counter()

    def add(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._values[name] += n

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._values)


def _kind(sample_kind: zenoh.SampleKind) -> Literal["put", "delete"]:
    return "delete" if sample_kind == zenoh.SampleKind.DELETE else "put"


def _stamp_s(ts: zenoh.Timestamp | None) -> float | None:
    return None if ts is None else ts.get_time_as_ntp64().as_secs_f64()


def _to_sample(s: zenoh.Sample) -> Sample:
    return Sample(str(s.key_expr), s.payload.to_bytes(), _stamp_s(s.timestamp), _kind(s.kind))


def _to_liveliness(s: zenoh.Sample) -> LivelinessEvent:
    return LivelinessEvent(_kind(s.kind), str(s.key_expr))


class Subscription(Generic[T]):
    """Bounded queue fed from zenoh threads; consumed on the loop.

    ``await sub.get()`` or ``async for item in sub``. When full, the oldest item is
    dropped and counted in `dropped`. After `close()` the items already queued are
    still delivered, then iteration stops (``get()`` raises NodeClosedError).

    ``polled=True``: no loop wake-up at all; the consumer takes what came with `poll()`
    from a loop of its own (the realtime agent's tick), each item with its arrival time.
    ``consumer=f``: each item is handed to ``f(item)`` on the loop in the hand-off itself
    (no queue, no task to wake: one loop iteration from zenoh's thread to the consumer);
    an exception of `f` is logged and counted (``consumer_errors``), the next item goes on.
    """

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        key_expr: str,
        *,
        maxsize: int = 256,
        convert: Callable[[Any], T],
        counters: _Counters | None = None,
        polled: bool = False,
        consumer: Callable[[T], None] | None = None,
    ) -> None:
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        if polled and consumer is not None:
            raise ValueError("a subscription is polled or has a consumer, not both")
        self.key_expr = key_expr
        self.maxsize = maxsize
        self.received = 0
        self.dropped = 0
        self._loop = loop
        self._convert = convert
        self._items: collections.deque[T] = collections.deque()
        self._inbox: collections.deque[T] = collections.deque()  # zenoh threads -> loop
        self._flush_pending = False
        self.handoffs = 0  # loop wake-ups that delivered `received` items
        self._waiters: collections.deque[asyncio.Future[None]] = collections.deque()
        self._closed = False
        self._counters = counters or _Counters()
        self._undeclare: Callable[[], None] | None = None
        self.polled = polled
        self._consumer = consumer
        self._arrivals: collections.deque[tuple[float, T]] = collections.deque()  # polled: (time.time(), item)

    # -- zenoh thread side --------------------------------------------------------
    def _on_zenoh(self, raw: Any) -> None:
        """Zenoh callback: convert, hand to the loop, nothing else."""
        try:
            item = self._convert(raw)
        except Exception:  # a malformed sample must not kill zenoh's thread
            self._counters.add("convert_errors")
            log.exception("could not convert a sample on %s", self.key_expr)
            return
        self.push_threadsafe(item)

    def push_threadsafe(self, item: T) -> None:
        """Hand `item` to the loop from any thread (counted if the loop is gone).

        Samples that arrive while a hand-off is already pending ride with it: one loop
        wake-up (a write to the loop's self-pipe, a Handle) per batch, not per sample
        (issue 15: the states of N-1 neighbours arrive in bursts). The inbox is a deque
        (append/popleft are atomic); the flag is cleared on the loop before the inbox is
        drained, so a sample appended after the drain schedules the next hand-off.
        A polled subscription only queues the item with its arrival time."""
        if self.polled:
            self._arrivals.append((time.time(), item))
            return
        self._inbox.append(item)
        if self._flush_pending:
            return
        self._flush_pending = True
        try:
            self._loop.call_soon_threadsafe(self._flush)
        except RuntimeError:  # loop closed: nobody left to deliver to
            self._flush_pending = False
            self._counters.add("late_callbacks", len(self._inbox))
            self._inbox.clear()

    # -- loop side ----------------------------------------------------------------
    def _flush(self) -> None:
        self._flush_pending = False
        self.handoffs += 1
        inbox = self._inbox
        consumer = self._consumer
        if consumer is None:
            while inbox:
                self._push(inbox.popleft())
            return
        while inbox:
            item = inbox.popleft()
            if self._closed:
                continue
            self.received += 1
            try:
                consumer(item)
            except Exception:  # a consumer bug must not lose the rest of the burst
                self._counters.add("consumer_errors")
                log.exception("the consumer of %s failed", self.key_expr)

    def _push(self, item: T) -> None:
        if self._closed:
            return
        self.received += 1
        if len(self._items) >= self.maxsize:
            self._items.popleft()
            self.dropped += 1
            self._counters.add("dropped")
        self._items.append(item)
        self._wake_one()

    def _wake_one(self) -> None:
        while self._waiters:
            fut = self._waiters.popleft()
            if not fut.done():
                fut.set_result(None)
                return

    def qsize(self) -> int:
        return len(self._items)

    @property
    def closed(self) -> bool:
        return self._closed

    def get_nowait(self) -> T:
        """The oldest queued item; IndexError when empty (NodeClosedError once closed)."""
        if self._items:
            return self._items.popleft()
        if self._closed:
            raise NodeClosedError(f"subscription on {self.key_expr} is closed")
        raise IndexError("subscription queue is empty")

    async def get(self) -> T:
        """Wait for the next item."""
        while not self._items:
            if self._closed:
                raise NodeClosedError(f"subscription on {self.key_expr} is closed")
            fut: asyncio.Future[None] = self._loop.create_future()
            self._waiters.append(fut)
            try:
                await fut
            except asyncio.CancelledError:
                # Pass a wake-up meant for us on to another waiter.
                if fut.done() and not fut.cancelled() and self._items:
                    self._wake_one()
                raise
        return self._items.popleft()

    def poll(self) -> list[tuple[float, T]]:
        """A polled subscription's items that came since the last poll, oldest first, each
        as (arrival time: time.time() on the zenoh thread (s), item); never waits. The
        newest `maxsize` are kept, older ones dropped and counted like a full queue's.

        The states of N-1 neighbours at 20 Hz then cost no loop wake-up of their own
        (issue 15): the tick that uses them takes them, as a FIFO drained by the tick."""
        arrivals = self._arrivals
        out = [arrivals.popleft() for _ in range(len(arrivals))]
        self.received += len(out)
        extra = len(out) - self.maxsize
        if extra > 0:
            del out[:extra]
            self.dropped += extra
            self._counters.add("dropped", extra)
        return out

    def drain(self) -> list[T]:
        """Every queued item, oldest first, without waiting."""
        out = list(self._items)
        self._items.clear()
        return out

    def __aiter__(self) -> AsyncIterator[T]:
        return self._iterate()

    async def _iterate(self) -> AsyncIterator[T]:
        while True:
            try:
                yield await self.get()
            except NodeClosedError:
                return

    def _mark_closed(self) -> None:
        """Stop accepting items and wake every waiter (loop thread)."""
        self._closed = True
        while self._waiters:
            fut = self._waiters.popleft()
            if not fut.done():
                fut.set_result(None)

    def close(self) -> None:
        """Undeclare the zenoh subscriber; queued items remain readable (call on the loop)."""
        self._mark_closed()
        self._undeclare_zenoh()

    def _undeclare_zenoh(self) -> None:
        undeclare, self._undeclare = self._undeclare, None
        if undeclare is not None:
            try:
                undeclare()
            except zenoh.ZError as exc:
                log.debug("undeclare of %s failed: %s", self.key_expr, exc)


class Publisher:
    """A declared publisher; `put` is thread-safe and does not wait for delivery.

    With congestion "drop" (zenoh's default) a full transmit queue drops the message at
    the sender, silently; with "block" the call waits for the queue (it may then block
    the event loop for as long as the network is congested).
    """

    def __init__(self, node: ZenohNode, key: str, publisher: zenoh.Publisher) -> None:
        self.key = key
        self._node = node
        self._pub = publisher
        self._closed = False
        self.sent = 0

    def put(self, payload: bytes, *, stamp: bool = False) -> None:
        """Publish `payload`; `stamp` adds an HLC timestamp from the session."""
        if self._closed:
            raise NodeClosedError(f"publisher on {self.key} is closed")
        try:
            if stamp:
                self._pub.put(payload, timestamp=self._node._session_or_raise().new_timestamp())
            else:
                self._pub.put(payload)
        except zenoh.ZError as exc:
            self._node._counters.add("put_errors")
            raise NetError(f"put on {self.key} failed: {exc}") from exc
        self.sent += 1
        self._node._counters.add("published")

    def delete(self) -> None:
        if self._closed:
            raise NodeClosedError(f"publisher on {self.key} is closed")
        try:
            self._pub.delete()
        except zenoh.ZError as exc:
            raise NetError(f"delete on {self.key} failed: {exc}") from exc

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._pub.undeclare()
        except zenoh.ZError as exc:
            log.debug("undeclare of publisher %s failed: %s", self.key, exc)


class Queryable:
    """A declared queryable; `close()` undeclares it."""

    def __init__(self, key_expr: str) -> None:
        self.key_expr = key_expr
        self.handled = 0
        self.errors = 0
        self.timeouts = 0
        self._zq: zenoh.Queryable[Any] | None = None
        self._closed = False

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        zq, self._zq = self._zq, None
        if zq is not None:
            try:
                zq.undeclare()
            except zenoh.ZError as exc:
                log.debug("undeclare of queryable %s failed: %s", self.key_expr, exc)


class ZenohNode:
    """One Zenoh session as an async context manager.

    ``async with ZenohNode(peer_config(...)) as node: ...``. `config` is a
    ``zenoh.Config``, a settings dict from `zenflock.net.zconfig` or JSON5 text.
    `reply_timeout_s`: how long a queryable handler may take before an error reply.
    """

    def __init__(
        self,
        config: zenoh.Config | Mapping[str, Any] | str,
        *,
        loop: asyncio.AbstractEventLoop | None = None,
        name: str = "node",
        open_timeout_s: float = 15.0,
        close_timeout_s: float = 10.0,
        reply_timeout_s: float = 5.0,
    ) -> None:
        self.name = name
        self._config = config
        self._loop = loop
        self._open_timeout_s = open_timeout_s
        self._close_timeout_s = close_timeout_s
        self._reply_timeout_s = reply_timeout_s
        self._session: zenoh.Session | None = None
        self._closing = False
        self._executor: concurrent.futures.ThreadPoolExecutor | None = None
        self._counters = _Counters()
        self._subs: list[Subscription[Any]] = []
        self._pubs: list[Publisher] = []
        self._queryables: list[Queryable] = []
        self._tokens: list[zenoh.LivelinessToken] = []
        self._query_tasks: set[asyncio.Task[None]] = set()

    # -- lifecycle --------------------------------------------------------------------
    async def __aenter__(self) -> ZenohNode:
        await self.open()
        return self

    async def __aexit__(self, *_exc: object) -> None:
        await self.aclose()

    async def open(self) -> None:
        """Open the session in a worker thread (``zenoh.open`` can block)."""
        if self._session is not None:
            return
        if self._loop is None:
            self._loop = asyncio.get_running_loop()
        cfg = to_config(self._config)
        self._executor = concurrent.futures.ThreadPoolExecutor(
            max_workers=1, thread_name_prefix=f"zenflock-net-{self.name}"
        )
        cf = self._executor.submit(zenoh.open, cfg)
        try:
            session = await asyncio.wait_for(
                asyncio.shield(asyncio.wrap_future(cf)), self._open_timeout_s
            )
        except BaseException as exc:
            # Cancelled or timed out while zenoh.open runs: close it whenever it returns.
            cf.add_done_callback(_close_if_opened)
            self._executor.shutdown(wait=False)
            self._executor = None
            if isinstance(exc, zenoh.ZError):
                raise NetError(f"{self.name}: cannot open zenoh session: {exc}") from exc
            if isinstance(exc, TimeoutError):
                raise NetError(
                    f"{self.name}: zenoh.open took more than {self._open_timeout_s} s"
                ) from exc
            raise
        self._session = session
        log.info("%s: zenoh session %s open", self.name, session.zid())

    async def aclose(self) -> None:
        """Undeclare everything and close the session; safe to call twice.

        The blocking part runs in the worker thread. If this task is cancelled while
        waiting, the close is still waited for (blocking the loop, bounded by
        `close_timeout_s`) so the session never outlives the loop.
        """
        session = self._session
        if session is None or self._closing:
            return
        self._closing = True
        for task in list(self._query_tasks):
            task.cancel()
        for sub in self._subs:
            sub._mark_closed()
        executor = self._executor
        assert executor is not None
        cf = executor.submit(self._teardown, session)
        try:
            await asyncio.shield(asyncio.wrap_future(cf))
        except asyncio.CancelledError:
            try:
                cf.result(timeout=self._close_timeout_s)
            except Exception:
                log.exception("%s: closing the zenoh session failed", self.name)
            raise
        except Exception:
            log.exception("%s: closing the zenoh session failed", self.name)
        finally:
            self._session = None
            executor.shutdown(wait=False)
            self._executor = None
        log.info("%s: zenoh session closed", self.name)

    def _teardown(self, session: zenoh.Session) -> None:
        """Worker thread: undeclare every entity, then close the session."""
        for sub in self._subs:
            sub._undeclare_zenoh()
        for q in self._queryables:
            q.close()
        for pub in self._pubs:
            pub.close()
        for tok in self._tokens:
            try:
                tok.undeclare()
            except zenoh.ZError as exc:
                log.debug("undeclare of a token failed: %s", exc)
        self._subs.clear()
        self._queryables.clear()
        self._pubs.clear()
        self._tokens.clear()
        session.close()

    @property
    def is_open(self) -> bool:
        return self._session is not None and not self._closing

    def _session_or_raise(self) -> zenoh.Session:
        if self._session is None or self._closing:
            raise NodeClosedError(f"{self.name}: zenoh session is not open")
        return self._session

    def _loop_or_raise(self) -> asyncio.AbstractEventLoop:
        if self._loop is None:
            raise NodeClosedError(f"{self.name}: not opened")
        return self._loop

    @property
    def counters(self) -> dict[str, int]:
        """Snapshot: published, put_errors, dropped (all subscriptions), late_callbacks,
        queries, query_errors, query_timeouts, gets, get_replies, get_errors..."""
        return self._counters.snapshot()

    def info(self) -> NodeInfo:
        """Own id and currently linked routers and peers (a reconnect shows up here)."""
        info = self._session_or_raise().info
        return NodeInfo(
            str(info.zid()),
            [str(z) for z in info.routers_zid()],
            [str(z) for z in info.peers_zid()],
        )

    # -- publish ----------------------------------------------------------------------
    def publisher(
        self,
        key: str,
        *,
        express: bool = True,
        congestion: Literal["drop", "block"] = "drop",
        priority: str | zenoh.Priority = "data",
        reliable: bool = True,
    ) -> Publisher:
        """Declare a publisher on `key` (express: no batching delay)."""
        session = self._session_or_raise()
        try:
            cc = _CONGESTION[congestion]
            prio = priority if isinstance(priority, zenoh.Priority) else _PRIORITIES[priority]
        except KeyError as exc:
            raise ValueError(f"unknown QoS value {exc.args[0]!r}") from None
        try:
            zpub = session.declare_publisher(
                key,
                congestion_control=cc,
                priority=prio,
                express=express,
                reliability=zenoh.Reliability.RELIABLE
                if reliable
                else zenoh.Reliability.BEST_EFFORT,
            )
        except zenoh.ZError as exc:
            raise NetError(f"cannot declare publisher on {key}: {exc}") from exc
        pub = Publisher(self, key, zpub)
        self._pubs.append(pub)
        return pub

    def put(self, key: str, payload: bytes, *, stamp: bool = False, express: bool = True) -> None:
        """One-off put (declare a `publisher` for a stream)."""
        session = self._session_or_raise()
        try:
            if stamp:
                session.put(key, payload, express=express, timestamp=session.new_timestamp())
            else:
                session.put(key, payload, express=express)
        except zenoh.ZError as exc:
            self._counters.add("put_errors")
            raise NetError(f"put on {key} failed: {exc}") from exc
        self._counters.add("published")

    # -- subscribe --------------------------------------------------------------------
    def subscribe(self, key_expr: str, *, maxsize: int = 256, remote_only: bool = False,
                  polled: bool = False, consumer: Callable[[Sample], None] | None = None) -> Subscription[Sample]:
        """Subscribe to `key_expr`; items are `Sample` (key, payload, timestamp, kind).
        remote_only: samples put by this session itself are not delivered; polled: taken
        by `Subscription.poll` from the consumer's own loop, no wake-up per sample;
        consumer: called with each sample on the loop as it is handed over (no queue)."""
        session = self._session_or_raise()
        sub: Subscription[Sample] = Subscription(
            self._loop_or_raise(),
            key_expr,
            maxsize=maxsize,
            convert=_to_sample,
            counters=self._counters,
            polled=polled,
            consumer=consumer,
        )
        try:
            zsub = session.declare_subscriber(
                key_expr, _handler(sub._on_zenoh),
                allowed_origin=zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY)
        except zenoh.ZError as exc:
            raise NetError(f"cannot subscribe to {key_expr}: {exc}") from exc
        sub._undeclare = zsub.undeclare
        self._subs.append(sub)
        return sub

    # -- liveliness ---------------------------------------------------------------------
    def liveliness_token(self, key: str) -> zenoh.LivelinessToken:
        """Declare a liveliness token (undeclared at close, or by ``token.undeclare()``)."""
        session = self._session_or_raise()
        try:
            tok = session.liveliness().declare_token(key)
        except zenoh.ZError as exc:
            raise NetError(f"cannot declare liveliness token {key}: {exc}") from exc
        self._tokens.append(tok)
        return tok

    def liveliness_subscribe(
        self, key_expr: str, *, history: bool = True, maxsize: int = 256
    ) -> Subscription[LivelinessEvent]:
        """Watch tokens under `key_expr`: ("put", key) on appearance, ("delete", key) on
        loss. `history`: report the tokens already alive at declaration as "put"."""
        session = self._session_or_raise()
        sub: Subscription[LivelinessEvent] = Subscription(
            self._loop_or_raise(),
            key_expr,
            maxsize=maxsize,
            convert=_to_liveliness,
            counters=self._counters,
        )
        try:
            zsub = session.liveliness().declare_subscriber(key_expr, _handler(sub._on_zenoh), history=history)
        except zenoh.ZError as exc:
            raise NetError(f"cannot watch liveliness of {key_expr}: {exc}") from exc
        sub._undeclare = zsub.undeclare
        self._subs.append(sub)
        return sub

    # -- query / reply ------------------------------------------------------------------
    def declare_queryable(
        self,
        key_expr: str,
        handler: QueryHandler,
        *,
        reply_timeout_s: float | None = None,
    ) -> Queryable:
        """Serve gets on `key_expr` with ``await handler(key, payload) -> reply bytes``.

        The zenoh callback only hands the query to the loop (it never blocks a zenoh
        thread); the handler runs on the loop, bounded by `reply_timeout_s`. An exception
        or a timeout becomes an error reply (``Reply.ok`` False at the caller), counted.
        The reply is sent on the concrete key of the query when it has no wildcard,
        otherwise on `key_expr`.
        """
        session = self._session_or_raise()
        loop = self._loop_or_raise()
        timeout_s = self._reply_timeout_s if reply_timeout_s is None else reply_timeout_s
        qable = Queryable(key_expr)

        def on_query(query: zenoh.Query) -> None:  # zenoh thread
            try:
                loop.call_soon_threadsafe(self._start_query, qable, handler, timeout_s, query)
            except RuntimeError:
                self._counters.add("late_callbacks")
                _finish_query(query, None, b"node is closed")

        try:
            qable._zq = session.declare_queryable(key_expr, on_query)
        except zenoh.ZError as exc:
            raise NetError(f"cannot declare queryable on {key_expr}: {exc}") from exc
        self._queryables.append(qable)
        return qable

    def _start_query(
        self, qable: Queryable, handler: QueryHandler, timeout_s: float, query: zenoh.Query
    ) -> None:
        if self._closing or qable._closed:
            _finish_query(query, None, b"queryable is closed")
            return
        task = asyncio.ensure_future(self._serve_query(qable, handler, timeout_s, query))
        self._query_tasks.add(task)
        task.add_done_callback(self._query_tasks.discard)

    async def _serve_query(
        self, qable: Queryable, handler: QueryHandler, timeout_s: float, query: zenoh.Query
    ) -> None:
        self._counters.add("queries")
        key = str(query.key_expr)
        reply_key = qable.key_expr if ("*" in key or "$" in key) else key
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            result = await asyncio.wait_for(handler(key, payload), timeout_s)
            if not isinstance(result, (bytes, bytearray, memoryview)):
                raise TypeError(f"query handler returned {type(result).__name__}, not bytes")
        except TimeoutError:
            qable.timeouts += 1
            self._counters.add("query_timeouts")
            log.warning("%s: handler for %s took more than %.3g s", self.name, key, timeout_s)
            _finish_query(query, None, f"timeout after {timeout_s:g} s".encode())
            return
        except asyncio.CancelledError:
            _finish_query(query, None, b"node is closing")
            raise
        except Exception as exc:
            qable.errors += 1
            self._counters.add("query_errors")
            log.warning("%s: handler for %s failed: %r", self.name, key, exc)
            _finish_query(query, None, f"{type(exc).__name__}: {exc}".encode())
            return
        qable.handled += 1
        _finish_query(query, reply_key, bytes(result))

    async def get(
        self,
        selector: str,
        payload: bytes | None = None,
        timeout_s: float = 2.0,
        *,
        consolidate: bool = False,
    ) -> list[Reply]:
        """Query `selector` and collect every reply until all repliers are done or
        `timeout_s` passes. Never blocks the loop; no queryable -> [] (at once).

        Replies are not consolidated by default: several agents answering on one key
        (cmd/formation, cmd/swarm) each get through; zenoh's default would keep only
        one reply per key. consolidate=True asks for zenoh's default."""
        session = self._session_or_raise()
        loop = self._loop_or_raise()
        replies: list[Reply] = []
        done: asyncio.Future[None] = loop.create_future()
        key_of_selector = selector.split("?", 1)[0]

        def add(reply: Reply) -> None:
            if not done.done():
                replies.append(reply)

        def finish() -> None:
            if not done.done():
                done.set_result(None)

        def on_reply(r: zenoh.Reply) -> None:  # zenoh thread
            ok = r.ok
            if ok is not None:
                item = Reply(str(ok.key_expr), ok.payload.to_bytes(), True)
            else:
                err = r.err
                item = Reply(key_of_selector, err.payload.to_bytes() if err else b"", False)
            try:
                loop.call_soon_threadsafe(add, item)
            except RuntimeError:
                self._counters.add("late_callbacks")

        def on_done() -> None:  # zenoh thread, after the last reply
            try:
                loop.call_soon_threadsafe(finish)
            except RuntimeError:
                self._counters.add("late_callbacks")

        self._counters.add("gets")
        try:
            session.get(
                selector,
                zenoh.handlers.Callback(on_reply, on_done),
                payload=payload,
                timeout=timeout_s,
                consolidation=zenoh.ConsolidationMode.AUTO if consolidate else zenoh.ConsolidationMode.NONE,
                # never block the event loop on a congested link (a cut-off peer): the
                # query is dropped instead and the caller sees no reply
                congestion_control=zenoh.CongestionControl.DROP,
            )
        except zenoh.ZError as exc:
            self._counters.add("get_errors")
            raise NetError(f"get {selector} failed: {exc}") from exc
        try:
            # zenoh ends the query at timeout_s; the margin only guards against a lost end.
            await asyncio.wait_for(asyncio.shield(done), timeout_s + 1.0)
        except TimeoutError:
            log.warning("%s: get %s did not finish in time", self.name, selector)
        finally:
            finish()
        self._counters.add("get_replies", sum(1 for r in replies if r.ok))
        self._counters.add("get_error_replies", sum(1 for r in replies if not r.ok))
        return replies


def _finish_query(query: zenoh.Query, key: str | None, payload: bytes) -> None:
    """Send the reply (key None: error reply) and finalize the query; never raises."""
    try:
        if key is None:
            query.reply_err(payload)
        else:
            query.reply(key, payload)
    except Exception as exc:  # session closing, query already finalized...
        log.debug("reply failed: %s", exc)
    finally:
        try:
            query.drop()
        except Exception as exc:
            log.debug("query drop failed: %s", exc)


def _close_if_opened(cf: concurrent.futures.Future[zenoh.Session]) -> None:
    if cf.cancelled() or cf.exception() is not None:
        return
    try:
        cf.result().close()
    except zenoh.ZError as exc:
        log.debug("closing an abandoned session failed: %s", exc)
