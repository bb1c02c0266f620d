"""Experiment configs: TOML files -> validated, frozen dataclasses.

A config file looks like::

    protocol = "pair_equilibrium"      # required: a registered protocol
    name = "pair_equilibrium"          # optional (default: the file's stem)
    description = "..."                # optional
    refinement = 2                     # everything else belongs to the protocol ...
    [model]                            # ... and is checked against its ``config_class``
    passive = true

    [run]                              # written by epcontrol into resolved configs;
    epcontrol_version = "0.1.0"        # ignored on load

The protocol's ``config_class`` is a frozen dataclass (tables map to nested dataclasses).
Supported field types: ``float`` (an int is accepted; NaN and +-inf, and integers beyond the
float range, are always rejected), ``int`` (not bool; |value| <= 2**31 - 1 whatever the field's
own bounds, :data:`INT_LIMIT`), ``bool``, ``str``, ``Literal[...]``, ``list[T]`` / ``tuple[T, ...]`` /
``tuple[T1, T2]``, ``dict[str, T]``, ``X | None``, a nested dataclass and ``pathlib.Path``
(relative to the config file's folder).  Per-field checks go in the field's metadata::

    stiffness: float = field(default=1.0, metadata={"gt": 0, "unit": "Pa", "doc": "..."})
    mesh: Path = field(default=Path("bar.msh"), metadata={"exists": True})

``gt``/``ge``/``lt``/``le`` apply to scalars and to every element of a list; ``min_len`` /
``max_len`` to the length of a list.  A ``__post_init__`` raising ``ValueError`` (e.g. a
:class:`~epcontrol.errors.ParameterError`) is reported as a config error for that table.

Every error is a :class:`~epcontrol.errors.ConfigError` whose message is one line::

    <file>: key '<dotted.key>': <what is wrong> (got <value>) -- allowed: <...>
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import os
import re
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path, PurePath
from typing import Any, Literal, Union, get_args, get_origin

from .errors import ConfigError, InputError

__all__ = [
    "ExperimentConfig",
    "META_KEYS",
    "RESERVED_KEYS",
    "apply_override",
    "check_schema",
    "config_from_dict",
    "dumps_toml",
    "from_dict",
    "load_config",
    "parse_override",
    "read_toml",
    "run_environment",
    "safe_name",
    "shipped_configs",
    "to_dict",
    "write_resolved",
]

#: Top-level keys that belong to the experiment rather than to the protocol.
META_KEYS = ("protocol", "name", "description")
#: Top-level keys a protocol's config class may not use.
RESERVED_KEYS = frozenset(META_KEYS + ("run",))

#: Largest magnitude of an ``int`` field (int32) whatever its own bounds: a count or size
#: beyond it can only overflow or never finish.
INT_LIMIT = 2**31 - 1

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]*$")
_TOML_POS_RE = re.compile(r"\s*\(at line (\d+), column (\d+)\)\s*$")


# --------------------------------------------------------------------------------------
# The experiment config
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ExperimentConfig:
    """A loaded and validated experiment config."""

    name: str
    protocol: str
    description: str
    params: Any
    source: Path | None = None
    overrides: tuple[str, ...] = ()


# --------------------------------------------------------------------------------------
# Helpers for messages
# --------------------------------------------------------------------------------------
class _Shown:
    """Wraps a value whose repr is too long for a one-line message."""

    def __init__(self, value, limit=80):
        text = repr(value)
        self.text = text if len(text) <= limit else text[: limit - 3] + "..."
        self.value = value

    def __repr__(self):
        return self.text


def _shown(value):
    return _Shown(value) if len(repr(value)) > 80 else value


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


class _TypeMismatch(ConfigError):
    """The value has the wrong type (as opposed to failing a range/choice check)."""


def _bare_message(err: InputError) -> str:
    """The ``message`` an :class:`InputError` was built from (without file/key/got/allowed)."""
    text = str(err)
    if getattr(err, "file", None) is not None and text.startswith(f"{err.file}: "):
        text = text[len(f"{err.file}: ") :]
    if getattr(err, "key", None) is not None and text.startswith(f"key '{err.key}': "):
        text = text[len(f"key '{err.key}': ") :]
    if getattr(err, "allowed", None) is not None and text.endswith(f" -- allowed: {err.allowed}"):
        text = text[: -len(f" -- allowed: {err.allowed}")]
    if getattr(err, "value", None) is not None and text.endswith(f" (got {err.value!r})"):
        text = text[: -len(f" (got {err.value!r})")]
    return text


def _type_name(tp) -> str:
    origin = get_origin(tp)
    if tp is type(None):
        return "none"
    if origin in (Union, types.UnionType):
        return " | ".join(_type_name(a) for a in get_args(tp))
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin in (list, Sequence):
        (arg,) = get_args(tp) or (Any,)
        return f"list of {_type_name(arg)}"
    if origin is tuple:
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"list of {_type_name(args[0])}"
        return f"list of {len(args)} items [" + ", ".join(_type_name(a) for a in args) + "]"
    if origin is dict:
        return f"table of {_type_name(get_args(tp)[1])}"
    if dataclasses.is_dataclass(tp):
        return "table"
    if isinstance(tp, type) and issubclass(tp, PurePath):
        return "path (string)"
    if tp is float:
        return "float"
    if tp is int:
        return "integer"
    if tp is bool:
        return "boolean (true/false)"
    if tp is str:
        return "string"
    return getattr(tp, "__name__", str(tp))


def _range_text(meta) -> str | None:
    parts = []
    for k, op in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
        if k in meta:
            parts.append(f"{op} {meta[k]}")
    if not parts:
        return None
    unit = meta.get("unit")
    return " and ".join(parts) + (f" [{unit}]" if unit else "")


# --------------------------------------------------------------------------------------
# Schema introspection
# --------------------------------------------------------------------------------------
_HINTS_CACHE: dict[type, dict[str, Any]] = {}


def _hints(cls) -> dict[str, Any]:
    try:
        return _HINTS_CACHE[cls]
    except KeyError:
        pass
    try:
        hints = typing.get_type_hints(cls)
    except Exception:  # unresolvable forward references: use what is there
        hints = {}
    out = {}
    for f in dataclasses.fields(cls):
        tp = hints.get(f.name, f.type)
        if isinstance(tp, str):
            raise TypeError(
                f"{cls.__qualname__}.{f.name}: cannot resolve the annotation {tp!r}; "
                "define the config dataclass at module level"
            )
        out[f.name] = tp
    _HINTS_CACHE[cls] = out
    return out


def _init_fields(cls) -> list[dataclasses.Field]:
    return [f for f in dataclasses.fields(cls) if f.init]


def _has_default(f: dataclasses.Field) -> bool:
    return f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING


def _unwrap_optional(tp):
    if get_origin(tp) in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def _is_path_type(tp) -> bool:
    return isinstance(tp, type) and issubclass(tp, PurePath)


def _is_stringish(tp) -> bool:
    """True if a field of type ``tp`` takes a string (used by ``--set`` parsing)."""
    tp = _unwrap_optional(tp)
    if tp is str or _is_path_type(tp):
        return True
    if get_origin(tp) is Literal:
        return all(isinstance(a, str) for a in get_args(tp))
    return False


def check_schema(cls, *, _seen=None) -> None:
    """Raise ``TypeError`` if ``cls`` is not a dataclass made of supported field types."""
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise TypeError(f"config class must be a dataclass, got {cls!r}")
    _seen = set() if _seen is None else _seen
    if cls in _seen:
        return
    _seen.add(cls)
    for name, tp in _hints(cls).items():
        _check_type(tp, f"{cls.__qualname__}.{name}", _seen)


def _check_type(tp, where, seen):
    origin = get_origin(tp)
    if tp in (float, int, bool, str, Any, object) or _is_path_type(tp) or tp is type(None):
        return
    if origin is Literal:
        return
    if origin in (Union, types.UnionType, list, tuple, Sequence, dict):
        for a in get_args(tp):
            if a is not Ellipsis:
                _check_type(a, where, seen)
        return
    if dataclasses.is_dataclass(tp):
        check_schema(tp, _seen=seen)
        return
    raise TypeError(f"{where}: unsupported config field type {tp!r}")


# --------------------------------------------------------------------------------------
# dict -> dataclass
# --------------------------------------------------------------------------------------
def _check_range(value, meta, *, file, key):
    bad = (
        ("gt" in meta and not value > meta["gt"])
        or ("ge" in meta and not value >= meta["ge"])
        or ("lt" in meta and not value < meta["lt"])
        or ("le" in meta and not value <= meta["le"])
    )
    if bad:
        raise ConfigError("value out of range", file=file, key=key, value=value, allowed=_range_text(meta))


def _convert(tp, value, *, file, key, meta, base_dir):
    origin = get_origin(tp)

    if tp is Any or tp is object:
        return value

    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        members = [a for a in args if a is not type(None)]
        for a in members:
            try:
                return _convert(a, value, file=file, key=key, meta=meta, base_dir=base_dir)
            except _TypeMismatch:
                continue
        raise _TypeMismatch(f"expected {_type_name(tp)}", file=file, key=key, value=_shown(value))

    if tp is bool:
        if not isinstance(value, bool):
            raise _TypeMismatch("expected a boolean (true/false)", file=file, key=key, value=_shown(value))
        return value

    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _TypeMismatch("expected an integer", file=file, key=key, value=_shown(value))
        _check_range(value, meta, file=file, key=key)
        if not -INT_LIMIT <= value <= INT_LIMIT:  # counts and sizes: 2**62 cells never finish
            raise ConfigError("integer too large", file=file, key=key, value=_shown(value),
                              allowed=_range_text(meta) or f"|value| <= {INT_LIMIT}")
        return value

    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _TypeMismatch("expected a float", file=file, key=key, value=_shown(value))
        try:
            value = float(value)
        except OverflowError:  # an integer beyond the float range (TOML integers are unbounded here)
            raise ConfigError("number too large", file=file, key=key, value=_shown(value),
                              allowed=_range_text(meta) or "finite floats") from None
        if not math.isfinite(value):
            raise ConfigError(
                "expected a finite number", file=file, key=key, value=value,
                allowed=_range_text(meta) or "finite floats",
            )
        _check_range(value, meta, file=file, key=key)
        return value

    if tp is str:
        if not isinstance(value, str):
            raise _TypeMismatch("expected a string", file=file, key=key, value=_shown(value))
        return value

    if _is_path_type(tp):
        if isinstance(value, PurePath):
            value = str(value)
        if not isinstance(value, str):
            raise _TypeMismatch("expected a path (string)", file=file, key=key, value=_shown(value))
        if not value:
            raise ConfigError("expected a non-empty path", file=file, key=key, value=value)
        p = Path(value).expanduser()
        if not p.is_absolute():
            p = Path(base_dir) / p
        p = Path(os.path.abspath(p))
        try:
            exists = p.exists()
        except OSError as e:  # e.g. a file name too long for the file system
            raise ConfigError(f"invalid path ({e.strerror or e})", file=file, key=key, value=_shown(value),
                              allowed="a path the file system accepts") from None
        if meta.get("exists") and not exists:
            raise ConfigError(
                f"path does not exist: {p}", file=file, key=key, value=value,
                allowed="an existing path (relative paths are resolved against the config file's folder)",
            )
        return tp(p) if tp is not Path else p

    if origin is Literal:
        choices = get_args(tp)
        for c in choices:
            if value == c and type(value) is type(c):
                return c
        # A type mismatch (not a range error) so that ``Literal[...] | float`` tries float next.
        raise _TypeMismatch(
            "invalid choice", file=file, key=key, value=_shown(value),
            allowed=", ".join(repr(c) for c in choices),
        )

    if origin in (list, Sequence, tuple):
        args = get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise _TypeMismatch(f"expected {_type_name(tp)}", file=file, key=key, value=_shown(value))
        if origin is tuple and args and not (len(args) == 2 and args[1] is Ellipsis):
            if len(value) != len(args):
                raise ConfigError(
                    f"expected a list of exactly {len(args)} items", file=file, key=key,
                    value=_shown(value), allowed=_type_name(tp),
                )
            elem_types = list(args)
        else:
            elem_types = [args[0] if args else Any] * len(value)
        if "min_len" in meta and len(value) < meta["min_len"]:
            raise ConfigError(
                f"expected at least {meta['min_len']} items", file=file, key=key, value=_shown(value)
            )
        if "max_len" in meta and len(value) > meta["max_len"]:
            raise ConfigError(
                f"expected at most {meta['max_len']} items", file=file, key=key, value=_shown(value)
            )
        items = [
            _convert(et, v, file=file, key=f"{key}[{i}]", meta=meta, base_dir=base_dir)
            for i, (et, v) in enumerate(zip(elem_types, value))
        ]
        return tuple(items) if origin is tuple else items

    if origin is dict:
        _kt, vt = get_args(tp) or (str, Any)
        if not isinstance(value, Mapping):
            raise _TypeMismatch(f"expected {_type_name(tp)}", file=file, key=key, value=_shown(value))
        out = {}
        for k, v in value.items():
            sub = f"{key}.{k}" if key else str(k)
            if dataclasses.is_dataclass(vt):
                out[k] = from_dict(vt, v, file=file, prefix=sub, base_dir=base_dir)
            else:
                out[k] = _convert(vt, v, file=file, key=sub, meta=meta, base_dir=base_dir)
        return out

    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        return from_dict(tp, value, file=file, prefix=key, base_dir=base_dir)

    raise TypeError(f"unsupported config field type {tp!r} (key {key!r})")


def from_dict(cls, data, *, file=None, prefix: str = "", base_dir=None):
    """Build the (frozen) dataclass ``cls`` from the nested dict ``data``, validating it.

    ``file`` names the source in error messages; relative ``Path`` fields are resolved
    against ``base_dir`` (default: the folder of ``file``, else the current folder).
    ``prefix`` is the dotted key of ``data`` inside the whole config.
    """
    if base_dir is None:
        base_dir = Path(file).parent if file is not None else Path.cwd()
    if not isinstance(data, Mapping):
        raise _TypeMismatch("expected a table", file=file, key=prefix or None, value=_shown(data))
    hints = _hints(cls)
    fields = _init_fields(cls)
    names = [f.name for f in fields]

    def dotted(k):
        return f"{prefix}.{k}" if prefix else str(k)

    for k in data:
        if k not in names:
            raise ConfigError(
                "unknown key", file=file, key=dotted(k),
                allowed=", ".join(names) if names else "(no keys)",
            )
    kwargs = {}
    for f in fields:
        if f.name not in data:
            if not _has_default(f):
                raise ConfigError(
                    "missing required key", file=file, key=dotted(f.name),
                    allowed=_type_name(hints[f.name]),
                )
            # Relative paths in defaults are resolved like those in the file, so that a
            # resolved config reloaded from another folder gives the same parameters.
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            resolved = _absolutize(default, base_dir)
            if resolved is not default:
                kwargs[f.name] = resolved
            continue
        kwargs[f.name] = _convert(
            hints[f.name], data[f.name], file=file, key=dotted(f.name),
            meta=dict(f.metadata), base_dir=base_dir,
        )
    try:
        return cls(**kwargs)
    except ConfigError as e:
        if e.file is not None:
            raise
        raise ConfigError(_bare_message(e), file=file, key=_join_key(prefix, e.key),
                          value=e.value, allowed=e.allowed) from e
    except InputError as e:
        if e.file is not None:  # an error in a file the config names (e.g. a script): keep it
            raise
        raise ConfigError(_bare_message(e), file=file, key=_join_key(prefix, e.key),
                          value=e.value, allowed=e.allowed) from e
    except ValueError as e:
        raise ConfigError(_one_line(e), file=file, key=prefix or None) from e


def _absolutize(value, base_dir):
    """``value`` with relative paths made absolute against ``base_dir`` (same object if none)."""
    if isinstance(value, PurePath):
        if Path(value).is_absolute():
            return value
        return type(value)(os.path.abspath(Path(base_dir) / value))
    if isinstance(value, (list, tuple)):
        items = [_absolutize(v, base_dir) for v in value]
        if all(a is b for a, b in zip(items, value)):
            return value
        return type(value)(items) if isinstance(value, tuple) else items
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        changes = {}
        for f in dataclasses.fields(value):
            if f.init:
                old = getattr(value, f.name)
                new = _absolutize(old, base_dir)
                if new is not old:
                    changes[f.name] = new
        return dataclasses.replace(value, **changes) if changes else value
    return value


def _join_key(prefix, key):
    if key is None:
        return prefix or None
    return f"{prefix}.{key}" if prefix else str(key)


# --------------------------------------------------------------------------------------
# dataclass -> dict -> TOML
# --------------------------------------------------------------------------------------
def _plain(value):
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value) if f.init}
    if isinstance(value, PurePath):
        return str(value)
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "item") and callable(value.item) and not isinstance(value, (str, bytes)):
        try:
            return value.item()  # numpy scalar
        except Exception:
            pass
    if hasattr(value, "tolist") and callable(value.tolist):
        return value.tolist()  # numpy array
    return value


def to_dict(config) -> dict:
    """A plain nested dict of ``config`` (all fields, defaults included; Paths as str).

    For an :class:`ExperimentConfig` it is the TOML layout: ``protocol``, ``name``,
    ``description``, then the protocol's parameters at top level.
    """
    if isinstance(config, ExperimentConfig):
        out = {"protocol": config.protocol, "name": config.name, "description": config.description}
        out.update(_plain(config.params))
        return out
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        return _plain(config)
    if isinstance(config, Mapping):
        return _plain(config)
    raise TypeError(f"to_dict expects a dataclass instance, got {type(config).__name__}")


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


def run_environment() -> dict:
    """What makes a run reproducible bit for bit besides the config: the linear-solver
    back-end (``EPCONTROL_LINEAR_SOLVER``, default SuperLU), the BLAS/OpenMP thread counts and
    the numerical library versions (same seed + same back-end + same threads => identical
    results; other thread counts agree to round-off)."""
    import platform

    import numpy
    import scipy

    out = {"linear_solver": (os.environ.get("EPCONTROL_LINEAR_SOLVER") or "superlu").lower(),
           "numpy": numpy.__version__, "scipy": scipy.__version__, "python": platform.python_version(),
           "cpu_count": os.cpu_count() or 0}
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        if os.environ.get(var):
            out[var] = os.environ[var]
    try:
        from threadpoolctl import threadpool_info

        out["blas_threads"] = [f"{p.get('internal_api')} {p.get('num_threads')}" for p in threadpool_info()]
    except Exception:  # noqa: BLE001 -- optional: threadpoolctl missing or failing
        pass
    return out


def write_resolved(config: ExperimentConfig, path) -> Path:
    """Write the fully resolved ``config`` (defaults included) as TOML, plus a ``[run]`` table
    (version, source, overrides, time and :func:`run_environment`)."""
    from . import __version__

    data = to_dict(config)
    data["run"] = {
        "epcontrol_version": __version__,
        "source": str(config.source) if config.source is not None else "",
        "overrides": list(config.overrides),
        "timestamp": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        **run_environment(),
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(dumps_toml(data), encoding="utf-8")
    os.replace(tmp, path)
    return path


# --------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------
def _experiments_dir():
    return resources.files("epcontrol") / "experiments"


def shipped_configs(subfolder: str | None = None) -> dict[str, Any]:
    """Names of the TOML files shipped in ``epcontrol/experiments`` (or its ``subfolder``, e.g.
    "sweeps") -> their resource."""
    out = {}
    folder = _experiments_dir() if subfolder is None else _experiments_dir() / subfolder
    try:
        entries = list(folder.iterdir())
    except (FileNotFoundError, NotADirectoryError, OSError):
        return out
    for entry in sorted(entries, key=lambda e: e.name):
        if entry.name.endswith(".toml") and not entry.name.startswith("."):
            out[entry.name[: -len(".toml")]] = entry
    return out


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
        line, key = _locate_unparsable(text)
        what = ("arrays or tables nested too deeply" if isinstance(e, RecursionError)
                else "an integer of more than 4300 digits" if "digits" in str(e) else _one_line(e)[:100])
        raise ConfigError(f"invalid TOML at line {line}: {what}", file=str(path), key=key,
                          allowed=f"integers of at most 4300 digits, nesting at most {MAX_NESTING} deep") from None


#: arrays / inline tables nested deeper than this are refused (tomllib recurses per level)
MAX_NESTING = 100


def _locate_unparsable(text: str) -> tuple[int | str, str | None]:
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


def _resolve_source(path_or_name) -> Path:
    """A path to a .toml file, or a bare name of a shipped config."""
    if isinstance(path_or_name, PurePath):
        return Path(path_or_name)
    text = str(path_or_name)
    p = Path(text)
    try:
        is_file = p.is_file()
    except OSError as e:  # e.g. a name too long for the file system
        raise ConfigError(f"invalid config path ({e.strerror or e})", value=_shown(text)) from None
    looks_like_path = text.endswith(".toml") or "/" in text or os.sep in text or is_file
    if looks_like_path:
        return p
    shipped = shipped_configs()
    if text in shipped:
        entry = shipped[text]
        if isinstance(entry, Path):
            return entry
        # Not on the file system (e.g. a zipped install): extract to a temporary file.
        with resources.as_file(entry) as real:
            return Path(real)
    raise ConfigError(
        "no such config file or shipped config", file=None, key=None, value=text,
        allowed="a path to a .toml file, or one of: " + (", ".join(shipped) or "(none shipped)"),
    )


def parse_override(text: str, *, file=None) -> tuple[str, Any, str]:
    """Split ``KEY=VALUE``; VALUE parsed as a TOML value, else kept as a string.

    Returns ``(key, parsed_value, raw_value_text)``.
    """
    if not isinstance(text, str) or "=" not in text:
        raise ConfigError("--set expects KEY=VALUE", file=file, value=text, allowed="e.g. model.refinement=2")
    key, raw = text.split("=", 1)
    key, raw = key.strip(), raw.strip()
    if not key or any(not part.strip() for part in key.split(".")):
        raise ConfigError("--set has an empty key", file=file, value=text, allowed="KEY=VALUE with a dotted KEY")
    try:
        parsed = tomllib.loads("v = " + raw)
        value = parsed["v"] if list(parsed) == ["v"] else raw
    except tomllib.TOMLDecodeError:
        value = raw
    except (ValueError, RecursionError, MemoryError) as e:  # 5 000 digits, arrays nested 500 deep
        what = ("arrays or tables nested too deeply" if isinstance(e, RecursionError)
                else "an integer of more than 4300 digits")
        raise ConfigError(f"--set value not usable: {what}", file=file, key=key,
                          value=raw[:40] + ("..." if len(raw) > 40 else ""),
                          allowed=f"integers of at most 4300 digits, nesting at most {MAX_NESTING} deep") from None
    return key, value, raw


def _schema_for(raw: Mapping, file):
    from . import protocols

    name = raw.get("protocol")
    if name is None:
        raise ConfigError("missing required key", file=file, key="protocol",
                          allowed=", ".join(sorted(protocols.REGISTRY)) or "(none registered)")
    if not isinstance(name, str):
        raise ConfigError("expected a string", file=file, key="protocol", value=_shown(name))
    return protocols.get(name, file=file).config_class


def apply_override(raw: Mapping, override: str, file=None, *, schema=None) -> dict:
    """Return a copy of the raw config dict with one ``KEY=VALUE`` override applied.

    ``KEY`` is a dotted path that must name a field of the schema (the protocol's config
    class, found from ``raw["protocol"]`` unless ``schema`` is given) or one of
    ``protocol``, ``name``, ``description``.  If the field takes a string, VALUE is
    taken literally when it does not parse as a TOML string (``--set label=nan``).
    """
    key, value, raw_text = parse_override(override, file=file)
    parts = key.split(".")
    out = _deepcopy_tables(raw)

    if parts[0] in META_KEYS:
        if len(parts) != 1:
            raise ConfigError("unknown key (from --set)", file=file, key=key, allowed=", ".join(META_KEYS))
        out[parts[0]] = value if isinstance(value, str) else raw_text
        return out

    cls = schema if schema is not None else _schema_for(out, file)
    tp = cls
    walked: list[str] = []
    for i, part in enumerate(parts):
        tp = _unwrap_optional(tp)
        if dataclasses.is_dataclass(tp):
            names = [f.name for f in _init_fields(tp)]
            if part not in names:
                prefix = ".".join(walked)
                allowed = [f"{prefix}.{n}" if prefix else n for n in names]
                if not walked:
                    allowed = list(META_KEYS) + allowed
                raise ConfigError("unknown key (from --set)", file=file, key=key,
                                  allowed=", ".join(allowed) or "(no keys)")
            tp = _hints(tp)[part]
        elif get_origin(tp) is dict:
            tp = (get_args(tp) or (str, Any))[1]
        else:
            raise ConfigError(
                f"'{'.'.join(walked)}' is not a table (from --set)", file=file, key=key,
                allowed=f"'{'.'.join(walked)}' itself",
            )
        walked.append(part)

    if _is_stringish(tp) and not isinstance(value, str):
        value = raw_text

    node = out
    for i, part in enumerate(parts[:-1]):
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        elif not isinstance(child, dict):
            raise ConfigError("expected a table", file=file, key=".".join(parts[: i + 1]), value=_shown(child))
        node = child
    node[parts[-1]] = value
    return out


def _deepcopy_tables(d):
    if isinstance(d, Mapping):
        return {k: _deepcopy_tables(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_deepcopy_tables(v) for v in d]
    return d


def _override_keys(overrides):
    keys = []
    for ov in overrides:
        if isinstance(ov, str) and "=" in ov:
            keys.append(ov.split("=", 1)[0].strip())
    return keys


def safe_name(text: str) -> str:
    """A results-folder name from ``text`` (a file stem): accents dropped (NFKD), every other
    character outside letters, digits and ``. _ + -`` made ``_``; ``experiment`` if nothing is left."""
    import unicodedata

    ascii_text = unicodedata.normalize("NFKD", str(text)).encode("ascii", "ignore").decode("ascii")
    out = re.sub(r"[^A-Za-z0-9._+-]+", "_", ascii_text).strip("._")
    return out[:100] if out and _NAME_RE.fullmatch(out[:100]) else "experiment"


def config_from_dict(raw: Mapping, *, file=None, source=None, name=None, overrides=(), base_dir=None):
    """Validate an already parsed config dict (see :func:`load_config`)."""
    from . import protocols

    label = str(file) if file is not None else "<config>"
    data = dict(raw)
    data.pop("run", None)
    proto_name = data.pop("protocol", None)
    if proto_name is None:
        raise ConfigError("missing required key", file=label, key="protocol",
                          allowed=", ".join(sorted(protocols.REGISTRY)) or "(none registered)")
    if not isinstance(proto_name, str):
        raise ConfigError("expected a string", file=label, key="protocol", value=_shown(proto_name))
    protocol = protocols.get(proto_name, file=label)

    if "name" in data:
        exp_name = data.pop("name")
    else:  # from the file name, which may hold spaces or accents: made safe
        exp_name = safe_name(name) if name is not None else "experiment"
    if not isinstance(exp_name, str) or not _NAME_RE.fullmatch(exp_name) or exp_name in (".", ".."):
        raise ConfigError(
            "invalid experiment name", file=label, key="name", value=_shown(exp_name),
            allowed="letters, digits and . _ + - (it names the results folder)",
        )
    description = data.pop("description", "")
    if not isinstance(description, str):
        raise ConfigError("expected a string", file=label, key="description", value=_shown(description))

    if base_dir is None:
        base_dir = Path(file).parent if file is not None else Path.cwd()
    try:
        params = from_dict(protocol.config_class, data, file=label, base_dir=base_dir)
    except ConfigError as e:
        # Say so when the offending key came from --set.
        key = e.key or ""
        hit = [k for k in _override_keys(overrides) if key == k or key.startswith(k + ".") or key.startswith(k + "[")]
        if hit and e.file == label:
            raise ConfigError(_bare_message(e), file=f"{label} (--set {hit[-1]})", key=e.key,
                              value=e.value, allowed=e.allowed) from None
        raise
    return ExperimentConfig(
        name=exp_name, protocol=proto_name, description=description, params=params,
        source=None if source is None else Path(source), overrides=tuple(overrides),
    )


def load_config(path_or_name, overrides: Sequence[str] = ()) -> ExperimentConfig:
    """Load, override (``KEY=VALUE`` strings) and validate an experiment config.

    ``path_or_name`` is a path to a ``.toml`` file or the bare name of a shipped config
    (``epcontrol/experiments/<name>.toml``).  Raises :class:`ConfigError` on any problem.
    """
    if isinstance(overrides, str):
        overrides = (overrides,)
    path = _resolve_source(path_or_name)
    label = str(path)
    raw = read_toml(path)
    for ov in overrides:
        raw = apply_override(raw, ov, label)
    source = Path(os.path.abspath(path))
    return config_from_dict(raw, file=label, source=source, name=path.stem,
                            overrides=tuple(overrides), base_dir=source.parent)
