"""The bad-input corpus harness: every case runs the real ``vslam`` CLI in-process and must
end in exactly one ``vslam: error: ...`` line on stderr, exit code 2, and no traceback.

Each area's test module (``tests/bad_input/test_*.py``) lists its cases as :class:`Case`
values and parametrises one test over them with :func:`check_case`; ``test_bad_input_count``
in ``tests/bad_input/test_readme_counts.py`` counts all of them (the README states the count)."""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from vslam.cli.main import main

__all__ = ["Case", "check_case", "run_cli"]


@dataclass(frozen=True)
class Case:
    """One hostile input: ``argv`` may contain ``{tmp}`` (a fresh folder made by ``setup``) and
    ``{shared}`` (``../shared/data``); ``expect`` are substrings the one error line must hold
    (e.g. the file name and what was expected)."""

    name: str
    argv: Sequence[str]
    expect: Sequence[str] = ()
    setup: Callable[[Path], None] | None = None
    needs_shared: bool = False
    exit_code: int = 2
    tags: tuple[str, ...] = field(default_factory=tuple)


def run_cli(argv: Sequence[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """Run ``vslam ARGV`` in-process; returns (exit code, stdout, stderr). argparse's own
    ``SystemExit`` is turned into its code."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no numpy RuntimeWarning may leak
        try:
            code = main(list(argv))
        except SystemExit as exc:  # argparse
            code = int(exc.code) if isinstance(exc.code, int) else 2
    out = capsys.readouterr()
    return code, out.out, out.err


def check_case(case: Case, tmp_path: Path, shared: Path | None,
               capsys: pytest.CaptureFixture[str]) -> str:
    """Run one case and assert the contract; returns the error line."""
    if case.needs_shared and shared is None:
        pytest.skip("case needs ../shared/data (absent)")
    if case.setup is not None:
        case.setup(tmp_path)
    argv = [a.format(tmp=tmp_path, shared=shared) for a in case.argv]
    code, _out, err = run_cli(argv, capsys)
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert "Traceback" not in err, f"{case.name}: traceback on stderr:\n{err}"
    assert code == case.exit_code, f"{case.name}: exit {code}, expected {case.exit_code}\n{err}"
    errors = [ln for ln in lines if ln.startswith("vslam: error: ")]
    assert len(errors) == 1, f"{case.name}: expected one 'vslam: error:' line, got:\n{err}"
    line = errors[0]
    assert lines[-1] == line, f"{case.name}: the error line must be the last line:\n{err}"
    for sub in case.expect:
        assert sub in line, f"{case.name}: {sub!r} not in {line!r}"
    return line


def interruptible() -> None:
    """``preexec_fn`` for a CLI child a test will Ctrl-C: SIGINT at its default and unblocked,
    as at a terminal, whatever the test worker has. A child started with SIGINT ignored never
    raises KeyboardInterrupt: the interrupt tests failed so twice in the full suite under xdist
    (the sweep ran to the end, exit 0), and the same failure follows from running pytest with
    SIGINT ignored; which earlier test leaves a worker so is not found yet."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
