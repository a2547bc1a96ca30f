"""Summarise a `mutmut run` (make mutants): per module, how many mutants each status has, the
kill rate, and the surviving mutants by name (`mutmut show NAME` prints one's diff).

Reads `mutmut results --all true` (run from the repository root, after `mutmut run`), or a
saved copy of it given as `--from FILE`, and writes markdown to stdout. Name patterns (the
ones `mutmut run` took, fnmatch-style) restrict the report to those mutants. Kill rate =
killed / (killed + survived): mutants with no test reaching them are counted apart, and
timeouts and crashes count as killed.
"""

from __future__ import annotations

import argparse
import collections
import fnmatch
import subprocess
import sys
from pathlib import Path

KILLED = {"killed", "timeout", "segfault", "caught by type check"}


def module_of(name: str) -> str:
    """`real.adversary.xǁAdversaryǁchoose__mutmut_3` -> `real.adversary`."""
    parts = name.split(".")
    for i, p in enumerate(parts):
        if p.startswith(("x_", "xǁ")):
            return ".".join(parts[:i])
    return name


def parse(text: str) -> list[tuple[str, str]]:
    out = []
    for line in text.splitlines():
        name, sep, status = line.strip().rpartition(": ")
        if sep and "__mutmut_" in name:
            out.append((name, status.strip()))
    return out


def report(rows: list[tuple[str, str]]) -> str:
    by_mod: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    survivors: dict[str, list[str]] = collections.defaultdict(list)
    for name, status in rows:
        mod = module_of(name)
        by_mod[mod][status] += 1
        if status == "survived":
            survivors[mod].append(name)
    statuses = sorted({s for c in by_mod.values() for s in c})
    lines = [
        "| module | mutants | killed | survived | kill rate | "
        + " | ".join(s for s in statuses if s not in ("killed", "survived"))
        + " |",
        "|---|---|---|---|---|"
        + "---|" * len([s for s in statuses if s not in ("killed", "survived")]),
    ]
    total = collections.Counter()
    for mod in sorted(by_mod):
        c = by_mod[mod]
        total.update(c)
        lines.append(_row(mod, c, statuses))
    lines.append(_row("**all**", total, statuses))
    lines += ["", "Surviving mutants (`mutmut show NAME`):", ""]
    for mod in sorted(survivors):
        lines.append(f"- {mod}: " + ", ".join(n.split(".")[-1] for n in sorted(survivors[mod])))
    return "\n".join(lines)


def _row(mod: str, c: collections.Counter, statuses: list[str]) -> str:
    killed = sum(c[s] for s in KILLED)
    decided = killed + c["survived"]
    rate = f"{killed / decided:.0%}" if decided else "–"
    rest = " | ".join(str(c[s]) for s in statuses if s not in ("killed", "survived"))
    return f"| {mod} | {sum(c.values())} | {killed} | {c['survived']} | {rate} | {rest} |"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("patterns", nargs="*", help="mutant-name patterns, e.g. 'real.models.*'")
    ap.add_argument("--from", dest="source", type=Path, help="saved `mutmut results` output")
    args = ap.parse_args(argv)
    if args.source is not None:
        text = args.source.read_text()
    else:
        text = subprocess.run(
            [sys.executable, "-m", "mutmut", "results", "--all", "true"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    print(report(select(parse(text), args.patterns)))


def select(rows: list[tuple[str, str]], patterns: list[str]) -> list[tuple[str, str]]:
    """The rows whose mutant name matches one of `patterns` (every row when there are none)."""
    if not patterns:
        return rows
    return [r for r in rows if any(fnmatch.fnmatch(r[0], p) for p in patterns)]


if __name__ == "__main__":
    main()
