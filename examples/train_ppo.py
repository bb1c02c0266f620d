"""Train PPO (stable-baselines3) on the native vector env of the pair's reach-and-hold task.

    pip install torch==<a CPU build> && pip install ".[rl]"
    python examples/train_ppo.py --out runs/ppo_rc --timesteps 200000 --num-envs 8
    python examples/train_ppo.py --out runs/ppo_modes --compare-modes --timesteps 100000

An experiment, not a test: it writes into ``--out`` (a new folder, or one this script wrote):

* ``<mode>/learning_curve.csv``: one row per finished training episode -- ``env_steps``,
  ``wall_time_s``, ``return``, ``final_error_m`` (|x − x*| at the episode's last step, m);
* ``<mode>/learning_curve.png``: return and final error (mm) against env steps;
* ``<mode>/policy.zip`` (the PPO policy) and ``<mode>/vecnormalize.pkl`` (observation and reward
  normalisation statistics: load both to use the policy);
* ``evaluation.csv``: mean / median / max final |position error| (mm) on ``--eval-targets``
  held-out targets (uniform in the env's target range, drawn with ``--eval-seed``, never seen
  in training: training targets come from the env seeds) for PPO, the static inverse of the EP
  controller (:class:`~epcontrol.controllers.EPEnvController`; in "activation" mode the Hill inverse
  with PD feedback, :class:`~epcontrol.controllers.HillEnvController`) and uniform random actions
  (``--ppo-only``: PPO alone);
* ``summary.json``: the arguments, the seeds, wall times and the table.

Actions are normalised to [−1, 1] (``normalize_actions=True``); observations and rewards are
normalised on line (``VecNormalize``).  With ``--compare-modes`` the λ, R–C and activation action
modes train on the same budget and seed, each in its own sub-folder.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import epcontrol  # noqa: F401  (registers the envs)
from epcontrol.errors import InputError

ENV_ID = "epcontrol/MusclePair-v0"
MODES = ("lambda", "rc", "activation")
#: one colour per action mode and per controller, in every figure
MODE_COLORS = {"lambda": "tab:blue", "rc": "tab:orange", "activation": "tab:green"}
MARKER = "train_ppo.marker"  # marks a folder written by this script (it may then overwrite it)
OUTPUTS = ("learning_curve.csv", "learning_curve.png", "policy.zip", "vecnormalize.pkl")


# --- the SB3 view of a gymnasium vector env ---------------------------------------------------

def sb3_vec_env(envs):
    """stable-baselines3's ``VecEnv`` over a gymnasium ``VectorEnv`` in "same_step" autoreset
    mode (SB3's convention: the reset observation is returned at once, the last one is in
    ``info["terminal_observation"]``, truncation in ``info["TimeLimit.truncated"]``)."""
    from gymnasium.vector import AutoresetMode
    from stable_baselines3.common.vec_env import VecEnv

    if envs.metadata.get("autoreset_mode") != AutoresetMode.SAME_STEP:
        raise InputError("the vector env must autoreset in 'same_step' mode for SB3", key="autoreset_mode",
                         value=envs.metadata.get("autoreset_mode"))

    def split(infos: dict, n: int) -> list[dict]:
        out = [{} for _ in range(n)]
        for k, v in infos.items():
            if k.startswith("_"):
                continue
            mask = infos.get("_" + k, np.ones(n, dtype=bool))
            if isinstance(v, dict):
                sub = split(v, n)
                for i in range(n):
                    if mask[i]:
                        out[i][k] = sub[i]
                continue
            for i in range(n):
                if mask[i]:
                    out[i][k] = v[i]
        return out

    class GymVectorAsSB3(VecEnv):
        def __init__(self):
            self.vec = envs  # before VecEnv's init, which reads render_mode through get_attr
            self._actions = None
            super().__init__(envs.num_envs, envs.single_observation_space, envs.single_action_space)

        def reset(self):
            seeds = self._seeds if any(s is not None for s in self._seeds) else None
            obs, infos = self.vec.reset(seed=seeds)
            self.reset_infos = split(infos, self.num_envs)
            self._reset_seeds()
            return obs

        def step_async(self, actions):
            self._actions = actions

        def step_wait(self):
            obs, reward, terminated, truncated, infos = self.vec.step(self._actions)
            done = terminated | truncated
            listed = split({k: v for k, v in infos.items() if k not in ("final_info", "_final_info",
                                                                           "final_obs", "_final_obs")},
                           self.num_envs)
            finals = split(infos["final_info"], self.num_envs) if "final_info" in infos else [{}] * self.num_envs
            for i in np.nonzero(done)[0]:
                info = dict(finals[i])
                info["terminal_observation"] = infos["final_obs"][i]
                info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                self.reset_infos[i] = listed[i]
                listed[i] = info
            return obs, reward.astype(np.float32), done, listed

        def close(self):
            self.vec.close()

        def get_attr(self, attr_name, indices=None):
            vals = self.vec.get_attr(attr_name)
            return [vals[i] for i in self._get_indices(indices)]

        def set_attr(self, attr_name, value, indices=None):
            for i in self._get_indices(indices):
                self.vec.unwrapped.envs[i].set_wrapper_attr(attr_name, value)

        def env_method(self, method_name, *args, indices=None, **kwargs):
            return [getattr(self.vec.unwrapped.envs[i], method_name)(*args, **kwargs)
                    for i in self._get_indices(indices)]

        def env_is_wrapped(self, wrapper_class, indices=None):
            from stable_baselines3.common.env_util import is_wrapped
            return [is_wrapped(self.vec.unwrapped.envs[i], wrapper_class) for i in self._get_indices(indices)]

    return GymVectorAsSB3()


def make_vector(mode: str, num_envs: int, num_threads, autoreset_mode: str, **kw):
    return gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point",
                        num_threads=num_threads, autoreset_mode=autoreset_mode, action_mode=mode,
                        normalize_actions=True, **kw)


# --- evaluation on held-out targets ------------------------------------------------------------

def evaluate(policy, targets, mode: str, *, num_envs: int, num_threads, env_kwargs: dict, seed: int,
             progress=None) -> tuple[np.ndarray, int]:
    """(final |x − x*| (m) of one full episode per target, number of episodes that ended in a
    numerical failure); ``policy(obs_batch) -> actions`` (normalised).  The envs run in batches
    of ``num_envs``; an env whose episode ended autoresets and is ignored until the batch ends."""
    envs = make_vector(mode, num_envs, num_threads, "next_step", **env_kwargs)
    errors = np.full(len(targets), np.nan)
    failures = 0
    try:
        for start in range(0, len(targets), num_envs):
            batch = list(targets[start:start + num_envs])
            batch += [batch[0]] * (num_envs - len(batch))  # idle slots (ignored) on a valid target
            envs.reset(seed=[seed + start + k for k in range(num_envs)])
            obs = None
            for i, t in enumerate(batch):  # each env its own held-out target
                mask = np.zeros(num_envs, dtype=bool)
                mask[i] = True
                obs, _ = envs.reset(options={"reset_mask": mask, "target": float(t)})
            if hasattr(policy, "reset"):
                policy.reset()
            done = np.zeros(num_envs, dtype=bool)
            while not done.all():
                obs, _, terminated, truncated, info = envs.step(policy(obs))
                ended = (terminated | truncated) & ~done
                for i in np.nonzero(ended)[0]:
                    if start + i < len(targets):
                        errors[start + i] = info["position_error"][i]
                        failures += int("_failure" in info and bool(info["_failure"][i]))
                done |= ended
            if progress is not None:
                progress.update(min(num_envs, len(targets) - start))
    finally:
        envs.close()
    return errors, failures


class PPOPolicy:
    def __init__(self, model, vecnorm):
        self.model, self.vecnorm = model, vecnorm

    def __call__(self, obs):
        action, _ = self.model.predict(self.vecnorm.normalize_obs(obs), deterministic=True)
        return action


class RandomPolicy:
    def __init__(self, space, seed):
        self.space, self.rng = space, np.random.default_rng(seed)

    def __call__(self, obs):
        return self.rng.uniform(self.space.low, self.space.high, size=(len(obs),) + self.space.shape)


class InversePolicy:
    """The static-inverse controller, one instance per env slot (the Hill one keeps state)."""

    def __init__(self, mode, env_kwargs, num_envs):
        from epcontrol.controllers import EPEnvController, HillEnvController

        env = gym.make(ENV_ID, action_mode=mode, normalize_actions=True, **env_kwargs)
        build = HillEnvController if mode == "activation" else EPEnvController
        self.ctrl = [build(env) for _ in range(num_envs)]
        self.name = "Hill inverse + PD" if mode == "activation" else "EP static inverse"

    def reset(self):
        for c in self.ctrl:
            c.reset()

    def __call__(self, obs):
        return np.array([c(o) for c, o in zip(self.ctrl, obs)])


# --- training ----------------------------------------------------------------------------------

def train(mode: str, args, out: Path, env_kwargs: dict) -> dict:
    import pandas as pd
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecNormalize
    from tqdm import tqdm

    out.mkdir(parents=True, exist_ok=True)
    envs = make_vector(mode, args.num_envs, args.num_threads, "same_step", **env_kwargs)
    venv = VecNormalize(sb3_vec_env(envs), norm_obs=True, norm_reward=True, gamma=args.gamma)
    n_steps = max(args.n_steps // args.num_envs, 1)
    model = PPO("MlpPolicy", venv, n_steps=n_steps, batch_size=min(args.batch_size, n_steps * args.num_envs),
                n_epochs=args.n_epochs, learning_rate=args.learning_rate, gamma=args.gamma, seed=args.seed,
                device="cpu", verbose=0)
    rows: list[dict] = []
    t0 = time.perf_counter()

    class Curve(BaseCallback):
        def __init__(self):
            super().__init__()
            self.returns = np.zeros(args.num_envs)
            self.bar = tqdm(total=args.timesteps, desc=f"PPO {mode}", unit="step", disable=args.quiet)

        def _on_step(self):
            rewards = self.training_env.get_original_reward()
            self.returns += rewards
            self.bar.update(args.num_envs)
            for i, (done, info) in enumerate(zip(self.locals["dones"], self.locals["infos"])):
                if done:
                    rows.append({"env_steps": self.num_timesteps, "wall_time_s": time.perf_counter() - t0,
                                 "return": float(self.returns[i]), "final_error_m": float(info["position_error"]),
                                 "failure": info.get("failure", "")})
                    self.returns[i] = 0.0
            return True

        def _on_training_end(self):
            self.bar.close()

    model.learn(total_timesteps=args.timesteps, callback=Curve())
    train_time = time.perf_counter() - t0
    model.save(out / "policy.zip")
    venv.save(str(out / "vecnormalize.pkl"))
    curve = pd.DataFrame(rows, columns=["env_steps", "wall_time_s", "return", "final_error_m", "failure"])
    curve.to_csv(out / "learning_curve.csv", index=False)
    plot_curves({mode: curve}, out / "learning_curve.png")
    venv.training = False
    return {"model": model, "vecnorm": venv, "train_time_s": train_time, "episodes": len(curve)}


def plot_curves(curves: dict, path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.0, 3.6), dpi=110)
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(1, 2)
    for mode, c in curves.items():
        if not len(c):
            continue
        col = MODE_COLORS[mode]
        w = max(len(c) // 20, 5)  # running mean over ~5 % of the episodes (at least 5)
        ax1.plot(c["env_steps"], c["return"], ".", ms=2, color=col, alpha=0.3)
        ax1.plot(c["env_steps"], c["return"].rolling(w, min_periods=1).mean(), color=col, label=f"{mode} (mean of {w})")
        ax2.plot(c["env_steps"], 1e3 * c["final_error_m"], ".", ms=2, color=col, alpha=0.3)
        ax2.plot(c["env_steps"], 1e3 * c["final_error_m"].rolling(w, min_periods=1).mean(), color=col, label=mode)
    ax2.axhline(0.5, color="0.3", ls=":", lw=1.0, label="0.5 mm")
    ax1.set_xlabel("env steps (control steps, 10 ms)")
    ax1.set_ylabel("episode return (1)")
    ax2.set_xlabel("env steps (control steps, 10 ms)")
    ax2.set_ylabel("final |x − x*| (mm)")
    ax2.set_yscale("log")
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    for ax in (ax1, ax2):
        ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.01), ncol=2, fontsize=7, frameon=False)
        ax.grid(alpha=0.3)
        ax.xaxis.set_major_locator(MaxNLocator(5))  # thousands separated: 15 000 steps never run together
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:,.0f}".replace(",", "\u2009")))
    fig.tight_layout()
    fig.savefig(path)


# --- the command line ------------------------------------------------------------------------

def prepare_out(path: Path) -> Path:
    """A new folder, or one this script wrote (holds its marker): never overwrite anything else."""
    if path.exists():
        if not path.is_dir():
            raise InputError("--out exists and is not a folder", key="--out", value=str(path))
        if any(path.iterdir()) and not (path / MARKER).exists():
            raise InputError("--out is a non-empty folder this script did not write", key="--out", value=str(path),
                             allowed="a new or empty folder, or an earlier train_ppo.py output")
    return path


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="output folder (new, or written by this script)")
    ap.add_argument("--action-mode", choices=MODES, default="rc")
    ap.add_argument("--compare-modes", action="store_true", help="train λ, rc and activation on the same budget")
    ap.add_argument("--timesteps", type=int, default=200_000, help="training env steps (per mode)")
    ap.add_argument("--num-envs", type=int, default=8)
    ap.add_argument("--num-threads", type=int, default=None, help="worker threads (default: one per core)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n-steps", type=int, default=2048, help="rollout length summed over the envs")
    ap.add_argument("--batch-size", type=int, default=256)
    ap.add_argument("--n-epochs", type=int, default=10)
    ap.add_argument("--learning-rate", type=float, default=3e-4)
    ap.add_argument("--gamma", type=float, default=0.98)
    ap.add_argument("--eval-targets", type=int, default=100, help="held-out targets")
    ap.add_argument("--eval-seed", type=int, default=12345)
    ap.add_argument("--episode-steps", type=int, default=None,
                    help="control steps per episode (default: the registered 100 = 1 s)")
    ap.add_argument("--fast", action="store_true", help="coarse time steps (dt = 5 ms, 2 per control step)")
    ap.add_argument("--ppo-only", action="store_true",
                    help="evaluate only the trained policy (not the static inverse and random actions)")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    for k in ("timesteps", "num_envs", "n_steps", "batch_size", "n_epochs", "eval_targets"):
        if getattr(args, k) <= 0:
            raise InputError(f"--{k.replace('_', '-')} must be > 0", key=f"--{k.replace('_', '-')}",
                             value=getattr(args, k))
    if args.num_threads is not None and args.num_threads <= 0:
        raise InputError("--num-threads must be > 0", key="--num-threads", value=args.num_threads)
    if args.episode_steps is not None and args.episode_steps <= 0:
        raise InputError("--episode-steps must be > 0", key="--episode-steps", value=args.episode_steps)
    return args


def main(argv=None) -> dict:
    import pandas as pd

    args = parse(argv)
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        sys.exit("this example needs stable-baselines3: install a CPU build of torch, then pip install \".[rl]\"")
    from tqdm import tqdm

    out = prepare_out(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / MARKER).write_text("written by examples/train_ppo.py\n")
    env_kwargs = {}
    if args.fast:
        env_kwargs.update(dt=0.005, frame_skip=2)
    if args.episode_steps is not None:
        env_kwargs["max_episode_steps"] = args.episode_steps
    lo, hi = gym.make(ENV_ID, **{k: v for k, v in env_kwargs.items() if k != "max_episode_steps"}).unwrapped.target_range
    targets = np.random.default_rng(args.eval_seed).uniform(lo, hi, size=args.eval_targets)
    eval_seed = args.eval_seed + 1_000_000  # env seeds of the evaluation (never a training seed range)
    modes = MODES if args.compare_modes else (args.action_mode,)
    rows, curves, timing = [], {}, {}
    for mode in modes:
        sub = out / mode
        res = train(mode, args, sub, env_kwargs)
        curves[mode] = pd.read_csv(sub / "learning_curve.csv")
        timing[mode] = {"train_time_s": res["train_time_s"], "episodes": res["episodes"]}
        t0 = time.perf_counter()
        inverse = InversePolicy(mode, {k: v for k, v in env_kwargs.items() if k != "max_episode_steps"},
                                args.num_envs)
        space = gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float64)
        policies = {"PPO": PPOPolicy(res["model"], res["vecnorm"])}
        if not args.ppo_only:
            policies.update({inverse.name: inverse, "random actions": RandomPolicy(space, args.eval_seed)})
        bar = tqdm(total=len(targets) * len(policies), desc=f"evaluate {mode}", unit="episode", disable=args.quiet)
        for name, pol in policies.items():
            err, failed = evaluate(pol, targets, mode, num_envs=args.num_envs, num_threads=args.num_threads,
                           env_kwargs=env_kwargs, seed=eval_seed, progress=bar)
            rows.append({"action_mode": mode, "controller": name, "targets": len(targets),
                         "mean_error_mm": 1e3 * float(np.nanmean(err)), "median_error_mm": 1e3 * float(np.nanmedian(err)),
                         "max_error_mm": 1e3 * float(np.nanmax(err)), "failed_episodes": failed,
                         "train_env_steps": args.timesteps if name == "PPO" else 0,
                         "train_time_s": res["train_time_s"] if name == "PPO" else 0.0})
        bar.close()
        timing[mode]["eval_time_s"] = time.perf_counter() - t0
        pd.DataFrame(rows).to_csv(out / "evaluation.csv", index=False)  # after each mode: a long run keeps its rows
    table = pd.DataFrame(rows)
    if len(modes) > 1:
        plot_curves(curves, out / "learning_curves.png")
    summary = {"args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
               "env_kwargs": env_kwargs, "eval_targets_m": targets.tolist(), "timing": timing,
               "table": rows}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    if not args.quiet:
        print(table.to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    return {"table": table, "curves": curves, "timing": timing}


if __name__ == "__main__":
    try:
        main()
    except InputError as e:
        sys.exit(f"error: {e}")
