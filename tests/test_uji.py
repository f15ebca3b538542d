from collections import Counter

import numpy as np
import pytest
from quill.datasets import load_paths
from quill.datasets.uji import UJI_MM_PER_UNIT, load_uji_v1, load_uji_v2
from quill.samples import DataFormatError

V2 = """// UJI Pen Characters v2 (test excerpt)
//  session 1
WORD a trn_UJI-W01-01
  NUMSTROKES 1
  POINTS 9 # 10 10 12 14 15 20 18 25 20 30 22 34 24 37 26 40 28 42
WORD i trn_UJI-W01-02
  NUMSTROKES 2
  POINTS 8 # 5 5 5 8 5 11 5 14 5 17 5 20 5 23 5 26
  POINTS 1 # 5 0
WORD b tst_UJI-W02-01
  NUMSTROKES 1
  POINTS 3 # 1 1 2 2 3 3
WORD ab tst_UJI-W02-02
  NUMSTROKES 1
  POINTS 8 # 1 1 2 2 3 3 4 4 5 5 6 6 7 7 8 8
"""


def test_real_uji_v1_counts(uji_v1):
    s = uji_v1.samples
    assert len(s) == 9 * 124
    chars = Counter(x.char for x in s)
    assert len(chars) == 62 and set(chars.values()) == {18}
    assert {x.writer for x in s} == {f"uji-w0{i}" for i in range(1, 10)}
    assert not uji_v1.skipped
    assert all(x.source == "uji-v1" and not x.timed for x in s)


def test_real_uji_v1_units_and_axis(uji_v1):
    # 'l' and '1' are tall: with y flipped to point up, they still span far more in y than x,
    # and their first point (top of the downstroke for most writers) lies above the last.
    tall = [x for x in uji_v1.samples if x.char in "l1" and x.n_strokes == 1]
    heights = np.array([np.ptp(x.strokes[0].y) for x in tall])
    widths = np.array([np.ptp(x.strokes[0].x) for x in tall])
    assert np.median(heights / np.maximum(widths, 1e-9)) > 2
    assert 3 < np.median(heights) < 20  # mm, at the assumed resolution
    downstrokes = np.mean([x.strokes[0].y[0] > x.strokes[0].y[-1] for x in tall])
    assert downstrokes > 0.7


def test_uji_v1_point_values(uji_v1_dir):
    first = load_uji_v1(uji_v1_dir / "UJIpenchars-w01").samples[0]
    assert first.char == "a"
    assert first.strokes[0].x[0] == pytest.approx(557 * UJI_MM_PER_UNIT)
    assert first.strokes[0].y[0] == pytest.approx(-844 * UJI_MM_PER_UNIT)


def test_uji_v2_parser_and_skips(tmp_path):
    f = tmp_path / "ujipenchars2.txt"
    f.write_text(V2)
    res = load_uji_v2(f)
    assert [s.char for s in res.samples] == ["a", "i"]
    assert res.samples[1].n_strokes == 2  # the dot is kept by the loader
    reasons = res.skip_counts()
    assert reasons == Counter({"too_few_points": 1, "unknown_character": 1})
    assert res.samples[0].writer == res.samples[1].writer == "uji-W01"
    assert res.samples[0].source == "uji-v2"
    assert load_paths([tmp_path]).samples[0].char == "a"  # folder detection


@pytest.mark.parametrize(
    ("text", "line", "what"),
    [
        ("WORD a x\n  NUMSTROKES 1\n  POINTS 2 # 1 2 3\n", 3, "2 points but has 3"),
        ("WORD a x\n  NUMSTROKES one\n", 2, "bad NUMSTROKES"),
        ("WORD a x\n  POINTS 1 # 1 1\n", 2, "expected NUMSTROKES"),
        ("WORD a x\n  NUMSTROKES 2\n  POINTS 1 # 1 1\n", 3, "file ends"),
        ("HELLO\n", 1, "expected WORD"),
        ("WORD a x\n  NUMSTROKES 1\n  POINTS 2 # 1 2 z 4\n", 3, "non-numeric"),
    ],
)
def test_uji_v2_malformed(tmp_path, text, line, what):
    f = tmp_path / "ujipenchars2.txt"
    f.write_text(text)
    with pytest.raises(DataFormatError) as exc:
        load_uji_v2(f)
    assert exc.value.line == line and what in str(exc.value)
    assert str(f) in str(exc.value)


def test_uji_v1_malformed(tmp_path):
    f = tmp_path / "UJIpenchars-w99"
    f.write_text('.LEXICON "a"\n.SEGMENT CHARACTER 0 ? "a"\n.PEN_DOWN\n 1 2\n 3 x\n.PEN_UP\n')
    with pytest.raises(DataFormatError) as exc:
        load_uji_v1(f)
    assert exc.value.line == 5 and "w99:5" in str(exc.value)


def test_uji_v1_skips_bad_samples_and_keeps_good(tmp_path):
    good = "".join(f" {i} {2 * i}\n" for i in range(10))
    f = tmp_path / "UJIpenchars-w42"
    f.write_text(
        '.LEXICON "a"\n'
        '.SEGMENT CHARACTER 0 ? "a"\n.PEN_DOWN\n' + good + ".PEN_UP\n"
        '.SEGMENT CHARACTER 1 ? "b"\n.PEN_DOWN\n.PEN_UP\n'
        '.SEGMENT CHARACTER 2 ? "c"\n.PEN_DOWN\n 1 1\n 2 2\n.PEN_UP\n'
    )
    res = load_uji_v1(f)
    assert [s.char for s in res.samples] == ["a"]
    assert res.skip_counts() == Counter({"empty_segment": 1, "too_few_points": 1})
    assert res.samples[0].writer == "uji-w42"
    assert [k.line for k in res.skipped] == [15, 18]


def test_v1_letters_take_the_strokes_their_segment_names(tmp_path, uji_v1_dir):
    """A file whose other segments were removed (the pen data stays) gives each kept letter its
    own strokes, not every stroke that follows; a segment naming strokes the file lacks is
    skipped with the reason."""
    import re

    from quill.datasets.uji import load_uji_v1

    src = uji_v1_dir / "UJIpenchars-w01"
    full = {s.sample_id.split(":")[0] + s.char: s for s in load_uji_v1(src).samples}
    lines = src.read_text().splitlines()
    kept = [
        ln
        for ln in lines
        if not (m := re.match(r'^\.SEGMENT CHARACTER \S+ \? "(.)"', ln)) or m.group(1) in "bk"
    ]
    subset = tmp_path / "UJIpenchars-w01"
    subset.write_text("\n".join(kept) + "\n")
    got = load_uji_v1(subset)
    assert sorted(s.char for s in got.samples) == ["b", "b", "k", "k"]
    for s in got.samples:
        same = [f for f in load_uji_v1(src).samples if f.char == s.char]
        assert any(
            len(f.strokes) == len(s.strokes) and np.array_equal(f.strokes[0].x, s.strokes[0].x)
            for f in same
        )
    assert {len(s.strokes) for s in got.samples if s.char == "k"} <= {1, 2, 3}
    bad = tmp_path / "bad" / "UJIpenchars-w01"
    bad.parent.mkdir()
    bad.write_text(subset.read_text().replace('CHARACTER 1 ? "b"', 'CHARACTER 9000 ? "b"', 1))
    skipped = load_uji_v1(bad).skipped
    assert [k.reason for k in skipped] == ["bad_delineation"] and "9000" in skipped[0].detail
    assert full  # the whole file still parses
