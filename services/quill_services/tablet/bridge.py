"""The gateway's Zenoh side: synthesizer, controller and learner asked for each WebSocket client.

One `QuillClient` session per gateway. A `TabletAsk` becomes a synthesis request, then a write
request to the controller (its ink and pen state, published by the controller with the write's
request id, are routed to the asking client only); a `TabletCorrection` becomes a
`Demonstration` (pointer strokes in millimetres, provenance in `note`) sent once to the learner;
every new snapshot on `quill/model/*` is announced to every client. The gateway synthesizes,
writes and learns nothing itself. Blocking Zenoh calls run in worker threads; Zenoh callbacks
hand their messages to the client's asyncio queue (`Connection.push`).
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import zenoh
from pydantic import ValidationError
from quill import keys
from quill.client import QuillClient, RequestError, new_request_id
from quill.config import Settings
from quill.messages.base import Message, MessageError, error_code, errors_text
from quill.messages.controller import Placement, WriteRequest, WriteResult
from quill.messages.demo import Demonstration
from quill.messages.tablet import (
    TabletAnswer,
    TabletAsk,
    TabletCorrection,
    TabletError,
    TabletHello,
    TabletInk,
    TabletLetter,
    TabletModel,
    TabletPen,
    TabletWritten,
)
from quill.messages.trajectory import StrokeMsg
from quill.transport import declare_alive, declare_ready, request

log = logging.getLogger("quill.tablet")
SERVICE = "tablet"
ORIGIN_MM = (30.0, 30.0)  # where letters go on the sheet (lower left)
# how far from there the arm may put a letter so that it begins nearer to the pen, as a share
# of the letter's height: the page frames a letter with 0.35 of its size around it, so the
# ink stays in the frame. On UJI a, b letters 30 mm high (7.5 mm) the arm's first ink comes
# 11 ms sooner than at 5 mm and ~30 ms sooner than at none (quill bench tablet)
SLACK_SHARE = 0.25
WRITE_TIMEOUT_S = 120.0
INK_DRAIN_S = 2.0  # after a write's reply, wait this long at most for its last ink chunks
QUEUE_MAX = 100_000  # messages waiting for one slow client; beyond, it is disconnected


@dataclass
class Route:
    """Where the messages of one write go: a connection and the client's request id."""

    conn: Connection
    request_id: str
    ink_points: int = 0
    drained: threading.Event = field(default_factory=threading.Event)
    expected: int | None = None

    def count(self, n: int) -> None:
        self.ink_points += n
        if self.expected is not None and self.ink_points >= self.expected:
            self.drained.set()


class Connection:
    """One WebSocket client: an outgoing queue filled from any thread."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.id = uuid.uuid4().hex[:12]
        self.loop = loop
        self.queue: asyncio.Queue[str | None] = asyncio.Queue()
        self.closed = False
        self.overflowed = False

    def _put(self, text: str | None) -> None:
        if self.closed:
            return
        if self.queue.qsize() >= QUEUE_MAX:
            self.overflowed = True
            self.closed = True
            self.queue.put_nowait(None)
            return
        self.queue.put_nowait(text)

    def push(self, message: Message) -> None:
        """Queue `message` for the client (thread-safe; dropped once the client left)."""
        if not self.closed:
            try:
                self.loop.call_soon_threadsafe(self._put, message.to_json().decode())
            except RuntimeError:  # the event loop is gone: the gateway is stopping
                self.closed = True

    def close(self) -> None:
        self.closed = True


def demonstration_of(corr: TabletCorrection, source: str = "tablet") -> Demonstration:
    """The correction as a demonstration: mm, y up, seconds from its first event; the pointer
    types, point count, canvas and device go in `note` (its provenance)."""
    t0 = min(s.t_ms[0] for s in corr.strokes)
    height = corr.canvas_px[1] or max(max(s.y_px) for s in corr.strokes)
    strokes, kinds = [], []
    for s in corr.strokes:
        n = len(s.x_px)
        if (
            len(s.t_ms) != n
            or len(s.y_px) != n
            or (s.pressure is not None and len(s.pressure) != n)
        ):
            raise MessageError("invalid", "a stroke's t_ms, x_px, y_px, pressure differ in length")
        t = (np.maximum.accumulate(np.asarray(s.t_ms, float)) - t0) / 1000.0
        x = np.asarray(s.x_px, float) * corr.mm_per_px
        y = (height - np.asarray(s.y_px, float)) * corr.mm_per_px
        pressure = None if s.pressure is None else np.clip(s.pressure, 0.0, 1.0).tolist()
        strokes.append(StrokeMsg(t=t.tolist(), x=x.tolist(), y=y.tolist(), pressure=pressure))
        kinds.append(s.pointer_type or "unknown")
    points = sum(len(s.x) for s in strokes)
    note = (
        f"tablet correction; pointer={','.join(sorted(set(kinds)))}; points={points}; "
        f"canvas={corr.canvas_px[0]}x{corr.canvas_px[1]}px; mm_per_px={corr.mm_per_px:g}; "
        f"asked={corr.asked_request_id or '-'}; device={corr.device or '-'}"
    )[:512]
    return Demonstration(
        char=corr.char,
        strokes=strokes,
        writer=corr.writer,
        source=source,
        session=corr.session,
        note=note,
        time_ns=time.time_ns(),
        request_id=new_request_id(),
    )


class Bridge:
    """The Zenoh session and the routing of its messages to WebSocket clients (module doc)."""

    def __init__(self, settings: Settings, height_mm: float = 30.0) -> None:
        self.client = QuillClient(settings, timeout=15.0)
        self.height_mm = height_mm
        self.connections: set[Connection] = set()
        self.routes: dict[str, Route] = {}
        self._lock = threading.Lock()
        self._entities: list = []
        self._token: zenoh.LivelinessToken | None = None
        self._ready: zenoh.LivelinessToken | None = None

    # -- lifetime --

    def open(self) -> Bridge:
        self.client.open()
        session = self.client.session
        self._entities = [
            session.declare_subscriber(keys.controller("ink"), self._on_ink),
            session.declare_subscriber(keys.controller("pen"), self._on_pen),
            session.declare_subscriber(f"{keys.ROOT}/model/*", self._on_model),
        ]
        return self

    def publish(self, key: str, payload: bytes) -> None:
        """Put `payload` on `key` (the study page's stored answers go on the bus this way)."""
        self.client.session.put(key, payload)

    def ready(self) -> None:
        """Declare `quill/alive/tablet` and `quill/ready/tablet`: the pages are served now."""
        if self._token is None:
            self._token = declare_alive(self.client.session, SERVICE)
            self._ready = declare_ready(self.client.session, SERVICE)

    def close(self) -> None:
        for entity in self._entities:
            entity.undeclare()
        self._entities = []
        for token in (self._ready, self._token):
            if token is not None:
                token.undeclare()
        self._token = self._ready = None
        self.client.close()

    def connect(self, conn: Connection) -> None:
        with self._lock:
            self.connections.add(conn)

    def disconnect(self, conn: Connection) -> None:
        conn.close()
        with self._lock:
            self.connections.discard(conn)

    # -- zenoh callbacks (zenoh threads) --

    def _route(self, sample: zenoh.Sample) -> tuple[Route, dict] | None:
        try:
            obj = json.loads(sample.payload.to_bytes())
        except ValueError:
            return None
        route = self.routes.get(obj.get("request_id", "")) if isinstance(obj, dict) else None
        return (route, obj) if route is not None else None

    def _on_ink(self, sample: zenoh.Sample) -> None:
        found = self._route(sample)
        if found is None:
            return
        route, obj = found
        try:
            ink = TabletInk(
                request_id=route.request_id,
                stroke=obj["stroke"],
                t=obj["t"],
                x=obj["x"],
                y=obj["y"],
            )
        except (KeyError, ValidationError):
            return
        route.conn.push(ink)
        route.count(len(ink.x))

    def _on_pen(self, sample: zenoh.Sample) -> None:
        found = self._route(sample)
        if found is None:
            return
        route, obj = found
        try:
            pen = TabletPen(
                request_id=route.request_id,
                **{k: obj[k] for k in ("t", "x_mm", "y_mm", "z_mm", "force_n", "inking")},
            )
        except (KeyError, ValidationError):
            return
        route.conn.push(pen)

    def _on_model(self, sample: zenoh.Sample) -> None:
        try:
            obj = json.loads(sample.payload.to_bytes())
            model = TabletModel(
                char=obj["char"],
                version=obj["version"],
                hash=obj["hash"],
                n_train=obj.get("n_train", 0),
            )
        except (ValueError, KeyError, TypeError, ValidationError):
            return
        with self._lock:
            conns = list(self.connections)
        for conn in conns:
            conn.push(model)

    # -- requests (worker threads) --

    def hello(self, conn: Connection) -> TabletHello:
        try:
            models = sorted(self.client.models(timeout=1.5).values(), key=lambda m: m.char)
        except RequestError:
            models = []
        return TabletHello(connection=conn.id, models=models, alive=sorted(self.client.alive()))

    def ask(self, conn: Connection, ask: TabletAsk) -> None:
        """Synthesize, then have the arm write; every outcome is pushed to `conn`."""
        rid = ask.request_id
        try:
            reply = self.client.synth(
                ask.char, deform=ask.deform, seed=ask.seed, height_mm=ask.height_mm
            )
        except RequestError as exc:
            conn.push(TabletError(request_id=rid, code=exc.code, message=str(exc)[:4096]))
            return
        traj = reply.trajectories[0]
        conn.push(
            TabletLetter(
                request_id=rid,
                char=ask.char,
                model_version=reply.model_version,
                model_hash=reply.model_hash,
                seed=reply.seed,
                deform=reply.deform,
                trajectory=traj,
                origin_mm=ORIGIN_MM,
                height_mm=ask.height_mm,
                compute_ms=reply.compute_ms,
                writing=ask.write,
            )
        )
        if ask.write:
            self.write(conn, rid, traj, SLACK_SHARE * ask.height_mm)

    def write(self, conn: Connection, rid: str, traj, slack_mm: float = 0.0) -> None:
        write_id = new_request_id()
        route = Route(conn, rid)
        self.routes[write_id] = route
        req = WriteRequest(
            request_id=write_id,
            trajectory=traj,
            placement=Placement(x_mm=ORIGIN_MM[0], y_mm=ORIGIN_MM[1], slack_mm=slack_mm),
        )
        try:
            result = request(
                self.client.session,
                keys.controller("write"),
                req,
                WriteResult,
                WRITE_TIMEOUT_S,
                resend=False,
            )
        except RequestError as exc:
            self.routes.pop(write_id, None)
            message = str(exc)
            if exc.code == "no_service":
                message = f"the arm is not available (is the controller running?): {exc}"
            conn.push(TabletError(request_id=rid, code=exc.code, message=message[:4096]))
            return
        expected = sum(len(s.x) for s in result.ink)
        route.expected = expected
        if route.ink_points < expected:
            route.drained.wait(INK_DRAIN_S)
        self.routes.pop(write_id, None)
        conn.push(
            TabletWritten(
                request_id=rid,
                char=result.char or traj.char,
                ok=result.ok,
                fault=result.fault,
                fault_detail=result.fault_detail[:4096],
                ink_points=expected,
                ink_rms_mm=result.ink_rms_mm,
                force_in_band_share=result.force_in_band_share,
                duration_s=result.duration_s,
                wall_s=result.wall_s,
            )
        )

    def correct(self, conn: Connection, corr: TabletCorrection) -> None:
        rid = corr.request_id
        try:
            demo = demonstration_of(corr)
        except ValidationError as exc:
            conn.push(
                TabletError(
                    request_id=rid,
                    code=error_code(exc),
                    message=f"correction refused, nothing sent: {errors_text(exc)}"[:4096],
                )
            )
            return
        except MessageError as exc:
            conn.push(TabletError(request_id=rid, code=exc.code, message=str(exc)))
            return
        points = sum(len(s.x) for s in demo.strokes)
        try:
            ack = self.client.send_demo(demo, timeout=15.0)
        except RequestError as exc:
            conn.push(
                TabletAnswer(
                    request_id=rid,
                    char=corr.char,
                    accepted=False,
                    status="refused",
                    code=exc.code,
                    reason=str(exc)[:4096],
                    n_points=points,
                )
            )
            return
        conn.push(
            TabletAnswer(
                request_id=rid,
                char=ack.char,
                accepted=True,
                status=ack.status,
                demo_id=ack.demo_id,
                n_demos=ack.n_demos,
                current_version=ack.current_version,
                retrain_queued=ack.retrain_queued,
                n_points=points,
            )
        )


HANDLERS: dict[str, tuple[type[Message], Callable[[Bridge, Connection, Message], None]]] = {
    TabletAsk.SCHEMA: (TabletAsk, Bridge.ask),
    TabletCorrection.SCHEMA: (TabletCorrection, Bridge.correct),
}
