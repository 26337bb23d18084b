"""The environment's action spaces and what each action asks of the shaft.

Primitive actions (paper section 4.1): shaft displacements ``a_x, a_y``, bolt rotations
``M_x`` (about x: changes ``theta_yz``) and ``M_y`` (changes ``theta_xz``), bolt
translations ``T_x, T_y``. The probabilistic tree (Interpretive Structural Modelling,
``agent.tree``) orders them as ``F = {a_x -> {M_y, T_x}; a_y -> {M_x, T_y}}``: two roots,
the shaft axes, each with a rotation and a translation leaf (``TREE_PATHS``).

Action types:

* ``tree``: ``Dict(path=Discrete(4), magnitude=Box(2,))``. The x-y stage moves both axes
  at once, so an action takes one leaf under *each* root (``TREE_ACTIONS``; the paper's
  rule (19) is a choice per root) with one signed magnitude per root in [-1, 1]: a
  rotation leaf asks for ``m * max_tilt_step_deg`` of tilt change, a translation leaf for
  ``m * max_shaft_move_mm`` of offset change.
* ``flat``: ``Box(6,)``, the six primitives ``(a_x, a_y, M_x, M_y, T_x, T_y)`` summed:
  raw shaft moves plus the rotation and the translation they ask for.
* ``shaft``: ``Box(2,)``, the shaft move ``(dx, dy) * max_shaft_move_mm``.

What a rotation or translation means is the scenario's ``episode.rotation_model``:

* ``contact`` (default): the contact-aware joint model (``twin.kinematics``) applied to
  the station's pose *estimate* (never the true pose): a rotation approaches the wall along
  the tilt change and pivots about the hole edge; a translation moves the bolt as far as it
  can go without touching the wall (so it does not tilt it). The move is then scaled down
  as a whole to ``max_shaft_move_mm`` (one straight segment of the planned move).
  Where a ``tree`` rotation's move would take the setpoint off the stage's travel circle,
  the env can plan it within the travel instead (``episode.plan_within_travel``,
  ``twin.travel``; ``asked_tilt_change`` gives the tilt the action asks for).
* ``lever``: the earlier reading, a rotation by ``dtheta`` is the lever move
  ``L tan(dtheta)`` of its own axis, a translation the raw move; clipped per axis.

``shaft`` moves are clipped per axis under both models.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Literal

import numpy as np
from gymnasium import spaces

from twin.kinematics import Pose
from twin.observation import JointContext

ActionType = Literal["tree", "flat", "shaft"]
ACTION_TYPES: tuple[str, ...] = ("tree", "flat", "shaft")
RotationModel = Literal["contact", "lever"]
ROTATION_MODELS: tuple[str, ...] = ("contact", "lever")
#: Root-to-leaf paths of the probabilistic tree (what ``agent.tree`` derives by ISM).
TREE_PATHS: tuple[tuple[str, str], ...] = (("a_x", "M_y"), ("a_x", "T_x"),
                                           ("a_y", "M_x"), ("a_y", "T_y"))
#: A tree action: the leaf taken under each root (a_x, a_y); index = 2 * x_leaf + y_leaf.
TREE_ACTIONS: tuple[tuple[str, str], ...] = (("M_y", "M_x"), ("M_y", "T_y"),
                                             ("T_x", "M_x"), ("T_x", "T_y"))
#: The two pure tree actions: rotate both tilts, translate both offsets.
ROTATE, TRANSLATE = 0, 3
FLAT_NAMES = ("a_x", "a_y", "M_x", "M_y", "T_x", "T_y")


def tree_action_index(x_leaf: str, y_leaf: str) -> int:
    """Index in ``TREE_ACTIONS`` of the leaf pair (``ValueError`` for a wrong pair)."""
    try:
        return TREE_ACTIONS.index((x_leaf, y_leaf))
    except ValueError:
        raise ValueError(f"tree leaves ({x_leaf!r}, {y_leaf!r}): expected one of "
                         f"{TREE_ACTIONS}") from None


def action_space(action_type: str) -> spaces.Space[Any]:
    """The Gymnasium space of an action type."""
    if action_type == "tree":
        return spaces.Dict({"path": spaces.Discrete(len(TREE_ACTIONS)),
                            "magnitude": spaces.Box(-1.0, 1.0, (2,), np.float32)})
    if action_type == "flat":
        return spaces.Box(-1.0, 1.0, (6,), np.float32)
    if action_type == "shaft":
        return spaces.Box(-1.0, 1.0, (2,), np.float32)
    raise ValueError(f"action_type = {action_type!r}: expected one of {ACTION_TYPES}")


def _vector(action: Any, size: int, what: str) -> np.ndarray:
    raw = np.asarray(action) if not isinstance(action, (str, bytes)) else np.empty(0, str)
    # numbers only: NumPy would read "0.5", True or a date as one
    a = raw.astype(float).reshape(-1) if raw.dtype.kind in "iuf" else np.empty(0)
    if a.size != size:
        raise ValueError(f"{what} action {action!r}: expected {size} numbers")
    if not all(map(math.isfinite, a.tolist())):  # NaN would reach the servo as a setpoint
        raise ValueError(f"{what} action {action!r}: not finite; expected {size} numbers "
                         "(a policy that diverged?)")
    return np.clip(a, -1.0, 1.0)


def tree_path(value: Any) -> int:
    """A tree action's ``path``: one whole number 0..len(TREE_ACTIONS) - 1 (an int, a NumPy
    integer or a one-element integer array, as a sampler gives it); ``ValueError`` else."""
    a = np.asarray(value) if not isinstance(value, (str, bytes, bool)) else np.empty(0)
    if a.size == 1 and a.dtype.kind in "iu" and 0 <= int(a.reshape(-1)[0]) < len(TREE_ACTIONS):
        return int(a.reshape(-1)[0])
    raise ValueError(f"tree action path = {value!r}: expected an integer 0.."
                     f"{len(TREE_ACTIONS) - 1}")


def shaft_move(action: Any, action_type: str, estimate: Pose, context: JointContext,
               rotation_model: str = "contact") -> np.ndarray:
    """Shaft move (dx, dy) in mm that ``action`` asks for, within ``max_move_mm``."""
    s = context.max_move_mm
    if action_type == "shaft":
        return _vector(action, 2, "shaft") * s
    if rotation_model not in ROTATION_MODELS:
        raise ValueError(f"rotation_model = {rotation_model!r}: expected one of "
                         f"{ROTATION_MODELS}")
    if action_type == "flat":
        a_x, a_y, m_x, m_y, t_x, t_y = _vector(action, 6, "flat")
        move = _flat_move(a_x, a_y, m_x, m_y, t_x, t_y, estimate, context, rotation_model)
    elif action_type == "tree":
        if not isinstance(action, Mapping) or not {"path", "magnitude"} <= set(action):
            raise ValueError(f"tree action {action!r}: expected a dict with 'path' (0.."
                             f"{len(TREE_ACTIONS) - 1}) and 'magnitude' (2 numbers)")
        path = tree_path(action["path"])
        m = _vector(action["magnitude"], 2, "tree magnitude")
        move = _tree_move(TREE_ACTIONS[path], m, estimate, context, rotation_model)
    else:
        raise ValueError(f"action_type = {action_type!r}: expected one of {ACTION_TYPES}")
    return limit_move(move, s, uniform=rotation_model == "contact")


def asked_tilt_change(action: Any, context: JointContext) -> tuple[float, float] | None:
    """The tilt change (d theta_xz, d theta_yz; deg) a ``tree`` action's rotation leaves ask
    for (0 on an axis that translates); None when neither root rotates."""
    leaves = TREE_ACTIONS[tree_path(action["path"])]
    rot_x, rot_y = leaves[0] == "M_y", leaves[1] == "M_x"
    if not (rot_x or rot_y):
        return None
    m = _vector(action["magnitude"], 2, "tree magnitude") * context.max_tilt_step_deg
    return (float(m[0]) if rot_x else 0.0, float(m[1]) if rot_y else 0.0)


def limit_move(move: np.ndarray, max_move_mm: float, uniform: bool) -> np.ndarray:
    """``move`` within ``max_move_mm`` per axis: scaled as a whole or clipped per axis."""
    move = np.asarray(move, dtype=float)
    if not uniform:
        return np.clip(move, -max_move_mm, max_move_mm)
    x, y = move.tolist()  # two numbers: Python's max and product, the same floats
    peak = max(abs(x), abs(y))
    if not peak > max_move_mm:
        return move
    scale = max_move_mm / peak
    return np.array([x * scale, y * scale])


def _lever_move(context: JointContext, dtheta_deg: float) -> float:
    return context.lever_mm * math.tan(math.radians(dtheta_deg))


def _tree_move(leaves: tuple[str, str], m: np.ndarray, estimate: Pose,
               context: JointContext, rotation_model: str) -> np.ndarray:
    s, r = context.max_move_mm, context.max_tilt_step_deg
    rot_x, rot_y = leaves[0] == "M_y", leaves[1] == "M_x"
    if rotation_model == "lever":
        return np.array([_lever_move(context, m[0] * r) if rot_x else m[0] * s,
                         _lever_move(context, m[1] * r) if rot_y else m[1] * s])
    kin = context.kinematics()
    if rot_x and rot_y:
        return np.array(kin.rotation_move(estimate, (m[0] * r, m[1] * r)))
    if rot_x:
        return np.array(kin.rotation_move(estimate, (m[0] * r, 0.0), "x", m[1] * s))
    if rot_y:
        return np.array(kin.rotation_move(estimate, (0.0, m[1] * r), "y", m[0] * s))
    return np.array(kin.translation_move(estimate, (m[0] * s, m[1] * s)))


def _flat_move(a_x: float, a_y: float, m_x: float, m_y: float, t_x: float, t_y: float,
               estimate: Pose, context: JointContext, rotation_model: str) -> np.ndarray:
    s, r = context.max_move_mm, context.max_tilt_step_deg
    raw = np.array([a_x * s, a_y * s])
    if rotation_model == "lever":
        return raw + np.array([_lever_move(context, m_y * r) + t_x * s,
                               _lever_move(context, m_x * r) + t_y * s])
    kin = context.kinematics()
    rotation = kin.rotation_move(estimate, (m_y * r, m_x * r))
    translation = kin.translation_move(estimate, (t_x * s, t_y * s))
    return raw + np.asarray(rotation) + np.asarray(translation)


__all__ = ["ACTION_TYPES", "FLAT_NAMES", "ROTATE", "ROTATION_MODELS", "TRANSLATE",
           "TREE_ACTIONS", "TREE_PATHS", "ActionType", "RotationModel", "action_space",
           "asked_tilt_change", "limit_move", "shaft_move", "tree_action_index"]
