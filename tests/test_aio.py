"""zenflock.aio: the event loop choice (ZENFLOCK_EVENT_LOOP)."""

from __future__ import annotations

import asyncio

import pytest

from zenflock import aio
from zenflock.errors import ConfigError


async def _which() -> str:
    return type(asyncio.get_running_loop()).__module__


def test_default_is_the_standard_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(aio.ENV, raising=False)
    assert aio.loop_kind() == "asyncio"
    assert aio.run(_which()).startswith("asyncio")


def test_unknown_loop_is_refused_naming_the_variable(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(aio.ENV, "trio")
    with pytest.raises(ConfigError) as e:
        aio.loop_kind()
    assert e.value.field == aio.ENV and "trio" in str(e.value)


def test_uvloop_when_asked(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(aio.ENV, "uvloop")
    try:
        import uvloop  # noqa: F401
    except ImportError:
        with pytest.raises(ConfigError, match="not installed"):
            aio.loop_kind()
        return
    assert aio.run(_which()).startswith("uvloop")
