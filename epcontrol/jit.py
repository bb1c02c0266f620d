"""The one decorator of epcontrol's compiled functions, and where numba caches them.

numba keys a cached function by its own file: a caller compiled with a callee from another
file would keep the old callee after the callee's file is edited.  So every function compiled
through :func:`njit` is cached under one folder keyed by all the compiled sources::

    key = "numba-<numba version>-" + sha256(names and bytes of sources(), sorted)[:16]

so that editing any compiled source gives every compiled function a fresh cache.  The folder
is the first writable one of ``$NUMBA_CACHE_DIR/epcontrol/<key>`` (when the variable is set),
``<package>/__pycache__/numba/<key>`` and ``<user cache dir>/epcontrol/numba/<key>``
(``$XDG_CACHE_HOME`` or ``~/.cache`` on Linux); a new key in the package's ``__pycache__``
drops all but the :data:`KEEP` latest folders there.  None writable: the functions are compiled
in memory (again in every process) and one line on stderr says so.  (The cache itself is
numba's, :mod:`numba.core.caching`, with a locator of this folder.)

A compiled module just says ``from .jit import njit`` (``from ..jit import njit`` in a
sub-package) and ``_jit = njit(nogil=True)``: that import line makes it a compiled source.  A file
whose functions another module compiles is listed in :data:`COMPILED_ELSEWHERE`; the decorator
refuses a function of a file that is neither.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path

import numba
from numba.core.caching import CompileResultCacheImpl, FunctionCache, NullCache, _CacheLocator
from numba.core.dispatcher import Dispatcher

#: files (relative to the package) whose functions another module compiles with :func:`njit`
COMPILED_ELSEWHERE = ("fem/tensor.py",)
#: files whose module-level values the compiled kernels freeze when they are compiled (the
#: materials' parameter packings, read by ``fem/kernels.py`` as constants): hashed into the key too
FROZEN_INTO_COMPILED = tuple(f"fem/materials/{m}.py" for m in (
    "base", "blemker_fibre", "criscione_shear", "dlm_active", "gaussian_fibre", "hill_active", "mooney_rivlin"))

PACKAGE = Path(__file__).resolve().parent
#: the line that makes a module a compiled source
_IMPORT = re.compile(rb"^[ \t]*from[ \t]+(?:\.+|epcontrol\.)jit[ \t]+import[ \t]+njit\b", re.M)
#: keyed folders kept in the package's ``__pycache__`` (the current one and the latest others:
#: switching between a few branches recompiles nothing)
KEEP = 4

_NOTICE_SHOWN = False


@functools.cache
def sources() -> tuple[str, ...]:
    """The compiled sources (relative to the package, sorted): this file, every module that
    imports :func:`njit` from it, :data:`COMPILED_ELSEWHERE` and :data:`FROZEN_INTO_COMPILED`."""
    found = set()
    for path in PACKAGE.rglob("*.py"):
        text = path.read_bytes()
        if b"jit import njit" in text and _IMPORT.search(text):  # (the substring test is the fast one)
            found.add(path.relative_to(PACKAGE).as_posix())
    return tuple(sorted(found | {"jit.py", *COMPILED_ELSEWHERE, *FROZEN_INTO_COMPILED}))


@functools.cache
def source_key() -> str:
    """``numba-<version>-<hash>`` of the compiled sources (names and bytes)."""
    h = hashlib.sha256()
    for rel in sources():
        h.update(rel.encode() + b"\0" + (PACKAGE / rel).read_bytes() + b"\0")
    return f"numba-{numba.__version__}-{h.hexdigest()[:16]}"


def _user_cache_dir() -> Path | None:
    """The platform's per-user cache folder of epcontrol (numba's own rule), None: no home."""
    try:
        from numba.misc.appdirs import AppDirs

        return Path(AppDirs(appname="epcontrol", appauthor=False).user_cache_dir)
    except Exception:  # noqa: BLE001 - no home directory (or numba moved its helper)
        try:
            return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "epcontrol"
        except RuntimeError:
            return None


def candidates() -> list[Path]:
    """The cache folders tried, in order (see the module docstring)."""
    key = source_key()
    out = []
    if numba.config.CACHE_DIR:
        out.append(Path(numba.config.CACHE_DIR) / "epcontrol" / key)
    out.append(PACKAGE / "__pycache__" / "numba" / key)
    user = _user_cache_dir()
    if user is not None:
        out.append(user / "numba" / key)
    return out


def _writable(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
        return True
    except OSError:
        return False


def _prune(parent: Path, keep: Path):
    """Remove all but the :data:`KEEP` newest (by mtime) keyed folders of ``parent``, ``keep`` one
    of them."""
    others = sorted((p for p in parent.glob("numba-*") if p.is_dir() and p != keep),
                    key=lambda p: p.stat().st_mtime, reverse=True)
    for p in others[KEEP - 1:]:
        shutil.rmtree(p, ignore_errors=True)


@functools.cache
def cache_dir() -> Path | None:
    """The keyed cache folder of this process (created), None: no writable one (then says so
    once on stderr).  A new folder in the package's ``__pycache__`` (one source tree) prunes
    the older ones there to :data:`KEEP`; shared folders (``NUMBA_CACHE_DIR``, the user cache
    dir) may serve several trees and are left alone."""
    tried = candidates()
    for path in tried:
        new = not path.is_dir()
        if _writable(path):
            if new and path.parent == PACKAGE / "__pycache__" / "numba":
                _prune(path.parent, path)
            return path
    _notice("epcontrol: no writable cache folder for compiled code (tried " + ", ".join(map(str, tried))
            + "); compiling in memory, in every process")
    return None


def _notice(line: str):
    global _NOTICE_SHOWN
    if not _NOTICE_SHOWN:
        _NOTICE_SHOWN = True
        print(line, file=sys.stderr, flush=True)


def _relative_source(py_file: str) -> str | None:
    try:
        return Path(py_file).resolve().relative_to(PACKAGE).as_posix()
    except ValueError:
        return None


class _KeyedLocator(_CacheLocator):
    """numba cache locator: ``cache_dir()/<source's sub-package>``, freshness stamp the source key
    (the folder already changes with every compiled source)."""

    def __init__(self, py_func, py_file):
        self._lineno = py_func.__code__.co_firstlineno
        sub = Path(_relative_source(py_file)).parent
        self._path = str(cache_dir().joinpath(*sub.parts))

    def get_cache_path(self):
        return self._path

    def get_source_stamp(self):
        return source_key()

    def get_disambiguator(self):
        return str(self._lineno)

    @classmethod
    def from_function(cls, py_func, py_file):
        if cache_dir() is None or _relative_source(py_file) not in sources():
            return None
        self = cls(py_func, py_file)
        try:
            self.ensure_cache_path()
        except OSError:
            return None
        return self


class _KeyedImpl(CompileResultCacheImpl):
    _locator_classes = [_KeyedLocator]


class _KeyedCache(FunctionCache):
    _impl_class = _KeyedImpl


def njit(**options):
    """``numba.njit(**options)`` cached in :func:`cache_dir` (no cache there: in memory); ``cache``
    is not an option, it is decided here."""
    if "cache" in options:
        raise TypeError("epcontrol.jit.njit decides the cache itself; drop cache=")

    def decorate(func):
        if _relative_source(inspect.getfile(func)) not in sources():
            raise RuntimeError(f"{inspect.getfile(func)}: compiled through epcontrol.jit but not a compiled source "
                               f"(it must import njit from epcontrol.jit, or be in "
                               f"epcontrol.jit.COMPILED_ELSEWHERE) so that its edits refresh the cache")
        dispatcher = numba.njit(**options)(func)
        if isinstance(dispatcher, Dispatcher) and cache_dir() is not None:
            try:
                dispatcher._cache = _KeyedCache(dispatcher.py_func)  # as Dispatcher.enable_caching
            except (OSError, RuntimeError) as exc:  # the folder went away or became read-only
                _notice(f"epcontrol: compiled code not cached ({exc}); compiling in memory")
        return dispatcher

    return decorate


def cached(dispatcher) -> bool | None:
    """True when the cache holds a compiled version of ``dispatcher`` for the current sources,
    False when it will compile (not there, or no cache), None: unknown (numba internals changed)."""
    try:
        cache = dispatcher._cache
        if isinstance(cache, NullCache):
            return False
        return len(cache._cache_file._load_index()) > 0
    except Exception:  # noqa: BLE001 - numba internals; callers only decide whether to print a line
        return None
