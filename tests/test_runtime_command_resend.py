"""A scheduled leader command survives its leader's loss, with real processes.

GIVEN the default triangle, shortened, with a scripted climb to 620 m at T = 4 s (sent
COMMAND_LEAD_S = 2 s ahead, accepted by leader 1 "for t = 4.000 s") and leader 1's agent
lost (SIGKILL) at T - 1 s
WHEN it is flown by `zenflock up --clock lockstep` (router, bridge, one agent process per
UAV, recorder) and by the in-process harness
THEN the launcher's ground station sees 1's liveliness end, resends the same command (same
seq) to cmd/leader, which the successor 2 serves by then, and 2 accepts it for T: summary
commands[0] lists the resend accepted by 2; 2 executes it at T (its altitude rises after
T in truth.csv); and the processes fly the harness's truth to the last bit (the resend
reaches 2 before T, so the climb starts on the same tick).

Wall time (2 cores, beside a clean-clone suite run, Dec 2026): ~25 s (the harness's 6 s
of flight 1.3 s, `zenflock up` 22-24 s, most of it starting and stopping the processes);
the resend took 2 attempts (the first before 2 had declared cmd/leader: no reply).

Frame: local ENU metres (h up); times are run time in seconds.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from sim_bridge.harness import Harness
from tests.helpers_procs import free_port_offset
from tests.helpers_up import truth_series, zenflock_up
from zenflock import config

T_S = 4.0
LOST_S = T_S - 1.0
DURATION_S = 6.0
DT_S = 0.02

CASE = f"""
[[command]]
at_s = {T_S}
kind = "leader"
altitude_m = 620.0

[[fault]]
kind = "agent_lost"
uav = 1
at_s = {LOST_S}
"""


@pytest.mark.slow
@pytest.mark.timeout(240)
async def test_successor_executes_the_leader_command_its_lost_leader_had_scheduled(tmp_path: Path) -> None:
    src = Path(config.__file__).parent / "scenarios" / "default.toml"
    sc_path = tmp_path / "default_resend.toml"
    sc_path.write_text(src.read_text() + CASE)  # its own climb at 20 s and turn at 40 s never come due
    t0 = time.monotonic()
    h = Harness(config.load_scenario(str(sc_path)))
    hr = h.run(DURATION_S, truth_csv=tmp_path / "harness_truth.csv")
    harness_wall = time.monotonic() - t0
    async with zenflock_up(tmp_path / "up", clock="lockstep", duration_s=DURATION_S, port_offset=free_port_offset(),
                           scenario=str(sc_path), insecure=True) as run:
        rc = await run.wait_exit(200)
    up_wall = time.monotonic() - t0 - harness_wall
    assert rc == 0, run.log_tail()
    s = run.summary()
    (cmd,) = [c for c in s["commands"] if c["sent"]]
    print(f"\nharness {harness_wall:.1f} s wall, up {up_wall:.1f} s wall; command {cmd}; "
          f"faults {s['faults']}; nondeterminism {s['bridge']['nondeterminism']}")
    # the leader accepted it for T, then was lost at T - 1 s
    assert cmd["accepted"] and cmd["replied_by"] == [1] and cmd["replies"][0].startswith("accepted for t = ")
    f = s["faults"][0]
    assert (f["uav"], f["killed_at_s"], f["exit_code"]) == (1, LOST_S, -9)
    # the bridge saw the announced loss on its tick (--await-loss): the run stays deterministic
    assert [(e["uav_id"], e["kind"], e["tick"]) for e in s["bridge"]["liveliness_events"]] == [(1, "delete", 150)]
    assert s["bridge"]["deterministic"] is True, s["bridge"]["nondeterminism"]
    # THEN the launcher resent it and the successor 2 accepted it for T
    (rec,) = cmd["resends"]
    assert rec["after_loss_of"] == 1 and rec["accepted_by"] == 2 and not cmd.get("lost")
    assert rec["accepted_at_s"] < T_S and "accepted for t = " in rec["reply"]
    assert hr.command_resends[0]["resends"][0]["accepted_by"] == 2
    # AND 2 flies it from T: level until T, climbing after
    tr = truth_series(run.out / "truth.csv")[2]
    t, h_m = tr[:, 0], tr[:, 3]
    at_t = h_m[abs(t - T_S) < 1e-6][0]
    assert abs(at_t - 600.0) < 1.5 and h_m[-1] - at_t > 2.0, (at_t, h_m[-1])
    # AND the processes flew the harness's flight, to the last bit
    a = (tmp_path / "harness_truth.csv").read_text().splitlines()
    b = (run.out / "truth.csv").read_text().splitlines()
    assert len(a) == len(b) == 1 + 3 * (round(DURATION_S / DT_S) + 1)
    first = next((i for i, (x, y) in enumerate(zip(a, b, strict=True)) if x != y), None)
    assert first is None, f"first difference at line {first + 1}:\nharness {a[first]}\nup      {b[first]}"
