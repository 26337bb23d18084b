"""The shipped scenario library, pose tables and the new initial-pose options."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from twin.cli import main as cli
from twin.controllers import control
from twin.env import BoltPostureEnv
from twin.scenario import ScenarioError, load_default_scenario, load_scenario

LIBRARY = sorted((Path(__file__).resolve().parents[2] / "scenarios").glob("*.yaml"))


def test_library_has_the_six_scenarios() -> None:
    names = {p.stem for p in LIBRARY}
    assert {"default", "m8_fine", "m16_coarse_gasket", "m12_fixture_offset",
            "m20_friction_noisy", "m12_measured_poses"} <= names
    for path in LIBRARY:  # every scenario says where its numbers come from
        assert path.read_text().lstrip().startswith("#"), path


@pytest.mark.parametrize("path", LIBRARY, ids=[p.stem for p in LIBRARY])
def test_each_scenario_loads_and_runs_an_episode(path: Path) -> None:
    scenario = load_scenario(path)
    env = BoltPostureEnv(scenario, action_type="tree", plant="inprocess")
    obs, info = env.reset(seed=0)
    assert scenario.geometry().pose_is_feasible(*info["pose"])
    for _ in range(5):
        obs, _, terminated, truncated, info = env.step(control("rule", obs, env.layout))
        assert info["failure"] is None
        if terminated or truncated:
            break


def test_gasket_raises_the_bearing_plane() -> None:
    scenario = load_scenario(next(p for p in LIBRARY if p.stem == "m16_coarse_gasket"))
    geo = scenario.geometry()
    assert geo.washer_thickness_mm == 2.0
    _, face = geo.placement_mm(0.0, 0.0, 0.0, 0.0)
    assert face[2] == pytest.approx(2.0)


def test_check_scenario_cli_prints_the_clearance(capsys: pytest.CaptureFixture[str],
                                                 fmu_dir: Path) -> None:  # checks the plant
    assert cli(["check-scenario", str(LIBRARY[0])]) == 0
    out = capsys.readouterr().out
    assert "max tilt" in out and "sampled poses" in out


def _table_scenario(tmp_path: Path, frame: pd.DataFrame, name: str = "poses.csv") -> Path:
    if name.endswith(".parquet"):
        frame.to_parquet(tmp_path / name)
    else:
        frame.to_csv(tmp_path / name, index=False)
    path = tmp_path / "s.yaml"
    path.write_text(f"name: t\ninitial_pose:\n  distribution: table\n  table: {name}\n")
    return path


POSES = pd.DataFrame({"theta_xz_deg": [1.0, -0.5], "theta_yz_deg": [0.0, 0.5],
                      "s_x_mm": [0.2, -0.1], "s_y_mm": [0.0, 0.1]})


@pytest.mark.parametrize("name", ["poses.csv", "poses.parquet"])
def test_pose_table_rows_are_the_initial_poses(tmp_path: Path, name: str) -> None:
    scenario = load_scenario(_table_scenario(tmp_path, POSES, name))
    np.testing.assert_array_equal(scenario.pose_table(), POSES.to_numpy())
    rng = np.random.default_rng(0)
    drawn = {scenario.sample_initial_pose(rng) for _ in range(30)}
    assert drawn == {tuple(row) for row in POSES.to_numpy()}


def test_pose_table_missing_column(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"poses.csv: pose table lacks column\(s\) s_y_mm"):
        load_scenario(_table_scenario(tmp_path, POSES.drop(columns="s_y_mm")))


def test_pose_table_non_numeric_cell(tmp_path: Path) -> None:
    bad = POSES.astype(object)
    bad.loc[1, "s_x_mm"] = "n/a"
    with pytest.raises(ScenarioError, match=r"row 2, column s_x_mm = 'n/a': expected a number"):
        load_scenario(_table_scenario(tmp_path, bad))


def test_pose_table_impossible_row(tmp_path: Path) -> None:
    bad = POSES.copy()
    bad.loc[0, "theta_xz_deg"] = 6.0
    with pytest.raises(ScenarioError, match=r"row 1 .* clearance cannot allow"):
        load_scenario(_table_scenario(tmp_path, bad))


def test_a_table_row_the_plant_would_refuse_is_refused_when_loaded(tmp_path: Path) -> None:
    """-4 deg with -0.951 mm clears the wall with the head on the plate, not at the gap the
    twin places it at: the bolt model refused it at the episode's reset, after
    check-scenario had passed the table."""
    bad = POSES.copy()
    bad.loc[1] = [-4.0, 0.0, -0.951, 0.0]
    assert load_default_scenario().geometry().pose_is_feasible(*bad.loc[1])  # without the gap
    with pytest.raises(ScenarioError, match=r"row 2 = \(-4\.0, 0\.0, -0\.951, 0\.0\): the "
                                            r"shank would cut the hole wall"):
        load_scenario(_table_scenario(tmp_path, bad))


def test_pose_table_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "s.yaml"
    path.write_text("name: t\ninitial_pose:\n  distribution: table\n  table: nowhere.csv\n")
    with pytest.raises(ScenarioError, match=r"nowhere\.csv: pose table not found"):
        load_scenario(path)


def test_table_distribution_needs_a_table(tmp_path: Path) -> None:
    path = tmp_path / "s.yaml"
    path.write_text("name: t\ninitial_pose:\n  distribution: table\n")
    with pytest.raises(ScenarioError, match="initial_pose"):
        load_scenario(path)


def test_normal_distribution_is_truncated_and_biased() -> None:
    base = load_default_scenario()
    pose_cfg = base.initial_pose.model_copy(update={
        "distribution": "normal", "tilt_std_deg": 1.0, "offset_std_mm": 0.1,
        "tilt_max_deg": 2.0, "offset_max_mm": 0.3, "bias_s_x_mm": 0.2})
    rng = np.random.default_rng(1)
    poses = np.array([pose_cfg.sample(rng, base.geometry()) for _ in range(400)])
    assert np.all(np.abs(poses[:, :2]) <= 2.0)
    assert np.all(np.abs(poses[:, 3]) <= 0.3)
    assert poses[:, 2].mean() == pytest.approx(0.2, abs=0.03)  # the fixture bias


def test_tilt_follows_offset() -> None:
    base = load_default_scenario()
    cfg = base.initial_pose.model_copy(update={"tilt_follows_offset": True})
    rng = np.random.default_rng(2)
    poses = np.array([cfg.sample(rng, base.geometry()) for _ in range(200)])
    assert np.all(np.sign(poses[:, 0]) * np.sign(poses[:, 2]) >= 0)
    assert np.all(np.sign(poses[:, 1]) * np.sign(poses[:, 3]) >= 0)


def test_vision_bias_and_dropout() -> None:
    base = load_default_scenario()
    sensing = base.sensing.model_copy(update={"vision_noise_mm": 0.0, "vision_noise_deg": 0.0,
                                              "vision_bias_mm": 0.05,
                                              "dropout_probability": 0.5})
    env = BoltPostureEnv(base.model_copy(update={"sensing": sensing}), action_type="shaft",
                         plant="inprocess")
    obs, info = env.reset(seed=0, options={"pose": (1.0, 0.0, 0.3, 0.0)})
    assert env.layout.last_frame(obs)[2] == pytest.approx(0.35, abs=1e-6)  # s_x + bias
    dropped = 0
    for _ in range(12):
        new, _, _, _, info = env.step(np.array([-0.2, 0.0], np.float32))
        if info["vision_dropout"]:
            dropped += 1
            np.testing.assert_array_equal(new[8:12], obs[8:12])  # the stale frame again
        obs = new
    assert 2 <= dropped <= 10


def test_readme_field_reference_is_current() -> None:
    from twin.scenario import schema_markdown

    readme = (LIBRARY[0].parent / "README.md").read_text()
    between = readme.split("<!-- schema:begin -->\n")[1].split("<!-- schema:end -->")[0]
    assert between == schema_markdown(), "regenerate: python -m twin.scenario"


def test_socket_cap_screw_from_iso_4762(tmp_path: Path) -> None:
    path = tmp_path / "s.yaml"
    path.write_text("name: cap\njoint:\n  bolt_size: M10\n  head_type: socket_cap\n"
                    "  clearance_class: fine\n  plate_thickness_mm: 15\n"
                    "initial_pose:\n  tilt_max_deg: 1.0\n  offset_max_mm: 0.2\n")
    geo = load_scenario(path).geometry()
    assert (geo.head_height_mm, geo.bearing_diameter_mm, geo.hole_diameter_mm) == (
        10.0, 15.33, 10.5)
    env = BoltPostureEnv(load_scenario(path), plant="inprocess")
    obs, _ = env.reset(seed=0)
    env.step(control("rule", obs, env.layout))
