"""Paper experiment 3 (Figs 17-18): Pendulum-v1, MAPPO's PPO core vs SB3 PPO, DDPG, SAC and
sb3-contrib TRPO: accumulated return of the environment's own reward and wall time.

    .venv/bin/python bench/paper/pendulum.py [--seeds 0 1 2] [--methods ours ppo trpo sac ddpg]

Budgets (rl-zoo settings, SB3 2.9.2): on-policy methods 100k steps, SAC and DDPG 20k steps
(as rl-zoo; they are far slower per step). One thread per run. Every run is evaluated
every ``--eval-every`` steps on 5 episodes (deterministic) to time when it first reaches
-200, and at the end on ``--final-episodes`` (>= 100) episodes of fresh seeds; ranks use
those. Each finished (method, seed) is stored at once in the JSON, so an interrupted run
loses nothing and a rerun skips what is done. Writes ``bench/results/paper_pendulum.json``
and ``bench/results/paper_pendulum.png``.

The tree prior and the adaptive reward are bolt-specific; on Pendulum "MAPPO" is its PPO
core (``agent.ppo``) with the recipe tuned in its development (16 envs, minibatch 256, ReLU).
That tuning used training seeds 10-12 and evaluation seeds from 300000, disjoint from the
seeds here; ReLU hidden layers gave -166 there against -192 with tanh (docs/RESULTS.md).
``--rerun`` replaces the stored runs of the given methods and seeds (e.g. after a recipe
change) instead of skipping them.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

OUT = Path(__file__).resolve().parents[1] / "results" / "paper_pendulum.json"
THRESHOLD = -200.0
EVAL_SEED0 = 100_000  # evaluation seeds, disjoint from training seeds
#: Our PPO core's settings (``agent.ppo.PPOConfig`` fields); ``pendulum_sweep.py`` varies them.
OURS_RECIPE: dict[str, Any] = {"num_envs": 16, "num_steps": 128, "total_steps": 100_000,
                               "lr": 1e-3, "gamma": 0.95, "gae_lambda": 0.95,
                               "update_epochs": 10, "minibatch_size": 256,
                               "reward_scale": 0.1, "init_log_std": 0.0, "activation": "relu"}


def evaluate(act: Callable[[np.ndarray], np.ndarray], episodes: int, seed0: int) -> list[float]:
    """Deterministic returns of ``act`` on Pendulum-v1 episodes with seeds seed0, seed0+1..."""
    env = gym.make("Pendulum-v1")
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed0 + i)
        done, total = False, 0.0
        while not done:
            obs, r, term, trunc, _ = env.step(act(obs))
            total += float(r)
            done = term or trunc
        returns.append(total)
    env.close()
    return returns


class Clock:
    """Training wall time excluding evaluation; records when the threshold is first met."""

    def __init__(self) -> None:
        self.start = time.perf_counter()
        self.paused = 0.0
        self.first_s: float | None = None
        self.first_steps: int | None = None
        self.curve: list[tuple[int, float, float]] = []

    def train_s(self) -> float:
        return time.perf_counter() - self.start - self.paused

    def check(self, steps: int, act: Callable[[np.ndarray], np.ndarray]) -> None:
        t0 = time.perf_counter()
        score = float(np.mean(evaluate(act, 5, EVAL_SEED0 + 50_000 + steps)))
        self.paused += time.perf_counter() - t0
        self.curve.append((steps, self.train_s(), score))
        if self.first_s is None and score >= THRESHOLD:
            self.first_s, self.first_steps = self.train_s(), steps


def run_ours(seed: int, eval_every: int, clock: Clock) -> Callable[[np.ndarray], np.ndarray]:
    from agent.ppo import PPO, PPOConfig

    envs = gym.make_vec("Pendulum-v1", num_envs=OURS_RECIPE["num_envs"], vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP})
    cfg = PPOConfig(**OURS_RECIPE, seed=seed)
    agent = PPO(cfg, envs.single_observation_space, envs.single_action_space)
    envs.reset(seed=seed)

    def act(obs: np.ndarray) -> np.ndarray:
        return np.asarray(agent.act(obs[None], deterministic=True))[0]

    next_check = [eval_every]

    def callback(_: dict[str, float]) -> None:
        if agent.global_step >= next_check[0]:
            clock.check(agent.global_step, act)
            next_check[0] += eval_every

    agent.train(envs, callback=callback)
    envs.close()
    return act


def run_sb3(method: str, seed: int, eval_every: int, clock: Clock
            ) -> Callable[[np.ndarray], np.ndarray]:
    from stable_baselines3 import DDPG, PPO, SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.vec_env import VecNormalize

    norm = None
    if method == "ppo":  # rl-zoo: 4 envs, n_steps 1024, gamma 0.9, gSDE
        env = make_vec_env("Pendulum-v1", n_envs=4, seed=seed)
        model: Any = PPO("MlpPolicy", env, n_steps=1024, gae_lambda=0.95, gamma=0.9,
                         n_epochs=10, ent_coef=0.0, learning_rate=1e-3, clip_range=0.2,
                         use_sde=True, sde_sample_freq=4, seed=seed, device="cpu")
        steps = 100_000
    elif method == "trpo":  # rl-zoo (sb3-contrib): 2 envs, normalised observations
        from sb3_contrib import TRPO

        norm = VecNormalize(make_vec_env("Pendulum-v1", n_envs=2, seed=seed), norm_reward=False)
        env = norm
        model = TRPO("MlpPolicy", env, n_steps=1024, gamma=0.9, n_critic_updates=20,
                     learning_rate=1e-3, use_sde=True, sde_sample_freq=4, seed=seed,
                     device="cpu")
        steps = 100_000
    elif method == "sac":  # rl-zoo: 20k steps, lr 1e-3
        env = make_vec_env("Pendulum-v1", n_envs=1, seed=seed)
        model = SAC("MlpPolicy", env, learning_rate=1e-3, seed=seed, device="cpu")
        steps = 20_000
    elif method == "ddpg":  # rl-zoo: 20k steps, normal noise 0.1, [400, 300]
        env = make_vec_env("Pendulum-v1", n_envs=1, seed=seed)
        noise = NormalActionNoise(np.zeros(1), 0.1 * np.ones(1))
        model = DDPG("MlpPolicy", env, gamma=0.98, buffer_size=200_000, learning_starts=10_000,
                     action_noise=noise, gradient_steps=1, train_freq=1, learning_rate=1e-3,
                     policy_kwargs={"net_arch": [400, 300]}, seed=seed, device="cpu")
        steps = 20_000
    else:
        raise ValueError(f"method {method!r}: expected ours, ppo, trpo, sac or ddpg")
    every = eval_every if steps == 100_000 else eval_every // 5

    def act(obs: np.ndarray) -> np.ndarray:
        x = norm.normalize_obs(obs) if norm is not None else obs
        return model.predict(x, deterministic=True)[0]

    class Check(BaseCallback):  # type: ignore[misc]
        def __init__(self) -> None:
            super().__init__()
            self.next = every

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next:
                clock.check(self.num_timesteps, act)
                self.next += every
            return True

    model.learn(steps, callback=Check())
    if norm is not None:
        norm.training = False
    return act


def run(method: str, seed: int, eval_every: int, final_episodes: int) -> dict[str, Any]:
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    clock = Clock()
    act = (run_ours(seed, eval_every, clock) if method == "ours"
           else run_sb3(method, seed, eval_every, clock))
    train_s = clock.train_s()
    returns = evaluate(act, final_episodes, EVAL_SEED0 + 1000 * seed)
    return {"method": method, "seed": seed, "train_wall_s": train_s,
            "final_return_mean": float(np.mean(returns)),
            "final_return_sem": float(np.std(returns, ddof=1) / np.sqrt(len(returns))),
            "eval_episodes": final_episodes, "time_to_threshold_s": clock.first_s,
            "steps_to_threshold": clock.first_steps, "curve": clock.curve}


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for method in sorted({r["method"] for r in runs}):
        rs = [r for r in runs if r["method"] == method]
        finals = np.array([r["final_return_mean"] for r in rs])
        walls = np.array([r["train_wall_s"] for r in rs])
        ttt = [r["time_to_threshold_s"] for r in rs]
        out[method] = {"seeds": [r["seed"] for r in rs],
                       "final_return_mean": float(finals.mean()),
                       "final_return_std_over_seeds": float(finals.std(ddof=1)) if len(rs) > 1
                       else 0.0,
                       "train_wall_s_mean": float(walls.mean()),
                       "time_to_threshold_s_median": (float(np.median([t for t in ttt if t]))
                                                      if all(ttt) else None),
                       "reached_threshold": sum(t is not None for t in ttt)}
    return out


def plot(runs: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for k, method in enumerate(sorted({r["method"] for r in runs})):
        for i, r in enumerate(x for x in runs if x["method"] == method):
            c = np.array(r["curve"])
            if len(c):
                ax.plot(c[:, 1], c[:, 2], color=f"C{k}", label=method if i == 0 else None,
                        alpha=0.8)
    ax.axhline(THRESHOLD, color="grey", ls="--", lw=0.8)
    ax.set_xlabel("training wall time (s, 1 thread)")
    ax.set_ylabel("eval return (5 episodes)")
    ax.set_title("Pendulum-v1")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--methods", nargs="+", default=["ours", "ppo", "trpo", "sac", "ddpg"])
    parser.add_argument("--eval-every", type=int, default=10_000)
    parser.add_argument("--final-episodes", type=int, default=100)
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--rerun", action="store_true",
                        help="replace stored runs of these methods and seeds")
    args = parser.parse_args()
    if args.final_episodes < 100:
        print("note: ranks need >= 100 evaluation episodes per seed; this is a smoke run")
    done = json.loads(args.out.read_text())["runs"] if args.out.exists() else []
    if args.rerun:
        done = [r for r in done if not (r["method"] in args.methods and r["seed"] in args.seeds)]
    for method in args.methods:
        for seed in args.seeds:
            if any(r["method"] == method and r["seed"] == seed for r in done):
                continue
            print(f"running {method} seed {seed} ...", flush=True)
            done.append(run(method, seed, args.eval_every, args.final_episodes))
            result = {"runs": done, "summary": summarise(done), "threshold": THRESHOLD,
                      "command": shlex.join(["python", *sys.argv])}
            args.out.parent.mkdir(parents=True, exist_ok=True)
            tmp = args.out.with_suffix(".tmp")
            tmp.write_text(json.dumps(result, indent=2) + "\n")
            tmp.replace(args.out)
    summary = summarise(done)
    plot(done, args.out.with_suffix(".png"))
    print(f"{'method':6} {'seeds':>5} {'final return':>14} {'train s':>8} {'to -200 s':>10}")
    for method, s in summary.items():
        ttt = s["time_to_threshold_s_median"]
        print(f"{method:6} {len(s['seeds']):5d} {s['final_return_mean']:8.1f} +/- "
              f"{s['final_return_std_over_seeds']:4.0f} {s['train_wall_s_mean']:8.1f} "
              f"{'never' if ttt is None else f'{ttt:.1f}':>10}")


if __name__ == "__main__":
    main()
