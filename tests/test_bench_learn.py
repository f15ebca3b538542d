"""`quill bench learn`'s serial-against-parallel timing: its CPU accounting and figures."""

import os

from quill.bench.learn import _children_cpu, _own_cpu, serial_and_parallel
from quill.preprocessing import prepare_all
from quill.training import by_char, select


def test_serial_and_parallel_counts_the_workers_cpu(uji_v1):
    groups = by_char(prepare_all(select(uji_v1.samples, "aeo"))[0])
    params = {"n_estimators": 4, "kinematics": False}
    timed = serial_and_parallel(groups, params, progress=False)
    assert timed.same_characters and timed.n_models == 3 and timed.n_failed == 0
    assert timed.processes == (os.cpu_count() or 1)
    assert timed.worker_restarts == 0
    assert timed.serial_cpu_s > 0 and timed.parallel_cpu_s > 0
    if timed.processes > 1:  # the workers did the work, and their CPU is counted
        assert timed.worker_cpu_s and sum(timed.worker_cpu_s) <= timed.parallel_cpu_s
    figures = timed.figures()
    busiest = max(timed.worker_cpu_s, default=0.0)
    if busiest:
        assert figures["cpu_bound_speedup"] == round(timed.serial_cpu_s / busiest, 2)
    assert figures["machine_ceiling"] > 0
    assert figures["parallel_s"] >= figures["worker_start_s"]


def test_cpu_clocks_count_up():
    before = _own_cpu()
    sum(i * i for i in range(300_000))
    assert _own_cpu() > before
    assert all(c >= 0 for c in _children_cpu().values())
