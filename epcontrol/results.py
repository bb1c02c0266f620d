"""Result writer: nothing lost, nothing mixed.

All files go into a staging folder beside the output folder (``.<name>.partial-<pid>``);
each write is final there (temporary file + ``os.replace``).  :meth:`ResultWriter.commit`
swaps the staging folder into place -- on success and on failure or interrupt alike, with
``status.txt`` (and ``error.txt``) saying what happened.  Old results are removed only once
the new folder is complete, so the output folder never holds a mix of two runs.

    with ResultWriter("results/pair", overwrite=True) as out:
        out.write_csv("results.csv", df)
        out.save_figure("force.png", fig)
    # committed with status "ok"; on an exception: committed with the error, re-raised
"""

from __future__ import annotations

import datetime as _dt
import os
import shutil
import traceback
from pathlib import Path, PurePosixPath

from .errors import InputError, NumericalError

__all__ = ["ResultWriter", "STATUS_FILE", "ERROR_FILE"]

STATUS_FILE = "status.txt"
ERROR_FILE = "error.txt"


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
        ``overwrite`` (replace whatever is there) or ``replace_ok`` (replace it if it holds
        earlier epcontrol results, i.e. a ``status.txt``, written by the same ``job``) is given.
    job : str, optional
        What wrote the results (``"default"`` for the CLI's no-argument job, ``"run"`` for
        ``epcontrol run CONFIG``); recorded in ``status.txt`` as ``job: ...``.  With
        ``replace_ok``, results recorded under another job are refused (so the default job
        never silently replaces the results of an explicit run); untagged results are replaced.
    protect : paths
        Folders that must survive: ``out_dir`` may not be one of them or contain one
        (the current folder and the home folder are always protected).
    """

    def __init__(self, out_dir, *, overwrite: bool = False, replace_ok: bool = False, protect=(),
                 job: str | None = None):
        self.out_dir = Path(out_dir)
        self.job = job
        self.check_target(self.out_dir, overwrite=overwrite, replace_ok=replace_ok, protect=protect, job=job)
        target = Path(os.path.abspath(self.out_dir))
        self._target = target
        base = f".{target.name}.partial-{os.getpid()}"
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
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
        self.status: str | None = None
        self.written: list[str] = []
        self._committed = False

    # ------------------------------------------------------------------ checks
    @staticmethod
    def check_target(out_dir, *, overwrite: bool = False, replace_ok: bool = False, protect=(),
                     job: str | None = None) -> None:
        """Raise :class:`InputError` if ``out_dir`` may not receive (or be replaced by) results."""
        out_dir = Path(out_dir)
        shown = str(out_dir)
        try:
            return ResultWriter._check_target(out_dir, shown, overwrite, replace_ok, protect, job)
        except OSError as e:  # e.g. a name too long for the file system
            raise InputError(f"invalid output folder ({e.strerror or e})", file=shown[:200],
                             allowed="a folder you can write to") from None

    @staticmethod
    def _check_target(out_dir: Path, shown: str, overwrite, replace_ok, protect, job) -> None:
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
        if out_dir.is_dir() and any(out_dir.iterdir()):
            if overwrite:
                return
            status = out_dir / STATUS_FILE
            earlier = _recorded_job(status) if status.is_file() else None
            if replace_ok and status.is_file() and earlier in (None, job):
                return
            what = ("already holds results" if status.is_file() else "is not empty")
            if replace_ok and status.is_file():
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

        Returns the output folder.  Used on success and on failure/interrupt alike.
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
            self.write_text(ERROR_FILE, f"{type(error).__name__}: {error}\n\n{tb}")
        self.write_text(STATUS_FILE, "\n".join(lines) + "\n")

        target = self._target
        old = None
        if target.exists() or target.is_symlink():
            old = _unique_sibling(target.parent, f".{target.name}.old-{os.getpid()}")
            os.rename(target, old)
        try:
            os.rename(self.staging, target)
        except BaseException:
            if old is not None:
                os.rename(old, target)
            raise
        self._committed = True
        if old is not None:
            if old.is_dir() and not old.is_symlink():
                shutil.rmtree(old, ignore_errors=True)
            else:
                old.unlink()
        return self.out_dir

    # ------------------------------------------------------------------ context manager
    def __enter__(self) -> "ResultWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if self._committed:
            return False
        if exc is None:
            self.commit("ok")
            return False
        if isinstance(exc, KeyboardInterrupt):
            status = "interrupted"
        elif isinstance(exc, NumericalError):
            status = "numerical failure"
        elif isinstance(exc, InputError):
            status = "invalid input"
        else:
            status = "error"
        try:
            self.commit(status, error=exc)
        except Exception as e2:  # never mask the original error; the staging folder stays
            import sys

            print(f"epcontrol: warning: could not commit results ({e2}); "
                  f"partial results left in {self.staging}", file=sys.stderr)
        return False

    def __repr__(self) -> str:
        state = f"committed ({self.status})" if self._committed else "open"
        return f"ResultWriter({str(self.out_dir)!r}, {state}, {len(self.written)} files)"

