"""The ``epcontrol`` command line.

    epcontrol run [CONFIG] [--out DIR] [--overwrite] [--set KEY=VALUE ...]
    epcontrol list
    epcontrol mesh PATH [--vtu OUT]
    epcontrol --version

Exit codes: 0 success; 2 invalid input (one line on stderr, no traceback); 1 numerical
failure or a failed check (partial results written); 130 interrupted (partial results
written).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from . import __version__
from .errors import InputError, NumericalError

EXIT_OK, EXIT_FAILED, EXIT_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


class _UsageError(Exception):
    """An argparse error, reported as one line with exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise _UsageError(message)


def _err(message) -> None:
    print("epcontrol: error: " + " ".join(str(message).split()), file=sys.stderr)


def _progress(args, message) -> None:
    if not getattr(args, "quiet", False):
        print(f"[epcontrol] {message}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------
# run
# --------------------------------------------------------------------------------------
def _print_outcome(outcome) -> None:
    for name, table in (outcome.tables or {}).items():
        print(f"\n== {name} ==")
        try:
            print(table.to_string(index=False))
        except (AttributeError, TypeError):
            print(table)
    if outcome.summary:
        print()
        print(outcome.summary)
    sys.stdout.flush()


def _run_one(cfg, out_dir: Path, *, overwrite: bool, replace_ok: bool, args) -> int:
    from . import protocols
    from .config import write_resolved
    from .results import ResultWriter

    protocol = protocols.get(cfg.protocol, file=str(cfg.source) if cfg.source else None)
    protect = [cfg.source.parent] if cfg.source is not None else []
    writer = ResultWriter(out_dir, overwrite=overwrite, replace_ok=replace_ok, protect=protect)
    _progress(args, f"{cfg.name}: started (protocol {cfg.protocol}) -> {out_dir}")
    t0 = time.perf_counter()
    try:
        with writer:
            write_resolved(cfg, writer.path("config.toml"))
            outcome = protocol.run(cfg, writer)
            if outcome is None:
                outcome = protocols.RunOutcome()
            writer.commit("ok" if outcome.ok else "failed", message=outcome.summary)
    except NumericalError as e:
        _progress(args, f"{cfg.name}: numerical failure after {time.perf_counter() - t0:.1f} s")
        _err(f"{cfg.name}: {e} (partial results written to {out_dir})")
        return EXIT_FAILED
    except KeyboardInterrupt:
        print(f"epcontrol: interrupted: {cfg.name} (partial results written to {out_dir})",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    except InputError as e:
        _err(e)
        return EXIT_INPUT
    elapsed = time.perf_counter() - t0
    _print_outcome(outcome)
    state = "finished" if outcome.ok else "FAILED"
    _progress(args, f"{cfg.name}: {state} in {elapsed:.1f} s -> {out_dir}")
    return EXIT_OK if outcome.ok else EXIT_FAILED


def cmd_run(args) -> int:
    from . import protocols
    from .config import load_config
    from .results import ResultWriter

    protocols.load_builtin()
    overrides = tuple(args.set or ())
    if args.config is None:
        replace_ok = True
        base = Path(args.out) if args.out else Path("results")
        entries = [(e, ()) if isinstance(e, str) else (e[0], tuple(e[1])) for e in protocols.DEFAULT_JOB]
        # validate all before running any; a job entry may carry its own overrides (recorded)
        configs = [load_config(n, extra + overrides) for n, extra in entries]
        jobs = [(c, base / c.name) for c in configs]
    else:
        replace_ok = False
        cfg = load_config(args.config, overrides)
        jobs = [(cfg, Path(args.out) if args.out else Path("results") / cfg.name)]
    for cfg, out in jobs:  # refuse early, before anything runs
        protocols.get(cfg.protocol)
        ResultWriter.check_target(out, overwrite=args.overwrite, replace_ok=replace_ok,
                                  protect=[cfg.source.parent] if cfg.source else [])
    code = EXIT_OK
    for cfg, out in jobs:
        rc = _run_one(cfg, out, overwrite=args.overwrite, replace_ok=replace_ok, args=args)
        if rc == EXIT_INTERRUPTED:
            return rc
        code = max(code, rc)
    return code


# --------------------------------------------------------------------------------------
# list
# --------------------------------------------------------------------------------------
def cmd_list(args) -> int:
    from . import protocols
    from .config import read_toml, shipped_configs
    from .errors import ConfigError

    protocols.load_builtin()
    print("Shipped experiment configs (epcontrol run NAME):")
    shipped = shipped_configs()
    if not shipped:
        print("  (none)")
    width = max((len(n) for n in shipped), default=0)
    for name, entry in shipped.items():
        try:
            data = read_toml(entry) if isinstance(entry, Path) else {}
            desc = data.get("description", "")
            proto = data.get("protocol", "?")
            text = f"[{proto}] {desc}".strip()
        except ConfigError as e:
            text = f"(invalid: {e})"
        print(f"  {name:<{width}}  {text}")
    print()
    print("Protocols:")
    for name in sorted(protocols.REGISTRY):
        print(f"  {name}  {protocols.REGISTRY[name].description}".rstrip())
    if not protocols.REGISTRY:
        print("  (none registered)")
    try:
        from . import envs

        env_ids = getattr(envs, "ENV_IDS", None)
    except Exception:  # gymnasium missing or envs not importable
        env_ids = None
    if isinstance(env_ids, (list, tuple)):
        print()
        print("Environments (gymnasium.make):")
        for env_id in env_ids:
            print(f"  {env_id}")
    return EXIT_OK


# --------------------------------------------------------------------------------------
# mesh
# --------------------------------------------------------------------------------------
def cmd_mesh(args) -> int:
    from .errors import MeshError

    path = Path(args.path)
    if not path.exists():
        raise MeshError("mesh file not found", file=str(path))
    try:
        from .fem import mesh as fem_mesh
    except ImportError as e:
        _err(f"mesh support is not available: {e}")
        return EXIT_FAILED
    import numpy as np

    m = fem_mesh.read(path)
    print(f"mesh: {path}")
    print(f"  nodes: {m.n_nodes}")
    print(f"  cells: {m.n_cells}")
    counts: dict[str, int] = {}
    for block in getattr(m, "blocks", []):
        counts[str(block.cell_type)] = counts.get(str(block.cell_type), 0) + len(block.cells)
    for ctype, n in counts.items():
        print(f"    {ctype}: {n}")
    coords = None
    for attr in ("nodes", "points", "coordinates", "x"):
        coords = getattr(m, attr, None)
        if coords is not None:
            break
    if coords is not None and len(coords):
        coords = np.asarray(coords, dtype=float)
        lo, hi = coords.min(axis=0), coords.max(axis=0)
        fmt = lambda v: "(" + ", ".join(f"{x:.6g}" for x in v) + ")"  # noqa: E731
        print(f"  bounding box: {fmt(lo)} .. {fmt(hi)} m (size {fmt(hi - lo)})")
    volumes = np.asarray(m.cell_volumes(), dtype=float)
    print(f"  total volume: {volumes.sum():.6g} m^3")
    jac = np.asarray(m.min_corner_jacobians(), dtype=float)
    if jac.size:
        worst = int(np.argmin(jac))
        print(f"  smallest corner Jacobian: {jac[worst]:.6g} (cell {worst})")
        bad = int(np.count_nonzero(jac <= 0))
        if bad:
            print(f"  WARNING: {bad} cell(s) with a non-positive corner Jacobian (inverted/degenerate)")

    def _sets(obj):
        if not obj:
            return "(none)"
        return ", ".join(f"{k} ({len(v)})" for k, v in dict(obj).items())

    print(f"  node sets: {_sets(getattr(m, 'node_sets', None))}")
    print(f"  cell sets: {_sets(getattr(m, 'cell_sets', None))}")
    if args.vtu:
        out = Path(args.vtu)
        out.parent.mkdir(parents=True, exist_ok=True)
        fem_mesh.write_vtu(out, m)
        print(f"  written: {out}")
    return EXIT_OK


# --------------------------------------------------------------------------------------
# main
# --------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="epcontrol", description="Equilibrium-point motor control on FE soft bodies.")
    parser.add_argument("--version", action="version", version=f"epcontrol {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("run", help="run an experiment config (no argument: the default job)")
    p.add_argument("config", nargs="?", metavar="CONFIG",
                   help="a .toml file or the name of a shipped config (see `epcontrol list`)")
    p.add_argument("--out", metavar="DIR", help="results folder (default: results/<config name>/)")
    p.add_argument("--overwrite", action="store_true", help="replace results already in DIR")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", default=[],
                   help="override a config key by its dotted path (repeatable); VALUE is TOML")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("list", help="list shipped configs, protocols and envs")
    p.set_defaults(func=cmd_list)

    p = sub.add_parser("mesh", help="summarise a mesh file (optionally convert to VTU)")
    p.add_argument("path", metavar="PATH")
    p.add_argument("--vtu", metavar="OUT", help="write the mesh as VTU")
    p.set_defaults(func=cmd_mesh)
    return parser


def main(argv=None) -> int:
    """Entry point; returns the exit code."""
    if "matplotlib.pyplot" not in sys.modules:
        os.environ.setdefault("MPLBACKEND", "Agg")
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except _UsageError as e:
        _err(e)
        return EXIT_INPUT
    except SystemExit as e:  # --help, --version
        return e.code if isinstance(e.code, int) else (EXIT_OK if e.code is None else EXIT_INPUT)
    if getattr(args, "func", None) is None:
        _err("a command is required (run, list, mesh); see `epcontrol --help`")
        return EXIT_INPUT
    try:
        return args.func(args)
    except InputError as e:
        _err(e)
        return EXIT_INPUT
    except NumericalError as e:
        _err(e)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print("epcontrol: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # e.g. `epcontrol list | head`
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
