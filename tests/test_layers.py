"""The layers of the code base, enforced (issue 12): `lint-imports` with the contracts of
pyproject.toml's [tool.importlinter].

GIVEN the source tree THEN every contract is kept: applications (cli, launch, bench, sweep)
> processes (onboard's agent, sim_bridge, ground_station) > wire schema and I/O boundaries
(messages, config, keys, mav, net, security, the command path) > pure core (onboard.core,
params, frames, errors), no cycles between sibling modules, no I/O module in the core.
AND GIVEN a copy of the tree with one wrong-way import added (the core importing the CLI,
a boundary module importing a process) THEN `lint-imports` fails and names it.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers_procs import REPO_ROOT

PACKAGES = ("zenflock", "onboard", "sim_bridge", "ground_station")
LINT = [sys.executable, "-c", "import sys; from importlinter.cli import lint_imports_command as c; sys.exit(c())"]


def _lint(root: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run(LINT, cwd=root, env=env, capture_output=True, text=True, timeout=120)


def test_the_tree_keeps_every_layer_contract() -> None:
    r = _lint(REPO_ROOT)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert "3 kept, 0 broken" in r.stdout


@pytest.mark.parametrize("module,line,named", [
    ("onboard/core/types.py", "import zenflock.cli", "onboard.core.types -> zenflock.cli"),
    ("zenflock/messages.py", "import ground_station.client", "zenflock.messages -> ground_station.client"),
    ("onboard/core/graph.py", "import asyncio", "onboard.core.graph -> asyncio"),
])
def test_a_wrong_way_import_breaks_a_contract(tmp_path: Path, module: str, line: str, named: str) -> None:
    for p in PACKAGES:
        shutil.copytree(REPO_ROOT / p, tmp_path / p, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO_ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    target = tmp_path / module
    target.write_text(target.read_text() + f"\n{line}  # the wrong way\n")
    r = _lint(tmp_path)
    assert r.returncode != 0
    assert "BROKEN" in r.stdout and named in r.stdout, r.stdout[-3000:]
