"""The tree's layering, as ARCHITECTURE.md states it: the stage packages of ``factory/`` import only downward
(core ← generation ← datasets ← training ← planning ← browse ← cli), and ``workers/`` takes from ``factory`` only
the spec
models that configure it."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("core", "generation", "datasets", "training", "planning", "browse", "cli")
# The modules of factory.core that hold spec models (pydantic sections, no I/O).
SPEC_MODULES = {"factory.core.spec", "factory.core.spec_types", "factory.core.gripper_spec"}


def _imports(path: Path) -> set[str]:
    """Every module ``path`` imports, absolute, whether at the top or inside a function or TYPE_CHECKING block."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def _modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def test_factory_stages_import_only_downward() -> None:
    upward = []
    for path in _modules("factory"):
        parts = path.relative_to(ROOT / "factory").parts
        if len(parts) < 2:  # factory/__init__.py, __main__.py
            continue
        own = STAGES.index(parts[0])
        for name in _imports(path):
            target = name.split(".")
            if target[0] == "factory" and len(target) > 1 and target[1] in STAGES and STAGES.index(target[1]) > own:
                upward.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not upward, "\n".join(upward)


def test_workers_take_only_spec_models_from_factory() -> None:
    found = []
    for path in _modules("workers"):
        for name in _imports(path):
            if name.split(".")[0] == "factory" and name not in SPEC_MODULES:
                found.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not found, "\n".join(found)


def test_the_scan_sees_imports() -> None:
    # The checks above would pass vacuously if the scan found nothing.
    assert "factory.core.spec" in _imports(ROOT / "workers" / "images" / "camera.py")
    assert any(n.startswith("factory.core") for n in _imports(ROOT / "factory" / "cli" / "app.py"))
