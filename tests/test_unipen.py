"""UNIPEN train_r01_v07 loader: the real copy (counts, units, time, axis) and small trees."""

from __future__ import annotations

import os
import string
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pytest
from quill.datasets import unipen
from quill.datasets.unipen import PenFiles, load_unipen, parse_range
from quill.samples import DataFormatError, LoadResult, Sample

PROJECT_ROOT = Path(__file__).resolve().parents[1]


def unipen_root() -> Path:
    """The real copy: `<QUILL_DATA>/unipen` (or QUILL_DATA itself), else ../shared/data/unipen."""
    env = os.environ.get("QUILL_DATA")
    bases = [Path(p) for p in env.split(os.pathsep) if p] if env else []
    bases.append(PROJECT_ROOT.parent / "shared" / "data")
    for base in bases:
        for root in (base / "unipen", base):
            if (root / "data").is_dir() and (root / "include").is_dir():
                return root
    pytest.skip(f"UNIPEN train_r01_v07 not found under {[str(b) for b in bases]} (set QUILL_DATA)")


class Corpus:
    """The loaded real copy and its cache folder (short repr: tracebacks print fixtures)."""

    def __init__(self, result: LoadResult, cache: Path) -> None:
        self.result, self.cache = result, cache

    def __repr__(self) -> str:
        return f"Corpus({len(self.result.samples)} samples, {len(self.result.skipped)} skipped)"


@pytest.fixture(scope="module")
def corpus(tmp_path_factory: pytest.TempPathFactory) -> Corpus:
    """The whole real copy, parsed once per module into a fresh cache directory."""
    root = unipen_root()
    cache = tmp_path_factory.mktemp("cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("QUILL_CACHE", str(cache))
        return Corpus(load_unipen(root), cache)


def by_donor(result: LoadResult) -> dict[str, list[Sample]]:
    out: dict[str, list[Sample]] = defaultdict(list)
    for s in result.samples:
        out[s.writer.split("/")[0]].append(s)
    return out


def set_of(s: Sample) -> str:
    return s.sample_id.split("/")[1]  # data/<set>/<donor>/...


def points(s: Sample) -> tuple[np.ndarray, np.ndarray]:
    return np.concatenate([st.x for st in s.strokes]), np.concatenate([st.y for st in s.strokes])


# ---------------------------------------------------------------- the real copy


def test_counts_and_skip_reasons(corpus: Corpus) -> None:
    result = corpus.result
    assert 85_000 <= len(result.samples) <= 91_365  # 91,365 .SEGMENT lines in the copy
    counts = result.skip_counts()
    assert len(result.samples) + sum(counts.values()) == 91_365
    assert set(counts) <= {"too_few_points", "implausible_size", "missing_include"}, counts
    assert counts["missing_include"] == 481  # all of pri: pri/pri.doc is not in the copy
    assert all("pri/pri.doc" in k.detail for k in result.skipped if k.reason == "missing_include")
    assert 1_500 <= counts["implausible_size"] <= 3_000  # mostly IBM's box-normalised characters
    assert all(k.line and Path(k.path).is_file() for k in result.skipped)


def test_character_classes_per_set(corpus: Corpus) -> None:
    result = corpus.result
    chars: dict[str, Counter[str]] = defaultdict(Counter)
    for s in result.samples:
        chars[set_of(s)][s.char] += 1
    assert set(chars["1a"]) == set(string.digits)
    assert set(chars["1b"]) == set(string.ascii_uppercase)
    assert set(chars["1c"]) == set(string.ascii_lowercase)
    assert min(chars["1a"].values()) > 800 and min(chars["1c"].values()) > 700
    assert {s.source for s in result.samples} == {"unipen"}
    assert len({s.sample_id for s in result.samples}) == len(result.samples)


def test_writers_are_donor_scoped(corpus: Corpus) -> None:
    result = corpus.result
    writers = {s.writer for s in result.samples}
    assert all(w.count("/") == 1 for w in writers)
    donors = by_donor(result)
    assert len(donors) == 17  # 18 donors, pri skipped
    assert len({s.writer for s in donors["val"]}) == 2  # val01.doc: "Number of Writers: 2"
    assert len({s.writer for s in donors["tos"]}) == 57


@pytest.mark.parametrize(
    ("donor", "low", "high"),
    [("val", 6, 14), ("tos", 4, 8), ("uqb", 6, 12), ("aga", 3, 7), ("ibm", 7, 14)],
)
def test_units_give_plausible_uppercase_heights(
    corpus: Corpus, donor: str, low: float, high: float
) -> None:
    """Median height of capitals and digits in mm; inch/mm or per-axis mix-ups fall outside."""
    result = corpus.result
    capitals = [s for s in by_donor(result)[donor] if set_of(s) in ("1a", "1b")]
    heights = [np.ptp(points(s)[1]) for s in capitals]
    assert low <= float(np.median(heights)) <= high


def test_every_sample_is_inside_the_limits(corpus: Corpus) -> None:
    strokes = [st for s in corpus.result.samples for st in s.strokes]
    n = np.array([sum(len(st) for st in s.strokes) for s in corpus.result.samples])
    first = np.concatenate([[0], np.cumsum(n)[:-1]])
    assert n.min() >= unipen.MIN_POINTS
    extents = []
    for axis in ("x", "y"):
        v = np.concatenate([getattr(st, axis) for st in strokes])
        assert np.isfinite(v).all()
        extents.append(np.maximum.reduceat(v, first) - np.minimum.reduceat(v, first))
    size = np.maximum(*extents)
    assert size.max() <= unipen.MAX_EXTENT_MM and size.min() > 0


def test_time_from_sampling_rate(corpus: Corpus) -> None:
    """tos: 200 points/s, hover points between strokes recorded; t starts at 0 and increases."""
    result = corpus.result
    multi = 0
    for s in by_donor(result)["tos"]:
        t = np.concatenate([st.t for st in s.strokes])
        assert t[0] == 0.0 and np.all(np.diff(t) > 0)
        for st in s.strokes:
            assert np.allclose(np.diff(st.t), 1 / 200)
        if len(s.strokes) > 1:
            multi += 1
            gaps = [b.t[0] - a.t[-1] for a, b in zip(s.strokes, s.strokes[1:], strict=False)]
            assert min(gaps) > 1 / 200  # the hovering in between took time
    assert multi > 500


def test_time_from_t_column_and_untrusted_rates(corpus: Corpus) -> None:
    """sie: `.COORD X Y T` in ms at a stated 66 points/s; kai (9600/s) and art (10/s): no clock."""
    result = corpus.result
    donors = by_donor(result)
    steps = np.concatenate([np.diff(st.t) for s in donors["sie"] for st in s.strokes])
    assert all(s.strokes[0].t[0] == 0.0 for s in donors["sie"])
    assert 0.8 <= float(np.median(steps)) * 66 <= 1.25
    assert all(not s.timed for d in ("kai", "art") for s in donors[d])
    assert all(s.timed for d, ss in donors.items() if d not in ("kai", "art") for s in ss)


def _share_body(samples: list[Sample], letters: str, above: bool) -> tuple[float, int]:
    """Share of `letters` whose median point lies above (below) the middle of their height."""
    hits = []
    for s in samples:
        if s.char in letters:
            y = points(s)[1]
            mid = (y.min() + y.max()) / 2
            hits.append((np.median(y) > mid) == above)
    return (float(np.mean(hits)) if hits else float("nan")), len(hits)


def test_y_axis_points_up_for_every_donor(corpus: Corpus) -> None:
    """Descender letters carry their body on top, ascender letters below; capitals start on top."""
    result = corpus.result
    checked = 0
    for donor, samples in by_donor(result).items():
        desc, n_desc = _share_body(samples, "gpqy", above=True)
        asc, n_asc = _share_body(samples, "bdhk", above=False)
        starts = [
            s.strokes[0].y[0] > np.median(points(s)[1]) for s in samples if s.char in "7TEFPRZ"
        ]
        if n_desc >= 20 and n_asc >= 20:
            assert desc >= 0.8 and asc >= 0.8, (donor, desc, asc)
        elif len(starts) >= 30:
            assert np.mean(starts) >= 0.8, (donor, np.mean(starts))
        else:
            continue  # lou: 33 samples in all
        checked += 1
    assert checked == 16


def test_segments_land_on_pen_down_components() -> None:
    """The numbering rule on real files: segment ends are pen-down components, except tos hover."""
    root = unipen_root()
    files = PenFiles(root / "include")
    ends: dict[str, Counter[bool]] = defaultdict(Counter)
    for donor_dir in sorted((root / "data" / "1c").iterdir()) + [root / "data" / "1a" / "uqb"]:
        for path in sorted(donor_dir.rglob("*.dat"))[:3]:
            includes, segments = unipen._read_dat(path)
            pen, counts = files.chain(tuple(includes))
            for seg in segments:
                if ":" not in seg.range and "," not in seg.range:
                    pieces = parse_range(seg.range, counts)
                    for c, _, _ in (pieces[0], pieces[-1]):
                        ends[donor_dir.name][pen.down[c]] += 1
                    assert any(pen.down[c] for c, _, _ in pieces)
    for donor, hits in ends.items():
        if donor != "tos":  # whole copy: 6 pen-up ends of ~176,000, all in cea
            assert hits[False] <= 0.005 * hits.total() and hits[True] > 0, (donor, hits)
    assert ends["tos"][False] > ends["tos"][True]  # hover up-down-up groups


def test_second_load_comes_from_the_cache(corpus: Corpus, monkeypatch: pytest.MonkeyPatch) -> None:
    result, cache = corpus.result, corpus.cache
    monkeypatch.setenv("QUILL_CACHE", str(cache))
    monkeypatch.setattr(unipen, "parse_unipen", _must_not_parse)
    again = load_unipen(unipen_root())
    assert again.skipped == result.skipped
    assert len(again.samples) == len(result.samples)
    for a, b in zip(again.samples, result.samples, strict=True):
        assert (a.char, a.writer, a.sample_id, a.n_strokes) == (
            b.char,
            b.writer,
            b.sample_id,
            b.n_strokes,
        )
        for sa, sb in zip(a.strokes, b.strokes, strict=True):
            assert np.array_equal(sa.x, sb.x) and np.array_equal(sa.y, sb.y)
            assert (sa.t is None and sb.t is None) or np.array_equal(sa.t, sb.t)


def _must_not_parse(*args: object, **kwargs: object) -> LoadResult:
    raise AssertionError("parsed again instead of using the cache")


# ---------------------------------------------------------------- small hand-written trees

HEADER = ".COORD X Y\n.X_POINTS_PER_MM 10\n.Y_POINTS_PER_MM 10\n.POINTS_PER_SECOND 100\n"


def pen_blocks(kinds: str, n: int = 10) -> str:
    """Blocks for `kinds` ("D" pen-down, "U" pen-up with points, "u" empty pen-up).

    Point p of component c (components: non-empty blocks) is x = 100 c + p, y = p (tablet units;
    HEADER makes them 0.1 mm).
    """
    out, comp = [], 0
    for kind in kinds:
        out.append(".PEN_DOWN" if kind == "D" else ".PEN_UP")
        if kind != "u":
            out.extend(f"{100 * comp + p} {p}" for p in range(n))
            comp += 1
    return "\n".join(out) + "\n"


def make_tree(tmp_path: Path, include: dict[str, str], data: dict[str, str]) -> Path:
    """A UNIPEN tree with files `include/<rel>` and `data/<rel>`."""
    root = tmp_path / "unipen"
    for sub, files in (("include", include), ("data", data)):
        for rel, text in files.items():
            path = root / sub / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
    return root


def segments(*lines: str, include: str = "tst/data/w1.dat") -> str:
    return f".VERSION 1.0\n.INCLUDE {include}\n" + "".join(f"{ln}\n" for ln in lines)


def load(root: Path, strict: bool = False) -> LoadResult:
    return load_unipen(root, use_cache=False, strict=strict, y_axis={"tst": "up"})


# D u D u D U D u D u ...: components 0 D, 1 D, 2 D, 3 U (hover), 4 D, 5 D, 6 D
PEN = HEADER + ".WRITER_ID w1\n" + pen_blocks("DuDuDuUDuDuDu")


def test_component_ranges(tmp_path: Path) -> None:
    root = make_tree(
        tmp_path,
        {"tst/data/w1.dat": PEN},
        {
            "1a/tst/w1.dat": segments(
                '.SEGMENT CHARACTER 1 ? "a"',
                '.SEGMENT CHARACTER 4-6 ? "b"',
                '.SEGMENT CHARACTER 1:5-2:3 OK "c"',
                '.SEGMENT CHARACTER 2-4 ? "d"',
                '.SEGMENT CHARACTER 0:2-0:9,5:1-5 ? "e"',
            )
        },
    )
    result = load(root)
    assert result.skipped == []
    a, b, c, d, e = (
        [np.rint(st.x * 10).astype(int).tolist() for st in s.strokes] for s in result.samples
    )
    assert a == [[100 + p for p in range(10)]]
    assert [x[0] for x in b] == [400, 500, 600]
    assert c == [[105, 106, 107, 108, 109], [200, 201, 202, 203]]
    assert [x[0] for x in d] == [200, 400]  # component 3 hovers: no stroke
    assert e == [list(range(2, 10)), list(range(501, 510))]
    first = result.samples[0]
    assert first.writer == "tst/w1" and first.source == "unipen"
    assert first.sample_id == "data/1a/tst/w1.dat:3" and np.allclose(
        first.strokes[0].y, np.arange(10) / 10
    )


def test_time_stamps_follow_the_file(tmp_path: Path) -> None:
    """t from the sampling rate, counting hover points and `.DT` (ms) between components."""
    pen = HEADER + pen_blocks("DuU") + ".DT 500\n" + pen_blocks("D")
    root = make_tree(
        tmp_path,
        {"tst/data/w1.dat": pen},
        {"1a/tst/w1.dat": segments('.SEGMENT CHARACTER 0-2 ? "a"')},
    )
    (s,) = load(root).samples
    first, second = s.strokes
    assert np.allclose(first.t, np.arange(10) / 100)
    assert np.allclose(second.t, (20 + np.arange(10)) / 100 + 0.5)  # 10 hover points, then .DT


def test_time_column(tmp_path: Path) -> None:
    pen = ".COORD X Y T\n.X_POINTS_PER_MM 1\n.Y_POINTS_PER_MM 1\n.POINTS_PER_SECOND 66\n"
    pen += ".PEN_DOWN\n" + "".join(f"{p} {p} {1000 + 15 * p}\n" for p in range(10)) + ".PEN_UP\n"
    root = make_tree(
        tmp_path,
        {"tst/data/w1.dat": pen},
        {"1a/tst/w1.dat": segments('.SEGMENT CHARACTER 0 ? "a"')},
    )
    (s,) = load(root).samples
    assert np.allclose(s.strokes[0].t, 0.015 * np.arange(10))


def test_skip_reasons(tmp_path: Path) -> None:
    root = make_tree(
        tmp_path,
        {"tst/data/w1.dat": PEN},
        {
            "1a/tst/w1.dat": segments(
                '.SEGMENT CHARACTER 7 ? "a"',  # past the last component
                '.SEGMENT CHARACTER 1:10-2 ? "b"',  # past the last point of 1
                '.SEGMENT CHARACTER 3 ? "c"',  # a hover component only
                '.SEGMENT CHARACTER 0:0-0:3 ? "d"',  # 4 points
                '.SEGMENT CHARACTER 0 ? "ab"',
                '.SEGMENT CHARACTER 2-1 ? "e"',
                '.SEGMENT CHARACTER x ? "f"',
                ".SEGMENT",
            ),
            "1a/tst/w2.dat": segments('.SEGMENT CHARACTER 0 ? "a"', include="tst/data/none.dat"),
        },
    )
    result = load(root)
    assert result.samples == []
    reasons = [(Path(k.path).name, k.line, k.reason) for k in result.skipped]
    assert reasons == [
        ("w1.dat", 3, "bad_range"),
        ("w1.dat", 4, "bad_range"),
        ("w1.dat", 5, "empty_segment"),
        ("w1.dat", 6, "too_few_points"),
        ("w1.dat", 7, "unknown_character"),
        ("w1.dat", 8, "bad_range"),
        ("w1.dat", 9, "bad_range"),
        ("w1.dat", 10, "bad_segment"),
        ("w2.dat", 3, "missing_include"),
    ]
    assert "tst/data/none.dat" in result.skipped[-1].detail


def test_no_resolution_and_unknown_axis(tmp_path: Path) -> None:
    root = make_tree(
        tmp_path,
        {"tst/data/w1.dat": pen_blocks("D"), "xyz/data/w1.dat": PEN},
        {
            "1a/tst/w1.dat": segments('.SEGMENT CHARACTER 0 ? "a"'),
            "1a/xyz/w1.dat": segments('.SEGMENT CHARACTER 0 ? "a"', include="xyz/data/w1.dat"),
        },
    )
    result = load(root)
    assert [k.reason for k in result.skipped] == ["no_resolution", "unknown_axis"]
    assert "xyz" in result.skipped[1].detail


def test_malformed_coordinates(tmp_path: Path) -> None:
    """Default: the data file is skipped naming file and line; strict: DataFormatError."""
    bad = PEN.replace("204 4\n", "204 x4\n")
    line = bad.splitlines().index("204 x4") + 1
    root = make_tree(
        tmp_path,
        {"tst/data/w1.dat": bad},
        {"1a/tst/w1.dat": segments('.SEGMENT CHARACTER 0 ? "a"', '.SEGMENT CHARACTER 1 ? "b"')},
    )
    result = load(root)
    (skip,) = result.skipped
    assert skip.reason == "malformed_file" and f"w1.dat:{line}" in skip.detail
    with pytest.raises(DataFormatError) as err:
        load(root, strict=True)
    assert err.value.path.endswith("tst/data/w1.dat") and err.value.line == line


def test_inconsistent_columns_are_malformed(tmp_path: Path) -> None:
    bad = PEN.replace("205 5\n", "205 5 7\n")
    root = make_tree(
        tmp_path,
        {"tst/data/w1.dat": bad},
        {"1a/tst/w1.dat": segments('.SEGMENT CHARACTER 0 ? "a"')},
    )
    with pytest.raises(DataFormatError) as err:
        load(root, strict=True)
    assert err.value.line == bad.splitlines().index("205 5 7") + 1


def test_y_axis_direction(tmp_path: Path) -> None:
    root = make_tree(
        tmp_path,
        {"tst/data/w1.dat": PEN},
        {"1a/tst/w1.dat": segments('.SEGMENT CHARACTER 0 ? "a"')},
    )
    (up,) = load_unipen(root, use_cache=False, y_axis={"tst": "up"}).samples
    (down,) = load_unipen(root, use_cache=False, y_axis={"tst": "down"}).samples
    assert np.allclose(up.strokes[0].y, np.arange(10) / 10)
    assert np.allclose(down.strokes[0].y, -np.arange(10) / 10)
    assert np.array_equal(up.strokes[0].x, down.strokes[0].x)


def test_headers_change_and_nest(tmp_path: Path) -> None:
    """A nested `.doc` sets units; a later header in the pen file overrides them from there on."""
    doc = ".COORD X Y\n.X_POINTS_PER_INCH 254\n.Y_POINTS_PER_INCH 127\n.POINTS_PER_SECOND 100\n"
    pen = ".INCLUDE tst/w.doc\n" + pen_blocks("Du") + ".X_POINTS_PER_MM 2\n" + pen_blocks("D")
    root = make_tree(
        tmp_path,
        {"tst/w.doc": doc, "tst/data/w1.dat": pen},
        {"1a/tst/w1.dat": segments('.SEGMENT CHARACTER 0-1 ? "a"')},
    )
    (s,) = load(root).samples
    first, second = s.strokes
    assert np.allclose(first.x, np.arange(10) * 0.1) and np.allclose(first.y, np.arange(10) * 0.2)
    assert np.allclose(second.x, np.arange(10) * 0.5) and np.allclose(second.y, np.arange(10) * 0.2)
    assert s.writer == "tst/w1"  # no .WRITER_ID: donor + file


def test_missing_nested_include(tmp_path: Path) -> None:
    pen = ".INCLUDE tst/gone.doc\n" + PEN
    root = make_tree(
        tmp_path,
        {"tst/data/w1.dat": pen},
        {"1a/tst/w1.dat": segments('.SEGMENT CHARACTER 0 ? "a"')},
    )
    (skip,) = load(root).skipped
    assert skip.reason == "missing_include" and "tst/gone.doc" in skip.detail


def test_parse_range_shapes() -> None:
    counts = [5, 6, 7, 8]
    assert parse_range("2", counts) == [(2, 0, 7)]
    assert parse_range("1-2", counts) == [(1, 0, 6), (2, 0, 7)]
    assert parse_range("0:3-1:2", counts) == [(0, 3, 5), (1, 0, 3)]
    assert parse_range("1-2:4", counts) == [(1, 0, 6), (2, 0, 5)]
    assert parse_range("0:4-1", counts) == [(0, 4, 5), (1, 0, 6)]
    assert parse_range("3:7", counts) == [(3, 7, 8)]
    assert parse_range("0,2:1-2:2", counts) == [(0, 0, 5), (2, 1, 3)]
    for bad in ("4", "0-4", "0:5", "1:2-1:1", "2-1", "", "1-", "a", "1:-2"):
        with pytest.raises(unipen.BadRange):
            parse_range(bad, counts)
