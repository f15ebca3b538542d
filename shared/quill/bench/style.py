"""`quill bench style`: stroke-order checks and writer adaptation on writers held out (issue 16).

- order_check_accuracy: share of held-out real letters (UNIPEN donors and UJI v1 writers
  never trained on) the stroke-order check (quill.stroke_order) judges correct;
  order_error_detection: share of the same letters with one seeded mistake
  (quill.stroke_order.mistake: a stroke reversed, or the strokes reordered) it flags.
  The headline is UNIPEN (hundreds of donors show the ways people write); UJI v1 (10 writers
  per fold) is reported beside it. A letter is judged correct when its stroke count is one
  people use and its gap is within the margin (quill.stroke_order); the margin is chosen
  before any test letter is scored, on the UNIPEN training donors alone: dealt into 4 folds
  by donor (order_split), each fold's letters and their seeded mistakes judged by models of
  the other folds, the margin maximizing min(accuracy, detection) over the pooled folds
  (choose_margin, a criterion fixed in advance). The test donors (the same seeded fifth as
  always) are then judged by models of all training donors at that margin, and UJI v1 too
  (another corpus: nothing of it chose the margin). Beside the headline (every letter):
  `seen_count_accuracy`, over letters whose stroke count some training writer used (the
  others are told "a stroke count people rarely use", which counts as not correct), and
  `per_letter_margin_*`, the same with a margin per character chosen the same way on that
  character's validation letters alone (for comparison; not what the check uses).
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

from collections import defaultdict
from collections.abc import Iterator
from dataclasses import astuple, dataclass, field

import numpy as np
from rich.progress import Progress
from sklearn.linear_model import LogisticRegression

from quill.adaptation import adapt_models, letter_map, letter_points, population_match
from quill.benchmark import BenchOptions, load_by_source, row
from quill.blas import one_blas_thread
from quill.character_model import CharacterModel
from quill.preprocessing import Prepared, prepare, prepare_all
from quill.samples import Sample, Stroke, per_char
from quill.stroke_order import MARGIN_NATS, check_orders, choose_margin, mistake
from quill.synthesis import synthesize
from quill.training import by_char

__all__ = [
    "run",
    "order_rows",
    "adapt_rows",
    "Gaps",
    "order_split",
    "validated_margin",
    "per_letter_margins",
]

KS = (3, 5, 10)


@dataclass
class Gaps:
    """What the check says of held-out letters, before any margin: each real letter's and each
    seeded mistake's gap (nats per stroke below the most likely way; inf when the stroke count
    was never seen), whether the real letter's stroke count was seen, and its character."""

    real: list[float] = field(default_factory=list)
    seen: list[bool] = field(default_factory=list)
    chars: list[str] = field(default_factory=list)
    bad: list[float] = field(default_factory=list)
    bad_chars: list[str] = field(default_factory=list)
    strokes: list[int] = field(default_factory=list)
    bad_strokes: list[int] = field(default_factory=list)

    def __add__(self, other: Gaps) -> Gaps:
        return Gaps(*(a + b for a, b in zip(astuple(self), astuple(other), strict=True)))


def _order_gaps(
    train: dict[str, list[Prepared]], test: dict[str, list[Prepared]], rng, bar, task
) -> Gaps:
    out = Gaps()
    for c, items in test.items():
        bar.advance(task)
        if c not in train:
            continue
        try:
            model = CharacterModel().fit(train[c])
        except ValueError:
            continue
        checks = check_orders(model, items)
        out.real += [x.gap for x in checks]
        out.seen += [x.count_ok for x in checks]
        out.chars += [c] * len(checks)
        out.strokes += [p.n_strokes for p in items]
        bad = [q for q in (mistake(p, rng) for p in items) if q is not None]
        out.bad += [x.gap for x in check_orders(model, bad)]
        out.bad_chars += [c] * len(bad)
        out.bad_strokes += [q.n_strokes for q in bad]
    return out


def order_split(writers, k: int = 4, seed: int = 0) -> tuple[list[set[str]], set[str]]:
    """UNIPEN donors as (k validation folds of the training donors, test donors): the test
    fifth is the one the figures have always reported (seeded); the other donors are dealt
    into k folds (seeded), each fold's letters judged by models of the other folds' donors
    to choose the margin; no test donor is in any fold."""
    donors = sorted(set(writers))
    test = {str(d) for d in np.random.default_rng(seed).permutation(donors)[: len(donors) // 5]}
    rest = np.random.default_rng(seed + 1).permutation(sorted(set(donors) - test))
    return [{str(d) for d in rest[i::k]} for i in range(k)], test


def validated_margin(validation: Gaps) -> tuple[float, float, float]:
    """The margin maximizing min(accuracy, detection) on validation letters (choose_margin)."""
    return choose_margin(validation.real, validation.bad)


def per_letter_margins(validation: Gaps, fallback: float) -> dict[str, float]:
    """A margin per character, chosen like the global one on that character's validation
    letters alone (characters without any keep `fallback`)."""
    real, bad = np.array(validation.real), np.array(validation.bad)
    chars, bad_chars = np.array(validation.chars), np.array(validation.bad_chars)
    out = {}
    for c in sorted(set(validation.chars) & set(validation.bad_chars)):
        out[c] = choose_margin(real[chars == c], bad[bad_chars == c])[0]
    return defaultdict(lambda: fallback, out)


def _figures(g: Gaps, margin: float | dict[str, float]) -> dict[str, float]:
    m = margin if isinstance(margin, dict) else defaultdict(lambda: margin)
    real = np.array([x <= m[c] for x, c in zip(g.real, g.chars, strict=True)])
    bad = np.array([x > m[c] for x, c in zip(g.bad, g.bad_chars, strict=True)])
    seen = np.array(g.seen, bool)
    return {
        "accuracy": float(real.mean()),
        "detection": float(bad.mean()),
        "seen_count_accuracy": float(real[seen].mean()) if seen.any() else float("nan"),
        "unseen_count_letters": int((~seen).sum()),
    }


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


def _rows(suffix: str, g: Gaps, margin: float, **extra) -> Iterator[dict]:
    f = _figures(g, margin)
    yield row(
        f"order_check_accuracy{suffix}",
        f["accuracy"],
        "",
        n=len(g.real),
        margin=margin,
        shipped_margin=MARGIN_NATS,
        seen_count_accuracy=round(f["seen_count_accuracy"], 6),
        unseen_count_letters=f["unseen_count_letters"],
        **extra,
    )
    yield row(
        f"order_error_detection{suffix}", f["detection"], "", n=len(g.bad), margin=margin, **extra
    )


def order_rows(args: BenchOptions) -> Iterator[dict]:
    """order_check_accuracy and order_error_detection (UNIPEN, then UJI v1), at the margin
    chosen on UNIPEN validation donors (order_split), never on the letters reported."""
    quick = args.quick
    data = load_by_source(args.data)
    uji, unipen = data.get("uji-v1", []), data.get("unipen", [])
    rng, rng_val = np.random.default_rng(0), np.random.default_rng(1)  # test, validation mistakes
    margin, chosen_on = MARGIN_NATS, "the constant (no UNIPEN to choose on)"
    per_letter: dict[str, float] | None = None
    with Progress(disable=args.json, transient=True) as bar:
        # 1. Stroke order on UNIPEN donors held out (a fifth of them, seeded); the margin is
        #    chosen on validation donors split off the training donors, by models fitted on
        #    the others, before any test letter is scored.
        if unipen:
            folds, test_d = order_split((s.writer for s in unipen), 2 if quick else 4)
            train_d = set().union(*folds)
            n_train, n_test = (60, 10) if quick else (150, 20)

            def prepared(donors: set[str], n: int) -> dict[str, list[Prepared]]:
                return by_char(
                    prepare_all(per_char([s for s in unipen if s.writer in donors], n))[0]
                )

            v = Gaps()
            for i, fold in enumerate(folds):
                val = prepared(fold, n_test)
                task = bar.add_task(f"order check, UNIPEN validation fold {i + 1}", total=len(val))
                v += _order_gaps(prepared(train_d - fold, n_train), val, rng_val, bar, task)
            margin, v_acc, v_det = validated_margin(v)
            per_letter = per_letter_margins(v, margin)
            chosen_on = (
                f"unipen training donors ({len(train_d)}), {len(folds)}-fold by donor "
                "(validation), max min(accuracy, detection)"
            )
            test = prepared(test_d, n_test)
            task = bar.add_task("order check, UNIPEN donors held out", total=len(test))
            g = _order_gaps(prepared(train_d, n_train), test, rng, bar, task)
            pl = _figures(g, per_letter)
            extra = {
                "source": "unipen",
                "held_out_writers": len(test_d),
                "margin_chosen_on": chosen_on,
                "validation_accuracy": round(v_acc, 4),
                "validation_detection": round(v_det, 4),
                "per_letter_margin_accuracy": round(pl["accuracy"], 4),
                "per_letter_margin_detection": round(pl["detection"], 4),
            }
            yield from _rows("", g, margin, **extra)
        # 2. Stroke order on UJI v1, each writer held out in turn, at the same margin.
        prep = prepare_all(uji)[0] if uji else []
        writers = sorted({p.writer for p in prep})
        if writers:
            folds = writers[:3] if quick else writers
            task = bar.add_task("order check, UJI v1 writers held out", total=len(folds) * 62)
            g = Gaps()
            for w in folds:
                g += _order_gaps(
                    by_char([p for p in prep if p.writer != w]),
                    by_char([p for p in prep if p.writer == w]),
                    rng,
                    bar,
                    task,
                )
            extra = {"margin_chosen_on": chosen_on}
            if per_letter is not None:
                pl = _figures(g, per_letter)
                extra["per_letter_margin_accuracy"] = round(pl["accuracy"], 4)
                extra["per_letter_margin_detection"] = round(pl["detection"], 4)
            yield from _rows("_uji", g, margin, **extra)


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
