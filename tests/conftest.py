"""Fixtures shared by the test modules: pytest finds them here by name, no test module
imports them (a module that defines a fixture of the same name uses its own).

- `router_ep`: one insecure (``tcp/``) router process per test module, on a free port:
  for the tests of the Zenoh layer itself, and of processes whose stub agents share one
  Zenoh node (tests/test_bridge.py explains why those cannot run under access control).
- `docker_engine`: skips the test unless a Docker Engine answers.
- `link_shaper`, `nfqueue_required`: the link-impairment fixtures of
  `zenflock.netem.fixtures` (shaper processes stopped and checked at teardown; fail, never
  skip, without NFQUEUE).

Plain helpers (processes, free ports and MAVLink port offsets, `zenflock up` runs, random
graphs) are in tests/helpers_*.py and imported where they are used.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterator

import pytest

from tests.helpers_procs import loopback_endpoint, router
from zenflock.forkserver import set_child_subreaper
from zenflock.netem.fixtures import link_shaper as link_shaper
from zenflock.netem.fixtures import nfqueue_required as nfqueue_required


@pytest.fixture(scope="module")
def router_ep() -> Iterator[str]:
    """The ``tcp/`` endpoint of an insecure router that runs while the module's tests do."""
    ep = loopback_endpoint()
    with router(ep):
        yield ep


def _docker_answers() -> str | None:
    """None when a Docker Engine answers, else why not."""
    if os.environ.get("ZENFLOCK_SKIP_DOCKER") == "1":
        return "ZENFLOCK_SKIP_DOCKER=1"
    if shutil.which("docker") is None:
        return "no docker command"
    try:
        proc = subprocess.run(["docker", "info", "--format", "{{.ServerVersion}}"], capture_output=True,
                              text=True, timeout=30, check=False)
    except subprocess.TimeoutExpired:
        return "docker info timed out"
    if proc.returncode != 0 or not proc.stdout.strip():
        return f"no Docker Engine answers: {proc.stderr.strip()[:200]}"
    return None


@pytest.fixture(scope="session")
def docker_engine() -> None:
    """Skip unless a Docker Engine answers (``ZENFLOCK_SKIP_DOCKER=1`` skips as well)."""
    why = _docker_answers()
    if why is not None:
        pytest.skip(why)


@pytest.fixture
def subreaper() -> Iterator[None]:
    """This (pytest) process as a child subreaper for the test, as `zenflock up` makes itself."""
    prev = set_child_subreaper(True)
    assert prev is not None, "prctl(PR_SET_CHILD_SUBREAPER) refused"
    try:
        yield
    finally:
        set_child_subreaper(prev)
