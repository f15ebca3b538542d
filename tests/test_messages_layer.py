"""The wire schemas are the bottom layer: `quill.messages` imports none of quill's model code.

Checked in a fresh interpreter (this test process has imported half the library already): import
every `quill.messages` module, then list the quill modules that came along.
"""

from __future__ import annotations

import json
import subprocess
import sys

ALLOWED = ("quill.messages", "quill.errors", "quill.config", "quill.keys")

PROBE = """
import importlib, json, pkgutil, sys
import quill.messages
names = [m.name for m in pkgutil.iter_modules(quill.messages.__path__)]
for name in names:
    importlib.import_module("quill.messages." + name)
loaded = sorted(m for m in sys.modules if m == "quill" or m.startswith(("quill.", "quill_")))
print(json.dumps({"modules": names, "loaded": loaded}))
"""


def _allowed(name: str) -> bool:
    return name == "quill" or any(name == a or name.startswith(a + ".") for a in ALLOWED)


def test_messages_import_no_model_code():
    out = subprocess.run(
        [sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=120, check=True
    )
    found = json.loads(out.stdout.strip().splitlines()[-1])
    assert {"base", "model", "synth", "trajectory"} <= set(found["modules"])
    strays = [m for m in found["loaded"] if not _allowed(m)]
    assert not strays, f"quill.messages pulled in {strays}; move that code to quill.wire"


def test_the_probe_sees_a_stray_import():
    """The check can fail: a module outside the allowed layers is reported."""
    assert not _allowed("quill.deformities")
    assert not _allowed("quill_services.learner")
    assert not _allowed("quill.messagesx")
    assert _allowed("quill.messages.synth") and _allowed("quill.keys")
