"""``epcontrol mesh``: read and check a mesh file, print its report, optionally write VTU."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from ..errors import InputError
from .common import EXIT_FAILED, EXIT_OK, err


def _mesh_in_folder(folder: Path) -> Path:
    """The ``.node`` file of the one ANSYS ``.node`` / ``.elem`` pair in ``folder`` (or the one
    other mesh file there)."""
    from ..errors import MeshError

    files = sorted(f for f in folder.iterdir() if f.is_file())
    pairs = [f for f in files if f.suffix.lower() == ".node" and f.with_suffix(".elem") in files]
    if len(pairs) == 1:
        return pairs[0]
    if len(pairs) > 1:
        raise MeshError(f"{len(pairs)} .node/.elem pairs in this folder; name one", file=str(folder),
                        allowed=", ".join(p.name for p in pairs))
    others = [f for f in files if f.suffix.lower() in (".vtu", ".vtk", ".msh", ".inp", ".xdmf", ".med")]
    if len(others) == 1:
        return others[0]
    raise MeshError("no .node/.elem pair in this folder" + (f" and {len(others)} mesh files" if others else ""),
                    file=str(folder), allowed="a mesh file, or a folder holding one .node/.elem pair")




def cmd_mesh(args) -> int:
    from ..errors import MeshError

    path = Path(args.path)
    if args.vtu is not None:
        _check_vtu_target(args.vtu)
    if not path.exists():
        raise MeshError("mesh file not found", file=str(path))
    if path.is_dir():
        path = _mesh_in_folder(path)
    try:
        from ..fem import mesh_io
    except ImportError as e:
        err(f"mesh support is not available: {e}")
        return EXIT_FAILED
    # coincident nodes are a slit on purpose in epcontrol's own meshes (the closed lips): read
    # them, report them, and refuse them only with --strict (every other check stays on)
    import contextlib
    import io

    captured = io.StringIO()
    try:
        with contextlib.redirect_stdout(captured):  # meshio's readers print (gmsh: a blank line)
            m = mesh_io.read(path, allow_coincident=not args.strict)
    except MeshError as e:
        if args.strict and e.allowed and "allow_coincident" in e.allowed:  # the hint in CLI terms
            raise MeshError(e.message, file=e.file, key=e.key, value=e.value,
                            allowed=e.allowed.split(":")[0] + ": merge them, or run without --strict to read "
                            "them as a slit") from None
        raise
    for line in captured.getvalue().splitlines():
        if line.strip():
            print(f"epcontrol: warning: meshio: {line.strip()}", file=sys.stderr)
    print(m.report(path))
    if args.vtu:
        out = Path(args.vtu)
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            mesh_io.write_vtu(out, m)
        except OSError as e:
            raise InputError(f"cannot write the VTU file ({e.strerror or e})", file=str(out)[:200], key="--vtu",
                             allowed="a new .vtu file name in a folder you can write to") from None
        print(f"  written: {out}")
    return EXIT_OK




def _check_vtu_target(value: str) -> None:
    """``--vtu OUT`` is checked before the mesh is read: a file path, not a folder, not under a file."""
    out = Path(value)
    allowed = "a .vtu file name in a folder you can write to, e.g. mesh.vtu"
    if not value.strip():
        raise InputError("empty file name", key="--vtu", allowed=allowed)
    try:
        if out.is_dir() or value.endswith(("/", os.sep)):
            raise InputError("is a folder, not a file name", file=value[:200], key="--vtu", allowed=allowed)
        for parent in out.parents:
            if parent.exists():
                if not parent.is_dir():
                    raise InputError(f"{parent} is a file, not a folder", file=value[:200], key="--vtu",
                                     allowed=allowed)
                break
        os.stat(out.parent) if out.parent.exists() else None
        if len(out.name.encode()) > os.pathconf(out.parent if out.parent.exists() else ".", "PC_NAME_MAX"):
            raise InputError("file name too long for the file system", file=value[:200] + "...", key="--vtu",
                             allowed=allowed)
    except OSError as e:
        raise InputError(f"invalid file name ({e.strerror or e})", file=value[:200], key="--vtu",
                         allowed=allowed) from None


def add_parser(sub) -> None:
    """The ``mesh`` subcommand's arguments."""
    p = sub.add_parser("mesh", help="summarise a mesh file (optionally convert to VTU)",
                       description="Read a mesh (an ANSYS .node/.elem pair or a folder holding one, "
                                   ".vtu and any format meshio reads), check it and print a summary: "
                                   "nodes, cells, bounding box (m), volume (m^3), smallest corner "
                                   "Jacobian, node and cell sets. Coincident nodes (a slit, as in "
                                   "epcontrol's own lip meshes) are reported as a warning.")
    p.add_argument("path", metavar="PATH", help="a mesh file, or a folder holding one .node/.elem pair")
    p.add_argument("--vtu", metavar="OUT", help="write the mesh as VTU")
    p.add_argument("--strict", action="store_true",
                   help="refuse coincident nodes (exit 2) instead of reporting them")
    p.set_defaults(func=cmd_mesh)
