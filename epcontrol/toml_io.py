"""TOML in and out for configs: :func:`read_toml` (one-line errors naming line and column, refusing
over-long integers and over-deep nesting) and :func:`dumps_toml` (the resolved configs)."""

from __future__ import annotations

import datetime as _dt
import math
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path, PurePath

from .errors import ConfigError
from .schema import _one_line, _plain

__all__ = ["MAX_NESTING", "dumps_toml", "locate_unparsable", "read_toml"]

_TOML_POS_RE = re.compile(r"\s*\(at line (\d+), column (\d+)\)\s*$")


_BARE_KEY_RE = re.compile(r"[A-Za-z0-9_-]+")


def _toml_key(key) -> str:
    key = str(key)
    return key if _BARE_KEY_RE.fullmatch(key) else _toml_str(key)


def _toml_str(s: str) -> str:
    out = ['"']
    for ch in s:
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif ch == "\r":
            out.append("\\r")
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, PurePath):
        return _toml_str(str(v))
    if isinstance(v, (_dt.datetime, _dt.date, _dt.time)):
        return v.isoformat()
    if isinstance(v, (list, tuple)):
        items = [_toml_value(x) for x in v if x is not None]
        return "[" + ", ".join(items) + "]"
    if isinstance(v, Mapping):
        items = [f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items() if x is not None]
        return "{" + ", ".join(items) + "}" if items else "{}"
    v = _plain(v)
    if isinstance(v, (bool, int, float, str, list, tuple, Mapping)):
        return _toml_value(v)
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dumps_toml(data: Mapping) -> str:
    """Serialise a nested dict of str/int/float/bool/lists (and tables) to TOML text.

    ``None`` values are left out (TOML has no null).  Nested dicts become ``[a.b]`` tables;
    dicts inside lists become inline tables.
    """
    lines: list[str] = []

    def emit(table: Mapping, path: list[str]):
        scalars = [(k, v) for k, v in table.items() if v is not None and not isinstance(v, Mapping)]
        tables = [(k, v) for k, v in table.items() if isinstance(v, Mapping)]
        if path and (scalars or not tables):
            if lines:
                lines.append("")
            lines.append("[" + ".".join(_toml_key(p) for p in path) + "]")
        for k, v in scalars:
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
        for k, v in tables:
            emit(v, path + [str(k)])

    emit(data, [])
    return "\n".join(lines) + "\n"


def read_toml(path) -> dict:
    """Parse a TOML file; errors become one-line :class:`ConfigError` naming line and column."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError("config file not found", file=str(path)) from None
    except IsADirectoryError:
        raise ConfigError("expected a config file, found a folder", file=str(path)) from None
    except OSError as e:
        raise ConfigError(f"cannot read config file: {e.strerror or e}", file=str(path)) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise ConfigError(f"line {line}: not UTF-8 text (byte {e.start}: 0x{raw[e.start]:02x}); save it as UTF-8",
                          file=f"{path}:{line}") from None
    if text.startswith("\ufeff"):  # a byte-order mark (Windows editors)
        text = text[1:]
    try:
        return tomllib.loads(text)
    except (ValueError, RecursionError, MemoryError) as e:
        if isinstance(e, tomllib.TOMLDecodeError):
            raise _toml_error(e, path) from None
        line, key = locate_unparsable(text)
        what = ("arrays or tables nested too deeply" if isinstance(e, RecursionError)
                else "an integer of more than 4300 digits" if "digits" in str(e) else _one_line(e)[:100])
        raise ConfigError(f"invalid TOML at line {line}: {what}", file=str(path), key=key,
                          allowed=f"integers of at most 4300 digits, nesting at most {MAX_NESTING} deep") from None


#: arrays / inline tables nested deeper than this are refused (tomllib recurses per level)
MAX_NESTING = 100


def locate_unparsable(text: str) -> tuple[int | str, str | None]:
    """``(line, dotted key)`` of the first over-long integer or over-deep nesting in ``text``
    (an approximate scan, for the error message only)."""
    table, key, depth = "", None, 0
    for n, line in enumerate(text.splitlines(), start=1):
        code = line.split("#", 1)[0]
        if depth == 0:
            m = re.match(r"\s*\[\[?\s*([^\[\]]+?)\s*\]\]?\s*$", code)
            if m:
                table = m.group(1).strip().strip('"') + "."
                continue
            m = re.match(r"\s*([A-Za-z0-9_.\-\"' ]+?)\s*=", code)
            if m:
                key = table + m.group(1).strip().strip('"\'')
        if re.search(r"\d{4301,}", code.replace("_", "")):
            return n, key
        for ch in code:
            depth += 1 if ch in "[{" else -1 if ch in "]}" else 0
            if depth > MAX_NESTING:
                return n, key
        depth = max(depth, 0)
    return "?", key


def _toml_error(e, path) -> ConfigError:
    msg = _one_line(e)
    m = _TOML_POS_RE.search(msg)
    if m:
        reason = msg[: m.start()].strip()
        where = f"line {m.group(1)}, column {m.group(2)}"
    else:
        reason, where = msg, "end of file" if "end of document" in msg else "unknown position"
        reason = re.sub(r"\s*\(at end of document\)\s*$", "", reason)
    return ConfigError(f"invalid TOML at {where}: {reason}", file=str(path))
