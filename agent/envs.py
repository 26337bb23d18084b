"""The training's envs, as the worker processes build them.

A worker process (or Ray actor) unpickles its env factories, and with them imports the
module they are defined in. Defined here, next to nothing but the twin and the seeded
episode streams, a worker never imports torch: it starts about two seconds sooner and
holds about 180 MB less (``agent.train`` imports torch for the learner;
``bench/worker_start.py``). The main module is imported in a spawned worker too: the
``bolttwin`` command imports torch only where it trains.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym

from agent.replay import SeededEpisodes
from twin.env import BoltPostureEnv, PlantKind
from twin.scenario import Scenario
from twin.vector import EnvFactory


def make_twin_env(scenarios: Scenario | Sequence[Scenario], action_type: str,
                  plant: PlantKind, history: int = 1, estimate: bool = True
                  ) -> gym.Env[Any, Any]:
    """``BoltPostureEnv`` on one or several scenarios (it ends episodes at ``max_steps``)."""
    return BoltPostureEnv(scenarios, action_type=action_type,  # type: ignore[arg-type]
                          plant=plant, history=history, estimate=estimate)


def worker_env(base: EnvFactory, stream: int, index: int) -> SeededEpisodes:
    """Env ``index`` of seed stream ``stream``: module level, so ``functools.partial`` of it
    pickles into a spawned worker."""
    return SeededEpisodes(base(), stream, index)


__all__ = ["EnvFactory", "make_twin_env", "worker_env"]
