"""The gateway's web side in-process (no services): the token on every route, recording names."""

from __future__ import annotations

import pytest
from starlette.testclient import TestClient
from starlette.websockets import WebSocketDisconnect


class _NoBridge:
    """Routes that need no Zenoh never touch the bridge."""

    def publish(self, key: str, payload: bytes) -> None:  # the study page's answers
        raise AssertionError("nothing here publishes")


@pytest.fixture
def app(tmp_path):
    from quill_services.tablet.app import build_app
    from quill_services.tablet.options import TabletOptions

    (tmp_path / "rec").mkdir()
    (tmp_path / "rec" / "broken.mcap").write_bytes(b"\x89MCAP0\r\nnot really")
    return build_app(_NoBridge(), TabletOptions(token="s3cret", recordings=tmp_path / "rec"))


def test_every_route_but_static_needs_the_token(app):
    with TestClient(app) as http:
        assert http.get("/").status_code == 401
        assert "token" in http.get("/").text
        assert http.get("/static/tutor.js").status_code == 200  # static code is public
        assert http.get("/api/recordings").status_code == 401
        assert (
            http.get("/api/recordings", headers={"Authorization": "Bearer nope"}).status_code == 401
        )
        ok = http.get("/api/recordings", headers={"Authorization": "Bearer s3cret"})
        assert ok.status_code == 200 and ok.json()["recordings"][0]["name"] == "broken.mcap"
        assert ok.json()["recordings"][0]["problem"]  # listed, with what is wrong with it
        page = http.get("/?token=s3cret")
        assert page.status_code == 200 and "quill tutor" in page.text
        assert http.get("/replay").status_code == 200  # the cookie set by ?token= is enough
    with (
        TestClient(app) as http,
        pytest.raises(WebSocketDisconnect) as closed,
        http.websocket_connect("/ws") as ws,
    ):
        ws.receive_text()
    assert closed.value.code == 4401


def test_a_recording_is_named_never_a_path(app):
    with TestClient(app) as http:
        auth = {"Authorization": "Bearer s3cret"}
        assert http.get("/api/recordings/..%2F..%2Fetc%2Fpasswd", headers=auth).status_code == 404
        for name in ("..hidden.mcap", "x.txt", "missing.mcap"):
            res = http.get(f"/api/recordings/{name}", headers=auth)
            assert res.status_code == 404 and res.json()["code"] == "bad_recording", name
        res = http.get("/api/recordings/broken.mcap", headers=auth)
        assert res.status_code == 404 and "quill recordings repair" in res.json()["error"]
