"""`zenflock up`: the main job. Starts a Zenoh router, the sim bridge, one agent process per
UAV, a recorder and the scenario's scripted ground-station commands as separate processes
on this machine, shows live progress, and leaves a report folder.

Frame: local ENU metres; times are the run's clock (sim time in lockstep, wall clock in
realtime). The report (DIR) holds `summary.json`, plots, `run.mcap`, the agents' tlogs and
reports, `truth.csv` and `obstacles.csv` from the bridge, `logs/*.log` (one per process),
`zenoh-client.json5` (the read-only ``observer`` identity: any Zenoh tool joins the run
with it) and `zenoh-gcs.json5` (the ground station, the only identity that commands); their
``//`` header says which key expressions work (``zenflock/<swarm>/**``, or wider:
``zenflock/**``, ``**``).

Secure by default: the swarm's keys are made on first use in DIR/keys (`zenflock keys
init`, idempotent: a later run keeps them); every Zenoh link is mutual TLS with the swarm's
access control at every node, every MAVLink link signed with DIR/keys/mavlink.key.
``--insecure`` (debugging) runs plain tcp/, unsigned, and says so.

Agents are forked from one fork server (`zenflock.forkserver`: the agent's modules imported
once, their pages shared between the agents) unless ``--no-fork-server`` or
``ZENFLOCK_FORK_SERVER=0``; `up` makes itself a child subreaper, so each forked agent is its
child (own session, the agent's command line, stdout, log and exit code, signals at its
pid), as an exec'd one is. If the server cannot start, the agents are exec'd; summary.json
`agent_launch` says which and why. ``--uavs N`` without a shipped scenario of N flies a
generated V of N (OUT/scenario.toml).

Scripted commands are real ground-station commands (Zenoh queries to the agents). So that a
lockstep run stays deterministic, each is sent ahead of its time with `effective_s` = its
`at_s`, and the agents execute it on the first tick at or after that time. A leader command
accepted for a later time is watched (`command_path.ScheduleWatch`): when the launcher's
ground station sees the UAV that accepted it lost before it is due, the same message (same
seq) is sent again to the same key, which the successor serves by then, every
RESEND_RETRY_S until a live UAV accepts it or its time has passed (then it is reported
lost); summary.json `commands[].resends` (`after_loss_of`, `lost_at_s`, `attempts`,
`accepted_by`, `accepted_at_s`, `reply`; times on the launcher's clock, the truth it has
seen), `lost` / `lost_reason`.

Faults: the scenario's ``[[fault]] kind = "agent_lost"`` and every ``--kill-agent K@T``
kill agent K's process with SIGKILL (its process group) once the run's clock, as the
launcher's ground-station node sees it in the bridge's truth, reaches T; it is never
restarted (a crashed companion computer), its airframe flies on under the bridge's
failsafe hold. `summary.json` lists each fault (`faults`), judges the formation around the
leader of the moment (`leaders`) and measures every lost airframe against the live UAVs
(`lost_airframes`); a planned kill's exit code (-9) is no failure of the run.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import csv
import dataclasses
import json
import logging
import math
import os
import signal
import socket
import sys
import time
from pathlib import Path
from typing import Any, get_args

import numpy as np

from onboard.core.horizontal import Avoidance
from zenflock import keys
from zenflock import messages as msgs
from zenflock.command_path import COMMAND_LEAD_S, ScheduleWatch, WatchedCommand, expected_repliers
from zenflock.config import FaultSpec, Scenario, load_scenario
from zenflock.errors import ConfigError, ZenflockError
from zenflock.forkserver import READY_PREFIX as FORKSERVER_READY
from zenflock.forkserver import (
    ForkedProcess,
    ForkRefusedError,
    ForkServerClient,
    command_room,
    set_child_subreaper,
)
from zenflock.jsonio import write_json
from zenflock.mav.ports import UAV_ID_MAX, PortPlan
from zenflock.net.zconfig import to_json5
from zenflock.security import pki
from zenflock.security import zenoh_secure as zs
from zenflock.security.runtime import NetSecurity, check_endpoints, default_router, insecure_warning

log = logging.getLogger("zenflock.up")

#: times `zenflock up` sends a scripted command nobody answered (same message, same seq)
SCRIPTED_ATTEMPTS = 2
#: attempts in all at a scripted cmd/formation or cmd/swarm command while a live UAV that
#: serves its key has not answered (`_until_every_receiver_answered`)
RECEIVER_ATTEMPTS = 10
#: wall seconds between resends of a scheduled leader command no live UAV accepted yet
#: (its holder lost: the successor's queryable may not be declared yet)
RESEND_RETRY_S = 0.02

SHIPPED_BY_COUNT = {3: "default", 5: "v5", 10: "v10"}
#: ``--uavs N`` not shipped: a V of N is generated; at least 3 (a V), at most the MAVLink ids.
UAVS_MIN = 3
#: Setting this environment variable to 0 (or passing --no-fork-server) launches every
#: agent as its own interpreter (exec), as before the fork server.
FORK_SERVER_ENV = "ZENFLOCK_FORK_SERVER"
#: What the fork server imports for the agents: the agent, and what an agent imports later
#: anyway (its executor, host name resolution; ZENFLOCK_FORKSERVER_REPORT=1 lists them).
AGENT_PRELOAD = ("onboard.agent", "concurrent.futures.thread", "encodings.idna", "importlib.resources.readers")


@dataclasses.dataclass
class Child:
    """A process of the run, its log file and the line it printed when ready."""

    name: str
    #: the process: started by exec, or forked by the fork server and adopted (same use)
    proc: asyncio.subprocess.Process | ForkedProcess
    log_path: Path
    ready_line: str = ""
    _pump: asyncio.Task[None] | None = None

    @property
    def running(self) -> bool:
        return self.proc.returncode is None


async def spawn(name: str, argv: list[str], *, logs: Path, ready_prefix: str | None, timeout_s: float,
                env: dict[str, str] | None = None, via: ForkServerClient | None = None,
                pass_fds: tuple[int, ...] = ()) -> Child:
    """Start a child process with stderr into logs/<name>.log and wait (bounded) for the
    stdout line starting with ready_prefix; the rest of stdout goes to the log too.

    `via`: fork it from that fork server (argv a ``python -m MODULE`` line it runs) instead
    of exec: the same session, stdout, stderr, environment and command line, a child of
    this process all the same."""
    log_path = logs / f"{name}.log"
    fh = log_path.open("ab")
    full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
    proc: asyncio.subprocess.Process | ForkedProcess
    try:
        if via is not None:
            proc = await via.start(argv, env=full_env, stderr_fd=fh.fileno())
        else:
            proc = await asyncio.create_subprocess_exec(*argv, stdout=asyncio.subprocess.PIPE, stderr=fh,
                                                        env=full_env, start_new_session=True, pass_fds=pass_fds)
    finally:
        fh.close()
    child = Child(name=name, proc=proc, log_path=log_path)
    assert proc.stdout is not None

    async def pump_rest() -> None:
        assert proc.stdout is not None
        with log_path.open("ab") as out:
            while True:
                line = await proc.stdout.readline()
                if not line:
                    return
                out.write(line)
                out.flush()

    if ready_prefix is not None:
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                await stop_child(child)
                raise ZenflockError(f"{name} did not become ready within {timeout_s:.0f} s (see {log_path})")
            try:
                line = await asyncio.wait_for(proc.stdout.readline(), timeout=remaining)
            except TimeoutError:
                continue
            if not line:
                await proc.wait()
                raise ZenflockError(f"{name} exited with code {proc.returncode} before it was ready (see {log_path})")
            text = line.decode("utf-8", "replace").strip()
            with log_path.open("a") as out:
                out.write(text + "\n")
            if text.startswith(ready_prefix):
                child.ready_line = text
                break
    child._pump = asyncio.create_task(pump_rest())
    return child


async def stop_child(child: Child, *, sig: int = signal.SIGINT, grace_s: float = 5.0) -> int | None:
    """Ask a child to stop (SIGINT), then SIGKILL after grace_s; returns its exit code."""
    if child.running:
        with contextlib.suppress(ProcessLookupError):
            child.proc.send_signal(sig)
        try:
            await asyncio.wait_for(child.proc.wait(), timeout=grace_s)
        except TimeoutError:
            log.warning("%s did not stop in %.0f s: killing it", child.name, grace_s)
            with contextlib.suppress(ProcessLookupError):
                os.killpg(child.proc.pid, signal.SIGKILL)
            await child.proc.wait()
    if child._pump is not None:
        with contextlib.suppress(Exception):
            await asyncio.wait_for(child._pump, timeout=2.0)
    return child.proc.returncode


async def start_fork_server(*, logs: Path, preload: tuple[str, ...], cmdline_room: int = 4096,
                            entries: dict[str, str] | None = None, timeout_s: float = 60.0,
                            env: dict[str, str] | None = None) -> tuple[Child, ForkServerClient]:
    """`python -m zenflock.forkserver` (logs/forkserver.log) importing `preload`, ready;
    the child and the client that asks it for processes (`spawn(..., via=client)`). The
    caller must be a child subreaper (`set_child_subreaper`) to adopt what it forks."""
    ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    try:
        argv = [sys.executable, "-m", "zenflock.forkserver", "--fd", str(theirs.fileno()),
                *(a for m in preload for a in ("--preload", m)), "--cmdline-room", "." * cmdline_room]
        server = await spawn("forkserver", argv, logs=logs, ready_prefix=FORKSERVER_READY, timeout_s=timeout_s,
                             pass_fds=(theirs.fileno(),), env=env)
    except BaseException:
        ours.close()
        raise
    finally:
        theirs.close()
    return server, ForkServerClient(ours, server_pid=server.proc.pid, entries=entries)


async def stop_fork_server(server: Child, client: ForkServerClient | None, *, grace_s: float = 5.0) -> int | None:
    """Close the server's socket (at EOF it ends, exit 0), then `stop_child` if it has not
    ended within grace_s; its exit code."""
    if client is not None:
        client.close()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(server.proc.wait(), timeout=grace_s)
    return await stop_child(server, grace_s=grace_s)


def endpoint_port_free(endpoint: str) -> bool:
    """Whether the host:port of a tcp/ or tls/ endpoint can be bound here."""
    try:
        host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host, int(port)))
        return True
    except (OSError, ValueError, IndexError):
        return False


def client_config_header(identity: str, swarm: str, *, secure: bool) -> str:
    """The ``//`` comment at the top of a generated client config (`zenoh-client.json5`,
    `zenoh-gcs.json5`): who it is and which key expressions a Zenoh tool can use with it
    (from `zenoh_secure.grants`)."""
    who = {pki.OBSERVER: "read-only: reads everything, writes and commands nothing",
           pki.GCS: "the ground station, the only identity that may command"}[identity]
    lines = [f"zenflock up: Zenoh client config for swarm {swarm!r} as '{identity}' ({who})."]
    if secure:
        g = zs.grants(identity, swarm)
        reads = " and ".join(g.subscribe)
        lines += [
            "Mutual TLS to the run's router; the swarm's access control is in this file and at every node.",
            f"Subscribers and liveliness subscribers work on {reads},",
            f"and on any wider key expression (e.g. {keys.ROOT}/**, {keys.ROOT}/*/**, **), which receive",
            f"the samples and tokens under {reads} and nothing else.",
            f"Queries (get) allowed on: {', '.join(g.query)}.",
        ]
    else:
        lines += ["INSECURE (--insecure): plain tcp/, no access control: any key expression works, e.g. "
                  f"{keys.ROOT}/{swarm}/** or {keys.ROOT}/**."]
    return "".join(f"// {line}\n" for line in lines)


@dataclasses.dataclass(frozen=True)
class UpOptions:
    scenario: Scenario
    scenario_arg: str
    clock: str
    duration_s: float
    out: Path
    router: str
    port_offset: int
    seed: int | None
    lockstep_timeout_s: float
    quiet: bool
    extra_agent_args: tuple[str, ...] = ()
    #: link impairment spec (zenflock.netem.spec): relays of a link shaper on every link
    net: str | None = None
    #: secure (the default): Zenoh mutual TLS + access control and signed MAVLink, with the
    #: swarm's keys in out/keys; False = --insecure
    secure: bool = True
    #: the faults of scenario.faults that came from --kill-agent (the rest are the file's)
    cli_faults: tuple[FaultSpec, ...] = ()
    #: fork the agents from one preloaded fork server (zenflock.forkserver) when it works;
    #: False = every agent its own interpreter (--no-fork-server)
    fork_server: bool = True
    #: every agent's avoidance law (``--avoidance``, `onboard.core.horizontal.Avoidance`):
    #: "off" flies without any avoidance (no APF, no deconfliction between groups)
    avoidance: str = "composite"


class Run:
    """One `zenflock up` run: its processes, progress and report."""

    def __init__(self, opts: UpOptions) -> None:
        self.o = opts
        self.children: dict[str, Child] = {}
        self.logs = opts.out / "logs"
        self.commands_sent: list[dict[str, Any]] = []
        #: the scheduled leader commands and who holds them; resent when the holder is lost
        self.watch = ScheduleWatch()
        self._command_entries: dict[int, dict[str, Any]] = {}  # seq -> its commands_sent entry
        self._resending: dict[int, asyncio.Task[None]] = {}  # seq -> its resend task, while it runs
        self.t_run = -math.inf  # the run's clock as the launcher last saw it (s)
        self._last_plain = -math.inf
        self.net: Any = None  # zenflock.netem.runplan.RunNetPlan of a --net run
        self.security = NetSecurity.insecure(opts.scenario.swarm)  # set in start()
        #: summary.json `faults`: one entry per scenario/--kill-agent fault, applied or not
        self.faults_applied: list[dict[str, Any]] = []
        #: names of the children killed on purpose (their exit code is no failure)
        self.planned_kills: set[str] = set()
        #: (run time, leader) whenever the ground-station view's leader changed (fallback
        #: of `leader_timeline` when run.mcap has no agent states)
        self.leader_seen: list[tuple[float, int]] = []
        #: the fork server of the agents (not one of `children`: no process of the run's summary)
        self.forkserver: Child | None = None
        self.forkserver_client: ForkServerClient | None = None
        self._subreaper_before: bool | None = None
        self._forking: asyncio.Task[None] | None = None
        #: summary.json `agent_launch`: how the agents were started
        self.agent_launch: dict[str, Any] = {"mode": "exec", "reason": "fork server off (--no-fork-server or ZENFLOCK_FORK_SERVER=0)"}

    def _py(self, module: str, *args: str) -> list[str]:
        return [sys.executable, "-m", module, *args]

    def security_args(self) -> list[str]:
        """``--keys DIR`` of a secure run, ``--insecure`` otherwise (every child gets it)."""
        return ["--keys", str(self.security.keys_dir)] if self.security.is_secure else ["--insecure"]

    def router_argv(self) -> list[str]:
        """The router's command line (also to start it again on the same endpoint)."""
        return self._py("zenflock.net.router", "--listen", self.o.router, "--swarm", self.o.scenario.swarm,
                        *self.security_args(), "--report", str(self.o.out / "router.json"))

    async def start(self) -> None:
        o, sc = self.o, self.o.scenario
        o.out.mkdir(parents=True, exist_ok=True)
        self.logs.mkdir(exist_ok=True)
        if not endpoint_port_free(o.router):
            raise ConfigError("--router", f"{o.router} is in use (another run?); pick another with --router")
        if o.net:
            from zenflock.netem.runplan import RunNetPlan
            from zenflock.netem.spec import parse_spec

            self.net = RunNetPlan.create(parse_spec(o.net), uav_ids=tuple(sc.uav_ids), port_offset=o.port_offset,
                                         router=o.router, seed=o.seed or 0)
        if o.secure:
            keys_dir = o.out / "keys"
            report = pki.init_keys(keys_dir, uav_ids=sc.uav_ids)
            self.security = NetSecurity.secure(keys_dir, sc.swarm)
            made = f"made {len(report.created)} certificates" if report.created else "kept"
            self._say(f"secure: mutual TLS + access control, signed MAVLink; keys in {keys_dir} ({made})")
            self._say(f"GCS: mavproxy.py --master=udpin:127.0.0.1:{PortPlan(port_offset=o.port_offset).gcs_stream_port} "
                      f"--target-system 1, then `signing key $(cat {keys_dir / pki.GCS_PASSPHRASE})` and "
                      "`set allow_unsigned 0` (the GCS link is signed)")
        else:
            self.security = NetSecurity.insecure(sc.swarm)
            msg = insecure_warning("zenflock up") + " MAVLink links are unsigned."
            log.warning(msg)
            self._say(msg)
        security = self.security_args()
        ground_ep = self.net.client_endpoint() if self.net else o.router
        client_json, gcs_json = o.out / "zenoh-client.json5", o.out / "zenoh-gcs.json5"
        for path, identity in ((client_json, pki.OBSERVER), (gcs_json, pki.GCS)):
            settings = self.security.client(identity, connect=[ground_ep])
            path.write_text(client_config_header(identity, sc.swarm, secure=self.security.is_secure)
                            + to_json5(settings), encoding="utf-8")
        self.client_json, self.gcs_json = client_json.resolve(), gcs_json.resolve()
        scen_arg = o.scenario_arg
        agent_common = ["--scenario", scen_arg, "--swarm", sc.swarm, "--clock", o.clock, "--router", o.router,
                        "--port-offset", str(o.port_offset), "--lockstep-timeout", str(o.lockstep_timeout_s),
                        "--out", str(o.out), "--avoidance", o.avoidance, *security, *o.extra_agent_args]
        agent_argvs = {u: self._py("onboard", "--uav", str(u), *agent_common,
                                   *(self.net.agent_args(u) if self.net else ())) for u in sc.uav_ids}
        # the fork server imports the agent's modules while the others start
        forking = asyncio.create_task(self._start_fork_server(list(agent_argvs.values()))) if o.fork_server else None
        self._forking = forking
        self._say(f"router {o.router}")
        try:
            self.children["router"] = await spawn("router", self.router_argv(), logs=self.logs,
                                                  ready_prefix="ROUTER READY", timeout_s=20)
        except BaseException:
            if forking is not None:
                await asyncio.gather(forking, return_exceptions=True)
            raise
        if self.net is not None:
            self._say(f"link shaper: {o.net}")
            shaper = await spawn("shaper", self._py("zenflock.netem.shaper", *self.net.shaper_args(o.out)),
                                 logs=self.logs, ready_prefix="SHAPER READY", timeout_s=20)
            self.children["shaper"] = shaper
            self.net.control_port = self.net.control_port_from(shaper.ready_line)
        # the bridge waits longer than an agent waits for its neighbours, so one silent agent
        # makes only its own tick late, not every UAV's
        common = ["--scenario", scen_arg, "--swarm", sc.swarm, "--clock", o.clock, "--router", o.router,
                  "--port-offset", str(o.port_offset), "--lockstep-timeout", str(o.lockstep_timeout_s + 1.0),
                  *security]
        self.children["recorder"] = await spawn(
            "recorder", self._py("ground_station", "--config", str(self.client_json), "--swarm", sc.swarm,
                                 "record", "--out", str(o.out / "run.mcap")),
            logs=self.logs, ready_prefix=None, timeout_s=20)
        bridge_args = [*common, "--duration", str(o.duration_s), "--out", str(o.out), "--exit-at-end"]
        if o.clock == "lockstep":  # the fault's tick waits for the kill: every run loses it on that tick
            bridge_args += [a for f in sc.faults for a in ("--await-loss", f"{f.uav}@{f.at_s!r}")]
        if o.seed is not None:
            bridge_args += ["--seed", str(o.seed)]
        self._say("bridge")
        self.children["bridge"] = await spawn("bridge", self._py("sim_bridge", *bridge_args), logs=self.logs,
                                              ready_prefix="BRIDGE READY", timeout_s=30)
        if forking is not None:
            await forking
        how = (f"forked from fork server pid {self.forkserver.proc.pid}" if self.forkserver_client is not None
               and self.forkserver is not None else "exec")
        self._say(f"{len(sc.uav_ids)} agents ({how}): {', '.join(str(u) for u in sc.uav_ids)}")
        starts = [self._spawn_agent(u, argv) for u, argv in agent_argvs.items()]
        for u, child in zip(sc.uav_ids, await asyncio.gather(*starts), strict=True):
            self.children[f"agent{u}"] = child

    async def _start_fork_server(self, agent_argvs: list[list[str]]) -> None:
        """Start the agents' fork server (zenflock.forkserver) and wait for it; on any
        failure the agents are exec'd as before, and `agent_launch` says why."""
        prev = set_child_subreaper(True)
        if prev is None:
            self.agent_launch = {"mode": "exec", "reason": "this process cannot be a child subreaper (prctl)"}
            log.warning("fork server not used: %s", self.agent_launch["reason"])
            return
        self._subreaper_before = prev
        try:
            self.forkserver, self.forkserver_client = await start_fork_server(
                logs=self.logs, preload=AGENT_PRELOAD, cmdline_room=command_room(agent_argvs))
        except (ZenflockError, OSError) as e:
            self.agent_launch = {"mode": "exec", "reason": f"fork server did not start: {e}"}
            log.warning("fork server not used (agents exec'd): %s", e)
            self._say(f"fork server not used (agents exec'd): {e}")
            return
        self.agent_launch = {"mode": "fork server", "server_pid": self.forkserver.proc.pid,
                             "ready": self.forkserver.ready_line, "exec_fallbacks": {}}

    async def _spawn_agent(self, uav: int, argv: list[str]) -> Child:
        """Agent `uav`: forked by the fork server if there is one, exec'd otherwise (also
        when the server refuses this request: the refusal is logged and in `agent_launch`)."""
        kw: dict[str, Any] = {"logs": self.logs, "ready_prefix": "AGENT READY", "timeout_s": 60}
        via = self.forkserver_client
        if via is not None and self.forkserver is not None and self.forkserver.running:
            try:
                return await spawn(f"agent{uav}", argv, via=via, **kw)
            except ForkRefusedError as e:
                log.warning("agent %d exec'd: %s", uav, e)
                self.agent_launch.setdefault("exec_fallbacks", {})[str(uav)] = str(e)
        return await spawn(f"agent{uav}", argv, **kw)

    def _say(self, text: str) -> None:
        if not self.o.quiet:
            print(f"[up] {text}", file=sys.stderr, flush=True)

    async def fly(self) -> None:
        """Send the scripted commands on time and show progress until the bridge ends."""
        from ground_station.client import GroundStation

        sc = self.o.scenario
        pending = sorted(sc.commands, key=lambda c: c.at_s)
        faults = sorted(sc.faults, key=lambda f: (f.at_s, f.uav))
        bridge = self.children["bridge"]
        t_wall0 = time.monotonic()
        t0_stamp: float | None = None
        t_run = -math.inf
        last_print = 0.0
        sending: list[asyncio.Task[None]] = []
        async with GroundStation(swarm=sc.swarm, config_file=self.gcs_json, watch=True,
                                 reply_timeout_s=3.0) as gs:
            gs.on_uav_lost(lambda uid: self._on_uav_lost(gs, uid))
            while bridge.running:
                # poll faster in the last second of run time before a fault (the kill is
                # late by at most the truth period, 50 ms, plus one poll)
                poll_s = 0.002 if faults and t_run >= faults[0].at_s - 1.0 else 0.05
                try:
                    await asyncio.wait_for(bridge.proc.wait(), timeout=poll_s)
                except TimeoutError:
                    pass
                truths = [u.truth for u in gs.view.uavs.values() if getattr(u, "truth", None) is not None]
                stamps = [t.stamp_s for t in truths]
                if not stamps:
                    continue
                if t0_stamp is None:
                    t0_stamp = 0.0 if self.o.clock == "lockstep" else min(stamps)
                t_run = max(stamps) - t0_stamp
                self.t_run = t_run
                while faults and t_run >= faults[0].at_s:
                    await self._apply_fault(faults.pop(0), t_run)
                lead = gs.view.leader_id()
                if lead is not None and (not self.leader_seen or self.leader_seen[-1][1] != lead):
                    self.leader_seen.append((t_run, int(lead)))
                while pending and t_run >= pending[0].at_s - COMMAND_LEAD_S:
                    c = pending.pop(0)
                    # in the background: a query waits for its replies (up to the reply
                    # timeout), and the loop must keep the clock for the faults meanwhile
                    sending.append(asyncio.create_task(self._send(gs, c, t0_stamp)))
                now = time.monotonic()
                if now - last_print >= 1.0:
                    last_print = now
                    self._progress(gs, t_run, now - t_wall0)
            if sending:
                await asyncio.gather(*sending, return_exceptions=True)
                self.commands_sent.sort(key=lambda e: e["at_s"])
            still = list(self._resending.values())
            for task in still:
                task.cancel()
            await asyncio.gather(*still, return_exceptions=True)
            for w in self.watch.waiting(now_s=t_run):  # still resending when the run ended
                self._command_entries[w.seq]["resend_state"] = "run ended before a live UAV accepted it"
            for c in pending:
                self.commands_sent.append({"at_s": c.at_s, "kind": c.kind, "sent": False,
                                           "reason": "run ended before it was due"})
            for f in faults:
                self.faults_applied.append({**self._fault_entry(f), "reason": "run ended before it was due"})
        if not self.o.quiet and sys.stderr.isatty():
            print(file=sys.stderr)

    def _fault_entry(self, f: FaultSpec) -> dict[str, Any]:
        return {"kind": f.kind, "uav": f.uav, "at_s": f.at_s,
                "source": "--kill-agent" if f in self.o.cli_faults else "scenario",
                "killed_at_s": None, "pid": None, "exit_code": None}

    async def _apply_fault(self, f: FaultSpec, t_run: float) -> None:
        """Fault "agent_lost": SIGKILL to agent f.uav's process group at run time t_run
        (>= f.at_s), never restarted; recorded in `faults_applied`."""
        entry = self._fault_entry(f)
        name = f"agent{f.uav}"
        child = self.children.get(name)
        if child is None or not child.running:
            code = None if child is None else child.proc.returncode
            entry["reason"] = f"agent {f.uav} was not running (exit code {code})"
            self.faults_applied.append(entry)
            log.warning("fault agent_lost at %.1f s: %s", f.at_s, entry["reason"])
            return
        pid = child.proc.pid
        self.planned_kills.add(name)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(pid, signal.SIGKILL)  # its own session (spawn): pgid = pid
        entry.update(killed_at_s=t_run, pid=pid, killed_wall_s=time.time())
        try:
            await asyncio.wait_for(child.proc.wait(), timeout=5.0)
        except TimeoutError:
            log.warning("agent %d (pid %d) still there 5 s after SIGKILL", f.uav, pid)
        entry["exit_code"] = child.proc.returncode
        self.faults_applied.append(entry)
        text = f"t={t_run:.1f} s: fault agent_lost: killed agent {f.uav} (SIGKILL)"
        if self.o.quiet:
            log.warning(text)
        else:
            self._say(text)

    async def _send(self, gs: Any, c: Any, t0_stamp: float) -> None:
        """Send one scripted command; a query nobody answered (no reply, or only zenoh's
        "Timeout" error reply: seen once at a loaded start) is sent again, the same message
        with the same seq, up to SCRIPTED_ATTEMPTS times: a receiver that did get it answers
        a repeated seq with its first reply and does not execute it again."""
        from ground_station.client import AgentRejectedError, NoReplyError

        # stamped once: every attempt is the same message with the same seq
        msg = gs.stamped(msgs.replace(c.message, effective_s=t0_stamp + c.at_s))  # every scripted kind carries it
        entry: dict[str, Any] = {"at_s": c.at_s, "kind": c.kind, "sent": True, **({"to": c.to} if c.to else {})}
        for attempt in range(1, SCRIPTED_ATTEMPTS + 1):
            try:
                replies = await gs.send(msg, check=True, formation=c.to, restamp=False)
                entry["replies"] = [getattr(r, "reason", str(r)) for r in replies]
                entry["replied_by"] = sorted(u for r in replies if (u := getattr(r, "uav_id", None)) is not None)
                entry["accepted"] = True
                entry.pop("reason", None)
                if c.kind == "leader":
                    self._watch_accepted(gs, msg, c, entry)
                elif c.kind in ("formation", "swarm"):  # every receiver answers (sim: the bridge)
                    await self._until_every_receiver_answered(gs, msg, c, entry, replies)
                break
            except ZenflockError as e:
                entry["accepted"] = False
                entry["reason"] = str(e)
                # nobody answered, or some receiver's answer was lost (zenoh's Timeout error
                # reply beside the others' answers: seen under load, the command executed)
                unanswered = isinstance(e, NoReplyError) or (
                    isinstance(e, AgentRejectedError) and e.replies
                    and any(isinstance(r, str) and r == "error reply: Timeout" for r in e.replies)
                    and all((isinstance(r, str) and r == "error reply: Timeout") or getattr(r, "accepted", False)
                            for r in e.replies))
                if not unanswered or attempt == SCRIPTED_ATTEMPTS:
                    log.warning("scripted %s command at %.1f s: %s", c.kind, c.at_s, e)
                    break
                entry["attempts"] = attempt + 1
                log.warning("scripted %s command at %.1f s: %s; sending it again (same seq)", c.kind, c.at_s, e)
        self.commands_sent.append(entry)
        self._say(f"t={c.at_s:.1f} s: {c.kind} command -> {entry.get('replies', entry.get('reason'))}")

    async def _until_every_receiver_answered(self, gs: Any, msg: Any, c: Any, entry: dict[str, Any],
                                             first: list[Any]) -> None:
        """A scripted command every receiver answers for itself (cmd/formation, cmd/swarm)
        was accepted: sent again (same seq; `GroundStation.send_until_answered`) while a
        running agent that serves its key (`command_path.expected_repliers`) has not
        answered, at most RECEIVER_ATTEMPTS times in all and only before it is due (run
        clock): a UAV that misses a split would fly the old formations. The resends are in
        its summary entry (`attempts`, `resent_for`), who stayed silent in `missing`, warned."""
        got = await gs.send_until_answered(
            msg, first, formation=c.to, attempts=RECEIVER_ATTEMPTS, retry_s=RESEND_RETRY_S,
            expected=lambda: expected_repliers(c.kind, c.to, self._live_agents(gs), gs.formation_of),
            keep_on=lambda: self.t_run < c.at_s)
        if got.attempts > 1:
            entry["attempts"] = got.attempts
            entry["resent_for"] = got.resent_for
            later = [r for u, r in sorted(got.replies.items()) if u not in entry["replied_by"]]
            entry["replies"] += [r.reason for r in later]
            entry["replied_by"] = sorted(got.replies)
            refused = [r for r in later if not r.accepted]
            if refused:
                entry["accepted"] = False
                entry["reason"] = "; ".join(f"uav {r.uav_id}: {r.reason}" for r in refused)
        if got.missing:
            entry["missing"] = got.missing
            log.warning("scripted %s command at %.1f s: no reply from running agent(s) %s after %d attempt(s)",
                        c.kind, c.at_s, got.missing, got.attempts)
            self._say(f"t={c.at_s:.1f} s: {c.kind} command: NO REPLY from UAV(s) {got.missing}")

    def _live_agents(self, gs: Any) -> list[int]:
        """The UAVs whose agent process runs and whose liveliness the ground station has
        not seen end (one never seen yet counts: its token may still be on its way)."""
        out = []
        for u in self.o.scenario.uav_ids:
            child = self.children.get(f"agent{u}")
            v = gs.view.uavs.get(u)
            if child is not None and child.running and (v is None or v.alive is not False):
                out.append(u)
        return out

    # ------------------------------------------------------------------ scheduled leader commands
    def _watch_accepted(self, gs: Any, msg: Any, c: Any, entry: dict[str, Any]) -> None:
        """A scripted leader command was accepted for c.at_s: watched (`ScheduleWatch`), its
        resends listed in its summary entry (`resends`)."""
        w = self.watch.accepted(msg.seq, effective_s=c.at_s, now_s=self.t_run, by=entry["replied_by"], message=msg,
                                to=c.to)
        if w is None:
            return
        self._command_entries[w.seq] = entry
        if w.resends:  # its holder was lost while the reply was on its way
            self._start_resend(gs, w)

    def _on_uav_lost(self, gs: Any, uav_id: int) -> None:
        """The ground station saw UAV uav_id's liveliness end (a fault of the run or not):
        every leader command it alone held for later is resent (on the event loop: a task)."""
        for w in self.watch.on_lost(uav_id, now_s=self.t_run):
            log.warning("UAV %d lost at %.2f s holding the leader command for t = %.2f s (seq %d): resending it",
                        uav_id, self.t_run, w.effective_s, w.seq)
            self._start_resend(gs, w)

    def _start_resend(self, gs: Any, w: WatchedCommand) -> None:
        self._command_entries[w.seq]["resends"] = w.resends  # filled in place as resends go out
        if w.seq not in self._resending:
            self._resending[w.seq] = asyncio.get_running_loop().create_task(self._resend(gs, w))

    async def _resend(self, gs: Any, w: WatchedCommand) -> None:
        """Resend `w` (the same message, same seq, to the same key) until a live UAV accepts
        it or its time has passed; then it is reported lost, never silently."""
        try:
            while w.effective_s >= self.t_run - 1e-9:
                try:
                    replies = await gs.send(w.message, check=False, formation=w.to, restamp=False)
                    by = [r.uav_id for r in replies if r.accepted]
                    said = "; ".join(f"uav {r.uav_id}: {r.reason}" for r in replies) or "no reply"
                except ZenflockError as e:
                    by, said = [], str(e)
                self.watch.resent(w.seq, now_s=self.t_run, by=by, reply=said)
                if w.holders:
                    rec = w.resends[-1]
                    self._say(f"t={self.t_run:.1f} s: leader command for t={w.effective_s:.1f} s resent after the "
                              f"loss of UAV {rec['after_loss_of']}: accepted by UAV {rec['accepted_by']}")
                    return
                await asyncio.sleep(RESEND_RETRY_S)
        finally:
            self._resending.pop(w.seq, None)
        for lost in self.watch.expire(now_s=self.t_run):
            entry = self._command_entries.get(lost.seq, {})
            entry["lost"] = True
            entry["lost_reason"] = (f"UAV {lost.resends[-1]['after_loss_of']} held it and was lost at "
                                    f"{lost.resends[-1]['lost_at_s']:.2f} s; no live UAV accepted it before "
                                    f"t = {lost.effective_s:.2f} s")
            log.warning("scripted leader command for t = %.2f s (seq %d) lost: %s", lost.effective_s, lost.seq,
                        entry["lost_reason"])
            self._say(f"leader command for t={lost.effective_s:.1f} s LOST: {entry['lost_reason']}")

    def _progress(self, gs: Any, t_run: float, wall_s: float) -> None:
        if self.o.quiet:
            return
        truths = {u: v.truth for u, v in gs.view.uavs.items() if getattr(v, "truth", None) is not None}
        pts = np.array([(t.x_m, t.y_m, t.h_m) for t in truths.values()]) if truths else np.zeros((0, 3))
        dmin = math.inf
        for i in range(len(pts)):
            for j in range(i + 1, len(pts)):
                dmin = min(dmin, float(np.linalg.norm(pts[i] - pts[j])))
        lead = gs.view.leader_id()
        alive = len(gs.view.alive_ids())
        rtf = t_run / wall_s if wall_s > 0 else 0.0
        alt = np.mean(pts[:, 2]) if len(pts) else math.nan
        line = (f"[up] t = {t_run:6.1f} / {self.o.duration_s:.0f} s  x{rtf:4.1f}  alive {alive}  leader {lead}  "
                f"min sep {dmin:6.2f} m  mean alt {alt:7.1f} m")
        if sys.stderr.isatty():
            print("\r" + line, end=" ", file=sys.stderr, flush=True)
        elif wall_s - self._last_plain >= 5.0:
            self._last_plain = wall_s
            print(line, file=sys.stderr, flush=True)

    async def stop(self) -> dict[str, int | None]:
        codes: dict[str, int | None] = {}
        agents = [n for n in self.children if n.startswith("agent")]
        results = await asyncio.gather(*(stop_child(self.children[n]) for n in agents))
        codes.update(dict(zip(agents, results, strict=True)))
        if self._forking is not None:  # a start that failed while the server was starting
            await asyncio.gather(self._forking, return_exceptions=True)
        if self.forkserver is not None:
            self.agent_launch["server_exit_code"] = await stop_fork_server(self.forkserver, self.forkserver_client)
        if self._subreaper_before is not None:
            set_child_subreaper(self._subreaper_before)
            self._subreaper_before = None
        for name in ("bridge", "recorder", "router", "shaper"):
            if name in self.children:
                codes[name] = await stop_child(self.children[name])
        return codes


def first_stamp(path: Path) -> float:
    """The first t_s of a truth.csv when it is a wall-clock stamp (realtime), else 0."""
    with path.open() as f:
        for r in csv.DictReader(f):
            t = float(r["t_s"])
            return t if t > 1e6 else 0.0
    return 0.0


def read_truth_csv(path: Path) -> tuple[np.ndarray, list[int], np.ndarray, np.ndarray]:
    """truth.csv (long format) -> t (T,), ids, pos (T, N, 3), vel (T, N, 3)."""
    rows: dict[float, dict[int, tuple[float, ...]]] = {}
    with path.open() as f:
        for r in csv.DictReader(f):
            t = round(float(r["t_s"]), 6)
            rows.setdefault(t, {})[int(r["uav_id"])] = (
                float(r["x_m"]), float(r["y_m"]), float(r["h_m"]),
                float(r["vx_mps"]), float(r["vy_mps"]), float(r["vh_mps"]))
    ids = sorted({u for per in rows.values() for u in per})
    ts = sorted(t for t, per in rows.items() if len(per) == len(ids))
    t_first = ts[0] if ts else 0.0
    pos = np.array([[rows[t][u][:3] for u in ids] for t in ts]).reshape(len(ts), len(ids), 3)
    vel = np.array([[rows[t][u][3:] for u in ids] for t in ts]).reshape(len(ts), len(ids), 3)
    # realtime stamps are the wall clock: report run time since the first sample
    return np.array(ts) - (t_first if t_first > 1e6 else 0.0), ids, pos, vel


def read_obstacles_csv(path: Path, ts: np.ndarray, *, t0: float = 0.0) -> dict[str, list[Any]]:
    from onboard.core.types import Obstacle

    by_oid: dict[str, dict[float, Obstacle]] = {}
    if not path.exists():
        return {}
    with path.open() as f:
        for r in csv.DictReader(f):
            t = round(float(r["t_s"]) - t0, 6)
            by_oid.setdefault(r["oid"], {})[t] = Obstacle(
                oid=r["oid"], x_m=float(r["x_m"]), y_m=float(r["y_m"]), radius_m=float(r["radius_m"]),
                base_m=float(r["base_m"]), height_m=float(r["height_m"]), stamp_s=t)
    out: dict[str, list[Any]] = {}
    for oid, per in by_oid.items():
        keys_sorted = np.array(sorted(per))
        series: list[Any] = []
        for t in ts:
            k = np.searchsorted(keys_sorted, t + 1e-6) - 1
            if k >= 0 and abs(keys_sorted[k] - t) < 0.3:
                series.append(per[float(keys_sorted[k])])
            else:
                series.append(None)
        out[oid] = series
    return out


def leader_claims_from_recording(path: Path, *, t0: float = 0.0) -> dict[int, list[tuple[float, int]]]:
    """Every agent's (run time, leader it follows) from the states recorded in run.mcap
    (`State.leader_id`; its own id when `role` is "leader"), sorted by stamp; run time =
    stamp_s - t0 (t0 = the first truth stamp of a realtime run, 0 in lockstep). {} when
    there is no recording or it holds no states. An invalid state (`valid` false) claims
    nothing: it is what a stopping agent sends last, stamped with its last tick, after it
    may have seen its leader stop first (a succession that never flew)."""
    from ground_station.recorder import RecordingError, iter_mcap
    from zenflock.messages import State

    out: dict[int, list[tuple[float, int]]] = {}
    if not path.exists():
        return out
    try:
        for rec in iter_mcap(path):
            if rec.schema != State.SCHEMA:
                continue
            try:
                obj = json.loads(rec.data)
                if obj.get("valid") is False:
                    continue
                uid, stamp = int(obj["uav_id"]), float(obj["stamp_s"])
                lead = obj.get("leader_id")
                lead = uid if obj.get("role") == "leader" else (None if lead is None else int(lead))
            except (ValueError, TypeError, KeyError):
                continue
            if lead is not None and math.isfinite(stamp):
                out.setdefault(uid, []).append((stamp - t0, lead))
    except RecordingError as e:
        log.warning("leaders: %s", e)
    for per in out.values():
        per.sort()
    return out


def leader_timeline(claims: dict[int, list[tuple[float, int]]], *, lost_at_s: dict[int, float],
                    initial: int) -> list[tuple[float, int]]:
    """Who led when, [(from_s, leader)], from the agents' own claims (see
    `leader_claims_from_recording`): at any time, the leader most of the live agents name
    in their latest state (a tie: the one the lowest such agent names), an agent lost from
    its loss on; `initial` (the scenario's leader) from 0 until a claim says otherwise.

    Why the states and not the other sources: every agent publishes one at every tick (or
    state period), stamped on the run's clock and naming the leader it follows, so a
    recorder that misses a few samples moves a change by a tick at most, and a change
    counts once the live agents agree (the harness's leader of the moment). A leader
    announcement (uav/<id>/leader) is one message per change, lost with its sample; the
    launcher's own ground-station view is polled (50 ms) and stamped with the truth it has
    seen, late by up to one truth period plus a poll."""
    changes: dict[int, list[tuple[float, int]]] = {}
    for uid, per in claims.items():
        ch: list[tuple[float, int]] = []
        for t, lead in per:
            if not ch or ch[-1][1] != lead:
                ch.append((t, lead))
        changes[uid] = ch
    times = sorted({t for ch in changes.values() for t, _ in ch} | set(lost_at_s.values()))
    out: list[tuple[float, int]] = [(0.0, initial)]
    for t in times:
        current: dict[int, int] = {}
        for uid, ch in changes.items():
            if t >= lost_at_s.get(uid, math.inf) - 1e-9:
                continue
            k = int(np.searchsorted([c[0] for c in ch], t + 1e-9, side="right")) - 1
            if k >= 0:
                current[uid] = ch[k][1]
        if not current:
            continue
        votes: dict[int, int] = {}
        for lead in current.values():
            votes[lead] = votes.get(lead, 0) + 1
        best = max(votes.values())
        lead = next(current[u] for u in sorted(current) if votes[current[u]] == best)
        if lead != out[-1][1]:
            out.append((max(t, 0.0), lead))
    return out


def leader_at(timeline: list[tuple[float, int]], ts: np.ndarray) -> np.ndarray:
    """The leader of `timeline` at every sample time in ts."""
    starts = np.array([t for t, _ in timeline])
    ids = np.array([u for _, u in timeline], dtype=int)
    k = np.searchsorted(starts, ts + 1e-6, side="right") - 1
    return ids[np.clip(k, 0, len(ids) - 1)]


def _security_summary(opts: UpOptions, agents: dict[str, Any], bridge: dict[str, Any]) -> dict[str, Any]:
    """Mode and what each node's access control refused (normally 0 everywhere; README, Security)."""
    router_path = opts.out / "router.json"
    router = json.loads(router_path.read_text()) if router_path.exists() else {}
    per = {"router": router.get("acl_refused"), "bridge": (bridge.get("zenoh_security") or {}).get("acl_refused")}
    for u, a in agents.items():
        per[f"agent{u}"] = ((a or {}).get("zenoh_security") or {}).get("acl_refused")
    return {"secure": opts.secure, "mavlink_signed": opts.secure,
            "keys": str(opts.out / "keys") if opts.secure else None, "acl_refused": per}


def summarise(opts: UpOptions, run: Run, codes: dict[str, int | None]) -> dict[str, Any]:
    """summary.json from the bridge's truth, the agents' reports and the run's checks.

    The formation is judged against the leader of the moment (`leaders`, from the agents'
    states in run.mcap: `leader_timeline` says why), with the live followers only after a
    loss (`evaluation.formation_errors`), and only `safety.settle_time_s` after the start
    and after every loss or succession (`formation_events_s`; `evaluation.judged_samples`).
    `lost_airframes` measures each lost airframe against the live UAVs from its loss on;
    any safe-region overlap with one fails the verdict, as contacts do.

    Several formations (`Scenario.is_multi_formation`, docs/formations.md): every UAV is
    judged against its own level as `HarnessResult.summary` judges it
    (`evaluation.formation_set_errors`: a follower in its formation's slot, a following
    formation's leader in its formation-level slot), `formations` has each formation's
    figures and the smallest distances inside and between formations
    (`evaluation.formation_summaries`); `leaders` is the leader of the first lead formation
    (the one cmd/leader commands), from its members' states."""
    from zenflock.evaluation import (
        Trajectories,
        final_formations,
        formation_errors,
        formation_set_errors,
        formation_summaries,
        judged_samples,
        lost_airframe_separations,
        obstacle_clearances,
        pair_separations,
        safety_failures,
        scripted_structures,
        structure_events,
    )

    sc, out = opts.scenario, opts.out
    fs = sc.formation_set()
    multi = sc.is_multi_formation and not fs.is_single
    ts, ids, pos, vel = read_truth_csv(out / "truth.csv")
    t0 = first_stamp(out / "truth.csv")
    agents: dict[str, Any] = {}
    for u in sc.uav_ids:
        p = out / f"agent{u}.json"
        agents[str(u)] = json.loads(p.read_text()) if p.exists() else None
    bridge = json.loads((out / "bridge.json").read_text()) if (out / "bridge.json").exists() else {}
    # lost agents: from the launcher's kill, or the agent's last recorded state if later
    # (the launcher's clock is the truth it has seen, up to a truth period late)
    # claims after the last truth sample (agents outliving the bridge at the end, their
    # goodbye states) say nothing about the run
    t_end = float(ts[-1]) if len(ts) else 0.0
    # several formations: the claims of the first lead formation's members (each formation
    # names its own leader; a following formation's leader names the lead leader)
    all_claims = {u: kept for u, per in leader_claims_from_recording(out / "run.mcap", t0=t0).items()
                  if (kept := [c for c in per if c[0] <= t_end + 1e-6])}
    voters = set(fs.get(fs.groups()[0][0]).members) if multi else set(sc.uav_ids)
    claims = {u: per for u, per in all_claims.items() if u in voters}
    lost: dict[int, float] = {}
    for f in run.faults_applied:
        if f.get("killed_at_s") is not None:
            last = max((t for t, _ in all_claims.get(f["uav"], ())), default=-math.inf)
            lost[int(f["uav"])] = max(float(f["killed_at_s"]), last)
    if claims:
        timeline, leader_source = leader_timeline(claims, lost_at_s=lost, initial=sc.leader_id), "agent states (run.mcap)"
    elif run.leader_seen:
        timeline, leader_source = [(0.0, run.leader_seen[0][1]), *run.leader_seen[1:]], "ground-station view"
    else:
        timeline, leader_source = [(0.0, sc.leader_id)], "scenario"
    leader = leader_at(timeline, ts)
    tr = Trajectories(t_s=ts, ids=ids, pos_m=pos, vel_mps=vel, leader_id=leader,
                      obstacles=read_obstacles_csv(out / "obstacles.csv", ts, t0=t0))
    v = sc.vertical
    pairs = pair_separations(tr, safe_radius_m=v.safe_radius_m, safe_height_m=v.safe_height_m,
                             contact_radius_m=sc.safety.contact_radius_m)
    lost_airframes = lost_airframe_separations(tr, lost, safe_radius_m=v.safe_radius_m, safe_height_m=v.safe_height_m,
                                               contact_radius_m=sc.safety.contact_radius_m)
    clear = obstacle_clearances(tr)
    structures = scripted_structures(sc)  # the splits and merges of the script, as the agents apply them
    if multi or structures:
        fe = formation_set_errors(tr, fs, lost_at_s=lost, structures=structures)
    else:
        fe = formation_errors(tr, shape=sc.formation.shape, spacing_m=sc.formation.spacing_m,
                              altitude_offsets_m=sc.formation.altitude_offsets_m, lost_at_s=lost)
    # judged settle_time_s after the start and after every loss or succession
    events = sorted({t for u, t in lost.items() if u in ids} | {t for t, _ in timeline[1:]}
                    | {t for t, _ in structures})
    settled = judged_samples(ts, settle_time_s=sc.safety.settle_time_s, events_s=events)
    slot = fe["slot_error_m"][settled]
    alt = fe["altitude_error_m"][settled]
    all_clear = [c for per in clear.values() for c in per.values()]
    summary: dict[str, Any] = {
        "scenario": sc.name,
        "uav_ids": ids,
        "clock": opts.clock,
        "avoidance": opts.avoidance,
        "duration_s": float(ts[-1]) if len(ts) else 0.0,
        "deterministic": bridge.get("deterministic"),
        "min_distance_m": min((p["min_distance_m"] for p in pairs.values()), default=math.inf),
        "contacts": sum(p["contacts"] for p in pairs.values()),
        "pairs": pairs,
        "max_formation_error_m": float(np.nanmax(slot)) if np.isfinite(slot).any() else None,
        "rms_formation_error_m": float(np.sqrt(np.nanmean(slot**2))) if np.isfinite(slot).any() else None,
        "max_altitude_consensus_error_m": float(np.nanmax(np.abs(alt))) if np.isfinite(alt).any() else None,
        "min_obstacle_clearance_m": min(all_clear, default=math.inf),
        "obstacle_clearance_m": clear,
        "states_sent": {u: (a or {}).get("states_sent") for u, a in agents.items()},
        "states_received": {u: (a or {}).get("states_received") for u, a in agents.items()},
        "lockstep_timeouts": {u: (a or {}).get("lockstep_timeouts") for u, a in agents.items()},
        "neighbour_age_used_s": {u: (a or {}).get("neighbour_age_used_s") for u, a in agents.items()},
        "late_commands": {u: (a or {}).get("late_commands") for u, a in agents.items()},
        "commands": run.commands_sent,
        "faults": run.faults_applied,
        "lost_at_s": {str(u): t for u, t in sorted(lost.items())},
        "leaders": [{"from_s": t, "uav": u} for t, u in timeline],
        "leader_source": leader_source,
        "formation_events_s": events,
        "lost_airframes": lost_airframes,
        "zenoh_security": _security_summary(opts, agents, bridge),
        "exit_codes": codes,
        "agent_launch": run.agent_launch,
        # non-zero exit codes other than the planned kills (informational: the verdict is
        # the safety criteria's)
        "unplanned_exits": {n: c for n, c in codes.items() if c not in (0, None) and n not in run.planned_kills},
        "bridge": bridge,
    }
    if multi or structures:
        summary.update(formation_summaries(tr, final_formations(fs, lost_at_s=lost, structures=structures),
                                           fe, settled, pairs))
        # each split, merge or succession and how long the formations took to re-form
        summary["structure_events"] = structure_events(ts, fe["slot_error_m"], fs, lost_at_s=lost,
                                                       structures=structures)
    if run.net is not None:
        summary["net"] = run.net.summary(run.logs)
    summary["safety_failures"] = safety_failures(summary, expect=sc.expect,
                                                 max_formation_error_m=sc.safety.max_formation_error_m)
    summary["passed"] = not summary["safety_failures"]
    return summary


async def up(opts: UpOptions) -> int:
    run = Run(opts)
    codes: dict[str, int | None] = {}
    interrupted = False
    loop = asyncio.get_running_loop()
    fly_task: asyncio.Task[None] | None = None

    def on_signal() -> None:
        nonlocal interrupted
        interrupted = True
        if fly_task is not None:
            fly_task.cancel()

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, on_signal)
    t0 = time.monotonic()
    try:
        await run.start()
        fly_task = asyncio.create_task(run.fly())
        with contextlib.suppress(asyncio.CancelledError):
            await fly_task
    finally:
        codes = await run.stop()
    wall = time.monotonic() - t0
    if not (opts.out / "truth.csv").exists():
        raise ZenflockError(f"the bridge wrote no truth.csv (see {run.logs / 'bridge.log'})")
    summary = summarise(opts, run, codes)
    summary["wall_time_s"] = wall
    summary["interrupted"] = interrupted
    write_json(opts.out / "summary.json", summary)
    try:
        from ground_station.plot import plot_truth_csv, scripted_marks

        marks = scripted_marks(opts.scenario)
        summary["plots"] = plot_truth_csv(opts.out / "truth.csv", opts.out, scenario=opts.scenario,
                                          events=marks or None)
    except (ZenflockError, OSError, ValueError) as e:
        log.warning("plots failed: %s", e)
    print(f"[up] {opts.scenario.name}: {summary['duration_s']:.1f} s flown in {wall:.1f} s wall; "
          f"min distance {summary['min_distance_m']:.2f} m, contacts {summary['contacts']}, "
          f"max formation error {summary['max_formation_error_m'] if summary['max_formation_error_m'] is not None else float('nan'):.2f} m, "
          f"min obstacle clearance {summary['min_obstacle_clearance_m']:.2f} m; report in {opts.out}", file=sys.stderr)
    if "formations" in summary:
        for fid, f in summary["formations"].items():
            err = f["max_formation_error_m"]
            print(f"[up] formation {fid} (leader {f['leader']}{', follows ' + f['follows'] if f['follows'] else ''}): "
                  f"max formation error {err if err is not None else float('nan'):.2f} m, "
                  f"min distance inside {f['min_distance_inside_m']:.2f} m", file=sys.stderr)
        print(f"[up] min distance between formations {summary['min_distance_between_formations_m']:.2f} m",
              file=sys.stderr)
    for f in summary["safety_failures"]:
        print(f"[up] SAFETY CRITERION FAILED: {f}", file=sys.stderr)
    if interrupted:
        return 130
    return 0 if summary["passed"] else 1


def add_parser(sub: Any) -> None:
    p = sub.add_parser("up", help="the main job: router, bridge, agents and ground commands as local processes")
    p.add_argument("--uavs", type=int, default=None, metavar="N",
                   help=f"size of the swarm: the shipped scenario of 3 (default), 5 or 10 UAVs; any other N "
                        f"({UAVS_MIN}..{UAV_ID_MAX}) flies a generated V of N (written to OUT/scenario.toml)")
    p.add_argument("--scenario", default=None, help="shipped scenario name or TOML file (overrides --uavs)")
    p.add_argument("--clock", choices=("realtime", "lockstep"), default=None, help="default: the scenario's")
    p.add_argument("--duration", type=float, default=None, help="seconds of flight (default: the scenario's)")
    p.add_argument("--out", default="out/run", help="report folder (default out/run)")
    p.add_argument("--router", default=None,
                   help="router endpoint to start (default tls/127.0.0.1:7447; tcp/ with --insecure)")
    p.add_argument("--port-offset", type=int, default=0, help="shift every MAVLink port (parallel runs)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--lockstep-timeout", type=float, default=2.0, help="wall seconds a lockstep tick waits for a silent peer")
    p.add_argument("--quiet", action="store_true", help="no live progress")
    p.add_argument("--net", default=None, metavar="SPEC",
                   help="impair the links through a link shaper, e.g. 'mesh:delay=150ms,jitter=20ms,loss=5%%;"
                        "mavlink:delay=20ms' (docs/netem.md)")
    p.add_argument("--plant", choices=("point-mass", "jsbsim"), default=None,
                   help="every UAV's plant (default: the scenario's): 'jsbsim' flies the 6-DoF JSBSim airframe behind "
                        "the ArduPlane-like autopilot, the agents speak the arduplane profile (the scenario written "
                        "to OUT/scenario.toml is what every process loads)")
    p.add_argument("--kill-agent", action="append", default=[], metavar="K@T",
                   help="fault agent_lost: SIGKILL UAV K's agent at run time T s, never restarted (its airframe "
                        "holds); repeatable, added to the scenario's [[fault]]s")
    p.add_argument("--avoidance", choices=get_args(Avoidance), default="composite",
                   help="every agent's avoidance law (default composite); 'off' flies without any: no APF, "
                        "no deconfliction between formations (as zenflock sim --avoidance off)")
    p.add_argument("--no-fork-server", action="store_true",
                   help="start every agent as its own interpreter (exec) instead of forking them from one "
                        "preloaded fork server (python -m zenflock.forkserver: the default, shares numpy/scipy/"
                        f"zenoh/pymavlink pages between the agents); also {FORK_SERVER_ENV}=0")
    p.add_argument("--insecure", action="store_true",
                   help="INSECURE, for debugging: plain tcp/ Zenoh without TLS or access control, unsigned "
                        "MAVLink (secure is the default, keys in OUT/keys)")
    p.set_defaults(func=up_main)


def parse_kill_agent(value: str) -> tuple[int, float]:
    """``K@T`` of --kill-agent -> (uav id, run time s); ConfigError naming --kill-agent."""
    uav_s, sep, at_s = value.partition("@")
    try:
        if not sep:
            raise ValueError
        uav, t = int(uav_s.strip()), float(at_s.strip())
    except ValueError:
        raise ConfigError("--kill-agent", f"{value!r}: expected K@T (UAV id @ run time in s), e.g. 3@20") from None
    if not 1 <= uav <= 254:
        raise ConfigError("--kill-agent", f"{value!r}: UAV id {uav} is not in 1..254")
    if not (math.isfinite(t) and 0.0 <= t <= 1e6):
        raise ConfigError("--kill-agent", f"{value!r}: time {at_s.strip()} is not in 0..1e6 s")
    return uav, t


def add_kill_faults(sc: Scenario, values: list[str], *, duration_s: float) -> tuple[Scenario, tuple[FaultSpec, ...]]:
    """The scenario with an agent_lost fault per --kill-agent value, checked by the rules of
    a scenario's [[fault]] (a known UAV, lost once, within the run, not every agent), each
    failure a ConfigError naming --kill-agent; also the added faults."""
    ids = set(sc.uav_ids)
    lost = {f.uav for f in sc.faults}
    added: list[FaultSpec] = []
    for value in values:
        uav, t = parse_kill_agent(value)
        if uav not in ids:
            raise ConfigError("--kill-agent", f"{value!r}: unknown UAV id {uav} (ids: {sorted(ids)})")
        if uav in lost:
            raise ConfigError("--kill-agent", f"{value!r}: the agent of UAV {uav} is already lost by an earlier fault")
        if t > duration_s:
            raise ConfigError("--kill-agent", f"{value!r}: {t:g} s is after the end of the run ({duration_s:g} s)")
        lost.add(uav)
        added.append(FaultSpec(kind="agent_lost", uav=uav, at_s=t))
    if added and lost >= ids:
        raise ConfigError("--kill-agent", "every agent is lost: nothing would fly the formation")
    faults = tuple(sorted((*sc.faults, *added), key=lambda f: (f.at_s, f.uav)))
    return dataclasses.replace(sc, faults=faults), tuple(added)


def with_plant(sc: Scenario, plant: str, out: Path) -> tuple[Scenario, str]:
    """The scenario with every UAV on `plant` (its per-UAV choices cleared), written to
    OUT/scenario.toml for the children to load; (that scenario, its path)."""
    import tomli_w

    from zenflock.config import loads_scenario, scenario_to_dict

    uavs = tuple(dataclasses.replace(u, plant=None) for u in sc.uavs)
    sc = dataclasses.replace(sc, plant=plant, uavs=uavs)
    out.mkdir(parents=True, exist_ok=True)
    path = (out / "scenario.toml").resolve()
    path.write_text(tomli_w.dumps(scenario_to_dict(sc)), encoding="utf-8")
    return loads_scenario(path.read_text(encoding="utf-8"), source=str(path), default_name=sc.name), str(path)


def generated_v(n: int, out: Path, *, clock: str | None) -> str:
    """A V formation of n UAVs (zenflock.bench.scenarios, straight and level, the demo
    swarm, 60 s; control at 50 Hz in lockstep, 20 Hz in realtime) written to
    OUT/scenario.toml for every process to load; its path. n outside
    UAVS_MIN..UAV_ID_MAX (a V needs 3; MAVLink system ids and the port plan stop at 254)
    is a ConfigError naming --uavs."""
    from zenflock.bench.scenarios import to_toml, v_dict

    if not UAVS_MIN <= n <= UAV_ID_MAX:
        raise ConfigError("--uavs", f"{n}: a formation of {UAVS_MIN}..{UAV_ID_MAX} UAVs (MAVLink system ids and "
                                    f"their UDP ports stop at {UAV_ID_MAX}), or a shipped size "
                                    f"{sorted(SHIPPED_BY_COUNT)}")
    clock = clock or "lockstep"
    # realtime at 20 Hz, the rate the realtime benchmark holds for many agents on 2 cores
    d = v_dict(n, clock=clock, control_rate_hz=20.0 if clock == "realtime" else 50.0, duration_s=60.0,
               swarm="demo")
    d["name"] = f"v{n}_generated"
    d["description"] = f"V of {n} UAVs generated by zenflock up --uavs {n}, straight and level at 600 m"
    out.mkdir(parents=True, exist_ok=True)
    path = (out / "scenario.toml").resolve()
    path.write_text(to_toml(d), encoding="utf-8")
    return str(path)


def up_main(ns: argparse.Namespace) -> int:
    if ns.uavs is not None and ns.scenario is None and ns.uavs not in SHIPPED_BY_COUNT:
        name = generated_v(ns.uavs, Path(ns.out), clock=ns.clock)
        print(f"[up] --uavs {ns.uavs}: no shipped scenario of {ns.uavs} UAVs; generated a V of {ns.uavs} "
              f"in {name}", flush=True)
    else:
        name = ns.scenario or SHIPPED_BY_COUNT[ns.uavs or 3]
    sc = load_scenario(name)
    if ns.uavs is not None and ns.scenario is not None and len(sc.uav_ids) != ns.uavs:
        raise ConfigError("--uavs", f"scenario {name!r} has {len(sc.uav_ids)} UAVs, not {ns.uavs}")
    if ns.duration is not None and not (ns.duration > 0):
        raise ConfigError("--duration", "must be > 0")
    if ns.net is not None:
        from zenflock.netem.spec import parse_spec

        parse_spec(ns.net)  # errors name the part, before anything starts
    duration_s = ns.duration or sc.duration_s
    arg = str(Path(name).resolve()) if Path(name).suffix == ".toml" else name
    if ns.plant is not None and any(sc.plant_of(u)[0] != ns.plant for u in sc.uav_ids):
        sc, arg = with_plant(sc, ns.plant, Path(ns.out))
    sc, cli_faults = add_kill_faults(sc, list(getattr(ns, "kill_agent", None) or ()), duration_s=duration_s)
    secure = not ns.insecure
    router = check_endpoints("--router", [ns.router or default_router(secure=secure)], secure=secure)[0]
    opts = UpOptions(scenario=sc, scenario_arg=arg, clock=ns.clock or sc.clock, duration_s=duration_s,
                     out=Path(ns.out).resolve(), router=router, port_offset=ns.port_offset, seed=ns.seed,
                     lockstep_timeout_s=ns.lockstep_timeout, quiet=ns.quiet, net=ns.net,
                     secure=secure, cli_faults=cli_faults, avoidance=ns.avoidance,
                     fork_server=not (ns.no_fork_server or os.environ.get(FORK_SERVER_ENV, "1").strip() == "0"))
    return asyncio.run(up(opts))
