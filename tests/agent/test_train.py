"""train(): files, checkpoints, evaluation seeds, and a resume equal to an uninterrupted run."""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import logging
import math
import pickle
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from tiny_env import KillOnce, TinyPostureEnv

from agent import cli
from agent.mappo import ALGORITHMS
from agent.policies import PolicyError, load_policy
from agent.replay import TRAIN_SEED_FLOOR, SeededEpisodes, encode_action, episode_seed
from agent.runfiles import read_metrics_csv
from agent.train import (
    EVAL_SEED_BASE,
    WALL_CLOCK_COLUMNS,
    TrainResult,
    default_envs_per_worker,
    is_best,
    load_checkpoint,
    make_twin_env,
    train,
)
from twin.scenario import default_scenario_path, load_scenario
from twin.vector import ProcessVectorEnv

SCENARIO = default_scenario_path()
TINY = functools.partial(TinyPostureEnv, "tree", noise=0.05)
#: 2 envs x 64 steps per update, 5 updates; small prior, 4 eval episodes every 256 steps.
TINY_RUN: dict[str, Any] = dict(seed=1, num_envs=2, num_steps=64, eval_every=256,
                                eval_episodes=4, env_factory=TINY, prior_sizes=(400, 100, 5),
                                progress=False, envs_per_worker=1)
TINY_STEPS = 640


def _strip(rows: list[dict[str, float]]) -> list[dict[str, float]]:
    """Rows without wall-clock columns, NaN replaced (NaN != NaN)."""
    return [{k: ("nan" if math.isnan(v) else v) for k, v in r.items()
             if k not in WALL_CLOCK_COLUMNS} for r in rows]


def _same_parameters(dir_a: Path, dir_b: Path) -> None:
    a = torch.load(dir_a / "model.pt", weights_only=True)["model"]
    b = torch.load(dir_b / "model.pt", weights_only=True)["model"]
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> TrainResult:
    run_dir = tmp_path_factory.mktemp("tiny") / "run"
    return train(SCENARIO, "mappo_paper", TINY_STEPS, run_dir=run_dir, **TINY_RUN)


# --------------------------------------------------------------------------- files
def test_short_training_writes_metrics_config_and_a_safe_checkpoint(
        tiny_run: TrainResult) -> None:
    run_dir = tiny_run.run_dir
    assert tiny_run.global_step == TINY_STEPS and tiny_run.finished
    with open(run_dir / "metrics.csv", newline="") as f:
        header = next(csv.reader(f))
    assert header[:2] == ["global_step", "wall_s"]
    assert all(c.split("/")[0] in ("rollout", "losses", "eval") for c in header[2:]), header
    for column in ("rollout/ep_return_mean", "rollout/success_rate", "losses/policy",
                   "losses/value", "eval/success_rate", "eval/mean_return", "eval/mean_steps",
                   "eval/final_tilt_deg", "eval/final_offset_mm", "rollout/prior_alpha"):
        assert column in header, column
    rows = read_metrics_csv(run_dir / "metrics.csv")
    assert [r["global_step"] for r in rows] == [128.0, 256.0, 384.0, 512.0, 640.0]
    assert _strip(rows) == _strip(tiny_run.metrics)  # the CSV holds exactly the result rows
    # evaluations at 0, then when a multiple of 256 is passed, and at the end
    assert [s for s, _ in tiny_run.eval_curve] == [0, 256, 512, 640]
    assert [r["global_step"] for r in rows if "eval/success_rate" in r] == [256, 512, 640]
    # the prior weight starts at the prior's accuracy and reaches 0 at half the steps
    alphas = [r["rollout/prior_alpha"] for r in rows]
    assert alphas[0] == pytest.approx(tiny_run.prior_report.val_accuracy)
    assert alphas[1] == pytest.approx(alphas[0] * (1 - 128 / 320))
    assert alphas[3:] == [0.0, 0.0]

    config = json.loads((run_dir / "config.json").read_text())
    assert re.fullmatch(r"[0-9a-f]{40}|unknown", config["git_revision"])
    assert config["git_revision"] != "unknown"  # the tests run inside the git checkout
    assert config["algo"]["name"] == "mappo_paper" and config["seed"] == 1
    assert config["scenario_contents"] == {str(SCENARIO.resolve()): SCENARIO.read_text()}
    assert config["algo"]["ppo"]["minibatch_size"] == 32  # 4 minibatches as 8 x 128 / 256

    data = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    assert data["global_step"] == TINY_STEPS and len(data["metrics"]) == 5
    assert _strip(data["evals"]) == _strip(tiny_run.evals)
    assert data["envs"]["obs"].shape == (2, 4)
    for i, state in enumerate(data["envs"]["replay"]):  # episode k of env i: seed (1, i, k)
        assert state["stream"] == 1 and state["episode"] >= 15  # episodes of <= 20 steps
        assert state["seed"] == episode_seed(1, i, state["episode"])
        assert len(state["actions"]) < 20  # the actions since that episode's reset
    assert (run_dir / "prior.pt").is_file() and (run_dir / "model.pt").is_file()


def test_episode_seeds_follow_seed_env_and_episode_and_avoid_eval_seeds() -> None:
    seeds = {episode_seed(s, i, k) for s in range(3) for i in range(4) for k in range(50)}
    assert len(seeds) == 600
    assert min(seeds) >= TRAIN_SEED_FLOOR > EVAL_SEED_BASE + 10**6
    assert max(seeds) < 2 * TRAIN_SEED_FLOOR  # fits an int64 in the checkpoint


def test_training_episodes_are_seeded_by_stream_env_and_count() -> None:
    env = SeededEpisodes(TinyPostureEnv("tree"), stream=7, index=2)
    _, info0 = env.reset()
    _, info1 = env.reset()
    assert (info0["episode_seed"], info1["episode_seed"]) == (episode_seed(7, 2, 0),
                                                              episode_seed(7, 2, 1))
    _, info = env.reset(seed=99)  # a replacement worker: a new stream, never a repeat
    assert (info["stream"], info["episode"]) == (99, 0)
    assert info["episode_seed"] == episode_seed(99, 2, 0)


def test_replay_reproduces_an_episode_and_reports_one_that_ends() -> None:
    env = SeededEpisodes(TinyPostureEnv("tree", noise=0.05), stream=0, index=0)
    obs, info = env.reset()
    seed = info["episode_seed"]
    actions = []
    for k in range(5):
        action = {"path": np.int64(k % 4), "magnitude": np.array([0.1 * k - 0.2], np.float32)}
        actions.append(encode_action(action))
        obs, *_ = env.step(action)
    other = SeededEpisodes(TinyPostureEnv("tree", noise=0.05), stream=0, index=0)
    replayed, info = other.reset(options={"replay": {"seed": seed, "actions": actions,
                                                     "stream": 0, "episode": 0}})
    assert np.array_equal(replayed, obs) and "replay_error" not in info
    assert other.reset()[1]["episode_seed"] == episode_seed(0, 0, 1)  # the sequence goes on
    short = SeededEpisodes(TinyPostureEnv("tree", max_steps=3), stream=0, index=0)
    _, info = short.reset(options={"replay": {"seed": seed, "actions": actions}})
    assert "ended at replayed action 3 of 5" in info["replay_error"]


def test_process_vector_env_takes_per_env_reset_options() -> None:
    envs = ProcessVectorEnv([functools.partial(TinyPostureEnv, "tree") for _ in range(2)])
    try:
        states = [[1.0, 2.0, 0.3, 0.4], [-1.0, 0.5, 0.0, -0.2]]
        obs, _ = envs.reset(seed=0, options=[{"state": s} for s in states])
        np.testing.assert_allclose(obs, states, rtol=1e-6)
        obs, _ = envs.reset(seed=0, options={"state": states[0]})  # broadcast, as before
        np.testing.assert_allclose(obs, [states[0], states[0]], rtol=1e-6)
        with pytest.raises(ValueError, match="got 1 per-env option dicts"):
            envs.reset(options=[{"state": states[0]}])
    finally:
        envs.close()


@pytest.mark.parametrize("envs_per_worker", [2, 3])  # one worker of both envs; K > envs
def test_envs_grouped_into_workers_give_the_same_run(tiny_run: TrainResult, tmp_path: Path,
                                                     envs_per_worker: int) -> None:
    result = train(SCENARIO, "mappo_paper", TINY_STEPS, run_dir=tmp_path / "run",
                   **{**TINY_RUN, "envs_per_worker": envs_per_worker})
    _same_parameters(tiny_run.run_dir, result.run_dir)
    assert _strip(result.metrics) == _strip(tiny_run.metrics)


def test_a_worker_process_lost_mid_rollout_replays_its_envs_and_the_run_is_unchanged(
        tiny_run: TrainResult, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """A worker holding both envs is killed in the second rollout: its replacement replays
    both episodes from their seeds and recorded actions and redoes the step."""
    marker = tmp_path / "killed"
    run = {**TINY_RUN, "envs_per_worker": 2,
           "env_factory": functools.partial(KillOnce, str(marker), 100)}
    with caplog.at_level(logging.WARNING, logger="twin.vector"):
        result = train(SCENARIO, "mappo_paper", TINY_STEPS, run_dir=tmp_path / "run", **run)
    assert marker.exists()
    died = [r.getMessage() for r in caplog.records if "died" in r.getMessage()]
    assert len(died) == 1 and "envs [0, 1]" in died[0], died
    _same_parameters(tiny_run.run_dir, result.run_dir)
    assert _strip(result.metrics) == _strip(tiny_run.metrics)


def test_default_envs_per_worker_spreads_the_envs_over_the_cpus(
        monkeypatch: pytest.MonkeyPatch) -> None:
    for cpus, envs, expected in ((2, 8, 4), (2, 3, 2), (2, 1, 1), (1, 8, 8), (16, 8, 1)):
        monkeypatch.setattr("os.sched_getaffinity", lambda _, n=cpus: set(range(n)))
        assert default_envs_per_worker(envs) == expected


def test_twin_envs_sharing_a_worker_play_as_in_their_own_workers() -> None:
    """Two bolt FMUs in one worker process do not interfere: the same seeds and actions
    give the observations of one env per worker, bit for bit."""
    factory = functools.partial(make_twin_env, [load_scenario(default_scenario_path())],
                                "tree", "fmu", 1, True)
    runs = []
    for per_worker in (1, 2):
        envs = ProcessVectorEnv([factory, factory], envs_per_worker=per_worker)
        try:
            obs, _ = envs.reset(seed=3)
            trace = [obs]
            for k in range(12):
                action = {"path": np.array([k % 4, (k + 1) % 4]),
                          "magnitude": np.full((2, 2), 0.3 * (-1) ** k, np.float32)}
                trace.append(envs.step(action)[0])
            runs.append(np.stack(trace))
        finally:
            envs.close()
    assert np.array_equal(runs[0], runs[1]) and not np.array_equal(runs[0][:, 0], runs[0][:, 1])


def test_the_env_workers_never_import_torch(monkeypatch: pytest.MonkeyPatch,
                                           tmp_path: Path) -> None:
    """The env factories train() hands its workers unpickle, build their env and reset it in
    a fresh interpreter, as in a spawned worker, without importing torch (the learner's
    alone: a worker then starts in under a second, not 2.5 s, and holds about 80 MB, not 268:
    bench/worker_start.py)."""
    import agent.train

    handed: list[Any] = []

    class Handed(Exception):
        pass

    def capture(factories: list[Any], *_: Any) -> Any:
        handed.extend(factories)
        raise Handed  # stop before any worker starts

    monkeypatch.setattr(agent.train, "_worker_envs", capture)
    with pytest.raises(Handed):
        train(SCENARIO, "mappo", 64, run_dir=tmp_path / "run", num_envs=2, num_steps=32,
              eval_episodes=0, progress=False, plant="inprocess")
    assert len(handed) == 2
    code = ("import pickle, sys; factories = pickle.loads(sys.stdin.buffer.read()); "
            "factories[0]().reset(seed=0); "
            "print(sorted(m for m in ('torch', 'agent.train') if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], input=pickle.dumps(handed),
                          capture_output=True)
    assert proc.returncode == 0, proc.stderr.decode()
    assert proc.stdout.decode().strip() == "[]"


class _PlantThatCannotStart(TinyPostureEnv):
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        raise RuntimeError("the plant cannot start")


def test_a_plant_that_cannot_start_fails_before_any_worker(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """train() resets its own env before it starts the workers: a broken plant (a stale
    compiled library, say) is one error there, not one per worker, and no run folder."""
    import agent.train

    def no_workers(*_: Any) -> Any:
        raise AssertionError("workers started")

    monkeypatch.setattr(agent.train, "_worker_envs", no_workers)
    run_dir = tmp_path / "run"
    with pytest.raises(RuntimeError, match="the plant cannot start"):
        train(SCENARIO, "mappo_paper", TINY_STEPS, run_dir=run_dir,
              **{**TINY_RUN, "env_factory": functools.partial(_PlantThatCannotStart, "tree")})
    assert not run_dir.exists()


# --------------------------------------------------------------------------- resume
def test_resume_gives_the_uninterrupted_result_on_the_tiny_env(
        tiny_run: TrainResult, tmp_path: Path) -> None:
    run_dir, logs = tmp_path / "run", ([], [])  # the lines for a log without a progress bar
    part = train(SCENARIO, "mappo_paper", TINY_STEPS, run_dir=run_dir, stop_after=320,
                 log=logs[0].append, **TINY_RUN)
    assert part.global_step == 384 and not part.finished
    resumed = train(SCENARIO, "mappo_paper", TINY_STEPS, run_dir=run_dir, resume=True,
                    log=logs[1].append, **TINY_RUN)
    assert resumed.global_step == TINY_STEPS
    assert logs[0][0] == f"mappo_paper: training 640 env steps in {run_dir}"
    assert logs[1][0] == f"mappo_paper: resuming {run_dir} at step 384 of 640"
    for log, steps in zip(logs, ([0, 256], [512, 640]), strict=True):  # one per evaluation
        assert [int(re.match(r"  step (\d+) of 640: held-out success", line)[1])
                for line in log[1:]] == steps
    assert [int(e["global_step"]) for e in resumed.evals] == [0, 256, 512, 640]
    assert "kept as best.pt" in logs[0][1]  # the first evaluation is the best so far
    again: list[str] = []
    train(SCENARIO, "mappo_paper", TINY_STEPS, run_dir=run_dir, resume=True, log=again.append,
          **TINY_RUN)
    assert again == [f"mappo_paper: {run_dir} has finished its 640 env steps: nothing to "
                     "train"]
    _same_parameters(tiny_run.run_dir, run_dir)
    assert _strip(resumed.metrics) == _strip(tiny_run.metrics)
    assert _strip(read_metrics_csv(run_dir / "metrics.csv")) == _strip(tiny_run.metrics)
    assert _strip(resumed.evals) == _strip(tiny_run.evals)


def test_a_finished_run_resumed_keeps_its_model_byte_for_byte(tmp_path: Path) -> None:
    """A second ``make run`` resumes the finished run; its model.pt (whose digest names the
    policy of a resumable evaluation) must not change, nor depend on the file's name."""
    run_dir, lines = tmp_path / "run", []
    train(SCENARIO, "ppo", 256, run_dir=run_dir, log=lines.append,
          **{**TINY_RUN, "eval_episodes": 0})
    assert lines[0] == f"ppo: training 256 env steps in {run_dir}"  # and, without evaluations,
    assert re.fullmatch(r"  step 256 of 256, \d+ env steps/s \(no evaluations: "  # progress
                        r"--eval-episodes 0\)", lines[1]) and len(lines) == 2
    first = (run_dir / "model.pt").read_bytes()
    again = train(SCENARIO, "ppo", 256, run_dir=run_dir, resume=True,
                  **{**TINY_RUN, "eval_episodes": 0})
    assert again.finished
    assert (run_dir / "model.pt").read_bytes() == first
    assert (run_dir / "checkpoint.pt").is_file()


def test_resume_gives_the_uninterrupted_result_on_the_twin(tmp_path: Path) -> None:
    # ~15 s: the in-process twin, 2 envs, 2 updates of 2 x 32 steps, MAPPO with its prior
    kw: dict[str, Any] = dict(seed=3, num_envs=2, num_steps=32, eval_every=64,
                              eval_episodes=2, plant="inprocess", prior_sizes=(400, 100, 5),
                              progress=False)
    whole = train(SCENARIO, "mappo_paper", 128, run_dir=tmp_path / "whole", **kw)
    train(SCENARIO, "mappo_paper", 128, run_dir=tmp_path / "part", stop_after=64, **kw)
    state = torch.load(tmp_path / "part" / "checkpoint.pt", weights_only=True)
    assert any(s["actions"] for s in state["envs"]["replay"])  # mid-episode: a real replay
    resumed = train(SCENARIO, "mappo_paper", 128, run_dir=tmp_path / "part", resume=True, **kw)
    _same_parameters(tmp_path / "whole", tmp_path / "part")
    assert len(whole.metrics) == 2 and _strip(resumed.metrics) == _strip(whole.metrics)
    assert whole.evals[-1]["eval/final_offset_mm"] >= 0.0  # true pose of the twin
    assert _strip(resumed.evals) == _strip(whole.evals)


# --------------------------------------------------------------------------- best.pt
def _ev(success: float, moves: float) -> dict[str, float]:
    return {"eval/success_rate": success, "eval/mean_steps": moves}


def test_the_best_evaluation_is_success_first_then_fewer_moves_and_ties_keep_the_first() -> None:
    assert is_best([_ev(0.5, 9.0)])  # the first evaluation (the warm start) is the best so far
    assert is_best([_ev(0.5, 9.0), _ev(0.75, 12.0)])  # more success beats fewer moves
    assert is_best([_ev(1.0, 6.0), _ev(1.0, 5.0)])
    assert not is_best([_ev(1.0, 5.0), _ev(1.0, 5.0)])  # a tie keeps the earlier one
    assert not is_best([_ev(1.0, 5.0), _ev(1.0, 4.0), _ev(0.95, 3.0)])
    assert not is_best([_ev(1.0, 4.0), _ev(1.0, 6.0), _ev(1.0, 5.0)])  # not the newest's best


#: Scripted evaluations at steps 0, 256, 512 and 640: the best is at 512 (as successful as
#: 256, fewer moves), the last one drifted.
SCRIPTED_EVALS = [(0.5, 9.0), (1.0, 6.0), (1.0, 5.0), (0.75, 4.0)]


def _scripted_evaluate(monkeypatch: pytest.MonkeyPatch, rows: list[tuple[float, float]]
                       ) -> None:
    """``agent.train.evaluate`` answers ``rows`` (success, moves) in turn."""
    calls = iter(rows)

    def scripted(ppo: Any, env: Any, episodes: int, seed_base: int = 0) -> dict[str, float]:
        success, moves = next(calls)
        return {"eval/success_rate": success, "eval/mean_return": -moves,
                "eval/mean_steps": moves, "eval/final_tilt_deg": 0.0,
                "eval/final_offset_mm": 0.0, "eval/false_accept_rate": 0.0,
                "eval/wall_s": 0.0, "eval/agent_s": 0.0}

    monkeypatch.setattr("agent.train.evaluate", scripted)


def _weights(path: Path) -> dict[str, torch.Tensor]:
    data = torch.load(path, weights_only=True)
    return data["ppo"]["model"] if "ppo" in data else data["model"]


def _same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_best_pt_is_the_policy_at_the_best_evaluation_and_survives_a_resume(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    _scripted_evaluate(monkeypatch, SCRIPTED_EVALS)
    result = train(SCENARIO, "mappo_paper", TINY_STEPS, run_dir=tmp_path / "run", **TINY_RUN)
    assert result.best_eval is not None and result.best_eval["global_step"] == 512
    best = torch.load(tmp_path / "run" / "best.pt", weights_only=True)
    assert best["global_step"] == 512
    # the weights are those the run had at step 512 (a run stopped there), not the final ones
    _scripted_evaluate(monkeypatch, SCRIPTED_EVALS)
    train(SCENARIO, "mappo_paper", TINY_STEPS, run_dir=tmp_path / "at512", stop_after=512,
          **TINY_RUN)
    assert _same(_weights(tmp_path / "at512" / "checkpoint.pt"), best["model"])
    assert not _same(_weights(tmp_path / "run" / "model.pt"), best["model"])
    # stopped at 384 (best so far: 256), resumed: best.pt moves on to 512 as without the stop
    _scripted_evaluate(monkeypatch, SCRIPTED_EVALS[:2])
    train(SCENARIO, "mappo_paper", TINY_STEPS, run_dir=tmp_path / "part", stop_after=320,
          **TINY_RUN)
    assert torch.load(tmp_path / "part" / "best.pt", weights_only=True)["global_step"] == 256
    _scripted_evaluate(monkeypatch, SCRIPTED_EVALS[2:])  # no second evaluation at step 0
    train(SCENARIO, "mappo_paper", TINY_STEPS, run_dir=tmp_path / "part", resume=True,
          **TINY_RUN)
    assert _same(_weights(tmp_path / "part" / "best.pt"), best["model"])
    # bolttwin evaluate --policy RUN/best.pt: that policy, under its own name
    policy = load_policy(str(tmp_path / "run" / "best.pt"))
    assert policy.name == "run-best" and policy.ppo.global_step == 512
    assert load_policy(str(tmp_path / "run")).ppo.global_step == TINY_STEPS


def test_best_pt_specs_that_cannot_load_are_one_error(tiny_run: TrainResult,
                                                      tmp_path: Path) -> None:
    assert (tiny_run.run_dir / "best.pt").is_file()
    with pytest.raises(PolicyError, match=r"checkpoint\.pt: is not a model file of a run"):
        load_policy(str(tiny_run.run_dir / "checkpoint.pt"))
    with pytest.raises(PolicyError, match=r"other\.pt: no such file; expected a run folder"):
        load_policy(str(tiny_run.run_dir / "other.pt"))
    for name, what in (("policy.onnx", "an ONNX actor"), ("loop.ssp", "a closed loop as SSP")):
        (tmp_path / name).write_bytes(b"")  # exported files: evaluate says what they are
        with pytest.raises(PolicyError, match=f"{name}': {what} .*, which evaluate does not "
                                              "play; expected the run folder"):
            load_policy(str(tmp_path / name))
    run_dir = tmp_path / "noeval"
    train(SCENARIO, "ppo", 128, run_dir=run_dir, **{**TINY_RUN, "eval_episodes": 0})
    assert not (run_dir / "best.pt").exists()  # no evaluation, no best
    with pytest.raises(PolicyError, match=r"no best\.pt .*--eval-episodes > 0"):
        load_policy(str(run_dir / "best.pt"))


# --------------------------------------------------------------------------- bad input
def test_a_corrupt_checkpoint_is_a_value_error_naming_the_file(
        tiny_run: TrainResult, tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    shutil.copytree(tiny_run.run_dir, run_dir)
    path = run_dir / "checkpoint.pt"
    path.write_bytes(path.read_bytes()[:1000])  # truncated, as by a full disk
    with pytest.raises(ValueError, match=re.escape(str(path)) + ".*not a readable torch file"):
        train(SCENARIO, "mappo_paper", TINY_STEPS, run_dir=run_dir, resume=True, **TINY_RUN)
    torch.save({"format": "something else"}, path)
    with pytest.raises(ValueError, match="not a training checkpoint"):
        load_checkpoint(path)
    model = run_dir / "model.pt"  # evaluate's message: one sentence of torch's, whole
    model.write_bytes(model.read_bytes()[:1000])
    with pytest.raises(PolicyError) as err:
        load_policy(str(run_dir))
    assert str(err.value) == (
        f"{run_dir}: cannot load the trained policy: trained model '{model}': not a readable "
        "torch file: cut short, or not written by torch (RuntimeError: PytorchStreamReader "
        "failed reading zip archive: failed finding central directory)")
    with pytest.raises(ValueError, match="no such file"):
        train(SCENARIO, "mappo_paper", TINY_STEPS, run_dir=tmp_path / "new", resume=True,
              **TINY_RUN)


def test_a_checkpoint_from_before_a_new_scenario_field_still_resumes(
        tiny_run: TrainResult, tmp_path: Path) -> None:
    # a checkpoint written before sensing.frames_averaged existed: its default keeps the run
    run_dir = tmp_path / "run"
    shutil.copytree(tiny_run.run_dir, run_dir)
    path = run_dir / "checkpoint.pt"
    data = torch.load(path, weights_only=True)
    for dump in data["scenario"]:
        del dump["sensing"]["frames_averaged"]
    torch.save(data, path)
    again = train(SCENARIO, "mappo_paper", TINY_STEPS, run_dir=run_dir, resume=True, **TINY_RUN)
    assert again.finished
    _same_parameters(tiny_run.run_dir, run_dir)
    data["scenario"][0]["sensing"]["vision_noise_mm"] = 0.2  # a real change is still refused
    torch.save(data, path)
    with pytest.raises(ValueError, match="changed since the checkpoint was written"):
        train(SCENARIO, "mappo_paper", TINY_STEPS, run_dir=run_dir, resume=True, **TINY_RUN)


def test_resume_refuses_other_settings_and_fresh_runs_refuse_a_used_folder(
        tiny_run: TrainResult) -> None:
    with pytest.raises(ValueError, match=r"checkpoint.pt.*seed = 1, this run asks for 2: "):
        train(SCENARIO, "mappo_paper", TINY_STEPS, run_dir=tiny_run.run_dir, resume=True,
              **{**TINY_RUN, "seed": 2})
    with pytest.raises(ValueError, match=r"seed = 1, this run asks for 2; eval_episodes = 4, "
                                         r"this run asks for 3: expected the same"):
        train(SCENARIO, "mappo_paper", TINY_STEPS, run_dir=tiny_run.run_dir, resume=True,
              **{**TINY_RUN, "seed": 2, "eval_episodes": 3})  # every one that differs
    # the fields that differ, not two whole configs
    with pytest.raises(ValueError, match=r"the algorithm differs \(name = 'mappo_paper', this "
                                         r"run asks for 'ppo_tree'; reward = 'adaptive', this "
                                         r"run asks for 'linear'\): expected the same to resume "
                                         r"\(a run with other settings needs another --run-dir"):
        train(SCENARIO, "ppo_tree", TINY_STEPS, run_dir=tiny_run.run_dir, resume=True,
              **TINY_RUN)
    with pytest.raises(ValueError, match=r"already holds checkpoint\.pt"):
        train(SCENARIO, "mappo_paper", TINY_STEPS, run_dir=tiny_run.run_dir, **TINY_RUN)


def test_a_replay_that_does_not_reproduce_is_refused(tiny_run: TrainResult,
                                                     tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    shutil.copytree(tiny_run.run_dir, run_dir)
    path = run_dir / "checkpoint.pt"
    data = torch.load(path, weights_only=True)
    data["envs"]["obs"][1, 0] += 0.5  # as if the twin had changed since
    torch.save(data, path)
    # the run is finished, but the replay and its check come before the training loop
    with pytest.raises(ValueError, match=r"other observations than stored \(envs \[1\]\)"):
        train(SCENARIO, "mappo_paper", TINY_STEPS, run_dir=run_dir, resume=True, **TINY_RUN)


def test_bad_arguments_name_the_argument() -> None:
    with pytest.raises(ValueError, match="total_steps = 0: expected an integer >= 1"):
        train(SCENARIO, "mappo_paper", 0, **TINY_RUN)
    with pytest.raises(ValueError, match="algorithm 'dqn'"):
        train(SCENARIO, "dqn", 100, **TINY_RUN)


# --------------------------------------------------------------------------- CLI
def test_cli_parses_train_and_reports_errors_in_one_line(
        capsys: pytest.CaptureFixture[str]) -> None:
    args = cli.build_parser().parse_args(
        ["train", "--scenario", "s.yaml", "--algo", "mappo", "--steps", "5000", "--envs", "4",
         "--resume", "--plant", "inprocess"])
    assert (args.steps, args.envs, args.resume, args.plant, args.seed) == (5000, 4, True,
                                                                           "inprocess", 0)
    assert args.envs_per_worker is None  # train spreads the envs over the CPUs
    assert cli.main(["train", "--scenario", str(SCENARIO), "--algo", "mappo",
                     "--steps", "-3"]) == 2
    assert capsys.readouterr().err.strip() == "error: --steps = -3: expected an integer >= 1"


def test_cli_ctrl_c_says_whether_there_is_anything_to_resume(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """Ctrl-C before the first update leaves no folder and says so (it used to promise a
    checkpoint); after one, the message names the folder that --resume continues."""
    import agent.train as training

    def interrupt(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    run_dir = tmp_path / "run"
    argv = ["train", "--scenario", str(SCENARIO), "--algo", "ppo", "--steps", "128",
            "--envs", "1", "--plant", "inprocess", "--eval-episodes", "0", "--no-progress",
            "--run-dir", str(run_dir)]
    with monkeypatch.context() as m:
        m.setattr(training, "_start_rollouts", interrupt)
        assert cli.main(argv) == 130
    assert capsys.readouterr().err.strip() == ("interrupted before the first update: nothing "
                                               "was kept to resume; rerun without --resume")
    assert not run_dir.exists()
    save = training._Run.save_checkpoint

    def save_then_interrupt(self: Any, *args: Any) -> None:
        save(self, *args)
        raise KeyboardInterrupt

    with monkeypatch.context() as m:
        m.setattr(training._Run, "save_checkpoint", save_then_interrupt)
        assert cli.main(argv) == 130
    assert capsys.readouterr().err.strip() == (f"interrupted; the checkpoint of the last "
                                               f"update is kept in {run_dir}: rerun with "
                                               "--resume to continue")
    assert cli.main([*argv, "--resume"]) == 0


def test_cli_ctrl_c_while_the_modules_load_is_one_line(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """The commands import their modules (numpy, Exudyn, pandas) before anything runs; a
    Ctrl-C there printed a bare traceback."""
    def interrupt() -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "build_parser", interrupt)
    assert cli.main(["demo"]) == 130
    assert capsys.readouterr().err == "\ninterrupted\n"

    def numpy_like() -> None:  # NumPy re-raises an interrupt in its import as ImportError
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise ImportError("numpy: the C extensions failed to import") from None

    monkeypatch.setattr(cli, "build_parser", numpy_like)
    assert cli.main(["demo"]) == 130
    assert capsys.readouterr().err == "\ninterrupted\n"

    def numpy_in_c() -> None:  # NumPy's C import code: an ImportError, the interrupt gone
        import os
        import signal
        import time

        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(5)
        except KeyboardInterrupt:
            pass
        raise ImportError("numpy: the C extensions failed to import")

    monkeypatch.setattr(cli, "build_parser", numpy_in_c)
    assert cli.main(["demo"]) == 130
    assert capsys.readouterr().err == "\ninterrupted\n"

    def broken() -> None:  # a real ImportError stays one
        raise ImportError("no module named exudyn")

    monkeypatch.setattr(cli, "build_parser", broken)
    with pytest.raises(ImportError, match="exudyn"):
        cli.main(["demo"])


def test_sigterm_ends_training_like_ctrl_c(tmp_path: Path) -> None:
    """A scheduler's SIGTERM: the interrupt message and exit 130, the workers closed and no
    FMU extraction folder left behind (SIGTERM used to kill the process where it stood)."""
    import os
    import signal
    import time

    temp, run_dir = tmp_path / "tmp", tmp_path / "run"
    temp.mkdir()
    proc = subprocess.Popen(
        [sys.executable, "-m", "agent.cli", "train", "--scenario", str(SCENARIO), "--algo",
         "ppo", "--steps", "100000", "--envs", "2", "--eval-episodes", "0", "--no-progress",
         "--run-dir", str(run_dir)], stderr=subprocess.PIPE, text=True,
        cwd=Path(__file__).resolve().parents[2], env={**os.environ, "TMPDIR": str(temp)})
    deadline = time.monotonic() + 120
    while not list(temp.glob("bolttwin-fmu-*")) and time.monotonic() < deadline:
        time.sleep(0.2)  # the plant is up: the FMUs are extracted
    time.sleep(2.0)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    # 130, or (-2) the death by SIGINT that CPython gives a `python -m` process when the
    # interrupt was raised inside a string exec (a dataclass being made, say), even though
    # it was caught; a shell reports 130 for both
    assert proc.returncode in (130, -signal.SIGINT), err
    assert "Traceback" not in err and err.strip().startswith("interrupted"), err
    assert list(temp.glob("bolttwin-fmu-*")) == []


def test_cli_module_is_light_and_knows_every_algorithm() -> None:
    code = "import sys, agent.cli; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"  # the hook does not slow down other sub-commands
    assert cli.ALGO_NAMES.split(", ") == list(ALGORITHMS)


def test_cli_rejects_an_unknown_algorithm(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["train", "--scenario", str(SCENARIO), "--algo", "dqn"]) == 2
    assert "algorithm 'dqn': expected one of ppo, ppo_tree" in capsys.readouterr().err


def test_summary_shows_the_learning_curve() -> None:
    evals = [{"global_step": float(s), "eval/success_rate": r, "eval/mean_return": -r,
              "eval/mean_steps": 10.0, "eval/final_tilt_deg": 0.1,
              "eval/final_offset_mm": 0.05} for s, r in ((0, 0.0), (10_000, 0.92),
                                                          (20_000, 1.0))]
    result = TrainResult(Path("runs/x"), "mappo", 0, 20_000, 20_000, [], evals, 100.0, 80.0,
                         5.0, 10.0, None)
    text = "\n".join(cli.summary_lines(result))
    assert "success >= 90%: at step 10000" in text and "success >= 95%: at step 20000" in text
    assert "training loop 100 s (200 env steps/s)" in text and "5.0% of it" in text
    assert "runs/x" in text
    assert "92%" in text
    assert "best evaluation: step 20000, 100% in 10.0 moves (kept as best.pt" in text
    assert "bolttwin evaluate --policy runs/x/best.pt" in text
    assert "(step 0: the policy before any update; with a model prior" in text
    later = dataclasses.replace(result, evals=evals[1:])  # no evaluation at step 0: no note
    assert "step 0:" not in "\n".join(cli.summary_lines(later))


def test_cli_ray_with_an_unreachable_address_is_one_error_and_leaves_no_folder(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("ray", reason="Ray is the optional extra bolttwin[ray]")
    parse = cli.build_parser().parse_args
    base = ["train", "--scenario", "s.yaml", "--algo", "ppo"]
    assert (parse(base).ray, parse([*base, "--ray"]).ray) == (None, "")  # processes, local Ray
    assert parse([*base, "--ray", "head:6379", "--envs-per-worker", "4"]).envs_per_worker == 4
    run_dir = tmp_path / "new" / "run"
    assert cli.main(["train", "--scenario", str(SCENARIO), "--algo", "ppo", "--steps", "64",
                     "--envs", "2", "--ray", "127.0.0.1:1", "--run-dir", str(run_dir),
                     "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --ray 127.0.0.1:1: cannot reach the Ray cluster"), err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "new").exists()


def test_cli_ray_without_ray_installed_is_one_error(monkeypatch: pytest.MonkeyPatch,
                                                    tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    assert cli.main(["train", "--scenario", str(SCENARIO), "--algo", "ppo", "--steps", "64",
                     "--ray", "--run-dir", str(tmp_path / "run"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "Ray is not installed" in err and "bolttwin[ray]" in err, err
    assert not (tmp_path / "run").exists()


def test_torch_files_do_not_depend_on_their_names(tmp_path: Path) -> None:
    """torch names an archive's records after the file it is given; ``save_torch`` writes
    through a file object, so a file's bytes are its data's alone (the same model saved by
    another process, under another temporary name, is byte-identical)."""
    from agent.runfiles import save_torch

    data = {"format": "x", "weights": torch.arange(4.0)}
    save_torch(tmp_path / "a.pt", data)
    save_torch(tmp_path / "model.pt", data)
    assert (tmp_path / "a.pt").read_bytes() == (tmp_path / "model.pt").read_bytes()
    assert not list(tmp_path.glob(".*.tmp"))


def test_train_takes_an_algorithm_config_of_its_own(tiny_run: TrainResult,
                                                    tmp_path: Path) -> None:
    """A bench's variant (an ``AlgoConfig``): the named one passed as a config is the same
    run; with the learning rate annealed the rate falls to 0 over the run and the weights
    differ, and a resume with the other config is refused."""
    from agent.mappo import get_algorithm

    named = get_algorithm("mappo_paper")
    same = train(SCENARIO, named, TINY_STEPS, run_dir=tmp_path / "same", **TINY_RUN)
    _same_parameters(tiny_run.run_dir, same.run_dir)
    annealed = dataclasses.replace(named, ppo=dataclasses.replace(named.ppo, anneal_lr=True))
    run = train(SCENARIO, annealed, TINY_STEPS, run_dir=tmp_path / "anneal", **TINY_RUN)
    rates = [row["losses/learning_rate"] for row in run.metrics]
    assert rates[0] == named.ppo.lr and rates == sorted(rates, reverse=True)
    assert rates[-1] == pytest.approx(named.ppo.lr * 128 / TINY_STEPS)  # before the last rollout
    with pytest.raises(ValueError, match="expected the same to resume"):
        train(SCENARIO, named, TINY_STEPS, run_dir=tmp_path / "anneal", resume=True, **TINY_RUN)
