"""The gateway's web side: a Starlette app serving the pages, `/ws` and the recordings API.

- `/` the tutor page, `/replay` the replay page, `/static/...` their ES modules and CSS (no
  build step), `/study` the study page (quill_services.tablet.study) when it is there;
- `/ws`: the WebSocket of quill.messages.tablet (one JSON message per text frame);
- `/api/recordings` the MCAP files of the recordings folder, `/api/recordings/NAME` one of
  them as messages in log-time order (quill_services.tablet.recordings);
- `/api/health`: `{"ok": true}`.
With a token configured every route but `/static` needs it: `?token=`, a `quill_token` cookie
(set when a page is opened with `?token=`) or `Authorization: Bearer`.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import logging
from pathlib import Path

from quill.errors import QuillError
from quill.messages.base import MessageError
from quill.messages.tablet import TabletError
from starlette.applications import Starlette
from starlette.requests import HTTPConnection, Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from quill_services.tablet.bridge import HANDLERS, Bridge, Connection
from quill_services.tablet.options import TabletOptions
from quill_services.tablet.recordings import RecordingError, list_recordings, read_recording
from quill_services.tablet.study import study_routes

STATIC = Path(__file__).parent / "static"
MAX_FRAME_BYTES = 8 * 1024 * 1024
log = logging.getLogger("quill.tablet")


def _token_ok(conn: HTTPConnection, token: str | None) -> bool:
    if not token:
        return True
    given = conn.query_params.get("token") or conn.cookies.get("quill_token") or ""
    auth = conn.headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        given = given or auth[7:].strip()
    return hmac.compare_digest(given.encode(), token.encode())


def build_app(bridge: Bridge, options: TabletOptions) -> Starlette:
    """The app; `bridge` must be open (the caller owns its lifetime)."""
    token = options.token

    def page(name: str):
        async def endpoint(request: Request) -> Response:
            if not _token_ok(request, token):
                return Response("a token is required: open the page with ?token=...", 401)
            response = FileResponse(STATIC / name, headers={"Cache-Control": "no-store"})
            if token and request.query_params.get("token"):
                response.set_cookie(
                    "quill_token",
                    token,
                    httponly=True,
                    samesite="strict",
                    secure=bool(options.cert),
                )
            return response

        return endpoint

    async def health(_request: Request) -> Response:
        return JSONResponse({"ok": True})

    async def recordings(request: Request) -> Response:
        if not _token_ok(request, token):
            return JSONResponse({"error": "token required"}, 401)
        folder = options.recordings or Path("recordings")
        rows = await asyncio.to_thread(list_recordings, folder)
        return JSONResponse({"folder": str(folder), "recordings": rows})

    async def recording(request: Request) -> Response:
        if not _token_ok(request, token):
            return JSONResponse({"error": "token required"}, 401)
        folder = options.recordings or Path("recordings")
        try:
            doc = await asyncio.to_thread(read_recording, folder, request.path_params["name"])
        except RecordingError as exc:
            return JSONResponse({"error": exc.message, "code": exc.code}, 404)
        return Response(json.dumps(doc, separators=(",", ":")), media_type="application/json")

    async def ws(socket: WebSocket) -> None:
        if not _token_ok(socket, token):
            await socket.close(code=4401, reason="token required")
            return
        await socket.accept()
        conn = Connection(asyncio.get_running_loop())
        bridge.connect(conn)
        sender = asyncio.create_task(_send_loop(socket, conn))
        tasks: set[asyncio.Task] = set()
        try:
            conn.push(await asyncio.to_thread(bridge.hello, conn))
            while True:
                text = await socket.receive_text()
                task = asyncio.create_task(_handle(bridge, conn, text))
                tasks.add(task)
                task.add_done_callback(tasks.discard)
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            bridge.disconnect(conn)
            conn.queue.put_nowait(None)
            with contextlib.suppress(Exception):
                await sender

    async def no_icon(_request: Request) -> Response:
        return Response(status_code=204)

    routes = [
        Route("/", page("tutor.html")),
        Route("/favicon.ico", no_icon),
        Route("/replay", page("replay.html")),
        Route("/api/health", health),
        Route("/api/recordings", recordings),
        Route("/api/recordings/{name}", recording),
        WebSocketRoute("/ws", ws),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ]
    try:
        study = study_routes(options.study_dir or Path("study"), bridge.publish)
    except (OSError, ValueError, QuillError) as exc:  # a study folder it cannot serve: no /study
        log.warning("study page not mounted: %s", exc)
        study = []
    if study:
        routes.append(Mount("/study", routes=study))
    return Starlette(routes=routes)


async def _send_loop(socket: WebSocket, conn: Connection) -> None:
    while True:
        text = await conn.queue.get()
        if text is None:
            if conn.overflowed:
                with contextlib.suppress(Exception):
                    await socket.close(code=1013, reason="client too slow: messages dropped")
            return
        try:
            await socket.send_text(text)
        except Exception:  # noqa: BLE001 - the client left; its messages are dropped
            conn.close()
            return


async def _handle(bridge: Bridge, conn: Connection, text: str) -> None:
    """Decode one client message and run its handler in a worker thread."""
    rid = ""
    try:
        head = json.loads(text)
        if not isinstance(head, dict):
            raise ValueError("not an object")
        rid = str(head.get("request_id", ""))[:64]
        name = head.get("schema")
    except ValueError:
        conn.push(TabletError(code="bad_json", message="a message must be one JSON object"))
        return
    handler = HANDLERS.get(name) if isinstance(name, str) else None
    if handler is None:
        known = ", ".join(HANDLERS)
        conn.push(
            TabletError(
                request_id=rid,
                code="unknown_message",
                message=f"unknown message schema {name!r}; send one of {known}",
            )
        )
        return
    model, run = handler
    try:
        message = model.from_json(text)
    except MessageError as exc:
        what = "correction refused, nothing sent" if "Correction" in model.SCHEMA else "refused"
        conn.push(TabletError(request_id=rid, code=exc.code, message=f"{what}: {exc}"[:4096]))
        return
    try:
        await asyncio.to_thread(run, bridge, conn, message)
    except Exception as exc:  # noqa: BLE001 - one request failed; the gateway goes on
        log.exception("request %s failed", rid)
        conn.push(TabletError(request_id=rid, code="internal", message=f"failed: {exc}"[:4096]))
