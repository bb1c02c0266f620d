"""Where the external data sets live (the Badin face, the ICP tongue).

epcontrol ships no third-party data.  A data folder is found, in this order, from

1. the config key (``model.data_dir``) or argument the caller passes,
2. the data set's environment variable (``EPCONTROL_BADIN_DIR``, ``EPCONTROL_TONGUE_DIR``),
3. ``../shared/data/<folder>`` beside the checkout: relative to the package source when it runs
   from a checkout, else relative to the current folder (an installed copy run from the clone's
   root, as the README's commands are).

Nothing else: no absolute machine path.  :func:`require_data_dir` turns a miss into one
:class:`~epcontrol.errors.InputError` line that says which folder is needed, how to give it and
the command that downloads it (``epcontrol data fetch <name>``, :mod:`epcontrol.data_fetch`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from .data_files import expand_home
from .errors import InputError

__all__ = ["DATASETS", "DataSet", "checkout_candidates", "example_file", "find_data_dir", "locate_data_dir",
           "require_data_dir"]


@dataclass(frozen=True)
class DataSet:
    """A data set epcontrol can read but does not ship."""

    name: str           # short id used in messages
    folder: str         # folder name under shared/data/
    env_var: str        # environment variable that points at it
    marker: str         # a file or sub-folder that must exist inside a valid copy
    source: str         # where a user gets it (one line)


DATASETS = {
    "badinface": DataSet("badinface", "badinface", "EPCONTROL_BADIN_DIR", "mesh",
                         "the Badin face data package (the ArtiSynth 'face' model files of artisynth/"
                         "artisynth_models with the derived OOP lists)"),
    "tongue": DataSet("tongue", "tongue", "EPCONTROL_TONGUE_DIR", "mesh",
                      "the ICP/ArtiSynth 3-D tongue (Buchaillard et al. 2009; the tongue3d model files of "
                      "artisynth/artisynth_models with the derived muscle tables)"),
}


def checkout_candidates(ds: DataSet) -> list[Path]:
    """The ``../shared/data/<folder>`` places beside the checkout, in the order they are tried."""
    return _checkout_candidates(ds)


def _checkout_candidates(ds: DataSet) -> list[Path]:
    # epcontrol/data.py -> <checkout>/epcontrol -> <checkout>, whose parent holds shared/; an
    # installed copy: the current folder is the checkout
    return [Path(__file__).resolve().parents[2] / "shared" / "data" / ds.folder,
            Path.cwd().resolve().parent / "shared" / "data" / ds.folder]


def find_data_dir(dataset: str, explicit=None, *, key: str = "model.data_dir", file=None) -> Path | None:
    """The folder of ``dataset`` (a key of :data:`DATASETS`), or None when none is found.

    ``explicit`` (a config value) wins and is returned as given, existing or not, so that the
    caller's validation can name it; otherwise the environment variable, then the checkout.
    A ``~user`` that names no user is an :class:`InputError` naming ``key`` (or the variable).
    """
    ds = DATASETS[dataset]
    if explicit is not None:
        return expand_home(explicit, file=file, key=key)
    env = os.environ.get(ds.env_var)
    if env:
        return expand_home(env, key=f"${ds.env_var}")
    return next((c for c in _checkout_candidates(ds) if c.is_dir()), None)


def locate_data_dir(dataset: str, explicit=None) -> tuple[Path | None, str]:
    """Where :func:`find_data_dir` finds ``dataset`` and from what: ``(path, origin)`` with origin
    one of ``"config key"``, ``"$<ENV_VAR>"``, ``"../shared/data beside the checkout"`` or
    ``"missing"`` (path None)."""
    ds = DATASETS[dataset]
    d = find_data_dir(dataset, explicit)
    if d is None:
        return None, "missing"
    if explicit is not None:
        return d, "config key"
    if os.environ.get(ds.env_var):
        return d, f"${ds.env_var}"
    return d, "../shared/data beside the checkout"


def require_data_dir(dataset: str, explicit=None, *, key: str = "model.data_dir", file=None) -> Path:
    """Like :func:`find_data_dir`, but a missing or invalid folder is an :class:`InputError`."""
    ds = DATASETS[dataset]
    d = find_data_dir(dataset, explicit, key=key, file=file)
    how = (f"download it with `epcontrol data fetch {ds.name}`, or set {key} (e.g. --set "
           f"{key}='\"/path/to/{ds.folder}\"') or ${ds.env_var} to a copy of {ds.source}")
    if d is None:
        raise InputError(f"needs the '{ds.folder}' data folder and none was found (${ds.env_var} is not set, "
                         f"none of {' or '.join(str(c) for c in _checkout_candidates(ds))}); {how}", file=file, key=key)
    origin = "given" if explicit is not None else f"from ${ds.env_var}" if os.environ.get(ds.env_var) else "found"
    if not d.is_dir():
        raise InputError(f"data folder {origin} does not exist or is not a folder: {d}; {how}", file=file, key=key)
    if not (d / ds.marker).exists():
        raise InputError(f"data folder {origin} has no '{ds.marker}' inside, so it is not a copy of "
                         f"{ds.source}: {d}; `epcontrol data fetch {ds.name} --dest DIR` downloads one",
                         file=file, key=key)
    return d


def example_file(name: str) -> Path:
    """The path of a file shipped with the package in ``epcontrol/experiments`` (the example
    configs, ``rc_sequence.csv``, ``sweeps/...``), reachable from any folder once installed."""
    from importlib import resources

    root = resources.files("epcontrol") / "experiments"
    entry = root.joinpath(*Path(name).parts)
    if not Path(name).is_absolute() and ".." not in Path(name).parts and entry.is_file():
        return Path(str(entry))
    names = sorted(e.name for e in root.iterdir() if e.is_file() and not e.name.startswith((".", "_")))
    raise InputError("no such shipped example file", value=str(name), allowed=", ".join(names))
