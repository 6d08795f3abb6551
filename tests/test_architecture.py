"""The layering of ARCHITECTURE.md, checked on the import statements of every module.

Each package may import only the packages below it; the readers of the warehouse (views, models, replay) never
import its write pipeline; and no module imports another package's private (``_``) names.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "windscope"

# What each top-level part of the package may import from windscope (besides itself).
_FOUNDATION = {"<root>", "errors", "atomic"}
ALLOWED: dict[str, set[str]] = {
    "<root>": set(),
    "errors": set(),
    "atomic": {"errors"},
    "schemas": _FOUNDATION,
    "physics": _FOUNDATION,
    "ingest": _FOUNDATION | {"schemas", "physics"},
    "sim": _FOUNDATION | {"schemas", "physics", "ingest"},
    "store": _FOUNDATION | {"schemas", "physics", "ingest"},
    "views": _FOUNDATION | {"schemas", "physics", "ingest", "store"},
    "models": _FOUNDATION | {"schemas", "physics", "ingest", "store", "views"},
    "replay": _FOUNDATION | {"schemas", "physics", "ingest", "store", "views", "models"},
    "cli": _FOUNDATION | {"schemas", "physics", "ingest", "sim", "store", "views", "models", "replay"},
}
# The store's write pipeline: only the store itself and the command line start an ingest.
WRITE_PIPELINE = {"windscope.store.plan", "windscope.store.commit", "windscope.store.ingest", "windscope.store.lock"}


def _part(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "<root>"


def _module_name(path: Path, root: Path) -> str:
    parts = path.relative_to(root.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, module: str) -> list[tuple[int, str, list[str]]]:
    """(line, imported module, names taken from it) for every windscope import of one file."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            if node.level:  # relative import: resolve against this module's package
                base = module.split(".")[: len(module.split(".")) - node.level + (path.name == "__init__.py")]
                target = ".".join([*base, node.module] if node.module else base)
            else:
                target = node.module or ""
            if target.split(".")[0] == "windscope":
                found.append((node.lineno, target, [a.name for a in node.names]))
        elif isinstance(node, ast.Import):
            found.extend((node.lineno, a.name, []) for a in node.names if a.name.split(".")[0] == "windscope")
    return found


def violations(root: Path = PACKAGE) -> list[str]:
    """Every import of the package under ``root`` that breaks the layering."""
    out = []
    for path in sorted(root.rglob("*.py")):
        module = _module_name(path, root)
        part = _part(module)
        for line, target, names in _imports(path, module):
            where = f"{path.relative_to(root.parent)}:{line}"
            target_part = _part(target)
            if target_part != part and target_part not in ALLOWED[part]:
                out.append(f"{where}: {part} imports {target} (a layer above it)")
            # ``from windscope.store import commit`` takes a module by name: check the names as submodules too.
            for imported in (target, *(f"{target}.{n}" for n in names)):
                if part in {"views", "models", "replay"} and imported in WRITE_PIPELINE:
                    out.append(f"{where}: {part} imports the write pipeline ({imported})")
            private = [n for n in names if n.startswith("_") and not n.startswith("__")]
            if private and target_part != part:
                out.append(f"{where}: imports private name(s) {', '.join(private)} of {target}")
    return out


def test_every_part_of_the_package_has_a_layer() -> None:
    parts = {_part(_module_name(p, PACKAGE)) for p in PACKAGE.rglob("*.py")}
    assert parts <= set(ALLOWED), parts - set(ALLOWED)


def test_no_module_imports_upward_or_private_names() -> None:
    assert violations() == []


def test_the_check_sees_upward_imports_and_private_names(tmp_path: Path) -> None:
    sample = tmp_path / "windscope" / "store" / "bad.py"
    sample.parent.mkdir(parents=True)
    sample.write_text("from windscope.views import materialise_views\nfrom windscope.ingest.gill import _checksum\n")
    reader = tmp_path / "windscope" / "views" / "bad.py"
    reader.parent.mkdir(parents=True)
    reader.write_text("from ..store import commit\nimport windscope.store.plan\n")
    found = violations(tmp_path / "windscope")
    assert any("views imports the write pipeline (windscope.store.plan)" in v for v in found), found
    assert any("views imports the write pipeline (windscope.store.commit)" in v for v in found), found
    assert any("store imports windscope.views" in v for v in found), found
    assert any("private name(s) _checksum" in v for v in found), found
