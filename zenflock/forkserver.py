"""Fork server: processes of one host forked from one preloaded parent, so that the pages
of numpy, scipy (through filterpy), zenoh and pymavlink are shared copy-on-write instead of
loaded once per process (an agent's RSS counts them, its PSS only its share).

`python -m zenflock.forkserver --fd N --preload onboard.agent` imports the modules, runs
`gc.freeze()` (so the collector does not write to the preloaded objects and unshare their
pages) and prints ``FORKSERVER READY ...``. It then serves requests on the SOCK_SEQPACKET
socket N (one end of a socketpair made by `zenflock up`): each request is a JSON object
(the entry ``module:function``, its argv, the environment, the working directory, the
command line the child shows in /proc/PID/cmdline) with two file descriptors attached
(the child's stdout and stderr). The server forks; the child forks again and exits, so
the grandchild (the real process) is adopted by the requester, which made itself a child
subreaper (`set_child_subreaper`): the requester is its parent, signals and waits for it
like any child and reads its exit status. The grandchild starts its own session (pgid =
pid, as ``start_new_session``), takes the given stdout/stderr/environment/cwd, and exits
with what ``function(argv)`` returns. The reply is ``{"pid": N}`` or ``{"error": ...}``.

Zenoh's Rust runtime and any thread do not survive a fork: nothing here opens a session,
socket or thread before forking; a Python thread found running (after the preload or at a
request) is a refusal that names it and the import that started it. Native threads that
are not Python's (OpenBLAS's pool: it registers its own fork handlers) are only counted.

Memory: a forked child's RSS counts every anonymous page the server holds at the fork (the
preload's Python objects and malloc heap, ~70 MB for the agent) plus what the child touches
and allocates itself. The server limits glibc's malloc arenas (`tune_malloc`, inherited by
the children: an agent's ~20 threads would otherwise take an arena each) and gives the free
pages of its heap back before each fork (`trim_malloc`); `ZENFLOCK_FORKSERVER_MALLOC=0`
leaves malloc as glibc sets it. ``ZENFLOCK_FORKSERVER_MEMORY=S[:trace]`` in a child's
environment makes it report its own memory S seconds after the fork (`memory_report`).

The server ends at EOF on its socket (the requester closed it or died) or at SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import ctypes
import gc
import importlib
import io
import json
import logging
import os
import signal
import socket
import sys
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from zenflock.errors import ZenflockError

log = logging.getLogger("zenflock.forkserver")

#: What `python -m MODULE` runs, for the modules the server may run: MODULE -> "module:function".
ENTRIES = {"onboard": "onboard.agent:main"}
#: Largest request (JSON bytes: argv and environment).
MAX_REQUEST_BYTES = 1 << 20
READY_PREFIX = "FORKSERVER READY"
#: Set (not 0) in a child's environment: at its exit it names the modules it imported after the fork.
REPORT_ENV = "ZENFLOCK_FORKSERVER_REPORT"
#: "S" or "S:trace" in a child's environment: S seconds after the fork it writes one line to
#: stderr on its memory (`memory_report`); ":trace" also traces the Python allocations made
#: after the fork (tracemalloc, which costs memory itself) and names the largest sites.
MEMORY_ENV = "ZENFLOCK_FORKSERVER_MEMORY"
#: Set to 0 in the fork server's environment: glibc malloc as it comes (no `tune_malloc`).
MALLOC_ENV = "ZENFLOCK_FORKSERVER_MALLOC"
#: glibc malloc arenas the server and its children may have (M_ARENA_MAX; glibc's default is
#: 8 per core). Each thread that allocates gets an arena of its own up to that limit, and an
#: agent runs ~20 threads (zenoh's runtime, one per Python callback of zenoh-python). With 2
#: an agent's RSS was 1.1-1.5 MB lower (10-agent runs, 3 interleaved pairs, medians: realtime
#: 116.4 -> 115.3 MB, lockstep 115.7 -> 114.1 MB) and its CPU per lockstep tick no higher.
MALLOC_ARENA_MAX = 2
_M_ARENA_MAX = -8  # mallopt's parameter number (malloc.h)
_PR_SET_CHILD_SUBREAPER = 36
_PR_GET_CHILD_SUBREAPER = 37


class ForkRefusedError(ZenflockError):
    """The fork server cannot fork safely (a thread is running) or cannot run a request."""


# ---------------------------------------------------------------------- threads


def native_threads() -> int:
    """Threads of this process as the kernel counts them (Python's and native ones)."""
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return threading.active_count()


def check_fork_safe(*, started_by: dict[str, str] | None = None) -> None:
    """Raise ForkRefusedError naming every Python thread running besides the main one (and
    the import that started it, from `started_by`: thread name -> module)."""
    if threading.active_count() == 1:
        return
    named = []
    for t in threading.enumerate():
        if t is threading.main_thread():
            continue
        target = getattr(t, "_target", None)
        what = f"{getattr(target, '__module__', '?')}.{getattr(target, '__qualname__', '?')}" if target else type(t).__qualname__
        by = (started_by or {}).get(t.name)
        named.append(f"{t.name!r} ({what})" + (f", started while importing {by}" if by else ""))
    raise ForkRefusedError(f"{threading.active_count()} threads running, a fork would lose all but one: "
                           + "; ".join(named))


# ---------------------------------------------------------------------- the child's command line


def _arg_area() -> tuple[int, int] | None:
    """(arg_start, arg_end) of this process's argv strings (/proc/self/stat fields 48, 49)."""
    try:
        fields = Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()
        return int(fields[45]), int(fields[46])
    except (OSError, IndexError, ValueError):
        return None


def set_cmdline(argv: Sequence[str]) -> bool:
    """Write argv over this process's original argv strings, so that /proc/PID/cmdline
    (ps, tools that find a process by its command line) shows it; cut to the room the
    original command line left (the fork server is started with room to spare). Whether
    all of it fit."""
    area = _arg_area()
    if area is None:
        return False
    start, end = area
    room = end - start
    data = b"\0".join(a.encode("utf-8", "surrogateescape") for a in argv) + b"\0"
    fits = len(data) <= room
    data = data[:room - 1] + b"\0" if not fits else data + b"\0" * (room - len(data))
    ctypes.memmove(start, data, room)
    return fits


# ---------------------------------------------------------------------- memory


def _libc() -> Any:
    try:
        return ctypes.CDLL(None)
    except OSError:
        return None


class _MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                                "fsmblks", "uordblks", "fordblks", "keepcost")]


def malloc_stats_mb() -> dict[str, float] | None:
    """glibc malloc over all its arenas (mallinfo2): "in_use_mb" (allocated chunks, mmapped
    ones included), "free_mb" (free chunks kept), "mmapped_mb"; None without glibc >= 2.33."""
    fn = getattr(_libc(), "mallinfo2", None)
    if fn is None:
        return None
    fn.restype = _MallInfo2
    mi = fn()
    mb = 1 / 2**20
    return {"in_use_mb": (mi.uordblks + mi.hblkhd) * mb, "free_mb": mi.fordblks * mb, "mmapped_mb": mi.hblkhd * mb}


def tune_malloc(*, arena_max: int = MALLOC_ARENA_MAX) -> str:
    """Limit glibc's malloc arenas to `arena_max` in this process and so in every process
    it forks (they inherit malloc's settings), unless the environment sets the limit
    (MALLOC_ARENA_MAX, GLIBC_TUNABLES) or `MALLOC_ENV` is 0; what was done, in words."""
    if os.environ.get(MALLOC_ENV, "") == "0":
        return f"glibc defaults ({MALLOC_ENV}=0)"
    if "MALLOC_ARENA_MAX" in os.environ or "arena_max" in os.environ.get("GLIBC_TUNABLES", ""):
        return "arenas as the environment sets them"
    libc = _libc()
    if libc is None or not hasattr(libc, "mallopt") or libc.mallopt(_M_ARENA_MAX, arena_max) != 1:
        return "glibc defaults (no mallopt)"
    return f"arena_max={arena_max}"


def trim_malloc() -> bool:
    """Give the free pages of glibc malloc's heap back to the kernel (malloc_trim(0)), so
    that a child forked next does not count them in its RSS; whether any were."""
    libc = _libc()
    if libc is None or not hasattr(libc, "malloc_trim") or os.environ.get(MALLOC_ENV, "") == "0":
        return False
    return bool(libc.malloc_trim(0))


def _rollup_kb() -> dict[str, int]:
    """/proc/self/smaps_rollup's fields, in kB (empty when unreadable)."""
    kb: dict[str, int] = {}
    with contextlib.suppress(OSError):
        for line in Path("/proc/self/smaps_rollup").read_text().splitlines():
            parts = line.split()
            if len(parts) >= 2 and parts[0].endswith(":") and parts[1].isdigit():
                kb[parts[0][:-1]] = int(parts[1])
    return kb


def memory_report(*, blocks_at_fork: int | None = None, top: int = 0) -> str:
    """One line on this process's memory: RSS / PSS / anonymous / private MB (smaps_rollup;
    the benchmark breaks them down by mapping from outside, `zenflock.bench.measure`),
    Python's allocated blocks (and their growth since the fork), glibc malloc's use, the
    threads; with `top`, the largest sites of the Python allocations tracemalloc traced
    (those made since it started)."""
    import tracemalloc

    kb = _rollup_kb()
    private = kb.get("Private_Clean", 0) + kb.get("Private_Dirty", 0)
    parts = [f"rss {kb.get('Rss', 0) / 1024:.1f} pss {kb.get('Pss', 0) / 1024:.1f} anon {kb.get('Anonymous', 0) / 1024:.1f} "
             f"private {private / 1024:.1f} MB"]
    blocks = sys.getallocatedblocks()
    parts.append(f"python blocks {blocks}" + (f" ({blocks - blocks_at_fork:+d} since the fork)" if blocks_at_fork else ""))
    m = malloc_stats_mb()
    if m is not None:
        parts.append(f"malloc in use {m['in_use_mb']:.1f} MB, free {m['free_mb']:.1f} MB")
    parts.append(f"threads {native_threads()}")
    if top and tracemalloc.is_tracing():
        snap = tracemalloc.take_snapshot().filter_traces([tracemalloc.Filter(False, tracemalloc.__file__)])
        stats = snap.statistics("lineno")
        parts.append(f"traced since the fork {sum(st.size for st in stats) / 2**20:.2f} MB, largest: "
                     + "; ".join(f"{st.size / 2**20:.2f} MB {st.count} x {st.traceback[0].filename}:{st.traceback[0].lineno}"
                                 for st in stats[:top]))
    return "; ".join(parts)


def _start_memory_report(spec: str) -> None:
    """In a child: `MEMORY_ENV` = "S[:trace]": report `memory_report` to stderr after S s
    (a daemon thread; the child's own threads are its own business after the fork)."""
    delay, _, what = spec.partition(":")
    try:
        delay_s = float(delay)
    except ValueError:
        print(f"zenflock.forkserver: {MEMORY_ENV}={spec!r}: not 'S' or 'S:trace'", file=sys.stderr)
        return
    blocks = sys.getallocatedblocks()
    if what == "trace":
        import tracemalloc

        tracemalloc.start(1)

    def report() -> None:
        time.sleep(delay_s)
        print(f"zenflock.forkserver: memory {delay_s:g} s after the fork: "
              f"{memory_report(blocks_at_fork=blocks, top=15 if what == 'trace' else 0)}", file=sys.stderr, flush=True)

    threading.Thread(target=report, name="forkserver-memory-report", daemon=True).start()


# ---------------------------------------------------------------------- server


def _resolve(entry: str, preloaded: Sequence[str]) -> Callable[[list[str]], int]:
    module, _, func = entry.partition(":")
    if module not in preloaded or module not in sys.modules:
        raise ForkRefusedError(f"entry {entry!r}: module {module!r} is not preloaded (preloaded: {list(preloaded)})")
    fn = getattr(sys.modules[module], func, None)
    if not callable(fn):
        raise ForkRefusedError(f"entry {entry!r}: {module} has no function {func!r}")
    return fn


def _run_child(fn: Callable[[list[str]], int], req: dict[str, Any], out_fd: int, err_fd: int,
               close_fds: Sequence[int]) -> None:
    """In the grandchild: become the process `req` asks for, run fn(argv), exit. Never returns."""
    code = 1
    try:
        os.setsid()  # own session and process group, as start_new_session
        devnull = os.open(os.devnull, os.O_RDONLY)
        os.dup2(devnull, 0)
        os.dup2(out_fd, 1)
        os.dup2(err_fd, 2)
        for fd in {devnull, out_fd, err_fd, *close_fds} - {0, 1, 2}:
            with contextlib.suppress(OSError):
                os.close(fd)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.pthread_sigmask(signal.SIG_SETMASK, [])
        sys.stdout = io.TextIOWrapper(io.FileIO(1, "w", closefd=False), line_buffering=True, write_through=True)
        sys.stderr = io.TextIOWrapper(io.FileIO(2, "w", closefd=False), errors="backslashreplace",
                                      line_buffering=True, write_through=True)
        os.environ.clear()
        os.environ.update(req.get("env") or {})
        if req.get("cwd"):
            os.chdir(req["cwd"])
        title = list(req.get("cmdline") or [])
        if title:
            set_cmdline(title)
            sys.argv = title[2:] if title[1:2] == ["-m"] else title[1:]
        logging.getLogger().handlers.clear()  # the entry configures its own logging
        if "numpy" in sys.modules:  # a fresh process seeds numpy's global generator anew
            sys.modules["numpy"].random.seed()
        before = set(sys.modules)
        if os.environ.get(MEMORY_ENV):
            _start_memory_report(os.environ[MEMORY_ENV])
        code = int(fn(list(req["argv"])) or 0)
        if os.environ.get(REPORT_ENV, "") not in ("", "0"):  # what a better preload would hold
            late = sorted(set(sys.modules) - before)
            print(f"zenflock.forkserver: {len(late)} modules imported after the fork: {' '.join(late)}",
                  file=sys.stderr)
    except SystemExit as e:
        if e.code is None or isinstance(e.code, int):
            code = e.code or 0
        else:
            print(e.code, file=sys.stderr)
            code = 1
    except KeyboardInterrupt:
        code = 130
    except BaseException:  # the child's last word, then exit
        traceback.print_exc()
        code = 1
    finally:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code & 0xFF)


def fork_child(fn: Callable[[list[str]], int], req: dict[str, Any], out_fd: int, err_fd: int,
               close_fds: Sequence[int]) -> int:
    """Fork the process `req` asks for (through an intermediate that exits at once, so the
    requester, a child subreaper, adopts it); its pid."""
    gc.collect()
    gc.freeze()
    trim_malloc()
    r, w = os.pipe()
    mid = os.fork()
    if mid == 0:  # the intermediate
        try:
            os.close(r)
            pid = os.fork()
            if pid == 0:
                os.close(w)
                _run_child(fn, req, out_fd, err_fd, close_fds)
            os.write(w, str(pid).encode())
        finally:
            os._exit(0)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        text = f.read()
    os.waitpid(mid, 0)
    if not text:
        raise ForkRefusedError("the intermediate process could not fork")
    return int(text)


def serve(sock: socket.socket, *, preloaded: Sequence[str], started_by: dict[str, str]) -> int:
    """Answer fork requests on sock until EOF; 0."""
    while True:
        try:
            msg, fds, _flags, _addr = socket.recv_fds(sock, MAX_REQUEST_BYTES, 4)
        except InterruptedError:
            continue
        if not msg:
            return 0
        try:
            try:
                req = json.loads(msg)
                if len(fds) != 2:
                    raise ForkRefusedError(f"a request needs 2 file descriptors (stdout, stderr), got {len(fds)}")
                fn = _resolve(str(req["entry"]), preloaded)
                check_fork_safe(started_by=started_by)
                pid = fork_child(fn, req, fds[0], fds[1], close_fds=[sock.fileno()])
                reply: dict[str, Any] = {"pid": pid}
                print(f"forked {req['entry']} pid {pid}: {' '.join(req.get('argv', []))[:200]}", file=sys.stderr,
                      flush=True)
            except (ForkRefusedError, KeyError, ValueError, OSError) as e:
                reply = {"error": str(e)}
                print(f"refused: {e}", file=sys.stderr, flush=True)
            sock.send(json.dumps(reply).encode())
        finally:
            for fd in fds:
                os.close(fd)


def preload(modules: Sequence[str]) -> dict[str, str]:
    """Import the modules; {thread name: module whose import started it}."""
    started_by: dict[str, str] = {}
    for m in modules:
        before = {t.name for t in threading.enumerate()}
        importlib.import_module(m)
        for t in threading.enumerate():
            if t.name not in before:
                started_by[t.name] = m
    return started_by


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m zenflock.forkserver", description=__doc__.split("\n\n")[0])
    p.add_argument("--fd", type=int, required=True, help="the SOCK_SEQPACKET socket to serve (inherited)")
    p.add_argument("--preload", action="append", default=[], help="module to import before forking (repeatable)")
    p.add_argument("--cmdline-room", default="", help="ignored: room for the children's command lines")
    ns = p.parse_args(argv)
    sock = socket.socket(fileno=ns.fd)
    t0 = time.monotonic()
    malloc = tune_malloc()
    modules = ns.preload or [e.partition(":")[0] for e in ENTRIES.values()]
    try:
        started_by = preload(modules)
        check_fork_safe(started_by=started_by)
    except ForkRefusedError as e:
        print(f"zenflock.forkserver: refused: {e}", file=sys.stderr, flush=True)
        return 2
    gc.collect()
    gc.freeze()
    print(f"{READY_PREFIX} pid={os.getpid()} preloaded={','.join(modules)} modules={len(sys.modules)} "
          f"import_s={time.monotonic() - t0:.2f} native_threads={native_threads()} malloc={malloc.replace(' ', '_')}",
          flush=True)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    try:
        code = serve(sock, preloaded=modules, started_by=started_by)
    except KeyboardInterrupt:
        code = 0
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # done: a late SIGINT does not change the code
    return code


# ---------------------------------------------------------------------- requester side


def set_child_subreaper(on: bool) -> bool | None:
    """Make this process a child subreaper (prctl PR_SET_CHILD_SUBREAPER), so that the
    orphaned grandchildren of the fork server become its children; the previous setting,
    None if the kernel refused."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        prev = ctypes.c_int(0)
        if libc.prctl(_PR_GET_CHILD_SUBREAPER, ctypes.byref(prev), 0, 0, 0) != 0:
            return None
        if libc.prctl(_PR_SET_CHILD_SUBREAPER, int(on), 0, 0, 0) != 0:
            return None
        return bool(prev.value)
    except (OSError, AttributeError):
        return None


def parent_of(pid: int) -> int | None:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return None


class ForkedProcess:
    """A process the fork server forked and this process adopted: what `zenflock up` uses
    of asyncio.subprocess.Process (pid, returncode, stdout, wait, send_signal)."""

    def __init__(self, pid: int, stdout: asyncio.StreamReader) -> None:
        self.pid = pid
        self.stdout: asyncio.StreamReader | None = stdout
        self.returncode: int | None = None
        self._loop = asyncio.get_running_loop()
        self._exited = self._loop.create_future()
        self._pidfd: int | None = None
        try:
            self._pidfd = os.pidfd_open(pid)
            self._loop.add_reader(self._pidfd, self._reap)
        except (OSError, AttributeError):  # no pidfd: poll
            self._loop.call_later(0.05, self._poll)
        self._reap()

    def _reap(self) -> None:
        if self.returncode is not None:
            return
        try:
            got, status = os.waitpid(self.pid, os.WNOHANG)
        except ChildProcessError:  # not ours (cannot happen once adopted): gone, code unknown
            got, status = self.pid, 255 << 8
        if got == 0:
            return
        self.returncode = os.waitstatus_to_exitcode(status)
        if self._pidfd is not None:
            self._loop.remove_reader(self._pidfd)
            os.close(self._pidfd)
            self._pidfd = None
        if not self._exited.done():
            self._exited.set_result(self.returncode)

    def _poll(self) -> None:
        self._reap()
        if self.returncode is None:
            self._loop.call_later(0.05, self._poll)

    async def wait(self) -> int:
        await asyncio.shield(self._exited)
        assert self.returncode is not None
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.returncode is None:
            os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class ForkServerClient:
    """The requester's end of a fork server's socket (`zenflock up`)."""

    def __init__(self, sock: socket.socket, *, server_pid: int, entries: dict[str, str] | None = None) -> None:
        self.sock = sock
        self.server_pid = server_pid
        #: ``python -m MODULE`` -> "module:function" the server runs for it (default ENTRIES)
        self.entries = dict(ENTRIES if entries is None else entries)
        self._lock = asyncio.Lock()

    def accepts(self, argv: Sequence[str]) -> str | None:
        """The entry of a ``python -m MODULE ...`` command line the server can run, else None."""
        if len(argv) >= 3 and argv[0] == sys.executable and argv[1] == "-m" and argv[2] in self.entries:
            return self.entries[argv[2]]
        return None

    def _request(self, req: dict[str, Any], fds: list[int]) -> dict[str, Any]:
        socket.send_fds(self.sock, [json.dumps(req).encode()], fds)
        reply = self.sock.recv(MAX_REQUEST_BYTES)
        if not reply:
            raise ForkRefusedError(f"the fork server (pid {self.server_pid}) closed its socket")
        out: dict[str, Any] = json.loads(reply)
        return out

    async def start(self, argv: Sequence[str], *, env: dict[str, str], stderr_fd: int,
                    cwd: str | None = None) -> ForkedProcess:
        """Fork `argv` (a ``python -m MODULE ...`` line of `ENTRIES`) with stdout into a
        pipe read here and stderr to stderr_fd; the adopted process."""
        entry = self.accepts(argv)
        if entry is None:
            raise ForkRefusedError(f"the fork server runs only python -m {'|'.join(self.entries)}, "
                                   f"not {list(argv[:3])}")
        loop = asyncio.get_running_loop()
        r, w = os.pipe()
        try:
            req = {"entry": entry, "argv": list(argv[3:]), "env": env, "cwd": cwd or os.getcwd(),
                   "cmdline": list(argv)}
            async with self._lock:
                reply = await loop.run_in_executor(None, self._request, req, [w, stderr_fd])
        except BaseException:
            os.close(r)
            raise
        finally:
            os.close(w)
        if "pid" not in reply:
            os.close(r)
            raise ForkRefusedError(f"fork server: {reply.get('error', reply)}")
        pid = int(reply["pid"])
        if parent_of(pid) != os.getpid():
            os.close(r)
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
            raise ForkRefusedError(f"forked pid {pid} was not adopted by this process (is it a child subreaper?)")
        reader = asyncio.StreamReader(limit=2**16, loop=loop)
        await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader, loop=loop), os.fdopen(r, "rb", 0))
        return ForkedProcess(pid, reader)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.close()


def command_room(argvs: Sequence[Sequence[str]]) -> int:
    """Bytes the fork server's own command line must hold for the children's ones."""
    need = max((sum(len(a.encode()) + 1 for a in argv) for argv in argvs), default=0)
    return max(1024, need + 256)


if __name__ == "__main__":
    sys.exit(main())
