"""
Reaching a target in MusclePair-v0
==================================

The gymnasium environment ``epcontrol/MusclePair-v0`` runs the pair in the implicit FE dynamics;
each episode samples a target junction displacement. The EP controller ``EPEnvController`` answers
each observation with the (R, C) whose static equilibrium is the target: a pure equilibrium-point
strategy, no force computed.
"""

# %%
import gymnasium as gym

import epcontrol
from epcontrol.controllers import EPEnvController
from epcontrol.plotting import pyplot

env = gym.make("epcontrol/MusclePair-v0", action_mode="rc")
df = epcontrol.rollout(env, EPEnvController(env, C=0.02), seed=0)
env.close()

# %%
plt = pyplot()
fig, ax = plt.subplots(figsize=(6, 3.5))
ax.plot(df["time"], df["displacement"] * 1e3, label="junction")
ax.plot(df["time"], df["target"] * 1e3, "k--", lw=1, label="target")
ax.set_xlabel("time (s)")
ax.set_ylabel("displacement (mm)")
ax.legend()
fig.tight_layout()
print(f"final error {abs(df['displacement'].iloc[-1] - df['target'].iloc[-1]) * 1e3:.3f} mm")
