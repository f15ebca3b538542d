"""`quill bench words`: the figures of issue 16 (words, stroke order, write in my style).

One function per figure group, each `(options, context) -> Iterator[row]`, listed in GROUPS
in the order they run; `run` shares one `WordsContext` (data, models, the word layout, the
recognizer), built lazily, so a group only pays for what it uses.

Words (section 1):
- `word_synth_ms`: one 5-letter word ("chair"), single, synthesize_word to the word's
  Trajectory (best of 3 runs of N seeds); the in-run baseline is five single letters drawn and
  placed one by one (synthesize(model, 1)), the same models (`single_letter_ms`: one of them).
- `word_legibility_ratio`: a recognizer that never learned from the models' writers -- the
  other corpus, as `quill eval --recognizer-data` does (quill.evaluation.folds.
  recognizer_training: UJI v1 letters for models of UNIPEN, UNIPEN's for models of UJI;
  quill.evaluation.legibility.fit_recognizer) -- reads each letter of synthesized words, cut
  at the known boundaries (WordResult.letters), and the same number of each letter
  synthesized alone; the figure is the case-folded accuracy of the word letters over that of
  the lone letters (`same_corpus_ratio`: the same with the guard's recognizer, which learned
  from the models' corpus, for comparison). Models: one per letter of WORDS, trained on
  UNIPEN letters of their most common stroke count (kinematic, N_TREES trees) and guarded
  like `quill train` does.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from functools import cached_property

from quill.benchmark import BenchOptions, best_time, load_by_source, row
from quill.character_model import CharacterModel
from quill.ensemble import EnsembleIOC
from quill.evaluation import legibility
from quill.evaluation.folds import recognizer_training
from quill.evaluation.generation import trajectory_sample
from quill.guard import Reader, fit_reader, guard_models
from quill.preprocessing import Prepared, prepare_all
from quill.samples import Sample
from quill.synthesis import synthesize
from quill.word_layout import WordLayout, fit_layout
from quill.word_synthesis import synthesize_word

__all__ = ["WORDS", "TIMED_WORD", "WordsContext", "GROUPS", "word_synthesis", "run"]

WORDS = ("chair", "stone", "house", "under", "cloud", "heart", "train", "sound", "dance", "horse")
TIMED_WORD = "chair"
N_TREES = 10


def _progress(args: BenchOptions, text: str) -> None:
    """A progress line: on stdout, or on stderr with --json (stdout is the JSON lines)."""
    from quill.commands.output import say, warn

    (warn if args.json else say)(text)


@dataclass
class WordsContext:
    """What the groups share, each part built on first use."""

    args: BenchOptions
    log: Callable[[str], None] = field(default=lambda _text: None)

    @cached_property
    def data(self) -> dict[str, list[Sample]]:
        self.log("loading letters ...")
        return load_by_source(self.args.data)

    @cached_property
    def pool(self) -> list[Sample]:
        """The letters models and the recognizer learn from: UNIPEN, else UJI v1."""
        return self.data.get("unipen") or self.data.get("uji-v1") or []

    @cached_property
    def prepared_by_char(self) -> dict[str, list[Prepared]]:
        cap = 150 if self.args.quick else 400
        by: dict[str, list[Sample]] = defaultdict(list)
        for s in self.pool:
            if s.char in legibility.LETTERS and len(by[s.char]) < cap:
                by[s.char].append(s)
        prepared, _ = prepare_all([s for group in by.values() for s in group])
        out: dict[str, list[Prepared]] = defaultdict(list)
        for p in prepared:
            out[p.char].append(p)
        return out

    @cached_property
    def reader(self) -> Reader:
        self.log("fitting the recognizer ...")
        items = [p for group in self.prepared_by_char.values() for p in group]
        reader = fit_reader(items, per_char=60 if self.args.quick else 150)
        if reader is None:
            raise RuntimeError("too few letters or writers to fit the recognizer")
        return reader

    @cached_property
    def honest_recognizer(self) -> tuple[legibility.Recognizer, str]:
        """A recognizer of the other corpus than the models' (module docstring), and a note."""
        own = "unipen" if self.data.get("unipen") else "uji-v1"
        other = [s for src, items in self.data.items() if src != own for s in items]
        if not other:
            raise RuntimeError(
                f"word legibility needs letters of a corpus other than {own} for its recognizer "
                "(give --data with both UNIPEN and UJI v1)"
            )
        self.log("fitting the recognizer of the other corpus ...")
        items, note = recognizer_training(other, [], 300 if self.args.quick else 600)
        return legibility.fit_recognizer(items), note

    @cached_property
    def models(self) -> dict[str, CharacterModel]:
        chars = sorted(set("".join(WORDS)))
        n = 30 if self.args.quick else 80
        models = {}
        for i, c in enumerate(chars):
            self.log(f"training {c!r} ({i + 1}/{len(chars)}) ...")
            demos = self.prepared_by_char[c]
            counts = [p.n_strokes for p in demos]
            S = max(set(counts), key=counts.count)
            est = EnsembleIOC(n_estimators=4 if self.args.quick else N_TREES)
            models[c] = CharacterModel(est, kinematics=True).fit(
                [p for p in demos if p.n_strokes == S][:n]
            )
        guard_models(models, reader=self.reader)
        return models

    @cached_property
    def layout(self) -> WordLayout:
        from quill.datasets.unipen_words import default_words_root, load_unipen_words

        root = default_words_root(self.args.data)
        self.log(f"learning the word layout from {root} ...")
        words = load_unipen_words(root).samples
        return fit_layout(words, max_words=1500 if self.args.quick else 8000)


def word_synthesis(args: BenchOptions, ctx: WordsContext) -> Iterator[dict]:
    """word_synth_ms and word_legibility_ratio (module docstring)."""
    models, layout = ctx.models, ctx.layout
    n = 50 if args.quick else 300
    synthesize_word(models, layout, TIMED_WORD, 0)
    t_word = best_time(lambda: [synthesize_word(models, layout, TIMED_WORD, i) for i in range(n)])
    t_letters = best_time(
        lambda: [[synthesize(models[c], 1, i) for c in TIMED_WORD] for i in range(n)]
    )
    joined = best_time(
        lambda: [synthesize_word(models, layout, TIMED_WORD, i, join=True) for i in range(n)], 1
    )
    yield row(
        "word_synth_ms",
        t_word / n * 1e3,
        "ms",
        n=n,
        word=TIMED_WORD,
        target_ms=2.0,
        five_letters_alone_ms=round(t_letters / n * 1e3, 4),
        single_letter_ms=round(t_letters / n / len(TIMED_WORD) * 1e3, 4),
        joined_ms=round(joined / n * 1e3, 4),
    )

    seeds = range(10 if args.quick else 40)
    honest, note = ctx.honest_recognizer
    readers = {"honest": honest, "same_corpus": ctx.reader.recognizer}
    out = {}
    for join in (False, True):
        in_words, alone, k = [], [], 0
        for w in WORDS:
            for s in seeds:
                res = synthesize_word(models, layout, w, 1000 * s + 7, join=join)
                for i, letter in enumerate(res.letters()):
                    in_words.append(trajectory_sample(letter, letter.char, str(k)))
                    lone = synthesize(models[letter.char], 1, 1000 * s + 7 + i)[0]
                    alone.append(trajectory_sample(lone, letter.char, str(k)))
                    k += 1
        p_words, p_alone = prepare_all(in_words)[0], prepare_all(alone)[0]
        for name, rec in readers.items():
            a_words = legibility.read(rec, p_words).accuracy(True)
            a_alone = legibility.read(rec, p_alone).accuracy(True)
            out[name, join] = (a_words, a_alone, k)
    (a_w, a_a, k), (j_w, j_a, _) = out["honest", False], out["honest", True]
    s_w, s_a, _ = out["same_corpus", False]
    yield row(
        "word_legibility_ratio",
        a_w / a_a,
        "",
        target=0.9,
        letters=k,
        words=len(WORDS) * len(seeds),
        read_in_words=round(a_w, 4),
        read_alone=round(a_a, 4),
        joined_ratio=round(j_w / j_a, 4),
        joined_read_in_words=round(j_w, 4),
        recognizer=note,
        same_corpus_ratio=round(s_w / s_a, 4),
        same_corpus_read_in_words=round(s_w, 4),
        same_corpus_read_alone=round(s_a, 4),
    )


GROUPS: list[Callable[[BenchOptions, WordsContext], Iterator[dict]]] = [word_synthesis]


def run(args: BenchOptions) -> Iterator[dict]:
    ctx = WordsContext(args, log=lambda text: _progress(args, text))
    t0 = time.perf_counter()
    for group in GROUPS:
        yield from group(args, ctx)
    _progress(args, f"done in {time.perf_counter() - t0:.0f} s")
