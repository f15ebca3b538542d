"""What `quill eval` evaluates and how much of it (EvalConfig), and the protocol's constants.

EvalConfig has its own module so that the typed report (`results.Report`, which echoes it)
and the pipeline (`runner`) can both import it; `runner` exposes it as before.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from quill.deformities import KINDS
from quill.evaluation.judge import PANEL

__all__ = ["DEFORM_AMOUNTS", "N_CHARS", "QUICK_CHARS", "EvalConfig"]

DEFORM_AMOUNTS = (0.0, 0.25, 0.5, 0.75, 1.0)
QUICK_CHARS = "abc"
N_CHARS = 20  # the paper's Turing-like test showed 20 characters


@dataclass
class EvalConfig:
    """What to evaluate and how much of it; `quick()` is the smoke-test size."""

    chars: str | None = None  # None: n_chars letters of a-z, A-Z drawn with the seed
    n_chars: int = N_CHARS  # 0: every letter in the data
    kinematics: bool = True  # train as `quill train` does (sigma-lognormal per leaf)
    n_jobs: int = 2  # processes for training and for each judge's outer folds
    n_folds: int = 3  # writer splits
    min_test_writers: int = 4  # = the decoys of a 5-choice trial, each from its own writer
    max_folds: int | None = None  # run only the first few folds
    n_synth: int = 12  # synthesized letters per character and fold (= 5-choice trials)
    # synthesized letters per character and fold the recognizer reads (the n_synth above and
    # more: the worst decile of characters is a minimum over noisy shares, biased low when few)
    n_legible: int = 60
    judges: tuple[str, ...] = PANEL  # the headline is the best of them
    judge_folds: int | None = None  # cross-fitting folds over test writers (None: one per
    # writer, at most 5)
    calibrate: bool = True  # known-bad generators judged on the first fold (judge calibration)
    recognizer_per_char: int = 600  # recognizer training letters per character (seeded cap)
    judged_per_char: int = 40  # human letters per character and side a fold judges (seeded cap)
    deform_judged_per_char: int = 20  # held-out letters per character in the deformity sweep
    n_participants: int = 68  # virtual participants for the paper's t-based TOST
    items_per_participant: int = 20
    kin_strokes: int = 120  # strokes re-fitted per set (human, quill), over all folds
    deform_kinds: tuple[str, ...] = tuple(KINDS)
    deform_amounts: tuple[float, ...] = DEFORM_AMOUNTS
    n_deform: int = 6  # per character, fold and amount
    deform_folds: int | None = 1  # folds the deformity sweep runs on (None: all)
    figures: bool = True
    seed: int = 0
    max_per_char: int | None = None  # cap instances per character (large sets such as UNIPEN)
    train_params: dict = field(default_factory=dict)  # passed to train_prepared

    @classmethod
    def quick(cls, **overrides) -> EvalConfig:
        """Smoke-test size: 3 characters, one split, 10 trees instead of 30."""
        base = dict(
            train_params={"n_estimators": 10},
            chars=QUICK_CHARS,
            max_folds=1,
            n_synth=8,
            n_legible=8,
            n_participants=30,
            kin_strokes=12,
            deform_amounts=(0.0, 0.5, 1.0),
            n_deform=4,
            recognizer_per_char=120,
        )
        return cls(**{**base, **overrides})
