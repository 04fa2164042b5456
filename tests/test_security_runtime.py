"""Security on by default, against a real secure run: router, bridge, three agents and the
recorder started by `zenflock.launch.Run` with its own keys (OUT/keys), mutual TLS on every
Zenoh link, the swarm's access control at every node, signed MAVLink.

Attackers are Zenoh sessions and UDP sockets of this process: a peer whose certificate is
from another CA, a plain tcp/ client, a real peer holding UAV 3's certificate (the key a
compromised UAV would leak), the read-only observer, and MAVLink packets unsigned, signed
with a wrong key and replayed. What each node refused is read from its own counters
(agents: status ``rejected["acl"]`` and their reports; bridge: bridge.json; router:
router.json). Loopback only; every process stopped.

Frame: local ENU metres; times are wall seconds.
"""

from __future__ import annotations

import asyncio
import json
import socket
import time
from pathlib import Path
from typing import Any

import pytest

from ground_station.client import GroundStation, NoReplyError
from ground_station.recorder import iter_mcap
from ground_station.replay import replay
from onboard.core.types import AccelSetpoint
from tests.helpers_procs import free_port, free_port_offset, running
from tests.runtime_fixtures import live_run, up_options, wait_until, watch
from zenflock import keys
from zenflock import messages as msgs
from zenflock.config import load_scenario
from zenflock.mav import codec
from zenflock.mav.link import signing_key_from_passphrase, signing_timestamp_now
from zenflock.mav.ports import COMP_ONBOARD, PortPlan
from zenflock.net import NetError, ZenohNode
from zenflock.security import pki
from zenflock.security.runtime import NetSecurity
from zenflock.security.zenoh_secure import replay_swarm

pytestmark = pytest.mark.timeout(150)

SC = load_scenario("default")
SWARM = SC.swarm
IDS = tuple(SC.uav_ids)
LEADER = SC.leader_id
N_FORGED = 20


async def statuses(node: ZenohNode) -> dict[int, msgs.Status]:
    out: dict[int, msgs.Status] = {}
    for k in IDS:
        for r in await node.get(keys.status(SWARM, k), timeout_s=2.0):
            if r.ok:
                st = msgs.decode(r.payload, msgs.Status)
                assert isinstance(st, msgs.Status)
                out[k] = st
    return out


def _setpoint(mav: Any, uav: int) -> bytes:
    sp = AccelSetpoint(stamp_s=1.0, ax_mps2=0.0, ay_mps2=0.0, ah_mps2=0.0)
    return codec.pack(codec.build_accel_setpoint(sp, target_system=uav), mav)


def _signed(key: bytes, uav: int) -> Any:
    mav = codec.new_mavlink(uav, COMP_ONBOARD)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = signing_timestamp_now()
    mav.signing.link_id = 9
    return mav


async def test_secure_run_refuses_outsiders_impostors_and_foreign_commands(tmp_path: Path) -> None:
    """GIVEN a secure realtime run (default scenario)
    WHEN a peer with a certificate of another CA and a plain tcp/ client try the router
    THEN neither opens a session that receives anything.
    WHEN a real peer holding UAV 3's certificate (linked directly to every agent) publishes
    garbage and a well-formed impostor state on UAV 2's key, and sends a leader command
    THEN every agent's own access control refuses each sample before the application (the
    agents count them under rejected["acl"], their state decoders never see them: no
    malformed or mismatched state counted), and the command gets no reply.
    WHEN the observer sends a leader command and a sim command
    THEN no reply; the leader flies on at 600 m; the same leader command from the ground
    station is accepted.
    WHEN setpoints unsigned, signed with a wrong key and replayed reach the bridge's port
    for UAV 2 THEN the bridge counts each kind (bridge.json) and the run stays clean."""
    opts = up_options(tmp_path, port_offset=free_port_offset(), duration_s=60.0)
    foreign = pki.init_keys(tmp_path / "foreign", uav_ids=IDS).out_dir
    async with live_run(opts) as run, watch(run) as gs:
        sec, router = run.security, run.o.router
        assert sec.is_secure and router.startswith("tls/")
        await wait_until(lambda: all(gs.view.uav(k).truth is not None for k in IDS), 15, "truth of every UAV")

        # -- outsiders: a certificate of another CA, and no TLS at all
        outsider = NetSecurity.secure(foreign, SWARM).client(pki.GCS, connect=[router], extra={"scouting/timeout": 1500})
        with pytest.raises(NetError):
            async with ZenohNode(outsider, name="outsider", open_timeout_s=5.0):
                pass
        plain = NetSecurity.insecure(SWARM).client(pki.GCS, connect=[router.replace("tls/", "tcp/")],
                                                   extra={"scouting/timeout": 1500})
        with pytest.raises(NetError):
            async with ZenohNode(plain, name="plain", open_timeout_s=5.0):
                pass

        async with ZenohNode(sec.client(pki.OBSERVER, connect=[router]), name="observer") as obs:
            before = await statuses(obs)
            # (a clean run refuses nothing, but once in about ten runs an agent refused to
            # send its own state to a peer not allowed to read it: compare, do not assume 0)
            assert set(before) == set(IDS), before

            # -- a compromised UAV 3 speaks as UAV 2 and commands the leader
            impostor = sec.peer(pki.uav_identity(3), listen=["tls/127.0.0.1:0"], connect=[router])
            async with ZenohNode(impostor, name="uav3-impostor") as bad:
                await wait_until(lambda: len(bad.info().peers) >= 4, 10.0, "impostor linked to agents and bridge",
                                 poll_s=0.05)
                pub = bad.publisher(keys.state(SWARM, 2), congestion="block", express=False)
                fake = msgs.State(uav_id=2, stamp_s=time.time(), seq=0, x_m=0.0, y_m=0.0, h_m=900.0, vx_mps=0.0,
                                  vy_mps=56.0, vh_mps=0.0, cov_diag=(1.0, 1.0, 1.0, 0.1, 0.1, 0.1, 0.01),
                                  role="follower", leader_id=LEADER, valid=True, heading_deg=0.0,
                                  airspeed_mps=56.0)
                for i in range(N_FORGED):
                    pub.put(b"\xffgarbage" if i % 2 else msgs.encode(fake))
                uav3 = GroundStation(swarm=SWARM, settings=impostor, watch=False, reply_timeout_s=1.5)
                async with uav3:
                    with pytest.raises(NoReplyError):
                        await uav3.leader(altitude_m=700.0)
                await asyncio.sleep(1.0)

            # -- the observer may read, not command
            spy = GroundStation(swarm=SWARM, security=sec, identity=pki.OBSERVER, connect=router, watch=False,
                                reply_timeout_s=1.5)
            async with spy:
                with pytest.raises(NoReplyError):
                    await spy.leader(altitude_m=700.0)
                with pytest.raises(NoReplyError):
                    await spy.obstacle_list()
            await asyncio.sleep(2.0)
            after = await statuses(obs)

        got = {k: (after[k].rejected.get("acl", 0) - before[k].rejected.get("acl", 0), after[k].dropped.get("state_malformed", 0),
                   after[k].rejected.get("state_id_mismatch", 0)) for k in IDS}
        print(f"agents (acl refused, malformed states, id mismatches): {got}")
        for k in IDS:
            # each forged sample refused by this agent's own Zenoh, none decoded by it
            assert after[k].rejected.get("acl", 0) - before[k].rejected.get("acl", 0) >= N_FORGED, \
                (k, before[k].rejected, after[k].rejected)
            assert after[k].dropped.get("state_malformed", 0) == before[k].dropped.get("state_malformed", 0)
            assert after[k].rejected.get("state_id_mismatch", 0) == before[k].rejected.get("state_id_mismatch", 0)
            assert not any(r.startswith("command_") for r in after[k].rejected), after[k].rejected
        # the leader's behaviour did not change: still at the scenario's 600 m
        h1 = gs.view.uav(LEADER).truth.h_m
        assert abs(h1 - 600.0) < 3.0, h1
        # ... and the ground station's own command goes through
        replies = await gs.leader(altitude_m=620.0)
        assert [r.uav_id for r in replies] == [LEADER] and replies[0].accepted

        # -- MAVLink: unsigned, wrong key, replayed (a genuine packet sent twice)
        port = PortPlan(port_offset=opts.port_offset).vehicle_port(2)
        key = (run.security.keys_dir / pki.MAVLINK_KEY).read_bytes()
        genuine = _setpoint(_signed(key, 2), 2)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", free_port()))
            for _ in range(3):
                s.sendto(_setpoint(codec.new_mavlink(2, COMP_ONBOARD), 2), ("127.0.0.1", port))
                s.sendto(_setpoint(_signed(signing_key_from_passphrase("not the swarm's"), 2), 2), ("127.0.0.1", port))
            s.sendto(genuine, ("127.0.0.1", port))
            await asyncio.sleep(0.1)
            for _ in range(3):
                s.sendto(genuine, ("127.0.0.1", port))
        await asyncio.sleep(1.5)
        assert all(abs(gs.view.uav(k).truth.h_m - 600.0) < 25.0 for k in IDS)
    bridge = json.loads((opts.out / "bridge.json").read_text())
    c = bridge["mavlink"]["2"]
    print(f"bridge link 2: unsigned {c['rx_unsigned']}, bad signature {c['rx_bad_signature']}, "
          f"replayed {c['rx_replay']}; zenoh_security {bridge['zenoh_security']}")
    assert c["rx_unsigned"] >= 3 and c["rx_bad_signature"] >= 3 and c["rx_replay"] >= 3, c
    assert bridge["signing"] is True
    assert all(bridge["mavlink"][str(k)]["rx_unsigned"] == 0 for k in IDS if k != 2)
    router_rep = json.loads((opts.out / "router.json").read_text())
    assert router_rep["secure"] is True and router_rep["acl_refused"] >= 1, router_rep  # the observer's commands


async def test_secure_replay_writes_only_into_the_replay_swarm(tmp_path: Path) -> None:
    """GIVEN a secure run's recording (its own run.mcap) and a secure router of that swarm
    WHEN `replay` runs as the replay identity into '<swarm>-replay'
    THEN a ground station (gcs identity) sees the replayed states there; WHEN the same
    identity publishes into the live swarm THEN a live subscriber receives nothing of it
    and the router counts the refusals."""
    opts = up_options(tmp_path, port_offset=free_port_offset(), duration_s=4.0)
    async with live_run(opts) as run:
        await asyncio.wait_for(run.children["bridge"].proc.wait(), 60.0)
    mcap = opts.out / "run.mcap"  # complete: the recorder stopped with the run
    assert any(m.topic.endswith("/state") for m in iter_mcap(mcap))
    sec = NetSecurity.secure(opts.out / "keys", SWARM)
    ep = f"tls/127.0.0.1:{free_port()}"
    with running("zenflock.net.router", "--listen", ep, "--swarm", SWARM, "--keys", str(opts.out / "keys"),
                 "--report", str(tmp_path / "router2.json"), ready="ROUTER READY"):
        async with (
            ZenohNode(sec.client(pki.GCS, connect=[ep]), name="gcs") as gcs,
            ZenohNode(sec.client(pki.REPLAY, connect=[ep]), name="replay") as rep,
        ):
            replayed = gcs.subscribe(keys.all_states(replay_swarm(SWARM)), maxsize=4096)
            live = gcs.subscribe(keys.all_states(SWARM), maxsize=4096)
            await asyncio.sleep(0.3)
            stats = await asyncio.wait_for(replay(rep, mcap, speed=8.0), 30.0)
            assert stats.target_swarm == replay_swarm(SWARM) and stats.published > 0
            for _ in range(20):  # the same identity tries the live swarm
                rep.put(keys.state(SWARM, 1), b"{}")
            await asyncio.sleep(0.5)
            got, leaked = replayed.drain(), live.drain()
    assert {keys.uav_id_from_key(s.key) for s in got} == set(IDS), len(got)
    assert leaked == [], leaked[:3]
    rep_json = json.loads((tmp_path / "router2.json").read_text())
    assert rep_json["acl_refused"] >= 20, rep_json
