"""`python -m quill_services.synthesizer [--name NAME]`: run the synthesizer service."""

from __future__ import annotations

import logging
import sys

from quill.config import ConfigError

from quill_services.synthesizer.options import parse
from quill_services.synthesizer.service import run


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return run(parse(argv))
    except (ConfigError, ConnectionError) as exc:
        print(f"synthesizer: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
