"""One error tree: every error quill reports to a person or a peer is a `QuillError`.

A `QuillError` has a stable `code` (machine-readable, used in error replies and exit paths)
and a one-line message that says what is wrong and what to do. Subclasses narrow the kind;
they subclass `ValueError` or `RuntimeError` too where callers historically caught those.

`one_line(text)` is the one place where error text is made fit for a reply or a log line:
whitespace collapsed to single spaces, cut at `MAX_MESSAGE_CHARS` (the `ErrorReply` bound).
"""

from __future__ import annotations

__all__ = ["MAX_MESSAGE_CHARS", "QuillError", "one_line"]

MAX_MESSAGE_CHARS = 4096  # the longest message an ErrorReply (or a status field) carries


def one_line(text: object, limit: int = MAX_MESSAGE_CHARS) -> str:
    """`text` on one line (runs of whitespace become one space), at most `limit` characters."""
    flat = " ".join(str(text).split())
    return flat if len(flat) <= limit else flat[: limit - 1] + "…"


class QuillError(Exception):
    """Base of every quill error: `code` (stable) and `message` (one line, what to do)."""

    code: str = "error"

    def __init__(self, message: str = "", *, code: str | None = None) -> None:
        if code is not None:
            self.code = code
        self.message = one_line(message)
        super().__init__(self.message)

    def __reduce__(self):  # subclasses take other arguments: rebuild from the state instead
        return _restore, (type(self), self.message, dict(self.__dict__))


def _restore(cls: type[QuillError], message: str, state: dict) -> QuillError:
    error = cls.__new__(cls)
    Exception.__init__(error, message)
    error.__dict__.update(state)
    return error
