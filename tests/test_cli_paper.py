"""`zenflock paper` and the CLI's handling of bad input, run as real subprocesses."""

from __future__ import annotations

import csv
import itertools
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
from numpy.testing import assert_allclose

from sim_bridge.paper_vertical import AltitudeTrace, plant_figures, settling_time
from zenflock.params import VerticalParams

ZENFLOCK = [sys.executable, "-m", "zenflock.cli"]


def test_paper_writes_the_figures_data_and_summary(tmp_path: Path) -> None:
    """GIVEN `zenflock paper --quick` WHEN it runs THEN the vertical CSVs have the columns
    the independent check reads, one row per UAV per sample at least every 0.1 s over 60 s,
    the figures are PNG files and summary.json holds the numbers of every figure, the
    vertical scenario on the linear model, the point mass and JSBSim among them."""
    out = tmp_path / "paper"
    r = subprocess.run([*ZENFLOCK, "paper", "--out", str(out), "--quick"], capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    for name in ("vertical_ca.csv", "vertical_no_ca.csv"):
        with (out / name).open() as f:
            rows = list(csv.DictReader(f))
        assert list(rows[0])[:5] == ["t_s", "uav_id", "role", "h_m", "vh_mps"]
        t = sorted({float(r["t_s"]) for r in rows})
        assert t[0] == 0.0 and t[-1] >= 60.0 - 1e-9
        assert max(b - a for a, b in itertools.pairwise(t)) <= 0.1 + 1e-9
        assert {r["uav_id"] for r in rows} == {"1", "2", "3"}
        assert {r["role"] for r in rows if r["uav_id"] == "1"} == {"leader"}
    for png in ("fig7_vertical.png", "fig8_vertical_gaps.png", "fig10_avoidance.png", "fig8_obstacle_distance.png",
                "fig7_vertical_plants.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
    summary = json.loads((out / "summary.json").read_text())
    _check_vertical_plants(out, summary["vertical_plants"])
    enc = summary["encounter_headon"]
    assert set(enc) == {"classic", "improved", "composite", "off"}
    assert enc["composite"]["min_obstacle_clearance_m"] > 0.0
    assert enc["off"]["min_obstacle_clearance_m"] < 0.0


def _check_vertical_plants(out: Path, vp: dict) -> None:
    """The three-plant figure's data and numbers: every plant on one 60 s time base from
    the same initial altitudes; the linear model's known answer (real eigenvalues: no
    overshoot, settled within seconds, no steady error); the 6-DoF flight inside the
    paper's 1.2 m in steady flight (the scenario's expectation)."""
    with (out / "vertical_plants.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["plant", "t_s", "uav_id", "role", "h_m", "vh_mps", "ah_cmd_mps2", "h_err_m", "x_m", "y_m"]
    plants = ("linear", "point-mass", "jsbsim")
    assert {r["plant"] for r in rows} == set(plants)
    grids = {p: sorted({float(r["t_s"]) for r in rows if r["plant"] == p}) for p in plants}
    assert grids["linear"] == grids["point-mass"] == grids["jsbsim"]
    assert grids["jsbsim"][0] == 0.0 and grids["jsbsim"][-1] >= 60.0 - 1e-9
    for p in plants:
        h0 = {r["uav_id"]: float(r["h_m"]) for r in rows if r["plant"] == p and float(r["t_s"]) == 0.0}
        assert_allclose([h0["1"], h0["2"], h0["3"]], [600.0, 601.2, 598.8], atol=1e-6)
    assert set(vp["plants"]) == set(plants)
    assert "JSBSim" in vp["plants"]["jsbsim"]["label"]
    lin = vp["plants"]["linear"]
    for f in lin["followers"].values():
        assert f["overshoot_m"] == 0.0 and f["settling_time_s"] < 5.0 and f["max_abs_error_steady_m"] < 1e-3
    jsb = vp["plants"]["jsbsim"]
    assert jsb["max_abs_consensus_error_steady_m"] <= vp["paper_max_altitude_gap_m"] == 1.2
    for p in plants:
        fig = vp["plants"][p]
        assert fig["close_pair"] in fig["pairs"] and math.isfinite(fig["min_vertical_gap_m"])
        assert set(fig["accel_tracking"]) == {"1", "2", "3"}
    assert vp["outer_loop_counters"]["jsbsim"]["2"]["steps"] > 0


def _synthetic_trace() -> AltitudeTrace:
    """Leader 1 at 600 m; follower 2's error a ramp 1.2 -> -0.6 m over 3 s, back to 0 at
    6 s; follower 3's -1.2 exp(-t); UAV 2 5 m from the leader horizontally (inside 2r =
    7 m), UAV 3 20 m away; every UAV's vertical speed realises its commanded acceleration
    sin(t) 0.25 s late (held over each 0.01 s sample). vh and ah are given apart from h:
    the measures read them apart."""
    t = np.round(np.arange(3001) * 0.01, 10)
    e2 = np.interp(t, [0.0, 3.0, 6.0, 30.0], [1.2, -0.6, 0.0, 0.0])
    e3 = -1.2 * np.exp(-t)
    h = np.stack([np.full_like(t, 600.0), 600.0 + e2, 600.0 + e3], axis=1)
    ah = np.repeat(np.sin(t)[:, None], 3, axis=1)
    vh = np.zeros_like(ah)
    lag = 25
    for k in range(t.size - 1):
        vh[k + 1] = vh[k] + 0.01 * (ah[k - lag] if k >= lag else 0.0)
    xy = np.broadcast_to(np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 20.0]]), (t.size, 3, 2)).copy()
    return AltitudeTrace(plant="synthetic", label="synthetic", t_s=t, ids=(1, 2, 3), leader_id=1, h_m=h, vh_mps=vh,
                         ah_cmd_mps2=ah, xy_m=xy, offsets_m=(0.0, 0.0, 0.0))


def test_plant_figures_known_answers() -> None:
    """GIVEN a trace with a known overshoot, settling, overlap and actuator lag WHEN
    plant_figures measures it THEN each number is the one built in."""
    fig = plant_figures(_synthetic_trace(), params=VerticalParams(), steady_from_s=20.0, settle_band_m=0.25)
    f2, f3 = fig["followers"]["2"], fig["followers"]["3"]
    assert_allclose([f2["overshoot_m"], f2["overshoot_pct"], f2["overshoot_at_s"]], [0.6, 50.0, 3.0], atol=1e-9)
    assert_allclose(f2["settling_time_s"], 4.75, atol=0.011)  # -0.6 + 0.2 (t - 3) = -0.25
    assert_allclose(f3["settling_time_s"], math.log(1.2 / 0.25), atol=0.011)
    assert f3["overshoot_m"] == 0.0 and f3["overshoot_at_s"] is None
    assert_allclose([f2["max_abs_error_m"], f2["max_abs_error_steady_m"]], [1.2, 0.0], atol=1e-12)
    assert fig["within_paper_bound"] and fig["leader_max_deviation_m"] == 0.0
    assert fig["close_pair"] == "1-2" and fig["close_pair_safe_regions_overlap"]
    assert fig["pairs"]["1-2"]["overlap_samples"] == 3001 and fig["pairs"]["2-3"]["overlap_samples"] == 0
    assert_allclose(fig["pairs"]["1-3"]["min_horizontal_distance_m"], 20.0)
    for uid in ("1", "2", "3"):
        tr = fig["accel_tracking"][uid]
        assert_allclose(tr["best_lag_s"], 0.25, atol=1e-9)
        assert tr["rms_error_best_lag_mps2"] < 1e-12 < tr["rms_error_mps2"]


def test_settling_time_none_when_the_run_ends_outside_the_band() -> None:
    """GIVEN an error still outside the band at the last sample WHEN settling_time reads
    it THEN None (not settled), and the first sample's time when it never leaves."""
    t = np.arange(5) * 1.0
    assert settling_time(t, np.array([1.0, 0.1, 0.1, 0.1, 0.5]), band_m=0.3) is None
    assert settling_time(t, np.zeros(5), band_m=0.3) == 0.0


def test_bad_scenario_file_names_the_field_without_traceback(tmp_path: Path) -> None:
    """GIVEN a scenario with a wrong type WHEN `zenflock check` reads it THEN it exits 2
    with a message naming the field and the file, and no traceback."""
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\n[vertical]\ngamma0 = "fast"\n[[uav]]\nid = 1\nrole = "leader"\nx_m = 0\ny_m = 0\nh_m = 600\n')
    r = subprocess.run([*ZENFLOCK, "check", str(bad)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "vertical.gamma0" in r.stderr and "bad.toml" in r.stderr
    assert "Traceback" not in r.stderr


def test_bad_cli_argument_exits_2_naming_it() -> None:
    """GIVEN an unknown avoidance method WHEN `zenflock sim` parses it THEN exit 2 and the
    message names the argument."""
    r = subprocess.run([*ZENFLOCK, "sim", "--out", "/tmp/x", "--avoidance", "magic"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2
    assert "--avoidance" in r.stderr


def test_sim_flies_a_generated_v_on_the_array_harness(tmp_path: Path) -> None:
    """GIVEN `zenflock sim --uavs 40 --harness array --duration 3` THEN it exits 0 and its
    summary says array, 40 UAVs, no contact, a finite speed; bad combinations exit 2 naming
    the option (--uavs 2, --uavs with --scenario, a JSBSim plant on the array harness)."""
    out = tmp_path / "s"
    r = subprocess.run([*ZENFLOCK, "sim", "--uavs", "40", "--harness", "array", "--duration", "3", "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["harness"] == "array" and s["uavs"] == 40 and s["contacts"] == 0 and s["rtf"] > 0
    for args, names in ((["--uavs", "2"], "--uavs"), (["--uavs", "5", "--scenario", "v5"], "--uavs"),
                        (["--plant", "jsbsim", "--harness", "array"], "plant")):
        bad = subprocess.run([*ZENFLOCK, "sim", *args, "--out", str(tmp_path / "b")], capture_output=True,
                             text=True, timeout=60)
        assert bad.returncode == 2 and names in bad.stderr, (args, bad.stderr)


def test_sim_draws_the_figures_of_a_run_from_its_truth(tmp_path: Path) -> None:
    """GIVEN `zenflock sim --scenario two_triangles --duration 4 --out DIR` THEN DIR holds
    the figures `zenflock up` draws (trajectories, separations, one panel per formation)
    listed in figures.json and summary.json's `plots`; with --no-plots none is drawn."""
    out = tmp_path / "s"
    r = subprocess.run([*ZENFLOCK, "sim", "--scenario", "two_triangles", "--duration", "4", "--out", str(out)],
                       capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr
    figs = json.loads((out / "figures.json").read_text())
    assert set(figs["figures"]) >= {"trajectories", "separations", "formation"}, figs["figures"]
    assert set(figs["formations"]) == {"A", "B"}
    for name in figs["figures"].values():
        assert (out / name).stat().st_size > 10_000, name
    assert json.loads((out / "summary.json").read_text())["plots"]["figures"] == figs["figures"]
    bare = tmp_path / "n"
    r = subprocess.run([*ZENFLOCK, "sim", "--duration", "1", "--no-plots", "--out", str(bare)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert not list(bare.glob("*.png")) and (bare / "summary.json").exists()
