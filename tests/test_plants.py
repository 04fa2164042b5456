"""`zenflock plants`: the point mass and the 6-DoF plant side by side.

GIVEN the static encounter WHEN `zenflock plants --scenarios encounter_static --no-up` runs
(harness only) THEN both plants are flown with and without avoidance: no contact with it,
contact without it on both (the encounter is real), the table, JSON and plot are written;
GIVEN a bad scenario name or a non-positive --up-duration THEN a ConfigError names it
before anything flies.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from zenflock.errors import ConfigError
from zenflock.plants import PLANTS, plants_main


def _ns(out: Path, **kw) -> argparse.Namespace:
    base = {"out": str(out), "scenarios": "encounter_static", "no_up": True, "up_duration": 30.0}
    return argparse.Namespace(**{**base, **kw})


def test_static_encounter_on_both_plants(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert plants_main(_ns(tmp_path)) == 0
    rows = json.loads((tmp_path / "plants.json").read_text())["encounter_static"]
    assert set(rows) == set(PLANTS)
    for plant, row in rows.items():
        assert row["contacts"] == 0 and row["obstacle_contacts"] == 0, (plant, row)
        assert row["contacts_without_avoidance"] > 0, (plant, row)
        assert row["min_obstacle_clearance_m"] > 3.5, (plant, row)
        assert row["max_altitude_consensus_error_m"] < 1.2, (plant, row)
        assert "lockstep_rtf" not in row
    md = (tmp_path / "plants.md").read_text()
    assert "| encounter_static | jsbsim |" in md and "| encounter_static | point-mass |" in md
    assert (tmp_path / "plants.png").stat().st_size > 10_000
    assert "| encounter_static | jsbsim |" in capsys.readouterr().out


@pytest.mark.parametrize("kw,field", [({"scenarios": "no_such_scenario"}, "no_such_scenario"),
                                      ({"up_duration": 0.0}, "--up-duration")])
def test_bad_arguments_are_named(tmp_path: Path, kw: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        plants_main(_ns(tmp_path / "out", **kw))
    assert not (tmp_path / "out").exists()
