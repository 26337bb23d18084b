"""Scripted controllers: the paper's rule per root and the contact-aware geometric one."""

from __future__ import annotations

import numpy as np
import pytest

from twin.actions import ROTATE, TRANSLATE, TREE_ACTIONS
from twin.controllers import geometric_action, rule_action
from twin.env import BoltPostureEnv, joint_context
from twin.kinematics import Pose
from twin.scenario import load_default_scenario

SCENARIO = load_default_scenario()
CTX = joint_context(SCENARIO)


def test_the_rule_chooses_per_root() -> None:
    # theta_xz beyond half the tolerance: rotate under a_x; theta_yz within: translate y.
    action = rule_action(Pose(1.0, 0.1, 0.3, -0.2), CTX)
    assert TREE_ACTIONS[action["path"]] == ("M_y", "T_y")
    np.testing.assert_allclose(action["magnitude"], [-1.0 / 2.0, 0.2 / 0.6], rtol=1e-6)
    upright = rule_action(Pose(0.0, 0.0, 0.9, -0.3), CTX)
    assert upright["path"] == TRANSLATE
    np.testing.assert_allclose(upright["magnitude"], [-1.0, 0.5], rtol=1e-6)  # clipped


def test_the_geometric_controller_rotates_then_translates() -> None:
    tilted = geometric_action(Pose(3.0, -1.0, 0.5, 0.0), CTX)
    assert tilted["path"] == ROTATE
    m = tilted["magnitude"]
    assert np.max(np.abs(m)) == pytest.approx(1.0)  # scaled as a whole: direction kept
    assert m[0] / m[1] == pytest.approx(-3.0, rel=1e-5)
    upright = geometric_action(Pose(0.05, 0.0, 0.4, -0.2), CTX)
    assert upright["path"] == TRANSLATE
    np.testing.assert_allclose(upright["magnitude"], [-0.4 / 0.6, 0.2 / 0.6], rtol=1e-6)


@pytest.mark.slow
def test_the_geometric_controller_corrects_the_default_joint_from_measurements() -> None:
    env = BoltPostureEnv(SCENARIO, plant="inprocess")
    steps, successes = [], 0
    for seed in range(20):
        obs, info = env.reset(seed=7000 + seed)
        n, done = 0, False
        while not done:
            obs, _, term, trunc, info = env.step(geometric_action(
                env.layout.best_estimate(obs), env.layout.context(obs)))
            n += 1
            done = term or trunc
        steps.append(n)
        successes += bool(info["success"])
    env.close()
    assert successes >= 19 and np.mean(steps) < 8
