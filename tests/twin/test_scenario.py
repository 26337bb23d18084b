"""Scenario schema and loader: ISO numbers, one clear error per bad input, pose sampling."""

from __future__ import annotations

import hashlib
import math
import re
from pathlib import Path
from typing import Any, get_args

import numpy as np
import pytest
import yaml
from pydantic import BaseModel, ValidationError

from twin import scenario as scenario_module
from twin.rewards import REWARDS
from twin.scenario import (
    FEASIBILITY_MARGIN_MM,
    EpisodeConfig,
    InitialPoseConfig,
    JointConfig,
    Scenario,
    ScenarioError,
    default_scenario_path,
    load_default_scenario,
    load_scenario,
    parse_scenario,
)


def _default_data() -> dict[str, Any]:
    return yaml.safe_load(default_scenario_path().read_text(encoding="utf-8"))


def _write(tmp_path: Path, data: object, name: str = "bad_scenario.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def _with(section: str, **fields: object) -> dict[str, Any]:
    data = _default_data()
    data[section].update(fields)
    return data


def _error(tmp_path: Path, data: object) -> str:
    path = _write(tmp_path, data)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert str(path) in message
    return message


# --- the default scenario ---------------------------------------------------------------


def test_default_matches_iso_tables() -> None:
    scn = load_default_scenario()
    geo = scn.geometry()
    assert scn.name == "default"
    assert geo.bolt_diameter_mm == 12.0
    assert geo.hole_diameter_mm == 13.5  # ISO 273 medium, M12
    assert geo.radial_clearance_mm == pytest.approx(0.75)
    assert geo.max_tilt_deg == pytest.approx(math.degrees(math.atan(1.5 / 20.0)))
    assert geo.max_tilt_deg == pytest.approx(4.29, abs=5e-3)
    assert (geo.head_across_flats_mm, geo.head_height_mm) == (18.0, 7.5)  # ISO 4017


def test_default_file_equals_model_defaults() -> None:
    # The file writes every section out; it must agree with the schema's defaults.
    # Compare the fields (a loaded scenario also remembers its folder, privately).
    assert load_default_scenario().model_dump() == Scenario(
        name="default", description=load_default_scenario().description).model_dump()


#: Fields added after scenarios/default.yaml was frozen. The file stays byte for byte as
#: it was: its SHA-256 names the default scenario's episodes in evaluation folders, so an
#: edit would refuse to resume every earlier evaluation of it. Such a field keeps the
#: earlier behaviour at its default and is documented in scenarios/README.md.
ADDED_AFTER_DEFAULT_FILE = {("sensing", "frames_averaged"), ("station", "weight_moment"),
                            ("episode", "plan_within_travel")}
#: The file's SHA-256 (frozen).
DEFAULT_FILE_SHA256 = "f2e356da7100add9df95f71801b67267bd568bcf1b3628fb22d2bfcd706742db"


def test_default_file_writes_every_field() -> None:
    data = _default_data()
    assert set(data) == set(Scenario.model_fields)
    for section, info in Scenario.model_fields.items():
        if isinstance(info.annotation, type) and issubclass(info.annotation, BaseModel):
            later = {name for sec, name in ADDED_AFTER_DEFAULT_FILE if sec == section}
            assert set(data[section]) == set(info.annotation.model_fields) - later, section
    digest = hashlib.sha256(default_scenario_path().read_bytes()).hexdigest()
    assert digest == DEFAULT_FILE_SHA256  # see ADDED_AFTER_DEFAULT_FILE


def test_every_field_has_a_docstring() -> None:
    models = [Scenario] + [info.annotation for info in Scenario.model_fields.values()
                           if isinstance(info.annotation, type)
                           and issubclass(info.annotation, BaseModel)]
    for model in models:
        for name, info in model.model_fields.items():
            assert info.description, f"{model.__name__}.{name}"


def test_default_values_and_derived() -> None:
    scn = load_default_scenario()
    assert scn.station.socket_stiffness_n_per_mm == 200.0
    assert scn.initial_pose.tilt_max_deg == 3.0
    assert scn.sensing.vision_noise_mm == 0.1
    assert scn.episode.reward == "adaptive"
    assert scn.episode.reward_normalisation == "clearance"
    assert scn.communication_steps_per_env_step == 5


def test_models_are_frozen() -> None:
    scn = load_default_scenario()
    with pytest.raises(ValidationError):
        scn.joint.plate_thickness_mm = 10.0  # type: ignore[misc]


def test_reward_names_match_registry() -> None:
    assert set(get_args(EpisodeConfig.model_fields["reward"].annotation)) == set(REWARDS)


def test_summary_names_the_key_numbers() -> None:
    text = load_default_scenario().summary()
    for part in ("M12", "13.5 mm", "ISO 273 medium", "0.75 mm", "4.29 deg", "3 deg",
                 "0.6 mm"):
        assert part in text
    assert len(text.splitlines()) >= 4


def test_partial_file_takes_defaults_and_override(tmp_path: Path) -> None:
    path = _write(tmp_path, {"name": "coarse", "joint": {"clearance_class": "coarse"}})
    scn = load_scenario(path)
    assert scn.geometry().hole_diameter_mm == 14.5
    assert scn.station == load_default_scenario().station
    scn = load_scenario(_write(tmp_path, {"name": "x", "joint": {"hole_diameter_mm": 13.2}}))
    assert scn.geometry().hole_diameter_mm == 13.2
    assert "explicit" in scn.summary()


def test_yaml_exponent_without_dot_is_a_float(tmp_path: Path) -> None:
    path = tmp_path / "exp.yaml"
    path.write_text("name: exp\nplant:\n  communication_step_s: 1e-2\n", encoding="utf-8")
    assert load_scenario(path).plant.communication_step_s == 0.01


def test_a_leading_zero_is_decimal(tmp_path: Path) -> None:
    """YAML 1.1 read 0310 as octal 200; YAML 1.2 (and every engineer) reads 310."""
    path = tmp_path / "zero.yaml"
    path.write_text("name: zero\nstation:\n  servo_kp_per_s: 0310\n", encoding="utf-8")
    assert load_scenario(path).station.servo_kp_per_s == 310.0


@pytest.mark.parametrize("text", ["3:20", "0x_c8", "0b11001000"])
def test_yaml_1_1_integer_forms_are_not_numbers(tmp_path: Path, text: str) -> None:
    """Sexagesimal, hex and binary all read as 200 in YAML 1.1: refused, not read."""
    path = tmp_path / "int.yaml"
    path.write_text(f"name: int\nstation:\n  servo_kp_per_s: {text}\n", encoding="utf-8")
    with pytest.raises(ScenarioError, match=rf"station\.servo_kp_per_s = '{text}': expected "
                       "a valid number"):
        load_scenario(path)


# --- one clear error per bad input ------------------------------------------------------


def test_malformed_yaml_names_file_and_line(tmp_path: Path) -> None:
    path = tmp_path / "broken.yaml"
    path.write_text("name: broken\njoint:\n  bolt_size: M12\n    plate: [1, 2\n",
                    encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert str(path) in message
    assert "line 4" in message
    assert "malformed YAML" in message


@pytest.mark.parametrize("data", [[1, 2], "just text", None])
def test_top_level_must_be_a_mapping(tmp_path: Path, data: object) -> None:
    message = _error(tmp_path, data)
    assert "top level" in message
    assert "expected a mapping" in message


def test_unknown_top_level_field(tmp_path: Path) -> None:
    data = _default_data()
    data["jiont"] = {"bolt_size": "M12"}
    message = _error(tmp_path, data)
    assert "jiont = {'bolt_size': 'M12'}" in message
    assert "unknown field" in message
    assert "joint" in message.split("expected one of:")[1]


def test_unknown_nested_field(tmp_path: Path) -> None:
    message = _error(tmp_path, _with("joint", plate_thickness=20.0))
    assert "joint.plate_thickness = 20.0" in message
    assert "unknown field" in message
    assert "plate_thickness_mm" in message


def test_negative_plate_thickness(tmp_path: Path) -> None:
    message = _error(tmp_path, _with("joint", plate_thickness_mm=-5.0))
    assert "joint.plate_thickness_mm = -5.0" in message
    assert "expected greater than 0" in message


def test_friction_out_of_range(tmp_path: Path) -> None:
    message = _error(tmp_path, _with("joint", friction_wall=5))
    assert "joint.friction_wall = 5" in message
    assert "less than or equal to 2" in message


def test_unknown_bolt_size(tmp_path: Path) -> None:
    message = _error(tmp_path, _with("joint", bolt_size="M13"))
    assert "joint.bolt_size = 'M13'" in message
    assert "expected one of M6" in message and "M24" in message


def test_hole_smaller_than_bolt(tmp_path: Path) -> None:
    message = _error(tmp_path, _with("joint", hole_diameter_mm=11.0))
    assert "joint.hole_diameter_mm = 11.0" in message
    assert "must exceed the bolt diameter 12.0 mm" in message


def test_hole_wider_than_head(tmp_path: Path) -> None:
    message = _error(tmp_path, _with("joint", hole_diameter_mm=17.0))
    assert "joint.hole_diameter_mm = 17.0" in message
    assert "head must cover the hole" in message


def test_bolt_shorter_than_plate(tmp_path: Path) -> None:
    message = _error(tmp_path, _with("joint", bolt_length_mm=15.0))
    assert "joint.bolt_length_mm = 15.0" in message
    assert "pass through washer and plate" in message


def test_tilt_the_clearance_cannot_allow(tmp_path: Path) -> None:
    message = _error(tmp_path, _with("initial_pose", tilt_max_deg=6.0))
    assert "initial_pose.tilt_max_deg = 6.0" in message
    assert "clearance cannot allow" in message
    assert "at most 4.289 deg" in message


def test_tilt_at_the_limit_is_allowed(tmp_path: Path) -> None:
    max_tilt = load_default_scenario().geometry().max_tilt_deg
    load_scenario(_write(tmp_path, _with("initial_pose", tilt_max_deg=max_tilt)))


def test_step_time_not_a_multiple_of_comm_step(tmp_path: Path) -> None:
    message = _error(tmp_path, _with("episode", step_time_s=0.105))
    assert "episode.step_time_s = 0.105" in message
    assert "integer multiple of plant.communication_step_s = 0.01" in message


def test_step_time_shorter_than_comm_step(tmp_path: Path) -> None:
    message = _error(tmp_path, _with("episode", step_time_s=0.001))
    assert "episode.step_time_s = 0.001" in message


def test_float_step_multiples_accepted(tmp_path: Path) -> None:
    # 0.3 / 0.1 = 2.9999999999999996 in floating point: still a multiple.
    data = _with("episode", step_time_s=0.3)
    data["plant"]["communication_step_s"] = 0.1
    assert load_scenario(_write(tmp_path, data)).communication_steps_per_env_step == 3


def test_servo_substeps_per_communication_step_are_bounded(tmp_path: Path) -> None:
    ok = _with("station", servo_substep_s=1e-6)  # 1e4 sub-steps of the 10 ms step
    assert load_scenario(_write(tmp_path, ok)).station.servo_substep_s == 1e-6
    edge = _with("station", servo_substep_s=1e-6)  # 0.1 / 1e-6 is 1e5 + 1e-11: allowed
    edge["plant"]["communication_step_s"] = edge["episode"]["step_time_s"] = 0.1
    assert load_scenario(_write(tmp_path, edge)).plant.communication_step_s == 0.1
    slow = _with("station", servo_substep_s=5e-6)
    slow["plant"]["communication_step_s"] = slow["episode"]["step_time_s"] = 1.0
    message = _error(tmp_path, slow)
    assert "station.servo_substep_s = 5e-06: expected at most 100000 servo sub-steps" in message
    assert "(it gives 200000)" in message


@pytest.mark.parametrize(("section", "field", "value", "expected"), [
    ("joint", "plate_thickness_mm", "thick", "expected a valid number"),
    ("joint", "friction_bearing", True, "expected a valid number"),
    ("joint", "clearance_class", "loose", "expected 'fine', 'medium' or 'coarse'"),
    ("joint", "bolt_size", 12, "expected one of M6, M8, M10, M12, M14, M16, M20, M24"),
    ("episode", "max_steps", 0, "expected greater than or equal to 1"),
    ("episode", "max_steps", 2.5, "valid integer"),
    ("episode", "move_cost", 2.0, "expected less than or equal to 1"),
    ("episode", "move_cost", -0.1, "expected greater than or equal to 0"),
    ("episode", "tilt_tol_deg", 0.0, "expected greater than 0"),
    ("episode", "reward", "dense", "'adaptive'"),
    ("sensing", "vision_noise_mm", -0.1, "expected greater than or equal to 0"),
    ("sensing", "frames_averaged", 0, "expected greater than or equal to 1"),
    ("sensing", "frames_averaged", 1001, "expected less than or equal to 1000"),
    ("sensing", "frames_averaged", 2.5, "valid integer"),
    ("sensing", "frames_averaged", True, "valid integer"),
    ("episode", "shaft_travel_max_mm", 0.0, "expected greater than 0"),
    ("station", "socket_stiffness_n_per_mm", float("inf"), "finite number"),
    # the in-process servo steps every sub-step: 5e-12 s hung it (2e9 a communication step)
    ("station", "servo_substep_s", 5e-12, "expected greater than or equal to 0.000001"),
    # tolerances the hole cannot tell from "anywhere" (150 meant as um): every pose passed
    ("episode", "offset_tol_mm", 150, "expected less than the radial clearance (0.75 mm)"),
    ("episode", "offset_tol_mm", 0.75, "expected less than the radial clearance (0.75 mm)"),
    ("episode", "tilt_tol_deg", 4.2894, "expected less than the max tilt the clearance "
                                        "allows (4.28915 deg)"),
])
def test_wrong_types_and_ranges(tmp_path: Path, section: str, field: str, value: object,
                                expected: str) -> None:
    message = _error(tmp_path, _with(section, **{field: value}))
    assert f"{section}.{field} = {value!r}" in message
    assert expected in message


def test_section_not_a_mapping(tmp_path: Path) -> None:
    data = _default_data()
    data["joint"] = [1, 2]
    message = _error(tmp_path, data)
    assert "joint = [1, 2]" in message
    assert "expected a mapping with the fields: bolt_size" in message


def test_missing_name(tmp_path: Path) -> None:
    data = _default_data()
    del data["name"]
    assert "name: required field is missing" in _error(tmp_path, data)


def test_all_problems_are_listed(tmp_path: Path) -> None:
    data = _with("joint", plate_thickness_mm=-1.0, friction_wall=5.0)
    message = _error(tmp_path, data)
    assert "2 problems" in message
    assert "joint.plate_thickness_mm" in message and "joint.friction_wall" in message


def test_missing_file() -> None:
    with pytest.raises(ScenarioError, match=r"no_such\.yaml"):
        load_scenario("no_such.yaml")


def test_python_construction_validates_too() -> None:
    with pytest.raises(ValidationError, match=r"initial_pose\.tilt_max_deg"):
        Scenario(name="x", initial_pose=InitialPoseConfig(tilt_max_deg=6.0))
    with pytest.raises(ScenarioError, match=r"<dict>: joint\.bolt_size"):
        parse_scenario({"name": "x", "joint": {"bolt_size": "M7"}}, source="<dict>")


def test_joint_geometry_error_is_a_scenario_error() -> None:
    joint = JointConfig.model_construct(**{**JointConfig().model_dump(),
                                           "hole_diameter_mm": 11.0})
    with pytest.raises(ScenarioError) as info:
        joint.geometry()
    assert info.value.field == ("hole_diameter_mm",)
    assert info.value.value == 11.0


# --- initial pose sampling --------------------------------------------------------------


def _samples(scn: Scenario, seed: int, n: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.array([scn.sample_initial_pose(rng) for _ in range(n)])


def test_same_seed_same_poses() -> None:
    scn = load_default_scenario()
    np.testing.assert_array_equal(_samples(scn, 7, 50), _samples(scn, 7, 50))
    assert not np.array_equal(_samples(scn, 7, 50), _samples(scn, 8, 50))


def test_samples_are_feasible_and_in_range() -> None:
    scn = load_default_scenario()
    geo, cfg = scn.geometry(), scn.initial_pose
    poses = _samples(scn, 0, 500)
    assert poses.shape == (500, 4)
    assert np.all(np.abs(poses[:, :2]) <= cfg.tilt_max_deg)
    assert np.all(np.abs(poses[:, 2:]) <= cfg.offset_max_mm)
    assert all(geo.pose_is_feasible(*p, margin_mm=FEASIBILITY_MARGIN_MM) for p in poses)
    # Rejection keeps both signs and a real spread, not just poses near zero.
    assert poses[:, 0].min() < -1.0 and poses[:, 0].max() > 1.0
    assert poses[:, 2].min() < -0.2 and poses[:, 2].max() > 0.2


def test_zero_ranges_give_the_nominal_pose() -> None:
    scn = Scenario(name="x", initial_pose=InitialPoseConfig(tilt_max_deg=0.0,
                                                            offset_max_mm=0.0))
    assert scn.sample_initial_pose(np.random.default_rng(0)) == (0.0, 0.0, 0.0, 0.0)


def test_sampling_gives_up_with_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    # 0.02 mm clearance, offsets up to it: few draws fit the 0.01 mm margin, 3 are allowed.
    scn = Scenario(name="x", joint=JointConfig(hole_diameter_mm=12.04),
                   initial_pose=InitialPoseConfig(tilt_max_deg=0.0, offset_max_mm=0.02),
                   episode=EpisodeConfig(offset_tol_mm=0.01, tilt_tol_deg=0.05))
    monkeypatch.setattr(scenario_module, "MAX_DRAWS", 3)
    rng = np.random.default_rng(0)
    with pytest.raises(ScenarioError, match="no feasible pose in 3 draws"):
        for _ in range(100):
            scn.sample_initial_pose(rng)


def test_clearance_below_sampling_margin(tmp_path: Path) -> None:
    message = _error(tmp_path, _with("joint", hole_diameter_mm=12.01))
    assert "joint.hole_diameter_mm = 12.01" in message
    assert "sampling margin" in message


def test_summary_says_when_the_weight_moment_is_carried_at_every_pose() -> None:
    scn = load_default_scenario()
    every = scn.model_copy(update={"station": scn.station.model_copy(
        update={"weight_moment": "every_pose"})})
    assert "weight's moment at every pose" in every.summary()
    assert "weight" not in scn.summary()


def test_summary_says_when_rotations_are_planned_within_the_travel(tmp_path: Path) -> None:
    scn = load_default_scenario()
    on = scn.model_copy(update={"episode": scn.episode.model_copy(
        update={"plan_within_travel": True})})
    assert "tree rotations planned within the travel" in on.summary()
    assert "planned" not in scn.summary()
    message = _error(tmp_path, _with("episode", plan_within_travel="sometimes"))
    assert "episode.plan_within_travel = 'sometimes'" in message and "bool" in message
    # The lever model has no joint model to plan with: an error, not a switch that is ignored.
    message = _error(tmp_path, _with("episode", plan_within_travel=True, rotation_model="lever"))
    assert "episode.plan_within_travel = True" in message and "rotation_model: contact" in message


def test_summary_warns_when_an_initial_offset_is_beyond_the_travel() -> None:
    scn = load_default_scenario()  # offsets up to 0.6 mm per axis: 0.849 mm radially

    def travel(mm: float) -> str:
        return with_travel(scn, mm).summary()

    assert "warning" not in scn.summary() and "warning" not in travel(0.85)
    assert "warning: initial offsets reach 0.849 mm from the hole axis, beyond the stage's " \
           "0.8 mm of travel" in travel(0.8)


def with_travel(scn: Scenario, mm: float) -> Scenario:
    return scn.model_copy(update={"episode": scn.episode.model_copy(
        update={"shaft_travel_max_mm": mm})})


def test_a_default_the_joint_cannot_take_is_called_a_default(tmp_path: Path) -> None:
    """A minimal file for an M10 joint failed on the default tilt range (sized for the
    M12), a number the file never wrote, as if the user had: the message now says so; a
    value the file writes is blamed as before."""
    minimal = _write(tmp_path, {"name": "m10", "joint": {"bolt_size": "M10"}})
    with pytest.raises(ScenarioError, match=r"initial_pose\.tilt_max_deg = 3\.0: tilt the "
                       r"clearance cannot allow; expected at most 2\.862 deg, the max tilt "
                       r"of the 10 mm shank in the 11 mm hole through the 20 mm plate \(the "
                       r"file does not set tilt_max_deg: this is its default, for the default "
                       r"joint; set it for this joint\)$"):
        load_scenario(minimal)
    tilt = _write(tmp_path, {"name": "m10", "joint": {"bolt_size": "M10"},
                             "initial_pose": {"tilt_max_deg": 2.5}})
    with pytest.raises(ScenarioError, match=r"offset_max_mm = 0\.6: .* hole \(the file does "
                                            r"not set offset_max_mm: this is its default"):
        load_scenario(tilt)
    written = _write(tmp_path, {"name": "m10", "joint": {"bolt_size": "M10"},
                                "initial_pose": {"tilt_max_deg": 2.9}})
    with pytest.raises(ScenarioError, match=r"tilt_max_deg = 2\.9: .* 20 mm plate$"):
        load_scenario(written)


@pytest.mark.parametrize(("section", "fields", "warning"), [
    ("sensing", {"vision_bias_mm": 5.0}, r"the vision bias \(5 mm, 0 deg\) is as large as "
                                         r"the joint's play"),
    ("joint", {"plate_thickness_mm": 0.012}, r"the max tilt is 89\.5 deg: a 0\.012 mm plate "
                                             r"hardly guides the shank"),
    ("sensing", {"vision_noise_mm": 100.0}, r"the vision noise \(100 mm, 0\.05 deg\) is as large "
                                            r"as the joint's play \(0\.75 mm"),
    ("episode", {"max_shaft_move_mm": 50.0}, r"one move may take the shaft 50 mm, more than the "
                                             r"hole's diametral clearance \(1\.5 mm\)"),
    ("station", {"servo_v_max_mm_s": 0.0001}, r"the stage covers at most 5e-06 mm in a step"),
    ("initial_pose", {"tilt_max_deg": 0.05, "offset_max_mm": 0.0004},
     r"every initial pose is already within tolerance"),
    ("initial_pose", {"tilt_std_deg": 5.0}, r"initial_pose\.tilt_std_deg: the normal "
                                            r"distribution's only, ignored under uniform"),
])
def test_values_that_load_but_hardly_describe_a_station_are_warned_about(
        section: str, fields: dict[str, float], warning: str) -> None:
    """A unit slip (m as mm, mm as um) or a field that does nothing loads, as it may be
    meant; the summary that check-scenario and demo print warns about it."""
    scenario = Scenario.model_validate(_with(section, **fields))
    assert len(scenario.implausible()) == 1 + (section == "episode"), scenario.implausible()
    assert re.match(warning, scenario.implausible()[0])
    assert f"  warning: {scenario.implausible()[0]}" in scenario.summary().splitlines()


def test_no_shipped_scenario_is_warned_about() -> None:
    root = default_scenario_path().parent
    files = sorted(root.glob("*.yaml")) + sorted(root.glob("*/*.yaml"))
    scenarios = [load_scenario(f) for f in files if f.parent.name != "mappings"]
    assert len(scenarios) >= 12
    assert {s.name: s.implausible() for s in scenarios if s.implausible()} == {}
