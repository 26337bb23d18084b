"""ProcessVectorEnv: same-step autoreset semantics, and crashed workers are replaced."""

from __future__ import annotations

import functools
import os
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from twin.vector import RESTART_SEED_STRIDE, ProcessVectorEnv, worker_groups


class CountingEnv(gym.Env[np.ndarray, np.ndarray]):
    """obs = [steps so far]; ends after ``horizon`` steps; aborts the process at
    ``crash_at`` (like a native FMU that calls abort())."""

    def __init__(self, horizon: int = 3, crash_at: int | None = None) -> None:
        self.observation_space = spaces.Box(0, 100, (1,), np.float32)
        self.action_space = spaces.Box(-1, 1, (1,), np.float32)
        self.horizon, self.crash_at, self.t = horizon, crash_at, 0

    def reset(self, *, seed=None, options=None):  # type: ignore[no-untyped-def]
        super().reset(seed=seed)
        options = options or {}
        marker = options.get("abort_once")
        if marker is not None and not os.path.exists(marker):
            open(marker, "w").close()  # the next reset with this marker goes through
            os.abort()
        if options.get("abort"):
            os.abort()
        if options.get("refuse"):  # an env's own error, e.g. a pose its plant refuses
            raise ValueError(f"pose {options['refuse']} refused")
        self.t = options.get("t", 0)  # a "replay" to step t
        info = {"seed": seed, **({"replay_error": "diverged"} if options.get("diverge") else {})}
        return np.array([self.t], np.float32), info

    def step(self, action):  # type: ignore[no-untyped-def]
        self.t += 1
        if self.crash_at is not None and self.t == self.crash_at:
            os.abort()
        return np.array([self.t], np.float32), 1.0, self.t >= self.horizon, False, {}


def refused_env() -> CountingEnv:
    raise ValueError("scenario refused")


@pytest.fixture()
def envs() -> ProcessVectorEnv:
    vec = ProcessVectorEnv([functools.partial(CountingEnv, 3),
                            functools.partial(CountingEnv, 5, crash_at=2)])
    yield vec
    vec.close()


def test_same_step_autoreset(envs: ProcessVectorEnv) -> None:
    obs, _ = envs.reset(seed=10)
    assert obs[:, 0].tolist() == [0.0, 0.0]
    envs.step(np.zeros((2, 1), np.float32))  # t = 1, 1
    trunc = envs.step(np.zeros((2, 1), np.float32))[3]  # t = 2: env 1 aborts
    envs.step(np.zeros((2, 1), np.float32))  # env 0 reaches its horizon at t = 3
    assert trunc.tolist() == [False, True]


def test_crashed_worker_is_replaced_and_the_run_continues(envs: ProcessVectorEnv) -> None:
    envs.reset(seed=10)
    envs.step(np.zeros((2, 1), np.float32))
    obs, _, term, trunc, infos = envs.step(np.zeros((2, 1), np.float32))
    assert envs.restarts == [0, 1]
    assert trunc.tolist() == [False, True] and not term.any()
    assert infos["_final_info"].tolist() == [False, True]
    assert infos["final_info"]["failure"][1] == "worker_crash"  # gymnasium: dict of arrays
    assert obs[1, 0] == 0.0  # the replacement started a fresh episode
    obs, _, term, _, infos = envs.step(np.zeros((2, 1), np.float32))
    assert obs[:, 0].tolist() == [0.0, 1.0]  # env 0 ended (t=3) and auto-reset; env 1 goes on
    assert term.tolist() == [True, False]
    assert infos["final_obs"][0][0] == 3.0


def test_worker_groups_split_the_envs_and_refuse_a_bad_count() -> None:
    assert worker_groups(5, 2) == [[0, 1], [2, 3], [4]]
    assert worker_groups(2, 4) == [[0, 1]]
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="envs_per_worker"):
            worker_groups(4, bad)  # type: ignore[arg-type]


def test_envs_sharing_a_worker_step_as_on_their_own_and_a_crash_cuts_the_group() -> None:
    factories = [functools.partial(CountingEnv, 3), functools.partial(CountingEnv, 5, crash_at=2),
                 functools.partial(CountingEnv, 4)]
    vec = ProcessVectorEnv(factories, envs_per_worker=2)  # workers of envs [0, 1] and [2]
    try:
        assert vec.groups == [[0, 1], [2]] and len({p.pid for p in vec._procs}) == 2
        obs, infos = vec.reset(seed=10)
        assert obs[:, 0].tolist() == [0.0, 0.0, 0.0]
        assert infos["seed"].tolist() == [10, 11, 12]  # per-env seeds, as one env per worker
        vec.step(np.zeros((3, 1), np.float32))
        obs, _, term, trunc, infos = vec.step(np.zeros((3, 1), np.float32))  # env 1 aborts
        assert vec.restarts == [1, 1, 0]  # its worker held env 0 too
        assert trunc.tolist() == [True, True, False] and not term.any()
        assert list(infos["final_info"]["failure"][:2]) == ["worker_crash"] * 2
        assert obs[:, 0].tolist() == [0.0, 0.0, 2.0]  # the other worker goes on
        assert infos["seed"][:2].tolist() == [10 + RESTART_SEED_STRIDE, 11 + RESTART_SEED_STRIDE]
        obs, *_ = vec.step(np.zeros((3, 1), np.float32))
        assert obs[:, 0].tolist() == [1.0, 1.0, 3.0]
    finally:
        vec.close()


def test_a_worker_lost_in_a_reset_gets_the_same_resets_again(tmp_path: Path) -> None:
    """The replacement repeats the lost resets (a resumed run's replays are reset options),
    and only a second loss moves the envs to new seed streams."""
    vec = ProcessVectorEnv([functools.partial(CountingEnv, 3)] * 3, envs_per_worker=2)
    try:
        marker = str(tmp_path / "aborted")
        obs, infos = vec.reset(seed=10, options=[None, {"abort_once": marker}, None])
        assert vec.restarts == [1, 1, 0] and os.path.exists(marker)
        assert infos["seed"].tolist() == [10, 11, 12]  # the same episodes, not new streams
        assert obs[:, 0].tolist() == [0.0, 0.0, 0.0]
    finally:
        vec.close()


def test_an_envs_exception_is_raised_here_not_taken_for_a_lost_worker() -> None:
    """A worker crash is replaced; an env's exception (a scenario whose next pose the plant
    refuses) is the same error in the learner, once, and the worker is not replaced."""
    vec = ProcessVectorEnv([functools.partial(CountingEnv, 3)] * 3, envs_per_worker=2)
    try:
        with pytest.raises(ValueError, match=r"^pose 7 refused$"):
            vec.reset(seed=10, options=[None, {"refuse": 7}, None])
        assert vec.restarts == [0, 0, 0]
    finally:
        vec.close()
    with pytest.raises(ValueError, match=r"^scenario refused$"):  # the env is not made
        ProcessVectorEnv([refused_env])


def test_a_worker_stopped_by_sigterm_removes_its_fmu_folders(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A stop sent to the whole process group (systemd, Slurm, kill -TERM -PGID) reaches
    the workers too: each closes its envs first, so no FMU extraction folder stays."""
    import signal
    import time

    from twin.env import BoltPostureEnv

    monkeypatch.setenv("TMPDIR", str(tmp_path))  # the workers' temp dir
    vec = ProcessVectorEnv([BoltPostureEnv] * 2, envs_per_worker=2)
    try:
        vec.reset(seed=0)
        pid = vec.worker_pids()[0]
        assert len(list(tmp_path.glob(f"bolttwin-fmu-{pid}-*"))) == 4  # 2 envs x 2 FMUs
        os.kill(pid, signal.SIGTERM)
        vec._procs[0].join(timeout=30)
        assert vec._procs[0].exitcode == 128 + signal.SIGTERM
        deadline = time.monotonic() + 10
        while list(tmp_path.glob("bolttwin-fmu-*")) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert list(tmp_path.glob("bolttwin-fmu-*")) == []
    finally:
        vec.close()


@pytest.mark.parametrize(("recovery", "cut", "restarts"), [
    ({"seed": 11, "options": {"t": 2}}, False, 1),  # replayed (past its abort), step redone
    ({"seed": 11, "options": {"diverge": True}}, True, 1),  # the replay did not reproduce
    ({"seed": 11, "options": {"abort": True}}, True, 2),  # lost again while replaying
])
def test_a_worker_lost_in_a_step_replays_with_recovery_or_cuts(
        recovery: dict, cut: bool, restarts: int) -> None:  # type: ignore[type-arg]
    vec = ProcessVectorEnv([functools.partial(CountingEnv, 3),
                            functools.partial(CountingEnv, 5, crash_at=2)])
    try:
        vec.recovery = lambda i: recovery
        vec.reset(seed=10)
        vec.step(np.zeros((2, 1), np.float32))
        obs, _, _, trunc, infos = vec.step(np.zeros((2, 1), np.float32))  # env 1 aborts
        assert vec.restarts == [0, restarts] and trunc.tolist() == [False, cut]
        if cut:
            assert infos["final_info"]["failure"][1] == "worker_crash"
            assert infos["seed"][1] == 11 + restarts * RESTART_SEED_STRIDE  # a new stream
            assert obs[1, 0] == 0.0
        else:  # the replacement's "replay" went to t = 2 and it ran the lost step (t = 3)
            assert obs[:, 0].tolist() == [2.0, 3.0] and "final_info" not in infos
    finally:
        vec.close()
