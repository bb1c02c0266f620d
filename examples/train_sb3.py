"""Train a PPO agent on the pair task with stable-baselines3 (optional extra `rl`).

    pip install ".[rl]"
    python examples/train_sb3.py [--timesteps N]

Actions are normalised to [-1, 1] (``normalize_actions=True``), as RL libraries expect. This is
a short demonstration run, not a tuned result: each env step is a few implicit FE steps.
"""

import argparse
import sys

import gymnasium as gym

import epcontrol  # noqa: F401  (registers the envs)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timesteps", type=int, default=2000)
    args = ap.parse_args(argv)
    try:
        from stable_baselines3 import PPO
    except ImportError:
        sys.exit("this example needs stable-baselines3: pip install \".[rl]\"")
    env = gym.make("epcontrol/MusclePair-v0", action_mode="rc", normalize_actions=True)
    model = PPO("MlpPolicy", env, n_steps=256, batch_size=64, seed=0, verbose=1)
    model.learn(total_timesteps=args.timesteps)
    obs, _ = env.reset(seed=123)
    total = 0.0
    for _ in range(100):
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(action)
        total += reward
        if terminated or truncated:
            break
    print(f"return {total:.2f}, final position error {info['position_error'] * 1e3:.2f} mm")


if __name__ == "__main__":
    main()
