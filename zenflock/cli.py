"""The `zenflock` command: subcommands, each implemented in the package it belongs to.

    zenflock paper --out DIR        reproduce the paper's Sec. VI (sim_bridge.paper)
    zenflock sim [--scenario S]     run a scenario in the in-process harness (sim_bridge.paper)
    zenflock up [--uavs N] ...      the main job: every process of a run, locally (zenflock.launch)
    zenflock check FILE             validate a scenario file (zenflock.config)
    zenflock margin [--json]        theoretical delay margins of the consensus loop (zenflock.margin)
    zenflock sweep --link L ...     measured delay/loss tolerance vs the margins (zenflock.sweep)
    zenflock bench --out FILE.json  benchmarks of every layer against its floor (zenflock.bench)
    zenflock campaign --count K ... seeded encounter campaign: avoidance success (zenflock.campaign)

A bad argument or config field gets a message naming it and exit code 2; errors the
project raises on purpose (ZenflockError) end with their message, never a traceback.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable, Sequence

from zenflock.bench.runner import add_parser as add_bench
from zenflock.campaign.cli import add_parser as add_campaign
from zenflock.errors import ZenflockError
from zenflock.launch import add_parser as add_up
from zenflock.margin import add_parser as add_margin
from zenflock.pipes import stdout_closed
from zenflock.plants import add_parser as add_plants
from zenflock.security.cli import add_parser as add_keys
from zenflock.sweep import add_parser as add_sweep

Handler = Callable[[argparse.Namespace], int]


def _paper(ns: argparse.Namespace) -> int:
    from sim_bridge.paper import paper_main

    return paper_main(ns)


#: `zenflock sim --uavs N`: the largest generated V (the array harness flies 1000 at ~5x real time)
SIM_MAX_UAVS = 10_000


def _sim(ns: argparse.Namespace) -> int:
    from sim_bridge.paper import sim_main

    generated = None
    if ns.uavs is not None:
        if not 3 <= ns.uavs <= SIM_MAX_UAVS:
            print(f"zenflock sim: error: '--uavs': {ns.uavs} outside 3..{SIM_MAX_UAVS}", file=sys.stderr)
            return 2
        from zenflock.bench.scenarios import v_scenario

        generated = v_scenario(ns.uavs)
    return sim_main(ns, generated=generated)


def _check(ns: argparse.Namespace) -> int:
    from zenflock.config import load_scenario

    sc = load_scenario(ns.scenario)
    print(f"{ns.scenario}: ok ({sc.name}: {len(sc.uavs)} UAVs, leader {sc.leader_id}, {sc.duration_s:g} s)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="zenflock", description=__doc__.splitlines()[0])
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sp = sub.add_parser("paper", help="reproduce the paper's Sec. VI results (plots, CSV, summary.json)")
    sp.add_argument("--out", required=True, help="output folder")
    sp.add_argument("--quick", action="store_true", help="shorter encounter runs (for smoke tests)")
    sp.set_defaults(func=_paper)

    ss = sub.add_parser("sim", help="run a scenario in the in-process harness (no network)")
    ss.add_argument("--scenario", default=None, help="shipped scenario name or TOML file (default: default)")
    ss.add_argument("--uavs", type=int, default=None,
                    help="fly a generated V of N UAVs (3..10000, straight and level) instead of a scenario")
    ss.add_argument("--harness", choices=("exact", "array"), default="exact",
                    help="exact: every UAV's AgentCore (what the agents fly); array: all UAVs as numpy arrays "
                         "(point mass only, the fast path for large N, checked against exact: README)")
    ss.add_argument("--avoidance", choices=("composite", "improved", "classic", "off"), default="composite")
    ss.add_argument("--plant", choices=("point-mass", "jsbsim"), default=None,
                    help="every UAV's plant (default: the scenario's; jsbsim: 6-DoF behind the ArduPlane-like autopilot)")
    ss.add_argument("--duration", type=float, default=None, help="seconds of simulated flight")
    ss.add_argument("--seed", type=int, default=None)
    ss.add_argument("--out", required=True, help="output folder")
    ss.add_argument("--no-plots", action="store_true",
                    help="no figures (exact harness: trajectories, separations, formation(s) from truth.csv)")
    ss.set_defaults(func=_sim)

    # subcommands that live in their own modules register themselves
    for add in (add_up, add_bench, add_margin, add_sweep, add_keys, add_campaign, add_plants):
        add(sub)

    sc = sub.add_parser("check", help="validate a scenario file")
    sc.add_argument("scenario", help="shipped scenario name or TOML file")
    sc.set_defaults(func=_check)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    ns = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if ns.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    func: Handler = ns.func
    try:
        return func(ns)
    except ZenflockError as e:
        print(f"zenflock {ns.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"zenflock {ns.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `zenflock ... | head`
        return stdout_closed()


if __name__ == "__main__":
    sys.exit(main())
