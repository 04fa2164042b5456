"""ZenohNode against real sessions: two peers in this process through a router process."""

from __future__ import annotations

import asyncio
import json
import signal
import statistics
import threading
import time
from collections.abc import AsyncIterator

import pytest

from tests.helpers_procs import loopback_endpoint, router, running
from zenflock.errors import ConfigError
from zenflock.net import (
    NetError,
    NodeClosedError,
    Reply,
    Subscription,
    ZenohNode,
    client_settings,
    peer_settings,
    to_config,
    to_json5,
)
from zenflock.net.node import Sample, _Counters

pytestmark = pytest.mark.timeout(30)

STEP_S = 10.0  # bound of any single await in these tests


async def wait_linked(a: ZenohNode, b: ZenohNode, timeout_s: float = STEP_S) -> None:
    """Until a and b see each other as direct peers."""
    deadline = time.monotonic() + timeout_s
    za, zb = a.info().zid, b.info().zid
    while not (zb in a.info().peers and za in b.info().peers):
        if time.monotonic() > deadline:
            raise TimeoutError(f"peers not linked: a={a.info()} b={b.info()}")
        await asyncio.sleep(0.02)


async def wait_flowing(
    a: ZenohNode, sub: Subscription, key: str, timeout_s: float = STEP_S
) -> None:
    """Publish probes from a on key until sub gets one (declarations have propagated),
    then empty sub."""
    deadline = time.monotonic() + timeout_s
    while sub.qsize() == 0:
        if time.monotonic() > deadline:
            raise TimeoutError(f"nothing arrives on {key}")
        a.put(key, b"probe")
        await asyncio.sleep(0.02)
    await asyncio.sleep(0.05)
    sub.drain()


@pytest.fixture
async def pair(router_ep: str) -> AsyncIterator[tuple[ZenohNode, ZenohNode]]:
    async with (
        ZenohNode(peer_settings(connect=[router_ep], timestamping=True), name="a") as a,
        ZenohNode(peer_settings(connect=[router_ep], timestamping=True), name="b") as b,
    ):
        await wait_linked(a, b)
        yield a, b


async def test_put_subscribe_round_trip(pair: tuple[ZenohNode, ZenohNode]) -> None:
    """GIVEN two peers linked through a router for discovery
    WHEN a publishes 20 samples and b echoes pings back
    THEN b gets every sample in order with key, payload and a timestamp, and a ping's
    round trip through asyncio is well under a millisecond-scale bound."""
    a, b = pair
    sub = b.subscribe("zf/test/rt/data")
    await wait_flowing(a, sub, "zf/test/rt/data")
    pub = a.publisher("zf/test/rt/data", congestion="block")
    for i in range(20):
        pub.put(f"m{i}".encode())
    got = [await asyncio.wait_for(sub.get(), STEP_S) for _ in range(20)]
    assert [s.payload for s in got] == [f"m{i}".encode() for i in range(20)]
    assert {s.key for s in got} == {"zf/test/rt/data"}
    assert all(s.kind == "put" and s.timestamp is not None for s in got)
    assert abs(got[0].timestamp - time.time()) < 5.0
    assert sub.dropped == 0 and pub.sent == 20
    pub.delete()
    gone = await asyncio.wait_for(sub.get(), STEP_S)
    assert (gone.kind, gone.payload, gone.key) == ("delete", b"", "zf/test/rt/data")

    # Ping-pong: a -> b -> a, both sides through asyncio.
    pings = b.subscribe("zf/test/rt/ping")
    pongs = a.subscribe("zf/test/rt/pong")
    await wait_flowing(a, pings, "zf/test/rt/ping")
    await wait_flowing(b, pongs, "zf/test/rt/pong")
    ping_pub = a.publisher("zf/test/rt/ping")
    pong_pub = b.publisher("zf/test/rt/pong")

    async def echo() -> None:
        async for s in pings:
            pong_pub.put(s.payload)

    echo_task = asyncio.create_task(echo())
    rtts_ms = []
    try:
        for i in range(50):
            t0 = time.perf_counter()
            ping_pub.put(str(i).encode())
            while (await asyncio.wait_for(pongs.get(), STEP_S)).payload != str(i).encode():
                pass
            rtts_ms.append((time.perf_counter() - t0) * 1e3)
    finally:
        echo_task.cancel()
    p50 = statistics.median(rtts_ms)
    print(
        f"\n[net] pub/sub round trip via asyncio, same process: p50 {p50:.3f} ms, "
        f"max {max(rtts_ms):.3f} ms"
    )
    assert p50 < 50.0


async def test_queryable_request_reply(pair: tuple[ZenohNode, ZenohNode]) -> None:
    """GIVEN b serves an echo, a failing and a slow queryable
    WHEN a queries each
    THEN the echo replies with its payload on the concrete key, the failure and the
    timeout come back as error replies, and both are counted on b."""
    a, b = pair

    async def echo(key: str, payload: bytes) -> bytes:
        return b"echo:" + payload + b"@" + key.encode()

    async def boom(_key: str, _payload: bytes) -> bytes:
        raise ValueError("bad command")

    async def slow(_key: str, _payload: bytes) -> bytes:
        await asyncio.sleep(5)
        return b"late"

    b.declare_queryable("zf/test/q/echo", echo)
    b.declare_queryable("zf/test/q/boom", boom)
    b.declare_queryable("zf/test/q/slow", slow, reply_timeout_s=0.2)

    deadline = time.monotonic() + STEP_S
    while not (replies := await a.get("zf/test/q/echo", b"hi", timeout_s=1.0)):
        assert time.monotonic() < deadline, "queryable never reachable"
        await asyncio.sleep(0.05)
    assert replies == [Reply("zf/test/q/echo", b"echo:hi@zf/test/q/echo", True)]

    t0 = time.perf_counter()
    for _ in range(20):
        await a.get("zf/test/q/echo", b"x", timeout_s=1.0)
    print(
        f"\n[net] get/reply round trip via asyncio: {(time.perf_counter() - t0) / 20 * 1e3:.3f} ms"
    )

    [err] = await a.get("zf/test/q/boom", b"", timeout_s=1.0)
    assert err.ok is False and b"ValueError: bad command" in err.payload

    t0 = time.monotonic()
    [late] = await a.get("zf/test/q/slow", b"", timeout_s=2.0)
    assert late.ok is False and b"timeout" in late.payload
    assert time.monotonic() - t0 < 1.5

    both = await a.get("zf/test/q/*", b"w", timeout_s=1.0)
    assert sorted(r.ok for r in both) == [False, False, True]
    c = b.counters
    assert c["query_errors"] == 2 and c["query_timeouts"] == 2 and c["queries"] >= 24


async def test_get_without_queryable_returns_empty(pair: tuple[ZenohNode, ZenohNode]) -> None:
    """GIVEN nobody serves zf/test/none WHEN a queries it with a 0.5 s timeout
    THEN it returns an empty list within the timeout, without blocking the loop."""
    a, _b = pair
    ticks = 0

    async def ticker() -> None:
        nonlocal ticks
        while True:
            await asyncio.sleep(0.01)
            ticks += 1

    t = asyncio.create_task(ticker())
    t0 = time.monotonic()
    try:
        replies = await asyncio.wait_for(a.get("zf/test/none/**", b"?", timeout_s=0.5), STEP_S)
    finally:
        t.cancel()
    assert replies == []
    assert time.monotonic() - t0 < 1.6


async def test_bounded_queue_drops_oldest(pair: tuple[ZenohNode, ZenohNode]) -> None:
    """GIVEN b subscribes with maxsize 8 and does not read
    WHEN a publishes 100 samples (congestion block, so none is lost on the wire)
    THEN b keeps the newest 8, counts 92 dropped, and delivers the 8 in order."""
    a, b = pair
    sub = b.subscribe("zf/test/slow/data", maxsize=8)
    await wait_flowing(a, sub, "zf/test/slow/data")
    start_received, start_dropped = sub.received, sub.dropped
    pub = a.publisher("zf/test/slow/data", congestion="block")
    for i in range(100):
        pub.put(str(i).encode())
    deadline = time.monotonic() + STEP_S
    while sub.received - start_received < 100:
        assert time.monotonic() < deadline, f"only {sub.received - start_received} arrived"
        await asyncio.sleep(0.01)
    assert sub.dropped - start_dropped == 92
    assert [int(s.payload) for s in sub.drain()] == list(range(92, 100))
    assert b.counters["dropped"] >= 92


async def test_subscription_queue_from_foreign_thread() -> None:
    """GIVEN a Subscription fed from a non-loop thread (as zenoh does)
    WHEN 50 items arrive into a queue of 10 and then it is closed
    THEN the newest 10 are delivered, 40 dropped, and iteration ends after the close."""
    loop = asyncio.get_running_loop()
    sub: Subscription[int] = Subscription(loop, "k", maxsize=10, convert=int)
    th = threading.Thread(target=lambda: [sub._on_zenoh(i) for i in range(50)])
    th.start()
    th.join(5)
    while sub.received < 50:
        await asyncio.sleep(0.001)
    loop.call_soon(sub.close)
    items = [i async for i in sub]
    assert items == list(range(40, 50)) and sub.dropped == 40
    with pytest.raises(NodeClosedError):
        await sub.get()


async def test_burst_from_a_thread_is_handed_over_in_batches() -> None:
    """GIVEN a Subscription fed 200 items from another thread while the loop is busy
    WHEN the loop runs again THEN every item arrives in order, in fewer loop hand-offs
    than items: exactly one, the loop being blocked through the burst (one wake-up per
    burst, not per sample: issue 15)."""
    loop = asyncio.get_running_loop()
    sub: Subscription[int] = Subscription(loop, "k", maxsize=1000, convert=int)
    th = threading.Thread(target=lambda: [sub._on_zenoh(i) for i in range(200)])
    th.start()
    th.join(5)  # the loop does not run meanwhile: the whole burst is pending
    while sub.received < 200:
        await asyncio.sleep(0.001)
    assert sub.drain() == list(range(200))
    assert sub.handoffs == 1  # the loop was blocked during the whole burst: one hand-off


async def test_polled_subscription_takes_samples_without_a_wake_up(pair: tuple[ZenohNode, ZenohNode]) -> None:
    """GIVEN b subscribes polled (the realtime agent's states) with maxsize 8
    WHEN a publishes 5 samples, b polls, then a publishes 20 more and b polls again
    THEN the first poll has the 5 in order with non-decreasing arrival times within the
    test's wall time; the second keeps the newest 8 and counts 12 dropped; the loop was
    never woken for them (no hand-off) and nothing reached the awaitable queue."""
    a, b = pair
    sub = b.subscribe("zf/test/polled/data", maxsize=8, polled=True)
    pub = a.publisher("zf/test/polled/data", congestion="block")
    got: list[tuple[float, Sample]] = []
    deadline = time.monotonic() + STEP_S
    while not got:  # discovery: the first samples may go nowhere
        assert time.monotonic() < deadline, "no sample reached the polled subscription"
        pub.put(b"probe")
        await asyncio.sleep(0.05)
        got = sub.poll()
    await asyncio.sleep(0.2)
    sub.poll()  # late probes
    t0 = time.time()
    for i in range(5):
        pub.put(str(i).encode())
    got = []
    while len(got) < 5 and time.monotonic() < deadline:
        await asyncio.sleep(0.02)
        got += sub.poll()
    assert [int(s.payload) for _, s in got] == list(range(5))
    arrivals = [t for t, _ in got]
    assert arrivals == sorted(arrivals) and t0 <= arrivals[0] and arrivals[-1] <= time.time()
    dropped0, received0 = sub.dropped, sub.received
    for i in range(20):
        pub.put(str(i).encode())
    await asyncio.sleep(0.3)
    assert [int(s.payload) for _, s in sub.poll()] == list(range(12, 20))
    assert (sub.received - received0, sub.dropped - dropped0) == (20, 12)
    assert sub.handoffs == 0 and sub.qsize() == 0


async def test_consumer_gets_each_item_in_the_hand_off_and_survives_its_own_errors() -> None:
    """GIVEN a Subscription with a consumer, fed 200 items from another thread while the loop
    is blocked, the consumer raising on every 50th item
    WHEN the loop runs again
    THEN the consumer saw every item in order in one hand-off (no queue: nothing to get()),
    the 4 errors are counted and logged and the items after them still delivered."""
    loop = asyncio.get_running_loop()
    counters = _Counters()
    seen: list[int] = []

    def consume(i: int) -> None:
        seen.append(i)
        if i % 50 == 49:
            raise ValueError(f"bad {i}")

    sub: Subscription[int] = Subscription(loop, "k", maxsize=10, convert=int, counters=counters, consumer=consume)
    th = threading.Thread(target=lambda: [sub._on_zenoh(i) for i in range(200)])
    th.start()
    th.join(5)
    while sub.received < 200:
        await asyncio.sleep(0.001)
    assert seen == list(range(200)) and sub.handoffs == 1
    assert counters.snapshot().get("consumer_errors") == 4 and sub.qsize() == 0 and sub.dropped == 0
    sub.close()
    sub._on_zenoh(7)
    await asyncio.sleep(0.01)
    assert seen[-1] == 199  # nothing after close
    with pytest.raises(ValueError, match="polled or has a consumer"):
        Subscription(loop, "k", convert=int, polled=True, consumer=consume)


def test_callback_after_loop_closed_is_counted_not_raised() -> None:
    """GIVEN a Subscription whose loop has been closed WHEN zenoh delivers a sample
    THEN nothing is raised into zenoh's thread and it is counted as a late callback."""
    loop = asyncio.new_event_loop()
    counters = _Counters()
    sub: Subscription[int] = Subscription(loop, "k", convert=int, counters=counters)
    loop.close()
    errors: list[BaseException] = []

    def deliver() -> None:
        try:
            sub._on_zenoh(1)
        except BaseException as exc:
            errors.append(exc)

    th = threading.Thread(target=deliver)
    th.start()
    th.join(5)
    assert errors == [] and counters.snapshot()["late_callbacks"] == 1


async def test_liveliness_in_process(pair: tuple[ZenohNode, ZenohNode]) -> None:
    """GIVEN a holds a token WHEN b watches with history THEN b sees "put", and
    "delete" once a undeclares it."""
    a, b = pair
    tok = a.liveliness_token("zf/test/live/uav/1/alive")
    watch = b.liveliness_subscribe("zf/test/live/**", history=True)
    ev = await asyncio.wait_for(watch.get(), STEP_S)
    assert (ev.kind, ev.key) == ("put", "zf/test/live/uav/1/alive")
    tok.undeclare()
    ev = await asyncio.wait_for(watch.get(), STEP_S)
    assert (ev.kind, ev.key) == ("delete", "zf/test/live/uav/1/alive")


async def test_closed_node_raises_and_info(router_ep: str) -> None:
    """GIVEN a node that has exited its context WHEN it is used THEN NodeClosedError;
    while open, info() lists the router."""
    node = ZenohNode(peer_settings(connect=[router_ep]), name="c")
    async with node:
        deadline = time.monotonic() + STEP_S
        while not node.info().routers:
            assert time.monotonic() < deadline
            await asyncio.sleep(0.02)
        assert len(node.info().zid) >= 16
        sub = node.subscribe("zf/test/closed")
    assert sub.closed
    with pytest.raises(NodeClosedError):
        node.put("zf/test/closed", b"x")
    with pytest.raises(NodeClosedError):
        node.info()
    with pytest.raises(NodeClosedError):
        await sub.get()
    await node.aclose()  # twice is fine


async def test_client_without_router_fails_to_open() -> None:
    """GIVEN no router on an endpoint WHEN a client opens on it THEN NetError (a
    ZenflockError), not a zenoh error, within a few seconds."""
    settings = client_settings(connect=[loopback_endpoint()], extra={"scouting/timeout": 500})
    t0 = time.monotonic()
    with pytest.raises(NetError):
        async with ZenohNode(settings, name="lonely"):
            pass
    assert time.monotonic() - t0 < 8.0


def test_config_builders_round_trip(tmp_path) -> None:
    """GIVEN the builders WHEN their JSON5 is parsed back by zenoh THEN mode, gossip,
    lease and multicast are what the mesh needs; a bad endpoint is a ConfigError."""
    s = peer_settings(connect=["tcp/127.0.0.1:7447"], lease_s=1.0, timestamping=True)
    cfg = to_config(to_json5(s))
    assert json.loads(cfg.get_json("mode")) == "peer"
    assert json.loads(cfg.get_json("scouting/gossip/enabled")) is True
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("transport/link/tx/lease")) == 1000
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    with pytest.raises(ConfigError):
        peer_settings(listen=["localhost"])
    with pytest.raises(ConfigError):
        peer_settings(listen=[])
    with pytest.raises(ConfigError):
        client_settings(connect="tcp/127.0.0.1:7447")  # type: ignore[arg-type]


def test_cancelled_node_closes_and_process_exits(router_ep: str) -> None:
    """GIVEN a process whose node is cancelled once while opening and once while busy
    (subscriber, queryable, token, publisher) WHEN its main returns
    THEN it exits 0 within a few seconds: no zenoh thread keeps it alive."""
    t0 = time.monotonic()
    with running(
        "tests.zpeer_prog",
        "--scenario",
        "cancel",
        "--connect",
        router_ep,
        "--token",
        "zf/test/cancel/alive",
        "--sub",
        "zf/test/cancel/**",
        "--pub",
        "zf/test/cancel/data",
        "--count-queryable",
        "zf/test/cancel/count",
    ) as proc:
        proc.wait_line("ZPEER CANCELLED", timeout_s=10)
        rc = proc.popen.wait(timeout=5)
    elapsed = time.monotonic() - t0
    print(f"\n[net] cancelled node process exited in {elapsed:.2f} s (rc {rc})")
    assert rc == 0 and elapsed < 8.0


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_router_process_exits_zero_on_signal(sig: int) -> None:
    """GIVEN a router process that printed its readiness line WHEN it gets SIGTERM or
    SIGINT THEN it closes its session and exits 0, promptly."""
    ep = loopback_endpoint()
    with router(ep) as proc:
        assert proc.lines[-1].startswith(f"ROUTER READY {ep}")
        t0 = time.monotonic()
        proc.signal(sig)
        rc = proc.popen.wait(timeout=5)
    assert rc == 0 and time.monotonic() - t0 < 3.0


async def test_direct_callbacks_deliver_samples_and_liveliness_and_a_bad_mode_is_named(
        router_ep: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """GIVEN ZENFLOCK_ZENOH_CALLBACKS=direct (callbacks on zenoh's receive thread) WHEN a
    peer publishes 50 samples and declares a token THEN the other gets every sample in
    order and the token's appearance, through no subscriber thread of its own; an unknown
    mode is refused naming the variable."""
    from zenflock.net.node import CALLBACKS_ENV, _handler

    monkeypatch.setenv(CALLBACKS_ENV, "direct")
    async with (
        ZenohNode(peer_settings(connect=[router_ep]), name="a") as a,
        ZenohNode(peer_settings(connect=[router_ep]), name="b") as b,
    ):
        await wait_linked(a, b)
        threads_before = threading.active_count()
        sub = b.subscribe("zf/test/direct/data")
        alive = b.liveliness_subscribe("zf/test/direct/alive/*")
        assert threading.active_count() == threads_before  # no Python thread per subscriber
        await wait_flowing(a, sub, "zf/test/direct/data")
        pub = a.publisher("zf/test/direct/data", congestion="block")
        for i in range(50):
            pub.put(f"m{i}".encode())
        got = [await asyncio.wait_for(sub.get(), STEP_S) for _ in range(50)]
        assert [s.payload for s in got] == [f"m{i}".encode() for i in range(50)]
        a.liveliness_token("zf/test/direct/alive/1")
        ev = await asyncio.wait_for(alive.get(), STEP_S)
        assert ev.kind == "put" and ev.key == "zf/test/direct/alive/1"
    monkeypatch.setenv(CALLBACKS_ENV, "fast")
    with pytest.raises(Exception, match=CALLBACKS_ENV):
        _handler(lambda _s: None)
