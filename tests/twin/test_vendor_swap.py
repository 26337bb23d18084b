"""A vendor servo FMU swapped in by a mapping file only gives the same episodes, and FMU
faults end episodes with a reason instead of crashing the run."""

from __future__ import annotations

import functools
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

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
