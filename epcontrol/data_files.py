"""Checked reading of data files: every defect is one :class:`~epcontrol.errors.InputError`
line that names the file, the line and what was expected (CLI exit 2); ``error`` picks the
subclass (:class:`~epcontrol.errors.MeshError` for mesh and model data).

The data sets' readers (:mod:`epcontrol.models.tongue`, :mod:`epcontrol.models.badin`,
:mod:`epcontrol.fem.mesh_io`) read through these functions only:

* :func:`read_text` -- UTF-8 text (a BOM accepted); a byte that is not UTF-8 is named by line;
* :func:`data_lines` -- the (line number, text) of the non-blank lines, comments removed;
* :func:`read_csv` -- a CSV table after ``#`` comment lines, each value converted and bounded
  by its :class:`Column` (a missing column, a short row, a text where a number goes, NaN);
* :func:`read_ids` -- a whitespace list of integer ids;
* :func:`read_obj` -- a Wavefront OBJ surface (finite vertices, faces naming existing vertices);
* :func:`expand_home` -- ``~`` / ``~user`` in a path value.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError

__all__ = ["Column", "CsvTable", "data_lines", "expand_home", "read_csv", "read_ids", "read_obj", "read_text"]

_SHOWN = 60  # characters of an offending value shown in a message


def expand_home(value, *, file=None, key=None) -> Path:
    """``Path(value)`` with a leading ``~`` or ``~user`` expanded; an unknown user (or no home
    folder) is an :class:`InputError` naming the key, not a ``RuntimeError``."""
    p = Path(value)
    try:
        return p.expanduser()
    except RuntimeError:  # Path.expanduser: "Could not determine home directory."
        user = str(value).split("/", 1)[0]
        raise InputError(f"cannot expand {user} (no such user, or no home folder)", file=file, key=key,
                         value=str(value)[:200], allowed="an absolute path, a path relative to the config's "
                                                         "folder, or ~/... for your own home folder") from None


def read_text(path, *, what: str = "data file", error=InputError) -> str:
    """The UTF-8 text of ``path`` (a leading BOM dropped)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise error(f"{what} not found", file=path) from None
    except IsADirectoryError:
        raise error(f"{what} is a folder, not a file", file=path) from None
    except OSError as e:
        raise error(f"cannot read the {what} ({e.strerror or e})", file=path) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw.count(b"\n", 0, e.start) + 1
        raise error(f"line {line}: not UTF-8 text (byte 0x{raw[e.start]:02x})", file=path,
                         allowed=f"a UTF-8 text {what}") from None
    return text[1:] if text.startswith("\ufeff") else text


def data_lines(path, *, comments=("#",), what: str = "data file", error=InputError) -> list[tuple[int, str]]:
    """(1-based line number, stripped text) of the lines of ``path`` that hold data: each
    ``comments`` character starts a comment to the end of the line."""
    out = []
    for i, raw in enumerate(read_text(path, what=what, error=error).splitlines(), 1):
        for c in comments:
            k = raw.find(c)
            if k >= 0:
                raw = raw[:k]
        s = raw.strip()
        if s:
            out.append((i, s))
    return out


@dataclass(frozen=True)
class Column:
    """A CSV column: ``kind`` "str", "int" or "float" (finite); bounds ``gt`` / ``ge`` on numbers,
    ``choices`` on strings."""
    kind: str = "float"
    gt: float | None = None
    ge: float | None = None
    choices: tuple | None = None

    def allowed(self) -> str:
        if self.kind == "str":
            return "one of " + ", ".join(self.choices) if self.choices else "text"
        what = "an integer" if self.kind == "int" else "a finite number"
        bounds = ([f"> {self.gt:g}"] if self.gt is not None else []) + \
                 ([f">= {self.ge:g}"] if self.ge is not None else [])
        return what + (" " + " and ".join(bounds) if bounds else "")

    def convert(self, text: str):
        """The value of ``text``, or None when it is not one this column takes."""
        if self.kind == "str":
            return text if self.choices is None or text in self.choices else None
        try:
            v = int(text) if self.kind == "int" else float(text)
        except ValueError:
            return None
        if not math.isfinite(v) or (self.gt is not None and not v > self.gt) or \
                (self.ge is not None and not v >= self.ge):
            return None
        return v


@dataclass
class CsvTable:
    """Rows (dicts of the converted columns) of a CSV file, with their line numbers."""
    path: Path
    rows: list
    lines: list
    error_class: type = InputError

    def __len__(self) -> int:
        return len(self.rows)

    def array(self, *names) -> np.ndarray:
        """The columns ``names`` as an (n,) or (n, len(names)) array."""
        a = np.array([[r[n] for n in names] for r in self.rows], dtype=float).reshape(len(self.rows), len(names))
        return a[:, 0] if len(names) == 1 else a

    def error(self, row: int, message: str, **kw) -> InputError:
        """An :class:`InputError` for row ``row`` (its line named)."""
        return self.error_class(f"line {self.lines[row]}: {message}", file=self.path, **kw)


def read_csv(path, columns: dict, *, what: str = "data file", error=InputError) -> CsvTable:
    """The CSV table of ``path``: leading lines starting with ``#`` are comments, then a header
    row holding every name of ``columns`` (name -> :class:`Column`), then one row per line, each
    as long as the header.  Only the named columns are converted and kept."""
    path = Path(path)
    lines = [(i, raw) for i, raw in enumerate(read_text(path, what=what, error=error).splitlines(), 1)
             if raw.strip() and not raw.lstrip().startswith("#")]
    if not lines:
        raise error("no header row (the file holds no data)", file=path,
                         allowed="a CSV header with " + ", ".join(columns))
    parsed = csv.reader([raw for _, raw in lines])
    header = [h.strip() for h in next(parsed)]
    missing = [c for c in columns if c not in header]
    if missing:
        raise error(f"line {lines[0][0]}: the header has no column '{missing[0]}'", file=path,
                         value=",".join(header)[:_SHOWN], allowed="columns " + ", ".join(columns))
    pos = {c: header.index(c) for c in columns}
    rows, numbers = [], []
    for (ln, _), cells in zip(lines[1:], parsed):
        if len(cells) != len(header):
            raise error(f"line {ln}: expected {len(header)} comma-separated values (the header's), "
                             f"found {len(cells)}", file=path, value=",".join(cells)[:_SHOWN])
        row = {}
        for c, col in columns.items():
            text = cells[pos[c]].strip()
            v = col.convert(text)
            if v is None:
                raise error(f"line {ln}: column '{c}' is not {col.allowed()}", file=path,
                                 value=text[:_SHOWN])
            row[c] = v
        rows.append(row)
        numbers.append(ln)
    if not rows:
        raise error("the table has a header and no rows", file=path)
    return CsvTable(path, rows, numbers, error)


def read_ids(path, *, columns: str = "all", comments=("#",), what: str = "id list",
             error=InputError) -> tuple[np.ndarray, list]:
    """The integer ids of a whitespace-separated list and the line of each;
    ``columns="first"`` keeps the first value of a line (``.node`` files).  Integral floats
    (``12.0``) are taken as the integer."""
    ids, where = [], []
    for ln, s in data_lines(path, comments=comments, what=what, error=error):
        for t in (s.split()[:1] if columns == "first" else s.split()):
            try:
                v = int(t)
            except ValueError:
                try:
                    f = float(t)
                except ValueError:
                    f = math.nan
                if not (math.isfinite(f) and f == int(f)):
                    raise error(f"line {ln}: not an integer id", file=path, value=t[:_SHOWN]) from None
                v = int(f)
            ids.append(v)
            where.append(ln)
    if not ids:
        raise error(f"the {what} is empty", file=path)
    return np.array(ids, dtype=np.int64), where


#: OBJ statements a surface file may hold besides ``v`` and ``f`` (ignored)
OBJ_OTHER = ("vt", "vn", "vp", "l", "p", "o", "g", "s", "mg", "usemtl", "mtllib")


def read_obj(path, *, what: str = "OBJ surface", error=InputError) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n, 3; finite, as written: m) and triangles (m, 3; 0-based, polygons split as fans)
    of a Wavefront OBJ file.  A face index is 1..n, or negative counting back from the last
    vertex written so far; a face has at least 3 vertices."""
    V, T, faces = [], [], []
    for ln, s in data_lines(path, what=what, error=error):
        tok = s.split()
        if tok[0] == "v":
            try:
                xyz = [float(t) for t in tok[1:4]]
            except ValueError:
                xyz = []
            if len(xyz) != 3 or not all(math.isfinite(x) for x in xyz):
                raise error(f"line {ln}: a vertex needs 3 finite coordinates", file=path, value=s[:_SHOWN],
                                 allowed="v x y z [w]")
            V.append(xyz)
        elif tok[0] == "f":
            try:
                idx = [int(t.split("/")[0]) for t in tok[1:]]
            except ValueError:
                idx = []
            if len(idx) < 3:
                raise error(f"line {ln}: a face needs 3 or more vertex indices", file=path, value=s[:_SHOWN],
                                 allowed="f i j k ... (integers, optionally i/t/n)")
            for i in idx:
                if i == 0 or i < -len(V):
                    raise error(f"line {ln}: face vertex index {i} names no vertex", file=path,
                                     value=s[:_SHOWN], allowed=f"1..n or -{len(V)}..-1 (OBJ indices)")
            idx = [i - 1 if i > 0 else len(V) + i for i in idx]
            faces.append((ln, s, max(idx)))
            T.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1))
        elif tok[0] not in OBJ_OTHER:
            raise error(f"line {ln}: not an OBJ statement", file=path, value=s[:_SHOWN],
                             allowed="v, f, " + ", ".join(OBJ_OTHER) + ", # comments")
    if not V or not T:
        raise error(f"the {what} has no {'vertices' if not V else 'faces'}", file=path,
                         allowed="v and f lines")
    for ln, s, top in faces:  # a positive index may name a vertex written later in the file
        if top >= len(V):
            raise error(f"line {ln}: face vertex index {top + 1} beyond the {len(V)} vertices", file=path,
                             value=s[:_SHOWN], allowed=f"1..{len(V)}")
    return np.asarray(V, dtype=float), np.asarray(T, dtype=np.int64)
