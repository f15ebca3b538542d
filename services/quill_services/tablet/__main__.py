"""`python -m quill_services.tablet [--host H --port P --cert C --key K --token T]`."""

from __future__ import annotations

import logging
import sys

from quill.config import ConfigError

from quill_services.tablet.options import parse
from quill_services.tablet.service import run


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return run(parse(argv))
    except (ConfigError, ConnectionError) as exc:
        print(f"{exc}" if str(exc).startswith("tablet") else f"tablet: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
