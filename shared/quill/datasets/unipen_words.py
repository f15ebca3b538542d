"""UNIPEN words (`.SEGMENT WORD`, sets 6 cursive and 7 mixed): whole written words with timing.

The same tree layout, pen files, ranges, units and clocks as the character loader
(quill.datasets.unipen, whose parsing this reuses); only which segments are kept differs: a
`.SEGMENT WORD <range> <quality> "<word>"` line becomes one `Sample` whose `char` is the word
(letters only, 1..MAX_WORD_LETTERS of them; `unusable_word` otherwise, `not_word` for other
levels). The letters inside a word are not segmented in this data (no `.SEGMENT CHARACTER`
under the words): quill.word_layout estimates where each letter lies.

y axis (WORD_Y_AXIS): none of these donors states it either. Decided from the data, read as
y up: in lowercase words with ascenders (b d f h k l t) and no descenders, the median of the
ink lies below the middle of the word's height (the body low, the ascenders above) in 87-100 %
of each donor's words (apc 96.5, apd 91.5, ape 90.6, kai 93.1, kar 90.5, pap 86.9, pcl 89.3,
sie 99.7 %); rim writes capitals only: its words that start with a stem capital (B D E F H
...) start in the upper half in 89 % (tests/test_words.py recomputes a share on the loaded
output, so a wrong entry fails). Writers: `<donor>/<.WRITER_ID>`, else `<donor>/<data file
stem>`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from quill.datasets.cache import cached
from quill.datasets.unipen import (
    MIN_POINTS,
    PLAUSIBLE_RATE_HZ,
    SegmentLevel,
    data_files,
    parse_unipen,
    source_files,
)
from quill.samples import LoadResult

__all__ = [
    "LOADER_NAME",
    "LOADER_VERSION",
    "MAX_WORD_LETTERS",
    "MAX_WORD_EXTENT_MM",
    "WORD_Y_AXIS",
    "WORDS",
    "word_files",
    "default_words_root",
    "load_unipen_words",
]

LOADER_NAME = "unipen-words"
LOADER_VERSION = 1
MAX_WORD_LETTERS = 32
MAX_WORD_EXTENT_MM = 400.0  # a word wider or taller than this is not in the stated units
WORD_Y_AXIS: dict[str, str] = dict.fromkeys(
    ("apc", "apd", "ape", "kai", "kar", "pap", "pcl", "rim", "sie"), "up"
)


@dataclass(frozen=True)
class _WordLevel(SegmentLevel):
    """`.SEGMENT WORD` lines whose label is a word of letters."""

    level: str = "WORD"
    max_extent_mm: float = MAX_WORD_EXTENT_MM
    other_level: str = "not_word"
    bad_label: str = "unusable_word"

    def usable(self, label: str) -> bool:
        return 0 < len(label) <= MAX_WORD_LETTERS and label.isalpha()


WORDS = _WordLevel()


def word_files(
    root: Path, donors: Iterable[str] | None = None, sets: Iterable[str] | None = None
) -> list[Path]:
    """The `.dat` files of `<root>/data/<set>/<donor>/`, of the given donors and sets (all by
    default), sorted."""
    root = Path(root)
    want_d = None if donors is None else set(donors)
    want_s = None if sets is None else {str(s) for s in sets}
    out = []
    for path in data_files(root):
        parts = path.relative_to(root / "data").parts
        if len(parts) < 3:
            continue
        if (want_s is None or parts[0] in want_s) and (want_d is None or parts[1] in want_d):
            out.append(path)
    return out


def default_words_root(data_paths: Iterable[str | Path] | None = None) -> Path:
    """The words tree beside the data: `<data path>/../words/unipen` for the first data path
    (QUILL_DATA when none is given) that has one, else `<project>/../shared/words/unipen`."""
    from quill.datasets import PROJECT_ROOT, default_data_paths

    paths = [Path(p) for p in data_paths] if data_paths else default_data_paths()
    for p in paths:
        for base in (p, p.parent):
            cand = base.parent / "words" / "unipen"
            if (cand / "data").is_dir():
                return cand
    return PROJECT_ROOT.parent / "shared" / "words" / "unipen"


def load_unipen_words(
    root: Path,
    *,
    donors: Iterable[str] | None = None,
    sets: Iterable[str] | None = None,
    use_cache: bool = True,
    y_axis: Mapping[str, str] | None = None,
) -> LoadResult:
    """Words of a UNIPEN words tree (`<root>/data/{6,7}/<donor>`, `<root>/include`).

    Each kept word is a `Sample` with `char` = the word, strokes in mm (y up), t in s from the
    word's first point (None without a trustworthy clock), writer `<donor>/<WRITER_ID>`, id
    `<data/...dat>:<line>`; what was skipped, with a reason. `donors` / `sets` ("6", "7")
    restrict the files read. With `use_cache`, kept in the content-keyed cache.
    """
    root = Path(root)
    if not (root / "data").is_dir() or not (root / "include").is_dir():
        raise FileNotFoundError(f"{root}: not a UNIPEN words tree (needs data/ and include/)")
    donors = None if donors is None else sorted(set(donors))
    sets = None if sets is None else sorted({str(s) for s in sets})
    paths = word_files(root, donors, sets)
    axes = {**WORD_Y_AXIS, **(y_axis or {})}

    def build() -> LoadResult:
        return parse_unipen(root, y_axis=axes, level=WORDS, paths=paths)

    if not use_cache:
        return build()
    params = {
        "root": str(root.resolve()),
        "y_axis": axes,
        "donors": donors,
        "sets": sets,
        "limits": [MIN_POINTS, MAX_WORD_EXTENT_MM, MAX_WORD_LETTERS, list(PLAUSIBLE_RATE_HZ)],
    }
    included = [p for p in source_files(root) if p.is_relative_to(root / "include")]
    return cached(LOADER_NAME, LOADER_VERSION, paths + included, build, root=root, params=params)
