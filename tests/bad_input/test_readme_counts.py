"""The README's figures on bad input stay true: the size of the bad-input corpus (the ``CASES``
lists of ``tests/bad_input/test_*.py``) and the generated cases per reader of the fuzz suite
(``tests/support/fuzz.py``) under ``make test`` and ``make fuzz``."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

from tests.conftest import ROOT
from tests.support.fuzz import BUDGET, FUZZ_FACTOR

README = ROOT / "README.md"
BAGS = ("bag", "bag_bytes")


def _num(text: str) -> int:
    return int(text.replace(",", ""))


def test_bad_input_corpus_count() -> None:
    """The README states the number of cases the bad-input test modules really hold."""
    modules = sorted(p.stem for p in (ROOT / "tests" / "bad_input").glob("test_*.py")
                     if p.name != Path(__file__).name)
    assert modules, "no tests/bad_input/test_*.py modules found"
    total = sum(len(importlib.import_module(f"tests.bad_input.{m}").CASES) for m in modules)
    m = re.search(r"corpus of ([\d,]+) hostile inputs", README.read_text())
    assert m, "README: no 'corpus of N hostile inputs' sentence"
    assert _num(m.group(1)) == total, (
        f"README states {m.group(1)} bad-input cases, the corpus holds {total} ({modules})")


def test_readme_fuzz_case_counts() -> None:
    """The README's per-reader fuzz counts equal the budgets the fuzz tests run with."""
    text = " ".join(README.read_text().split())
    m = re.search(r"`make test` runs ([\d,]+) generated cases per reader \(([\d,]+) \+ ([\d,]+) "
                  r"for bags.*?`make fuzz` runs (\d+)× as many \(([\d,]+) per reader, ([\d,]+) "
                  r"\+ ([\d,]+) for bags\)", text)
    assert m, "README: no fuzz case-count sentence"
    per, bag, bag_bytes, factor, fper, fbag, fbag_bytes = (_num(g) for g in m.groups())
    readers = {k: v for k, v in BUDGET.items() if k not in BAGS}
    assert set(readers.values()) == {per}, f"README {per} per reader, budgets {readers}"
    assert (bag, bag_bytes) == (BUDGET["bag"], BUDGET["bag_bytes"])
    assert factor == FUZZ_FACTOR
    assert (fper, fbag, fbag_bytes) == (per * factor, bag * factor, bag_bytes * factor)
