"""epcontrol: Feldman's Equilibrium Point Hypothesis on 3-D finite-element soft bodies.

The import is light and has no process-wide effect beyond the gymnasium env ids: it installs no
signal handler and reads no command line (the ``epcontrol`` command does that, in
:mod:`epcontrol.cli.main`).  The envs (``epcontrol/MusclePair-v0``, ...) are registered now if
gymnasium is loaded, else as soon as it is imported, so gymnasium (and numpy) load only when used.
"""

__version__ = "0.1.0"


def _register_envs():
    """Register the gymnasium envs; never breaks the import (or gymnasium's)."""
    try:
        from .envs import register_envs

        register_envs()
    except ImportError:  # gymnasium missing: the rest of the package still works
        return
    except Exception as e:  # pragma: no cover - a broken gymnasium install
        import warnings

        warnings.warn(f"epcontrol: could not register the gymnasium envs ({e})", RuntimeWarning, stacklevel=2)


class _AfterGymnasium:
    """An import finder: gymnasium is found and loaded as usual (by the finders after this one),
    then the envs are registered and this finder leaves ``sys.meta_path``."""

    name = "gymnasium"

    def find_spec(self, fullname, path=None, target=None):
        if fullname != self.name:
            return None
        import sys

        for finder in [f for f in sys.meta_path if f is not self]:
            find = getattr(finder, "find_spec", None)
            spec = find(fullname, path, target) if find is not None else None
            if spec is not None:
                break
        else:
            return None
        if spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        exec_module = spec.loader.exec_module

        def exec_and_register(module):
            exec_module(module)
            if self in sys.meta_path:
                sys.meta_path.remove(self)
            _register_envs()

        spec.loader.exec_module = exec_and_register
        return spec


def _register_when_gymnasium_loads():
    import sys

    if "gymnasium" in sys.modules:
        _register_envs()
    elif not any(isinstance(f, _AfterGymnasium) for f in sys.meta_path):
        sys.meta_path.insert(0, _AfterGymnasium())


_register_when_gymnasium_loads()


def __getattr__(name):
    if name == "rollout":
        from .envs.rollout import rollout

        globals()["rollout"] = rollout
        return rollout
    raise AttributeError(f"module 'epcontrol' has no attribute {name!r}")


__all__ = ["__version__", "rollout"]
