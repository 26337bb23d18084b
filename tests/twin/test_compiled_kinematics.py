"""The compiled joint model (twin/kinematics_c) against the Python reference
JointKinematics: the same floats on random poses and moves of every shipped joint, and the
same episodes through the environment."""

from __future__ import annotations

import copy
import math
import pickle
import random
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from twin import compiled_kinematics
from twin.compiled_kinematics import CompiledKinematics, kinematics, library_path
from twin.controllers import control
from twin.env import BoltPostureEnv, joint_context
from twin.kinematics import JointKinematics
from twin.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = sorted((ROOT / "scenarios").glob("*.yaml")) + sorted(
    (ROOT / "scenarios" / "heldout").glob("*.yaml"))
#: Shipped joints, plus a frictionless straight-line stage and a rough wall.
JOINTS = sorted({(c.clearance_mm, c.lever_mm, c.top_lever_mm, c.wall_friction,
                  c.servo_saturation_mm) for c in map(joint_context, map(load_scenario,
                                                                         SCENARIOS))}
                | {(0.5, 30.0, 10.0, 0.0, 0.0), (0.25, 18.0, 6.0, 0.4, 0.3)})
CASES_PER_JOINT = 100
#: The station filter's forward-difference steps (twin.estimator).
FD_STEPS = (1e-4, 1e-4, 1e-5, 1e-5)


def test_the_library_is_built() -> None:
    assert library_path() is not None and compiled_kinematics.available()
    assert isinstance(kinematics(*JOINTS[0]), CompiledKinematics)


def random_cases(kin: JointKinematics, seed: int) -> Iterator[tuple[tuple[float, ...], ...]]:
    """Poses from upright and centred to beyond the wall (tilts up to 1.2 x the largest the
    hole allows, offsets 1.5 x the clearance; some exactly zero), moves and asked changes
    of up to twice the clearance and the largest tilt."""
    rng = random.Random(seed)
    c, tmax = kin.clearance_mm, math.degrees(math.atan(kin.max_tilt_tan))
    for _ in range(CASES_PER_JOINT):
        tilt = [rng.uniform(-1.2, 1.2) * tmax if rng.random() > 0.2 else 0.0 for _ in "xy"]
        off = [rng.uniform(-1.5, 1.5) * c if rng.random() > 0.1 else 0.0 for _ in "xy"]
        move = (rng.uniform(-2, 2) * c, rng.uniform(-2, 2) * c if rng.random() > 0.1 else 0.0)
        dtheta = (rng.uniform(-1, 1) * tmax, rng.uniform(-1, 1) * tmax)
        yield (*tilt, *off), move, dtheta, (rng.uniform(-1, 1) * c, rng.uniform(-1, 1) * c)


@pytest.mark.parametrize("joint", JOINTS,
                         ids=lambda j: f"c{j[0]:g}_L{j[1]:g}_mu{j[3]:g}_d{j[4]:g}")
def test_compiled_equals_the_reference_on_random_poses(
        joint: tuple[float, float, float, float, float]) -> None:
    ref, fast = JointKinematics(*joint), CompiledKinematics(*joint)
    contacts, wedged = set(), 0
    for i, (pose, move, dtheta, offset) in enumerate(random_cases(ref, seed=JOINTS.index(joint))):
        want, got = ref.predict(pose, move), fast.predict(pose, move)
        assert got == want, (pose, move)  # exactly the same floats, contact and wedge
        contacts.add(want.contact)
        wedged += want.wedged
        assert fast.wall_gap_mm(pose) == ref.wall_gap_mm(pose)
        for axes in ("xy", "x", "y"):
            other = offset[0]
            assert (fast.rotation_move(pose, dtheta, axes, other)
                    == ref.rotation_move(pose, dtheta, axes, other)), (pose, dtheta, axes)
        assert fast.translation_move(pose, offset) == ref.translation_move(pose, offset)
        if i % 10 == 0:
            x_pred = want.pose
            assert (fast.fd_jacobian(pose, move, x_pred, FD_STEPS)
                    == ref.fd_jacobian(pose, move, x_pred, FD_STEPS))
    assert contacts == {"none", "bottom", "top"} and wedged > 0  # every branch exercised


def test_it_pickles_and_copies_as_its_fields() -> None:
    kin = CompiledKinematics(*JOINTS[0])
    for other in (pickle.loads(pickle.dumps(kin)), copy.deepcopy(kin)):
        assert type(other) is CompiledKinematics and other == kin
        assert other.predict((0.5, 0.0, 0.0, 0.0), (0.3, 0.1)) == kin.predict(
            (0.5, 0.0, 0.0, 0.0), (0.3, 0.1))


@pytest.mark.parametrize("content", [b"not a shared library", b""])
def test_a_broken_library_falls_back_to_the_reference_with_a_warning(
        content: bytes, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    broken = tmp_path / "joint_kinematics.so"
    broken.write_bytes(content)
    monkeypatch.setattr(compiled_kinematics, "library_path", lambda: broken)
    compiled_kinematics._library.cache_clear()
    kinematics.cache_clear()
    try:
        with pytest.warns(RuntimeWarning, match="does not load.*Python reference"):
            assert not compiled_kinematics.available()
        assert type(kinematics(*JOINTS[0])) is JointKinematics
    finally:
        compiled_kinematics._library.cache_clear()
        kinematics.cache_clear()


def test_a_library_built_from_other_sources_is_not_used(
        monkeypatch: pytest.MonkeyPatch) -> None:
    # the sources' digest beside the library decides, not file times
    assert library_path() is not None
    monkeypatch.setattr(compiled_kinematics, "sources_digest", lambda: "0" * 64)
    assert library_path() is None
    compiled_kinematics._library.cache_clear()
    try:
        with pytest.warns(RuntimeWarning, match="not built from the sources"):
            assert not compiled_kinematics.available()
    finally:
        compiled_kinematics._library.cache_clear()
        kinematics.cache_clear()


def test_the_python_model_on_request_and_on_another_python(
        monkeypatch: pytest.MonkeyPatch) -> None:
    compiled_kinematics._library.cache_clear()
    try:
        monkeypatch.setenv(compiled_kinematics.ENV_PYTHON_ONLY, "1")
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # asked for: no warning
            assert not compiled_kinematics.available()
        monkeypatch.delenv(compiled_kinematics.ENV_PYTHON_ONLY)
        compiled_kinematics._library.cache_clear()
        monkeypatch.setattr(compiled_kinematics, "_PYTHON", (3, 99))
        with pytest.warns(RuntimeWarning, match="math.hypot"):
            assert not compiled_kinematics.available()
    finally:
        compiled_kinematics._library.cache_clear()
        kinematics.cache_clear()


def test_rotation_move_rejects_unknown_axes() -> None:
    with pytest.raises(ValueError, match="axes"):
        CompiledKinematics(*JOINTS[0]).rotation_move((1.0, 0.0, 0.0, 0.0), (-1.0, 0.0), "z")


def _episodes(env: BoltPostureEnv) -> list[np.ndarray]:
    """Observations and rewards of rule and random episodes."""
    rows = []
    for seed in range(4):
        rng = np.random.default_rng(seed)
        obs, _ = env.reset(seed=seed)
        for step in range(25):
            if seed % 2 == 0:
                action = control("rule", obs, env.layout)
            else:
                action = {"path": int(rng.integers(4)),
                          "magnitude": rng.uniform(-1, 1, 2).astype(np.float32)}
            obs, reward, terminated, truncated, info = env.step(action)
            rows.append(np.concatenate([obs, [reward, step], info["estimate_sd"]]))
            if terminated or truncated:
                break
    return rows


def test_environment_episodes_equal_the_python_reference(
        monkeypatch: pytest.MonkeyPatch) -> None:
    kinematics.cache_clear()
    fast_env = BoltPostureEnv(plant="inprocess")
    assert isinstance(fast_env.estimator.kinematics, CompiledKinematics)
    fast = _episodes(fast_env)
    monkeypatch.setattr(compiled_kinematics, "available", lambda: False)
    kinematics.cache_clear()
    try:
        ref_env = BoltPostureEnv(plant="inprocess")
        assert type(ref_env.estimator.kinematics) is JointKinematics
        ref = _episodes(ref_env)
    finally:
        kinematics.cache_clear()
    assert len(fast) == len(ref) and all(np.array_equal(a, b) for a, b in zip(fast, ref,
                                                                            strict=True))
