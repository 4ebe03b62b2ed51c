"""Entry point of the ``vslam`` console script: builds the parser and maps errors to exit 2.

The frame every subcommand gets from here, without editing its module: one-line argparse
errors (``vslam: error: ...``, exit 2, no usage block), defaults shown in every ``--help``,
``-v``/``-q`` before or after the subcommand name, ``--version``, logs and progress bars on
stderr (progress only when stderr is a terminal), and a quiet exit when stdout's reader goes
away (``vslam info … | head``).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import os
import pkgutil
import sys
from collections.abc import Sequence
from typing import Any

from vslam.errors import VslamError

__all__ = [
    "VslamArgumentParser",
    "build_parser",
    "main",
    "requested_command",
    "subcommand_modules",
]

log = logging.getLogger(__name__)

#: Exit code after the reader of stdout went away (128 + SIGPIPE, what a shell reports for
#: ``cat`` killed by the broken pipe).
EXIT_BROKEN_PIPE = 141

#: Subcommands that track frames in this process: their compiled kernels start loading on a
#: background thread as soon as the arguments are parsed (start-up to the first pose).
WARM_START_COMMANDS = frozenset({"run"})


def subcommand_modules() -> list[str]:
    """Names of the modules under ``vslam.cli`` that may define ``register(subparsers)``.

    Each such module adds one subcommand parser and sets ``func(args) -> int`` as its default;
    adding a subcommand is adding a module, with no central list to edit.
    """
    import vslam.cli as pkg

    skip = {"main", "__main__", "common"}
    return sorted(m.name for m in pkgutil.iter_modules(pkg.__path__) if m.name not in skip)


class _DefaultsMixin(argparse.HelpFormatter):
    """Appends ``(default: X)`` to option help unless the help already names its default.

    Flags (store_true), ``None`` and empty defaults are left out: they carry no information.
    """

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        default = action.default
        if ("default" in text.lower() or default in (None, False, argparse.SUPPRESS)
                or action.nargs == 0 or (isinstance(default, list | tuple) and not default)
                or text == argparse.SUPPRESS):
            return action.help
        if action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE):
            return f"{text} (default: %(default)s)"
        return action.help


class DefaultsHelpFormatter(_DefaultsMixin, argparse.HelpFormatter):
    """The default help formatter of every ``vslam`` parser."""


def _with_defaults(formatter: type[argparse.HelpFormatter]) -> type[argparse.HelpFormatter]:
    """``formatter`` extended to show defaults (unchanged if it already does)."""
    if issubclass(formatter, _DefaultsMixin | argparse.ArgumentDefaultsHelpFormatter):
        return formatter
    return type(f"{formatter.__name__}WithDefaults", (_DefaultsMixin, formatter), {})


class VslamArgumentParser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one ``vslam: error: ...`` line (exit 2) and whose help
    shows defaults; subparsers inherit the class, so every subcommand gets both."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs["formatter_class"] = _with_defaults(
            kwargs.get("formatter_class") or argparse.HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> Any:
        self.exit(2, f"vslam: error: {message} (see '{self.prog} --help')\n")


def _version() -> str:
    """The installed distribution's version (the package's own when run from a checkout)."""
    try:
        from importlib.metadata import version

        return version("vslam-workbench")
    except Exception:
        import vslam

        return str(getattr(vslam, "__version__", "unknown"))


def _walk(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    """Every subcommand parser below ``parser`` (depth first)."""
    out: list[argparse.ArgumentParser] = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in dict.fromkeys(action.choices.values()):
                out.append(child)
                out.extend(_walk(child))
    return out


def _add_log_flags(parser: argparse.ArgumentParser) -> None:
    """``-v/--verbose`` and ``-q/--quiet`` on a subcommand, where the names are still free.

    A subcommand's own ``--quiet`` (dest ``quiet``) keeps its meaning; ``-q`` becomes its alias.
    """
    taken = parser._option_string_actions
    vopts = [o for o in ("-v", "--verbose") if o not in taken]
    if vopts:
        parser.add_argument(*vopts, dest="_verbose_sub", action="count", default=argparse.SUPPRESS,
                            help="more log output (-vv: debug); also before the subcommand")
    qopts = [o for o in ("-q", "--quiet") if o not in taken]
    own = "--quiet" in taken
    if qopts:
        parser.add_argument(*qopts, dest="quiet", action="store_true", default=argparse.SUPPRESS,
                            help="same as --quiet, and errors only in the log" if own else
                            "errors only, no progress; also before the subcommand")


def requested_command(argv: Sequence[str]) -> str | None:
    """The subcommand word of ``argv``: its first token that is no option (the top-level
    options take no value), None when there is none (``vslam --help``, ``vslam --version``)."""
    for token in argv:
        if token == "--":
            return None
        if not token.startswith("-"):
            return token
    return None


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The argument parser with every registered subcommand, or with ``only`` that one when
    a module of that name registers it (start-up: ``vslam run`` does not import the other
    subcommands' modules); an unknown ``only`` gets the full parser, so errors and help list
    every subcommand."""
    parser = VslamArgumentParser(
        prog="vslam",
        description="vslam-workbench: tune stereo ORB SLAM and drive a skid-steer robot with it.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more log output (-vv: debug)")
    parser.add_argument("-q", "--quiet", dest="_quiet_top", action="store_true",
                        help="errors only, no progress bars")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND",
                                parser_class=VslamArgumentParser)
    sub.required = True
    names = subcommand_modules()
    module_name = only.replace("-", "_") if only is not None else None
    if module_name in names:
        _register(sub, [module_name])
        if only not in sub.choices:  # the module registers another name: all of them
            return build_parser()
    else:
        _register(sub, names)
    for child in _walk(parser):
        _add_log_flags(child)
    return parser


def _register(sub: argparse._SubParsersAction, names: list[str]) -> None:  # type: ignore[type-arg]
    """Add the subcommands of the ``vslam.cli`` modules ``names`` (those with ``register``)."""
    for name in names:
        module = importlib.import_module(f"vslam.cli.{name}")
        if hasattr(module, "register"):
            module.register(sub)


def _log_level(args: argparse.Namespace) -> int:
    """WARNING by default (warnings are always shown), INFO with -v, DEBUG with -vv, ERROR
    with -q; folds the subcommand-level flags into ``args.verbose`` / ``args.quiet``."""
    verbose = int(args.verbose) + int(getattr(args, "_verbose_sub", 0))
    quiet = bool(getattr(args, "_quiet_top", False)) or bool(getattr(args, "quiet", False))
    for key in ("_verbose_sub", "_quiet_top"):
        if hasattr(args, key):
            delattr(args, key)
    args.verbose = verbose
    if quiet:
        args.quiet = True
        return logging.ERROR
    return logging.WARNING - 10 * min(verbose, 2)


class _StderrHandler(logging.StreamHandler):  # type: ignore[type-arg]
    """The CLI's log handler (on the stderr of the moment, so in-process runs see it)."""


def _setup_output(level: int) -> tuple[logging.Handler, int]:
    """Install the stderr log handler and send rich's default console (progress bars of the
    library) to stderr, silent unless stderr is a terminal; returns what to undo."""
    root = logging.getLogger()
    for h in [h for h in root.handlers if isinstance(h, _StderrHandler)]:
        root.removeHandler(h)
    handler = _StderrHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    old_level = root.level
    root.addHandler(handler)
    root.setLevel(level)
    try:
        import rich

        tty = bool(getattr(sys.stderr, "isatty", lambda: False)())
        rich.reconfigure(stderr=True, quiet=not tty or level >= logging.ERROR)
    except ImportError:  # pragma: no cover - rich is a dependency
        pass
    return handler, old_level


def _stdout_gone() -> int:
    """Quiet exit after a broken pipe: point stdout at /dev/null so the interpreter's final
    flush does not complain, and return the shell's SIGPIPE status."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):  # stdout without a descriptor (captured)
        pass
    return EXIT_BROKEN_PIPE


def _os_error_line(err: OSError) -> str:
    """``FILE: reason`` for an operating-system error on a user's file."""
    where = err.filename if err.filename is not None else ""
    reason = err.strerror or str(err)
    return f"{where}: {reason}" if where else reason


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; user errors print one line on stderr and return 2, never a traceback."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(only=requested_command(argv))
    args = parser.parse_args(argv)
    if getattr(args, "command", None) in WARM_START_COMMANDS:
        _start_kernel_warmup()
    handler, old_level = _setup_output(_log_level(args))
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()
        return code
    except VslamError as err:
        _flush_quietly()
        line = " ".join(str(err).splitlines())  # a file name may hold a newline
        print(f"vslam: error: {line}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return _stdout_gone()
    except OSError as err:  # a user's file or folder the OS refused (permissions, disk full)
        _flush_quietly()
        print(f"vslam: error: {_os_error_line(err)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("vslam: interrupted", file=sys.stderr)
        return 130
    finally:
        root = logging.getLogger()
        root.removeHandler(handler)
        root.setLevel(old_level)


def _start_kernel_warmup() -> None:
    """Start loading the front-end's compiled kernels (numba's disk cache) in the background,
    overlapping the imports and the opening of the sequence that come before the first frame."""
    from vslam.slam.frontend.features import start_kernel_warmup

    start_kernel_warmup()


def _flush_quietly() -> None:
    """Flush stdout before an error line (nothing already written is lost)."""
    with contextlib.suppress(BrokenPipeError, ValueError):
        sys.stdout.flush()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
