"""Gymnasium environments over the FE bodies, registered on ``import epcontrol``.

===============================  ==================================  =========================
id                               class                               max_episode_steps
===============================  ==================================  =========================
``epcontrol/MusclePair-v0``      :class:`.pair.MusclePairEnv`        100 (1 s at 10 ms/step)
``epcontrol/LipProtrusion-v0``   :class:`.lips.LipProtrusionEnv`     50 (0.5 s at 10 ms/step)
``epcontrol/Tongue-v0``          :class:`.tongue.TongueEnv`          50 (0.5 s at 10 ms/step)
===============================  ==================================  =========================

Make one with ``gymnasium.make("epcontrol/MusclePair-v0", action_mode="rc")``; constructor
arguments are listed in each class's docstring.  ``gymnasium.make_vec(id, num_envs=N,
vectorization_mode="vector_entry_point", num_threads=T)`` gives the native vector env
(:mod:`.vector`); "sync" and "async" work as for any env.  This module imports only gymnasium: the
env classes (and the FE stack) load when an env is made, or on attribute access here.
"""

from __future__ import annotations

#: (id, entry point, max_episode_steps); other tasks append to this table
ENVS = [
    ("epcontrol/MusclePair-v0", "epcontrol.envs.pair:MusclePairEnv", 100),
    ("epcontrol/LipProtrusion-v0", "epcontrol.envs.lips:LipProtrusionEnv", 50),
    ("epcontrol/Tongue-v0", "epcontrol.envs.tongue:TongueEnv", 50),
]
#: id -> vector entry point (``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")``:
#: a :class:`.vector.ThreadVectorEnv`, N envs stepped in a thread pool)
VECTOR_ENTRY_POINTS = {
    "epcontrol/MusclePair-v0": "epcontrol.envs.vector:make_pair_vector",
    "epcontrol/LipProtrusion-v0": "epcontrol.envs.vector:make_lips_vector",
}
ENV_IDS = [e[0] for e in ENVS]

_LAZY = {"FEMEnv": ("base", "FEMEnv"), "MusclePairEnv": ("pair", "MusclePairEnv"),
         "LipProtrusionEnv": ("lips", "LipProtrusionEnv"), "TongueEnv": ("tongue", "TongueEnv"),
         "ThreadVectorEnv": ("vector", "ThreadVectorEnv")}


def register_envs() -> list:
    """Register the envs with gymnasium (idempotent: ids already registered are kept)."""
    import gymnasium

    added = []
    for env_id, entry_point, steps in ENVS:
        if env_id not in gymnasium.registry:
            # no additional_wrappers: gymnasium refuses them with a vector entry point, so the
            # EpisodeHorizon wrapper is applied by the vector env (and by hand, see base.py)
            gymnasium.register(id=env_id, entry_point=entry_point, max_episode_steps=steps,
                               vector_entry_point=VECTOR_ENTRY_POINTS.get(env_id))
            added.append(env_id)
    return added


def __getattr__(name):
    if name in _LAZY:
        import importlib

        mod, attr = _LAZY[name]
        return getattr(importlib.import_module(f"{__name__}.{mod}"), attr)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["ENVS", "ENV_IDS", "FEMEnv", "LipProtrusionEnv", "MusclePairEnv", "ThreadVectorEnv", "TongueEnv",
           "VECTOR_ENTRY_POINTS", "register_envs"]
