"""One system: the in-process harness and `zenflock up --clock lockstep` fly the same flight.

GIVEN a shipped scenario (the V of five on the point mass, the default triangle on the
6-DoF JSBSim plant behind the ArduPlane-like autopilot, secure; two_triangles, two
formations of three, B following A by the law one level up of docs/formations.md) with
scripted commands of every kind: an obstacle added and removed at run time, a wind with
gusts, a formation command with a new spacing and gains (for two_triangles every
formation takes it: each is a triangle of three), leader commands, and the swarm
commands hold, rtl and resume
WHEN it is flown once in the harness (`Harness.run(truth_csv=...)`, as `zenflock sim`
writes it) and once by `zenflock up --clock lockstep` (router, bridge, one agent process
per UAV, recorder; Zenoh and MAVLink)
THEN the two truth.csv files are equal byte for byte: every position, velocity, heading
and airspeed of every UAV at every tick, to the last bit; every scripted command was
accepted by both; and the script acts on its ticks (the harness without it flies the same
truth until the first command can steer and a different one from the wind's tick on).

What makes it so (issue 12): one World (sim_bridge.world) stepped by the bridge and the
harness, one command path (zenflock.command_path: sim commands too, at effective_s),
sensor data and setpoints through the same MAVLink builders/parsers (with the wire's
float32 rounding, `codec.as_received`), states and obstacles through the same JSON,
peers and obstacles summed in ascending id. The crossing of two lead formations (the
deconfliction between groups) is compared the same way in tests/test_runtime_formations.py.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from sim_bridge.harness import Harness
from tests.helpers_procs import free_port_offset
from tests.helpers_up import zenflock_up
from zenflock import config
from zenflock.command_path import COMMAND_LEAD_S

DURATION_S = 26.0

# appended to the shipped scenario: every command kind, while the formation flies
SCRIPT = """
[[command]]
at_s = 2.0
kind = "sim"
action = "add_obstacle"
obstacle = {{ oid = "late", x_m = 40.0, y_m = 600.0, radius_m = 10.0, base_m = 560.0, height_m = 80.0 }}

[[command]]
at_s = 4.0
kind = "sim"
action = "set_wind"
wind = {{ east_mps = 3.0, north_mps = -2.0, up_mps = 0.0, gust_sigma_mps = 1.5 }}

{formation}
[[command]]
at_s = 8.0
kind = "leader"
heading_deg = 15.0
altitude_m = 610.0

[[command]]
at_s = 13.0
kind = "sim"
action = "remove_obstacle"
oid = "late"

[[command]]
at_s = 15.0
kind = "swarm"
action = "hold"

[[command]]
at_s = 18.0
kind = "swarm"
action = "resume"

[[command]]
at_s = 20.0
kind = "swarm"
action = "rtl"

[[command]]
at_s = 23.0
kind = "swarm"
action = "resume"
"""

# the script's formation command (with several formations every formation takes it,
# FormationSet.reshaped: a triangle fits each formation of 3)
FORMATION_COMMAND = """
[[command]]
at_s = 6.0
kind = "formation"
shape = "{shape}"
spacing_m = 12.0
gains = {{ gamma0 = 0.9 }}
"""


def _scenario(tmp_path: Path, name: str, plant: str) -> tuple[Path, Path]:
    """(the scenario with the script, without it) on `plant`."""
    text = f'plant = "{plant}"\n' + (Path(config.__file__).parent / "scenarios" / f"{name}.toml").read_text()
    base = config.load_scenario(name)
    formation = FORMATION_COMMAND.format(shape=base.formation.shape)
    p = tmp_path / f"{name}_every_command.toml"
    p.write_text(text + SCRIPT.format(formation=formation))
    sc = config.load_scenario(str(p))
    kinds = {"sim", "leader", "swarm", "formation"}
    assert {c.kind for c in sc.commands} >= kinds
    plain = tmp_path / f"{name}_unscripted.toml"
    plain.write_text(text)
    return p, plain


@pytest.mark.slow
@pytest.mark.timeout(240)
@pytest.mark.parametrize("name,secure,plant", [("v5", False, "point-mass"), ("default", True, "jsbsim"),
                                               ("two_triangles", False, "point-mass")])
async def test_harness_and_lockstep_processes_fly_the_same_truth(tmp_path: Path, name: str, secure: bool,
                                                                 plant: str) -> None:
    """The JSBSim case: 6-DoF airframes behind the ArduPlane-like autopilot, the agents on
    the arduplane profile (attitude targets, mode requests for hold / rtl / resume, guided
    points), the same truth.csv to the bit. two_triangles: two formations (B following A
    40 m to its right, docs/formations.md), the leader commands to A's leader only (it
    alone serves cmd/leader), no formation command (it would need one shape for the swarm)."""
    path, plain = _scenario(tmp_path, name, plant)
    # the harness
    h = Harness(config.load_scenario(str(path)))
    h.run(DURATION_S, truth_csv=tmp_path / "harness_truth.csv")
    refused = [(at, kind, r.reason) for at, kind, rs in h.replies for r in rs if not r.accepted]
    assert not refused, refused
    due = [c for c in config.load_scenario(str(path)).commands if c.at_s - COMMAND_LEAD_S <= DURATION_S]
    assert len(h.replies) == len(due)
    if plant == "jsbsim":  # GUIDED refused at tick 0 (INITIALISING), taken 1 s later; then hold, resume,
        for uid in h.ids:    # rtl, resume: LOITER, GUIDED, RTL, GUIDED asked and taken
            assert h.world.dispatched[uid]["DO_SET_MODE:refused"] == 1, dict(h.world.dispatched[uid])
            assert h.world.dispatched[uid]["DO_SET_MODE:accepted"] == 5, dict(h.world.dispatched[uid])
            assert h.world.airframes[uid].autopilot.mode.name == "GUIDED"
    # the script acts, on its ticks: without it the truth is the same until the obstacle
    # added at 2 s can steer (2.02 s) and differs at the latest from the wind set at 4 s
    Harness(config.load_scenario(str(plain))).run(DURATION_S, truth_csv=tmp_path / "unscripted_truth.csv")
    a = (tmp_path / "harness_truth.csv").read_text().splitlines()
    u = (tmp_path / "unscripted_truth.csv").read_text().splitlines()
    first = next(i for i, (x, y) in enumerate(zip(a, u, strict=True)) if x != y)
    assert 2.02 - 1e-9 <= float(a[first].split(",")[0]) <= 4.0 + 1e-9, a[first]
    # the distributed run
    out = tmp_path / "up"
    async with zenflock_up(out, clock="lockstep", duration_s=DURATION_S, port_offset=free_port_offset(),
                           scenario=str(path), insecure=not secure) as run:
        rc = await run.wait_exit(200)
    assert rc in (0, 1), run.log_tail()
    summary = run.summary()
    sent = [c for c in summary["commands"] if c["sent"]]
    assert len(sent) == len(due), summary["commands"]
    refused_up = [c for c in sent if not c.get("accepted")]
    assert not refused_up, refused_up  # with the reason each was not accepted
    # cmd/leader has one server, the (first lead formation's) leader
    assert all(len(c["replies"]) == 1 for c in sent if c["kind"] == "leader"), sent
    if config.load_scenario(name).is_multi_formation:  # each formation judged at its own level
        assert set(summary["formations"]) == {"A", "B"} and summary["min_distance_between_formations_m"] > 10.0
    bridge = run.read_json("bridge.json")
    assert bridge["deterministic"] is True, bridge.get("nondeterminism")
    # THEN: byte for byte
    b = (out / "truth.csv").read_text().splitlines()
    assert len(a) == len(b) == 1 + len(h.ids) * (round(DURATION_S * 50) + 1)
    first = next((i for i, (x, y) in enumerate(zip(a, b, strict=True)) if x != y), None)
    assert first is None, f"first difference at line {first + 1}:\nharness {a[first]}\nup      {b[first]}"
