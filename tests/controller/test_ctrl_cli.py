"""`quill write-file`, `quill bench controller --quick`, the request message and UJI letters."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from quill.messages.base import MessageError
from quill.messages.controller import WriteRequest

ROOT = Path(__file__).resolve().parents[2]


def test_write_request_validates_and_round_trips(line_traj):
    req = WriteRequest(trajectory=line_traj, stiffness="fixed", target_force_n=3.0)
    back = WriteRequest.from_json(req.to_json())
    assert back == req and back.to_dict()["schema"] == "quill.controller.WriteRequest"
    bad = req.to_dict() | {"target_force_n": 50.0}
    with pytest.raises(MessageError) as err:
        WriteRequest.from_json(json.dumps(bad))
    assert err.value.code == "invalid" and "target_force_n" in str(err.value)


def test_write_file_saves_result_and_pictures(tmp_path, plus_traj, capsys):
    from quill.cli import main

    traj = tmp_path / "plus.json"
    traj.write_bytes(plus_traj.to_json())
    out = tmp_path / "out"
    argv = [
        "write-file",
        str(traj),
        "--stiffness",
        "learned",
        "--out",
        str(out),
        "--x-mm",
        "100",
        "--y-mm",
        "50",
    ]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["ok"] and summary["torque_violations"] == 0
    result = json.loads((out / "plus_result.json").read_text())
    assert result["schema"] == "quill.controller.WriteResult" and len(result["ink"]) == 2
    for name in ("ink", "force", "stiffness"):
        png = out / f"plus_{name}.png"
        assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_write_file_reports_bad_input(tmp_path, capsys):
    from quill.cli import main

    bad = tmp_path / "bad.json"
    bad.write_text('{"strokes": [{"t": [0, 1], "x": [0], "y": [0, 1]}]}')
    assert main(["write-file", str(bad), "--out", str(tmp_path)]) == 2
    assert "write-file" in capsys.readouterr().err


def test_write_file_entry_point_runs_as_a_process(tmp_path, line_traj):
    traj = tmp_path / "line.json"
    traj.write_bytes(line_traj.to_json())
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "quill.cli",
            "write-file",
            str(traj),
            "--stiffness",
            "fixed",
            "--out",
            str(tmp_path / "o"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout.strip().splitlines()[-1])["ok"]


def test_bench_letters_are_synthesized_40_mm_high_with_learned_covariance(uji_v1_dir):
    from quill_services.controller.letters import bench_letters

    letters = bench_letters(uji_v1_dir, 6, height_mm=40.0)
    assert len(letters) == 6 and len({t.char for t in letters}) == 6
    assert all(t.char.isalpha() for t in letters)
    for t in letters:
        y = np.concatenate([s.y for s in t.strokes])
        assert np.ptp(y) == pytest.approx(40.0) and y.min() == pytest.approx(0.0)
        assert all(s.cov is not None and len(s.cov) == len(s.x) for s in t.strokes)
        assert all(np.all(np.diff(s.t) > 0) for s in t.strokes)
    covs = np.concatenate([np.array(s.cov)[:, 0] for t in letters for s in t.strokes])
    assert np.ptp(covs) > 0  # learned, varying along the letters, not a constant


def test_bench_quick_reports_every_metric(uji_v1_dir):
    from quill_services.controller import bench

    rows = list(bench.run(argparse.Namespace(quick=True, data=[str(uji_v1_dir)])))
    names = {
        "rtf",
        "step_us",
        "ink_rms_mm",
        "ink_max_mm",
        "force_in_band_share",
        "ink_between_strokes_mm",
        "torque_violations",
    }
    for mode in ("learned", "fixed"):
        got = {r["metric"]: r["value"] for r in rows if r.get("mode") == mode}
        assert names <= set(got)
        assert got["torque_violations"] == 0 and got["faults"] == 0
        assert got["ink_rms_mm"] < 0.5 and got["force_in_band_share"] > 0.95
        assert got["ink_between_strokes_mm"] < 0.5
    disturbed = [r for r in rows if r.get("section") == "disturbed"]
    for mode in ("learned", "fixed"):
        got = {r["metric"]: r["value"] for r in disturbed if r.get("mode") == mode}
        assert {
            "ink_rms_mm_disturbed_stiff_parts",
            "ink_rms_mm_disturbed_compliant_parts",
            "push_peak_force_n",
            "push_peak_dev_mm",
            "fixed_k_n_per_m",
        } <= set(got)
        assert got["disturbed_faults"] == 0 and 0 < got["push_peak_force_n"] <= 3.2
    ratios = {r["metric"] for r in disturbed if r["metric"].endswith("_ratio_learned_over_fixed")}
    assert "push_peak_force_n_ratio_learned_over_fixed" in ratios
    assert "ink_rms_mm_disturbed_stiff_parts_ratio_learned_over_fixed" in ratios
    assert all(json.dumps(r) for r in rows)
