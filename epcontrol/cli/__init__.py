"""The ``epcontrol`` command line.

    epcontrol run [CONFIG] [--out DIR] [--overwrite] [--set KEY=VALUE ...]
    epcontrol list
    epcontrol mesh PATH [--vtu OUT]
    epcontrol sweep SWEEP [--out DIR] [--scheduler ADDRESS] [--workers N] [--retry-failed] ...
    epcontrol data fetch badinface|tongue [--dest DIR] [--mirror URL] | epcontrol data status
    epcontrol --version

Exit codes: 0 success; 2 invalid input (one line on stderr, no traceback); 1 numerical
failure, a failed check or an internal error (partial results written; an internal error's
traceback goes to ``error.txt`` unless ``EPCONTROL_TRACEBACK=1``); 130 interrupted -- Ctrl-C
or SIGTERM (partial results written).  ``sweep``: 0 when the sweep completed, even with failed points; 1 when every
point failed; 2 invalid sweep file; 130 interrupted (tables of what finished written).

One module per subcommand (:mod:`.run`, :mod:`.list`, :mod:`.mesh`, :mod:`.sweep`, :mod:`.data`),
each with its argparse definition (``add_parser``) next to its handler; :mod:`.main` parses,
dispatches and handles the process's signals.
"""

from .main import main  # first: holds the signals while the command's modules import

from .common import DEBUG_ENV, EXIT_FAILED, EXIT_INPUT, EXIT_INTERRUPTED, EXIT_OK
from .data import cmd_data
from .list import _run_times, cmd_list  # noqa: F401 -- _run_times, _print_outcome: tests import them here
from .main import build_parser
from .mesh import cmd_mesh
from .run import _print_outcome, cmd_run  # noqa: F401
from .sweep import cmd_sweep

__all__ = ["DEBUG_ENV", "EXIT_FAILED", "EXIT_INPUT", "EXIT_INTERRUPTED", "EXIT_OK", "build_parser", "cmd_data",
           "cmd_list", "cmd_mesh", "cmd_run", "cmd_sweep", "main"]
