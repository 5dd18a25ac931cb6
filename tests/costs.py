"""What each test file costs: the cost it states against the seconds it measured.

Every test file states its cost as the last line of its module docstring,
``Cost: about N s on one test worker.`` (or ``Cost: under 1 s on one test worker.``): the
seconds its tests (set-up, call and tear-down) take on one pytest-xdist worker of
``make test`` on a quiet 2-core machine. ``make test-costs`` runs the suite, reads pytest's
JUnit report and prints, per file, the stated and the measured cost, the files that measured
well over their statement, the total and the wall time the two workers need at best; with
``--write`` it states the measured costs in the files. ``tests/test_costs_stated.py`` checks
that every test file states one, so that a new file says what it adds to the budget.

Usage: ``python -m tests.costs REPORT.xml [--write]``. Written by hand: pytest reports
durations per test, not per file against a budget.
"""

from __future__ import annotations

import argparse
import ast
import re
import sys
import xml.etree.ElementTree as ET
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TESTS = REPO / "tests"
COST_LINE = re.compile(r"^Cost: (?:about (\d+) s|under 1 s) on one test worker\.$", re.M)
# The suite's budget on a quiet 2-core machine (issue: at most 8 minutes, leaving room for
# a loaded machine under 10).
BUDGET_S = 8 * 60
WORKERS = 2
# A file is flagged when it measures this much over its statement (machines differ, and a
# file's time varies with what the other worker runs beside it).
TOLERANCE = 1.5


def test_files() -> list[Path]:
    """Every test module under tests/, sorted."""
    return sorted(TESTS.rglob("test_*.py"))


def stated_cost(path: Path) -> float | None:
    """The seconds a test file's docstring states (0.5 for "under 1 s"); None if none."""
    docstring = ast.get_docstring(ast.parse(path.read_text()), clean=False) or ""
    match = COST_LINE.search(docstring)
    if match is None:
        return None
    return float(match.group(1)) if match.group(1) else 0.5


def measured_costs(report: Path) -> Counter:
    """Seconds per test file (relative path) from a pytest JUnit XML report."""
    try:
        root = ET.parse(report).getroot()
    except (OSError, ET.ParseError) as error:
        raise SystemExit(f"error: {report}: cannot read the JUnit report ({error})") from None
    seconds: Counter = Counter()
    for case in root.iter("testcase"):
        module = case.get("classname", "")
        parts = module.split(".")
        # classname is the dotted module (plus a class, for tests in classes)
        while parts and not (REPO / Path(*parts)).with_suffix(".py").is_file():
            parts.pop()
        if parts:
            seconds[str(Path(*parts).with_suffix(".py"))] += float(case.get("time", 0.0))
    return seconds


def cost_line(seconds: float) -> str:
    """The docstring line stating ``seconds``."""
    if seconds < 1.0:
        return "Cost: under 1 s on one test worker."
    return f"Cost: about {round(seconds)} s on one test worker."


def write_cost(path: Path, seconds: float) -> None:
    """State ``seconds`` in ``path``'s module docstring (replacing a stated cost)."""
    source = path.read_text()
    tree = ast.parse(source)
    if not (tree.body and isinstance(tree.body[0], ast.Expr) and isinstance(getattr(tree.body[0], "value", None), ast.Constant)
            and isinstance(tree.body[0].value.value, str)):  # fmt: skip
        raise SystemExit(
            f"error: {path}: no module docstring to state the cost in; write one first"
        )
    node = tree.body[0].value
    lines = source.splitlines(keepends=True)
    start = sum(len(line) for line in lines[: node.lineno - 1]) + node.col_offset
    end = sum(len(line) for line in lines[: node.end_lineno - 1]) + node.end_col_offset
    literal = source[start:end]
    quote = literal[-3:]
    if quote not in ('"""', "'''"):
        raise SystemExit(f"error: {path}: the module docstring is not triple-quoted")
    body = literal[3:-3]
    if COST_LINE.search(body):
        body = COST_LINE.sub(cost_line(seconds), body)
    else:
        closing_on_own_line = body.endswith("\n")
        body = (
            body.rstrip("\n") + "\n\n" + cost_line(seconds) + ("\n" if closing_on_own_line else "")
        )
    path.write_text(source[:start] + quote + body + quote + source[end:])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m tests.costs", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("report", type=Path, help="pytest's JUnit XML report of a make test run")
    parser.add_argument(
        "--write", action="store_true", help="state the measured costs in the test files"
    )
    args = parser.parse_args(argv)
    measured = measured_costs(args.report)
    if not measured:
        raise SystemExit(f"error: {args.report}: no test cases of this repository in the report")
    rows = []
    for path in test_files():
        name = str(path.relative_to(REPO))
        rows.append((measured.get(name, 0.0), stated_cost(path), name))
    print(f"{'measured s':>10} {'stated s':>9}  file")
    for seconds, stated, name in sorted(rows, reverse=True):
        flag = ""
        if stated is None:
            flag = "  <- states no cost"
        elif seconds > max(TOLERANCE * stated, stated + 2.0):
            flag = f"  <- {seconds / stated:.1f}x its statement"
        stated_text = "-" if stated is None else f"{stated:.0f}" if stated >= 1 else "<1"
        print(f"{seconds:10.1f} {stated_text:>9}  {name}{flag}")
    total = sum(seconds for seconds, _, _ in rows)
    print(f"total {total:.0f} s of tests: at best {total / WORKERS / 60:.1f} min on {WORKERS} workers "
          f"(budget {BUDGET_S / 60:.0f} min, plus collection and the slower worker's tail)")  # fmt: skip
    if args.write:
        for seconds, _, name in rows:
            write_cost(REPO / name, seconds)
        print(f"stated the measured cost in {len(rows)} test files")
    return 0


if __name__ == "__main__":
    sys.exit(main())
