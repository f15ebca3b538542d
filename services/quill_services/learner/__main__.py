"""`python -m quill_services.learner [--chars abc] [--n-estimators N]`: the learner service."""

from __future__ import annotations

import logging
import sys

from quill.config import ConfigError

from quill_services.learner.options import parse
from quill_services.learner.service import run


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return run(parse(argv))
    except (ConfigError, ConnectionError) as exc:
        print(f"learner: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
