"""The client a dialogue manager (or tablet UI) uses to ask for letters and teach new ones.

    with QuillClient() as quill:
        letters = quill.synthesize("a", deform={"slant": 0.5}, count=3, seed=1)
        word = quill.synthesize_word("cat", deform=[{"index": 2, "kind": "slant", "amount": 0.6}])
        ack = quill.teach("a", strokes, writer="child-07")
        quill.teach("b", strokes, writer="child-07", adapt=True)  # one of the writer's own
        mine = quill.synthesize("a", writer="child-07")  # in their style (after 3 letters)
        held = quill.models()            # {"a": ModelInfo(version=.., hash=..), ...}

Every call raises `RequestError` (`.code`: the service's error code; `no_service` when
nothing serves the key, `no_reply` when a request went out and no reply came) when the
service refuses or does not answer. Reads (synthesis, listings) are re-sent while no reply
comes; a demonstration is sent once, with a fresh `request_id` (a uuid) the learner uses to
answer a repeat with its first outcome: it is never re-sent after it reached the learner.
With a source key (`Settings.demo_key`, `QUILL_DEMO_KEY`; `quill keys --name tablet`) every
demonstration is signed, so a learner that trusts source keys knows who sent it.
Settings (mode, endpoints, TLS) come from `quill.config.load_settings()` unless given.
Synthesis replies come binary (float32 arrays, quill.messages.synth_binary) unless the client
is made with `encoding="json"`; each point's covariance only with `cov=True`.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, Literal, TypeVar

import numpy as np
import zenoh
from pydantic import ValidationError

from quill import keys
from quill.config import Settings, load_settings
from quill.deformities import Deformity, normalize
from quill.messages import synth_binary
from quill.messages.base import Message, error_code, errors_text
from quill.messages.check import OrderCheckReply, OrderCheckRequest
from quill.messages.controller import CancelReply, CancelRequest
from quill.messages.demo import DemoAck, Demonstration, DemoSignature
from quill.messages.model import (
    LEARNER_MODELS_KEY,
    SYNTH_MODELS_KEY,
    ModelInfo,
    ModelsQuery,
    ModelsReply,
)
from quill.messages.synth import DeformSpec, SynthReply, SynthRequest
from quill.messages.trajectory import StrokeMsg, Trajectory
from quill.signing import ALGORITHM, Signer
from quill.transport import (
    Queriers,
    RequestError,
    alive_services,
    open_session,
    request,
    wait_until,
)
from quill.wire import deform_spec_of, deformity_of

DEFAULT_TIMEOUT_S = 10.0
UNTIMED_RATE_HZ = 100.0  # strokes given without t get this sampling rate
UNTIMED_GAP_S = 0.25
M = TypeVar("M", bound=Message)

__all__ = ["QuillClient", "RequestError", "new_request_id", "strokes_of"]

DeformArg = Mapping[str, float] | Iterable[Deformity | str | DeformSpec] | None


def _deform_specs(deform: DeformArg) -> list[DeformSpec]:
    if not deform:
        return []
    if not isinstance(deform, Mapping):
        items = list(deform)
        if all(isinstance(d, DeformSpec) for d in items):
            return items  # type: ignore[return-value]
        deform = [deformity_of(d) if isinstance(d, DeformSpec) else d for d in items]
    return [deform_spec_of(d) for d in normalize(deform)]


WordDeformArg = Mapping[str, float] | Iterable[Mapping[str, Any] | DeformSpec | str] | None


def _word_deform_specs(deform: WordDeformArg) -> list[DeformSpec]:
    """DeformSpecs with letter `index` from dicts/DeformSpecs, or word-wide ones otherwise."""
    if not deform or isinstance(deform, Mapping):
        return _deform_specs(deform)
    out = []
    for d in deform:
        if isinstance(d, DeformSpec):
            out.append(d)
        elif isinstance(d, Mapping):
            out.append(DeformSpec.model_validate(dict(d), strict=False))
        else:
            out.extend(_deform_specs([d]))
    return out


def _stroke_fields(item: Any) -> StrokeMsg | dict:
    if isinstance(item, StrokeMsg):
        return item
    if isinstance(item, Mapping):
        return dict(item)
    if hasattr(item, "x") and hasattr(item, "y"):  # quill.samples.Stroke
        t = getattr(item, "t", None)
        fields = {"x": item.x, "y": item.y, "t": t}
        return {k: None if v is None else np.asarray(v, float).tolist() for k, v in fields.items()}
    raise TypeError(f"cannot use {type(item).__name__} as a stroke; give t, x, y lists")


def _with_times(items: list[Any]) -> list[StrokeMsg]:
    """Strokes as StrokeMsg; those without `t` get a 100 Hz clock and a pen-up gap between."""
    out, t0 = [], 0.0
    for item in items:
        stroke = _stroke_fields(item)
        if isinstance(stroke, dict):
            if not stroke.get("t"):
                n = len(stroke.get("x") or [])
                stroke["t"] = (t0 + np.arange(n) / UNTIMED_RATE_HZ).tolist()
            stroke = StrokeMsg.model_validate(stroke)
        out.append(stroke)
        t0 = stroke.t[-1] + UNTIMED_GAP_S
    return out


def new_request_id() -> str:
    """A fresh request id for exactly-once requests (a random uuid)."""
    return str(uuid.uuid4())


def strokes_of(strokes: Trajectory | Sequence[Any]) -> list[StrokeMsg]:
    """StrokeMsg list from a Trajectory, StrokeMsg/dict/Stroke items (no `t`: 100 Hz assumed)."""
    if isinstance(strokes, Trajectory):
        return list(strokes.strokes)
    return _with_times(list(strokes))


class QuillClient:
    """A zenoh session and typed calls to the synthesizer and the learner (module doc)."""

    def __init__(
        self,
        settings: Settings | None = None,
        timeout: float = DEFAULT_TIMEOUT_S,
        encoding: Literal["json", "binary"] = "binary",
    ):
        self.settings = settings or load_settings()
        self.timeout = timeout
        self.encoding = encoding
        self._session: zenoh.Session | None = None
        self._queriers: Queriers | None = None  # one querier per key asked, kept while open
        self._demo_signer: Signer | None = None

    def __enter__(self) -> QuillClient:
        self.open()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def open(self) -> QuillClient:
        if self._session is None:
            self._session = open_session(self.settings)
            self._queriers = Queriers(self._session)
        return self

    def close(self) -> None:
        if self._queriers is not None:
            self._queriers.close()
        self._queriers = None
        if self._session is not None and not self._session.is_closed():
            self._session.close()
        self._session = None

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise RuntimeError("QuillClient is not open; use it as a context manager")
        return self._session

    def call(
        self,
        key: str,
        message: Message,
        reply_type: type[M],
        timeout: float | None,
        *,
        resend: bool = True,
        decode: Callable[[bytes], M] | None = None,
    ) -> M:
        """`request` within `timeout`: it waits while nothing serves `key` yet (a fresh session
        still connecting, a service starting); `resend` (reads) re-sends after an empty answer,
        without it a request that reached a server is never sent again."""
        return request(
            self.session,
            key,
            message,
            reply_type,
            timeout or self.timeout,
            resend=resend,
            decode=decode,
            queriers=self._queriers,
        )

    # -- synthesis --

    def synth(
        self,
        char: str,
        deform: DeformArg = None,
        count: int = 1,
        seed: int | None = None,
        height_mm: float | None = None,
        speed: float = 1.0,
        timeout: float | None = None,
        cov: bool = False,
        writer: str | None = None,
    ) -> SynthReply:
        """The whole reply (letters, model version and hash, the seed used); `cov`: with each
        point's covariance (the controller's learned stiffness needs it); `writer`: in that
        writer's style (their adapted model; the reply's `writer_model` is false, and `note`
        says why, when the general model drew instead)."""
        try:
            req = SynthRequest(
                char=char,
                count=count,
                seed=seed,
                deform=_deform_specs(deform),
                height_mm=None if height_mm is None else float(height_mm),
                speed=float(speed),
                encoding=self.encoding,
                cov=cov,
                writer=writer,
            )
        except ValidationError as exc:  # a limit broken keeps its code (out_of_range, ...)
            raise RequestError(error_code(exc), f"bad synthesis request: {exc}") from None
        except ValueError as exc:
            raise RequestError("invalid", f"bad synthesis request: {exc}") from None
        decode = synth_binary.decode if self.encoding == "binary" else None
        return self.call(keys.SYNTH, req, SynthReply, timeout, decode=decode)

    def synthesize(
        self,
        char: str,
        deform: DeformArg = None,
        count: int = 1,
        seed: int | None = None,
        height_mm: float | None = None,
        speed: float = 1.0,
        cov: bool = False,
        writer: str | None = None,
    ) -> list[Trajectory]:
        """`count` letters `char` in mm, deformed as asked ({'slant': 0.5} or ['slant=0.5']);
        `writer`: in that writer's style when their adapted model is held (else the general
        model's letters: use `synth` to see which drew them)."""
        reply = self.synth(char, deform, count, seed, height_mm, speed, cov=cov, writer=writer)
        return reply.trajectories

    def synth_word(
        self,
        word: str,
        deform: WordDeformArg = None,
        count: int = 1,
        seed: int | None = None,
        x_height_mm: float | None = None,
        speed: float = 1.0,
        join: bool = False,
        timeout: float | None = None,
        writer: str | None = None,
    ) -> SynthReply:
        """The whole reply for `count` words (`words[k].letters`: word k's letters alone)."""
        try:
            req = SynthRequest(
                word=word,
                join=join,
                count=count,
                seed=seed,
                deform=_word_deform_specs(deform),
                height_mm=None if x_height_mm is None else float(x_height_mm),
                speed=float(speed),
                writer=writer,
            )
        except ValidationError as exc:
            raise RequestError(error_code(exc), f"bad word request: {errors_text(exc)}") from None
        except (ValueError, TypeError) as exc:
            raise RequestError("invalid", f"bad word request: {exc}") from None
        return self.call(keys.SYNTH, req, SynthReply, timeout)

    def synthesize_word(
        self,
        word: str,
        deform: WordDeformArg = None,
        seed: int | None = None,
        x_height_mm: float | None = None,
        speed: float = 1.0,
        join: bool = False,
    ) -> Trajectory:
        """One word in mm on a common baseline, in one style; `deform` per letter, e.g.
        [{"index": 2, "kind": "slant", "amount": 0.6}] (no index: every letter)."""
        return self.synth_word(word, deform, 1, seed, x_height_mm, speed, join).trajectories[0]

    # -- stroke order --

    def check_order(
        self, char: str, strokes: Trajectory | Sequence[Any], timeout: float | None = None
    ) -> OrderCheckReply:
        """How a letter was written as `char` (its strokes in writing order, mm, y up): count,
        order and direction against how people write it, its start and the intended way."""
        try:
            req = OrderCheckRequest(
                char=char, letter=Trajectory(char=char, strokes=strokes_of(strokes))
            )
        except (ValueError, TypeError) as exc:
            raise RequestError("invalid", f"bad check request: {exc}") from None
        return self.call(keys.CHECK, req, OrderCheckReply, timeout)

    # -- teaching --

    def teach(
        self,
        char: str,
        strokes: Trajectory | Sequence[Any],
        writer: str = "unknown",
        source: str = "tablet",
        session: str | None = None,
        note: str | None = None,
        timeout: float | None = None,
        adapt: bool = False,
    ) -> DemoAck:
        """Send one demonstration of `char`; the ack says it is stored and a retrain queued.
        `adapt`: one of `writer`'s own letters (writer: an id such as child-07), kept for
        their style only (never in the general model); from 3 of them the learner adapts
        every model to the writer and `synthesize(..., writer=...)` draws in their style."""
        try:
            demo = Demonstration(
                char=char,
                strokes=strokes_of(strokes),
                writer=writer,
                source=source,
                session=session,
                note=note,
                time_ns=time.time_ns(),
                request_id=new_request_id(),
                adapt=adapt,
            )
        except (ValueError, TypeError) as exc:
            raise RequestError("invalid", f"bad demonstration: {exc}") from None
        return self.send_demo(demo, timeout)

    def send_demo(self, demo: Demonstration, timeout: float | None = None) -> DemoAck:
        """Send `demo` once (a request id is added if it has none; sending the same one
        again gets the first ack and stores nothing new)."""
        if not demo.request_id:
            demo = demo.model_copy(update={"request_id": new_request_id()})
        if self.settings.demo_key is not None and demo.signature is None:
            demo = self.sign_demo(demo)
        return self.call(keys.demo(demo.char), demo, DemoAck, timeout, resend=False)

    def sign_demo(self, demo: Demonstration) -> Demonstration:
        """`demo` signed with this client's source key (`Settings.demo_key`; SigningKeyError
        naming the file when it cannot be read)."""
        if self._demo_signer is None:
            if self.settings.demo_key is None:
                raise RequestError("invalid", "no source key: set QUILL_DEMO_KEY")
            self._demo_signer = Signer.load(self.settings.demo_key)
        signer = self._demo_signer
        signature = DemoSignature(
            alg=ALGORITHM, key=signer.key_id, value=signer.sign(demo.signed_bytes())
        )
        return demo.model_copy(update={"signature": signature})

    # -- the arm --

    def cancel_write(self, request_id: str = "", timeout: float | None = None) -> CancelReply:
        """Cancel the write `request_id` (in progress or still to come), or with no id the
        write in progress; the write's result then has fault `cancelled`."""
        return self.call(
            keys.controller("cancel"), CancelRequest(request_id=request_id), CancelReply, timeout
        )

    # -- listings --

    def models(self, timeout: float | None = None) -> dict[str, ModelInfo]:
        """What the synthesizer holds, by character."""
        return self.call(SYNTH_MODELS_KEY, ModelsQuery(), ModelsReply, timeout).by_char()

    def learner_models(self, timeout: float | None = None) -> ModelsReply:
        """What the learner holds (with demonstration counts and pending retrains)."""
        return self.call(LEARNER_MODELS_KEY, ModelsQuery(), ModelsReply, timeout)

    def alive(self) -> set[str]:
        """Services whose liveliness token is visible."""
        return alive_services(self.session)

    def wait_for_models(self, chars: str | None = None, timeout: float = 30.0) -> dict:
        """Wait until the synthesizer holds a model of every char in `chars` (or of any)."""
        held: dict[str, ModelInfo] = {}

        def ready() -> bool:
            nonlocal held
            try:
                held = self.models(timeout=1.0)
            except RequestError:
                return False
            return bool(held) and all(c in held for c in chars or "")

        if not wait_until(ready, timeout, interval=0.1):
            want = f" of {chars!r}" if chars else ""
            raise RequestError(
                "no_model",
                f"the synthesizer holds no models{want} after {timeout:g} s "
                f"(has: {''.join(sorted(held)) or 'none'}); are the learner and synthesizer up?",
            )
        return held
