"""Mutation score of the fast test suite: ``make mutate`` (or ``python tests/mutate.py``).

Each mutant of ``tests/mutants.toml`` is one realistic one-line bug: a file, an exact snippet
of it, its replacement, and the test files that should catch it. The mutants are applied one
at a time to a scratch copy of the repository (the working tree is never touched) and those
test files are run there (``pytest -x -m "not slow"``, ``OMP_NUM_THREADS=1``, the hypothesis
profile ``mutate``: derandomized, no shrinking); a mutant is
*killed* when they fail. Snippets, not line numbers, locate the code, and a snippet that is
not found exactly once stops the run before anything is mutated, so a stale mutant is noticed.
The unmutated copy must pass the same tests first, or every mutant would look killed.

Prints killed / total per package and the survivors; exits 1 when a package scores below
``--min-score`` percent, 2 when the list or the baseline is broken.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MUTANTS = Path(__file__).resolve().with_name("mutants.toml")
PACKAGES = ("mvsgeom", "atvsnet")
IGNORED = shutil.ignore_patterns(
    ".git",
    ".venv",
    "__pycache__",
    "*.pyc",
    ".pytest_cache",
    ".hypothesis",
    "out",
    "runs",
    "build",
    "*.egg-info",
)


@dataclass(frozen=True)
class Mutant:
    name: str
    file: str
    find: str
    replace: str
    tests: tuple[str, ...]
    why: str

    @property
    def package(self) -> str:
        return self.file.split("/", 1)[0]


def load(path: Path = MUTANTS, root: Path = ROOT) -> list[Mutant]:
    """The mutants of ``path``, checked against the sources in ``root``; raises ``ValueError``
    listing every problem (unknown fields, missing files or tests, snippets not found exactly once)."""
    raw = tomllib.loads(path.read_text())["mutant"]
    mutants, problems = [], []
    for i, entry in enumerate(raw):
        label = entry.get("name", f"#{i}")
        missing = {"name", "file", "find", "replace", "tests", "why"} - set(entry)
        extra = set(entry) - {"name", "file", "find", "replace", "tests", "why"}
        if missing or extra:
            problems.append(
                f"{label}: missing fields {sorted(missing)}, unknown fields {sorted(extra)}"
            )
            continue
        m = Mutant(
            entry["name"],
            entry["file"],
            entry["find"],
            entry["replace"],
            tuple(entry["tests"]),
            entry["why"],
        )
        source = root / m.file
        if m.package not in PACKAGES:
            problems.append(f"{m.name}: {m.file} is in neither package {PACKAGES}")
        elif not source.is_file():
            problems.append(f"{m.name}: no file {m.file}")
        else:
            count = source.read_text().count(m.find)
            if count != 1:
                problems.append(
                    f"{m.name}: snippet found {count} times in {m.file} (must be exactly once):\n"
                    f"    {m.find!r}"
                )
        if m.find == m.replace:
            problems.append(f"{m.name}: replacement equals the snippet")
        for t in m.tests:
            if not (root / t.split("::")[0]).is_file():
                problems.append(f"{m.name}: no test file {t}")
        if not m.tests:
            problems.append(f"{m.name}: no tests listed")
        mutants.append(m)
    names = [m.name for m in mutants]
    problems += [
        f"duplicate mutant name {n!r}" for n in sorted({n for n in names if names.count(n) > 1})
    ]
    if problems:
        raise ValueError("\n  ".join([f"{path}: {len(problems)} problem(s)", *problems]))
    return mutants


def run_tests(copy: Path, tests: tuple[str, ...], timeout: float) -> tuple[int | None, float, str]:
    """``pytest -x`` of ``tests`` in ``copy``: (return code or None on timeout, seconds, output tail)."""
    env = dict(
        os.environ,
        OMP_NUM_THREADS="1",
        PYTHONPATH=str(copy),
        PYTHONDONTWRITEBYTECODE="1",
        HYPOTHESIS_PROFILE="mutate",
    )
    # the real data lives next to the repository, not next to the scratch copy
    env.setdefault("MVSGEOM_SHARED", str(ROOT.parent / "shared"))
    cmd = [
        sys.executable,
        "-m",
        "pytest",
        "-x",
        "-q",
        "-p",
        "no:cacheprovider",
        "-p",
        "no:xdist",
        "-m",
        "not slow",
        *tests,
    ]
    start = time.perf_counter()
    try:
        proc = subprocess.run(
            cmd, cwd=copy, env=env, capture_output=True, text=True, timeout=timeout
        )
    except subprocess.TimeoutExpired:
        return None, time.perf_counter() - start, ""
    return proc.returncode, time.perf_counter() - start, (proc.stdout + proc.stderr)[-2000:]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--only",
        default=None,
        help="run the mutants whose name contains one of these comma-separated strings",
    )
    parser.add_argument("--list", action="store_true", help="list the mutants and exit")
    parser.add_argument(
        "--min-score", type=float, default=95.0, help="percent per package (default 95)"
    )
    parser.add_argument(
        "--timeout", type=float, default=300.0, help="seconds per mutant (a timeout kills it)"
    )
    parser.add_argument(
        "--no-baseline", action="store_true", help="skip the run of the unmutated copy"
    )
    args = parser.parse_args(argv)

    # a killed run still removes its scratch copy
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    try:
        mutants = load()
    except ValueError as e:
        print(e, file=sys.stderr)
        return 2
    if args.only:
        mutants = [m for m in mutants if any(part in m.name for part in args.only.split(","))]
    if args.list:
        for m in mutants:
            print(f"{m.package:8s} {m.name:34s} {m.file}: {m.why}")
        return 0

    with tempfile.TemporaryDirectory(prefix="mutate-") as tmp:
        copy = Path(tmp) / "repo"
        shutil.copytree(ROOT, copy, ignore=IGNORED)
        tests = tuple(sorted({t for m in mutants for t in m.tests}))
        if not args.no_baseline:
            rc, seconds, out = run_tests(copy, tests, args.timeout * 2)
            if rc != 0:
                print(
                    f"baseline: the unmutated copy fails {' '.join(tests)} (rc {rc}):\n{out}",
                    file=sys.stderr,
                )
                return 2
            print(
                f"baseline: {len(tests)} test files pass on the unmutated copy ({seconds:.0f} s)",
                flush=True,
            )

        killed: dict[str, int] = dict.fromkeys(PACKAGES, 0)
        total: dict[str, int] = dict.fromkeys(PACKAGES, 0)
        survivors: list[Mutant] = []
        for m in mutants:
            target = copy / m.file
            original = target.read_text()
            target.write_text(original.replace(m.find, m.replace, 1))
            try:
                rc, seconds, out = run_tests(copy, m.tests, args.timeout)
            finally:
                target.write_text(original)
            if rc in (
                3,
                4,
                5,
            ):  # internal error, usage error, nothing collected: the harness's fault
                print(f"{m.name}: pytest rc {rc}, not a verdict:\n{out}", file=sys.stderr)
                return 2
            total[m.package] += 1
            verdict = "survived" if rc == 0 else ("killed (timeout)" if rc is None else "killed")
            if rc == 0:
                survivors.append(m)
            else:
                killed[m.package] += 1
            print(f"{verdict:16s} {m.package:8s} {m.name:34s} {seconds:6.1f} s", flush=True)

    print()
    failed = False
    for p in PACKAGES:
        if total[p]:
            score = 100 * killed[p] / total[p]
            failed |= score < args.min_score
            print(f"{p}: {killed[p]}/{total[p]} killed ({score:.1f} %)")
    all_killed, all_total = sum(killed.values()), sum(total.values())
    print(f"all: {all_killed}/{all_total} killed")
    for m in survivors:
        print(f"SURVIVED {m.name} ({m.file}): {m.why}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
