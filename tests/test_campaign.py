"""`zenflock campaign`: generated encounters, the short campaign's goal, both executors, resume.

The short campaign (SHORT_COUNT encounters, every family, formations of SHORT_SIZES) is flown
once per session by the local executor as `zenflock campaign` runs it; the Dask test flies
part of the same campaign on a `dask.distributed.LocalCluster` (real scheduler and worker
processes on loopback) into a folder that already holds some of its encounters (an
interrupted campaign), and its table must equal the local one row for row.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from zenflock.campaign.executor import encounter_path
from zenflock.campaign.fly import encounter_scenario, scenario_toml
from zenflock.campaign.generate import FAMILIES, Options, generate
from zenflock.campaign.report import COLUMNS
from zenflock.cli import main as zenflock_main
from zenflock.config import load_scenario
from zenflock.errors import ConfigError

ZENFLOCK = [sys.executable, "-m", "zenflock.cli"]
SHORT_COUNT = 24  # three of each family (suite time; the README's campaign flies 500)
SHORT_SIZES = (3, 4, 5)  # the 500-encounter campaign of the README flies 3 to 10 (suite time)
SEED = 11


@pytest.fixture(scope="module")
def short_campaign(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int]:
    out = tmp_path_factory.mktemp("campaign") / "short"
    rc = zenflock_main(["campaign", "--count", str(SHORT_COUNT), "--seed", str(SEED), "--out", str(out),
                        "--sizes", ",".join(map(str, SHORT_SIZES))])
    return out, rc


def _table(path: Path) -> list[str]:
    return path.read_text().splitlines()


def test_encounters_are_a_function_of_seed_and_index_only() -> None:
    """GIVEN a campaign seed WHEN encounter i is generated twice, and by another seed
    THEN it is the same both times and differs for the other seed; the families cycle."""
    a, b, c = generate(5, 7), generate(5, 7), generate(6, 7)
    assert a == b
    assert a.scenario != c.scenario
    assert [generate(5, i).family for i in range(len(FAMILIES))] == list(FAMILIES)
    sizes = {generate(5, i).n_uavs for i in range(60)}
    assert sizes == set(range(3, 11))
    assert {generate(5, i, Options(sizes=(3, 7))).n_uavs for i in range(20)} == {3, 7}


def test_an_encounter_file_replays_the_scenario_that_flew(tmp_path: Path) -> None:
    """GIVEN an encounter WHEN its TOML file is written and loaded as `zenflock sim` loads
    it THEN it is the very Scenario the campaign flew (same values, same seed)."""
    for i in range(len(FAMILIES)):
        enc = generate(3, i)
        path = tmp_path / f"{i}.toml"
        path.write_text(scenario_toml(enc))
        assert load_scenario(path) == encounter_scenario(enc), enc.family


def test_bad_options_are_refused_naming_them(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """GIVEN bad campaign arguments WHEN parsed THEN ConfigError / exit 2 names the option,
    nothing is flown and no folder is made."""
    with pytest.raises(ConfigError, match="--families"):
        Options(families=("headon", "sideways"))
    with pytest.raises(ConfigError, match="--sizes"):
        Options(sizes=(2, 5))
    for args, name in ((["--count", "0"], "--count"), (["--families", "bogus"], "--families"),
                       (["--scheduler", "localhost:8786"], "--scheduler"), (["--sizes", "a,b"], "--sizes"),
                       (["--wind-max", "50"], "--wind-max")):
        try:
            rc = zenflock_main(["campaign", "--out", str(tmp_path / "x"), *args])
        except SystemExit as e:  # argparse's own refusals
            rc = e.code
        err = capsys.readouterr().err
        assert rc == 2, (args, err)
        assert name in err and "Traceback" not in err, err
    assert not (tmp_path / "x").exists()


@pytest.mark.timeout(900)  # the fixture flies the campaign: about 150 s on 2 cores
def test_short_campaign_clears_every_avoidable_encounter(short_campaign: tuple[Path, int]) -> None:
    """GIVEN the short campaign (every family, 3 to 5 UAVs, wind, gusts and sensor noise)
    WHEN flown with the default avoidance and without THEN every avoidable encounter is
    cleared (no UAV in a cylinder, no contact), exit 0; most encounters are real (the run
    without avoidance made contact); the table, summary, plots and per-encounter files exist."""
    out, rc = short_campaign
    summary = json.loads((out / "summary.json").read_text())
    print(json.dumps({k: summary[k] for k in ("count", "real", "avoidable", "cleared", "unavoidable",
                                               "min_obstacle_clearance_m", "median_recovery_s", "wall_s")}))
    assert summary["failed"] == [], summary["failed"]
    assert rc == 0
    assert summary["count"] == SHORT_COUNT
    assert summary["real"] >= 0.8 * SHORT_COUNT, summary["real"]
    assert summary["uav_contacts"] == 0
    rows = [json.loads(encounter_path(out, i).read_text()) for i in range(SHORT_COUNT)]
    for r in rows:
        assert r["failed"] == (r["avoidable"] and not r["cleared"])
        assert r["cleared"] == (r["min_obstacle_clearance_m"] >= 0.0 and r["uav_contacts"] == 0)
        if r["real"]:
            assert r["off_min_obstacle_clearance_m"] < 0.0 or r["off_uav_contacts"] > 0
    assert {r["family"] for r in rows} == set(FAMILIES)
    lines = _table(out / "campaign.csv")
    assert lines[0].split(",") == list(COLUMNS) and len(lines) == SHORT_COUNT + 1
    for png in ("clearance_hist.png", "success_by_family.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for r in rows:  # every encounter not cleared has its replayable scenario and map
        if not r["cleared"]:
            assert (out / "failures" / f"{r['index']:05d}.toml").exists()
            assert (out / "failures" / f"{r['index']:05d}.png").exists()


def test_dask_cluster_resumes_and_gives_the_local_table(short_campaign: tuple[Path, int], tmp_path: Path) -> None:
    """GIVEN a folder holding encounters 0-2 of the campaign (an interrupted run) and a
    dask.distributed LocalCluster (scheduler and 2 worker processes on loopback)
    WHEN `zenflock campaign --count 6 --scheduler ADDR` runs THEN it flies only 3-5 and
    its table is the local executor's first 6 rows, byte for byte."""
    from distributed import LocalCluster

    local, _ = short_campaign
    out = tmp_path / "dask"
    for i in range(3):
        encounter_path(out, i).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(encounter_path(local, i), encounter_path(out, i))
    shutil.copy(local / "campaign.json", out / "campaign.json")
    before = {i: encounter_path(out, i).stat().st_mtime_ns for i in range(3)}
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        rc = zenflock_main(["campaign", "--count", "6", "--seed", str(SEED), "--out", str(out),
                            "--sizes", ",".join(map(str, SHORT_SIZES)), "--scheduler", cluster.scheduler_address,
                            "--no-maps"])
    assert rc in (0, 1)
    assert {i: encounter_path(out, i).stat().st_mtime_ns for i in range(3)} == before  # not flown again
    assert _table(out / "campaign.csv") == _table(local / "campaign.csv")[:7]


def test_another_campaign_in_the_same_folder_is_refused(short_campaign: tuple[Path, int]) -> None:
    """GIVEN a campaign folder WHEN a campaign with another seed is pointed at it THEN exit
    2 naming the seed, nothing overwritten."""
    out, _ = short_campaign
    r = subprocess.run([*ZENFLOCK, "campaign", "--count", "2", "--seed", str(SEED + 1), "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "seed" in r.stderr, r.stderr


def test_ctrl_c_keeps_what_was_flown_and_the_same_command_resumes(tmp_path: Path) -> None:
    """GIVEN a campaign running as a process WHEN it gets SIGINT after its first encounter
    THEN it exits 130 saying how many are kept, the written encounter is whole, and the same
    command then flies only the rest."""
    out = tmp_path / "c"
    cmd = [*ZENFLOCK, "campaign", "--count", "3", "--seed", "2", "--out", str(out), "--workers", "1",
           "--families", "static", "--sizes", "3", "--no-maps"]
    # SIGINT as a terminal delivers it: a shell without job control (CI, `cmd &`) starts its
    # children with SIGINT ignored, and Python then never raises KeyboardInterrupt
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env={**os.environ, "PYTHONUNBUFFERED": "1"},
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while not encounter_path(out, 0).exists() and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.1)
    assert encounter_path(out, 0).exists()
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err[-2000:]
    assert "interrupted" in err and "the same command resumes" in err
    kept = sorted(out.glob("encounters/*.json"))
    assert 1 <= len(kept) < 3
    for f in kept:
        json.loads(f.read_text())  # whole
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"({len(kept)} already in" in r.stderr
    assert len(_table(out / "campaign.csv")) == 4
