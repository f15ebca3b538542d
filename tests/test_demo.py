"""`quill demo` end to end: services as processes, the arm writes, a recording is read back."""

import os
import subprocess
import sys

from mcap.reader import make_reader


def test_demo_end_to_end(tmp_path, uji_v1_dir):
    # as fast as simulated: real-time writing while recorded is tested in tests/recorder
    env = {**os.environ, "QUILL_PORT_BASE": "7810", "QUILL_MODE": "peer"}
    env["QUILL_CONTROLLER_PACE"] = "fast"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "quill.cli",
            "demo",
            "--data",
            str(uji_v1_dir),
            "--chars",
            "ab",
            "--models",
            str(tmp_path / "models"),
            "--out",
            str(tmp_path / "out"),
        ],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "4/4 letters written" in proc.stdout
    assert (tmp_path / "out" / "demo.png").read_bytes().startswith(b"\x89PNG")
    files = list((tmp_path / "out" / "recordings").glob("*.mcap"))
    assert len(files) == 1
    with open(files[0], "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        topics = {ch.topic for ch in summary.channels.values()}
        model_schemas = {
            summary.schemas[ch.schema_id].name
            for ch in summary.channels.values()
            if ch.topic.startswith("quill/model/")
        }
        results = [m for _, ch, m in reader.iter_messages(topics=["quill/controller/result"])]
        events = [m for _, _, m in reader.iter_messages(topics=["quill/events/controller/write"])]
    assert {"quill/controller/result", "quill/controller/pen", "quill/controller/ink"} <= topics
    assert any(t.startswith("quill/events/synthesizer/") for t in topics)  # queries recorded
    assert model_schemas == {"quill.SnapshotRef"}  # snapshots recorded as version + hash only
    assert len(results) == 4 and len(events) == 4  # the last write's event too (stop marks)
    assert len(list((tmp_path / "models").glob("char-*.snap"))) == 2
