"""Recorder, plots and replay against a real router and the fake swarm (tests/fake_swarm.py).

Recordings are read back with mcap's own reader (complete files) and with
`ground_station.recorder.iter_mcap` (also files cut short by SIGKILL).

Zenoh runs ``--insecure`` here (the fake swarm plays several UAVs on one node, which the
access control forbids). The recorder as ``observer`` and the replay as ``replay`` under
mutual TLS and access control: tests/test_security_runtime.py.
"""

from __future__ import annotations

import asyncio
import json
import signal
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import pytest
from mcap.reader import make_reader

from ground_station.plot import plot_mcap, plot_truth_csv
from ground_station.recorder import (
    LIVELINESS_SCHEMA,
    McapSink,
    Recorder,
    is_complete_mcap,
    iter_mcap,
    message_json_schema,
)
from ground_station.replay import replay, rewrite_key
from tests.fake_swarm import running_fake_swarm
from tests.helpers_procs import Proc, running
from zenflock import keys
from zenflock import messages as m
from zenflock.net import ZenohNode, client_settings

pytestmark = pytest.mark.timeout(60)

STEP_S = 10.0


@pytest.fixture(scope="module")
def swarm(router_ep: str) -> Iterator[Proc]:
    """Swarm 'rec': UAVs 1-3, plus an undecodable payload on uav/1/state every 10 ticks."""
    with running_fake_swarm(router_ep, "--swarm", "rec", "--garbage") as proc:
        yield proc


@pytest.fixture(scope="module")
def recording(router_ep: str, swarm: Proc, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    """A 2 s recording of swarm 'rec' made by Recorder in-process."""
    path = tmp_path_factory.mktemp("rec") / "run.mcap"

    async def go() -> object:
        async with ZenohNode(client_settings(connect=[router_ep])) as node:
            return await Recorder(path, swarm="rec", status_period_s=0.5).run(node, duration_s=2.0)

    stats = asyncio.run(go())
    return path, stats


def test_json_schema_of_state_has_typed_properties() -> None:
    """GIVEN the State Struct WHEN its JSON schema is generated THEN it is an object
    with typed properties (units and descriptions), the const schema member, bounds and
    required fields, no references left to resolve."""
    sch = message_json_schema(m.State)
    assert sch["type"] == "object" and sch == message_json_schema("zenflock.State/1")
    props = sch["properties"]
    assert props["schema"] == {"type": "string", "const": "zenflock.State/1"}
    assert props["x_m"]["type"] == "number" and props["x_m"]["unit"] == "m"
    assert props["uav_id"]["type"] == "integer" and props["uav_id"]["minimum"] == 1
    assert sorted(props["role"]["enum"]) == ["follower", "leader"]
    assert props["cov_diag"]["type"] == "array" and props["cov_diag"]["minItems"] == 7
    assert props["seq"]["anyOf"][1] == {"type": "null"}
    assert {"schema", "uav_id", "x_m", "valid"} <= set(sch["required"]) and "seq" not in sch["required"]
    for name in m.message_types():  # every schema on the wire has one, self-contained
        body = message_json_schema(name)
        assert body["properties"]["schema"]["const"] == name and "$ref" not in json.dumps(body)


def test_record_writes_channels_schemas_and_json(recording: tuple[Path, object]) -> None:
    """GIVEN a 2 s recording of 3 UAVs WHEN mcap's reader reads it THEN there is one
    channel per key (states, truth, status, liveliness), jsonschema schemas named after the
    messages, JSON payloads that decode, ~20 Hz of states, log and publish times set, and
    the undecodable payloads are on a schema-less channel and counted."""
    path, stats = recording
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        topics = {ch.topic for ch in summary.channels.values()}
        per_topic: Counter[str] = Counter()
        schema_of: dict[str, str] = {}
        encodings: set[tuple[str, str]] = set()
        for schema, channel, msg in reader.iter_messages():
            per_topic[channel.topic] += 1
            encodings.add((channel.message_encoding, schema.encoding if schema else ""))
            if schema is None:
                continue
            schema_of[channel.topic] = schema.name
            body = json.loads(msg.data)
            assert body["schema"] == schema.name
            assert msg.log_time > 0 and msg.publish_time > 0
            if schema.name == "zenflock.State/1":
                st = m.decode(msg.data, m.State)
                assert channel.topic == keys.state("rec", st.uav_id)
                assert abs(msg.publish_time - st.stamp_s * 1e9) < 1e3
                assert json.loads(summary.schemas[channel.schema_id].data)["properties"]["h_m"]["type"] == "number"
    for u in (1, 2, 3):
        assert keys.state("rec", u) in topics and keys.sim_truth("rec", u) in topics
        assert schema_of[keys.state("rec", u)] == "zenflock.State/1"
        assert schema_of[keys.sim_truth("rec", u)] == "zenflock.Truth/1"
        assert schema_of[keys.status("rec", u)] == "zenflock.Status/1"
        assert schema_of[keys.alive("rec", u)] == LIVELINESS_SCHEMA
        assert 25 <= per_topic[keys.state("rec", u)] <= 50
    assert ("json", "jsonschema") in encodings
    assert stats.undecodable >= 2  # type: ignore[attr-defined]
    assert stats.status_replies >= 6 and stats.dropped == 0  # type: ignore[attr-defined]
    raw = [c for c in summary.channels.values() if c.schema_id == 0]
    assert raw and all(c.topic == keys.state("rec", 1) and c.message_encoding == "application/octet-stream"
                       for c in raw)
    assert sum(1 for _ in iter_mcap(path)) == sum(per_topic.values())


def test_unfinished_unchunked_file_reads_up_to_the_tail(tmp_path: Path) -> None:
    """GIVEN a sink that wrote 100 states and flushed but never finished (a crash), and
    the same file cut in the middle of a record WHEN read back THEN all 100 (resp. all
    complete ones) come out, while mcap's indexed reader refuses the file."""
    path = tmp_path / "cut.mcap"
    sink = McapSink(path)
    for k in range(100):
        st = m.State(uav_id=1, role="leader", stamp_s=k * 0.05, x_m=float(k), y_m=0.0, h_m=600.0, vx_mps=0.0,
                     vy_mps=56.0, vh_mps=0.0, heading_deg=0.0, airspeed_mps=56.0, valid=True,
                     cov_diag=(0.0,) * 7)
        sink.write_sample(keys.state("t", 1), m.encode(st))
    sink.flush()
    assert [m.decode(r.data).x_m for r in iter_mcap(path)] == [float(k) for k in range(100)]  # type: ignore[attr-defined]
    assert not is_complete_mcap(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 37])
    got = list(iter_mcap(path))
    assert 95 <= len(got) < 100
    sink.close()


def _record_proc(ep: str, out: Path, swarm: str = "rec") -> Proc:
    proc = Proc([__import__("sys").executable, "-m", "ground_station", "--insecure", "--connect", ep, "--swarm", swarm,
                 "record", "--out", str(out)])
    proc.wait_line("RECORDING", 20.0)
    return proc


def test_record_sigint_leaves_a_complete_file(router_ep: str, swarm: Proc, tmp_path: Path) -> None:
    """GIVEN `zenflock-gcs record` running WHEN it gets SIGINT THEN it exits 0 and the
    file is a complete MCAP (summary present) that mcap reads, with progress on stderr."""
    out = tmp_path / "int.mcap"
    proc = _record_proc(router_ep, out)
    try:
        time.sleep(1.6)
        proc.signal(signal.SIGINT)
        assert proc.popen.wait(timeout=STEP_S) == 0
        proc.wait_line("recorded", 5.0)
        err = proc.stderr_text()
    finally:
        proc.close()
    assert is_complete_mcap(out)
    with open(out, "rb") as f:
        n = sum(1 for _ in make_reader(f).iter_messages())
    assert n > 50
    assert "record:" in err and "Traceback" not in err


def test_record_sigkill_leaves_a_readable_prefix(router_ep: str, swarm: Proc, tmp_path: Path) -> None:
    """GIVEN `record` running for ~1.5 s WHEN it is SIGKILLed THEN the file has no summary
    but `iter_mcap` reads the states recorded up to ~the last flush (0.2 s)."""
    out = tmp_path / "kill.mcap"
    proc = _record_proc(router_ep, out)
    try:
        time.sleep(1.5)
        proc.kill()
    finally:
        proc.close()
    states = [r for r in iter_mcap(out) if r.schema == "zenflock.State/1"]
    assert len(states) >= 3 * 15  # >= 1 s of 3 UAVs at 20 Hz survived
    for r in states:
        m.decode(r.data, m.State)


def test_plot_of_a_recording_writes_the_pngs(recording: tuple[Path, object], tmp_path: Path) -> None:
    """GIVEN the recording WHEN plotted THEN trajectories, separations, formation and
    neighbour-age PNGs exist (non-trivial size), figures.json lists them, uses truth, and
    the separations of the 3 pairs are ~10-12 m (the fake V of spacing 10 m)."""
    path, _ = recording
    summary = plot_mcap(path, tmp_path / "plots")
    assert summary["source"] == "truth" and summary["uavs"] == [1, 2, 3]
    assert set(summary["figures"]) == {"trajectories", "separations", "formation", "neighbour_ages"}
    for name in summary["figures"].values():
        assert (tmp_path / "plots" / name).stat().st_size > 10_000
    assert json.loads((tmp_path / "plots" / "figures.json").read_text())["figures"] == summary["figures"]
    seps = summary["separations"]
    assert set(seps) == {"1-2", "1-3", "2-3"}
    assert all(9.0 < v["min_distance_m"] < 13.0 and v["contacts"] == 0 for v in seps.values())
    assert summary["leaders"] == [1]


def test_plot_truth_csv(tmp_path: Path) -> None:
    """GIVEN a bridge-style truth.csv of a leader and a follower on its slot WHEN plotted
    THEN the PNGs are written and the follower's slot error is ~0."""
    import math

    lines = ["t_s,uav_id,x_m,y_m,h_m,vx_mps,vy_mps,vh_mps,heading_deg,airspeed_mps"]
    along, right = -10.0 * math.cos(math.radians(30)), 5.0
    for k in range(50):
        t = k * 0.1
        lines.append(f"{t},1,0,{56 * t},600,0,56,0,0,56")
        lines.append(f"{t},2,{right},{56 * t + along},600.5,0,56,0,0,56")
    csv_path = tmp_path / "truth.csv"
    csv_path.write_text("\n".join(lines) + "\n")
    summary = plot_truth_csv(csv_path, tmp_path / "p", leader_id=1)
    assert (tmp_path / "p" / "formation.png").exists()
    assert summary["formation"]["2"]["max_slot_error_m"] < 1e-6
    assert abs(summary["formation"]["2"]["max_abs_altitude_error_m"] - 0.5) < 1e-9


def test_rewrite_key() -> None:
    """GIVEN swarm ids WHEN keys are rewritten THEN only the swarm chunk changes."""
    assert rewrite_key("zenflock/a/uav/1/state", "a", "a-replay") == "zenflock/a-replay/uav/1/state"
    assert rewrite_key("zenflock/ab/uav/1/state", "a", "x") is None


async def test_replay_republishes_into_the_replay_swarm(router_ep: str, recording: tuple[Path, object]) -> None:
    """GIVEN the recording of swarm 'rec' WHEN replayed at x4 THEN a subscriber on
    'rec-replay' sees the states of UAVs 1-3 with the recorded payloads, liveliness tokens
    of the three UAVs, and their status through the replay's queryable."""
    path, _ = recording
    recorded = {r.data for r in iter_mcap(path) if r.topic.endswith("/state")}  # undecodable ones too
    async with (
        ZenohNode(client_settings(connect=[router_ep])) as sub_node,
        ZenohNode(client_settings(connect=[router_ep])) as pub_node,
    ):
        states = sub_node.subscribe(keys.all_states("rec-replay"), maxsize=4096)
        alive = sub_node.liveliness_subscribe(keys.all_alive("rec-replay"))
        await asyncio.sleep(0.3)
        stats = await asyncio.wait_for(replay(pub_node, path, speed=4.0), STEP_S)
        assert stats.target_swarm == "rec-replay" and stats.uavs == (1, 2, 3)
        await asyncio.sleep(0.2)
        got = states.drain()
        assert {keys.uav_id_from_key(s.key) for s in got} == {1, 2, 3}
        assert len(got) >= 0.9 * len(recorded)
        assert all(s.payload in recorded for s in got)
        seen_alive = {keys.uav_id_from_key(ev.key) for ev in alive.drain() if ev.kind == "put"}
        assert seen_alive == {1, 2, 3}


async def test_replay_serves_status_and_watch_sees_it(router_ep: str, recording: tuple[Path, object]) -> None:
    """GIVEN a replay running at x1 into 'rec-watch' WHEN the GroundStation asks for status
    THEN every UAV shows up alive with a state and its recorded health."""
    from ground_station.client import GroundStation
    from zenflock.security.runtime import NetSecurity

    path, _ = recording
    stop = asyncio.Event()
    async with ZenohNode(client_settings(connect=[router_ep])) as pub_node:
        task = asyncio.create_task(replay(pub_node, path, target_swarm="rec-watch", stop=stop))
        try:
            await asyncio.sleep(1.2)
            async with GroundStation(swarm="rec-watch", security=NetSecurity.insecure("rec-watch"),
                                     connect=router_ep) as gs:
                rows = await gs.status(timeout_s=2.0)
        finally:
            stop.set()
            await asyncio.wait_for(task, STEP_S)
    assert [r.uav_id for r in rows] == [1, 2, 3]
    assert all(r.alive and r.h_m is not None for r in rows)
    assert all(r.health == "ok" for r in rows)


def test_replay_cli(router_ep: str, recording: tuple[Path, object]) -> None:
    """GIVEN the recording WHEN `zenflock-gcs replay FILE --speed 8` runs THEN it reports
    the swarm rewrite and exits 0."""
    path, _ = recording
    with running("ground_station", "--insecure", "--connect", router_ep, "replay", str(path), "--speed", "8",
                 ready="REPLAYING") as proc:
        line = proc.lines[0]
        assert "'rec' -> 'rec-replay'" in line and "[1, 2, 3]" in line
        assert proc.popen.wait(timeout=STEP_S) == 0
        proc.wait_line("replayed", 5.0)
