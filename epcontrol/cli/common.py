"""What every subcommand shares: the exit codes, the one-line error and the progress lines."""

from __future__ import annotations

import sys

EXIT_OK, EXIT_FAILED, EXIT_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130
#: set to 1 to let unexpected exceptions of ``run`` end in a traceback (debugging)
DEBUG_ENV = "EPCONTROL_TRACEBACK"


def err(message) -> None:
    """``epcontrol: error: MESSAGE`` on one line of stderr."""
    print("epcontrol: error: " + " ".join(str(message).split()), file=sys.stderr)


def note(args, message) -> None:
    """A progress line on stderr (none with ``-q``)."""
    if not getattr(args, "quiet", False):
        print(f"[epcontrol] {message}", file=sys.stderr, flush=True)


def results_line(folder, *, partial: bool = False) -> None:
    """The last line of a run's or a sweep's stdout: where its results are."""
    print(f"{'partial results' if partial else 'results'}: {folder}", flush=True)
