"""Summarise a `mutmut run` (make mutants): per module, how many mutants each status has, the
kill rate, and the surviving mutants by name (`mutmut show NAME` prints one's diff).

Reads `mutmut results --all true` (run from the repository root, after `mutmut run`) and
writes markdown to stdout. Kill rate = killed / (killed + survived): mutants with no test
reaching them are counted apart, and timeouts and crashes count as killed.
"""

from __future__ import annotations

import collections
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


def main() -> None:
    if len(sys.argv) > 1:
        text = Path(sys.argv[1]).read_text()
    else:
        text = subprocess.run(
            [sys.executable, "-m", "mutmut", "results", "--all", "true"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    print(report(parse(text)))


if __name__ == "__main__":
    main()
