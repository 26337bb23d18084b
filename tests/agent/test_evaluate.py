"""Batch evaluation: result columns and values, seeds, table rows in order, trajectories,
resume (nothing redone; a deleted part redone alone), user errors, the policies, Ray giving
the same results as the process pool, and the FMU plant."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from agent.evaluate import (
    EvalConfig,
    InlineBackend,
    evaluate,
    main,
    part_paths,
    plan_evaluation,
    summary_table,
)
from agent.policies import ControllerPolicy, PolicyError, RandomPolicy, load_policy
from twin.controllers import geometric_action, rule_action
from twin.env import BoltPostureEnv
from twin.scenario import load_scenario

REPO = Path(__file__).resolve().parents[2]
DEFAULT = REPO / "scenarios" / "default.yaml"
#: The default joint with lever-only rotations: random actions jam there (contact-aware
#: actions stop short of the wall), so the jam columns are exercised.
LEVER = Path(__file__).resolve().parent / "lever_default.yaml"
TABLE = REPO / "scenarios" / "m12_measured_poses.yaml"
EPISODES = 3
#: Chunks of 2 episodes: per policy and scenario the tasks 0-1 and 2.
ARGS = ["--policy", "rule", "random", "--scenarios", str(LEVER), str(TABLE),
        "--episodes", str(EPISODES), "--plant", "inprocess", "--workers", "2", "--chunk", "2",
        "--no-progress"]
REQUIRED_COLUMNS = [
    "episode_id", "policy", "scenario", "scenario_file", "episode", "seed", "table_row",
    "init_theta_xz_deg", "init_theta_yz_deg", "init_s_x_mm", "init_s_y_mm",
    "init_tilt_max_deg", "init_offset_radial_mm", "success", "steps", "time_to_seat_s",
    "final_theta_xz_deg", "final_theta_yz_deg", "final_s_x_mm", "final_s_y_mm",
    "final_tilt_max_deg", "final_offset_radial_mm", "final_meas_theta_xz_deg",
    "final_meas_theta_yz_deg", "final_meas_s_x_mm", "final_meas_s_y_mm",
    "final_est_theta_xz_deg", "final_est_theta_yz_deg", "final_est_s_x_mm", "final_est_s_y_mm",
    "acceptance", "accepted", "false_accept",
    "peak_wall_force_n", "jam", "shaft_travel_mm", "travel_limited_moves",
    "peak_shaft_set_mm", "shaft_travel_max_mm", "estimator_restarts", "failure",
    "tilt_tol_deg", "offset_tol_mm",
    "weight_moment",
]
POSE = ["theta_xz_deg", "theta_yz_deg", "s_x_mm", "s_y_mm"]


def _mtimes(out: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in sorted((out / "parts").iterdir())}


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """rule and random, default + the pose-table scenario, 3 episodes, 2 worker processes."""
    out = tmp_path_factory.mktemp("eval") / "out"
    assert main([*ARGS, "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def results(evaluated: Path) -> pd.DataFrame:
    return pd.read_parquet(evaluated / "results.parquet")


# --- the result files ---------------------------------------------------------------------


def test_results_parquet_and_csv_hold_every_column_and_episode(evaluated: Path,
                                                               results: pd.DataFrame) -> None:
    csv = pd.read_csv(evaluated / "results.csv")
    for frame in (results, csv):
        assert len(frame) == 2 * 2 * EPISODES
        assert not set(REQUIRED_COLUMNS) - set(frame.columns)
    assert list(csv.columns) == list(results.columns)
    assert sorted(results["policy"].unique()) == ["random", "rule"]
    assert results.groupby(["policy", "scenario"]).size().tolist() == [EPISODES] * 4
    np.testing.assert_allclose(csv["final_s_x_mm"], results["final_s_x_mm"])
    assert (csv["success"] == results["success"]).all()


def test_result_values_are_consistent(results: pd.DataFrame) -> None:
    max_steps = load_scenario(DEFAULT).episode.max_steps
    assert results["steps"].between(1, max_steps).all()
    seated = results["success"]
    assert results.loc[seated, "time_to_seat_s"].notna().all()
    assert results.loc[~seated, "time_to_seat_s"].isna().all()
    np.testing.assert_allclose(results.loc[seated, "time_to_seat_s"],
                               results.loc[seated, "steps"] * 0.05)
    assert results.loc[seated, "failure"].isna().all()
    assert results.loc[~seated, "failure"].isin(
        ["jam", "socket_slip", "time_limit", "plant_error"]).all()
    assert (results["jam"] == (results["failure"] == "jam")).all()
    tilt = results[["final_theta_xz_deg", "final_theta_yz_deg"]].abs().max(axis=1)
    np.testing.assert_allclose(results["final_tilt_max_deg"], tilt)
    np.testing.assert_allclose(results["final_offset_radial_mm"],
                               np.hypot(results["final_s_x_mm"], results["final_s_y_mm"]))
    # Seated means the true final pose is within tolerance, and only then.
    inside = (tilt <= results["tilt_tol_deg"]) & (
        results["final_offset_radial_mm"] <= results["offset_tol_mm"])
    assert (inside == seated).all()
    assert (results["peak_wall_force_n"] >= 0).all()
    assert (results["shaft_travel_mm"] > 0).all()
    # Within the default 3 mm of travel every setpoint fits (the stage moves <= 0.6 mm a
    # step); moves counted at the limit are at most the episode's moves.
    assert (results["travel_limited_moves"] >= 0).all()
    assert (results["travel_limited_moves"] <= results["steps"]).all()
    assert ((results["peak_shaft_set_mm"] > 0) & (results["peak_shaft_set_mm"] <= 3.0)).all()
    assert (results["estimator_restarts"] == 0).all()  # no filter restart on this joint
    assert (results["weight_moment"] == "as_placed").all()
    # The random policy drives the bolt into the wall: jams show a peak above the limit.
    jams = results[results["jam"]]
    assert len(jams) > 0 and (jams["peak_wall_force_n"] > 60.0).all()


def test_episode_i_uses_seed_s_plus_i(results: pd.DataFrame) -> None:
    assert (results["seed"] == results["episode"]).all()
    assert sorted(results["episode"].unique()) == list(range(EPISODES))
    env = BoltPostureEnv(load_scenario(LEVER), plant="inprocess")
    rows = results[(results["scenario"] == "default-lever") & (results["policy"] == "rule")]
    for _, row in rows.iterrows():
        _, info = env.reset(seed=int(row["episode"]))
        np.testing.assert_allclose(row[[f"init_{n}" for n in POSE]].to_numpy(float),
                                   info["pose"])


def test_table_scenario_plays_rows_in_order(results: pd.DataFrame) -> None:
    table = load_scenario(TABLE).pose_table()
    assert table is not None
    for policy in ("rule", "random"):
        rows = results[(results["scenario"] == "m12-measured-poses")
                       & (results["policy"] == policy)].sort_values("episode")
        assert rows["table_row"].tolist() == list(range(EPISODES))
        np.testing.assert_allclose(rows[[f"init_{n}" for n in POSE]].to_numpy(float),
                                   table[:EPISODES], atol=1e-12)
    assert results.loc[results["scenario"] == "default-lever", "table_row"].isna().all()


def test_table_rows_wrap_round(tmp_path: Path) -> None:
    shutil.copy(TABLE.parent / "poses" / "m12_measured.csv", tmp_path / "all.csv")
    (tmp_path / "two.csv").write_text(
        "\n".join((tmp_path / "all.csv").read_text().splitlines()[:3]) + "\n")
    scenario = tmp_path / "two_rows.yaml"
    scenario.write_text("name: two-rows\ninitial_pose:\n  distribution: table\n"
                        "  table: two.csv\n")
    run = evaluate(EvalConfig(["rule"], [str(scenario)], 3, tmp_path / "out",
                              plant="inprocess", seed=7), InlineBackend(), progress=False)
    assert run.results["table_row"].tolist() == [0, 1, 0]
    assert run.results["seed"].tolist() == [7, 8, 9]
    first = run.results[[f"init_{n}" for n in POSE]].to_numpy(float)
    np.testing.assert_allclose(first[0], first[2])


def test_summary_columns_fit_long_policy_labels() -> None:
    """A run's best.pt label ("RUN-best") is longer than a fixed column: every row's
    figures still start under their headers, and the numbers are the group's."""
    rows = [{"policy": policy, "acceptance": "true_state", "scenario": "default",
             "success": success, "steps": steps, "jam": False, "false_accept": False,
             "travel_limited_moves": limited, "peak_shaft_set_mm": reach}
            for policy, success, steps, limited, reach in [
                ("rule", True, 4, 0, 1.25), ("rule", False, 40, 2, 3.0),
                ("library-mappo-s0-long-name-best", True, 3, 0, 0.5)]]
    *lines, legend = summary_table(pd.DataFrame(rows)).splitlines()
    assert len(lines) == 3 and legend.startswith("(jams, false acc, at travel limit: numbers "
                                                 "of episodes;")
    column = lines[0].index("success") + len("success")  # right-aligned under it
    assert lines[1][column - len("50.0%"):column] == "50.0%"
    assert lines[2][column - len("100.0%"):column] == "100.0%"
    assert lines[1].split()[-2:] == ["1", "3.00"]  # at the travel limit, the most travel
    assert lines[2].split()[-2:] == ["0", "0.50"]
    assert lines[2].startswith("library-mappo-s0-long-name-best ")


def test_moves_at_the_travel_limit_are_counted(tmp_path: Path) -> None:
    # The same episodes with the stage's travel cut to 0.4 mm and with the shipped 3 mm.
    counts, reach = {}, {}
    for travel in (0.4, 3.0):
        scenario = tmp_path / f"travel_{travel}.yaml"
        scenario.write_text(f"name: travel\nepisode:\n  shaft_travel_max_mm: {travel}\n")
        run = evaluate(EvalConfig(["rule"], [str(scenario)], 2, tmp_path / f"out{travel}",
                                  plant="inprocess", seed=3), InlineBackend(), progress=False)
        counts[travel] = run.results["travel_limited_moves"].tolist()
        reach[travel] = run.results["peak_shaft_set_mm"].to_numpy()
    # Replayed by hand: the env's own flag, step by step, and the setpoint's distance.
    env = BoltPostureEnv(str(tmp_path / "travel_0.4.yaml"), plant="inprocess")
    by_hand, largest = [], []
    for seed in (3, 4):
        obs, _ = env.reset(seed=seed)
        limited, done, far = 0, False, 0.0
        while not done:
            obs, _, terminated, truncated, info = env.step(
                rule_action(env.layout.best_estimate(obs), env.context))
            limited, done = limited + info["travel_limited"], terminated or truncated
            far = max(far, float(np.hypot(*info["shaft_set_mm"])))
        by_hand.append(limited)
        largest.append(far)
    env.close()
    assert counts[0.4] == by_hand and sum(by_hand) > 0
    assert counts[3.0] == [0, 0]
    np.testing.assert_allclose(reach[0.4], largest)
    # A setpoint scaled back lies on the travel circle; the 3 mm stage needed more than 0.4.
    assert reach[0.4].max() == pytest.approx(0.4) and (reach[3.0] > 0.4).any()


def test_trajectories_hold_every_step(evaluated: Path, results: pd.DataFrame) -> None:
    traj = pd.read_parquet(evaluated / "trajectories.parquet")
    assert {"episode_id", "step", *POSE} <= set(traj.columns)
    for _, row in results.iterrows():
        steps = traj[traj["episode_id"] == row["episode_id"]].sort_values("step")
        assert steps["step"].tolist() == list(range(row["steps"] + 1))
        np.testing.assert_allclose(steps[POSE].iloc[0], row[[f"init_{n}" for n in POSE]]
                                   .to_numpy(float), atol=1e-5)
        np.testing.assert_allclose(steps[POSE].iloc[-1], row[[f"final_{n}" for n in POSE]]
                                   .to_numpy(float), atol=1e-5)


# --- resume ---------------------------------------------------------------------------------


def test_rerun_plays_no_episode(evaluated: Path, results: pd.DataFrame,
                                capsys: pytest.CaptureFixture[str]) -> None:
    before = _mtimes(evaluated)
    assert len(before) == 2 * 2 * 2 * 2  # policies x scenarios x chunks x (rows, trajectory)
    capsys.readouterr()
    assert main([*ARGS, "--out", str(evaluated)]) == 0
    assert "played 0 episodes" in capsys.readouterr().out
    assert _mtimes(evaluated) == before
    pd.testing.assert_frame_equal(pd.read_parquet(evaluated / "results.parquet"), results)


def test_a_deleted_part_is_redone_alone(evaluated: Path, results: pd.DataFrame) -> None:
    cfg = EvalConfig(["rule", "random"], [str(LEVER), str(TABLE)], EPISODES, evaluated,
                     plant="inprocess", chunk=2)
    task = next(t for t in plan_evaluation(cfg).tasks
                if t.policy == "rule" and t.scenario_key == "m12_measured_poses"
                and t.start == 2)
    rows_part, traj_part = part_paths(evaluated, task)
    rows_part.unlink()
    before = {k: v for k, v in _mtimes(evaluated).items() if k != traj_part.name}
    plan = plan_evaluation(cfg)
    assert plan.todo == [task]
    run = evaluate(cfg, InlineBackend(), progress=False)
    assert run.played == [task] and run.episodes_played == 1
    after = _mtimes(evaluated)
    assert {k: v for k, v in after.items() if k in before} == before  # the others untouched
    assert rows_part.name in after and traj_part.name in after
    pd.testing.assert_frame_equal(pd.read_parquet(evaluated / "results.parquet"), results)


def test_an_out_folder_of_another_evaluation_is_refused(evaluated: Path,
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    assert main([*ARGS, "--out", str(evaluated), "--seed", "5"]) == 2
    err = capsys.readouterr().err
    assert "evaluation.json: seed = 0 there, 5 now" in err and "Traceback" not in err


# --- user errors ----------------------------------------------------------------------------


def _error(args: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str],
           workers: str = "0") -> str:
    capsys.readouterr()
    assert main([*args, "--episodes", "1", "--out", str(tmp_path / "out"), "--workers", workers,
                 "--plant", "inprocess", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "Traceback" not in err
    return err


def test_a_glob_matching_nothing_is_one_error(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    pattern = str(tmp_path / "none" / "*.yaml")
    err = _error(["--policy", "rule", "--scenarios", pattern], tmp_path, capsys)
    assert pattern in err and "matches no file" in err


def test_a_bad_scenario_file_names_file_and_field(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\njoint:\n  plate_thickness_mm: -5\n")
    err = _error(["--policy", "rule", "--scenarios", str(DEFAULT), str(bad)], tmp_path, capsys)
    assert "bad.yaml" in err and "joint.plate_thickness_mm = -5" in err
    assert not (tmp_path / "out" / "parts").exists()  # checked before anything ran


def test_two_scenarios_of_one_name_are_one_error(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    copy = tmp_path / "copy.yaml"  # a copy with one field changed keeps the name: default
    copy.write_text("name: default\nsensing:\n  frames_averaged: 10\n")
    err = _error(["--policy", "rule", "--scenarios", str(DEFAULT), str(copy)], tmp_path, capsys)
    assert str(copy) in err and "name = 'default' is also the name of" in err
    assert str(DEFAULT) in err
    assert not (tmp_path / "out" / "parts").exists()


def test_a_missing_run_folder_is_one_error(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "no_such_run"
    err = _error(["--policy", str(missing), "--scenarios", str(DEFAULT)], tmp_path, capsys)
    assert str(missing) in err and "no such run folder" in err


def test_an_fmu_that_cannot_play_the_controller_is_refused_when_loaded(
        fmu_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """ServoXY.fmu given as a controller: one error naming the --policy file and the missing
    variable before any episode (it named an internal '<default controller>' binding once
    the first task had started)."""
    servo = fmu_dir / "ServoXY.fmu"
    err = _error(["--policy", str(servo), "--scenarios", str(DEFAULT)], tmp_path, capsys)
    assert err.strip() == (f"error: --policy = '{servo.resolve()}': inputs.theta_xz_deg -> "
                           "'theta_xz_deg': no such variable in ServoXY.fmu")
    assert not (tmp_path / "out").exists()


def test_an_incomplete_or_corrupt_run_folder_is_one_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text("{}")
    err = _error(["--policy", str(run), "--scenarios", str(DEFAULT)], tmp_path, capsys)
    assert "model.pt missing" in err
    (run / "model.pt").write_bytes(b"not a torch file")
    (run / "config.json").write_text("{not json")
    err = _error(["--policy", str(run), "--scenarios", str(DEFAULT)], tmp_path, capsys)
    assert "config.json: corrupt run config" in err
    (run / "config.json").write_text("{}")
    with pytest.raises(PolicyError, match=f"{run}: cannot load"):
        load_policy(str(run))
    torch.save({"format": "bolttwin.model", "version": 2, "algo": {}}, run / "model.pt")
    with pytest.raises(PolicyError, match=r"model\.pt'?: missing entries \['global_step', "
                                          r"'model', 'ppo_config', 'prior_alpha', 'spaces'\]"):
        load_policy(str(run))


# --- policies -------------------------------------------------------------------------------


def test_random_policy_is_seeded_per_episode() -> None:
    scenario = load_scenario(DEFAULT)
    env = BoltPostureEnv(scenario, plant="inprocess")
    obs = np.zeros(env.observation_space.shape, np.float32)

    def actions(seed: int) -> list[tuple[int, float]]:
        policy = RandomPolicy()
        policy.reset(seed=seed, scenario=scenario)
        acts = [policy.act(obs) for _ in range(50)]
        assert all(env.action_space.contains(a) for a in acts)
        return [(a["path"], float(a["magnitude"][0])) for a in acts]

    assert actions(3) == actions(3) != actions(4)
    paths = {p for p, _ in actions(3)}
    assert paths == {0, 1, 2, 3}


@pytest.mark.parametrize("name", ["rule", "geometric"])
def test_builtin_controllers_are_the_scripted_ones(name: str) -> None:
    scenario = load_scenario(DEFAULT)
    policy = load_policy(name)
    assert isinstance(policy, ControllerPolicy) and policy.action_type == "tree"
    env = BoltPostureEnv(scenario, plant="inprocess")
    obs, _ = env.reset(seed=0, options={"pose": (1.0, 0.0, 0.2, 0.0)})
    policy.reset(seed=0, scenario=scenario)
    want = (rule_action if name == "rule" else geometric_action)(
        env.layout.best_estimate(obs), env.layout.context(obs))
    action = policy.act(obs)
    assert action["path"] == want["path"]
    np.testing.assert_array_equal(action["magnitude"], want["magnitude"])
    env.close()


# --- Ray and the FMU plant ------------------------------------------------------------------


def test_ray_gives_the_process_pool_results(local_ray: object, results: pd.DataFrame,
                                            tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ray"
    assert main([*ARGS, "--out", str(out), "--ray"]) == 0
    assert "local Ray" in capsys.readouterr().out
    pd.testing.assert_frame_equal(pd.read_parquet(out / "results.parquet"), results)


def test_ray_missing_is_one_error(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    err = _error(["--policy", "rule", "--scenarios", str(DEFAULT), "--ray"], tmp_path, capsys,
                 workers="1")
    assert "Ray is not installed" in err and "bolttwin[ray]" in err


def test_fmu_plant_matches_the_in_process_plant(fmu_dir: Path, tmp_path: Path) -> None:
    runs = {plant: evaluate(EvalConfig(["rule"], [str(DEFAULT)], 1, tmp_path / plant,
                                       plant=plant), InlineBackend(), progress=False).results
            for plant in ("fmu", "inprocess")}
    fmu, inprocess = runs["fmu"], runs["inprocess"]
    assert fmu["plant"].tolist() == ["fmu"]
    assert fmu["steps"].tolist() == inprocess["steps"].tolist()
    np.testing.assert_allclose(fmu[[f"final_{n}" for n in POSE]].to_numpy(float),
                               inprocess[[f"final_{n}" for n in POSE]].to_numpy(float),
                               atol=1e-6)


def test_a_stop_sent_to_the_process_group_leaves_no_fmu_folders(tmp_path: Path) -> None:
    """systemd, Slurm or kill -TERM -PGID stop the parent and its workers together: every
    process closes its envs on the way out, so no FMU extraction folder stays."""
    import os
    import signal
    import subprocess
    import sys
    import time

    temp = tmp_path / "tmp"
    temp.mkdir()
    proc = subprocess.Popen(
        [sys.executable, "-m", "agent.cli", "evaluate", "--policy", "geometric", "--scenarios",
         str(DEFAULT), "--episodes", "400", "--workers", "2", "--no-progress", "--out",
         str(tmp_path / "out")], stderr=subprocess.PIPE, text=True, cwd=REPO,
        env={**os.environ, "TMPDIR": str(temp)}, start_new_session=True)
    deadline = time.monotonic() + 120
    while len(list(temp.glob("bolttwin-fmu-*"))) < 4 and time.monotonic() < deadline:
        time.sleep(0.2)  # both workers have their plants
    time.sleep(1.0)
    os.killpg(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode in (130, -signal.SIGINT), err  # see test_train's SIGTERM test
    assert "Traceback" not in err, err
    deadline = time.monotonic() + 10
    while list(temp.glob("bolttwin-fmu-*")) and time.monotonic() < deadline:
        time.sleep(0.1)  # a worker may still be finishing its exit handlers
    assert list(temp.glob("bolttwin-fmu-*")) == []


def test_an_out_folder_with_other_policies_says_the_tables_hold_this_commands_only(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Another policy evaluated into a folder: the result files hold this command's
    episodes, and a note names what else the folder keeps (the rows used to go without a
    word)."""
    out = tmp_path / "out"
    base = ["--scenarios", str(DEFAULT), "--episodes", "1", "--plant", "inprocess",
            "--workers", "0", "--no-progress", "--out", str(out)]
    assert main(["--policy", "rule", "geometric", *base]) == 0
    assert "note:" not in capsys.readouterr().out
    assert main(["--policy", "rule", *base]) == 0
    printed = capsys.readouterr().out
    assert f"note: {out} also keeps finished episodes of an earlier evaluate (policies " \
           "geometric); the table above and the result files hold this command's only" \
        in printed
    assert set(pd.read_parquet(out / "results.parquet")["policy"]) == {"rule"}
    m8 = ["--scenarios", str(REPO / "scenarios" / "m8_fine.yaml"), *base[2:]]
    assert main(["--policy", "rule", *m8]) == 0  # a scenario it did not ask for: by file
    assert "(policies geometric; scenarios default.yaml)" in capsys.readouterr().out
    both = ["--scenarios", str(DEFAULT), str(REPO / "scenarios" / "m8_fine.yaml"), *base[2:]]
    assert main(["--policy", "rule", "geometric", *both]) == 0  # all of it again: no note
    assert "note:" not in capsys.readouterr().out
    assert set(pd.read_parquet(out / "results.parquet")["policy"]) == {"rule", "geometric"}
