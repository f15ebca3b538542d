"""Human-likeness evaluation (algorithms.md §6): automatic stand-ins for the paper's test.

Modules: `features` (what the judge sees), `judge` (cross-fitted 5-choice judge and C2ST),
`tost` (binomial intervals, the paper's TOST), `legibility` (recognizer), `diversity`
(k-NN precision/recall, memorization), `kinematics` (lognormal re-fit, power law),
`model_fit` (held-out cost against baselines), `generation` (the judged sets),
`fold_models` (parallel training per writer split), `config` (EvalConfig), `folds` (writer
splits, reserved writers, each fold's letters), `measure` (one fold's measurements),
`pooling` (pooled over folds into the report), `results` (the typed `Report`), `figures`,
`report` (report.json, report.html), `runner` (the pipeline behind `quill eval` and
`quill bench eval`).
"""
