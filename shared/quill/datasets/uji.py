"""UJI Pen Characters loaders: v1 (UNIPEN-like `.SEGMENT` files) and v2 (`ujipenchars2.txt`).

A v1 `.SEGMENT CHARACTER 9-10 ? "j"` line names its strokes by index (UNIPEN's
delineation: the file's pen-down components counted from 0; `a-b` ranges, `,` lists): the
letter is those strokes, wherever they stand in the file, so a file whose other segments
were removed still gives each letter its own strokes, and a segment naming strokes the file
does not have is skipped (`bad_delineation`), never filled with the strokes that follow.

UJI states neither a sampling rate nor a resolution. We keep `t=None` (untimed) and convert tablet
units with UJI_MM_PER_UNIT (assumed 0.01 mm: letters then measure 5-13 mm, as handwriting does).
Tablet y grows downward; we flip it so y points up.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from quill.samples import DataFormatError, LoadResult, Sample, Skip, Stroke

__all__ = [
    "UJI_MM_PER_UNIT",
    "MIN_POINTS",
    "out_source",
    "is_uji_v1",
    "load_uji_v1",
    "is_uji_v2",
    "load_uji_v2",
]

UJI_MM_PER_UNIT = 0.01
MIN_POINTS = 8  # per sample, all strokes together
_POINT = re.compile(r"^\s*(-?\d+(?:\.\d+)?)\s+(-?\d+(?:\.\d+)?)\s*$")
_SEGMENT = re.compile(r'^\.SEGMENT\s+CHARACTER\s+(\S+)\s+\S+\s+"(.*)"\s*$')


def _to_stroke(points: list[tuple[float, float]]) -> Stroke:
    a = np.asarray(points, dtype=float) * UJI_MM_PER_UNIT
    return Stroke(x=a[:, 0], y=-a[:, 1])


def _finish(
    out: LoadResult, path: Path, line: int, char: str, writer: str, sid: str, strokes: list
) -> None:
    """Validate one parsed sample and add it to `out` as a Sample or a Skip."""
    strokes = [s for s in strokes if s]
    if len(char) != 1 or not char.isprintable() or char.isspace():
        out.skipped.append(Skip(str(path), line, "unknown_character", repr(char)))
    elif not strokes:
        out.skipped.append(Skip(str(path), line, "empty_segment", f"{char!r} has no points"))
    elif sum(len(s) for s in strokes) < MIN_POINTS:
        n = sum(len(s) for s in strokes)
        out.skipped.append(Skip(str(path), line, "too_few_points", f"{char!r}: {n} points"))
    else:
        out.samples.append(
            Sample(char, writer, out_source(path), tuple(_to_stroke(s) for s in strokes), sid)
        )


def out_source(path: Path) -> str:
    return "uji-v2" if path.name.startswith("ujipenchars2") else "uji-v1"


def is_uji_v1(path: Path) -> bool:
    """A UJI v1 file: a `.LEXICON`/`.SEGMENT CHARACTER` text with inline `.PEN_DOWN` points."""
    with open(path, errors="replace") as fh:
        head = fh.read(4096)
    return head.startswith(".LEXICON") and ".INCLUDE" not in head


def _delineation(spec: str) -> list[int] | None:
    """Stroke indices of a delineation such as `7`, `9-10` or `0-1,4`; None if malformed."""
    out: list[int] = []
    for part in spec.split(","):
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not m:
            return None
        a, b = int(m.group(1)), int(m.group(2) or m.group(1))
        if b < a or b - a > 1000:
            return None
        out.extend(range(a, b + 1))
    return out


def load_uji_v1(path: Path) -> LoadResult:
    """Parse one UJI v1 writer file (`UJIpenchars-wNN`); letters take the strokes their
    segment names (module docstring)."""
    out = LoadResult()
    m = re.search(r"w(\d+)$", path.name)
    writer = f"uji-w{m.group(1)}" if m else f"uji-{path.name}"
    segments: list[tuple[str, int, str]] = []  # char, line, delineation
    strokes: list[list[tuple[float, float]]] = []  # every pen-down component, in file order
    cur, down_at, lineno = None, 0, 0
    with open(path, errors="replace") as fh:
        for lineno, raw in enumerate(fh, 1):  # noqa: B007 (lineno is used after the loop)
            line = raw.strip()
            if not line:
                continue
            if line.startswith(".SEGMENT"):
                if cur is not None:
                    raise DataFormatError(
                        path, lineno, f"the stroke begun at line {down_at} has no .PEN_UP"
                    )
                seg = _SEGMENT.match(line)
                if not seg:
                    raise DataFormatError(path, lineno, f"malformed .SEGMENT line: {line!r}")
                segments.append((seg.group(2), lineno, seg.group(1)))
            elif line.startswith(".PEN_DOWN"):
                if cur is not None:
                    raise DataFormatError(
                        path, lineno, f"the stroke begun at line {down_at} has no .PEN_UP"
                    )
                cur, down_at = [], lineno
                strokes.append(cur)
            elif line.startswith(".PEN_UP"):
                cur = None
            elif line.startswith("."):
                continue  # .COMMENT, .DT, .LEXICON, .HIERARCHY ...
            elif cur is not None:
                pt = _POINT.match(raw)
                if not pt:
                    raise DataFormatError(path, lineno, f"expected 'x y' coordinates, got {line!r}")
                cur.append((float(pt.group(1)), float(pt.group(2))))
            elif (segments or strokes) and not line.startswith("//"):
                raise DataFormatError(path, lineno, f"coordinates outside .PEN_DOWN: {line!r}")
    if cur is not None:  # cut short: a shorter letter must not pass for the real one
        raise DataFormatError(
            path, lineno, f"the file ends inside the stroke begun at line {down_at} (truncated?)"
        )
    for char, start, spec in segments:
        idx = _delineation(spec)
        if idx is None or max(idx) >= len(strokes):
            detail = f"{char!r} names strokes {spec}; the file has {len(strokes)}"
            out.skipped.append(Skip(str(path), start, "bad_delineation", detail))
            continue
        _finish(out, path, start, char, writer, f"{writer}:{start}", [strokes[i] for i in idx])
    return out


def is_uji_v2(path: Path) -> bool:
    """A UJI v2 file: `WORD` / `NUMSTROKES` / `POINTS` records."""
    with open(path, errors="replace") as fh:
        head = fh.read(65536)
    return re.search(r"^\s*WORD\s+\S", head, re.M) is not None and "NUMSTROKES" in head


def _v2_writer(sample_id: str) -> str:
    """`trn_UJI_W01-03` -> `uji-W01`: drop the split prefix and the repetition suffix."""
    core = re.sub(r"^(trn|tst)_", "", sample_id)
    core = re.sub(r"[-_]\d+$", "", core)
    return "uji-" + re.split(r"[-_]", core)[-1]


def load_uji_v2(path: Path) -> LoadResult:
    """Parse `ujipenchars2.txt`: `WORD <char> <id>`, `NUMSTROKES n`, n x `POINTS k # x y ...`."""
    out = LoadResult()
    lines = Path(path).read_text(errors="replace").splitlines()
    i = 0
    while i < len(lines):
        line = lines[i].strip()
        i += 1
        if not line or line.startswith("//"):
            continue
        parts = line.split()
        if parts[0] != "WORD":
            raise DataFormatError(path, i, f"expected WORD, got {line[:60]!r}")
        start = i
        if len(parts) != 3:
            raise DataFormatError(path, i, f"WORD line needs '<char> <id>': {line!r}")
        char, sid = parts[1], parts[2]
        if i >= len(lines) or not lines[i].split() or lines[i].split()[0] != "NUMSTROKES":
            raise DataFormatError(path, i + 1, "expected NUMSTROKES after WORD")
        try:
            n = int(lines[i].split()[1])
        except (IndexError, ValueError):
            raise DataFormatError(path, i + 1, f"bad NUMSTROKES: {lines[i]!r}") from None
        i += 1
        strokes = []
        for _ in range(n):
            if i >= len(lines):
                raise DataFormatError(path, i, f"file ends inside sample {sid!r}")
            strokes.append(_v2_points(path, i + 1, lines[i]))
            i += 1
        _finish(out, path, start, char, _v2_writer(sid), sid, strokes)
    return out


def _v2_points(path: Path, lineno: int, line: str) -> list[tuple[float, float]]:
    head, sep, tail = line.partition("#")
    words = head.split()
    if not sep or len(words) != 2 or words[0] != "POINTS":
        raise DataFormatError(path, lineno, f"expected 'POINTS k # x y ...', got {line[:60]!r}")
    try:
        k = int(words[1])
        vals = [float(v) for v in tail.split()]
    except ValueError:
        raise DataFormatError(path, lineno, "non-numeric POINTS values") from None
    if len(vals) != 2 * k:
        raise DataFormatError(path, lineno, f"POINTS says {k} points but has {len(vals)} numbers")
    return list(zip(vals[0::2], vals[1::2], strict=True))
