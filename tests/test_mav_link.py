"""MavlinkEndpoint over real UDP on 127.0.0.1: exchange, filtering, signing, tlog."""

from __future__ import annotations

import asyncio
import functools
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from onboard.core.measurements import GpsFix, HeadingMeas
from onboard.core.types import AccelSetpoint
from tests.helpers_procs import free_port_offset
from zenflock.frames import GeodeticOrigin
from zenflock.mav import codec, link
from zenflock.mav.link import (
    MavlinkBindError,
    MavlinkEndpoint,
    MavlinkLinkClosedError,
    SignatureVerifier,
    signing_key_from_passphrase,
    signing_timestamp_now,
)
from zenflock.mav.ports import COMP_AUTOPILOT, COMP_ONBOARD, PortPlan
from zenflock.mav.tlog import TlogWriter, read_tlog

LO = "127.0.0.1"
KEY = signing_key_from_passphrase("zenflock-test-swarm")
WRONG_KEY = signing_key_from_passphrase("not-the-swarm")
ORIGIN = GeodeticOrigin(lat_deg=47.4, lon_deg=8.5, alt_m=488.0)


@functools.cache
def plan() -> PortPlan:
    """The module's port plan (vehicle ids 1..9 and the GCS stream), on an offset whose
    block was free when the first test here needed it."""
    return PortPlan(port_offset=free_port_offset(n_uavs=9))


def agent_end(k: int, **kw) -> MavlinkEndpoint:
    return MavlinkEndpoint(
        local_addr=(LO, plan().agent_port(k)),
        remote_addr=(LO, plan().vehicle_port(k)),
        system_id=k,
        component_id=COMP_ONBOARD,
        peer_system=k,
        peer_component=COMP_AUTOPILOT,
        **kw,
    )


def bridge_end(k: int, **kw) -> MavlinkEndpoint:
    return MavlinkEndpoint(
        local_addr=(LO, plan().vehicle_port(k)),
        remote_addr=(LO, plan().agent_port(k)),
        system_id=k,
        component_id=COMP_AUTOPILOT,
        peer_system=k,
        peer_component=COMP_ONBOARD,
        **kw,
    )


async def wait_until(pred: Callable[[], bool], timeout_s: float = 2.0) -> None:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not pred():
        if loop.time() > deadline:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.005)


def signed_packer(key: bytes, sysid: int, compid: int, *, timestamp: int | None = None):
    mav = codec.new_mavlink(sysid, compid)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = signing_timestamp_now() if timestamp is None else timestamp
    return mav


async def test_heartbeats_and_setpoints_over_udp() -> None:
    """GIVEN an agent and a bridge endpoint on vehicle 1's ports
    WHEN they exchange heartbeats, a setpoint and a GPS fix
    THEN each side parses what the other sent, heartbeat bookkeeping sees the peer, and
    the peer is declared lost after the heartbeat timeout."""
    now = [100.0]
    async with (
        agent_end(1, clock=lambda: now[0]) as agent,
        bridge_end(1, heartbeat_timeout_s=4.5) as bridge,
    ):
        assert not agent.peer_alive()
        bridge.send(codec.build_vehicle_heartbeat(codec.VehicleMode.OFFBOARD))
        hb = await agent.recv(timeout=2.0)
        assert codec.parse_heartbeat(hb).vehicle_mode is codec.VehicleMode.OFFBOARD
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, COMP_AUTOPILOT)
        assert agent.last_heartbeat_s == 100.0 and agent.peer_alive()

        agent.send(codec.build_agent_heartbeat())
        sp = AccelSetpoint(stamp_s=2.5, ax_mps2=0.5, ay_mps2=-1.25, ah_mps2=0.75)
        agent.send(codec.build_accel_setpoint(sp, target_system=1))
        assert codec.parse_heartbeat(await bridge.recv(timeout=2.0)).is_onboard_controller
        got = codec.parse_accel_setpoint(await bridge.recv(timeout=2.0), own_system=1)
        assert got == sp  # these values are exact in float32

        fix = GpsFix(2.5, 100.0, 200.0, 600.0, 56.0, 0.0, 0.0, 1.0, 2.0, 0.1)
        bridge.send(codec.build_hil_gps(fix, ORIGIN))
        back = codec.parse_hil_gps(await agent.recv_match("HIL_GPS", 2.0), ORIGIN, sacc_mps=0.1)
        assert back.x_m == pytest.approx(100.0, abs=0.01) and back.vx_mps == 56.0

        now[0] = 104.4
        assert agent.peer_alive()
        now[0] = 104.6
        assert not agent.peer_alive()
        assert agent.peer_alive(timeout_s=10.0)
        assert agent.counters["rx_ok"] == 2 and agent.counters["tx"] == 2
        assert bridge.counters["rx_ok"] == 2 and bridge.counters["tx"] == 2


async def test_a_batch_goes_out_in_few_datagrams_and_arrives_whole_and_in_order() -> None:
    """GIVEN a signed link WHEN 12 GPS fixes are sent inside one `batch()` block
    THEN they leave in as few datagrams as fit under BATCH_MAX_BYTES (not 12), each
    counted as a message, and the receiver accepts all 12 in order (signatures checked
    per packet); outside a block every message is its own datagram."""
    key = bytes(range(32))
    async with agent_end(1, signing_key=key) as agent, bridge_end(1, signing_key=key) as bridge:
        fixes = [GpsFix(2.5 + k, 100.0 + k, 200.0, 600.0, 56.0, 0.0, 0.0, 1.0, 2.0, 0.1) for k in range(12)]
        with bridge.batch():
            for f in fixes:
                bridge.send(codec.build_hil_gps(f, ORIGIN))
            assert bridge.counters["tx_datagrams"] == 0  # held until the block ends
        size = len(codec.build_hil_gps(fixes[0], ORIGIN).pack(codec.new_mavlink(1, 1))) + 13  # + signature
        per = link.BATCH_MAX_BYTES // size
        assert bridge.counters["tx"] == 12 and bridge.counters["tx_datagrams"] == -(-12 // per) < 12
        got = [codec.parse_hil_gps(await agent.recv_match("HIL_GPS", 2.0), ORIGIN, sacc_mps=0.1) for _ in fixes]
        assert [round(g.x_m) for g in got] == [100 + k for k in range(12)]
        assert agent.counters["rx_ok"] == 12 and agent.counters["rx_bad_parse"] == 0
        before = bridge.counters["tx_datagrams"]
        bridge.send(codec.build_hil_gps(fixes[0], ORIGIN))
        bridge.send(codec.build_hil_gps(fixes[1], ORIGIN))
        assert bridge.counters["tx_datagrams"] == before + 2


async def test_wrong_system_and_component_are_counted_not_delivered() -> None:
    """GIVEN an agent endpoint for vehicle 2
    WHEN vehicle 3's autopilot and vehicle 2's own onboard component send to it
    THEN neither is delivered; they are counted as wrong system / wrong component."""
    async with agent_end(2) as agent, bridge_end(2) as bridge:
        bridge.send_as(
            codec.build_vehicle_heartbeat(codec.VehicleMode.BOOT), system_id=3, component_id=1
        )
        bridge.send_as(codec.build_agent_heartbeat(), system_id=2, component_id=COMP_ONBOARD)
        bridge.send(codec.build_vehicle_heartbeat(codec.VehicleMode.HOLD))
        m = await agent.recv(timeout=2.0)
        assert codec.parse_heartbeat(m).vehicle_mode is codec.VehicleMode.HOLD
        assert agent.counters["rx_wrong_system"] == 1
        assert agent.counters["rx_wrong_component"] == 1
        assert agent.counters["rx_ok"] == 1


async def test_garbage_datagrams_are_counted_never_raise() -> None:
    """GIVEN an open agent endpoint
    WHEN it receives garbage, a truncated packet and a packet with a broken CRC
    THEN each is counted, nothing raises, and a good packet afterwards still arrives."""
    async with agent_end(3) as agent, bridge_end(3) as bridge:
        good = codec.pack(
            codec.build_vehicle_heartbeat(codec.VehicleMode.OFFBOARD), codec.new_mavlink(3, 1)
        )
        broken = bytearray(good)
        broken[-2] ^= 0x55
        bridge.send_raw(b"hello, not mavlink")
        bridge.send_raw(good[:8])
        bridge.send_raw(bytes(broken))
        bridge.send_raw(good)
        m = await agent.recv(timeout=2.0)
        assert m.get_type() == "HEARTBEAT"
        c = agent.counters
        assert c["rx_bad_crc"] == 1
        assert c["rx_bad_parse"] >= 2
        assert c["rx_ok"] == 1


async def test_signing_accepts_shared_key_rejects_forged_unsigned_and_replayed() -> None:
    """GIVEN agent and bridge sharing a signing key
    WHEN genuine signed traffic flows, and the agent also receives a packet signed with a
    wrong key (with a far-future timestamp, to try to poison the stream), an unsigned
    one, and an exact resend of a genuine signed packet
    THEN genuine packets pass (also after the forgery), the three bad ones are dropped
    and counted by reason, and pymavlink's own keyed parser accepts our signatures."""
    async with (
        agent_end(4, signing_key=KEY) as agent,
        bridge_end(4, signing_key=KEY, link_id=7) as bridge,
    ):
        bridge.send(codec.build_vehicle_heartbeat(codec.VehicleMode.OFFBOARD))
        m = await agent.recv(timeout=2.0)
        assert m.get_type() == "HEARTBEAT"
        # our signature is standard MAVLink 2: pymavlink with the key accepts it
        check = mavlink2.MAVLink(None)
        check.signing.secret_key = KEY
        check.signing.allow_unsigned_callback = lambda _mav, _mid: False
        (checked,) = check.parse_buffer(m.get_msgbuf())
        assert checked._signed and checked._link_id == 7

        forged = signed_packer(WRONG_KEY, 4, 1, timestamp=signing_timestamp_now() + 10**9)
        forged.signing.link_id = 7  # same stream as the genuine sender
        bridge.send_raw(codec.pack(codec.build_vehicle_heartbeat(codec.VehicleMode.HOLD), forged))
        bridge.send_raw(
            codec.pack(
                codec.build_vehicle_heartbeat(codec.VehicleMode.HOLD), codec.new_mavlink(4, 1)
            )
        )
        genuine = codec.pack(
            codec.build_vehicle_heartbeat(codec.VehicleMode.BOOT), signed_packer(KEY, 4, 1)
        )
        bridge.send_raw(genuine)
        assert (
            codec.parse_heartbeat(await agent.recv(timeout=2.0)).vehicle_mode
            is codec.VehicleMode.BOOT
        )
        bridge.send_raw(genuine)  # replay: same bytes, same timestamp
        bridge.send(codec.build_sys_status())  # genuine stream, after the forgery
        m = await agent.recv(timeout=2.0)
        assert m.get_type() == "SYS_STATUS"

        c = agent.counters
        assert (c["rx_bad_signature"], c["rx_unsigned"], c["rx_replay"]) == (1, 1, 1)
        assert c["rx_ok"] == 3
        assert agent.last_heartbeat.custom_mode == codec.VehicleMode.BOOT  # not the forged HOLD

        # and the other way: setpoints from the signed agent reach the signed bridge
        agent.send(codec.build_accel_setpoint(AccelSetpoint(1.0, 0.1, 0.2, 0.3), target_system=4))
        assert (await bridge.recv(timeout=2.0)).get_type() == "SET_POSITION_TARGET_LOCAL_NED"


async def test_signed_endpoint_rejects_an_unsigned_peer() -> None:
    """GIVEN a signing agent and a bridge without the key
    WHEN the bridge sends heartbeats
    THEN none is accepted, the agent never sees the peer alive."""
    async with agent_end(5, signing_key=KEY) as agent, bridge_end(5) as bridge:
        for _ in range(3):
            bridge.send(codec.build_vehicle_heartbeat(codec.VehicleMode.OFFBOARD))
        await wait_until(lambda: agent.counters["rx_unsigned"] == 3)
        assert agent.counters["rx_ok"] == 0 and not agent.peer_alive()


def test_signature_verifier_rejects_stale_new_stream() -> None:
    """GIVEN a verifier and a correctly signed packet from over a minute ago
    WHEN it is the first packet of its stream
    THEN it is refused as a replay; a fresh one is accepted; a short key is refused."""
    v = SignatureVerifier(KEY)
    hb = codec.build_agent_heartbeat()
    old = codec.pack(
        hb, signed_packer(KEY, 1, 191, timestamp=signing_timestamp_now() - 61 * 100_000)
    )
    assert v.verify(old).value == "rx_replay"
    assert v.verify(codec.pack(hb, signed_packer(KEY, 1, 191))).value == "ok"
    with pytest.raises(ValueError):
        SignatureVerifier(b"short")


async def test_tlog_of_an_exchange_reads_back_in_order(tmp_path: Path) -> None:
    """GIVEN a bridge endpoint writing a tlog
    WHEN it sends a heartbeat, receives a setpoint, sends GPS and attitude, then closes
    THEN pymavlink's mavutil reads the tlog back with every packet in order, sources
    intact, and increasing timestamps."""
    path = tmp_path / "bridge.tlog"
    async with agent_end(6) as agent, bridge_end(6, tlog_path=path) as bridge:
        bridge.send(codec.build_vehicle_heartbeat(codec.VehicleMode.OFFBOARD))
        await agent.recv(timeout=2.0)
        agent.send(codec.build_accel_setpoint(AccelSetpoint(0.1, 1.0, 2.0, 3.0), target_system=6))
        await bridge.recv(timeout=2.0)
        bridge.send(codec.build_hil_gps(GpsFix(0.1, 1, 2, 3, 4, 5, 6, 1, 1, 0.1), ORIGIN))
        bridge.send(codec.build_attitude(HeadingMeas(0.1, 90.0, 1.0)))
    msgs = read_tlog(path)
    assert codec.message_types(msgs) == [
        "HEARTBEAT",
        "SET_POSITION_TARGET_LOCAL_NED",
        "HIL_GPS",
        "ATTITUDE",
    ]
    assert [m.get_srcComponent() for m in msgs] == [1, 191, 1, 1]
    stamps = [m._timestamp for m in msgs]
    assert stamps == sorted(stamps)
    assert codec.parse_accel_setpoint(msgs[1], own_system=6).ah_mps2 == pytest.approx(3.0)


def test_tlog_survives_sigkill(tmp_path: Path) -> None:
    """GIVEN a process writing 50 packets to a tlog and SIGKILLing itself without close()
    WHEN the file is read back
    THEN all 50 packets are there, whole."""
    path = tmp_path / "killed.tlog"
    script = (
        "import os, signal\n"
        "from zenflock.mav import codec\n"
        "from zenflock.mav.tlog import TlogWriter\n"
        f"w = TlogWriter({str(path)!r})\n"
        "mav = codec.new_mavlink(1, 1)\n"
        "for i in range(50):\n"
        "    w.write(codec.pack(codec.build_sys_status(load_permille=i), mav))\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", script], cwd=Path(__file__).parent.parent, timeout=30
    )
    assert proc.returncode == -signal.SIGKILL
    msgs = read_tlog(path)
    assert [m.load for m in msgs] == list(range(50))


def test_tlog_writer_stamps_and_layout(tmp_path: Path) -> None:
    """GIVEN a TlogWriter with explicit stamps
    WHEN two packets are written
    THEN the file is (8-byte big-endian us, packet) twice."""
    p = tmp_path / "x.tlog"
    pkt = codec.pack(codec.build_agent_heartbeat(), codec.new_mavlink(1, 191))
    with TlogWriter(p) as w:
        w.write(pkt, t_us=1)
        w.write(pkt, t_us=2**40)
    data = p.read_bytes()
    assert data == (1).to_bytes(8, "big") + pkt + (2**40).to_bytes(8, "big") + pkt


def test_tlog_grouped_block_is_one_write_and_a_kill_inside_it_loses_only_the_block(tmp_path: Path) -> None:
    """GIVEN a TlogWriter writing 10 packets, then 5 inside a grouped() block
    WHEN the file is read inside the block, after it, and after a SIGKILL inside a second block
    THEN inside the block only the 10 single records are on disk, after it all 15 (in
    order, whole), and the killed block's records are missing entirely, never cut."""
    path = tmp_path / "grouped.tlog"
    script = (
        "import os, signal, sys\n"
        "from pathlib import Path\n"
        "from zenflock.mav import codec\n"
        "from zenflock.mav.tlog import TlogWriter\n"
        f"p = Path({str(path)!r})\n"
        "w = TlogWriter(p)\n"
        "mav = codec.new_mavlink(1, 1)\n"
        "pk = [codec.pack(codec.build_sys_status(load_permille=i), mav) for i in range(20)]\n"
        "for i in range(10):\n"
        "    w.write(pk[i])\n"
        "size = p.stat().st_size\n"
        "with w.grouped():\n"
        "    for i in range(10, 15):\n"
        "        w.write(pk[i])\n"
        "    assert p.stat().st_size == size, 'grouped records went out before the end of the block'\n"
        "assert p.stat().st_size > size\n"
        "with w.grouped():\n"
        "    for i in range(15, 20):\n"
        "        w.write(pk[i])\n"
        "    os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    proc = subprocess.run([sys.executable, "-c", script], cwd=Path(__file__).parent.parent, timeout=30)
    assert proc.returncode == -signal.SIGKILL
    msgs = read_tlog(path, include_bad=True)
    assert [m.load for m in msgs] == list(range(15))


async def test_tlog_of_a_received_batch_has_every_packet(tmp_path: Path) -> None:
    """GIVEN an agent endpoint writing a tlog and a bridge sending three messages in one batch
    WHEN the agent receives the datagram and closes
    THEN the tlog holds the three packets in order (written in one write)."""
    path = tmp_path / "agent.tlog"
    async with agent_end(6, tlog_path=path) as agent, bridge_end(6) as bridge:
        with bridge.batch():
            bridge.send(codec.build_hil_gps(GpsFix(0.1, 1, 2, 3, 4, 5, 6, 1, 1, 0.1), ORIGIN))
            bridge.send(codec.build_attitude(HeadingMeas(0.1, 90.0, 1.0)))
            bridge.send(codec.build_vehicle_heartbeat(codec.VehicleMode.OFFBOARD))
        for _ in range(3):
            await agent.recv(timeout=2.0)
        assert bridge.counters["tx_datagrams"] == 1
    assert codec.message_types(read_tlog(path)) == ["HIL_GPS", "ATTITUDE", "HEARTBEAT"]


async def test_gcs_stream_from_several_vehicles() -> None:
    """GIVEN one bridge-side GCS stream and a listener on the GCS port
    WHEN heartbeats and positions of vehicles 1..3 are sent as their own systems
    THEN the listener (no system filter) sees each vehicle's component 1."""
    gcs = MavlinkEndpoint(
        local_addr=(LO, plan().gcs_stream_port), remote_addr=(LO, 9), system_id=255, component_id=190
    )
    stream = MavlinkEndpoint(
        local_addr=(LO, 0), remote_addr=(LO, plan().gcs_stream_port), system_id=1, component_id=1
    )
    async with gcs, stream:
        for k in (1, 2, 3):
            stream.send_as(
                codec.build_vehicle_heartbeat(codec.VehicleMode.OFFBOARD),
                system_id=k,
                component_id=1,
            )
            stream.send_as(codec.build_sys_status(), system_id=k, component_id=1)
        got = [await gcs.recv(timeout=2.0) for _ in range(6)]
    assert [(m.get_srcSystem(), m.get_type()) for m in got] == [
        (k, t) for k in (1, 2, 3) for t in ("HEARTBEAT", "SYS_STATUS")
    ]
    assert all(m.get_seq() == i for m, i in zip(got, [0, 1] * 3, strict=True))


async def test_queue_overflow_and_close() -> None:
    """GIVEN an agent endpoint with a 2-slot queue, and a bridge with a failing callback
    WHEN 5 messages arrive at each
    THEN the agent keeps the newest 2 and counts 3 dropped; the bridge counts the
    callback error and keeps delivering; recv()/send() after close raise."""
    seen: list[int] = []

    def cb(m) -> None:
        seen.append(m.custom_mode)
        if m.custom_mode == 0:
            raise RuntimeError("bug in a callback")

    agent = agent_end(8, queue_size=2)
    async with agent, bridge_end(8, on_message=cb) as bridge:
        for i in range(5):
            bridge.send(codec.build_sys_status(load_permille=i))
            agent.send(codec.build_vehicle_heartbeat(codec.VehicleMode(i % 3)))
        await wait_until(lambda: agent.counters["rx_ok"] == 5 and bridge.counters["rx_ok"] == 5)
        assert agent.counters["rx_dropped"] == 3
        assert [(await agent.recv(timeout=1.0)).load for _ in range(2)] == [3, 4]
        assert bridge.counters["callback_errors"] == 2 and seen == [0, 1, 2, 0, 1]
        waiter = asyncio.create_task(agent.recv())
        await asyncio.sleep(0.01)
    with pytest.raises(MavlinkLinkClosedError):
        await waiter
    with pytest.raises(MavlinkLinkClosedError):
        await agent.recv()
    with pytest.raises(MavlinkLinkClosedError):
        agent.send(codec.build_agent_heartbeat())


async def test_port_in_use_is_a_typed_error() -> None:
    """GIVEN an open bridge endpoint on vehicle 9's port
    WHEN a second one tries the same port
    THEN open() raises MavlinkBindError (an OSError) naming the address."""
    async with bridge_end(9):
        with pytest.raises(MavlinkBindError, match=str(plan().vehicle_port(9))):
            await bridge_end(9).open()
