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
  Jacobian ``F`` by forward differences (``JointKinematics.fd_jacobian``, the identity for
  a free translation) and the model error ``Q``: ``MODEL_TILT_ERROR`` of
  the predicted tilt change (the model is within 15 % on rotations) plus a floor, and
  ``MODEL_OFFSET_ERROR`` of the move for the offsets;
* update with the frame ``z`` (``R`` = the scenario's vision noise): the usual gain; a lost
  frame (dropout) skips the update; a prediction that broke down (a singular or non-finite
  covariance) restarts the filter from the frame (``restarts``).

The floating socket's spring-back is part of the motion model: after a pivot the socket
holds an elastic deflection (up to ``springback_deg``, the angular play plus the slip
moment over the tilt stiffness) in the direction the bolt was turned; the move that takes
the bolt off the wall releases it, and the tilt springs back by it (the twin shows
0.2 deg). Left out, the estimate lags the true tilt by about that much right at the
tolerance, and measured acceptance accepted 7 % of the default episodes out of tolerance.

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
#: Relative uncertainty of the spring-back when the bolt leaves the wall.
SPRINGBACK_ERROR = 0.3
#: A move leaves the wall if its first this-much (mm) is a free translation.
RELEASE_PROBE_MM = 1e-3
#: A move that ends this far (mm) from the wall without touching it is a translation for
#: every nearby state too: its Jacobian is the identity (no finite differences needed).
FREE_GAP_MM = 1e-3
#: Forward-difference steps of the Jacobian F (deg, deg, mm, mm).
FD_STEPS = (1e-4, 1e-4, 1e-5, 1e-5)
_EYE4 = np.eye(4)


@dataclass
class PoseEstimator:
    """Extended Kalman filter of one episode (see the module docstring)."""

    kinematics: JointKinematics
    sigma_deg: float
    """Vision noise of the angles (1 sigma, deg)."""
    sigma_mm: float
    """Vision noise of the offsets (1 sigma, mm)."""
    springback_deg: float = 0.0
    """Largest elastic deflection of the floating socket (deg)."""

    def __post_init__(self) -> None:
        sd, sm = max(self.sigma_deg, MIN_SIGMA), max(self.sigma_mm, MIN_SIGMA)
        self._r = np.diag([sd * sd, sd * sd, sm * sm, sm * sm])
        self.x = np.zeros(4)
        self.p = self._r.copy()
        self.frames = 0
        self.restarts = 0
        """Times the filter started again from a frame (see ``_restart``)."""
        self.loaded = np.zeros(2)
        """The socket's elastic deflection (deg): the tilt change a release will undo."""
        self._sigma, self._sigma_of = np.zeros(4), None

    def reset(self, frame: Pose) -> None:
        """Start from the first frame of an episode."""
        self.x = np.asarray(frame, dtype=float).copy()
        self.p = self._r.copy()
        self.frames = 1
        self.restarts = 0
        self.loaded = np.zeros(2)

    @property
    def pose(self) -> Pose:
        """The current estimate."""
        return Pose(*self.x.tolist())

    @property
    def sigma(self) -> np.ndarray:
        """Standard deviations of the estimate, float [4] in pose order (read-only; kept
        until ``p`` changes: the environment asks for it three times a step)."""
        if self._sigma_of is not self.p:  # sqrt(clip(diag(P), 0)), in floats
            sigma = np.array([0.0 if v < 0.0 else math.sqrt(v)
                              for v in self.p.diagonal().tolist()])
            sigma.flags.writeable = False
            self._sigma, self._sigma_of = sigma, self.p
        return self._sigma

    def _release(self, move: tuple[float, float]) -> np.ndarray:
        """The tilt change (deg) the socket's spring-back adds at the start of ``move``:
        its deflection if the move takes the bolt off the wall, else zeros."""
        loaded_x, loaded_y = self.loaded.tolist()
        if loaded_x == 0.0 and loaded_y == 0.0:  # not np.any(loaded), cheaper
            return np.zeros(2)
        length = float(np.hypot(*move))  # NumPy's (libm's) hypot, as ever
        if length == 0.0:
            return np.zeros(2)
        probe = (move[0] * RELEASE_PROBE_MM / length, move[1] * RELEASE_PROBE_MM / length)
        if self.kinematics.predict(Pose(*self.x), probe).contact != "none":
            return np.zeros(2)  # still pushing on the wall: the socket stays loaded
        back = -self.loaded
        self.loaded = np.zeros(2)
        return back

    def _load(self, turned: np.ndarray) -> None:
        """A pivot turned the bolt by ``turned`` (deg): the socket's deflection follows the
        turn, at most ``springback_deg``."""
        size = float(np.hypot(*turned))
        if size < 1e-9 or self.springback_deg <= 0:
            return
        total = self.loaded + turned
        norm = float(np.hypot(*total))
        self.loaded = total * min(1.0, self.springback_deg / norm) if norm > 0 else total

    def update(self, move: tuple[float, float], frame: Pose | None) -> None:
        """Fold in one step: the shaft ``move`` (mm) made, then ``frame`` (None: lost)."""
        back = self._release(move)
        x = self.x
        # Plain floats for the element-wise parts (the same IEEE operations as NumPy's,
        # without its per-call cost on 4 numbers); the matrix products stay NumPy's (its
        # BLAS rounds differently from a Python sum).
        start = Pose(float(x[0]) + float(back[0]), float(x[1]) + float(back[1]), float(x[2]),
                     float(x[3]))
        motion = self.kinematics.predict(start, move)
        x_pred = motion.pose
        turned = (x_pred[0] - start[0], x_pred[1] - start[1])
        if motion.contact != "none":
            self._load(np.array(turned))
        free = (motion.contact == "none"
                and self.kinematics.wall_gap_mm(x_pred) > FREE_GAP_MM)
        # (free: a translation; the tilt stays, the offsets shift, F is the identity)
        q_tilt = [MODEL_TILT_ERROR * abs(d) + MODEL_TILT_FLOOR_DEG + SPRINGBACK_ERROR * abs(b)
                  for d, b in zip(turned, (float(back[0]), float(back[1])), strict=True)]
        q_off = MODEL_OFFSET_ERROR * math.hypot(*move) + MODEL_OFFSET_FLOOR_MM
        # NumPy squares an array as x * x, Python's float ** 2 is libm's pow: as before.
        q = np.diag([q_tilt[0] * q_tilt[0], q_tilt[1] * q_tilt[1], q_off ** 2, q_off ** 2])
        if free:  # I P I' is P exactly: skip the products
            p_pred = self.p + q
        else:
            jac = np.array(self.kinematics.fd_jacobian(start, move, x_pred, FD_STEPS))
            p_pred = jac @ self.p @ jac.T + q
        x_pred_a = np.array(x_pred)
        if frame is None:
            self.x, self.p = x_pred_a, p_pred
            return
        z = np.array(frame, dtype=float)
        try:
            gain = p_pred @ np.linalg.inv(p_pred + self._r)
        except np.linalg.LinAlgError:  # see _restart
            self._restart(z)
            return
        x_new = x_pred_a + gain @ (z - x_pred_a)
        p_new = (_EYE4 - gain) @ p_pred
        if not (np.isfinite(x_new).all() and np.isfinite(p_new).all()):
            self._restart(z)
            return
        self.x = x_new
        self.p = 0.5 * (p_new + p_new.T)
        self.frames += 1

    def _restart(self, z: np.ndarray) -> None:
        """Start again from the frame ``z``: the prediction broke down. Forward differences
        across a change of contact (a crossing that reaches or leaves the wall within the
        difference step) can give a Jacobian so large that the predicted covariance plus
        the vision noise is singular in floating point (the noise is lost next to it), or
        not finite; the frame is then all the filter can trust. Counted in ``restarts``."""
        self.x = z.copy()
        self.p = self._r.copy()
        self.loaded = np.zeros(2)
        self.frames += 1
        self.restarts += 1


__all__ = ["PoseEstimator"]
