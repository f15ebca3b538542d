"""Fixtures of the multi-host tests: a small model folder of 'a' and 'b' trained once."""

from __future__ import annotations

import pytest

TEST_CHARS = "ab"
TEST_PARAMS = {"kinematics": True, "n_estimators": 4, "random_state": 0}


@pytest.fixture(scope="module")
def trained_models(tmp_path_factory, uji_v1):
    """A model folder with 'a' and 'b' (kinematic, 4 trees), like tests/services."""
    from quill import model_store
    from quill.training import select, train

    out = tmp_path_factory.mktemp("models")
    result = train(select(uji_v1.samples, TEST_CHARS), TEST_PARAMS, progress=False)
    assert set(result.snapshots) == set(TEST_CHARS), result.failed
    for char, payload in result.snapshots.items():
        model_store.save(out, payload, char)
    return out
