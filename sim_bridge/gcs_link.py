"""The bridge's two-way ground-station link: one bound UDP socket that streams every
vehicle's telemetry to a GCS and answers what the GCS asks of any of those vehicles, as
an ArduPlane would (zenflock.mav.ardupilot).

Frames and units: telemetry comes in as zenflock's local ENU (x east, y north, h up, m)
and goes out through the codec builders as WGS-84 / NED about the run's GeodeticOrigin
(also the vehicles' home); time_boot_ms is the run time the telemetry is stamped with.
Streams run on the wall clock (time.monotonic), commands reach the autopilots stamped with
the bridge's run time (`clock`).

Vehicles. Every UAV k is MAVLink system k, component 1 (MAV_COMP_ID_AUTOPILOT1), an
ArduPlane: HEARTBEAT (MAV_TYPE_FIXED_WING, MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode = its
autopilot's mode; a heartbeat goes out at once when mode or armed state changes) at 1 Hz;
GLOBAL_POSITION_INT, ATTITUDE, SYS_STATUS (GEOFENCE present, enabled, healthy while inside
the fence), GPS_RAW_INT, VFR_HUD at `stream_hz` (default 4 Hz). A GCS may change any
message's interval (SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM; at most 20 Hz).

What it answers, addressed to one of its systems (target_system k, component 0 or 1; a
broadcast target_system 0 is answered by every system, as every ArduPilot on a shared
link would):
- PARAM_REQUEST_LIST / PARAM_REQUEST_READ: a read-only table, the autopilot's `params()`
  plus the scenario's gains and limits (`extra_params`, e.g. `scenario_gcs_params`), names
  of at most 16 characters [A-Z0-9_], sorted by name (param_index), MAV_PARAM_TYPE_REAL32.
  PARAM_SET is answered with the current value and a STATUSTEXT "Param write denied (NAME)".
  PARAM_REQUEST_LIST is rate limited (PARAM_LIST_RATE_PER_S, burst PARAM_LIST_BURST):
  one datagram asks for dozens, so an unlimited one is a traffic amplifier.
- FILE_TRANSFER_PROTOCOL (MAVLink FTP): every opcode NAKed (OpenFileRO, ListDirectory, ...
  with ERR_FileNotFound, others ERR_Fail), so MAVProxy's parameter download by FTP
  (`@PARAM/param.pck`) fails at once and it falls back to PARAM_REQUEST_LIST.
- MISSION_REQUEST_LIST (mission, fence or rally): MISSION_COUNT 0; an upload
  (MISSION_COUNT) is MISSION_ACK UNSUPPORTED; MISSION_ITEM_INT with current 2 / 3 (guided
  waypoint / altitude) goes to the autopilot (`ardupilot.dispatch`).
- COMMAND_LONG / COMMAND_INT: DO_SET_MODE, DO_REPOSITION, GUIDED_CHANGE_SPEED / _ALTITUDE /
  _HEADING, NAV_LOITER_UNLIM, NAV_RETURN_TO_LAUNCH go to the autopilot
  (`ardupilot.dispatch`); REQUEST_MESSAGE, SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL,
  GET_HOME_POSITION (home = the origin), REQUEST_AUTOPILOT_CAPABILITIES are served here;
  anything else COMMAND_ACK UNSUPPORTED. SET_ATTITUDE_TARGET and SET_MODE go to dispatch.
Everything answered or refused is counted (`counters`, `command_counters`, `summary()`).

Where it sends: telemetry to `gcs_addr` (default 127.0.0.1:14550, where a GCS listens,
as today's stream) and to every address a GCS has spoken from in the last
`peer_timeout_s` (at most `max_peers`, the least recently heard dropped first); replies go
to the address the request came from. A GCS that listens (MAVProxy
`--master=udpin:0.0.0.0:14550`, QGroundControl, Mission Planner) needs nothing else; one
that connects out (`--master=udpout:HOST:PORT`) connects to `bound_addr`, so give the link
a fixed `local_addr` port for that.

Signing policy. zenflock's swarm key (`mavlink.key`, 32 random bytes) signs the
agent <-> bridge links; it is NOT used here. MAVProxy cannot load a raw key: its
`signing key <passphrase>` uses sha256(passphrase). The bridge (sim_bridge.bridge) signs
this link in secure mode, its default, with the passphrase `zenflock keys init` writes to
DIR/gcs-mavlink.passphrase (copied into DIR/bridge/); with --insecure it is unsigned, as
every MAVLink link then. This class:
- signing_key None: the GCS link is unsigned, and it is meant for loopback
  (the bridge's default bind and GCS host); the link logs a warning when bound to a
  non-loopback address without a key, because then anyone who can reach the port may
  command the vehicles.
- signed: signing_key = `gcs_signing_key(passphrase)` (= sha256 of the passphrase, what
  `zenflock.mav.link.signing_key_from_file` also returns for a key file holding the
  passphrase as text). Every packet out is signed (one signing stream per system id,
  link_id 0), and packets in that are unsigned, wrongly signed or replayed are dropped and
  counted (rx_unsigned / rx_bad_signature / rx_replay). In MAVProxy:
  `signing key <passphrase>` (or a line `udpin:0.0.0.0:14550 <passphrase>` in
  ~/.mavproxy/signing.keys) and `set allow_unsigned 0` to refuse unsigned vehicles.

Use: `async with GcsLink(autopilots=..., telemetry=..., origin=..., clock=...) as link:`;
the stream runs until the block ends (or `aclose()`).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import ipaddress
import logging
import math
import re
import socket
import struct
import sys
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, replace
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from onboard.core.measurements import AirspeedMeas, GpsFix, HeadingMeas
from onboard.core.types import KinematicState
from zenflock.errors import ConfigError, SchemaError, ZenflockError
from zenflock.frames import GeodeticOrigin
from zenflock.mav import ardupilot, codec
from zenflock.mav.link import (
    SIGNING_KEY_LEN,
    Address,
    MavlinkBindError,
    SignatureVerdict,
    SignatureVerifier,
    new_decoder,
    signing_key_from_passphrase,
    signing_timestamp_now,
)
from zenflock.mav.ports import COMP_AUTOPILOT
from zenflock.ratelimit import RateLimitedLog, TokenBucket

log = logging.getLogger(__name__)

DEFAULT_GCS_ADDR: Address = ("127.0.0.1", 14550)
STREAM_HZ = 4.0
HEARTBEAT_HZ = 1.0
MAX_MESSAGE_HZ = 20.0
#: After an ICMP "port unreachable" from gcs_addr (nobody listens there) and while no GCS has
#: connected, only HEARTBEATs go out (the probe: a GCS that starts listening sees them at
#: once) for this long (s) after the last refusal; then the full stream again. Building and
#: packing telemetry nobody receives was ~20 % of the bridge's CPU (issue 15's profile).
NO_LISTENER_HOLD_S = 3.0
_IP_RECVERR = getattr(socket, "IP_RECVERR", 11)  # Linux's value; Python does not export it
_TICK_S = 1.0 / MAX_MESSAGE_HZ
#: PARAM_REQUEST_LIST is the one request that answers one packet with dozens: at most this
#: many per second on the link (burst PARAM_LIST_BURST), the rest refused and counted
PARAM_LIST_RATE_PER_S = 2.0
PARAM_LIST_BURST = 8
PARAM_NAME_MAX = 16  # PARAM_VALUE.param_id is char[16]
_PARAM_NAME = re.compile(r"^[A-Z][A-Z0-9_]{0,15}$")

# streamed messages: id -> name
_HEARTBEAT = mavlink2.MAVLINK_MSG_ID_HEARTBEAT
_STREAMED = {
    mavlink2.MAVLINK_MSG_ID_HEARTBEAT: "HEARTBEAT",
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS: "SYS_STATUS",
    mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT: "GPS_RAW_INT",
    mavlink2.MAVLINK_MSG_ID_ATTITUDE: "ATTITUDE",
    mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "GLOBAL_POSITION_INT",
    mavlink2.MAVLINK_MSG_ID_VFR_HUD: "VFR_HUD",
}
# REQUEST_DATA_STREAM groups as ArduPilot fills them (GCS_Common.cpp stream entries)
_DATA_STREAMS = {
    mavlink2.MAV_DATA_STREAM_EXTENDED_STATUS: (mavlink2.MAVLINK_MSG_ID_SYS_STATUS, mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT),
    mavlink2.MAV_DATA_STREAM_POSITION: (mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,),
    mavlink2.MAV_DATA_STREAM_EXTRA1: (mavlink2.MAVLINK_MSG_ID_ATTITUDE,),
    mavlink2.MAV_DATA_STREAM_EXTRA2: (mavlink2.MAVLINK_MSG_ID_VFR_HUD,),
}
_REQUESTABLE = (*_STREAMED, mavlink2.MAVLINK_MSG_ID_HOME_POSITION, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
_LINK_COMMANDS = frozenset({
    mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
    mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink2.MAV_CMD_GET_HOME_POSITION,
    mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
})
_CAPABILITIES = (mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                 | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET | mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
# MAVLink FTP (https://mavlink.io/en/services/ftp.html), as MAVProxy's mavproxy_ftp.py
_FTP_HDR = struct.Struct("<HBBBBBBI")  # seq, session, opcode, size, req_opcode, burst_complete, padding, offset
_FTP_PAYLOAD_LEN = 251
_FTP_NAK = 129
_FTP_ERR_FAIL, _FTP_ERR_UNKNOWN_COMMAND, _FTP_ERR_FILE_NOT_FOUND = 1, 7, 10
_FTP_NAME_OPS = frozenset({3, 4, 6, 8, 9, 10, 11, 12, 13, 14, 16})  # list, open, create, remove, ..., CRC
_FTP_KNOWN_OPS = frozenset(range(0, 17))


def gcs_signing_key(passphrase: str) -> bytes:
    """The GCS link's signing key for a passphrase: sha256(passphrase), the key MAVProxy's
    `signing key <passphrase>` uses."""
    if not passphrase:
        raise ConfigError("gcs_signing_passphrase", "empty")
    return signing_key_from_passphrase(passphrase)


def scenario_gcs_params(scenario: Any) -> dict[str, float]:
    """The scenario's gains and limits as read-only GCS parameters: the paper's consensus
    gains and APF (ZF_GAMMA0, ZF_GAMMA1, ZF_K_H, safe-region ZF_SAFE_H / ZF_SAFE_R, the
    ZF_VACC_MAX acceleration limit), the formation spacing, the safety altitudes, geofence
    radius and contact radius; the airframe envelope under the names
    sim_bridge/arduplane.py's ArduPlaneParams gives the same values (AIRSPEED_CRUISE /
    _MIN / _MAX, ZF_HDG_RATE_MAX, ZF_PTCH_SLEW), so an ArduPlane vehicle shows each once
    and a stand-in shows the same names. Units as the scenario's fields (m, m/s, m/s^2,
    deg/s, kg)."""
    v, f, a, s = scenario.vertical, scenario.formation, scenario.airframe, scenario.safety
    return {
        "ZF_GAMMA0": v.gamma0, "ZF_GAMMA1": v.gamma1, "ZF_K_H": v.k_h,
        "ZF_SAFE_H": v.safe_height_m, "ZF_SAFE_R": v.safe_radius_m, "ZF_VACC_MAX": v.max_accel_mps2,
        "ZF_SPACING": f.spacing_m,
        "AIRSPEED_CRUISE": a.airspeed_nominal_mps, "AIRSPEED_MIN": a.airspeed_min_mps,
        "AIRSPEED_MAX": a.airspeed_max_mps, "ZF_HDG_RATE_MAX": a.yaw_rate_limit_dps,
        "ZF_PTCH_SLEW": a.pitch_rate_limit_dps, "ZF_MASS": a.mass_kg,
        "ZF_ALT_FLOOR": s.altitude_floor_m, "ZF_ALT_CEIL": s.altitude_ceiling_m,
        "ZF_FENCE_R": s.geofence_radius_m, "ZF_CONTACT_R": s.contact_radius_m,
    }


def check_param_table(params: Mapping[str, float], *, field: str = "extra_params") -> dict[str, float]:
    """params validated as GCS parameters: names [A-Z][A-Z0-9_]*, at most 16 characters,
    finite values; ConfigError naming the first offender."""
    out: dict[str, float] = {}
    for name, value in params.items():
        if not isinstance(name, str) or not _PARAM_NAME.match(name):
            raise ConfigError(f"{field}.{name}", f"not an ArduPilot-style name (A-Z, 0-9, _; <= {PARAM_NAME_MAX} chars)")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{field}.{name}", f"{value!r} is not a finite number")
        out[name] = float(value)
    return out


@dataclass(frozen=True, slots=True)
class GcsTelemetry:
    """What the GCS stream shows of one vehicle at one instant (the bridge fills it).

    state: position and velocity, local ENU (m, m/s), stamp_s = run time (s) -> time_boot_ms;
    heading_deg: nose heading (deg cw from north); roll_rad, pitch_rad: attitude (rad);
    yaw_rate_rps: heading rate (rad/s); airspeed_mps; throttle_pct (0..100);
    gps: the last GPS fix (ENU), None before the first (no GPS_RAW_INT then);
    gps_ok: a 3D fix now (False in a dropout: GPS_RAW_INT fix_type NO_FIX, SYS_STATUS GPS
    unhealthy); inside_fence: the geofence is not breached (SYS_STATUS GEOFENCE health);
    failsafe: MAV_STATE_CRITICAL; flying: MAV_STATE_ACTIVE (else STANDBY)."""

    state: KinematicState
    heading_deg: float
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rate_rps: float = 0.0
    airspeed_mps: float = 0.0
    throttle_pct: float = 0.0
    gps: GpsFix | None = None
    gps_ok: bool = True
    inside_fence: bool = True
    failsafe: bool = False
    flying: bool = True


#: The bridge's callback: the telemetry of UAV uid now, or None while there is none (the
#: vehicle still heartbeats).
TelemetrySource = Callable[[int], GcsTelemetry | None]


#: The ArduPlane mode a GCS is shown for the autopilot stand-in's codec.VehicleMode:
#: before the run (BOOT) INITIALISING; flying its agent's setpoints (OFFBOARD) GUIDED, what
#: an ArduPlane flying a companion computer's targets is in; in its failsafe HOLD CRUISE,
#: ArduPlane's mode that does what the hold does (heading, altitude and airspeed held,
#: straight on; LOITER would circle, RTL turn home), shown with MAV_STATE_CRITICAL
#: (GcsTelemetry.failsafe).
STAND_IN_PLANE_MODES: dict[codec.VehicleMode, int] = {
    codec.VehicleMode.BOOT: int(ardupilot.PlaneMode.INITIALISING),
    codec.VehicleMode.OFFBOARD: int(ardupilot.PlaneMode.GUIDED),
    codec.VehicleMode.HOLD: int(ardupilot.PlaneMode.CRUISE),
}


class ReadOnlyPlane:
    """An ArduPlaneLike face for a vehicle that does not take GCS commands (the point-mass
    stand-in flying its agent's setpoints): `mode_of()` gives its ArduPlane mode number
    (the bridge maps the stand-in's mode with STAND_IN_PLANE_MODES: GUIDED while it follows
    the agent, CRUISE while it holds, INITIALISING before), every command is refused
    (DO_SET_MODE -> FAILED, guided commands -> FAILED/DENIED)."""

    def __init__(self, mode_of: Callable[[], int], *, armed_of: Callable[[], bool] = lambda: True,
                 params: Mapping[str, float] | None = None) -> None:
        self._mode_of = mode_of
        self._armed_of = armed_of
        self._params = dict(params or {})
        self.counters: collections.Counter[str] = collections.Counter()

    @property
    def mode(self) -> int:
        return int(self._mode_of())

    @property
    def armed(self) -> bool:
        return bool(self._armed_of())

    def set_mode(self, mode: int, t_s: float) -> tuple[bool, str]:
        self.counters["refused_set_mode"] += 1
        return False, "this vehicle takes setpoints from its onboard agent only"

    def _refuse(self, *_: object, **__: object) -> bool:
        self.counters["refused_command"] += 1
        return False

    attitude_target = change_speed = change_altitude = change_heading = guided_point = _refuse

    def params(self) -> dict[str, float]:
        return dict(self._params)


@dataclass
class _Peer:
    addr: Address
    last_heard_s: float
    system: int
    component: int


class _Schedule:
    """Per (system, message id): interval (s, None = off) and next due time (s, wall)."""

    def __init__(self, stream_hz: float) -> None:
        self.default = {mid: (1.0 / HEARTBEAT_HZ if mid == _HEARTBEAT else 1.0 / stream_hz) for mid in _STREAMED}
        self.interval: dict[tuple[int, int], float | None] = {}
        self.due: dict[tuple[int, int], float] = {}

    def get(self, sysid: int, mid: int) -> float | None:
        return self.interval.get((sysid, mid), self.default[mid])

    def set(self, sysid: int, mid: int, interval_s: float | None, now: float) -> None:
        self.interval[(sysid, mid)] = interval_s
        self.due[(sysid, mid)] = now

    def reset(self, sysid: int, mid: int, now: float) -> None:
        self.interval.pop((sysid, mid), None)
        self.due[(sysid, mid)] = now

    def take(self, sysid: int, mid: int, now: float) -> bool:
        iv = self.get(sysid, mid)
        if iv is None:
            return False
        due = self.due.get((sysid, mid), now)
        if now + 1e-6 < due:
            return False
        # no drift, no burst after a stall
        self.due[(sysid, mid)] = max(due + iv, now)
        return True


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, link: GcsLink) -> None:
        self.link = link
        self.closed: asyncio.Future[None] = asyncio.get_running_loop().create_future()

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.link._on_datagram(data, (str(addr[0]), int(addr[1])))

    def error_received(self, exc: Exception) -> None:
        self.link.counters["tx_errors"] += 1  # ICMP port unreachable: no GCS there (yet)
        self.link._refused_s = self.link._wall()
        self.link._drain_errors()

    def connection_lost(self, exc: Exception | None) -> None:
        if not self.closed.done():
            self.closed.set_result(None)


class _NullFile:
    def write(self, buf: bytes) -> None:
        pass


class GcsLink:
    """The two-way GCS link (module docstring).

    autopilots: UAV id (= MAVLink system id, 1..254) -> its ArduPlaneLike autopilot;
    telemetry: TelemetrySource; origin: the run's GeodeticOrigin (home);
    clock: the run time (s) commands are stamped with (the bridge's t_s);
    gcs_addr: where telemetry goes even before a GCS speaks (None: only to GCSes that
    spoke); local_addr: the UDP address to bind (port 0: any free port, see bound_addr);
    extra_params: read-only parameters shown besides each autopilot's (check_param_table);
    signing_key: 32 bytes (gcs_signing_key) or None (unsigned; module docstring);
    stream_hz: default rate of the streamed messages but HEARTBEAT (1 Hz);
    max_peers / peer_timeout_s: GCS addresses answered and streamed to (s, wall clock);
    wall_clock: monotonic time source (s) of the streams and peers;
    on_accepted: called (system id, what: the command's or message's name) after an
    autopilot took a GCS command (dispatch counted it accepted), e.g. to log it or to mark a
    lockstep run nondeterministic; it must not raise (an exception is counted handler_errors).
    """

    def __init__(
        self,
        *,
        autopilots: Mapping[int, ardupilot.ArduPlaneLike],
        telemetry: TelemetrySource,
        origin: GeodeticOrigin,
        clock: Callable[[], float],
        gcs_addr: Address | None = DEFAULT_GCS_ADDR,
        local_addr: Address = ("127.0.0.1", 0),
        extra_params: Mapping[str, float] | None = None,
        signing_key: bytes | None = None,
        stream_hz: float = STREAM_HZ,
        max_peers: int = 4,
        peer_timeout_s: float = 30.0,
        wall_clock: Callable[[], float] = time.monotonic,
        on_accepted: Callable[[int, str], None] | None = None,
    ) -> None:
        for uid in autopilots:
            if isinstance(uid, bool) or not isinstance(uid, int) or not 1 <= uid <= 254:
                raise ConfigError("autopilots", f"system id {uid!r} outside 1..254")
        if not (math.isfinite(stream_hz) and 0.0 < stream_hz <= MAX_MESSAGE_HZ):
            raise ConfigError("stream_hz", f"{stream_hz} outside (0, {MAX_MESSAGE_HZ}]")
        if max_peers < 1:
            raise ConfigError("max_peers", "must be >= 1")
        if not peer_timeout_s > 0:
            raise ConfigError("peer_timeout_s", "must be > 0")
        if signing_key is not None and len(signing_key) != SIGNING_KEY_LEN:
            raise ConfigError("signing_key", f"must be {SIGNING_KEY_LEN} bytes, got {len(signing_key)}")
        self.autopilots = dict(sorted(autopilots.items()))
        self.telemetry = telemetry
        self.origin = origin
        self.clock = clock
        self.gcs_addr = gcs_addr
        self.local_addr = local_addr
        self.extra_params = check_param_table(extra_params or {})
        self.max_peers = max_peers
        self.peer_timeout_s = peer_timeout_s
        self._wall = wall_clock
        self.on_accepted = on_accepted
        self._key = bytes(signing_key) if signing_key is not None else None
        self._verifier = SignatureVerifier(self._key) if self._key is not None else None
        self._schedule = _Schedule(stream_hz)
        self._packers: dict[int, mavlink2.MAVLink] = {}
        self._rx = new_decoder()
        self._transport: asyncio.DatagramTransport | None = None
        self._bound: Address | None = None
        self._protocol: _Protocol | None = None
        self._task: asyncio.Task[None] | None = None
        self._closed = False
        self._last_hb: dict[int, tuple[int, bool]] = {}
        self._refused_s: float | None = None  # wall time of the last ICMP refusal
        self._sock: socket.socket | None = None  # with IP_RECVERR (Linux)
        self.peers: dict[Address, _Peer] = {}
        self.counters: collections.Counter[str] = collections.Counter()
        self.command_counters: collections.Counter[str] = collections.Counter()
        self._rl = RateLimitedLog(log)
        self._param_lists = TokenBucket(PARAM_LIST_RATE_PER_S, PARAM_LIST_BURST)

    # ------------------------------------------------------------ lifecycle

    @property
    def signing(self) -> bool:
        return self._key is not None

    @property
    def bound_addr(self) -> Address:
        """The (host, port) actually bound (also after close: for the report)."""
        if self._bound is None:
            raise ZenflockError("GCS link not open")
        return self._bound

    async def open(self) -> GcsLink:
        if self._closed:
            raise ZenflockError("GCS link already closed")
        if self._transport is not None:
            return self
        loop = asyncio.get_running_loop()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind(self.local_addr)
            sock.setblocking(False)
            if sys.platform == "linux":
                # an unconnected UDP socket hears of "port unreachable" only with IP_RECVERR;
                # the errors queue on it and are drained in `_drain_errors`
                sock.setsockopt(socket.SOL_IP, _IP_RECVERR, 1)
                self._sock = sock
            transport, protocol = await loop.create_datagram_endpoint(lambda: _Protocol(self), sock=sock)
        except OSError as exc:
            sock.close()
            raise MavlinkBindError(f"cannot bind GCS link UDP {self.local_addr}: {exc}") from exc
        self._transport, self._protocol = transport, protocol
        host, port = transport.get_extra_info("sockname")[:2]
        self._bound = (str(host), int(port))
        if self._key is None and not _is_loopback(self.local_addr[0]):
            log.warning("GCS link on %s:%d is unsigned: anyone who reaches it may command the vehicles "
                        "(give it a signing key, see sim_bridge/gcs_link.py)", *self.bound_addr)
        self._task = asyncio.create_task(self._stream_loop(), name="gcs-link")
        return self

    def close(self) -> None:
        """Stop streaming and close the socket. Idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._task is not None:
            self._task.cancel()
        if self._transport is not None:
            self._transport.close()

    async def aclose(self) -> None:
        self.close()
        if self._task is not None:
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        if self._protocol is not None:
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(asyncio.shield(self._protocol.closed), 1.0)

    async def __aenter__(self) -> GcsLink:
        return await self.open()

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    def summary(self) -> dict[str, Any]:
        """Counters for bridge.json: link counters, command outcomes, the GCS peers."""
        now = self._wall()
        return {
            "bound": list(self._bound) if self._bound is not None else None,
            "gcs_addr": list(self.gcs_addr) if self.gcs_addr else None,
            "signing": self.signing,
            "counters": dict(sorted(self.counters.items())),
            "commands": dict(sorted(self.command_counters.items())),
            "peers": [{"addr": f"{p.addr[0]}:{p.addr[1]}", "system": p.system, "component": p.component,
                       "age_s": round(now - p.last_heard_s, 3)} for p in self.peers.values()],
        }

    # ------------------------------------------------------------ sending

    def _packer(self, sysid: int) -> mavlink2.MAVLink:
        mav = self._packers.get(sysid)
        if mav is None:
            mav = mavlink2.MAVLink(_NullFile(), srcSystem=sysid, srcComponent=COMP_AUTOPILOT)
            if self._key is not None:
                mav.signing.secret_key = self._key
                mav.signing.link_id = 0
                mav.signing.sign_outgoing = True
                mav.signing.timestamp = signing_timestamp_now()
            self._packers[sysid] = mav
        return mav

    def _targets(self) -> list[Address]:
        """Telemetry destinations: gcs_addr and the live peers, without duplicates."""
        out = [self.gcs_addr] if self.gcs_addr is not None else []
        out += [a for a in self.peers if a not in out]
        return out

    def _send(self, sysid: int, msg: Any, addrs: Iterable[Address]) -> None:
        if self._transport is None or self._closed:
            return
        mav = self._packer(sysid)
        if self._key is not None:
            floor = max(signing_timestamp_now(), self._verifier.latest_timestamp if self._verifier else 0)
            mav.signing.timestamp = max(mav.signing.timestamp, floor)
        try:
            buf = codec.pack(msg, mav)
        except Exception as exc:  # a value pymavlink cannot pack (range)
            self.counters["unencodable"] += 1
            self._rl.warning(f"pack:{msg.get_type()}", "GCS link: cannot pack %s: %s", msg.get_type(), exc)
            return
        for a in addrs:
            self._transport.sendto(buf, a)
            self.counters["tx"] += 1

    def _drain_errors(self) -> None:
        """Empty the socket's error queue (IP_RECVERR): left there, ICMP errors would count
        against the receive buffer and crowd out the GCS's own datagrams."""
        if self._sock is None or self._closed:
            return
        for _ in range(64):
            try:
                self._sock.recvmsg(1, 512, socket.MSG_ERRQUEUE)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return

    # ------------------------------------------------------------ streaming

    async def _stream_loop(self) -> None:
        while True:
            try:
                self.stream_once()
            except Exception:  # never let one bad snapshot stop the stream
                self.counters["stream_errors"] += 1
                log.exception("GCS link stream")
            await asyncio.sleep(_TICK_S)

    def stream_once(self) -> None:
        """One pass of the stream (the loop calls it every 50 ms): every message due, and a
        HEARTBEAT at once for a vehicle whose mode or armed state changed."""
        now = self._wall()
        self._expire_peers(now)
        addrs = self._targets()
        if not addrs:
            return
        # nobody listens at gcs_addr and no GCS connected: heartbeats only (NO_LISTENER_HOLD_S)
        idle = not self.peers and self._refused_s is not None and now - self._refused_s < NO_LISTENER_HOLD_S
        if idle:
            self.counters["idle_passes"] += 1
        streamed = (_HEARTBEAT,) if idle else _STREAMED
        for uid, autopilot in self.autopilots.items():
            key = (int(autopilot.mode), bool(autopilot.armed))
            changed = self._last_hb.get(uid) != key
            due = [mid for mid in streamed if self._schedule.take(uid, mid, now)]
            if changed and _HEARTBEAT not in due:
                due.insert(0, _HEARTBEAT)
            if not due:
                continue
            tel = self._telemetry(uid)
            for mid in due:
                msg = self._build(uid, mid, tel)
                if msg is not None:
                    self._send(uid, msg, addrs)
                    if mid == _HEARTBEAT:
                        self._last_hb[uid] = key

    def _telemetry(self, uid: int) -> GcsTelemetry | None:
        try:
            return self.telemetry(uid)
        except Exception as exc:
            self.counters["telemetry_errors"] += 1
            self._rl.warning(f"tel:{uid}", "GCS link: telemetry of uav %d failed: %r", uid, exc)
            return None

    def _build(self, uid: int, mid: int, tel: GcsTelemetry | None) -> Any | None:
        """The message `mid` of vehicle uid, None when there is nothing to show (or it does
        not encode: counted)."""
        ap = self.autopilots[uid]
        try:
            if mid == _HEARTBEAT:
                return ardupilot.build_plane_heartbeat(
                    ap.mode, armed=ap.armed, failsafe=bool(tel and tel.failsafe),
                    flying=bool(tel.flying) if tel is not None else False)
            if mid == mavlink2.MAVLINK_MSG_ID_HOME_POSITION:
                return self._home_position()
            if mid == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                return mavlink2.MAVLink_autopilot_version_message(
                    _CAPABILITIES, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid, [0] * 18)
            if tel is None:
                return None
            st = tel.state
            if mid == mavlink2.MAVLINK_MSG_ID_SYS_STATUS:
                return ardupilot.build_plane_sys_status(ap.mode, inside_fence=tel.inside_fence, gps_healthy=tel.gps_ok)
            if mid == mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
                return codec.build_global_position_int(st, self.origin)
            if mid == mavlink2.MAVLINK_MSG_ID_ATTITUDE:
                return codec.build_attitude(HeadingMeas(stamp_s=st.stamp_s, heading_deg=tel.heading_deg, sigma_deg=0.0),
                                            roll_rad=tel.roll_rad, pitch_rad=tel.pitch_rad,
                                            yaw_rate_rps=tel.yaw_rate_rps)
            if mid == mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT:
                if tel.gps is None:
                    return None
                fix = tel.gps if tel.gps_ok else replace(tel.gps, fix_ok=False)
                return codec.build_gps_raw_int(fix, self.origin)
            if mid == mavlink2.MAVLINK_MSG_ID_VFR_HUD:
                return codec.build_vfr_hud(
                    AirspeedMeas(stamp_s=st.stamp_s, airspeed_mps=tel.airspeed_mps, sigma_mps=0.0),
                    groundspeed_mps=st.ground_speed_mps, heading_deg=tel.heading_deg % 360.0,
                    alt_m=self.origin.alt_m + st.h_m, climb_mps=st.vh_mps,
                    throttle_pct=min(100, max(0, round(tel.throttle_pct))))
        except (SchemaError, ValueError) as exc:
            self.counters["unencodable"] += 1
            self._rl.warning(f"enc:{uid}:{mid}", "GCS link: uav %d: cannot encode %s: %s", uid, _STREAMED.get(mid, mid), exc)
        return None

    def _home_position(self) -> Any:
        o = self.origin
        return mavlink2.MAVLink_home_position_message(
            round(o.lat_deg * 1e7), round(o.lon_deg * 1e7), round(o.alt_m * 1000.0),
            0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, codec.time_usec(max(self.clock(), 0.0)))

    # ------------------------------------------------------------ receiving


    def _on_datagram(self, data: bytes, addr: Address) -> None:
        """Never raises: malformed input and handler bugs are counted."""
        try:
            msgs = self._rx.parse_buffer(data) or []
        except Exception:
            self.counters["rx_bad_parse"] += 1
            self._rx = new_decoder()
            return
        if self._rx.buf_len() > 0:  # a datagram holds whole packets
            self.counters["rx_bad_parse"] += 1
            self._rx = new_decoder()
        for m in msgs:
            try:
                self._accept(m, addr)
            except Exception:
                self.counters["handler_errors"] += 1
                log.exception("GCS link: handling %s from %s", getattr(m, "get_type", lambda: "?")(), addr)

    def _accept(self, m: Any, addr: Address) -> None:
        mtype = m.get_type()
        if mtype == "BAD_DATA":
            self.counters["rx_bad_crc" if "CRC" in str(getattr(m, "reason", "")) else "rx_bad_parse"] += 1
            return
        if mtype == "UNKNOWN" or isinstance(m, mavlink2.MAVLink_unknown):
            self.counters["rx_unknown"] += 1
            return
        if self._verifier is not None:
            verdict = self._verifier.verify(m.get_msgbuf())
            if verdict is not SignatureVerdict.OK:
                self.counters[verdict.value] += 1
                return
        self.counters["rx_ok"] += 1
        self.counters[f"rx:{mtype}"] += 1
        self._heard(addr, m)
        if not hasattr(m, "target_system"):
            return  # HEARTBEAT, SYSTEM_TIME, ...: nothing to answer
        target = int(m.target_system)
        if target == 0:
            systems = list(self.autopilots)
        elif target in self.autopilots:
            systems = [target]
        else:
            self.counters["rx_other_system"] += 1
            return
        comp = int(getattr(m, "target_component", 0))
        if comp not in (0, COMP_AUTOPILOT):
            self.counters["rx_other_component"] += 1
            return
        for sysid in systems:
            self._serve(sysid, m, mtype, addr)

    def _heard(self, addr: Address, m: Any) -> None:
        now = self._wall()
        peer = self.peers.get(addr)
        if peer is None:
            if len(self.peers) >= self.max_peers:
                oldest = min(self.peers.values(), key=lambda p: p.last_heard_s)
                del self.peers[oldest.addr]
                self.counters["peers_evicted"] += 1
            peer = self.peers[addr] = _Peer(addr, now, m.get_srcSystem(), m.get_srcComponent())
            self.counters["peers_added"] += 1
            log.info("GCS link: GCS %d:%d at %s:%d", peer.system, peer.component, *addr)
        peer.last_heard_s = now
        peer.system, peer.component = m.get_srcSystem(), m.get_srcComponent()

    def _expire_peers(self, now: float) -> None:
        for addr in [a for a, p in self.peers.items() if now - p.last_heard_s > self.peer_timeout_s]:
            del self.peers[addr]
            self.counters["peers_expired"] += 1

    # ------------------------------------------------------------ serving

    def _reply(self, sysid: int, msg: Any, addr: Address, what: str) -> None:
        self._send(sysid, msg, (addr,))
        self.counters[f"answered:{what}"] += 1

    def _serve(self, sysid: int, m: Any, mtype: str, addr: Address) -> None:
        if mtype == "PARAM_REQUEST_LIST":
            self._param_list(sysid, m, addr)
        elif mtype == "PARAM_REQUEST_READ":
            self._param_read(sysid, m, addr)
        elif mtype == "PARAM_SET":
            self._param_set(sysid, m, addr)
        elif mtype == "FILE_TRANSFER_PROTOCOL":
            self._ftp_nak(sysid, m, addr)
        elif mtype == "MISSION_REQUEST_LIST":
            self._reply(sysid, mavlink2.MAVLink_mission_count_message(
                m.get_srcSystem(), m.get_srcComponent(), 0, int(getattr(m, "mission_type", 0))), addr, "MISSION_COUNT")
        elif mtype in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._mission_ack(sysid, m, addr, mavlink2.MAV_MISSION_INVALID_SEQUENCE)  # there is no item
        elif mtype == "MISSION_COUNT":
            self._mission_ack(sysid, m, addr, mavlink2.MAV_MISSION_UNSUPPORTED)  # no mission upload
            self.counters["refused:mission_upload"] += 1
        elif mtype == "MISSION_CLEAR_ALL":
            self._mission_ack(sysid, m, addr, mavlink2.MAV_MISSION_ACCEPTED)  # nothing to clear
        elif mtype == "REQUEST_DATA_STREAM":
            self._data_stream(sysid, m)
        elif mtype in ("COMMAND_LONG", "COMMAND_INT") and int(m.command) in _LINK_COMMANDS:
            self._link_command(sysid, m, addr)
        elif mtype in ardupilot.DISPATCH_MESSAGES:
            accepted = self.command_counters["accepted"]
            replies = ardupilot.dispatch(m, self.autopilots[sysid], self.origin, self.clock(),
                                         counters=self.command_counters)
            for r in replies:
                self._reply(sysid, r, addr, r.get_type())
            if self.on_accepted is not None and self.command_counters["accepted"] > accepted:
                what = ardupilot.command_name(int(m.command)) if hasattr(m, "command") else mtype
                self.on_accepted(sysid, what)
        else:
            self.counters[f"ignored:{mtype}"] += 1

    def _mission_ack(self, sysid: int, m: Any, addr: Address, result: int) -> None:
        self._reply(sysid, ardupilot.mission_ack(result, m, int(getattr(m, "mission_type", 0))), addr, "MISSION_ACK")

    # -- parameters

    def param_table(self, sysid: int) -> list[tuple[str, float]]:
        """Vehicle sysid's read-only parameters, sorted by name: extra_params, then the
        autopilot's params() (they win a name clash; bad names or values are dropped and
        counted param_invalid)."""
        table = dict(self.extra_params)
        try:
            own = self.autopilots[sysid].params()
        except Exception as exc:
            self.counters["param_errors"] += 1
            self._rl.warning(f"params:{sysid}", "GCS link: params() of uav %d failed: %r", sysid, exc)
            own = {}
        for name, value in own.items():
            try:
                table.update(check_param_table({name: value}, field="params"))
            except ConfigError:
                self.counters["param_invalid"] += 1
        return sorted(table.items())

    def _param_value(self, name: str, value: float, index: int, count: int) -> Any:
        return mavlink2.MAVLink_param_value_message(name.encode("ascii"), value, mavlink2.MAV_PARAM_TYPE_REAL32,
                                                    count, index)

    def _param_list(self, sysid: int, m: Any, addr: Address) -> None:
        if not self._param_lists.allow(self._wall()):
            self.counters["refused:param_list_rate"] += 1
            return
        table = self.param_table(sysid)
        for i, (name, value) in enumerate(table):
            self._send(sysid, self._param_value(name, value, i, len(table)), (addr,))
        self.counters["answered:PARAM_REQUEST_LIST"] += 1
        self.counters["params_sent"] += len(table)

    def _param_lookup(self, sysid: int, m: Any) -> tuple[int, str, float, int] | None:
        table = self.param_table(sysid)
        index = int(getattr(m, "param_index", -1))
        name = _param_id(m.param_id)
        if index >= 0 and getattr(m, "get_type", lambda: "")() == "PARAM_REQUEST_READ":
            if index < len(table):
                return index, *table[index], len(table)
            return None
        for i, (n, v) in enumerate(table):
            if n == name:
                return i, n, v, len(table)
        return None

    def _param_read(self, sysid: int, m: Any, addr: Address) -> None:
        found = self._param_lookup(sysid, m)
        if found is None:
            self.counters["refused:param_unknown"] += 1
            return
        i, name, value, count = found
        self._reply(sysid, self._param_value(name, value, i, count), addr, "PARAM_REQUEST_READ")

    def _param_set(self, sysid: int, m: Any, addr: Address) -> None:
        """Read-only: the current value back (ArduPilot's answer to a write it denies) and a
        STATUSTEXT; an unknown name gets nothing."""
        found = self._param_lookup(sysid, m)
        if found is None:
            self.counters["refused:param_unknown"] += 1
            return
        i, name, value, count = found
        self.counters["refused:param_set"] += 1
        self._send(sysid, mavlink2.MAVLink_statustext_message(
            mavlink2.MAV_SEVERITY_WARNING, f"Param write denied ({name})".encode("ascii")), (addr,))
        self._reply(sysid, self._param_value(name, value, i, count), addr, "PARAM_SET")

    # -- FTP

    def _ftp_nak(self, sysid: int, m: Any, addr: Address) -> None:
        """NAK any FTP request: seq + 1, the request's session, opcode NAK, size 1,
        req_opcode = the request's opcode, data[0] = the error (module docstring)."""
        payload = bytes(bytearray(m.payload))
        if len(payload) < _FTP_HDR.size:
            self.counters["refused:ftp_malformed"] += 1
            return
        seq, session, opcode = payload[0] | payload[1] << 8, payload[2], payload[3]
        err = (_FTP_ERR_FILE_NOT_FOUND if opcode in _FTP_NAME_OPS
               else _FTP_ERR_FAIL if opcode in _FTP_KNOWN_OPS else _FTP_ERR_UNKNOWN_COMMAND)
        nak = _FTP_HDR.pack((seq + 1) & 0xFFFF, session, _FTP_NAK, 1, opcode, 0, 0, 0) + bytes([err])
        nak += bytes(_FTP_PAYLOAD_LEN - len(nak))
        self._reply(sysid, mavlink2.MAVLink_file_transfer_protocol_message(
            0, m.get_srcSystem(), m.get_srcComponent(), list(nak)), addr, "FTP_NAK")

    # -- stream control and link-level commands

    def _data_stream(self, sysid: int, m: Any) -> None:
        """REQUEST_DATA_STREAM as ArduPilot: start_stop 0 stops the group, a rate > 0 (Hz)
        sets it, rate 0 with start leaves it; MAV_DATA_STREAM_ALL is every group."""
        stream, rate, start = int(m.req_stream_id), float(m.req_message_rate), int(m.start_stop)
        groups = list(_DATA_STREAMS.values()) if stream == mavlink2.MAV_DATA_STREAM_ALL else [_DATA_STREAMS.get(stream, ())]
        if start and rate <= 0:
            return
        interval = None if not start else max(1.0 / rate, _TICK_S)
        now = self._wall()
        for group in groups:
            for mid in group:
                self._schedule.set(sysid, mid, interval, now)
        self.counters["answered:REQUEST_DATA_STREAM"] += 1

    def _link_command(self, sysid: int, m: Any, addr: Address) -> None:
        command = int(m.command)
        p1, p2 = float(m.param1), float(m.param2)
        result = mavlink2.MAV_RESULT_ACCEPTED
        now = self._wall()
        extra: list[Any] = []
        if command == mavlink2.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p1) if math.isfinite(p1) else -1
            msg = self._build(sysid, mid, self._telemetry(sysid)) if mid in _REQUESTABLE else None
            if msg is None:
                result = mavlink2.MAV_RESULT_FAILED
            else:
                extra.append(msg)
        elif command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid = int(p1) if math.isfinite(p1) else -1
            if mid not in _STREAMED or not math.isfinite(p2):
                result = mavlink2.MAV_RESULT_FAILED
            elif p2 == 0:
                self._schedule.reset(sysid, mid, now)
            elif p2 < 0:
                self._schedule.set(sysid, mid, None, now)
            else:
                self._schedule.set(sysid, mid, min(max(p2 * 1e-6, _TICK_S), 60.0), now)
        elif command == mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p1) if math.isfinite(p1) else -1
            if mid not in _STREAMED:
                extra.append(mavlink2.MAVLink_message_interval_message(max(0, min(mid, 65535)), 0))
                result = mavlink2.MAV_RESULT_FAILED
            else:
                iv = self._schedule.get(sysid, mid)
                extra.append(mavlink2.MAVLink_message_interval_message(mid, -1 if iv is None else round(iv * 1e6)))
        elif command == mavlink2.MAV_CMD_GET_HOME_POSITION:
            extra.append(self._home_position())
        elif command == mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            if p1 == 1.0:
                extra.append(self._build(sysid, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION, None))
            else:
                result = mavlink2.MAV_RESULT_FAILED
        name = ardupilot.command_name(command)
        self._reply(sysid, ardupilot.command_ack(command, result, m), addr, f"COMMAND_ACK:{name}")
        if result != mavlink2.MAV_RESULT_ACCEPTED:
            self.counters[f"refused:{name}"] += 1
        for e in extra:
            if e is not None:
                self._reply(sysid, e, addr, e.get_type())


def _param_id(raw: Any) -> str:
    """PARAM_* param_id (char[16], NUL padded; pymavlink gives str or bytes) as a str."""
    if isinstance(raw, (bytes, bytearray)):
        raw = bytes(raw).split(b"\0", 1)[0].decode("ascii", "replace")
    return str(raw).split("\0", 1)[0]


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


__all__ = [
    "DEFAULT_GCS_ADDR",
    "STAND_IN_PLANE_MODES",
    "GcsLink",
    "GcsTelemetry",
    "ReadOnlyPlane",
    "TelemetrySource",
    "check_param_table",
    "gcs_signing_key",
    "scenario_gcs_params",
]
