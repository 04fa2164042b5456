"""Wire compatibility: what older zenflock wrote still decodes, and re-encodes to the same JSON.

tests/data/recording_pre_msgspec.mcap: `zenflock up --duration 4 --insecure --kill-agent 1@2`
recorded by main at e393c0c (the hand-written validator, before msgspec): states, truth,
obstacles, clock ticks, status replies, a leader announcement and liveliness events.
tests/data/messages_pre_msgspec.jsonl: `tests.test_messages.SAMPLES` (every message type,
optional members set and unset) encoded by the same code, one payload per line.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest

from ground_station.recorder import decoded_messages, iter_mcap
from zenflock import messages as m

DATA = Path(__file__).parent / "data"
RECORDING = DATA / "recording_pre_msgspec.mcap"
GOLDEN = DATA / "messages_pre_msgspec.jsonl"


def _recorded_messages() -> list[tuple[str, bytes]]:
    return [(r.schema, r.data) for r in iter_mcap(RECORDING)
            if r.schema.startswith("zenflock.") and not r.schema.startswith("zenflock.gcs.")]


def test_recording_made_before_decodes_message_by_message() -> None:
    """GIVEN a recording made before the msgspec schema WHEN every recorded zenflock message
    is decoded, expecting the type its channel's schema names THEN each decodes, and
    re-encodes to the same JSON object."""
    recorded = _recorded_messages()
    types = m.message_types()
    kinds = Counter(schema for schema, _ in recorded)
    assert {"zenflock.State/1", "zenflock.Truth/1", "zenflock.Obstacle/1", "zenflock.ClockTick/1",
            "zenflock.Status/1", "zenflock.LeaderAnnouncement/1"} <= set(kinds)
    assert len(recorded) > 1000
    for schema, data in recorded:
        msg = m.decode(data, types[schema])
        assert json.loads(m.encode(msg)) == json.loads(data), schema


def test_recording_made_before_reads_through_the_recorder() -> None:
    """GIVEN the old recording WHEN read by the recorder's own reader THEN every recorded
    zenflock message comes out typed (none skipped as undecodable)."""
    assert sum(1 for _ in decoded_messages(RECORDING)) == len(_recorded_messages())


@pytest.mark.parametrize("line", GOLDEN.read_bytes().splitlines(), ids=lambda b: json.loads(b)["schema"])
def test_payloads_encoded_before_decode_and_reencode_unchanged(line: bytes) -> None:
    """GIVEN a payload of each message type encoded by the old code WHEN decoded and encoded
    again THEN the same schema, the same members, the same values."""
    msg = m.decode(line)
    again = json.loads(m.encode(msg))
    assert again == json.loads(line)
    assert again["schema"] == json.loads(line)["schema"]
