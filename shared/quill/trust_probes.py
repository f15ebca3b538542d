"""Attacks and faults of issue 14, as measurements against a running system (for the tests and
for `quill bench trust`).

- `forged_snapshots_accepted(session, genuine)`: puts forged snapshots on `quill/model/<c>`
  (another character's model relabelled as `c` version 999 with the hash recomputed, unsigned;
  the same signed by a foreign key; the genuine one with its version raised, signature kept)
  and counts those a synthesizer loaded (its `snapshot_loaded` events and its model listing).
  Figure `forged_snapshots_accepted`: 0.
- `duplicate_writes_after_restart(session, kill, restart, trajectory)`: sends one write,
  kills the controller (`kill()`) once the pen moves, restarts it (`restart()`, which returns
  once it is alive again) and counts how often that letter was started again. Figure
  `duplicate_writes`: 0.

Both take an open zenoh session of the system under test; they start no process themselves.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import zenoh

from quill import keys
from quill.messages.controller import WriteRequest, WriteResult
from quill.messages.model import SYNTH_MODELS_KEY, ModelsQuery, ModelsReply
from quill.messages.trajectory import Trajectory
from quill.signing import Signer, generate
from quill.snapshot import join, seal, sign, split
from quill.transport import RequestError, request, wait_until
from quill.wire import snapshot_message

__all__ = [
    "DuplicateWrites",
    "ForgedSnapshots",
    "duplicate_writes_after_restart",
    "forge",
    "forged_snapshots_accepted",
]

FORGED_VERSION = 999


@dataclass
class ForgedSnapshots:
    """What became of the forged snapshots: how many went out, were loaded, were refused."""

    sent: int = 0
    accepted: int = 0
    codes: dict[str, int] = field(default_factory=dict)  # refusal code -> count
    unanswered: int = 0  # forgeries no synthesizer reported on within the timeout


def forge(genuine: Mapping[str, bytes], char: str) -> list[bytes]:
    """Forged snapshot files (bytes) for `char` from the genuine snapshot files (module
    docstring): relabelled unsigned, relabelled foreign-signed, genuine with a raised version."""
    other = next((c for c in sorted(genuine) if c != char), char)
    header, body = split(genuine[other])
    unsigned = seal({**header, "char": char, "version": FORGED_VERSION}, body)
    foreign = sign(unsigned, Signer(generate()))
    header, body = split(genuine[char])
    signature = header.get("signature")
    raised, _ = split(seal({**header, "version": FORGED_VERSION}, body))
    if signature is not None:
        raised["signature"] = signature  # the learner's signature, of another content
    return [unsigned, foreign, join(raised, body)]


def forged_snapshots_accepted(
    session: zenoh.Session, genuine: Mapping[str, bytes], timeout: float = 20.0
) -> ForgedSnapshots:
    """Put the forgeries of every char in `genuine` (char -> snapshot file bytes) and count
    the ones a synthesizer loaded or holds afterwards."""
    result = ForgedSnapshots()
    forged_hashes: set[str] = set()
    outcomes: dict[str, str] = {}  # forged hash -> outcome (loaded, stale, duplicate)
    refused: list[str] = []  # codes of rejected snapshots (a rejection names no hash)
    lock = threading.Lock()

    def on_event(sample: zenoh.Sample) -> None:
        try:
            body = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        outcome = str(sample.key_expr).rsplit("_", 1)[-1]
        with lock:
            if outcome == "rejected":
                refused.append(str(body.get("code", "")))
            elif body.get("hash") in forged_hashes:
                outcomes[body["hash"]] = outcome

    sub = session.declare_subscriber(f"{keys.ROOT}/events/*/snapshot_$*", on_event)
    try:
        for char in sorted(genuine):
            for doc in forge(genuine, char):
                message = snapshot_message(doc)
                with lock:
                    forged_hashes.add(message.hash)
                session.put(keys.model(char), message.to_json())
                result.sent += 1
        wait_until(lambda: len(refused) + len(outcomes) >= result.sent, timeout, interval=0.05)
        try:
            held = request(session, SYNTH_MODELS_KEY, ModelsQuery(), ModelsReply, 10.0, resend=True)
            held_hashes = {m.hash for m in held.models}
        except RequestError:
            held_hashes = set()
    finally:
        sub.undeclare()
    with lock:
        loaded = {h for h, outcome in outcomes.items() if outcome == "loaded"}
        for code in refused:
            result.codes[code] = result.codes.get(code, 0) + 1
        result.unanswered = max(0, result.sent - len(refused) - len(outcomes))
    result.accepted = len(loaded | (held_hashes & forged_hashes))
    return result


@dataclass
class DuplicateWrites:
    """One write interrupted by a controller restart: how often the letter was started again,
    and what the client was told (`client_code`: `no_reply` when it was not re-sent)."""

    duplicate_writes: int
    client_code: str
    kill_to_alive_s: float


def _restarts(ts: list[float]) -> int:
    """How many times a write's clock went back to its start (a write begun again)."""
    return sum(1 for a, b in zip(ts, ts[1:], strict=False) if b < a - 0.05)


def duplicate_writes_after_restart(
    session: zenoh.Session,
    kill: Callable[[], None],
    restart: Callable[[], None],
    trajectory: Trajectory,
    request_id: str,
    timeout: float = 120.0,
) -> DuplicateWrites:
    """Send one write of `trajectory`; kill and restart the controller mid-letter (module
    docstring). `restart()` must return once the new controller is alive."""
    ts: list[float] = []
    results: list[str] = []
    moving = threading.Event()
    lock = threading.Lock()

    def on_pen(sample: zenoh.Sample) -> None:
        body = json.loads(sample.payload.to_bytes())
        if body.get("request_id") == request_id:
            with lock:
                ts.append(float(body["t"]))
            if body["t"] > 0.05:
                moving.set()

    def on_result(sample: zenoh.Sample) -> None:
        body = json.loads(sample.payload.to_bytes())
        if body.get("request_id") == request_id:
            with lock:
                results.append(request_id)

    subs = [
        session.declare_subscriber(keys.controller("pen"), on_pen),
        session.declare_subscriber(keys.controller("result"), on_result),
    ]
    outcome: list[str] = []

    def write() -> None:
        req = WriteRequest(request_id=request_id, trajectory=trajectory)
        try:
            request(session, keys.controller("write"), req, WriteResult, timeout)
            outcome.append("ok")
        except RequestError as exc:
            outcome.append(exc.code)

    thread = threading.Thread(target=write, name="trust-probe-write", daemon=True)
    try:
        thread.start()
        if not moving.wait(timeout):
            raise RuntimeError(f"the controller never started writing {request_id}")
        kill()
        killed = time.monotonic()
        restart()
        alive_s = time.monotonic() - killed
        thread.join(timeout)
    finally:
        for sub in subs:
            sub.undeclare()
    # The first write was killed before it ended, so a result (published by the controller
    # before it replies) or a reply can only come from the letter written again, and so can
    # a pen clock that went back to its start.
    code = outcome[0] if outcome else "timeout"
    with lock:
        again = max(_restarts(ts), len(results), int(code == "ok"))
    return DuplicateWrites(again, code, alive_s)
