"""Vector of environments whose workers are Ray actors, on a local Ray or a cluster.

``RayVectorEnv`` has the interface and semantics of ``twin.vector.ProcessVectorEnv``
(Gymnasium 1.x, ``AutoresetMode.SAME_STEP``, per-env reset seeds and options): the learner
stays in this process and only the env workers move, ``envs_per_actor`` envs per actor.
Each actor asks for one CPU, or its share of the cluster's CPUs if the cluster has fewer
CPUs than actors (so actors never wait for resources), scheduled ``SPREAD`` over nodes.
Ray starts, places and watches the actors; the env steps go over a direct connection
(``multiprocessing.connection`` over TCP, authenticated with a random key) to each actor,
because an actor method call costs several times an env step's IPC on a loaded machine.

A lost actor (``ray.kill``, its process or node died) is replaced and logged with Ray's
reason. What happens to the interrupted episodes of its envs:

* With ``recovery`` set (``agent.replay.ReplayRecorder`` sets it): the replacement resets
  every env of the actor with ``recovery(i)``, the reset arguments that replay env ``i``'s
  current episode from its seed up to the step that was lost (``SeededEpisodes``' replay
  option), then runs that step again. The twin is deterministic given the seed and the
  actions, so the run goes on **identically**: observations, rewards, episode seeds,
  learning curve and weights equal those of a run without the loss. Not identical: the
  wall-clock columns, ``restarts`` and the log.
* If the replacement is lost as well (an episode that kills its worker, e.g. an FMU that
  aborts the process, would do so on every replay), or the replay does not reproduce, or
  ``recovery`` is None: as ``ProcessVectorEnv`` does, the episode is reported truncated
  with ``info["final_info"]["failure"] = "worker_crash"`` and the env continues from a new
  seed stream (``stream_seed``); from there on the run differs from one without the loss.
  With several envs per actor, every env of that actor is cut this way.

A loss during ``reset`` repeats the same reset once on a replacement (the same episodes),
then falls back to the new stream.

Ray is optional (``bolttwin[ray]``); ``connect_ray`` starts or joins it with clear errors.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import os
import secrets
import socket
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Client, Connection, Listener
from typing import Any

import gymnasium as gym
import numpy as np

from twin.vector import (
    EnvFactory,
    EnvGroup,
    StepResult,
    WorkerVectorEnv,
    lost_episode,
    raised,
    replay_and_redo,
    stream_seed,
    worker_groups,
)

log = logging.getLogger(__name__)
#: Seconds to wait for a TCP connection to a cluster address before calling it unreachable.
PROBE_TIMEOUT_S = 5.0
#: Seconds the actors get to close their envs (and remove FMU folders) before ray.kill, and
#: Ray gets to say why an actor whose connection closed has died.
CLOSE_TIMEOUT_S = 30.0
#: Seconds between checks, while waiting for an actor's answer, that Ray still has it.
POLL_S = 1.0


class RayConnectError(ValueError):
    """Ray is not installed, or the cluster address cannot be reached."""


def import_ray() -> Any:
    """The ``ray`` module, or ``RayConnectError`` saying how to install it."""
    try:
        import ray
    except ImportError as err:
        raise RayConnectError(f"--ray: Ray is not installed ({err}); expected the optional "
                              "extra: pip install 'bolttwin[ray]' (or pip install "
                              "'ray[default]')") from None
    return ray


def _host_port(address: str) -> tuple[str, int] | None:
    """``(host, port)`` of ``HOST:PORT`` or ``ray://HOST:PORT``; None for ``auto`` etc."""
    rest = address.removeprefix("ray://")
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit():
        return None
    return host.strip("[]"), int(port)


def check_ray_address(address: str | None) -> None:
    """``RayConnectError`` if Ray is missing or ``address`` (None: a local Ray) is a
    ``HOST:PORT`` that accepts no connection; cheap, for checks before any work starts.
    ``ray.init`` would retry an unreachable address for minutes."""
    import_ray()
    if not address:
        return
    target = _host_port(address)
    if target is None:
        return
    try:
        socket.create_connection(target, timeout=PROBE_TIMEOUT_S).close()
    except OSError as err:
        raise RayConnectError(f"--ray {address}: cannot reach the Ray cluster "
                              f"({err.strerror or err}); expected the address of a running "
                              "head node (ray start --head), such as HOST:6379, "
                              "ray://HOST:10001 or auto") from None


def connect_ray(address: str | None, num_cpus: int | None = None) -> bool:
    """Join the Ray at ``address`` (``HOST:PORT``, ``ray://HOST:PORT``, ``auto``), or start a
    local one with ``num_cpus`` CPUs; a Ray already initialised in this process is used as
    it is. True if this call started or joined Ray (then the caller shuts it down)."""
    ray = import_ray()
    if ray.is_initialized():
        return False
    check_ray_address(address)
    kwargs: dict[str, Any] = ({"address": address} if address
                              else {"num_cpus": num_cpus, "include_dashboard": False})
    with _stderr_held() as held:
        try:
            ray.init(log_to_driver=False, **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as err:
            held["drop"] = True  # the one-line error below says it all
            raise RayConnectError(f"--ray {address or ''}: cannot start or reach Ray ({err}); "
                                  "expected a cluster address such as auto, HOST:6379 or "
                                  "ray://HOST:10001, or none for a local Ray") from None
    return True


@contextlib.contextmanager
def _stderr_held() -> Iterator[dict[str, bool]]:
    """Hold what is written to file descriptor 2 while Ray starts: Ray's C++ core logs a
    warning a second while it retries an address, and on failure only our one-line error
    should reach the user. Unless ``held["drop"]`` is set, the held output is written out
    afterwards (Ray's start-up messages on success)."""
    held = {"drop": False}
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield held
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            if not held["drop"]:
                tmp.seek(0)
                text = tmp.read()
                if text:
                    os.write(2, text)


def disconnect_ray(started: bool) -> None:
    """Shut down Ray if ``connect_ray`` started or joined it."""
    if started:
        import_ray().shutdown()


class _EnvActor(EnvGroup):
    """Holds a few envs in one Ray worker process (made a Ray actor by ``RayVectorEnv``) and
    serves them over a direct connection: an actor method call costs milliseconds on a
    loaded machine, a message on an open socket a tenth of that."""

    def __init__(self, factories: Sequence[EnvFactory], authkey: bytes) -> None:
        import ray

        super().__init__(factories)
        self._listener = Listener((ray.util.get_node_ip_address(), 0), authkey=authkey)

    def address(self) -> Any:
        return self._listener.address

    def serve(self) -> None:
        """Answer the learner's commands until ``close`` (an env's exception ends it, and
        reaches the learner as the answer, :class:`twin.vector.EnvFailure`)."""
        conn = self._listener.accept()
        try:
            self.answer(conn)
        finally:
            conn.close()
            self._listener.close()
            self.close()

    def close(self) -> None:
        """Close the envs and delete their FMU extractions now: ``ray.kill`` follows, and a
        killed process runs no exit handlers (which is where a closed FMU's folder goes)."""
        super().close()
        gc.collect()  # the FMU objects' finalizers remove their extraction folders
        from twin.fmu import sweep_stale_extractions

        sweep_stale_extractions()  # and those of actors killed earlier on this node


@dataclass
class _Worker:
    actor: Any
    conn: Connection
    serving: Any
    """The actor's ``serve`` task: it fails with Ray's reason when the actor dies."""


class _Lost(Exception):
    """An actor died; ``reason`` is Ray's last line about it."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def _reason(err: Exception) -> str:
    """Ray's reason for an actor's death: its last line, without the troubleshooting list."""
    reason = str(err).strip().splitlines()[-1].split(" Some common causes")[0]
    return reason if len(reason) <= 200 else reason[:197] + "..."


class RayVectorEnv(WorkerVectorEnv):
    """``num_envs`` environments from picklable factories, ``envs_per_actor`` per Ray actor.

    Ray must be initialised (``connect_ray``); the learner must reach the nodes' addresses
    (each actor listens on a free port of its node). ``recovery(i)``: reset keyword
    arguments that bring env ``i`` back to its state before the current step (see the
    module docstring).
    """

    def __init__(self, factories: Sequence[EnvFactory], envs_per_actor: int = 1) -> None:
        self._ray = import_ray()
        self._factories = list(factories)
        self.num_envs = len(self._factories)
        self.groups = worker_groups(self.num_envs, envs_per_actor)
        cpus = self._ray.cluster_resources().get("CPU", 1.0)
        self._actor_cls = self._ray.remote(
            num_cpus=min(1.0, cpus / len(self.groups)), max_restarts=0,
            scheduling_strategy="SPREAD")(_EnvActor)
        self._authkey = secrets.token_bytes(16)
        self._workers = self._start(range(len(self.groups)))
        self.restarts = [0] * self.num_envs
        self.losses: list[str] = []
        self.recovery: Callable[[int], dict[str, Any]] | None = None
        self._set_spaces(*self._call(0, "spaces", None))

    # ---------------------------------------------------------------- actors
    def _start(self, groups: Sequence[int]) -> list[_Worker]:
        """Actors for ``groups``, all started before the first is waited for."""
        actors = [self._actor_cls.remote([self._factories[i] for i in self.groups[g]],
                                         self._authkey) for g in groups]
        addresses = self._ray.get([a.address.remote() for a in actors])
        servings = [a.serve.remote() for a in actors]
        return [_Worker(a, Client(address, authkey=self._authkey), serving)
                for a, address, serving in zip(actors, addresses, servings, strict=True)]

    def _send(self, g: int, command: str, data: Any) -> None:
        try:
            self._workers[g].conn.send((command, data))
        except OSError:
            raise _Lost(self._death_reason(g)) from None

    def _recv(self, g: int) -> Any:
        worker = self._workers[g]
        try:
            while not worker.conn.poll(POLL_S):
                if self._ray.wait([worker.serving], timeout=0)[0]:  # a node gone silently
                    raise EOFError
            out = worker.conn.recv()
        except (EOFError, OSError):
            raise _Lost(self._death_reason(g)) from None
        return raised(out)  # an env's exception is raised (a bug or a bad scenario, not a loss)

    def _call(self, g: int, command: str, data: Any) -> Any:
        self._send(g, command, data)
        return self._recv(g)

    def _death_reason(self, g: int) -> str:
        """Ray's reason; an exception of the env itself is raised (a bug, not a loss)."""
        try:
            self._ray.get(self._workers[g].serving, timeout=CLOSE_TIMEOUT_S)
        except self._ray.exceptions.RayActorError as err:
            return _reason(err)
        except self._ray.exceptions.GetTimeoutError:
            return "its connection closed"
        return "its server stopped"

    def _replace(self, g: int, reason: str) -> None:
        for i in self.groups[g]:
            self.restarts[i] += 1
        self.losses.append(reason)
        log.warning("Ray env worker of envs %s lost (%s); starting replacement #%d",
                    self.groups[g], reason, self.restarts[self.groups[g][0]])
        self._end(self._workers[g])
        self._workers[g] = self._start([g])[0]

    def _end(self, worker: _Worker) -> None:
        worker.conn.close()
        with contextlib.suppress(Exception):  # it is gone already, or going
            self._ray.kill(worker.actor, no_restart=True)

    @property
    def actors(self) -> list[Any]:
        """The Ray actor handles, one per group of envs (``ray.kill`` one to test a loss)."""
        return [w.actor for w in self._workers]

    def _broadcast(self, command: str, payloads: Sequence[Any],
                   recover: Callable[[int, str], list[Any]]) -> list[Any]:
        """Per-env results of ``command`` sent to every actor at once; ``recover(g,
        reason)`` stands in for the results of a lost actor ``g``."""
        lost: dict[int, _Lost] = {}
        for g, payload in enumerate(payloads):
            try:
                self._send(g, command, payload)
            except _Lost as err:
                lost[g] = err
        results: list[Any] = [None] * self.num_envs
        for g, group in enumerate(self.groups):
            try:
                if g in lost:
                    raise lost[g]
                out = self._recv(g)
            except _Lost as err:
                out = recover(g, err.reason)
            for i, result in zip(group, out, strict=True):
                results[i] = result
        return results

    # ---------------------------------------------------------------- reset
    def _reset_envs(self, kwargs: list[dict[str, Any]]) -> list[tuple[Any, dict[str, Any]]]:
        per_actor = [[kwargs[i] for i in group] for group in self.groups]
        return self._broadcast("reset", per_actor,
                               lambda g, reason: self._reset_again(g, per_actor[g], reason))

    def _reset_again(self, g: int, kwargs: list[dict[str, Any]], reason: str
                     ) -> list[tuple[Any, dict[str, Any]]]:
        self._replace(g, reason)
        try:
            return self._call(g, "reset", kwargs)  # the same episodes
        except _Lost as lost:
            self._replace(g, lost.reason)
            return self._reset_new_streams(g)

    def _reset_new_streams(self, g: int) -> list[tuple[Any, dict[str, Any]]]:
        """Group ``g``'s envs from new seed streams (never the lost episodes again)."""
        kwargs = [{"seed": stream_seed(self._seeds[i], self.restarts[i])} for i in self.groups[g]]
        return self._call(g, "reset", kwargs)

    # ---------------------------------------------------------------- step
    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray,
                                          dict[str, Any]]:
        unbatched = list(gym.vector.utils.iterate(self.action_space, actions))
        per_actor = [[unbatched[i] for i in group] for group in self.groups]
        outs = self._broadcast("step", per_actor,
                               lambda g, reason: self._recover_step(g, per_actor[g], reason))
        return self._gather_steps(outs)

    def _recover_step(self, g: int, actions: list[Any], reason: str) -> list[StepResult]:
        """Replay the actor's episodes on a replacement and redo the step; else cut them."""
        self._replace(g, reason)
        if self.recovery is not None:
            try:
                redone = replay_and_redo(lambda command, payload: self._call(g, command, payload),
                                         self.groups[g], self.recovery, actions)
                if redone is not None:
                    return redone
            except _Lost as lost:
                reason = f"lost again while replaying: {lost.reason}"
                self._replace(g, reason)
        return [lost_episode(o, info, f"Ray worker of env {i} lost ({reason}); replaced")
                for i, (o, info) in zip(self.groups[g], self._reset_new_streams(g), strict=True)]

    # ---------------------------------------------------------------- close
    def close_extras(self, **kwargs: Any) -> None:
        """Close every env (its FMU folders go), then end the actors: none is left."""
        for worker in self._workers:
            with contextlib.suppress(OSError):  # a lost actor cannot close; it is killed
                worker.conn.send(("close", None))
        with contextlib.suppress(Exception):
            self._ray.wait([w.serving for w in self._workers], num_returns=len(self._workers),
                           timeout=CLOSE_TIMEOUT_S)
        for worker in self._workers:
            self._end(worker)
