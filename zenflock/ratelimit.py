"""Rate limits: the token bucket of every command queryable (agent and bridge) and the
rate-limited warning log of every process.

`TokenBucket(rate_per_s, burst)` admits `burst` requests at once and `rate_per_s` on
average after that; `allow(now_s)` takes the time from the caller (seconds of a monotonic
clock), so it is pure and unit-tested without sleeping.
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter

__all__ = ["COMMAND_BURST", "COMMAND_RATE_PER_S", "RateLimitedLog", "TokenBucket"]

#: Commands per second a node serves on average (a ground station sends ~1 per second;
#: a scripted run a few at once) and the burst it takes at once.
COMMAND_RATE_PER_S = 20.0
COMMAND_BURST = 40


class TokenBucket:
    """`burst` tokens, refilled at `rate_per_s`; one token per admitted request."""

    def __init__(self, rate_per_s: float = COMMAND_RATE_PER_S, burst: int = COMMAND_BURST) -> None:
        if not (math.isfinite(rate_per_s) and rate_per_s > 0):
            raise ValueError(f"rate_per_s must be > 0, got {rate_per_s}")
        if burst < 1:
            raise ValueError(f"burst must be >= 1, got {burst}")
        self.rate_per_s = float(rate_per_s)
        self.burst = int(burst)
        self._tokens = float(burst)
        self._t: float | None = None
        self.refused = 0

    def allow(self, now_s: float) -> bool:
        """Admit one request at `now_s` (s, monotonic) if a token is left."""
        if self._t is not None and now_s > self._t:
            self._tokens = min(float(self.burst), self._tokens + (now_s - self._t) * self.rate_per_s)
        self._t = now_s if self._t is None else max(self._t, now_s)
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        self.refused += 1
        return False


class RateLimitedLog:
    """A repeated warning logged at most once per key every `period_s` (s, monotonic), with
    how many times it happened so far: `warning(key, fmt, *args)` as `logging` takes them."""

    def __init__(self, logger: logging.Logger, period_s: float = 5.0) -> None:
        self.logger = logger
        self.period_s = period_s
        self._last: dict[str, float] = {}
        self.counts: Counter[str] = Counter()

    def warning(self, key: str, fmt: str, *args: object) -> None:
        self.counts[key] += 1
        now = time.monotonic()
        last = self._last.get(key)
        if last is not None and now - last < self.period_s:
            return
        self._last[key] = now
        self.logger.warning(fmt + " (x%d so far)", *args, self.counts[key])
