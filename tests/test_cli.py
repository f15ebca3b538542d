"""The stable CLI end to end, as separate processes, on the real UJI v1 copy."""

import json
import subprocess
import sys

import pytest


def quill(*args, check=True):
    proc = subprocess.run(
        [sys.executable, "-m", "quill.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    if check and proc.returncode != 0:
        raise AssertionError(f"quill {args} failed ({proc.returncode}):\n{proc.stderr}")
    return proc


@pytest.fixture(scope="module")
def models(tmp_path_factory, uji_v1_dir):
    out = tmp_path_factory.mktemp("models")
    proc = quill("train", "--data", uji_v1_dir, "--chars", "abA", "--out", out)
    assert "trained 3 characters from 54 samples" in proc.stdout
    return out


def test_data_stats(uji_v1_dir):
    out = quill("data", "stats", "--data", uji_v1_dir).stdout
    assert "1116 samples kept, 0 skipped" in out
    assert "9 writers" in out


def test_sample_json_shape(models):
    doc = json.loads(
        quill(
            "sample",
            "--model",
            models,
            "--char",
            "a",
            "--count",
            "3",
            "--seed",
            "4",
            "--format",
            "json",
        ).stdout
    )
    assert doc["char"] == "a" and len(doc["samples"]) == 3
    assert doc["model"]["version"] == 1 and len(doc["model"]["hash"]) == 64
    stroke = doc["samples"][0]["strokes"][0]
    assert len(stroke["t"]) == len(stroke["x"]) == len(stroke["y"]) == 100
    assert min(stroke["x"]) >= 0 and min(stroke["y"]) >= -1e-9  # origin at lower left
    again = json.loads(
        quill(
            "sample",
            "--model",
            models,
            "--char",
            "a",
            "--count",
            "3",
            "--seed",
            "4",
            "--format",
            "json",
        ).stdout
    )
    assert again == doc  # seeded and reproducible


@pytest.mark.parametrize("fmt", ["png", "svg"])
def test_sample_pictures(models, tmp_path, fmt):
    out = tmp_path / f"a.{fmt}"
    quill("sample", "--model", models, "--char", "A", "--count", "4", "--format", fmt, "--out", out)
    head = out.read_bytes()[:200]
    assert head.startswith(b"\x89PNG") if fmt == "png" else b"<svg" in head or b"<?xml" in head


def test_helpful_errors(models, tmp_path):
    p = quill("sample", "--model", models, "--char", "z", check=False)
    assert p.returncode == 2 and "no model for 'z'" in p.stderr and "quill train" in p.stderr
    p = quill("train", "--data", tmp_path / "nope", "--out", tmp_path, check=False)
    assert p.returncode == 2 and "data path not found" in p.stderr


def test_no_data_configured_says_how(monkeypatch, tmp_path):
    import quill.datasets as ds

    monkeypatch.delenv("QUILL_DATA", raising=False)
    monkeypatch.setattr(ds, "PROJECT_ROOT", tmp_path / "project")
    with pytest.raises(ds.NoDataError, match="QUILL_DATA"):
        ds.load_paths(None)
