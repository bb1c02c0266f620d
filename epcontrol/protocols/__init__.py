"""Protocol registry.

A protocol is a named experiment: a config dataclass (validated by :mod:`epcontrol.config`)
and a pure ``compute(config) -> Result`` (its tables, verdict and summary; see
:mod:`epcontrol.protocols.base`) with an optional ``figures(tables, config) -> {name: Figure}``.
:func:`execute` is the one runner: it writes the tables, the figures (unless turned off, as
sweep points do by default), ``status.txt`` and the verdict through a
:class:`~epcontrol.results.ResultWriter`.  Protocol modules register themselves on import::

    from epcontrol.protocols import Protocol, Result, register

    register(Protocol("my_protocol", MyParams, description="what it does",
                      compute=compute, figures=figures))

Transitional: a protocol given only ``run(config, writer) -> RunOutcome`` (it writes its own
files, figures included) still runs; ``figures=False`` cannot turn its figures off.

Built-in protocol modules are listed in :data:`BUILTIN_MODULES`; extra (user) protocol
modules can be named in the environment variable ``EPCONTROL_PROTOCOLS`` (comma separated;
``module`` imports it, ``module:NAME`` also registers the :class:`Protocol` (or list of
them, or calls the function) ``NAME`` found in it).
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import importlib.util
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from ..errors import ConfigError
from ..schema import RESERVED_KEYS, check_schema
from .base import Result, keep_partial, write_result

if TYPE_CHECKING:  # pragma: no cover
    import pandas

    from ..schema import ExperimentConfig
    from ..results import ResultWriter

__all__ = [
    "BUILTIN_MODULES",
    "DEFAULT_JOB",
    "ENV_VAR",
    "Protocol",
    "REGISTRY",
    "Result",
    "RunOutcome",
    "execute",
    "get",
    "keep_partial",
    "load_builtin",
    "preflight",
    "register",
    "unregister",
]


@dataclass(frozen=True)
class Protocol:
    name: str
    config_class: type
    #: ``run(config, writer) -> RunOutcome``: for a protocol with ``compute``, set here to
    #: :func:`~epcontrol.protocols.base.write_result` (tables and figures); given alone, the
    #: transitional form of a protocol that writes its own files
    run: Callable[["ExperimentConfig", "ResultWriter"], "RunOutcome"] | None = None
    description: str = ""
    #: optional ``check(config)``: validates what the config class cannot (data folders, mesh
    #: files, ...) by raising :class:`~epcontrol.errors.InputError`; called before the output
    #: folder exists
    check: Callable[["ExperimentConfig"], None] | None = None
    #: ``compute(config) -> Result``: the experiment itself, no files
    compute: Callable[["ExperimentConfig"], Result] | None = None
    #: optional ``figures(tables, config) -> {file name: Figure}`` from ``compute``'s tables
    figures: Callable[[dict, "ExperimentConfig"], dict] | None = None

    def __post_init__(self):
        if self.compute is not None:
            # a copy (dataclasses.replace) carries the runner of the original: bound to this one again
            derived = isinstance(self.run, functools.partial) and self.run.func is write_result
            if self.run is not None and not derived:
                raise TypeError(f"protocol {self.name!r}: give compute (and figures) or run, not both")
            object.__setattr__(self, "run", functools.partial(write_result, self))


@dataclass
class RunOutcome:
    ok: bool = True  # False -> exit code 1 (e.g. a verification case failed)
    tables: dict[str, "pandas.DataFrame"] = field(default_factory=dict)  # printed by the CLI
    summary: str = ""


REGISTRY: dict[str, Protocol] = {}


def execute(protocol: Protocol, config, writer, *, figures: bool = True) -> RunOutcome:
    """Run ``config`` with ``protocol`` into the open ``writer``: its tables, its figures
    (``figures=False``: none, for a protocol with ``compute``), then ``status.txt`` with the
    verdict (``ok`` or ``failed``) and the summary.  Returns the :class:`RunOutcome`."""
    if protocol.compute is not None:
        outcome = write_result(protocol, config, writer, figures=figures)
    else:
        outcome = protocol.run(config, writer)
    if outcome is None:
        outcome = RunOutcome()
    writer.commit("ok" if outcome.ok else "failed", message=outcome.summary)
    return outcome

#: Modules imported by :func:`load_builtin` (missing ones are skipped).
BUILTIN_MODULES: list[str] = ["epcontrol.protocols.verification", "epcontrol.protocols.pair",
                               "epcontrol.protocols.force_length", "epcontrol.protocols.ep_movement",
                               "epcontrol.protocols.lip_protrusion", "epcontrol.protocols.stiffness",
                               "epcontrol.protocols.unloading", "epcontrol.protocols.tongue_vowels",
                               "epcontrol.protocols.tongue_vcv"]

#: Shipped configs run by ``epcontrol run`` with no argument: a name, or (name, overrides)
#: -- the default job keeps pair_equilibrium to refinements 1 and 2 so it stays under a minute
#: (the shipped config's 1, 2, 4 run with ``epcontrol run pair_equilibrium``).
DEFAULT_JOB: tuple = (("pair_equilibrium", ("refinements=[1, 2]",)), "isometric", "isotonic")

#: Environment variable naming extra protocol modules.
ENV_VAR = "EPCONTROL_PROTOCOLS"

_loaded_env: set[str] = set()


def preflight(config) -> None:
    """Every check of ``config`` that can be made before its run: its protocol's ``check``."""
    protocol = get(config.protocol)
    if protocol.check is not None:
        protocol.check(config)


def register(protocol: Protocol) -> Protocol:
    """Add (or replace) ``protocol`` in :data:`REGISTRY`; returns it.

    Raises ``TypeError`` if its config class is not a dataclass of supported field types
    or uses a reserved top-level key (``protocol``, ``name``, ``description``, ``run``).
    """
    if not isinstance(protocol, Protocol):
        raise TypeError(f"register() expects a Protocol, got {type(protocol).__name__}")
    if not protocol.name or not isinstance(protocol.name, str):
        raise TypeError("a protocol needs a non-empty name")
    if not callable(protocol.run) or (protocol.compute is not None and not callable(protocol.compute)):
        raise TypeError(f"protocol {protocol.name!r}: needs a callable compute(config) or run(config, writer)")
    if protocol.figures is not None and not callable(protocol.figures):
        raise TypeError(f"protocol {protocol.name!r}: figures is not callable")
    check_schema(protocol.config_class)
    clash = sorted(RESERVED_KEYS & {f.name for f in dataclasses.fields(protocol.config_class)})
    if clash:
        raise TypeError(f"protocol {protocol.name!r}: config fields {clash} are reserved top-level keys")
    REGISTRY[protocol.name] = protocol
    return protocol


def unregister(name: str) -> None:
    """Remove a protocol (no error if absent)."""
    REGISTRY.pop(name, None)


def _import_env_modules() -> None:
    spec = os.environ.get(ENV_VAR, "")
    for item in (s.strip() for s in spec.split(",")):
        if not item or item in _loaded_env:
            continue
        mod_name, _, attr = item.partition(":")
        try:
            found = importlib.util.find_spec(mod_name) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            raise ConfigError("protocol module not found", file=f"${ENV_VAR}", value=mod_name,
                              allowed="importable module names, comma separated")
        module = importlib.import_module(mod_name)
        if attr:
            obj: Any = getattr(module, attr, None)
            if obj is None:
                raise ConfigError(f"module {mod_name!r} has no attribute", file=f"${ENV_VAR}", value=attr)
            if isinstance(obj, Protocol):
                register(obj)
            elif isinstance(obj, (list, tuple)):
                for p in obj:
                    register(p)
            elif callable(obj):
                obj()
        _loaded_env.add(item)


def load_builtin() -> None:
    """Import the built-in protocol modules (and those named in ``$EPCONTROL_PROTOCOLS``)."""
    for name in BUILTIN_MODULES:
        try:
            spec = importlib.util.find_spec(name)
        except (ImportError, ValueError):
            spec = None
        if spec is None:
            continue
        importlib.import_module(name)
    _import_env_modules()


def get(name: str, *, file=None) -> Protocol:
    """The registered protocol ``name``; :class:`ConfigError` listing the known names if unknown."""
    if name not in REGISTRY:
        load_builtin()
    try:
        return REGISTRY[name]
    except KeyError:
        raise ConfigError(
            "unknown protocol", file=file, key="protocol", value=name,
            allowed=", ".join(sorted(REGISTRY)) or "(none registered)",
        ) from None
