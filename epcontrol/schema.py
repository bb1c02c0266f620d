"""The config schema: frozen dataclasses as the schema of TOML tables, checked and converted.

A protocol's ``config_class`` is a frozen dataclass (tables map to nested dataclasses).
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

A leaf module (it imports only :mod:`epcontrol.errors`): :mod:`epcontrol.config`,
:mod:`epcontrol.protocols` and :mod:`epcontrol.sweeps.spec` build on it.

Size: one converter per supported field type, each with its one-line error; they share the message
helpers.
"""

from __future__ import annotations

import dataclasses
import math
import os
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePath
from typing import Any, Literal, Union, get_args, get_origin

from .errors import ConfigError, InputError

__all__ = ["INT_LIMIT", "META_KEYS", "RESERVED_KEYS", "ExperimentConfig", "UnknownKey", "check_schema", "from_dict",
           "init_fields", "is_stringish", "key_type", "moved_key", "moved_message", "to_dict", "type_hints",
           "unwrap_optional"]


#: Top-level keys that belong to the experiment rather than to the protocol.
META_KEYS = ("protocol", "name", "description")


#: Top-level keys a protocol's config class may not use.
RESERVED_KEYS = frozenset(META_KEYS + ("run",))


#: Largest magnitude of an ``int`` field (int32) whatever its own bounds: a count or size
#: beyond it can only overflow or never finish.
INT_LIMIT = 2**31 - 1


@dataclass(frozen=True)
class ExperimentConfig:
    """A loaded and validated experiment config."""

    name: str
    protocol: str
    description: str
    params: Any
    source: Path | None = None
    overrides: tuple[str, ...] = ()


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


_HINTS_CACHE: dict[type, dict[str, Any]] = {}


def type_hints(cls) -> dict[str, Any]:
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


def init_fields(cls) -> list[dataclasses.Field]:
    return [f for f in dataclasses.fields(cls) if f.init]


def _has_default(f: dataclasses.Field) -> bool:
    return f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING


def unwrap_optional(tp):
    if get_origin(tp) in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def moved_key(cls, name: str) -> str | None:
    """Where the key ``name`` of the config dataclass ``cls`` moved (a dotted path relative to
    ``cls``), from the class attribute ``MOVED_KEYS = {"mu": "law.mu", ...}`` (a value may be a
    ``(path, note)`` pair when the value changes too); None if it did not.  An old key is an
    error that names the new one (:func:`moved_message`), never accepted beside it."""
    new = getattr(cls, "MOVED_KEYS", {}).get(name)
    return new[0] if isinstance(new, tuple) else new


def _moved_note(cls, name: str) -> str | None:
    new = getattr(cls, "MOVED_KEYS", {}).get(name)
    return new[1] if isinstance(new, tuple) else None


def moved_message(old: str, new: str, note: str | None = None) -> str:
    return f"{old} moved to {new}" + (f" ({note})" if note else "")


class UnknownKey(LookupError):
    """A dotted key that names no field: ``walked`` (the parts that matched), ``allowed`` (the
    dotted keys possible there), ``not_table`` (True when ``walked`` names a value, not a table),
    ``moved`` (when the key moved, :func:`moved_key`: "<key> moved to <new key>")."""

    def __init__(self, walked, allowed, not_table=False, moved=None):
        super().__init__(".".join(walked))
        self.walked, self.allowed, self.not_table, self.moved = list(walked), list(allowed), not_table, moved


def key_type(schema, key: str):
    """The annotated type of the dotted ``key`` in the dataclass ``schema`` (``dict[str, T]``
    tables give T); raises :class:`UnknownKey` where the key leaves the schema."""
    tp = schema
    walked: list[str] = []
    parts = key.split(".")
    for i, part in enumerate(parts):
        tp = unwrap_optional(tp)
        if dataclasses.is_dataclass(tp):
            names = [f.name for f in init_fields(tp)]
            if part not in names:
                prefix = ".".join(walked)
                new = moved_key(tp, part)
                if new is not None:
                    new = moved_message(key, ".".join([*walked, new, *parts[i + 1:]]), _moved_note(tp, part))
                raise UnknownKey(walked, [f"{prefix}.{n}" if prefix else n for n in names], moved=new)
            tp = type_hints(tp)[part]
        elif get_origin(tp) is dict:
            tp = (get_args(tp) or (str, Any))[1]
        else:
            raise UnknownKey(walked, [".".join(walked)], not_table=True)
        walked.append(part)
    return tp


def _is_path_type(tp) -> bool:
    return isinstance(tp, type) and issubclass(tp, PurePath)


def is_stringish(tp) -> bool:
    """True if a field of type ``tp`` takes a string (used by ``--set`` parsing)."""
    tp = unwrap_optional(tp)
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
    for name, tp in type_hints(cls).items():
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


def _check_range(value, meta, *, file, key):
    bad = (
        ("gt" in meta and not value > meta["gt"])
        or ("ge" in meta and not value >= meta["ge"])
        or ("lt" in meta and not value < meta["lt"])
        or ("le" in meta and not value <= meta["le"])
    )
    if bad:
        raise ConfigError("value out of range", file=file, key=key, value=value, allowed=_range_text(meta))


def _convert(tp, value, *, file, key, meta, base_dir, default=None):
    """``value`` converted to ``tp``; ``default``: the field's default, whose values fill the keys
    a nested table leaves out (so a table overrides the field's default, not the class's)."""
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
                return _convert(a, value, file=file, key=key, meta=meta, base_dir=base_dir, default=default)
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
        from .data_files import expand_home

        p = expand_home(value, file=file, key=key)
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
        return from_dict(tp, value, file=file, prefix=key, base_dir=base_dir,
                         defaults=default if isinstance(default, tp) else None)

    raise TypeError(f"unsupported config field type {tp!r} (key {key!r})")


def from_dict(cls, data, *, file=None, prefix: str = "", base_dir=None, defaults=None):
    """Build the (frozen) dataclass ``cls`` from the nested dict ``data``, validating it.

    ``file`` names the source in error messages; relative ``Path`` fields are resolved
    against ``base_dir`` (default: the folder of ``file``, else the current folder).
    ``prefix`` is the dotted key of ``data`` inside the whole config.  ``defaults``: an
    instance of ``cls`` whose values stand for the keys ``data`` leaves out (a nested table
    overrides its field's default, e.g. ``law: MuscleLaw = field(default_factory=lambda:
    MuscleLaw(lc=0.03))``).  A key listed in ``cls.MOVED_KEYS`` is an error naming its new place.
    """
    if base_dir is None:
        base_dir = Path(file).parent if file is not None else Path.cwd()
    if not isinstance(data, Mapping):
        raise _TypeMismatch("expected a table", file=file, key=prefix or None, value=_shown(data))
    hints = type_hints(cls)
    fields = init_fields(cls)
    names = [f.name for f in fields]

    def dotted(k):
        return f"{prefix}.{k}" if prefix else str(k)

    for k in data:
        if k not in names:
            new = moved_key(cls, k)
            if new is not None:
                raise ConfigError(moved_message(dotted(k), dotted(new), _moved_note(cls, k)), file=file, key=dotted(k))
            raise ConfigError(
                "unknown key", file=file, key=dotted(k),
                allowed=", ".join(names) if names else "(no keys)",
            )
    kwargs = {}
    for f in fields:
        if f.name not in data:
            if defaults is None and not _has_default(f):
                raise ConfigError(
                    "missing required key", file=file, key=dotted(f.name),
                    allowed=_type_name(hints[f.name]),
                )
            # Relative paths in defaults are resolved like those in the file, so that a
            # resolved config reloaded from another folder gives the same parameters.
            default = _default(f, defaults)
            resolved = _absolutize(default, base_dir)
            if resolved is not default or defaults is not None:
                kwargs[f.name] = resolved
            continue
        nested = dataclasses.is_dataclass(unwrap_optional(hints[f.name]))
        kwargs[f.name] = _convert(
            hints[f.name], data[f.name], file=file, key=dotted(f.name),
            meta=dict(f.metadata), base_dir=base_dir,
            default=_default(f, defaults) if nested and (defaults is not None or _has_default(f)) else None,
        )
    try:
        return cls(**kwargs)
    except ConfigError as e:
        if e.file is not None:
            raise
        raise ConfigError(_bare_message(e), file=file, key=_join_key(prefix, _field_key(cls, e.key)),
                          value=e.value, allowed=e.allowed) from e
    except InputError as e:
        if e.file is not None:  # an error in a file the config names (e.g. a script): keep it
            raise
        raise ConfigError(_bare_message(e), file=file, key=_join_key(prefix, _field_key(cls, e.key)),
                          value=e.value, allowed=e.allowed) from e
    except ValueError as e:
        raise ConfigError(_one_line(e), file=file, key=prefix or None) from e


def _default(f: dataclasses.Field, defaults=None):
    """The default of field ``f``: from the instance ``defaults`` if given, else the field's own."""
    if defaults is not None:
        return getattr(defaults, f.name)
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()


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


def _field_key(cls, key):
    """``key`` without the ``Owner.`` that :mod:`epcontrol.checks` puts before a field's name
    (``MuscleLaw.stretch`` in ``[law]`` is the config key ``law.stretch``)."""
    owner = f"{cls.__name__}."
    return key[len(owner):] if isinstance(key, str) and key.startswith(owner) else key


def _join_key(prefix, key):
    if key is None:
        return prefix or None
    return f"{prefix}.{key}" if prefix else str(key)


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
