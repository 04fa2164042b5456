"""`zenflock-gcs` in the default secure mode: an identity that may not do what it is asked
is refused before anything is sent, with a message naming it and the one to use.

The swarm's access control drops what an identity may not do without telling the sender:
before this check an observer's command waited for its reply timeout ("NO REPLY"), and a
replay opened with the ground station's config (``--config OUT/zenoh-gcs.json5``) printed
"replayed N samples" while the router dropped every one. Real processes
(``python -m ground_station``) against a real secure router; the keys are the test
session's (`tests.helpers_procs.swarm_keys`), the configs are what `zenflock up` writes.
"""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ground_station.recorder import McapSink
from tests.helpers_procs import (
    REPO_ROOT,
    router,
    run_into_closed_pipe,
    secure_endpoint,
    security,
    swarm_keys,
)
from zenflock import keys
from zenflock import messages as m
from zenflock.net import ZenohNode
from zenflock.net.zconfig import to_json5
from zenflock.security import pki
from zenflock.security.zenoh_secure import replay_swarm

pytestmark = pytest.mark.timeout(90)

SWARM = "demo"


def gcs(*args: str, timeout_s: float = 30.0) -> subprocess.CompletedProcess[str]:
    """``python -m ground_station ARGS`` with the session's key folder in $ZENFLOCK_KEYS."""
    env = {**os.environ, "ZENFLOCK_KEYS": str(swarm_keys()), "PYTHONPATH": str(REPO_ROOT)}
    return subprocess.run([sys.executable, "-m", "ground_station", *args], cwd=REPO_ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout_s)


def client_config(path: Path, identity: str, ep: str) -> Path:
    """A client config as `zenflock up` writes `zenoh-client.json5` / `zenoh-gcs.json5`."""
    path.write_text(to_json5(security(SWARM).client(identity, connect=[ep])), encoding="utf-8")
    return path


def recording(path: Path, n: int = 40) -> Path:
    """A small recording of swarm 'demo': n states of UAV 1."""
    sink = McapSink(path)
    for k in range(n):
        st = m.State(uav_id=1, role="leader", stamp_s=k * 0.05, x_m=float(k), y_m=0.0, h_m=600.0, vx_mps=0.0,
                     vy_mps=56.0, vh_mps=0.0, heading_deg=0.0, airspeed_mps=56.0, valid=True,
                     cov_diag=(0.0,) * 7)
        sink.write_sample(keys.state(SWARM, 1), m.encode(st), log_time_ns=1_000_000_000 + k * 50_000_000)
    sink.close()
    return path


def test_observer_is_refused_commanding_before_anything_is_sent(tmp_path: Path) -> None:
    """GIVEN a secure router of swarm 'demo' and the observer's identity (``--identity
    observer``, or the observer's config file)
    WHEN it gives a leader, swarm, formation or obstacle command
    THEN each exits 2 at once with one line naming 'observer' and 'gcs' (no traceback, no
    'NO REPLY' after a timeout) and the router saw nothing to refuse; the observer still
    reads (status exits 1 only because no UAV flies); keys of another CA are told to be
    checked, without zenoh's Rust source location."""
    ep = secure_endpoint()
    report = tmp_path / "router.json"
    observer_cfg = client_config(tmp_path / "zenoh-client.json5", pki.OBSERVER, ep)
    with router(ep, "--report", str(report), swarm=SWARM):
        cases = [
            ["--connect", ep, "--identity", "observer", "leader", "--altitude", "620"],
            ["--connect", ep, "--identity", "observer", "hold"],
            ["--connect", ep, "--identity", "observer", "obstacle", "list"],
            ["--config", str(observer_cfg), "formation", "--shape", "v", "--spacing", "12"],
            ["--config", str(observer_cfg), "leader", "--heading", "30"],
        ]
        for args in cases:
            p = gcs(*args)
            assert p.returncode == 2, (args, p.returncode, p.stdout, p.stderr)
            assert "'observer'" in p.stderr and "may not command" in p.stderr and "gcs" in p.stderr, p.stderr
            assert "NO REPLY" not in p.stdout and "Traceback" not in p.stderr, (p.stdout, p.stderr)
        # reading is what the observer is for: it gets through (no UAV here: exit 1, said so)
        p = gcs("--config", str(observer_cfg), "status")
        assert p.returncode == 1 and "no UAV seen in swarm 'demo'" in p.stdout, (p.stdout, p.stderr)
        p = run_into_closed_pipe("-m", "ground_station", "--config", str(observer_cfg), "status")  # `| head -0`
        assert p.returncode == 1 and "Traceback" not in p.stderr, (p.returncode, p.stderr)
        p = gcs("--connect", ep, "--identity", "replay", "status")
        assert p.returncode == 2 and "'replay'" in p.stderr and "may not read" in p.stderr, p.stderr
        # keys of another swarm's CA: the TLS handshake fails; the message says what to check
        other = tmp_path / "other-keys"
        pki.init_keys(other, uav_ids=(1, 2, 3))
        p = gcs("--keys", str(other), "--connect", ep, "status")
        assert p.returncode == 1 and "cannot reach the swarm" in p.stderr, (p.stdout, p.stderr)
        assert "another swarm's CA" in p.stderr and ".rs:" not in p.stderr, p.stderr
    rep = json.loads(report.read_text())
    assert rep["secure"] is True and rep["acl_refused"] == 0, rep  # nothing of it was sent


async def _replayed_states(ep: str, args: list[str]) -> tuple[subprocess.CompletedProcess[str], int]:
    """Run a replay CLI while a ground station (gcs identity) counts the states that
    arrive in 'demo-replay'."""
    async with ZenohNode(security(SWARM).client(pki.GCS, connect=[ep]), name="gcs-probe") as probe:
        sub = probe.subscribe(keys.all_states(replay_swarm(SWARM)), maxsize=4096)
        await asyncio.sleep(0.5)  # the subscription reaches the router
        p = await asyncio.to_thread(gcs, *args)
        await asyncio.sleep(0.5)
        return p, len(sub.drain())


def test_replay_needs_the_replay_identity_and_takes_swarm_after_the_file(tmp_path: Path) -> None:
    """GIVEN a secure router of swarm 'demo' and a recording of 'demo'
    WHEN it is replayed with the ground station's config (zenoh-gcs.json5) or ``--identity
    gcs`` THEN it exits 2 naming 'replay' and nothing reaches 'demo-replay';
    WHEN ``replay FILE --swarm demo`` (the README's order) THEN exit 2: a secure replay goes
    into 'demo-replay' only; WHEN ``replay FILE --swarm demo-replay`` with the key folder
    THEN exit 0 and a ground station sees every state there."""
    ep = secure_endpoint()
    mcap = recording(tmp_path / "rec.mcap")
    gcs_cfg = client_config(tmp_path / "zenoh-gcs.json5", pki.GCS, ep)
    with router(ep, swarm=SWARM):
        for args in (["--config", str(gcs_cfg), "replay", str(mcap), "--speed", "20"],
                     ["--connect", ep, "--identity", "gcs", "replay", str(mcap), "--speed", "20"]):
            p, got = asyncio.run(_replayed_states(ep, args))
            assert p.returncode == 2, (args, p.returncode, p.stdout, p.stderr)
            assert "'gcs'" in p.stderr and "may not publish into 'demo-replay'" in p.stderr, p.stderr
            assert "'replay'" in p.stderr and "Traceback" not in p.stderr, p.stderr
            assert got == 0 and "replayed" not in p.stdout, (got, p.stdout)

        p = gcs("--connect", ep, "replay", str(mcap), "--swarm", SWARM)
        assert p.returncode == 2 and "goes into 'demo-replay' only" in p.stderr, (p.stdout, p.stderr)

        p, got = asyncio.run(_replayed_states(ep, ["--connect", ep, "replay", str(mcap), "--speed", "20",
                                                    "--swarm", replay_swarm(SWARM)]))
        assert p.returncode == 0, (p.stdout, p.stderr)
        assert "replayed 40 samples" in p.stdout and "into 'demo-replay'" in p.stdout, p.stdout
        assert got == 40, got
