"""Regenerate docs/api.md from the public names' signatures and docstrings.

.venv/bin/python docs/make_api.py          # rewrite docs/api.md
.venv/bin/python docs/make_api.py --check  # exit 1 if docs/api.md is stale (a test runs this)
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import sys
from pathlib import Path

PACKAGES = ("mvsgeom", "mvsgeom.io", "mvsgeom.synthetic", "atvsnet", "atvsnet.pipelines.data")
HEADER = """# API

Every public name, importable from its package. Generated from the docstrings by
`docs/make_api.py` (a test checks it is current); the docstrings hold shapes, conventions and a
runnable example. Conventions: [conventions.md](conventions.md).
"""


def _summary(obj) -> str:
    doc = inspect.getdoc(obj) or ""
    return doc.split("\n\n")[0].replace("\n", " ").strip()


def _signature(name: str, obj) -> str:
    if inspect.isclass(obj) and issubclass(obj, BaseException):
        return f"class {name}({obj.__bases__[0].__name__})"
    try:
        sig = str(inspect.signature(obj)).replace("'", "")
    except (TypeError, ValueError):
        return name
    return f"{'class ' if inspect.isclass(obj) else ''}{name}{sig}"


def render() -> str:
    out = [HEADER]
    for pkg_name in PACKAGES:
        pkg = importlib.import_module(pkg_name)
        out.append(f"\n## `{pkg_name}`\n\n{_summary(pkg)}\n")
        for name in getattr(pkg, "__all__", []):
            obj = getattr(pkg, name)
            module = getattr(obj, "__module__", pkg_name)
            if inspect.isclass(obj) or inspect.isfunction(obj):
                out.append(
                    f"\n### `{name}`\n\n```python\n{_signature(name, obj)}\n```\n\n{_summary(obj)} (`{module}`)\n"
                )
            elif inspect.ismodule(obj):
                out.append(f"\n### `{pkg_name}.{name}`\n\n{_summary(obj)}\n")
            elif isinstance(obj, dict) and any(
                callable(v) or isinstance(v, tuple) for v in obj.values()
            ):
                out.append(f"\n### `{name}`\n\nkeys `{list(obj)}`\n")  # values would show addresses
            else:
                out.append(f"\n### `{name}`\n\n`{obj!r}`\n")
    return "".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true")
    args = ap.parse_args()
    path = Path(__file__).with_name("api.md")
    text = render()
    if args.check:
        if not path.exists() or path.read_text() != text:
            print(f"{path} is stale: run python docs/make_api.py", file=sys.stderr)
            return 1
        return 0
    path.write_text(text)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
