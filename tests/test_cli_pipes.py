"""Command lines whose stdout reader went away (``zenflock check default | head -0``): exit
1 without a traceback. Real processes; the reader is a pipe closed before they write."""

from __future__ import annotations

import pytest

from tests.helpers_procs import run_into_closed_pipe

pytestmark = pytest.mark.timeout(60)


@pytest.mark.parametrize("argv", [
    ["-m", "zenflock.cli", "check", "default"],
    ["-m", "zenflock.cli", "margin", "--json"],
    ["-m", "zenflock.config", "--list"],
])
def test_closed_stdout_exits_1_without_a_traceback(argv: list[str]) -> None:
    """GIVEN a reader that is gone WHEN a command prints THEN it exits 1 and stderr has no
    traceback (`zenflock-gcs status` the same: tests/test_gcs_identity.py)."""
    p = run_into_closed_pipe(*argv)
    assert "Traceback" not in p.stderr and "BrokenPipeError" not in p.stderr, p.stderr
    assert p.returncode == 1, (p.returncode, p.stderr)
