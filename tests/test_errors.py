"""One error tree: every exception class quill defines is a QuillError with a stable code."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re

import pytest
from quill.errors import QuillError, one_line

PACKAGES = ("quill", "quill_services")


def _modules() -> list[str]:
    names = []
    for root in PACKAGES:
        package = importlib.import_module(root)
        names.append(root)
        for info in pkgutil.walk_packages(package.__path__, prefix=f"{root}."):
            if not info.name.endswith("__main__"):  # running those starts a program
                names.append(info.name)
    return names


def _exception_classes() -> list[type[BaseException]]:
    found = []
    for name in _modules():
        module = importlib.import_module(name)
        for _, obj in inspect.getmembers(module, inspect.isclass):
            if obj.__module__ == name and issubclass(obj, BaseException):
                found.append(obj)
    return found


def test_the_walk_finds_the_known_error_classes():
    names = {cls.__name__ for cls in _exception_classes()}
    assert {"MessageError", "RequestError", "ConfigError", "DemoError", "PlanError"} <= names


@pytest.mark.parametrize("cls", _exception_classes(), ids=lambda c: f"{c.__module__}.{c.__name__}")
def test_every_exception_class_is_a_quill_error_with_a_stable_code(cls):
    assert issubclass(cls, QuillError), f"{cls.__module__}.{cls.__name__} is not a QuillError"
    assert re.fullmatch(r"[a-z][a-z0-9_]{1,63}", cls.code), cls.code


def test_callers_that_catch_value_error_still_catch_them():
    from quill.config import ConfigError
    from quill.datasets import NoDataError
    from quill.messages.base import MessageError
    from quill.samples import DataFormatError
    from quill.snapshot import SnapshotError

    for cls in (ConfigError, MessageError, DataFormatError, SnapshotError):
        assert issubclass(cls, ValueError)
    assert issubclass(NoDataError, RuntimeError)


def test_messages_are_one_line_and_codes_can_be_given():
    from quill.messages.base import MessageError

    err = MessageError("bad_json", "line one\n  line two")
    assert (err.code, err.message, str(err)) == (
        "bad_json",
        "line one line two",
        "line one line two",
    )
    assert QuillError("x", code="special").code == "special" and QuillError("x").code == "error"
    assert one_line("a\n\tb", limit=10) == "a b"
    assert len(one_line("y" * 100, limit=10)) == 10


def test_errors_survive_pickling():
    import pickle

    from quill.samples import DataFormatError

    err = pickle.loads(pickle.dumps(DataFormatError("f.txt", 3, "no pen data")))
    assert (err.path, err.line, err.code, str(err)) == (
        "f.txt",
        3,
        "bad_data",
        "f.txt:3: no pen data",
    )
