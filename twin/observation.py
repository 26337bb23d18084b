"""What the station observes, in scale-free units, and the joint context a policy needs.

One policy for every joint: tilts are divided by the joint's largest tilt (``max_tilt_deg``
of the clearance), offsets by its radial clearance, moves by its per-step move limit, so
an M8 in a fine hole and an M20 in a coarse one look alike; the joint itself is described
by a context vector (clearance, levers, tolerances, step limits, vision noise).

Layout of the observation vector (``ObservationLayout``, pose order ``theta_xz, theta_yz,
s_x, s_y`` throughout):

====================  ===================================================================
``estimate`` (4)      the station's pose estimate (``twin.estimator``), scale-free
``estimate_sd`` (4)   its standard deviations, scale-free
``frame_k`` (4 each)  the last ``history`` vision frames, newest first, scale-free (before
                      the first frame: zeros; a lost frame repeats the previous one)
``move_k`` (2 each)   the last ``history`` shaft moves made, newest first, / max move
``context`` (13)      ``JointContext.encode``
====================  ===================================================================

``estimate=False`` leaves the first two blocks out (the raw-frames ablation).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np

from twin.compiled_kinematics import kinematics
from twin.geometry import POSE_FIELDS, JointGeometry
from twin.kinematics import JointKinematics, Pose

#: Bound of every observation component (scale-free values are O(1)).
OBS_BOUND = 100.0
#: Pose names without their units (the observation's components are scale-free).
POSE_STEMS = tuple(name.rsplit("_", 1)[0] for name in POSE_FIELDS)


@dataclass(frozen=True)
class JointContext:
    """The joint and the station as a policy needs them (raw units in the names)."""

    clearance_mm: float
    """Radial clearance of the hole."""
    max_tilt_deg: float
    """Largest tilt the clearance allows."""
    lever_mm: float
    """Head centre above the hole's bottom edge (pivot lever)."""
    top_lever_mm: float
    """Head centre above the hole's top edge."""
    springback_deg: float
    """Elastic spring-back of the floating socket when the bolt leaves the wall."""
    tilt_tol_deg: float
    """Acceptance tolerance of each tilt angle."""
    offset_tol_mm: float
    """Acceptance tolerance of the radial offset."""
    max_move_mm: float
    """Largest shaft move per step and axis."""
    max_tilt_step_deg: float
    """Tilt change asked by a full-scale rotation action."""
    noise_mm: float
    """Vision noise of the offsets (1 sigma)."""
    noise_deg: float
    """Vision noise of the angles (1 sigma)."""
    wall_friction: float
    """Friction coefficient of shank on hole edge."""
    servo_saturation_mm: float
    """Distance from its target at which a stage axis leaves its speed limit."""

    @classmethod
    def create(cls, geometry: JointGeometry, *, bearing_gap_mm: float, springback_deg: float,
               tilt_tol_deg: float, offset_tol_mm: float, max_move_mm: float,
               max_tilt_step_deg: float, noise_mm: float, noise_deg: float,
               wall_friction: float, servo_saturation_mm: float) -> JointContext:
        kin = JointKinematics.from_geometry(geometry, bearing_gap_mm)
        return cls(kin.clearance_mm, geometry.max_tilt_deg, kin.lever_mm, kin.top_lever_mm,
                   springback_deg, tilt_tol_deg, offset_tol_mm, max_move_mm,
                   max_tilt_step_deg, noise_mm, noise_deg, wall_friction, servo_saturation_mm)

    def kinematics(self) -> JointKinematics:
        """The contact-aware model of this joint: compiled where it is built (same results
        as the Python reference, ``twin.compiled_kinematics``); one instance per joint."""
        return kinematics(self.clearance_mm, self.lever_mm, self.top_lever_mm,
                          self.wall_friction, self.servo_saturation_mm)

    def pose_scales(self) -> np.ndarray:
        """Scale-free units of a pose, float [4]: max tilt (deg) twice, clearance (mm) twice."""
        t, c = self.max_tilt_deg, self.clearance_mm
        return np.array([t, t, c, c])

    def encode(self) -> np.ndarray:
        """float [13]: clearance (mm), max tilt (deg), levers (mm), then the rest in units
        of max tilt or clearance (so ``decode`` inverts it)."""
        return np.array(self._encoded)

    @functools.cached_property
    def _encoded(self) -> tuple[float, ...]:
        """``encode()`` as floats, computed once (every observation carries it)."""
        t, c = self.max_tilt_deg, self.clearance_mm
        return (c, t, self.lever_mm, self.top_lever_mm, self.springback_deg / t,
                self.tilt_tol_deg / t, self.offset_tol_mm / c, self.max_move_mm / c,
                self.max_tilt_step_deg / t, self.noise_mm / c, self.noise_deg / t,
                self.wall_friction, self.servo_saturation_mm / c)

    @classmethod
    def decode(cls, values: Sequence[float] | np.ndarray) -> JointContext:
        """Inverse of ``encode``."""
        return cls(*(float(v) for v in decode_contexts(np.asarray(values, dtype=float))))


CONTEXT_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(JointContext))
CONTEXT_SIZE = len(CONTEXT_FIELDS)
#: Encoded context components in units of the max tilt, of the clearance, or raw.
_BY_TILT = [CONTEXT_FIELDS.index(n) for n in ("springback_deg", "tilt_tol_deg",
                                               "max_tilt_step_deg", "noise_deg")]
_BY_CLEARANCE = [CONTEXT_FIELDS.index(n) for n in ("offset_tol_mm", "max_move_mm", "noise_mm",
                                                    "servo_saturation_mm")]


def decode_contexts(encoded: np.ndarray) -> np.ndarray:
    """``JointContext.encode`` rows, float [..., 13], back to physical units (field
    order of ``JointContext``); works on one row or a batch."""
    out = np.array(encoded, dtype=float)
    c, t = out[..., 0:1], out[..., 1:2]
    out[..., _BY_TILT] *= t
    out[..., _BY_CLEARANCE] *= c
    return out


@dataclass(frozen=True)
class ObservationLayout:
    """Where each block sits in the observation vector (see the module docstring)."""

    history: int = 1
    """Vision frames and moves kept (>= 1)."""
    estimate: bool = True
    """Whether the station's estimate and its deviations lead the vector."""

    def __post_init__(self) -> None:
        if isinstance(self.history, bool) or not isinstance(self.history, int) \
                or self.history < 1:
            raise ValueError(f"observation history = {self.history!r}: expected an int >= 1")

    @property
    def _frames_at(self) -> int:
        return 8 if self.estimate else 0

    @property
    def _moves_at(self) -> int:
        return self._frames_at + 4 * self.history

    @property
    def _context_at(self) -> int:
        return self._moves_at + 2 * self.history

    @property
    def size(self) -> int:
        """Length of the vector."""
        return self._context_at + CONTEXT_SIZE

    def names(self) -> list[str]:
        """One name per component (for tables and the policy FMU's inputs)."""
        out = []
        if self.estimate:
            out += [f"estimate_{n}" for n in POSE_STEMS] + [f"estimate_sd_{n}"
                                                               for n in POSE_STEMS]
        for k in range(self.history):
            out += [f"frame{k}_{n}" for n in POSE_STEMS]
        for k in range(self.history):
            out += [f"move{k}_x", f"move{k}_y"]
        return out + [f"context_{f.name}" for f in fields(JointContext)]

    def encode(self, context: JointContext, frames: Sequence[Pose], moves: Sequence[tuple[
            float, float]], estimate: Pose | None = None, estimate_sd: np.ndarray | None = None
               ) -> np.ndarray:
        """The vector, float32: ``frames`` / ``moves`` newest first (missing ones: zeros)."""
        # Plain floats, one array at the end: the same divisions as NumPy's element-wise
        # ones, without a dozen small-array operations per step.
        t, c = context.max_tilt_deg, context.clearance_mm
        out: list[float] = []
        if self.estimate:
            if estimate is None or estimate_sd is None:
                raise ValueError("ObservationLayout(estimate=True).encode needs the estimate")
            for v in (estimate, estimate_sd):
                out += (float(v[0]) / t, float(v[1]) / t, float(v[2]) / c, float(v[3]) / c)
        for frame in frames[: self.history]:
            out += (float(frame[0]) / t, float(frame[1]) / t, float(frame[2]) / c,
                    float(frame[3]) / c)
        out += [0.0] * (4 * (self.history - min(len(frames), self.history)))
        m = context.max_move_mm
        for move in moves[: self.history]:
            out += (float(move[0]) / m, float(move[1]) / m)
        out += [0.0] * (2 * (self.history - min(len(moves), self.history)))
        out += context._encoded
        return np.clip(np.array(out), -OBS_BOUND, OBS_BOUND).astype(np.float32)

    # ------------------------------------------------------------------ decoding
    def context(self, obs: np.ndarray) -> JointContext:
        """The joint context of one observation."""
        return JointContext.decode(np.asarray(obs, dtype=float)[self._context_at:])

    def last_frame(self, obs: np.ndarray, context: JointContext | None = None) -> Pose:
        """The newest vision frame (deg, mm)."""
        ctx = context or self.context(obs)
        v = np.asarray(obs, dtype=float)[self._frames_at:self._frames_at + 4]
        return Pose(*(float(x) for x in v * ctx.pose_scales()))

    def decode_batch(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Observations float [N, size] -> the best estimates [N, 4] (deg, mm; the newest
        frame without an estimate) and the contexts [N, 13] in physical units
        (``JointContext`` field order)."""
        obs = np.asarray(obs, dtype=float).reshape(-1, self.size)
        contexts = decode_contexts(obs[:, self._context_at:])
        at = 0 if self.estimate else self._frames_at
        scales = contexts[:, [1, 1, 0, 0]]  # max tilt, max tilt, clearance, clearance
        return obs[:, at:at + 4] * scales, contexts

    def best_estimate(self, obs: np.ndarray, context: JointContext | None = None) -> Pose:
        """The station's estimate (deg, mm), or the newest frame if the layout has none."""
        ctx = context or self.context(obs)
        if not self.estimate:
            return self.last_frame(obs, ctx)
        v = np.asarray(obs, dtype=float)[0:4] * ctx.pose_scales()
        return Pose(*(float(x) for x in v))


__all__ = ["CONTEXT_FIELDS", "CONTEXT_SIZE", "OBS_BOUND", "JointContext", "ObservationLayout",
           "decode_contexts"]
