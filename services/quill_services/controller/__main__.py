"""`python -m quill_services.controller`: run the controller service."""

from __future__ import annotations

import logging
import sys

from quill.config import ConfigError

from quill_services.controller.pen_plane import PlaneUnreachable
from quill_services.controller.service import run


def main() -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return run(realtime="--realtime" in sys.argv[1:])
    except (ConfigError, PlaneUnreachable) as exc:
        print(f"controller: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
