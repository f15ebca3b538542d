"""A token bucket per demonstration source, so no one source can fill the store with junk.

Each source (the `source` of a `Demonstration`: tablet, dialogue, ...) may send `burst`
demonstrations at once and `rate` per second on average after that; over it, the learner
answers `rate_limited` (and says when to try again) before it checks or stores anything.
Every attempt counts, accepted or not, so junk costs the sender its own budget only. With
trusted source keys (sources.py) the source is authenticated by its signature; without them
it is what the sender claims. With the router's ACL only the tablet and dialogue-manager
identities can put demonstrations at all. At most `max_sources` buckets are
kept (the least recently used go first).
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable

__all__ = ["RateLimiter"]


class RateLimiter:
    """`take(source)` -> 0.0 if allowed now, else the seconds until it would be."""

    def __init__(
        self,
        rate: float,
        burst: int,
        max_sources: int = 1024,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if rate <= 0 or burst < 1:
            raise ValueError(f"rate must be > 0 and burst >= 1, got {rate}, {burst}")
        self.rate, self.burst, self.max_sources = float(rate), int(burst), max_sources
        self._clock = clock
        self._buckets: OrderedDict[str, tuple[float, float]] = OrderedDict()  # tokens, at
        self._lock = threading.Lock()

    def take(self, source: str) -> float:
        now = self._clock()
        with self._lock:
            tokens, at = self._buckets.pop(source, (float(self.burst), now))
            tokens = min(float(self.burst), tokens + (now - at) * self.rate)
            wait = 0.0
            if tokens >= 1.0:
                tokens -= 1.0
            else:
                wait = (1.0 - tokens) / self.rate
            self._buckets[source] = (tokens, now)
            while len(self._buckets) > self.max_sources:
                self._buckets.popitem(last=False)
            return wait
