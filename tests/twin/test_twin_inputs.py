"""User input that must give one clear error (or be read right): YAML 1.2 floats, files that
are folders, devices, huge or not UTF-8, fixture bias and offset ranges the clearance cannot
allow, episode length, the plant checked by check-scenario, strict mapping values, pose
tables confined to the scenario's folder, and FMU extraction folders of killed processes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from twin import fmu as fmu_module
from twin import scenario as scenario_module
from twin.cli import main as cli
from twin.fmu import EXTRACT_PREFIX, CoSimFMU, _pid_namespace, sweep_stale_extractions
from twin.mapping import MappingError, check_binding, load_mapping
from twin.scenario import (
    ALLOW_OUTSIDE_TABLES_ENV,
    MAX_EPISODE_STEPS,
    ScenarioError,
    load_default_scenario,
    load_scenario,
)
from twin.yamlio import MAX_YAML_BYTES, show_value

REPO = Path(__file__).resolve().parents[2]
MAPPINGS = REPO / "scenarios" / "mappings"
POSES = REPO / "scenarios" / "poses" / "m12_measured.csv"


def _scenario(folder: Path, text: str, name: str = "s.yaml") -> Path:
    path = folder / name
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


def _mapping(folder: Path, fmu_dir: Path, old: str = "", new: str = "",
             name: str = "m.yaml") -> Path:
    text = (MAPPINGS / "servoxy_identity.yaml").read_text()
    text = text.replace('"{fmu_dir}/ServoXY.fmu"', f'"{fmu_dir}/ServoXY.fmu"')
    if old:
        assert old in text
        text = text.replace(old, new)
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path


def _cli_error(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    capsys.readouterr()
    assert cli(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "Traceback" not in err
    return err


# --- YAML 1.2 floats in scenarios and mappings -----------------------------------------------


@pytest.mark.parametrize(("text", "value"), [("1.0e6", 1e6), ("1.5e3", 1.5e3), ("2.e5", 2e5),
                                              ("1e-2", 0.01), ("-1E3", -1e3), (".5", 0.5)])
def test_yaml_floats_of_every_spelling_are_numbers(tmp_path: Path, text: str,
                                                   value: float) -> None:
    path = _scenario(tmp_path, f"name: f\nsensing:\n  vision_bias_mm: {text}\n")
    assert load_scenario(path).sensing.vision_bias_mm == value
    mapping = _mapping(tmp_path, Path("/fmus"), "x_set_mm, scale: 1.0}",
                       f"x_set_mm, scale: {text}}}")
    assert load_mapping(mapping).inputs["x_set_mm"].scale == value


# --- files that are not plain small UTF-8 files -----------------------------------------------


def test_a_mapping_file_that_is_not_utf8_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "latin1.yaml"
    path.write_bytes("role: servo\nfmu: Servo\xe9.fmu\n".encode("latin-1"))
    with pytest.raises(MappingError, match=r"latin1\.yaml: byte 23 is not UTF-8"):
        load_mapping(path)
    scenario = tmp_path / "s.yaml"
    scenario.write_bytes(b"name: caf\xe9\n")
    with pytest.raises(ScenarioError, match=r"s\.yaml: byte 10 is not UTF-8"):
        load_scenario(scenario)


def test_a_mapping_path_that_is_a_folder_is_one_error(tmp_path: Path, fmu_dir: Path,
                                                      capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    folder = tmp_path / "m.yaml"
    folder.mkdir()
    with pytest.raises(MappingError, match=r"m\.yaml: is a folder; expected a mapping file"):
        load_mapping(folder)
    capsys.readouterr()
    assert cli(["inspect-fmu", str(fmu_dir / "ServoXY.fmu"), "--mapping", str(folder)]) == 2
    assert "is a folder" in capsys.readouterr().err
    scenario = _scenario(tmp_path, "name: t\nplant:\n  servo_fmu: m.yaml\n")
    for args in (["demo", "--scenario", str(scenario), "--episodes", "1"],
                 ["check-scenario", str(scenario)]):
        err = _cli_error(args, capsys)
        assert f"{scenario}: plant.servo_fmu = 'm.yaml'" in err and "is a folder" in err


def test_devices_fifos_and_huge_files_are_refused_unread(tmp_path: Path) -> None:
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)  # reading it would block for ever
    with pytest.raises(ScenarioError, match=r"fifo\.yaml: is a FIFO; expected a scenario file"):
        load_scenario(fifo)
    with pytest.raises(MappingError, match=r"is a FIFO; expected a mapping file"):
        load_mapping(fifo)
    with pytest.raises(ScenarioError, match=r"null: is a character device"):
        load_scenario("/dev/null")
    huge = tmp_path / "huge.yaml"
    with open(huge, "wb") as f:
        f.truncate(MAX_YAML_BYTES + 1)
    with pytest.raises(ScenarioError, match=rf"huge\.yaml: {MAX_YAML_BYTES + 1} bytes; "
                                            rf"expected a scenario file of at most"):
        load_scenario(huge)


def test_an_alias_bomb_is_not_expanded_into_the_message(tmp_path: Path) -> None:
    lines = ["a0: &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 9)]
    path = _scenario(tmp_path, "name: bomb\n" + "\n".join(lines) + "\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)  # 10^9 elements if walked in full
    assert "a8 = [[[" in str(info.value) and len(str(info.value)) < 3000


# --- ranges the clearance or the episode cannot allow ------------------------------------------


def test_a_fixture_bias_beyond_the_clearance_names_the_file_and_the_bias(tmp_path: Path
                                                                          ) -> None:
    path = _scenario(tmp_path, "name: b\ninitial_pose:\n  bias_s_y_mm: -5.0\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert message.startswith(f"{path}: initial_pose.bias_s_y_mm = -5.0: fixture bias the "
                              "clearance cannot allow")
    assert "0.75 mm radial clearance" in message
    path = _scenario(tmp_path, "name: b\ninitial_pose:\n  bias_tilt_deg: 9.0\n  bias_s_x_mm: "
                               "0.1\n")
    with pytest.raises(ScenarioError, match=r"bias_s_x_mm = 0.1: fixture bias"):
        load_scenario(path)


def test_a_scenario_that_cannot_be_sampled_fails_at_load(tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch
                                                         ) -> None:
    monkeypatch.setattr(scenario_module, "MAX_DRAWS", 0)  # as if no draw ever fitted
    path = _scenario(tmp_path, "name: b\ninitial_pose:\n  bias_s_x_mm: 0.2\n")
    with pytest.raises(ScenarioError, match=rf"{path}: initial_pose.bias_s_x_mm = 0.2: "
                                            r"initial_pose: no feasible pose in 0 draws .* and "
                                            r"the fixture bias \(bias_s_x_mm = 0.2"):
        load_scenario(path)
    path = _scenario(tmp_path, "name: b\n")
    with pytest.raises(ScenarioError, match=r"initial_pose.offset_max_mm = 0.6: initial_pose: "
                                            r"no feasible pose"):
        load_scenario(path)


def test_an_offset_range_beyond_the_clearance_is_refused(tmp_path: Path) -> None:
    path = _scenario(tmp_path, "name: o\ninitial_pose:\n  offset_max_mm: 0.8\n")
    with pytest.raises(ScenarioError, match=r"initial_pose.offset_max_mm = 0.8: offset the "
                                            r"clearance cannot allow; expected at most 0.75 mm"):
        load_scenario(path)
    load_scenario(_scenario(tmp_path, "name: o\ninitial_pose:\n  offset_max_mm: 0.75\n"))


def test_max_steps_has_an_upper_bound(tmp_path: Path) -> None:
    path = _scenario(tmp_path, "name: m\nepisode:\n  max_steps: 1000000000\n")
    with pytest.raises(ScenarioError, match=rf"episode.max_steps = 1000000000: expected less "
                                            rf"than or equal to {MAX_EPISODE_STEPS}"):
        load_scenario(path)
    path = _scenario(tmp_path, f"name: m\nepisode:\n  max_steps: {MAX_EPISODE_STEPS}\n")
    assert load_scenario(path).episode.max_steps == MAX_EPISODE_STEPS


@pytest.mark.parametrize("name", ["../up", "/abs", "a\\b", "tab\there", ".", "x" * 101])
def test_a_name_that_would_make_odd_file_names_is_refused(tmp_path: Path, name: str) -> None:
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump({"name": name}), encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"name = .*: expected a plain name"):
        load_scenario(path)


# --- check-scenario checks the plant -------------------------------------------------------


def _me_only_fmu(path: Path) -> Path:
    xml = ('<?xml version="1.0" encoding="UTF-8"?><fmiModelDescription fmiVersion="2.0" '
           'modelName="Tiny" guid="{tiny}"><ModelExchange modelIdentifier="Tiny"/>'
           '<ModelVariables/><ModelStructure/></fmiModelDescription>')
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("modelDescription.xml", xml)
        zf.writestr("binaries/linux64/Tiny.so", b"\x7fELF")
    return path


def test_check_scenario_checks_the_plant(tmp_path: Path, fmu_dir: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "text.fmu").write_text("not a zip")
    _me_only_fmu(tmp_path / "me.fmu")
    _mapping(tmp_path, fmu_dir, "variable: x_mm,", "variable: nothere,", "absent.yaml")
    _mapping(tmp_path, fmu_dir, "x_mm: {variable: x_mm, scale: 1.0}",
             "x_mm: {variable: x_mm, scale: 0}", "scale0.yaml")
    cases = {"missing.fmu": "missing.fmu': file not found",
             "text.fmu": "text.fmu: not a valid zip archive",
             "me.fmu": "me.fmu: not a co-simulation FMU (only Model Exchange)",
             "absent.yaml": "outputs.x_mm -> 'nothere': no such variable in ServoXY.fmu",
             "scale0.yaml": "outputs.x_mm.scale = 0.0: expected a finite, non-zero unit factor"}
    for spec, problem in cases.items():
        path = _scenario(tmp_path, f"name: t\nplant:\n  servo_fmu: {spec}\n")
        err = _cli_error(["check-scenario", str(path)], capsys)
        assert f"{path}: plant.servo_fmu = {spec!r}: " in err and problem in err, err
        assert cli(["check-scenario", "--no-plant-check", str(path)]) == 0
    good = _mapping(tmp_path, fmu_dir)
    path = _scenario(tmp_path, f"name: t\nplant:\n  servo_fmu: {good.name}\n")
    assert cli(["check-scenario", str(path)]) == 0


@pytest.mark.parametrize("value", ["carried", "1", "true"])
def test_a_bad_weight_moment_names_file_field_value_and_choices(
        value: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _scenario(tmp_path, f"name: t\nstation:\n  weight_moment: {value}\n")
    err = _cli_error(["check-scenario", "--no-plant-check", str(path)], capsys)
    assert f"{path}: station.weight_moment = " in err
    assert "expected 'as_placed' or 'every_pose'" in err, err


def test_check_scenario_initialises_the_plant(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """Opening the FMUs cannot show a model that raises on initialisation (a stale compiled
    law): check-scenario resets the plant once, and such a failure is its error line."""
    from twin.fmu import FMUFatal
    from twin.plant import FmuPlant

    path = _scenario(tmp_path, "name: t\n")
    assert cli(["check-scenario", str(path)]) == 0

    def fatal(self: FmuPlant, pose: object) -> None:
        raise FMUFatal("bolt", "fmi2ExitInitializationMode", 4, "contact law is stale")

    monkeypatch.setattr(FmuPlant, "reset", fatal)
    err = _cli_error(["check-scenario", str(path)], capsys)
    assert f"{path}: the plant does not initialise at the initial pose (theta_xz_deg " in err
    assert "): bolt: fmi2ExitInitializationMode returned Fatal: contact law is stale" in err, err
    assert cli(["check-scenario", "--no-plant-check", str(path)]) == 0


# --- mapping values are what they say -------------------------------------------------------


@pytest.mark.parametrize(("old", "new", "message"), [
    ("x_mm: {variable: x_mm, scale: 1.0}", "x_mm: {variable: x_mm, scale: true}",
     r"outputs\.x_mm\.scale = True: expected a valid number"),
    ("x_mm: {variable: x_mm, scale: 1.0}", 'x_mm: {variable: x_mm, scale: "0.5"}',
     r"outputs\.x_mm\.scale = '0\.5': expected a valid number"),
    ("x_mm: {variable: x_mm, scale: 1.0}", "x_mm: {variable: x_mm, scale: .nan}",
     r"outputs\.x_mm\.scale = nan: expected a finite number"),
    ("kp_per_s: 200.0", "kp_per_s: .inf", r"parameters\.kp_per_s = inf: expected a finite"),
    ("kp_per_s: 200.0", "kp_per_s: yes", r"parameters\.kp_per_s = True: expected a valid "
                                         r"number"),
    ("kp_per_s: 200.0", "kp_per_s: '200'", r"parameters\.kp_per_s = '200': expected a valid "
                                           r"number"),
    ("role: servo", "role: 7", r"role = 7: expected 'servo', 'bolt' or 'controller'"),
    ("inputs:", "inpts:", r"inpts = .*unknown field; did you mean 'inputs'\? expected one of: "
                          r"role, fmu"),
])
def test_mapping_values_are_not_coerced(tmp_path: Path, fmu_dir: Path, old: str, new: str,
                                        message: str) -> None:
    with pytest.raises(MappingError, match=message) as info:
        load_mapping(_mapping(tmp_path, fmu_dir, old, new))
    assert str(tmp_path / "m.yaml") in str(info.value)


def test_a_parameter_outside_the_range_the_fmu_declares(tmp_path: Path, fmu_dir: Path) -> None:
    binding = load_mapping(_mapping(tmp_path, fmu_dir, "kp_per_s: 200.0", "kp_per_s: -200.0"))
    with pytest.raises(MappingError, match=r"m\.yaml: parameters\.kp_per_s = -200\.0: expected "
                                           r"at least 0, the min ServoXY\.fmu declares"):
        check_binding(binding)
    # x0_mm declares no range: a negative start position is fine
    binding = load_mapping(_mapping(tmp_path, fmu_dir, "kp_per_s: 200.0",
                                    "kp_per_s: 200.0\n  x0_mm: -1.5"))
    check_binding(binding)


# --- pose tables stay inside the scenario's folder ------------------------------------------


def _table_scenario(folder: Path, table: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    return _scenario(folder, f"name: t\ninitial_pose:\n  distribution: table\n  table: "
                             f"'{table}'\n")


@pytest.fixture
def no_outside_tables(monkeypatch: pytest.MonkeyPatch) -> pytest.MonkeyPatch:
    monkeypatch.delenv(ALLOW_OUTSIDE_TABLES_ENV, raising=False)  # and restored afterwards
    return monkeypatch


def test_a_pose_table_outside_the_scenario_folder_is_refused(
        tmp_path: Path, no_outside_tables: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    secret = tmp_path / "secret.csv"
    secret.write_text("theta_xz_deg,top_secret_column\n1,hunter2\n")
    inside = tmp_path / "scn" / "poses"
    inside.mkdir(parents=True)
    (inside / "p.csv").write_bytes(POSES.read_bytes())
    (inside / "link.csv").symlink_to(secret)
    assert load_scenario(_table_scenario(tmp_path / "scn", "poses/p.csv")).pose_table() \
        is not None
    assert load_scenario(_table_scenario(tmp_path / "scn", "poses/../poses/p.csv"))
    for table in (str(secret), "../secret.csv", "poses/link.csv", "/dev/zero"):
        path = _table_scenario(tmp_path / "scn", table)
        with pytest.raises(ScenarioError) as info:
            load_scenario(path)
        message = str(info.value)
        assert message.startswith(f"{path}: initial_pose.table = {show_value(table)}: ")
        assert "outside the scenario's folder" in message and "--allow-outside-tables" in message
        assert "secret_column" not in message and "hunter2" not in message
    path = _table_scenario(tmp_path / "scn", str(secret))
    err = _cli_error(["check-scenario", "--no-plant-check", str(path)], capsys)
    assert "outside the scenario's folder" in err
    # the flag (or the environment variable) lets it through; the table is then checked
    err = _cli_error(["check-scenario", "--no-plant-check", "--allow-outside-tables",
                      str(path)], capsys)
    assert "pose table lacks column(s) theta_yz_deg" in err
    assert os.environ[ALLOW_OUTSIDE_TABLES_ENV] == "1"
    (tmp_path / "ok.csv").write_bytes(POSES.read_bytes())
    assert load_scenario(_table_scenario(tmp_path / "scn", "../ok.csv")).pose_table() \
        is not None


def test_pose_tables_that_are_devices_or_huge_are_refused_unread(
        tmp_path: Path, no_outside_tables: pytest.MonkeyPatch) -> None:
    os.mkfifo(tmp_path / "fifo.csv")
    with pytest.raises(ScenarioError, match=r"fifo\.csv: is a FIFO; expected a pose table"):
        load_scenario(_table_scenario(tmp_path, "fifo.csv"))
    with open(tmp_path / "huge.csv", "wb") as f:
        f.truncate(scenario_module.MAX_TABLE_BYTES + 1)
    with pytest.raises(ScenarioError, match=r"huge\.csv: 50000001 bytes; expected a pose "
                                            r"table of at most 50000000 bytes"):
        load_scenario(_table_scenario(tmp_path, "huge.csv"))
    frame = pd.read_csv(POSES)
    frame.to_parquet(tmp_path / "p.parquet")
    no_outside_tables.setattr(scenario_module, "MAX_TABLE_ROWS", 10)
    for name in ("p.parquet", "p.csv"):
        if name == "p.csv":
            frame.to_csv(tmp_path / name, index=False)
        with pytest.raises(ScenarioError, match=r"pose table has .*rows; expected at most 10"):
            load_scenario(_table_scenario(tmp_path, name))


def test_a_pose_table_error_does_not_echo_the_file(tmp_path: Path,
                                                   no_outside_tables: pytest.MonkeyPatch
                                                   ) -> None:
    wide = ",".join(f"column_{i}_" + "x" * 50 for i in range(30))
    (tmp_path / "wide.csv").write_text(wide + "\n" + ",".join("1" * 30) + "\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(_table_scenario(tmp_path, "wide.csv"))
    message = str(info.value)
    assert "and 22 more" in message and "column_29" not in message and len(message) < 800


# --- FMU extraction folders of killed processes ------------------------------------------


@pytest.fixture
def private_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A temp dir of this test alone, so no other process's folders are ever touched."""
    folder = tmp_path / "tmp"
    folder.mkdir()
    monkeypatch.setenv("TMPDIR", str(folder))
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_the_sweep_removes_only_dead_processes_folders(private_tmp: Path) -> None:
    ns = _pid_namespace()
    dead = private_tmp / f"{EXTRACT_PREFIX}{_dead_pid()}-{ns}-ServoXY-abc"
    alive = private_tmp / f"{EXTRACT_PREFIX}{os.getppid()}-{ns}-ServoXY-def"
    mine = private_tmp / f"{EXTRACT_PREFIX}{os.getpid()}-{ns}-ServoXY-ghi"
    other_ns = private_tmp / f"{EXTRACT_PREFIX}{_dead_pid()}-{ns + 1}-ServoXY-jkl"
    unrelated = private_tmp / "ServoXY-mno"
    for folder in (dead, alive, mine, other_ns, unrelated):
        (folder / "binaries").mkdir(parents=True)
    target = private_tmp / "keep"
    target.mkdir()
    link = private_tmp / f"{EXTRACT_PREFIX}{_dead_pid()}-{ns}-ServoXY-lnk"
    link.symlink_to(target)
    assert sweep_stale_extractions() == [dead]
    assert not dead.exists()
    assert all(p.exists() for p in (alive, mine, other_ns, unrelated, link, target))


def test_a_killed_process_leaves_a_folder_that_the_next_one_removes(
        private_tmp: Path, servo_fmu_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    code = ("import os, signal, sys; from twin.fmu import CoSimFMU; "
            "f = CoSimFMU(sys.argv[1]); print(f.unzip_dir, flush=True); "
            "os.kill(os.getpid(), signal.SIGKILL)")
    env = {**os.environ, "TMPDIR": str(private_tmp)}
    out = subprocess.run([sys.executable, "-c", code, str(servo_fmu_path)], env=env, cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == -signal.SIGKILL
    left = Path(out.stdout.strip())
    assert left.parent == private_tmp and left.name.startswith(EXTRACT_PREFIX)
    assert (left / "modelDescription.xml").is_file()  # kill -9: no clean-up ran
    monkeypatch.setattr(fmu_module, "_swept", False)  # as in a process that starts now
    with CoSimFMU(servo_fmu_path) as fmu:  # its first extraction sweeps
        assert not left.exists()
        assert fmu.unzip_dir.name.startswith(f"{EXTRACT_PREFIX}{os.getpid()}-")
    assert list(private_tmp.iterdir()) == []


def test_default_scenario_still_samples_its_range() -> None:
    scn = load_default_scenario()
    poses = np.array([scn.sample_initial_pose(np.random.default_rng(s)) for s in range(50)])
    assert np.abs(poses[:, 2:]).max() > 0.3


def test_a_field_given_twice_is_an_error_not_the_last_value(tmp_path: Path) -> None:
    path = tmp_path / "dup.yaml"
    path.write_text("name: dup\njoint:\n  plate_thickness_mm: 20\n  plate_thickness_mm: 5\n")
    with pytest.raises(ScenarioError, match=r"dup\.yaml: line 4, column 3: .*key "
                                            r"'plate_thickness_mm' given twice \(first at "
                                            r"line 3\)"):
        load_scenario(path)
    # anchors and merge keys still work: a merged key is not a repeated one
    from twin.yamlio import YamlLoader

    text = "base: &b {a: 1, b: 2}\nderived: {<<: *b, b: 3}\n"
    assert yaml.load(text, Loader=YamlLoader)["derived"] == {"a": 1, "b": 3}


def test_an_unknown_field_suggests_the_nearest_one(tmp_path: Path) -> None:
    path = tmp_path / "typo.yaml"
    path.write_text("name: typo\njoint:\n  plate_thicknes_mm: 20\n")
    with pytest.raises(ScenarioError, match=r"joint\.plate_thicknes_mm = 20: unknown field; "
                                            r"did you mean 'plate_thickness_mm'\? expected "
                                            r"one of: bolt_size"):
        load_scenario(path)
    far = tmp_path / "far.yaml"  # nothing near: no guess, just the list
    far.write_text("name: far\njoint:\n  colour: red\n")
    with pytest.raises(ScenarioError, match=r"colour = 'red': unknown field; expected one of"):
        load_scenario(far)
