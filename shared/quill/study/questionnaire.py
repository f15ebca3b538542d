"""Build a study: per character one letter synthesized by a model, and real ones of unseen writers.

Which writers trained a model is read from its snapshot: `data_fingerprint` is the sha256 of
the prepared training letters in load order, so the subset of the loaded writers whose letters
hash to it is the training set (`trained_writers`: first every loaded writer, and all but the
named held-out ones, then an exact search over up to MAX_INFER_WRITERS writers of one
character). Real letters come only from the other writers;
when the fingerprint matches no subset (a model trained on other data, or improved by
demonstrations), the caller must name the held-out writers and the key records that the
check was `asserted`, not `fingerprint`.

Real letters are shown as the model sees people: prepared (smoothed, 100 time-uniform points
per stroke, the duration of the pen-down motion) and placed by `quill.placement.place`, the
step every synthesized letter ends with, so both kinds have the same point counts, the same
pen-up gaps and the same rounding (0.01 mm, 1 ms). Sample ids are random tokens and the
options of an item are stored shuffled, so nothing in the questionnaire tells the robot's.
"""

from __future__ import annotations

import hashlib
import secrets
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from quill.errors import QuillError
from quill.messages.study import Questionnaire, StudyItem, StudyOption
from quill.messages.trajectory import StrokeMsg, Trajectory
from quill.model_store import LoadedModel
from quill.placement import place
from quill.preprocessing import Prepared, prepare_all, stroke_points
from quill.samples import Sample
from quill.snapshot import write_atomic
from quill.synthesis import synthesize

__all__ = [
    "N_ITEMS",
    "N_REAL",
    "MAX_INFER_WRITERS",
    "QUESTIONNAIRE_FILE",
    "KEY_FILE",
    "StudyError",
    "RealSource",
    "KeyItem",
    "AnswerKey",
    "Study",
    "trained_writers",
    "make",
    "save",
    "load_questionnaire",
    "load_key",
    "participant_order",
]

N_ITEMS = 20  # characters in the paper's questionnaire
N_REAL = 4  # real letters per character beside the synthesized one (5 options)
MAX_INFER_WRITERS = 14  # exact subset search over at most 2^14 writer sets per character
QUESTIONNAIRE_FILE = "questionnaire.json"
KEY_FILE = "key.json"


class StudyError(QuillError, ValueError):
    """A study cannot be built, read or answered as asked; says why and what to do."""

    code = "study"


class RealSource(BaseModel):
    """Where a real option came from."""

    model_config = ConfigDict(extra="forbid")
    sample_id: str
    writer: str
    source: str
    source_sample_id: str


class KeyItem(BaseModel):
    """The answer of one item: the synthesized option and where the others came from."""

    model_config = ConfigDict(extra="forbid")
    item_id: str
    char: str
    synthetic: str
    model_version: int
    model_hash: str
    synth_seed: int
    trained_writers: list[str] | None
    real: list[RealSource]


class AnswerKey(BaseModel):
    """`key.json`: the secret half of a study; the page never receives it."""

    model_config = ConfigDict(extra="forbid")
    format: Literal["quill.study.key"] = "quill.study.key"
    study_id: str
    created: float
    seed: int
    model_dir: str
    held_out_check: Literal["fingerprint", "asserted"]
    held_out_writers: list[str]
    items: list[KeyItem] = Field(min_length=1)

    def synthetic_of(self) -> dict[str, str]:
        """item id -> the sample id of its synthesized option."""
        return {it.item_id: it.synthetic for it in self.items}


@dataclass
class Study:
    """What `make` built: the public questionnaire, its key, and notes for the person."""

    questionnaire: Questionnaire
    key: AnswerKey
    notes: list[str] = field(default_factory=list)


def _blob(p: Prepared) -> bytes:
    return np.ascontiguousarray(p.strokes, dtype="<f8").tobytes()


def trained_writers(
    fingerprint: str,
    items: Sequence[Prepared],
    max_writers: int = MAX_INFER_WRITERS,
    candidates: Iterable[Iterable[str]] = (),
) -> frozenset[str] | None:
    """The writers whose letters (`items`, one character, in load order) hash to a model's
    `data_fingerprint`, or None if no non-empty subset does.

    `candidates` (writer sets) are tried first, at one hash each; then, for at most
    `max_writers` writers, an exact depth-first search deciding each writer at their first
    letter, the hash state copied only where it branches (9 writers: at most 2^9 digests)."""
    for cand in candidates:
        chosen = frozenset(cand)
        h = hashlib.sha256()
        for p in items:
            if p.writer in chosen:
                h.update(_blob(p))
        if chosen and h.hexdigest() == fingerprint:
            return frozenset(p.writer for p in items if p.writer in chosen)
    writers = list(dict.fromkeys(p.writer for p in items))
    if not writers or len(writers) > max_writers:
        return None
    blobs = [_blob(p) for p in items]
    stack: list[tuple[int, Any, dict[str, bool]]] = [(0, hashlib.sha256(), {})]
    while stack:
        i, h, chosen = stack.pop()
        while i < len(items) and items[i].writer in chosen:
            if chosen[items[i].writer]:
                h.update(blobs[i])
            i += 1
        if i == len(items):
            picked = frozenset(w for w, inside in chosen.items() if inside)
            if picked and h.hexdigest() == fingerprint:
                return picked
            continue
        w = items[i].writer
        stack.append((i, h.copy(), {**chosen, w: False}))
        stack.append((i, h, {**chosen, w: True}))
    return None


def _token(rng: np.random.Generator, taken: set[str]) -> str:
    while True:
        tok = f"{int(rng.integers(0, 2**40)):010x}"
        if tok not in taken:
            taken.add(tok)
            return tok


def _option(sample_id: str, traj: Trajectory) -> StudyOption:
    strokes = [
        StrokeMsg(
            t=np.round(np.asarray(s.t) - traj.strokes[0].t[0], 3).tolist(),
            x=np.round(s.x, 2).tolist(),
            y=np.round(s.y, 2).tolist(),
        )
        for s in traj.strokes
    ]
    return StudyOption(sample_id=sample_id, strokes=strokes)


def _render(p: Prepared) -> Trajectory:
    return place(p.char, list(stroke_points(p.strokes)), p.durations, p.norm.scale)


def _pick_real(pool: list[Prepared], n: int, rng: np.random.Generator) -> list[Prepared]:
    """n letters, as many writers as possible: writers in a random order, one letter each per
    round (a random one of theirs)."""
    by_writer: dict[str, list[Prepared]] = {}
    for p in pool:
        by_writer.setdefault(p.writer, []).append(p)
    queues = [
        [by_writer[w][j] for j in rng.permutation(len(by_writer[w]))]
        for w in rng.permutation(sorted(by_writer))
    ]
    out: list[Prepared] = []
    while len(out) < n:
        for q in queues:
            if q and len(out) < n:
                out.append(q.pop(0))
    return out


def make(
    models: Mapping[str, LoadedModel],
    samples: Sequence[Sample],
    *,
    n_items: int = N_ITEMS,
    n_real: int = N_REAL,
    chars: str | None = None,
    held_out: Sequence[str] | None = None,
    seed: int = 0,
    model_dir: str = "",
) -> Study:
    """A questionnaire of `n_items` characters (`chars`, else a seeded choice among those that
    have a model and `n_real` letters of unseen writers) and its answer key.

    `held_out`: the writers whose letters may be shown; default every loaded writer the
    model's fingerprint shows it did not train on. A named writer the model trained on is
    refused."""
    rng = np.random.default_rng(seed)
    prepared, _ = prepare_all([s for s in samples if s.char in models])
    sources = {s.sample_id: s.source for s in samples}
    by_char: dict[str, list[Prepared]] = {}
    for p in prepared:
        by_char.setdefault(p.char, []).append(p)
    asked = set(held_out) if held_out else None
    notes: list[str] = []
    eligible: dict[str, tuple[list[Prepared], frozenset[str] | None]] = {}
    unverified: list[str] = []
    why_not: dict[str, str] = {}
    for char in sorted(models):
        items = by_char.get(char, [])
        everyone = {p.writer for p in items}
        likely = [everyone] + ([everyone - asked] if asked else [])
        seen = trained_writers(models[char].snapshot.data_fingerprint, items, candidates=likely)
        if seen is None and asked is None:
            why_not[char] = "its training writers are not among the loaded letters"
            continue
        if seen is not None and asked is not None and seen & asked:
            raise StudyError(
                f"the model of {char!r} was trained on {', '.join(sorted(seen & asked))}; "
                "--held-out may name only writers it never saw"
            )
        if seen is None:
            unverified.append(char)
        pool = [p for p in items if (p.writer in asked if asked else p.writer not in seen)]
        if len(pool) < n_real:
            why_not[char] = f"{len(pool)} letters of unseen writers, {n_real} needed"
            continue
        eligible[char] = (pool, seen)
    if chars:
        missing = [c for c in dict.fromkeys(chars) if c not in eligible]
        if missing:
            detail = "; ".join(
                f"{c!r}: {why_not.get(c, 'no model in the folder')}" for c in missing
            )
            raise StudyError(f"cannot use {''.join(missing)!r} ({detail})")
        picked = list(dict.fromkeys(chars))
    else:
        if len(eligible) < n_items:
            hint = (
                " (the loaded letters are not the model's training data: pass --held-out "
                "WRITER... to name the writers it never saw)"
                if why_not and not eligible
                else ""
            )
            raise StudyError(
                f"only {len(eligible)} characters have a model and {n_real} letters of writers "
                f"it never saw, {n_items} asked{hint}"
            )
        picked = sorted(rng.choice(sorted(eligible), n_items, replace=False))
    if unverified:
        notes.append(
            f"{len(unverified)} models ({''.join(sorted(unverified))}) match no loaded writer set; "
            "their real letters are from --held-out as asserted, not checked"
        )
    study_id = secrets.token_hex(5)  # unique per build, even from the same seed
    taken: set[str] = set()
    q_items: list[StudyItem] = []
    k_items: list[KeyItem] = []
    shown_writers: set[str] = set()
    for char in picked:
        pool, seen = eligible[char]
        lm = models[char]
        synth_seed = int(rng.integers(0, 2**31 - 1))
        traj = synthesize(lm.model, 1, seed=synth_seed)[0]
        synthetic = _token(rng, taken)
        options = [_option(synthetic, traj)]
        real: list[RealSource] = []
        for p in _pick_real(pool, n_real, rng):
            sid = _token(rng, taken)
            options.append(_option(sid, _render(p)))
            real.append(
                RealSource(
                    sample_id=sid,
                    writer=p.writer,
                    source=sources.get(p.sample_id, ""),
                    source_sample_id=p.sample_id,
                )
            )
            shown_writers.add(p.writer)
        order = rng.permutation(len(options))
        item_id = f"c-{ord(char):04x}"
        q_items.append(StudyItem(item_id=item_id, char=char, options=[options[i] for i in order]))
        k_items.append(
            KeyItem(
                item_id=item_id,
                char=char,
                synthetic=synthetic,
                model_version=lm.snapshot.version,
                model_hash=lm.snapshot.hash,
                synth_seed=synth_seed,
                trained_writers=None if seen is None else sorted(seen),
                real=real,
            )
        )
    created = time.time()
    questionnaire = Questionnaire(study_id=study_id, created=created, items=q_items)
    key = AnswerKey(
        study_id=study_id,
        created=created,
        seed=seed,
        model_dir=model_dir,
        held_out_check="asserted" if unverified else "fingerprint",
        held_out_writers=sorted(shown_writers),
        items=k_items,
    )
    return Study(questionnaire, key, notes)


def save(study: Study, study_dir: Path) -> tuple[Path, Path]:
    """Write questionnaire.json and key.json into `study_dir` (created), atomically."""
    study_dir = Path(study_dir)
    study_dir.mkdir(parents=True, exist_ok=True)
    q = study_dir / QUESTIONNAIRE_FILE
    k = study_dir / KEY_FILE
    write_atomic(q, study.questionnaire.to_json())
    write_atomic(k, study.key.model_dump_json(indent=1).encode())
    return q, k


def _read(path: Path, what: str) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise StudyError(f"{path}: no {what}; build one with `quill study make`") from None
    except OSError as exc:
        raise StudyError(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None


def load_questionnaire(study_dir: Path) -> Questionnaire:
    path = Path(study_dir) / QUESTIONNAIRE_FILE
    try:
        return Questionnaire.from_json(_read(path, "questionnaire"))
    except ValueError as exc:
        raise StudyError(f"{path}: not a questionnaire ({exc})") from None


def load_key(study_dir: Path) -> AnswerKey:
    path = Path(study_dir) / KEY_FILE
    try:
        return AnswerKey.model_validate_json(_read(path, "answer key"))
    except ValueError as exc:
        raise StudyError(f"{path}: not an answer key ({exc})") from None


def participant_order(q: Questionnaire, participant: str) -> list[StudyItem]:
    """The items and their options in one participant's order: a permutation seeded by the
    study id and the participant id (the same participant always gets the same order)."""
    digest = hashlib.sha256(f"{q.study_id}/{participant}".encode()).digest()
    rng = np.random.default_rng(int.from_bytes(digest[:8], "little"))
    out = []
    for i in rng.permutation(len(q.items)):
        it = q.items[int(i)]
        perm = rng.permutation(len(it.options))
        out.append(
            StudyItem(item_id=it.item_id, char=it.char, options=[it.options[int(j)] for j in perm])
        )
    return out
