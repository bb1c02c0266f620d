"""A random agent on the pair task or the lip-protrusion task, logged to a tidy DataFrame (CSV).

    python examples/random_agent.py [--env pair|lips] [--steps N] [--mode lambda|rc|activation]
                                    [--model dlm|hill] [--out traj.csv]

The table goes to ``results/random_agent.csv`` unless ``--out`` names another file.

``--mode`` is the pair's action mode; ``--model`` the lips' OOP muscle model (DLM: action λ in m,
Hill: excitation).
"""

import argparse
from pathlib import Path

import gymnasium as gym

import epcontrol  # noqa: F401  (registers the envs)
from epcontrol.envs.rollout import TrajectoryLogger

COLUMNS = {"pair": ["episode", "step", "time", "displacement", "target", "reward"],
           "lips": ["episode", "step", "time", "protrusion", "target", "reward"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="pair", choices=["pair", "lips"])
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--mode", default="lambda", choices=["lambda", "rc", "activation"], help="pair: action mode")
    ap.add_argument("--model", default="dlm", choices=["dlm", "hill"], help="lips: OOP muscle model")
    ap.add_argument("--out", default=str(Path("results") / "random_agent.csv"), help="table file (.csv, .parquet)")
    args = ap.parse_args(argv)

    if args.env == "pair":
        inner = gym.make("epcontrol/MusclePair-v0", action_mode=args.mode)
    else:
        inner = gym.make("epcontrol/LipProtrusion-v0", kind=args.model)
    env = TrajectoryLogger(inner)
    env.action_space.seed(0)
    env.reset(seed=0)
    for _ in range(args.steps):  # the log also holds one row per reset (step 0)
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        if terminated or truncated:
            if "failure" in info:
                print(f"episode ended by a numerical failure: {info['failure']}")
            env.reset()
    df = env.to_dataframe()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    env.save(args.out)
    print(df[[c for c in COLUMNS[args.env] if c in df.columns]].tail())
    n_steps = int((df["step"] > 0).sum()) if "step" in df.columns else args.steps
    print(f"{n_steps} steps ({len(df)} rows with the reset states) -> {args.out}")
    return df


if __name__ == "__main__":
    main()
