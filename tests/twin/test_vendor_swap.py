"""A vendor servo FMU swapped in by a mapping file only gives the same episodes, and FMU
faults end episodes with a reason instead of crashing the run."""

from __future__ import annotations

import functools
import re
import subprocess
import sys
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from agent.cli import main as agent_cli
from twin.cli import main as cli
from twin.controllers import control
from twin.env import BoltPostureEnv
from twin.fmu import CoSimFMU
from twin.scenario import load_default_scenario, load_scenario
from twin.vector import ProcessVectorEnv

ROOT = Path(__file__).resolve().parents[2]
VENDOR = ROOT / "scenarios" / "vendor" / "m12_vendor_servo.yaml"


def episode(env: BoltPostureEnv, seed: int) -> tuple[list[tuple[float, ...]], dict]:
    obs, info = env.reset(seed=seed)
    poses = []
    for _ in range(env.scenario.episode.max_steps):
        obs, _, terminated, truncated, info = env.step(control("rule", obs, env.layout))
        poses.append(info["pose"])
        if terminated or truncated:
            break
    return poses, info


def test_vendor_servo_by_mapping_gives_the_same_episodes(fmu_dir: Path) -> None:
    default = BoltPostureEnv(load_default_scenario(), plant="fmu")
    vendor = BoltPostureEnv(load_scenario(VENDOR), plant="fmu")
    assert vendor.plant.servo.fmu_path.name == "VendorServo.fmu"
    assert vendor.plant.sim.components["servo"].fmi_version == "3.0"
    for seed in (0, 1, 2):
        a, info_a = episode(default, seed)
        b, info_b = episode(vendor, seed)
        assert len(a) == len(b) and info_a["success"] == info_b["success"]
        # Unit conversion changes the servo positions by ~1e-13 mm; the bolt's Newton
        # (Jacobian reuse) turns that into at most ~1e-6 deg / mm.
        np.testing.assert_allclose(np.array(a), np.array(b), rtol=0, atol=1e-5)
    default.close()
    vendor.close()


def test_inspect_fmu_with_the_vendor_mapping(fmu_dir: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    mapping = ROOT / "scenarios" / "mappings" / "vendor_servo.yaml"
    assert cli(["inspect-fmu", str(fmu_dir / "VendorServo.fmu"), "--mapping",
                str(mapping)]) == 0
    out = capsys.readouterr().out
    assert "FMI 3.0" in out and "axis1.target_m (scale 0.001)" in out


def test_the_demo_names_the_fmus_the_mapping_binds(fmu_dir: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    assert cli(["demo", "--scenario", str(VENDOR), "--episodes", "1", "--plant", "fmu"]) == 0
    assert "plant: fmu (VendorServo.fmu + BoltExudyn.fmu via FMPy)" in capsys.readouterr().out


def test_a_plant_that_does_not_initialise_is_one_error_line(
        fmu_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A mapping parameter the FMU refuses when it initialises (VendorServo declares a gain
    of at least 0 and wants more than 0): each command ends with one line naming the
    scenario file and the pose. The FMU's own message comes first, as it logged it (an FMU
    that aborts the process next has no other way to say why)."""
    mapping = tmp_path / "servo.yaml"
    mapping.write_text((ROOT / "scenarios" / "mappings" / "vendor_servo.yaml").read_text()
                       .replace("gain_1_s: 200.0", "gain_1_s: 0.0"))
    scenario = tmp_path / "zero_gain.yaml"
    scenario.write_text(VENDOR.read_text().replace("../mappings/vendor_servo.yaml", "servo.yaml"))
    line = (rf"error: {re.escape(str(scenario))}: the plant does not initialise at the initial "
            r"pose \(theta_xz_deg \S+, theta_yz_deg \S+, s_x_mm \S+, s_y_mm \S+\): servo: "
            r"fmi3ExitInitializationMode returned Error at t = 0 s: gain_1_s = 0 must be "
            r"finite and > 0")
    # the whole stderr of a command (pytest's log capture would take the FMU's line)
    proc = subprocess.run([sys.executable, "-m", "agent.cli", "demo", "--scenario",
                           str(scenario), "--episodes", "1"], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)
    logged, error = proc.stderr.strip().split("\n")
    assert proc.returncode == 2 and re.fullmatch(line, error), proc.stderr
    assert logged == ("servo [Error] logStatusError: fmi3ExitInitializationMode: gain_1_s = 0 "
                      "must be finite and > 0")
    for args in (["check-scenario", str(scenario)],
                 ["evaluate", "--policy", "geometric", "--scenarios", str(scenario),
                  "--episodes", "1", "--workers", "0", "--no-progress",
                  "--out", str(tmp_path / "eval")]):
        assert agent_cli(args) == 2
        assert re.fullmatch(line, capsys.readouterr().err.strip()), args


IDENTITY_SERVO = ROOT / "scenarios" / "mappings" / "servoxy_identity.yaml"
M24 = ROOT / "scenarios" / "heldout" / "m24_coarse_normal.yaml"


def scenario_with(tmp_path: Path, base: Path, **replace: str) -> Path:
    """``base`` with texts replaced, in tmp_path (the paths it names are absolute or
    unused); ``plant`` is a ``plant`` section for a file that has none."""
    text = base.read_text()
    plant = replace.pop("plant", "")
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new)
    text += f"plant:\n  {plant}\n" if plant else ""
    path = tmp_path / "scenario.yaml"
    path.write_text(text)
    return path


def bolt_identity(tmp_path: Path, fmu_dir: Path) -> Path:
    """The shipped bolt FMU bound by a mapping file of its own names (no parameters)."""
    path = tmp_path / "bolt_identity.yaml"
    path.write_text(
        f"role: bolt\nfmu: {fmu_dir / 'BoltExudyn.fmu'}\ninputs:\n"
        "  shaft_x_mm: {variable: shaft_x_mm}\n  shaft_y_mm: {variable: shaft_y_mm}\n"
        "outputs:\n" + "".join(f"  {n}: {{variable: {n}}}\n" for n in (
            "theta_xz_deg", "theta_yz_deg", "s_x_mm", "s_y_mm", "wall_force_n",
            "bearing_force_n", "wall_penetration_mm"))
        + "episode_parameters:\n" + "".join(f"  {n}: {{variable: {n}}}\n" for n in (
            "theta_xz0_deg", "theta_yz0_deg", "s_x0_mm", "s_y0_mm")))
    return path


def test_the_shipped_bolt_by_a_mapping_runs_the_scenarios_joint(tmp_path: Path,
                                                                fmu_dir: Path) -> None:
    """A mapping of an FMU with the shipped parameters gets the scenario's joint (it got
    the FMU's defaults, an M12 joint, under an M24 scenario; its poses then hit the wall)."""
    mapped = scenario_with(tmp_path, M24, plant=f"bolt_fmu: {bolt_identity(tmp_path, fmu_dir)}")
    default = BoltPostureEnv(load_scenario(M24), plant="fmu")
    bound = BoltPostureEnv(load_scenario(mapped), plant="fmu")
    try:
        assert bound.plant.bolt.source.endswith("bolt_identity.yaml")
        for seed in (0, 1):
            assert episode(default, seed)[0] == episode(bound, seed)[0]
    finally:
        default.close()
        bound.close()


def test_a_mapping_may_not_contradict_the_scenarios_servo(
        tmp_path: Path, fmu_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The identity mapping sets kp 200 1/s; the station says 50: one error, not an FMU that
    runs one servo while the policy's observation and the in-process plant assume another."""
    mapped = {"servo_fmu: default": f"servo_fmu: {IDENTITY_SERVO}"}
    path = scenario_with(tmp_path, ROOT / "scenarios" / "default.yaml", **mapped,
                         **{"servo_kp_per_s: 200.0": "servo_kp_per_s: 50.0"})
    assert cli(["check-scenario", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"{path}: plant.servo_fmu = " in err
    assert ("parameters.kp_per_s = 200.0: the twin gives ServoXY.fmu kp_per_s = 50.0 "
            "(station.servo_kp_per_s)") in err
    # agreeing values are fine: the shipped scenario with the identity mapping
    ok = scenario_with(tmp_path, ROOT / "scenarios" / "default.yaml", **mapped)
    assert cli(["check-scenario", str(ok)]) == 0


@pytest.mark.parametrize(("parameter", "message"), [
    ("friction_wall: 0.3", "parameters.friction_wall = 0.3: the twin gives BoltExudyn.fmu "
     "friction_wall = 0.15 (joint.friction_wall)"),
    # a fixed initial tilt would overwrite (or be overwritten by) each episode's draw
    ("theta_xz0_deg: 0.0", "parameters.theta_xz0_deg = 0.0: the twin sets theta_xz0_deg "
     "every episode"),
])
def test_a_bolt_mapping_may_not_contradict_what_the_twin_sets(
        tmp_path: Path, fmu_dir: Path, capsys: pytest.CaptureFixture[str], parameter: str,
        message: str) -> None:
    mapping = bolt_identity(tmp_path, fmu_dir)
    mapping.write_text(mapping.read_text() + f"parameters:\n  {parameter}\n")
    path = scenario_with(tmp_path, ROOT / "scenarios" / "default.yaml",
                         **{"bolt_fmu: default": f"bolt_fmu: {mapping}"})
    assert cli(["check-scenario", str(path)]) == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize(("output", "message"), [
    # deg read as rad: every tilt 57 times too small, every episode a "success"
    ("theta_xz_deg: {variable: theta_xz_deg, scale: 0.0174533}",
     r"outputs\.theta_xz_deg \(variable 'theta_xz_deg' x scale 0\.0174533\) reads "
     r"[-0-9.e]+ right after the bolt was set to theta_xz0_deg = [-0-9.e]+: expected the "
     r"pose it was set to"),
    # a force read as an offset
    ("s_y_mm: {variable: wall_force_n}", r"outputs\.s_y_mm \(variable 'wall_force_n' x scale "
     r"1\) reads 0 right after the bolt was set to s_y0_mm = "),
])
def test_a_bolt_mapping_that_misreads_the_pose_is_an_error(
        tmp_path: Path, fmu_dir: Path, capsys: pytest.CaptureFixture[str], output: str,
        message: str) -> None:
    """The bolt FMU must report the pose it was just set to: a mapping with a wrong output
    scale or variable passed every check, and the demo reported a tilted bolt corrected."""
    mapping = bolt_identity(tmp_path, fmu_dir)
    name = output.split(":")[0]
    text = mapping.read_text().replace(f"  {name}: {{variable: {name}}}", f"  {output}")
    if "wall_force_n}" in output:  # the optional output it took, unmapped (one each)
        text = text.replace("  wall_force_n: {variable: wall_force_n}\n", "")
    mapping.write_text(text)
    path = scenario_with(tmp_path, ROOT / "scenarios" / "default.yaml",
                         **{"bolt_fmu: default": f"bolt_fmu: {mapping}"})
    assert cli(["check-scenario", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}: the plant does not initialise at the initial pose")
    assert re.search(f"{mapping}: {message}", err), err
    assert "Traceback" not in err and err.count("\n") == 1


def test_a_misread_axis_that_starts_at_zero_ends_the_episode_as_a_plant_error(
        tmp_path: Path, fmu_dir: Path) -> None:
    """Tilt-only initial errors: every reset sets s_x = 0, which a x 1000 output reads as 0
    too, so the reset's check passes; the first move then reads the head hundreds of mm
    through the wall, and the episode ends as a plant error naming the mapping (the demo
    used to report an offset of 601 mm as an uncorrected episode)."""
    mapping = bolt_identity(tmp_path, fmu_dir)
    mapping.write_text(mapping.read_text().replace(
        "  s_x_mm: {variable: s_x_mm}", "  s_x_mm: {variable: s_x_mm, scale: 1000.0}"))
    path = scenario_with(tmp_path, ROOT / "scenarios" / "default.yaml",
                         **{"bolt_fmu: default": f"bolt_fmu: {mapping}",
                            "offset_max_mm: 0.6": "offset_max_mm: 0.0"})
    env = BoltPostureEnv(load_scenario(path), action_type="shaft", plant="fmu")
    try:
        env.reset(seed=0)
        *_, truncated, info = env.step(np.array([0.5, 0.0], np.float32))
    finally:
        env.close()
    assert truncated and info["failure"] == "plant_error"
    assert re.match(rf"{re.escape(str(mapping))}: the plant reports a pose the joint cannot "
                    r"hold \(.*s_x_mm [-0-9.]+, .*: the shank [0-9.]+ mm through the hole "
                    r"wall, more than 0\.287\): a wrong output scale or variable in the "
                    r"mapping\?", info["error"]), info["error"]


def test_a_bolt_mapping_without_the_wall_force_is_warned_about(
        tmp_path: Path, fmu_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """wall_force_n is optional, but without it the wall force reads 0 and no episode can
    end as a jam: the same FMU jammed under the full mapping and pushed on under this one."""
    mapping = bolt_identity(tmp_path, fmu_dir)
    full = scenario_with(tmp_path, ROOT / "scenarios" / "default.yaml",
                         **{"bolt_fmu: default": f"bolt_fmu: {mapping}"})
    assert cli(["check-scenario", str(full)]) == 0
    assert "warning" not in capsys.readouterr().out
    mapping.write_text(mapping.read_text().replace("  wall_force_n: {variable: wall_force_n}\n",
                                                   ""))
    assert cli(["check-scenario", str(full)]) == 0
    assert (f"  warning: {mapping}: no outputs.wall_force_n: the wall force reads 0, so no "
            "episode can end as a jam") in capsys.readouterr().out


def test_a_bolt_that_settles_a_little_as_it_initialises_is_accepted(
        tmp_path: Path, fmu_dir: Path) -> None:
    """Within 1 % (and 0.01 deg or mm) of the pose it was set to: a vendor model may settle
    a little at initialisation; 5 % off is refused."""
    for scale, code in ((1.005, 0), (1.05, 2)):
        mapping = bolt_identity(tmp_path, fmu_dir)
        mapping.write_text(mapping.read_text().replace(
            "  s_x_mm: {variable: s_x_mm}", f"  s_x_mm: {{variable: s_x_mm, scale: {scale}}}"))
        path = scenario_with(tmp_path, ROOT / "scenarios" / "default.yaml",
                             **{"bolt_fmu: default": f"bolt_fmu: {mapping}"})
        assert cli(["check-scenario", str(path)]) == code, scale


def test_a_fmu_with_part_of_the_shipped_parameters_is_an_error(
        tmp_path: Path, fmu_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A ServoXY rebuild that renamed kp_per_s: the twin cannot set it; a mapping that
    sets the FMU's own parameters, or all of the shipped ones, is needed."""
    renamed = tmp_path / "Renamed.fmu"
    with zipfile.ZipFile(fmu_dir / "ServoXY.fmu") as src, zipfile.ZipFile(renamed, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                data = data.replace(b'name="kp_per_s"', b'name="gain_per_s"')
            dst.writestr(item, data)
    path = scenario_with(tmp_path, ROOT / "scenarios" / "default.yaml",
                         **{"servo_fmu: default": f"servo_fmu: {renamed}"})
    assert cli(["check-scenario", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"{path}: plant.servo_fmu = " in err
    assert ("Renamed.fmu declares 5 of the 6 parameters of the shipped servo FMU, not "
            "kp_per_s") in err


def test_the_in_process_plant_refuses_a_scenario_that_binds_fmus(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """It would run the twin's own servo in the vendor's place, silently."""
    with pytest.raises(ValueError, match=r"m12_vendor_servo\.yaml: plant\.servo_fmu = "
                       r"'\.\./mappings/vendor_servo\.yaml': the in-process plant runs"):
        BoltPostureEnv(load_scenario(VENDOR), plant="inprocess")
    with pytest.raises(ValueError, match=r"m12_vendor_servo\.yaml: plant\.servo_fmu"):
        BoltPostureEnv([load_default_scenario(), load_scenario(VENDOR)], plant="inprocess")
    assert cli(["demo", "--scenario", str(VENDOR), "--plant", "inprocess"]) == 2
    assert "use the FMU plant (--plant fmu)" in capsys.readouterr().err
    out = tmp_path / "eval"
    assert agent_cli(["evaluate", "--policy", "rule", "--scenarios", str(VENDOR),
                      "--episodes", "1", "--plant", "inprocess", "--out", str(out),
                      "--no-progress"]) == 2
    assert "use the FMU plant (--plant fmu)" in capsys.readouterr().err
    assert not out.exists()
    typo = scenario_with(tmp_path, ROOT / "scenarios" / "default.yaml",
                         **{"servo_fmu: default": "servo_fmu: Default"})
    for plant in ("inprocess", "fmu"):  # the same message, the field named once
        assert cli(["demo", "--scenario", str(typo), "--plant", plant]) == 2
        assert capsys.readouterr().err == (
            f"error: {typo}: plant.servo_fmu = 'Default': expected 'default', a .fmu file or "
            "a .yaml mapping file\n")


class FaultyPlantEnv(BoltPostureEnv):
    """The twin with the Faulty FMU co-stepped alongside: its faults hit the episode."""

    def __init__(self, fmu: str, kind: int, fault_time_s: float) -> None:
        super().__init__(plant="inprocess")
        self.faulty = CoSimFMU(fmu, "faulty")
        self.kind, self.fault_time = kind, fault_time_s

    def reset(self, *, seed=None, options=None):  # type: ignore[no-untyped-def]
        out = super().reset(seed=seed, options=options)
        if self.faulty.instantiated:
            self.faulty.reset()
        else:
            self.faulty.instantiate()
        self.faulty.setup(0.0, {"fault_kind": self.kind, "fault_time_s": self.fault_time})
        self.t = 0.0
        return out

    def step(self, action):  # type: ignore[no-untyped-def]
        original = self.plant.step

        def step_with_faulty(set_mm):  # type: ignore[no-untyped-def]
            out = original(set_mm)
            self.faulty.do_step(self.t, 0.05)
            self.t += 0.05
            (y,) = self.faulty.get_real(["y"])  # a NaN output poisons the posture read
            return out if np.isfinite(y) else replace(out, pose=out.pose._replace(
                theta_xz_deg=float("nan")))

        self.plant.step = step_with_faulty
        try:
            return super().step(action)
        finally:
            self.plant.step = original


@pytest.mark.parametrize(("kind", "reason"), [(1, "Discard"), (2, "Error"), (3, "non-finite"),
                                              (4, "Fatal")])
def test_fmu_faults_truncate_the_episode_with_a_reason(fmu_dir: Path, kind: int,
                                                       reason: str) -> None:
    env = FaultyPlantEnv(str(fmu_dir / "Faulty.fmu"), kind, fault_time_s=0.1)
    env.reset(seed=0)
    steps = 0
    for _ in range(5):
        _, _, terminated, truncated, info = env.step({"path": 1, "magnitude": [0.1, 0.1]})
        steps += 1
        if truncated:
            break
    assert truncated and not terminated and steps == 3  # faults at t = 0.1 s: third step
    assert info["failure"] == "plant_error" and reason in info["error"]
    env.faulty.free()


def make_crashing_env(fmu: str) -> FaultyPlantEnv:
    return FaultyPlantEnv(fmu, kind=5, fault_time_s=0.1)  # abort() in the FMU


def test_a_worker_whose_fmu_aborts_is_replaced(fmu_dir: Path) -> None:
    fmu = str(fmu_dir / "Faulty.fmu")
    envs = ProcessVectorEnv([functools.partial(make_crashing_env, fmu)] * 2)
    try:
        envs.reset(seed=0)
        action = {"path": np.array([1, 3]), "magnitude": np.full((2, 2), 0.1, np.float32)}
        for _ in range(3):
            _, _, _, truncated, infos = envs.step(action)
        assert truncated.all() and envs.restarts == [1, 1]
        assert list(infos["final_info"]["failure"]) == ["worker_crash"] * 2
        envs.step(action)  # the replacements run
    finally:
        envs.close()
