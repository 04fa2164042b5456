"""The link shaper's relays against real processes: spec parsing, seeded streams, the UDP
datagram relay (MAVLink-like echo) and the TCP relay carrying Zenoh over tcp/ and tls/
between two probe processes. Every impairment asked for is measured on what crosses the
relay (one-way delays from wall stamps on one host; losses from what comes back).

Figures are printed (`pytest -s`); the shaper processes are stopped by the fixture,
which fails the test if one did not exit cleanly.
"""

from __future__ import annotations

import asyncio
import itertools
import statistics
import time
from pathlib import Path

import pytest

from tests.helpers_procs import Proc, free_port
from zenflock.netem.fixtures import make_test_pki
from zenflock.netem.impair import Link
from zenflock.netem.shaper import TcpLinkPlan, UdpLinkPlan
from zenflock.netem.spec import LinkParams, SpecError, parse_spec

pytestmark = pytest.mark.timeout(60)
LO = "127.0.0.1"


# ---------------------------------------------------------------------- spec and seeds

def test_spec_parses_classes_links_units_and_errors_name_the_part() -> None:
    """GIVEN the spec of the issue plus a per-link override
    WHEN parsed
    THEN each link gets its own part, else its class's, else nothing; bad parts raise a
    SpecError (a ValueError) naming the part and key."""
    s = parse_spec("mesh:delay=150ms,jitter=20ms,loss=5%;mavlink:delay=20ms;mesh/1-2:partition=on,rate=64kbit")
    assert s.for_link("mesh/2-3") == LinkParams(delay_s=0.15, jitter_s=0.02, loss=0.05)
    assert s.for_link("mesh/1-2") == LinkParams(delay_s=0.15, jitter_s=0.02, loss=0.05, partition=True, rate_bps=64e3)
    assert s.for_link("mavlink/3") == LinkParams(delay_s=0.02)
    assert s.for_link("ground") == LinkParams()
    assert parse_spec("*:delay=1s,loss=0.5").for_link("ground") == LinkParams(delay_s=1.0, loss=0.5)
    for bad, field in [("mesh:delay=5parsecs", "mesh.delay"), ("mavlink:delay=1ms,colour=red", "mavlink.colour"),
                       ("radio:delay=1ms", "radio"), ("mesh:loss=101%", "mesh.loss"), ("mesh/3-1:delay=1ms", "mesh/3-1"),
                       ("mesh:delay=1ms;mesh:loss=1%", "mesh"), ("mesh delay=1ms", "mesh delay=1ms"), ("", "spec")]:
        with pytest.raises(SpecError) as ei:
            parse_spec(bad)
        assert ei.value.field == field, (bad, str(ei.value))
        assert isinstance(ei.value, ValueError)


def test_seeded_link_streams_repeat_and_differ_by_seed_and_link() -> None:
    """GIVEN links with jitter and loss
    WHEN their draws are taken twice with one seed, and with another seed / link name
    THEN the same seed and name repeat exactly; another seed or name draws otherwise."""
    p = LinkParams(delay_s=0.1, jitter_s=0.02, loss=0.3)

    def draws(seed: int, name: str) -> list[tuple[float, bool]]:
        lk = Link(name, p, seed=seed)
        return [(lk.fwd.delay_s(), lk.fwd.lost()) for _ in range(50)]

    assert draws(7, "mesh/1-2") == draws(7, "mesh/1-2")
    assert draws(7, "mesh/1-2") != draws(8, "mesh/1-2")
    assert draws(7, "mesh/1-2") != draws(7, "mesh/1-3")
    assert all(d >= 0 for d, _ in draws(3, "mavlink/1"))


# ---------------------------------------------------------------------- UDP relay

class _Echo(asyncio.DatagramProtocol):
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.t = transport

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.t.sendto(data, addr)  # type: ignore[attr-defined]


class _Pinger(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.rx: dict[int, float] = {}

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.rx[int(data.split(b":")[0])] = time.monotonic()


async def _ping(tr: asyncio.DatagramTransport, pinger: _Pinger, to: tuple[str, int], n: int, base: int,
                gap_s: float = 0.004, settle_s: float = 0.5) -> tuple[list[float], int]:
    sent: dict[int, float] = {}
    for i in range(base, base + n):
        sent[i] = time.monotonic()
        tr.sendto(f"{i}:".encode() + b"x" * 60, to)
        await asyncio.sleep(gap_s)
    await asyncio.sleep(settle_s)
    rtts = [pinger.rx[i] - sent[i] for i in sent if i in pinger.rx]
    return rtts, n - len(rtts)


N = 600


async def test_udp_relay_delay_jitter_loss_partition_and_runtime_change_are_measured(link_shaper, tmp_path: Path) -> None:
    """GIVEN a shaper process with a datagram relay between a pinger (side A) and a UDP
    echo (side B), link mavlink/1 at delay 25 ms, jitter 5 ms, loss 10 % each way
    WHEN 600 pings of 60 B cross it, then a partition is switched on and off, then the
    delay is changed to 60 ms at run time
    THEN the round trip's median is 2 x 25 ms within 2 jitters and its spread shows the
    jitter; 1 - 0.9^2 = 19 % of round trips are lost (binomial, 4 sigma); nothing returns
    during the partition and pings return again after it; the new delay is seen (2 x 60
    ms); the relay's counters match what the test saw."""
    a_bind, b_bind = (LO, free_port()), (LO, free_port())
    loop = asyncio.get_running_loop()
    echo_tr, _ = await loop.create_datagram_endpoint(_Echo, local_addr=(LO, 0))
    echo = echo_tr.get_extra_info("sockname")
    ping_tr, pinger = await loop.create_datagram_endpoint(_Pinger, local_addr=(LO, 0))
    me = ping_tr.get_extra_info("sockname")
    try:
        sh = await link_shaper(spec="mavlink:delay=25ms,jitter=5ms,loss=10%", seed=11,
                               udp=[UdpLinkPlan("mavlink/1", a_bind=a_bind, a_peer=me, b_bind=b_bind, b_peer=echo)])
        rtts, lost = await _ping(ping_tr, pinger, a_bind, N, 0, gap_s=0.002)
        med = statistics.median(rtts)
        # robust spread (IQR / 1.349 = sigma of a normal): a round trip descheduled on a loaded
        # 2-core machine must not count as jitter the relay added
        q = statistics.quantiles(rtts, n=4)
        sd = (q[2] - q[0]) / 1.349
        frac = lost / N
        print(f"\n[netem] UDP relay 25 ms +- 5 ms, 10 % each way: RTT median {med * 1e3:.1f} ms (asked 50), "
              f"sd {sd * 1e3:.1f} ms (asked {5 * 2 ** 0.5:.1f}), round trips lost {frac * 100:.1f} % (expected 19 %)")
        assert abs(med - 0.050) < 2 * 0.005 * 2 ** 0.5 + 0.002
        assert 0.003 < sd < 0.012
        sigma = (0.19 * 0.81 / N) ** 0.5
        assert abs(frac - 0.19) < 4 * sigma  # 4 sigma: a fair draw fails 1 run in 16000

        await sh.partition("mavlink/1", True)
        rtts_p, _ = await _ping(ping_tr, pinger, a_bind, 50, 1000, settle_s=0.3)
        await sh.partition("mavlink/1", False)
        rtts_h, _ = await _ping(ping_tr, pinger, a_bind, 50, 2000, settle_s=0.3)
        print(f"[netem] partition: {len(rtts_p)}/50 returned; after it healed {len(rtts_h)}/50")
        assert not rtts_p and len(rtts_h) >= 30

        await sh.set("mavlink", "delay=60ms,jitter=0ms,loss=0%")
        rtts2, lost2 = await _ping(ping_tr, pinger, a_bind, 50, 3000, settle_s=0.4)
        med2 = statistics.median(rtts2)
        print(f"[netem] delay changed at run time to 60 ms: RTT median {med2 * 1e3:.1f} ms, lost {lost2}/50")
        assert abs(med2 - 0.120) < 0.005 and lost2 == 0
        st = (await sh.stats())["mavlink/1"]
        print(f"[netem] relay counters fwd {st['fwd']} rev {st['rev']}")
        assert st["fwd"]["dropped_partition"] + st["rev"].get("dropped_partition", 0) >= 50
        assert st["fwd"]["datagrams_in"] == N + 150
        assert st["fwd"]["datagrams_out"] + st["fwd"]["dropped_loss"] + st["fwd"]["dropped_partition"] == N + 150
    finally:
        echo_tr.close()
        ping_tr.close()


# ---------------------------------------------------------------------- TCP relay, raw

async def test_tcp_relay_bandwidth_and_stall_model_are_measured(link_shaper) -> None:
    """GIVEN a TCP relay at rate 800 kbit/s in front of a sink that timestamps what arrives
    WHEN 60 kB are written at once, then (stall=100 %, rto 150 ms, rate unlimited) one
    small message
    THEN the 60 kB (480 kbit) take 600 ms +- 10 % to arrive (serialisation), and the message arrives
    one rto late (head-of-line stall, not a loss)."""
    arrived: list[tuple[float, int]] = []

    async def sink(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        while data := await r.read(65536):
            arrived.append((time.monotonic(), len(data)))
        w.close()

    server = await asyncio.start_server(sink, LO, 0)
    up_port = server.sockets[0].getsockname()[1]
    relay = free_port()
    try:
        sh = await link_shaper(spec="mesh:rate=800kbit", tcp=[TcpLinkPlan("mesh/1-2", (LO, relay), (LO, up_port))])
        _, w = await asyncio.open_connection(LO, relay)
        t0 = time.monotonic()
        w.write(b"z" * 60_000)
        await w.drain()
        while sum(n for _, n in arrived) < 60_000:
            await asyncio.sleep(0.002)
            assert time.monotonic() - t0 < 5
        took = arrived[-1][0] - t0
        print(f"\n[netem] TCP relay at 800 kbit/s: 60 kB in {took * 1e3:.0f} ms (asked 600 ms)")
        assert abs(took - 0.6) < 0.1 * 0.6
        await sh.set("mesh/1-2", "rate=1000mbit,stall=100%,rto=150ms")
        n0 = len(arrived)
        t1 = time.monotonic()
        w.write(b"ping")
        await w.drain()
        while len(arrived) == n0:
            await asyncio.sleep(0.002)
        late = arrived[-1][0] - t1
        print(f"[netem] stall model, rto 150 ms: a 4-byte message arrived after {late * 1e3:.0f} ms")
        assert 0.145 < late < 0.2
        w.close()
    finally:
        server.close()


# ---------------------------------------------------------------------- TCP relay, Zenoh tcp/ and tls/

def _probe(*args: str) -> Proc:
    import sys

    p = Proc([sys.executable, "-m", "zenflock.netem.probe", *args])
    p.wait_line("PROBE READY", 20)
    return p


def _rx(lines: list[str], after: int = 0) -> list[tuple[int, float]]:
    out = []
    for ln in lines[after:]:
        if ln.startswith("RX "):
            _, seq, d = ln.split()
            out.append((int(seq), float(d)))
    return out


@pytest.mark.parametrize("proto", ["tcp", "tls"])
async def test_zenoh_link_through_tcp_relay_delay_partition_measured(link_shaper, tmp_path: Path, proto: str) -> None:
    """GIVEN two Zenoh peer processes (probes) linked only through a TCP relay, over tcp/
    or over tls/ (a throwaway CA; TLS ends in the peers, the relay sees ciphertext), link
    mesh/1-2 at delay 80 ms, jitter 8 ms
    WHEN one publishes stamped samples at 50 Hz to the other, then the link is
    partitioned for 1 s and healed
    THEN the one-way delay's median is 80 ms within 2 jitters (+ 3 ms of stack); the
    relay's byte counters carried the traffic; nothing arrives during the partition and
    what was sent during it arrives after it heals (TCP: held, not lost), in order."""
    listen_port, relay = free_port(), free_port()
    extra: list[str] = []
    if proto == "tls":
        pki = make_test_pki(tmp_path / "pki")
        extra = ["--tls-ca", pki["ca"], "--tls-cert", pki["cert"], "--tls-key", pki["key"]]
    sh = await link_shaper(spec="mesh:delay=80ms,jitter=8ms", seed=3,
                           tcp=[TcpLinkPlan("mesh/1-2", (LO, relay), (LO, listen_port))])
    sub = _probe("--listen", f"{proto}/{LO}:{listen_port}", "--sub", "netem/probe", *extra)
    pub = None
    try:
        pub = _probe("--listen", f"{proto}/{LO}:{free_port()}", "--connect", f"{proto}/{LO}:{relay}",
                     "--pub", "netem/probe", "--rate", "50", *extra)
        await asyncio.sleep(2.5)
        rx = _rx(sub.lines)
        assert len(rx) > 40, f"only {len(rx)} samples crossed: {sub.stderr_text()} {pub.stderr_text()}"
        ds = [d for _, d in rx[10:]]
        med = statistics.median(ds)
        st = (await sh.stats())["mesh/1-2"]
        print(f"\n[netem] zenoh {proto}/ through the relay, asked 80 ms +- 8 ms: one-way median {med * 1e3:.1f} ms, "
              f"p5-p95 {sorted(ds)[len(ds) // 20] * 1e3:.1f}-{sorted(ds)[-len(ds) // 20] * 1e3:.1f} ms over {len(ds)} "
              f"samples; relay bytes fwd {st['fwd']['bytes_out']} rev {st['rev']['bytes_out']}")
        assert abs(med - 0.080) < 2 * 0.008 + 0.003
        assert st["fwd"]["bytes_out"] > 2000 and st["rev"]["bytes_out"] > 0

        n_before = len(sub.lines)
        await sh.partition("mesh/1-2", True)
        t_on = time.monotonic()
        await asyncio.sleep(0.3)  # what was in flight (80 ms) has landed... or is held
        during_from = len(sub.lines)
        await asyncio.sleep(0.7)
        during = _rx(sub.lines, during_from)
        await sh.partition("mesh/1-2", False)
        t_off = time.monotonic()
        await asyncio.sleep(1.0)
        after = _rx(sub.lines, during_from)
        seqs = [s for s, _ in _rx(sub.lines, n_before)]
        print(f"[netem] partition {t_off - t_on:.2f} s: {len(during)} samples arrived during it, {len(after)} after "
              f"(held ones included), sequence gaps {sum(1 for a, b in itertools.pairwise(seqs) if b != a + 1)}")
        assert not during
        assert len(after) >= 40
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "a stream link lost or reordered samples"
    finally:
        if pub is not None:
            pub.close()
        sub.close()
