"""The contact-aware joint model: its geometry by hand, and against the Exudyn twin."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from twin.bolt_model import BoltModel
from twin.geometry import JointGeometry
from twin.kinematics import JointKinematics, Pose
from twin.model_check import check_joint
from twin.plant import model_params
from twin.scenario import Scenario, load_default_scenario, load_scenario

KIN = JointKinematics(clearance_mm=0.75, lever_mm=24.0, top_lever_mm=4.0)
T = KIN.lever_mm - KIN.top_lever_mm  # plate thickness


def tilt_deg(tan: float) -> float:
    return math.degrees(math.atan(tan))


def test_levers_from_the_geometry() -> None:
    geo = JointGeometry.iso()  # M12: k = 7.5, plate 20, no washer
    kin = JointKinematics.from_geometry(geo, bearing_gap_mm=0.01)
    assert kin.clearance_mm == pytest.approx(0.75)
    assert kin.top_lever_mm == pytest.approx(3.75 + 0.01)
    assert kin.lever_mm == pytest.approx(20.0 + 3.75 + 0.01)
    assert tilt_deg(kin.max_tilt_tan) == pytest.approx(geo.max_tilt_deg)


def test_a_free_bolt_translates() -> None:
    pose = Pose(1.0, 0.0, 0.3, 0.0)  # bottom crossing at 0.3 - 24 tan(1 deg) = -0.119 mm
    motion = KIN.predict(pose, (-0.2, 0.1))
    assert motion.contact == "none" and not motion.wedged
    assert motion.pose == pytest.approx((1.0, 0.0, 0.1, 0.1))


def test_a_push_straight_at_the_wall_pivots_about_the_bottom_edge() -> None:
    tan0 = math.tan(math.radians(2.0))
    pose = Pose(2.0, 0.0, -0.75 + KIN.lever_mm * tan0, 0.0)  # bottom crossing on the -x wall
    motion = KIN.predict(pose, (-0.4, 0.0))
    assert motion.contact == "bottom"
    # The bottom crossing stays at -c: tan(theta) = (s_x + c) / L.
    assert math.tan(math.radians(motion.pose[0])) == pytest.approx(tan0 - 0.4 / KIN.lever_mm)
    assert motion.pose[1] == pytest.approx(0.0)


def test_the_approach_is_a_translation_then_the_pivot() -> None:
    pose = Pose(1.5, 0.0, 0.0, 0.0)
    bottom, _ = KIN.crossings(pose)
    approach = bottom[0] + 0.75  # distance of the bottom crossing to the -x wall
    motion = KIN.predict(pose, (-(approach + 0.3), 0.0))
    expected = math.tan(math.radians(1.5)) - 0.3 / KIN.lever_mm
    assert math.tan(math.radians(motion.pose[0])) == pytest.approx(expected)


def test_a_push_along_the_wall_slides_with_the_closed_form_angle() -> None:
    # Bottom crossing on the -x wall (angle pi), head pushed along +y (psi = pi/2): the
    # crossing is held on the circle, tan((phi - psi)/2) = tan((phi0 - psi)/2) exp(-s/c).
    tan0 = math.tan(math.radians(1.0))
    pose = Pose(1.0, 0.0, -0.75 + KIN.lever_mm * tan0, 0.0)
    motion = KIN.predict(pose, (0.0, 0.3))
    assert motion.contact == "bottom"
    psi, s, c = math.pi / 2, 0.3, 0.75
    phi = psi + 2 * math.atan(math.tan((math.pi - psi) / 2) * math.exp(-s / c))
    bottom = (c * math.cos(phi), c * math.sin(phi))
    tan_x = (motion.pose[2] - bottom[0]) / KIN.lever_mm
    tan_y = (motion.pose[3] - bottom[1]) / KIN.lever_mm
    assert math.tan(math.radians(motion.pose[0])) == pytest.approx(tan_x, abs=1e-9)
    assert math.tan(math.radians(motion.pose[1])) == pytest.approx(tan_y, abs=1e-9)
    assert abs(motion.pose[1]) < 0.2 * 0.3 / KIN.lever_mm * 180 / math.pi  # mostly a slide


def test_an_upright_bolt_pushed_out_at_the_wall_tips_about_the_top_edge() -> None:
    motion = KIN.predict(Pose(0.0, 0.0, 0.75, 0.0), (0.01, 0.0))
    assert motion.contact == "top" and not motion.wedged
    # Top crossing held at +c: the head moved 0.01 mm past it on the short lever.
    assert math.tan(math.radians(motion.pose[0])) == pytest.approx(0.01 / KIN.top_lever_mm)


def test_a_bolt_at_its_largest_tilt_is_wedged() -> None:
    tan = 0.999 * KIN.max_tilt_tan
    head = -0.749 + KIN.lever_mm * tan  # bottom just off -c, top just off +c
    motion = KIN.predict(Pose(tilt_deg(tan), 0.0, head, 0.0), (0.3, 0.0))
    assert motion.wedged
    assert KIN.wall_gap_mm(motion.pose) == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("seed", range(5))
def test_the_rotation_move_gives_the_asked_tilt_in_the_model(seed: int) -> None:
    rng = np.random.default_rng(seed)
    geo = JointGeometry.iso()
    for _ in range(20):
        pose = Pose(*rng.uniform([-3, -3, -0.7, -0.7], [3, 3, 0.7, 0.7]))
        if not geo.pose_is_feasible(*pose, margin_mm=0.01):
            continue
        ask = (-pose[0] * 0.8, -pose[1] * 0.8)
        motion = KIN.predict(pose, KIN.rotation_move(pose, ask))
        assert motion.pose[0] - pose[0] == pytest.approx(ask[0], abs=2e-3)
        assert motion.pose[1] - pose[1] == pytest.approx(ask[1], abs=2e-3)


def test_one_axis_rotation_moves_only_that_axis() -> None:
    pose = Pose(1.5, -1.0, 0.2, -0.1)
    move = KIN.rotation_move(pose, (-1.0, 0.0), axes="x", other_mm=0.05)
    assert move[1] == 0.05
    assert KIN.predict(pose, move).pose[0] == pytest.approx(0.5, abs=2e-3)
    with pytest.raises(ValueError, match="axes"):
        KIN.rotation_move(pose, (1.0, 0.0), axes="z")


def test_the_translation_move_stops_short_of_the_wall() -> None:
    pose = Pose(0.0, 0.0, 0.5, 0.0)
    move = KIN.translation_move(pose, (0.6, 0.0))
    assert move == pytest.approx((0.75 - 0.02 - 0.5, 0.0))
    assert KIN.predict(pose, move).contact == "none"
    assert KIN.translation_move(pose, (-0.6, 0.0)) == pytest.approx((-0.6, 0.0))


def test_bad_models_are_refused() -> None:
    with pytest.raises(ValueError, match="clearance"):
        JointKinematics(0.0, 20.0, 3.0)
    with pytest.raises(ValueError, match="lever"):
        JointKinematics(0.5, 3.0, 20.0)


# --------------------------------------------------------------------------- the twin
@pytest.mark.slow
@pytest.mark.parametrize("name", ["default", "m8_fine", "m16_coarse_gasket"])
def test_against_the_twin_rotation_within_15_percent_translation_below_0_1_deg(
        name: str) -> None:
    # twin.model_check: 24 poses across the feasible set, noise off, one long step
    path = f"scenarios/{name}.yaml"
    scenario = load_default_scenario() if name == "default" else load_scenario(path)
    errors = check_joint(scenario)
    assert len(errors.rotation) == len(errors.translation) == 24
    assert max(errors.rotation) < 0.15
    assert max(errors.translation) < 0.1


def _weight_moment(scenario: Scenario, mode: str) -> Scenario:
    return scenario.model_copy(update={"station": scenario.station.model_copy(
        update={"weight_moment": mode})})


@pytest.mark.slow
def test_a_heavy_bolt_turns_back_on_release_only_while_its_weight_is_carried_as_placed(
        ) -> None:
    """M24x90 (0.4 kg, centre of mass 30-odd mm below the head centre): after a pivot
    of a few degrees, the weight's moment left over by the counter-moment as placed is
    several N mm, past the float's 3 N mm slip moment, so on leaving the wall the bolt
    turns back towards its initial tilt, further the bigger the pivot. Carried at every
    pose, the release is the socket's elastic spring-back the filter assumes."""
    m24 = load_scenario("scenarios/heldout/m24_coarse_normal.yaml")
    placed = check_joint(_weight_moment(m24, "as_placed"), poses=8)
    every = check_joint(_weight_moment(m24, "every_pose"), poses=8)
    assert placed.tilt_deg == every.tilt_deg  # the same poses
    assert max(every.release_deg) <= every.springback_deg
    assert np.median(placed.release_deg) > 2 * every.springback_deg
    big = int(np.argmax(placed.tilt_deg))  # grows with the pivot
    assert placed.release_deg[big] > 4 * every.springback_deg


def test_the_weight_moment_switch_takes_only_its_two_values() -> None:
    params = dataclasses.replace(model_params(load_default_scenario()),
                                 weight_moment_every_pose=0.5)
    with pytest.raises(ValueError, match=r"weight_moment_every_pose = 0.5: expected 0"):
        BoltModel(params)
