"""The learner's `LoadPlan`: which characters it holds, trains and queues, and when each comes.

`PlanTracker` keeps every character's state and the seconds each training took; its
estimate for a character on its way is its share of the data (samples) times the seconds per
sample measured so far (before the first training ends: PRIOR_S_PER_SAMPLE), queued ones
after those before them. Snapshots still being read from disk at start (`loading`) come
first, each after the mean time a file took so far (LOAD_PRIOR_S before the first). Each
change is handed to `publish` (the learner puts it on `quill/learner/plan`,
quill.messages.readiness).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from quill.messages.readiness import CharPlan, LoadPlan

__all__ = ["LOAD_PRIOR_S", "MIN_ETA_S", "PRIOR_S_PER_SAMPLE", "PlanTracker"]

PRIOR_S_PER_SAMPLE = 0.1  # UJI v1 letters (18 samples, 4 trees) train in about 2 s here
MIN_ETA_S = 0.5
LOAD_PRIOR_S = 1.0  # seconds to read and check one snapshot file, until one was measured
DEFAULT_SAMPLES = 20


class PlanTracker:
    """Per character: held / training / queued / failed, and the estimate (module docstring)."""

    def __init__(self, publish: Callable[[LoadPlan], None]) -> None:
        self.publish = publish
        self.complete = False
        self._states: dict[str, str] = {}
        self._samples: dict[str, int] = {}
        self._started: dict[str, float] = {}
        self._spent = [0.0, 0]  # seconds, samples of finished trainings
        self._load_started = 0.0
        self._loaded = 0
        self._lock = threading.Lock()

    def loading(self, chars: list[str]) -> None:
        """`chars` are being read from disk (in this order)."""
        with self._lock:
            self._load_started, self._loaded = time.monotonic(), 0
        self._set(chars, "loading")

    def held(self, *chars: str) -> None:
        with self._lock:
            self._loaded += sum(self._states.get(c) == "loading" for c in chars)
        self._set(chars, "held")

    def loaded_all(self) -> None:
        """Reading from disk is over: a file that did not load is not coming."""
        with self._lock:
            stale = [c for c, s in self._states.items() if s == "loading"]
            for char in stale:
                del self._states[char]
        self.publish(self.plan())

    def queued(self, chars: list[str], samples: dict[str, int] | None = None) -> None:
        with self._lock:
            self._samples.update(samples or {})
        self._set(chars, "queued")

    def training(self, char: str) -> None:
        with self._lock:
            self._started[char] = time.monotonic()
        self._set([char], "training")

    def done(self, char: str, ok: bool = True) -> None:
        with self._lock:
            started = self._started.pop(char, None)
            if ok and started is not None:
                self._spent[0] += time.monotonic() - started
                self._spent[1] += self._samples.get(char, DEFAULT_SAMPLES)
        self._set([char], "held" if ok else "failed")

    def finish(self) -> None:
        """The list of characters is final (the data was read)."""
        with self._lock:
            self.complete = True
        self.publish(self.plan())

    def _set(self, chars, state: str) -> None:
        with self._lock:
            for char in chars:
                self._states[char] = state
        self.publish(self.plan())

    def _predicted(self, char: str) -> float:
        seconds, samples = self._spent
        rate = seconds / samples if samples else PRIOR_S_PER_SAMPLE
        return rate * self._samples.get(char, DEFAULT_SAMPLES)

    def plan(self) -> LoadPlan:
        now = time.monotonic()
        with self._lock:
            per_file = (now - self._load_started) / self._loaded if self._loaded else LOAD_PRIOR_S
            reading = [c for c, s in self._states.items() if s == "loading"]
            etas = {c: max(MIN_ETA_S, (k + 1) * per_file) for k, c in enumerate(reading)}
            ahead = len(reading) * per_file
            rows = []
            training = [c for c, s in self._states.items() if s == "training"]
            for char in training:
                left = self._predicted(char) - (now - self._started.get(char, now))
                ahead = max(ahead, left)
            ahead = max(ahead, len(reading) * per_file)
            for char, state in sorted(self._states.items()):
                eta = None
                if state == "training":
                    left = self._predicted(char) - (now - self._started.get(char, now))
                    eta = max(MIN_ETA_S, left)
                rows.append(CharPlan(char=char, state=state, eta_s=eta))
            order = [c for c, s in self._states.items() if s == "queued"]
            for char in order:  # in queue order: each after those before it
                ahead += self._predicted(char)
                etas[char] = max(MIN_ETA_S, ahead)
            rows = [
                r.model_copy(update={"eta_s": etas[r.char]}) if r.char in etas else r for r in rows
            ]
            return LoadPlan(time_ns=time.time_ns(), complete=self.complete, chars=rows)
