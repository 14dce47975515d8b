"""No module of mvsgeom imports its own package's ``__init__`` (``import mvsgeom`` or
``from mvsgeom import X`` inside mvsgeom, ``from . import X`` of a non-module name): such imports
hide cycles (``ranges -> mvsgeom -> ranges``) from the import graph. Import from the defining
module instead."""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

import mvsgeom

ROOT = Path(mvsgeom.__file__).parent


def _package_of(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name != "__init__" else rel.parts[:-1]
    return ".".join(parts)


def _self_imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), str(path))
    package = _package_of(path)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [
                f"line {node.lineno}: import {a.name}" for a in node.names if a.name == "mvsgeom"
            ]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if not target.startswith("mvsgeom"):
                continue
            is_package = (ROOT.parent / target.replace(".", "/") / "__init__.py").is_file()
            if not is_package:
                continue
            for (
                a
            ) in node.names:  # ``from pkg import submodule`` is fine, a name from __init__ is not
                if importlib.util.find_spec(f"{target}.{a.name}") is None:
                    found.append(
                        f"line {node.lineno}: from {'.' * node.level}{node.module or ''} import {a.name}"
                    )
    return found


def test_no_module_imports_its_own_package_init():
    bad = {}
    for path in sorted(ROOT.rglob("*.py")):
        if path.name == "__init__.py":
            continue  # a package's __init__ re-exports from its modules
        if hits := _self_imports(path):
            bad[str(path.relative_to(ROOT.parent))] = hits
    assert not bad, bad


def _private_imports(path: Path) -> list[str]:
    """``from X import _name`` (a private function or class of another module); a private module
    (``from . import _costs``) is a module's own implementation detail and fine."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            for a in node.names:
                if not a.name.startswith("_") or a.name.startswith("__"):
                    continue
                base = (node.module or "").replace(".", "/")
                here = path.parent if node.level else ROOT.parent
                for _ in range(max(node.level - 1, 0)):
                    here = here.parent
                if (here / base / f"{a.name}.py").is_file():
                    continue  # a private module
                found.append(
                    f"line {node.lineno}: from {'.' * node.level}{node.module or ''} import {a.name}"
                )
    return found


def test_no_private_name_is_imported_across_modules():
    """DESIGN.md: no private names imported across modules (mvsgeom and atvsnet)."""
    import atvsnet

    bad = {}
    for root in (ROOT, Path(atvsnet.__file__).parent):
        for path in sorted(root.rglob("*.py")):
            if hits := _private_imports(path):
                bad[str(path.relative_to(ROOT.parent))] = hits
    assert not bad, bad
