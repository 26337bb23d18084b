"""Fixtures of the export tests: a tiny deployable run and its policy FMU (session-wide:
training and the C build run once)."""

from __future__ import annotations

from pathlib import Path

import pytest

from agent import cli
from agent.train import train
from twin.scenario import default_scenario_path


@pytest.fixture(scope="session")
def shaft_run(tmp_path_factory: pytest.TempPathFactory, fmu_dir: Path) -> Path:
    """A tiny `ppo_shaft` run without the estimate (2 envs x 64 steps x 2 updates)."""
    run_dir = tmp_path_factory.mktemp("export") / "run"
    train(default_scenario_path(), "ppo_shaft", 256, seed=1, run_dir=run_dir, num_envs=2,
          num_steps=64,
          eval_every=10**6, eval_episodes=0, progress=False, estimate=False)
    return run_dir


@pytest.fixture(scope="session")
def policy_fmu(shaft_run: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("fmu") / "policy.fmu"
    assert cli.main(["export", str(shaft_run), "--fmu", str(out)]) == 0
    return out
