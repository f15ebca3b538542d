"""UNIPEN `train_r01_v07` loader: `.SEGMENT CHARACTER` lines pointing into `.INCLUDE`d pen files.

Layout: `<root>/data/<set>/<donor>/**/*.dat` hold `.INCLUDE <relpath>` (relative to
`<root>/include/`) and `.SEGMENT CHARACTER <range> <quality> "<label>"` lines. `.INCLUDE` is
textual: headers and components of included files apply in order, nested includes too.

Rules used, each checked against this copy of the data (see tests/test_unipen.py):

- Components are the `.PEN_DOWN`/`.PEN_UP` blocks that hold at least one point, numbered from 0
  in file order. Empty blocks (a bare `.PEN_UP` closing a pen-down block) are not components:
  with this rule all segment ends of 17 donors but 6 (of 5,932 in cea) lie on pen-down
  components, Toshiba (`tos`) segments cover `up down up [down up]` groups (hover, ink, hover)
  one per box, and each of the 91,365 segments holds pen-down points. Counting empty blocks
  too puts about half of all segment ends on empty blocks.
- Ranges: comma-separated items `c`, `c-d`, `c:p`, `c:p-d:q`, `c-d:q`, `c:p-d` (component:point,
  both 0-based, inclusive; `kai` uses point 0 and never point == length).
- Only pen-down parts become strokes; pen-up points inside a range only advance the clock.
- Units: `.X/Y_POINTS_PER_INCH` or `.X/Y_POINTS_PER_MM`, whichever was stated last; `.COORD`
  defaults to `X Y`. A character over MAX_EXTENT_MM across is not in the stated units (IBM
  stores about a fifth of its characters box-normalised, 200-1100 mm at 200 points/inch):
  skipped as `implausible_size`. Stated units are kept even where they look off (gmd 1.8 mm,
  apb 21 mm median height; app.doc itself says "actual pen tip travel distances are unknown").
- Time: a `T` column in `.COORD` is in milliseconds (`sie`: steps of 14 at a stated 66 points/s);
  otherwise point index / `.POINTS_PER_SECOND`, plus `.DT` (ms) where stated. Pen-up time that
  was not recorded (empty `.PEN_UP` blocks) counts as one sampling period. A stated rate outside
  PLAUSIBLE_RATE_HZ is not trusted (`kai` states 9600/s, a serial line speed rather than a
  tablet's rate; `art` 10/s for ~27 points per character): those strokes get t=None.
- y axis: see Y_AXIS.
- Samples: single-character labels only (`unknown_character` otherwise), >= MIN_POINTS points;
  writer `<donor>/<.WRITER_ID>` (else `<donor>/<data file stem>`), id `<data/...dat>:<line>`.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from itertools import compress
from pathlib import Path

import numpy as np

from quill.datasets.cache import cached
from quill.errors import QuillError
from quill.samples import DataFormatError, LoadResult, Sample, Skip, Stroke

__all__ = [
    "LOADER_NAME",
    "LOADER_VERSION",
    "SOURCE",
    "MIN_POINTS",
    "PLAUSIBLE_RATE_HZ",
    "MAX_EXTENT_MM",
    "Y_AXIS",
    "BadRange",
    "SegmentLevel",
    "CHARACTERS",
    "PenData",
    "PenFiles",
    "parse_range",
    "data_files",
    "source_files",
    "parse_unipen",
    "load_unipen",
]

LOADER_NAME = "unipen"
LOADER_VERSION = 1  # bump whenever the output for the same input files changes
SOURCE = "unipen"
MIN_POINTS = 8  # per sample, all strokes together
PLAUSIBLE_RATE_HZ = (20.0, 1000.0)

MAX_EXTENT_MM = 100.0  # a character wider or taller than this is not in the stated units

# Direction of the raw y axis per donor. Nothing in train_r01_v07 states it (no header keyword,
# no `.doc` text, nothing in CDROM-README), so it was decided from the data: in raw coordinates,
# read as y up, the body of g/p/q/y lies above the middle of the character in >= 84 % of each
# donor's samples and the body of b/d/h/k below it in >= 91 % (i/j dots above the stem in
# >= 82 %); uqb, which has no lowercase, starts 7/T/E/F/P/R/B/D/Z/5 in the upper half in 90 %.
# pri (no resolution, skipped) agrees: 100 % and 97 %. mot even stores y negated. So every donor
# of this copy has y up; the flip for "down" exists for other copies and for callers.
# tests/test_unipen.py recomputes these shares on the loaded output, so a wrong entry fails.
# A donor not listed is skipped with reason `unknown_axis` unless the caller passes `y_axis`.
_DONORS = ("aga", "apa", "apb", "app", "art", "cea", "ceb", "gmd", "ibm")
_DONORS += ("kai", "lav", "lou", "mot", "pri", "sie", "tos", "uqb", "val")
Y_AXIS: dict[str, str] = dict.fromkeys(_DONORS, "up")

_SEGMENT = re.compile(r"^\.SEGMENT[ \t]+(\S+)[ \t]+(\S+)(?:[ \t]+(\S+))?(?:[ \t]+(.*?))?\s*$")
_ITEM = re.compile(r"^(\d+)(?::(\d+))?(?:-(\d+)(?::(\d+))?)?$")
_NUM = rb"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_WHITESPACE = np.zeros(256, bool)
_WHITESPACE[[9, 10, 11, 12, 13, 32]] = True  # what bytes.split() splits on
_MAX_DIGITS = 15  # longer integers go through float()
_PEN = (b"PEN_DOWN", b"PEN_UP")
_HEADER_KEYS = {"POINTS_PER_SECOND", "COORD", "WRITER_ID"}
_RESOLUTION = re.compile(r"^([XY])_POINTS_PER_(INCH|MM)$")


class BadRange(QuillError, ValueError):
    """A `.SEGMENT` range that is malformed or points outside the pen data."""

    code = "bad_range"


# ---------------------------------------------------------------- pen files


@dataclass
class PenData:
    """Pen components of one include file (nested includes spliced in), with their headers."""

    comps: list[np.ndarray] = field(default_factory=list)  # (n, k) raw rows per component
    down: list[bool] = field(default_factory=list)
    first_index: list[int] = field(default_factory=list)  # sample index of the first row
    dt_ms: list[float] = field(default_factory=list)  # `.DT` stated before the component, summed
    header_of: list[int] = field(default_factory=list)  # index into `headers`
    headers: list[dict[str, str]] = field(default_factory=lambda: [{}])
    n_index: int = 0  # sample index after the last component
    dt_end: float = 0.0  # `.DT` stated so far, summed
    missing: list[str] = field(default_factory=list)  # includes that were not found
    error: DataFormatError | None = None
    units_memo: dict[int, _Units] = field(default_factory=dict)

    @property
    def header(self) -> dict[str, str]:
        """The header in effect at the end."""
        return self.headers[-1]

    def add(self, blocks: list[np.ndarray | None], down: list[bool]) -> None:
        """Append the non-empty blocks as components under the header in effect."""
        keep = [i for i, b in enumerate(blocks) if b is not None]
        sizes = [len(blocks[i]) for i in keep]
        firsts = np.cumsum([self.n_index] + sizes).tolist()
        self.comps.extend(blocks[i] for i in keep)
        self.down.extend(down[i] for i in keep)
        self.first_index.extend(firsts[:-1])
        self.dt_ms.extend([self.dt_end] * len(keep))
        self.header_of.extend([len(self.headers) - 1] * len(keep))
        self.n_index = firsts[-1]

    def units(self, comp: int) -> _Units:
        """The header of component `comp`, interpreted (memoised per header snapshot)."""
        h = self.header_of[comp]
        if h not in self.units_memo:
            self.units_memo[h] = _Units.of(self.headers[h])
        return self.units_memo[h]

    def set_header(self, key: str, value: str) -> None:
        """State `key`; a resolution in inches replaces one in mm for that axis and vice versa."""
        self.headers.append(_merged(self.header, {key: value}))

    def append(self, other: PenData) -> None:
        """Splice `other` (parsed on its own) in at the end, under the header in effect."""
        self.missing.extend(other.missing)
        self.error = self.error or other.error
        base, offset, start, dt0 = self.header, len(self.headers), self.n_index, self.dt_end
        self.headers.extend(_merged(base, h) for h in other.headers)
        self.comps.extend(other.comps)
        self.down.extend(other.down)
        self.first_index.extend(start + i for i in other.first_index)
        self.dt_ms.extend(dt0 + d for d in other.dt_ms)
        self.header_of.extend(offset + h for h in other.header_of)
        self.n_index += other.n_index
        self.dt_end += other.dt_end


def _merged(base: Mapping[str, str], update: Mapping[str, str]) -> dict[str, str]:
    """`base` with `update` stated after it (resolution keys replace their inch/mm sibling)."""
    out = dict(base)
    for key, value in update.items():
        m = _RESOLUTION.match(key)
        if m:
            out.pop(f"{m[1]}_POINTS_PER_{'MM' if m[2] == 'INCH' else 'INCH'}", None)
        out[key] = value
    return out


class PenFiles:
    """Parses each file under `include/` once; `chain` splices a data file's includes."""

    def __init__(self, include_dir: Path) -> None:
        self.include_dir = include_dir
        self._files: dict[str, PenData] = {}
        self._chains: dict[tuple[str, ...], tuple[PenData, list[int]]] = {}
        self._converted: dict[tuple[tuple[str, ...], bool], _Converted] = {}

    def chain(self, rels: tuple[str, ...]) -> tuple[PenData, list[int]]:
        """The includes `rels`, in order, as one PenData, and its component sizes (cached)."""
        if rels not in self._chains:
            out = PenData()
            for rel in rels:
                self._include(out, rel, ())
            self._chains[rels] = out, [len(c) for c in out.comps]
        return self._chains[rels]

    def converted(self, rels: tuple[str, ...], flip: bool) -> _Converted:
        """`chain(rels)` in mm (y negated if `flip`) and seconds (cached)."""
        if (rels, flip) not in self._converted:
            self._converted[rels, flip] = _convert(self.chain(rels)[0], flip)
        return self._converted[rels, flip]

    def _include(self, out: PenData, rel: str, stack: tuple[str, ...]) -> None:
        """Splice file `rel` into `out`, or note it as missing."""
        if rel not in self._files:
            path = self.include_dir / rel
            if rel in stack or not path.is_file():  # absent, or including itself
                out.missing.append(rel)
                return
            self._files[rel] = self._parse(path, stack + (rel,))
        out.append(self._files[rel])

    def _parse(self, path: Path, stack: tuple[str, ...]) -> PenData:
        """Components, headers, `.DT` and nested includes of one file."""
        data = path.read_bytes()
        chunks, offsets = _keyword_chunks(data)
        is_pen = [c.startswith(_PEN) for c in chunks]
        pen_chunks = list(compress(chunks, is_pen))
        pen = PenData()
        try:
            blocks = _block_rows(pen_chunks)
        except _BadLine as exc:
            at = list(compress(offsets, is_pen))[exc.block] + exc.offset
            line, text = _line_at(data, at)
            pen.error = DataFormatError(path, line, f"bad coordinate line {text!r}")
            return pen
        down = [c.startswith(b"PEN_DOWN") for c in pen_chunks]
        done = 0  # pen blocks added so far
        events = [i for i, p in enumerate(is_pen) if not p]
        for rank, i in enumerate([*events, len(chunks)]):
            if i - rank > done:  # the pen blocks before this event
                pen.add(blocks[done : i - rank], down[done : i - rank])
                done = i - rank
            if i < len(chunks) and not self._event(pen, chunks[i], stack):
                return pen
        return pen

    def _event(self, pen: PenData, chunk: bytes, stack: tuple[str, ...]) -> bool:
        """Apply one non-pen keyword line to `pen`; False if an include was malformed."""
        head = chunk.split(b"\n", 1)[0].decode("latin-1").replace("\t", " ")
        key, _, arg = head.partition(" ")
        key, arg = key.strip(), arg.strip()
        if key == "DT":
            pen.dt_end += _number(arg) or 0.0
        elif key in _HEADER_KEYS or _RESOLUTION.match(key):
            pen.set_header(key, arg)
        elif key == "INCLUDE" and arg:
            self._include(pen, arg.split()[0], stack)
        return pen.error is None


def _keyword_chunks(data: bytes) -> tuple[list[bytes], list[int]]:
    """The file cut before each keyword line (`.` + capital at a line start), dot dropped.

    Returns the chunks and their byte offsets in `data`; text before the first keyword is dropped.
    """
    chunks = (b"\n" + data).split(b"\n.")
    if not all(c[:1].isupper() for c in chunks[1:]):  # a line such as ".5 3": not a keyword
        merged: list[bytes] = [chunks[0]]
        for c in chunks[1:]:
            if c[:1].isupper():
                merged.append(c)
            else:
                merged[-1] += b"\n." + c
        chunks = merged
    offsets = np.cumsum([len(c) + 2 for c in chunks]) - 1  # `+ 2`: the "\n." cut
    return chunks[1:], offsets[:-1].tolist()


class _BadLine(QuillError, ValueError):
    """A line of pen data that is not a row of numbers like its block's first row."""

    code = "bad_data"

    def __init__(self, block: int, offset: int) -> None:
        super().__init__(f"bad pen data line in block {block} at byte {offset}")
        self.block, self.offset = block, offset  # which chunk, byte offset in it


def _block_rows(chunks: list[bytes]) -> list[np.ndarray | None]:
    """Rows after the keyword line of each pen chunk, as (n, k) float arrays (None if empty).

    Vectorised over all chunks of a file at once; raises _BadLine at the first bad line.
    """
    if not chunks:
        return []
    buf = np.frombuffer(b"\n".join(chunks), np.uint8)
    chunk_start = np.cumsum([0] + [len(c) + 1 for c in chunks[:-1]])
    newlines = np.flatnonzero(buf == 10)
    starts, ends = _runs(~_WHITESPACE[buf])
    line_of = np.searchsorted(newlines, starts)  # 0-based line of each token
    head = np.zeros(len(newlines) + 1, bool)
    head[np.searchsorted(newlines, chunk_start)] = True  # the keyword lines
    body = ~head[line_of]
    starts, ends, line_of = starts[body], ends[body], line_of[body]
    first = np.searchsorted(starts, chunk_start)  # first token of each chunk
    last = np.append(first[1:], len(starts))
    if not len(starts):
        return [None] * len(chunks)
    values, bad = _numbers(buf, starts, ends)
    per_line = np.bincount(line_of)[line_of]  # tokens on the token's line
    k = np.where(first < last, per_line[np.minimum(first, len(starts) - 1)], 0)
    bad |= per_line != np.repeat(k, last - first)
    if bad.any():
        at = int(starts[np.argmax(bad)])
        block = int(np.searchsorted(chunk_start, at, side="right")) - 1
        raise _BadLine(block, at - int(chunk_start[block]))
    return [
        values[f:t].reshape(-1, n) if n else None
        for f, t, n in zip(first.tolist(), last.tolist(), k.tolist(), strict=True)
    ]


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (exclusive) indices of the runs of True in `mask`."""
    d = np.diff(mask.view(np.int8), prepend=np.int8(0), append=np.int8(0))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def _numbers(
    buf: np.ndarray, starts: np.ndarray, ends: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Tokens `buf[starts[i]:ends[i]]` as floats, and which of them are not numbers.

    Optionally signed integers are parsed vectorised, one digit column at a time; the rare other
    tokens (decimals, exponents, junk) go through float().
    """
    negative = buf[starts] == 45
    signed = negative | (buf[starts] == 43)
    first, digits = starts + signed, ends - starts - signed
    values = np.zeros(len(starts))
    simple = (digits > 0) & (digits <= _MAX_DIGITS)
    for j in range(min(int(digits.max()), _MAX_DIGITS)):
        live = j < digits
        d = buf[np.minimum(first + j, len(buf) - 1)].astype(np.int16) - 48
        simple &= ~live | ((d >= 0) & (d <= 9))
        values = np.where(live, values * 10 + d, values)
    values[negative] *= -1.0
    bad = np.zeros(len(starts), bool)
    for i in np.flatnonzero(~simple).tolist():
        text = buf[starts[i] : ends[i]].tobytes()
        values[i] = float(text) if re.fullmatch(_NUM, text) else np.nan
        bad[i] = not np.isfinite(values[i])
    return values, bad


def _line_at(data: bytes, offset: int) -> tuple[int, str]:
    """1-based line number and text of the line holding byte `offset`."""
    lo = data.rfind(b"\n", 0, offset) + 1
    hi = data.find(b"\n", offset)
    text = data[lo : hi if hi >= 0 else None].decode("latin-1").strip()
    return data.count(b"\n", 0, offset) + 1, text


def _number(text: str) -> float | None:
    """The first word of `text` as a float, or None."""
    try:
        return float(text.split()[0])
    except (ValueError, IndexError):
        return None


# ---------------------------------------------------------------- ranges


def parse_range(text: str, counts: list[int]) -> list[tuple[int, int, int]]:
    """`(component, start, stop)` pieces (stop exclusive) of a range; BadRange if invalid."""
    a, dash, b = text.partition("-")
    if a.isdigit() and (not dash or b.isdigit()) and int(a) <= int(b or a) < len(counts):
        return [(c, 0, counts[c]) for c in range(int(a), int(b or a) + 1)]  # `c`, `c-d`
    pieces: list[tuple[int, int, int]] = []
    for item in text.split(","):
        m = _ITEM.match(item)
        if not m:
            raise BadRange(f"cannot parse {item!r}")
        a, p, b, q = (None if g is None else int(g) for g in m.groups())
        if b is None:  # `c` or `c:p`
            b, q = a, p
        _check_end(a, p, counts)
        _check_end(b, q, counts)
        p = 0 if p is None else p
        q = counts[b] - 1 if q is None else q
        if (a, p) > (b, q):
            raise BadRange(f"{item!r} runs backwards")
        pieces.extend(
            (c, p if c == a else 0, q + 1 if c == b else counts[c]) for c in range(a, b + 1)
        )
    return pieces


def _check_end(c: int, p: int | None, counts: list[int]) -> None:
    if c >= len(counts):
        raise BadRange(f"component {c} past the end ({len(counts)} components)")
    if p is not None and p >= counts[c]:
        raise BadRange(f"point {c}:{p} past the end ({counts[c]} points)")


# ---------------------------------------------------------------- samples


@dataclass(frozen=True)
class _Units:
    """What a header says: mm per unit, sampling rate, column of X, Y, T, writer; or a problem."""

    mm_x: float
    mm_y: float
    rate: float | None  # None: unstated or not plausible
    ix: int
    iy: int
    it: int | None
    ncols: int
    writer: str | None
    problem: tuple[str, str] | None = None  # (skip reason, detail) if unusable

    @staticmethod
    def of(h: Mapping[str, str]) -> _Units:
        """Interpret one header snapshot."""
        cols = h.get("COORD", "X Y").upper().split()
        writer = h.get("WRITER_ID", "").split()
        rate = _number(h.get("POINTS_PER_SECOND", ""))
        if rate is not None and not PLAUSIBLE_RATE_HZ[0] <= rate <= PLAUSIBLE_RATE_HZ[1]:
            rate = None
        mm_x, mm_y = _mm_per_unit(h, "X"), _mm_per_unit(h, "Y")
        problem = None
        if mm_x is None or mm_y is None:
            problem = ("no_resolution", "no positive X/Y_POINTS_PER_INCH or _PER_MM in effect")
        elif "X" not in cols or "Y" not in cols:
            problem = ("bad_coord", f".COORD {' '.join(cols)} lacks X or Y")
        return _Units(
            mm_x or 0.0,
            mm_y or 0.0,
            rate,
            cols.index("X") if "X" in cols else 0,
            cols.index("Y") if "Y" in cols else 0,
            cols.index("T") if "T" in cols else None,
            len(cols),
            writer[0] if writer else None,
            problem,
        )


def _mm_per_unit(h: Mapping[str, str], axis: str) -> float | None:
    """mm per tablet unit along `axis` ("X" or "Y"), or None if unstated or not positive."""
    for unit, mm in (("INCH", 25.4), ("MM", 1.0)):
        v = _number(h.get(f"{axis}_POINTS_PER_{unit}", ""))
        if v is not None:
            return mm / v if v > 0 else None
    return None


class _SkipSample(QuillError):
    """Raised while building one sample; becomes a Skip with this reason and detail."""

    code = "skipped"

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason, self.detail = reason, detail


@dataclass(frozen=True)
class _Segment:
    """One `.SEGMENT` line of a data file."""

    line: int
    level: str
    range: str
    label: str


def _label(text: str | None) -> str:
    """The label without its quotes (`\\"` and `\\\\` unescaped)."""
    text = (text or "").strip()
    if len(text) >= 2 and text[0] == text[-1] == '"':
        text = text[1:-1].replace('\\"', '"').replace("\\\\", "\\")
    return text


def _read_dat(path: Path) -> tuple[list[str], list[_Segment | int]]:
    """Includes and segments of a data file; an int stands for an unparseable segment line."""
    includes: list[str] = []
    segments: list[_Segment | int] = []
    for no, line in enumerate(path.read_text("latin-1").splitlines(), 1):
        if line.startswith(".INCLUDE"):
            words = line.split()
            if len(words) > 1:
                includes.append(words[1])
        elif line.startswith(".SEGMENT"):
            m = _SEGMENT.match(line)
            segments.append(_Segment(no, m[1], m[2], _label(m[4])) if m else no)
    return includes, segments


@dataclass
class _Converted:
    """All components of a PenData in output units, converted in bulk per header in effect.

    Component c is rows `offset[c]:` of `arrays[group[c]]` (x mm, y mm up, clock ticks) and has
    bounding box `box[c]`. Ticks are sample indices (`per_second` = the rate) or T in ms
    (`per_second` = 1000); `per_second` None: no trustworthy clock.
    """

    arrays: list[tuple[np.ndarray, np.ndarray, np.ndarray]]
    per_second: list[float | None]  # per group
    uses_dt: list[bool]  # per group: `.DT` adds to the ticks (index clocks)
    group: list[int]
    offset: list[int]
    box: list[tuple[float, float, float, float]]  # xmin, xmax, ymin, ymax
    problem: list[tuple[str, str] | None]  # why a component cannot be used

    def piece(self, c: int, a: int, b: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x, y and clock ticks of rows a:b of component c (views)."""
        x, y, ticks = self.arrays[self.group[c]]
        o = self.offset[c]
        return x[o + a : o + b], y[o + a : o + b], ticks[o + a : o + b]


def _convert(pen: PenData, flip: bool) -> _Converted:
    """Convert all components, one vectorised pass per header in effect."""
    n = len(pen.comps)
    out = _Converted([], [], [], [0] * n, [0] * n, [(0.0, 0.0, 0.0, 0.0)] * n, [None] * n)
    groups: dict[int, list[int]] = {}
    for c in range(n):
        groups.setdefault(pen.header_of[c], []).append(c)
    for comps in groups.values():
        u = pen.units(comps[0])
        bad = u.problem or next(
            (
                ("bad_coord", f"{pen.comps[c].shape[1]} columns, .COORD has {u.ncols}")
                for c in comps
                if pen.comps[c].shape[1] != u.ncols
            ),
            None,
        )
        if bad:
            for c in comps:
                out.problem[c] = bad
        else:
            _convert_group(pen, comps, u, flip, out)
    return out


def _convert_group(pen: PenData, comps: list[int], u: _Units, flip: bool, out: _Converted) -> None:
    """Convert components `comps`, which share the units `u`, into `out`."""
    sizes = [len(pen.comps[c]) for c in comps]
    raw = np.concatenate([pen.comps[c] for c in comps])
    first = np.cumsum([0] + sizes[:-1])
    x = raw[:, u.ix] * u.mm_x
    y = raw[:, u.iy] * (-u.mm_y if flip else u.mm_y)
    if u.it is not None:  # a T column, in ms
        ticks, per_second = raw[:, u.it], 1000.0
    else:  # the sample index in the file
        shift = np.repeat([pen.first_index[c] for c in comps] - first, sizes)
        ticks, per_second = np.arange(len(raw)) + shift.astype(np.float64), u.rate
    boxes = [f.reduceat(v, first).tolist() for v in (x, y) for f in (np.minimum, np.maximum)]
    g = len(out.arrays)
    out.arrays.append((x, y, ticks))
    out.per_second.append(per_second)
    out.uses_dt.append(u.it is None)
    for c, o, box in zip(comps, first.tolist(), zip(*boxes, strict=True), strict=True):
        out.group[c], out.offset[c], out.box[c] = g, o, box


def _strokes(
    pen: PenData,
    conv: _Converted,
    pieces: list[tuple[int, int, int]],
    counts: list[int],
    max_extent_mm: float = MAX_EXTENT_MM,
) -> list[Stroke]:
    """Pen-down pieces as strokes in mm (y up), t in s from the first pen-down point."""
    down = [p for p in pieces if pen.down[p[0]]]
    if not down:
        raise _SkipSample("empty_segment", "no pen-down points in the range")
    for c, _, _ in down:
        if conv.problem[c]:
            raise _SkipSample(*conv.problem[c])
    n = sum(b - a for _, a, b in down)
    if n < MIN_POINTS:
        raise _SkipSample("too_few_points", f"{n} points")
    parts = [conv.piece(*p) for p in down]
    boxes = [
        conv.box[c] if b - a == counts[c] else (x.min(), x.max(), y.min(), y.max())
        for (c, a, b), (x, y, _) in zip(down, parts, strict=True)
    ]
    x0, x1, y0, y1 = zip(*boxes, strict=True)
    extent = float(max(max(x1) - min(x0), max(y1) - min(y0)))
    if extent > max_extent_mm:
        raise _SkipSample("implausible_size", f"{extent:.0f} mm across")
    return [
        Stroke(x, y, t) for (x, y, _), t in zip(parts, _clock(pen, conv, down, parts), strict=True)
    ]


def _clock(
    pen: PenData,
    conv: _Converted,
    down: list[tuple[int, int, int]],
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
) -> list[np.ndarray | None]:
    """Seconds from the first pen-down point, per piece; all None without one trusted clock.

    Ticks are differenced before scaling, so huge file clocks (a `.DT` of 22 days occurs) cost
    no precision.
    """
    groups = {conv.group[c] for c, _, _ in down}
    rates = {conv.per_second[g] for g in groups}
    if len(rates) != 1 or None in rates or len({conv.uses_dt[g] for g in groups}) != 1:
        return [None] * len(down)
    (per_second,) = rates
    c0, tick0 = down[0][0], parts[0][2][0]
    dt = conv.uses_dt[conv.group[c0]]
    return [
        (ticks - tick0) / per_second + ((pen.dt_ms[c] - pen.dt_ms[c0]) / 1000.0 if dt else 0.0)
        for (c, _, _), (_, _, ticks) in zip(down, parts, strict=True)
    ]


@dataclass
class _DatContext:
    """What every segment of one data file shares."""

    path: Path
    rel: str  # relative to the root, for ids
    donor: str
    pen: PenData
    conv: _Converted | None  # None: the donor's axis is unknown (or an include is missing)
    counts: list[int]


@dataclass(frozen=True)
class SegmentLevel:
    """Which `.SEGMENT` lines a load keeps: the hierarchy level, which labels are usable, the
    skip reasons for the others, and the largest plausible extent of one segment."""

    level: str = "CHARACTER"
    max_extent_mm: float = MAX_EXTENT_MM
    other_level: str = "not_character"
    bad_label: str = "unknown_character"

    def usable(self, label: str) -> bool:
        """One printable, non-space symbol (a character level label)."""
        return len(label) == 1 and label.isprintable() and not label.isspace()


CHARACTERS = SegmentLevel()


def _sample(ctx: _DatContext, seg: _Segment, level: SegmentLevel = CHARACTERS) -> Sample:
    """Build one Sample (its `char` the segment's label) or raise _SkipSample."""
    if seg.level.upper() != level.level:
        raise _SkipSample(level.other_level, f"hierarchy level {seg.level}")
    char = seg.label
    if not level.usable(char):
        raise _SkipSample(level.bad_label, repr(char))
    if ctx.pen.missing:
        raise _SkipSample("missing_include", f"not found: {', '.join(ctx.pen.missing)}")
    if ctx.conv is None:  # built whenever the axis is known and no include is missing
        raise _SkipSample("unknown_axis", f"y direction of donor {ctx.donor!r} is not known")
    try:
        pieces = parse_range(seg.range, ctx.counts)
    except BadRange as exc:
        raise _SkipSample("bad_range", f"{seg.range}: {exc}") from None
    try:
        strokes = _strokes(ctx.pen, ctx.conv, pieces, ctx.counts, level.max_extent_mm)
    except _SkipSample as exc:
        raise _SkipSample(exc.reason, f"{char!r}: {exc.detail}") from None
    writer = ctx.pen.units(pieces[0][0]).writer
    who = f"{ctx.donor}/{writer}" if writer else f"{ctx.donor}/{Path(ctx.rel).stem}"
    return Sample(char, who, SOURCE, tuple(strokes), f"{ctx.rel}:{seg.line}")


def _load_dat(
    path: Path,
    root: Path,
    files: PenFiles,
    y_axis: Mapping[str, str],
    strict: bool,
    level: SegmentLevel = CHARACTERS,
) -> LoadResult:
    """All samples of one data file; a malformed pen file raises (strict) or skips the file."""
    out = LoadResult()
    rel = path.relative_to(root).as_posix()
    parts = path.relative_to(root / "data").parts  # <set>/<donor>/...
    donor = parts[1] if len(parts) > 2 else ""
    includes, segments = _read_dat(path)
    pen, counts = files.chain(tuple(includes))
    if pen.error is not None:
        if strict:
            raise pen.error
        n = len(segments)
        out.skipped.append(Skip(str(path), None, "malformed_file", f"{pen.error} ({n} segments)"))
        return out
    axis = y_axis.get(donor)
    usable = axis in ("up", "down") and not pen.missing
    conv = files.converted(tuple(includes), axis == "down") if usable else None
    ctx = _DatContext(path, rel, donor, pen, conv, counts)
    for seg in segments:
        if isinstance(seg, int):
            out.skipped.append(Skip(str(path), seg, "bad_segment", "unparseable .SEGMENT line"))
            continue
        try:
            out.samples.append(_sample(ctx, seg, level))
        except _SkipSample as exc:
            out.skipped.append(Skip(str(path), seg.line, exc.reason, exc.detail))
    return out


def data_files(root: Path) -> list[Path]:
    """The `.dat` files under `<root>/data`, sorted."""
    return sorted(p for p in (root / "data").rglob("*.dat") if p.is_file())


def source_files(root: Path) -> list[Path]:
    """Every file a load may read (`data/` and `include/`), sorted: the cache key's inputs."""
    return sorted(p for d in ("data", "include") for p in (root / d).rglob("*") if p.is_file())


def parse_unipen(
    root: Path,
    *,
    strict: bool = False,
    y_axis: Mapping[str, str] | None = None,
    level: SegmentLevel = CHARACTERS,
    paths: list[Path] | None = None,
) -> LoadResult:
    """Parse a train_r01_v07 tree without the cache (see load_unipen); `level` says which
    segments to keep (quill.datasets.unipen_words keeps words), `paths` which data files to
    read (default all)."""
    root = Path(root)
    axes = {**Y_AXIS, **(y_axis or {})}
    files = PenFiles(root / "include")
    out = LoadResult()
    for path in data_files(root) if paths is None else paths:
        out.extend(_load_dat(path, root, files, axes, strict, level))
    return out


def load_unipen(
    root: Path,
    *,
    use_cache: bool = True,
    strict: bool = False,
    y_axis: Mapping[str, str] | None = None,
) -> LoadResult:
    """Samples of a train_r01_v07 tree (`<root>/data`, `<root>/include`) and what was skipped.

    x, y in mm with y up (origin arbitrary), t in s from the character's first point (None where
    there is no trustworthy clock), writer `<donor>/<WRITER_ID>`, source "unipen". A bad sample is
    skipped with a reason; a malformed pen file skips the data files using it (`malformed_file`),
    or raises DataFormatError if `strict`. `y_axis` overrides Y_AXIS per donor ("up"/"down").
    With `use_cache`, results are kept in the content-keyed cache (quill.datasets.cache).
    """
    root = Path(root)
    if not (root / "data").is_dir() or not (root / "include").is_dir():
        raise FileNotFoundError(f"{root}: not a UNIPEN tree (needs data/ and include/)")
    if not use_cache:
        return parse_unipen(root, strict=strict, y_axis=y_axis)
    params = {
        "root": str(root.resolve()),  # skips name absolute paths
        "strict": strict,
        "y_axis": {**Y_AXIS, **(y_axis or {})},
        "limits": [MIN_POINTS, MAX_EXTENT_MM, list(PLAUSIBLE_RATE_HZ)],
    }
    return cached(
        LOADER_NAME,
        LOADER_VERSION,
        source_files(root),
        lambda: parse_unipen(root, strict=strict, y_axis=y_axis),
        root=root,
        params=params,
    )
