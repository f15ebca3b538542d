"""`quill eval --quick` end to end on a few UJI v1 characters, as a separate process."""

import json
import subprocess
import sys

import pytest
from quill.evaluation.judge import PANEL


@pytest.fixture(scope="module")
def report(tmp_path_factory, uji_v1_dir):
    out = tmp_path_factory.mktemp("eval")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "quill.cli",
            "eval",
            "--quick",
            "--data",
            str(uji_v1_dir),
            "--chars",
            "ab",
            "--out",
            str(out),
            "--seed",
            "3",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    return out, proc.stdout


def test_eval_writes_json_and_html(report):
    out, stdout = report
    doc = json.loads((out / "report.json").read_text())
    for key in ("judge5_accuracy", "c2st_auc", "legibility_ratio", "memorization_share"):
        assert key in doc["headline"] and key in stdout
    assert doc["data"]["chars"] == ["a", "b"] and doc["config"]["seed"] == 3
    nat = doc["judge"]["natural"]
    assert nat["trials"] > 0 and 0.0 <= nat["accuracy"] <= 1.0
    assert len(doc["data"]["folds"][0]["test"]) == 4  # decoys from 4 distinct writers
    assert not set(doc["data"]["folds"][0]["test"]) & set(doc["data"]["folds"][0]["train"])
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 4 and "<script" not in html
    assert (out / "figures" / "grid_a_labelled.png").stat().st_size > 1000
    assert set(doc["figures_answer_key"]["a"]) == {"human", "quill"}
    assert set(nat["judges"]) == set(PANEL)
    assert nat["accuracy"] == max(v["accuracy"] for v in nat["judges"].values())
    blind = doc["blind_grid_key"]
    assert blind and all(row.count("quill") == row.count("human") > 0 for row in blind.values())
    assert "reserved" not in doc["legibility"]["recognizer"]  # UJI: another corpus trains it
    assert "unipen" in doc["legibility"]["recognizer"]
    assert (out / "figures" / "blind_grid.png").stat().st_size > 1000
    assert "show the key" in html


def test_eval_deformity_sweep_or_note(report):
    out, _ = report
    doc = json.loads((out / "report.json").read_text())
    sweep = doc["deformities"]["sweep"]
    if not sweep:  # synthesize() refused: the report says why
        assert any("deformit" in n for n in doc["notes"])
        return
    for rows in sweep.values():
        assert rows["amount"][0] == 0.0 and len(rows["judge5_accuracy"]) == len(rows["amount"])
    assert (out / "figures" / "deformities.png").exists()


def test_bench_rows_from_the_report(report):
    from quill.bench.eval import rows
    from quill.evaluation.results import Report

    out, _ = report
    doc = Report.model_validate_json((out / "report.json").read_text())
    got = {r["metric"]: r for r in rows(doc, "uji-v1")}
    for key in ("judge5_accuracy", "c2st_auc", "legibility_ratio", "memorization_share"):
        assert key in got
    assert json.dumps(list(got.values()))  # JSON lines


def test_eval_without_data_says_how(monkeypatch, tmp_path):
    monkeypatch.setenv("QUILL_DATA", str(tmp_path / "missing"))
    proc = subprocess.run(
        [sys.executable, "-m", "quill.cli", "eval", "--quick", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2 and "error:" in proc.stderr
