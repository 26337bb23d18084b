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

from typing import Any

import numpy as np

from twin.actions import ROTATE, TRANSLATE, tree_action_index
from twin.kinematics import Pose
from twin.observation import CONTEXT_FIELDS, CONTEXT_SIZE, JointContext, ObservationLayout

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


def geometric_batch(estimates: np.ndarray, contexts: np.ndarray,
                    tilt_threshold: float = GEOMETRIC_THRESHOLD, overshoot: float = OVERSHOOT
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The geometric controller on a batch: estimates float [N, 4] (deg, mm), contexts
    float [N, 13] (physical, ``JointContext`` field order) -> its tree action int [N] and
    its magnitudes for ``ROTATE`` (both tilts to upright, plus the spring-back) and for
    ``TRANSLATE`` (both offsets to the centre), float32 [N, 2] each, scaled as a whole
    into [-1, 1]."""
    est = np.asarray(estimates, dtype=float).reshape(-1, 4)
    ctx = np.asarray(contexts, dtype=float).reshape(-1, CONTEXT_SIZE)
    field = {name: ctx[:, i] for i, name in enumerate(CONTEXT_FIELDS)}
    tilt = np.hypot(est[:, 0], est[:, 1])
    over = np.divide(overshoot * field["springback_deg"], tilt, out=np.zeros_like(tilt),
                     where=tilt > 0)
    rotate = _scaled(-est[:, :2] * (1.0 + over)[:, None], field["max_tilt_step_deg"])
    translate = _scaled(-est[:, 2:], field["max_move_mm"])
    tilted = np.abs(est[:, :2]).max(axis=1) > tilt_threshold * field["tilt_tol_deg"]
    return np.where(tilted, ROTATE, TRANSLATE), rotate, translate


def _scaled(values: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Rows of asked changes [N, 2] in units of full scale [N], each row scaled as a whole
    into [-1, 1] (the direction is kept)."""
    m = values / scale[:, None]
    peak = np.abs(m).max(axis=1, keepdims=True)
    m = np.where(peak > 1.0, m / np.maximum(peak, 1e-300), m)
    return np.clip(m, -1.0, 1.0).astype(np.float32)


def geometric_magnitudes(estimate: Pose, context: JointContext, overshoot: float = OVERSHOOT
                         ) -> tuple[np.ndarray, np.ndarray]:
    """``geometric_batch``'s ``ROTATE`` and ``TRANSLATE`` magnitudes of one state."""
    _, rotate, translate = geometric_batch(np.asarray([estimate]), context_row(context),
                                           overshoot=overshoot)
    return rotate[0], translate[0]


def geometric_action(estimate: Pose, context: JointContext,
                     tilt_threshold: float = GEOMETRIC_THRESHOLD, overshoot: float = OVERSHOOT
                     ) -> dict[str, Any]:
    """The contact-aware controller's tree action (see the module docstring)."""
    paths, rotate, translate = geometric_batch(np.asarray([estimate]), context_row(context),
                                               tilt_threshold, overshoot)
    path = int(paths[0])
    return {"path": path, "magnitude": rotate[0] if path == ROTATE else translate[0]}


def context_row(context: JointContext) -> np.ndarray:
    """``context`` as ``geometric_batch``'s one-row context batch, float [1, 13]."""
    return np.array([[getattr(context, name) for name in CONTEXT_FIELDS]])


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


__all__ = ["CONTROLLERS", "GEOMETRIC_THRESHOLD", "OVERSHOOT", "TILT_THRESHOLD", "context_row",
           "control",
           "geometric_action", "geometric_batch", "geometric_magnitudes", "rule_action"]
