"""The MCAP writer and repair, in-process: files read back by mcap's own readers."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from quill_services.recorder.mcap_writer import McapWriter
from quill_services.recorder.repair import RepairError, repair, scan_file


def _write(path: Path, n: int = 600, chunk_bytes: int = 8192, flush_every: int = 50) -> None:
    with open(path, "wb") as out:
        w = McapWriter(out, chunk_bytes=chunk_bytes)
        w.start()
        w.add_metadata("quill.session", {"session_id": "s1"})
        schema = w.add_schema("quill.Probe", "jsonschema", b'{"type": "object"}')
        good = w.add_channel("quill/a", "json", schema, {"schema_version": "1"})
        raw = w.add_channel("quill/b", "application/octet-stream", 0, {})
        for i in range(n):
            w.add_message(good, 1_000 + i * 10, 500 + i, json.dumps({"i": i}).encode(), i)
            if i % 7 == 0:
                w.add_message(raw, 1_000 + i * 10, 1_000 + i * 10, bytes([i % 256, 255]), i)
            if i % flush_every == flush_every - 1:
                w.flush()
        w.finish()


def test_round_trip_with_mcap_readers(tmp_path):
    path = tmp_path / "a.mcap"
    _write(path)
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        stats = summary.statistics
        assert stats.message_count == 600 + len(range(0, 600, 7))
        assert stats.channel_message_counts == {1: 600, 2: len(range(0, 600, 7))}
        assert summary.schemas[1].encoding == "jsonschema"
        assert summary.channels[2].schema_id == 0
        msgs = list(reader.iter_messages(topics=["quill/a"]))
        assert [json.loads(m.data)["i"] for _, _, m in msgs] == list(range(600))
        assert [m.publish_time for _, _, m in msgs] == [500 + i for i in range(600)]
        assert [m.name for m in reader.iter_metadata()] == ["quill.session"]
    with open(path, "rb") as f:  # sequential reader, CRCs checked
        assert (
            sum(
                1
                for r in StreamReader(f, validate_crcs=True).records
                if type(r).__name__ == "Message"
            )
            == stats.message_count
        )


def test_chunks_are_bounded(tmp_path):
    path = tmp_path / "b.mcap"
    _write(path, n=2000, chunk_bytes=4096, flush_every=10**9)
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) > 5
    assert max(c.uncompressed_size for c in chunks) < 4096 + 200


def test_repair_salvages_every_complete_chunk_at_any_cut(tmp_path):
    src = tmp_path / "src.mcap"
    _write(src)
    data = src.read_bytes()
    with open(src, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    cuts = sorted(
        {c.chunk_start_offset + c.chunk_length for c in chunks}
        | {c.chunk_start_offset + 5 for c in chunks}
        | set(range(8, len(data), 997))
    )
    for cut in cuts:
        cut_file = tmp_path / f"cut{cut}.mcap"
        cut_file.write_bytes(data[:cut])
        report = repair(cut_file)
        salvaged = sum(1 for _ in _read(report.output))
        in_chunks = sum(1 for c in chunks if c.chunk_start_offset + c.chunk_length <= cut)
        assert report.scan.chunks == in_chunks, cut
        assert salvaged == report.scan.messages
        assert report.scan.lost_bytes == cut - report.scan.good_bytes
        assert "lost" in report.summary()
    ok = repair(src, tmp_path / "whole.mcap")
    assert ok.scan.complete and ok.scan.lost_bytes == 0
    assert sum(1 for _ in _read(ok.output)) == sum(1 for _ in _read(src))


def _read(path: Path):
    with open(path, "rb") as f:
        yield from make_reader(f, validate_crcs=True).iter_messages()


def test_repair_refuses_non_mcap_and_existing_output(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file")
    with pytest.raises(RepairError, match="not an MCAP"):
        repair(bad)
    src = tmp_path / "s.mcap"
    _write(src, n=10)
    repair(src, tmp_path / "o.mcap")
    with pytest.raises(RepairError, match="exists"):
        repair(src, tmp_path / "o.mcap")


def test_scan_reports_partial_chunk_span(tmp_path):
    src = tmp_path / "s.mcap"
    _write(src, n=100, flush_every=10**9, chunk_bytes=10**6)
    with open(src, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[0]
    cut = tmp_path / "c.mcap"
    cut.write_bytes(src.read_bytes()[: chunk.chunk_start_offset + 100])
    s = scan_file(cut)
    assert s.chunks == 0 and not s.complete
    assert s.lost_span_ns == (chunk.message_start_time, chunk.message_end_time)
