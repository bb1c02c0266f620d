"""Result writer: nothing lost, nothing mixed.

All files go into a staging folder beside the output folder (``.<name>.partial-<pid>``);
each write is final there (temporary file + ``os.replace``).  :meth:`ResultWriter.commit`
swaps the staging folder into place -- on success and on failure or interrupt alike, with
``status.txt`` (and ``error.txt``) saying what happened.  Old results are removed only once
the new folder is complete, so the output folder never holds a mix of two runs.

Safety rules:

- a folder is replaced only if epcontrol wrote it: its ``status.txt`` (the marker of a
  committed folder) lists every entry in it; a folder with anything else is refused;
- a lock (``.<name>.lock`` beside the folder, ``flock``) is held from the checks to the commit,
  so a second writer into the same folder is refused;
- earlier results are replaced only by a run that ended (status ``ok`` or ``failed``); the
  partial results of an interrupted or broken run go beside them (``<name>.incomplete``);
- invalid input (an :class:`~epcontrol.errors.InputError`) found inside a run writes nothing:
  the staging folder is removed, the output folder stays as it was (absent, or the earlier
  results), so the corrected re-run is not refused;
- staging folders left by a killed run (``.<name>.partial-PID``) are reported and removed
  by the next writer of the same folder (one holding a complete ``status.txt`` is kept,
  renamed to ``<name>.incomplete``).

    with ResultWriter("results/pair", overwrite=True) as out:
        out.write_csv("results.csv", df)
        out.save_figure("force.png", fig)
    # committed with status "ok"; on an exception: committed with the error, re-raised --
    # except invalid input (an InputError), which leaves the output folder as it was

Size: the output-safety contract (staging, lock, atomic commit, status file, restore) is one state
machine; its invariants would otherwise span files.
"""

from __future__ import annotations

import datetime as _dt
import os
import shutil
import traceback
from pathlib import Path, PurePosixPath

from .errors import InputError, NumericalError

__all__ = ["ResultWriter", "OutputLock", "CommitError", "STATUS_FILE", "ERROR_FILE", "owned_by_epcontrol"]

STATUS_FILE = "status.txt"
ERROR_FILE = "error.txt"
#: the statuses of a run that ended; only such a run replaces earlier results
ENDED = ("ok", "failed")


class CommitError(OSError):
    """The results could not be moved into place; ``location`` is where they are."""

    def __init__(self, message: str, location: Path):
        super().__init__(message)
        self.location = location


def _warn(message: str) -> None:
    import sys

    print("epcontrol: warning: " + " ".join(str(message).split()), file=sys.stderr, flush=True)


def _status_fields(status_file: Path) -> dict | None:
    """The ``key: value`` lines of an epcontrol ``status.txt`` (None if it is not one)."""
    try:
        text = status_file.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return None
    fields = {}
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if sep:
            fields.setdefault(key.strip(), value.strip())
    if "status" not in fields or "files" not in fields or not text.startswith("status:"):
        return None
    return fields


def owned_by_epcontrol(folder) -> tuple[bool, str]:
    """``(True, "")`` if ``folder`` holds only what an epcontrol run wrote there (its
    ``status.txt`` lists every entry), else ``(False, reason)``.  An empty folder is owned."""
    folder = Path(folder)
    entries = sorted(p.name for p in folder.iterdir())
    if not entries:
        return True, ""
    fields = _status_fields(folder / STATUS_FILE)
    if fields is None:
        return False, "holds files epcontrol did not write (no epcontrol status.txt)"
    listed = fields.get("files", "")
    known = {STATUS_FILE, ERROR_FILE}
    if listed != "(none)":
        known.update(f.strip().split("/")[0] for f in listed.split(", ") if f.strip())
    foreign = [e for e in entries if e not in known]
    if foreign:
        return False, f"holds files epcontrol did not write ({', '.join(foreign[:3])}" + \
            (", ..." if len(foreign) > 3 else "") + ")"
    return True, ""


class OutputLock:
    """An exclusive lock on a results folder: ``flock`` on ``.<name>.lock`` beside it (released
    by the kernel if the process dies).  Re-entrant within one process.  Taking it cleans what
    killed runs left beside the folder (see :func:`_clean_stale`)."""

    _held: dict = {}  # lock path -> [fd, count]

    def __init__(self, out_dir):
        target = Path(os.path.abspath(out_dir))
        self.path = target.parent / f".{target.name}.lock"
        self._mine = False

    def acquire(self) -> "OutputLock":
        import fcntl

        key = str(self.path)
        if key in OutputLock._held:
            OutputLock._held[key][1] += 1
            self._mine = True
            return self
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise InputError(f"cannot create the output folder ({e.strerror or e})", file=str(self.path.parent),
                             allowed="a folder you can write to") from None
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as e:
                raise InputError(f"cannot write beside the output folder ({e.strerror or e})",
                                 file=str(self.path.parent), allowed="a folder you can write to") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                try:
                    holder = os.read(fd, 64).decode("ascii", "replace").strip() or "?"
                finally:
                    os.close(fd)
                raise InputError(f"another epcontrol run (pid {holder}) is writing into this output folder",
                                 file=str(self.path.parent / self.path.name[1:-5]),
                                 allowed="one run per output folder at a time (wait for it, or choose "
                                         "another folder with --out)") from None
            try:  # the file may have been unlinked by its last holder between open and flock
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except OSError:
                same = False
            if not same:
                os.close(fd)
                continue
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
            OutputLock._held[key] = [fd, 1]
            self._mine = True
            _clean_stale(self.path.parent / self.path.name[1:-len(".lock")])  # nobody else writes there now
            return self

    def release(self) -> None:
        if not self._mine:
            return
        self._mine = False
        key = str(self.path)
        entry = OutputLock._held.get(key)
        if entry is None:
            return
        entry[1] -= 1
        if entry[1] > 0:
            return
        del OutputLock._held[key]
        try:
            os.unlink(self.path)  # still locked: a waiting writer re-checks the inode
        except OSError:
            pass
        os.close(entry[0])

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
        return False


def _clean_stale(target: Path) -> None:
    """Under the lock: report and clean what killed runs left beside ``target``."""
    prefix_p, prefix_o = f".{target.name}.partial-", f".{target.name}.old-"
    try:
        siblings = list(target.parent.iterdir())
    except OSError:
        return
    for p in siblings:
        if not p.is_dir() or p.is_symlink():
            continue
        if p.name.startswith(prefix_p):
            if _status_fields(p / STATUS_FILE) is not None:  # complete, only the rename failed
                dest = _unique_sibling(target.parent, f"{target.name}.incomplete")
                try:
                    os.rename(p, dest)
                    _warn(f"results of an earlier run that were never moved into place: now in {dest}")
                except OSError:
                    _warn(f"results of an earlier run that were never moved into place: in {p}")
                continue
            shutil.rmtree(p, ignore_errors=True)
            _warn(f"removed {p}, the staging folder of an earlier run that was killed "
                  f"(pid {p.name[len(prefix_p):]})")
        elif p.name.startswith(prefix_o):
            if target.exists() or target.is_symlink():  # killed while removing replaced results
                shutil.rmtree(p, ignore_errors=True)
                _warn(f"removed {p}, replaced results an earlier run was deleting when it was killed")
            else:  # killed between the two renames of a commit: put the old results back
                try:
                    os.rename(p, target)
                    _warn(f"restored {target} from {p} (an earlier run was killed while replacing it)")
                except OSError:
                    pass


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _unique_sibling(parent: Path, stem: str) -> Path:
    """``parent/stem``, or ``parent/stem-1``, ... -- the first that does not exist."""
    candidate, n = parent / stem, 0
    while candidate.exists() or candidate.is_symlink():
        n += 1
        candidate = parent / f"{stem}-{n}"
    return candidate


def _recorded_job(status_file: Path) -> str | None:
    """The ``job:`` recorded in an earlier ``status.txt`` (None if untagged or unreadable)."""
    try:
        for line in status_file.read_text(encoding="utf-8", errors="replace").splitlines():
            if line.startswith("job:"):
                return line[len("job:"):].strip() or None
    except OSError:
        return None
    return None


def atomic_write(path: Path, write) -> None:
    """``write(tmp)`` to a temporary file beside ``path``, then rename it onto ``path`` (atomic
    on POSIX); the temporary file is removed if writing fails or is interrupted."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise


class ResultWriter:
    """Writes one run's result files into ``out_dir``.

    Parameters
    ----------
    out_dir : path
        The results folder.  If it exists and is not empty it is refused unless
        ``overwrite`` (replace earlier epcontrol results) or ``replace_ok`` (replace them if
        they were written by the same ``job``) is given.  A folder holding anything epcontrol
        did not write is never replaced.
    job : str, optional
        What wrote the results (``"default"`` for the CLI's no-argument job, ``"run"`` for
        ``epcontrol run CONFIG``); recorded in ``status.txt`` as ``job: ...``.  With
        ``replace_ok``, results recorded under another job (or none) are refused (so the default
        job never silently replaces the results of an explicit run).
    keep_earlier : bool
        Earlier results are replaced only by a run that ended (``ok`` / ``failed``); the
        partial results of any other go to ``<name>.incomplete`` beside them.  False (a sweep's
        point records): the commit replaces them whatever the status.
    probe : bool
        Write (and fsync) a 64 kB probe into the staging folder first, so that a full or
        read-only file system is refused before the run (False: a sweep's point records).
    protect : paths
        Folders that must survive: ``out_dir`` may not be one of them or contain one
        (the current folder and the home folder are always protected).
    """

    def __init__(self, out_dir, *, overwrite: bool = False, replace_ok: bool = False, protect=(),
                 job: str | None = None, keep_earlier: bool = True, probe: bool = True):
        self.out_dir = Path(out_dir)
        self.job = job
        self.keep_earlier = keep_earlier
        self._committed = False
        self.staging = None
        self.check_target(self.out_dir, overwrite=overwrite, replace_ok=replace_ok, protect=protect, job=job)
        target = Path(os.path.abspath(self.out_dir))
        self._target = target
        self._lock = OutputLock(target).acquire()
        try:
            # again under the lock: another writer may have committed meanwhile
            self.check_target(self.out_dir, overwrite=overwrite, replace_ok=replace_ok, protect=protect, job=job)
            base = f".{target.name}.partial-{os.getpid()}"
            try:
                while True:
                    staging = _unique_sibling(target.parent, base)
                    try:
                        staging.mkdir()
                        break
                    except FileExistsError:  # raced with another writer
                        continue
            except OSError as e:  # a parent that is a file, a read-only or virtual file system, ...
                raise InputError(f"cannot create the output folder ({e.strerror or e})", file=str(self.out_dir),
                                 allowed="a folder you can write to") from None
            self.staging = staging
            if probe:  # the file system takes data (not full, not read-only): probe before the run
                try:
                    probe_file = staging / ".epcontrol-probe"
                    with open(probe_file, "wb") as f:
                        f.write(b" " * 65536)
                        f.flush()
                        os.fsync(f.fileno())
                    probe_file.unlink()
                except OSError as e:
                    shutil.rmtree(staging, ignore_errors=True)
                    raise InputError(f"cannot write into the output folder ({e.strerror or e})",
                                     file=str(self.out_dir),
                                     allowed="a folder on a writable file system with free space") from None
        except BaseException:
            self._lock.release()
            raise
        self.location = self.staging
        self.status: str | None = None
        self.written: list[str] = []

    # ------------------------------------------------------------------ checks
    @staticmethod
    def check_target(out_dir, *, overwrite: bool = False, replace_ok: bool = False, protect=(),
                     job: str | None = None, contents: bool = True) -> None:
        """Raise :class:`InputError` if ``out_dir`` may not receive (or be replaced by) results.

        ``contents=False`` checks only the place (not a file, the current, home or root folder,
        a mount point, writable), for callers that judge the contents themselves (sweeps)."""
        out_dir = Path(out_dir)
        shown = str(out_dir)
        try:
            return ResultWriter._check_target(out_dir, shown, overwrite, replace_ok, protect, job, contents)
        except OSError as e:  # e.g. a name too long for the file system
            raise InputError(f"invalid output folder ({e.strerror or e})", file=shown[:200],
                             allowed="a folder you can write to") from None

    @staticmethod
    def _check_target(out_dir: Path, shown: str, overwrite, replace_ok, protect, job, contents=True) -> None:
        if out_dir.exists() and not out_dir.is_dir():
            raise InputError("output path exists and is not a folder", file=shown,
                             allowed="a new or empty folder, or one holding earlier results (--overwrite)")
        resolved = out_dir.resolve()
        guarded = [Path.cwd(), Path.home(), *map(Path, protect)]
        for g in guarded:
            try:
                g = g.resolve()
            except OSError:
                continue
            if resolved == g or resolved in g.parents:
                raise InputError(
                    f"refusing to use (and later replace) a folder that is or contains {g}", file=shown,
                    allowed="a dedicated results folder (e.g. results/<name>)",
                )
        if resolved == Path(resolved.anchor):
            raise InputError("refusing to write results into the file-system root", file=shown)
        if out_dir.is_dir() and os.path.ismount(out_dir):
            raise InputError("the output folder is a mount point (results are moved into place by renaming "
                             "a folder, which a mount point cannot be)", file=shown,
                             allowed="a folder inside it, e.g. " + str(out_dir / "results"))
        if out_dir.is_dir() and not os.access(out_dir, os.W_OK | os.X_OK):
            raise InputError("the output folder is not writable", file=shown, allowed="a folder you can write to")
        if contents and out_dir.is_dir() and any(out_dir.iterdir()):
            owned, why = owned_by_epcontrol(out_dir)
            if not owned:
                raise InputError(f"output folder {why}; refusing to replace it, also with --overwrite",
                                 file=shown, allowed="a new or empty folder, or one holding only epcontrol results")
            if overwrite:
                return
            earlier = _recorded_job(out_dir / STATUS_FILE)
            if replace_ok and earlier == job:
                return
            what = "already holds results"
            if replace_ok:
                what += f" of another job ({earlier!r}, not {job!r})"
            raise InputError(f"output folder {what}; pass --overwrite to replace it "
                             "(or choose another folder with --out)", file=shown)

    # ------------------------------------------------------------------ paths
    def _check_open(self):
        if self._committed:
            raise RuntimeError(f"ResultWriter for {self.out_dir} is already committed")

    def path(self, name: str) -> Path:
        """Path of ``name`` inside the staging folder (parent folders created).

        For code that writes its own files (VTU, ...): the file is final once closed.
        ``name`` is relative and may contain sub-folders (``vtu/step_0001.vtu``).
        """
        self._check_open()
        rel = PurePosixPath(str(name).replace(os.sep, "/"))
        if not str(name) or rel.is_absolute() or ".." in rel.parts or Path(str(name)).is_absolute():
            raise ValueError(f"result file name must be relative and inside the folder, got {name!r}")
        p = self.staging.joinpath(*rel.parts)
        p.parent.mkdir(parents=True, exist_ok=True)
        rel_text = str(rel)
        if rel_text not in self.written:
            self.written.append(rel_text)
        return p

    def _atomic(self, name: str, write) -> Path:
        p = self.path(name)
        atomic_write(p, write)
        return p

    # ------------------------------------------------------------------ writers
    def write_csv(self, name: str, dataframe, *, index: bool = False, **kwargs) -> Path:
        """Write a DataFrame as CSV (one header row, floats at full round-trip precision)."""
        import pandas as pd

        if not name.lower().endswith(".csv"):
            name = name + ".csv"
        if not isinstance(dataframe, pd.DataFrame):
            dataframe = pd.DataFrame(dataframe)
        kwargs.setdefault("float_format", None)  # pandas writes repr(): shortest round-trip form
        return self._atomic(name, lambda tmp: dataframe.to_csv(tmp, index=index, **kwargs))

    def write_text(self, name: str, text: str) -> Path:
        """Write a UTF-8 text file."""
        return self._atomic(name, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))

    def save_figure(self, name: str, fig, *, dpi: int = 150, close: bool = True, **kwargs) -> Path:
        """Save a matplotlib figure as PNG (rendered by Agg) and close it."""
        if "." not in PurePosixPath(name).name:
            name = name + ".png"
        kwargs.setdefault("bbox_inches", "tight")
        try:
            return self._atomic(name, lambda tmp: fig.savefig(tmp, format="png", dpi=dpi, **kwargs))
        finally:
            if close:
                try:
                    import matplotlib.pyplot as plt

                    plt.close(fig)
                except Exception:
                    pass

    def flush(self) -> None:
        """No-op: every write is already final in the staging folder."""

    # ------------------------------------------------------------------ commit
    @property
    def committed(self) -> bool:
        return self._committed

    def commit(self, status: str = "ok", *, message: str = "", error: BaseException | None = None) -> Path:
        """Write ``status.txt`` (and ``error.txt``) and swap the staging folder into place.

        Returns the folder the results are in: the output folder, or ``<name>.incomplete``
        beside it when a run that did not end (interrupt, numerical failure, error) would
        replace earlier results.  Used on success and on failure/interrupt alike.  Raises
        :class:`CommitError` (naming the staging folder, which is kept) if the move fails.
        """
        self._check_open()
        self.status = status
        lines = [f"status: {status}", f"finished: {_now()}"]
        if self.job:
            lines.append(f"job: {self.job}")
        if message:
            lines.append("message: " + " ".join(str(message).split()))
        if error is not None:
            lines.append(f"error: {type(error).__name__}: " + " ".join(str(error).split()))
        files = [f for f in self.written if f not in (STATUS_FILE, ERROR_FILE)]
        lines.append("files: " + (", ".join(files) if files else "(none)"))
        if error is not None:
            tb = "".join(traceback.format_exception(type(error), error, error.__traceback__))
            try:
                self.write_text(ERROR_FILE, f"{type(error).__name__}: {error}\n\n{tb}")
            except OSError:  # a full disk: status.txt below still says what happened, or the commit fails
                self.written.remove(ERROR_FILE) if ERROR_FILE in self.written else None
        try:
            self.write_text(STATUS_FILE, "\n".join(lines) + "\n")
        except OSError as e:
            self._fail_commit(e, "writing status.txt")

        target = self._target
        dest = target
        if self.keep_earlier and status not in ENDED and target.is_dir() and any(target.iterdir()):
            # earlier results stay until a run ends: the partial ones go beside them
            dest = _unique_sibling(target.parent, f"{target.name}.incomplete")
        old = None
        try:
            if dest == target and (target.exists() or target.is_symlink()):
                old = _unique_sibling(target.parent, f".{target.name}.old-{os.getpid()}")
                os.rename(target, old)
            try:
                os.rename(self.staging, dest)
            except BaseException:
                if old is not None:
                    os.rename(old, target)
                raise
        except OSError as e:
            self._fail_commit(e, f"moving them to {dest}")
        self._committed = True
        self.location = dest
        try:
            if old is not None:
                if old.is_dir() and not old.is_symlink():
                    shutil.rmtree(old, ignore_errors=True)
                else:
                    old.unlink()
        finally:
            self._lock.release()
        return self.out_dir if dest == target else dest

    def _fail_commit(self, e: OSError, what: str):
        """A commit that failed: the staged results stay where they are, and say so."""
        self._committed = True  # nothing more goes into the staging folder
        self.location = self.staging
        try:  # a visible name, which no later run cleans up as a killed run's staging folder
            visible = _unique_sibling(self._target.parent, f"{self._target.name}.incomplete")
            os.rename(self.staging, visible)
            self.location = visible
        except OSError:
            pass
        self._lock.release()
        raise CommitError(f"could not commit the results ({what}: {e.strerror or e}); they are in "
                          f"{self.location}", self.location) from e

    # ------------------------------------------------------------------ context manager
    def __enter__(self) -> "ResultWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if self._committed:
            return False
        if exc is None:
            self.commit("ok")
            return False
        if isinstance(exc, InputError):  # invalid input found after the checks: no results at all
            self.abandon()
            return False
        if isinstance(exc, KeyboardInterrupt):
            status = "interrupted"
        elif isinstance(exc, NumericalError):
            status = "numerical failure"
        else:
            status = "error"
        try:
            self.commit(status, error=exc)
        except Exception as e2:  # never mask the original error; the staging folder stays
            if not isinstance(e2, CommitError):
                self._committed = True
                self.location = self.staging
                self._lock.release()
            _warn(f"could not commit results ({e2}); partial results left in {self.staging}")
        return False

    def abandon(self) -> None:
        """Remove the staging folder without committing (nothing was written worth keeping)."""
        if not self._committed:
            self._committed = True
            shutil.rmtree(self.staging, ignore_errors=True)
            self._lock.release()

    def __del__(self):
        lock = getattr(self, "_lock", None)
        if lock is not None and not getattr(self, "_committed", True):
            lock.release()

    def __repr__(self) -> str:
        state = f"committed ({self.status})" if self._committed else "open"
        return f"ResultWriter({str(self.out_dir)!r}, {state}, {len(self.written)} files)"

