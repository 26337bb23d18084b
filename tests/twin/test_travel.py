"""twin.travel: rotation moves planned within the stage's travel, in the joint model and in
the env (``episode.plan_within_travel``)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import twin.env as env_module
from twin.actions import limit_move
from twin.controllers import geometric_action
from twin.env import BoltPostureEnv, joint_context
from twin.kinematics import Pose, Vec2
from twin.scenario import Scenario, load_default_scenario, load_scenario
from twin.travel import DIRECTIONS, LENGTHS, _on_stage, candidate_moves, plan_rotation

M24 = load_scenario(str(Path(__file__).resolve().parents[2] / "scenarios" / "heldout"
                        / "m24_coarse_normal.yaml"))
CONTEXT = joint_context(M24)
KIN = CONTEXT.kinematics()
TRAVEL = M24.episode.shaft_travel_max_mm
# Heads 1.1-1.4 mm off the axis, tilted the same way (tuning seeds 7001 and 7188 of this
# joint, not evaluation seeds): the pivot wall lies on the far side of the hole.
FAR_WALL_POSES = [Pose(0.5, 1.24, 1.19, 0.73), Pose(-1.37, 0.13, -1.14, 0.16)]


def planned(scenario: Scenario, on: bool) -> Scenario:
    return scenario.model_copy(update={"episode": scenario.episode.model_copy(
        update={"plan_within_travel": on})})


def uprighting(pose: Pose, plan: bool, steps: int = 15
               ) -> tuple[list[float], list[float], list[Vec2]]:
    """The joint model as the plant: rotations to upright (the max tilt step at most),
    each move within the max move, setpoints as the stage takes them -> the tilt and the
    setpoint's distance after every move, and the planned moves as commanded."""
    setpoint, tilts, reach, planned_moves = (0.0, 0.0), [], [], []
    r = CONTEXT.max_tilt_step_deg
    for _ in range(steps):
        peak = max(abs(pose[0]), abs(pose[1]), 1e-12)
        ask = (-pose[0] * min(1.0, r / peak), -pose[1] * min(1.0, r / peak))
        move = tuple(limit_move(np.array(KIN.rotation_move(pose, ask)), CONTEXT.max_move_mm,
                                True).tolist())
        if plan and math.hypot(setpoint[0] + move[0], setpoint[1] + move[1]) > TRAVEL:
            move = plan_rotation(KIN, pose, (pose[0] + ask[0], pose[1] + ask[1]), setpoint,
                                 TRAVEL, CONTEXT.max_move_mm, move)
            planned_moves.append(move)
        new = _on_stage(setpoint, move, TRAVEL)
        pose = KIN.predict(pose, (new[0] - setpoint[0], new[1] - setpoint[1])).pose
        setpoint = new
        tilts.append(math.hypot(pose[0], pose[1]))
        reach.append(math.hypot(*setpoint))
    return tilts, reach, planned_moves


def test_candidate_moves_span_the_circle_within_the_max_move() -> None:
    moves = np.array(candidate_moves(0.8))
    assert moves.shape == (DIRECTIONS * len(LENGTHS), 2)
    peaks = np.abs(moves).max(axis=1)
    np.testing.assert_allclose(sorted(set(np.round(peaks, 12))), [0.8 * s for s in LENGTHS])
    angles = np.unique(np.round(np.degrees(np.arctan2(moves[:, 1], moves[:, 0])) % 360, 9))
    np.testing.assert_allclose(angles, np.arange(DIRECTIONS) * 360.0 / DIRECTIONS, atol=1e-9)


def test_the_stage_scales_a_setpoint_back_onto_its_circle() -> None:
    assert _on_stage((1.0, 0.0), (0.5, 0.0), 3.0) == (1.5, 0.0)
    x, y = _on_stage((2.0, 2.0), (1.0, 0.0), 3.0)
    assert math.hypot(x, y) == pytest.approx(3.0) and y / x == pytest.approx(2.0 / 3.0)


@pytest.mark.parametrize("pose", FAR_WALL_POSES)
def test_a_planned_rotation_uprights_the_bolt_the_plain_one_cannot(pose: Pose) -> None:
    plain_tilt, plain_reach, _ = uprighting(pose, plan=False)
    tilt, _, moves = uprighting(pose, plan=True)
    # Plain: the shank never gets to the far wall; the stage sits on its travel circle.
    assert min(plain_tilt) > 0.2 and plain_reach[-1] == pytest.approx(TRAVEL)
    # Planned: another point of the wall, upright to a hundredth of a degree; every planned
    # move as commanded is within the max move per axis.
    assert min(tilt) < 0.02 and moves
    assert max(max(abs(x), abs(y)) for x, y in moves) <= CONTEXT.max_move_mm * (1 + 1e-12)


def test_the_plain_move_stays_where_no_path_does_better() -> None:
    """A plan replaces the plain move only when it ends strictly nearer the asked tilt:
    asked for the tilt the bolt has, a small move that only translates it already gets
    there."""
    pose, fallback = FAR_WALL_POSES[0], (0.01, 0.0)
    assert KIN.predict(pose, fallback).pose[:2] == pose[:2]  # a translation
    move = plan_rotation(KIN, pose, (pose[0], pose[1]), (2.9, 0.0), TRAVEL,
                         CONTEXT.max_move_mm, fallback)
    assert move == fallback


def test_a_planned_move_is_one_the_plan_was_built_from() -> None:
    """From a setpoint on the circle the first move is a candidate as commanded (within the
    max move per axis; the stage scales it back onto the circle), not the scaled step."""
    pose, setpoint = FAR_WALL_POSES[0], (1.2, math.sqrt(TRAVEL**2 - 1.2**2))
    move = plan_rotation(KIN, pose, (0.0, 0.0), setpoint, TRAVEL, CONTEXT.max_move_mm,
                         (0.0, -1.0))
    assert move in candidate_moves(CONTEXT.max_move_mm)


def test_nothing_is_planned_from_a_pose_that_is_not_finite() -> None:
    fallback = (0.1, 0.2)
    assert plan_rotation(KIN, Pose(math.nan, 0.0, 0.0, 0.0), (0.0, 0.0), (2.9, 0.0), TRAVEL,
                         CONTEXT.max_move_mm, fallback) == fallback


def _episode(scenario: Scenario, seed: int) -> tuple[bool, int, list[tuple[float, ...]]]:
    env = BoltPostureEnv(scenario, plant="inprocess")
    obs, _ = env.reset(seed=seed)
    done, limited, poses = False, 0, []
    while not done:
        obs, _, terminated, truncated, info = env.step(
            geometric_action(env.layout.best_estimate(obs), env.context))
        done, limited = terminated or truncated, limited + info["travel_limited"]
        poses.append(info["pose"])
    env.close()
    return bool(info["success"]), limited, poses


def test_the_env_plans_only_where_the_move_would_leave_the_circle(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """On the default joint no rotation comes near the travel: the switch changes nothing,
    to the last bit, and the planner is never called."""
    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("planned a move that fits the travel")

    monkeypatch.setattr(env_module, "plan_rotation", refuse)
    scenario = load_default_scenario()
    for seed in (0, 1):
        assert _episode(planned(scenario, True), seed) == _episode(scenario, seed)


def test_a_station_that_plans_corrects_a_far_wall_episode_of_the_m24_joint(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Tuning seed 7001 (not an evaluation seed): the geometric controller without planning
    runs the stage into its travel limit until the time limit; with it, it corrects."""
    success, limited, _ = _episode(M24, 7001)
    assert not success and limited >= 40
    calls = []

    def counted(*args: object, **kwargs: object) -> Vec2:
        calls.append(args)
        return plan_rotation(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(env_module, "plan_rotation", counted)
    success, limited, poses = _episode(planned(M24, True), 7001)
    assert success and calls and len(poses) < 40
