"""MAVLink telemetry logs (.tlog): a sequence of (8-byte big-endian microseconds since
the Unix epoch, one raw MAVLink packet), the format MAVProxy, QGroundControl and
pymavlink's `mavlogdump.py` read. Timestamps are wall-clock time of the write.
"""

from __future__ import annotations

import contextlib
import os
import struct
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

_STAMP = struct.Struct(">Q")


def wall_clock_us() -> int:
    """Microseconds since the Unix epoch (tlog timestamps)."""
    return time.time_ns() // 1000


class TlogWriter:
    """Appends packets to a .tlog.

    Every record goes out in one unbuffered write() (stamp + packet), so after Ctrl-C or
    SIGKILL the file holds every packet written so far, whole. Inside `grouped()` (the
    endpoint's received datagram, or its send batch) the block's records go out together in
    one write() at its end: one syscall per datagram instead of one per packet, and a
    SIGKILL inside the block loses that block's records only, never part of one. fsync=True
    also forces each write to disk (survives power loss; slow). Use as a context manager or
    close().
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        append: bool = False,
        fsync: bool = False,
        clock_us: Callable[[], int] = wall_clock_us,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "ab" if append else "wb", buffering=0)
        self._fsync = fsync
        self._clock_us = clock_us
        self.packets = 0
        self._group: bytearray | None = None

    @contextlib.contextmanager
    def grouped(self) -> Iterator[None]:
        """Join the records written in the block into one write() at its end; a nested block
        joins the outer one."""
        if self._group is not None:
            yield
            return
        self._group = bytearray()
        try:
            yield
        finally:
            data, self._group = self._group, None
            if data:
                self._write(bytes(data))

    def write(self, packet: bytes, *, t_us: int | None = None) -> None:
        """Append one raw packet stamped t_us (default: now)."""
        if self._file.closed:
            return
        stamp = self._clock_us() if t_us is None else t_us
        if self._group is not None:
            self._group += _STAMP.pack(stamp)
            self._group += packet
        else:
            self._write(_STAMP.pack(stamp) + bytes(packet))
        self.packets += 1

    def _write(self, data: bytes) -> None:
        if self._file.closed:
            return
        self._file.write(data)
        if self._fsync:
            os.fsync(self._file.fileno())

    @property
    def closed(self) -> bool:
        return self._file.closed

    def close(self) -> None:
        """Write what a `grouped()` block holds so far, then close the file."""
        if self._group:
            self._write(bytes(self._group))
            self._group.clear()
        if not self._file.closed:
            self._file.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_tlog(path: str | os.PathLike[str], *, include_bad: bool = False) -> list[Any]:
    """Every message in a .tlog, in order, read with pymavlink's own reader
    (`mavutil.mavlink_connection`); each message's `_timestamp` is its record's stamp
    (s). BAD_DATA entries are left out unless include_bad."""
    from pymavlink import mavutil  # heavy import; only the readers need it

    conn = mavutil.mavlink_connection(str(path), robust_parsing=True)
    try:
        out: list[Any] = []
        while True:
            m = conn.recv_match()
            if m is None:
                return out
            if include_bad or m.get_type() != "BAD_DATA":
                out.append(m)
    finally:
        conn.close()
