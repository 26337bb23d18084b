"""train(ray_address=...): Ray actors as env workers give the process backend's run; a
lost actor is replaced and the run stays the same; nothing is left behind."""

from __future__ import annotations

import functools
import logging
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import tiny_env
import torch
from tiny_env import KillOnce, TinyPostureEnv

from agent.replay import ReplayRecorder, SeededEpisodes
from agent.train import WALL_CLOCK_COLUMNS, TrainResult, train
from twin.ray_vector import RayVectorEnv
from twin.vector import ProcessVectorEnv

ray = pytest.importorskip("ray", reason="Ray is the optional extra bolttwin[ray]")

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "default.yaml"
TINY = functools.partial(TinyPostureEnv, "tree", noise=0.05)
RUN: dict[str, Any] = dict(seed=1, num_envs=2, num_steps=64, eval_every=256, eval_episodes=2,
                           env_factory=TINY, prior_sizes=(400, 100, 5), progress=False)
STEPS = 384


class CrashAt(TinyPostureEnv):
    """obs[0] = steps in the episode; ends after ``horizon`` steps; its worker process
    aborts at step ``crash_at`` of every episode (as a native FMU that calls abort())."""

    def __init__(self, horizon: int, crash_at: int | None = None) -> None:
        super().__init__("shaft")
        self.horizon, self.crash_at, self.t = horizon, crash_at, 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.t = int((options or {}).get("replay_steps", 0))  # a replay of t steps
        return np.full(4, self.t, np.float32), {}

    def step(self, action: Any) -> Any:
        self.t += 1
        if self.t == self.crash_at:
            os.abort()
        return np.full(4, self.t, np.float32), 1.0, self.t >= self.horizon, False, {}


@pytest.fixture(scope="module", autouse=True)
def test_envs_by_value(local_ray: Any) -> None:
    # the workers unpickle the test envs by value (tests/ is not on their path)
    ray.cloudpickle.register_pickle_by_value(tiny_env)
    ray.cloudpickle.register_pickle_by_value(__import__(__name__))


@pytest.fixture
def worker_tmp(ray_worker_tmp: Path) -> Path:
    """The Ray workers' temp dir: FMU folders they leave behind can be counted there."""
    return ray_worker_tmp


def _kill(vec: RayVectorEnv, g: int) -> None:
    """``ray.kill`` actor ``g`` and wait until its process is gone (its connection reads
    EOF): ``ray.kill`` returns at once, and the process may answer a little longer."""
    ray.kill(vec.actors[g])
    assert vec._workers[g].conn.poll(30)


def _alive_actors() -> int:
    return sum(a["State"] != "DEAD" for a in ray._private.state.actors().values())


def _params(run_dir: Path) -> dict[str, torch.Tensor]:
    return torch.load(run_dir / "model.pt", weights_only=True)["model"]


def _same_run(a: TrainResult, b: TrainResult) -> None:
    pa, pb = _params(a.run_dir), _params(b.run_dir)
    assert pa.keys() == pb.keys()
    for key in pa:
        assert torch.equal(pa[key], pb[key]), key
    strip = [[{k: repr(v) for k, v in r.items() if k not in WALL_CLOCK_COLUMNS}
              for r in res.metrics] for res in (a, b)]  # repr: NaN == NaN
    assert len(strip[0]) == STEPS // 128 and strip[0] == strip[1]


@pytest.fixture(scope="module")
def process_run(tmp_path_factory: pytest.TempPathFactory) -> TrainResult:
    return train(SCENARIO, "mappo_paper", STEPS, run_dir=tmp_path_factory.mktemp("p") / "run",
                 **RUN)


def test_ray_workers_give_the_process_run(process_run: TrainResult, tmp_path: Path) -> None:
    result = train(SCENARIO, "mappo_paper", STEPS, run_dir=tmp_path / "run", ray_address="",
                   **RUN)
    assert result.global_step == STEPS and len(result.evals) == 3
    _same_run(process_run, result)
    assert _alive_actors() == 0


def test_several_envs_per_actor_give_the_same_run(process_run: TrainResult,
                                                  tmp_path: Path) -> None:
    result = train(SCENARIO, "mappo_paper", STEPS, run_dir=tmp_path / "run", ray_address="",
                   envs_per_worker=2, **RUN)
    _same_run(process_run, result)


def test_a_worker_lost_mid_rollout_is_replaced_and_the_run_is_unchanged(
        process_run: TrainResult, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    marker = tmp_path / "killed"
    kw = {**RUN, "env_factory": functools.partial(KillOnce, str(marker), 100)}
    with caplog.at_level(logging.WARNING, logger="twin.ray_vector"):
        result = train(SCENARIO, "mappo_paper", STEPS, run_dir=tmp_path / "run",
                       ray_address="", **kw)
    assert marker.exists()  # a worker was killed, in the middle of the second rollout
    lost = [r.getMessage() for r in caplog.records if "lost" in r.getMessage()]
    assert len(lost) == 1 and "replacement #1" in lost[0], lost
    _same_run(process_run, result)  # the episodes were replayed: the same run
    assert _alive_actors() == 0


def _factories() -> list[Any]:
    return [functools.partial(SeededEpisodes, TINY(), 7, i) for i in range(2)]


def test_ray_kill_mid_episode_replays_it_on_a_replacement_as_if_nothing_happened() -> None:
    # the reference: worker processes, nothing lost; then Ray actors, one killed at step 13
    actions = [{"path": np.array([k % 4, (k + 1) % 4]),
                "magnitude": np.full((2, 1), 0.1 * (k % 5) - 0.2, np.float32)}
               for k in range(30)]
    states = [{"stream": 7, "episode": 0, "seed": 123 + i, "actions": []} for i in range(2)]
    runs = []
    for vec in (ProcessVectorEnv(_factories()), RayVectorEnv(_factories())):
        envs = ReplayRecorder(vec)
        trace = [*envs.restore(states)[:1]]
        for k, action in enumerate(actions):
            if k == 13 and isinstance(vec, RayVectorEnv):
                _kill(vec, 1)
            trace += envs.step(action)[:4]
        runs.append((trace, list(vec.restarts)))
        envs.close()
    assert runs[0][1] == [0, 0] and runs[1][1] == [0, 1]
    assert "ray.kill" in vec.losses[0]  # Ray's reason, as logged
    assert any(t.any() for t in runs[0][0][4::4])  # episodes ended (time limit) on the way
    for a, b in zip(runs[0][0], runs[1][0], strict=True):
        np.testing.assert_array_equal(a, b)


def test_an_episode_that_kills_its_worker_is_cut_and_the_env_goes_on() -> None:
    # an episode that kills its worker on every replay: cut as worker_crash, new stream
    vec = RayVectorEnv([functools.partial(CrashAt, 3), functools.partial(CrashAt, 5, 2)])
    vec.recovery = lambda i: {"seed": 10 + i, "options": {"replay_steps": 1}}
    try:
        vec.reset(seed=10)
        vec.step(np.zeros((2, 2), np.float32))
        obs, _, term, trunc, infos = vec.step(np.zeros((2, 2), np.float32))
        assert vec.restarts == [0, 2] and trunc.tolist() == [False, True]
        assert infos["final_info"]["failure"][1] == "worker_crash"
        assert "lost again while replaying" in infos["final_info"]["error"][1]
        assert obs[1, 0] == 0.0
        obs, _, term, _, _ = vec.step(np.zeros((2, 2), np.float32))
        assert obs[:, 0].tolist() == [0.0, 1.0] and term.tolist() == [True, False]
    finally:
        vec.close()


def test_resumed_ray_runs_leave_no_actor_and_no_fmu_folder(tmp_path: Path,
                                                           worker_tmp: Path) -> None:
    # the FMU co-simulation in the workers, three chunks: a fresh run on worker processes,
    # resumed twice on Ray (a checkpoint does not depend on the backend)
    kw: dict[str, Any] = dict(seed=2, num_envs=2, num_steps=16, eval_every=10_000,
                              eval_episodes=0, progress=False)
    run_dir = tmp_path / "run"
    for chunk in range(3):
        result = train(SCENARIO, "ppo", 96, run_dir=run_dir, resume=chunk > 0,
                       stop_after=32 * (chunk + 1), ray_address="" if chunk else None, **kw)
        assert result.global_step == 32 * (chunk + 1)
        assert _alive_actors() == 0, chunk
        assert not list(worker_tmp.glob("bolttwin-fmu-*")), chunk


def test_an_actor_lost_before_a_reset_is_replaced_and_resets_the_same_episodes() -> None:
    vec = RayVectorEnv(_factories())
    try:
        _kill(vec, 0)
        obs, infos = vec.reset(seed=[3, 4])
        assert vec.restarts == [1, 0] and "ray.kill" in vec.losses[0]
        again, infos_again = vec.reset(seed=[3, 4])
        np.testing.assert_array_equal(obs, again)
        assert list(infos["episode_seed"]) == list(infos_again["episode_seed"])
    finally:
        vec.close()
    assert _alive_actors() == 0
