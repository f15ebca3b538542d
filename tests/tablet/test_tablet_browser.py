"""The tutor and replay pages in headless Chromium against the five real services."""

from __future__ import annotations

from pathlib import Path

from quill.bench.tablet import ask, draw_letter, wait_written

SCRIBBLE = """n => {
  const c = document.getElementById('child');
  const r = c.getBoundingClientRect();
  const ev = (type, i) => new PointerEvent(type, {pointerId: 7, pointerType: 'pen', pressure: 0.5,
    clientX: r.left + 10 + (i * 7) % 400, clientY: r.top + 10 + (i * 13) % 300, bubbles: true});
  c.dispatchEvent(ev('pointerdown', 0));
  for (let i = 1; i < n; i++) c.dispatchEvent(ev('pointermove', i));
  c.dispatchEvent(ev('pointerup', n));
  return tablet.strokes.reduce((a, s) => a + s.x_px.length, 0);
}"""


STROKES = """k => {
  const c = document.getElementById('child');
  const r = c.getBoundingClientRect();
  let t = 0;
  for (let s = 0; s < k; s++) {
    const ev = (type, i) => new PointerEvent(type, {pointerId: 9, pointerType: 'touch',
      pressure: 0.4, clientX: r.left + 40 + 60 * s + 4 * i, clientY: r.top + 100 + 9 * i,
      bubbles: true});
    c.dispatchEvent(ev('pointerdown', 0));
    for (let i = 1; i < 12; i++) c.dispatchEvent(ev('pointermove', i));
    c.dispatchEvent(ev('pointerup', 12));
  }
  return tablet.strokes.length;
}"""


def _learner_a(stack):
    with stack.client() as client:
        info = client.learner_models().by_char()["a"]
    return info.version, info.n_demos


def test_tutor_asks_a_deformed_letter_sees_ink_and_a_correction_makes_a_new_version(
    stack, page, artifacts
):
    rid = ask(page, "a", {"slant": 0.6}, seed=5)
    written = wait_written(page, rid)
    assert written is not None and written["ok"], page.evaluate("tablet.metrics.errors")
    letter = page.evaluate(f"tablet.letters.get({rid!r}).letter")
    assert letter["deform"] == [{"kind": "slant", "amount": 0.6, "target": None, "index": None}]
    drawn = page.evaluate(f"tablet.metrics.inkPoints[{rid!r}]")
    assert drawn == written["ink_points"] > 50  # every ink point the arm laid reached the page
    assert page.evaluate(f"tablet.metrics.firstInkAt[{rid!r}] > tablet.metrics.askedAt[{rid!r}]")
    # the ink is on the robot's canvas: some pixels are not blank
    inked = page.evaluate(
        "(() => { const d = document.getElementById('robot').getContext('2d')"
        ".getImageData(0, 0, 480, 360).data; let n = 0;"
        " for (let i = 3; i < d.length; i += 4) n += d[i] > 0; return n; })()"
    )
    assert inked > 200
    version, n_demos = _learner_a(stack)
    draw_letter(page, letter["trajectory"]["strokes"])
    sent = page.evaluate("tablet.strokes")
    assert len(sent) == len(letter["trajectory"]["strokes"])
    assert {s["pointer_type"] for s in sent} == {"mouse"} and all(
        len(s["t_ms"]) == len(s["x_px"]) == len(s["pressure"]) > 20 for s in sent
    )
    page.click("#send")
    page.wait_for_function("Object.keys(tablet.metrics.answers).length === 1", timeout=20_000)
    answer = next(iter(page.evaluate("tablet.metrics.answers").values()))
    assert answer["accepted"] and answer["status"] == "accepted", answer
    assert answer["current_version"] == version and answer["n_demos"] == n_demos + 1
    page.wait_for_function(f"tablet.versions['a'] > {version}", timeout=60_000)
    assert page.inner_text("#version") == f"a v{version + 1}"
    assert "accepted" in page.inner_text("#answer")
    rows = page.inner_text("#session")
    assert "slant 0.6" in rows and f"v{version + 1}" in rows and "accepted" in rows
    assert _learner_a(stack) == (version + 1, n_demos + 1)
    page.screenshot(path=str(artifacts / "tablet-tutor.png"), full_page=True)


def test_bad_input_from_the_page_gets_a_clear_message_and_changes_nothing(stack, page):
    before = _learner_a(stack)
    page.click("#clear")
    page.click("#send")  # an empty drawing
    assert "draw the letter" in page.inner_text("#message")
    assert page.evaluate("Object.keys(tablet.metrics.answers).length") == 0

    assert page.evaluate(SCRIBBLE, 100_000) == 100_001  # a 100,000-point scribble
    page.click("#send")
    page.wait_for_function("tablet.metrics.errors.length === 1", timeout=30_000)
    error = page.evaluate("tablet.metrics.errors[0]")
    assert error["code"] == "too_large", error
    message = page.inner_text("#message")
    assert "nothing sent" in message and "20000" in message and len(message.splitlines()) == 1

    page.click("#clear")  # five strokes where the learner's 'a' has fewer: the learner refuses
    page.fill("#char", "a")
    assert page.evaluate(STROKES, 5) == 5
    page.click("#send")
    page.wait_for_function("Object.keys(tablet.metrics.answers).length === 1", timeout=20_000)
    answer = page.inner_text("#answer")
    assert answer.startswith("Learner refused it (invalid)") and "strokes" in answer, answer

    page.click("#clear")
    page.fill("#char", "b")
    page.set_checked("#write", False)
    rid = page.evaluate(  # the socket closes while the request is in flight
        "(() => { document.getElementById('ask').click(); tablet.gateway.socket.close();"
        " return tablet.current; })()"
    )
    page.wait_for_function("document.getElementById('message').textContent.includes('lost')")
    assert "1 request(s) in flight got no answer" in page.inner_text("#message")
    page.wait_for_function("tablet.gateway.ready", timeout=10_000)
    assert page.evaluate(f"tablet.letters.get({rid!r}).letter") is None
    again = ask(page, "b", seed=2, write=False)  # the gateway serves on
    assert again != rid, page.inner_text("#message")
    page.wait_for_function(
        f"tablet.letters.get({again!r}).letter !== null || tablet.metrics.errors.length > 1",
        timeout=30_000,
    )
    assert page.evaluate("tablet.metrics.errors.length") == 1, page.evaluate(
        "tablet.metrics.errors"
    )
    assert page.evaluate(f"tablet.letters.get({again!r}).letter.char") == "b"
    assert _learner_a(stack) == before
    assert not stack.exited()


def test_replay_page_plays_a_recording_made_here_in_real_time(stack, page, chromium, artifacts):
    stack.recorder("rotate")
    written = wait_written(page, ask(page, "b", seed=11))
    assert written is not None and written["ok"], page.evaluate("tablet.metrics.errors")
    status = stack.recorder("rotate")
    name = Path(status.files[-1] if status.files else status.path).name
    listed = {r["name"]: r for r in stack.get_json("/api/recordings")["recordings"]}
    assert name in listed and listed[name]["messages"] > 100

    replay = chromium.new_page(viewport={"width": 1200, "height": 800})
    replay.goto(stack.url + "/replay")
    replay.wait_for_selector(f"#files option[value='{name}']")
    replay.select_option("#files", name)
    replay.wait_for_function(f"document.body.dataset.loaded === {name!r}")
    letters = replay.evaluate("replay.letters")
    assert len(letters) == 1
    (first_last,) = letters.values()
    recorded = first_last["last"] - first_last["first"]
    replay.evaluate(f"replay.seek({max(0.0, first_last['first'] - 0.1)})")
    replay.select_option("#speed", "2")
    replay.click("#play")
    replay.wait_for_function("document.body.dataset.finished === '1'", timeout=60_000)
    stats = replay.evaluate("replay.stats")
    (one,) = stats["letters"]
    assert abs(one["recorded_s"] - recorded) < 1e-9
    # played in real time (not as fast as possible), as long as the robot took to write it
    assert one["robot_s"] > 0.3 and one["recorded_error_share"] <= 0.05, one
    assert one["error_share"] <= 0.06, one
    played = (stats["duration_s"] - max(0.0, first_last["first"] - 0.1)) / 2  # at speed 2
    assert stats["speed"] == 2 and abs(stats["wall_s"] - played) <= 0.03 * played + 0.05, stats
    assert "written b: ok" in replay.inner_text("#events")
    replay.screenshot(path=str(artifacts / "tablet-replay.png"), full_page=True)
    replay.close()
