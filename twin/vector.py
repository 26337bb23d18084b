"""Vector of environments, one worker process each, that survives crashing FMUs.

A native FMU that aborts takes its whole process down. Gymnasium's ``AsyncVectorEnv``
then fails for good; ``ProcessVectorEnv`` instead starts a fresh worker for that slot,
logs it, and reports the interrupted episode as truncated with
``info["failure"] = "worker_crash"``, so a long training or evaluation run continues.

Semantics follow Gymnasium 1.x with ``AutoresetMode.SAME_STEP``: when a sub-environment's
episode ends, ``step`` already returns the first observation of its next episode, and the
last observation and info are in ``infos["final_obs"]`` / ``infos["final_info"]`` (with
the usual ``_key`` masks).
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import signal
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array

log = logging.getLogger(__name__)
EnvFactory = Callable[[], gym.Env[Any, Any]]
#: Seeds of replacement workers are offset so they never replay the crashed episode.
RESTART_SEED_STRIDE = 1_000_003


def step_autoreset(env: gym.Env[Any, Any], action: Any) -> tuple[Any, Any, bool, bool,
                                                                  dict[str, Any]]:
    """``env.step``; an episode that ends is reset in the same step (``SAME_STEP``)."""
    obs, reward, terminated, truncated, info = env.step(action)
    if terminated or truncated:
        final = {"final_obs": obs, "final_info": info}
        obs, info = env.reset()
        info = {**info, **final}
    return obs, reward, terminated, truncated, info


def lost_episode(obs: Any, reset_info: dict[str, Any], error: str
                 ) -> tuple[Any, float, bool, bool, dict[str, Any]]:
    """The step result of an episode cut short by a lost worker: truncated,
    ``failure = "worker_crash"``, and already the replacement's first observation."""
    return obs, 0.0, False, True, {**reset_info, "final_obs": obs,
                                   "final_info": {"failure": "worker_crash", "error": error}}


def stream_seed(seed: int | None, restarts: int) -> int | None:
    """Reset seed of a replacement worker: offset, so it never replays the crashed episode."""
    return None if seed is None else seed + RESTART_SEED_STRIDE * restarts


def parse_reset_seeds(seed: int | Sequence[int | None] | None, num_envs: int
                      ) -> list[int | None]:
    """One int (env ``i`` gets ``seed + i``), one seed per env, or None."""
    if isinstance(seed, Sequence):
        return list(seed)
    return [None if seed is None else seed + i for i in range(num_envs)]


def _worker(pipe: Connection, factory: EnvFactory) -> None:
    # Ctrl-C goes to the whole process group: the parent handles it and closes the workers,
    # so a worker ignores it rather than dying mid-step with a traceback of its own.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    env = factory()
    try:
        while True:
            command, data = pipe.recv()
            if command == "reset":
                pipe.send(env.reset(**data))
            elif command == "step":
                pipe.send(step_autoreset(env, data))
            elif command == "spaces":
                pipe.send((env.observation_space, env.action_space))
            elif command == "close":
                break
    finally:
        env.close()
        pipe.close()


def _per_env_options(options: dict[str, Any] | Sequence[dict[str, Any] | None] | None,
                     num_envs: int) -> list[dict[str, Any] | None]:
    """``reset`` options for each env: a dict (or None) is broadcast, a sequence is per env."""
    if options is None or isinstance(options, dict):
        return [options] * num_envs
    per_env = list(options)
    if len(per_env) != num_envs:
        raise ValueError(f"reset options: got {len(per_env)} per-env option dicts: expected "
                         f"one per env ({num_envs}) or a single dict for all")
    return per_env


class WorkerVectorEnv(VectorEnv):  # type: ignore[misc]
    """What the worker backends share: spaces, batching of per-env results, same-step
    autoreset metadata. Subclasses ship each env's reset/step to its worker."""

    def _set_spaces(self, observation_space: gym.Space[Any], action_space: gym.Space[Any]
                    ) -> None:
        self.single_observation_space, self.single_action_space = (observation_space,
                                                                   action_space)
        self.observation_space = batch_space(observation_space, self.num_envs)
        self.action_space = batch_space(action_space, self.num_envs)
        self._seeds: list[int | None] = [None] * self.num_envs  # of the last reset
        self.metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}
        self.closed = False

    def reset(self, *, seed: int | Sequence[int | None] | None = None,
              options: dict[str, Any] | Sequence[dict[str, Any] | None] | None = None
              ) -> tuple[Any, dict[str, Any]]:
        """Reset every env. ``seed``: one int (env ``i`` gets ``seed + i``) or one per env;
        ``options``: one dict for all envs, or one dict (or None) per env."""
        seeds = self._seeds = parse_reset_seeds(seed, self.num_envs)
        per_env = _per_env_options(options, self.num_envs)
        kwargs = [{"seed": s, "options": o} for s, o in zip(seeds, per_env, strict=True)]
        return self._gather_resets(self._reset_envs(kwargs))

    def _reset_envs(self, kwargs: list[dict[str, Any]]) -> list[tuple[Any, dict[str, Any]]]:
        """Each env's ``reset(**kwargs[i])`` result, in env order (by the subclass)."""
        raise NotImplementedError

    def _gather_resets(self, results: Sequence[tuple[Any, dict[str, Any]]]
                       ) -> tuple[Any, dict[str, Any]]:
        infos: dict[str, Any] = {}
        for i, (_, info) in enumerate(results):
            infos = self._add_info(infos, info, i)
        return self._batch([o for o, _ in results]), infos

    def _gather_steps(self, results: Sequence[tuple[Any, Any, bool, bool, dict[str, Any]]]
                      ) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        infos: dict[str, Any] = {}
        for i, result in enumerate(results):
            infos = self._add_info(infos, result[4], i)
        columns = list(zip(*results, strict=True))
        return (self._batch(list(columns[0])), np.array(columns[1], dtype=np.float64),
                np.array(columns[2], dtype=np.bool_), np.array(columns[3], dtype=np.bool_),
                infos)

    def _batch(self, obs: list[Any]) -> Any:
        out = create_empty_array(self.single_observation_space, self.num_envs)
        return concatenate(self.single_observation_space, obs, out)


class ProcessVectorEnv(WorkerVectorEnv):
    """``num_envs`` environments from picklable factories, one process each."""

    def __init__(self, factories: Sequence[EnvFactory], context: str = "spawn") -> None:
        self._factories = list(factories)
        self.num_envs = len(self._factories)
        self._ctx = mp.get_context(context)
        self._procs: list[Any] = [None] * self.num_envs
        self._pipes: list[Connection | None] = [None] * self.num_envs
        self.restarts = [0] * self.num_envs
        for i in range(self.num_envs):
            self._start(i)
        self._pipes[0].send(("spaces", None))  # type: ignore[union-attr]
        self._set_spaces(*self._pipes[0].recv())  # type: ignore[union-attr]

    def _start(self, i: int) -> None:
        parent, child = self._ctx.Pipe()
        proc = self._ctx.Process(target=_worker, args=(child, self._factories[i]), daemon=True)
        proc.start()
        child.close()
        self._procs[i], self._pipes[i] = proc, parent

    def _replace(self, i: int) -> tuple[Any, dict[str, Any]]:
        """Start a new worker for slot ``i`` after a crash and reset it."""
        self._procs[i].join(timeout=2)
        code = self._procs[i].exitcode
        self.restarts[i] += 1
        log.warning("worker %d died (exit code %s); starting replacement #%d", i, code,
                    self.restarts[i])
        self._pipes[i].close()  # type: ignore[union-attr]
        self._start(i)
        seed = stream_seed(self._seeds[i], self.restarts[i])
        self._pipes[i].send(("reset", {"seed": seed}))  # type: ignore[union-attr]
        return self._pipes[i].recv()  # type: ignore[union-attr]

    def _reset_envs(self, kwargs: list[dict[str, Any]]) -> list[tuple[Any, dict[str, Any]]]:
        for pipe, kw in zip(self._pipes, kwargs, strict=True):
            pipe.send(("reset", kw))  # type: ignore[union-attr]
        results = []
        for i, pipe in enumerate(self._pipes):
            try:
                results.append(pipe.recv())  # type: ignore[union-attr]
            except (EOFError, ConnectionResetError):
                results.append(self._replace(i))
        return results

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray,
                                          dict[str, Any]]:
        unbatched = list(gym.vector.utils.iterate(self.action_space, actions))
        for pipe, action in zip(self._pipes, unbatched, strict=True):
            pipe.send(("step", action))  # type: ignore[union-attr]
        results = []
        for i, pipe in enumerate(self._pipes):
            try:
                results.append(pipe.recv())  # type: ignore[union-attr]
            except (EOFError, ConnectionResetError):
                results.append(lost_episode(*self._replace(i), f"worker {i} died; replaced"))
        return self._gather_steps(results)

    def close_extras(self, **kwargs: Any) -> None:
        for pipe, proc in zip(self._pipes, self._procs, strict=True):
            with contextlib.suppress(BrokenPipeError, OSError):  # already gone
                pipe.send(("close", None))  # type: ignore[union-attr]
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
