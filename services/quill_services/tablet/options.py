"""Options of the tablet gateway (`python -m quill_services.tablet`, `quill tablet`); bind rule.

Loopback (127.0.0.0/8, ::1, localhost) by default. Any other address needs HTTPS (a
certificate and its key) and a token, or the gateway refuses to start with one line saying
what is missing: the tablet is an identity that may teach the learner and drive the arm.
"""

from __future__ import annotations

import argparse
import ipaddress
from dataclasses import dataclass
from pathlib import Path

from quill.config import ConfigError, Settings

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8470


class BindRefused(ConfigError):
    """A non-loopback bind without TLS or without a token."""

    code = "insecure_bind"


@dataclass(frozen=True)
class TabletOptions:
    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT
    cert: Path | None = None
    key: Path | None = None
    token: str | None = None
    recordings: Path | None = None  # default: the recorder's folder (QUILL_RECORDINGS_DIR)
    study_dir: Path | None = None  # a `quill study make` folder to serve at /study
    height_mm: float = 30.0


def is_loopback(host: str) -> bool:
    if host in ("localhost", "ip6-localhost"):
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def resolve(options: TabletOptions, settings: Settings) -> TabletOptions:
    """Fill cert/key/token from the settings (QUILL_TABLET_*) and check the bind rule."""
    cert = options.cert or settings.tablet_cert
    key = options.key or settings.tablet_key
    token = options.token or settings.tablet_token
    recordings = options.recordings or settings.recordings_dir
    if (cert is None) != (key is None):
        raise BindRefused("tablet: give both --cert and --key (or QUILL_TABLET_CERT/_KEY)")
    for path in (cert, key):
        if path is not None and not Path(path).is_file():
            raise BindRefused(f"tablet: {path} is not a readable file")
    if not is_loopback(options.host):
        missing = [
            w for w, ok in (("TLS (--cert/--key)", cert), ("a token (--token)", token)) if not ok
        ]
        if missing:
            raise BindRefused(
                f"tablet: refusing to listen on {options.host} without {' and '.join(missing)}; "
                "only loopback may go without them"
            )
    return TabletOptions(
        host=options.host,
        port=options.port,
        cert=cert,
        key=key,
        token=token,
        recordings=recordings,
        study_dir=options.study_dir,
        height_mm=options.height_mm,
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default=DEFAULT_HOST, help="address to listen on (loopback)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help="TCP port (8470)")
    parser.add_argument("--cert", type=Path, default=None, help="PEM certificate (HTTPS)")
    parser.add_argument("--key", type=Path, default=None, help="PEM private key of --cert")
    parser.add_argument(
        "--token", default=None, help="token clients must present (default QUILL_TABLET_TOKEN)"
    )
    parser.add_argument("--recordings", type=Path, default=None, help="MCAP folder to replay")
    parser.add_argument("--study-dir", type=Path, default=None, help="study folder for /study")


def parse(argv: list[str] | None = None) -> TabletOptions:
    parser = argparse.ArgumentParser(prog="python -m quill_services.tablet")
    add_arguments(parser)
    args = parser.parse_args(argv)
    return TabletOptions(
        host=args.host,
        port=args.port,
        cert=args.cert,
        key=args.key,
        token=args.token,
        recordings=args.recordings,
        study_dir=args.study_dir,
    )
