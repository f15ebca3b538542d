"""quill: robotic handwriting learned from people.

The public root: `from quill import QuillClient`. Names are loaded on first use, so importing a
small part of quill (say `quill.errors`) does not start Zenoh or load numpy.
"""

from __future__ import annotations

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from quill.client import QuillClient
    from quill.errors import QuillError

__all__ = ["QuillClient", "QuillError", "__version__"]

_LAZY = {"QuillClient": "quill.client", "QuillError": "quill.errors"}

try:
    __version__ = version("quill-handwriting")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'quill' has no attribute {name!r}")
