"""`zenflock campaign --count K --seed S --out DIR`: a seeded encounter campaign.

Generates K encounters from S (`zenflock.campaign.generate`), classifies each avoidable or
not before it flies (`zenflock.campaign.feasibility`), flies each in the harness with the
default avoidance and without it (`zenflock.campaign.fly`) on the local cores or on a
Dask cluster (`--scheduler tcp://HOST:PORT`), and writes the tables and plots
(`zenflock.campaign.report`). Running the same command again resumes: the encounters
already in DIR are not flown again. Exit 0 when every avoidable encounter was cleared,
1 when one was not (the failures are listed), 2 on a bad argument, 130 on Ctrl-C (what
was flown is kept).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path

from zenflock.campaign.generate import FAMILIES, SIZES, Options
from zenflock.errors import ConfigError
from zenflock.jsonio import write_json


def _csv_list(kind: type, name: str):
    def parse(text: str):
        try:
            return tuple(kind(x) for x in text.split(",") if x.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: a comma-separated list, got {text!r}") from None
    return parse


def _terminate(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("campaign", help="seeded encounter campaign: avoidance success, margins, failures",
                       description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, default=100, help="encounters (default 100)")
    p.add_argument("--seed", type=int, default=1, help="campaign seed (default 1)")
    p.add_argument("--out", required=True, help="campaign folder (resumed when it holds this campaign)")
    p.add_argument("--families", type=_csv_list(str, "--families"), default=FAMILIES,
                   help=f"comma-separated families (default all: {','.join(FAMILIES)})")
    p.add_argument("--sizes", type=_csv_list(int, "--sizes"), default=SIZES,
                   help="comma-separated formation sizes, 3 to 10 (default all)")
    p.add_argument("--wind-max", type=float, default=Options.wind_max_mps, metavar="MPS",
                   help=f"largest constant wind drawn, m/s (default {Options.wind_max_mps:g})")
    p.add_argument("--gust-sigma", type=float, default=Options.gust_sigma_mps, metavar="MPS",
                   help=f"gust standard deviation, m/s (default {Options.gust_sigma_mps:g})")
    p.add_argument("--avoidance", choices=("composite", "improved", "classic"), default="composite",
                   help="the law flown against the run without avoidance (default composite)")
    p.add_argument("--workers", type=int, default=None, help="local worker processes (default: the cores)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run on this Dask scheduler instead of local processes")
    p.add_argument("--no-maps", action="store_true", help="skip the failure maps (failures/NNNNN.png)")
    p.set_defaults(func=campaign_main)


def campaign_main(ns: argparse.Namespace) -> int:
    # the harness and matplotlib only when a campaign runs: every `zenflock` command
    # builds this parser, and `zenflock up` starts in tests dozens of times
    from zenflock.campaign.executor import ProgressLine, load_done, run_encounters
    from zenflock.campaign.report import (
        plot_clearance,
        plot_success,
        summarize,
        table_csv,
        write_failures,
    )

    if ns.count < 1:
        raise ConfigError("--count", f"at least 1, got {ns.count}")
    if ns.workers is not None and ns.workers < 1:
        raise ConfigError("--workers", f"at least 1, got {ns.workers}")
    if ns.scheduler is not None and "://" not in ns.scheduler:
        raise ConfigError("--scheduler", f"an address like tcp://HOST:PORT, got {ns.scheduler!r}")
    options = Options(families=tuple(ns.families), sizes=tuple(ns.sizes), wind_max_mps=ns.wind_max,
                      gust_sigma_mps=ns.gust_sigma)
    out = Path(ns.out)
    t0 = time.monotonic()
    already = len(load_done(out, ns.count)) if out.exists() else 0
    where = ns.scheduler or f"{ns.workers or 'all'} local core(s)"
    print(f"[campaign] seed {ns.seed}: {ns.count} encounters ({already} already in {out}) on {where}",
          file=sys.stderr, flush=True)
    progress = ProgressLine(sys.stderr, resumed=already)
    previous = signal.signal(signal.SIGTERM, _terminate)  # like Ctrl-C: stop the workers, keep what is written
    try:
        rows, _ = run_encounters(out, count=ns.count, seed=ns.seed, options=options, avoidance=ns.avoidance,
                                 workers=ns.workers, scheduler=ns.scheduler, progress=progress)
    except KeyboardInterrupt:
        kept = len(load_done(out, ns.count))
        print(f"[campaign] interrupted: {kept} of {ns.count} encounters are in {out}; "
              "the same command resumes", file=sys.stderr, flush=True)
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
    wall = time.monotonic() - t0
    (out / "campaign.csv").write_text(table_csv(rows))
    summary = summarize(rows, seed=ns.seed, options=options, wall_s=round(wall, 1))
    write_failures(out, rows, seed=ns.seed, options=options, maps=not ns.no_maps)
    write_json(out / "summary.json", summary)
    plot_clearance(rows, out / "clearance_hist.png")
    plot_success(summary, out / "success_by_family.png")
    rate = summary["success_rate"]
    print(json.dumps({k: summary[k] for k in ("count", "real", "avoidable", "cleared", "unavoidable",
                                               "uav_contacts", "min_obstacle_clearance_m", "wall_s")}, indent=1))
    print(f"[campaign] {summary['cleared']}/{summary['avoidable']} avoidable encounters cleared"
          + (f" ({100 * rate:.1f} %)" if rate is not None else "")
          + f", {summary['unavoidable']} unavoidable apart ({summary['unavoidable_cleared']} of them cleared), "
          f"{summary['not_real']} not real; files in {out}", file=sys.stderr, flush=True)
    for f in summary["failed"]:
        toml = out / "failures" / f"{f['index']:05d}.toml"
        print(f"  FAILED #{f['index']} {f['family']} x{f['n_uavs']}: {f['cause']} "
              f"(replay: zenflock sim --scenario {toml} --out DIR)", file=sys.stderr, flush=True)
    return 1 if summary["failed"] else 0
