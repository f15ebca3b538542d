"""`quill keys --out DIR [--name SOURCE]`: an Ed25519 key pair: the learner's, which signs
snapshots, or a demonstration source's, which signs its demonstrations (quill.signing)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated

import typer

from quill.commands.lazy import command_app
from quill.commands.output import fail, say
from quill.messages.demo import SOURCE_PATTERN
from quill.signing import SigningKeyError, Verifier, keygen

app = command_app()


@app.command()
def keys(
    out: Annotated[
        Path,
        typer.Option("--out", "-o", metavar="DIR", help="folder for NAME.key and NAME.pub"),
    ],
    name: Annotated[
        str,
        typer.Option(
            "--name",
            metavar="NAME",
            help="learner (signs snapshots; the default) or a demonstration source such as "
            "tablet (signs its demonstrations)",
        ),
    ] = "learner",
    force: Annotated[bool, typer.Option("--force", help="replace an existing key pair")] = False,
) -> None:
    """Create an Ed25519 key pair. The learner signs snapshots with learner.key and every
    synthesizer verifies them with learner.pub; a source (tablet, dialogue) signs its
    demonstrations with SOURCE.key (QUILL_DEMO_KEY) and a learner whose QUILL_DEMO_TRUSTED_KEYS
    folder holds SOURCE.pub takes only demonstrations so signed."""
    if not re.match(SOURCE_PATTERN, name):
        fail(f"--name {name!r}: use lower-case letters, digits, '-' or '_' (like tablet)")
    try:
        private, public = keygen(Path(out), name=name, force=force)
    except SigningKeyError as exc:
        fail(exc.message, exit_code=1)
    except OSError as exc:
        fail(f"cannot write {out}: {exc.strerror or exc}", exit_code=1)
    verifier = Verifier.load(public)
    if name == "learner":
        say(f"private key {private} (keep it on the learner's host; mode 0600)")
        say(f"public key  {public} (give it to every synthesizer; id {verifier.key_id})")
    else:
        say(f"private key {private} (for the {name}: QUILL_DEMO_KEY; mode 0600)")
        say(
            f"public key  {public} (put it in the learner's QUILL_DEMO_TRUSTED_KEYS folder; "
            f"id {verifier.key_id})"
        )
