"""The study page in a real browser (Playwright, Debian's Chromium, headless): participants
answer every character with scripted choices, then `quill study analyze` on what was stored.

The scripted answers decide, per participant and position, whether to pick the robot's sample
(read from key.json, which the page never gets) and which confidence to give; the test then
computes the paper's statistics from that script by hand and compares them with the analysis.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from study_helpers import (
    CHROMIUM,
    HELD_OUT,
    TRAIN_WRITERS,
    serve_study,
)

pytestmark = pytest.mark.skipif(
    not Path(CHROMIUM).exists(), reason="Debian's chromium is not installed (.ci/run installs it)"
)

N = 20
# participant -> positions answered correctly, confidence per position, demographics
SCRIPT = {
    "p1": ({0, 5, 10, 15}, [1, 2, 3, 4, 5] * 4, {"age": "30", "gender": "female"}),
    "p2": ({1, 2, 3, 7, 11, 19}, [2, 2, 3, 2] * 5, {"age": "42", "handedness": "left"}),
    "p3": ({4}, [4, 5, 4, 4, 3] * 4, {}),
}


@pytest.fixture
def study(tmp_path, study_made):
    """A fresh copy of the made study (questionnaire and key), nobody has answered yet."""
    out = tmp_path / "study"
    shutil.copytree(study_made, out)
    return out


def _options(page) -> list[str]:
    return page.eval_on_selector_all("#options figure", "fs => fs.map(f => f.dataset.sampleId)")


RECTS = """(pick) => {
    const c = (el) => { const r = el.getBoundingClientRect();
                        return [r.x + r.width / 2, r.y + r.height / 2]; };
    const fig = document.querySelector(`figure[data-sample-id="${pick}"]`);
    return {canvas: c(fig.querySelector('canvas')), pick: c(fig.querySelector('.pick')),
            radios: [...document.querySelectorAll('input[name=confidence]')].map(c),
            next: c(document.querySelector('#next'))};
}"""


def _answer(page, pick: str, confidence: int) -> None:
    """Real pointer input at the elements' places: onto the sample (plays it), then clicks
    on its pick button, a confidence and Next (mouse events without Playwright's
    per-action waits, which cost ~0.1 s each on a loaded machine)."""
    at = page.evaluate(RECTS, pick)
    page.mouse.move(*at["canvas"])
    page.mouse.click(*at["pick"])
    page.mouse.click(*at["radios"][confidence - 1])
    page.mouse.click(*at["next"])


def _wait_position(page, position: int) -> None:
    from playwright.sync_api import expect

    if position < N:
        expect(page.locator("#position")).to_have_text(str(position + 1))
    else:
        expect(page.locator("#done")).to_be_visible()


def _post(page, path: str, body: dict) -> dict:
    return page.evaluate(
        """async ([path, body]) => {
            const r = await fetch(path, {method: 'POST', body: JSON.stringify(body),
                                         headers: {'Content-Type': 'application/json'}});
            return {status: r.status, body: await r.json()};
        }""",
        [path, body],
    )


def test_full_study_in_the_browser_then_analyze(study, chromium, capsys):
    from playwright.sync_api import expect
    from quill.cli import main

    key = json.loads((study / "key.json").read_text())
    synthetic = {it["item_id"]: it["synthetic"] for it in key["items"]}
    char_of = {it["item_id"]: it["char"] for it in key["items"]}
    assert key["held_out_check"] == "fingerprint" and key["held_out_writers"] == HELD_OUT
    for it in key["items"]:  # a writer whose letters of a character all fail preparation is absent
        assert set(it["trained_writers"]) <= set(TRAIN_WRITERS), it["trained_writers"]
        assert len(it["trained_writers"]) >= 5 and {r["writer"] for r in it["real"]} <= set(
            HELD_OUT
        )
    record: dict[str, list[tuple[str, bool, int]]] = {}  # pid -> (item, correct, confidence)
    orders: dict[str, list[str]] = {}
    with serve_study(study) as url:
        for name, (right, confs, demo) in SCRIPT.items():
            ctx = chromium.new_context(viewport={"width": 1200, "height": 800})
            page = ctx.new_page()
            page.goto(url)
            expect(page.locator("#intro")).to_be_visible()
            for field, value in demo.items():
                sel = f"[name={field}]"
                if field == "age":
                    page.fill(sel, value)
                else:
                    page.select_option(sel, value)
            page.click("#start")
            expect(page.locator("#item")).to_be_visible()
            pid = page.evaluate("localStorage.getItem('quill-study-participant')")
            rows = record.setdefault(pid, [])
            for pos in range(N):
                item = page.locator("#item").get_attribute("data-item-id")
                options = _options(page)
                assert len(options) == 5 and synthetic[item] in options
                orders.setdefault(pid, []).append(item)
                correct = pos in right
                pick = (
                    synthetic[item] if correct else next(o for o in options if o != synthetic[item])
                )
                if name == "p1" and pos == 0:
                    _first_item_checks(page, options, pick)
                    page.locator(f'input[name=confidence][value="{confs[pos]}"]').check()
                    page.locator("#next").click()
                    _wait_position(page, 1)
                    _no_going_back(page, url, pid, item, orders)
                else:
                    _answer(page, pick, confs[pos])
                    _wait_position(page, pos + 1)
                rows.append((item, correct, confs[pos]))
            ctx.close()
        _no_key_served(url)
    # every participant got their own order of characters
    assert len({tuple(o) for o in orders.values()}) == len(orders) == 3

    lines = (study / "responses.jsonl").read_text().splitlines()
    assert len(lines) == 3 * N
    stored = [json.loads(x) for x in lines]
    assert all(r["schema"] == "quill.study.StudyResponse" for r in stored)
    assert [r["position"] for r in stored] == list(range(N)) * 3
    first = stored[0]  # p1's first item: its first sample was played twice
    assert first["plays"][0] == 2 and first["elapsed_ms"] > 0
    assert all(r["plays"][r["options"].index(r["chosen"])] >= 1 for r in stored[1:])

    capsys.readouterr()
    assert main(["study", "analyze", str(study), "--json"]) == 0
    got = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    _check_analysis(got, record, char_of)
    html = (study / "report.html").read_text()
    assert "data:image/png;base64," in html and "Per character" in html


def _no_key_served(url: str) -> None:
    """The answer key is under none of the page's routes."""
    import urllib.error
    import urllib.request

    for path in ("key.json", "static/key.json", "static/..%2Fkey.json", "api/key.json"):
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(url + path, timeout=5)
        assert err.value.code == 404, path


WATCH = """(c) => { window.__frames = [];
    new MutationObserver(() => window.__frames.push([Number(c.dataset.tau),
                                                     Number(c.dataset.progress)]))
      .observe(c, {attributes: true, attributeFilter: ['data-progress']}); }"""


def _first_item_checks(page, options: list[str], pick: str) -> None:
    """Hover plays the motion in real time, leaving stops it, hovering again replays it;
    Next stays disabled until both a sample and a confidence are chosen."""
    from playwright.sync_api import expect

    next_button = page.locator("#next")
    expect(next_button).to_be_disabled()
    canvas = page.locator(f'figure[data-sample-id="{options[0]}"] canvas')
    expect(canvas).to_have_attribute("data-state", "idle")
    canvas.evaluate(WATCH)
    canvas.hover()
    expect(canvas).to_have_attribute("data-state", "done", timeout=15_000)
    played_ms = float(canvas.get_attribute("data-played-ms"))
    frames = page.evaluate("window.__frames")
    strokes = page.evaluate(
        """async (sid) => { const r = await fetch('api/questionnaire'); const q = await r.json();
            for (const it of q.items) for (const o of it.options)
              if (o.sample_id === sid) return o.strokes; }""",
        options[0],
    )
    end = max(s["t"][-1] for s in strokes)
    n_points = sum(len(s["t"]) for s in strokes)
    assert int(canvas.get_attribute("data-progress")) == n_points
    assert end * 1000 <= played_ms <= end * 1000 + 400, (played_ms, end)
    # drawn frame by frame in real time: at tau, exactly the samples stamped t <= tau
    t = np.sort(np.concatenate([s["t"] for s in strokes]))
    assert len(frames) >= 5 and frames[-1][1] == n_points
    for tau, drawn in frames:
        lo, hi = np.searchsorted(t, [tau - 1e-3, tau + 1e-3], side="right")
        assert lo <= drawn <= hi, (tau, drawn, lo, hi)
    assert any(0 < drawn < n_points for _, drawn in frames)
    page.mouse.move(1, 1)
    expect(canvas).to_have_attribute("data-state", "idle")
    assert canvas.get_attribute("data-progress") == "0"
    canvas.hover()
    expect(canvas).to_have_attribute("data-plays", "2")
    page.locator(f'figure[data-sample-id="{pick}"] .pick').click()
    expect(next_button).to_be_disabled()  # a pick alone is not an answer


def _no_going_back(page, url: str, pid: str, first_item: str, orders) -> None:
    """After the first answer: a reload resumes at the second item with the same id and
    order; re-answering the first or skipping the second is refused."""
    from playwright.sync_api import expect

    second = page.locator("#item").get_attribute("data-item-id")
    options = _options(page)
    page.reload()
    expect(page.locator("#position")).to_have_text("2")
    assert page.evaluate("localStorage.getItem('quill-study-participant')") == pid
    assert page.locator("#item").get_attribute("data-item-id") == second
    assert _options(page) == options
    session = page.evaluate("async (p) => (await fetch('api/session/' + p)).json()", pid)
    assert session["answered"] == 1 and session["items"][0]["item_id"] == first_item
    assert "writer" not in json.dumps(session) and "synthetic" not in json.dumps(session)
    again = {
        "participant": pid,
        "item_id": first_item,
        "chosen": session["items"][0]["options"][0]["sample_id"],
        "confidence": 5,
        "options": [o["sample_id"] for o in session["items"][0]["options"]],
        "plays": [0] * 5,
        "elapsed_ms": 10,
    }
    res = _post(page, "api/responses", again)
    assert (res["status"], res["body"]["error"]) == (409, "answered")
    third = session["items"][2]
    skip = {
        **again,
        "item_id": third["item_id"],
        "chosen": third["options"][0]["sample_id"],
        "options": [o["sample_id"] for o in third["options"]],
    }
    res = _post(page, "api/responses", skip)
    assert (res["status"], res["body"]["error"]) == (409, "not_next")


def _check_analysis(got: dict, record: dict, char_of: dict) -> None:
    """The analysis against the paper's formulas applied by hand to the scripted answers."""
    complete = record
    assert got["n_participants"] == 3 and got["n_incomplete"] == 0
    acc = np.array([sum(c for _, c, _ in rows) / N for rows in complete.values()])
    conf = np.array([np.mean([k for _, _, k in rows]) for rows in complete.values()])
    assert sorted(acc) == sorted([1 / N, 4 / N, 6 / N])
    n, m, sd = 3, acc.mean(), acc.std(ddof=1)
    se = sd / math.sqrt(n)
    a = got["accuracy"]
    assert a["mean"] == pytest.approx(m) and a["sd"] == pytest.approx(sd)
    assert a["pooled_correct"] == 11 and a["pooled_trials"] == 3 * N
    t975 = {2: 4.302652729911275}[n - 1]
    assert a["ci95"]["low"] == pytest.approx(m - t975 * se)
    assert a["ci95"]["high"] == pytest.approx(m + t975 * se)
    t = got["tost"]
    assert t["delta"] == 0.089
    assert t["stat_upper"] == pytest.approx((0.2 + 0.089 - m) / se)
    assert t["stat_lower"] == pytest.approx((m - (0.2 - 0.089)) / se)
    cm, csd = conf.mean(), conf.std(ddof=1)
    assert got["confidence"]["mean"] == pytest.approx(cm)
    assert got["confidence"]["t"] == pytest.approx((cm - 3) / (csd / math.sqrt(n)))
    r = np.corrcoef(acc, conf)[0, 1]
    assert got["correlation"]["r"] == pytest.approx(r)
    right = [k for rows in complete.values() for _, c, k in rows if c]
    assert got["correct_confidence"]["mean"] == pytest.approx(np.mean(right))
    per = {c["item_id"]: c for c in got["per_char"]}
    for item, char in char_of.items():
        hits = [c for rows in complete.values() for i, c, _ in rows if i == item]
        assert per[item]["char"] == char and per[item]["n"] == 3
        assert per[item]["correct"] == sum(hits)
    demo = got["demographics"]
    assert demo["n_age"] == 2 and demo["age_mean"] == pytest.approx(36.0)
    assert demo["gender"] == {"female": 1} and demo["handedness"] == {"left": 1}
