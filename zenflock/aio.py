"""The event loop every zenflock process runs on: uvloop where it is installed, else asyncio's.

`ZENFLOCK_EVENT_LOOP=uvloop` chooses uvloop (it must be installed), `asyncio` or unset the
standard loop; an unknown value is refused naming the variable. uvloop (libuv) cuts the per-wake-up cost of the loop: an agent wakes
several times per control tick (the bridge's sensor datagrams, each neighbour's state, the
lockstep tick), so that cost is a large part of its CPU per tick (issue 15's profile).
"""

from __future__ import annotations

import asyncio
import os
from collections.abc import Coroutine
from typing import Any, TypeVar

from zenflock.errors import ConfigError

T = TypeVar("T")

ENV = "ZENFLOCK_EVENT_LOOP"
CHOICES = ("uvloop", "asyncio")


def loop_kind() -> str:
    """"uvloop" or "asyncio": what `run` uses (ENV; the standard loop unless it says uvloop)."""
    want = os.environ.get(ENV, "").strip().lower()
    if want and want not in CHOICES:
        raise ConfigError(ENV, f"{want!r} is not one of {', '.join(CHOICES)}")
    if want != "uvloop":
        return "asyncio"
    try:
        import uvloop  # noqa: F401
    except ImportError:
        raise ConfigError(ENV, "uvloop is asked for but not installed (pip install uvloop)") from None
    return "uvloop"


def run(main: Coroutine[Any, Any, T]) -> T:
    """asyncio.run(main) on the loop `loop_kind` names."""
    if loop_kind() == "uvloop":
        import uvloop

        return uvloop.run(main)
    return asyncio.run(main)
