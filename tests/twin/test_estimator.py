"""The station's Kalman filter: noise-free it is the frame, still it averages, the moves
shift it, a lost frame is skipped, and a pivot pins the offset across the wall."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twin.estimator import PoseEstimator
from twin.kinematics import JointKinematics, Pose

KIN = JointKinematics(clearance_mm=0.75, lever_mm=24.0, top_lever_mm=4.0)


def test_noise_free_frames_are_taken_as_they_are() -> None:
    est = PoseEstimator(KIN, sigma_deg=0.0, sigma_mm=0.0)
    est.reset(Pose(1.0, -0.5, 0.2, 0.1))
    est.update((0.1, 0.0), Pose(1.0, -0.5, 0.3, 0.1))
    assert est.pose == pytest.approx((1.0, -0.5, 0.3, 0.1), abs=1e-9)


def test_a_still_bolt_is_averaged_down_as_one_over_root_n() -> None:
    rng = np.random.default_rng(0)
    errors = []
    for _ in range(300):
        est = PoseEstimator(KIN, sigma_deg=0.05, sigma_mm=0.1)
        truth = np.array([0.5, 0.2, 0.1, -0.1])
        est.reset(Pose(*(truth + rng.normal(0, [0.05, 0.05, 0.1, 0.1]))))
        for _ in range(8):
            est.update((0.0, 0.0), Pose(*(truth + rng.normal(0, [0.05, 0.05, 0.1, 0.1]))))
        errors.append(est.x - truth)
    sd = np.std(errors, axis=0)
    # Nine frames: 0.1 / 3 = 0.033 mm (plus the small model-error floor).
    assert sd[2] == pytest.approx(0.1 / 3, rel=0.2) and sd[3] == pytest.approx(0.1 / 3, rel=0.2)
    assert est.sigma[2] == pytest.approx(sd[2], rel=0.25)  # its own deviation is honest


def test_moves_shift_the_estimate_and_lost_frames_are_skipped() -> None:
    est = PoseEstimator(KIN, sigma_deg=0.05, sigma_mm=0.1)
    est.reset(Pose(0.0, 0.0, 0.0, 0.0))
    before = est.sigma.copy()
    est.update((0.3, -0.2), None)  # a translation, frame lost: the model alone
    assert est.pose == pytest.approx((0.0, 0.0, 0.3, -0.2), abs=1e-9)
    assert np.all(est.sigma >= before) and est.frames == 1


def test_after_a_pivot_the_offset_across_the_wall_is_known_better() -> None:
    # Bolt tilted 2 deg, bottom crossing at the -x wall; pushed on, it pivots. The wall
    # constraint ties s_x to the (precise) tilt, so s_x's deviation drops below what the
    # same two frames give a bolt that moved freely.
    def sd_after(pose: Pose, move: tuple[float, float]) -> float:
        est = PoseEstimator(KIN, sigma_deg=0.01, sigma_mm=0.1)
        est.reset(pose)
        est.update(move, KIN.predict(pose, move).pose)
        return float(est.sigma[2])

    tan0 = math.tan(math.radians(2.0))
    at_wall = Pose(2.0, 0.0, -0.75 + KIN.lever_mm * tan0, 0.0)
    free = Pose(0.0, 0.0, 0.0, 0.0)
    assert KIN.predict(at_wall, (-0.1, 0.0)).contact == "bottom"
    assert sd_after(at_wall, (-0.1, 0.0)) < 0.8 * sd_after(free, (-0.1, 0.0))


def test_leaving_the_wall_springs_the_tilt_back_by_the_sockets_deflection() -> None:
    # Pivot a 2 deg bolt by -0.5 deg at the -x wall: the socket holds (at most) 0.17 deg
    # of deflection in the turn's direction; the next move off the wall gives it back.
    tan0 = math.tan(math.radians(2.0))
    pose = Pose(2.0, 0.0, -0.75 + KIN.lever_mm * tan0, 0.0)
    est = PoseEstimator(KIN, sigma_deg=0.05, sigma_mm=0.1, springback_deg=0.17)
    est.reset(pose)
    pivot = (-KIN.lever_mm * (tan0 - math.tan(math.radians(1.5))), 0.0)
    est.update(pivot, None)
    assert est.pose[0] == pytest.approx(1.5, abs=1e-6)
    np.testing.assert_allclose(est.loaded, [-0.17, 0.0], atol=1e-9)
    before = est.sigma[0]
    est.update((0.2, 0.0), None)  # off the wall: a translation, plus the spring-back
    assert est.pose[0] == pytest.approx(1.5 + 0.17, abs=1e-6)
    assert np.all(est.loaded == 0) and est.sigma[0] > before
    est.update((0.1, 0.0), None)  # nothing left to give back
    assert est.pose[0] == pytest.approx(1.67, abs=1e-6)


class _BrokenJacobian(JointKinematics):
    """A joint model whose forward differences crossed a change of contact: a Jacobian so
    large that the predicted covariance is singular to working precision."""

    def wall_gap_mm(self, pose: Pose) -> float:
        return 0.0  # at the wall: the Jacobian is used

    def fd_jacobian(self, *args: object, **kwargs: object) -> list[list[float]]:
        return [[1e150] * 4 for _ in range(4)]


@pytest.mark.filterwarnings("ignore:overflow encountered")
@pytest.mark.parametrize("scale", [1e150, 1e200])  # singular / not finite
def test_a_broken_prediction_restarts_the_filter_from_the_frame(scale: float) -> None:
    kin = _BrokenJacobian(clearance_mm=0.75, lever_mm=24.0, top_lever_mm=4.0)
    kin.fd_jacobian = lambda *a, **k: [[scale] * 4 for _ in range(4)]  # type: ignore[method-assign]
    est = PoseEstimator(kin, sigma_deg=0.05, sigma_mm=0.1)
    est.reset(Pose(0.5, 0.2, 0.1, -0.1))
    frame = Pose(0.3, 0.1, 0.2, -0.1)
    est.update((0.1, 0.0), frame)  # numpy.linalg.LinAlgError before
    assert est.pose == frame and est.restarts == 1 and est.frames == 2
    assert est.sigma == pytest.approx([0.05, 0.05, 0.1, 0.1])
    est.reset(frame)
    assert est.restarts == 0
