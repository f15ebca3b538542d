"""quill.study without a browser: the paper's numbers from its summary statistics, which
writers trained a model, the questionnaire, the answer protocol and its files, the analysis
against scipy, the study endpoints' answers to bad input, and the command line's errors."""

from __future__ import annotations

import itertools
import json
import math
import shutil
import urllib.error
import urllib.request

import numpy as np
import pytest
from quill.evaluation.tost import tost_t
from quill.study.analysis import PAPER, pearson_p, reproduce_paper, t_one_sample
from scipy import stats
from study_helpers import HELD_OUT, TRAIN_WRITERS, serve_study

# --- the paper's Section 5, from its own summary statistics ------------------------------


def test_paper_tost_reproduced_from_summary_statistics():
    """t1(67) = 6.04 and t2(67) = 11.03 with c = 0.2, delta = 0.089 as printed, n = 68,
    mean 0.226, SD 0.086: equivalent to chance, p < 0.01."""
    rep = reproduce_paper()
    assert round(rep.t1, 2) == PAPER.t1 == 6.04
    assert round(rep.t2, 2) == PAPER.t2 == 11.03
    assert rep.tost_p < 0.01
    assert round(rep.delta_exact, 3) == PAPER.delta == 0.089
    # the unrounded margin (0.0894) gives 6.08 / 11.07: the paper used 0.089
    exact = tost_t(0.226, 0.086, 68, 0.2, rep.delta_exact)
    assert (round(exact.stat_upper, 2), round(exact.stat_lower, 2)) == (6.08, 11.07)


def test_paper_confidence_test_within_rounding():
    """H2: 2.71 +- 0.70 against 3 over 68 gives |t| = 3.42; the paper's 3.38 lies inside
    what the two-decimal summary allows (mean in [2.705, 2.715], SD in [0.695, 0.705])."""
    rep = reproduce_paper()
    assert rep.confidence.df == 67 and rep.confidence.t < 0 and rep.confidence.p < 0.01
    assert abs(rep.confidence.t) == pytest.approx(3.416, abs=1e-3)
    corners = [
        abs(t_one_sample(m, s, 68, 3.0).t)
        for m, s in itertools.product((2.705, 2.715), (0.695, 0.705))
    ]
    assert min(corners) <= PAPER.confidence_t <= max(corners)
    assert not min(corners) <= 3.0 <= max(corners)  # the envelope is narrow enough to mean it


def test_pearson_p_matches_scipy_and_the_papers_r_is_weak():
    rng = np.random.default_rng(0)
    x = rng.normal(size=68)
    y = 0.13 * x + rng.normal(size=68)
    r, p = stats.pearsonr(x, y)
    assert pearson_p(float(r), 68) == pytest.approx(p, rel=1e-9)
    assert reproduce_paper().rho_p == pytest.approx(0.306, abs=1e-3)  # r = 0.126: not significant


def test_t_one_sample_matches_scipy():
    x = np.array([2.0, 3.5, 2.5, 3.0, 1.5, 2.25])
    ref = stats.ttest_1samp(x, 3.0)
    got = t_one_sample(float(x.mean()), float(x.std(ddof=1)), len(x), 3.0)
    assert got.t == pytest.approx(ref.statistic) and got.p == pytest.approx(ref.pvalue)


# --- which writers trained a model --------------------------------------------------------


def test_trained_writers_found_from_the_fingerprint(uji_v1):
    from quill.preprocessing import prepare_all
    from quill.snapshot import data_fingerprint
    from quill.study import trained_writers

    items, _ = prepare_all([s for s in uji_v1.samples if s.char == "k"])
    assert len({p.writer for p in items}) == 9
    for chosen in ({"uji-w02", "uji-w05", "uji-w09"}, {"uji-w01"}, {p.writer for p in items}):
        fp = data_fingerprint([p.strokes for p in items if p.writer in chosen])
        assert trained_writers(fp, items) == chosen
    # too many writers to search (say, UNIPEN's donors): the likely sets are still checked
    rest = {p.writer for p in items} - set(HELD_OUT)
    fp = data_fingerprint([p.strokes for p in items if p.writer in rest])
    assert trained_writers(fp, items, max_writers=2) is None
    assert trained_writers(fp, items, max_writers=2, candidates=[{"uji-w01"}, rest]) == rest
    shuffled = data_fingerprint([p.strokes for p in reversed(items)])
    assert trained_writers(shuffled, items) is None
    assert trained_writers("0" * 64, items) is None


def test_make_uses_only_unseen_writers(study_made):
    from quill.study import load_key, load_questionnaire

    q, key = load_questionnaire(study_made), load_key(study_made)
    assert q.study_id == key.study_id and len(q.items) == 20 and key.held_out_check == "fingerprint"
    assert key.held_out_writers == HELD_OUT
    synth = key.synthetic_of()
    positions = []
    for item, k in zip(q.items, key.items, strict=True):
        assert item.item_id == k.item_id and len(item.options) == 5
        assert set(k.trained_writers) <= set(TRAIN_WRITERS)
        assert {r.writer for r in k.real} <= set(HELD_OUT) and len(k.real) == 4
        ids = [o.sample_id for o in item.options]
        positions.append(ids.index(synth[item.item_id]))
        # the robot's sample looks like the others in the file: 100 points a stroke, the
        # same rounding, time from 0
        for o in item.options:
            assert all(len(s.t) == 100 for s in o.strokes) and o.strokes[0].t[0] == 0.0
            assert all(round(v, 2) == v for s in o.strokes for v in s.x)
    assert len(set(positions)) >= 3  # not always in the same place
    text = (study_made / "questionnaire.json").read_text()
    assert "uji-w" not in text and "synthetic" not in text


def test_make_refuses_a_trained_writer_and_needs_held_out_for_foreign_data(
    study_model, uji_v1, tmp_path
):
    from quill import model_store
    from quill.study import StudyError, make

    models, _ = model_store.load_dir(study_model)
    with pytest.raises(StudyError, match="trained on uji-w01"):
        make(models, uji_v1.samples, held_out=["uji-w01", "uji-w08"])
    unseen = [s for s in uji_v1.samples if s.writer in HELD_OUT]  # not the training data
    with pytest.raises(StudyError, match="--held-out"):
        make(models, unseen)
    built = make(models, unseen, held_out=HELD_OUT, n_items=3, seed=1)
    assert built.key.held_out_check == "asserted" and len(built.questionnaire.items) == 3
    assert built.notes and "not checked" in built.notes[0]


# --- answering: the protocol and its files -------------------------------------------------


@pytest.fixture
def study(tmp_path, study_made):
    out = tmp_path / "study"
    shutil.copytree(study_made, out)
    return out


def _answer(store, pid: str, position: int, correct: bool, confidence: int, key):
    from quill.messages.study import StudyAnswer

    item = store.order(pid)[position]
    ids = [o.sample_id for o in item.options]
    synth = key.synthetic_of()[item.item_id]
    chosen = synth if correct else next(i for i in ids if i != synth)
    return StudyAnswer(
        participant=pid,
        item_id=item.item_id,
        chosen=chosen,
        confidence=confidence,
        options=ids,
        plays=[1, 0, 2, 0, 0],
        elapsed_ms=1234.0,
    )


def test_store_enforces_the_order_and_survives_a_restart(study):
    from quill.messages.study import StudyStart
    from quill.study import ResponseStore, StudyError, load_key, load_questionnaire
    from quill.study.store import RESPONSES_FILE, read_lines

    q, key = load_questionnaire(study), load_key(study)
    store = ResponseStore(study, q)
    pid = "participant-0001"
    first = _answer(store, pid, 0, True, 4, key)
    with pytest.raises(StudyError) as err:
        store.answer(first)
    assert err.value.code == "not_started"
    assert store.start(StudyStart(participant=pid)) and not store.start(StudyStart(participant=pid))
    with pytest.raises(StudyError) as err:
        store.answer(_answer(store, pid, 1, True, 4, key))
    assert err.value.code == "not_next"
    wrong_order = first.model_copy(update={"options": list(reversed(first.options))})
    with pytest.raises(StudyError) as err:
        store.answer(wrong_order)
    assert err.value.code == "bad_options"
    stored = store.answer(first)
    assert (stored.position, stored.char) == (0, store.order(pid)[0].char)
    with pytest.raises(StudyError) as err:
        store.answer(first)
    assert err.value.code == "answered"
    # a crash left half a line: it is skipped, and the next answer is not glued to it
    with open(study / RESPONSES_FILE, "ab") as fh:
        fh.write(b'{"schema": "quill.study.StudyResp')
    again = ResponseStore(study, q)
    assert again.session(pid).answered == 1 and again.session(pid).started
    again.answer(_answer(again, pid, 1, False, 2, key))
    good, bad = read_lines(study / RESPONSES_FILE, type(stored))
    assert [r.position for r in good] == [0, 1] and bad == 1
    assert again.order(pid) == store.order(pid)  # same participant, same order
    assert [i.item_id for i in again.order("participant-0002")] != [
        i.item_id for i in again.order(pid)
    ]


def test_analysis_against_scipy(study):
    from quill.messages.study import Demographics, StudyStart
    from quill.study import ResponseStore, load_key, load_questionnaire
    from quill.study.analysis import analyze

    q, key = load_questionnaire(study), load_key(study)
    store = ResponseStore(study, q)
    rng = np.random.default_rng(3)
    truth = {}
    for j in range(6):
        pid = f"participant-{j:04d}"
        store.start(StudyStart(participant=pid, demographics=Demographics(age=20 + 5 * j)))
        n = 20 if j < 5 else 7  # the last one stops early
        rows = []
        for pos in range(n):
            correct, conf = bool(rng.random() < 0.25), int(rng.integers(1, 6))
            store.answer(_answer(store, pid, pos, correct, conf, key))
            rows.append((correct, conf))
        truth[pid] = rows
    a = analyze(study)
    full = [r for r in truth.values() if len(r) == 20]
    acc = np.array([np.mean([c for c, _ in r]) for r in full])
    conf = np.array([np.mean([k for _, k in r]) for r in full])
    assert (a.n_participants, a.n_incomplete) == (5, 1)
    assert a.accuracy.mean == pytest.approx(acc.mean()) and a.accuracy.sd == pytest.approx(
        acc.std(ddof=1)
    )
    lo, hi = stats.t.interval(0.95, 4, loc=acc.mean(), scale=stats.sem(acc))
    assert (a.accuracy.ci95.low, a.accuracy.ci95.high) == (pytest.approx(lo), pytest.approx(hi))
    h2 = stats.ttest_1samp(conf, 3.0)
    assert a.confidence.t == pytest.approx(h2.statistic) and a.confidence.p == pytest.approx(
        h2.pvalue
    )
    r = stats.pearsonr(acc, conf)
    assert a.correlation.r == pytest.approx(r.statistic) and a.correlation.p == pytest.approx(
        r.pvalue
    )
    # the two one-sided tests by their definition, with scipy's t distribution
    se = acc.std(ddof=1) / math.sqrt(5)
    t_up = (0.289 - acc.mean()) / se
    assert a.tost.stat_upper == pytest.approx(t_up)
    assert a.tost.p_upper == pytest.approx(stats.t.sf(t_up, 4))
    right = [k for rr in full for c, k in rr if c]
    assert a.correct_confidence.n == len(right)
    assert a.correct_confidence.mean == pytest.approx(np.mean(right))
    assert sum(c.correct for c in a.per_char) == sum(c for rr in full for c, _ in rr)
    assert a.demographics.n_age == 5 and a.demographics.age_mean == pytest.approx(30.0)


def test_analysis_of_nobody_says_so(study):
    from quill.study.analysis import analyze
    from quill.study.report import html_report

    a = analyze(study)
    assert a.n_participants == 0 and a.accuracy.mean is None and a.tost.equivalent is None
    assert "at least 2" in a.notes[0]
    assert "<h2>Per character</h2>" in html_report(a)


# --- the endpoints answer bad input clearly ---------------------------------------------------


def _http(url: str, body: bytes | None = None) -> tuple[int, dict]:
    req = urllib.request.Request(url, data=body, headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=10) as res:
            return res.status, json.loads(res.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read())


def test_endpoints_refuse_bad_input_and_publish_what_they_store(study):
    from quill import keys
    from quill.study import load_key, load_questionnaire
    from quill.study.store import RESPONSES_FILE

    published: list[tuple[str, bytes]] = []
    key = load_key(study)
    with serve_study(study, publish=lambda k, p: published.append((k, p))) as url:
        assert _http(url + "api/session/bad%20id!")[0] == 400
        status, body = _http(url + "api/session/short")
        assert (status, body["error"]) == (400, "invalid")
        status, body = _http(url + "api/start", b"{not json")
        assert (status, body["error"]) == (400, "bad_json")
        status, body = _http(url + "api/start", b'{"participant": "' + b"x" * 70_000 + b'"}')
        assert (status, body["error"]) == (413, "too_large")
        pid = "participant-0009"
        assert _http(url + "api/start", json.dumps({"participant": pid}).encode())[0] == 200
        session = _http(url + f"api/session/{pid}")[1]
        assert session["started"] and session["answered"] == 0
        item = session["items"][0]
        ids = [o["sample_id"] for o in item["options"]]
        answer = {
            "participant": pid,
            "item_id": item["item_id"],
            "chosen": ids[0],
            "confidence": 7,
            "options": ids,
            "plays": [0] * 5,
            "elapsed_ms": 5,
        }
        status, body = _http(url + "api/responses", json.dumps(answer).encode())
        assert (status, body["error"]) == (400, "invalid") and "confidence" in body["message"]
        status, body = _http(url + "api/responses", json.dumps({**answer, "chosen": "zz"}).encode())
        assert (status, body["error"]) == (400, "invalid")
        assert not (study / RESPONSES_FILE).exists()  # nothing bad was stored
        status, body = _http(
            url + "api/responses", json.dumps({**answer, "confidence": 2}).encode()
        )
        assert status == 200 and body["position"] == 0
        q = _http(url + "api/questionnaire")[1]
        assert load_questionnaire(study).model_dump(by_alias=True, mode="json") == q
        assert key.items[0].synthetic not in json.dumps(body["plays"])
    line = (study / RESPONSES_FILE).read_bytes().strip()
    assert published == [(keys.STUDY_RESPONSE, line)]


# --- the command line ---------------------------------------------------------------------------


def test_cli_errors_are_one_line(tmp_path, study_made, study_model, capsys):
    from quill.cli import main

    capsys.readouterr()
    assert main(["study", "make", "--model", str(tmp_path / "none"), "--out", str(tmp_path)]) == 2
    assert main(["study", "make", "--model", str(study_model), "--out", str(study_made)]) == 2
    assert main(["study", "analyze", str(tmp_path / "none")]) == 2
    (tmp_path / "empty").mkdir()
    assert main(["study", "analyze", str(tmp_path / "empty")]) == 2
    done = tmp_path / "done"
    shutil.copytree(study_made, done)
    (done / "report.html").write_text("an earlier report")
    assert main(["study", "analyze", str(done)]) == 2  # never silently replaced
    assert (done / "report.html").read_text() == "an earlier report"
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 5 and "Traceback" not in "".join(err)
    assert "no such folder" in err[0] and "--force" in err[1] and "quill study make" in err[3]
    assert "report.html exists" in err[4]


def test_tost_decides_both_ways(study_made):
    """Calibration: participants near chance are equivalent to it; ones who find the robot
    half the time are not (the same scoring path as real answers)."""
    from quill.messages.study import StudyResponse
    from quill.study import load_key, load_questionnaire, participant_order
    from quill.study.analysis import analyze_responses

    q, key = load_questionnaire(study_made), load_key(study_made)
    synth = key.synthetic_of()

    def responses(hits: list[int]) -> list[StudyResponse]:
        out = []
        for j, k in enumerate(hits):
            pid = f"calibration-{j:04d}"
            for pos, item in enumerate(participant_order(q, pid)):
                ids = [o.sample_id for o in item.options]
                right = synth[item.item_id]
                out.append(
                    StudyResponse(
                        study_id=q.study_id, participant=pid, position=pos,
                        item_id=item.item_id, char=item.char,
                        chosen=right if pos < k else next(i for i in ids if i != right),
                        confidence=1 + (pos + j) % 5, options=ids, plays=[1] * 5,
                        elapsed_ms=900.0, answered_at=0.0,
                    )
                )  # fmt: skip
        return out

    near = analyze_responses(key, responses([3, 4, 5, 4, 4, 3, 5, 4, 4, 4, 3, 5]))
    assert near.accuracy.mean == pytest.approx(0.2) and near.tost.equivalent is True
    good = analyze_responses(key, responses([10, 9, 11, 10, 10, 12, 8, 10, 10, 11, 9, 10]))
    assert good.accuracy.mean == pytest.approx(0.5) and good.tost.equivalent is False
    assert good.tost.p_upper > 0.5 and good.tost_binomial.equivalent is False
