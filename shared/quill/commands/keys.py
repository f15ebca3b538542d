"""`quill keys --out DIR`: the learner's snapshot signing key pair (quill.signing)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from quill.commands.lazy import command_app
from quill.commands.output import fail, say
from quill.signing import SigningKeyError, Verifier, keygen

app = command_app()


@app.command()
def keys(
    out: Annotated[
        Path,
        typer.Option("--out", "-o", metavar="DIR", help="folder for learner.key and learner.pub"),
    ],
    force: Annotated[bool, typer.Option("--force", help="replace an existing key pair")] = False,
) -> None:
    """Create the learner's Ed25519 key pair: the learner signs snapshots with learner.key,
    every synthesizer verifies them with learner.pub."""
    try:
        private, public = keygen(Path(out), force=force)
    except SigningKeyError as exc:
        fail(exc.message, exit_code=1)
    except OSError as exc:
        fail(f"cannot write {out}: {exc.strerror or exc}", exit_code=1)
    verifier = Verifier.load(public)
    say(f"private key {private} (keep it on the learner's host; mode 0600)")
    say(f"public key  {public} (give it to every synthesizer; id {verifier.key_id})")
