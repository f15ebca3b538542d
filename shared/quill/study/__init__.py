"""The paper's Turing-like study (Section 5): build a questionnaire, store answers, analyze them.

`quill.study.questionnaire` builds a study from a model folder and held-out real letters,
`quill.study.store` keeps the answers durably and enforces the protocol,
`quill.study.analysis` reproduces the paper's tests and `quill.study.report` writes the HTML
summary. The page that runs it is served by the tablet gateway (`quill_services.tablet.study`).
"""

from quill.study.questionnaire import (
    KEY_FILE,
    N_ITEMS,
    N_REAL,
    QUESTIONNAIRE_FILE,
    AnswerKey,
    Study,
    StudyError,
    load_key,
    load_questionnaire,
    make,
    participant_order,
    save,
    trained_writers,
)
from quill.study.store import PARTICIPANTS_FILE, RESPONSES_FILE, ResponseStore

__all__ = [
    "KEY_FILE",
    "N_ITEMS",
    "N_REAL",
    "PARTICIPANTS_FILE",
    "QUESTIONNAIRE_FILE",
    "RESPONSES_FILE",
    "AnswerKey",
    "ResponseStore",
    "Study",
    "StudyError",
    "load_key",
    "load_questionnaire",
    "make",
    "participant_order",
    "save",
    "trained_writers",
]
