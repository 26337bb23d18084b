"""A tiny pure-Python posture env with the spaces of ``twin.env.BoltPostureEnv``.

For fast agent tests: linear (piecewise-linear for ``shaft``) dynamics, no FMU, no physics.

* Observation ``Box(4,) float32``: ``(theta_yz_deg, theta_xz_deg, s_y_mm, s_x_mm)``, exact
  unless ``noise`` (same std in deg and mm) is set.
* ``tree``: ``Dict(path=Discrete(4), magnitude=Box(-1, 1, (1,)))``, magnitude ``m``:
  0 ``(a_x, M_y)``: ``theta_xz -= 2 m`` deg; 1 ``(a_x, T_x)``: ``s_x -= 0.6 m`` mm;
  2 ``(a_y, M_x)``: ``theta_yz -= 2 m``; 3 ``(a_y, T_y)``: ``s_y -= 0.6 m``. Choosing M where
  T was needed (or back) moves the wrong coordinate.
* ``flat``: ``Box(6,)`` ``(a_x, a_y, M_x, M_y, T_x, T_y)``: ``theta_xz -= 2 M_y``,
  ``theta_yz -= 2 M_x``, ``s_x -= 0.6 (a_x + T_x)``, ``s_y -= 0.6 (a_y + T_y)``.
* ``shaft``: ``Box(2,)`` ``(dx, dy)``: per axis, a tilted bolt (``|theta| > tilt_tol``)
  rotates (``theta -= 2 d``), an upright one translates (``s -= 0.6 d``).
* Reward ``cos(pi L / 4) - 1`` with ``L = min(||(theta/4 deg, s/1 mm)||_2, 2)`` (adaptive
  reward, ``L_max = 2``). Terminated on success (``|theta| <= tilt_tol`` both, radial offset
  ``<= offset_tol``), truncated after ``max_steps``; ``info["success"]``.
"""

from __future__ import annotations

import math
import os
import signal
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

TILT_STEP_DEG = 2.0
MOVE_STEP_MM = 0.6
SCALES = np.array([4.0, 4.0, 1.0, 1.0])
OBS_LIMITS = np.array([15.0, 15.0, 5.0, 5.0], dtype=np.float32)
YZ, XZ, SY, SX = range(4)


class TinyPostureEnv(gym.Env[np.ndarray, Any]):
    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, action_type: str = "tree", max_steps: int = 20,
                 init_tilt_deg: float = 3.0, init_offset_mm: float = 0.5,
                 tilt_tol_deg: float = 0.5, offset_tol_mm: float = 0.2,
                 noise: float = 0.0) -> None:
        if action_type not in ("tree", "flat", "shaft"):
            raise ValueError(f"action_type = {action_type!r}: expected tree, flat or shaft")
        self.action_type = action_type
        self.max_steps = max_steps
        self.init = np.array([init_tilt_deg, init_tilt_deg, init_offset_mm, init_offset_mm])
        self.tilt_tol, self.offset_tol, self.noise = tilt_tol_deg, offset_tol_mm, noise
        self.observation_space = spaces.Box(-OBS_LIMITS, OBS_LIMITS, dtype=np.float32)
        if action_type == "tree":
            self.action_space: spaces.Space[Any] = spaces.Dict({
                "path": spaces.Discrete(4),
                "magnitude": spaces.Box(-1.0, 1.0, (1,), np.float32)})
        else:
            size = 6 if action_type == "flat" else 2
            self.action_space = spaces.Box(-1.0, 1.0, (size,), np.float32)
        self.state = np.zeros(4)
        self.steps = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if options and "state" in options:
            self.state = np.asarray(options["state"], dtype=float).copy()
        else:
            self.state = self.np_random.uniform(-self.init, self.init)
        self.steps = 0
        return self._observe(), {"success": False}

    def _apply(self, action: Any) -> None:
        s = self.state
        if self.action_type == "tree":
            path = int(action["path"])
            m = float(np.clip(np.asarray(action["magnitude"]).reshape(-1)[0], -1.0, 1.0))
            index, gain = ((XZ, TILT_STEP_DEG), (SX, MOVE_STEP_MM), (YZ, TILT_STEP_DEG),
                           (SY, MOVE_STEP_MM))[path]
            s[index] -= gain * m
        elif self.action_type == "flat":
            a_x, a_y, m_x, m_y, t_x, t_y = np.clip(np.asarray(action, float), -1.0, 1.0)
            s -= np.array([TILT_STEP_DEG * m_x, TILT_STEP_DEG * m_y,
                           MOVE_STEP_MM * (a_y + t_y), MOVE_STEP_MM * (a_x + t_x)])
        else:
            dx, dy = np.clip(np.asarray(action, float), -1.0, 1.0)
            for tilt, offset, d in ((XZ, SX, dx), (YZ, SY, dy)):
                if abs(s[tilt]) > self.tilt_tol:
                    s[tilt] -= TILT_STEP_DEG * d
                else:
                    s[offset] -= MOVE_STEP_MM * d
        np.clip(s, -OBS_LIMITS, OBS_LIMITS, out=s)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self._apply(action)
        self.steps += 1
        loss = min(float(np.linalg.norm(self.state / SCALES)), 2.0)
        reward = math.cos(math.pi * loss / 4.0) - 1.0
        s = self.state
        success = bool(abs(s[YZ]) <= self.tilt_tol and abs(s[XZ]) <= self.tilt_tol
                       and math.hypot(s[SY], s[SX]) <= self.offset_tol)
        truncated = not success and self.steps >= self.max_steps
        return self._observe(), reward, success, truncated, {"success": success, "loss": loss}

    def _observe(self) -> np.ndarray:
        obs = self.state + self.noise * self.np_random.standard_normal(4) if self.noise \
            else self.state
        return np.clip(obs, -OBS_LIMITS, OBS_LIMITS).astype(np.float32)


class KillOnce(TinyPostureEnv):
    """The tiny env whose worker process is killed (SIGKILL) at its ``at``-th step, once
    per ``marker`` file: a lost worker, not an episode that kills it on every replay."""

    def __init__(self, marker: str, at: int) -> None:
        super().__init__("tree", noise=0.05)
        self.marker, self.at, self.count = marker, at, 0

    def step(self, action: Any) -> Any:
        self.count += 1
        if self.count == self.at and self._first():
            os.kill(os.getpid(), signal.SIGKILL)
        return super().step(action)

    def _first(self) -> bool:
        try:  # atomic: of two workers at the same step only one is killed
            os.close(os.open(self.marker, os.O_CREAT | os.O_EXCL))
        except FileExistsError:
            return False
        return True
