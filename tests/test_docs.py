"""The docs and the package boundaries stay true to the code."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_api_md_is_current():
    """docs/api.md is generated from the docstrings; regenerate with `python docs/make_api.py`."""
    r = subprocess.run(
        [sys.executable, str(ROOT / "docs" / "make_api.py"), "--check"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr


def test_mvsgeom_never_imports_atvsnet():
    offenders = []
    for path in (ROOT / "mvsgeom").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            offenders += [
                f"{path.relative_to(ROOT)}: {n}" for n in names if n.split(".")[0] == "atvsnet"
            ]
    assert not offenders, offenders


def test_every_public_function_and_module_class_has_a_runnable_example():
    """Functions and classes (not exceptions, not plain result dataclasses) show an example."""
    import dataclasses

    import atvsnet
    import mvsgeom

    missing = []
    for pkg in (mvsgeom, atvsnet):
        for name in pkg.__all__:
            obj = getattr(pkg, name)
            if (
                not callable(obj)
                or isinstance(obj, type)
                and (
                    issubclass(obj, BaseException)
                    or dataclasses.is_dataclass(obj)
                    and not hasattr(obj, "tiny")
                )
            ):
                continue
            if ">>>" not in (obj.__doc__ or ""):
                missing.append(f"{pkg.__name__}.{name}")
    assert not missing, f"no runnable example in the docstring of: {missing}"


def test_the_all_extra_names_only_extras_that_exist():
    import re
    import tomllib

    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"
    ]
    (spec,) = extras["all"]
    named = re.fullmatch(r"mvsgeom-atvsnet\[(.*)\]", spec).group(1).split(",")
    assert named and set(named) <= set(extras) - {"all"}, (named, sorted(extras))
    assert set(extras) - {"all", "test"} <= set(named)  # and every optional extra is in it


def _anchors(path: Path) -> set[str]:
    import re

    out, fence = set(), False
    for line in path.read_text().splitlines():
        if line.startswith("```"):
            fence = not fence
        elif not fence and re.match(r"^#{1,6} ", line):
            out.add(re.sub(r"[^\w\- ]", "", line.lstrip("#").strip().lower()).replace(" ", "-"))
    return out


def test_relative_links_in_the_docs_resolve():
    """Every relative link of README.md, docs/*.md and docs/runs/*.md names a file that exists and,
    with a #fragment, a heading of it (GitHub's anchor rule)."""
    import re

    broken = []
    for page in [
        ROOT / "README.md",
        *(ROOT / "docs").glob("*.md"),
        *(ROOT / "docs" / "runs").glob("*.md"),
    ]:
        text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
        for target in re.findall(r"\]\(([^)\s]+)\)", text):
            if re.match(r"[a-z]+:", target):
                continue
            file, _, fragment = target.partition("#")
            dest = (page.parent / file).resolve() if file else page
            if (
                not dest.exists()
                or fragment
                and dest.suffix == ".md"
                and fragment not in _anchors(dest)
            ):
                broken.append(f"{page.relative_to(ROOT)}: {target}")
    assert not broken, broken
