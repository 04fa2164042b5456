"""Measurement helpers shared by the benchmarks: percentiles, the machine, /proc readers.

Times are nanoseconds from `time.perf_counter_ns` unless a name says otherwise; figures
leave this module in microseconds (`_us`), megabytes (`_mb`, 2**20 bytes) or cores
(CPU seconds per wall second).
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
import socket
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

CLK_TCK = os.sysconf("SC_CLK_TCK")


def pct(sorted_values: Sequence[float], q: float) -> float:
    """The q-quantile (0..1) of already sorted values, nearest rank (no interpolation)."""
    if not sorted_values:
        return float("nan")
    k = min(len(sorted_values) - 1, max(0, round(q * (len(sorted_values) - 1))))
    return float(sorted_values[k])


@dataclass(frozen=True, slots=True)
class Dist:
    """p50 / p99 / mean / min of a sample of durations, in microseconds."""

    p50_us: float
    p99_us: float
    mean_us: float
    min_us: float
    n: int

    @classmethod
    def of_ns(cls, samples_ns: Sequence[int | float]) -> Dist:
        s = sorted(samples_ns)
        n = len(s)
        return cls(p50_us=pct(s, 0.5) / 1e3, p99_us=pct(s, 0.99) / 1e3,
                   mean_us=(sum(s) / n / 1e3) if n else float("nan"),
                   min_us=(s[0] / 1e3) if n else float("nan"), n=n)

    def as_dict(self) -> dict[str, float | int]:
        return {"p50_us": self.p50_us, "p99_us": self.p99_us, "mean_us": self.mean_us,
                "min_us": self.min_us, "n": self.n}


def spread(values: Sequence[float]) -> float:
    """Noise figure of repeated block medians: (max - min) / median."""
    s = sorted(values)
    if not s or pct(s, 0.5) == 0:
        return float("nan")
    return (s[-1] - s[0]) / pct(s, 0.5)


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def loadavg() -> tuple[float, float, float]:
    return os.getloadavg()


def machine() -> dict[str, object]:
    """What the figures were measured on."""
    mem_kb = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                mem_kb = int(line.split()[1])
    except OSError:
        pass
    return {
        "cpu_model": cpu_model(),
        "cores": os.cpu_count(),
        "memory_mb": round(mem_kb / 1024) if mem_kb else None,
        "kernel": platform.release(),
        "python": sys.version.split()[0],
        "python_implementation": platform.python_implementation(),
        "zenoh": _version("eclipse-zenoh"),
        "numpy": _version("numpy"),
        "scipy": _version("scipy"),
        "filterpy": _version("filterpy"),
        "pymavlink": _version("pymavlink"),
        "hostname": socket.gethostname(),
        "loadavg_at_start": loadavg(),
    }


# ---------------------------------------------------------------------- /proc readers

def proc_cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a live process (None once it is gone)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text.rsplit(")", 1)[1].split()
    # fields[0] is the state (field 3); utime and stime are fields 14 and 15
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def smaps_rollup_mb(pid: int) -> dict[str, float] | None:
    """{"rss_mb", "pss_mb", "uss_mb"} of a live process from /proc/<pid>/smaps_rollup."""
    try:
        text = Path(f"/proc/{pid}/smaps_rollup").read_text()
    except OSError:
        return None
    kb: dict[str, int] = {}
    for line in text.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].endswith(":") and parts[1].isdigit():
            kb[parts[0][:-1]] = int(parts[1])
    uss = kb.get("Private_Clean", 0) + kb.get("Private_Dirty", 0)
    return {"rss_mb": kb.get("Rss", 0) / 1024, "pss_mb": kb.get("Pss", 0) / 1024, "uss_mb": uss / 1024}


def system_cpu() -> tuple[float, float]:
    """(busy, total) jiffies of all CPUs since boot, from /proc/stat."""
    first = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    vals = [int(v) for v in first[:8]]
    idle = vals[3] + vals[4]  # idle + iowait
    total = sum(vals)
    return float(total - idle), float(total)


class CpuWindow:
    """Cores busy on the whole machine between `start()` and `stop()` (all processes)."""

    def __init__(self) -> None:
        self._b0 = self._t0 = 0.0
        self.cores_busy = float("nan")

    def start(self) -> None:
        self._b0, self._t0 = system_cpu()

    def stop(self) -> float:
        b1, t1 = system_cpu()
        n = os.cpu_count() or 1
        self.cores_busy = (b1 - self._b0) / max(t1 - self._t0, 1.0) * n
        return self.cores_busy


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def udp_ports_free(ports: Sequence[int]) -> bool:
    for p in ports:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", p))
            except OSError:
                return False
    return True


#: What a mapping of /proc/PID/smaps is, by its path: (category, substring of the path);
#: first match wins. Anonymous mappings without a path are "anon" (glibc's thread arenas,
#: Python's obmalloc arenas, thread stacks, numpy's large buffers).
SMAPS_CATEGORIES: tuple[tuple[str, str], ...] = (
    ("heap", "[heap]"),
    ("stack", "[stack]"),
    ("kernel", "[v"),  # [vdso], [vvar], [vsyscall]
    ("libpython", "libpython"),
    ("zenoh", "zenoh"),
    ("openblas", "openblas"),
    ("scipy", "/scipy"),
    ("numpy", "/numpy"),
    ("crypto", "libcrypto"),
    ("crypto", "libssl"),
    ("crypto", "cryptography"),
    ("python_ext", "lib-dynload"),
    ("python_ext", "site-packages"),
    ("libc", "/libc."),
    ("libc", "/libm."),
    ("libc", "/ld-linux"),
)


def smaps_category(path: str) -> str:
    """The category (`SMAPS_CATEGORIES`) of a mapping's path; "anon" without one, "other"
    for a file matched by none (other shared libraries, locale data)."""
    if not path:
        return "anon"
    for cat, needle in SMAPS_CATEGORIES:
        if needle in path:
            return cat
    return "other"


def smaps_breakdown_mb(pid: int) -> dict[str, dict[str, float]] | None:
    """Per category of mapping (`smaps_category`) of a live process, from /proc/PID/smaps:
    {"rss_mb", "pss_mb", "private_mb" (Private_Clean + Private_Dirty), "private_dirty_mb",
    "shared_mb", "mappings"}; "total" sums them. None once the process is gone. Read line
    by line: a process can report on itself without a transient copy of its smaps."""
    fields = {"Rss": ("rss_mb",), "Pss": ("pss_mb",), "Private_Clean": ("private_mb",),
              "Private_Dirty": ("private_mb", "private_dirty_mb"), "Shared_Clean": ("shared_mb",),
              "Shared_Dirty": ("shared_mb",)}
    out: dict[str, dict[str, float]] = {}
    cur: dict[str, float] | None = None
    try:
        with open(f"/proc/{pid}/smaps") as f:
            for line in f:
                key, _, rest = line.partition(" ")
                if key.endswith(":"):
                    if cur is not None and key[:-1] in fields:
                        mb = int(rest.split(None, 1)[0]) / 1024
                        for name in fields[key[:-1]]:
                            cur[name] += mb
                    continue
                if "-" in key:  # a mapping's header: range perms offset dev inode [path]
                    parts = line.split(None, 5)
                    cat = smaps_category(parts[5].strip() if len(parts) > 5 else "")
                    cur = out.setdefault(cat, {"rss_mb": 0.0, "pss_mb": 0.0, "private_mb": 0.0,
                                               "private_dirty_mb": 0.0, "shared_mb": 0.0, "mappings": 0})
                    cur["mappings"] += 1
    except (OSError, ValueError, IndexError):
        return None
    total = {k: sum(c[k] for c in out.values()) for k in ("rss_mb", "pss_mb", "private_mb", "private_dirty_mb",
                                                          "shared_mb", "mappings")}
    out["total"] = total
    return out
