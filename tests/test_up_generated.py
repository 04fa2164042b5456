"""`zenflock up --uavs N` for a size with no shipped scenario: a generated V of N UAVs.

GIVEN N not a shipped size WHEN `zenflock up --uavs N` THEN OUT/scenario.toml holds a V of
N, stdout says it was generated, every process loads it and the summary has N agents; N < 3
or beyond the MAVLink ids is refused naming --uavs with exit code 2, before anything starts.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.helpers_procs import REPO_ROOT, free_port, free_port_offset
from zenflock.config import load_scenario
from zenflock.launch import generated_v


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONUNBUFFERED": "1",
            "PYTHONPATH": os.pathsep.join([str(REPO_ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}


def _kill_leftovers(out: Path) -> None:
    """SIGKILL any process still running with `out` on its command line (a failed run)."""
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            with contextlib.suppress(OSError):
                if str(out).encode() in (d / "cmdline").read_bytes():
                    os.kill(int(d.name), signal.SIGKILL)


def test_generated_v_is_a_v_of_n_in_the_out_folder(tmp_path: Path) -> None:
    """GIVEN --uavs 7 WHEN the scenario is generated THEN OUT/scenario.toml loads as 7 UAVs,
    leader 1 at the apex, a V of 10 m spacing, on the demo swarm, with the asked clock."""
    path = generated_v(7, tmp_path, clock="realtime")
    assert path == str((tmp_path / "scenario.toml").resolve())
    sc = load_scenario(path)
    assert sc.uav_ids == (1, 2, 3, 4, 5, 6, 7) and sc.leader_id == 1
    assert (sc.formation.shape, sc.formation.spacing_m, sc.swarm, sc.clock) == ("v", 10.0, "demo", "realtime")
    assert sc.control_rate_hz == 20.0
    pos = {u.id: (u.x_m, u.y_m) for u in sc.uavs}
    np.testing.assert_allclose(pos[1], (0.0, 0.0))
    np.testing.assert_allclose(pos[6], (15.0, -25.981), atol=1e-3)  # right arm, rank 3
    np.testing.assert_allclose(pos[7], (-15.0, -25.981), atol=1e-3)  # left arm, rank 3


@pytest.mark.parametrize("n", [2, 0, -1, 255, 1000])
def test_uavs_out_of_range_is_refused_naming_the_option(tmp_path: Path, n: int) -> None:
    """GIVEN --uavs N with N < 3 or N > 254 WHEN zenflock up starts THEN exit 2 naming --uavs,
    nothing written."""
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "zenflock.cli", "up", "--uavs", str(n), "--out", str(out),
                        "--insecure", "--quiet"], cwd=REPO_ROOT, env=_env(), capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "--uavs" in r.stderr and f"{n}" in r.stderr, r.stderr
    assert not (out / "scenario.toml").exists() and not (out / "logs").exists()


@pytest.mark.timeout(120)
def test_up_uavs_4_flies_a_generated_v_of_4(tmp_path: Path) -> None:
    """GIVEN `zenflock up --uavs 4 --clock lockstep --duration 3 --insecure` (no shipped
    scenario of 4) WHEN it runs THEN stdout says the V was generated, the summary has 4
    agents (uav_ids 1..4, every process exited 0) flying OUT/scenario.toml."""
    out = tmp_path / "v4"
    argv = [sys.executable, "-m", "zenflock.cli", "up", "--uavs", "4", "--clock", "lockstep", "--duration", "3",
            "--insecure", "--quiet", "--out", str(out), "--router", f"tcp/127.0.0.1:{free_port()}",
            "--port-offset", str(free_port_offset(n_uavs=4))]
    try:
        r = subprocess.run(argv, cwd=REPO_ROOT, env=_env(), capture_output=True, text=True, timeout=100)
    finally:
        _kill_leftovers(out)
    assert r.returncode == 0, r.stdout + r.stderr[-3000:]
    assert f"generated a V of 4 in {(out / 'scenario.toml').resolve()}" in r.stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["uav_ids"] == [1, 2, 3, 4]
    assert s["scenario"] == "v4_generated"
    assert s["exit_codes"] == {"agent1": 0, "agent2": 0, "agent3": 0, "agent4": 0,
                               "bridge": 0, "recorder": 0, "router": 0}
    assert set(s["states_sent"]) == {"1", "2", "3", "4"} and all(v and v > 0 for v in s["states_sent"].values())
    assert s["contacts"] == 0
    assert (out / "agent4.json").exists()
