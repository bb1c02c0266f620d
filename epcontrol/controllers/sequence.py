"""Equilibrium-point sequences: discrete targets in command space, in time.

A sequence is a list of targets.  Each target is either an (R, C) pair (m) of the
agonist–antagonist pair, a λ per muscle (m), or -- for the Hill baseline -- a position x
(m).  Target 0 is the starting command (its ``shift`` must be 0); every later target is
reached by moving at constant rate from the previous one over its ``shift`` (s), then held
for its ``hold`` (s).  Before t = 0 the command is target 0, after the end the last target.
R, C and λ are linear in each other (λ_ag = L0 − C + R, λ_ant = L0 − C − R), so a constant-
rate shift of (R, C) is a constant-rate shift of λ (:mod:`epcontrol.commands`).

Files ("R/C command sequence scripts"), SI units (m, s):

TOML::

    L0 = 0.1                 # optional: the pair's rest length, to check R/C ranges
    [[target]]
    R = 0.0
    C = 0.015
    hold = 0.1
    [[target]]
    R = -0.005
    C = 0.015
    shift = 0.1              # s, from the previous target, at constant rate
    hold = 0.3               # s
    # λ targets instead:   lambda = { agonist = 0.08, antagonist = 0.09 }
    # position targets:    x = -0.004

CSV (``#`` comments, also after a row; one header row): columns ``shift, hold`` and either
``R, C``, or ``lambda_<muscle>`` per muscle, or ``x``.

Timed scripts over named channels (:class:`TimedScript`, e.g. the tongue's muscle groups): a
time, a named λ set and per-channel overrides per target, one shift duration for all; they build
an :class:`EPSequence` of kind "lambda", so the shifts are this module's.

Files are UTF-8 (a byte-order mark is accepted).  Bounds: at most :data:`MAX_TARGETS`
targets, each ``shift`` / ``hold`` at most :data:`MAX_SEGMENT` s, the whole sequence at most
:data:`MAX_DURATION` s of simulated time.  The files are read by :mod:`epcontrol.script_files`.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import commands
from ..script_files import ScriptError, error_on_line, find_script, read_script_csv, read_script_toml

KINDS = ("rc", "lambda", "position")
#: at most this many targets (rows) in a sequence
MAX_TARGETS = 1000
#: longest ``shift`` or ``hold`` of one target, s (the configs' own durations are <= 100 s)
MAX_SEGMENT = 100.0
#: longest sequence, s of simulated time
MAX_DURATION = 1000.0


@dataclass(frozen=True)
class Target:
    """One target: ``values`` (``{"R", "C"}``, ``{muscle: λ}`` or ``{"x"}``, m), ``shift`` and ``hold`` (s)."""

    values: dict
    shift: float = 0.0
    hold: float = 0.0


def _short(v) -> str:
    text = str(v) if not isinstance(v, int) or abs(v) < 10**60 else f"an integer of {len(str(abs(v)))} digits"
    return text if len(text) <= 60 else text[:57] + "..."


def _number(v, *, file, key) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ScriptError("must be a number (SI units: m, s)", file=file, key=key, value=v)
    try:
        v = float(v)
    except OverflowError:
        raise ScriptError("must be a finite number (this one is beyond the float range)", file=file, key=key,
                          value=_short(v), allowed="finite numbers") from None
    if not math.isfinite(v):
        raise ScriptError("must be a finite number", file=file, key=key, value=v, allowed="finite numbers")
    return v


def _target_list(targets, what: str, src) -> list:
    """``targets`` as a list of 1 to :data:`MAX_TARGETS` entries, else a :class:`ScriptError`."""
    targets = list(targets)
    if not targets:
        raise ScriptError(f"{what} needs at least one target", file=src, key="target", value=[])
    if len(targets) > MAX_TARGETS:
        raise ScriptError(f"too many targets ({len(targets)})", file=src, key="target", value=len(targets),
                          allowed=f"at most {MAX_TARGETS} targets")
    return targets


class EPSequence:
    """A validated sequence of :class:`Target` (see the module docstring).

    ``kind``: "rc", "lambda" or "position" (inferred from the first target when None);
    ``L0``: rest length of the pair (m), needed to turn (R, C) into λ and to check ranges;
    ``source``: the file it came from (named in errors).
    """

    def __init__(self, targets, *, kind: str | None = None, L0: float | None = None, source=None):
        self.source = None if source is None else str(source)
        src = self.source
        targets = _target_list(targets, "an EP sequence", src)
        parsed = []
        for i, t in enumerate(targets):
            if isinstance(t, Target):
                t = dict(t.values, shift=t.shift, hold=t.hold)
            if not isinstance(t, dict):
                raise ScriptError("a target must be a table of values", file=src, key=f"target[{i}]", value=t)
            parsed.append(self._parse_target(t, i, src))
        kinds = {k for k, _ in parsed}
        if kind is None:
            kind = parsed[0][0]
        if kind not in KINDS:
            raise ScriptError("unknown sequence kind", file=src, key="kind", value=kind, allowed=", ".join(KINDS))
        for i, (k, _) in enumerate(parsed):
            if k != kind:
                raise ScriptError(f"target {i} is a {k!r} target in a {kind!r} sequence: do not mix kinds",
                                  file=src, key=f"target[{i}]", value=k, allowed=kind)
        del kinds
        self.kind = kind
        self.targets = [tg for _, tg in parsed]
        if self.targets[0].shift != 0.0:
            raise ScriptError("the first target is the starting command: its shift must be 0",
                              file=src, key="target[0].shift", value=self.targets[0].shift, allowed="0")
        if kind == "lambda":
            names = set(self.targets[0].values)
            for i, tg in enumerate(self.targets[1:], start=1):
                if set(tg.values) != names:
                    raise ScriptError("every λ target must name the same muscles", file=src,
                                      key=f"target[{i}].lambda", value=sorted(tg.values), allowed=sorted(names))
        self.L0 = None
        if L0 is not None:
            self.L0 = _number(L0, file=src, key="L0")
            if self.L0 <= 0.0:
                raise ScriptError("the rest length L0 must be > 0 m", file=src, key="L0", value=self.L0)
            self.check_lengths(self.L0)
        self._times = np.cumsum([[tg.shift, tg.hold] for tg in self.targets]).reshape(-1, 2)
        if self._times[-1, 1] > MAX_DURATION:
            raise ScriptError(f"the sequence lasts {self._times[-1, 1]:g} s of simulated time", file=src,
                              key="target", value=f"{self._times[-1, 1]:g} s",
                              allowed=f"at most {MAX_DURATION:g} s in all (each shift and hold <= {MAX_SEGMENT:g} s)")

    # --- parsing ------------------------------------------------------------------------
    @staticmethod
    def _parse_target(t: dict, i: int, src):
        key = f"target[{i}]"
        shift = _number(t.get("shift", 0.0), file=src, key=f"{key}.shift")
        hold = _number(t.get("hold", 0.0), file=src, key=f"{key}.hold")
        for name, v in (("shift", shift), ("hold", hold)):
            if v < 0.0:
                raise ScriptError(f"{name} is a duration and must be >= 0 s", file=src, key=f"{key}.{name}",
                                  value=v, allowed=">= 0")
            if v > MAX_SEGMENT:
                raise ScriptError(f"{name} is a duration of at most {MAX_SEGMENT:g} s", file=src,
                                  key=f"{key}.{name}", value=v, allowed=f"0 .. {MAX_SEGMENT:g} s")
        rest = {k: v for k, v in t.items() if k not in ("shift", "hold")}
        lam = {k[len("lambda_"):]: v for k, v in rest.items() if k.startswith("lambda_")}
        if "lambda" in rest:
            if not isinstance(rest["lambda"], dict) or not rest["lambda"]:
                raise ScriptError("lambda must be a table {muscle = λ (m)}", file=src, key=f"{key}.lambda",
                                  value=rest["lambda"])
            lam.update(rest["lambda"])
        other = {k for k in rest if k != "lambda" and not k.startswith("lambda_")}
        if lam:
            if other:
                raise ScriptError("a target has either λ values or R/C or x, not both", file=src,
                                  key=f"{key}.{sorted(other)[0]}", value=sorted(other))
            values = {}
            for m, v in lam.items():
                v = _number(v, file=src, key=f"{key}.lambda.{m}")
                if v <= 0.0:
                    raise ScriptError("λ is a length and must be > 0 m", file=src, key=f"{key}.lambda.{m}",
                                      value=v, allowed="> 0")
                values[str(m)] = v
            return "lambda", Target(values, shift, hold)
        if other == {"R", "C"}:
            return "rc", Target({"R": _number(rest["R"], file=src, key=f"{key}.R"),
                                 "C": _number(rest["C"], file=src, key=f"{key}.C")}, shift, hold)
        if other == {"x"}:
            return "position", Target({"x": _number(rest["x"], file=src, key=f"{key}.x")}, shift, hold)
        unknown = sorted(other - {"R", "C", "x"})
        raise ScriptError("a target needs R and C, or lambda values, or x (and optional shift, hold)",
                          file=src, key=f"{key}.{unknown[0]}" if unknown else key,
                          value=sorted(rest), allowed="R + C | lambda = {muscle = λ} | lambda_<muscle> | x")

    @classmethod
    def load(cls, path, *, L0: float | None = None) -> "EPSequence":
        """Read a TOML (``.toml``) or CSV (``.csv``) script; see the module docstring.  A bare
        file name that is not in the current folder may name a script shipped with the package
        (``EPSequence.load("rc_sequence.csv")``, :func:`epcontrol.data.example_file`)."""
        p = find_script(path)
        if p.suffix.lower() == ".toml":
            return cls.from_toml(p, L0=L0)
        if p.suffix.lower() == ".csv":
            return cls.from_csv(p, L0=L0)
        raise ScriptError("unknown EP script format", file=str(p), value=p.suffix, allowed=".toml, .csv")

    @classmethod
    def from_toml(cls, path, *, L0: float | None = None) -> "EPSequence":
        p = Path(path)
        data = read_script_toml(p)
        unknown = sorted(set(data) - {"target", "L0", "kind", "description"})
        if unknown:
            raise ScriptError("unknown key in EP script", file=str(p), key=unknown[0], value=data[unknown[0]],
                              allowed="target, L0, kind, description")
        targets = data.get("target")
        if not isinstance(targets, list):
            raise ScriptError("an EP script needs a [[target]] array", file=str(p), key="target", value=targets)
        return cls(targets, kind=data.get("kind"), L0=data.get("L0", L0), source=p)

    @classmethod
    def from_csv(cls, path, *, L0: float | None = None) -> "EPSequence":
        p = Path(path)
        targets = read_script_csv(p, MAX_TARGETS)
        try:
            return cls([t for _, t in targets], L0=L0, source=p)
        except ScriptError as e:
            raise error_on_line(e, targets, p) from None

    # --- checks and evaluation -------------------------------------------------------------
    def check_lengths(self, L0: float):
        """Every λ of an R/C sequence must be > 0 m: |R| + C < L0."""
        if self.kind != "rc":
            return
        for i, tg in enumerate(self.targets):
            R, C = tg.values["R"], tg.values["C"]
            if L0 - C - abs(R) <= 0.0:
                raise ScriptError(f"target {i}: λ = L0 − C ∓ R must be > 0 m (L0 = {L0:g} m); values are in metres",
                                  file=self.source, key=f"target[{i}]", value={"R": R, "C": C},
                                  allowed=f"|R| + C < {L0:g}")

    def check_muscles(self, muscles):
        """λ targets must name exactly the given muscles."""
        if self.kind != "lambda":
            return
        names = set(self.targets[0].values)
        unknown = sorted(names - set(muscles))
        if unknown:
            raise ScriptError("unknown muscle in EP script", file=self.source, key=f"lambda.{unknown[0]}",
                              value=unknown[0], allowed=", ".join(muscles))
        missing = sorted(set(muscles) - names)
        if missing:
            raise ScriptError("EP script gives no λ for a muscle", file=self.source, key="lambda",
                              value=missing[0], allowed=", ".join(sorted(names)))

    @property
    def duration(self) -> float:
        """Total time (s): Σ (shift + hold)."""
        return float(self._times[-1, 1])

    @property
    def names(self) -> list:
        return list(self.targets[0].values)

    def breakpoints(self):
        """[(t_start_of_shift, t_reached, t_end_of_hold, target)] per target."""
        out, t = [], 0.0
        for tg in self.targets:
            out.append((t, t + tg.shift, t + tg.shift + tg.hold, tg))
            t += tg.shift + tg.hold
        return out

    def at(self, t: float) -> dict:
        """The command values at time t (s): linear during shifts, constant during holds."""
        return self.interpolate([tg.values for tg in self.targets], t)

    def interpolate(self, values: list, t: float) -> dict:
        """Values given per target ({name: number} each), moved on this sequence's timing."""
        prev = values[0]
        for (start, reached, _, tg), val in zip(self.breakpoints(), values):
            if t < reached:
                if tg.shift <= 0.0 or t <= start:
                    return dict(prev)
                w = (t - start) / tg.shift
                return {k: (1.0 - w) * prev[k] + w * val[k] for k in val}
            prev = val
        return dict(prev)

    def target_index(self, t: float) -> int:
        """Index of the target being shifted to or held at time t."""
        for i, (_, _, end, _) in enumerate(self.breakpoints()):
            if t < end:
                return i
        return len(self.targets) - 1

    def __len__(self):
        return len(self.targets)

    def __repr__(self):
        return f"EPSequence(kind={self.kind!r}, targets={len(self)}, duration={self.duration:g} s)"


class TimedScript:
    """λ targets per named channel (e.g. the tongue's muscle groups) at given times (s), moved
    between at constant rate by :class:`EPSequence` (one ``shift`` duration for every target).

    Target i names a time tᵢ (s; strictly increasing, t₀ = the starting command, held from
    t = 0), optionally a named λ set ``target`` (one of ``presets``, e.g. a calibrated vowel or a
    closure target) and λ per channel (m; these override the preset; channels it names nowhere
    keep their value of the previous target, of ``base`` in target 0).  The shift to target i
    starts at tᵢ and lasts ``shift``; the command is then held until tᵢ₊₁ (the last target for
    ``final_hold``).  Channel names and λ boxes are checked here (``channels``: name -> (lo, hi) m).

    TOML::

        [[target]]
        time = 0.0
        target = "a"
        [[target]]
        time = 0.05
        target = "k"
        lambda = { STY = 0.035 }   # m, overrides the preset

    CSV: columns ``time``, optional ``target`` (text) and ``lambda_<channel>`` (an empty cell
    keeps the preset's or the previous value).
    """

    def __init__(self, rows, *, channels: dict, presets: dict | None = None, base: dict | None = None,
                 source=None):
        self.source = None if source is None else str(source)
        src = self.source
        self.channels = {str(k): (float(lo), float(hi)) for k, (lo, hi) in channels.items()}
        self.presets = {str(k): dict(v) for k, v in (presets or {}).items()}
        rows = _target_list(rows, "a timed EP script", src)
        allowed = ", ".join(self.channels)
        self.times, self.labels, self.overrides = [], [], []
        for i, r in enumerate(rows):
            key = f"target[{i}]"
            if not isinstance(r, dict):
                raise ScriptError("a target must be a table of values", file=src, key=key, value=r)
            unknown = sorted(set(r) - {"time", "target", "lambda"} - {k for k in r if k.startswith("lambda_")})
            if unknown:
                raise ScriptError("unknown key in a timed target", file=src, key=f"{key}.{unknown[0]}",
                                  value=unknown[0], allowed="time, target, lambda = {channel = λ}, lambda_<channel>")
            if "time" not in r:
                raise ScriptError("a timed target needs its time (s)", file=src, key=f"{key}.time", value=None)
            t = _number(r["time"], file=src, key=f"{key}.time")
            if i == 0 and t < 0.0:
                raise ScriptError("times are >= 0 s", file=src, key=f"{key}.time", value=t, allowed=">= 0")
            if i and not t > self.times[-1]:
                raise ScriptError("target times must increase", file=src, key=f"{key}.time", value=t,
                                  allowed=f"> {self.times[-1]:g} s (the previous target's time)")
            if t > MAX_DURATION:
                raise ScriptError("time beyond the longest sequence", file=src, key=f"{key}.time", value=t,
                                  allowed=f"<= {MAX_DURATION:g} s")
            name = r.get("target")
            if name is not None and str(name) not in self.presets:
                raise ScriptError("unknown named target", file=src, key=f"{key}.target", value=name,
                                  allowed=", ".join(self.presets) or "(none defined)")
            lam = {k[len("lambda_"):]: v for k, v in r.items() if k.startswith("lambda_")}
            if "lambda" in r:
                if not isinstance(r["lambda"], dict):
                    raise ScriptError("lambda must be a table {channel = λ (m)}", file=src, key=f"{key}.lambda",
                                      value=r["lambda"])
                lam.update(r["lambda"])
            for ch, v in lam.items():
                if ch not in self.channels:
                    raise ScriptError("unknown channel (muscle group) in EP script", file=src,
                                      key=f"{key}.lambda.{ch}", value=ch, allowed=allowed)
                lam[ch] = self._in_box(ch, _number(v, file=src, key=f"{key}.lambda.{ch}"), f"{key}.lambda.{ch}")
            self.times.append(t)
            self.labels.append(None if name is None else str(name))
            self.overrides.append(lam)
        for pname, pv in self.presets.items():
            for ch in pv:
                if ch not in self.channels:
                    raise ScriptError("unknown channel in a named target", file=src, key=f"{pname}.{ch}",
                                      value=ch, allowed=allowed)
        self.base = dict(base or {})
        missing = [ch for ch in self.channels if ch not in self.base]
        if missing and self.labels[0] is None:
            raise ScriptError("the first target must name a target or give every channel", file=src,
                              key="target[0].target", value=None, allowed=", ".join(self.presets))

    def _in_box(self, ch, v, key):
        lo, hi = self.channels[ch]
        if not lo <= v <= hi:
            raise ScriptError(f"λ of {ch} outside its box", file=self.source, key=key, value=v,
                              allowed=f"[{lo:.6g}, {hi:.6g}] m")
        return v

    @classmethod
    def load(cls, path, **kw) -> "TimedScript":
        """Read a TOML (``[[target]]`` tables) or CSV timed script (see the class docstring)."""
        p = find_script(path)
        suffix = p.suffix.lower()
        if suffix == ".toml":
            data = read_script_toml(p)
            unknown = sorted(set(data) - {"target", "description"})
            if unknown:
                raise ScriptError("unknown key in EP script", file=str(p), key=unknown[0], value=data[unknown[0]],
                                  allowed="target, description")
            if not isinstance(data.get("target"), list):
                raise ScriptError("an EP script needs a [[target]] array", file=str(p), key="target",
                                  value=data.get("target"))
            return cls(data["target"], source=p, **kw)
        if suffix == ".csv":
            rows = read_script_csv(p, MAX_TARGETS, text_columns=("target",), blank_ok=True)
            try:
                return cls([t for _, t in rows], source=p, **kw)
            except ScriptError as e:
                raise error_on_line(e, rows, p) from None
        raise ScriptError("unknown EP script format", file=str(p), value=p.suffix, allowed=".toml, .csv")

    def values(self, offsets: dict | None = None, *, what: str = "offsets") -> list:
        """λ per channel (m) of every target: preset, overrides, carried-over values, plus
        ``offsets`` (m per channel, e.g. a co-activation); each inside its box."""
        out, prev = [], dict(self.base)
        for i, (name, lam) in enumerate(zip(self.labels, self.overrides)):
            v = dict(prev)
            if name is not None:
                v.update(self.presets[name])
            v.update(lam)
            out.append(v)
            prev = v
        for i, v in enumerate(out):
            for ch, dv in (offsets or {}).items():
                if ch not in self.channels:
                    raise ScriptError("unknown channel", file=self.source, key=f"{what}.{ch}", value=ch,
                                      allowed=", ".join(self.channels))
                v[ch] = v[ch] + dv
            for ch in self.channels:
                self._in_box(ch, v[ch], f"target[{i}]" + (f" + {what}" if offsets else "") + f".lambda.{ch}")
        return out

    def sequence(self, shift: float, *, final_hold: float = 0.0, offsets: dict | None = None) -> EPSequence:
        """The :class:`EPSequence` (kind "lambda") with constant-rate shifts of ``shift`` (s)."""
        shift = _number(shift, file=self.source, key="shift")
        gaps = np.diff(self.times)[1:]  # the shift to target i (i >= 1) must end by t_{i+1}
        if shift < 0.0 or (len(gaps) and shift > gaps.min() + 1e-12):
            raise ScriptError("the shift duration must fit between the targets' times", file=self.source,
                              key="shift", value=shift,
                              allowed=f"0 .. {gaps.min():g} s" if len(gaps) else ">= 0")
        vals = self.values(offsets)
        ends = list(self.times[1:]) + [self.times[-1] + shift + float(final_hold)]
        targets = [{"lambda": vals[0], "shift": 0.0, "hold": ends[0]}]
        for i in range(1, len(vals)):
            targets.append({"lambda": vals[i], "shift": shift, "hold": max(ends[i] - self.times[i] - shift, 0.0)})
        return EPSequence(targets, kind="lambda", source=self.source)

    def __len__(self):
        return len(self.times)


def __getattr__(name):
    """The R/C ↔ λ conversions under their earlier home (deprecated: :mod:`epcontrol.commands`)."""
    if name in commands.__all__:
        warnings.warn(f"epcontrol.controllers.sequence.{name} is now epcontrol.commands.{name}",
                      DeprecationWarning, stacklevel=2)
        return getattr(commands, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
