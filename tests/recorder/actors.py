"""Test actors, each run as its own process: a scripted publisher and a subscriber.

`python tests/recorder/actors.py publish SCRIPT.json` publishes the script's steps
(`{"key", "hex", "gap_s"}`; keys listed in `"unmatched"` are not waited for), then asks the
recorder for its status (which answers only once everything before it is written).
`python tests/recorder/actors.py subscribe KEYEXPR` prints every sample with its receive time.
Both print JSON lines.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path

_out = threading.Lock()


def emit(**row: object) -> None:
    with _out:
        sys.stdout.write(json.dumps(row) + "\n")
        sys.stdout.flush()


def publish(script_path: str) -> int:
    import zenoh
    from quill import keys
    from quill.messages.recorder import RecorderControl, RecorderStatus
    from quill.transport import ServiceRunner, request, wait_matching

    script = json.loads(Path(script_path).read_text())
    unmatched = set(script.get("unmatched", []))
    with ServiceRunner("test-publisher", signals=False) as runner:
        session = runner.session
        pubs = {}
        for step in script["steps"]:
            key = step["key"]
            if key not in pubs:
                pubs[key] = session.declare_publisher(
                    key, congestion_control=zenoh.CongestionControl.BLOCK
                )
                if key not in unmatched and not wait_matching(pubs[key], 30):
                    emit(ev="error", message=f"nobody subscribes {key}")
                    return 1
        emit(ev="ready")
        for step in script["steps"]:
            pubs[step["key"]].put(bytes.fromhex(step["hex"]))
            if step.get("gap_s"):
                time.sleep(step["gap_s"])
        status = request(
            session,
            keys.RECORDER_CONTROL,
            RecorderControl(action="status"),
            RecorderStatus,
            timeout=20,
        )
        emit(ev="done", sent=len(script["steps"]), status=status.to_dict())
    return 0


def subscribe(keyexpr: str) -> int:
    from quill.transport import ServiceRunner

    with ServiceRunner("test-subscriber", ready=False) as runner:  # ready once subscribed
        runner.session.declare_subscriber(
            keyexpr,
            lambda s: emit(
                ev="sample",
                key=str(s.key_expr),
                hex=s.payload.to_bytes().hex(),
                t_ns=time.monotonic_ns(),
            ),
        )
        runner.wait()  # declares the liveliness token: the test waits on it
    return 0


if __name__ == "__main__":
    role, arg = sys.argv[1], sys.argv[2]
    sys.exit(publish(arg) if role == "publish" else subscribe(arg))
