"""The typed report keeps report.json's layout: flat known-bad sets and model-fit names,
undefined values as null, and it reads back what it wrote."""

import json

from quill.evaluation.results import Comparison, JudgeReport, ModelFit, Spread, targets


def _comparison(accuracy: float) -> Comparison:
    return Comparison(
        judge="knn",
        per_fold_accuracy=[accuracy],
        fold_spread=Spread(n=1, mean=accuracy),
        trials=10,
        correct=int(10 * accuracy),
        accuracy=accuracy,
        wilson_95=(0.1, 0.6),
        clopper_pearson_95=(0.1, 0.7),
        tost_binomial=None,
        c2st_accuracy=0.5,
        c2st_auc=float("nan"),
        c2st_auc_per_fold=[float("nan")],
        best_judge="knn",
        best_auc=0.5,
        judges={},
    )


def test_known_bad_sets_sit_beside_the_natural_comparison_in_json():
    j = JudgeReport(
        natural=_comparison(0.3),
        real_vs_real=_comparison(0.2),
        replay=_comparison(0.4),
        known_bad={"blend": _comparison(0.9)},
    )
    doc = json.loads(j.model_dump_json())
    assert list(doc)[:4] == ["natural", "real_vs_real", "replay", "known_bad_blend"]
    assert "participants" not in doc and doc["natural"]["c2st_auc"] is None  # NaN -> null
    back = JudgeReport.model_validate_json(j.model_dump_json())
    assert back.known_bad["blend"].accuracy == 0.9
    assert list(back.comparisons()) == ["natural", "real_vs_real", "replay", "known_bad_blend"]


def test_model_fit_is_flat_in_json_and_nested_in_python():
    flat = {
        "nll_median_ensemble": -3.0,
        "nll_median_single": -2.0,
        "ensemble_beats_single_share": 0.75,
        "n_chars": 4,
    }
    fit = ModelFit.model_validate(flat)
    assert fit.ensemble_beats_share == {"single": 0.75} and fit.n_chars == 4
    assert json.loads(fit.model_dump_json()) == flat
    assert json.loads(ModelFit.model_validate({}).model_dump_json()) == {}


def test_an_undefined_headline_value_meets_no_target():
    t = targets({"judge5_accuracy": float("nan"), "c2st_auc": 0.6})
    assert t["judge5_accuracy"].met is None and t["judge5_accuracy"].value is None
    assert t["c2st_auc"].met is True and t["legibility_ratio"].met is None
