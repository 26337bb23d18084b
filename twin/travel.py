"""Rotation moves planned within the stage's travel.

A rotation pivots the bolt about the hole edge on the side it turns towards, so the shaft
first brings the shank to that wall and then pushes on: from a head near one wall, a tilt
that needs the far one can ask for more stage travel than the stage has. The stage scales
such a setpoint back onto its travel circle (``twin.env``), the shank never reaches the
wall, and the same rotation is asked again until the episode runs out of time.

The wall is round, though: a crossing held on it slides along it, and a push at another
angle pivots the bolt about another point of the edge (``twin.kinematics``). So the tilt
can often be corrected within the travel by another path: approach the wall where the
pivot ends nearer the engagement position, or correct the tilt in two pivots about two
points of the edge. ``plan_rotation`` searches such paths in the joint model: short
sequences of straight moves (``DIRECTIONS`` directions x ``LENGTHS`` of the max move),
every setpoint kept on or inside the travel circle as the stage keeps it, none that the
model predicts to wedge the bolt; it returns the first move of the sequence that ends
nearest the asked tilt (fewer moves on a tie, then the setpoint nearer the engagement
position), as commanded (the stage scales it back onto the circle as the plan assumed). The
cost is the tilt alone: on a mixed tree path (one axis rotates, the other translates) the
translating axis is asked to keep its tilt, and its asked translation is not planned. The
env calls it only where the joint model's own rotation move would leave the
travel circle, with the switch ``episode.plan_within_travel`` on, so every other move is
unchanged. Receding horizon: the next step plans again from the new estimate.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

from twin.kinematics import JointKinematics, Pose, Vec2

#: Move directions tried at every step of a plan (evenly spaced round the circle).
DIRECTIONS = 24
#: Move lengths tried, as shares of the step's max move per axis.
LENGTHS = (0.25, 0.5, 1.0)
#: Moves looked ahead (an approach to another point of the wall, then up to two pivots).
DEPTH = 3
#: Paths kept from one look-ahead step to the next (the nearest the asked tilt).
BEAM = 24


class _Node(NamedTuple):
    cost: float
    """Distance of the predicted tilt from the asked one (deg)."""
    depth: int
    reach: float
    """The setpoint's distance from the engagement position (mm)."""
    pose: Pose
    setpoint: Vec2
    first: Vec2
    """The plan's first move (mm)."""


def _on_stage(setpoint: Vec2, move: Vec2, travel_mm: float) -> Vec2:
    """The setpoint after ``move`` as the stage takes it: scaled back onto its travel
    circle where it would leave it."""
    x, y = setpoint[0] + move[0], setpoint[1] + move[1]
    radius = math.hypot(x, y)
    if radius > travel_mm:
        x, y = x * travel_mm / radius, y * travel_mm / radius
    return x, y


@functools.cache
def candidate_moves(max_move_mm: float) -> tuple[Vec2, ...]:
    """The moves a plan is built from: ``DIRECTIONS`` x ``LENGTHS``, within the max move per
    axis (scaled as a whole, keeping the direction); one tuple per max move."""
    moves: list[Vec2] = []
    for k in range(DIRECTIONS):
        angle = 2.0 * math.pi * k / DIRECTIONS
        ux, uy = math.cos(angle), math.sin(angle)
        peak = max(abs(ux), abs(uy))  # the longer axis at the max move
        moves.extend((ux / peak * share * max_move_mm, uy / peak * share * max_move_mm)
                     for share in LENGTHS)
    return tuple(moves)


def plan_rotation(kin: JointKinematics, pose: Pose, target_tilt_deg: Vec2, setpoint: Vec2,
                  travel_mm: float, max_move_mm: float, fallback: Vec2) -> Vec2:
    """First move (mm) of the path within ``travel_mm`` that brings the tilt of ``pose``
    nearest ``target_tilt_deg`` (theta_xz, theta_yz); ``setpoint`` is where the stage is
    now (mm from the engagement position). ``fallback`` (the joint model's own rotation
    move) is kept where no path gets nearer the asked tilt than it does."""
    if not all(math.isfinite(v) for v in (*pose, *target_tilt_deg, *setpoint)):
        return fallback  # nothing to plan from; the env's plant check reports the fault

    def cost(p: Pose) -> float:
        return math.hypot(p[0] - target_tilt_deg[0], p[1] - target_tilt_deg[1])

    def expand(node: _Node, move: Vec2) -> _Node | None:
        new = _on_stage(node.setpoint, move, travel_mm)
        step = (new[0] - node.setpoint[0], new[1] - node.setpoint[1])
        motion = kin.predict(node.pose, step)
        if motion.wedged:
            return None
        # the first move as commanded: the env scales it back onto the circle the same way
        # (and flags it), and it keeps within the max move per axis
        first = move if node.depth == 0 else node.first
        return _Node(cost(motion.pose), node.depth + 1, math.hypot(*new), motion.pose, new,
                     first)

    moves = candidate_moves(max_move_mm)
    start = _Node(cost(pose), 0, math.hypot(*setpoint), Pose(*pose), setpoint, (0.0, 0.0))
    plain = expand(start, fallback)
    reference = plain if plain is not None else start  # what the fallback gets to
    best, frontier = reference, [start]
    for _ in range(DEPTH):
        seen: dict[tuple[int, int, int, int], _Node] = {}
        for node in frontier:
            for move in moves:
                child = expand(node, move)
                if child is None:
                    continue
                # one path per cell of setpoint (0.05 mm) and tilt (0.02 deg): the beam
                # keeps different approaches instead of many copies of one
                key = (round(child.setpoint[0] / 0.05), round(child.setpoint[1] / 0.05),
                       round(child.pose[0] / 0.02), round(child.pose[1] / 0.02))
                if key not in seen or child < seen[key]:
                    seen[key] = child
        frontier = sorted(seen.values())[:BEAM]
        if frontier and frontier[0] < best:
            best = frontier[0]
    return best.first if best.cost < reference.cost else fallback


__all__ = ["BEAM", "DEPTH", "DIRECTIONS", "LENGTHS", "candidate_moves", "plan_rotation"]
