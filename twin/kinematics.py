"""Contact-aware joint kinematics: what a shaft move does to a bolt in a clearance hole.

Pure geometry of the joint (no Exudyn, no FMI), used by the environment's ``M`` (rotate)
and ``T`` (translate) primitives, by the station's pose estimator and by the scripted
``geometric`` controller: one model of the joint, written once.

The model (lateral plane, mm; the socket holds the head centre ``S`` and the bolt's
orientation, the hole is a round wall of radius ``c`` = radial clearance at the plate's top
edge ``z = 0`` and bottom edge ``z = -t``):

* the axis crosses the bottom edge at ``b = S - L tau`` and the top edge at
  ``p = S - L_top tau``, where ``tau = (tan theta_xz, tan theta_yz)``, ``L`` is the head
  centre's height above the bottom edge and ``L_top`` its height above the top edge;
* the head follows the shaft (a stiff socket); while neither crossing touches the wall the
  bolt *translates* with it (the floating socket keeps its orientation);
* once a crossing touches, it stays on the wall and slides along it (wall friction is
  small next to the socket: the bolt *pivots* about the contact). A crossing held on a
  circle of radius ``c`` while the head moves by ``ds`` along a fixed direction ``psi``
  turns at ``dphi/ds = sin(psi - phi) / c``, i.e.
  ``tan((phi - psi) / 2) = tan((phi0 - psi) / 2) exp(-s / c)``: a push straight at the wall
  pivots about a fixed point (``L tan(dtheta)`` of head travel per tilt change), a push
  along the wall slides the bolt with little tilt change;
* when the other crossing reaches the opposite wall the bolt is wedged: the model stops
  there (``Motion.wedged``; in the twin the wall force rises and the episode jams).

Checked against the Exudyn twin (``tests/twin/test_kinematics.py``): a rotation move gets
the asked tilt change within 15 %, a translation move changes the tilt by < 0.1 deg.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

from twin.geometry import JointGeometry, Pose

Vec2 = tuple[float, float]
#: Distances (mm) below this count as zero (a crossing this close to the wall touches it).
EPS_MM = 1e-9
#: Iterations of the rotation inverse (it converges in 3-8 where a solution exists).
MAX_NEWTON = 20
#: Tilt accuracy the rotation inverse stops at (deg; the vision noise is 0.05 deg).
NEWTON_TOL_DEG = 1e-4
#: Clearance kept by a translation move between each crossing and the wall (mm).
TRANSLATION_MARGIN_MM = 0.02


class Motion(NamedTuple):
    """Predicted outcome of a shaft move."""

    pose: Pose
    """Posture after the move."""
    contact: str
    """Which crossing bore on the wall: ``none``, ``bottom`` or ``top``."""
    wedged: bool
    """True when the move would push the bolt past the tilt the hole allows (jam)."""


def _norm(v: Vec2) -> float:
    return math.hypot(v[0], v[1])


def _exit_distance(p: Vec2, u: Vec2, radius: float) -> float:
    """Distance ``s >= 0`` along unit ``u`` from ``p`` to the circle of ``radius``.

    ``p`` inside (or on) the circle; a point on the circle moving outwards exits at 0.
    """
    pu = p[0] * u[0] + p[1] * u[1]
    pp = p[0] * p[0] + p[1] * p[1]
    disc = pu * pu - (pp - radius * radius)
    return max(0.0, -pu + math.sqrt(max(disc, 0.0)))


def _root(f: Callable[[float], float], lo: float, hi: float, tol: float = 1e-7) -> float:
    """Root of ``f`` in ``[lo, hi]`` with ``f(lo) >= 0 > f(hi)`` (Illinois regula falsi);
    returns a point where ``f >= 0`` within ``tol`` of the root."""
    f_lo, f_hi = f(lo), f(hi)
    side = 0
    for _ in range(60):
        if hi - lo <= tol:
            break
        mid = (lo * f_hi - hi * f_lo) / (f_hi - f_lo) if f_hi != f_lo else 0.5 * (lo + hi)
        if not lo < mid < hi:
            mid = 0.5 * (lo + hi)
        f_mid = f(mid)
        if f_mid >= 0.0:
            lo, f_lo = mid, f_mid
            if side == 1:
                f_hi *= 0.5
            side = 1
        else:
            hi, f_hi = mid, f_mid
            if side == -1:
                f_lo *= 0.5
            side = -1
        if abs(f_mid) < 1e-11:
            break
    return lo


def _axis(e: float, d: float, t: float) -> float:
    """Distance covered after ``t`` (time x speed limit) by a proportional axis with speed
    limit, target ``e``, saturation distance ``d``: at the limit until ``e - d``, then
    exponentially (rate 1/d per unit of t)."""
    t_sat = max(0.0, e - d)
    if t <= t_sat:
        return t
    rest = min(e, d)
    return e - rest * math.exp(-(t - t_sat) / d)


def _slide(q: Vec2, psi: float, s: float, radius: float, friction: float = 0.0) -> Vec2:
    """Point held on the circle at ``q`` after the head moved ``s`` along angle ``psi``.

    Without friction the point turns towards ``psi`` at ``dphi/ds = sin(psi - phi) / c``.
    Coulomb friction ``mu`` holds it while the push is within the friction cone
    ``|psi - phi| <= atan(mu)``; outside, ``sin(x) - mu cos(x) = sin(x - beta) / cos(beta)``
    gives the same law towards the cone's edge ``psi -+ beta`` at the rate
    ``1 / (c cos(beta))``.
    """
    phi0 = math.atan2(q[1], q[0])
    gap = math.remainder(psi - phi0, 2.0 * math.pi)
    beta = math.atan(friction)
    if abs(gap) <= beta or abs(abs(gap) - math.pi) < 1e-12:  # held, or pulled straight off
        return q
    target = psi - math.copysign(beta, gap)
    half = math.remainder(phi0 - target, 2.0 * math.pi) / 2.0
    phi = target + 2.0 * math.atan(math.tan(half) * math.exp(-s / (radius * math.cos(beta))))
    return radius * math.cos(phi), radius * math.sin(phi)


@dataclass(frozen=True)
class JointKinematics:
    """The contact-aware model of one joint (lengths in mm).

    ``lever_mm`` and ``top_lever_mm`` are the head centre's heights above the hole's bottom
    and top edge (the head's height changes by a few microns with the tilt; the model
    takes them as constant).
    """

    clearance_mm: float
    """Radial clearance ``c``: radius of the wall circle the axis crossings live in."""
    lever_mm: float
    """Head centre above the bottom edge, ``L`` (the pivot lever of a rotation)."""
    top_lever_mm: float
    """Head centre above the top edge, ``L_top`` (``L - L_top`` = plate thickness)."""
    friction: float = 0.0
    """Coulomb friction of shank on hole edge: a push within ``atan(friction)`` of the
    wall's normal pivots about a fixed point, a push along the wall slides less."""
    saturation_mm: float = 0.0
    """Stage axes run at their speed limit until this far from the target (speed limit /
    position gain); 0: the head moves along a straight line."""

    def __post_init__(self) -> None:
        if not (self.clearance_mm > 0 and self.lever_mm > self.top_lever_mm > 0):
            raise ValueError(f"JointKinematics{self!r}: expected clearance > 0 and "
                             "lever > top lever > 0")
        if not self.saturation_mm >= 0:
            raise ValueError(f"JointKinematics saturation_mm = {self.saturation_mm!r}: "
                             "expected >= 0")

    @classmethod
    def from_geometry(cls, geometry: JointGeometry, bearing_gap_mm: float = 0.0,
                      friction: float = 0.0, saturation_mm: float = 0.0) -> JointKinematics:
        """The model of an upright bolt of ``geometry`` as placed by the twin."""
        _, face = geometry.placement_mm(0.0, 0.0, 0.0, 0.0, bearing_gap_mm)
        head_z = face[2] + geometry.head_centre_height_mm
        return cls(geometry.radial_clearance_mm, head_z + geometry.plate_thickness_mm, head_z,
                   friction, saturation_mm)

    @property
    def max_tilt_tan(self) -> float:
        """``tan`` of the largest tilt the hole allows (both crossings on opposite walls)."""
        return 2.0 * self.clearance_mm / (self.lever_mm - self.top_lever_mm)

    # ------------------------------------------------------------------ geometry
    def crossings(self, pose: Pose) -> tuple[Vec2, Vec2]:
        """Axis crossings of the bottom and the top edge (mm)."""
        tx, ty = math.tan(math.radians(pose[0])), math.tan(math.radians(pose[1]))
        sx, sy = pose[2], pose[3]
        return ((sx - self.lever_mm * tx, sy - self.lever_mm * ty),
                (sx - self.top_lever_mm * tx, sy - self.top_lever_mm * ty))

    def wall_gap_mm(self, pose: Pose) -> float:
        """Smallest distance of a crossing to the wall (mm; negative: into the wall)."""
        bottom, top = self.crossings(pose)
        return self.clearance_mm - max(_norm(bottom), _norm(top))

    def _pose(self, head: Vec2, bottom: Vec2) -> Pose:
        tx = (head[0] - bottom[0]) / self.lever_mm
        ty = (head[1] - bottom[1]) / self.lever_mm
        return Pose(math.degrees(math.atan(tx)), math.degrees(math.atan(ty)), head[0], head[1])

    # ------------------------------------------------------------------ forward model
    def predict(self, pose: Pose, move: Vec2) -> Motion:
        """Posture after the head moves by ``move`` (mm) along the stage's path
        (``stage_path``: straight lines between the points where an axis leaves its speed
        limit)."""
        current, contact = Pose(*pose), "none"
        last = (0.0, 0.0)
        for point in self.stage_path(move):
            step = self.predict_line(current, (point[0] - last[0], point[1] - last[1]))
            current, last = step.pose, point
            contact = step.contact if step.contact != "none" else contact
            if step.wedged:
                return Motion(current, contact, True)
        return Motion(current, contact, False)

    def stage_path(self, move: Vec2) -> list[Vec2]:
        """Way points of a move of an x-y stage whose axes each run at the speed limit
        until ``saturation_mm`` from their target, then close in exponentially at the same
        rate (a proportional position loop): the first point is where the first axis
        leaves its limit, the second where the other one does, the third the target."""
        d = self.saturation_mm
        ex, ey = abs(move[0]), abs(move[1])
        if d <= 0.0 or max(ex, ey) <= d:  # never saturated: both axes close in alike
            return [move]
        t_x, t_y = max(0.0, ex - d), max(0.0, ey - d)  # time x speed limit to leave it

        def at(t: float) -> Vec2:
            return (math.copysign(_axis(ex, d, t), move[0]),
                    math.copysign(_axis(ey, d, t), move[1]))

        return [at(min(t_x, t_y)), at(max(t_x, t_y)), move]

    def predict_line(self, pose: Pose, move: Vec2) -> Motion:
        """Posture after the head moves by ``move`` (mm) along a straight line.

        Phases: translation until a crossing touches the wall, then a pivot about that
        crossing (which slides along the wall). When the other crossing reaches the wall
        too, the pivot goes on about it if the first one can leave the wall inwards (a bolt
        standing upright at the wall, pushed outwards, tips about the top edge); if not,
        the bolt is wedged between opposite walls and the motion stops there.
        """
        length = _norm(move)
        if length < EPS_MM:
            return Motion(Pose(*pose), "none", False)
        u = (move[0] / length, move[1] / length)
        psi = math.atan2(u[1], u[0])
        c = self.clearance_mm
        bottom, top = self.crossings(pose)
        s_bottom, s_top = _exit_distance(bottom, u, c), _exit_distance(top, u, c)
        s_hit = min(s_bottom, s_top)
        if length <= s_hit:
            return Motion(Pose(pose[0], pose[1], pose[2] + move[0], pose[3] + move[1]),
                          "none", False)
        which = "bottom" if s_bottom <= s_top else "top"
        held = bottom if which == "bottom" else top
        current = Pose(pose[0], pose[1], pose[2] + s_hit * u[0], pose[3] + s_hit * u[1])
        q = (held[0] + s_hit * u[0], held[1] + s_hit * u[1])
        done = s_hit
        for _ in range(3):  # at most bottom -> top -> bottom switches in one straight move
            end = self._pivot(current, u, q, psi, length - done, which)
            if not self._other_outside(end, which):
                return Motion(end, which, False)
            # Where the other crossing meets the wall: a root of its gap, in (0, rest].
            lo = _root(functools.partial(self._gap_after, current, u, q, psi, which),
                       0.0, length - done)
            current = self._pivot(current, u, q, psi, lo, which)
            done += lo
            other = "top" if which == "bottom" else "bottom"
            q = self.crossings(current)[0 if other == "bottom" else 1]
            probe = self._pivot(current, u, q, psi, min(1e-4, length - done), other)
            if self._other_outside(probe, other):  # neither can give way: wedged
                return Motion(current, which, True)
            which = other
        return Motion(current, which, True)

    def _pivot(self, pose: Pose, u: Vec2, q: Vec2, psi: float, s: float, which: str
               ) -> Pose:
        """Pose after the head moves ``s`` along ``u`` while crossing ``which`` is held on
        the wall at ``q`` (sliding along it)."""
        held = _slide(q, psi, s, self.clearance_mm, self.friction)
        head = (pose[2] + s * u[0], pose[3] + s * u[1])
        if which == "bottom":
            bottom = held
        else:  # the bottom crossing lies on the line from the head through the top one
            k = self.lever_mm / self.top_lever_mm
            bottom = (head[0] + k * (held[0] - head[0]), head[1] + k * (held[1] - head[1]))
        return self._pose(head, bottom)

    def _gap_after(self, pose: Pose, u: Vec2, q: Vec2, psi: float, which: str, s: float
                   ) -> float:
        return self._other_gap(self._pivot(pose, u, q, psi, s, which), which)

    def _other_gap(self, pose: Pose, which: str) -> float:
        """How far the crossing not held is inside the wall (mm; negative: beyond it)."""
        bottom, top = self.crossings(pose)
        return self.clearance_mm - _norm(top if which == "bottom" else bottom)

    def _other_outside(self, pose: Pose, which: str) -> bool:
        return self._other_gap(pose, which) < -(self.clearance_mm * 1e-9 + 1e-9)

    # ------------------------------------------------------------------ inverse models
    def rotation_move(self, pose: Pose, dtheta_deg: Vec2, axes: str = "xy",
                      other_mm: float = 0.0) -> Vec2:
        """Shaft move (mm) that changes the tilt by ``dtheta_deg`` = (d theta_xz,
        d theta_yz): approach along the tilt change until a crossing bears on the wall,
        then pivot about it.

        ``axes="xy"`` moves both axes; ``"x"`` (``"y"``) moves only that axis and matches
        only its own angle (the tree's ``(a_x, M_y)`` and ``(a_y, M_x)`` paths) while the
        other axis moves by ``other_mm`` (a translation asked at the same time). Where no
        move gives the change exactly (a tilt along the wall the crossing rests on), the
        move that comes closest is returned; ``predict`` tells what it does.
        """
        target = (pose[0] + dtheta_deg[0], pose[1] + dtheta_deg[1])
        t0 = (math.tan(math.radians(pose[0])), math.tan(math.radians(pose[1])))
        t1 = (math.tan(math.radians(target[0])), math.tan(math.radians(target[1])))
        delta = (t1[0] - t0[0], t1[1] - t0[1])
        if axes == "x":
            delta = (delta[0], 0.0)
        elif axes == "y":
            delta = (0.0, delta[1])
        elif axes != "xy":
            raise ValueError(f"axes = {axes!r}: expected 'xy', 'x' or 'y'")
        size = _norm(delta)
        if size < 1e-12:
            fixed = (0.0, other_mm) if axes == "x" else (other_mm, 0.0)
            return (0.0, 0.0) if axes == "xy" else fixed
        u = (delta[0] / size, delta[1] / size)
        bottom, _ = self.crossings(pose)
        reach = _exit_distance(bottom, u, self.clearance_mm) + self.lever_mm * size
        guess = (reach * u[0], reach * u[1])
        if axes == "x":
            guess = (guess[0], other_mm)
        elif axes == "y":
            guess = (other_mm, guess[1])
        return self._short_of_wedging(pose, self._solve(pose, target, guess, axes))

    def _short_of_wedging(self, pose: Pose, move: Vec2) -> Vec2:
        """``move`` cut where the bolt wedges (pushing on would only jam it)."""
        if not self.predict(pose, move).wedged:
            return move
        lo, hi = 0.0, 1.0
        for _ in range(25):  # 3e-8 of the move
            mid = 0.5 * (lo + hi)
            if self.predict(pose, (mid * move[0], mid * move[1])).wedged:
                hi = mid
            else:
                lo = mid
        return (hi * move[0], hi * move[1])

    def _residual(self, pose: Pose, move: Vec2, target: Vec2, axes: str) -> Vec2:
        p = self.predict(pose, move).pose
        r = (p[0] - target[0], p[1] - target[1])
        return (r[0], 0.0) if axes == "x" else (0.0, r[1]) if axes == "y" else r

    def _solve(self, pose: Pose, target: Vec2, guess: Vec2, axes: str) -> Vec2:
        """Newton on the forward model: a finite-difference Jacobian to start, then
        Broyden's rank-one updates (one model call per iteration), steps limited because
        the model has kinks where a contact starts; a fresh Jacobian when one stalls."""
        move = guess
        r = self._residual(pose, move, target, axes)
        best, best_err = move, max(abs(r[0]), abs(r[1]))
        jac: list[list[float]] | None = None
        for _ in range(MAX_NEWTON):
            if best_err < NEWTON_TOL_DEG:
                break
            if jac is None:
                jac = self._jacobian(pose, move, r, target, axes)
            step = _solve_2x2(jac, r, axes)
            if step is None:
                break
            limit = max(0.25 * _norm(move), 0.05)
            n = _norm(step)
            if n > limit:
                step = (step[0] * limit / n, step[1] * limit / n)
            new = (move[0] - step[0], move[1] - step[1])
            r_new = self._residual(pose, new, target, axes)
            err = max(abs(r_new[0]), abs(r_new[1]))
            if err < best_err:
                best, best_err = new, err
            elif err > 2.0 * best_err:  # the secant model broke down: start afresh there
                jac = None
            if jac is not None:  # Broyden: J += (dr - J dx) dx' / |dx|^2
                dx = (-step[0], -step[1])
                dd = dx[0] * dx[0] + dx[1] * dx[1]
                if dd > 0:
                    for i in range(2):
                        pred = jac[i][0] * dx[0] + jac[i][1] * dx[1]
                        corr = (r_new[i] - r[i]) - pred
                        jac[i][0] += corr * dx[0] / dd
                        jac[i][1] += corr * dx[1] / dd
            move, r = new, r_new
        return best

    def _jacobian(self, pose: Pose, move: Vec2, r: Vec2, target: Vec2, axes: str
                  ) -> list[list[float]]:
        """d residual / d move by forward differences (rows: residual, columns: axis)."""
        h = 1e-5
        jac = [[0.0, 0.0], [0.0, 0.0]]
        for j in range(2):
            if (axes == "x" and j == 1) or (axes == "y" and j == 0):
                continue
            probe = (move[0] + h, move[1]) if j == 0 else (move[0], move[1] + h)
            rp = self._residual(pose, probe, target, axes)
            jac[0][j], jac[1][j] = (rp[0] - r[0]) / h, (rp[1] - r[1]) / h
        return jac

    def fd_jacobian(self, start: Pose, move: Vec2, x_pred: Pose,
                    steps: tuple[float, float, float, float]) -> list[list[float]]:
        """d predict(x, move).pose / dx at ``start`` by forward differences (the station's
        filter, ``twin.estimator``): column ``c`` is ``(predict(start + steps[c] e_c,
        move).pose - x_pred) / steps[c]``; rows in pose order."""
        jac = [[0.0] * 4 for _ in range(4)]
        for c, h in enumerate(steps):
            probe = Pose(*(v + (h if i == c else 0.0) for i, v in enumerate(start)))
            p = self.predict(probe, move).pose
            for r in range(4):
                jac[r][c] = (p[r] - x_pred[r]) / h
        return jac

    def translation_move(self, pose: Pose, offset_mm: Vec2,
                         margin_mm: float = TRANSLATION_MARGIN_MM) -> Vec2:
        """Shaft move (mm) that translates the bolt by ``offset_mm`` without tilting it:
        shortened so that both crossings stay ``margin_mm`` clear of the wall (a crossing
        already closer may stay where it is but not come closer)."""
        length = _norm(offset_mm)
        if length < EPS_MM:
            return (0.0, 0.0)
        u = (offset_mm[0] / length, offset_mm[1] / length)
        free = math.inf
        for point in self.crossings(pose):
            radius = max(self.clearance_mm - margin_mm, _norm(point))
            free = min(free, _exit_distance(point, u, radius))
        length = min(length, free)
        return (length * u[0], length * u[1])


def _solve_2x2(jac: list[list[float]], r: Vec2, axes: str) -> Vec2 | None:
    """Solve ``J step = r``; one-axis problems use that axis' own entry."""
    (a, b), (c, d) = jac
    if axes == "x":
        return None if abs(a) < 1e-12 else (r[0] / a, 0.0)
    if axes == "y":
        return None if abs(d) < 1e-12 else (0.0, r[1] / d)
    det = a * d - b * c
    if abs(det) < 1e-12:
        return None
    return ((d * r[0] - b * r[1]) / det, (a * r[1] - c * r[0]) / det)


__all__ = ["JointKinematics", "Motion", "Pose"]
