"""Type checks for Python-API parameters: one :class:`~epcontrol.errors.InputError` line naming
the parameter, the value and what is allowed (``MusclePair(passive="yes")`` is refused, not
read as True).  The TOML configs are checked by :mod:`epcontrol.config`; these guard the
constructors a script calls directly.  :func:`validate` checks a dataclass against the
bounds its fields declare once, in their metadata (``gt``, ``ge``, ``lt``, ``le``, ``unit``:
the keys of the config schema, :mod:`epcontrol.schema`)."""

from __future__ import annotations

import math
import numbers

import numpy as np

import dataclasses

from .errors import InputError, ParameterError

__all__ = ["check_bool", "check_choice", "check_int", "check_number", "check_fields", "check_range", "validate"]


def check_bool(name: str, value, *, owner: str | None = None) -> bool:
    """``value`` if it is a bool (numpy's too), else an :class:`InputError`."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise InputError("must be True or False", key=_key(owner, name), value=value, allowed="True, False")


def check_int(name: str, value, *, ge: int | None = None, le: int | None = None, owner: str | None = None) -> int:
    """``value`` if it is an integer (not a bool) within the bounds."""
    ok = isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))
    ok = ok and (ge is None or value >= ge) and (le is None or value <= le)
    if not ok:
        raise InputError("must be an integer" + _bounds(ge=ge, le=le), key=_key(owner, name), value=value)
    return int(value)


def check_number(name: str, value, *, gt=None, ge=None, lt=None, le=None, unit: str = "",
                 owner: str | None = None) -> float:
    """``value`` as a float if it is a finite real number (not a bool, not a string) within the bounds."""
    ok = isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)) and is_finite_number(value)
    ok = ok and (gt is None or value > gt) and (ge is None or value >= ge)
    ok = ok and (lt is None or value < lt) and (le is None or value <= le)
    if not ok:
        what = "must be a finite number" + _bounds(gt=gt, ge=ge, lt=lt, le=le) + (f" {unit}" if unit else "")
        raise InputError(what, key=_key(owner, name), value=value)
    return float(value)


def check_choice(name: str, value, allowed, *, owner: str | None = None):
    """``value`` if it is one of ``allowed`` (strings compared as strings only)."""
    if isinstance(value, str) and value in allowed:
        return value
    raise InputError("unknown value", key=_key(owner, name), value=value, allowed=", ".join(map(str, allowed)))


def check_fields(obj) -> None:
    """Check a dataclass's ``bool``, ``int``, ``float`` and ``str`` fields against their
    annotations (for a ``__post_init__``); ``float | None`` fields may be None."""
    owner = type(obj).__name__
    for f in dataclasses.fields(obj):
        t = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
        v = getattr(obj, f.name)
        if t.endswith("| None") or t.startswith("Optional"):
            if v is None:
                continue
            t = t.split("|")[0].strip()
        if t == "bool":
            check_bool(f.name, v, owner=owner)
        elif t == "int":
            check_int(f.name, v, owner=owner)
        elif t == "float":
            check_number(f.name, v, owner=owner)
        elif t == "str" and not isinstance(v, str):
            raise InputError("must be a string", key=f"{owner}.{f.name}", value=v)


def check_range(owner: str, name: str, value, *, gt=None, ge=None, lt=None, le=None):
    """Raise :class:`ParameterError` unless ``value`` is finite and within the bounds."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{owner}.{name} must be a number", value=value) from None
    bounds = []
    if gt is not None:
        bounds.append(f"> {gt}")
    if ge is not None:
        bounds.append(f">= {ge}")
    if lt is not None:
        bounds.append(f"< {lt}")
    if le is not None:
        bounds.append(f"<= {le}")
    allowed = " and ".join(bounds) if bounds else "a finite number"
    ok = math.isfinite(v)
    ok = ok and (gt is None or v > gt) and (ge is None or v >= ge)
    ok = ok and (lt is None or v < lt) and (le is None or v <= le)
    if not ok:
        raise ParameterError(f"{owner}.{name} is out of range", value=value, allowed=allowed)


BOUNDS = ("gt", "ge", "lt", "le")


def validate(obj, *, report=None) -> None:
    """Check every field of the dataclass ``obj`` whose metadata declares bounds (``gt``, ``ge``,
    ``lt``, ``le``) or ``finite=True``: a finite number (not a bool or a string; None where the
    field is optional) within them (:func:`check_range`: one
    :class:`ParameterError` line naming ``Owner.field``, the value and the allowed range).
    Bounds that depend on other fields stay with the owner's ``__post_init__``.  ``report(name,
    value, allowed)``: an owner that keeps its own error type raises it there instead."""
    owner = type(obj).__name__
    for f in dataclasses.fields(obj):
        bounds = {k: f.metadata[k] for k in BOUNDS if k in f.metadata}
        if not (bounds or f.metadata.get("finite")):
            continue
        v = getattr(obj, f.name)
        if v is None and "None" in str(f.type):  # an optional field left unset
            continue
        try:
            if isinstance(v, (bool, np.bool_, str)):
                raise ParameterError(f"{owner}.{f.name} must be a number", value=v)
            check_range(owner, f.name, v, **bounds)
        except ParameterError as e:
            if report is None:
                raise
            report(f.name, v, e.allowed or "a finite number " + _bounds(**bounds).strip())


def _key(owner, name):
    return f"{owner}.{name}" if owner else name


def _bounds(**b) -> str:
    ops = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}
    parts = [f"{ops[k]} {v}" for k, v in b.items() if v is not None]
    return (" " + " and ".join(parts)) if parts else ""


def is_finite_number(value) -> bool:
    """True for a finite real number (an integer beyond the float range is not)."""
    try:
        return math.isfinite(value)
    except (OverflowError, TypeError):
        return False


def check_interval(name: str, value, *, inside=None) -> tuple[float, float]:
    """``value`` as a (low, high) pair of finite floats with low < high, strictly inside the open
    interval ``inside`` when given."""
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{name} must be a (low, high) pair", key=name, value=value) from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise InputError(f"{name} needs finite low < high", key=name, value=(lo, hi))
    if inside is not None and not (inside[0] < lo and hi < inside[1]):
        raise InputError(f"{name} must lie inside ({inside[0]:g}, {inside[1]:g})", key=name, value=(lo, hi))
    return lo, hi
