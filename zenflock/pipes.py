"""Command-line output into a pipe that closes early (``zenflock-gcs status | head -2``)."""

from __future__ import annotations

import os
import sys

#: exit code after the reader of stdout went away (as Python's own recipe)
BROKEN_PIPE_EXIT = 1


def stdout_closed() -> int:
    """On BrokenPipeError: point stdout at /dev/null, so the interpreter's last flush at exit
    does not fail a second time, and return the exit code. No traceback, no message (the
    reader asked for no more)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout without a file descriptor (captured in tests)
        pass
    return BROKEN_PIPE_EXIT
