"""Sweep files: TOML -> a validated list of points, each a fully resolved experiment config.

Everything a sweep will run is resolved and validated here, before anything runs: the base
config, the fixed ``[set]`` values, every grid value and random draw, and each point's whole
config (so a value out of range at the 37th point is an exit-2 error, not a failed run).

Size: the sweep file's schema (grid, random, set, plot) and its checks against the protocol's config
schema.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from ..config import (
    META_KEYS,
    ExperimentConfig,
    config_from_dict,
    dumps_toml,
    load_config,
    read_toml,
    shipped_configs,
    to_dict,
)
from ..data_files import expand_home
from ..errors import ConfigError
from ..schema import UnknownKey, key_type

__all__ = ["Point", "Sweep", "config_hash", "load_sweep", "shipped_sweeps", "resolve_sweep_path"]

#: Top-level keys of a sweep file.
TOP_KEYS = ("base", "name", "description", "set", "grid", "random", "plot")
#: Keys of a ``[grid]`` range table.
GRID_SPEC_KEYS = ("values", "start", "stop", "num", "step", "log")
#: Keys of a ``[random]`` distribution table.
RANDOM_SPEC_KEYS = ("low", "high", "log", "integer", "choices")
#: Keys of the ``[plot]`` table.
PLOT_KEYS = ("x", "y", "hue", "reference", "labels")
#: A sweep refuses more points than this (a typo such as ``num = 100000`` is caught early).
MAX_POINTS = 100_000

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]*$")


# --------------------------------------------------------------------------------------
# Data
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Point:
    """One run of a sweep: its index, the swept values and the resolved config."""

    index: int
    values: dict  # swept key -> value (file order)
    config: ExperimentConfig
    hash: str

    def label(self) -> str:
        return ", ".join(f"{k}={_show(v)}" for k, v in self.values.items())


@dataclass(frozen=True)
class Sweep:
    """A loaded and validated sweep file."""

    name: str
    description: str
    path: Path
    text: str  # the sweep file as written
    base: ExperimentConfig  # the base config with the CLI ``--set`` overrides and ``[set]``
    keys: tuple  # swept keys, file order (grid keys first, then random keys)
    points: tuple  # of Point
    fixed: dict = field(default_factory=dict)  # [set] key -> value
    plot: dict = field(default_factory=dict)  # [plot] table (validated)
    seed: int | None = None

    @property
    def unique_hashes(self) -> list:
        seen, out = set(), []
        for p in self.points:
            if p.hash not in seen:
                seen.add(p.hash)
                out.append(p.hash)
        return out


# --------------------------------------------------------------------------------------
# Small helpers
# --------------------------------------------------------------------------------------
def _show(v) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v) if not isinstance(v, (list, tuple, dict)) else toml_value(v)


def toml_value(v) -> str:
    """``v`` as TOML value text (round-trips floats exactly)."""
    return dumps_toml({"v": v}).strip()[len("v = "):]


def _err(sweep_file, message, *, key=None, value=None, allowed=None):
    return ConfigError(message, file=str(sweep_file), key=key, value=value, allowed=allowed)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _flatten(table: dict, prefix: str, is_spec) -> dict:
    """Flatten nested TOML tables into dotted keys (``[grid.model.law] lc = ...`` -> ``model.law.lc``).

    A table for which ``is_spec(table)`` is true is a leaf (a range / distribution).
    """
    out = {}
    for k, v in table.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict) and v and not is_spec(v):
            out.update(_flatten(v, key, is_spec))
        else:
            out[key] = v
    return out


def config_hash(config: ExperimentConfig) -> str:
    """Content hash of a resolved config: protocol and every parameter (defaults included).

    ``name`` and ``description`` are left out: they label a run but do not change it.
    The hash is the first 16 hex digits of SHA-256 of the canonical JSON of the parameters.
    """
    data = to_dict(config)
    data.pop("name", None)
    data.pop("description", None)
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def _check_key(schema, key: str, *, sweep_file, where: str) -> None:
    """Raise a ConfigError unless ``key`` (dotted) names a field of the protocol's config class."""
    parts = key.split(".")
    if any(not p for p in parts):
        raise _err(sweep_file, f"empty part in a dotted key in {where}", key=key)
    if parts[0] in META_KEYS:
        raise _err(sweep_file, f"'{parts[0]}' cannot be set or swept in a sweep", key=key,
                   allowed="the protocol's parameters (dotted config keys, as for `epcontrol run --set`)")
    try:
        key_type(schema, key)
    except UnknownKey as e:
        if e.moved is not None:
            raise _err(sweep_file, f"{e.moved} (in {where})", key=key) from None
        if e.not_table:
            raise _err(sweep_file, f"'{'.'.join(e.walked)}' is not a table (in {where})", key=key,
                       allowed=f"'{'.'.join(e.walked)}' itself") from None
        raise _err(sweep_file, f"unknown config key in {where}", key=key,
                   allowed=", ".join(e.allowed) or "(no keys)") from None


def _set_dotted(raw: dict, key: str, value) -> None:
    node = raw
    parts = key.split(".")
    for p in parts[:-1]:
        child = node.get(p)
        if not isinstance(child, dict):
            child = node[p] = {}
        node = child
    node[parts[-1]] = value


def _deepcopy(d):
    if isinstance(d, dict):
        return {k: _deepcopy(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_deepcopy(v) for v in d]
    return d


# --------------------------------------------------------------------------------------
# Grid and random values
# --------------------------------------------------------------------------------------
def _is_grid_spec(t: dict) -> bool:
    return any(k in t for k in ("values", "start", "stop", "num")) or _is_number(t.get("step"))


def _is_random_spec(t: dict) -> bool:
    return any(k in t for k in ("low", "high", "choices"))


def _grid_values(key, spec, sweep_file) -> list:
    if isinstance(spec, list):
        values = spec
    elif isinstance(spec, dict):
        unknown = [k for k in spec if k not in GRID_SPEC_KEYS]
        if unknown:
            raise _err(sweep_file, f"unknown range key '{unknown[0]}' in [grid]", key=key,
                       allowed="values = [...], or start/stop with num (and log) or step")
        if "values" in spec:
            if len(spec) != 1:
                raise _err(sweep_file, "'values' cannot be combined with start/stop/num/step", key=key,
                           value=spec)
            values = spec["values"]
            if not isinstance(values, list):
                raise _err(sweep_file, "'values' must be a list", key=key, value=values)
        else:
            values = _range_values(key, spec, sweep_file)
    else:
        raise _err(sweep_file, "[grid] expects a list of values or a range table", key=key, value=spec,
                   allowed="[v1, v2, ...], {start, stop, num}, {start, stop, step}, {values = [...]} "
                           "(a value for every point goes in [set])")
    if not values:
        raise _err(sweep_file, "empty list of values in [grid]", key=key, allowed="at least one value")
    return list(values)


def _require_finite(spec, keys, *, key, sweep_file, where, allowed, prefix):
    """Each of ``keys`` is in the table ``spec`` and a finite number, else a one-line error."""
    for k in keys:
        if k not in spec:
            raise _err(sweep_file, f"{where} is missing '{k}'", key=key, value=spec, allowed=allowed)
        if not _is_number(spec[k]) or not math.isfinite(spec[k]):
            raise _err(sweep_file, f"{prefix}'{k}' must be a finite number", key=key, value=spec[k])


def _range_values(key, spec, sweep_file) -> list:
    _require_finite(spec, ("start", "stop"), key=key, sweep_file=sweep_file, where="range in [grid]",
                    allowed="{start, stop, num} or {start, stop, step}", prefix="range ")
    start, stop = spec["start"], spec["stop"]
    has_num, has_step = "num" in spec, "step" in spec
    if has_num == has_step:
        raise _err(sweep_file, "a range needs exactly one of 'num' and 'step'", key=key, value=spec,
                   allowed="{start, stop, num} or {start, stop, step}")
    log = spec.get("log", False)
    if not isinstance(log, bool):
        raise _err(sweep_file, "range 'log' must be true or false", key=key, value=log)
    if has_num:
        num = spec["num"]
        if isinstance(num, bool) or not isinstance(num, int) or num < 1:
            raise _err(sweep_file, "range 'num' must be an integer >= 1", key=key, value=num)
        if num > MAX_POINTS:
            raise _err(sweep_file, "range 'num' is too large", key=key, value=num, allowed=f"<= {MAX_POINTS}")
        if log:
            if start <= 0 or stop <= 0:
                raise _err(sweep_file, "a log range needs start > 0 and stop > 0", key=key, value=spec)
            a, b = math.log(start), math.log(stop)
            vals = [math.exp(a + (b - a) * i / (num - 1)) if num > 1 else float(start) for i in range(num)]
            if num > 1:
                vals[0], vals[-1] = float(start), float(stop)
            return vals
        if num == 1:
            return [float(start)]
        return [float(start + (stop - start) * i / (num - 1)) if 0 < i < num - 1 else float(start if i == 0 else stop)
                for i in range(num)]
    if log:
        raise _err(sweep_file, "'log' goes with 'num', not with 'step'", key=key, value=spec)
    step = spec["step"]
    if not _is_number(step) or not math.isfinite(step) or step == 0:
        raise _err(sweep_file, "range 'step' must be a non-zero finite number", key=key, value=step)
    if (stop - start) * step < 0:
        raise _err(sweep_file, "range 'step' points away from 'stop'", key=key, value=spec,
                   allowed="step > 0 when stop > start, step < 0 when stop < start")
    span = (stop - start) / step
    n = int(math.floor(span + 1e-9)) + 1
    if n > MAX_POINTS:
        raise _err(sweep_file, "range gives too many values", key=key, value=n, allowed=f"<= {MAX_POINTS}")
    if all(isinstance(v, int) for v in (start, stop, step)):
        return [start + i * step for i in range(n)]
    return [float(start + i * step) for i in range(n)]


def _random_values(random: dict, sweep_file) -> tuple[list, dict, int | None]:
    """The random draws: (keys, {key: [value per sample]}, seed)."""
    import numpy as np

    table = dict(random)
    for k in ("seed", "samples"):
        if k not in table:
            raise _err(sweep_file, f"[random] needs '{k}'", key=f"random.{k}",
                       allowed="seed = <integer >= 0>, samples = <integer >= 1>")
    seed, samples = table.pop("seed"), table.pop("samples")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise _err(sweep_file, "expected an integer >= 0", key="random.seed", value=seed)
    if isinstance(samples, bool) or not isinstance(samples, int) or not 1 <= samples <= MAX_POINTS:
        raise _err(sweep_file, "expected an integer", key="random.samples", value=samples,
                   allowed=f"1 .. {MAX_POINTS}")
    params = _flatten(table, "", _is_random_spec)
    if not params:
        raise _err(sweep_file, "[random] has no parameter to draw", key="random",
                   allowed='dotted config keys with {low, high} or {choices = [...]}, e.g. "model.law.lc" = '
                           "{low = 0.02, high = 0.03}")
    rng = np.random.default_rng(seed)
    out = {}
    for key, spec in params.items():  # file order: one stream, keys drawn in turn
        if not isinstance(spec, dict):
            raise _err(sweep_file, "expected a distribution table in [random]", key=key, value=spec,
                       allowed="{low, high} (optional log = true, integer = true) or {choices = [...]}")
        unknown = [k for k in spec if k not in RANDOM_SPEC_KEYS]
        if unknown:
            raise _err(sweep_file, f"unknown distribution key '{unknown[0]}' in [random]", key=key,
                       allowed=", ".join(RANDOM_SPEC_KEYS))
        if "choices" in spec:
            choices = spec["choices"]
            if len(spec) != 1:
                raise _err(sweep_file, "'choices' cannot be combined with low/high/log/integer", key=key,
                           value=spec)
            if not isinstance(choices, list) or not choices:
                raise _err(sweep_file, "'choices' must be a non-empty list", key=key, value=choices)
            idx = rng.integers(0, len(choices), size=samples)
            out[key] = [_deepcopy(choices[int(i)]) for i in idx]
            continue
        _require_finite(spec, ("low", "high"), key=key, sweep_file=sweep_file, where="distribution in [random]",
                        allowed="{low, high} or {choices = [...]}", prefix="")
        low, high = spec["low"], spec["high"]
        log, integer = spec.get("log", False), spec.get("integer", False)
        for name, flag in (("log", log), ("integer", integer)):
            if not isinstance(flag, bool):
                raise _err(sweep_file, f"'{name}' must be true or false", key=key, value=flag)
        if not low < high:
            raise _err(sweep_file, "expected low < high", key=key, value=spec)
        if integer:
            if log or not all(isinstance(v, int) for v in (low, high)):
                raise _err(sweep_file, "integer = true needs integer low and high (and no log)", key=key,
                           value=spec)
            out[key] = [int(v) for v in rng.integers(low, high + 1, size=samples)]
        elif log:
            if low <= 0:
                raise _err(sweep_file, "log = true needs low > 0", key=key, value=low)
            out[key] = [float(v) for v in np.exp(rng.uniform(math.log(low), math.log(high), size=samples))]
        else:
            out[key] = [float(v) for v in rng.uniform(low, high, size=samples)]
    return list(params), out, seed


# --------------------------------------------------------------------------------------
# Finding sweep files
# --------------------------------------------------------------------------------------
def shipped_sweeps() -> dict:
    """Names of the sweeps shipped in ``epcontrol/experiments/sweeps`` -> their resource."""
    from ..config import shipped_configs

    return shipped_configs("sweeps")


def resolve_sweep_path(path_or_name) -> Path:
    """A path to a sweep file, or the bare name of a shipped sweep."""
    text = str(path_or_name)
    p = Path(text)
    if text.endswith(".toml") or "/" in text or os.sep in text or p.is_file():
        return p
    shipped = shipped_sweeps()
    if text in shipped:
        with resources.as_file(shipped[text]) as real:
            return Path(real)
    raise ConfigError("no such sweep file or shipped sweep", value=text,
                      allowed="a path to a .toml sweep file, or one of: " + (", ".join(shipped) or "(none shipped)"))


def _resolve_base(base, sweep_file: Path):
    """The base config named in a sweep: a path relative to the sweep file, or a shipped name."""
    if not isinstance(base, str) or not base:
        raise _err(sweep_file, "expected a non-empty string", key="base", value=base,
                   allowed="a shipped config name or a path to a config (relative to the sweep file)")
    p = expand_home(base, file=sweep_file, key="base")
    rel = p if p.is_absolute() else sweep_file.parent / p
    if base.endswith(".toml") or "/" in base or os.sep in base or rel.is_file():
        if not rel.is_file():
            raise _err(sweep_file, "base config file not found", key="base", value=base,
                       allowed=f"a path relative to the sweep file's folder ({rel} does not exist)")
        return rel
    shipped = shipped_configs()
    if base not in shipped:
        raise _err(sweep_file, "unknown base config", key="base", value=base,
                   allowed="a path to a .toml config, or one of: " + (", ".join(shipped) or "(none shipped)"))
    return base


# --------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------
def load_sweep(path_or_name, overrides=()) -> Sweep:
    """Load, validate and expand a sweep file.

    ``overrides`` are ``KEY=VALUE`` strings applied to the base config of every point (as
    ``epcontrol run --set``).  Raises :class:`~epcontrol.errors.ConfigError` (one line naming
    the file, key, value and what is allowed) on any problem, before anything runs.
    """
    path = resolve_sweep_path(path_or_name)
    sweep_file = path
    data = read_toml(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError:  # pragma: no cover - read_toml already read it
        text = ""
    for k in data:
        if k not in TOP_KEYS:
            raise _err(sweep_file, "unknown key", key=k, allowed=", ".join(TOP_KEYS))
    if "base" not in data:
        raise _err(sweep_file, "missing required key", key="base",
                   allowed="a shipped config name (e.g. \"isometric\") or a path to a config")
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name) or name in (".", ".."):
        raise _err(sweep_file, "invalid sweep name", key="name", value=name,
                   allowed="letters, digits and . _ + - (it names the results folder)")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise _err(sweep_file, "expected a string", key="description", value=description)
    for k in ("set", "grid", "random", "plot"):
        if k in data and not isinstance(data[k], dict):
            raise _err(sweep_file, "expected a table", key=k, value=data[k], allowed=f"[{k}] ...")

    base_ref = _resolve_base(data["base"], sweep_file)
    base = load_config(base_ref, tuple(overrides))  # errors name the base file (and the --set key)
    from .. import protocols

    schema = protocols.get(base.protocol).config_class
    base_raw = to_dict(base)
    base_dir = base.source.parent if base.source is not None else Path.cwd()

    # [set]: fixed values for every point
    fixed = _flatten(data.get("set", {}), "", lambda t: False)
    for key in fixed:
        _check_key(schema, key, sweep_file=sweep_file, where="[set]")
    raw0 = _deepcopy(base_raw)
    for key, v in fixed.items():
        _set_dotted(raw0, key, _deepcopy(v))
    set_overrides = tuple(overrides) + tuple(f"{k}={toml_value(v)}" for k, v in fixed.items())
    fixed_cfg = config_from_dict(raw0, file=f"{sweep_file} [set]", source=base.source, name=base.name,
                                 overrides=(), base_dir=base_dir)
    fixed_cfg = dataclasses.replace(fixed_cfg, overrides=set_overrides)

    # [grid] and [random]
    grid = _flatten(data.get("grid", {}), "", _is_grid_spec)
    grid_values = {}
    for key, spec in grid.items():
        _check_key(schema, key, sweep_file=sweep_file, where="[grid]")
        grid_values[key] = _grid_values(key, spec, sweep_file)
    rand_keys, rand_values, seed = ([], {}, None)
    if "random" in data:
        rand_keys, rand_values, seed = _random_values(data["random"], sweep_file)
        for key in rand_keys:
            _check_key(schema, key, sweep_file=sweep_file, where="[random]")
            if key in grid_values:
                raise _err(sweep_file, "key is both in [grid] and in [random]", key=key,
                           allowed="each key in one table")
    for key in list(grid_values) + rand_keys:
        if key in fixed:
            raise _err(sweep_file, "key is both fixed in [set] and swept", key=key, allowed="one of the two")
        for other in list(grid_values) + rand_keys + list(fixed):
            if other != key and (other.startswith(key + ".")):
                raise _err(sweep_file, f"key overlaps '{other}'", key=key,
                           allowed="keys that do not contain one another")
    keys = tuple(list(grid_values) + rand_keys)
    if not keys:
        raise _err(sweep_file, "nothing to sweep", key="grid",
                   allowed="at least one parameter in [grid] or [random]")

    n_grid = math.prod(len(v) for v in grid_values.values()) if grid_values else 1
    n_rand = len(next(iter(rand_values.values()))) if rand_values else 1
    if n_grid * n_rand > MAX_POINTS:
        raise _err(sweep_file, "too many points", value=n_grid * n_rand, allowed=f"<= {MAX_POINTS}")

    # the points: grid product (file order, last key fastest) x random samples
    combos = []
    grid_iter = itertools.product(*grid_values.values()) if grid_values else [()]
    for gvals in grid_iter:
        for s in range(n_rand):
            vals = dict(zip(grid_values, gvals))
            for k in rand_keys:
                vals[k] = rand_values[k][s]
            combos.append(vals)

    points = []
    for i, vals in enumerate(combos):
        raw = _deepcopy(raw0)
        for k, v in vals.items():
            _set_dotted(raw, k, _deepcopy(v))
        label = f"{sweep_file} (point {i}: " + ", ".join(f"{k}={_show(v)}" for k, v in vals.items()) + ")"
        cfg = config_from_dict(raw, file=label, source=base.source, name=base.name, overrides=(),
                               base_dir=base_dir)
        ovs = set_overrides + tuple(f"{k}={toml_value(v)}" for k, v in vals.items())
        cfg = dataclasses.replace(cfg, overrides=ovs)
        points.append(Point(index=i, values=vals, config=cfg, hash=config_hash(cfg)))

    plot = _check_plot(data.get("plot", {}), keys, sweep_file)
    return Sweep(name=name, description=description, path=Path(os.path.abspath(path)), text=text,
                 base=fixed_cfg, keys=keys, points=tuple(points), fixed=fixed, plot=plot, seed=seed)


def _check_plot(plot: dict, keys, sweep_file) -> dict:
    for k in plot:
        if k not in PLOT_KEYS:
            raise _err(sweep_file, "unknown key in [plot]", key=f"plot.{k}", allowed=", ".join(PLOT_KEYS))
    out = {}
    for k in ("x", "hue"):
        if k in plot:
            v = plot[k]
            if not isinstance(v, str) or v not in keys:
                raise _err(sweep_file, "expected a swept key", key=f"plot.{k}", value=v,
                           allowed=", ".join(keys))
            out[k] = v
    if "x" in out and out.get("hue") == out["x"]:
        raise _err(sweep_file, "hue must differ from x", key="plot.hue", value=out["hue"])
    if "y" in plot:
        y = plot["y"]
        if isinstance(y, str):
            y = [y]
        if not isinstance(y, list) or not y or not all(isinstance(s, str) and s for s in y):
            raise _err(sweep_file, "expected an output column name or a list of them", key="plot.y", value=y)
        out["y"] = list(y)
    if "reference" in plot:
        ref = plot["reference"]
        if not isinstance(ref, dict) or not all(isinstance(v, str) for v in ref.values()):
            raise _err(sweep_file, "expected a table: output column = reference column", key="plot.reference",
                       value=ref)
        out["reference"] = _flatten(ref, "", lambda t: False)
    if "labels" in plot:  # axis / legend text per column, with its unit: {"step" = "λ step (m)"}
        lab = plot["labels"]
        flat = _flatten(lab, "", lambda t: False) if isinstance(lab, dict) else None
        if flat is None or not all(isinstance(v, str) for v in flat.values()):
            raise _err(sweep_file, "expected a table: column = label text", key="plot.labels", value=lab)
        out["labels"] = flat
    return out

