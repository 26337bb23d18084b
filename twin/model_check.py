"""How well the contact-aware joint model (``twin.kinematics``) predicts the twin on a joint.

Poses across the feasible set (every third with the bottom crossing at the wall), the
vision noise off and one environment step long enough for any single planned move
(``long_step``; the stage's travel opened up, so that only the model is judged). Per pose:

* **rotation**: the model's shaft move for a tilt change of 0.3-1 times the tilt back
  towards upright; the error is ``|got - asked| / |asked|`` of the two tilt angles;
* **translation**: the model's move for a random offset within 0.8 of the clearance; the
  error is the largest change of either tilt angle (deg), which the model says is none;
* **release**: a rotation to upright, then the translation to the centre: the tilt left
  after the pivot and the tilt change on leaving the wall (deg), which the station's
  filter models as the socket's spring-back, at most ``springback_deg``.

``tests/twin/test_kinematics.py`` asserts the first two on three shipped joints;
``bench/joint_model.py`` reports all three for any scenario.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twin.env import BEARING_GAP_MM, BoltPostureEnv
from twin.geometry import JointGeometry
from twin.kinematics import JointKinematics, Pose
from twin.scenario import Scenario

#: One env step of the check: long enough for any single planned move, and its move limit.
CHECK_STEP_S = 0.25
CHECK_MOVE_MM = 3.0
#: Travel of the check's stage (mm): far beyond any planned move.
CHECK_TRAVEL_MM = 100.0


def long_step(scenario: Scenario) -> Scenario:
    """``scenario`` with the noise off, one env step long enough for any single planned
    move, and a stage travel that no planned move reaches; poses are forced, so an initial
    pose table is not read."""
    initial = scenario.initial_pose
    if initial.distribution == "table":
        initial = initial.model_copy(update={"distribution": "uniform", "table": None})
    return scenario.model_copy(update={
        "sensing": scenario.sensing.model_copy(update={"vision_noise_mm": 0.0,
                                                       "vision_noise_deg": 0.0}),
        "episode": scenario.episode.model_copy(update={
            "max_shaft_move_mm": CHECK_MOVE_MM, "step_time_s": CHECK_STEP_S,
            "shaft_travel_max_mm": CHECK_TRAVEL_MM}),
        "initial_pose": initial})


def feasible_poses(geo: JointGeometry, rng: np.random.Generator, n: int,
                   min_tilt: float = 0.4) -> list[Pose]:
    """Poses across the feasible set: every third one with the bottom crossing at the wall."""
    kin = JointKinematics.from_geometry(geo, BEARING_GAP_MM)
    c, t = geo.radial_clearance_mm, geo.max_tilt_deg
    out: list[Pose] = []
    while len(out) < n:
        pose = Pose(*rng.uniform([-t, -t, -c, -c], [t, t, c, c]))
        if len(out) % 3 == 2:  # slide the head until the bottom crossing touches the wall
            bottom, _ = kin.crossings(pose)
            scale = (c - 0.005) / max(math.hypot(*bottom), 1e-9)
            pose = Pose(pose[0], pose[1], pose[2] + bottom[0] * (scale - 1),
                        pose[3] + bottom[1] * (scale - 1))
        if geo.pose_is_feasible(*pose, margin_mm=0.002) and math.hypot(*pose[:2]) > min_tilt:
            out.append(pose)
    return out


@dataclass
class ModelErrors:
    """Per pose: its tilt, the rotation's relative error, the translation's tilt change
    (deg), the tilt left after a pivot to upright and its change on the translation that
    follows (deg)."""

    tilt_deg: list[float]
    """Each pose's tilt (``hypot`` of the two angles)."""
    rotation: list[float]
    translation: list[float]
    after_pivot_deg: list[float]
    release_deg: list[float]
    springback_deg: float
    """What the station's filter assumes the release can be at most."""


def _move(env: BoltPostureEnv, move: np.ndarray) -> Pose:
    """One env step with the shaft ``move`` (mm); the true pose after it."""
    _, _, _, _, info = env.step((move / CHECK_MOVE_MM).astype(np.float32))
    return Pose(*info["pose"])


def check_joint(scenario: Scenario, poses: int = 24, seed: int = 7,
                plant: str = "inprocess") -> ModelErrors:
    """The model's errors against the twin on ``poses`` poses of ``scenario``'s joint."""
    env = BoltPostureEnv(long_step(scenario), action_type="shaft",
                         plant=plant)  # type: ignore[arg-type]
    kin = env.context.kinematics()  # friction and the stage's path from the scenario
    rng = np.random.default_rng(seed)
    out = ModelErrors([], [], [], [], [], env.context.springback_deg)
    try:
        for pose in feasible_poses(env.geometry, rng, poses):
            out.tilt_deg.append(math.hypot(pose[0], pose[1]))
            ask = -rng.uniform(0.3, 1.0) * np.array(pose[:2])
            env.reset(options={"pose": pose})
            got = np.array(_move(env, np.array(kin.rotation_move(pose, tuple(ask))))[:2])
            out.rotation.append(float(np.linalg.norm(got - pose[:2] - ask)
                                      / np.linalg.norm(ask)))
            offset = rng.uniform(-0.8, 0.8, 2) * env.geometry.radial_clearance_mm
            env.reset(options={"pose": pose})
            moved = _move(env, np.array(kin.translation_move(pose, tuple(offset))))
            out.translation.append(float(np.max(np.abs(np.subtract(moved[:2], pose[:2])))))
            env.reset(options={"pose": pose})
            upright = _move(env, np.array(kin.rotation_move(pose, (-pose[0], -pose[1]))))
            centred = _move(env, np.array(kin.translation_move(upright, (-upright[2],
                                                                         -upright[3]))))
            out.after_pivot_deg.append(math.hypot(upright[0], upright[1]))
            out.release_deg.append(math.hypot(centred[0] - upright[0], centred[1] - upright[1]))
    finally:
        env.close()
    return out


__all__ = ["CHECK_MOVE_MM", "CHECK_STEP_S", "CHECK_TRAVEL_MM", "ModelErrors", "check_joint",
           "feasible_poses", "long_step"]
