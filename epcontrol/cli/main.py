"""The ``epcontrol`` command: parser, dispatch, exit codes and the process's signal handling.

Signals are held from this module's first line until the command's imports are done (a Ctrl-C,
SIGTERM or SIGHUP inside an extension module's import would leave it half-initialised), then a
held one ends the start in one line and exit code 130; while a command runs, SIGTERM and SIGHUP
take the Ctrl-C path (:class:`epcontrol._signals.sigterm_as_interrupt`).  The library itself
(``import epcontrol``) touches neither the signal handlers nor ``sys.argv``.
"""

from __future__ import annotations

import sys

try:  # Ctrl-C while the command starts: held until the imports are done, then no traceback
    from .. import _signals

    with _signals.deferred_interrupts():
        import argparse
        import os

        from .. import __version__
        from .._signals import sigterm_as_interrupt
        from ..errors import InputError, NumericalError
        from . import data, list as list_cmd, mesh, run, sweep
        from .common import EXIT_FAILED, EXIT_INPUT, EXIT_INTERRUPTED, EXIT_OK, err
except KeyboardInterrupt:
    print("epcontrol: interrupted", file=sys.stderr)
    raise SystemExit(130) from None

#: the subcommands in ``epcontrol --help`` order; each module defines ``add_parser(sub)``
COMMANDS = (run, list_cmd, mesh, sweep, data)


class _UsageError(Exception):
    """An argparse error, reported as one line with exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise _UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="epcontrol", description="Equilibrium-point motor control on FE soft bodies.")
    parser.add_argument("--version", action="version", version=f"epcontrol {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for command in COMMANDS:
        command.add_parser(sub)
    return parser


def main(argv=None) -> int:
    """Entry point; returns the exit code."""
    try:
        return _main(argv)
    except KeyboardInterrupt:  # Ctrl-C while the arguments are parsed, or a second one
        print("epcontrol: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _main(argv=None) -> int:
    if "matplotlib.pyplot" not in sys.modules:
        os.environ.setdefault("MPLBACKEND", "Agg")
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except _UsageError as e:
        err(e)
        return EXIT_INPUT
    except SystemExit as e:  # --help, --version
        return e.code if isinstance(e.code, int) else (EXIT_OK if e.code is None else EXIT_INPUT)
    if getattr(args, "func", None) is None:
        err("a command is required (run, list, mesh, sweep, data); see `epcontrol --help`")
        return EXIT_INPUT
    try:
        with sigterm_as_interrupt():  # SIGTERM / SIGHUP take the Ctrl-C path in every command
            return args.func(args)
    except InputError as e:
        err(e)
        return EXIT_INPUT
    except NumericalError as e:
        err(e)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print("epcontrol: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # e.g. `epcontrol list | head`
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return EXIT_FAILED
