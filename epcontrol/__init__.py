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


_register_envs()


def __getattr__(name):
    # lazy, so that `import epcontrol` stays light (pandas and the FE stack load on first use)
    if name == "rollout":
        from .logging import rollout

        globals()["rollout"] = rollout
        return rollout
    raise AttributeError(f"module 'epcontrol' has no attribute {name!r}")


__all__ = ["__version__", "rollout"]
