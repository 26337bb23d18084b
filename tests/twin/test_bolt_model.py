"""Physics of the Exudyn bolt model: the figures the README quotes, each asserted with the
margin stated at the assertion."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from twin.bolt_model import BoltModel, BoltPose, ContactModel, default_params
from twin.geometry import JointGeometry

GEO = JointGeometry.iso()  # M12, ISO 273 medium (13.5 mm), 20 mm plate
H = 0.01  # communication step (s)


def offset_with_tip_at_wall(theta_xz_deg: float, gap_mm: float = 0.01) -> float:
    """Head offset s_x for which the shank's bottom-edge point is ``gap_mm`` off the -x wall."""
    params = default_params()
    lo, hi = -3.0, 3.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        a, face = GEO.placement_mm(theta_xz_deg, 0.0, mid, 0.0, params.bearing_gap_mm)
        s = (-GEO.plate_thickness_mm - face[2]) / a[2]
        lo, hi = (mid, hi) if face[0] + s * a[0] < -GEO.radial_clearance_mm else (lo, mid)
    return hi + gap_mm


def run_move(pose: BoltPose, move_mm: tuple[float, float], steps: int = 40, ramp: int = 20,
             model: BoltModel | None = None, **overrides: float
             ) -> tuple[BoltModel, list[BoltPose], float]:
    """Shaft moves linearly to ``move_mm`` over ``ramp`` steps, then holds (a new model
    unless one is given)."""
    model = model or BoltModel(default_params(**overrides))
    model.reset(pose)
    poses, pen = [model.pose()], 0.0
    for k in range(1, steps + 1):
        f = min(1.0, k / ramp)
        model.advance_to(k * H, (f * move_mm[0], f * move_mm[1]))
        poses.append(model.pose())
        pen = max(pen, model.wall_penetration_mm())
    return model, poses, pen


TILTED = BoltPose(3.0, 0.0, offset_with_tip_at_wall(3.0), 0.0)
STANDARD_MOVE = (-1.2, 0.0)  # head towards -x: the correcting direction for theta_xz > 0


def test_tilted_bolt_rotates_about_the_bottom_edge() -> None:
    _, poses, _ = run_move(TILTED, STANDARD_MOVE)
    start, end = poses[0], poses[-1]
    # README: 3 deg -> 0.19 deg, 94 % of the tilt gone (margin: +-0.02 deg).
    assert end.theta_xz_deg == pytest.approx(0.19, abs=0.02)
    assert abs(end.theta_yz_deg) < 1e-9  # a move in xz stays in xz
    # Mostly rotation: the head moves as a lever of length L about the hole's bottom edge.
    # README: within 3 % (2.7 % measured).
    lever = GEO.plate_thickness_mm + GEO.head_centre_height_mm
    predicted = lever * (math.tan(math.radians(start.theta_xz_deg))
                         - math.tan(math.radians(end.theta_xz_deg)))
    assert start.s_x_mm - end.s_x_mm == pytest.approx(predicted, rel=0.03)


def test_upright_bolt_translates_without_tilting() -> None:
    pose = BoltPose(0.0, 0.0, 0.4, 0.0)
    _, poses, _ = run_move(pose, (-0.6, 0.0))
    moved = poses[0].s_x_mm - poses[-1].s_x_mm
    # README: follows the 0.6 mm move fully (to 1 um) with tilt < 0.01 deg (0.009 measured).
    assert moved == pytest.approx(0.6, abs=1e-3)
    assert max(abs(p.theta_xz_deg) for p in poses) < 0.01
    assert max(abs(p.theta_yz_deg) for p in poses) < 0.01


def test_no_command_no_drift() -> None:
    pose = BoltPose(1.5, -1.0, 0.1, -0.2)
    _, poses, _ = run_move(pose, (0.0, 0.0), steps=100)  # 1 s simulated
    start, end = poses[0], poses[-1]
    # README: drifts < 1e-12 mm (the placed pose is an exact equilibrium; 0 measured).
    assert abs(end.s_x_mm - start.s_x_mm) < 1e-12 and abs(end.s_y_mm - start.s_y_mm) < 1e-12
    assert abs(end.theta_xz_deg - start.theta_xz_deg) < 1e-10
    assert abs(end.theta_yz_deg - start.theta_yz_deg) < 1e-10


@pytest.mark.parametrize(("pose", "move", "wall_um", "bearing_um"), [
    (TILTED, STANDARD_MOVE, 1.0, 1.0),  # 0.3 um measured
    (BoltPose(0.0, 0.0, 0.4, 0.0), (1.0, 0.3), 5.5, 5.0),  # 0.35 mm past the wall: 4.9 um
    (BoltPose(-2.0, 1.0, -0.5, 0.2), (2.0, -1.5), 13.0, 2.0),  # 2.5 mm diagonal: 11.7 um
])
def test_penetrations_stay_at_the_microns_the_readme_quotes(
        pose: BoltPose, move: tuple[float, float], wall_um: float, bearing_um: float) -> None:
    """Deepest shank and bearing-rim penetration over the move (README: 0.3, 4.9 and
    11.7 um at the wall; asserted with about 10 % margin)."""
    model, _, pen = run_move(pose, move)
    assert pen < 1e-3 * wall_um
    assert model.bearing_penetration_mm() < 1e-3 * bearing_um


def test_halving_the_time_step_changes_the_standard_move_by_under_0_01_percent() -> None:
    end = {}
    for dt in (1e-2, 5e-3):
        _, poses, _ = run_move(TILTED, STANDARD_MOVE, time_step_s=dt)
        end[dt] = np.array(poses[-1])
    change = np.abs(np.array(TILTED) - end[1e-2])  # what the move did, per component
    diff = np.abs(end[1e-2] - end[5e-3])
    # README: < 0.01 % of the move (0.0007 % measured).
    assert diff[0] < 1e-4 * change[0] and diff[2] < 1e-4 * change[2]


def test_restored_state_continues_the_same_trajectory() -> None:
    model, _, _ = run_move(TILTED, STANDARD_MOVE, steps=10)
    state = model.get_state()
    first = []
    for k in range(11, 16):
        model.advance_to(k * H, (-1.2, 0.1))
        first.append(model.pose())
    model.set_state(state)
    second = []
    for k in range(11, 16):
        model.advance_to(k * H, (-1.2, 0.1))
        second.append(model.pose())
    # Newmark keeps no state beyond (q, v, a); the restart only re-enters Newton from a new
    # starting iterate, so the two agree to the Newton tolerance (nm and micro-degrees).
    np.testing.assert_allclose(np.array(first), np.array(second), rtol=0, atol=1e-7)


@pytest.mark.parametrize("overrides", [{}, {"contact_law": "python"},
                                       {"weight_moment_every_pose": 1.0}],
                         ids=["compiled", "python-law", "weight-every-pose"])
def test_a_reset_model_runs_like_a_fresh_one(overrides: dict[str, object]) -> None:
    # Later resets move the placed bolt inside the system the first one built (the socket
    # frame, the counter-moment, the offset the float left): the next episode must be the
    # one a freshly built model gives, to the last bit.
    second = BoltPose(-1.5, 0.8, -0.2, 0.15)
    used, _, _ = run_move(TILTED, STANDARD_MOVE, steps=25, **overrides)  # contact, slip
    assert used.contact_forces_n()[0] > 0.0
    # A restore writes the system's initial configuration, which the reset must rebuild.
    used.set_state(used.get_state())
    used.advance_to(26 * H, STANDARD_MOVE)
    used, again, _ = run_move(second, (0.9, -0.5), steps=25, model=used)
    fresh, poses, _ = run_move(second, (0.9, -0.5), steps=25, **overrides)
    assert again == poses
    assert used.outputs() == fresh.outputs()
    assert used.get_state() == fresh.get_state()


def test_a_restored_state_continues_whatever_the_model_ran_before() -> None:
    # Restoring into a model placed the same way skips its reset: the shaft reference of
    # the episode in between (here the servo at 0.4 mm) must not stay.
    model = BoltModel(default_params())
    model.reset(TILTED)
    for k in range(1, 11):
        model.advance_to(k * H, (-0.1 * k, 0.0))
    saved = model.get_state()
    model.reset(TILTED, (0.4, 0.0))
    model.advance_to(H, (0.4, 0.0))
    model.set_state(saved)
    fresh = BoltModel(default_params())
    fresh.set_state(saved)
    for m in (model, fresh):
        m.advance_to(15 * H, (-1.5, 0.0))
    assert model.pose() == fresh.pose()
    assert model.get_state() == fresh.get_state()


def test_infeasible_pose_is_refused() -> None:
    model = BoltModel(default_params())
    with pytest.raises(ValueError, match="hole wall"):
        model.reset(BoltPose(4.0, 0.0, 0.0, 0.0))  # 4 deg through the hole's centre


def test_advance_needs_time_to_pass() -> None:
    model = BoltModel(default_params())
    model.reset(BoltPose(0.0, 0.0, 0.1, 0.0))
    model.advance_to(H, (0.0, 0.0))
    with pytest.raises(ValueError, match="end time"):
        model.advance_to(H, (0.0, 0.0))


def test_contact_force_is_the_smoothed_penalty_pointing_inward() -> None:
    params = default_params()
    contact = replace(ContactModel.from_params(params), mu_wall=0.0)
    c, w = contact.clearance_m, contact.width_m
    delta = 10e-6
    # Upright bolt shifted +x so that both edges penetrate by delta; at rest.
    wrench = contact.wrench((c + delta, 0.0, 0.0001), np.eye(3), (0, 0, 0), (0, 0, 0))
    expected = contact.k_wall * (delta - 0.5 * w)
    assert wrench.wall_normal_n == pytest.approx((expected, expected))
    assert wrench.force[0] == pytest.approx(-2 * expected)
    assert abs(wrench.force[1]) < 1e-9 and abs(wrench.force[2]) < 1e-9
    # Inside the smoothing width the force is quadratic in the overlap.
    half = contact.wrench((c + 0.5 * w, 0.0, 0.0001), np.eye(3), (0, 0, 0), (0, 0, 0))
    assert half.wall_normal_n[0] == pytest.approx(contact.k_wall * (0.5 * w) ** 2 / (2 * w))


def test_friction_opposes_sliding_and_saturates_at_mu_n() -> None:
    contact = ContactModel.from_params(default_params())
    c = contact.clearance_m
    pos = (c + 10e-6, 0.0, 0.0001)
    still = contact.wrench(pos, np.eye(3), (0, 0, 0), (0, 0, 0))
    sliding = contact.wrench(pos, np.eye(3), (0.0, 0.0, -0.05), (0, 0, 0))  # 50 mm/s down
    fn = sum(sliding.wall_normal_n)
    assert sum(still.wall_normal_n) == pytest.approx(fn)
    assert sliding.force[2] == pytest.approx(contact.mu_wall * fn, rel=1e-3)  # upward


def test_a_dropped_model_is_freed() -> None:
    # The Exudyn system holds the model's pre-step callback; a strong reference there
    # would form a cycle through C++ that Python never collects (one leak per FMU reset).
    import gc
    import weakref

    model = BoltModel(default_params())
    model.reset(BoltPose(0.5, 0.2, 0.1, 0.1))
    model.advance_to(H, (0.1, 0.0))
    ref = weakref.ref(model)
    del model
    gc.collect()
    assert ref() is None
