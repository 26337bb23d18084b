"""The station's pose estimate: a Kalman filter of the vision frames and the station's own
moves, with the contact-aware joint model (``twin.kinematics``) as its motion model.

A station knows what it commanded; the vision system alone is noisy (0.1 mm on the
offsets, of the order of the 0.15 mm tolerance). The model says what each move does: the
head follows the shaft, and the tilt changes only where an axis crossing bears on the wall.
So the offsets are averaged over every frame since the reset, shifted by the moves made
since (a frame k moves old ``sigma`` down as ``sigma / sqrt(k)``), and after a pivot the
model knows the bottom crossing sits on the wall, which pins the offset across the wall to
the (precise) tilt measurement.

Extended Kalman filter on ``x = (theta_xz, theta_yz, s_x, s_y)`` (deg, mm):

* predict: ``x- = f(x, move)`` (``JointKinematics.predict``), ``P- = F P F' + Q`` with the
  Jacobian ``F`` by forward differences and the model error ``Q``: ``MODEL_TILT_ERROR`` of
  the predicted tilt change (the model is within 15 % on rotations) plus a floor, and
  ``MODEL_OFFSET_ERROR`` of the move for the offsets;
* update with the frame ``z`` (``R`` = the scenario's vision noise): the usual gain; a lost
  frame (dropout) skips the update.

The estimate and its standard deviations are part of the observation and decide measured
acceptance (``twin.env``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twin.kinematics import JointKinematics, Pose

#: Relative error of the model's predicted tilt change (1 sigma; measured <= 15 % max).
MODEL_TILT_ERROR = 0.08
#: Floor of the tilt model error per step (deg): socket play and elastic spring-back.
MODEL_TILT_FLOOR_DEG = 0.01
#: Offset model error: a fraction of the move (socket compliance) plus a floor (mm).
MODEL_OFFSET_ERROR = 0.02
MODEL_OFFSET_FLOOR_MM = 0.003
#: Smallest standard deviation used for a noise-free sensor (keeps the filter regular).
MIN_SIGMA = 1e-6


@dataclass
class PoseEstimator:
    """Extended Kalman filter of one episode (see the module docstring)."""

    kinematics: JointKinematics
    sigma_deg: float
    """Vision noise of the angles (1 sigma, deg)."""
    sigma_mm: float
    """Vision noise of the offsets (1 sigma, mm)."""

    def __post_init__(self) -> None:
        sd, sm = max(self.sigma_deg, MIN_SIGMA), max(self.sigma_mm, MIN_SIGMA)
        self._r = np.diag([sd * sd, sd * sd, sm * sm, sm * sm])
        self.x = np.zeros(4)
        self.p = self._r.copy()
        self.frames = 0

    def reset(self, frame: Pose) -> None:
        """Start from the first frame of an episode."""
        self.x = np.asarray(frame, dtype=float).copy()
        self.p = self._r.copy()
        self.frames = 1

    @property
    def pose(self) -> Pose:
        """The current estimate."""
        return Pose(*(float(v) for v in self.x))

    @property
    def sigma(self) -> np.ndarray:
        """Standard deviations of the estimate, float [4] in pose order."""
        return np.sqrt(np.clip(np.diag(self.p), 0.0, None))

    def _f(self, x: np.ndarray, move: tuple[float, float]) -> np.ndarray:
        return np.asarray(self.kinematics.predict(Pose(*x), move).pose, dtype=float)

    def update(self, move: tuple[float, float], frame: Pose | None) -> None:
        """Fold in one step: the shaft ``move`` (mm) made, then ``frame`` (None: lost)."""
        x_pred = self._f(self.x, move)
        jac = np.empty((4, 4))
        for j, h in enumerate((1e-4, 1e-4, 1e-5, 1e-5)):  # forward differences
            dx = np.zeros(4)
            dx[j] = h
            jac[:, j] = (self._f(self.x + dx, move) - x_pred) / h
        d_tilt = np.abs(x_pred[:2] - self.x[:2])
        q_tilt = MODEL_TILT_ERROR * d_tilt + MODEL_TILT_FLOOR_DEG
        q_off = MODEL_OFFSET_ERROR * math.hypot(*move) + MODEL_OFFSET_FLOOR_MM
        q = np.diag(np.concatenate([q_tilt ** 2, [q_off ** 2, q_off ** 2]]))
        p_pred = jac @ self.p @ jac.T + q
        if frame is None:
            self.x, self.p = x_pred, p_pred
            return
        gain = p_pred @ np.linalg.inv(p_pred + self._r)
        self.x = x_pred + gain @ (np.asarray(frame, dtype=float) - x_pred)
        self.p = (np.eye(4) - gain) @ p_pred
        self.p = 0.5 * (self.p + self.p.T)
        self.frames += 1


__all__ = ["PoseEstimator"]
