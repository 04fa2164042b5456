"""docker/: one container per UAV, built without a registry, tested end to end from the host.

GIVEN the image (docker/build-image: debootstrap base + host wheels, skipped when the
image of the project's content hash exists) and docker/compose.yaml under a unique
project name, with the router published on a free 127.0.0.1 port,
WHEN the swarm flies and faults are injected from outside the containers,
THEN, seen from the host by a ground-station Zenoh client over the published port (ground
truth from `sim/truth/*`):
- start-up: every UAV publishes state; the formation converges after a leader turn and
  holds separation;
- `docker network disconnect` of follower 3 for 10 s (the leader climbs meanwhile), then
  `connect`: it rejoins its slot and the altitude, as a follower of UAV 1;
- 150 ms delay + 5 % loss on follower 2's radio packets (Zenoh over TCP), both ways
  (zenflock-impair, NFQUEUE; the UDP MAVLink link to the bridge stands for the wire between
  companion computer and autopilot and is spared): its states reach the host >= 150 ms
  late, and the formation still converges after a turn;
- `docker kill` of follower 3: the leader and follower 2 go on, in formation (climbing dh + 2 m
  over the lost airframe of 3, which flies on in its slot);
- compose down leaves no container, network or volume of the project, even on failure.
Timings (build, up, start-up, each phase, down) are printed.

Runs wherever a Docker Engine answers (`docker info`); skipped with the reason otherwise,
or when ZENFLOCK_SKIP_DOCKER=1. A cold build (base image + wheels + image) costs 3-5
minutes here, a project-only change 40-60 s; with the image cached the test takes about
65 s.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import shutil
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from onboard.core.horizontal import slot_offsets, slot_position
from tests.helpers_procs import free_port

REPO = Path(__file__).resolve().parent.parent
DOCKER_DIR = REPO / "docker"
COMPOSE_FILE = DOCKER_DIR / "compose.yaml"
SWARM = "demo"
LEADER = 1
FOLLOWERS = (2, 3)
SPACING_M = 10.0  # default scenario's triangle side
SLOT_TOL_M = 3.0  # "in slot": horizontal distance to the slot
ALT_TOL_M = 1.2  # the paper's bound on the altitude gap
SAFE_RADIUS_M, SAFE_HEIGHT_M = 3.5, 3.0  # the paper's safe-region cylinder (r, dh)
CONTACT_RADIUS_M = 1.0  # zenflock's default contact radius
HOLD_S = 5.0  # converged = within tolerance this long without a break
# Both ways on the UAV's radio: Zenoh over TCP. UDP is the MAVLink link to the bridge, which
# stands for the wire to its autopilot inside the airframe. ZENFLOCK_IMPAIR_ARGS overrides.
IMPAIR_ARGS = os.environ.get("ZENFLOCK_IMPAIR_ARGS", "--direction both --proto tcp").split()
LABEL = "com.docker.compose.project"


# ---------------------------------------------------------------------------------------
# Checks that need no docker.
# ---------------------------------------------------------------------------------------


def test_compose_file_is_generated_for_the_default_scenario() -> None:
    """GIVEN gen_compose.py WHEN run for the default scenario THEN docker/compose.yaml is its output."""
    proc = subprocess.run([sys.executable, str(DOCKER_DIR / "gen_compose.py"), "--check", str(COMPOSE_FILE)],
                          capture_output=True, text=True, cwd=REPO, check=False)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("scenario,n", [("default", 3), ("v5", 5), ("v10", 10), ("two_triangles", 6),
                                        ("three_triangles", 9), ("crossing_triangles", 6)])
def test_compose_has_a_service_per_uav(scenario: str, n: int) -> None:
    """GIVEN a shipped scenario WHEN its compose file is generated THEN router, bridge, one
    NET_ADMIN service per UAV (peer on 0.0.0.0:7448, router tcp/router:7447) and a recorder."""
    sys.path.insert(0, str(DOCKER_DIR))
    try:
        import gen_compose
    finally:
        sys.path.remove(str(DOCKER_DIR))
    text = gen_compose.render_scenario(scenario)
    for u in range(1, n + 1):
        assert f"\n  uav{u}:" in text
    assert f"\n  uav{n + 1}:" not in text
    assert text.count("cap_add: [NET_ADMIN]") == n
    assert text.count('"--listen", "tls/0.0.0.0:7448"') == n + 1  # agents + bridge
    assert text.count('"--router", "tls/router:7447"') == n + 1
    # secure: every service mounts only its own identity's bundle, read-only
    assert text.count('"--keys", "/run/secrets/zenflock"') == n + 3  # agents, bridge, router, recorder
    for ident in ["router", "bridge", "observer", *(f"uav{k}" for k in range(1, n + 1))]:
        assert text.count(f'/{ident}:/run/secrets/zenflock:ro"') == 1, ident
    assert "tcp/" not in text
    assert '"127.0.0.1:${ZENFLOCK_ROUTER_PORT:-7447}:7447"' in text
    assert "profiles: [recorder]" in text
    assert "\nversion:" not in text and "\nname:" not in text  # docker-compose 1.x and v2 alike


def test_compose_of_two_formations_runs_every_uav_of_both_with_its_own_bundle(tmp_path: Path) -> None:
    """GIVEN two_triangles (formation A: UAVs 1-3, leader 1; B: 4-6, leader 4, following A)
    WHEN its compose file is generated
    THEN one agent service per UAV of both formations, each running `--uav k` of that
    scenario in the compose network, its comment naming its formation and level; every
    bundle the file mounts is one `zenflock keys init` makes for the scenario."""
    import re

    from zenflock.config import load_scenario
    from zenflock.security import pki

    sys.path.insert(0, str(DOCKER_DIR))
    try:
        import gen_compose
    finally:
        sys.path.remove(str(DOCKER_DIR))
    text = gen_compose.render_scenario("two_triangles")
    roles = {1: "leader of A", 2: "follower in A", 3: "follower in A",
             4: "leader of B (follows A)", 5: "follower in B", 6: "follower in B"}
    for u, role in roles.items():
        assert f"\n  uav{u}:  # {role}\n" in text
        assert f'"zenflock-agent", "--uav", "{u}", "--scenario", "two_triangles", "--swarm", "demo"' in text
        assert f"hostname: uav{u}\n" in text
    assert text.count('"zenflock-agent"') == 6 and text.count('"zenflock-bridge"') == 1
    assert '"zenflock-bridge", "--scenario", "two_triangles"' in text
    assert "6 UAVs (uav1 leader of A, uav2 follower in A" in text
    mounted = set(re.findall(r'\./keys}/([a-z0-9]+):/run/secrets/zenflock:ro"', text))
    assert mounted == {"router", "bridge", "observer", *(f"uav{u}" for u in roles)}
    pki.init_keys(tmp_path / "keys", uav_ids=load_scenario("two_triangles").uav_ids)
    assert all((tmp_path / "keys" / ident).is_dir() for ident in mounted), sorted(mounted)


def test_impair_rejects_bad_arguments() -> None:
    """GIVEN zenflock-impair WHEN asked for jitter above the delay or loss >= 1 THEN exit 2."""
    for args in (["--delay-ms", "10", "--jitter-ms", "20"], ["--loss", "1.0"], ["--delay-ms", "-1"]):
        proc = subprocess.run([sys.executable, str(DOCKER_DIR / "impair.py"), *args],
                              capture_output=True, text=True, check=False)
        assert proc.returncode == 2, (args, proc.stderr)


# ---------------------------------------------------------------------------------------
# The end-to-end run.
# ---------------------------------------------------------------------------------------


def _run(argv: Sequence[str], *, timeout_s: float = 120.0, env: dict[str, str] | None = None,
         check: bool = True) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(list(argv), capture_output=True, text=True, timeout=timeout_s, env=env, check=False)
    if check and proc.returncode != 0:
        raise AssertionError(f"{' '.join(argv)} exited {proc.returncode}:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}")
    return proc


def compose_command() -> list[str]:
    """`docker compose` (v2) where there is one, else `docker-compose`; $ZENFLOCK_COMPOSE overrides."""
    if os.environ.get("ZENFLOCK_COMPOSE"):
        return os.environ["ZENFLOCK_COMPOSE"].split()
    with contextlib.suppress(OSError, subprocess.TimeoutExpired):
        if subprocess.run(["docker", "compose", "version"], capture_output=True, timeout=30,
                          check=False).returncode == 0:
            return ["docker", "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    raise AssertionError("a Docker Engine answers but neither `docker compose` nor `docker-compose` exists")


class Timings:
    """Named durations, printed as they come and once more at the end."""

    def __init__(self) -> None:
        self.rows: list[tuple[str, float]] = []

    @contextlib.contextmanager
    def phase(self, name: str) -> Iterator[None]:
        t0 = time.monotonic()
        try:
            yield
        finally:
            dt = time.monotonic() - t0
            self.rows.append((name, dt))
            print(f"[docker e2e] {name}: {dt:.1f} s", flush=True)

    def table(self) -> str:
        return "\n".join(f"  {name:<34} {dt:7.1f} s" for name, dt in self.rows)


class ComposeProject:
    """docker/compose.yaml under a unique project name; `down()` removes every container,
    network and volume of it (falling back to the labels) and says what is left."""

    def __init__(self, *, image: str, router_port: int, keys_dir: Path) -> None:
        self.name = f"zft{os.getpid()}{uuid.uuid4().hex[:6]}"
        self.compose = compose_command()
        self.env = {**os.environ, "ZENFLOCK_IMAGE": image, "ZENFLOCK_ROUTER_PORT": str(router_port),
                    "ZENFLOCK_KEYS_DIR": str(keys_dir)}

    def cmd(self, *args: str, timeout_s: float = 180.0, check: bool = True) -> subprocess.CompletedProcess[str]:
        return _run([*self.compose, "-f", str(COMPOSE_FILE), "-p", self.name, *args], timeout_s=timeout_s,
                    env=self.env, check=check)

    def container(self, service: str) -> str:
        out = _run(["docker", "ps", "-aq", "--filter", f"label={LABEL}={self.name}",
                    "--filter", f"label=com.docker.compose.service={service}"]).stdout.split()
        assert len(out) == 1, f"{service}: containers {out}"
        return out[0]

    def network(self) -> str:
        out = _run(["docker", "network", "ls", "-q", "--filter", f"label={LABEL}={self.name}"]).stdout.split()
        assert len(out) == 1, f"networks {out}"
        return _run(["docker", "network", "inspect", "-f", "{{.Name}}", out[0]]).stdout.strip()

    def leftovers(self) -> dict[str, list[str]]:
        f = f"label={LABEL}={self.name}"
        return {
            "containers": _run(["docker", "ps", "-aq", "--filter", f], check=False).stdout.split(),
            "networks": _run(["docker", "network", "ls", "-q", "--filter", f], check=False).stdout.split(),
            "volumes": _run(["docker", "volume", "ls", "-q", "--filter", f], check=False).stdout.split(),
        }

    def logs(self, tail: int = 40) -> str:
        return self.cmd("logs", "--no-color", "--tail", str(tail), check=False, timeout_s=60).stdout

    def down(self) -> dict[str, list[str]]:
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.cmd("down", "--volumes", "--remove-orphans", "--timeout", "3", check=False, timeout_s=120)
        left = self.leftovers()
        if any(left.values()):  # compose could not: by label, then look again
            if left["containers"]:
                _run(["docker", "rm", "-f", "-v", *left["containers"]], check=False)
            for net in left["networks"]:
                _run(["docker", "network", "rm", net], check=False)
            for vol in left["volumes"]:
                _run(["docker", "volume", "rm", "-f", vol], check=False)
            left = self.leftovers()
        return left


@dataclass
class Sample:
    """One look at the swarm's ground truth (positions extrapolated to one instant)."""

    t_s: float  # test monotonic time
    pos: dict[int, tuple[float, float, float]]
    slot_err_m: dict[int, float]  # per live follower
    alt_err_m: dict[int, float]
    min_sep_m: float  # minimum 3D distance over the pairs
    overlap: list[tuple[int, int]]  # pairs whose safe-region cylinders overlap (< 2r and < dh)
    leader_heading_deg: float
    leader_h_m: float


@dataclass
class Monitor:
    """Samples `gs.view` at 10 Hz: truth-based formation error and separation."""

    gs: object
    samples: list[Sample] = field(default_factory=list)

    def live_followers(self, expect: Sequence[int]) -> list[int]:
        return [u for u in expect if self.gs.view.uav(u).alive]  # type: ignore[attr-defined]

    def sample(self, ids: Sequence[int], followers: Sequence[int]) -> Sample | None:
        view = self.gs.view  # type: ignore[attr-defined]
        now = time.monotonic()
        truths = {}
        for u in ids:
            v = view.uav(u)
            if v.truth is None or v.truth_rx is None or now - v.truth_rx > 1.0:
                return None
            truths[u] = v.truth
        t_ref = max(tr.stamp_s for tr in truths.values())
        pos = {u: (tr.x_m + tr.vx_mps * (t_ref - tr.stamp_s), tr.y_m + tr.vy_mps * (t_ref - tr.stamp_s),
                   tr.h_m + tr.vh_mps * (t_ref - tr.stamp_s)) for u, tr in truths.items()}
        leader = truths[LEADER]

        @dataclass
        class _At:
            x_m: float
            y_m: float
            heading_deg: float

        lead_at = _At(pos[LEADER][0], pos[LEADER][1], leader.heading_deg)
        slots = slot_offsets(list(followers), shape="triangle", spacing_m=SPACING_M)
        slot_err, alt_err = {}, {}
        for u in followers:
            sx, sy = slot_position(lead_at, slots[u])  # type: ignore[arg-type]
            slot_err[u] = math.hypot(pos[u][0] - sx, pos[u][1] - sy)
            alt_err[u] = pos[u][2] - pos[LEADER][2]
        pairs = [(a, b) for i, a in enumerate(ids) for b in ids[i + 1:]]
        seps = [math.dist(pos[a], pos[b]) for a, b in pairs]
        overlap = [(a, b) for a, b in pairs
                   if math.dist(pos[a][:2], pos[b][:2]) < 2 * SAFE_RADIUS_M and abs(pos[a][2] - pos[b][2]) < SAFE_HEIGHT_M]
        s = Sample(now, pos, slot_err, alt_err, min(seps) if seps else math.inf, overlap,
                   leader.heading_deg, pos[LEADER][2])
        self.samples.append(s)
        return s

    async def until_converged(self, what: str, *, ids: Sequence[int], followers: Sequence[int],
                              timeout_s: float, heading_deg: float | None = None, alt_m: float | None = None,
                              safe_regions: bool = True, hold_s: float = HOLD_S) -> dict[str, float]:
        """Wait until the leader has reached `heading_deg` / `alt_m` (within 2 deg / 1 m) and
        every follower has been within SLOT_TOL_M / ALT_TOL_M for hold_s since.
        Separation on every sample: never a contact; with `safe_regions`, no two safe-region
        cylinders ever overlap either. Returns the phase's worst numbers."""
        t0 = time.monotonic()
        since: float | None = None
        worst = {"min_sep_m": math.inf, "max_slot_err_m": 0.0, "max_alt_err_m": 0.0, "overlap_samples": 0}
        last: Sample | None = None
        while time.monotonic() - t0 < timeout_s:
            s = self.sample(ids, followers)
            if s is not None:
                last = s
                worst["min_sep_m"] = min(worst["min_sep_m"], s.min_sep_m)
                worst["max_slot_err_m"] = max(worst["max_slot_err_m"], *s.slot_err_m.values())
                worst["max_alt_err_m"] = max(worst["max_alt_err_m"], *map(abs, s.alt_err_m.values()))
                worst["overlap_samples"] += bool(s.overlap)
                assert s.min_sep_m > CONTACT_RADIUS_M, f"{what}: contact, {s.min_sep_m:.2f} m at {s.pos}"
                assert not (safe_regions and s.overlap), (
                    f"{what}: safe regions of {s.overlap} overlap (min distance {s.min_sep_m:.2f} m) at {s.pos}")
                manoeuvre_done = (heading_deg is None or abs((s.leader_heading_deg - heading_deg + 180.0) % 360.0
                                                             - 180.0) <= 2.0) and (
                    alt_m is None or abs(s.leader_h_m - alt_m) <= 1.0)
                ok = manoeuvre_done and all(e <= SLOT_TOL_M for e in s.slot_err_m.values()) and all(
                    abs(e) <= ALT_TOL_M for e in s.alt_err_m.values())
                if ok:
                    since = s.t_s if since is None else since
                    if s.t_s - since >= hold_s:
                        worst["converge_s"] = since - t0
                        return worst
                else:
                    since = None
            await asyncio.sleep(0.1)
        detail = "no truth" if last is None else (
            f"slot errors {({u: round(e, 2) for u, e in last.slot_err_m.items()})} m, "
            f"altitude errors {({u: round(e, 2) for u, e in last.alt_err_m.items()})} m, leader heading "
            f"{last.leader_heading_deg:.1f} deg, altitude {last.leader_h_m:.1f} m")
        raise AssertionError(f"{what}: the formation did not converge in {timeout_s:g} s ({detail})")


def _state_lag_s(gs: object, uid: int) -> float | None:
    """How late UAV uid's latest state reached the host: receive wall time - stamp (realtime
    stamps are the sender's wall clock; the containers share the host's clock)."""
    v = gs.view.uav(uid)  # type: ignore[attr-defined]
    if v.state is None or v.state_rx is None:
        return None
    rx_wall = time.time() - (time.monotonic() - v.state_rx)
    return rx_wall - v.state.stamp_s


async def _docker(*argv: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return await asyncio.to_thread(_run, ["docker", *argv], check=check)


async def _fresh_states(gs: object, ids: Sequence[int], *, max_age_s: float = 1.0) -> list[int]:
    now = time.monotonic()
    return [u for u in ids if (v := gs.view.uav(u)).state_rx is not None and now - v.state_rx <= max_age_s]  # type: ignore[attr-defined]


@pytest.mark.slow
@pytest.mark.timeout(2400)
@pytest.mark.usefixtures("docker_engine")
async def test_compose_swarm_end_to_end(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    from ground_station.client import GroundStation
    from zenflock.security import pki
    from zenflock.security.runtime import NetSecurity

    timings = Timings()
    ids = [LEADER, *FOLLOWERS]
    with timings.phase("image build (cached when unchanged)"):
        proc = await asyncio.to_thread(_run, [str(DOCKER_DIR / "build-image")], timeout_s=2400)
        image = proc.stdout.strip().splitlines()[-1]
        print(proc.stderr.strip(), flush=True)
    port = free_port()
    keys_dir = pki.init_keys(tmp_path / "keys", uav_ids=ids).out_dir  # each service mounts its own bundle
    project = ComposeProject(image=image, router_port=port, keys_dir=keys_dir)
    failed = True
    notes: list[str] = []
    try:
        with timings.phase("compose up"):
            await asyncio.to_thread(project.cmd, "up", "-d")
        async with GroundStation(swarm=SWARM, security=NetSecurity.secure(keys_dir, SWARM),
                                 connect=f"tls/127.0.0.1:{port}", open_timeout_s=30.0,
                                 reply_timeout_s=5.0) as gs:
            mon = Monitor(gs)
            with timings.phase("start-up: every UAV's state seen"):
                deadline = time.monotonic() + 90.0
                while sorted(await _fresh_states(gs, ids)) != ids or mon.sample(ids, FOLLOWERS) is None:
                    assert time.monotonic() < deadline, (
                        f"states from {await _fresh_states(gs, ids)} of {ids} after 90 s\n{project.logs()}")
                    await asyncio.sleep(0.2)
                assert gs.view.leader_id() == LEADER

            with timings.phase("converge after a 30 deg turn"):
                # the scenario's crossing obstacle was placed for its own scripted manoeuvres
                await gs.obstacle_remove("crosser")
                await gs.leader(heading_deg=30.0)
                w = await mon.until_converged("turn to 030", ids=ids, followers=FOLLOWERS, timeout_s=60.0,
                                              heading_deg=30.0)
                notes.append(f"turn: converged {w['converge_s']:.1f} s after the command, worst slot error "
                             f"{w['max_slot_err_m']:.2f} m, min separation {w['min_sep_m']:.2f} m")

            with timings.phase("network cut of uav3 (10 s) + rejoin"):
                net = project.network()
                uav3 = project.container("uav3")
                await _docker("network", "disconnect", net, uav3)
                cut_at = time.monotonic()
                await gs.leader(altitude_m=610.0)  # climb while uav3 is cut off
                while time.monotonic() - cut_at < 10.0:
                    assert sorted(await _fresh_states(gs, [LEADER, 2])) == [LEADER, 2], "others stopped"
                    await asyncio.sleep(0.2)
                assert 3 not in await _fresh_states(gs, [3], max_age_s=2.0), "uav3 still heard while cut off"
                cut_err = mon.sample(ids, FOLLOWERS)
                await _docker("network", "connect", "--alias", "uav3", net, uav3)
                w = await mon.until_converged("uav3 after the cut", ids=ids, followers=FOLLOWERS, timeout_s=60.0,
                                              alt_m=610.0, safe_regions=False)
                st3 = gs.view.uav(3).state
                assert st3 is not None and st3.role == "follower" and st3.leader_id == LEADER, st3
                notes.append(f"cut: uav3 altitude error at reconnect "
                             f"{cut_err.alt_err_m[3] if cut_err else float('nan'):.1f} m; back in slot "
                             f"{w['converge_s']:.1f} s after reconnecting; min separation {w['min_sep_m']:.2f} m, "
                             f"safe regions overlapping in {w['overlap_samples']} samples")

            with timings.phase("150 ms + 5 % loss on uav2, turn"):
                uav2 = project.container("uav2")
                await _docker("exec", "-d", uav2, "zenflock-impair", "--delay-ms", "150", "--loss", "0.05",
                              *IMPAIR_ARGS, "--seed", "5")
                try:
                    await asyncio.sleep(2.0)
                    lags = {u: _state_lag_s(gs, u) for u in ids}
                    await gs.leader(heading_deg=0.0)
                    w = await mon.until_converged("turn to 000 under delay/loss", ids=ids, followers=FOLLOWERS,
                                                  timeout_s=90.0, heading_deg=0.0, safe_regions=False)
                    lag2 = []
                    for _ in range(20):
                        lag = _state_lag_s(gs, 2)
                        if lag is not None:
                            lag2.append(lag)
                        await asyncio.sleep(0.05)
                    stat = json.loads((await _docker("exec", uav2, "zenflock-impair", "--status")).stdout)
                finally:
                    await _docker("exec", uav2, "zenflock-impair", "--stop", check=False)
                assert stat["running"] and stat["dropped"] > 0 and stat["delayed"] > 100, stat
                assert 0.14 <= stat["mean_hold_ms"] / 1000.0 <= 0.25, stat
                assert min(lag2) >= 0.14, f"uav2's states reach the host only {min(lag2):.3f} s late"
                notes.append(f"delay/loss: impair {stat['seen']} packets, {stat['dropped']} dropped, mean hold "
                             f"{stat['mean_hold_ms']:.0f} ms; uav2 state lag at the host {min(lag2) * 1000:.0f}-"
                             f"{max(lag2) * 1000:.0f} ms (others {lags}); converged after {w['converge_s']:.1f} s, "
                             f"worst slot error {w['max_slot_err_m']:.2f} m, min separation {w['min_sep_m']:.2f} m, "
                             f"safe regions overlapping in {w['overlap_samples']} samples")

            with timings.phase("docker kill uav3, others go on (10 s)"):
                await _docker("kill", project.container("uav3"))
                t0 = time.monotonic()
                while gs.view.uav(3).alive is not False:
                    assert time.monotonic() - t0 < 10.0, "uav3's liveliness never went"
                    await asyncio.sleep(0.1)
                notes.append(f"kill: uav3 seen gone after {time.monotonic() - t0:.2f} s")
                t0 = time.monotonic()
                worst = 0.0
                while time.monotonic() - t0 < 10.0:
                    assert sorted(await _fresh_states(gs, [LEADER, 2])) == [LEADER, 2], "the others stopped"
                    s = mon.sample([LEADER, 2], [2])
                    if s is not None:
                        worst = max(worst, s.slot_err_m[2])
                        # in slot while the formation climbs dh + 2 m over the lost airframe
                        assert s.slot_err_m[2] <= SLOT_TOL_M and abs(s.alt_err_m[2]) <= ALT_TOL_M, s
                        assert not s.overlap, s
                    await asyncio.sleep(0.1)
                assert gs.view.leader_id() == LEADER
                notes.append(f"kill: uav2 worst slot error afterwards {worst:.2f} m")
        failed = False
    finally:
        if failed:
            print(project.logs(60), flush=True)
        with timings.phase("compose down"):
            left = await asyncio.to_thread(project.down)
        with capsys.disabled():
            print(f"\n[docker e2e] project {project.name}, image {image}, compose {' '.join(project.compose)}")
            print("[docker e2e] timings:\n" + timings.table())
            for n in notes:
                print(f"[docker e2e] {n}")
        if not failed:
            assert not any(left.values()), f"left behind by compose down: {left}"
        elif any(left.values()):
            print(f"[docker e2e] LEFT BEHIND: {left}", file=sys.stderr)
