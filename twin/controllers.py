"""Scripted controllers of the ``tree`` action space: baselines, demos and the agent's
model-driven prior.

Both act on what a station knows: the pose estimate (or the newest frame) and the joint
context (``twin.observation``); neither sees the true pose.

* ``rule_action``: the paper's prior-knowledge rule (19) per root, with proportional
  magnitudes: under ``a_x`` rotate (``M_y``) while ``|theta_xz|`` exceeds half the tilt
  tolerance, else translate (``T_x``) by ``-s_x``; ``a_y`` likewise.
* ``geometric_action``: the contact-aware controller: while a tilt exceeds the threshold,
  rotate both tilts to upright at once (``ROTATE``; the environment's contact model turns
  that into "approach the wall along the tilt change, pivot about the hole edge"), aiming
  ``overshoot`` times the socket's spring-back past upright, then translate to the centre
  (``TRANSLATE``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from twin.actions import ROTATE, TRANSLATE, tree_action_index
from twin.kinematics import Pose
from twin.observation import JointContext, ObservationLayout

#: Rotate while a tilt exceeds this share of the tilt tolerance (both controllers).
TILT_THRESHOLD = 0.5
#: The geometric controller's threshold and over-rotation, chosen on training seeds 5000-5059
#: of four shipped scenarios (never an evaluation seed): thresholds 0.7-0.9 with overshoots
#: 0-2 gave 5.3-5.7 mean moves under true-state acceptance (within the noise) and 7.4-8.9
#: under measured acceptance, where 0.7 with overshoot 1 was among the best (default joint
#: 6.4 moves against 7.1 without overshoot).
GEOMETRIC_THRESHOLD = 0.7
#: Multiple of the socket's spring-back (~0.2 deg when the bolt leaves the wall) that the
#: geometric controller over-rotates by, so that the bolt stands nearer upright once it is
#: off the wall. Past upright at the wall the bolt tips about the top edge, whose short
#: lever (the head's height) makes this part of the move the least precise.
OVERSHOOT = 1.0


def _magnitudes(values: tuple[float, float], scale: float, uniform: bool) -> np.ndarray:
    """Asked changes in units of the action's full scale, within [-1, 1]: scaled as a
    whole (``uniform``, keeps the direction) or clipped per root."""
    m = np.array(values, dtype=float) / scale
    peak = float(np.max(np.abs(m)))
    if uniform and peak > 1.0:
        m = m / peak
    return np.clip(m, -1.0, 1.0).astype(np.float32)


def rule_action(estimate: Pose, context: JointContext) -> dict[str, Any]:
    """The paper's rule (19) per root, proportional magnitudes."""
    threshold = TILT_THRESHOLD * context.tilt_tol_deg
    t_xz, t_yz, s_x, s_y = estimate
    x_rot, y_rot = abs(t_xz) > threshold, abs(t_yz) > threshold
    r, s = context.max_tilt_step_deg, context.max_move_mm
    mag_x = -t_xz / r if x_rot else -s_x / s
    mag_y = -t_yz / r if y_rot else -s_y / s
    path = tree_action_index("M_y" if x_rot else "T_x", "M_x" if y_rot else "T_y")
    return {"path": path, "magnitude": np.clip(np.array([mag_x, mag_y]), -1, 1).astype(
        np.float32)}


def geometric_magnitudes(estimate: Pose, context: JointContext, overshoot: float = OVERSHOOT
                         ) -> tuple[np.ndarray, np.ndarray]:
    """The geometric controller's magnitudes for ``ROTATE`` (both tilts to upright, plus
    the spring-back) and for ``TRANSLATE`` (both offsets to the centre), float32 [2] each,
    scaled as a whole into [-1, 1]."""
    t_xz, t_yz, s_x, s_y = estimate
    tilt = math.hypot(t_xz, t_yz)
    over = overshoot * context.springback_deg / tilt if tilt > 0 else 0.0
    rotate = _magnitudes((-t_xz * (1.0 + over), -t_yz * (1.0 + over)),
                         context.max_tilt_step_deg, uniform=True)
    translate = _magnitudes((-s_x, -s_y), context.max_move_mm, uniform=True)
    return rotate, translate


def geometric_action(estimate: Pose, context: JointContext,
                     tilt_threshold: float = GEOMETRIC_THRESHOLD, overshoot: float = OVERSHOOT
                     ) -> dict[str, Any]:
    """The contact-aware controller's tree action (see the module docstring)."""
    rotate, translate = geometric_magnitudes(estimate, context, overshoot)
    if max(abs(estimate[0]), abs(estimate[1])) > tilt_threshold * context.tilt_tol_deg:
        return {"path": ROTATE, "magnitude": rotate}
    return {"path": TRANSLATE, "magnitude": translate}


#: The scripted controllers by name (``bolttwin evaluate --policy NAME``, ``demo``).
CONTROLLERS = {"rule": rule_action, "geometric": geometric_action}


def control(name: str, obs: np.ndarray, layout: ObservationLayout) -> dict[str, Any]:
    """Tree action of controller ``name`` for an observation laid out by ``layout``."""
    try:
        controller = CONTROLLERS[name]
    except KeyError:
        raise ValueError(f"controller {name!r}: expected one of {tuple(CONTROLLERS)}") from None
    context = layout.context(obs)
    return controller(layout.best_estimate(obs, context), context)


__all__ = ["CONTROLLERS", "GEOMETRIC_THRESHOLD", "OVERSHOOT", "TILT_THRESHOLD", "control",
           "geometric_action", "geometric_magnitudes", "rule_action"]
