"""tools/mutants_report.py: the table `make mutants` writes, and the patterns that narrow it."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location(
    "mutants_report", ROOT / "tools" / "mutants_report.py"
)
mutants_report = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(mutants_report)

RESULTS = """\
    real.adversary.xǁAdversaryǁchoose__mutmut_1: killed
    real.adversary.xǁAdversaryǁchoose__mutmut_2: survived
    real.adversary.x_helper__mutmut_1: timeout
    real.models.ensemble.x_l2_normalise__mutmut_3: killed
    real.robustness.x_sweep__mutmut_7: survived
    real.robustness.x_sweep__mutmut_8: no tests
"""


def test_rows_are_counted_per_module_with_timeouts_as_kills():
    text = mutants_report.report(mutants_report.parse(RESULTS))
    lines = text.splitlines()
    adversary = next(line for line in lines if line.startswith("| real.adversary |"))
    # 3 mutants: 2 killed (one a timeout), 1 survived -> 67%.
    assert adversary.split(" | ")[1:5] == ["3", "2", "1", "67%"]
    robustness = next(line for line in lines if line.startswith("| real.robustness |"))
    assert robustness.split(" | ")[1:5] == ["2", "0", "1", "0%"]
    assert "- real.adversary: xǁAdversaryǁchoose__mutmut_2" in text
    assert "- real.robustness: x_sweep__mutmut_7" in text


def test_patterns_keep_only_the_mutants_they_name(tmp_path, capsys):
    saved = tmp_path / "results.txt"
    saved.write_text(RESULTS)
    mutants_report.main(["--from", str(saved), "real.adversary.*", "real.models.*"])
    out = capsys.readouterr().out
    assert "| real.adversary |" in out and "| real.models.ensemble |" in out
    assert "real.robustness" not in out
    # No pattern: every module.
    mutants_report.main(["--from", str(saved)])
    assert "| real.robustness |" in capsys.readouterr().out
