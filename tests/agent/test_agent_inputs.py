"""train / evaluate with bad output paths or plants: one error line, no traceback, and no
half-made run folder or evaluation left behind; a corrupt config.json repaired on resume;
trajectory steps past 32,767."""

from __future__ import annotations

import functools
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from tiny_env import TinyPostureEnv

from agent import cli
from agent import evaluate as evaluate_module
from agent.evaluate import MANIFEST, PARTS, EvalTask, run_episode
from agent.policies import load_policy
from agent.train import train
from twin.scenario import default_scenario_path, load_default_scenario

SCENARIO = default_scenario_path()
TINY = functools.partial(TinyPostureEnv, "tree")
TINY_RUN: dict[str, Any] = dict(seed=0, num_envs=1, num_steps=32, eval_every=64,
                                eval_episodes=1, env_factory=TINY, progress=False)


def _error(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    capsys.readouterr()
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "Traceback" not in err and err.count("\n") == 1
    return err


def _evaluate_args(out: Path, scenario: Path = SCENARIO, plant: str = "inprocess") -> list[str]:
    return ["evaluate", "--policy", "rule", "--scenarios", str(scenario), "--episodes", "1",
            "--out", str(out), "--workers", "0", "--plant", plant, "--no-progress"]


def _folder_mapping_scenario(tmp_path: Path) -> Path:
    (tmp_path / "servo.yaml").mkdir()
    path = tmp_path / "s.yaml"
    path.write_text("name: t\nplant:\n  servo_fmu: servo.yaml\n")
    return path


# --- output paths that are files ----------------------------------------------------------


def test_evaluate_out_that_is_a_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                     ) -> None:
    out = tmp_path / "results.txt"
    out.write_text("keep me")
    err = _error(_evaluate_args(out), capsys)
    assert f"--out {out}: is a file; expected a folder" in err
    assert out.read_text() == "keep me"
    err = _error(_evaluate_args(out / "sub"), capsys)
    assert f"--out {out / 'sub'}: cannot write" in err


def test_train_run_dir_that_is_a_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                      ) -> None:
    run_dir = tmp_path / "run"
    run_dir.write_text("keep me")
    err = _error(["train", "--scenario", str(SCENARIO), "--algo", "ppo", "--steps", "64",
                  "--run-dir", str(run_dir)], capsys)
    assert f"run dir '{run_dir}' is a file: expected a folder" in err
    err = _error(["train", "--scenario", str(SCENARIO), "--algo", "ppo", "--steps", "64",
                  "--run-dir", str(run_dir / "sub")], capsys)
    assert f"run dir '{run_dir / 'sub'}': cannot create it" in err
    assert run_dir.read_text() == "keep me"


# --- a bad plant: checked before anything is written ----------------------------------------


def test_evaluate_checks_the_plant_before_writing(tmp_path: Path, fmu_dir: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    scenario = _folder_mapping_scenario(tmp_path)
    out = tmp_path / "out"
    err = _error(_evaluate_args(out, scenario, plant="fmu"), capsys)
    assert f"{scenario}: plant.servo_fmu = 'servo.yaml': " in err and "is a folder" in err
    assert not out.exists()


def test_a_failed_train_leaves_no_run_folder(tmp_path: Path, fmu_dir: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    scenario = _folder_mapping_scenario(tmp_path)
    run_dir = tmp_path / "run"
    err = _error(["train", "--scenario", str(scenario), "--algo", "ppo", "--steps", "64",
                  "--envs", "1", "--run-dir", str(run_dir), "--no-progress"], capsys)
    assert "is a folder" in err
    assert not run_dir.exists()
    run_dir.mkdir()  # a folder the user made is left, empty as it was
    assert cli.main(["train", "--scenario", str(scenario), "--algo", "ppo", "--steps", "64",
                     "--envs", "1", "--run-dir", str(run_dir), "--no-progress"]) == 2
    assert run_dir.is_dir() and list(run_dir.iterdir()) == []


def test_a_train_whose_fmu_binary_does_not_load_leaves_no_folder(
        tmp_path: Path, fmu_dir: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """A servo FMU whose binary is cut short: FMPy changes into the binary's folder to load
    it and stays there when the load fails, so a relative run folder (and the parents
    train made for it) used to be left behind."""
    import os
    import zipfile

    broken = tmp_path / "Broken.fmu"
    with zipfile.ZipFile(fmu_dir / "ServoXY.fmu") as src, zipfile.ZipFile(broken, "w") as dst:
        for item in src.infolist():
            dst.writestr(item, b"" if item.filename.endswith(".so") else src.read(item))
    scenario = tmp_path / "s.yaml"
    scenario.write_text(f"name: t\nplant:\n  servo_fmu: {broken}\n")
    (tmp_path / "runs").mkdir()  # the user's: kept
    monkeypatch.chdir(tmp_path)
    err = _error(["train", "--scenario", str(scenario), "--algo", "ppo", "--steps", "64",
                  "--envs", "1", "--run-dir", "runs/a/b/run", "--no-progress"], capsys)
    assert "Broken.fmu: cannot load the binary" in err
    assert os.getcwd() == str(tmp_path)
    assert list((tmp_path / "runs").iterdir()) == []


def _boom(*args: Any, **kwargs: Any) -> Any:
    raise RuntimeError("the plant broke")


def test_a_failed_evaluation_leaves_no_manifest_or_empty_parts(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "out"
    monkeypatch.setattr(evaluate_module, "run_task", _boom)
    with pytest.raises(RuntimeError, match="the plant broke"):
        cli.main(_evaluate_args(out))
    assert not out.exists()
    (tmp_path / "keep").mkdir()
    with pytest.raises(RuntimeError, match="the plant broke"):  # nor the parents it made
        cli.main(_evaluate_args(tmp_path / "keep" / "a" / "b" / "out"))
    assert list((tmp_path / "keep").iterdir()) == []
    monkeypatch.undo()
    assert cli.main(_evaluate_args(out)) == 0  # a finished evaluation...
    manifest = (out / MANIFEST).read_text()
    parts = sorted(p.name for p in (out / PARTS).iterdir())
    monkeypatch.setattr(evaluate_module, "run_task", _boom)
    with pytest.raises(RuntimeError):  # ...and a failed one on the same folder, with more
        cli.main([*_evaluate_args(out), "--episodes", "2", "--chunk", "1"])
    assert (out / MANIFEST).read_text() == manifest  # what was there stays
    assert sorted(p.name for p in (out / PARTS).iterdir()) == parts


# --- resume repairs config.json ---------------------------------------------------------------


def test_resume_rewrites_a_corrupt_config(tmp_path: Path, caplog: pytest.LogCaptureFixture,
                                          one_thread: None) -> None:
    run_dir = tmp_path / "run"
    train(SCENARIO, "mappo_noprior", 64, run_dir=run_dir, **TINY_RUN)
    config = json.loads((run_dir / "config.json").read_text())
    (run_dir / "config.json").write_bytes(b"\xff{not json")  # neither UTF-8 nor JSON
    with caplog.at_level(logging.WARNING, logger="agent.train"):
        train(SCENARIO, "mappo_noprior", 64, run_dir=run_dir, resume=True, **TINY_RUN)
    assert "config.json: missing or corrupt; written again" in caplog.text
    repaired = json.loads((run_dir / "config.json").read_text())
    assert {k: v for k, v in repaired.items() if k != "git_revision"} == {
        k: v for k, v in config.items() if k != "git_revision"}
    assert load_policy(str(run_dir)).action_type == "tree"


# --- trajectories longer than int16 ---------------------------------------------------------


class _LongEnv:
    """Ends an episode only at its step limit (as BoltPostureEnv does); the pose is the step
    count, so wrapping would show."""

    def __init__(self, max_steps: int) -> None:
        self.k, self.max_steps = 0, max_steps

    def _info(self) -> dict[str, Any]:
        pose = (float(self.k), 0.0, 0.0, 0.0)
        return {"pose": pose, "frame": pose, "estimate": pose, "wall_force_n": 0.0,
                "shaft_mm": (0.0, 0.0), "success": False, "failure": None, "time_s": 0.0}

    def reset(self, seed: int, options: Any = None) -> tuple[np.ndarray, dict[str, Any]]:
        self.k = 0
        return np.zeros(4, np.float32), self._info()

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self.k += 1
        return np.zeros(4, np.float32), 0.0, False, self.k >= self.max_steps, self._info()


class _StillPolicy:
    name, action_type = "still", "tree"

    def reset(self, *, seed: int, scenario: Any) -> None:
        pass

    def act(self, obs: np.ndarray) -> Any:
        return {"path": 0, "magnitude": np.zeros(2, np.float32)}


def test_trajectory_steps_do_not_wrap_past_32767() -> None:
    scenario = load_default_scenario()
    long = scenario.model_copy(update={  # more than any scenario may ask: no validation here
        "episode": scenario.episode.model_copy(update={"max_steps": 40_000})})
    task = EvalTask(str(SCENARIO), "default", 0, 1, 0, "still", "still", "inprocess")
    row, trajectory = run_episode(_LongEnv(40_000), _StillPolicy(), long, task, 0)
    assert row["steps"] == 40_000
    steps = trajectory["step"].to_numpy()
    assert steps.dtype == np.int32 and steps.min() == 0 and steps.max() == 40_000
    assert np.all(np.diff(steps) == 1)


@pytest.mark.parametrize(("argv", "message"), [
    (["train", "--scenario", str(SCENARIO), "--algo", "ppo", "--envs", "0"],
     "error: --envs = 0: expected an integer >= 1"),
    (["train", "--scenario", str(SCENARIO), "--algo", "ppo", "--envs-per-worker", "0"],
     "error: --envs-per-worker = 0: expected an integer >= 1"),
    (["train", "--scenario", str(SCENARIO), "--algo", "ppo", "--eval-every", "0"],
     "error: --eval-every = 0: expected an integer >= 1"),
    (["train", "--scenario", str(SCENARIO), "--algo", "ppo", "--history", "0"],
     "error: --history = 0: expected an integer >= 1"),
    (["demo", "--seed", "-1"], "--seed = -1: expected an integer >= 0"),
    (["demo", "--episodes", "-2"], "--episodes = -2: expected an integer >= 1"),
])
def test_counts_out_of_range_are_one_line_errors(argv: list[str], message: str,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
