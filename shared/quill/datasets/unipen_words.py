"""UNIPEN words (`.SEGMENT WORD`, sets 6 cursive and 7 mixed): whole written words with timing.

The same tree layout, pen files, ranges, units and clocks as the character loader
(quill.datasets.unipen, whose parsing this reuses); only which segments are kept differs: a
`.SEGMENT WORD <range> <quality> "<word>"` line becomes one `Sample` whose `char` is the word
(letters only, 1..MAX_WORD_LETTERS of them; `unusable_word` otherwise, `not_word` for other
levels). The letters inside a word are not segmented in this data (no `.SEGMENT CHARACTER`
under the words): quill.word_layout estimates where each letter lies.

y axis (WORD_Y_AXIS): none of these donors states it either. Decided from the data as for the
characters: read as y up, in >= 90 % of each donor's capitalized words the first letter's top
lies above the top of the rest of the word (tests/test_words.py recomputes the shares on the
loaded output). Writers: `<donor>/<.WRITER_ID>`, else `<donor>/<data file stem>`.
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
