"""The compiled step's reuse of its kernel state rows (``FastStepper._kernel_states``): the rows
left by an interval are exactly what ``fill_states`` writes from the region states it wrote
back, and a region state replaced from outside is read afresh."""

import gymnasium as gym
import numpy as np
import pytest

import epcontrol  # noqa: F401  (registers the envs)

ENV_ID = "epcontrol/MusclePair-v0"


@pytest.mark.parametrize("kw", [dict(action_mode="rc"), dict(action_mode="lambda", td=0.01),
                                dict(action_mode="activation")])
def test_reused_state_rows_equal_fill_states(kw):
    env = gym.make(ENV_ID, dt=0.005, frame_skip=2, **kw)
    env.reset(seed=0)
    env.action_space.seed(1)
    u = env.unwrapped
    for _ in range(6):
        env.step(env.action_space.sample())
        stepper = u.dynamics.stepper
        kern = u.dynamics.body.assembler.compiled_path
        assert stepper._states_out is not None
        kern.fill_states()
        assert np.array_equal(stepper._states_out, kern.tables[0].states)
    # a region state replaced from outside (a new command object): the next interval reads it
    muscle = u.model.muscles["agonist"]
    cached = stepper._states_out
    muscle.set_command(muscle.command)
    rows = stepper._kernel_states()
    kern.fill_states()
    assert rows is not cached and np.array_equal(rows, kern.tables[0].states)
