"""Load handwriting data from files or folders, detecting the format (UJI v1, UJI v2, UNIPEN)."""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from quill.config import env_value
from quill.datasets.uji import is_uji_v1, is_uji_v2, load_uji_v1, load_uji_v2
from quill.errors import QuillError
from quill.samples import DataFormatError, LoadResult, Skip

__all__ = [
    "PROJECT_ROOT",
    "DATA_HINT",
    "NoDataError",
    "default_data_paths",
    "resolve_paths",
    "load_path",
    "load_paths",
]


def _project_root() -> Path:
    """The checkout that holds this library (shared/quill/datasets/..), else the working folder."""
    checkout = Path(__file__).resolve().parents[3]
    return checkout if (checkout / "pyproject.toml").is_file() else Path.cwd()


PROJECT_ROOT = _project_root()
DATA_HINT = (
    "no data configured: pass --data PATH (a UJI v1 folder, ujipenchars2.txt, or a UNIPEN "
    "train_r01_v07 folder) or set QUILL_DATA, e.g. `export QUILL_DATA=../shared/data`; "
    "`quill data fetch` downloads UJI Pen Characters v2 where a network is available"
)


class NoDataError(QuillError, RuntimeError):
    """No data path was given and none is configured."""

    code = "no_data"


def default_data_paths() -> list[Path]:
    """Paths from QUILL_DATA (os.pathsep-separated), else `<project>/../shared/data` if present."""
    env = env_value("QUILL_DATA")
    if env:
        return [Path(p) for p in env.split(os.pathsep) if p]
    guess = PROJECT_ROOT.parent / "shared" / "data"
    return [guess] if guess.is_dir() else []


def resolve_paths(paths: Iterable[str | Path] | None) -> list[Path]:
    """Explicit paths, else the configured default; raise NoDataError with a hint if none."""
    out = [Path(p) for p in paths] if paths else default_data_paths()
    if not out:
        raise NoDataError(DATA_HINT)
    missing = [str(p) for p in out if not p.exists()]
    if missing:
        raise FileNotFoundError(f"data path not found: {', '.join(missing)}. {DATA_HINT}")
    return out


def _is_unipen_root(path: Path) -> bool:
    return (path / "data").is_dir() and (path / "include").is_dir()


def load_path(path: Path, *, use_cache: bool = True) -> LoadResult:
    """Load one file or folder; a folder may hold several datasets (e.g. shared/data)."""
    if not (path.is_file() or path.is_dir()):
        raise DataFormatError(path, None, "is neither a data file nor a folder (a device?)")
    if path.is_file():
        if is_uji_v2(path):
            return load_uji_v2(path)
        if is_uji_v1(path):
            return load_uji_v1(path)
        return LoadResult(skipped=[Skip(str(path), None, "unknown_format", "not UJI or UNIPEN")])
    if _is_unipen_root(path):
        from quill.datasets.unipen import load_unipen

        return load_unipen(path, use_cache=use_cache)
    out = LoadResult()
    for child in sorted(path.iterdir()):
        if (
            child.name.startswith(".")
            or child.suffix.lower() in {".md", ".txt"}
            and not (child.name.startswith("ujipenchars2"))
        ):
            continue
        if child.is_dir() or child.name.startswith(("UJIpenchars", "ujipenchars2")):
            out.extend(load_path(child, use_cache=use_cache))
    return out


def load_paths(paths: Iterable[str | Path] | None = None, *, use_cache: bool = True) -> LoadResult:
    """Load every path (files or folders), or the configured default when none is given."""
    out = LoadResult()
    for p in resolve_paths(paths):
        out.extend(load_path(p, use_cache=use_cache))
    return out
