"""Vector of environments in worker processes (one or several envs each) that survives
crashing FMUs.

A native FMU that aborts takes its whole process down. Gymnasium's ``AsyncVectorEnv``
then fails for good; ``ProcessVectorEnv`` instead starts a fresh worker for the envs of
the lost one, logs it, and reports each of their interrupted episodes as truncated with
``info["failure"] = "worker_crash"``, so a long training or evaluation run continues. A
worker lost during a reset is replaced and asked for the same resets once more (the same
episodes, or a resumed run's replays) before its envs go on from new seed streams.

With ``recovery`` set (``agent.replay.ReplayRecorder`` sets it), a worker lost during a
step is not cut: its replacement resets each of its envs with ``recovery(i)``, the reset
arguments that replay env ``i``'s episode from its seed up to the lost step, and runs the
step again, so the run goes on as if nothing had happened (the twin is deterministic given
the seed and the actions). If the replacement is lost too (an episode that kills its
worker every time) or a replay does not reproduce, the episodes are cut as above.

Semantics follow Gymnasium 1.x with ``AutoresetMode.SAME_STEP``: when a sub-environment's
episode ends, ``step`` already returns the first observation of its next episode, and the
last observation and info are in ``infos["final_obs"]`` / ``infos["final_info"]`` (with
the usual ``_key`` masks).
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import os
import pickle
import signal
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array

log = logging.getLogger(__name__)
#: What a round trip to a worker process that died raises.
LOST = (EOFError, ConnectionResetError, BrokenPipeError)
EnvFactory = Callable[[], gym.Env[Any, Any]]
StepResult = tuple[Any, Any, bool, bool, dict[str, Any]]
#: Seeds of replacement workers are offset so they never replay the crashed episode.
RESTART_SEED_STRIDE = 1_000_003


def step_autoreset(env: gym.Env[Any, Any], action: Any) -> StepResult:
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


def replay_and_redo(call: Callable[[str, Any], Any], group: Sequence[int],
                    recovery: Callable[[int], Any], actions: list[Any]) -> list[Any] | None:
    """On a replacement worker: reset ``group``'s envs to their episodes' replays
    (``recovery``), then redo the step with ``actions``; None if a replay did not reproduce.
    ``call(command, payload)`` is the backend's round trip; losing the worker again raises
    whatever it raises."""
    replayed = call("reset", [recovery(i) for i in group])
    if any("replay_error" in info for _, info in replayed):
        log.warning("envs %s: the replay did not reproduce; their episodes are cut", group)
        return None
    return call("step", actions)  # type: ignore[no-any-return]


def stream_seed(seed: int | None, restarts: int) -> int | None:
    """Reset seed of a replacement worker: offset, so it never replays the crashed episode."""
    return None if seed is None else seed + RESTART_SEED_STRIDE * restarts


def parse_reset_seeds(seed: int | Sequence[int | None] | None, num_envs: int
                      ) -> list[int | None]:
    """One int (env ``i`` gets ``seed + i``), one seed per env, or None."""
    if isinstance(seed, Sequence):
        return list(seed)
    return [None if seed is None else seed + i for i in range(num_envs)]


def worker_groups(num_envs: int, envs_per_worker: int) -> list[list[int]]:
    """The envs of each worker: consecutive runs of ``envs_per_worker`` indices (the last
    may be shorter); ``ValueError`` for a count below 1."""
    if isinstance(envs_per_worker, bool) or not isinstance(envs_per_worker, int) \
            or envs_per_worker < 1:
        raise ValueError(f"envs_per_worker = {envs_per_worker!r}: expected an integer >= 1")
    return [list(range(k, min(k + envs_per_worker, num_envs)))
            for k in range(0, num_envs, envs_per_worker)]


class EnvFailure:
    """An env's exception in a worker, on its way to the learner (:func:`raised`)."""

    def __init__(self, error: BaseException) -> None:
        self.error = error

    @classmethod
    def of(cls, exc: BaseException) -> EnvFailure:
        try:  # the exception itself where it pickles, else its type and message
            pickle.dumps(exc)
        except Exception:
            exc = RuntimeError(f"{type(exc).__name__}: {exc}")
        return cls(exc)


def raised(result: Any) -> Any:
    """A worker's answer, or its env's exception raised here."""
    if isinstance(result, EnvFailure):
        raise result.error
    return result


class EnvGroup:
    """The envs of one worker (a process or a Ray actor), stepped one after the other on
    the learner's commands; several envs per worker share its IPC round trip and keep the
    number of busy processes at the number of cores."""

    def __init__(self, factories: Sequence[EnvFactory]) -> None:
        self.envs: list[gym.Env[Any, Any]] = []
        try:
            for factory in factories:
                self.envs.append(factory())
        except BaseException:
            self.close()  # the envs built so far (their FMU folders)
            raise

    def answer(self, conn: Connection) -> None:
        """Answer ``(command, data)`` messages on ``conn`` until ``close``. An env's
        exception is sent back as an :class:`EnvFailure`, which the learner raises (a
        scenario whose next pose the plant refuses is an error, not a lost worker to
        replace), and ends the loop."""
        while True:
            command, data = conn.recv()
            if command == "close":
                break
            try:
                result = getattr(self, command)(data)
            except Exception as exc:
                conn.send(EnvFailure.of(exc))
                break
            conn.send(result)

    def spaces(self, _: Any = None) -> tuple[gym.Space[Any], gym.Space[Any]]:
        return self.envs[0].observation_space, self.envs[0].action_space

    def pid(self, _: Any = None) -> int:
        return os.getpid()

    def reset(self, kwargs: Sequence[dict[str, Any]]) -> list[tuple[Any, dict[str, Any]]]:
        return [env.reset(**kw) for env, kw in zip(self.envs, kwargs, strict=True)]

    def step(self, actions: Sequence[Any]) -> list[StepResult]:
        return [step_autoreset(env, a) for env, a in zip(self.envs, actions, strict=True)]

    def close(self) -> None:
        for env in self.envs:
            env.close()
        self.envs.clear()


def _stop(signum: int, frame: object) -> None:
    raise SystemExit(128 + signum)


def exit_on_sigterm() -> None:
    """In a worker process: SIGTERM (the parent's terminate, or a stop sent to the whole
    process group by a scheduler) raises ``SystemExit``, so the worker's clean-up (finally
    blocks, exit handlers) closes its envs and removes their FMU extraction folders; the
    default action left them behind."""
    signal.signal(signal.SIGTERM, _stop)


def _worker(pipe: Connection, factories: Sequence[EnvFactory]) -> None:
    # Ctrl-C goes to the whole process group: the parent handles it and closes the workers,
    # so a worker ignores it rather than dying mid-step with a traceback of its own.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    exit_on_sigterm()  # through the finally below, which closes the envs
    try:
        group = EnvGroup(factories)
    except Exception as exc:  # the learner raises it at its first call (not a lost worker)
        pipe.send(EnvFailure.of(exc))
        pipe.close()
        return
    try:
        group.answer(pipe)
    finally:
        group.close()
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

    groups: list[list[int]]
    """The env indices of each worker, in worker order."""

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

    def _call(self, g: int, command: str, payload: Any) -> Any:
        """One round trip to the worker of group ``g`` (by the subclass)."""
        raise NotImplementedError

    def worker_pids(self) -> list[int]:
        """Process id of every worker (a Ray actor's on the node Ray chose)."""
        return [self._call(g, "pid", None) for g in range(len(self.groups))]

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
    """``num_envs`` environments from picklable factories, ``envs_per_worker`` per worker
    process (one process each by default). A lost worker cuts the episodes of all its envs.
    """

    def __init__(self, factories: Sequence[EnvFactory], context: str = "spawn",
                 envs_per_worker: int = 1) -> None:
        self._factories = list(factories)
        self.num_envs = len(self._factories)
        self.groups = worker_groups(self.num_envs, envs_per_worker)
        self._ctx = mp.get_context(context)
        self._procs: list[Any] = [None] * len(self.groups)
        self._pipes: list[Connection] = []
        self.restarts = [0] * self.num_envs
        self.recovery: Callable[[int], dict[str, Any]] | None = None
        for g in range(len(self.groups)):
            self._pipes.append(self._start(g))
        try:
            self._pipes[0].send(("spaces", None))
            self._set_spaces(*raised(self._pipes[0].recv()))
        except BaseException:  # an env that cannot be made: the other workers go too
            self.close_extras()
            raise

    def _start(self, g: int) -> Connection:
        """A worker process for group ``g``; returns its end of the pipe."""
        parent, child = self._ctx.Pipe()
        factories = [self._factories[i] for i in self.groups[g]]
        proc = self._ctx.Process(target=_worker, args=(child, factories), daemon=True)
        proc.start()
        child.close()
        self._procs[g] = proc
        return parent

    def _restart(self, g: int) -> None:
        """A new worker for group ``g`` in place of the one that died."""
        self._procs[g].join(timeout=2)
        code = self._procs[g].exitcode
        group = self.groups[g]
        for i in group:
            self.restarts[i] += 1
        log.warning("worker of envs %s died (exit code %s); starting replacement #%d", group,
                    code, self.restarts[group[0]])
        self._pipes[g].close()
        self._pipes[g] = self._start(g)

    def _replace(self, g: int) -> list[tuple[Any, dict[str, Any]]]:
        """Start a new worker for group ``g`` after a crash and reset its envs, each from
        a new seed stream (never the lost episodes again)."""
        self._restart(g)
        return self._new_streams(g)

    def _call(self, g: int, command: str, payload: Any) -> Any:
        """One round trip to worker ``g``; a lost worker raises one of ``LOST``, an env's
        exception that exception."""
        self._pipes[g].send((command, payload))
        return raised(self._pipes[g].recv())

    def _new_streams(self, g: int) -> list[tuple[Any, dict[str, Any]]]:
        """Reset group ``g``'s envs, each from a new seed stream."""
        return self._call(g, "reset", [{"seed": stream_seed(self._seeds[i], self.restarts[i])}
                                       for i in self.groups[g]])  # type: ignore[no-any-return]

    def _reset_again(self, g: int, kwargs: list[dict[str, Any]]
                     ) -> list[tuple[Any, dict[str, Any]]]:
        """A worker lost during a reset: the same resets once more on a replacement (the
        same episodes, or a resume's replays), then new seed streams if it dies again."""
        self._restart(g)
        try:
            return self._call(g, "reset", kwargs)  # type: ignore[no-any-return]
        except LOST:
            return self._replace(g)

    def _broadcast(self, command: str, payloads: Sequence[Any],
                   lost: Callable[[int], list[Any]]) -> list[Any]:
        """Per-env results of ``command``, sent to every worker before any is waited for;
        ``lost(g)`` stands in for the results of a worker that died."""
        for pipe, payload in zip(self._pipes, payloads, strict=True):
            with contextlib.suppress(BrokenPipeError, OSError):  # it died: recv says so
                pipe.send((command, payload))
        results: list[Any] = [None] * self.num_envs
        for g, group in enumerate(self.groups):
            try:
                out = self._pipes[g].recv()
            except (EOFError, ConnectionResetError):
                out = lost(g)
            out = raised(out)
            for i, result in zip(group, out, strict=True):
                results[i] = result
        return results

    def _reset_envs(self, kwargs: list[dict[str, Any]]) -> list[tuple[Any, dict[str, Any]]]:
        per_worker = [[kwargs[i] for i in group] for group in self.groups]
        return self._broadcast("reset", per_worker,
                               lambda g: self._reset_again(g, per_worker[g]))

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray,
                                          dict[str, Any]]:
        unbatched = list(gym.vector.utils.iterate(self.action_space, actions))
        per_worker = [[unbatched[i] for i in group] for group in self.groups]
        return self._gather_steps(self._broadcast(
            "step", per_worker, lambda g: self._recover_step(g, per_worker[g])))

    def _recover_step(self, g: int, actions: list[Any]) -> list[StepResult]:
        """A worker lost during a step: replay its envs' episodes on a replacement and redo
        the step (``recovery``); else cut the episodes."""
        self._restart(g)
        group = self.groups[g]
        message = f"worker of envs {group} died; replaced"
        if self.recovery is not None:
            try:
                redone = replay_and_redo(lambda command, payload: self._call(g, command, payload),
                                         group, self.recovery, actions)
                if redone is not None:
                    return redone
            except LOST:
                message = f"worker of envs {group} died again while replaying; replaced"
                self._restart(g)
        return [lost_episode(obs, info, message) for obs, info in self._new_streams(g)]

    def close_extras(self, **kwargs: Any) -> None:
        for pipe in self._pipes:  # every worker closes its envs at once
            with contextlib.suppress(BrokenPipeError, OSError):  # already gone
                pipe.send(("close", None))
        for proc, group in zip(self._procs, self.groups, strict=True):
            proc.join(timeout=5 * len(group))
            if proc.is_alive():
                proc.terminate()  # it cleans up on SIGTERM, unless stuck in native code
                proc.join(timeout=5)
            if proc.is_alive():
                proc.kill()
