"""In-process reference of the ServoXY stage (``fmus/servo_xy/servo_xy.c``), no FMI.

Used by the in-process plant (the FMI overhead benchmark compares the two) and as the
executable specification the C FMU is tested against. The control law per axis and
sub-step (semi-implicit Euler, ``n = ceil(h / substep)`` equal sub-steps)::

    e     = set - pos
    v_cmd = sign(e) * min(v_max, kp * |e|, v_brake(|e|))
    vel  += clamp(v_cmd - vel, -a_max * dt, +a_max * dt)
    pos  += vel * dt

``v_brake`` is the discrete braking curve: the largest speed from which braking at
``a_max`` stops within ``|e|`` under the same Euler update, so the stage never overshoots.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


def braking_speed(e: float, a: float, dt: float) -> float:
    """Largest speed that can brake to rest within distance ``e`` (mm) at ``a`` (mm/s^2)."""
    n = math.floor(0.5 * (math.sqrt(1.0 + 8.0 * e / (a * dt * dt)) - 1.0))
    return (e / dt + 0.5 * a * dt * n * (n + 1.0)) / (n + 1.0)


@dataclass
class ServoXY:
    """Two independent position-controlled axes (mm, s)."""

    kp_per_s: float = 200.0
    v_max_mm_s: float = 20.0
    a_max_mm_s2: float = 2000.0
    substep_s: float = 5e-4
    x_mm: float = 0.0
    y_mm: float = 0.0
    vx_mm_s: float = 0.0
    vy_mm_s: float = 0.0

    def _axis(self, set_mm: float, pos: float, vel: float, n: int, dt: float
              ) -> tuple[float, float]:
        kp, v_max, a_max = self.kp_per_s, self.v_max_mm_s, self.a_max_mm_s2
        dv_max = a_max * dt
        for _ in range(n):
            e = set_mm - pos
            ae = abs(e)
            v_cmd = min(v_max, kp * ae, braking_speed(ae, a_max, dt))
            dv = (-v_cmd if e < 0.0 else v_cmd) - vel
            vel += min(dv_max, max(-dv_max, dv))
            pos += vel * dt
        return pos, vel

    def step(self, h: float, x_set_mm: float, y_set_mm: float) -> None:
        """Advance ``h`` seconds towards the setpoints."""
        if not (math.isfinite(x_set_mm) and math.isfinite(y_set_mm)):
            raise ValueError(f"servo setpoint ({x_set_mm}, {y_set_mm}) is not finite")
        if not h > 0.0:
            raise ValueError(f"servo step h = {h} must be positive")
        ratio = h / self.substep_s
        if ratio > 1e9:  # as the C FMU refuses (a loop of 1e9 sub-steps would seem to hang)
            raise ValueError(f"servo step h = {h} needs more than 1e9 sub-steps of "
                             f"{self.substep_s} s")
        n = max(1, math.ceil(ratio * (1.0 - 1e-12)))
        dt = h / n
        self.x_mm, self.vx_mm_s = self._axis(x_set_mm, self.x_mm, self.vx_mm_s, n, dt)
        self.y_mm, self.vy_mm_s = self._axis(y_set_mm, self.y_mm, self.vy_mm_s, n, dt)
