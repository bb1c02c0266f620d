"""Reading EP script files (TOML and CSV): the file, its text and its tables, each defect one
:class:`ScriptError` line naming the file and line (CLI exit 2).

The text goes through the checked reader :func:`epcontrol.data_files.read_text` (UTF-8, a
byte-order mark accepted).  A CSV script has ``#`` comments (on their own line or after a row;
no cell holds a ``#``) and one header row; its cells are numbers, except the named text columns.
What the rows mean is :mod:`epcontrol.controllers.sequence`'s job.
"""

from __future__ import annotations

import csv
import io
import re
import tomllib
from pathlib import Path

from .data import example_file
from .data_files import data_lines, read_text
from .errors import InputError
from .toml_io import MAX_NESTING, locate_unparsable

__all__ = ["ScriptError", "error_on_line", "find_script", "read_script_csv", "read_script_toml"]

WHAT = "EP script"


class ScriptError(InputError):
    """An invalid EP sequence / command script (exit code 2)."""


def find_script(path) -> Path:
    """``path``, or a script shipped in epcontrol/experiments of that bare name."""
    p = Path(path)
    if not p.is_file() and len(p.parts) == 1:
        try:
            p = example_file(p.name)
        except InputError:
            pass
    if not p.is_file():
        raise ScriptError(f"{WHAT} not found (neither a file nor a script shipped in "
                          "epcontrol/experiments)", file=str(p), value=str(p))
    return p


def _on_its_line(e: ScriptError, p: Path) -> ScriptError:
    """A reader's "line n: ..." error with the file named ``file:n``, as every script error."""
    m = re.match(r"line (\d+): ", e.message)
    if m is None:
        return e
    return ScriptError(f"{e.message}; save the script as UTF-8", file=f"{p}:{m.group(1)}", allowed=e.allowed)


def _text(p: Path) -> str:
    try:
        return read_text(p, what=WHAT, error=ScriptError)
    except ScriptError as e:
        raise _on_its_line(e, p) from None


def read_script_toml(p: Path) -> dict:
    """The parsed TOML of a script; a syntax error or an unparsable value names the line."""
    text = _text(p)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScriptError(f"not valid TOML ({' '.join(str(e).split())})", file=str(p)) from None
    except (ValueError, RecursionError, MemoryError) as e:  # a 5 000-digit integer, arrays nested 500 deep
        line, key = locate_unparsable(text)
        what = ("arrays or tables nested too deeply" if isinstance(e, RecursionError)
                else "an integer of more than 4300 digits" if "digits" in str(e) else " ".join(str(e).split())[:100])
        raise ScriptError(f"line {line}: {what}", file=f"{p}:{line}", key=key,
                          allowed=f"integers of at most 4300 digits, nesting at most {MAX_NESTING} deep") from None


def read_script_csv(p: Path, max_rows: int, text_columns=(), *, blank_ok: bool = False) -> list:
    """[(line number, {column: float, or str for ``text_columns``})] of a CSV script of at most
    ``max_rows`` rows below its header; ``blank_ok``: an empty cell is left out of its row."""
    try:
        lines = data_lines(p, comments=("#",), what=WHAT, error=ScriptError)
    except ScriptError as e:
        raise _on_its_line(e, p) from None
    if len(lines) > max_rows + 1:
        raise ScriptError(f"too many rows ({len(lines) - 1})", file=str(p), value=len(lines) - 1,
                          allowed=f"at most {max_rows} target rows")
    if not lines:
        raise ScriptError(f"empty {WHAT}", file=str(p))
    rows = list(csv.reader(io.StringIO("\n".join(line for _, line in lines))))
    header = [h.strip() for h in rows[0]]
    if len(set(header)) != len(header):
        raise ScriptError(f"duplicate column in {WHAT} header", file=f"{p}:{lines[0][0]}", value=header)
    targets = []
    for (n, _), row in zip(lines[1:], rows[1:]):
        if len(row) != len(header):
            raise ScriptError(f"line {n} has {len(row)} fields, the header has {len(header)}",
                              file=f"{p}:{n}", value=row)
        t = {}
        for h, cell in zip(header, row):
            if h in text_columns:
                if cell.strip():
                    t[h] = cell.strip()
                continue
            if blank_ok and not cell.strip():
                continue
            try:
                t[h] = float(cell)
            except ValueError:
                raise ScriptError(f"line {n}, column {h!r}: not a number", file=f"{p}:{n}", key=h,
                                  value=cell.strip()) from None
        targets.append((n, t))
    if not targets:
        raise ScriptError(f"an {WHAT} needs at least one target row", file=str(p))
    return targets


def _target_index(key):
    if not key or not key.startswith("target["):
        return None
    try:
        return int(key[len("target["):key.index("]")])
    except ValueError:
        return None


def error_on_line(e: ScriptError, rows: list, p: Path) -> ScriptError:
    """The error of a CSV script's target named by its line and column instead of its index
    (``rows`` as :func:`read_script_csv` returns them)."""
    idx = _target_index(e.key)
    if idx is None or idx >= len(rows):
        return e
    n = rows[idx][0]
    col = e.key.split(".", 1)[1].replace("lambda.", "lambda_") if "." in e.key else None
    return ScriptError(f"line {n}: {e.message}", file=f"{p}:{n}", key=col, value=e.value, allowed=e.allowed)
