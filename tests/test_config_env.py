"""Every QUILL_* variable is declared in quill.config.ENV_VARS and read through quill.config."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from quill import config

ROOT = Path(__file__).resolve().parents[1]
SOURCES = [*(ROOT / "shared" / "quill").rglob("*.py"), *(ROOT / "services").rglob("*.py")]
# A read of os.environ / os.getenv naming a QUILL_* variable (a write `os.environ[...] = ` or a
# copy of the whole environment for a child process is not a read).
DIRECT_READ = re.compile(
    r"""(os\.environ\.get|os\.getenv|environ\.get)\(\s*["'](QUILL_\w+)"""
    r"""|os\.environ\[\s*["'](QUILL_\w+)["']\s*\](?!\s*=[^=])"""
)
# Files allowed to read a QUILL_* variable directly (none: every read goes through config).
PENDING: set[str] = set()


def test_env_value_reads_only_declared_variables():
    env = {"QUILL_CACHE": "/tmp/c", "QUILL_DATA": ""}
    assert config.env_value("QUILL_CACHE", env) == "/tmp/c"
    assert config.env_value("QUILL_DATA", env) is None  # empty is unset
    assert config.env_value("QUILL_TRACEBACK", env) is None
    with pytest.raises(KeyError, match="ENV_VARS"):
        config.env_value("QUILL_NOT_A_SETTING", env)


def test_cache_and_traceback_are_settings_too():
    s = config.load_settings({"QUILL_CACHE": "/tmp/c", "QUILL_TRACEBACK": "1"})
    assert s.cache_dir == Path("/tmp/c") and s.traceback
    plain = config.load_settings({})
    assert plain.cache_dir is None and not plain.traceback


def test_every_variable_is_described():
    for name, text in config.ENV_VARS.items():
        assert name.startswith("QUILL_") and len(text) > 10, name


def test_the_scan_sees_a_direct_read():
    assert DIRECT_READ.search('x = os.environ.get("QUILL_CACHE")')
    assert DIRECT_READ.search("if os.environ['QUILL_DATA']:")
    assert not DIRECT_READ.search('os.environ["QUILL_MODEL_DIR"] = str(path)')
    assert not DIRECT_READ.search('env = {**os.environ, "QUILL_MODE": "peer"}')


def test_no_module_reads_a_quill_variable_around_config():
    offenders, named = [], set()
    for path in SOURCES:
        rel = path.relative_to(ROOT).as_posix()
        text = path.read_text(encoding="utf-8")
        named |= set(re.findall(r"""env_value\(\s*["'](QUILL_\w+)["']""", text))
        if rel == "shared/quill/config.py" or rel in PENDING:
            continue
        for n, line in enumerate(text.splitlines(), 1):
            if DIRECT_READ.search(line):
                offenders.append(f"{rel}:{n}: {line.strip()}")
    assert not offenders, "read these through quill.config.env_value:\n" + "\n".join(offenders)
    assert named <= set(config.ENV_VARS), named - set(config.ENV_VARS)
