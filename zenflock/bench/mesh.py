"""Mesh latency: an agent's State over Zenoh against raw zenoh-python and raw UDP.

Two processes on loopback, `ping` and `pong` (`python -m zenflock.bench.mesh ping|pong`),
each a zenflock Zenoh peer (the agent's `peer_settings`, the direct peer link of a run)
plus a second, plain zenoh session for the raw figures. Every figure is a ping-pong round
trip; one-way = round trip / 2. Four paths, interleaved in blocks of `block` rounds (the
first block of each is warm-up), so machine noise hits them alike:

- "mesh": the agent's own code on both sides (an `onboard.agent.OnboardAgent` built from
  the default scenario, not started): `_publish_state` (State from the estimate, encode,
  put through `ZenohNode`'s publisher) -> the peer's `ZenohNode` subscription hands the
  sample to the asyncio loop -> `on_state_sample` decodes it, checks it and stores it in the
  core's neighbour table. That is the moment the state is available; the peer then
  publishes its own state the same way back. One-way = publish -> decoded state usable.
- "raw_async": plain `session.declare_publisher().put(payload)` of the same bytes; the
  subscriber callback hands `payload.to_bytes()` to the loop with
  `loop.call_soon_threadsafe` (the hand-off ZenohNode uses), the loop echoes it.
- "raw_task": raw_async, but the echo is put by a task that the loop callback wakes (an
  asyncio.Event), as the agent's code runs in a task woken by the sample: the floor of the
  "mesh" path's structure (one task wake-up more than raw_async on the echo side).
- "raw_codec": raw_task with the codec every State hop needs: the sender encodes (and
  validates) the State `_publish_state` builds, the receiver decodes and validates it as a
  State before it wakes anyone. The floor of the "mesh" path with the brief's JSON payload
  and validation: what is left between it and "mesh" is zenflock's own per-hop work.
- "raw_blocking": the same, received with a blocking `recv()` on a FifoChannel in a
  thread that echoes at once (no asyncio).
- "udp_async": the same bytes over an asyncio datagram endpoint (the MAVLink links' I/O),
  the floor of a lockstep tick's two MAVLink hops.

`run(secure=True)` runs the same pair over mutual TLS with the swarm's access control (the
default of every run): both sides as their UAV identities (ping uav2, pong uav3) from a
fresh key folder, the "mesh" path with the ACL, the raw paths over mTLS without it (their
keys are outside the swarm's key space). The bench prints both side by side.

`run()` (in the bench process) starts both children, collects ping's JSON line, and
stops them: a "stop" put on the control key, SIGTERM after a grace period, SIGKILL last.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Awaitable, Callable
from typing import Any

from zenflock import messages as msgs
from zenflock.bench.measure import Dist, free_tcp_port, spread

SWARM = "zfbench"
PING_ID, PONG_ID = 2, 3
RAW = "zfbench/raw"
CTL = "zfbench/ctl"
MODES = ("mesh", "raw_async", "raw_task", "raw_codec", "raw_blocking", "udp_async")


def _agent(uav_id: int) -> Any:
    """An OnboardAgent of the default scenario (not started), with an own estimate."""
    from onboard.agent import AgentOptions, OnboardAgent
    from onboard.core.measurements import GpsFix
    from zenflock.config import load_scenario
    from zenflock.mav.ports import PortPlan

    sc = load_scenario("default")
    opts = AgentOptions(uav_id=uav_id, scenario=sc, swarm=SWARM, clock="lockstep", router=(), listen=(),
                        port_plan=PortPlan(), out_dir=None, signing_key=None, lockstep_timeout_s=2.0,
                        clock_offset_s=0.0, lease_s=None, avoidance="composite", ground_timeout_s=0.0)
    agent = OnboardAgent(opts)
    u = sc.uav(uav_id)
    agent.core.on_measurement(GpsFix(stamp_s=0.0, x_m=u.x_m, y_m=u.y_m, h_m=u.h_m, vx_mps=0.0, vy_mps=56.0,
                                     vh_mps=0.0, hacc_m=1.5, vacc_m=3.0, sacc_mps=0.3))
    agent.core.estimate(0.0)
    return agent


class _Udp(asyncio.DatagramProtocol):
    def __init__(self, on_data: Any) -> None:
        self.on_data = on_data
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: Any) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.on_data(data, addr)


class Side:
    """One process of the pair: the agent's node, a raw session, a UDP endpoint."""

    def __init__(self, role: str, agent_ep: str, raw_ep: str, connect_agent: str | None,
                 connect_raw: str | None, keys_dir: str | None = None) -> None:
        self.role = role
        self.keys_dir = keys_dir
        self.agent_ep, self.raw_ep = agent_ep, raw_ep
        self.connect_agent, self.connect_raw = connect_agent, connect_raw
        self.me, self.peer = ("ping", "pong") if role == "ping" else ("pong", "ping")
        self.stop = asyncio.Event()

    async def run(self, *, udp_port: int, peer_udp: int | None, rounds: int, block: int) -> dict[str, Any] | None:
        import zenoh

        from zenflock import keys
        from zenflock.net.node import ZenohNode
        from zenflock.net.zconfig import peer_settings, to_config

        loop = asyncio.get_running_loop()
        uid = PING_ID if self.role == "ping" else PONG_ID
        agent = _agent(uid)
        a_conn = [self.connect_agent] if self.connect_agent else []
        r_conn = [self.connect_raw] if self.connect_raw else []
        if self.keys_dir:
            from zenflock.security.pki import uav_identity
            from zenflock.security.runtime import NetSecurity

            sec, ident = NetSecurity.secure(self.keys_dir, SWARM), uav_identity(uid)
            settings = sec.peer(ident, listen=[self.agent_ep], connect=a_conn)
            raw_settings = sec.peer(ident, listen=[self.raw_ep], connect=r_conn, acl=False)
        else:
            settings = peer_settings(listen=[self.agent_ep], connect=a_conn)
            raw_settings = peer_settings(listen=[self.raw_ep], connect=r_conn)
        raw = await loop.run_in_executor(None, zenoh.open, to_config(raw_settings))
        try:
            async with ZenohNode(settings, name=f"bench-{self.role}") as node:
                agent.node = node
                agent._pub = node.publisher(keys.state(SWARM, uid), congestion="block")
                node.subscribe(keys.all_states(SWARM), maxsize=4096, remote_only=True,
                               consumer=agent.on_state_sample)  # as the lockstep agent
                tasks: list[asyncio.Task[Any]] = []
                # raw asyncio path
                pending: dict[str, asyncio.Future[bytes] | None] = {"f": None, "t": None, "c": None}
                apub = raw.declare_publisher(f"{RAW}/async/{self.peer}", express=True,
                                             congestion_control=zenoh.CongestionControl.BLOCK)
                bpub = raw.declare_publisher(f"{RAW}/block/{self.peer}", express=True,
                                             congestion_control=zenoh.CongestionControl.BLOCK)
                tpub = raw.declare_publisher(f"{RAW}/task/{self.peer}", express=True,
                                             congestion_control=zenoh.CongestionControl.BLOCK)
                cpub = raw.declare_publisher(f"{RAW}/codec/{self.peer}", express=True,
                                             congestion_control=zenoh.CongestionControl.BLOCK)
                task_in: dict[str, bytes] = {}
                task_ev = asyncio.Event()
                codec_in: dict[str, bytes] = {}
                codec_ev = asyncio.Event()

                def woken_path(slot: str, box: dict[str, bytes], ev: asyncio.Event,
                               codec: bool) -> Callable[[Any], None]:
                    """The zenoh callback of a raw path whose echo is put by a woken task;
                    `codec`: the received bytes are decoded and validated as a State first."""
                    def on_loop(p: bytes) -> None:
                        if codec:
                            msgs.decode(p, msgs.State)
                        if self.role == "pong":  # wake the echo task, as a state wakes the agent's tick
                            box["p"] = p
                            ev.set()
                            return
                        f = pending[slot]
                        if f is not None and not f.done():
                            f.set_result(p)

                    def on_sample(sample: Any) -> None:  # zenoh thread: hand-off only
                        with contextlib.suppress(RuntimeError):
                            loop.call_soon_threadsafe(on_loop, sample.payload.to_bytes())
                    return on_sample

                on_task = woken_path("t", task_in, task_ev, codec=False)
                on_codec = woken_path("c", codec_in, codec_ev, codec=True)

                def on_async_loop(p: bytes) -> None:
                    if self.role == "pong":
                        apub.put(p)
                        return
                    f = pending["f"]
                    if f is not None and not f.done():
                        f.set_result(p)

                def on_async(sample: Any) -> None:  # zenoh thread: hand-off only
                    with contextlib.suppress(RuntimeError):
                        loop.call_soon_threadsafe(on_async_loop, sample.payload.to_bytes())

                asub = raw.declare_subscriber(f"{RAW}/async/{self.me}", on_async)
                tsub = raw.declare_subscriber(f"{RAW}/task/{self.me}", on_task)
                codec_sub = raw.declare_subscriber(f"{RAW}/codec/{self.me}", on_codec)
                bsub = raw.declare_subscriber(f"{RAW}/block/{self.me}", zenoh.handlers.FifoChannel(64))
                csub = raw.declare_subscriber(CTL, lambda _s: loop.call_soon_threadsafe(self.stop.set))
                # UDP path
                udp_pending: dict[str, asyncio.Future[bytes] | None] = {"f": None}

                def on_udp(data: bytes, addr: Any) -> None:
                    if self.role == "pong":
                        assert proto.transport is not None
                        proto.transport.sendto(data, addr)
                        return
                    f = udp_pending["f"]
                    if f is not None and not f.done():
                        f.set_result(data)

                proto = _Udp(on_udp)
                await loop.create_datagram_endpoint(lambda: proto, local_addr=("127.0.0.1", udp_port))
                try:
                    if self.role == "pong":
                        echo_thread = threading.Thread(target=self._blocking_echo, args=(bsub, bpub), daemon=True)
                        echo_thread.start()
                        tasks.append(asyncio.create_task(self._mesh_echo(agent, PING_ID)))
                        tasks.append(asyncio.create_task(self._task_echo(task_ev, task_in, tpub)))
                        state_msg = self._state_message(agent)
                        tasks.append(asyncio.create_task(self._task_echo(
                            codec_ev, codec_in, cpub, make=lambda: msgs.encode(state_msg))))
                        print(f"PONG READY {self.agent_ep} {self.raw_ep} {udp_port}", flush=True)
                        await self.stop.wait()
                        result = None
                    else:
                        print("PING READY", flush=True)
                        result = await self._drive(agent, apub, bpub, bsub, pending, proto, udp_pending,
                                                   peer_udp, rounds, block, tpub=tpub, cpub=cpub)
                        raw.put(CTL, b"stop")
                finally:
                    for t in tasks:
                        t.cancel()
                    await asyncio.gather(*tasks, return_exceptions=True)
                    if proto.transport is not None:
                        proto.transport.close()
                    for s in (asub, tsub, codec_sub, csub, apub, bpub, tpub, cpub):
                        with contextlib.suppress(Exception):
                            s.undeclare()
                    with contextlib.suppress(Exception):
                        bsub.undeclare()
        finally:
            await loop.run_in_executor(None, raw.close)
        return result

    @staticmethod
    def _blocking_echo(bsub: Any, bpub: Any) -> None:
        while True:
            try:
                s = bsub.recv()
            except Exception:  # undeclared / session closed
                return
            bpub.put(s.payload.to_bytes())

    @staticmethod
    async def _task_echo(ev: asyncio.Event, box: dict[str, bytes], pub: Any,
                         make: Callable[[], bytes] | None = None) -> None:
        """Echo what came (or, with `make`, what make() returns) when woken."""
        while True:
            await ev.wait()
            ev.clear()
            pub.put(box["p"] if make is None else make())

    async def _mesh_echo(self, agent: Any, peer: int) -> None:
        seen = agent.states_received[peer]
        while True:
            while agent.states_received[peer] == seen:
                agent._wake.clear()
                await agent._wake.wait()
            seen = agent.states_received[peer]
            agent._publish_state(0.0)

    async def _drive(self, agent: Any, apub: Any, bpub: Any, bsub: Any, pending: dict, proto: _Udp,
                     udp_pending: dict, peer_udp: int | None, rounds: int, block: int, *,
                     tpub: Any, cpub: Any) -> dict[str, Any]:
        loop = asyncio.get_running_loop()
        perf = time.perf_counter_ns
        payload = bytes(len(self._state_bytes(agent)))
        lost: dict[str, int] = dict.fromkeys(MODES, 0)

        async def mesh_once(timeout_s: float = 2.0) -> int | None:
            seen = agent.states_received[PONG_ID]
            t0 = perf()
            agent._publish_state(0.0)
            try:
                async with asyncio.timeout(timeout_s):
                    while agent.states_received[PONG_ID] == seen:
                        agent._wake.clear()
                        await agent._wake.wait()
            except TimeoutError:
                return None
            return perf() - t0

        state_msg = self._state_message(agent)

        def raw_round_trip(slot: str, pub: Any, codec: bool = False) -> Callable[..., Awaitable[int | None]]:
            """One round trip of a raw path: put on `pub`, wait for the echo that the loop
            callback hands to the future in pending[slot]; `codec`: the bytes put are a
            State encoded (and validated) now, as `_publish_state` does."""
            async def once(timeout_s: float = 2.0) -> int | None:
                f = loop.create_future()
                pending[slot] = f
                t0 = perf()
                pub.put(msgs.encode(state_msg) if codec else payload)
                try:
                    await asyncio.wait_for(f, timeout_s)
                except TimeoutError:
                    return None
                return perf() - t0
            once.__name__ = f"raw_{slot}_once"
            return once

        async_once, task_once = raw_round_trip("f", apub), raw_round_trip("t", tpub)
        codec_once = raw_round_trip("c", cpub, codec=True)

        async def udp_once(timeout_s: float = 2.0) -> int | None:
            f = loop.create_future()
            udp_pending["f"] = f
            t0 = perf()
            assert proto.transport is not None
            proto.transport.sendto(payload, ("127.0.0.1", peer_udp))
            try:
                await asyncio.wait_for(f, timeout_s)
            except TimeoutError:
                return None
            return perf() - t0

        def blocking_block(n: int) -> list[int | None]:
            out: list[int | None] = []
            for _ in range(n):
                t0 = perf()
                bpub.put(payload)
                s = bsub.recv()
                out.append(perf() - t0 if s is not None else None)
            return out

        # discovery: retry each path until it answers once
        t_end = time.monotonic() + 20.0
        for once in (mesh_once, async_once, task_once, codec_once, udp_once):
            while await once(0.2) is None:
                if time.monotonic() > t_end:
                    raise RuntimeError(f"ping: {once.__name__} got no answer in 20 s")
        await loop.run_in_executor(None, blocking_block, 1)

        samples: dict[str, list[int]] = {m: [] for m in MODES}
        medians: dict[str, list[float]] = {m: [] for m in MODES}
        n_blocks = max(1, rounds // block) + 1
        for b in range(n_blocks):
            order = MODES if b % 2 == 0 else MODES[::-1]
            for mode in order:
                if mode == "raw_blocking":
                    got = await loop.run_in_executor(None, blocking_block, block)
                else:
                    once = {"mesh": mesh_once, "raw_async": async_once, "raw_task": task_once,
                            "raw_codec": codec_once, "udp_async": udp_once}[mode]
                    got = [await once() for _ in range(block)]
                ok = [g for g in got if g is not None]
                lost[mode] += len(got) - len(ok)
                if b == 0:
                    continue
                samples[mode] += ok
                medians[mode].append(Dist.of_ns(ok).p50_us / 2.0 if ok else float("nan"))
        out: dict[str, Any] = {"payload_bytes": len(payload), "rounds": {m: len(s) for m, s in samples.items()},
                               "lost": lost}
        for mode, s in samples.items():
            rt = Dist.of_ns(s)
            out[mode] = {"one_way_us_p50": rt.p50_us / 2.0, "one_way_us_p99": rt.p99_us / 2.0,
                         "round_trip_us_p50": rt.p50_us, "round_trip_us_p99": rt.p99_us,
                         "block_spread": spread(medians[mode])}
        return out

    @staticmethod
    def _state_message(agent: Any) -> Any:
        """The State `_publish_state` builds (`own_state_message`, same seq width as during the run)."""
        from zenflock.agent_io import own_state_message

        return own_state_message(agent.core, seq=agent._state_seq + 1000)

    @classmethod
    def _state_bytes(cls, agent: Any) -> bytes:
        """The bytes `_publish_state` puts."""
        return msgs.encode(cls._state_message(agent))


# ---------------------------------------------------------------------- the bench side

def _child(args: list[str]) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, "-m", "zenflock.bench.mesh", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True, env=env,
                            start_new_session=True)


def _stop(p: subprocess.Popen[str], grace_s: float = 5.0) -> None:
    if p.poll() is None:
        try:
            p.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5.0)


def run(*, rounds: int = 2000, block: int = 200, timeout_s: float = 120.0, secure: bool = False) -> dict[str, Any]:
    """Start pong and ping, return the figures (the issue's keys at the top level);
    `secure`: mutual TLS + access control (see the module docstring)."""
    import shutil
    import tempfile

    proto = "tls" if secure else "tcp"
    a_ep = f"{proto}/127.0.0.1:{free_tcp_port()}"
    r_ep = f"{proto}/127.0.0.1:{free_tcp_port()}"
    udp = free_tcp_port()  # a UDP port: any number free on TCP is almost always free on UDP
    keys: list[str] = []
    tmp = None
    if secure:
        from zenflock.security.pki import init_keys

        tmp = tempfile.mkdtemp(prefix="zfbench-keys-")
        init_keys(tmp, uav_ids=[PING_ID, PONG_ID])
        keys = ["--keys", tmp]
    try:
        return _run_pair(a_ep, r_ep, udp, keys, rounds=rounds, block=block, timeout_s=timeout_s)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def _run_pair(a_ep: str, r_ep: str, udp: int, keys: list[str], *, rounds: int, block: int,
              timeout_s: float) -> dict[str, Any]:
    pong = _child(["pong", "--agent-ep", a_ep, "--raw-ep", r_ep, "--udp-port", str(udp), *keys])
    ping: subprocess.Popen[str] | None = None
    try:
        assert pong.stdout is not None
        line = pong.stdout.readline()
        if not line.startswith("PONG READY"):
            raise RuntimeError(f"mesh pong did not start: {line!r} {pong.stderr.read() if pong.stderr else ''}")
        ping = _child(["ping", "--connect-agent", a_ep, "--connect-raw", r_ep, "--peer-udp", str(udp),
                       "--rounds", str(rounds), "--block", str(block), *keys])
        try:
            out, err = ping.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            ping.kill()
            out, err = ping.communicate()
            raise RuntimeError("mesh ping timed out") from None
        res_lines = [ln for ln in out.splitlines() if ln.startswith("{")]
        if ping.returncode != 0 or not res_lines:
            raise RuntimeError(f"mesh ping failed (rc {ping.returncode}): {err[-2000:]}")
        res = json.loads(res_lines[-1])
    finally:
        if ping is not None and ping.poll() is None:
            ping.kill()
            ping.wait()
        _stop(pong)
    mesh = res["mesh"]["one_way_us_p50"]
    raw_async = res["raw_async"]["one_way_us_p50"]
    return {
        "mesh_latency_us_p50": mesh,
        "mesh_latency_us_p99": res["mesh"]["one_way_us_p99"],
        "raw_zenoh_latency_us_p50": raw_async,
        "raw_zenoh_latency_us_p99": res["raw_async"]["one_way_us_p99"],
        "raw_zenoh_task_latency_us_p50": res["raw_task"]["one_way_us_p50"],
        "mesh_latency_ratio_vs_raw_task": mesh / res["raw_task"]["one_way_us_p50"],
        "raw_zenoh_codec_latency_us_p50": res["raw_codec"]["one_way_us_p50"],
        "mesh_latency_ratio_vs_raw_codec": mesh / res["raw_codec"]["one_way_us_p50"],
        "raw_codec_ratio_vs_raw": res["raw_codec"]["one_way_us_p50"] / raw_async,
        "raw_zenoh_blocking_latency_us_p50": res["raw_blocking"]["one_way_us_p50"],
        "raw_zenoh_blocking_latency_us_p99": res["raw_blocking"]["one_way_us_p99"],
        "udp_async_latency_us_p50": res["udp_async"]["one_way_us_p50"],
        "mesh_latency_ratio_vs_raw": mesh / raw_async,
        "mesh_latency_ratio_vs_raw_blocking": mesh / res["raw_blocking"]["one_way_us_p50"],
        "udp_async_latency_us_p99": res["udp_async"]["one_way_us_p99"],
        "detail": res,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m zenflock.bench.mesh")
    p.add_argument("role", choices=("ping", "pong"))
    p.add_argument("--agent-ep", default="tcp/127.0.0.1:0")
    p.add_argument("--raw-ep", default="tcp/127.0.0.1:0")
    p.add_argument("--connect-agent")
    p.add_argument("--connect-raw")
    p.add_argument("--udp-port", type=int, default=0)
    p.add_argument("--peer-udp", type=int)
    p.add_argument("--rounds", type=int, default=2000)
    p.add_argument("--block", type=int, default=200)
    p.add_argument("--keys", default=None, help="key folder: mutual TLS + access control")
    ns = p.parse_args(argv)
    if ns.keys:  # ping's own listen endpoints (defaults) over TLS too
        from zenflock.security.runtime import swap_scheme

        ns.agent_ep, ns.raw_ep = swap_scheme(ns.agent_ep, "tls"), swap_scheme(ns.raw_ep, "tls")
    side = Side(ns.role, ns.agent_ep, ns.raw_ep, ns.connect_agent, ns.connect_raw, ns.keys)

    async def go() -> dict[str, Any] | None:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, side.stop.set)
        return await side.run(udp_port=ns.udp_port, peer_udp=ns.peer_udp, rounds=ns.rounds, block=ns.block)

    res = asyncio.run(go())
    if res is not None:
        print(json.dumps(res), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
