"""Role bindings from mapping files: schema errors, FMU checks, and the swap itself."""

from __future__ import annotations

from pathlib import Path

import pytest

from twin.cli import main as cli
from twin.mapping import MappingError, check_binding, load_mapping, resolve_binding

MAPPINGS = Path(__file__).resolve().parents[2] / "scenarios" / "mappings"
GOOD = (MAPPINGS / "servoxy_identity.yaml").read_text()


def write(tmp_path: Path, text: str, name: str = "m.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_shipped_mapping_checks_out(fmu_dir: Path) -> None:
    binding = load_mapping(MAPPINGS / "servoxy_identity.yaml")
    assert binding.role == "servo" and binding.fmu_path.name == "ServoXY.fmu"
    check_binding(binding, communication_step_s=0.01)


def test_absent_variable(tmp_path: Path, fmu_dir: Path) -> None:
    path = write(tmp_path, GOOD.replace("variable: x_mm,", "variable: position_x,"))
    with pytest.raises(MappingError, match=r"m\.yaml: outputs\.x_mm -> 'position_x': no such "
                                           r"variable in ServoXY\.fmu"):
        check_binding(load_mapping(path))


def test_input_mapped_as_output(tmp_path: Path, fmu_dir: Path) -> None:
    path = write(tmp_path, GOOD.replace("x_mm: {variable: x_mm,", "x_mm: {variable: x_set_mm,"))
    with pytest.raises(MappingError, match=r"outputs\.x_mm -> 'x_set_mm' is an input of "
                                           r"ServoXY\.fmu; expected an output"):
        check_binding(load_mapping(path))


def test_unknown_parameter(tmp_path: Path, fmu_dir: Path) -> None:
    path = write(tmp_path, GOOD.replace("kp_per_s: 200.0", "gain: 200.0"))
    with pytest.raises(MappingError, match=r"parameters\.gain -> 'gain': no such variable"):
        check_binding(load_mapping(path))


def test_missing_fmu_file(tmp_path: Path) -> None:
    path = write(tmp_path, GOOD.replace('"{fmu_dir}/ServoXY.fmu"', "nowhere/Servo.fmu"))
    with pytest.raises(MappingError, match=r"m\.yaml: fmu = '.*nowhere/Servo\.fmu': file not "
                                           r"found"):
        check_binding(load_mapping(path))


def test_corrupt_fmu_zip(tmp_path: Path) -> None:
    (tmp_path / "Broken.fmu").write_bytes(b"this is not a zip archive")
    path = write(tmp_path, GOOD.replace('"{fmu_dir}/ServoXY.fmu"', "Broken.fmu"))
    with pytest.raises(MappingError, match=r"m\.yaml: fmu = '.*Broken\.fmu': not a valid zip"):
        check_binding(load_mapping(path))


@pytest.mark.parametrize(("old", "new", "message"), [
    ("role: servo", "role: spindle", r"role = 'spindle'"),
    ("  y_set_mm: {variable: y_set_mm, scale: 1.0}\n", "",
     r"inputs = \['x_set_mm'\]: the servo role needs 'y_set_mm' mapped"),
    ("x_set_mm: {variable: x_set_mm, scale: 1.0}", "z_set_mm: {variable: x_set_mm}",
     r"inputs\.z_set_mm = 'z_set_mm': not a servo input"),
    ("x_mm: {variable: x_mm, scale: 1.0}", "x_mm: {variable: x_mm, scale: 0.0}",
     r"outputs\.x_mm\.scale = 0\.0: expected a finite, non-zero unit factor"),
    ("communication_step_s: 0.01", "communication_step_s: -1", r"communication_step_s = -1"),
    ("inputs:", "imputs:", r"imputs"),
])
def test_schema_errors_name_file_and_field(tmp_path: Path, old: str, new: str,
                                           message: str) -> None:
    assert old in GOOD
    path = write(tmp_path, GOOD.replace(old, new))
    with pytest.raises(MappingError, match=message) as info:
        load_mapping(path)
    assert str(path) in str(info.value)


def test_malformed_yaml(tmp_path: Path) -> None:
    with pytest.raises(MappingError, match=r"m\.yaml: line 1, column 13: malformed YAML"):
        load_mapping(write(tmp_path, "role: [servo"))


def test_communication_step_must_match_the_scenario(fmu_dir: Path) -> None:
    with pytest.raises(MappingError, match=r"communication_step_s = 0\.01: expected the "
                                           r"scenario's plant\.communication_step_s = 0\.02"):
        check_binding(load_mapping(MAPPINGS / "servoxy_identity.yaml"),
                      communication_step_s=0.02)


def test_a_servo_mapping_cannot_play_the_bolt(tmp_path: Path) -> None:
    with pytest.raises(MappingError, match=r"role = 'servo': this mapping is used as the bolt"):
        resolve_binding("bolt", str(MAPPINGS / "servoxy_identity.yaml"), tmp_path, tmp_path)


def test_inspect_fmu_cli(fmu_dir: Path, capsys: pytest.CaptureFixture[str],
                         tmp_path: Path) -> None:
    fmu = fmu_dir / "ServoXY.fmu"
    assert cli(["inspect-fmu", str(fmu), "--mapping",
                str(MAPPINGS / "servoxy_identity.yaml")]) == 0
    out = capsys.readouterr().out
    assert "x_set_mm" in out and "OK as the servo" in out
    bad = write(tmp_path, GOOD.replace("variable: x_mm,", "variable: nope,"))
    assert cli(["inspect-fmu", str(fmu), "--mapping", str(bad)]) == 2
    assert "no such variable" in capsys.readouterr().err


@pytest.mark.parametrize(("vtype", "ok"), [("Float64", True), ("Real", True),
                                           ("Float32", False), ("Integer", False)])
def test_mapping_accepts_the_types_the_cosimulation_reads(vtype: str, ok: bool) -> None:
    """The mapping check and ``CoSimFMU.refs`` share one rule: a Float32 variable that the
    co-simulation cannot read is rejected when the mapping is checked, not mid-episode."""
    from types import SimpleNamespace

    from twin.mapping import _require

    fmu = SimpleNamespace(path=Path("V.fmu"),
                          variables={"x": SimpleNamespace(causality="output", type=vtype)})
    if ok:
        _require(fmu, "m.yaml", "outputs.x_mm", "x", "output")  # type: ignore[arg-type]
    else:
        with pytest.raises(MappingError, match=rf"outputs\.x_mm -> 'x' has type {vtype}"):
            _require(fmu, "m.yaml", "outputs.x_mm", "x", "output")  # type: ignore[arg-type]


CONTROLLER = """role: controller
fmu: controller.fmu
inputs:
  theta_xz_deg: {variable: pose.a}
  theta_yz_deg: {variable: pose.b}
  s_x_mm: {variable: pose.x, scale: 0.001}
  s_y_mm: {variable: pose.y, scale: 0.001}
outputs:
  x_set_mm: {variable: cmd.x, scale: 1000.0}
  y_set_mm: {variable: cmd.y, scale: 1000.0}
"""


def test_controller_mapping_needs_no_episode_parameters(tmp_path: Path) -> None:
    binding = load_mapping(write(tmp_path, CONTROLLER))
    assert binding.role == "controller" and binding.episode_parameters == {}
    # the context the twin offers a controller is passed on only where it is mapped
    assert binding.fmu_parameters({"clearance_mm": 0.5, "sample_period_s": 0.05}) == {}


def test_controller_mapping_needs_the_setpoints(tmp_path: Path) -> None:
    path = write(tmp_path, CONTROLLER.replace("  y_set_mm: {variable: cmd.y, scale: 1000.0}\n",
                                              ""))
    with pytest.raises(MappingError, match=r"outputs = \['x_set_mm'\]: the controller role "
                                           r"needs 'y_set_mm' mapped"):
        load_mapping(path)


def test_a_controller_has_no_default_fmu(tmp_path: Path) -> None:
    with pytest.raises(MappingError, match=r"plant\.controller_fmu = 'default': expected a "
                                           r"\.fmu file or a \.yaml mapping file"):
        resolve_binding("controller", "default", tmp_path, tmp_path)


def test_fmpy_validate_runs_once_per_version_of_an_fmu_file(
        tmp_path: Path, fmu_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every plant checks its FMUs, and ``fmpy validate`` of the bolt FMU takes 0.3-0.5 s:
    a process validates a file once, again only when the file changes, and its problems
    are an error each time."""
    import os
    import shutil

    import fmpy.validation

    calls: list[str] = []

    def validate(path: str) -> list[str]:
        calls.append(path)
        return ["a problem"] if len(calls) == 3 else []

    monkeypatch.setattr(fmpy.validation, "validate_fmu", validate)
    fmu = shutil.copy(fmu_dir / "ServoXY.fmu", tmp_path / "ServoXY.fmu")
    binding = load_mapping(write(tmp_path, GOOD.replace('"{fmu_dir}/ServoXY.fmu"',
                                                        f'"{fmu}"')))
    assert binding.fmu_path == Path(fmu)
    check_binding(binding)
    check_binding(binding)
    assert len(calls) == 1
    os.utime(fmu, ns=(0, os.stat(fmu).st_mtime_ns + 10**9))  # a new version of the file
    check_binding(binding)
    assert len(calls) == 2
    os.utime(fmu, ns=(0, os.stat(fmu).st_mtime_ns + 10**9))
    with pytest.raises(MappingError, match=r"m\.yaml: fmu ServoXY\.fmu fails fmpy validate: "
                                           "a problem"):
        check_binding(binding)


def test_fmu_dir_stands_for_the_built_fmus_in_a_scenarios_plant_field_too(
        tmp_path: Path, fmu_dir: Path) -> None:
    """A mapping file's ``{fmu_dir}`` placeholder worked there only; a scenario field
    written the same way named a path with the placeholder in it as not found."""
    binding = resolve_binding("servo", "{fmu_dir}/VendorServo.fmu", fmu_dir, tmp_path)
    assert binding.fmu_path == fmu_dir / "VendorServo.fmu"


def test_two_role_variables_mapped_to_one_fmu_variable_is_an_error(tmp_path: Path) -> None:
    """Two initial-pose parameters written to one FMU variable: the second overwrote the
    first without a word; two outputs read from one: one stood for the other."""
    path = write(tmp_path, GOOD.replace("variable: y_mm", "variable: x_mm"))
    with pytest.raises(MappingError, match=r"m\.yaml: outputs\.y_mm = 'x_mm': FMU variable "
                                           r"also mapped to outputs\.x_mm; expected a variable "
                                           r"of its own for each"):
        load_mapping(path)
