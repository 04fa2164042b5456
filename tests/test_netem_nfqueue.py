"""Packet-level impairment (NFQUEUE) on real packets between network namespaces: UDP
datagrams and Zenoh over tls/ between two peer processes in two namespaces joined by a
veth pair, with the impairment measured; and the helper's teardown (context exit,
SIGTERM of a process using it, the stale chains of a SIGKILLed one).

These tests need root, iptables and the netfilterqueue module; without them they FAIL
(`nfqueue_required`), they never skip.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.helpers_procs import REPO_ROOT, Proc, free_port
from zenflock.netem.fixtures import make_test_pki
from zenflock.netem.nfqueue import Netns, PacketImpairment, reap_stale, veth_pair, zf_chains
from zenflock.netem.spec import LinkParams

pytestmark = [pytest.mark.timeout(90), pytest.mark.usefixtures("nfqueue_required")]
A_IP, B_IP = "10.77.0.1", "10.77.0.2"

UDP_ECHO = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind((sys.argv[1], int(sys.argv[2])))
print("ECHO READY", flush=True)
while True:
    d, a = s.recvfrom(2048); s.sendto(d, a)
"""
UDP_PING = """
import json, socket, sys, threading, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.settimeout(0.5)
to = (sys.argv[1], int(sys.argv[2])); n = int(sys.argv[3]); sent = {}; rx = {}
def recv():
    try:
        while True:
            d = s.recvfrom(2048)[0]; rx[int(d)] = time.monotonic()
    except socket.timeout: pass
th = threading.Thread(target=recv); th.start()
for i in range(n):
    sent[i] = time.monotonic(); s.sendto(b"%d" % i, to); time.sleep(0.003)
th.join()
print(json.dumps({"sent": n, "rtts": [rx[i] - sent[i] for i in sent if i in rx]}), flush=True)
"""


def in_ns(ns: Netns, *argv: str) -> list[str]:
    return [*ns.exec_prefix(), *argv]


@pytest.fixture
def two_hosts():
    """Two namespaces ('hosts') a and b joined by veth zfa (10.77.0.1) - zfb (10.77.0.2)."""
    with Netns("a") as a, Netns("b") as b:
        veth_pair(a, b, addr_a=A_IP, addr_b=B_IP)
        yield a, b
    assert not any(ln.startswith(f"zf{os.getpid()}-") for ln in subprocess.run(
        ["ip", "netns", "list"], capture_output=True, text=True).stdout.splitlines()), "a namespace was left"


def test_udp_across_namespaces_delay_jitter_loss_measured(two_hosts) -> None:
    """GIVEN hosts a and b (namespaces), a UDP echo on b, and NFQUEUE in a holding every
    datagram a sends on its veth 40 ms +- 4 ms and dropping 10 %
    WHEN a sends b 300 pings, 3 ms apart
    THEN the round trip's median is 40 ms within 2 jitters (+ 2 ms), 10 % of pings are lost
    (binomial, 4 sigma), the queue's counters agree, and the rules are gone afterwards."""
    a, b = two_hosts
    port = 9700
    echo = Proc(in_ns(b, sys.executable, "-c", UDP_ECHO, B_IP, str(port)))
    try:
        echo.wait_line("ECHO READY", 10)
        with PacketImpairment(matches=[["-o", "zfa", "-p", "udp"]], netns=a.name, seed=5,
                              params=LinkParams(delay_s=0.040, jitter_s=0.004, loss=0.10)) as imp:
            assert imp.chain in zf_chains(a.name)
            r = subprocess.run(in_ns(a, sys.executable, "-c", UDP_PING, B_IP, str(port), "300"),
                               capture_output=True, text=True, timeout=60)
            res = json.loads(r.stdout)
        counters = dict(imp.counters)
        assert zf_chains(a.name) == []
    finally:
        echo.close()
    rtts = res["rtts"]
    lost = res["sent"] - len(rtts)
    med = statistics.median(rtts)
    print(f"\n[nfqueue] UDP a->b held 40 ms +- 4 ms, 10 % dropped: RTT median {med * 1e3:.1f} ms, sd "
          f"{statistics.pstdev(rtts) * 1e3:.1f} ms, lost {lost}/300 ({lost / 3:.1f} %); queue {counters}")
    assert abs(med - 0.040) < 2 * 0.004 + 0.002
    assert abs(lost / 300 - 0.10) < 4 * (0.09 / 300) ** 0.5
    assert counters["dropped_loss"] == lost


async def test_zenoh_tls_between_namespaces_with_packet_delay_and_loss(two_hosts, tmp_path: Path) -> None:
    """GIVEN two Zenoh peer processes on hosts a and b linked over tls/ (throwaway CA, the
    certificate names b's address), and NFQUEUE in a holding every TCP segment a sends
    50 ms and dropping 5 % of them (real segments of the TLS stream)
    WHEN a publishes stamped samples at 50 Hz to b for 3 s
    THEN the undisturbed samples (10th percentile of the one-way delay) took 50 ms within
    6 ms; retransmissions of dropped segments hold the samples behind them (head-of-line
    blocking: median and tail above 50 ms, printed); every sample arrives, in order (TCP
    retransmitted what was dropped), and the queue really dropped segments."""
    a, b = two_hosts
    pki = make_test_pki(tmp_path / "pki", ips=(B_IP, A_IP, "127.0.0.1"))
    tls = ["--tls-ca", pki["ca"], "--tls-cert", pki["cert"], "--tls-key", pki["key"]]
    env_py = [sys.executable, "-m", "zenflock.netem.probe"]
    sub = Proc(in_ns(b, *env_py, "--listen", f"tls/{B_IP}:7447", "--sub", "netem/tls", *tls))
    pub = None
    try:
        sub.wait_line("PROBE READY", 20)
        with PacketImpairment(matches=[["-o", "zfa", "-p", "tcp"]], netns=a.name, seed=9,
                              params=LinkParams(delay_s=0.050, loss=0.05)) as imp:
            pub = Proc(in_ns(a, *env_py, "--listen", f"tls/{A_IP}:7448", "--connect", f"tls/{B_IP}:7447",
                             "--pub", "netem/tls", "--rate", "50", *tls))
            pub.wait_line("PROBE READY", 20)
            await asyncio.sleep(3.5)
        counters = dict(imp.counters)
        rx = [(int(s), float(d)) for _, s, d in (ln.split() for ln in sub.lines if ln.startswith("RX "))]
    finally:
        if pub is not None:
            pub.close()
        sub.close()
    assert len(rx) > 50, f"{len(rx)} samples: {sub.stderr_text()} {pub.stderr_text() if pub else ''}"
    ds = sorted(d for _, d in rx[5:])
    seqs = [s for s, _ in rx]
    p10 = ds[len(ds) // 10]
    print(f"\n[nfqueue] zenoh tls/ a->b, segments held 50 ms, 5 % dropped: one-way p10 {p10 * 1e3:.1f} ms, median "
          f"{statistics.median(ds) * 1e3:.1f} ms, p95 {ds[int(0.95 * len(ds))] * 1e3:.1f} ms, max {ds[-1] * 1e3:.1f} ms over {len(ds)} samples; "
          f"queue {counters}")
    assert abs(p10 - 0.050) < 0.006
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert counters["dropped_loss"] >= 3


def test_rules_are_removed_on_sigterm_and_stale_chains_of_a_killed_process_are_reaped() -> None:
    """GIVEN the helper's CLI delaying UDP to a loopback port
    WHEN it gets SIGTERM; and another instance gets SIGKILL
    THEN the first removes its chain before exiting (rc 0); the second leaves its chain,
    packets still pass (--queue-bypass), and reap_stale() removes it."""
    port = free_port()
    cmd = [sys.executable, "-m", "zenflock.netem.nfqueue", "--match", f"-o lo -p udp --dport {port}",
           "--params", "delay=5ms"]
    p = Proc(cmd)
    p.wait_line("NFQUEUE READY", 10)
    mine = [c for c in zf_chains() if c.startswith(f"ZF{p.pid}Q")]
    assert mine
    p.signal(signal.SIGTERM)
    rc = p.popen.wait(10)
    p.close()
    assert rc == 0 and not [c for c in zf_chains() if c.startswith(f"ZF{p.pid}Q")]

    k = Proc(cmd)
    k.wait_line("NFQUEUE READY", 10)
    k.kill()
    k.close()
    left = [c for c in zf_chains() if c.startswith(f"ZF{k.pid}Q")]
    import socket

    srv = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    srv.bind(("127.0.0.1", port))
    srv.settimeout(1.0)
    socket.socket(socket.AF_INET, socket.SOCK_DGRAM).sendto(b"x", ("127.0.0.1", port))
    t0 = time.monotonic()
    got = srv.recvfrom(10)[0]
    srv.close()
    reaped = reap_stale()
    print(f"\n[nfqueue] SIGTERM: chain removed (rc {rc}); SIGKILL left {left}, a datagram still passed in "
          f"{(time.monotonic() - t0) * 1e3:.1f} ms; reaped {reaped}")
    assert left and got == b"x"
    assert set(left) <= set(reaped) and not [c for c in zf_chains() if c.startswith(f"ZF{k.pid}Q")]
    assert REPO_ROOT.exists()
