"""No tracebacks on bad files (issue 14, item 7): every loader and every CLI command that reads
a file either works or refuses with its own error naming the file, on mutated, truncated and
random inputs (hypothesis, bounded to run in well under a minute)."""

from __future__ import annotations

import contextlib
import io
import json
import shutil
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from quill import cli, model_store
from quill.samples import DataFormatError
from quill.snapshot import SnapshotError
from quill_services.recorder.mcap_writer import McapWriter
from quill_services.recorder.repair import RepairError
from test_unipen import HEADER, make_tree, pen_blocks, segments

FUZZ = settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

UJI_V1 = """.LEXICON "a" "b"
.SEGMENT CHARACTER 0-1 ? "a"
.PEN_DOWN
 100 200
 110 210
 120 230
 130 260
 140 300
.PEN_UP
.PEN_DOWN
 150 200
 160 220
 170 240
 180 260
.PEN_UP
.DT 100

.SEGMENT CHARACTER 2 ? "b"
.PEN_DOWN
 442 523
 442 512
 443 524
 446 539
 450 560
 455 580
 460 600
 470 620
 480 650
.PEN_UP
"""


def _v2_line(n: int, x0: int) -> str:
    return f"POINTS {n} # " + " ".join(f"{x0 + 10 * i} {200 + 7 * i}" for i in range(n))


UJI_V2 = (
    "// UJI Pen Characters v2\n"
    f"WORD a trn_UJI_W01-01\nNUMSTROKES 2\n{_v2_line(6, 100)}\n{_v2_line(5, 300)}\n"
    f"WORD b trn_UJI_W01-02\nNUMSTROKES 1\n{_v2_line(12, 400)}\n"
)


# --- mutations ---------------------------------------------------------------------------


@st.composite
def mutated(draw, seed: bytes) -> bytes:
    """`seed` cut, cut at a line, with bytes flipped, inserted or a line replaced; or noise."""
    kind = draw(st.sampled_from(["cut", "cut_line", "flip", "insert", "line", "noise", "empty"]))
    if kind == "empty":
        return b""
    if kind == "noise":
        return draw(st.binary(min_size=1, max_size=2000))
    if kind == "cut":
        return seed[: draw(st.integers(0, len(seed)))]
    lines = seed.split(b"\n")
    if kind == "cut_line":
        return b"\n".join(lines[: draw(st.integers(0, len(lines)))]) + b"\n"
    if kind == "line":
        i = draw(st.integers(0, len(lines) - 1))
        lines[i] = draw(st.binary(max_size=40) | st.sampled_from([b".PEN_DOWN", b"1e999 -0"]))
        return b"\n".join(lines)
    data = bytearray(seed)
    for _ in range(draw(st.integers(1, 8))):
        pos = draw(st.integers(0, max(len(data) - 1, 0)))
        if kind == "flip" and data:
            data[pos] = draw(st.integers(0, 255))
        else:
            data[pos:pos] = draw(st.binary(min_size=1, max_size=16))
    return bytes(data)


def _refused_cleanly(call, allowed: tuple[type[BaseException], ...]) -> None:
    """`call()` returns or raises one of `allowed` with a non-empty one-line message."""
    try:
        call()
    except allowed as exc:
        assert str(exc).strip() and "\n" not in str(exc).strip(), repr(exc)


# --- seeds -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def snapshot_bytes(uji_v1_dir) -> bytes:
    """A small real snapshot of 'a' (2 trees, no kinematics)."""
    from quill.datasets import load_paths
    from quill.training import select, train

    res = load_paths([uji_v1_dir / "UJIpenchars-w01", uji_v1_dir / "UJIpenchars-w02"])
    out = train(select(res.samples, "a"), {"kinematics": False, "n_estimators": 2}, progress=False)
    return out.snapshots["a"]


def _recording() -> bytes:
    """A small complete MCAP recording as the recorder writes it."""
    stream = io.BytesIO()
    writer = McapWriter(stream, chunk_bytes=4096)
    writer.start(profile="")
    writer.add_metadata("quill.session", {"session_id": "fuzz", "label": "x"})
    schema = writer.add_schema("quill.Trajectory", "jsonschema", b"{}")
    channel = writer.add_channel("quill/synth/a", "json", schema, {})
    stroke = {"t": [0.0, 0.1, 0.2], "x": [0.0, 1.0, 2.0], "y": [0.0, 1.0, 0.0]}
    for i in range(40):
        body = json.dumps({"char": "a", "strokes": [stroke], "i": i}).encode()
        writer.add_message(channel, 10**9 + i * 10**6, 10**9 + i * 10**6, body, i)
    writer.finish()
    return stream.getvalue()


RECORDING = _recording()


def _write(path: Path, data: bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


# --- loaders -----------------------------------------------------------------------------


def test_uji_v1_truncated_inside_a_stroke_is_refused(tmp_path):
    """Every cut at a line boundary inside a pen-down block is refused, not a shorter letter."""
    from quill.datasets.uji import load_uji_v1

    lines = UJI_V1.splitlines()
    inside, down = [], False
    for i, line in enumerate(lines):
        down = line.startswith(".PEN_DOWN") or (down and not line.startswith(".PEN_UP"))
        if down:
            inside.append(i + 1)
    for n in inside:
        path = _write(tmp_path / "UJIpenchars-w98", ("\n".join(lines[:n]) + "\n").encode())
        with pytest.raises(DataFormatError, match="inside the stroke"):
            load_uji_v1(path)
    assert len(load_uji_v1(_write(tmp_path / "UJIpenchars-w98", UJI_V1.encode())).samples) == 2


@FUZZ
@given(data=st.data())
def test_uji_loaders_refuse_cleanly(tmp_path, data):
    from quill.datasets import load_path

    for name, seed in (("UJIpenchars-w97", UJI_V1), ("ujipenchars2.txt", UJI_V2)):
        path = _write(tmp_path / name, data.draw(mutated(seed.encode())))
        _refused_cleanly(lambda p=path: load_path(p, use_cache=False), (DataFormatError,))


@FUZZ
@given(data=st.data())
def test_unipen_loader_refuses_cleanly(tmp_path, data):
    from quill.datasets.unipen import load_unipen

    pen = (HEADER + ".WRITER_ID w1\n" + pen_blocks("DuDuD")).encode()
    seg = segments('.SEGMENT CHARACTER 0 ? "a"', '.SEGMENT CHARACTER 1-2 ? "b"').encode()
    root = tmp_path / f"u{data.draw(st.integers(0, 10**9))}"
    make_tree(root, {}, {})
    _write(root / "unipen/include/tst/data/w1.dat", data.draw(mutated(pen)))
    _write(root / "unipen/data/1a/tst/w1.dat", data.draw(mutated(seg)))
    for strict in (False, True):
        _refused_cleanly(
            lambda s=strict: load_unipen(
                root / "unipen", use_cache=False, strict=s, y_axis={"tst": "up"}
            ),
            (DataFormatError,),
        )
    shutil.rmtree(root)


@settings(FUZZ, max_examples=15)
@given(data=st.data())
def test_snapshot_decode_refuses_cleanly(snapshot_bytes, tmp_path, data):
    from quill.messages.base import MessageError
    from quill.messages.model import ModelSnapshot
    from quill.wire import load_snapshot

    payload = data.draw(mutated(snapshot_bytes))
    _refused_cleanly(lambda: model_store.from_bytes(payload), (SnapshotError,))
    _refused_cleanly(
        lambda: load_snapshot(ModelSnapshot.from_json(payload)), (MessageError, SnapshotError)
    )
    path = _write(tmp_path / "m" / model_store.snapshot_name("a"), payload)
    _refused_cleanly(lambda: model_store.load_file(path), (SnapshotError, OSError))


@FUZZ
@given(data=st.data())
def test_mcap_reader_refuses_cleanly(tmp_path, data):
    from quill_services.recorder.catalog import messages, recording_info
    from quill_services.recorder.repair import scan_file

    path = _write(tmp_path / "r.mcap", data.draw(mutated(RECORDING)))
    _refused_cleanly(lambda: recording_info(path), (RepairError,))
    _refused_cleanly(lambda: list(messages(path)), (RepairError,))
    _refused_cleanly(lambda: scan_file(path), (RepairError,))


def test_a_misnamed_snapshot_is_not_served(snapshot_bytes, tmp_path):
    """`char-0062.snap` holding the model of 'a' is refused by name, not served as 'b'."""
    _write(tmp_path / model_store.snapshot_name("b"), snapshot_bytes)
    models, errors = model_store.load_dir(tmp_path)
    assert models == {} and len(errors) == 1
    (message,) = errors.values()
    assert "char-0062.snap" in message and "'a'" in message and "char-0061.snap" in message
    rc, err = _quill("sample", "--model", tmp_path, "--char", "b")
    assert rc != 0 and "char-0062.snap" in err


# --- the CLI -----------------------------------------------------------------------------


def _quill(*args) -> tuple[int, str]:
    """Run `quill ARGS` in this process; (exit code, stderr)."""
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            rc = cli.main([str(a) for a in args])
        except SystemExit as exc:  # main() returns its status; never exits itself
            raise AssertionError(f"quill {args} raised SystemExit({exc.code})") from None
    return rc, err.getvalue()


def _clean_refusal(rc: int, err: str, path: Path | None = None) -> None:
    assert "Traceback" not in err and "internal error" not in err, err
    if rc != 0:
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1, err
        assert path is None or str(path) in lines[0], err


@FUZZ
@given(data=st.data())
def test_cli_commands_on_fuzzed_files(snapshot_bytes, tmp_path, data):
    rec = _write(tmp_path / "r.mcap", data.draw(mutated(RECORDING)))
    # --force: hypothesis reuses tmp_path, so an earlier example may have written r.png / s
    for args in (
        ("recordings", "info", rec),
        ("export", rec, "--out", tmp_path / "r.png", "--force"),
    ):
        _clean_refusal(*_quill(*args), rec)
    rc, err = _quill("recordings", "list", tmp_path)
    assert "Traceback" not in err and "internal error" not in err, err
    uji = _write(tmp_path / "UJIpenchars-w96", data.draw(mutated(UJI_V1.encode())))
    _clean_refusal(*_quill("data", "stats", "--no-cache", "--data", uji), uji)
    models = tmp_path / "models"
    snap = _write(models / model_store.snapshot_name("a"), data.draw(mutated(snapshot_bytes)))
    sample = ("sample", "--model", models, "--char", "a", "--out", tmp_path / "s", "--force")
    _clean_refusal(*_quill(*sample))
    rc, err = _quill(*sample)
    assert rc == 0 or str(snap) in err or "snapshot" in err, err


def test_cli_refuses_bad_arguments_and_paths_in_one_line(tmp_path, monkeypatch):
    """The cases of issue 14 (defect 6), each one line naming the file, never a traceback."""
    empty = _write(tmp_path / "empty.mcap", b"")
    folder = tmp_path / "folder.mcap"
    folder.mkdir()
    garbage = _write(tmp_path / "garbage.mcap", bytes(range(256)) * 4)
    for path in (empty, folder, garbage):
        for args in (("recordings", "info", path), ("export", path)):
            rc, err = _quill(*args)
            assert rc != 0
            _clean_refusal(rc, err, path)
    rc, err = _quill("recordings", "list", tmp_path)
    assert rc != 0 and all(str(p) in err for p in (empty, folder, garbage)), err
    rc, err = _quill("sample", "--model", tmp_path, "--char", "ab")
    assert rc != 0 and "'ab'" in err
    _clean_refusal(rc, err)
    out = _write(tmp_path / "exists.json", b"{}")
    rc, err = _quill("train", "--data", tmp_path / "UJIpenchars-w01", "--out", out)
    assert rc != 0
    _clean_refusal(rc, err, out)
    rc, err = _quill("data", "stats", "--no-cache", "--data", "/dev/zero")
    assert rc != 0
    _clean_refusal(rc, err, Path("/dev/zero"))
    config = _write(tmp_path / "quill.yaml", bytes(range(128, 256)))
    monkeypatch.setenv("QUILL_CONFIG", str(config))
    rc, err = _quill("recordings", "list")
    assert rc != 0
    _clean_refusal(rc, err, config)
