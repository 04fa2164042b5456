"""The README's promise on a fresh machine: `make run` needs only Python 3.11 and PyPI.

GIVEN pip with the machine's own configuration overridden (no find-links, no extra index,
no cache) WHEN the runtime dependencies are resolved with ``--only-binary=:all:`` THEN every
one of them comes as a wheel from the index: no C compiler and no system header is needed
to fly.

GIVEN a test-only image made from the project's own debootstrap base (bare Debian bookworm
+ python3 + python3-venv, docker/build-base) plus `make`, and a clean clone of the
committed tree mounted into it, reaching PyPI as the host does (``--network host`` and the
host's PIP_* settings without find-links, with the certificate files they name),
WHEN `make run` runs there THEN it installs what it needs and flies the default scenario
to a report folder with plots; and `make test`'s install step (Debian packages by
apt-get as root, the test extras with netfilterqueue compiled) works there too, while a
non-root user is told which packages are missing and how to install them (exit 1).

The image tests need a Docker Engine (skipped with the reason otherwise, like
tests/test_docker.py). They download the dependencies from PyPI on every run (~2-3 min).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
BASE_IMAGE = "zenflock-base:bookworm"
#: pip settings that would let a wheel-only proof pass by accident (a local wheel folder
#: or another index holding a prebuilt wheel)
_PIP_LEAKS = ("PIP_FIND_LINKS", "PIP_EXTRA_INDEX_URL", "PIP_NO_INDEX", "PIP_CONFIG_FILE")


def _clean_pip_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in _PIP_LEAKS}
    env["PIP_CONFIG_FILE"] = os.devnull  # no /etc/pip.conf, ~/.config/pip, $VIRTUAL_ENV/pip.conf
    return env


def _runtime_requirements() -> list[str]:
    with open(REPO / "pyproject.toml", "rb") as f:
        return list(tomllib.load(f)["project"]["dependencies"])


def _dist_name(req: str) -> str:
    import re

    return re.split(r"[<>=!~;\[ ]", req, maxsplit=1)[0].lower().replace("_", "-")


@pytest.mark.timeout(300)
def test_runtime_dependencies_install_from_wheels_only(tmp_path: Path) -> None:
    """GIVEN pip without find-links, extra index or cache WHEN the runtime set is resolved
    with --only-binary=:all: THEN it resolves, and every package it would install is a wheel."""
    env = _clean_pip_env()
    cfg = subprocess.run([sys.executable, "-m", "pip", "config", "list"], env=env, capture_output=True,
                         text=True, check=True).stdout
    assert "find-links" not in cfg and "extra-index-url" not in cfg, cfg
    report = tmp_path / "report.json"
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--dry-run", "--ignore-installed", "--quiet",
         "--only-binary=:all:", "--no-cache-dir", "--report", str(report), *_runtime_requirements()],
        env=env, capture_output=True, text=True, timeout=280, check=False)
    assert proc.returncode == 0, f"the runtime set does not install from wheels alone:\n{proc.stderr[-3000:]}"
    items = json.loads(report.read_text())["install"]
    names = {it["metadata"]["name"].lower().replace("_", "-") for it in items}
    for req in _runtime_requirements():
        assert _dist_name(req) in names, (req, sorted(names))
    not_wheels = [it["download_info"]["url"] for it in items if not it["download_info"]["url"].endswith(".whl")]
    assert not not_wheels, not_wheels
    assert all(it["download_info"]["url"].startswith("https://") for it in items), "a wheel came from a local folder"


# ---------------------------------------------------------------------------------------
# The fresh Debian image.
# ---------------------------------------------------------------------------------------


def _docker(*argv: str, timeout_s: float = 600.0, check: bool = True) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(["docker", *argv], capture_output=True, text=True, timeout=timeout_s, check=False)
    if check and proc.returncode != 0:
        raise AssertionError(f"docker {' '.join(argv[:3])} exited {proc.returncode}:\n"
                             f"{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}")
    return proc


@pytest.fixture(scope="module")
def fresh_image(docker_engine: None) -> str:
    """The debootstrap base plus `make`: what a new user's bare Debian machine has."""
    subprocess.run([str(REPO / "docker" / "build-base"), "--tag", BASE_IMAGE], check=True, timeout=900)
    base_id = _docker("image", "inspect", "-f", "{{.Id}}", BASE_IMAGE).stdout.strip()
    tag = f"zenflock-fresh:{base_id.split(':')[-1][:12]}"
    if _docker("image", "inspect", tag, check=False).returncode != 0:
        dockerfile = (f"FROM {BASE_IMAGE}\nRUN apt-get update -qq && DEBIAN_FRONTEND=noninteractive "
                      "apt-get install -y -qq --no-install-recommends make >/dev/null "
                      "&& rm -rf /var/lib/apt/lists/*\n")
        proc = subprocess.run(["docker", "build", "-q", "--network", "host", "-t", tag, "-"], input=dockerfile,
                              capture_output=True, text=True, timeout=600, check=False,
                              env={**os.environ, "DOCKER_BUILDKIT": "0"})
        assert proc.returncode == 0, proc.stderr[-3000:]
    return tag


@pytest.fixture(scope="module")
def clean_clone(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A clone of the committed tree (what a new user gets; the work tree's edits are not in it)."""
    d = tmp_path_factory.mktemp("fresh") / "zenflock"
    subprocess.run(["git", "clone", "-q", str(REPO), str(d)], check=True, timeout=120)
    return d


def _host_pip_args() -> list[str]:
    """``-e`` for the host's PIP_* settings (find-links and config files left out) and
    ``-v`` for the certificate files they name, so the container reaches PyPI as the host."""
    args: list[str] = []
    for k, v in sorted(os.environ.items()):
        if k.startswith("PIP_") and k not in _PIP_LEAKS:
            args += ["-e", f"{k}={v}"]
    for k in ("PIP_CERT", "SSL_CERT_FILE", "REQUESTS_CA_BUNDLE"):
        p = os.environ.get(k)
        if p and Path(p).is_file():
            args += ["-e", f"{k}={p}", "-v", f"{p}:{p}:ro"]
    return args


def _in_fresh(image: str, clone: Path, script: str, *, user: str | None = None,
              timeout_s: float = 900.0) -> subprocess.CompletedProcess[str]:
    argv = ["run", "--rm", "--network", "host", *_host_pip_args(), "-v", f"{clone}:/src", "-w", "/src"]
    if user:
        argv += ["--user", user]
    return _docker(*argv, image, "bash", "-c", script, timeout_s=timeout_s, check=False)


@pytest.mark.slow
@pytest.mark.timeout(1500)
def test_make_run_then_make_test_install_on_a_fresh_debian(fresh_image: str, clean_clone: Path) -> None:
    """GIVEN bare Debian + python3 + make and a clean clone WHEN `make run` THEN the default
    scenario flies to a report with plots; WHEN then `make test`'s install step as root
    THEN apt-get brings the Debian packages and the test extras (netfilterqueue) install."""
    # GIVEN nothing of the project's is installed in the image
    probe = _in_fresh(fresh_image, clean_clone, "command -v gcc debootstrap; test -e .venv && echo venv; true")
    assert probe.stdout.strip() == "", f"the image is not fresh: {probe.stdout}"
    # WHEN the main job runs, exactly as the README says
    run = _in_fresh(fresh_image, clean_clone, "make run 2>&1")
    # THEN
    assert run.returncode == 0, run.stdout[-6000:]
    out = clean_clone / "out" / "run"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["contacts"] == 0 and summary["zenoh_security"]["secure"] is True, summary
    for f in ("trajectories.png", "separations.png", "formation.png", "truth.csv", "run.mcap"):
        assert (out / f).stat().st_size > 0, f
    # WHEN a non-root user asks for make test's packages THEN each missing one is named
    nonroot = _in_fresh(fresh_image, clean_clone, "scripts/system-packages test --python .venv/bin/python",
                        user="65534:65534")
    assert nonroot.returncode == 1, nonroot.stderr
    for pkg in ("libnetfilter-queue-dev", "gcc", "debootstrap", "python3.11-dev"):
        assert f"  - {pkg}\n" in nonroot.stderr, nonroot.stderr
    assert "apt-get install -y" in nonroot.stderr
    # WHEN make test's install step runs as root THEN it installs everything the tests import
    inst = _in_fresh(fresh_image, clean_clone,
                     "make .venv/.installed-test 2>&1 && .venv/bin/python -c "
                     "'import netfilterqueue, pytest, pytest_asyncio, hypothesis' && .venv/bin/ruff --version")
    assert inst.returncode == 0, inst.stdout[-6000:]
