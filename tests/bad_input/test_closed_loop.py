"""Bad-input corpus of ``vslam closed-loop --monte-carlo`` (issue 15): counts below one,
a Ray address nobody listens on, Monte-Carlo flags without ``--monte-carlo``. Each ends in
one ``vslam: error: ...`` line naming the flag and what was expected, exit 2, no traceback
(``tests/support/bad_input.py``), and nothing is run: ``--out`` gets no ``monte_carlo.json``."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.support.bad_input import Case, check_case

BASE = ["closed-loop", "--quiet", "--pose-source", "truth", "--terrain", "asphalt",
        "--config", "no-nmpc", "--laps", "0.02", "--out", "{tmp}/out"]

CASES: list[Case] = [
    Case("barrier_margin_negative", [*BASE, "--barrier-margin", "-0.1"],
         ("--barrier-margin", "expected a value in [0, 0.2) m", "-0.1")),
    Case("barrier_margin_nan", [*BASE, "--barrier-margin", "nan"],
         ("--barrier-margin", "nan")),
    Case("barrier_margin_too_large", [*BASE, "--barrier-margin", "0.5"],
         ("--barrier-margin", "0.5")),
    Case("fault_unknown_kind", [*BASE, "--fault", "melt@3"],
         ("fault kind", "melt")),
    Case("fault_without_time", [*BASE, "--fault", "frozen"],
         ("--fault", "KIND@T")),
    Case("monte_carlo_zero", [*BASE, "--monte-carlo", "0"],
         ("--monte-carlo", "expected an integer >= 1", "got 0")),
    Case("monte_carlo_negative", [*BASE, "--monte-carlo", "-3"],
         ("--monte-carlo", "expected an integer >= 1", "-3")),
    Case("monte_carlo_not_a_number", [*BASE, "--monte-carlo", "many"],
         ("--monte-carlo", "invalid int value")),
    Case("workers_zero", [*BASE, "--monte-carlo", "2", "--workers", "0"],
         ("--workers", "expected an integer >= 1", "got 0")),
    Case("workers_negative", [*BASE, "--monte-carlo", "2", "--workers", "-1"],
         ("--workers", ">= 1")),
    Case("ray_address_unreachable",
         [*BASE, "--monte-carlo", "2", "--executor", "ray", "--ray-address", "127.0.0.1:1"],
         ("--ray-address", "cannot connect to Ray at 127.0.0.1:1")),
    Case("ray_address_not_host_port",
         [*BASE, "--monte-carlo", "2", "--executor", "ray", "--ray-address", "nowhere"],
         ("--ray-address", "expected HOST:PORT", "nowhere")),
    Case("ray_address_without_ray", [*BASE, "--monte-carlo", "2", "--ray-address", "h:1"],
         ("--ray-address", "only used with --executor ray")),
    Case("workers_without_monte_carlo", [*BASE, "--workers", "4"],
         ("--workers", "only used with --monte-carlo")),
    Case("executor_without_monte_carlo", [*BASE, "--executor", "ray"],
         ("--executor", "only used with --monte-carlo")),
    Case("rerun_with_monte_carlo", [*BASE, "--monte-carlo", "2", "--rerun", "{tmp}/x.rrd"],
         ("--rerun", "not with --monte-carlo")),
    Case("out_is_a_file", [*BASE[:-2], "--out", "{tmp}/f.txt", "--monte-carlo", "2"],
         ("--out", "expected a folder"),
         setup=lambda tmp: (tmp / "f.txt").write_text("notes\n")),
]


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_bad_input(case: Case, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    check_case(case, tmp_path, None, capsys)
    assert not (tmp_path / "out" / "monte_carlo.json").exists()
    assert not (tmp_path / "out" / "closed_loop.json").exists()
