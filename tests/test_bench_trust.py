"""`quill bench trust` (issue 14's figures): JSON rows with every metric name, and a figure that
cannot be measured is a null row with its reason, never a crash."""

from __future__ import annotations

import json
import os
import subprocess
import sys

METRICS = {
    "forged_snapshots_accepted",
    "duplicate_writes",
    "cli_tracebacks",
    "max_plan_alloc_mb",
    "unauthorized_puts_accepted",
    "failover_failed_queries",
    "router_restart_recover_s",
}


def test_quick_prints_one_json_row_per_figure(uji_v1_dir):
    proc = subprocess.run(
        [sys.executable, "-m", "quill.cli", "bench", "trust", "--quick", "--json"],
        capture_output=True,
        text=True,
        timeout=600,
        env={**_clean_env(), "QUILL_DATA": str(uji_v1_dir)},
    )
    assert proc.returncode == 0, proc.stderr
    rows = [json.loads(line) for line in proc.stdout.splitlines()]
    assert {r["metric"] for r in rows} == METRICS and len(rows) == len(METRICS), rows
    for r in rows:
        assert r["bench"] == "trust"
        if r["value"] is None:
            assert r["reason"], r
        else:
            assert isinstance(r["value"], int | float), r
    by_name = {r["metric"]: r for r in rows}
    # --quick skips the multi-host lab and says so
    assert by_name["failover_failed_queries"]["reason"] == "skipped with --quick"
    for name in ("forged_snapshots_accepted", "duplicate_writes", "cli_tracebacks"):
        assert by_name[name]["value"] == 0, by_name[name]
    plan = by_name["max_plan_alloc_mb"]
    assert 0 < plan["value"] <= plan["limit_mb"], plan


def _clean_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if not k.startswith("QUILL_")}


def test_a_figure_that_fails_is_a_null_row_with_the_reason():
    from quill.bench.trust import _guarded

    def broken():
        raise RuntimeError("no controller\nhere")
        yield {}

    (row,) = _guarded("duplicate_writes", broken)
    assert row == {
        "metric": "duplicate_writes",
        "value": None,
        "unit": "",
        "reason": "RuntimeError: no controller here",
    }
