"""`quill access router-config|acl|pki|users`: roles, the router's access control, certificates
and passwords for a deployment (quill.access)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from quill.access import ROLES, access_control, load_roles, make_pki, make_users, router_config
from quill.commands.lazy import command_app
from quill.commands.options import ForceOption, refuse_overwrite
from quill.commands.output import emit, say
from quill.config import load_settings

app = command_app()
access = command_app(
    help="Roles and the router's zenoh access control: its config, certificates, passwords."
)
app.add_typer(access, name="access")


def _write_json(doc: dict, out: Path | None, force: bool) -> None:
    text = json.dumps(doc, indent=2)
    if out is None:
        emit(text)
        return
    refuse_overwrite(out, force=force)
    out.write_text(text + "\n", encoding="utf-8")
    say(f"wrote {out}")


OutJsonOption = Annotated[
    Path | None,
    typer.Option(
        "--out",
        "-o",
        metavar="FILE",
        show_default=False,
        help="write the JSON here instead of stdout (refused if it exists, unless --force)",
    ),
]
FolderArgument = Annotated[
    Path, typer.Argument(metavar="DIR", help="folder to write into (created if missing)")
]


@access.command("router-config")
def router_config_command(out: OutJsonOption = None, force: ForceOption = False) -> None:
    """The zenohd config (listen, TLS, users, ACL) from the QUILL_* settings, as JSON."""
    _write_json(router_config(load_settings().model_copy(update={"acl": True})), out, force)


@access.command("acl")
def acl_command(out: OutJsonOption = None, force: ForceOption = False) -> None:
    """Only the access_control section (roles from QUILL_ACL_ROLES), as JSON."""
    roles = load_roles(load_settings().acl_roles)
    _write_json({"access_control": access_control(roles)}, out, force)


@access.command("pki")
def pki_command(
    folder: FolderArgument,
    host: Annotated[
        list[str],
        typer.Option("--host", metavar="NAME", help="router host name or IP address; repeatable"),
    ],
    client: Annotated[
        list[str] | None,
        typer.Option(
            "--client",
            metavar="CN",
            show_default=False,
            help="also a client certificate with this common name (mutual TLS); repeatable",
        ),
    ] = None,
    days: Annotated[
        int, typer.Option("--days", min=1, help="days the certificates are valid")
    ] = 365,
    force: ForceOption = False,
) -> None:
    """A new CA and router certificate (PEM) in a folder; the CA's key is not kept."""
    clients = tuple(client or ())
    names = ["ca.pem", "router.pem", "router-key.pem"]
    names += [f"{cn}{suffix}" for cn in clients for suffix in (".pem", "-key.pem")]
    refuse_overwrite(*(folder / n for n in names), force=force)
    made = make_pki(folder, list(host), days=days, clients=clients)
    say(f"wrote {made.ca}, {made.cert}, {made.key}")
    for cn in clients:
        say(f"wrote {folder / (cn + '.pem')}, {folder / (cn + '-key.pem')}")


@access.command("users")
def users_command(
    folder: FolderArgument,
    user: Annotated[
        list[str] | None,
        typer.Option(
            "--user",
            metavar="NAME",
            show_default=False,
            help=f"a user name; repeatable (default: {', '.join(ROLES)})",
        ),
    ] = None,
    force: ForceOption = False,
) -> None:
    """users.txt for the router and one <user>.env per user, with random passwords (0600)."""
    users = tuple(user or ROLES)
    refuse_overwrite(folder / "users.txt", *(folder / f"{u}.env" for u in users), force=force)
    table = make_users(folder, users)
    say(f"wrote {table} and one .env file per user in {folder}")
