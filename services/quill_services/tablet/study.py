"""The study page is mounted here: `study_routes(study_dir)` gives its routes, mounted at `/study`.

Placeholder until the study page lands (it replaces this module): no routes.
"""

from __future__ import annotations

from pathlib import Path

from starlette.routing import BaseRoute


def study_routes(study_dir: Path) -> list[BaseRoute]:
    """The routes of the study page for the questionnaire in `study_dir` (none yet)."""
    return []
