"""The trained agent's files: ``run_dir/model.pt``, written at the end of ``bolttwin train``,
and ``run_dir/best.pt``, the policy of its best periodic evaluation (``agent.train``); read
by every user of a trained policy (evaluation, export). One format, one writer, one reader.

The file is a plain dict (``torch.load(weights_only=True)`` safe): the algorithm config,
the observation and action spaces it was trained with, the PPO config and weights, and
the prior's mixture weight. A prior network (``prior.pt``) sits beside it when the
algorithm uses one; the model-driven prior is rebuilt from the observation layout.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from agent.checkpoint import read_checkpoint
from agent.mappo import AlgoConfig
from agent.ppo import PPO
from agent.prior import ModelPrior, load_prior
from agent.runfiles import save_torch

MODEL_FORMAT = "bolttwin.model"
MODEL_VERSION = 2
#: The policy at the end of training, and the one of the best periodic evaluation.
FINAL_MODEL, BEST_MODEL = "model.pt", "best.pt"


def save_model(run_dir: Path, ppo: PPO, algo: AlgoConfig, name: str = FINAL_MODEL) -> None:
    """Write ``run_dir/name`` for ``load_trained``."""
    spec = ppo.spec
    spaces_ = {"obs_dim": ppo.obs_dim, "action": {"kind": spec.kind, "dim": spec.dim,
                                                  "low": list(spec.low),
                                                  "high": list(spec.high)}}
    data = {"format": MODEL_FORMAT, "version": MODEL_VERSION, "algo": algo.to_dict(),
            "spaces": spaces_, "ppo_config": dataclasses.asdict(ppo.config),
            "model": ppo.model.state_dict(), "prior_alpha": ppo.prior_alpha,
            "global_step": ppo.global_step}
    save_torch(Path(run_dir) / name, data)


def load_trained(run_dir: str | os.PathLike[str], name: str = FINAL_MODEL
                 ) -> tuple[PPO, AlgoConfig]:
    """The agent of ``run_dir/name`` (+ ``prior.pt``), ready for ``PPO.act``, and its
    algorithm."""
    path = Path(run_dir) / name
    data = read_checkpoint(path, "trained model", MODEL_FORMAT,
                           ("algo", "spaces", "ppo_config", "model", "prior_alpha",
                            "global_step"), MODEL_VERSION)
    algo = AlgoConfig.from_dict(data["algo"])
    prior: Any = None
    if algo.uses_prior:
        prior = (ModelPrior(algo.layout) if algo.prior_source == "model"
                 else load_prior(Path(run_dir) / "prior.pt")[0])
    obs_space, act_space = _spaces(data["spaces"], path)
    ppo = PPO(type(algo.ppo)(**data["ppo_config"]), obs_space, act_space, prior=prior)
    ppo.model.load_state_dict(data["model"])
    ppo.prior_alpha = float(data["prior_alpha"])
    ppo.global_step = int(data["global_step"])
    return ppo, algo


def _spaces(stored: Any, path: Path) -> tuple[spaces.Box, spaces.Space[Any]]:
    """The observation and action space a model was trained with (``model.pt`` entry)."""
    try:
        obs_dim, action = int(stored["obs_dim"]), stored["action"]
        low = np.asarray(action["low"], np.float32)
        high = np.asarray(action["high"], np.float32)
        obs = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        if action["kind"] == "tree":
            act: spaces.Space[Any] = spaces.Dict({
                "path": spaces.Discrete(int(action["dim"])),
                "magnitude": spaces.Box(low, high, dtype=np.float32)})
        else:
            act = spaces.Box(low, high, dtype=np.float32)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"trained model {str(path)!r}: entry 'spaces' = {stored!r} is not a "
                         f"space description ({exc})") from None
    return obs, act


__all__ = ["BEST_MODEL", "FINAL_MODEL", "MODEL_FORMAT", "MODEL_VERSION", "load_trained",
           "save_model"]
