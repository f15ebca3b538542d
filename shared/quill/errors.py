"""One error tree: every error quill reports to a person or a peer is a `QuillError`.

A `QuillError` has a stable `code` (machine-readable, used in error replies and exit paths)
and a one-line message that says what is wrong and what to do. Subclasses narrow the kind;
they subclass `ValueError` too where callers historically caught that.
"""

from __future__ import annotations

__all__ = ["QuillError"]


class QuillError(Exception):
    """Base of every quill error: `code` (stable) and `message` (one line, what to do)."""

    code: str = "error"

    def __init__(self, message: str = "", *, code: str | None = None) -> None:
        if code is not None:
            self.code = code
        self.message = " ".join(str(message).split())
        super().__init__(self.message)
