"""The binary synthesis reply: a small JSON header (pydantic) and raw float32 little-endian arrays.

Asked for with `SynthRequest.encoding = "binary"` (quill.client does by default; JSON stays
for clients that ask for it). Layout of one reply:

    MAGIC (4 bytes)  header length H (uint32 LE)  header (H bytes of `SynthReplyHeader` JSON)
    zero padding to a multiple of 4 bytes  arrays (float32 LE)

The arrays are, letter by letter and stroke by stroke, `t`, `x`, `y` (n values each, n the
stroke's `points` in the header) and, when the header's `cov` is set, the stroke's n x 3
covariance rows [sxx, sxy, syy] (row-major). `decode` checks everything before it builds a
letter: the magic, the header's size (at most MAX_HEADER_BYTES) and its limits (those of
quill.messages.synth and quill.messages.trajectory), that the arrays hold exactly as many
bytes as the header declares, that every value is finite and every stroke's time stamps do
not decrease; bad bytes raise `MessageError` (`bad_binary`, or a limit code) with one line
saying what is wrong. float32 keeps a letter to about 1e-5 mm and 4 us over its 60 s bound.
"""

from __future__ import annotations

import struct

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from quill.messages.base import Message, MessageError, construct
from quill.messages.synth import MAX_COUNT, MAX_DEFORMITIES, DeformSpec, SynthReply
from quill.messages.trajectory import (
    MAX_POINTS_PER_LETTER,
    MAX_POINTS_PER_STROKE,
    MAX_STROKES,
    StrokeMsg,
    Trajectory,
    check_letter_bounds,
)

__all__ = [
    "MAGIC",
    "MAX_HEADER_BYTES",
    "MAX_BINARY_BYTES",
    "LetterShape",
    "SynthReplyHeader",
    "encode",
    "decode",
    "is_binary",
]

MAGIC = b"QSB1"
_PREFIX = struct.Struct("<4sI")
MAX_HEADER_BYTES = 64 * 1024
_MAX_FLOATS = MAX_COUNT * MAX_POINTS_PER_LETTER * 6
MAX_BINARY_BYTES = _PREFIX.size + MAX_HEADER_BYTES + 3 + 4 * _MAX_FLOATS
_F32 = np.dtype("<f4")
LIMIT_PREFIX = "quill_limit_"  # the error type of quill.messages.base.limit_error


class LetterShape(BaseModel):
    """One letter of the reply: its character and the number of points of each stroke."""

    model_config = ConfigDict(extra="forbid", strict=True)
    char: str = Field(default="", max_length=1)
    points: list[int] = Field(min_length=1, max_length=MAX_STROKES)

    @field_validator("points")
    @classmethod
    def _points(cls, value: list[int]) -> list[int]:
        if any(n < 2 or n > MAX_POINTS_PER_STROKE for n in value):
            raise ValueError(f"a stroke has 2..{MAX_POINTS_PER_STROKE} points")
        if sum(value) > MAX_POINTS_PER_LETTER:
            raise ValueError(f"a letter has at most {MAX_POINTS_PER_LETTER} points")
        return value


class SynthReplyHeader(Message):
    """Everything of a `SynthReply` but the numbers: those follow as float32 arrays."""

    SCHEMA = "quill.SynthReplyHeader"
    char: str
    model_version: int
    model_hash: str
    seed: int | None = None
    deform: list[DeformSpec] = Field(default_factory=list, max_length=MAX_DEFORMITIES)
    compute_ms: float = 0.0
    cov: bool = False
    letters: list[LetterShape] = Field(max_length=MAX_COUNT)
    writer: str | None = Field(default=None, max_length=64)  # as in SynthReply (issue 16.3)
    writer_model: bool = False
    note: str = Field(default="", max_length=1024)


def is_binary(payload: bytes) -> bool:
    """Whether `payload` starts like a binary reply (a JSON reply starts with `{`)."""
    return payload[:4] == MAGIC


def _letter_arrays(traj: Trajectory, cov: bool) -> list:
    """t, x, y (and cov rows) of every stroke: the arrays the letter was built from when it
    has them (the synthesizer's letters), else its lists."""
    points = traj._points
    if points is None or len(points) != len(traj.strokes):
        points = [(s.t, s.x, s.y, s.cov) for s in traj.strokes]
    out = []
    for t, x, y, c in points:
        out += [t, x, y]
        if cov:
            out.append(np.ravel(c))
    return out


def encode(reply: SynthReply, cov: bool = False) -> tuple[bytes, bytes]:
    """(the binary reply, its header JSON) of `reply`; `cov` includes the covariance rows
    (every stroke must carry them then)."""
    if cov and any(s.cov is None for tr in reply.trajectories for s in tr.strokes):
        raise ValueError("cov asked for, but a stroke has no covariance")
    header = construct(
        SynthReplyHeader,
        char=reply.char,
        model_version=reply.model_version,
        model_hash=reply.model_hash,
        seed=reply.seed,
        deform=reply.deform,
        compute_ms=reply.compute_ms,
        cov=cov,
        writer=reply.writer,
        writer_model=reply.writer_model,
        note=reply.note,
        letters=[
            construct(LetterShape, char=tr.char, points=[len(s.x) for s in tr.strokes])
            for tr in reply.trajectories
        ],
    )
    head = header.model_dump_json(by_alias=True).encode()
    pad = b"\0" * (-(len(head) + _PREFIX.size) % 4)
    parts = [a for tr in reply.trajectories for a in _letter_arrays(tr, cov)]
    body = np.concatenate(parts).astype(_F32).tobytes() if parts else b""
    return b"".join([_PREFIX.pack(MAGIC, len(head)), head, pad, body]), head


def _bad(message: str) -> MessageError:
    return MessageError("bad_binary", f"binary SynthReply: {message}")


def _header(payload: bytes) -> tuple[SynthReplyHeader, int]:
    """The validated header and the offset of the arrays."""
    if len(payload) > MAX_BINARY_BYTES:
        raise MessageError(
            "too_large", f"binary reply of {len(payload)} bytes > {MAX_BINARY_BYTES}"
        )
    if len(payload) < _PREFIX.size:
        raise _bad(f"{len(payload)} bytes, shorter than its {_PREFIX.size}-byte prefix")
    magic, size = _PREFIX.unpack_from(payload)
    if magic != MAGIC:
        raise _bad(f"starts with {magic!r}, not {MAGIC!r}")
    if size > MAX_HEADER_BYTES or _PREFIX.size + size > len(payload):
        raise _bad(f"header of {size} bytes does not fit (at most {MAX_HEADER_BYTES})")
    header = SynthReplyHeader.from_json(payload[_PREFIX.size : _PREFIX.size + size])
    start = _PREFIX.size + size
    return header, start + (-start % 4)


def decode(payload: bytes) -> SynthReply:
    """The `SynthReply` of a binary reply, checked (module docstring); MessageError if bad."""
    header, start = _header(payload)
    width = 6 if header.cov else 3
    sizes = np.array([n for letter in header.letters for n in letter.points], dtype=np.int64)
    want = 4 * width * int(sizes.sum())
    if len(payload) - start != want:
        raise _bad(f"the header declares {want} bytes of arrays, {len(payload) - start} came")
    values = np.frombuffer(payload, _F32, offset=start)
    if not np.isfinite(values).all():
        raise _bad("the arrays hold values that are not finite")
    floats = values.tolist()  # one conversion; strokes are slices of it
    strokes_of: list[list[StrokeMsg]] = []
    at = k = 0
    for letter in header.letters:
        strokes = []
        for n in letter.points:
            if (values[at + 1 : at + n] < values[at : at + n - 1]).any():
                raise _bad(f"stroke {k}: time stamps decrease")
            cov = None
            if header.cov:
                flat = floats[at + 3 * n : at + 6 * n]
                cov = list(zip(flat[0::3], flat[1::3], flat[2::3], strict=True))
            strokes.append(
                construct(
                    StrokeMsg,
                    t=floats[at : at + n],
                    x=floats[at + n : at + 2 * n],
                    y=floats[at + 2 * n : at + 3 * n],
                    pressure=None,
                    cov=cov,
                )
            )
            at += width * n
            k += 1
        strokes_of.append(strokes)
    letters = []
    for letter, strokes in zip(header.letters, strokes_of, strict=True):
        try:
            check_letter_bounds(strokes)
        except ValueError as exc:  # a limit error (PydanticCustomError): its code
            code = str(getattr(exc, "type", "")).removeprefix(LIMIT_PREFIX) or "invalid"
            raise MessageError(code, f"binary SynthReply: {exc}") from None
        letters.append(construct(Trajectory, char=letter.char, strokes=strokes))
    # every field through `construct`: pydantic's model_construct fills a missing
    # default_factory field (`words`) by inspecting `list`'s signature, ~0.4 ms a reply
    return construct(
        SynthReply,
        char=header.char,
        model_version=header.model_version,
        model_hash=header.model_hash,
        seed=header.seed,
        deform=header.deform,
        trajectories=letters,
        compute_ms=header.compute_ms,
        writer=header.writer,
        writer_model=header.writer_model,
        note=header.note,
    )
