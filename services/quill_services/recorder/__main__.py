"""`python -m quill_services.recorder`: run the recorder service."""

from __future__ import annotations

import logging
import sys

from quill.config import ConfigError

from quill_services.recorder.service import run


def main() -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return run()
    except ConfigError as exc:
        print(f"recorder: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
