"""A random agent on the pair task, logged to a tidy DataFrame (CSV).

    python examples/random_agent.py [--steps N] [--mode lambda|rc|activation] [--out traj.csv]
"""

import argparse

import gymnasium as gym

import epcontrol  # noqa: F401  (registers the envs)
from epcontrol.logging import TrajectoryLogger


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--mode", default="lambda", choices=["lambda", "rc", "activation"])
    ap.add_argument("--out", default="random_agent.csv")
    args = ap.parse_args(argv)

    env = TrajectoryLogger(gym.make("epcontrol/MusclePair-v0", action_mode=args.mode))
    env.action_space.seed(0)
    env.reset(seed=0)
    for _ in range(args.steps):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        if terminated or truncated:
            if "failure" in info:
                print(f"episode ended by a numerical failure: {info['failure']}")
            env.reset()
    df = env.to_dataframe()
    env.save(args.out)
    print(df[["episode", "step", "time", "displacement", "target", "reward"]].tail())
    print(f"{len(df)} steps -> {args.out}")
    return df


if __name__ == "__main__":
    main()
