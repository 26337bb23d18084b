"""Posture loss and reward mechanisms (paper section 4.2 and 5.1, eqs. 14-16 and 20-21).

The bolt's posture error is the paper's state order ``(theta_yz, theta_xz, S_y, S_x)``:
projection angles in degrees and head-centre offsets in mm (see ``twin.geometry``). It is
made unit-free by dividing angles by ``theta_max_deg`` and offsets by ``s_max_mm``; the
posture loss is the 2-norm of that vector (the goal is the upright, centred bolt, 0).

Reward mechanisms share one signature ``(loss, success=False, loss_max=LOSS_MAX) ->
float`` so the environment can pick one by name (``get_reward``). All of them lie in
``[-1, 0]`` except ``sparse``, which is ``1`` at the goal and ``0`` elsewhere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike

from twin.geometry import JointGeometry

#: Loss at which the shaped rewards reach -1: four components bounded by 1 give ||e|| <= 2.
LOSS_MAX = 2.0

RewardName = Literal["adaptive", "linear", "sparse", "hierarchical"]
NormalisationName = Literal["paper", "clearance"]

#: Hierarchical reward: (upper bound of ``loss / loss_max``, reward) per level, in order.
HIERARCHICAL_LEVELS: tuple[tuple[float, float], ...] = (
    (0.1, 0.0),
    (0.3, -1.0 / 3.0),
    (0.6, -2.0 / 3.0),
    (math.inf, -1.0),
)


def _check_scale(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} = {value!r}: expected a positive finite number")


def normalised_error(theta_yz_deg: ArrayLike, theta_xz_deg: ArrayLike, s_y_mm: ArrayLike,
                     s_x_mm: ArrayLike, theta_max_deg: float, s_max_mm: float) -> np.ndarray:
    """Unit-free posture error, paper eq. (14)/(20).

    The four inputs are scalars or arrays of one broadcastable shape ``(...)`` (degrees,
    degrees, mm, mm). Returns float64 of shape ``(..., 4)``, ordered ``(theta_yz/theta_max,
    theta_xz/theta_max, S_y/s_max, S_x/s_max)``; a scalar pose gives shape ``(4,)``.
    """
    _check_scale("theta_max_deg", theta_max_deg)
    _check_scale("s_max_mm", s_max_mm)
    parts = np.broadcast_arrays(np.asarray(theta_yz_deg, dtype=float) / theta_max_deg,
                                np.asarray(theta_xz_deg, dtype=float) / theta_max_deg,
                                np.asarray(s_y_mm, dtype=float) / s_max_mm,
                                np.asarray(s_x_mm, dtype=float) / s_max_mm)
    return np.stack(parts, axis=-1)


@dataclass(frozen=True)
class Normalisation:
    """Scales that make angles and offsets comparable in the posture loss."""

    theta_max_deg: float
    """Angle that normalises to 1, in degrees."""
    s_max_mm: float
    """Offset that normalises to 1, in mm."""

    def __post_init__(self) -> None:
        _check_scale("theta_max_deg", self.theta_max_deg)
        _check_scale("s_max_mm", self.s_max_mm)

    @classmethod
    def paper(cls, geometry: JointGeometry) -> Normalisation:
        """The paper's scales (eq. 20): 90 deg and the hole radius.

        Realistic errors (a few degrees, tenths of a mm) then give a loss far below 1.
        """
        return cls(theta_max_deg=90.0, s_max_mm=0.5 * geometry.hole_diameter_mm)

    @classmethod
    def clearance(cls, geometry: JointGeometry) -> Normalisation:
        """Scales from what the hole allows: its max tilt and its radial clearance."""
        return cls(theta_max_deg=geometry.max_tilt_deg, s_max_mm=geometry.radial_clearance_mm)

    @classmethod
    def from_name(cls, name: str, geometry: JointGeometry) -> Normalisation:
        """``"paper"`` or ``"clearance"`` (the scenario's ``episode.reward_normalisation``)."""
        if name == "paper":
            return cls.paper(geometry)
        if name == "clearance":
            return cls.clearance(geometry)
        raise ValueError(f"unknown reward normalisation {name!r}; expected 'paper' or "
                         f"'clearance'")

    def loss(self, theta_yz_deg: float, theta_xz_deg: float, s_y_mm: float, s_x_mm: float
             ) -> float:
        """``posture_loss`` of one pose in plain floats (the environment's per-step path):
        the same float, since NumPy's norm sums the four squares in order (tested)."""
        a, b = theta_yz_deg / self.theta_max_deg, theta_xz_deg / self.theta_max_deg
        c, d = s_y_mm / self.s_max_mm, s_x_mm / self.s_max_mm
        return math.sqrt(((a * a + b * b) + c * c) + d * d)

    def error(self, theta_yz_deg: ArrayLike, theta_xz_deg: ArrayLike, s_y_mm: ArrayLike,
              s_x_mm: ArrayLike) -> np.ndarray:
        """``normalised_error`` with these scales; shape ``(..., 4)``."""
        return normalised_error(theta_yz_deg, theta_xz_deg, s_y_mm, s_x_mm,
                                self.theta_max_deg, self.s_max_mm)


def posture_loss(theta_yz_deg: ArrayLike, theta_xz_deg: ArrayLike, s_y_mm: ArrayLike,
                 s_x_mm: ArrayLike, normalisation: Normalisation) -> float | np.ndarray:
    """2-norm of the normalised error (goal 0), paper eq. (15)/(21).

    Scalar inputs give a ``float``; inputs of shape ``(...)`` give an array of that shape.
    """
    loss = np.linalg.norm(normalisation.error(theta_yz_deg, theta_xz_deg, s_y_mm, s_x_mm),
                          axis=-1)
    return float(loss) if loss.ndim == 0 else loss


def _clipped(loss: float, loss_max: float) -> float:
    """``loss`` clipped to ``[0, loss_max]``; NaN is an error (it would poison training)."""
    _check_scale("loss_max", loss_max)
    loss = float(loss)
    if math.isnan(loss):
        raise ValueError("loss = nan: expected a number (is the simulation state broken?)")
    return min(max(loss, 0.0), loss_max)


def adaptive(loss: float, success: bool = False, loss_max: float = LOSS_MAX) -> float:
    """The paper's adaptive reward (eq. 16): ``cos(pi L / (2 L_max)) - 1``, L clipped.

    0 at the goal, -1 at ``loss_max``; flat near the goal, steep far from it. ``success``
    is unused (the reward depends on the loss only).
    """
    return math.cos(math.pi * _clipped(loss, loss_max) / (2.0 * loss_max)) - 1.0


def linear(loss: float, success: bool = False, loss_max: float = LOSS_MAX) -> float:
    """Baseline proportional to the distance: ``-L / L_max``, L clipped to ``[0, L_max]``."""
    return -_clipped(loss, loss_max) / loss_max


def sparse(loss: float, success: bool = False, loss_max: float = LOSS_MAX) -> float:
    """Baseline rewarding only the goal: 1.0 when ``success`` (within tolerance), else 0.0.

    ``loss`` is only checked, not used; success is decided by the environment.
    """
    _clipped(loss, loss_max)
    return 1.0 if success else 0.0


def hierarchical(loss: float, success: bool = False, loss_max: float = LOSS_MAX) -> float:
    """Baseline piecewise constant by loss interval (``HIERARCHICAL_LEVELS``).

    With ``f = L / L_max`` (L clipped): 0 for f < 0.1, -1/3 for f < 0.3, -2/3 for f < 0.6,
    -1 otherwise. No slope inside a level, hence the local minima the paper reports.
    """
    fraction = _clipped(loss, loss_max) / loss_max
    return next(reward for upper, reward in HIERARCHICAL_LEVELS if fraction < upper)


class RewardFn(Protocol):
    """Signature shared by the reward mechanisms."""

    def __call__(self, loss: float, success: bool = False,
                 loss_max: float = LOSS_MAX) -> float: ...


REWARDS: dict[str, RewardFn] = {
    "adaptive": adaptive,
    "linear": linear,
    "sparse": sparse,
    "hierarchical": hierarchical,
}


def get_reward(name: str) -> RewardFn:
    """The reward mechanism registered as ``name``; ``ValueError`` listing valid names."""
    try:
        return REWARDS[name]
    except KeyError:
        raise ValueError(f"unknown reward {name!r}; expected one of "
                         f"{', '.join(REWARDS)}") from None
