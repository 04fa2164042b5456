"""Where the encounters fly: local processes (default) or a Dask cluster, resumable.

Every encounter is one task, `zenflock.campaign.fly.fly(seed, index, options,
avoidance)`, a pure function of its arguments (its own seeded generator, the harness'
seeded world), so the table is the same whatever runs it and in whatever order. Each
finished encounter is written at once as `encounters/NNNNN.json` (to a temporary name,
then renamed: a file is whole or absent), so an interrupted campaign keeps what it
flew and the same command resumes from there; `campaign.json` holds the campaign's
identity (seed, options, avoidance) and a resume with another identity is refused.

* local: `concurrent.futures.ProcessPoolExecutor` with `workers` processes (default:
  the machine's cores), started by "spawn" (a clean interpreter each: nothing inherited
  from the caller's state);
* dask: `distributed.Client(scheduler)`, the tasks mapped onto the cluster's workers
  (they need zenflock installed, the same version); `distributed` is imported only then.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

from zenflock.campaign.fly import fly
from zenflock.campaign.generate import Options
from zenflock.errors import ConfigError, ZenflockError
from zenflock.jsonio import jsonable

Progress = Callable[[dict[str, Any], int, int], None]  # (row, done, total)
IDENTITY_FILE = "campaign.json"


def encounter_path(out: Path, index: int) -> Path:
    return out / "encounters" / f"{index:05d}.json"


def identity(seed: int, options: Options, avoidance: str) -> dict[str, Any]:
    return {"seed": int(seed), "options": options.as_dict(), "avoidance": avoidance}


def check_identity(out: Path, ident: dict[str, Any]) -> None:
    """Write `campaign.json`, or refuse when DIR holds another campaign (naming what differs)."""
    path = out / IDENTITY_FILE
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise ConfigError("--out", f"{out}: unreadable {IDENTITY_FILE} ({e}); use another folder") from None
        diff = [f"{k} {old.get(k)!r} there, {v!r} here" for k, v in ident.items() if old.get(k) != v]
        if diff:
            raise ConfigError("--out", f"{out} holds another campaign ({'; '.join(diff)}): use another folder")
        return
    out.mkdir(parents=True, exist_ok=True)
    _write_json(path, ident)


def _write_json(path: Path, obj: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(jsonable(obj), indent=1, sort_keys=True, allow_nan=False))
    tmp.replace(path)


def load_done(out: Path, count: int) -> dict[int, dict[str, Any]]:
    """The encounters of the first `count` already written (a broken file is flown again)."""
    done: dict[int, dict[str, Any]] = {}
    for i in range(count):
        p = encounter_path(out, i)
        if not p.exists():
            continue
        try:
            row = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(row, dict) and row.get("index") == i:
            done[i] = row
    return done


def _ignore_sigint() -> None:
    """Worker initializer: Ctrl-C in the terminal reaches the whole process group; the
    parent alone handles it (and stops the workers), so no worker dies mid-write."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _result(future: Any, index: int, seed: int) -> dict[str, Any]:
    """A finished task's row; an encounter that raised is named (it is a bug: the same
    seed and index reproduce it in one process with `fly(seed, index, options)`)."""
    try:
        return future.result()
    except Exception as e:
        raise ZenflockError(f"encounter {index} of seed {seed} raised {type(e).__name__}: {e} (reproduce in "
                            f"one process: zenflock.campaign.fly.fly({seed}, {index}, options) with the "
                            "options of campaign.json)") from e


def _local(todo: list[int], seed: int, options: Options, avoidance: str,
           workers: int | None) -> Iterator[dict[str, Any]]:
    n = max(1, min(workers or os.cpu_count() or 1, len(todo)))
    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=_ignore_sigint)
    try:
        index = {pool.submit(fly, seed, i, options, avoidance): i for i in todo}
        pending = set(index)
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                yield _result(f, index[f], seed)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        for child in multiprocessing.active_children():  # an encounter in flight is dropped, not waited for
            child.terminate()
        raise
    pool.shutdown(wait=True)


def _dask(todo: list[int], seed: int, options: Options, avoidance: str, scheduler: str) -> Iterator[dict[str, Any]]:
    try:
        from distributed import Client, as_completed
    except ImportError as e:  # pragma: no cover - distributed is a dependency
        raise ConfigError("--scheduler", f"needs dask.distributed ({e})") from None
    try:
        client = Client(scheduler, timeout=20)
    except (OSError, TimeoutError) as e:
        raise ConfigError("--scheduler", f"{scheduler}: cannot connect ({e})") from None
    try:
        n = len(todo)
        futures = client.map(fly, [seed] * n, todo, [options] * n, [avoidance] * n, pure=False)
        index = dict(zip((f.key for f in futures), todo, strict=True))
        try:
            for fut in as_completed(futures):
                yield _result(fut, index[fut.key], seed)
        finally:
            client.cancel(futures)
    finally:
        client.close()


def run_encounters(out: Path, *, count: int, seed: int, options: Options, avoidance: str = "composite",
                   workers: int | None = None, scheduler: str | None = None,
                   progress: Progress | None = None) -> tuple[list[dict[str, Any]], int]:
    """Fly the encounters 0..count-1 of the campaign not yet written in `out`; returns
    (every row sorted by index, how many were already written)."""
    check_identity(out, identity(seed, options, avoidance))
    done = load_done(out, count)
    resumed = len(done)
    todo = [i for i in range(count) if i not in done]
    rows: Iterable[dict[str, Any]]
    if not todo:
        rows = ()
    elif scheduler:
        rows = _dask(todo, seed, options, avoidance, scheduler)
    else:
        rows = _local(todo, seed, options, avoidance, workers)
    for row in rows:
        _write_json(encounter_path(out, int(row["index"])), row)
        done[int(row["index"])] = row
        if progress is not None:
            progress(row, len(done), count)
    return [done[i] for i in range(count)], resumed


class ProgressLine:
    """One status line on stderr per finished encounter: done/total, failures, ETA."""

    def __init__(self, stream: Any, *, resumed: int = 0) -> None:
        self.stream = stream
        self.t0 = time.monotonic()
        self.resumed = resumed
        self.flown = 0
        self.failed = 0
        self.unavoidable = 0

    def __call__(self, row: dict[str, Any], done: int, total: int) -> None:
        self.flown += 1
        self.failed += int(row["failed"])
        self.unavoidable += int(not row["avoidable"])
        el = time.monotonic() - self.t0
        eta = el / self.flown * (total - done)
        last = f"#{row['index']} {row['family']} x{row['n_uavs']}: " + (
            "cleared" if row["cleared"] else "NOT cleared") + f" ({row['wall_s']:.1f} s)"
        print(f"[campaign] {done}/{total} ({self.resumed} resumed), {self.failed} failed, "
              f"{self.unavoidable} unavoidable, {el:.0f} s elapsed, eta {eta:.0f} s - {last}",
              file=self.stream, flush=True)
