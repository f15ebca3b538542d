"""The study page and its JSON endpoints (`study_routes`), mounted by the gateway under `/study`.

Routes, relative to the mount:
- `GET /`: the page (static/study/index.html; its script and style under `/static/`);
- `GET /api/questionnaire`: the public questionnaire (`quill.messages.study.Questionnaire`);
- `GET /api/session/{participant}`: that participant's order and progress (`StudySession`);
- `POST /api/start`: a `StudyStart` (optional demographics), once per participant;
- `POST /api/responses`: a `StudyAnswer`; stored (fsynced JSON line) before the reply, which
  is the `StudyResponse`; then, given `publish`, put on `quill/study/response`.
Errors are `{"error": code, "message": one line}` with 400 (bad body), 404, 409 (out of
order, answered already) or 413 (body too large). The answer key (key.json) is never read.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Callable
from pathlib import Path

from quill import keys
from quill.messages.base import MessageError
from quill.messages.study import PARTICIPANT_PATTERN, StudyAnswer, StudyStart
from quill.study import ResponseStore, StudyError, load_questionnaire
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import BaseRoute, Mount, Route
from starlette.staticfiles import StaticFiles

__all__ = ["STATIC", "MAX_BODY_BYTES", "Publish", "study_routes"]

STATIC = Path(__file__).resolve().parent / "static" / "study"
MAX_BODY_BYTES = 64 * 1024  # an answer is ~300 bytes; demographics fewer
Publish = Callable[[str, bytes], None]

log = logging.getLogger("quill.tablet.study")

_NO_STORE = {"Cache-Control": "no-store"}  # progress changes with every answer
_STATUS = {"not_started": 409, "answered": 409, "not_next": 409, "finished": 409}


def _error(status: int, code: str, message: str) -> JSONResponse:
    return JSONResponse({"error": code, "message": message}, status_code=status)


async def _body(request: Request) -> bytes:
    """The request body, refused past MAX_BODY_BYTES without reading it all."""
    size = request.headers.get("content-length")
    if size is not None and size.isdigit() and int(size) > MAX_BODY_BYTES:
        raise StudyError(f"body of {size} bytes > {MAX_BODY_BYTES}", code="too_large")
    chunks, total = [], 0
    async for chunk in request.stream():
        total += len(chunk)
        if total > MAX_BODY_BYTES:
            raise StudyError(f"body over {MAX_BODY_BYTES} bytes", code="too_large")
        chunks.append(chunk)
    return b"".join(chunks)


def study_routes(study_dir: Path, publish: Publish | None = None) -> list[BaseRoute]:
    """The study page, its assets and its endpoints for the study in `study_dir` (made by
    `quill study make`); answers go to its responses.jsonl. `publish(key, payload)` (a zenoh
    session's `put` will do), when given, puts each stored answer on the bus (a failure there
    is logged: the file is the durable record)."""
    study_dir = Path(study_dir)
    questionnaire = load_questionnaire(study_dir)
    store = ResponseStore(study_dir, questionnaire)
    public = questionnaire.to_json()

    async def page(request: Request) -> Response:
        return FileResponse(STATIC / "index.html", headers=_NO_STORE)

    async def get_questionnaire(request: Request) -> Response:
        return Response(public, media_type="application/json")

    async def get_session(request: Request) -> Response:
        pid = request.path_params["participant"]
        if not re.fullmatch(PARTICIPANT_PATTERN, pid):
            return _error(400, "invalid", "participant ids are 8-64 letters, digits or '-'")
        session = await run_in_threadpool(store.session, pid)
        return Response(session.to_json(), media_type="application/json", headers=_NO_STORE)

    async def post_start(request: Request) -> Response:
        try:
            start = StudyStart.from_json(await _body(request))
        except StudyError as exc:
            return _error(413, exc.code, exc.message)
        except MessageError as exc:
            return _error(400, exc.code, exc.message)
        new = await run_in_threadpool(store.start, start)
        return JSONResponse({"participant": start.participant, "new": new})

    async def post_response(request: Request) -> Response:
        try:
            answer = StudyAnswer.from_json(await _body(request))
        except StudyError as exc:
            return _error(413, exc.code, exc.message)
        except MessageError as exc:
            return _error(400, exc.code, exc.message)
        try:
            stored = await run_in_threadpool(store.answer, answer)
        except StudyError as exc:
            return _error(_STATUS.get(exc.code, 400), exc.code, exc.message)
        payload = stored.to_json()
        if publish is not None:
            try:
                publish(keys.STUDY_RESPONSE, payload)
            except Exception as exc:  # the answer is stored; the bus is a copy
                log.warning("study answer stored but not published: %s", exc)
        return Response(payload, media_type="application/json")

    return [
        Route("/", page, methods=["GET"]),
        Route("/api/questionnaire", get_questionnaire, methods=["GET"]),
        Route("/api/session/{participant}", get_session, methods=["GET"]),
        Route("/api/start", post_start, methods=["POST"]),
        Route("/api/responses", post_response, methods=["POST"]),
        Mount("/static", app=StaticFiles(directory=STATIC), name="study-static"),
    ]
