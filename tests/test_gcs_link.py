"""sim_bridge.gcs_link: the two-way GCS link, over real UDP on 127.0.0.1.

The first test has a REAL MAVProxy (the venv's mavproxy.py) as the ground station of a
GcsLink serving three fake ArduPlanes in this process: it must name the mode GUIDED, then
LOITER after the test changes the fake autopilot, send `mode LOITER` (typed on its stdin
after `vehicle 2`) to vehicle 2's set_mode, never say "fence breach", and download the
parameters ("Received N parameters" after its FTP attempt is NAKed). MAVProxy locks onto
the first vehicle heartbeat it hears unless told `--target-system`; the test pins it to
system 1 so the run does not depend on which heartbeat arrives first.
The other tests speak MAVLink to the link from a plain socket (pymavlink for the wire).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import dataclasses
import hashlib
import os
import socket
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as m

from onboard.core.measurements import GpsFix
from onboard.core.types import KinematicState
from sim_bridge.gcs_link import (
    STAND_IN_PLANE_MODES,
    GcsLink,
    GcsTelemetry,
    ReadOnlyPlane,
    check_param_table,
    gcs_signing_key,
    scenario_gcs_params,
)
from tests.helpers_procs import free_udp_port
from zenflock.config import load_scenario
from zenflock.errors import ConfigError
from zenflock.frames import GeodeticOrigin
from zenflock.mav.ardupilot import PlaneMode
from zenflock.mav.link import SignatureVerdict, SignatureVerifier

LO = "127.0.0.1"
ORIGIN = GeodeticOrigin(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)
MAVPROXY = Path(sys.executable).with_name("mavproxy.py")
EXTRA = {"ZF_GAMMA0": 1.5, "ZF_GAMMA1": 3.0, "ZF_K_H": 5.5}
GCS_ID = (255, 190)


class FakePlane:
    """The ArduPlaneLike contract: GUIDED and armed, records set_mode calls."""

    def __init__(self, uid: int) -> None:
        self.uid = uid
        self.mode = int(PlaneMode.GUIDED)
        self.armed = True
        self.counters: dict[str, int] = {}
        self.calls: list[tuple[Any, ...]] = []

    def set_mode(self, mode: int, t_s: float) -> tuple[bool, str]:
        self.calls.append(("set_mode", mode))
        self.mode = mode
        return True, "ok"

    def attitude_target(self, t_s, roll_rad, pitch_rad, throttle_pct) -> bool:
        self.calls.append(("attitude_target", roll_rad, pitch_rad, throttle_pct))
        return True

    def change_speed(self, t_s, airspeed_mps, *, accel_mps2=None) -> bool:
        return True

    def change_altitude(self, t_s, h_m, *, rate_mps=None) -> bool:
        self.calls.append(("change_altitude", h_m))
        return True

    def change_heading(self, t_s, heading_deg, *, heading_type="heading", accel_limit_mps2=None) -> bool:
        return True

    def guided_point(self, t_s, x_m, y_m, h_m=None, *, radius_m=None) -> bool:
        return True

    def params(self) -> dict[str, float]:
        return {"ARSPD_FBW_MIN": 40.0, "ARSPD_FBW_MAX": 72.0, "SYSID_THISMAV": float(self.uid)}


def telemetry(uid: int) -> GcsTelemetry:
    """A level pass at 600 m and 56 m/s eastbound, UAV k 20 m north of k - 1 (fixed: no clock)."""
    st = KinematicState(uav_id=uid, stamp_s=12.0, x_m=100.0, y_m=20.0 * uid, h_m=600.0, vx_mps=56.0, vy_mps=0.0,
                        vh_mps=0.0)
    fix = GpsFix(stamp_s=12.0, x_m=100.0, y_m=20.0 * uid, h_m=600.0, vx_mps=56.0, vy_mps=0.0, vh_mps=0.0,
                 hacc_m=1.0, vacc_m=2.0, sacc_mps=0.1)
    return GcsTelemetry(state=st, heading_deg=90.0, airspeed_mps=56.0, throttle_pct=55.0, gps=fix)


def make_link(planes: dict[int, Any], gcs_port: int | None, **kw: Any) -> GcsLink:
    return GcsLink(autopilots=planes, telemetry=telemetry, origin=ORIGIN, clock=lambda: 12.0,
                   gcs_addr=(LO, gcs_port) if gcs_port else None, extra_params=EXTRA, **kw)


# ---------------------------------------------------------------- real MAVProxy


class MavProxy:
    """mavproxy.py as a subprocess: stdin for commands, every stdout line kept."""

    def __init__(self, proc: asyncio.subprocess.Process) -> None:
        self.proc = proc
        self.lines: list[str] = []
        self._new = asyncio.Event()
        self._reader = asyncio.create_task(self._read())

    async def _read(self) -> None:
        assert self.proc.stdout is not None
        while raw := await self.proc.stdout.readline():
            self.lines.append(raw.decode("utf-8", "replace").rstrip("\n"))
            self._new.set()

    @property
    def text(self) -> str:
        return "\n".join(self.lines)

    async def wait_for(self, needle: str, timeout: float = 10.0) -> str:
        """The first line containing needle (MAVProxy prefixes its prompt, e.g. "GUIDED> ")."""
        deadline = time.monotonic() + timeout
        while True:
            for line in self.lines:
                if needle in line:
                    return line
            left = deadline - time.monotonic()
            if left <= 0 or self.proc.returncode is not None:
                raise AssertionError(f"MAVProxy never printed {needle!r}; it printed:\n{self.text}")
            self._new.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._new.wait(), left)

    def type(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line.encode() + b"\n")

    async def stop(self) -> None:
        """`exit`, then SIGTERM, then SIGKILL, each bounded; only this process."""
        with contextlib.suppress(Exception):
            self.type("exit")
            assert self.proc.stdin is not None
            self.proc.stdin.close()
        for step in ("wait", "terminate", "kill"):
            if step == "terminate":
                with contextlib.suppress(ProcessLookupError):
                    self.proc.terminate()
            elif step == "kill":
                with contextlib.suppress(ProcessLookupError):
                    self.proc.kill()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.proc.wait(), 5.0)
                break
        with contextlib.suppress(asyncio.CancelledError, TimeoutError):
            await asyncio.wait_for(self._reader, 2.0)


async def start_mavproxy(port: int, home: Path, *extra: str) -> MavProxy:
    env = {**os.environ, "HOME": str(home), "PYTHONUNBUFFERED": "1"}  # no user mavinit.scr / signing.keys
    proc = await asyncio.create_subprocess_exec(
        sys.executable, str(MAVPROXY), f"--master=udpin:{LO}:{port}", "--no-state", "--target-system", "1",
        *extra, stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT,
        cwd=home, env=env)
    return MavProxy(proc)


@pytest.mark.skipif(not MAVPROXY.exists(), reason="mavproxy.py not installed in this venv")
async def test_mavproxy_sees_three_arduplanes_modes_parameters_and_no_fence_breach(tmp_path: Path) -> None:
    """GIVEN a GcsLink serving fake ArduPlanes 1, 2, 3 (GUIDED, armed) to a MAVProxy on UDP
    WHEN MAVProxy connects THEN it detects the three vehicles, names system 1's mode GUIDED,
    NAKed FTP makes it fall back to PARAM_REQUEST_LIST and it prints "Received N parameters"
    with N the size of the read-only set, and it never says "fence breach";
    WHEN the test puts fake 1 in LOITER THEN MAVProxy says "Mode LOITER";
    WHEN `vehicle 2` and `mode LOITER` are typed THEN fake 2's set_mode gets 12 and MAVProxy
    prints the ACCEPTED COMMAND_ACK."""
    planes = {k: FakePlane(k) for k in (1, 2, 3)}
    port = free_udp_port()
    async with make_link(planes, port) as link:
        n_params = len(link.param_table(1))
        assert n_params == len(EXTRA) + 3
        mp = await start_mavproxy(port, tmp_path)
        try:
            await mp.wait_for("Mode GUIDED", 15.0)
            for k in (1, 2, 3):
                await mp.wait_for(f"Detected vehicle {k}:1")
            line = await mp.wait_for("parameters", 15.0)
            assert line.endswith(f"Received {n_params} parameters"), line  # not "(ftp)"
            assert link.counters["answered:FTP_NAK"] >= 1
            assert link.counters["answered:PARAM_REQUEST_LIST"] >= 1

            planes[1].mode = int(PlaneMode.LOITER)
            await mp.wait_for("Mode LOITER", 10.0)

            mp.type("vehicle 2")
            await mp.wait_for("Set vehicle 2")
            mp.type("mode LOITER")
            await mp.wait_for("Got COMMAND_ACK: DO_SET_MODE: ACCEPTED")
            assert planes[2].calls == [("set_mode", int(PlaneMode.LOITER))]
            assert planes[1].calls == [] and planes[3].calls == []
            assert link.command_counters["DO_SET_MODE:accepted"] == 1
            assert "fence present" in mp.text
            assert "fence breach" not in mp.text
            assert link.counters["handler_errors"] == link.counters["stream_errors"] == 0
        finally:
            await mp.stop()
    print(mp.text)  # shown with -s: the exact lines MAVProxy printed


@pytest.mark.skipif(not MAVPROXY.exists(), reason="mavproxy.py not installed in this venv")
async def test_mavproxy_with_the_passphrase_in_signing_keys_talks_to_a_signed_link(tmp_path: Path) -> None:
    """GIVEN a GcsLink signed with gcs_signing_key("swarm-gcs-pass") and a MAVProxy whose
    ~/.mavproxy/signing.keys holds that passphrase for its link, refusing unsigned packets
    (`set allow_unsigned 0`) WHEN it connects THEN it downloads the parameters, and the link
    refused nothing: every packet MAVProxy sent was signed with the key."""
    planes = {k: FakePlane(k) for k in (1, 2)}
    port = free_udp_port()
    (tmp_path / ".mavproxy").mkdir()
    (tmp_path / ".mavproxy" / "signing.keys").write_text(f"udpin:{LO}:{port} swarm-gcs-pass\n")
    async with make_link(planes, port, signing_key=gcs_signing_key("swarm-gcs-pass")) as link:
        mp = await start_mavproxy(port, tmp_path, "--cmd", "set allow_unsigned 0")
        try:
            line = await mp.wait_for("parameters", 15.0)
            assert line.endswith(f"Received {len(link.param_table(1))} parameters"), line
        finally:
            await mp.stop()
    assert link.counters["rx_ok"] > 0
    assert link.counters["rx_unsigned"] == link.counters["rx_bad_signature"] == link.counters["rx_replay"] == 0


# ---------------------------------------------------------------- a pymavlink GCS


class Gcs:
    """A GCS socket speaking MAVLink 2 as system 255, component 190 (optionally signed)."""

    def __init__(self, key: bytes | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LO, 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.mav = m.MAVLink(None, srcSystem=GCS_ID[0], srcComponent=GCS_ID[1])
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        self.rx = m.MAVLink(None)
        self.rx.robust_parsing = True
        self.raw: list[bytes] = []

    def send(self, msg: Any, to: tuple[str, int]) -> None:
        self.sock.sendto(msg.pack(self.mav), to)
        self.mav.seq = (self.mav.seq + 1) % 256

    async def collect(self, seconds: float) -> list[Any]:
        out: list[Any] = []
        loop = asyncio.get_running_loop()
        end = loop.time() + seconds
        while (left := end - loop.time()) > 0:
            try:
                data = await asyncio.wait_for(loop.sock_recv(self.sock, 4096), left)
            except TimeoutError:
                break
            self.raw.append(data)
            out += [x for x in self.rx.parse_buffer(data) or [] if x.get_type() != "BAD_DATA"]
        return out

    def close(self) -> None:
        self.sock.close()


def of(msgs: list[Any], mtype: str, sysid: int | None = None) -> list[Any]:
    return [x for x in msgs if x.get_type() == mtype and (sysid is None or x.get_srcSystem() == sysid)]


async def test_answers_to_a_gcs_params_ftp_missions_commands_and_routing() -> None:
    """GIVEN a link for systems 1-3 streaming to a configured GCS address WHEN another GCS
    asks (PARAM_REQUEST_READ by name and index, PARAM_SET, FTP OpenFileRO, fence
    MISSION_REQUEST_LIST, REQUEST_MESSAGE HOME_POSITION, SET_MESSAGE_INTERVAL off for
    ATTITUDE, an unknown command, GUIDED_CHANGE_ALTITUDE, a broadcast PARAM_REQUEST_LIST
    and a request for system 9) THEN each gets ArduPilot's answer from the addressed system,
    replies go to the asker and telemetry also to it once it has spoken, system 9 is
    counted, not answered."""
    planes = {k: FakePlane(k) for k in (1, 2, 3)}
    listener, asker = Gcs(), Gcs()
    try:
        async with make_link(planes, listener.port) as link:
            to = link.bound_addr
            first = await listener.collect(1.3)
            assert {x.get_srcSystem() for x in of(first, "HEARTBEAT")} == {1, 2, 3}
            assert of(first, "SYS_STATUS") and of(first, "GPS_RAW_INT") and of(first, "VFR_HUD")
            hb = of(first, "HEARTBEAT", 1)[0]
            assert (hb.autopilot, hb.custom_mode, hb.base_mode) == (m.MAV_AUTOPILOT_ARDUPILOTMEGA, 15, 217)
            ss = of(first, "SYS_STATUS", 2)[0]
            assert ss.onboard_control_sensors_health & m.MAV_SYS_STATUS_GEOFENCE

            asker.send(m.MAVLink_param_request_read_message(2, 1, b"ZF_K_H", -1), to)
            asker.send(m.MAVLink_param_request_read_message(2, 1, b"", 0), to)
            asker.send(m.MAVLink_param_set_message(2, 1, b"ZF_GAMMA0", 9.0, m.MAV_PARAM_TYPE_REAL32), to)
            ftp_open = bytes([7, 0, 127, 4, 5, 0, 0, 0, 0, 0, 0, 0]) + b"@PARAM" + bytes(233)
            asker.send(m.MAVLink_file_transfer_protocol_message(0, 1, 1, list(ftp_open)), to)
            asker.send(m.MAVLink_mission_request_list_message(3, 0, m.MAV_MISSION_TYPE_FENCE), to)
            asker.send(m.MAVLink_command_long_message(1, 1, m.MAV_CMD_REQUEST_MESSAGE, 0,
                                                      m.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0), to)
            asker.send(m.MAVLink_command_long_message(3, 1, m.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                      m.MAVLINK_MSG_ID_ATTITUDE, -1, 0, 0, 0, 0, 0), to)
            asker.send(m.MAVLink_command_long_message(1, 1, m.MAV_CMD_DO_SET_SERVO, 0, 5, 1500, 0, 0, 0, 0, 0), to)
            asker.send(m.MAVLink_command_int_message(1, 1, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                     m.MAV_CMD_GUIDED_CHANGE_ALTITUDE, 0, 0, 0, 0, 0, 0, 0, 0, 640.0), to)
            asker.send(m.MAVLink_param_request_list_message(0, 0), to)
            asker.send(m.MAVLink_param_request_list_message(9, 1), to)
            got = await asker.collect(1.5)
            heard_by_listener = await listener.collect(0.3)
    finally:
        listener.close()
        asker.close()

    values = of(got, "PARAM_VALUE", 2)
    by_name = {v.param_id: v for v in values}
    assert by_name["ZF_K_H"].param_value == pytest.approx(5.5) and by_name["ZF_K_H"].param_count == 6
    assert by_name["ARSPD_FBW_MAX"].param_index == 0  # sorted by name
    assert by_name["ZF_GAMMA0"].param_value == pytest.approx(1.5)  # PARAM_SET: read-only, value unchanged
    assert any(t.text == "Param write denied (ZF_GAMMA0)" for t in of(got, "STATUSTEXT", 2))
    assert {v.get_srcSystem() for v in of(got, "PARAM_VALUE")} == {1, 2, 3}  # the broadcast list
    assert len(of(got, "PARAM_VALUE", 3)) == 6
    (nak,) = of(got, "FILE_TRANSFER_PROTOCOL", 1)
    assert (nak.target_system, nak.target_component) == GCS_ID
    assert list(nak.payload[:6]) == [8, 0, 127, 129, 1, 4]  # seq + 1, session, NAK, size 1, OpenFileRO
    assert nak.payload[12] == 10  # ERR_FileNotFound
    (count,) = of(got, "MISSION_COUNT", 3)
    assert (count.count, count.mission_type) == (0, m.MAV_MISSION_TYPE_FENCE)
    acks = {(a.get_srcSystem(), a.command): a.result for a in of(got, "COMMAND_ACK")}
    assert acks[(1, m.MAV_CMD_REQUEST_MESSAGE)] == m.MAV_RESULT_ACCEPTED
    assert acks[(3, m.MAV_CMD_SET_MESSAGE_INTERVAL)] == m.MAV_RESULT_ACCEPTED
    assert acks[(1, m.MAV_CMD_DO_SET_SERVO)] == m.MAV_RESULT_UNSUPPORTED
    assert acks[(1, m.MAV_CMD_GUIDED_CHANGE_ALTITUDE)] == m.MAV_RESULT_ACCEPTED
    assert planes[1].calls == [("change_altitude", 640.0)]
    (home,) = of(got, "HOME_POSITION", 1)
    assert (home.latitude, home.longitude, home.altitude) == (473977420, 85455940, 488000)
    assert of(got, "HEARTBEAT"), "the asker gets the stream once it has spoken"
    assert not any(x.get_type() in ("PARAM_VALUE", "COMMAND_ACK") for x in heard_by_listener)
    assert link.counters["rx_other_system"] == 1
    assert link.counters["answered:FTP_NAK"] == 1
    assert len(link.peers) == 1 and (LO, asker.port) in link.peers


async def test_set_message_interval_and_mode_change_heartbeat() -> None:
    """GIVEN a streaming link WHEN ATTITUDE of system 1 is switched off and its autopilot
    changes mode THEN no more ATTITUDE from 1 (2 still streams) and a HEARTBEAT with the
    new mode comes within one stream tick, not at the next 1 Hz slot."""
    planes = {1: FakePlane(1), 2: FakePlane(2)}
    gcs = Gcs()
    try:
        async with make_link(planes, gcs.port) as link:
            await gcs.collect(0.3)
            gcs.send(m.MAVLink_command_long_message(1, 1, m.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                    m.MAVLINK_MSG_ID_ATTITUDE, -1, 0, 0, 0, 0, 0), link.bound_addr)
            await gcs.collect(0.3)
            planes[1].mode = int(PlaneMode.RTL)
            t0 = time.monotonic()
            later = await gcs.collect(0.25)
            rtl = [h for h in of(later, "HEARTBEAT", 1) if h.custom_mode == PlaneMode.RTL]
            assert rtl and time.monotonic() - t0 < 1.0
            later += await gcs.collect(0.8)
    finally:
        gcs.close()
    assert not of(later, "ATTITUDE", 1)
    assert of(later, "ATTITUDE", 2)


async def test_nobody_listening_gets_heartbeats_only_until_a_gcs_listens() -> None:
    """GIVEN a link streaming to a port nobody has bound (ICMP port unreachable)
    WHEN a second passes THEN only heartbeats went out (idle passes counted, no telemetry)
    AND WHEN a GCS then binds that port THEN within NO_LISTENER_HOLD_S + 1 s it receives
    the full stream (GLOBAL_POSITION_INT, ATTITUDE), the heartbeats from the start."""
    planes = {1: FakePlane(1)}
    port = free_udp_port()
    async with make_link(planes, port) as link:
        await asyncio.sleep(0.3)  # the first pass (everything, before the first refusal)
        tx0 = link.counters["tx"]
        await asyncio.sleep(1.0)
        assert link.counters["tx_errors"] >= 1 and link.counters["idle_passes"] >= 10
        assert link.counters["tx"] - tx0 <= 2  # 1 Hz heartbeats, not 4 Hz telemetry (~6 a second)
        gcs = Gcs()
        gcs.sock.close()
        gcs.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        gcs.sock.bind((LO, port))
        gcs.sock.setblocking(False)
        try:
            got = await gcs.collect(gcs_link_hold() + 1.0)
        finally:
            gcs.close()
    assert of(got, "HEARTBEAT", 1)
    assert of(got, "GLOBAL_POSITION_INT", 1) and of(got, "ATTITUDE", 1)


def gcs_link_hold() -> float:
    from sim_bridge.gcs_link import NO_LISTENER_HOLD_S

    return NO_LISTENER_HOLD_S


async def test_signed_link_refuses_unsigned_and_wrong_keys_and_signs_its_stream() -> None:
    """GIVEN a link signed with gcs_signing_key("pass") WHEN a GCS asks for parameters
    unsigned, with another key, and with the right key THEN only the last is answered, the
    others are counted rx_unsigned / rx_bad_signature; every packet the link sends verifies
    with the key."""
    key = gcs_signing_key("swarm-gcs-pass")
    planes = {1: FakePlane(1)}
    plain, wrong, right = Gcs(), Gcs(gcs_signing_key("not-it")), Gcs(key)
    try:
        async with make_link(planes, None, signing_key=key) as link:
            for g in (plain, wrong, right):
                g.send(m.MAVLink_param_request_list_message(1, 1), link.bound_addr)
            got = {id(g): await g.collect(0.6) for g in (plain, wrong, right)}
    finally:
        for g in (plain, wrong, right):
            g.close()
    assert not of(got[id(plain)], "PARAM_VALUE") and not of(got[id(wrong)], "PARAM_VALUE")
    assert len(of(got[id(right)], "PARAM_VALUE")) == 6
    assert (link.counters["rx_unsigned"], link.counters["rx_bad_signature"]) == (1, 1)
    verifier = SignatureVerifier(key)
    verdicts = collections.Counter(verifier.verify(x.get_msgbuf()) for x in got[id(right)])
    assert set(verdicts) == {SignatureVerdict.OK}


def test_param_names_are_checked_and_read_only_plane_refuses() -> None:
    """GIVEN extra parameters with a 17-character or lower-case name, or a NaN THEN
    ConfigError naming it; GIVEN a ReadOnlyPlane THEN its mode is what it is told and every
    command is refused."""
    with pytest.raises(ConfigError, match="ZF_THIS_IS_TOO_LONG"):
        check_param_table({"ZF_THIS_IS_TOO_LONG": 1.0})
    with pytest.raises(ConfigError, match="zf_lower"):
        check_param_table({"zf_lower": 1.0})
    with pytest.raises(ConfigError, match="ZF_NAN"):
        check_param_table({"ZF_NAN": float("nan")})
    ro = ReadOnlyPlane(lambda: PlaneMode.LOITER)
    assert (ro.mode, ro.armed) == (12, True)
    assert ro.set_mode(15, 0.0)[0] is False
    assert ro.guided_point(0.0, 1.0, 2.0, 3.0, radius_m=None) is False and ro.change_heading(0.0, 90.0) is False
    assert ro.counters == {"refused_set_mode": 1, "refused_command": 2}


def test_scenario_parameters_are_valid_gcs_names() -> None:
    """GIVEN the shipped default scenario THEN its GCS parameter table passes the name and
    value checks and carries the paper's gains (gamma0 1.5, gamma1 3, k_h 5.5)."""
    table = check_param_table(scenario_gcs_params(load_scenario("default")))
    assert (table["ZF_GAMMA0"], table["ZF_GAMMA1"], table["ZF_K_H"]) == (1.5, 3.0, 5.5)
    assert table["AIRSPEED_CRUISE"] == 56.0


def test_stand_in_modes_map_to_arduplane_and_accepted_commands_are_reported() -> None:
    """GIVEN the stand-in's modes THEN a GCS sees INITIALISING, GUIDED, CRUISE (the hold:
    heading, altitude, airspeed held); GIVEN a link with on_accepted WHEN a GCS command is
    taken by one autopilot and refused by a ReadOnlyPlane THEN on_accepted hears only the
    first, with the system id and the command's name."""
    from zenflock.mav.codec import VehicleMode

    assert {k.name: PlaneMode(v).name for k, v in STAND_IN_PLANE_MODES.items()} == {
        "BOOT": "INITIALISING", "OFFBOARD": "GUIDED", "HOLD": "CRUISE"}
    heard: list[tuple[int, str]] = []
    plane, ro = FakePlane(1), ReadOnlyPlane(lambda: STAND_IN_PLANE_MODES[VehicleMode.OFFBOARD])
    link = make_link({1: plane, 2: ro}, None, on_accepted=lambda uid, what: heard.append((uid, what)))
    for target in (1, 2):
        link._accept(m.MAVLink_command_long_message(target, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 12, 0, 0, 0, 0, 0),
                     (LO, 9))
    assert heard == [(1, "DO_SET_MODE")]
    assert plane.mode == PlaneMode.LOITER and ro.mode == PlaneMode.GUIDED
    assert link.command_counters["DO_SET_MODE:refused"] == 1


# ---------------------------------------------------------------- the passphrase and the bridge


def test_keys_init_writes_the_gcs_passphrase_once_into_the_bridge_bundle(tmp_path: Path) -> None:
    """GIVEN `zenflock keys init` (pki.init_keys) THEN DIR/gcs-mavlink.passphrase is one
    URL-safe word of >= 128 bits (not 32 characters, which a key file reader would take for
    a raw key), 0600, copied into DIR/bridge/ only; run again it is kept; a passphrase the
    user put there is kept too, and copied."""
    import re
    import stat

    from zenflock.security import pki
    from zenflock.security.runtime import NetSecurity, gcs_passphrase

    out = tmp_path / "k"
    report = pki.init_keys(out, uav_ids=[1, 2])
    path = out / pki.GCS_PASSPHRASE
    text = path.read_text(encoding="ascii")
    word = text.strip()
    assert report.gcs_passphrase_created and text == word + "\n"
    assert re.fullmatch(r"[A-Za-z0-9_-]{22,}", word) and len(word) != 32 and len(word) * 6 >= 128
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert (out / "bridge" / pki.GCS_PASSPHRASE).read_text() == text
    assert stat.S_IMODE((out / "bridge" / pki.GCS_PASSPHRASE).stat().st_mode) == 0o600
    for ident in ("uav1", "uav2", "gcs", "observer", "replay", "router"):
        assert not (out / ident / pki.GCS_PASSPHRASE).exists()
    again = pki.init_keys(out, uav_ids=[1, 2])
    assert not again.gcs_passphrase_created and path.read_text() == text
    path.write_text("our-fleet-passphrase\n")
    pki.init_keys(out, uav_ids=[1, 2])
    assert (out / "bridge" / pki.GCS_PASSPHRASE).read_text() == "our-fleet-passphrase\n"
    # the bridge's bundle alone is enough; the key is what MAVProxy derives from the word
    got = gcs_passphrase(None, NetSecurity.secure(out / "bridge", "demo"))
    assert got == ("our-fleet-passphrase", out / "bridge" / pki.GCS_PASSPHRASE)
    assert gcs_signing_key(got[0]) == hashlib.sha256(b"our-fleet-passphrase").digest()
    assert gcs_passphrase(None, NetSecurity.insecure("demo")) is None


def test_gcs_passphrase_errors_name_the_file_and_keys_init(tmp_path: Path) -> None:
    """GIVEN a secure key folder without the passphrase file THEN ConfigError on --keys
    naming the file and `zenflock keys init`; a file with two words, non-ASCII or blank
    given as --gcs-passphrase-file THEN ConfigError on that option."""
    from zenflock.security import pki
    from zenflock.security.runtime import NetSecurity, gcs_passphrase

    pki.init_keys(tmp_path, uav_ids=[1])
    (tmp_path / pki.GCS_PASSPHRASE).unlink()
    with pytest.raises(ConfigError) as ei:
        gcs_passphrase(None, NetSecurity.secure(tmp_path, "demo"))
    assert ei.value.field == "--keys"
    assert str(tmp_path / pki.GCS_PASSPHRASE) in str(ei.value) and "zenflock keys init" in str(ei.value)
    (tmp_path / "bridge" / pki.GCS_PASSPHRASE).unlink()
    with pytest.raises(ConfigError, match=r"bridge/gcs-mavlink\.passphrase.*zenflock keys init --out DIR"):
        gcs_passphrase(None, NetSecurity.secure(tmp_path / "bridge", "demo"))
    for bad in (b"two words\n", "pässword".encode(), b"  \n"):
        f = tmp_path / "pass"
        f.write_bytes(bad)
        with pytest.raises(ConfigError) as ei:
            gcs_passphrase(str(f), None)
        assert ei.value.field == "--gcs-passphrase-file"


def test_bridge_cli_gcs_options(tmp_path: Path) -> None:
    """GIVEN the bridge's command line THEN a secure start without the passphrase file
    exits 2 naming it and `zenflock keys init`; a --gcs-bind-port on the stream's own
    destination or inside the vehicle ports exits 2 naming the option; with --insecure the
    link is unsigned, with keys signed with sha256 of the passphrase; --gcs-bind-port given
    is kept."""
    import subprocess

    from sim_bridge.__main__ import build_parser, options_from_args
    from tests.helpers_procs import REPO_ROOT
    from zenflock.security import pki

    pki.init_keys(tmp_path, uav_ids=[1, 2, 3])
    word = (tmp_path / pki.GCS_PASSPHRASE).read_text().strip()
    p = build_parser()
    secure = options_from_args(p.parse_args(["--scenario", "default", "--keys", str(tmp_path),
                                             "--gcs-bind-port", "14549"]), p)
    assert secure.gcs_signing_key == gcs_signing_key(word) and secure.gcs_bind_port == 14549
    assert secure.gcs_passphrase_file == tmp_path / pki.GCS_PASSPHRASE
    insecure = options_from_args(p.parse_args(["--scenario", "default", "--insecure"]), p)
    assert insecure.gcs_signing_key is None and insecure.gcs_bind_port == 0

    (tmp_path / pki.GCS_PASSPHRASE).unlink()
    env = {k: v for k, v in os.environ.items() if k != "ZENFLOCK_KEYS"}
    cases = [(["--keys", str(tmp_path)], [str(tmp_path / pki.GCS_PASSPHRASE), "zenflock keys init"]),
             (["--insecure", "--gcs-bind-port", "14550"], ["--gcs-bind-port", "--gcs-port"]),
             (["--insecure", "--gcs-bind-port", "14601"], ["--gcs-bind-port", "vehicle ports"]),
             (["--insecure", "--gcs-bind-port", "80"], ["--gcs-bind-port"])]
    for args, named in cases:
        res = subprocess.run([sys.executable, "-m", "sim_bridge", "--scenario", "default", *args],
                             capture_output=True, text=True, timeout=60, cwd=str(REPO_ROOT), env=env)
        assert res.returncode == 2, (args, res.stderr)
        assert all(n in res.stderr for n in named), (args, res.stderr)
        assert "Traceback" not in res.stderr and "READY" not in res.stdout


async def test_bridge_shows_the_stand_in_as_arduplane_with_world_telemetry() -> None:
    """GIVEN the bridge's links opened for the default scenario (point mass), its geofence
    shrunk to 9 m (UAV 1 at the origin inside, 2 and 3 at 10 m outside) WHEN nothing has
    started THEN the GCS link shows every stand-in INITIALISING, refusing commands, with
    the scenario's parameters; WHEN UAV 2 holds (the world's failsafe) THEN it shows CRUISE
    and MAV_STATE_CRITICAL, UAV 1 flying its setpoints GUIDED; the telemetry is the world's
    truth at the run time, inside_fence from the radius."""
    from sim_bridge.__main__ import build_parser, options_from_args
    from sim_bridge.bridge import Bridge
    from tests.helpers_procs import free_port_offset
    from zenflock.mav import ardupilot
    from zenflock.mav.codec import VehicleMode

    p = build_parser()
    opts = options_from_args(p.parse_args(["--scenario", "default", "--insecure", "--port-offset",
                                           str(free_port_offset()), "--gcs-port", str(free_udp_port())]), p)
    sc = opts.scenario
    opts = dataclasses.replace(opts, scenario=dataclasses.replace(sc, safety=dataclasses.replace(
        sc.safety, geofence_radius_m=9.0)))
    bridge = Bridge(opts)
    await bridge._open_links()
    try:
        gcs = bridge.gcs
        assert gcs is not None and not gcs.signing and gcs.bound_addr[1] > 0
        assert {k: ap.mode for k, ap in gcs.autopilots.items()} == dict.fromkeys((1, 2, 3), PlaneMode.INITIALISING)
        assert all(isinstance(ap, ReadOnlyPlane) for ap in gcs.autopilots.values())
        assert dict(gcs.param_table(2)) == check_param_table(scenario_gcs_params(opts.scenario))
        bridge.t_s = 3.0
        bridge._set_mode(bridge.links[1], VehicleMode.OFFBOARD)
        bridge.world.hold(2, "test")  # the failsafe: the bridge's on_mode sets HOLD
        assert (gcs.autopilots[1].mode, gcs.autopilots[2].mode) == (PlaneMode.GUIDED, PlaneMode.CRUISE)
        tel = {k: bridge._gcs_telemetry(k) for k in (1, 2, 3)}
        assert all(t is not None for t in tel.values())
        assert tel[1].state.stamp_s == 3.0 and tel[1].state.h_m == pytest.approx(600.0, abs=1.0)
        assert (tel[1].inside_fence, tel[2].inside_fence, tel[3].inside_fence) == (True, False, False)
        assert (tel[1].failsafe, tel[2].failsafe) == (False, True)
        hb = gcs._build(2, m.MAVLINK_MSG_ID_HEARTBEAT, tel[2])
        assert (hb.custom_mode, hb.system_status) == (PlaneMode.CRUISE, m.MAV_STATE_CRITICAL)
        ss = gcs._build(3, m.MAVLINK_MSG_ID_SYS_STATUS, tel[3])
        assert not ss.onboard_control_sensors_health & m.MAV_SYS_STATUS_GEOFENCE  # a breach, as MAVProxy reads it
        replies = ardupilot.dispatch(m.MAVLink_command_long_message(1, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 12, 0, 0, 0,
                                                                    0, 0), gcs.autopilots[1], gcs.origin, 3.0,
                                     counters=collections.Counter())
        assert replies[0].result == m.MAV_RESULT_FAILED and gcs.autopilots[1].mode == PlaneMode.GUIDED
    finally:
        for link in bridge.links.values():
            link.endpoint.close()
        if bridge.gcs is not None:
            await bridge.gcs.aclose()
