"""An asyncio MAVLink 2 endpoint over UDP: one local socket, one fixed remote, pymavlink
for the wire format only (its `file` is a datagram adapter; received datagrams go
through `parse_buffer`), optional MAVLink 2 signing, counters, heartbeat bookkeeping and
an optional .tlog of every packet sent and accepted.

Times: `clock` (default time.monotonic, s) for heartbeat ages; signing timestamps are
wall-clock based (10 us units since 2015-01-01 UTC), as the MAVLink 2 signing spec says.

Signing is checked here, not by pymavlink: pymavlink's check records a stream's
timestamp before it compares the signature, so one forged packet with a future
timestamp would make every genuine packet look like a replay, and its
`allow_unsigned_callback` is also consulted for BAD signatures (a permissive callback
lets forgeries in). This module verifies the signature first, then the timestamp, and
tells unsigned, wrongly signed and replayed packets apart.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import hashlib
import hmac
import logging
import os
import struct
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from zenflock.errors import ConfigError, ZenflockError
from zenflock.mav.tlog import TlogWriter

log = logging.getLogger(__name__)

Address = tuple[str, int]
MessageCallback = Callable[[Any], None]

SIGNING_KEY_LEN = 32
_SIGNING_EPOCH_S = 1420070400  # 2015-01-01T00:00:00Z
_SIGNATURE_BLOCK_LEN = 13  # link_id (1) + timestamp (6) + signature (6)
_NEW_STREAM_MAX_AGE = 60 * 100_000  # a new stream may be at most 1 min behind (10 us units)
_IFLAG_SIGNED = mavlink2.MAVLINK_IFLAG_SIGNED

COUNTER_NAMES = (
    "rx_ok",
    "rx_bad_crc",
    "rx_bad_parse",
    "rx_unknown",
    "rx_unsigned",
    "rx_bad_signature",
    "rx_replay",
    "rx_wrong_system",
    "rx_wrong_component",
    "rx_dropped",
    "tx",
    "tx_datagrams",
    "tx_errors",
    "callback_errors",
)


class MavlinkLinkClosedError(ZenflockError):
    """The endpoint is closed (or was never opened)."""


class MavlinkBindError(ZenflockError, OSError):
    """The endpoint's local UDP address could not be bound (in use, not local)."""


def new_decoder() -> mavlink2.MAVLink:
    """A robust pymavlink parser for received datagrams, without a key on purpose: the
    signatures are checked by SignatureVerifier (the vehicle links and the GCS link)."""
    mav = mavlink2.MAVLink(None, srcSystem=0, srcComponent=0)
    mav.robust_parsing = True
    return mav


def signing_timestamp_now() -> int:
    """MAVLink 2 signing timestamp for the current wall-clock time (10 us units since
    2015-01-01 00:00 UTC)."""
    return (time.time_ns() // 10_000) - _SIGNING_EPOCH_S * 100_000


def signing_key_from_passphrase(passphrase: str) -> bytes:
    """sha256(passphrase): the 32-byte key MAVProxy's `signing key <passphrase>` uses."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def signing_key_from_file(path: str | Path) -> bytes:
    """The 32-byte MAVLink 2 signing key in `path`: the file's bytes if exactly 32 of
    them, else sha256 of its text (stripped of surrounding whitespace), as MAVProxy's
    `signing key <passphrase>`. ConfigError when unreadable or empty."""
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError("signing_key_file", f"cannot read {path}: {exc.strerror or exc}") from None
    if len(raw) == 32:
        return raw
    try:
        text = raw.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise ConfigError("signing_key_file", f"{path}: neither 32 raw bytes nor a UTF-8 passphrase") from None
    if not text:
        raise ConfigError("signing_key_file", f"{path} is empty")
    return signing_key_from_passphrase(text)


class SignatureVerdict(enum.Enum):
    OK = "ok"
    UNSIGNED = "rx_unsigned"
    BAD_SIGNATURE = "rx_bad_signature"
    REPLAY = "rx_replay"


class SignatureVerifier:
    """MAVLink 2 signature check of raw packets with a 32-byte key.

    A packet passes if it carries the signed flag, its 48-bit signature is
    sha256(key + packet[:-6])[:6], and its timestamp is newer than the last accepted one of
    its (link_id, system, component) stream; a stream seen for the first time may be at
    most one minute behind local time. Only a good signature updates a stream's
    timestamp, so forged packets cannot poison it.
    """

    def __init__(self, key: bytes, *, now: Callable[[], int] = signing_timestamp_now) -> None:
        if len(key) != SIGNING_KEY_LEN:
            raise ValueError(f"signing key must be {SIGNING_KEY_LEN} bytes, got {len(key)}")
        self._key = bytes(key)
        self._now = now
        self.stream_timestamps: dict[tuple[int, int, int], int] = {}
        self.latest_timestamp = 0

    def verify(self, packet: bytes | bytearray) -> SignatureVerdict:
        if len(packet) < 10 + 2 + _SIGNATURE_BLOCK_LEN or packet[0] != mavlink2.PROTOCOL_MARKER_V2:
            return SignatureVerdict.UNSIGNED  # MAVLink 1 cannot be signed
        if not packet[2] & _IFLAG_SIGNED:
            return SignatureVerdict.UNSIGNED
        expected = hashlib.sha256(self._key + bytes(packet[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(packet[-6:])):
            return SignatureVerdict.BAD_SIGNATURE
        link_id = packet[-13]
        tlow, thigh = struct.unpack("<IH", packet[-12:-6])
        stamp = tlow | (thigh << 32)
        stream = (link_id, packet[5], packet[6])
        last = self.stream_timestamps.get(stream)
        if last is not None:
            if stamp <= last:
                return SignatureVerdict.REPLAY
        elif stamp + _NEW_STREAM_MAX_AGE < max(self._now(), self.latest_timestamp):
            return SignatureVerdict.REPLAY  # a "new" stream from over a minute ago
        self.stream_timestamps[stream] = stamp
        self.latest_timestamp = max(self.latest_timestamp, stamp)
        return SignatureVerdict.OK


class _DatagramFile:
    """The `file` pymavlink writes packed messages to: one write = one datagram."""

    def __init__(self, endpoint: MavlinkEndpoint) -> None:
        self._endpoint = endpoint

    def write(self, buf: bytes) -> None:
        self._endpoint._transmit(buf)


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, endpoint: MavlinkEndpoint) -> None:
        self._endpoint = endpoint
        self.closed: asyncio.Future[None] = asyncio.get_running_loop().create_future()

    def datagram_received(self, data: bytes, addr: Address) -> None:
        self._endpoint._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable from a peer not up yet, etc.: count, keep going
        self._endpoint.counters["tx_errors"] += 1

    def connection_lost(self, exc: Exception | None) -> None:
        if not self.closed.done():
            self.closed.set_result(None)


_CLOSED = object()

#: Largest datagram `MavlinkEndpoint.batch` builds (bytes): under the 1500-byte Ethernet
#: MTU less IP/UDP headers, so a batch over a real link is not fragmented (a MAVLink 2
#: packet is at most 280 bytes, so any packet fits).
BATCH_MAX_BYTES = 1400


class MavlinkEndpoint:
    """One MAVLink 2 UDP link end.

    local_addr: (host, port) to bind (port 0 = any free port); remote_addr: where every
    message is sent; system_id/component_id: this end's MAVLink identity;
    peer_system / peer_component: accept only messages from this source (None = any;
    others are counted as rx_wrong_system / rx_wrong_component and dropped);
    signing_key: 32 bytes to sign every packet and accept only packets signed with it,
    fresh (None = no signing); link_id: this end's signing link id (0..255);
    heartbeat_timeout_s: peer_alive's default (4.5 s = 4-5 missed 1 Hz heartbeats);
    tlog_path: write every packet sent and every packet accepted to this .tlog;
    on_message: called with each accepted message instead of queueing it for recv();
    queue_size: recv() queue bound (the oldest is dropped, counted as rx_dropped);
    clock: time source (s) for last_heartbeat_s.

    Use `async with MavlinkEndpoint(...) as ep:` or `await ep.open()` / `await ep.aclose()`.
    """

    def __init__(
        self,
        *,
        local_addr: Address,
        remote_addr: Address,
        system_id: int,
        component_id: int,
        peer_system: int | None = None,
        peer_component: int | None = None,
        signing_key: bytes | None = None,
        link_id: int = 0,
        heartbeat_timeout_s: float = 4.5,
        tlog_path: str | os.PathLike[str] | None = None,
        on_message: MessageCallback | None = None,
        queue_size: int = 1024,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not 1 <= system_id <= 255 or not 0 <= component_id <= 255:
            raise ValueError(f"bad MAVLink identity ({system_id}, {component_id})")
        if not 0 <= link_id <= 255:
            raise ValueError(f"link_id {link_id} outside 0..255")
        if heartbeat_timeout_s <= 0:
            raise ValueError("heartbeat_timeout_s must be > 0")
        if queue_size < 1:
            raise ValueError("queue_size must be >= 1")
        self.local_addr = local_addr
        self.remote_addr = remote_addr
        self.system_id = system_id
        self.component_id = component_id
        self.peer_system = peer_system
        self.peer_component = peer_component
        self.link_id = link_id
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.on_message = on_message
        self._clock = clock
        self._signing_key = bytes(signing_key) if signing_key is not None else None
        self._verifier = (
            SignatureVerifier(self._signing_key) if self._signing_key is not None else None
        )
        self._tlog_path = tlog_path
        self._tlog: TlogWriter | None = None
        self._queue: asyncio.Queue[Any] = asyncio.Queue(maxsize=queue_size)
        self._transport: asyncio.DatagramTransport | None = None
        self._protocol: _Protocol | None = None
        self._closed = False
        self._file = _DatagramFile(self)
        self._packers: dict[tuple[int, int], mavlink2.MAVLink] = {}
        self._batch: list[bytes] | None = None  # packets held by `batch()`
        self._rx = new_decoder()
        self.counters: dict[str, int] = dict.fromkeys(COUNTER_NAMES, 0)
        self.last_heartbeat_s: float | None = None
        self.last_heartbeat: Any = None
        # the packer for this end's own identity
        self.mav = self._packer(system_id, component_id)

    # ------------------------------------------------------------ lifecycle

    @property
    def signing(self) -> bool:
        return self._signing_key is not None

    @property
    def is_open(self) -> bool:
        return self._transport is not None and not self._closed

    @property
    def bound_addr(self) -> Address:
        """The (host, port) actually bound (useful with port 0)."""
        if self._transport is None:
            raise MavlinkLinkClosedError("endpoint not open")
        host, port = self._transport.get_extra_info("sockname")[:2]
        return (host, port)

    async def open(self) -> MavlinkEndpoint:
        if self._closed:
            raise MavlinkLinkClosedError("endpoint already closed")
        if self._transport is not None:
            return self
        loop = asyncio.get_running_loop()
        try:
            transport, protocol = await loop.create_datagram_endpoint(
                lambda: _Protocol(self), local_addr=self.local_addr
            )
        except OSError as exc:
            raise MavlinkBindError(f"cannot bind UDP {self.local_addr}: {exc}") from exc
        self._transport = transport
        self._protocol = protocol
        if self._tlog_path is not None:
            self._tlog = TlogWriter(self._tlog_path)
        return self

    def close(self) -> None:
        """Close the socket and the tlog; wakes every recv() waiter with MavlinkLinkClosedError.
        Idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._transport is not None:
            self._transport.close()
        if self._tlog is not None:
            self._tlog.close()
        with contextlib.suppress(asyncio.QueueEmpty):
            while self._queue.full():
                self._queue.get_nowait()
        self._queue.put_nowait(_CLOSED)

    async def aclose(self) -> None:
        """close() and wait until the transport has let go of the socket."""
        self.close()
        if self._protocol is not None:
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(asyncio.shield(self._protocol.closed), 1.0)

    async def __aenter__(self) -> MavlinkEndpoint:
        return await self.open()

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    # ------------------------------------------------------------ sending

    def _packer(self, system_id: int, component_id: int) -> mavlink2.MAVLink:
        key = (system_id, component_id)
        mav = self._packers.get(key)
        if mav is None:
            mav = mavlink2.MAVLink(self._file, srcSystem=system_id, srcComponent=component_id)
            if self._signing_key is not None:
                mav.signing.secret_key = self._signing_key
                mav.signing.link_id = self.link_id
                mav.signing.sign_outgoing = True
                mav.signing.timestamp = signing_timestamp_now()
                # never decodes (see module doc), but never let unsigned/bad ones in either
                mav.signing.allow_unsigned_callback = lambda _mav, _msg_id: False
            self._packers[key] = mav
        return mav

    def send(self, msg: Any) -> None:
        """Send msg to remote_addr as (system_id, component_id), signed if signing is on."""
        self.send_as(msg, system_id=self.system_id, component_id=self.component_id)

    def send_as(self, msg: Any, *, system_id: int, component_id: int) -> None:
        """Send msg with another source identity (e.g. a combined GCS stream of every
        vehicle); each identity keeps its own sequence number and signing stream."""
        if not self.is_open:
            raise MavlinkLinkClosedError("endpoint not open")
        mav = self._packer(system_id, component_id)
        if self._signing_key is not None:
            # timestamps: the greater of our clock and anything seen (signing spec)
            floor = max(
                signing_timestamp_now(), self._verifier.latest_timestamp if self._verifier else 0
            )
            mav.signing.timestamp = max(mav.signing.timestamp, floor)
        mav.send(msg)

    def send_raw(self, packet: bytes) -> None:
        """Send already packed bytes as one datagram (tests, forwarding)."""
        self._transmit(packet)

    @contextlib.contextmanager
    def batch(self) -> Iterator[None]:
        """Send every message of the block in as few datagrams as fit (whole packets of up to
        BATCH_MAX_BYTES each), at the end of the block, in order.

        A MAVLink receiver parses a datagram as a stream of packets (pymavlink's
        parse_buffer, ArduPilot, MAVProxy), so a tick's messages to one agent need not cost
        a datagram, a sendto and a receiver wake-up each (issue 15). Counters and the tlog
        still see every message; nesting joins the outer batch."""
        if self._batch is not None:
            yield
            return
        self._batch = []
        try:
            with self._tlog.grouped() if self._tlog is not None else contextlib.nullcontext():
                yield
        finally:
            held, self._batch = self._batch, None
            if len(held) == 1 and self.is_open:
                self._send_datagram(held[0])  # a lone packet as it is: no joining, no copy
            elif held and self.is_open:
                chunk = bytearray()
                for pkt in held:
                    if chunk and len(chunk) + len(pkt) > BATCH_MAX_BYTES:
                        self._send_datagram(bytes(chunk))
                        chunk.clear()
                    chunk += pkt
                self._send_datagram(bytes(chunk))

    def _transmit(self, buf: bytes) -> None:
        if not self.is_open:
            raise MavlinkLinkClosedError("endpoint not open")
        if self._batch is not None:
            self._batch.append(bytes(buf))
        else:
            self._send_datagram(bytes(buf))
        self.counters["tx"] += 1
        if self._tlog is not None:
            self._tlog.write(buf)

    def _send_datagram(self, data: bytes) -> None:
        assert self._transport is not None
        self._transport.sendto(data, self.remote_addr)
        self.counters["tx_datagrams"] += 1

    # ------------------------------------------------------------ receiving


    def _on_datagram(self, data: bytes, addr: Address) -> None:
        """Never raises: malformed input is counted."""
        try:
            msgs = self._rx.parse_buffer(data) or []
        except Exception:  # pymavlink may raise on odd input
            self.counters["rx_bad_parse"] += 1
            self._rx = new_decoder()
            return
        if self._rx.buf_len() > 0:
            # a datagram holds whole packets; a truncated tail must not join the next one
            self.counters["rx_bad_parse"] += 1
            self._rx = new_decoder()
        with self._tlog.grouped() if self._tlog is not None else contextlib.nullcontext():
            for m in msgs:
                try:
                    self._accept(m)
                except Exception:
                    self.counters["rx_bad_parse"] += 1
                    log.debug("dropping undecodable message from %s", addr, exc_info=True)

    def _accept(self, m: Any) -> None:
        mtype = m.get_type()
        if mtype == "BAD_DATA":
            reason = str(getattr(m, "reason", ""))
            self.counters["rx_bad_crc" if "CRC" in reason else "rx_bad_parse"] += 1
            return
        if mtype == "UNKNOWN" or isinstance(m, mavlink2.MAVLink_unknown):
            self.counters["rx_unknown"] += 1
            return
        raw = m.get_msgbuf()
        if self._verifier is not None:
            verdict = self._verifier.verify(raw)
            if verdict is not SignatureVerdict.OK:
                self.counters[verdict.value] += 1
                return
        if self.peer_system is not None and m.get_srcSystem() != self.peer_system:
            self.counters["rx_wrong_system"] += 1
            return
        if self.peer_component is not None and m.get_srcComponent() != self.peer_component:
            self.counters["rx_wrong_component"] += 1
            return
        self.counters["rx_ok"] += 1
        if self._tlog is not None:
            self._tlog.write(raw)
        if mtype == "HEARTBEAT":
            self.last_heartbeat_s = self._clock()
            self.last_heartbeat = m
        self._deliver(m)

    def _deliver(self, m: Any) -> None:
        if self.on_message is not None:
            try:
                self.on_message(m)
            except Exception:  # a callback bug must not kill the link
                self.counters["callback_errors"] += 1
                log.exception("MAVLink on_message callback failed")
            return
        if self._closed:
            return
        if self._queue.full():
            with contextlib.suppress(asyncio.QueueEmpty):
                self._queue.get_nowait()
            self.counters["rx_dropped"] += 1
        self._queue.put_nowait(m)

    async def recv(self, timeout: float | None = None) -> Any:
        """The next accepted message (oldest first). Raises TimeoutError after timeout
        seconds, MavlinkLinkClosedError once the endpoint is closed."""
        if self._transport is None and not self._closed:
            raise MavlinkLinkClosedError("endpoint not open")
        if timeout is None:
            item = await self._queue.get()
        else:
            item = await asyncio.wait_for(self._queue.get(), timeout)
        if item is _CLOSED:
            self._queue.put_nowait(_CLOSED)  # wake the next waiter too
            raise MavlinkLinkClosedError("endpoint closed")
        return item

    async def recv_match(self, msg_type: str, timeout: float) -> Any:
        """The next accepted message of msg_type, skipping (and discarding) others."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while True:
            remaining = deadline - loop.time()
            if remaining <= 0:
                raise TimeoutError(f"no {msg_type} within {timeout} s")
            m = await self.recv(timeout=remaining)
            if m.get_type() == msg_type:
                return m

    # ------------------------------------------------------------ heartbeats

    def heartbeat_age_s(self, now: float | None = None) -> float | None:
        """Seconds since the peer's last accepted HEARTBEAT (None: never heard)."""
        if self.last_heartbeat_s is None:
            return None
        return (self._clock() if now is None else now) - self.last_heartbeat_s

    def peer_alive(self, now: float | None = None, timeout_s: float | None = None) -> bool:
        """True while the peer's last HEARTBEAT is at most timeout_s old (default
        heartbeat_timeout_s); False before the first one."""
        age = self.heartbeat_age_s(now)
        limit = self.heartbeat_timeout_s if timeout_s is None else timeout_s
        return age is not None and age <= limit
