"""Secure-by-default plumbing without a network: the key folder's manifest and MAVLink key,
`NetSecurity` (modes, endpoint checks, settings), the command rate limit, and the
processes' refusal to start without keys."""

from __future__ import annotations

import argparse
import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers_procs import REPO_ROOT
from zenflock.errors import ConfigError
from zenflock.ratelimit import TokenBucket
from zenflock.security import pki
from zenflock.security.runtime import KEYS_ENV, NetSecurity, add_security_args, mavlink_signing_key


def _ns(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_security_args(p)
    return p.parse_args(list(argv))


def test_init_keys_writes_manifest_and_one_mavlink_key(tmp_path: Path) -> None:
    # GIVEN keys for UAVs 1..3, then completed with UAV 5
    out = tmp_path / "k"
    pki.init_keys(out, uav_ids=[1, 2, 3])
    key = (out / pki.MAVLINK_KEY).read_bytes()
    pki.init_keys(out, uav_ids=[5])
    # THEN the manifest lists every UAV issued, in the folder and in every bundle
    assert pki.swarm_uav_ids(out) == (1, 2, 3, 5)
    assert pki.swarm_uav_ids(out / "uav2") == (1, 2, 3, 5)
    assert pki.swarm_uav_ids(out / "observer") == (1, 2, 3, 5)
    # AND the MAVLink key is kept (32 bytes, 0600) and copied into the MAVLink bundles only
    assert (out / pki.MAVLINK_KEY).read_bytes() == key and len(key) == 32
    assert stat.S_IMODE((out / pki.MAVLINK_KEY).stat().st_mode) == 0o600
    for ident in ("uav1", "uav5", "bridge"):
        assert (out / ident / pki.MAVLINK_KEY).read_bytes() == key
    for ident in ("gcs", "observer", "replay", "router"):
        assert not (out / ident / pki.MAVLINK_KEY).exists()


def test_manifest_errors_are_pki_errors(tmp_path: Path) -> None:
    with pytest.raises(pki.PkiError, match="missing"):
        pki.swarm_uav_ids(tmp_path)
    (tmp_path / "swarm.json").write_text(json.dumps({"uav_ids": ["x"]}))
    with pytest.raises(pki.PkiError, match="not a swarm manifest"):
        pki.swarm_uav_ids(tmp_path)


def test_no_keys_is_an_error_naming_keys(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(KEYS_ENV, raising=False)
    with pytest.raises(ConfigError) as ei:
        NetSecurity.from_args(_ns(), swarm="demo", who="t")
    assert ei.value.field == "--keys" and "zenflock keys init" in str(ei.value)
    with pytest.raises(ConfigError) as ei:
        NetSecurity.from_args(_ns("--keys", "/nonexistent"), swarm="demo", who="t")
    assert ei.value.field == "--keys"


def test_insecure_is_loud(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(KEYS_ENV, raising=False)
    sec = NetSecurity.from_args(_ns("--insecure"), swarm="demo", who="zenflock-agent uav1")
    assert not sec.is_secure and sec.default_router == "tcp/127.0.0.1:7447"
    err = capsys.readouterr().err
    assert "INSECURE" in err and "zenflock-agent uav1" in err and "command" in err


def test_secure_mode_refuses_tcp_endpoints_and_insecure_refuses_tls(tmp_path: Path) -> None:
    pki.init_keys(tmp_path, uav_ids=[1, 2])
    sec = NetSecurity.from_args(_ns("--keys", str(tmp_path)), swarm="demo", who="t")
    assert sec.uav_ids == (1, 2) and sec.default_router == "tls/127.0.0.1:7447"
    with pytest.raises(ConfigError) as ei:
        sec.check_endpoints("--router", ["tcp/127.0.0.1:7447"])
    assert ei.value.field == "--router" and "tls/127.0.0.1:7447" in str(ei.value)
    with pytest.raises(ConfigError):
        NetSecurity.insecure("demo").check_endpoints("--router", ["tls/127.0.0.1:7447"])
    s = sec.peer("uav1", listen=["tls/127.0.0.1:0"], connect=["tls/127.0.0.1:7447"])
    assert s["transport"]["link"]["protocols"] == ["tls"] and s["access_control"]["default_permission"] == "deny"
    assert s["transport"]["link"]["tls"]["enable_mtls"] is True


def test_mavlink_key_comes_from_the_key_folder(tmp_path: Path) -> None:
    pki.init_keys(tmp_path, uav_ids=[1])
    sec = NetSecurity.secure(tmp_path / "uav1", "demo")
    assert mavlink_signing_key(None, sec) == (tmp_path / pki.MAVLINK_KEY).read_bytes()
    assert mavlink_signing_key(None, NetSecurity.insecure("demo")) is None
    (tmp_path / "uav1" / pki.MAVLINK_KEY).unlink()
    with pytest.raises(ConfigError) as ei:
        mavlink_signing_key(None, sec)
    assert ei.value.field == "--keys"


def test_token_bucket_admits_a_burst_then_the_rate() -> None:
    b = TokenBucket(rate_per_s=10.0, burst=5)
    assert [b.allow(0.0) for _ in range(6)] == [True] * 5 + [False]
    assert b.allow(0.05) is False  # half a token refilled
    assert b.allow(0.1) is True  # one token after 0.1 s
    assert [b.allow(10.0) for _ in range(6)] == [True] * 5 + [False]  # refill capped at the burst
    assert b.refused == 3
    with pytest.raises(ValueError):
        TokenBucket(rate_per_s=0.0)


@pytest.mark.parametrize("module", ["onboard", "sim_bridge", "ground_station", "zenflock.net.router"])
def test_every_process_refuses_to_start_without_keys(module: str) -> None:
    # GIVEN no --keys, no $ZENFLOCK_KEYS and no --insecure WHEN the process starts
    args = {"onboard": ["--uav", "1"], "sim_bridge": ["--scenario", "default"], "ground_station": ["status"],
            "zenflock.net.router": []}[module]
    env = {k: v for k, v in os.environ.items() if k != KEYS_ENV}
    res = subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True, timeout=60,
                         cwd=str(REPO_ROOT), env=env)
    # THEN exit 2, the message names --keys, how to make keys and the way out; nothing opened
    assert res.returncode == 2, (res.returncode, res.stderr)
    assert "'--keys'" in res.stderr and "zenflock keys init" in res.stderr and "--insecure" in res.stderr
    assert "Traceback" not in res.stderr and "READY" not in res.stdout
