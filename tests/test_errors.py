"""``vslam.errors``: every error is a ``VslamError`` and the built-in its docstring promises (so
callers may catch either), the exported names are exactly the tree, and the CLI turns any of
them into one ``vslam: error:`` line with exit 2."""

from __future__ import annotations

import argparse
import inspect

import pytest

import vslam.errors as errors_mod
from vslam.cli.main import main
from vslam.errors import (
    AlignmentError,
    AssociationError,
    CalibrationError,
    ControlError,
    FormatError,
    InputFileError,
    SequenceError,
    SettingsError,
    SweepError,
    TrajectoryError,
    VslamError,
)

#: The built-in each error also is, as the class docstrings describe them (written by hand).
BUILTIN: dict[type[VslamError], type[Exception]] = {
    InputFileError: FileNotFoundError,
    FormatError: ValueError,
    TrajectoryError: ValueError,
    AssociationError: ValueError,
    AlignmentError: ValueError,
    SequenceError: ValueError,
    CalibrationError: ValueError,
    SettingsError: ValueError,
    ControlError: ValueError,
    SweepError: RuntimeError,
}


@pytest.mark.parametrize("cls", list(BUILTIN), ids=lambda c: c.__name__)
def test_each_error_is_caught_by_the_root_and_by_its_builtin(cls: type[VslamError]) -> None:
    """Raised once, caught as ``VslamError`` and, separately, as its built-in; the message is
    the text it was made with."""
    with pytest.raises(VslamError) as exc:
        raise cls("what went wrong")
    assert str(exc.value) == "what went wrong"
    with pytest.raises(BUILTIN[cls]):
        raise cls("x")


def test_builtin_families_do_not_leak_into_each_other() -> None:
    """A ``SweepError`` is not a ``ValueError``, a ``ValueError`` family member is not an
    ``OSError``, and only ``InputFileError`` is an ``OSError`` (a missing file)."""
    assert not issubclass(SweepError, ValueError)
    oses = [c for c in BUILTIN if issubclass(c, OSError)]
    assert oses == [InputFileError]
    assert not issubclass(VslamError, (ValueError, OSError, RuntimeError))


def test_exports_are_exactly_the_exception_tree() -> None:
    """``__all__`` lists every exception class defined in the module, and nothing else."""
    defined = {name for name, obj in inspect.getmembers(errors_mod, inspect.isclass)
               if obj.__module__ == errors_mod.__name__}
    assert set(errors_mod.__all__) == defined == {c.__name__ for c in BUILTIN} | {"VslamError"}


@pytest.mark.parametrize("cls", [VslamError, *BUILTIN], ids=lambda c: c.__name__)
def test_cli_turns_any_workbench_error_into_one_line_exit_2(
        cls: type[VslamError], monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """A subcommand raising any of them (a two-line message too) ends in exit 2 and one
    ``vslam: error:`` line holding the whole message, no traceback."""
    def boom(args: argparse.Namespace) -> int:
        raise cls("first line\nsecond line")

    import vslam.cli.vocab as vocab

    monkeypatch.setattr(vocab, "run_info", boom)
    assert main(["vocab", "info", "whatever.npz"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.strip().splitlines() == ["vslam: error: first line second line"]
