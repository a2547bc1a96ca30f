"""Hand-written mutants of the numba kernels in real/planners/q_learning.py.

mutmut (make mutants) leaves decorated functions alone, so the compiled loops (`_choose`,
`_row_max`, `_sample`, `_imagine`, `_evaluate`) get no mutants from it. This applies each
one-line mutant below to the file in turn, runs the planner tests (tests/real/test_q_learning.py,
or the test files given as arguments) against it, and
restores the file; it prints one line per mutant (killed or SURVIVED) and exits non-zero if
any survived. Each mutant recompiles the kernels (numba caches by source), ~10-20 s apiece.

    .venv/bin/python tools/kernel_mutants.py
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TARGET = ROOT / "real" / "planners" / "q_learning.py"
# The planner's own tests; the ties and separate-bootstrap switches are tested there too.
TESTS = sys.argv[1:] or ["tests/real/test_q_learning.py"]

# (what it breaks, the exact text, its replacement); each text occurs once in the file
MUTANTS = [
    (
        "eps-greedy: explore when u >= eps",
        "    if u < eps:\n        i = int",
        "    if u >= eps:\n        i = int",
    ),
    (
        "eps-greedy: argmin instead of argmax",
        "        if x > best:\n            best = x\n            n_best = 1\n            arg = i",
        "        if x < best:\n            best = x\n            n_best = 1\n            arg = i",
    ),
    (
        "ties: always the first of the tied",
        "    pick = int((u - eps) / (1.0 - eps) * n_best)",
        "    pick = 0",
    ),
    (
        "row max: the first entry",
        "        if values[row, i] > best:\n            best = values[row, i]",
        "        if values[row, i] > best + 1e9:\n            best = values[row, i]",
    ),
    (
        "sample: <= instead of <",
        "        if u < cum[row, i]:",
        "        if u <= cum[row, i] - 1e-3:",
    ),
    (
        "imagine: adversary ignores eps",
        "m = _choose(q_adv, sa, eps_adv, uniforms[j], lowest_ties)",
        "m = _choose(q_adv, sa, 0.0, uniforms[j], lowest_ties)",
    ),
    (
        "imagine: member 0 always steps",
        "s2 = _sample(cum_probs, m * n_sa + sa, uniforms[j])",
        "s2 = _sample(cum_probs, sa, uniforms[j])",
    ),
    (
        "imagine: main bootstraps through terminal states",
        "            if not done:\n                target += gamma",
        "            if True:\n                target += gamma",
    ),
    (
        "imagine: main target without gamma",
        "                target += gamma * _row_max(q_main, s2)",
        "                target += _row_max(q_main, s2)",
    ),
    (
        "imagine: adversary reward +r",
        "                target_adv = -r",
        "                target_adv = r",
    ),
    (
        "imagine: adversary bootstrap min over members",
        "target_adv += gamma * _row_max(q_adv, s2 * n_actions + a_boot)",
        "target_adv += gamma * -_row_max(-q_adv, s2 * n_actions + a_boot)",
    ),
    (
        "imagine: adversary bootstrap at a' = 0",
        "            if not separate_bootstrap:\n                a_boot = a2",
        "            if not separate_bootstrap:\n                a_boot = 0",
    ),
    (
        "imagine: the adversary updates the member it did not pick",
        "                q_adv[sa, m] += lr * (target_adv - q_adv[sa, m])",
        "                q_adv[sa, (m + 1) % q_adv.shape[1]] += lr * (target_adv - q_adv[sa, m])",
    ),
    ("imagine: member counts not kept", "            counts[m] += 1", "            counts[0] += 1"),
    (
        "imagine: next action drawn before the main update",
        "            q_main[s, a] += lr * (target - q_main[s, a])\n            a2 = _choose(q_main, s2, eps_main, uniforms[j], lowest_ties)",  # noqa: E501
        "            a2 = _choose(q_main, s2, eps_main, uniforms[j], lowest_ties)\n            q_main[s, a] += lr * (target - q_main[s, a])",  # noqa: E501
    ),
    (
        "imagine: an episode cut one step early",
        "        for _t in range(max_steps):\n            sa = s * n_actions + a\n            m = 0",  # noqa: E501
        "        for _t in range(max_steps - 1):\n            sa = s * n_actions + a\n            m = 0",  # noqa: E501
    ),
    (
        "evaluate: the greedy adversary replaced by member 0",
        "                m = _choose(q_adv, sa, 0.0, uniforms[j + 1], lowest_ties)",
        "                m = 0",
    ),
    (
        "evaluate: return counted after a terminal state",
        "            total += reward[s2]\n            if terminal[s2]:\n                break",
        "            total += reward[s2]\n            if terminal[s2] and False:\n                break",  # noqa: E501
    ),
]


def main() -> int:
    original = TARGET.read_text()
    survived = 0
    try:
        for what, old, new in MUTANTS:
            assert original.count(old) == 1, (what, original.count(old))
            TARGET.write_text(original.replace(old, new))
            res = subprocess.run(
                [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *TESTS],
                cwd=ROOT,
                capture_output=True,
                text=True,
            )
            killed = res.returncode != 0
            survived += not killed
            print(f"{'killed  ' if killed else 'SURVIVED'} {what}", flush=True)
    finally:
        TARGET.write_text(original)
    print(f"{len(MUTANTS) - survived}/{len(MUTANTS)} killed")
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())
