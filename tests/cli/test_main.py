"""``vslam.cli.main`` start-up: the parser of one subcommand is that subcommand's parser of the
full CLI, built without importing the other subcommands' modules (issue 19)."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import pytest

from vslam.cli.main import build_parser, main, requested_command


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """The subcommand parsers of ``parser`` by name."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    raise AssertionError("no subcommands")


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["run", "kitti:x", "--out", "o"], "run"),
        (["-v", "-q", "run", "x"], "run"),
        (["-vv", "closed-loop"], "closed-loop"),
        (["--version"], None),
        (["-q", "--", "run"], None),
        ([], None),
    ],
)
def test_requested_command_is_the_first_word_that_is_no_option(
    argv: list[str], expected: str | None
) -> None:
    assert requested_command(argv) == expected


def test_each_single_subcommand_parser_equals_the_full_clis() -> None:
    """Same options, defaults and help text, subcommand by subcommand (nested ones too)."""
    full = _subparsers(build_parser())
    assert {"run", "eval", "sweep", "closed-loop", "info"} <= set(full)
    for name, sub in full.items():
        one = _subparsers(build_parser(only=name))
        assert list(one) == [name], name
        assert one[name].format_help() == sub.format_help(), name
        for nested_name, nested in _subparsers_or_empty(sub).items():
            assert _subparsers_or_empty(one[name])[nested_name].format_help() == (
                nested.format_help()
            ), (name, nested_name)


def _subparsers_or_empty(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    try:
        return _subparsers(parser)
    except AssertionError:
        return {}


def test_an_unknown_command_still_lists_every_subcommand(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["rnu", "x"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("vslam: error: argument COMMAND: invalid choice: 'rnu'")
    for name in _subparsers(build_parser()):
        assert f"'{name}'" in err


def test_start_up_of_vslam_run_imports_no_other_subcommand_nor_scipy() -> None:
    """``import vslam`` and the ``run`` parser stay free of scipy, numba, matplotlib, gtsam
    and the synthetic renderer (the other subcommands' imports): start-up pays them only
    where the run needs them."""
    heavy = ["scipy", "numba", "matplotlib", "gtsam", "vslam.io.synthetic", "vslam.cli.eval",
             "rosbags"]
    code = (
        "import sys, json\n"
        "import vslam\n"
        "after_vslam = sorted(m for m in HEAVY if m in sys.modules)\n"
        "from vslam.cli.main import build_parser\n"
        "build_parser(only='run').parse_args(['run', 'x', '--out', 'o'])\n"
        "after_parser = sorted(m for m in HEAVY if m in sys.modules)\n"
        "print(json.dumps([after_vslam, after_parser, vslam.Trajectory.__name__]))\n"
    ).replace("HEAVY", repr(heavy))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    after_vslam, after_parser, name = json.loads(proc.stdout)
    assert after_vslam == []
    assert after_parser == []
    assert name == "Trajectory"  # the lazy public name still resolves


def test_public_names_of_vslam_resolve() -> None:
    import vslam

    for name in vslam.__all__:
        assert getattr(vslam, name).__name__ == name
    assert set(vslam.__all__) <= set(dir(vslam))
    with pytest.raises(AttributeError):
        _ = vslam.NoSuchName  # type: ignore[attr-defined]
