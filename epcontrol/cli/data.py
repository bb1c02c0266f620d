"""``epcontrol data``: fetch the external data sets, or show where they are found."""

from __future__ import annotations

from .common import EXIT_OK, note


def cmd_data(args) -> int:
    """``data fetch``: download a data set (the folder is the last stdout line); ``data status``."""
    from .. import data, data_fetch

    if args.data_command == "fetch":
        log = None if args.quiet else (lambda line: note(args, line))
        dest = data_fetch.fetch(args.dataset, args.dest, mirror=args.mirror, log=log)
        found, _how = data.locate_data_dir(args.dataset)
        if found is None or found.resolve() != dest.resolve():
            print(f"set ${data.DATASETS[args.dataset].env_var}={dest} (or model.data_dir) so that epcontrol finds it")
        print(dest)
        return EXIT_OK
    for name, ds in data.DATASETS.items():
        d, how = data.locate_data_dir(name)
        if d is None:
            tried = " or ".join(str(c) for c in data.checkout_candidates(ds))
            print(f"{name}: missing (${ds.env_var} is not set, no {tried}); get it with: "
                  f"{data_fetch.fetch_command(name)}")
        else:
            ok = ("" if (d / ds.marker).exists() else " -- but it does not exist" if not d.is_dir()
                  else f" -- but it has no '{ds.marker}' inside")
            print(f"{name}: {d} (from {how}){ok}; refetch with: {data_fetch.fetch_command(name)} --dest DIR")
    return EXIT_OK


def add_parser(sub) -> None:
    """The ``data`` subcommand (``fetch``, ``status``) and its arguments."""
    p = sub.add_parser("data", help="fetch the external data sets (Badin face, ICP tongue) or show where they are",
                       description="`data fetch NAME` downloads a data set from its public upstream repository "
                                   "at the pinned commit, checks each file's sha256, derives the derived files "
                                   "and writes the folder atomically (default: ../shared/data/NAME beside the "
                                   "checkout); its path is the last line on stdout. `data status` shows where "
                                   "each data set is found (config key, environment variable or "
                                   "../shared/data) or that it is missing.")
    dsub = p.add_subparsers(dest="data_command", metavar="ACTION", required=True)
    f = dsub.add_parser("fetch", help="download a data set", description="Download a data set (see `data --help`).")
    f.add_argument("dataset", choices=("badinface", "tongue"), metavar="NAME", help="badinface or tongue")
    f.add_argument("--dest", metavar="DIR", help="the folder to write (a new one, or one an earlier fetch wrote)")
    f.add_argument("--mirror", metavar="URL", help="base URL of the raw files (default $EPCONTROL_DATA_MIRROR, else "
                   "https://raw.githubusercontent.com), or a folder holding a checkout of the repository")
    f.add_argument("-q", "--quiet", action="store_true", help="no progress lines on stderr")
    f.set_defaults(func=cmd_data)
    st = dsub.add_parser("status", help="where each data set is found", description="Show each data set's folder.")
    st.set_defaults(func=cmd_data)
