"""Draw the letters and the ink of a recording (`quill export FILE --format png|svg`).

Letters: every message carrying `strokes` (lists of x/y), anywhere in its JSON (trajectories,
write requests, synthesized samples). Ink: `quill.controller.Ink` chunks and the `ink` strokes
of write results, drawn together on one "paper" panel in sheet millimetres.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from quill_services.recorder.catalog import messages

INK_SCHEMA = "quill.controller.Ink"
MAX_DEPTH = 6


@dataclass
class Letter:
    title: str
    strokes: list[tuple[list[float], list[float]]]


@dataclass
class Drawing:
    letters: list[Letter] = field(default_factory=list)
    ink: dict[tuple[str, int], tuple[list[float], list[float]]] = field(default_factory=dict)
    result_ink: list[tuple[list[float], list[float]]] = field(default_factory=list)


def _xy(stroke: Any) -> tuple[list[float], list[float]] | None:
    if isinstance(stroke, dict) and isinstance(stroke.get("x"), list):
        x, y = stroke.get("x") or [], stroke.get("y") or []
        if len(x) == len(y) and x:
            return list(map(float, x)), list(map(float, y))
    return None


def _stroke_lists(obj: Any, depth: int = 0) -> Iterator[tuple[str, list]]:
    """(field name, list of strokes) for every `strokes`/`ink` list nested in `obj`."""
    if depth > MAX_DEPTH:
        return
    if isinstance(obj, dict):
        for name, value in obj.items():
            if name in ("strokes", "ink") and isinstance(value, list):
                yield name, value
            elif isinstance(value, dict | list):
                yield from _stroke_lists(value, depth + 1)
    elif isinstance(obj, list):
        for value in obj[:256]:
            yield from _stroke_lists(value, depth + 1)


def _add(drawing: Drawing, topic: str, obj: dict) -> None:
    if obj.get("schema") == INK_SCHEMA:
        key = (str(obj.get("request_id", "")), int(obj.get("stroke", 0)))
        piece = _xy(obj)
        if piece:
            xs, ys = drawing.ink.setdefault(key, ([], []))
            xs.extend(piece[0])
            ys.extend(piece[1])
        return
    for name, strokes in _stroke_lists(obj):
        pieces = [p for p in map(_xy, strokes) if p]
        if not pieces:
            continue
        if name == "ink":
            drawing.result_ink.extend(pieces)
        else:
            char = obj.get("char") or (obj.get("trajectory") or {}).get("char", "")
            drawing.letters.append(Letter(f"{topic} {char}".strip(), pieces))


def collect(path: Path) -> Drawing:
    """Read `path` and gather everything drawable."""
    drawing = Drawing()
    for channel, message in messages(path):
        if channel.message_encoding != "json":
            continue
        try:
            obj = json.loads(message.data)
        except ValueError:
            continue
        if isinstance(obj, dict):
            _add(drawing, channel.topic, obj)
    return drawing


def _panel(ax: Any, title: str, strokes: list[tuple[list[float], list[float]]]) -> None:
    for x, y in strokes:
        ax.plot(x, y, lw=1.2, color="#1f3a93")
    ax.set_title(title, fontsize=7)
    ax.set_aspect("equal", adjustable="datalim")
    ax.tick_params(labelsize=5)


def render(drawing: Drawing, out: Path, fmt: str, max_letters: int = 48) -> int:
    """Save a grid of letters plus a paper panel of the ink; returns the number of panels."""
    letters = drawing.letters[:max_letters]
    ink = list(drawing.ink.values()) or drawing.result_ink
    panels = len(letters) + (1 if ink else 0)
    if panels == 0:
        raise ValueError("nothing to draw: the recording has no strokes and no ink")
    cols = min(8, panels)
    rows = math.ceil(panels / cols)
    fig = Figure(figsize=(2.0 * cols, 2.0 * rows), dpi=110)
    for i, letter in enumerate(letters):
        _panel(fig.add_subplot(rows, cols, i + 1), letter.title, letter.strokes)
    if ink:
        _panel(fig.add_subplot(rows, cols, panels), "ink on paper (mm)", ink)
    fig.tight_layout()
    fig.savefig(out, format=fmt)
    return panels


def export(path: Path, fmt: str, out: Path | None = None) -> tuple[Path, int]:
    """Draw `path` to `out` (default: next to it with the format's suffix)."""
    if fmt not in ("png", "svg"):
        raise ValueError(f"format {fmt!r} unsupported; use png or svg")
    out = Path(out) if out else Path(path).with_suffix(f".{fmt}")
    drawing = collect(Path(path))
    if not drawing.letters and not (drawing.ink or drawing.result_ink):
        raise ValueError(f"{path}: nothing to draw (no strokes and no ink in the recording)")
    try:
        return out, render(drawing, out, fmt)
    except OSError as exc:
        raise ValueError(f"{out}: cannot write it ({exc.strerror or exc})") from None
