"""Seeded episodes and their exact replay: how a training run is resumed bit for bit.

Plant states (FMU internals) cannot be pickled, so a checkpoint stores per env the seed of
its current episode and the actions taken since that episode's reset; a resume resets
every worker with that seed and replays the actions. ``SeededEpisodes`` (inside each
worker) seeds every episode from a stream; ``ReplayRecorder`` (around the vector env) keeps
each env's replay state.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import VectorWrapper
from gymnasium.vector.utils import iterate

#: Training episode seeds lie in [TRAIN_SEED_FLOOR, 2 * TRAIN_SEED_FLOOR): never an eval seed.
TRAIN_SEED_FLOOR = 1 << 62


def episode_seed(stream: int, index: int, episode: int) -> int:
    """Reset seed of episode ``episode`` of env ``index`` in seed stream ``stream`` (the
    training seed, or a replacement worker's): a hash in ``[2**62, 2**63)``."""
    words = np.random.SeedSequence([stream, index, episode]).generate_state(2, np.uint32)
    return TRAIN_SEED_FLOOR | ((int(words[0]) << 32 | int(words[1])) & (TRAIN_SEED_FLOOR - 1))


def encode_action(action: Any) -> list[float]:
    """One env action as plain floats (tree: ``[path, magnitude]``); float32 values
    survive the round trip through a Python float exactly."""
    if isinstance(action, dict):
        magnitude = np.asarray(action["magnitude"]).reshape(-1)
        return [int(action["path"]), *(float(m) for m in magnitude)]
    return [float(v) for v in np.asarray(action).reshape(-1)]


def decode_action(space: spaces.Space[Any], values: Sequence[float]) -> Any:
    """Inverse of ``encode_action`` for ``space``: the values a vector env would send."""
    if isinstance(space, spaces.Dict):
        return {"path": np.int64(values[0]),
                "magnitude": np.asarray(values[1:], dtype=space["magnitude"].dtype)}
    return np.asarray(values, dtype=space.dtype)


class SeededEpisodes(gym.Wrapper[Any, Any, Any, Any]):
    """Seeds every episode explicitly and replays a checkpointed episode.

    * ``reset()``: the next episode of the stream, seed ``episode_seed(stream, index, k)``.
    * ``reset(seed=s)``: restart the sequence from stream ``s`` (a replacement worker).
    * ``reset(options={"replay": {"seed": s, "actions": [...], "stream": ..., "episode":
      ...}})``: reset with seed ``s``, then step through ``actions`` (``encode_action``
      lists) and return the last observation and info; ``stream``/``episode`` (optional)
      set the sequence position, so later episodes continue it. If the episode ends during
      the replay, ``info["replay_error"]`` says so: an exception here would kill the
      worker, and ``ProcessVectorEnv`` would quietly replace it.

    Every reset info carries ``episode_seed``, ``episode`` and ``stream``.
    """

    def __init__(self, env: gym.Env[Any, Any], stream: int, index: int) -> None:
        super().__init__(env)
        self.stream, self.index, self.episode = int(stream), int(index), -1
        self.episode_seed: int | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[Any, dict[str, Any]]:
        options = dict(options or {})
        replay = options.pop("replay", None)
        if replay is not None:
            return self._replay(replay, options or None)
        if seed is not None:
            self.stream, self.episode = int(seed), -1
        self.episode += 1
        self.episode_seed = episode_seed(self.stream, self.index, self.episode)
        obs, info = self.env.reset(seed=self.episode_seed, options=options or None)
        return obs, self._tag(info)

    def _replay(self, replay: dict[str, Any], options: dict[str, Any] | None
                ) -> tuple[Any, dict[str, Any]]:
        self.stream = int(replay.get("stream", self.stream))
        self.episode = int(replay.get("episode", self.episode))
        self.episode_seed = int(replay["seed"])
        obs, info = self.env.reset(seed=self.episode_seed, options=options)
        actions = replay["actions"]
        for k, values in enumerate(actions):
            obs, _, terminated, truncated, info = self.env.step(
                decode_action(self.action_space, values))
            if terminated or truncated:
                info = {**info, "replay_error": (
                    f"episode (seed {self.episode_seed}) ended at replayed action {k + 1} "
                    f"of {len(actions)}")}
                break
        return obs, self._tag(info)

    def _tag(self, info: dict[str, Any]) -> dict[str, Any]:
        return {**info, "episode_seed": self.episode_seed, "episode": self.episode,
                "stream": self.stream}


class ReplayRecorder(VectorWrapper):
    """Keeps each env's replay state (stream, episode, seed, actions since its reset) and
    the wall time spent inside the vector env's ``step``."""

    def __init__(self, env: gym.vector.VectorEnv) -> None:
        super().__init__(env)
        self.states: list[dict[str, Any]] = [{} for _ in range(env.num_envs)]
        self.env_s = 0.0
        if hasattr(env, "recovery"):  # worker backends: a lost worker replays, the run goes on
            env.recovery = self.replay_kwargs

    def replay_kwargs(self, i: int) -> dict[str, Any]:
        """Reset arguments that replay env ``i``'s episode up to its last step."""
        state = self.states[i]
        return {"seed": int(state["stream"]),
                "options": {"replay": {**state, "actions": list(state["actions"])}}}

    def restore(self, states: Sequence[dict[str, Any]]) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every env into ``states`` by replay; returns the observation batch.

        ``ValueError`` if a replay ended its episode early (the twin is not reproducing).
        """
        if len(states) != self.num_envs:
            raise ValueError(f"replay: {len(states)} env states for {self.num_envs} envs")
        self.states = [{**dict(s), "actions": list(s["actions"])} for s in states]
        kwargs = [self.replay_kwargs(i) for i in range(self.num_envs)]
        obs, infos = self.env.reset(seed=[k["seed"] for k in kwargs],
                                    options=[k["options"] for k in kwargs])
        errors = infos.get("replay_error")
        if errors is not None:
            bad = [f"env {i}: {errors[i]}" for i in np.flatnonzero(infos["_replay_error"])]
            raise ValueError("replay failed: " + "; ".join(bad))
        return obs, infos

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray,
                                          dict[str, Any]]:
        start = time.perf_counter()
        obs, rewards, terminated, truncated, infos = self.env.step(actions)
        self.env_s += time.perf_counter() - start
        for state, action in zip(self.states, iterate(self.env.action_space, actions),
                                 strict=True):
            state["actions"].append(encode_action(action))
        for i in np.flatnonzero(terminated | truncated):
            self._new_episode(int(i), infos)
        return obs, rewards, terminated, truncated, infos

    def _new_episode(self, i: int, infos: dict[str, Any]) -> None:
        state = self.states[i]
        if infos.get("_episode_seed") is not None and infos["_episode_seed"][i]:
            state.update(seed=int(infos["episode_seed"][i]), episode=int(infos["episode"][i]),
                         stream=int(infos["stream"][i]))
        else:  # an env that does not report (should not happen): the next of its stream
            state["episode"] += 1
            state["seed"] = episode_seed(state["stream"], i, state["episode"])
        state["actions"] = []


__all__ = ["TRAIN_SEED_FLOOR", "ReplayRecorder", "SeededEpisodes", "decode_action",
           "encode_action", "episode_seed"]
