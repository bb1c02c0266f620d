"""epcontrol: Feldman's Equilibrium Point Hypothesis on 3-D finite-element soft bodies."""

__version__ = "0.1.0"


def _register_envs():
    """Register the gymnasium envs (``epcontrol/MusclePair-v0``, ...); never breaks the import."""
    try:
        from .envs import register_envs

        register_envs()
    except ImportError:  # gymnasium missing: the rest of the package still works
        return
    except Exception as e:  # pragma: no cover - a broken gymnasium install
        import warnings

        warnings.warn(f"epcontrol: could not register the gymnasium envs ({e})", RuntimeWarning, stacklevel=2)


def _cli_process() -> bool:
    """True in the ``epcontrol`` command (console script or ``python -m epcontrol.cli``)."""
    import os
    import sys

    if "multiprocessing" in sys.modules and sys.modules["multiprocessing"].parent_process() is not None:
        return False  # a worker process (spawned with the command's argv): signals as usual
    argv0 = sys.argv[0] if sys.argv else ""
    orig = list(getattr(sys, "orig_argv", []))
    as_module = any(a == "-m" and b in ("epcontrol.cli", "epcontrol") for a, b in zip(orig, orig[1:]))
    return as_module or os.path.basename(argv0) in ("epcontrol", "epcontrol.exe", "epcontrol-script.py")


try:
    if _cli_process():  # signals are held until epcontrol.cli has imported (no import cut half-way)
        from ._signals import hold

        hold()
    _register_envs()
except KeyboardInterrupt:  # Ctrl-C while `epcontrol ...` starts: no traceback
    if not _cli_process():
        raise
    import sys

    print("epcontrol: interrupted", file=sys.stderr)
    raise SystemExit(130) from None


def __getattr__(name):
    if name == "rollout":
        from .envs.rollout import rollout

        globals()["rollout"] = rollout
        return rollout
    raise AttributeError(f"module 'epcontrol' has no attribute {name!r}")


__all__ = ["__version__", "rollout"]
