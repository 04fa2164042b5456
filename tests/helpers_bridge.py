"""The `sim_bridge` process of the bridge tests (tests/test_bridge.py,
tests/test_traffic_reports.py), and what they read back from it.

``with bridge(router_ep, swarm_id("x"), free_port_offset(), "--clock", "lockstep") as p:``
starts the bridge on the default scenario, ``--insecure`` (the stub agents of one test
share one Zenoh node: see tests/test_bridge.py), with its GCS stream to a free UDP port;
it is stopped on exit, also when the test fails.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
from collections.abc import Iterator
from pathlib import Path

from tests.helpers_procs import Proc, free_udp_port, start_module

_N = itertools.count()


def swarm_id(name: str) -> str:
    """A swarm id of its own for one test (this process's pid, `name`, a counter)."""
    return f"t{os.getpid()}{name}{next(_N)}"


@contextlib.contextmanager
def bridge(router_ep: str, swarm: str, offset: int, *args: str) -> Iterator[Proc]:
    """A ready `sim_bridge` (default scenario, insecure) on `router_ep` with MAVLink port
    offset `offset`; `args` are appended to its command line."""
    proc = start_module(
        "sim_bridge", "--scenario", "default", "--swarm", swarm, "--router", router_ep, "--insecure",
        "--port-offset", str(offset), "--gcs-port", str(free_udp_port()), *args,
        ready="BRIDGE READY", timeout_s=20,
    )
    try:
        yield proc
    finally:
        proc.close()


def read_json(path: Path) -> dict:
    """A JSON report the bridge wrote (bridge.json)."""
    return json.loads(path.read_text(encoding="utf-8"))
