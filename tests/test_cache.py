"""Content-keyed LoadResult cache: hits, invalidation, corruption, atomic writes, no pickle."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np
import pytest
from quill.datasets import cache, unipen
from quill.datasets.cache import CacheError, cache_key, cached, read_entry, write_entry
from quill.samples import LoadResult, Sample, Skip, Stroke


def example() -> LoadResult:
    """Samples with and without time and pressure, odd strings, skips with and without a line."""
    a = np.arange(5.0)
    return LoadResult(
        samples=[
            Sample("a", "w/1", "unipen", (Stroke(a, a + 1, a / 100), Stroke(a * 2, a)), "f:3"),
            Sample("é", 'w/"2"', "uji-v1", (Stroke(a, -a, None, a / 5),), ""),
            Sample("Z", "w/3", "demo", (), "no strokes"),
        ],
        skipped=[Skip("/x/f.dat", 4, "bad_range", "7: past the end"), Skip("/x/g", None, "x", "")],
    )


def same(a: LoadResult, b: LoadResult) -> bool:
    """Equal samples (arrays compared exactly, None kept) and equal skips."""
    if a.skipped != b.skipped or len(a.samples) != len(b.samples):
        return False
    for sa, sb in zip(a.samples, b.samples, strict=True):
        if (sa.char, sa.writer, sa.source, sa.sample_id) != (
            sb.char,
            sb.writer,
            sb.source,
            sb.sample_id,
        ):
            return False
        if len(sa.strokes) != len(sb.strokes):
            return False
        for ta, tb in zip(sa.strokes, sb.strokes, strict=True):
            for u, v in ((ta.x, tb.x), (ta.y, tb.y), (ta.t, tb.t), (ta.pressure, tb.pressure)):
                if (u is None) != (v is None) or (u is not None and not np.array_equal(u, v)):
                    return False
    return True


class Builder:
    """A build function that counts its calls."""

    def __init__(self, make: Callable[[], LoadResult] = example) -> None:
        self.calls, self.make = 0, make

    def __call__(self) -> LoadResult:
        self.calls += 1
        return self.make()


@pytest.fixture
def sources(tmp_path: Path) -> list[Path]:
    root = tmp_path / "src"
    (root / "sub").mkdir(parents=True)
    files = [root / "a.txt", root / "sub" / "b.txt"]
    files[0].write_text("first file\n")
    files[1].write_bytes(bytes(range(256)) * 10)
    return files


def run(tmp_path: Path, files: list[Path], build: Builder, **kw: object) -> LoadResult:
    return cached("test", 1, files, build, root=tmp_path / "src", directory=tmp_path / "c", **kw)


def entries(tmp_path: Path) -> list[Path]:
    return sorted((tmp_path / "c").iterdir())


def test_second_call_is_a_hit(tmp_path: Path, sources: list[Path]) -> None:
    build = Builder()
    first = run(tmp_path, sources, build)
    second = run(tmp_path, sources, build)
    assert build.calls == 1
    assert same(first, example()) and same(second, example())
    assert [p.suffix for p in entries(tmp_path)] == [".npz"]  # no temporary files left behind


def test_content_change_invalidates_even_with_same_size_and_mtime(
    tmp_path: Path, sources: list[Path]
) -> None:
    build = Builder()
    run(tmp_path, sources, build)
    stat = sources[0].stat()
    sources[0].write_text("First file\n")  # same size
    os.utime(sources[0], ns=(stat.st_atime_ns, stat.st_mtime_ns))  # same mtime
    run(tmp_path, sources, build)
    assert build.calls == 2


def test_touch_or_move_keeps_the_entry(tmp_path: Path, sources: list[Path]) -> None:
    build = Builder()
    run(tmp_path, sources, build)
    os.utime(sources[1], ns=(1, 1))
    run(tmp_path, sources, build)
    moved = tmp_path / "moved"
    (tmp_path / "src").rename(moved)
    files = [moved / "a.txt", moved / "sub" / "b.txt"]
    cached("test", 1, files, build, root=moved, directory=tmp_path / "c")
    assert build.calls == 1


def test_key_covers_name_version_params_paths(tmp_path: Path, sources: list[Path]) -> None:
    root = tmp_path / "src"
    base = cache_key("test", 1, sources, root=root, params={"a": 1})
    assert base == cache_key("test", 1, sources[::-1], root=root, params={"a": 1})
    assert base != cache_key("other", 1, sources, root=root, params={"a": 1})
    assert base != cache_key("test", 2, sources, root=root, params={"a": 1})
    assert base != cache_key("test", 1, sources, root=root, params={"a": 2})
    assert base != cache_key("test", 1, sources[:1], root=root, params={"a": 1})
    sources[1].rename(root / "c.txt")
    assert base != cache_key("test", 1, [sources[0], root / "c.txt"], root=root, params={"a": 1})


def _truncate(p: Path) -> None:
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def _flip_byte(p: Path) -> None:
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0xFF
    p.write_bytes(bytes(data))


def _other_npz(p: Path) -> None:
    with open(p, "wb") as fh:
        np.savez(fh, x=np.zeros(3))


def _wrong_offsets(p: Path) -> None:
    """A well-formed entry whose digest matches but whose offsets do not fit the arrays."""
    with np.load(p, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files if k != "digest"}
    arrays["stroke_end"] = arrays["stroke_end"] + 1
    arrays["digest"] = cache._digest(arrays)
    with open(p, "wb") as fh:
        np.savez(fh, **arrays)


@pytest.mark.parametrize(
    "corrupt",
    [
        _truncate,
        _flip_byte,
        _other_npz,
        _wrong_offsets,
        lambda p: p.write_bytes(b""),
        lambda p: p.write_text("not a zip"),
    ],
)
def test_corrupt_entry_is_rebuilt(
    tmp_path: Path, sources: list[Path], corrupt: Callable[[Path], None]
) -> None:
    build = Builder()
    run(tmp_path, sources, build)
    (entry,) = entries(tmp_path)
    corrupt(entry)
    again = run(tmp_path, sources, build)
    assert build.calls == 2 and same(again, example())  # rebuilt whole, never partial
    assert entries(tmp_path) == [entry]
    assert same(run(tmp_path, sources, build), example()) and build.calls == 2  # healthy again


def test_read_entry_checks_the_key(tmp_path: Path) -> None:
    path = tmp_path / "e.npz"
    write_entry(path, "k1", example())
    assert same(read_entry(path, "k1"), example())
    with pytest.raises(CacheError):
        read_entry(path, "k2")


def test_entry_is_pickle_free(tmp_path: Path) -> None:
    path = tmp_path / "e.npz"
    write_entry(path, "k", example())
    with np.load(path, allow_pickle=False) as npz:
        assert all(npz[name].dtype != object for name in npz.files)


def test_empty_result_round_trips(tmp_path: Path, sources: list[Path]) -> None:
    build = Builder(LoadResult)
    run(tmp_path, sources, build)
    assert same(run(tmp_path, sources, build), LoadResult()) and build.calls == 1


def test_failed_write_leaves_no_entry(
    tmp_path: Path, sources: list[Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken_savez(fh: IO[bytes], **arrays: object) -> None:
        fh.write(b"PK\x03\x04 half an entry")
        raise OSError("disk full")

    monkeypatch.setattr(cache.np, "savez", broken_savez)
    build = Builder()
    assert same(run(tmp_path, sources, build), example())  # the load still succeeds
    assert entries(tmp_path) == []  # neither the entry nor the temporary file
    monkeypatch.undo()
    run(tmp_path, sources, build)
    assert build.calls == 2


def test_unusable_cache_folder_does_not_fail_the_load(tmp_path: Path, sources: list[Path]) -> None:
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("")
    build = Builder()
    result = cached("test", 1, sources, build, root=tmp_path / "src", directory=blocker / "c")
    assert same(result, example()) and build.calls == 1


def test_cache_dir_from_environment(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("QUILL_CACHE", str(tmp_path / "q"))
    assert cache.cache_dir() == tmp_path / "q"
    monkeypatch.delenv("QUILL_CACHE")
    monkeypatch.setenv("HOME", str(tmp_path))
    assert cache.cache_dir() == tmp_path / ".cache" / "quill"


def test_load_unipen_uses_the_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Second load is a hit (the parser is not called); editing an include file re-parses."""
    root = tmp_path / "unipen"
    pen = root / "include" / "tst" / "data" / "w1.dat"
    pen.parent.mkdir(parents=True)
    rows = "".join(f"{p} {p % 3}\n" for p in range(12))
    pen.write_text(f".X_POINTS_PER_MM 10\n.Y_POINTS_PER_MM 10\n.PEN_DOWN\n{rows}.PEN_UP\n")
    dat = root / "data" / "1a" / "tst" / "w1.dat"
    dat.parent.mkdir(parents=True)
    dat.write_text('.INCLUDE tst/data/w1.dat\n.SEGMENT CHARACTER 0 ? "1"\n')
    monkeypatch.setenv("QUILL_CACHE", str(tmp_path / "c"))
    calls = []
    real = unipen.parse_unipen

    def counting(root: Path, **kwargs: Any) -> LoadResult:
        calls.append(1)
        return real(root, **kwargs)

    monkeypatch.setattr(unipen, "parse_unipen", counting)
    first = unipen.load_unipen(root, y_axis={"tst": "up"})
    second = unipen.load_unipen(root, y_axis={"tst": "up"})
    assert len(calls) == 1 and same(first, second) and len(first.samples) == 1
    unipen.load_unipen(root, y_axis={"tst": "down"})  # other parameters: another entry
    assert len(calls) == 2
    pen.write_text(pen.read_text().replace("11 2\n", "11 1\n"))
    changed = unipen.load_unipen(root, y_axis={"tst": "up"})
    assert len(calls) == 3 and changed.samples[0].strokes[0].y[-1] == pytest.approx(0.1)
    unipen.load_unipen(root, y_axis={"tst": "up"}, use_cache=False)
    assert len(calls) == 4
