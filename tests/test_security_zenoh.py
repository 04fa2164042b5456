"""Zenoh mutual TLS and access control on real sessions and processes (eclipse-zenoh 1.10.2).

The receiving nodes run as `python -m tests.test_security_zenoh` probes (a Zenoh peer,
client or router with an identity's settings from `zenflock.security.zenoh_secure`),
which print what their application saw and the refusals their own Zenoh counted (its
ACL trace log, tapped in-process: `ZenohLogTap` + `AclDenialCounter`). Attackers and ground
tools are sessions of the test process. Loopback only, free ports, every process stopped.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import queue
import re
import signal
import statistics
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from tests.helpers_procs import Proc, free_port, start_module
from zenflock import keys
from zenflock.errors import ConfigError
from zenflock.net.zconfig import peer_settings, to_config
from zenflock.security import pki
from zenflock.security import zenoh_secure as zs

SWARM = "sec"
UAVS = (1, 2, 3)
R = f"zenflock/{SWARM}"


# ----------------------------------------------------------------------------- probe
def _probe_settings(ns: argparse.Namespace) -> dict[str, Any]:
    uavs = [int(u) for u in ns.uavs.split(",")]
    common: dict[str, Any] = {"swarm": ns.swarm, "uav_ids": uavs, "acl": not ns.no_acl}
    if ns.mode == "router":
        return zs.secure_router_settings(ns.keys, listen=ns.listen, **common)
    if ns.mode == "client":
        return zs.secure_client_settings(ns.keys, ns.identity, connect=ns.connect, **common)
    if ns.plain:
        return peer_settings(listen=ns.listen or ["tcp/127.0.0.1:0"], connect=ns.connect)
    return zs.secure_peer_settings(ns.keys, ns.identity, listen=ns.listen or ["tls/127.0.0.1:0"],
                                   connect=ns.connect, **common)


def _probe(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.test_security_zenoh")
    p.add_argument("--mode", choices=["peer", "client", "router"], default="peer")
    p.add_argument("--keys", required=True)
    p.add_argument("--identity", default="router")
    p.add_argument("--swarm", default=SWARM)
    p.add_argument("--uavs", default="1,2,3")
    p.add_argument("--listen", action="append", default=[])
    p.add_argument("--connect", action="append", default=[])
    p.add_argument("--no-acl", action="store_true")
    p.add_argument("--plain", action="store_true", help="insecure tcp peer (latency baseline)")
    p.add_argument("--sub", action="append", default=[])
    p.add_argument("--watch", action="append", default=[])
    p.add_argument("--queryable", action="append", default=[])
    p.add_argument("--echo-to", default=None, help="put every sample of --sub on this key")
    p.add_argument("--no-log", action="store_true", help="no zenoh log, no refusal counting")
    ns = p.parse_args(argv)

    tap = zs.ZenohLogTap()
    if not ns.no_log:
        tap.start()
        zenoh.init_log_from_env_or(zs.ACL_LOG_FILTER)
    out_lock = threading.Lock()

    def say(line: str) -> None:
        with out_lock:
            sys.stdout.write(line + "\n")
            sys.stdout.flush()

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    session = zenoh.open(to_config(_probe_settings(ns)))
    keep: list[Any] = []
    try:
        if ns.echo_to:
            pub = session.declare_publisher(ns.echo_to, congestion_control=zenoh.CongestionControl.BLOCK,
                                            express=True)
            keep.append(pub)
            for key in ns.sub:
                keep.append(session.declare_subscriber(key, lambda s: pub.put(s.payload.to_bytes())))
        else:
            for key in ns.sub:
                keep.append(session.declare_subscriber(
                    key, lambda s: say(f"RECV {s.key_expr} {s.payload.to_bytes().decode(errors='replace')}")))
        for key in ns.watch:
            keep.append(session.liveliness().declare_subscriber(
                key, lambda s: say(f"LIVE {str(s.kind).rsplit('.', 1)[-1]} {s.key_expr}"), history=True))

        def on_query(q: zenoh.Query) -> None:
            key = str(q.key_expr)
            say(f"QUERY {key}")
            q.reply(key if "*" not in key else qkeys[0], f"ok:{ns.identity}".encode())

        qkeys = ns.queryable
        for key in qkeys:
            keep.append(session.declare_queryable(key, on_query))
        say(f"PROBE READY zid={session.info.zid()}")
        last = ""
        while not stop.wait(0.1):
            snap = json.dumps(tap.counter.snapshot(), sort_keys=True)
            if snap != last:
                say(f"DENIALS {snap}")
                last = snap
    finally:
        for k in keep:
            with contextlib.suppress(Exception):
                k.undeclare()
        session.close()
        say(f"DENIALS {json.dumps(tap.counter.snapshot(), sort_keys=True)}")
        tap.close()
    return 0


# ---------------------------------------------------------------------------- helpers
@pytest.fixture(scope="module")
def keys_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("swarm-keys")
    pki.init_keys(out, uav_ids=UAVS)
    return out


@pytest.fixture(scope="module")
def foreign_keys(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Same identities, issued by another CA (self-signed by someone else)."""
    out = tmp_path_factory.mktemp("foreign-keys")
    pki.init_keys(out, uav_ids=UAVS)
    return out


def tls_ep() -> str:
    return f"tls/127.0.0.1:{free_port()}"


def start_probe(keys_dir: Path, *args: str) -> Proc:
    return start_module("tests.test_security_zenoh", "--keys", str(keys_dir), *args,
                        ready="PROBE READY", timeout_s=20.0)


@contextlib.contextmanager
def probes() -> Iterator[list[Proc]]:
    started: list[Proc] = []
    try:
        yield started
    finally:
        for pr in reversed(started):
            pr.close()


@contextlib.contextmanager
def sessions() -> Iterator[Callable[[dict[str, Any]], zenoh.Session]]:
    opened: list[zenoh.Session] = []

    def open_(settings: dict[str, Any]) -> zenoh.Session:
        s = zenoh.open(to_config(settings))
        opened.append(s)
        return s

    try:
        yield open_
    finally:
        for s in reversed(opened):
            s.close()


def received(proc: Proc, prefix: str) -> list[str]:
    return [line for line in list(proc.lines) if line.startswith(prefix)]


def denials(proc: Proc) -> dict[str, int]:
    lines = received(proc, "DENIALS ")
    return json.loads(lines[-1][len("DENIALS "):]) if lines else {}


def wait_for(cond: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


def no_acl(settings: dict[str, Any]) -> dict[str, Any]:
    """An attacker's session: the stolen/own certificate, none of the swarm's rules."""
    settings.pop("access_control", None)
    return settings


def client(keys_dir: Path, identity: str, router: str, **kw: Any) -> dict[str, Any]:
    return zs.secure_client_settings(keys_dir, identity, swarm=SWARM, uav_ids=UAVS, connect=[router], **kw)


def peer(keys_dir: Path, identity: str, router: str, **kw: Any) -> dict[str, Any]:
    return zs.secure_peer_settings(keys_dir, identity, swarm=SWARM, uav_ids=UAVS, connect=[router], **kw)


def router_probe(keys_dir: Path, ep: str) -> Proc:
    return start_probe(keys_dir, "--mode", "router", "--listen", ep)


# ------------------------------------------------------------------------------ tests
def test_settings_refuse_tcp_endpoints_and_carry_mtls(keys_dir: Path) -> None:
    # GIVEN secure settings for uav2 WHEN built THEN tls only, mutual, default deny
    s = zs.secure_peer_settings(keys_dir, "uav2", swarm=SWARM, uav_ids=UAVS)
    tls = s["transport"]["link"]["tls"]
    assert tls["enable_mtls"] is True and s["transport"]["link"]["protocols"] == ["tls"]
    assert Path(tls["connect_certificate"]) == (keys_dir / "uav2" / "cert.pem").resolve()
    assert s["access_control"]["default_permission"] == "deny"
    cfg = to_config(s)  # zenoh itself accepts the block
    assert json.loads(cfg.get_json("access_control"))["enabled"] is True
    # WHEN an endpoint is tcp/ THEN ConfigError naming it
    with pytest.raises(ConfigError, match=re.escape("tcp/127.0.0.1:7447")):
        zs.secure_client_settings(keys_dir, "gcs", swarm=SWARM, uav_ids=UAVS, connect=["tcp/127.0.0.1:7447"])


def test_denial_counter_counts_only_decisions_that_dropped_a_message() -> None:
    # GIVEN zenoh 1.10 log lines: a key's permissions being cached (decisions, no drop), a
    # refused put (decision + drop on the same thread), a cached refusal, drop-only lines
    zid = "aa079997328f3012f6839c7f72fca807"
    subj = "Interface(lo)+CertCommonName(uav3)+Transport(Tls)+" + zid
    tgt = "zenoh::net::routing::interceptor"
    lines = [
        f"T TRACE ThreadId(11) {tgt}::access_control: ACL (ingress): caching permissions for `{R}/uav/2/alive` ...",
        f"T TRACE ThreadId(11) {tgt}::access_control: {zid} on {subj} is unauthorized to Put (ingress) on {R}/uav/2/alive",
        f"T TRACE ThreadId(11) {tgt}::access_control: {zid} on {subj} is authorized to Query (egress) on {R}/uav/2/alive",
        f"T TRACE ThreadId(12) {tgt}::access_control: {zid} on {subj} is unauthorized to Put (ingress) on {R}/uav/2/state",
        f"T TRACE ThreadId(11) {tgt}::access_control: Using cached result: {zid} is unauthorized to Liveliness Token (ingress) on {R}/uav/2/alive",
        f"T TRACE ThreadId(12) {tgt}: Msg intercepted!",
        f"T TRACE ThreadId(11) {tgt}: Msg intercepted!",
        f"T TRACE ThreadId(13) {tgt}: Msg intercepted!",
    ]
    # WHEN counted THEN one refusal per drop, attributed to its thread's last denial
    c = zs.lines_counter(lines)
    assert c.snapshot() == {f"ingress Put {R}/uav/2/state": 1, f"ingress Liveliness Token {R}/uav/2/alive": 1,
                            "? ? ?": 1}
    assert c.total(flow="ingress") == 2 and c.total() == 3


def test_node_without_a_valid_certificate_cannot_join(keys_dir: Path, foreign_keys: Path) -> None:
    # GIVEN a secure router and UAV 1 publishing its state at 50 Hz
    ep = tls_ep()
    with probes() as procs, sessions() as open_:
        procs.append(router_probe(keys_dir, ep))
        uav1 = open_(peer(keys_dir, "uav1", ep))
        stop = threading.Event()

        def publish() -> None:
            while not stop.wait(0.02):
                uav1.put(keys.state(SWARM, 1), b"{}")

        t = threading.Thread(target=publish, daemon=True)
        t.start()
        try:
            # WHEN clients with another CA's certificate, with no certificate, or on tcp/ open
            # THEN open() fails
            bad_clients = {
                "foreign CA": client(foreign_keys, "gcs", ep),
                "no certificate": client(keys_dir, "gcs", ep),
                "plain tcp": {"mode": "client", "connect": {"endpoints": [ep.replace("tls/", "tcp/")]},
                              "scouting": {"multicast": {"enabled": False}}},
            }
            tls_block = bad_clients["no certificate"]["transport"]["link"]["tls"]
            bad_clients["no certificate"]["transport"]["link"]["tls"] = {
                "root_ca_certificate": tls_block["root_ca_certificate"]}
            for name, settings in bad_clients.items():
                with pytest.raises(zenoh.ZError):
                    open_(settings)
                    pytest.fail(f"a client with {name} joined")
            # WHEN peers with a foreign certificate or none open THEN they open (zenoh peers
            # retry silently) but link to nobody and receive nothing
            got: list[str] = []
            rogue_settings = [no_acl(peer(foreign_keys, "uav2", ep))]
            none = no_acl(peer(keys_dir, "uav2", ep))
            # (without a key it cannot listen on tls/ at all: it listens on tcp/, dials tls/)
            none["transport"]["link"] = {"tls": {"root_ca_certificate": str(keys_dir / "ca.pem")}}
            none["listen"]["endpoints"] = ["tcp/127.0.0.1:0"]
            rogue_settings.append(none)
            rogues = [open_(s) for s in rogue_settings]
            subs = [r.declare_subscriber(f"{R}/**", lambda s: got.append(str(s.key_expr))) for r in rogues]
            time.sleep(1.5)
            for r in rogues:
                assert list(r.info.routers_zid()) == [] and list(r.info.peers_zid()) == []
            assert got == []
            # AND the router never linked them either: UAV 1 sees only the router
            assert len(list(uav1.info.routers_zid())) == 1 and list(uav1.info.peers_zid()) == []
            del subs
        finally:
            stop.set()
            t.join(timeout=2)


def test_uav3_cannot_speak_as_uav2_and_the_refusal_is_counted(keys_dir: Path) -> None:
    # GIVEN a router and UAV 2's "agent" session (a probe) subscribed to every state and alive
    ep = tls_ep()
    with probes() as procs, sessions() as open_:
        procs.append(router_probe(keys_dir, ep))
        agent2 = start_probe(keys_dir, "--identity", "uav2", "--connect", ep,
                             "--sub", keys.all_states(SWARM), "--watch", keys.all_alive(SWARM))
        procs.append(agent2)
        # AND a real peer holding UAV 3's certificate, with no ACL of its own
        uav3 = open_(no_acl(peer(keys_dir, "uav3", ep)))
        own_pub = uav3.declare_publisher(keys.state(SWARM, 3), congestion_control=zenoh.CongestionControl.BLOCK)
        assert wait_for(lambda: bool(list(uav3.info.peers_zid())), 5.0), "uav3 never met uav2"
        time.sleep(0.3)  # let the subscriber declarations settle
        # WHEN it publishes 20 samples on UAV 2's state key and 20 on its own, and declares
        # liveliness tokens for UAV 2 and itself
        n = 20
        for i in range(n):
            uav3.put(keys.state(SWARM, 2), f"forged-{i}", congestion_control=zenoh.CongestionControl.BLOCK)
            own_pub.put(f"own-{i}")
            time.sleep(0.005)
        tok_forged = uav3.liveliness().declare_token(keys.alive(SWARM, 2))
        tok_own = uav3.liveliness().declare_token(keys.alive(SWARM, 3))
        assert wait_for(lambda: len(received(agent2, f"RECV {keys.state(SWARM, 3)}")) == n, 5.0)
        assert wait_for(lambda: any(keys.alive(SWARM, 3) in ln for ln in received(agent2, "LIVE PUT")), 5.0)

        # THEN UAV 2's application saw every own sample of UAV 3 and none of the forged ones
        def total(action: str, key: str) -> int:
            return denials(agent2).get(f"ingress {action} {key}", 0)

        assert wait_for(lambda: total("Put", keys.state(SWARM, 2)) == n, 3.0), denials(agent2)
        assert received(agent2, f"RECV {keys.state(SWARM, 2)}") == []
        assert [ln for ln in received(agent2, "LIVE") if keys.alive(SWARM, 2) in ln] == []
        # AND its own Zenoh counted each refusal: 20 puts and the token
        assert wait_for(lambda: total("Liveliness Token", keys.alive(SWARM, 2)) >= 1, 3.0), denials(agent2)
        assert not any(k.endswith(keys.state(SWARM, 3)) for k in denials(agent2))
        del tok_forged, tok_own


def test_only_the_ground_station_may_command(keys_dir: Path) -> None:
    # GIVEN a router (counting), the leader UAV 1 serving cmd/leader and cmd/formation, and
    # the bridge serving sim/cmd
    ep = tls_ep()
    with probes() as procs, sessions() as open_:
        router = router_probe(keys_dir, ep)
        procs.append(router)
        leader = start_probe(keys_dir, "--identity", "uav1", "--connect", ep,
                             "--queryable", keys.cmd_leader(SWARM), "--queryable", keys.cmd_formation(SWARM))
        bridge = start_probe(keys_dir, "--identity", "bridge", "--connect", ep,
                             "--queryable", keys.sim_cmd(SWARM))
        procs += [leader, bridge]
        targets = [keys.cmd_leader(SWARM), keys.cmd_formation(SWARM), keys.sim_cmd(SWARM)]
        askers = {
            "gcs": open_(client(keys_dir, "gcs", ep)),
            "observer client": open_(no_acl(client(keys_dir, "observer", ep))),
            "uav3 client": open_(no_acl(client(keys_dir, "uav3", ep))),
            "uav3 peer": open_(no_acl(peer(keys_dir, "uav3", ep))),
            "bridge client": open_(no_acl(client(keys_dir, "bridge", ep))),
        }
        assert wait_for(lambda: bool(list(askers["uav3 peer"].info.peers_zid())), 5.0)
        time.sleep(0.3)

        def ask(session: zenoh.Session, key: str) -> list[bytes]:
            return [r.ok.payload.to_bytes() for r in session.get(key, timeout=0.7) if r.ok is not None]

        # WHEN every identity other than the ground station queries the command keys
        for name, s in askers.items():
            if name == "gcs":
                continue
            for key in targets:
                # THEN it gets no reply
                assert ask(s, key) == [], f"{name} got a reply on {key}"
        # AND the queryables never saw a query
        assert received(leader, "QUERY") == [] and received(bridge, "QUERY") == []
        # AND the router counted the clients' refused queries; the leader the peer's
        assert wait_for(lambda: sum(n for k, n in denials(router).items()
                                    if k.startswith("ingress Query") and k.endswith(keys.cmd_leader(SWARM))) >= 3, 3.0), denials(router)
        assert wait_for(lambda: denials(leader).get(f"ingress Query {keys.cmd_leader(SWARM)}", 0) >= 1, 3.0), denials(leader)
        # WHEN the ground station queries THEN each command reaches its queryable and is answered
        assert ask(askers["gcs"], keys.cmd_leader(SWARM)) == [b"ok:uav1"]
        assert ask(askers["gcs"], keys.cmd_formation(SWARM)) == [b"ok:uav1"]
        assert ask(askers["gcs"], keys.sim_cmd(SWARM)) == [b"ok:bridge"]
        # (the probe prints the query before it replies, but its stdout is read by a thread:
        # the line may land after the reply)
        assert wait_for(lambda: len(received(leader, "QUERY")) == 2 and len(received(bridge, "QUERY")) == 1, 3.0), \
            (received(leader, "QUERY"), received(bridge, "QUERY"))


def test_observer_reads_everything_and_writes_nothing(keys_dir: Path) -> None:
    # GIVEN a router, a ground station listening to everything (a probe), and an observer
    # client subscribed to every sample and every liveliness token
    ep = tls_ep()
    with probes() as procs, sessions() as open_:
        router = router_probe(keys_dir, ep)
        procs.append(router)
        listener = start_probe(keys_dir, "--identity", "gcs", "--mode", "client", "--connect", ep,
                               "--sub", f"{R}/**")
        procs.append(listener)
        observer = open_(client(keys_dir, "observer", ep))
        seen: queue.SimpleQueue[str] = queue.SimpleQueue()
        obs_sub = observer.declare_subscriber(f"{R}/**", lambda s: seen.put(str(s.key_expr)))
        obs_live = observer.liveliness().declare_subscriber(f"{R}/**", lambda s: seen.put(f"alive {s.key_expr}"),
                                                            history=True)
        uav2 = open_(peer(keys_dir, "uav2", ep))
        bridge = open_(peer(keys_dir, "bridge", ep))
        at_uav2: list[str] = []
        uav2_sub = uav2.declare_subscriber(f"{R}/**", lambda s: at_uav2.append(s.payload.to_bytes().decode()))
        tok = uav2.liveliness().declare_token(keys.alive(SWARM, 2))
        time.sleep(0.5)
        # WHEN UAV 2 and the bridge publish
        uav2.put(keys.state(SWARM, 2), b"s")
        bridge.put(keys.sim_truth(SWARM, 2), b"t")
        bridge.put(keys.sim_obstacle(SWARM, "o1"), b"o")
        bridge.put(keys.sim_clock(SWARM), b"c")
        # THEN the observer receives all of it
        want = {keys.state(SWARM, 2), keys.sim_truth(SWARM, 2), keys.sim_obstacle(SWARM, "o1"),
                keys.sim_clock(SWARM), f"alive {keys.alive(SWARM, 2)}"}
        got: set[str] = set()
        deadline = time.monotonic() + 5.0
        while not want <= got and time.monotonic() < deadline:
            with contextlib.suppress(queue.Empty):
                got.add(seen.get(timeout=0.1))
        assert want <= got
        # WHEN an observer (with the swarm ACL, and one without) puts on UAV, sim and cmd keys
        rogue_obs = open_(no_acl(client(keys_dir, "observer", ep)))
        n_before = len(received(listener, "RECV"))
        for s in (observer, rogue_obs):
            for key in (keys.state(SWARM, 1), keys.sim_clock(SWARM), keys.sim_obstacle(SWARM, "x"),
                        keys.leader_announcement(SWARM, 1)):
                s.put(key, b"observer-write")
        forged_tok = rogue_obs.liveliness().declare_token(keys.alive(SWARM, 1))
        # THEN nobody receives any of it, and the router counted the rogue's refused puts
        assert wait_for(lambda: sum(n for k, n in denials(router).items() if k.startswith("ingress Put")) >= 4, 3.0), denials(router)
        time.sleep(0.2)
        assert [ln for ln in received(listener, "RECV")[n_before:] if "observer-write" in ln] == []
        assert "observer-write" not in at_uav2
        while not seen.empty():
            got.add(seen.get())
        assert f"alive {keys.alive(SWARM, 1)}" not in got
        del obs_sub, obs_live, tok, forged_tok, uav2_sub


def _ping_pong(open_: Callable[[dict[str, Any]], zenoh.Session], settings: dict[str, Any], n: int) -> list[float]:
    """`n` round trips (after 100 warm-up ones) of a 200 B sample stamped with its seq."""
    s = open_(settings)
    pong: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    sub = s.declare_subscriber(keys.state(SWARM, 2), lambda smp: pong.put(smp.payload.to_bytes()))
    pub = s.declare_publisher(keys.state(SWARM, 1), congestion_control=zenoh.CongestionControl.BLOCK, express=True)
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:  # wait until the echo answers
        pub.put(b"hello")
        with contextlib.suppress(queue.Empty):
            pong.get(timeout=0.1)
            break
    time.sleep(0.2)
    while not pong.empty():
        pong.get()
    rtts: list[float] = []
    for i in range(n + 100):
        tag = f"{i:08d}".encode()
        payload = tag + b"x" * 192
        t0 = time.perf_counter()
        pub.put(payload)
        while pong.get(timeout=2.0)[:8] != tag:
            pass
        if i >= 100:
            rtts.append((time.perf_counter() - t0) * 1e3)
    del sub
    return rtts


def test_latency_secure_vs_plain(keys_dir: Path) -> None:
    # GIVEN an echo peer (UAV 2) and a pinging peer (UAV 1), directly linked, 200 B payload,
    # WHEN they ping-pong over plain tcp and then over mTLS with the ACL on both sides
    n = 2000
    results: dict[str, dict[str, float]] = {}
    for mode in ("plain", "secure"):
        proto = "tcp" if mode == "plain" else "tls"
        ep = f"{proto}/127.0.0.1:{free_port()}"
        extra = ["--plain"] if mode == "plain" else []
        with probes() as procs, sessions() as open_:
            procs.append(start_probe(keys_dir, "--identity", "uav2", "--listen", ep, "--no-log", *extra,
                                     "--sub", keys.state(SWARM, 1), "--echo-to", keys.state(SWARM, 2)))
            if mode == "plain":
                settings = peer_settings(listen=["tcp/127.0.0.1:0"], connect=[ep])
            else:
                settings = zs.secure_peer_settings(keys_dir, "uav1", swarm=SWARM, uav_ids=UAVS, connect=[ep])
            rtts = sorted(_ping_pong(open_, settings, n))
        results[mode] = {"p50_ms": statistics.median(rtts), "p99_ms": rtts[int(0.99 * len(rtts)) - 1]}
    print(f"\nping-pong RTT 200 B, {n} round trips: {json.dumps(results)}")
    report = os.environ.get("ZENFLOCK_LATENCY_REPORT")
    if report:
        Path(report).write_text(json.dumps(results, indent=2))
    # THEN the secure mesh works and costs little (generous bound: shared CI cores)
    assert results["secure"]["p50_ms"] < max(5.0, 5 * results["plain"]["p50_ms"])


if __name__ == "__main__":
    sys.exit(_probe(sys.argv[1:]))
