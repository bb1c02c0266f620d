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

The protocol's ``config_class`` is a frozen dataclass checked and converted by
:mod:`epcontrol.schema` (field types, metadata ``gt``/``unit``/…, one-line errors); TOML is read and
written by :mod:`epcontrol.toml_io`.  This module loads a file or a shipped config, applies
``--set`` overrides and writes the resolved config of a run.
"""

from __future__ import annotations

import datetime as _dt
import os
import re
import tomllib
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path, PurePath
from typing import Any

from .errors import ConfigError
from .schema import (META_KEYS, RESERVED_KEYS, ExperimentConfig, UnknownKey, _bare_message, _shown,
                     check_schema, from_dict, is_stringish, key_type, to_dict)
from .toml_io import MAX_NESTING, dumps_toml, read_toml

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
    "needed_datasets",
    "parse_override",
    "read_toml",
    "run_environment",
    "safe_name",
    "shipped_configs",
    "to_dict",
    "write_resolved",
]


_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]*$")


# --------------------------------------------------------------------------------------
# dataclass -> dict -> TOML
# --------------------------------------------------------------------------------------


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
    try:
        tp = key_type(cls, key)
    except UnknownKey as e:
        if e.moved is not None:
            raise ConfigError(f"{e.moved} (from --set)", file=file, key=key) from None
        if e.not_table:
            raise ConfigError(f"'{'.'.join(e.walked)}' is not a table (from --set)", file=file, key=key,
                              allowed=f"'{'.'.join(e.walked)}' itself") from None
        allowed = (list(META_KEYS) if not e.walked else []) + e.allowed
        raise ConfigError("unknown key (from --set)", file=file, key=key,
                          allowed=", ".join(allowed) or "(no keys)") from None

    if is_stringish(tp) and not isinstance(value, str):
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


def needed_datasets(path_or_name) -> list[str]:
    """The external data sets (keys of :data:`epcontrol.data.DATASETS`) a config's bodies read,
    from its TOML tables alone (nothing is loaded or checked): every table whose class declares
    ``dataset_of(table)``."""
    import dataclasses
    import typing

    from .protocols import REGISTRY

    raw = read_toml(_resolve_source(path_or_name))
    protocol = REGISTRY.get(raw.get("protocol"))
    found: list[str] = []

    def walk(cls, table):
        if not isinstance(table, Mapping):
            return
        if hasattr(cls, "dataset_of"):
            ds = cls.dataset_of(table)
            if ds and ds not in found:
                found.append(ds)
        try:
            hints = typing.get_type_hints(cls)
        except Exception:  # an annotation that does not resolve: nothing below to see
            return
        for f in dataclasses.fields(cls):
            sub = hints.get(f.name)
            if dataclasses.is_dataclass(sub):
                walk(sub, table.get(f.name, {}))

    if protocol is not None and dataclasses.is_dataclass(protocol.config_class):
        walk(protocol.config_class, raw)
    return found
