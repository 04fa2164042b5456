"""A real MAVProxy as the ground station of a real `zenflock up` run (secure, the default).

One run of real processes (router, bridge, three agents, recorder: tests/helpers_up.py),
lockstep, 25 s, with UAVs 1 and 2 on the JSBSim plant behind the ArduPlane-like autopilot
(what `zenflock up --plant jsbsim` gives every UAV) and UAV 3 on the point-mass stand-in
(the default plant): one run shows both faces of the bridge's GCS link
(sim_bridge/gcs_link.py), an ArduPlane that takes mode changes and a stand-in that shows its
mode mapped to ArduPlane's and refuses them.

The GCS link is signed (sha256 of OUT/keys/gcs-mavlink.passphrase, which `zenflock keys
init` writes; the test makes the keys first, so that `zenflock up` keeps them and the
passphrase is known before MAVProxy starts). MAVProxy listens on udpin:127.0.0.1:(14550 +
offset), the stream's destination, non-interactive (commands on its stdin), pinned to
--target-system 1, with the passphrase in ~/.mavproxy/signing.keys and `set allow_unsigned
0`. Besides it, the test is a second GCS that connects out (pymavlink udpout, signed) to the
link's own port (logged by the bridge), as the README tells a connecting GCS to: it sees
every vehicle's HEARTBEAT with the run time of its GLOBAL_POSITION_INT; and a plain socket
sends an unsigned and a wrongly signed DO_SET_MODE, which must be dropped, unanswered.
"""

from __future__ import annotations

import asyncio
import dataclasses
import re
import socket
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as m

from sim_bridge.arduplane import ArduPlaneAutopilot
from sim_bridge.gcs_link import check_param_table, gcs_signing_key, scenario_gcs_params
from tests.helpers_procs import free_port_offset
from tests.helpers_up import UAVS, zenflock_up
from tests.test_gcs_link import MAVPROXY, start_mavproxy
from zenflock.config import Scenario, load_scenario, scenario_to_dict
from zenflock.mav.link import signing_timestamp_now
from zenflock.security import pki

LO = "127.0.0.1"
GUIDED, LOITER, INITIALISING = 15, 12, 16
DURATION_S = 25.0
LOITER_AFTER_S = 12.0  # run time at which `mode LOITER` is typed: the swarm is in formation by then
JSBSIM_UAVS, STAND_IN = (1, 2), 3


def mixed_scenario(path: Path) -> Scenario:
    """The default scenario with UAVs 1, 2 on JSBSim and UAV 3 on the point mass, written
    to path (as `zenflock up --plant` writes OUT/scenario.toml)."""
    import tomli_w

    sc = load_scenario("default")
    uavs = tuple(dataclasses.replace(u, plant="point-mass" if u.id == STAND_IN else None) for u in sc.uavs)
    sc = dataclasses.replace(sc, plant="jsbsim", uavs=uavs)
    path.write_text(tomli_w.dumps(scenario_to_dict(sc)), encoding="utf-8")
    return sc


@dataclasses.dataclass
class Seen:
    """What the connecting GCS saw: per system (run time s, custom_mode) of every HEARTBEAT,
    the autopilot types, and the latest GLOBAL_POSITION_INT time (run time, s)."""

    modes: dict[int, list[tuple[float, int]]] = dataclasses.field(default_factory=dict)
    autopilots: set[tuple[int, int]] = dataclasses.field(default_factory=set)
    run_time_s: dict[int, float] = dataclasses.field(default_factory=dict)

    def now_s(self) -> float:
        return min(self.run_time_s.values(), default=0.0)

    def mode_set(self, uid: int) -> set[int]:
        return {mode for _, mode in self.modes.get(uid, [])}


def connect_out_gcs(port: int, key: bytes, stop: threading.Event, seen: Seen) -> None:
    """A GCS that connects out (as MAVProxy --master=udpout:127.0.0.1:PORT) to the GCS
    link's own port: MAVLink 2 signed with key, a HEARTBEAT every 0.5 s so that the link
    streams to it (pymavlink's codec on a plain socket: mavutil speaks MAVLink 1 unless
    MAVLINK20 is set in the environment of the whole test process)."""
    mav = m.MAVLink(None, srcSystem=254, srcComponent=190)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = signing_timestamp_now()
    rx = m.MAVLink(None)
    rx.robust_parsing = True
    last_hb = 0.0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((LO, 0))
        sock.settimeout(0.1)
        while not stop.is_set():
            if time.monotonic() - last_hb > 0.5:
                sock.sendto(m.MAVLink_heartbeat_message(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(mav),
                            (LO, port))
                mav.seq = (mav.seq + 1) % 256
                last_hb = time.monotonic()
            try:
                data = sock.recv(4096)
            except TimeoutError:
                continue
            for msg in rx.parse_buffer(data) or []:
                if msg.get_type() == "BAD_DATA" or msg.get_srcComponent() != 1:
                    continue
                uid, mtype = msg.get_srcSystem(), msg.get_type()
                if mtype == "GLOBAL_POSITION_INT":
                    seen.run_time_s[uid] = msg.time_boot_ms / 1000.0
                elif mtype == "HEARTBEAT":
                    seen.modes.setdefault(uid, []).append((seen.run_time_s.get(uid, 0.0), msg.custom_mode))
                    seen.autopilots.add((uid, msg.autopilot))


def unsigned_and_forged_set_mode(port: int) -> list[Any]:
    """DO_SET_MODE RTL for UAV 2, unsigned, then signed with a guessed passphrase; every
    reply within 1 s (there must be none)."""
    cmd = m.MAVLink_command_long_message(2, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 11, 0, 0, 0, 0, 0)
    plain = m.MAVLink(None, srcSystem=253, srcComponent=190)
    forged = m.MAVLink(None, srcSystem=252, srcComponent=190)
    forged.signing.secret_key = gcs_signing_key("guessed")
    forged.signing.sign_outgoing = True
    forged.signing.timestamp = signing_timestamp_now()
    rx = m.MAVLink(None)
    rx.robust_parsing = True
    replies: list[Any] = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((LO, 0))
        s.sendto(cmd.pack(plain), (LO, port))
        s.sendto(cmd.pack(forged), (LO, port))
        s.settimeout(0.2)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            try:
                data = s.recv(4096)
            except TimeoutError:
                continue
            replies += [x for x in rx.parse_buffer(data) or [] if x.get_type() != "BAD_DATA"]
    return replies


async def wait_for(cond: Any, timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out ({timeout_s} s) waiting for {what}")
        await asyncio.sleep(0.1)


@pytest.mark.timeout(120)
@pytest.mark.skipif(not MAVPROXY.exists(), reason="mavproxy.py not installed in this venv")
async def test_mavproxy_commands_a_secure_zenflock_up_arduplane_and_sees_the_stand_in_refuse(tmp_path: Path) -> None:
    """GIVEN `zenflock up` (secure, lockstep 25 s; UAVs 1, 2 JSBSim/ArduPlane, 3 point mass)
    and MAVProxy with the run's GCS passphrase on udpin:127.0.0.1:(14550 + offset), pinned
    to system 1 WHEN the run flies THEN MAVProxy names the mode GUIDED, finds the fence
    (no breach) and receives system 1's parameters (the autopilot's and the scenario's);
    WHEN `vehicle 3` and `mode LOITER` are typed THEN the stand-in's parameters come
    (the scenario's only) and the mode change FAILs, 3 stays GUIDED; WHEN, at run time
    >= 12 s with 1 still GUIDED, `vehicle 1` and `mode LOITER` are typed THEN it is ACCEPTED
    and system 1's HEARTBEAT says LOITER (12) while 2 stays GUIDED; an unsigned and a
    forged DO_SET_MODE get no answer and are counted; every process exits 0."""
    sc = mixed_scenario(tmp_path / "mixed.toml")
    out = tmp_path / "run"
    pki.init_keys(out / "keys", uav_ids=sc.uav_ids)  # `zenflock up` keeps them
    passphrase = (out / "keys" / pki.GCS_PASSPHRASE).read_text(encoding="ascii").strip()
    key = gcs_signing_key(passphrase)
    n_plane = len({**check_param_table(scenario_gcs_params(sc)), **ArduPlaneAutopilot(sc.airframe).params()})
    n_stand_in = len(scenario_gcs_params(sc))
    offset = free_port_offset()
    gcs_port = 14550 + offset
    home = tmp_path / "home"
    (home / ".mavproxy").mkdir(parents=True)
    (home / ".mavproxy" / "signing.keys").write_text(f"udpin:{LO}:{gcs_port} {passphrase}\n")
    seen, stop = Seen(), threading.Event()
    tap: asyncio.Future[None] | None = None
    t0 = time.monotonic()
    mp = await start_mavproxy(gcs_port, home, "--cmd", "set allow_unsigned 0")
    try:
        async with zenflock_up(out, clock="lockstep", duration_s=DURATION_S, port_offset=offset,
                               scenario=str(tmp_path / "mixed.toml")) as run:
            await mp.wait_for("Mode GUIDED", 40.0)
            line = await mp.wait_for("parameters", 15.0)
            assert line.endswith(f"Received {n_plane} parameters"), line
            # the GCS link's own port, from the bridge's log: where a connecting GCS sends
            bridge_log = out / "logs" / "bridge.log"
            bound = re.search(r"answering from 127\.0\.0\.1:(\d+)", bridge_log.read_text(errors="replace"))
            assert bound, bridge_log.read_text(errors="replace")[-3000:]
            link_port = int(bound.group(1))
            tap = asyncio.ensure_future(asyncio.to_thread(connect_out_gcs, link_port, key, stop, seen))
            assert unsigned_and_forged_set_mode(link_port) == []

            mp.type("vehicle 3")
            await mp.wait_for("Set vehicle 3")
            line = await mp.wait_for(f"Received {n_stand_in} parameters", 10.0)
            mp.type("mode LOITER")
            await mp.wait_for("Got COMMAND_ACK: DO_SET_MODE: FAILED", 10.0)

            await wait_for(lambda: seen.now_s() >= LOITER_AFTER_S, 30.0, f"run time {LOITER_AFTER_S} s")
            assert seen.modes[1][-1][1] == GUIDED, seen.modes[1][-5:]
            mp.type("vehicle 1")
            await mp.wait_for("Set vehicle 1")
            mp.type("mode LOITER")
            await mp.wait_for("Got COMMAND_ACK: DO_SET_MODE: ACCEPTED", 10.0)
            await mp.wait_for("Mode LOITER", 10.0)
            await wait_for(lambda: LOITER in seen.mode_set(1), 5.0, "a LOITER heartbeat of system 1")
            t_loiter = min(t for t, mode in seen.modes[1] if mode == LOITER)
            rc = await run.wait_exit(60.0)
    finally:
        stop.set()
        if tap is not None:
            await asyncio.wait_for(tap, 5.0)
        await mp.stop()
    wall_s = time.monotonic() - t0
    print(mp.text)  # shown with -s: the exact lines MAVProxy printed
    print(f"LOITER at run time {t_loiter:.2f} s; {wall_s:.1f} s wall")

    # MAVProxy: the fence, never a breach; nothing it sent was refused
    assert "fence present" in mp.text and "fence breach" not in mp.text
    # the connecting GCS: every vehicle an ArduPilot; 1 GUIDED until the command, LOITER after;
    # 2 GUIDED; the stand-in GUIDED (mapped), INITIALISING only before the run
    assert seen.autopilots == {(k, m.MAV_AUTOPILOT_ARDUPILOTMEGA) for k in UAVS}
    assert LOITER_AFTER_S <= t_loiter < DURATION_S
    assert {mode for t, mode in seen.modes[1] if t < t_loiter} <= {GUIDED, INITIALISING}
    assert {mode for t, mode in seen.modes[1] if t > t_loiter + 0.5} == {LOITER}
    assert seen.mode_set(2) <= {GUIDED, INITIALISING} and GUIDED in seen.mode_set(2)
    assert seen.mode_set(STAND_IN) <= {GUIDED, INITIALISING} and GUIDED in seen.mode_set(STAND_IN)

    bridge = run.read_json("bridge.json")
    gcs = bridge["gcs_mavlink"]
    assert gcs["signing"] is True and gcs["gcs_addr"] == [LO, gcs_port] and gcs["bound"] == [LO, link_port]
    assert gcs["commands"]["DO_SET_MODE:accepted"] == 1 and gcs["commands"]["DO_SET_MODE:refused"] == 1
    c = gcs["counters"]
    assert (c.get("rx_unsigned", 0), c.get("rx_bad_signature", 0), c.get("rx_replay", 0)) == (1, 1, 0), c
    assert c.get("handler_errors", 0) == c.get("stream_errors", 0) == c.get("telemetry_errors", 0) == 0, c
    assert {k: v["mode"] for k, v in bridge["arduplane"].items()} == {"1": "LOITER", "2": "GUIDED"}
    assert bridge["deterministic"] is False
    assert any("GCS command DO_SET_MODE to uav 1" in r for r in bridge["nondeterminism"]), bridge["nondeterminism"]
    # the run: every process exited 0 and nobody touched; the formation criterion may fail,
    # since the leader was put in LOITER (how an agent follows its autopilot's mode is not
    # this test's subject)
    s = run.summary()
    assert set(s["exit_codes"].values()) == {0}, s["exit_codes"]
    assert s["contacts"] == 0
    assert rc == (0 if s["passed"] else 1)
