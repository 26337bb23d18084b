"""The recipe sweep behind ``pendulum.py``'s PPO settings, on seeds the benchmark never uses.

    .venv/bin/python bench/paper/pendulum_sweep.py [NAME ...]

Training seeds 10-12 and evaluation seeds from 300000 (30 deterministic episodes), so the
choice is not tuned on ``pendulum.py``'s seeds 0-2 / 100000+. Each variant changes the base
recipe (tanh) by the listed fields; prints one line per run and the mean per variant.
"""

from __future__ import annotations

import sys
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from pendulum import OURS_RECIPE, evaluate  # the benchmark's own evaluation (this script's folder)

from agent.ppo import PPO, PPOConfig

#: The recipe before the sweep: the benchmark's, with tanh hidden layers.
BASE: dict[str, Any] = {**OURS_RECIPE, "activation": "tanh"}
VARIANTS: dict[str, dict[str, Any]] = {
    "tanh": {}, "gamma0.9": {"gamma": 0.9}, "logstd-0.5": {"init_log_std": -0.5},
    "epochs5": {"update_epochs": 5}, "relu": {"activation": "relu"},
    "relu_mb128": {"activation": "relu", "minibatch_size": 128},
    "relu_h128": {"activation": "relu", "hidden": 128},
    "relu_gamma0.98": {"activation": "relu", "gamma": 0.98},
    "relu_gae0.9": {"activation": "relu", "gae_lambda": 0.9},
    "relu_lr2e-3": {"activation": "relu", "lr": 2e-3},
}
SEEDS, EVAL_SEED0 = (10, 11, 12), 300_000


def trial(change: dict[str, Any], seed: int) -> float:
    """Deterministic mean return after 100k training steps of BASE + change."""
    torch.set_num_threads(1)
    envs = gym.make_vec("Pendulum-v1", num_envs=BASE["num_envs"], vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP})
    agent = PPO(PPOConfig(seed=seed, **{**BASE, **change}), envs.single_observation_space,
                envs.single_action_space)
    envs.reset(seed=seed)
    agent.train(envs)
    envs.close()
    return float(np.mean(evaluate(lambda o: np.asarray(agent.act(o[None], deterministic=True))[0],
                                  30, EVAL_SEED0)))


def main() -> None:
    names = sys.argv[1:] or list(VARIANTS)
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        raise SystemExit(f"unknown variant(s) {unknown}: expected some of {list(VARIANTS)}")
    for name in names:
        returns = [trial(VARIANTS[name], s) for s in SEEDS]
        print(f"{name:16} mean {np.mean(returns):7.1f}  seeds "
              + " ".join(f"{r:7.1f}" for r in returns), flush=True)


if __name__ == "__main__":
    main()
