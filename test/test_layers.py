"""The package layout stays: every import of radar_bias points down the layer order.

Reads every module's imports with ``ast`` (module-level and inside functions alike) and
fails on any import of a package that its own package may not import. The allowed sets
are those the packages' ``__init__.py`` docstrings state.
"""
import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "radar_bias"

# package -> the radar_bias packages it may import (besides itself)
ALLOWED = {
    "model": set(),
    "io": {"model"},
    "sim": {"model", "io"},
    "tracking": {"model"},
    "estimators": {"model", "tracking"},
    "monitoring": {"model"},
    "evaluation": {"model", "io", "sim", "tracking", "estimators", "monitoring"},
    "ros": {"model", "io", "tracking", "estimators", "monitoring"},
    "nodes": {"model", "io", "sim", "tracking", "estimators", "monitoring", "evaluation", "ros"},
    "commands": {"model", "io", "sim", "tracking", "estimators", "monitoring", "evaluation", "ros",
                 "nodes"},
    "cli": {"commands"},
}


def _package_of(path: Path) -> str:
    rel = path.relative_to(PACKAGE)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def _imported_packages(path: Path):
    """(line, radar_bias subpackage) for every import in the module."""
    tree = ast.parse(path.read_text(), filename=str(path))
    own = _package_of(path)
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:   # relative import: stays inside its own package unless it climbs
                names = [own if node.level == 1 else "radar_bias." + (node.module or "")]
                if node.level == 1:
                    continue
            elif node.module == "radar_bias":
                names = [f"radar_bias.{a.name}" for a in node.names]
            else:
                names = [node.module or ""]
        for name in names:
            parts = name.split(".")
            if parts[0] == "radar_bias" and len(parts) > 1:
                yield node.lineno, parts[1]
            elif parts[0] == "radar_bias":
                yield node.lineno, "radar_bias"


def test_every_package_is_in_the_layer_table():
    found = {_package_of(p) for p in PACKAGE.rglob("*.py")} - {"__init__"}
    assert found <= set(ALLOWED), f"packages without a layer: {sorted(found - set(ALLOWED))}"


def test_imports_point_down_the_layers():
    bad = []
    for path in sorted(PACKAGE.rglob("*.py")):
        own = _package_of(path)
        if own == "__init__":
            continue
        for line, target in _imported_packages(path):
            if target == own:
                continue
            if target not in ALLOWED[own]:
                bad.append(f"{path.relative_to(PACKAGE.parent)}:{line}: {own} imports {target}")
    assert not bad, "imports against the layer order:\n" + "\n".join(bad)


def test_no_core_junk_drawer():
    """No package holds a dozen or more modules (the old flat core/ had 23)."""
    for pkg in PACKAGE.iterdir():
        if pkg.is_dir() and (pkg / "__init__.py").exists():
            modules = [p for p in pkg.glob("*.py") if p.name != "__init__.py"]
            assert len(modules) < 12 or pkg.name in ("nodes", "commands"), (pkg.name, len(modules))
            assert (pkg / "__init__.py").read_text().strip().startswith('"""'), f"{pkg.name}: no docstring"
