"""The envs' shared parts are written once: the solver options (class-level defaults, passed once
to ``FEMEnv``), the scalar target's sampling, the observation's stretches (one ``Dynamics`` call
whichever path ran), the law switch ``kind=`` (old names deprecated) and the tongue's vowel
excitations (with the model, not the protocol)."""

from __future__ import annotations

import ast
import inspect
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import epcontrol
from epcontrol.envs.base import FEMEnv
from epcontrol.envs.lips import LipProtrusionEnv
from epcontrol.envs.options import solver_table
from epcontrol.envs.pair import MusclePairEnv
from epcontrol.envs.tongue import TongueEnv
from epcontrol.errors import InputError

PAIR, LIPS = "epcontrol/MusclePair-v0", "epcontrol/LipProtrusion-v0"
SOLVER = ("dt", "frame_skip", "rho_inf", "alpha", "beta", "max_cutbacks", "failure_penalty", "normalize_actions",
          "render_mode", "tangent_reuse", "predictor")
#: each env's solver defaults (the values the envs had as constructor defaults)
EXPECTED = {
    MusclePairEnv: dict(dt=0.002, frame_skip=5, rho_inf=0.8, alpha=40.0, beta=0.03, max_cutbacks=8,
                        failure_penalty=100.0, normalize_actions=False, render_mode=None, tangent_reuse="off",
                        predictor="velocity"),
    LipProtrusionEnv: dict(dt=0.005, frame_skip=2, rho_inf=0.8, alpha=19.0, beta=0.055, max_cutbacks=8,
                           failure_penalty=100.0, normalize_actions=False, render_mode=None, tangent_reuse="krylov",
                           predictor="velocity"),
    TongueEnv: dict(dt=0.01, frame_skip=1, rho_inf=0.8, alpha=40.0, beta=0.03, max_cutbacks=6, failure_penalty=100.0,
                    normalize_actions=False, render_mode=None, tangent_reuse="krylov", predictor="velocity"),
}


@pytest.mark.parametrize("cls", list(EXPECTED), ids=lambda c: c.__name__)
def test_solver_defaults_live_on_the_class_and_the_constructor_lists_none(cls):
    assert cls.SOLVER_DEFAULTS == EXPECTED[cls]
    params = inspect.signature(cls.__init__).parameters
    assert not set(SOLVER) & set(params), "a task constructor re-lists a solver option"
    assert params["solver"].kind is inspect.Parameter.VAR_KEYWORD
    assert solver_table(cls.SOLVER_DEFAULTS) in inspect.cleandoc(cls.__doc__)  # the docstring shows these values


@pytest.mark.parametrize("env_id, cls", [(PAIR, MusclePairEnv), (LIPS, LipProtrusionEnv)])
def test_the_built_env_steps_with_its_class_defaults(env_id, cls):
    e = gym.make(env_id).unwrapped
    d, o = cls.SOLVER_DEFAULTS, e.dynamics_options
    assert (e.solver_dt, e.frame_skip, o.rho_inf, o.alpha, o.beta, o.max_cutbacks, o.newton.tangent_reuse,
            o.predictor, e.failure_penalty, e.normalize_actions, e.render_mode) == \
        (d["dt"], d["frame_skip"], d["rho_inf"], d["alpha"], d["beta"], d["max_cutbacks"], d["tangent_reuse"],
         d["predictor"], d["failure_penalty"], d["normalize_actions"], d["render_mode"])
    e2 = gym.make(env_id, alpha=5.0, frame_skip=3).unwrapped  # one option given: the others keep the defaults
    assert (e2.dynamics_options.alpha, e2.frame_skip, e2.solver_dt) == (5.0, 3, d["dt"])


def test_check_arguments_is_a_deprecated_alias_of_check_numbers():
    from epcontrol.envs.options import check_numbers

    kw = dict(dt=0.001, frame_skip=3, rho_inf=0.5, alpha=1.0, beta=0.01, max_cutbacks=2, failure_penalty=1.0,
              normalize_actions=True)
    with pytest.warns(DeprecationWarning, match="check_numbers"):
        assert FEMEnv.check_arguments(**kw) == check_numbers(**kw) == tuple(kw.values())
    assert check_numbers(**dict(kw, frame_skip=1000))[1] == 1000  # 1000 x 1 ms: the 1 s limit itself
    with pytest.raises(InputError) as e:
        check_numbers(**dict(kw, dt=0.002, frame_skip=501))  # a 1.002 s hold
    assert e.value.key == "frame_skip"


@pytest.mark.parametrize("env_id", [PAIR, LIPS])
def test_an_unknown_keyword_is_an_input_error_naming_it(env_id):
    with pytest.raises(InputError) as e:
        gym.make(env_id, dtt=0.001)
    assert e.value.key == "dtt" and "dt" in str(e.value)


def test_the_scalar_targets_are_sampled_by_the_base(monkeypatch):
    """The pair's and the lips' reset draw their target through FEMEnv.sample_target (one law)."""
    calls = []
    original = FEMEnv.sample_target

    def counted(self, options=None):
        calls.append(type(self).__name__)
        return original(self, options)

    monkeypatch.setattr(FEMEnv, "sample_target", counted)
    for env_id in (PAIR, LIPS):
        env = gym.make(env_id)
        _, info = env.reset(seed=4)
        u = env.unwrapped
        lo, hi = u.target_range
        assert lo <= u.target <= hi
        assert u.target == float(np.random.Generator(np.random.PCG64(4)).uniform(lo, hi))  # U(target_range)
        env.reset(options={"target": hi})
        assert u.target == hi
        with pytest.raises(InputError) as e:
            env.reset(options={"target": hi + 1.0})
        assert e.value.key == "options.target"
    assert calls == ["MusclePairEnv"] * 3 + ["LipProtrusionEnv"] * 3


def test_mean_stretches_come_from_one_dynamics_call_on_either_path():
    env = gym.make(PAIR)
    env.reset(seed=1)
    e = env.unwrapped
    env.step(np.array([0.08, 0.1]))
    dyn = e.dynamics
    done = dyn.observed()
    assert done is not None and done.stretches_current(dyn)  # the compiled interval's values are current
    s = dyn.mean_stretches()
    assert s == {m: done.stretches[m] for m in ("agonist", "antagonist")}
    assert s == {m: dyn.states[m].mean_stretch() for m in ("agonist", "antagonist")}  # the same sums
    dyn.body.u = dyn.body.u.copy()  # another state object: the compiled values are no longer current
    assert dyn.observed() is None
    assert dyn.mean_stretches() == {m: dyn.states[m].mean_stretch() for m in ("agonist", "antagonist")}
    assert "observed" not in inspect.getsource(MusclePairEnv.observe)  # the env does not ask which path ran


def test_kind_is_the_law_switch_and_muscle_model_its_deprecated_name():
    e = gym.make(LIPS, kind="hill").unwrapped
    assert e.kind == "hill" and e.action_names == ["excitation_OOP"]
    with pytest.warns(DeprecationWarning, match="muscle_model"):
        old = gym.make(LIPS, muscle_model="hill").unwrapped
    assert old.kind == "hill" and old.action_names == e.action_names
    with pytest.warns(DeprecationWarning, match="kind"):
        assert old.muscle_model == "hill"
    with pytest.raises(InputError) as err:
        gym.make(LIPS, kind="dlm", muscle_model="hill")
    assert err.value.key == "muscle_model"
    with pytest.raises(InputError) as err, pytest.warns(DeprecationWarning):
        gym.make(LIPS, muscle_model="torque")
    assert err.value.key == "muscle_model"
    assert gym.make(PAIR, action_mode="activation").unwrapped.kind == "hill"
    assert gym.make(PAIR).unwrapped.kind == "dlm"


def _package_imports(path: Path, package: str) -> set[str]:
    """Absolute names of the modules ``path`` (a module of ``package``) imports, anywhere in it."""
    base = package.split(".")
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            mod = ".".join(base[: len(base) - (node.level - 1)] + [node.module or ""]) if node.level else node.module
            out.add(mod)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return out


def test_no_env_depends_on_a_protocol_and_the_vowels_live_with_the_tongue():
    from epcontrol.models import tongue
    from epcontrol.protocols import tongue_vowels

    envs = Path(epcontrol.__file__).resolve().parent / "envs"
    for p in sorted(envs.glob("*.py")):
        bad = sorted(m for m in _package_imports(p, "epcontrol.envs") if m.startswith("epcontrol.protocols"))
        assert not bad, f"{p.name} imports {bad}"
    assert tongue_vowels.DEFAULT_HILL is tongue.DEFAULT_HILL  # defined once, with the model
    assert set(tongue.DEFAULT_HILL) == {"i", "a", "u"}
    assert all(set(exc) <= set(tongue.GROUPS) for exc in tongue.DEFAULT_HILL.values())
