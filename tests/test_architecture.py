"""The house as ARCHITECTURE.md draws it: layers only import downwards, services never import
each other, the library never imports the services, and every module is described there.

Imports are read from the source (ast), including imports inside functions, so a lazy import
cannot hide a wrong arrow. A module of layer L may import modules of layers <= L.
"""

from __future__ import annotations

import ast
import fnmatch
import re
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ROOTS = {"quill": ROOT / "shared" / "quill", "quill_services": ROOT / "services" / "quill_services"}
DOC = (ROOT / "ARCHITECTURE.md").read_text()


@dataclass(frozen=True)
class Layer:
    rank: int
    name: str
    patterns: tuple[str, ...]


def _layers() -> list[Layer]:
    """Rows `| rank | name | `a.b`, `c.*` |` of the table under '## Layers'."""
    section = DOC.split("## Layers", 1)[1].split("\n## ", 1)[0]
    layers = []
    for line in section.splitlines():
        m = re.match(r"\|\s*(\d+)\s*\|\s*([^|]+?)\s*\|(.+)\|\s*$", line)
        if m:
            patterns = tuple(re.findall(r"`([^`]+)`", m.group(3)))
            layers.append(Layer(int(m.group(1)), m.group(2), patterns))
    return layers


LAYERS = _layers()


def _module_files() -> dict[str, Path]:
    mods = {}
    for root, folder in ROOTS.items():
        for path in folder.rglob("*.py"):
            parts = path.relative_to(folder).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join((root, *parts))] = path
    return mods


MODULES = _module_files()


def layer_of(module: str) -> Layer:
    """The layer whose patterns match the module (the most specific pattern wins)."""
    best: tuple[int, Layer] | None = None
    for layer in LAYERS:
        for pat in layer.patterns:
            if fnmatch.fnmatchcase(module, pat) or module == pat.removesuffix(".*"):
                score = len(pat.rstrip("*"))
                if best is None or score > best[0]:
                    best = (score, layer)
    if best is None:
        raise AssertionError(f"{module} is in no layer of ARCHITECTURE.md")
    return best[1]


def _imports(module: str, path: Path) -> set[str]:
    """quill / quill_services modules that `module` imports (resolved to module names)."""
    tree = ast.parse(path.read_text())
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            names = [
                f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names
            ]
        else:
            continue
        for name in names:
            if name.split(".")[0] in ROOTS:
                while name not in MODULES and "." in name:
                    name = name.rsplit(".", 1)[0]
                found.add(name)
    found.discard(module)
    return found


def _service(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if parts[0] == "quill_services" and len(parts) > 1 else None


def test_architecture_lists_layers():
    assert len(LAYERS) >= 5, "ARCHITECTURE.md has no layer table"
    assert [layer.rank for layer in LAYERS] == sorted(layer.rank for layer in LAYERS)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_follow_the_layers(module):
    mine = layer_of(module)
    wrong = []
    for target in sorted(_imports(module, MODULES[module])):
        theirs = layer_of(target)
        if theirs.rank > mine.rank:
            wrong.append(f"{target} ({theirs.name}, layer {theirs.rank})")
        elif _service(module) and _service(target) and _service(module) != _service(target):
            wrong.append(f"{target} (another service)")
    assert not wrong, f"{module} ({mine.name}, layer {mine.rank}) imports " + ", ".join(wrong)


def test_library_never_imports_services():
    app = {layer.name for layer in LAYERS if layer.rank == max(lr.rank for lr in LAYERS)}
    offenders = [
        f"{m} -> {t}"
        for m, path in MODULES.items()
        if m.startswith("quill.") and layer_of(m).name not in app
        for t in _imports(m, path)
        if t.startswith("quill_services")
    ]
    assert not offenders, offenders


def test_every_module_is_described():
    section = DOC.split("## Modules", 1)[1].split("\n## ", 1)[0]
    described = set(re.findall(r"`((?:quill|quill_services)(?:\.\w+)*)`", section))
    missing = sorted(m for m in MODULES if m not in described and not m.endswith("__main__"))
    stale = sorted(m for m in described if m not in MODULES)
    assert not missing, f"modules missing from ARCHITECTURE.md: {missing}"
    assert not stale, f"ARCHITECTURE.md describes modules that do not exist: {stale}"


def test_layer_test_catches_an_upward_import(tmp_path):
    """Calibration: a model-library module importing the app layer is reported."""
    fake = tmp_path / "synthesis.py"
    fake.write_text("from quill.cli import main\nimport quill_services.controller.ik\n")
    targets = _imports("quill.synthesis", fake)
    assert {"quill.cli", "quill_services.controller.ik"} <= targets
    assert layer_of("quill.cli").rank > layer_of("quill.synthesis").rank
