"""An EP controller and a Hill controller solve the pair's reach task; their logged
trajectories are plotted side by side.

    python examples/pair_controllers.py [--steps N] [--out FIGURE.png]

The figure goes to ``results/pair_controllers.png`` unless ``--out`` names another file.

The EP controller issues (R, C): the R whose static equilibrium (on the env's own body,
passive tissue included) is the target, at co-activation C = 20 mm, shifted at constant rate.
The Hill controller issues excitations from an inverse static model plus PD feedback.
"""

import argparse
from pathlib import Path

import gymnasium as gym
from matplotlib.lines import Line2D

import epcontrol
from epcontrol.controllers import EPEnvController, HillEnvController
from epcontrol.plotting import colour, plot_reach, pyplot

plt = pyplot()  # the package's figure style (Agg backend, one colour per model)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=None, help="control steps per episode (default: the horizon)")
    ap.add_argument("--out", default=str(Path("results") / "pair_controllers.png"), help="figure file (PNG)")
    args = ap.parse_args(argv)

    runs = {}
    env = gym.make("epcontrol/MusclePair-v0", action_mode="rc")
    runs["EP (R, C)"] = epcontrol.rollout(env, EPEnvController(env, C=0.02, rate=0.05),
                                          seed=1, max_steps=args.steps)
    env = gym.make("epcontrol/MusclePair-v0", action_mode="activation")
    runs["Hill (activations)"] = epcontrol.rollout(env, HillEnvController(env, rate=0.05),
                                                   seed=1, max_steps=args.steps)

    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    colours = {"EP (R, C)": colour("dlm"), "Hill (activations)": colour("hill")}  # the same in both panels
    models = {"EP (R, C)": "dlm", "Hill (activations)": "hill"}  # the same colour in both panels
    for i, (name, df) in enumerate(runs.items()):
        c = colour(models[name])
        plot_reach(df, axes[0], name=f"{name}, DLM muscles" if "EP" in name else name, model=models[name],
                   target=i == len(runs) - 1)
        axes[1].plot(df.time, df.force_agonist, color=c)
        axes[1].plot(df.time, df.force_antagonist, "--", color=c)
        err = abs(df.position_error.iloc[-1]) * 1e3
        print(f"{name}: final position error {err:.3f} mm after {len(df)} steps")
    axes[0].set(xlabel="", title="epcontrol/MusclePair-v0: reach and hold")
    axes[1].set(ylabel="muscle force (N)", xlabel="time (s)")
    kinds = [Line2D([], [], color="0.3", ls="-", label="agonist"), Line2D([], [], color="0.3", ls="--", label="antagonist")]
    axes[1].legend(handles=kinds, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.tight_layout()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    print(f"figure: {out}")
    return runs


if __name__ == "__main__":
    main()
