"""The recording engine in-process: classification, control, ordering, write errors."""

from __future__ import annotations

import builtins
import errno
import json
from pathlib import Path

import pytest
from quill.config import load_settings
from quill.messages.base import MessageError
from quill.messages.trajectory import StrokeMsg, Trajectory
from quill_services.recorder import session as session_module
from quill_services.recorder.bench import probe_payload
from quill_services.recorder.recorder import Recorder
from quill_services.recorder.repair import repair
from quill_services.recorder.session import RAW_BYTES, RAW_JSON, classify, file_name
from recorder_harness import read_mcap


def _settings(folder: Path, **recorder):
    return load_settings({}, recordings_dir=folder, recorder={"flush_s": 0.2, **recorder})


def test_classify():
    traj = Trajectory(char="a", strokes=[StrokeMsg(t=[0, 1], x=[0, 1], y=[0, 1])])
    assert classify(traj.to_json())[0] == "quill.Trajectory"
    assert classify(b"\xff\x00garbage")[0] == RAW_BYTES
    assert classify(b"")[0] == RAW_BYTES
    assert classify(b'{"schema": "quill.Nope", "schema_version": 1}')[0] == RAW_JSON
    wrong_version = json.dumps({**traj.to_dict(), "schema_version": 99}).encode()
    assert classify(wrong_version)[0] == RAW_JSON
    assert classify(b"[1, 2]")[0] == RAW_JSON


def test_file_names_are_unique_and_sortable():
    from datetime import UTC, datetime

    t = datetime(2025, 1, 2, 3, 4, 5, 6, tzinfo=UTC)
    assert file_name("abc", 2, t) == "quill-20250102T030405.000006Z-abc-002.mcap"


def test_control_ordering_rotate_and_stop(tmp_path):
    rec = Recorder(_settings(tmp_path))
    try:
        first = rec.start("demo")
        assert first.recording and first.session_id
        for i in range(500):
            rec.offer("quill/bench/probe", probe_payload(i, i), 1_000 + i)
        rotated = rec.rotate()  # takes effect after all 500 are written
        assert rotated.session_id == first.session_id and rotated.path != first.path
        for i in range(500, 700):
            rec.offer("quill/bench/probe", probe_payload(i, i), 1_000 + i)
        stopped = rec.stop()
        assert not stopped.recording and len(stopped.files) == 2
        rec.offer("quill/bench/probe", probe_payload(9999, 0), 5_000)  # not recording: ignored
        again = rec.start()
        assert again.session_id != first.session_id
    finally:
        rec.close()
    files = sorted(tmp_path.glob("*.mcap"))
    assert len(files) == 3
    seqs = [
        [json.loads(m.data)["seq"] for _, c, m in read_mcap(f) if c.topic.endswith("probe")]
        for f in (Path(p) for p in stopped.files)
    ]
    assert seqs == [list(range(500)), list(range(500, 700))]
    assert rec.exit_code == 0


class _FullDisk:
    """A file whose writes fail with ENOSPC once a shared byte budget is spent."""

    budget = 0

    def __init__(self, raw):
        self._raw = raw

    def write(self, data):
        if _FullDisk.budget < len(data):
            raise OSError(errno.ENOSPC, "No space left on device")
        _FullDisk.budget -= len(data)
        return self._raw.write(data)

    def __getattr__(self, name):
        return getattr(self._raw, name)


def test_disk_full_is_reported_and_the_partial_file_repairs(tmp_path, monkeypatch):
    real_open = builtins.open
    _FullDisk.budget = 60_000
    monkeypatch.setattr(
        session_module, "open", lambda *a, **k: _FullDisk(real_open(*a, **k)), raising=False
    )
    errors = []
    rec = Recorder(_settings(tmp_path, chunk_bytes=8192), on_error=errors.append)
    try:
        assert rec.start().recording
        for i in range(3000):
            rec.offer("quill/bench/probe", probe_payload(i, i), 1_000 + i)
        status = rec.status()
        assert not status.recording and status.health != 0
        assert "No space left" in status.last_error and "start" in status.last_error
        assert [e.code for e in errors] == ["disk_full"]
        with pytest.raises(MessageError) as err:  # still full: start fails, says so
            rec.control("start")
        assert err.value.code == "write_error"
    finally:
        rec.close()
    assert rec.exit_code != 0
    partial = sorted(tmp_path.glob("*.mcap"))[0]
    report = repair(partial, tmp_path / "fixed.out")
    seqs = [json.loads(m.data)["seq"] for _, _, m in read_mcap(report.output)]
    assert seqs == list(range(len(seqs))) and len(seqs) > 100


def test_unwritable_folder_is_reported(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    errors = []
    rec = Recorder(_settings(blocker / "rec"), on_error=errors.append)
    try:
        status = rec.start()
        assert not status.recording and status.health != 0 and str(blocker) in status.last_error
        assert errors and errors[0].code == "not_writable"
    finally:
        rec.close()
    assert rec.exit_code != 0


def test_backlog_is_bounded_and_counts_drops(tmp_path):
    rec = Recorder(_settings(tmp_path, queue_max_msgs=16))
    try:
        rec.stop()
        accepted = sum(rec.offer("quill/x", b"{}", i) for i in range(10_000))
        assert accepted < 10_000
        assert rec.status().dropped == 10_000 - accepted
    finally:
        rec.close()


def test_key_filter_records_each_key_once_and_excludes():
    from quill.config import RecorderSettings
    from quill_services.recorder.service import KeyFilter

    f = KeyFilter(
        RecorderSettings(include=["quill/**", "quill/model/*"], exclude=["quill/secret/**"])
    )
    assert f.owner("quill/model/a") == 0  # both match: only the first subscriber records it
    assert f.owner("quill/secret/x") == -1 and f.owner("other/x") == -1


def test_incomplete_file_is_listed_and_readable(tmp_path):
    from quill_services.recorder.catalog import messages, recording_info

    rec = Recorder(_settings(tmp_path))
    try:
        rec.start()
        for i in range(300):
            rec.offer("quill/bench/probe", probe_payload(i, i), 1_000 + i)
        path = Path(rec.status().path)
        rec.status()  # everything offered is written; flush it as the timer would
        rec._call(rec._flush)
        cut = tmp_path / "cut.mcap"
        cut.write_bytes(path.read_bytes())  # as a SIGKILL would leave it: no footer
    finally:
        rec.close()
    info = recording_info(cut)
    assert not info.complete and "repair" in info.problem and info.messages == 300
    assert [json.loads(m.data)["seq"] for _, m in messages(cut)] == list(range(300))
