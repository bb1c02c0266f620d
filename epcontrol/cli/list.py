"""``epcontrol list``: the default job, shipped configs and sweeps, protocols and env ids."""

from __future__ import annotations

from pathlib import Path

from .._signals import deferred_interrupts
from .common import EXIT_OK


def _run_times() -> tuple[dict, str]:
    """Expected wall times of the shipped configs by name and the machine they were measured on
    (:mod:`epcontrol.run_times`)."""
    from ..run_times import machine, read_run_times

    try:
        rows, comments = read_run_times()
    except (FileNotFoundError, OSError):
        return {}, ""
    return {n: r.time for n, r in rows.items()}, machine(comments)


def cmd_list(args) -> int:
    from .. import protocols
    from ..config import needed_datasets, read_toml, shipped_configs
    from ..errors import ConfigError
    from ..sweeps.spec import shipped_sweeps

    with deferred_interrupts():  # the protocol modules' imports are not cut half-way
        protocols.load_builtin()
    times, machine = _run_times()

    def describe(entry, *keys):
        try:
            data = read_toml(entry) if isinstance(entry, Path) else read_toml(Path(str(entry)))
        except ConfigError as e:
            return f"(invalid: {e})"
        return " ".join(str(data[k]) if k != "protocol" else f"[{data[k]}]" for k in keys if data.get(k))

    job = [e if isinstance(e, str) else f"{e[0]} ({', '.join(e[1])})" for e in protocols.DEFAULT_JOB]
    print("Default job (epcontrol run, no argument" + (f"; {times['(default job)']}" if "(default job)" in times
                                                         else "") + "):")
    print(f"  {', '.join(job)} -> results/<name>/ (replaces only what an earlier default run wrote)")
    print()
    print("Shipped experiment configs (epcontrol run NAME)"
          + (f"; time as measured on {machine}:" if machine else ":"))
    shipped = shipped_configs()
    if not shipped:
        print("  (none)")
    width = max((len(n) for n in shipped), default=0)
    twidth = max((len(times.get(n, "")) for n in shipped), default=0)
    for name, entry in shipped.items():
        text = describe(entry, "protocol", "description")
        try:
            needs = needed_datasets(entry)
        except ConfigError:
            needs = []
        data = f"[needs data: {', '.join(needs)}] " if needs else ""
        print(f"  {name:<{width}}  {times.get(name, ''):<{twidth}}  {data}{text}".rstrip())
    print("  [needs data: ...]: reads an external data set, not shipped (see `epcontrol data status`)")
    print()
    print("Shipped sweeps (epcontrol sweep NAME):")
    sweeps = shipped_sweeps()
    if not sweeps:
        print("  (none)")
    width = max((len(n) for n in sweeps), default=0)
    for name, entry in sweeps.items():
        t = times.get(f"sweep {name}", "")
        print(f"  {name:<{width}}  {t + '  ' if t else ''}{describe(entry, 'description')}".rstrip())
    print()
    print("Protocols:")
    for name in sorted(protocols.REGISTRY):
        print(f"  {name}  {protocols.REGISTRY[name].description}".rstrip())
    if not protocols.REGISTRY:
        print("  (none registered)")
    print("  P1-P7: the seven core experiments, each defined on the documentation's Protocols page")
    try:
        from .. import envs

        env_ids = getattr(envs, "ENV_IDS", None)
    except Exception:  # gymnasium missing or envs not importable
        env_ids = None
    if isinstance(env_ids, (list, tuple)):
        print()
        print("Environments (gymnasium.make):")
        for env_id in env_ids:
            print(f"  {env_id}")
    return EXIT_OK


def add_parser(sub) -> None:
    """The ``list`` subcommand's arguments."""
    p = sub.add_parser("list", help="list shipped configs, sweeps, protocols and envs",
                       description="List the default job, the shipped experiment configs (with their "
                                   "measured run times), the shipped sweeps, the registered protocols and "
                                   "the gymnasium env ids.")
    p.set_defaults(func=cmd_list)
