"""Exception hierarchy.

Two families, matching the CLI's exit codes (docs/cli.md):

* :class:`InputError` (exit code 2): invalid input -- a config, mesh, script or argument.
  The message is one line naming the file, the key, the offending value and what is allowed.
* :class:`NumericalError` (exit code 1): a numerical failure -- Newton divergence, an
  inverted element.  It names the step, the time (or load factor) and the cells involved.
"""

from __future__ import annotations


class EpcontrolError(Exception):
    """Base class of every error epcontrol raises on purpose."""


class InputError(EpcontrolError, ValueError):
    """Invalid user input (config, mesh, script, argument)."""

    def __init__(self, message: str, *, file=None, key=None, value=None, allowed=None):
        parts = []
        if file is not None:
            parts.append(f"{file}:")
        if key is not None:
            parts.append(f"key '{key}':")
        parts.append(message)
        if value is not None:
            parts.append(f"(got {value!r})")
        if allowed is not None:
            parts.append(f"-- allowed: {allowed}")
        super().__init__(" ".join(parts))
        self.message = message
        self.file, self.key, self.value, self.allowed = file, key, value, allowed


class ConfigError(InputError):
    """Invalid experiment configuration."""


class MeshError(InputError):
    """Invalid mesh (file format, missing nodes, degenerate or inverted cells)."""


class ParameterError(InputError):
    """A material or model parameter outside its valid range."""


class NumericalError(EpcontrolError, RuntimeError):
    """A numerical failure.  ``step``, ``time`` and ``cells`` say where."""

    def __init__(self, message: str, *, step=None, time=None, cells=None):
        where = []
        if step is not None:
            where.append(f"step {step}")
        if time is not None:
            where.append(f"t/load factor {time:.6g}")
        if cells is not None and len(cells):
            shown = ", ".join(str(int(c)) for c in list(cells)[:10])
            more = f" (+{len(cells) - 10} more)" if len(cells) > 10 else ""
            where.append(f"cells [{shown}{more}]")
        super().__init__(message + (f" at {', '.join(where)}" if where else ""))
        self.step, self.time = step, time
        self.cells = None if cells is None else [int(c) for c in cells]


class ConvergenceError(NumericalError):
    """Newton's method did not converge (after the allowed step cut-backs)."""


class InvertedElementError(NumericalError):
    """det F <= 0 at some quadrature point."""
