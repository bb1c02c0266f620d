"""``epcontrol data fetch`` / ``data status`` against a loopback mirror built from the shared data.

The mirror lays the shared files out at their upstream paths (``<owner>/<repo>/<commit>/<path>``)
and serves them with http.server on 127.0.0.1; the fetched folder must equal the shared one file
by file (copied files byte for byte, derived files value for value at their printed precision).
"""

from __future__ import annotations

import contextlib
import csv
import functools
import http.server
import os
import shutil
import socket
import threading
from pathlib import Path

import pytest

from epcontrol import cli, data, data_fetch
from epcontrol.errors import InputError

#: Files of the shared folders that are not upstream data and that no fetch writes
NOT_FETCHED = {"tongue": {"README.md", "validate_tongue.py"}, "badinface": {"README.md", "validate_badinface.py"}}
SERVER_LIFETIME_S = 120.0


def _shared(dataset):
    d = data.find_data_dir(dataset)
    if d is None or not (d / "mesh").is_dir():
        pytest.skip(f"the shared '{dataset}' data is absent (set ${data.DATASETS[dataset].env_var})")
    return d


def _contour_source(shared: Path) -> bytes:
    """geometry/tongueContourNodes.txt rebuilt from the shared derived list (id - 1, space-ended);
    the fetch's sha256 check proves it equals the upstream bytes."""
    ids = [int(ln) for ln in (shared / "midsagittal_contour_nodes.txt").read_text().splitlines()
           if ln.strip() and not ln.startswith("#")]
    return ("".join(f"{i - 1} " for i in ids) + "\n").encode()


def _build_mirror(root: Path, dataset: str, shared: Path) -> Path:
    base = root / data_fetch.REPOSITORY / data_fetch.COMMIT
    for s in data_fetch.SOURCES[dataset]:
        target = base / s.upstream
        target.parent.mkdir(parents=True, exist_ok=True)
        if s.local is not None:
            shutil.copyfile(shared / s.local, target)
        elif s.upstream.endswith("tongueContourNodes.txt"):
            target.write_bytes(_contour_source(shared))
        else:
            raise AssertionError(f"no way to mirror {s.upstream}")
    return base


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *a):
        pass


@contextlib.contextmanager
def _serve(folder: Path):
    """http.server on a free 127.0.0.1 port in a thread; stops at exit or after SERVER_LIFETIME_S."""
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(_Quiet, directory=str(folder)))
    t = threading.Thread(target=srv.serve_forever, daemon=True)
    t.start()
    stop = threading.Timer(SERVER_LIFETIME_S, srv.shutdown)
    stop.daemon = True
    stop.start()
    try:
        yield f"http://127.0.0.1:{srv.server_address[1]}"
    finally:
        stop.cancel()
        srv.shutdown()
        srv.server_close()
        t.join(5)


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rows(path: Path):
    return [r for r in csv.reader([ln for ln in path.read_text().splitlines() if not ln.startswith("#")]) if r]


#: Badin tables whose direction columns are those of the fibre segment nearest to an element centroid
NEAREST_SEGMENT_COLUMNS = {"muscles/muscle_elements.csv": ("dx", "dy", "dz"),
                           "oop_fibre_directions.csv": ("dx_mac", "dy_mac", "dz_mac")}


class _Segments:
    """Fibre segments (fetched muscle_fibres.csv) and element centroids (fetched mesh): the unit
    directions of all segments at the smallest distance from an element -- when two segments meet
    at the nearest point, either one is the nearest segment."""

    def __init__(self, folder: Path):
        import numpy as np

        from epcontrol.fem.mesh_io import read_ansys

        self.np = np
        rows = _rows(folder / "muscles/muscle_fibres.csv")
        head, polys = rows[0], {}
        for r in rows[1:]:
            polys.setdefault((r[0], r[1], r[2]), []).append([float(r[head.index(c)]) for c in "xyz"])
        self.seg = {}
        for (m, _s, _f), pts in polys.items():
            p = np.array(pts)
            self.seg.setdefault(m, []).extend(zip(p[:-1], p[1:]))
        mesh = read_ansys(next((folder / "mesh").glob("*.node")), next((folder / "mesh").glob("*.elem")))
        self.cen = dict(zip((int(c) for c in mesh.cell_ids), mesh.cell_centroids()))

    def tied(self, muscle: str, elem: int):
        np = self.np
        A, B = (np.array(v) for v in zip(*self.seg[muscle]))
        c, AB = self.cen[elem], B - A
        t = np.clip(np.einsum("ij,ij->i", c - A, AB) / np.einsum("ij,ij->i", AB, AB), 0, 1)
        d = np.linalg.norm(A + t[:, None] * AB - c, axis=1)
        k = np.flatnonzero(d <= d.min() * (1 + 1e-12))
        return AB[k] / np.linalg.norm(AB[k], axis=1)[:, None]


def _same_value(got: str, want: str) -> bool:
    """Equal, or equal numbers within one unit of the last printed digit of ``want``."""
    if got == want:
        return True
    try:
        g, w = float(got), float(want)
    except ValueError:
        return False
    mant, _, exp = want.lower().partition("e")
    ulp = 10.0 ** -(len(mant.split(".")[1]) if "." in mant else 0) * 10.0 ** int(exp or 0)
    return abs(g - w) <= ulp * (1 + 1e-9)


def _compare(fetched: Path, shared: Path, dataset: str):
    copied = {s.local for s in data_fetch.SOURCES[dataset] if s.local}
    want = {str(p.relative_to(shared)) for p in shared.rglob("*") if p.is_file()} - NOT_FETCHED[dataset]
    got = {str(p.relative_to(fetched)) for p in fetched.rglob("*") if p.is_file()} - {data_fetch.MARKER}
    assert got == want, (sorted(want - got), sorted(got - want))
    segments = _Segments(fetched) if dataset == "badinface" else None
    for rel in sorted(want):
        if rel in copied:
            assert (fetched / rel).read_bytes() == (shared / rel).read_bytes(), rel
            continue
        a, b = _rows(fetched / rel), _rows(shared / rel)
        assert len(a) == len(b), rel
        free_text = b[0].index("how_chosen") if "how_chosen" in b[0] else None
        near = [b[0].index(c) for c in NEAREST_SEGMENT_COLUMNS.get(rel, ())]
        ties = 0
        for i, (ra, rb) in enumerate(zip(a, b)):
            assert len(ra) == len(rb), (rel, i)
            if near and i > 0 and not all(_same_value(ra[j], rb[j]) for j in near):
                muscle, elem = ("OOP", int(ra[0])) if rel.startswith("oop") else (ra[0], int(ra[1]))
                want_dir = [rb[j] for j in near]
                tied = segments.tied(muscle, elem)
                assert len(tied) > 1 and any(all(_same_value(f"{s * v:.6f}", w) for v, w in zip(u, want_dir))
                                             for u in tied for s in (1, -1)), (rel, i, ra, rb)
                ties += 1
                ra = [rb[j] if j in near else x for j, x in enumerate(ra)]
            for j, (x, y) in enumerate(zip(ra, rb)):
                if j == free_text and i > 0:
                    continue  # the landmark rule in words
                assert _same_value(x, y), (rel, i, b[0][j] if j < len(b[0]) else j, x, y)
        assert ties <= 0.1 * len(b), (rel, ties)


@pytest.mark.parametrize("dataset", ["tongue", "badinface"])
def test_fetch_from_loopback_mirror_equals_shared_data(dataset, tmp_path, capsys):
    shared = _shared(dataset)
    _build_mirror(tmp_path / "mirror", dataset, shared)
    dest = tmp_path / "out" / dataset
    with _serve(tmp_path / "mirror") as url:
        rc = cli.main(["data", "fetch", dataset, "--dest", str(dest), "--mirror", url, "-q"])
    out = capsys.readouterr().out.strip().splitlines()
    assert rc == 0
    assert out[-1] == str(dest.absolute())
    _compare(dest, shared, dataset)
    assert sorted(p.name for p in dest.parent.iterdir()) == [dataset]  # no temporary folder left
    assert data.require_data_dir(dataset, dest) == dest
    if dataset == "tongue":  # the package reads the fetched folder as it reads the shared one
        from epcontrol.models.tongue import load_tongue

        assert len(load_tongue(dest).bundles) == 21


def _fetch_fails(dataset, dest, mirror, capsys):
    rc = cli.main(["data", "fetch", dataset, "--dest", str(dest), "--mirror", mirror, "-q"])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1
    return err


def test_checksum_mismatch_writes_nothing_and_names_the_file(tmp_path, capsys):
    shared = _shared("tongue")
    base = _build_mirror(tmp_path / "mirror", "tongue", shared)
    bad = base / "src/artisynth/models/tongue3d/geometry/Fibers.mac"
    bad.write_bytes(bad.read_bytes().replace(b"FIBER(1,1,1)=398", b"FIBER(1,1,1)=399"))
    (tmp_path / "out").mkdir()
    with _serve(tmp_path / "mirror") as url:
        err = _fetch_fails("tongue", tmp_path / "out" / "tongue", url, capsys)
    assert "checksum mismatch" in err and "muscles/Fibers.mac" in err, err
    assert list((tmp_path / "out").iterdir()) == []


def test_unreachable_mirror_is_one_line_with_the_url(tmp_path, capsys):
    url = f"http://127.0.0.1:{_closed_port()}"
    dest = tmp_path / "a" / "b" / "tongue"
    err = _fetch_fails("tongue", dest, url, capsys)
    assert f"{url}/{data_fetch.REPOSITORY}/{data_fetch.COMMIT}/LICENSE" in err, err
    assert "git clone" in err and data_fetch.COMMIT in err, err
    assert not (tmp_path / "a").exists()  # the parents it created are gone too


def test_folder_not_written_by_a_fetch_is_left_alone(tmp_path, capsys):
    dest = tmp_path / "tongue"
    dest.mkdir()
    (dest / "mine.txt").write_text("keep")
    err = _fetch_fails("tongue", dest, f"http://127.0.0.1:{_closed_port()}", capsys)
    assert "not written by epcontrol data fetch" in err and str(dest) in err, err
    assert [p.name for p in dest.iterdir()] == ["mine.txt"]


def test_refetch_replaces_an_earlier_fetch(tmp_path, capsys):
    shared = _shared("badinface")
    _build_mirror(tmp_path / "mirror", "badinface", shared)
    dest = tmp_path / "face"
    dest.mkdir()
    (dest / data_fetch.MARKER).write_text("{}")
    (dest / "stale.txt").write_text("from an earlier fetch")
    with _serve(tmp_path / "mirror") as url:
        assert cli.main(["data", "fetch", "badinface", "--dest", str(dest), "--mirror", url, "-q"]) == 0
    assert not (dest / "stale.txt").exists() and (dest / "mesh").is_dir()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["face", "mirror"]


def test_local_checkout_as_mirror(tmp_path, capsys):
    shared = _shared("badinface")
    checkout = _build_mirror(tmp_path / "mirror", "badinface", shared)
    dest = tmp_path / "face"
    assert data_fetch.fetch("badinface", dest, mirror=str(checkout)) == dest.absolute()
    assert (dest / "LICENSE").read_bytes() == (shared / "LICENSE").read_bytes()


def test_bad_mirror_values(tmp_path):
    with pytest.raises(InputError, match=r"unsupported mirror URL scheme.*ftp://x"):
        data_fetch.fetch("tongue", tmp_path / "t", mirror="ftp://x")
    with pytest.raises(InputError, match="mirror folder does not exist"):
        data_fetch.fetch("tongue", tmp_path / "t", mirror=str(tmp_path / "nope"))
    assert list(tmp_path.iterdir()) == []


def test_missing_data_message_names_the_fetch_command(monkeypatch, tmp_path):
    monkeypatch.delenv("EPCONTROL_TONGUE_DIR", raising=False)
    monkeypatch.setattr(data, "_checkout_candidates", lambda ds: [tmp_path / "none" / ds.folder])
    with pytest.raises(InputError) as e:
        data.require_data_dir("tongue")
    msg = str(e.value)
    assert "epcontrol data fetch tongue" in msg and "README" not in msg, msg


def test_status_shows_origin_and_fetch_command(monkeypatch, tmp_path, capsys):
    (tmp_path / "tongue" / "mesh").mkdir(parents=True)
    monkeypatch.setenv("EPCONTROL_TONGUE_DIR", str(tmp_path / "tongue"))
    monkeypatch.delenv("EPCONTROL_BADIN_DIR", raising=False)
    monkeypatch.setattr(data, "_checkout_candidates", lambda ds: [tmp_path / "none" / ds.folder])
    assert cli.main(["data", "status"]) == 0
    lines = dict(ln.split(":", 1) for ln in capsys.readouterr().out.splitlines())
    assert "from $EPCONTROL_TONGUE_DIR" in lines["tongue"] and str(tmp_path / "tongue") in lines["tongue"]
    assert "missing" in lines["badinface"] and "epcontrol data fetch badinface" in lines["badinface"]


def test_env_mirror_variable_is_used(monkeypatch, tmp_path, capsys):
    url = f"http://127.0.0.1:{_closed_port()}"
    monkeypatch.setenv(data_fetch.MIRROR_ENV, url)
    rc = cli.main(["data", "fetch", "badinface", "--dest", str(tmp_path / "f"), "-q"])
    assert rc == 2 and url in capsys.readouterr().err
    assert os.listdir(tmp_path) == []
