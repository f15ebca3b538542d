"""Known-bad 'generators' made from real letters: cases whose answer the judge must get right.

Each generator maps prepared real letters (of writers disjoint from the test writers) and a
numpy Generator to new letters, which are rendered like every judged set
(`generation.render_all`: placed as a trajectory and prepared again) and labelled with the
writer `generation.SYNTH_SOURCE`. All edits are made in the normalized frame of each letter
(one scale for x and y, so millimetres scale alike), per stroke on its 100 time-uniform points:

- `blend`: the point-wise mean of two different writers' versions of the same letter with the
  same stroke count, p = (p_A + p_B) / 2, durations and mm scale averaged too (style blending);
- `displaced`: every stroke j >= 2 shifted by DISPLACE x the letter size U = max(width, height)
  in a uniformly random direction (letters with one stroke are left out);
- `narrow`: x scaled by NARROW about the centre of the bounding box (x' = c + 0.8 (x - c));
- `constant_speed`: each stroke re-timed to constant speed along its own path (arc-length
  resampling of its 100 points, duration kept);
- `smoothed`: the control that must NOT be caught, each stroke Gaussian-smoothed with
  sigma = SMOOTH_SIGMA samples (reflecting ends, like preprocessing);
- `identity`: the letters unchanged (real-vs-real reference).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Sequence

import numpy as np

from quill.evaluation.generation import SYNTH_SOURCE, render_all
from quill.preprocessing import Normalization, Prepared, smooth, stroke_points, stroke_vector

__all__ = [
    "DISPLACE",
    "NARROW",
    "SMOOTH_SIGMA",
    "Generator",
    "source_writers",
    "identity",
    "blend",
    "displaced",
    "narrow",
    "constant_speed",
    "smoothed",
    "GENERATORS",
]

DISPLACE = 0.2
NARROW = 0.8
SMOOTH_SIGMA = 2.0

Generator = Callable[[Sequence[Prepared], np.random.Generator], list[Prepared]]


def _with(p: Prepared, pts: np.ndarray, durations=None, scale=None, sample_id="") -> Prepared:
    """A synthesized-labelled copy of p with strokes pts (S, 100, 2) (and new timing/scale);
    the sample id starts with the source writer (`source_writers`)."""
    norm = p.norm if scale is None else Normalization(p.norm.center, float(scale))
    return Prepared(
        p.char,
        SYNTH_SOURCE,
        np.array([stroke_vector(x) for x in pts]),
        p.durations.copy() if durations is None else np.asarray(durations, float),
        norm,
        f"{p.writer}|{sample_id or p.sample_id}",
    )


def source_writers(items: Sequence[Prepared]) -> list[str]:
    """The writer each generated letter was made from (blend: the first of the two).

    Pass as `judge_panel(..., synth_groups=...)`: letters made from one writer share that
    writer's style, and a judge that saw some of them would recognise the others by it.
    """
    return [p.sample_id.split("|", 1)[0] for p in items]


def identity(items: Sequence[Prepared], rng: np.random.Generator) -> list[Prepared]:
    """The letters as they are (rendered): the real-vs-real reference."""
    return render_all([_with(p, stroke_points(p.strokes)) for p in items])


def blend(items: Sequence[Prepared], rng: np.random.Generator) -> list[Prepared]:
    """Each letter averaged point-wise with a random other writer's same letter, same S.

    Letters without such a partner are left out.
    """
    pool: dict[tuple[str, int], list[Prepared]] = defaultdict(list)
    for p in items:
        pool[(p.char, p.n_strokes)].append(p)
    out = []
    for p in items:
        partners = [q for q in pool[(p.char, p.n_strokes)] if q.writer != p.writer]
        if not partners:
            continue
        q = partners[rng.integers(len(partners))]
        pts = 0.5 * (stroke_points(p.strokes) + stroke_points(q.strokes))
        out.append(
            _with(
                p,
                pts,
                0.5 * (p.durations + q.durations),
                0.5 * (p.norm.scale + q.norm.scale),
                f"blend-{p.sample_id}-{q.writer}-{q.sample_id}",
            )
        )
    return render_all(out)


def displaced(
    items: Sequence[Prepared], rng: np.random.Generator, amount: float = DISPLACE
) -> list[Prepared]:
    """Strokes j >= 2 shifted by amount x letter size in a random direction (S >= 2 only)."""
    out = []
    for p in items:
        if p.n_strokes < 2:
            continue
        pts = stroke_points(p.strokes).copy()
        size = float(np.ptp(pts.reshape(-1, 2), axis=0).max())
        angle = rng.uniform(0, 2 * np.pi, p.n_strokes - 1)
        pts[1:] += amount * size * np.column_stack([np.cos(angle), np.sin(angle)])[:, None, :]
        out.append(_with(p, pts))
    return render_all(out)


def narrow(
    items: Sequence[Prepared], rng: np.random.Generator, factor: float = NARROW
) -> list[Prepared]:
    """x scaled by `factor` about the centre of the letter's bounding box."""
    out = []
    for p in items:
        pts = stroke_points(p.strokes).copy()
        flat = pts.reshape(-1, 2)
        c = 0.5 * (flat[:, 0].min() + flat[:, 0].max())
        pts[..., 0] = c + factor * (pts[..., 0] - c)
        out.append(_with(p, pts))
    return render_all(out)


def constant_speed(items: Sequence[Prepared], rng: np.random.Generator) -> list[Prepared]:
    """Each stroke traced at constant speed: its points resampled uniformly in arc length."""
    out = []
    for p in items:
        new = []
        for x in stroke_points(p.strokes):
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(x, axis=0), axis=1))])
            u = np.linspace(0.0, s[-1], len(x))
            new.append(np.column_stack([np.interp(u, s, x[:, 0]), np.interp(u, s, x[:, 1])]))
        out.append(_with(p, np.array(new)))
    return render_all(out)


def smoothed(
    items: Sequence[Prepared], rng: np.random.Generator, sigma: float = SMOOTH_SIGMA
) -> list[Prepared]:
    """Each stroke lightly Gaussian-smoothed (sigma samples): must NOT be caught."""
    return render_all(
        [_with(p, np.array([smooth(x, sigma) for x in stroke_points(p.strokes)])) for p in items]
    )


GENERATORS: dict[str, Generator] = {
    "identity": identity,
    "smoothed": smoothed,
    "blend": blend,
    "displaced": displaced,
    "narrow": narrow,
    "constant_speed": constant_speed,
}
