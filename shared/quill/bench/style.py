"""`quill bench style`: stroke-order checks and writer adaptation on writers held out (issue 16).

- order_check_accuracy: share of held-out real letters (UNIPEN donors and UJI v1 writers
  never trained on) the stroke-order check (quill.stroke_order) judges correct;
  order_error_detection: share of the same letters with one seeded mistake
  (quill.stroke_order.mistake: a stroke reversed, or the strokes reordered) it flags.
  The headline is UNIPEN (hundreds of donors show the ways people write); UJI v1 (8 writers
  per fold) is reported beside it.
- adapt_loglik_gain_k{3,5,10}: for a UJI v1 writer held out of the general models, k of their
  letters (k different characters, seeded) adapt every model (quill.adaptation); the gain is
  the mean over their other letters of log p_adapted - log p_general (nats per letter);
- adapt_writer_id_gain_k{3,5,10}: a judge (logistic regression on each letter's style map
  and size relative to the general model) trained on real letters only, that writer's other
  letters against every other writer's, reads letters synthesized by the adapted and by the
  general models for the writer's other characters; the gain is the share it calls the
  writer's among adapted letters minus that among general ones. Every letter's style is read
  against the general model's letters other than itself (quill.adaptation.population_match):
  the other writers' letters are in its training set, and matched with themselves they looked
  plainer than any letter from outside it, so "not a training letter" passed for the writer.
The general models here are position-space (no kinematics) so that a fold trains in seconds.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from rich.progress import Progress
from sklearn.linear_model import LogisticRegression

from quill.adaptation import adapt_models, letter_map, letter_points, population_match
from quill.benchmark import BenchOptions, load_by_source, row
from quill.blas import one_blas_thread
from quill.character_model import CharacterModel
from quill.preprocessing import Prepared, prepare, prepare_all
from quill.samples import Sample, Stroke, per_char
from quill.stroke_order import check_orders, mistake
from quill.synthesis import synthesize
from quill.training import by_char

__all__ = ["run", "order_rows", "adapt_rows"]

KS = (3, 5, 10)


def _order_figures(
    train: dict[str, list[Prepared]], test: dict[str, list[Prepared]], rng, bar, task
) -> tuple[list[bool], list[bool]]:
    real, flagged = [], []
    for c, items in test.items():
        bar.advance(task)
        if c not in train:
            continue
        try:
            model = CharacterModel().fit(train[c])
        except ValueError:
            continue
        real += [x.ok for x in check_orders(model, items)]
        bad = [q for q in (mistake(p, rng) for p in items) if q is not None]
        flagged += [not x.ok for x in check_orders(model, bad)]
    return real, flagged


def _descriptor(models: dict[str, CharacterModel], p: Prepared) -> np.ndarray | None:
    """A letter's style relative to the general model: its map (4) and log size."""
    model = models.get(p.char)
    m = None if model is None else population_match(model, p)
    if m is None:
        return None
    W = letter_map(m, letter_points(p.strokes.reshape(-1)))
    return np.r_[W.ravel(), np.log(p.norm.scale / model.scale_mm_)]


def _prepared_of(tr, writer: str) -> Prepared | None:
    strokes = tuple(Stroke(np.array(s.x), np.array(s.y), np.array(s.t)) for s in tr.strokes)
    return prepare(Sample(tr.char, writer, "synth", strokes))


def _writer_figures(prep: list[Prepared], writer: str, k: int, gen, seed: int):
    mine = [p for p in prep if p.writer == writer]
    rng = np.random.default_rng(seed)
    chars = rng.permutation(sorted({p.char for p in mine if p.char in gen}))[:k]
    used = [next(p for p in mine if p.char == c) for c in chars]
    ids = {id(p) for p in used}
    rest = [p for p in mine if id(p) not in ids and p.char in gen]
    adapted, _ = adapt_models(gen, used, writer)
    g = np.array([gen[p.char].score_samples([p])[0] for p in rest])
    a = np.array([adapted[p.char].score_samples([p])[0] for p in rest])
    ok = np.isfinite(g) & np.isfinite(a)
    gain = float(np.mean(a[ok] - g[ok]))
    X, y = [], []
    for p in prep:
        d = None if id(p) in ids else _descriptor(gen, p)
        if d is not None:
            X.append(d)
            y.append(p.writer == writer)
    judge = LogisticRegression(class_weight="balanced", max_iter=2000).fit(X, y)
    shares = {}
    for name, models in (("general", gen), ("adapted", adapted)):
        D = []
        for i, c in enumerate(sorted({p.char for p in rest})):
            for tr in synthesize(models[c], 2, seed=seed * 1000 + i):
                q = _prepared_of(tr, writer)
                d = None if q is None else _descriptor(gen, q)
                if d is not None:
                    D.append(d)
        shares[name] = float(judge.predict(np.array(D)).mean())
    return gain, shares


def run(args: BenchOptions) -> Iterator[dict]:
    """Every figure: the stroke-order check, then adaptation."""
    yield from order_rows(args)
    yield from adapt_rows(args)


def order_rows(args: BenchOptions) -> Iterator[dict]:
    """order_check_accuracy and order_error_detection (UNIPEN, then UJI v1)."""
    quick = args.quick
    data = load_by_source(args.data)
    uji, unipen = data.get("uji-v1", []), data.get("unipen", [])
    rng = np.random.default_rng(0)
    with Progress(disable=args.json, transient=True) as bar:
        # 1. Stroke order on UNIPEN donors held out (a fifth of them, seeded).
        if unipen:
            donors = sorted({s.writer for s in unipen})
            test_d = set(np.random.default_rng(0).permutation(donors)[: len(donors) // 5])
            n_train, n_test = (60, 10) if quick else (150, 20)
            train = by_char(
                prepare_all(per_char([s for s in unipen if s.writer not in test_d], n_train))[0]
            )
            test = by_char(
                prepare_all(per_char([s for s in unipen if s.writer in test_d], n_test))[0]
            )
            task = bar.add_task("order check, UNIPEN donors held out", total=len(test))
            real, flagged = _order_figures(train, test, rng, bar, task)
            extra = {"source": "unipen", "held_out_writers": len(test_d)}
            yield row("order_check_accuracy", np.mean(real), "", n=len(real), **extra)
            yield row("order_error_detection", np.mean(flagged), "", n=len(flagged), **extra)
        # 2. Stroke order on UJI v1, each writer held out in turn.
        prep = prepare_all(uji)[0] if uji else []
        writers = sorted({p.writer for p in prep})
        if writers:
            folds = writers[:3] if quick else writers
            task = bar.add_task("order check, UJI v1 writers held out", total=len(folds) * 62)
            real, flagged = [], []
            for w in folds:
                r, f = _order_figures(
                    by_char([p for p in prep if p.writer != w]),
                    by_char([p for p in prep if p.writer == w]),
                    rng,
                    bar,
                    task,
                )
                real, flagged = real + r, flagged + f
            yield row("order_check_accuracy_uji", np.mean(real), "", n=len(real))
            yield row("order_error_detection_uji", np.mean(flagged), "", n=len(flagged))


def adapt_rows(args: BenchOptions) -> Iterator[dict]:
    """adapt_loglik_gain_k* and adapt_writer_id_gain_k* on UJI v1 writers held out."""
    quick = args.quick
    uji = load_by_source(args.data).get("uji-v1", [])
    prep = prepare_all(uji)[0] if uji else []
    writers = sorted({p.writer for p in prep})
    with Progress(disable=args.json, transient=True) as bar, one_blas_thread():
        if writers:
            folds = writers[:1] if quick else writers
            task = bar.add_task("adaptation, UJI v1 writers held out", total=len(folds) * 3)
            gains: dict[int, list[float]] = {k: [] for k in KS}
            shares: dict[int, list[dict]] = {k: [] for k in KS}
            for i, w in enumerate(folds):
                gen = {
                    c: CharacterModel().fit(items)
                    for c, items in by_char([p for p in prep if p.writer != w]).items()
                }
                for k in KS:
                    g, s = _writer_figures(prep, w, k, gen, seed=i)
                    gains[k].append(g)
                    shares[k].append(s)
                    bar.advance(task)
            for k in KS:
                adapted = float(np.mean([s["adapted"] for s in shares[k]]))
                general = float(np.mean([s["general"] for s in shares[k]]))
                yield row(
                    f"adapt_loglik_gain_k{k}",
                    np.mean(gains[k]),
                    "nats/letter",
                    writers=len(folds),
                    per_writer=[round(v, 2) for v in gains[k]],
                )
                yield row(
                    f"adapt_writer_id_gain_k{k}",
                    adapted - general,
                    "",
                    adapted_share=round(adapted, 3),
                    general_share=round(general, 3),
                    writers=len(folds),
                )
