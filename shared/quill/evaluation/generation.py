"""The sets the judges compare, all as trajectories passed once through `prepare`.

Synthesized letters: `synthesize` -> Trajectory (mm, t) -> timed `Sample` -> `prepare`.
Human letters are *rendered* the same way: their prepared strokes (the model's own input
space, 100 time-uniform points) are placed as a Trajectory by `quill.placement.place` and
prepared again. Both sides then pass through identical steps; comparing once-prepared human
letters with twice-prepared synthesized ones lets a judge spot the second smoothing alone.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np

from quill.character_model import CharacterModel
from quill.messages.trajectory import Trajectory
from quill.placement import place
from quill.preprocessing import Prepared, prepare, prepare_all, stroke_points
from quill.samples import Sample, Stroke

__all__ = [
    "SYNTH_SOURCE",
    "SynthesizeFn",
    "default_synthesize",
    "trajectory_sample",
    "synthesize_prepared",
    "supports_deform",
    "copy_prepared",
    "render",
    "render_all",
]

SYNTH_SOURCE = "synthesized"

SynthesizeFn = Callable[..., list[Trajectory]]


def default_synthesize() -> SynthesizeFn:
    """`quill.synthesis.synthesize` (imported late: it may gain kinematics meanwhile)."""
    from quill.synthesis import synthesize

    return synthesize


def trajectory_sample(traj: Trajectory, char: str, sample_id: str = "") -> Sample:
    """A Trajectory (t s, x/y mm) as a timed Sample of writer `synthesized`."""
    strokes = tuple(
        Stroke(np.asarray(s.x, float), np.asarray(s.y, float), np.asarray(s.t, float))
        for s in traj.strokes
    )
    return Sample(char, SYNTH_SOURCE, SYNTH_SOURCE, strokes, sample_id)


def synthesize_prepared(
    models: Mapping[str, CharacterModel],
    count: int,
    seed: int,
    deform: Mapping[str, float] | None = None,
    synthesize: SynthesizeFn | None = None,
) -> list[Prepared]:
    """`count` synthesized instances per character, prepared like the data; seeded per char."""
    synthesize = synthesize or default_synthesize()
    samples: list[Sample] = []
    for i, (char, model) in enumerate(sorted(models.items())):
        kwargs = {"deform": dict(deform)} if deform else {}
        trajs = synthesize(model, count, seed + 7919 * i, **kwargs)
        samples.extend(trajectory_sample(t, char, f"synth-{char}-{k}") for k, t in enumerate(trajs))
    prepared, _ = prepare_all(samples)
    return prepared


def supports_deform(
    model: CharacterModel, kind: str, synthesize: SynthesizeFn | None = None
) -> str | None:
    """None when `synthesize(model, deform={kind: 0.5})` works, else why not (the error)."""
    synthesize = synthesize or default_synthesize()
    try:
        synthesize(model, 1, 0, deform={kind: 0.5})
    except (ValueError, NotImplementedError, TypeError, KeyError) as exc:
        return f"{type(exc).__name__}: {exc}"
    return None


def copy_prepared(items: Sequence[Prepared]) -> list[Prepared]:
    """A 'generator' that replays its training data (for memorization controls)."""
    return [
        Prepared(p.char, SYNTH_SOURCE, p.strokes.copy(), p.durations.copy(), p.norm, p.sample_id)
        for p in items
    ]


def render(p: Prepared) -> Prepared:
    """A prepared instance placed as a trajectory and prepared again (writer and id kept)."""
    traj = place(p.char, list(stroke_points(p.strokes)), p.durations, p.norm.scale)
    q = prepare(trajectory_sample(traj, p.char))
    if q is None:  # cannot happen for 100-point strokes; keep the contract explicit
        raise ValueError(f"rendering {p.char!r} of {p.writer} lost a stroke")
    return Prepared(q.char, p.writer, q.strokes, q.durations, q.norm, p.sample_id)


def render_all(items: Sequence[Prepared]) -> list[Prepared]:
    return [render(p) for p in items]
