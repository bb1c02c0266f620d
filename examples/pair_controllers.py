"""An EP controller and a Hill controller solve the pair's reach task; their logged
trajectories are plotted side by side.

    python examples/pair_controllers.py [--steps N] [--out FIGURE.png]

The EP controller issues (R, C): the R whose static equilibrium (on the env's own body,
passive tissue included) is the target, at co-activation C = 20 mm, shifted at constant rate.
The Hill controller issues excitations from an inverse static model plus PD feedback.
"""

import argparse

import gymnasium as gym
import matplotlib

import epcontrol
from epcontrol.controllers import EquilibriumPointController, HillActivationController

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=None, help="control steps per episode (default: the horizon)")
    ap.add_argument("--out", default="pair_controllers.png")
    args = ap.parse_args(argv)

    runs = {}
    env = gym.make("epcontrol/MusclePair-v0", action_mode="rc")
    runs["EP (R, C)"] = epcontrol.rollout(env, EquilibriumPointController.for_env(env, C=0.02, rate=0.05),
                                          seed=1, max_steps=args.steps)
    env = gym.make("epcontrol/MusclePair-v0", action_mode="activation")
    runs["Hill (activations)"] = epcontrol.rollout(env, HillActivationController.for_env(env, rate=0.05),
                                                   seed=1, max_steps=args.steps)

    fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for name, df in runs.items():
        axes[0].plot(df.time, df.displacement * 1e3, label=name)
        axes[1].plot(df.time, df.force_agonist, label=f"{name}: agonist")
        axes[1].plot(df.time, df.force_antagonist, "--", label=f"{name}: antagonist")
        err = abs(df.position_error.iloc[-1]) * 1e3
        print(f"{name}: final position error {err:.3f} mm after {len(df)} steps")
    axes[0].plot(df.time, df.target * 1e3, "k:", label="target")
    axes[0].set(ylabel="junction displacement (mm)", title="epcontrol/MusclePair-v0: reach and hold")
    axes[1].set(ylabel="muscle force (N)", xlabel="time (s)")
    axes[0].legend(fontsize=8)
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print(f"figure: {args.out}")
    return runs


if __name__ == "__main__":
    main()
