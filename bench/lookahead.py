"""Where the geometric controller's headroom lies: a lookahead on the twin itself, from
the twin's full state, from the true pose alone and from the station's estimate (default
joint, vision noise on, true-state acceptance).

    .venv/bin/python bench/lookahead.py [--episodes 150] [--futures 4]
                                        [--views full_state true_pose estimate start_error]
                                        [--start-errors 0 0.25 0.5 1] [--vision-scale 1]
                                        [--out bench/results/lookahead.json]

At every step of an episode the lookahead tries a few candidate actions (the controller's
own, its rotation scaled by 0.6-1.4, a translation, a longer translation, and the two
mixed tree paths that rotate one axis and translate the other), plays each on a twin and
continues it with the geometric controller until the episode ends, ``--futures`` times
with fresh vision noise, and takes the candidate with the fewest expected moves (ties:
the controller's own). The episode itself is played on the real twin with its own noise,
so the lookahead never sees the noise to come. What the lookahead starts its twin from:

* ``full_state``: the episode's exact state, by replaying its seed and the actions so far
  on a second twin (the twin is deterministic): pose, socket deflection, contact and
  velocities. No station has this; it is the ceiling of this lookahead.
* ``true_pose``: a twin reset at the true pose: the pose is known, the socket's deflection
  and the contact history are not.
* ``estimate``: a twin reset at the station's pose estimate: what a station that runs its
  own digital twin could do.
* ``start_error``: how well a station must know the episode's start for its own twin to
  find the headroom. Given the shaft setpoints it commanded, the twin's state is a function
  of the initial pose alone (the noise changes what is seen, not what happens), so the
  lookahead replays the setpoints from the initial pose known to within a normal error of
  ``--start-errors`` times the vision noise (drawn once per episode). At 0 this is the
  ``full_state`` view (the second twin's station estimate differs, as its frames have
  their own noise, but the bolt's state is the same); 1 is a station that starts from its
  first frame. Its failed episodes run to the step limit, so it is slow: about 20 s per
  episode at error 1. Not in the default views.

``--vision-scale F`` multiplies the scenario's vision noise (mm and deg) by ``F``: the
same questions for a finer (or coarser) camera; the controller it is paired with then
sees through that camera too.

Every episode is a tuning episode (seeds ``TUNING_SEED_BASE + j`` as in
``bench/headroom.py``), paired with the controller on the same episodes; the difference of
moves comes with its standard error. The controller's episodes also give the station
estimate's error (``estimate_error_rms``: deg, deg, mm, mm, over its decisions). Writes
``--out`` (default ``bench/results/lookahead.json``) and prints a table; the default views
take 10-15 minutes here.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shlex
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "results" / "lookahead.json"
SCENARIO = ROOT / "scenarios" / "default.yaml"
#: The tuning episodes of bench/headroom.py (below the evaluation seeds, 10 000 + j).
TUNING_SEED_BASE = 7000
#: Rotation scales the lookahead tries besides the controller's own rotation.
ROTATION_SCALES = (0.6, 0.8, 1.2, 1.4)
#: Moves charged for an episode that fails (more than any episode's step limit).
FAILED_MOVES = 400.0
VIEWS = ("full_state", "true_pose", "estimate", "start_error")
#: Views run without ``--views`` (start_error is slow: see the module docstring).
DEFAULT_VIEWS = ("full_state", "true_pose", "estimate")
#: Largest ``--start-errors`` (x the vision noise): beyond it few poses are feasible.
MAX_START_ERROR = 5.0
#: Draws of a start guess before giving up on a feasible pose.
MAX_DRAWS = 1000

Action = dict[str, Any]


def _action(path: int, magnitude: Any) -> Action:
    return {"path": int(path),
            "magnitude": np.clip(np.asarray(magnitude, dtype=np.float32), -1.0, 1.0)}


class Station:
    """An env (``make_env``, in-process plant) and the geometric controller on it; the
    vision noise x ``vision_scale`` (a finer or coarser camera)."""

    def __init__(self, vision_scale: float = 1.0) -> None:
        from twin.env import make_env
        from twin.scenario import load_scenario

        scenario = load_scenario(SCENARIO)
        sensing = scenario.sensing.model_copy(update={
            "vision_noise_mm": scenario.sensing.vision_noise_mm * vision_scale,
            "vision_noise_deg": scenario.sensing.vision_noise_deg * vision_scale})
        scenario = scenario.model_copy(update={"sensing": sensing})
        self.env = make_env(scenario, plant="inprocess").unwrapped
        self.max_steps = self.env.max_steps

    def _controller(self, obs: np.ndarray
                    ) -> tuple[int, np.ndarray, np.ndarray, tuple[float, ...]]:
        """The controller's path, rotation and translation magnitudes, and the estimate."""
        from twin.controllers import context_row, geometric_batch

        layout = self.env.layout
        context = layout.context(obs)
        estimate = tuple(layout.best_estimate(obs, context))
        paths, rotate, translate = geometric_batch(np.asarray([estimate]),
                                                   context_row(context))
        return int(paths[0]), rotate[0], translate[0], estimate

    def own(self, obs: np.ndarray) -> Action:
        """The controller's action for observation ``obs``."""
        from twin.actions import ROTATE

        path, rot, tra, _ = self._controller(obs)
        return _action(path, rot if path == ROTATE else tra)

    def plan(self, obs: np.ndarray) -> tuple[list[Action], tuple[float, ...]]:
        """The lookahead's candidates (the controller's own first) and the pose estimate,
        for observation ``obs``."""
        from twin.actions import ROTATE, TRANSLATE

        path, rot, tra, estimate = self._controller(obs)
        own = _action(path, rot if path == ROTATE else tra)
        candidates = [own, *(_action(ROTATE, rot * s) for s in ROTATION_SCALES),
                      _action(TRANSLATE, tra), _action(TRANSLATE, tra * 1.2),
                      _action(1, [rot[0], tra[1]]), _action(2, [tra[0], rot[1]])]
        return candidates, estimate

    def finish(self, obs: np.ndarray, info: dict[str, Any], steps: int) -> float:
        """Moves to the end of the episode with the controller from here (``steps``
        taken); ``FAILED_MOVES`` if it fails."""
        while True:
            obs, _, terminated, truncated, info = self.env.step(self.own(obs))
            steps += 1
            if terminated or truncated:
                return float(steps) if info["success"] else FAILED_MOVES


Start = Callable[[int], tuple[np.ndarray, dict[str, Any], int] | None]


def lookahead_step(sim: Station, moves: list[np.ndarray], start: Start, futures: int
                   ) -> int:
    """Index of the candidate with the fewest expected moves when its shaft move (the one
    the real station would make for it, from its own estimate) is played on ``sim`` from
    ``start(future)`` (obs, info, steps so far; None: the view cannot start there) and
    continued by the controller; 0 (the controller's own) on ties or when it cannot start."""
    costs = []
    for move in moves:
        total = 0.0
        for future in range(futures):
            begun = start(future)
            if begun is None:
                return 0
            _, _, steps = begun
            with _scripted_move(sim.env, move):
                obs, _, terminated, truncated, info = sim.env.step(None)
            steps += 1
            if terminated or truncated:
                total += float(steps) if info["success"] else FAILED_MOVES
            else:
                total += sim.finish(obs, info, steps)
        costs.append(total / futures)
    return int(np.argmin(costs))  # the first minimum: the controller's own on a tie


def replay(sim: Station, pose: tuple[float, ...], setpoints: list[tuple[float, float]],
           noise_seed: int) -> tuple[np.ndarray, dict[str, Any]]:
    """``sim`` reset at ``pose`` and driven through the shaft ``setpoints``: its last obs and
    info."""
    obs, info = sim.env.reset(seed=noise_seed, options={"pose": pose})
    for target in setpoints:
        with _scripted_move(sim.env, np.asarray(target) - np.asarray(info["shaft_set_mm"])):
            obs, _, _, _, info = sim.env.step(None)
    return obs, info


def start_guess(sim: Station, true_start: tuple[float, ...], error: float, seed: int
                ) -> tuple[float, ...]:
    """The initial pose with a normal error of ``error`` x the vision noise (feasible)."""
    sensing = sim.env.scenario.sensing
    sd = np.array([sensing.vision_noise_deg] * 2 + [sensing.vision_noise_mm] * 2) * error
    rng = np.random.default_rng(seed)
    for _ in range(MAX_DRAWS):
        pose = tuple(float(v) for v in np.asarray(true_start) + sd * rng.standard_normal(4))
        if sim.env.geometry.pose_is_feasible(*pose):
            return pose
    raise RuntimeError(f"start error {error:g}: no feasible pose in {MAX_DRAWS} draws")


@contextlib.contextmanager
def _scripted_move(env: Any, move: np.ndarray) -> Iterator[None]:
    """Makes ``env.step`` take the shaft move ``move`` (mm) whatever its action: the env asks
    its ``shaft_move_mm`` for the move, and an instance attribute shadows the method."""
    env.shaft_move_mm = lambda action: move
    try:
        yield
    finally:
        del env.shaft_move_mm


def play_episode(real: Station, sim: Station, seed: int, view: str | None, futures: int,
                 start_error: float = 0.0, errors: list[np.ndarray] | None = None
                 ) -> tuple[float, bool, list[int]]:
    """One tuning episode on ``real``: the controller (``view`` None) or the lookahead from
    ``view``; its moves, success and the candidate picked at each step. ``errors`` gets the
    station estimate's error (estimate - true pose) at each decision."""
    obs, info = real.env.reset(seed=seed)
    actions: list[Action] = []
    picks: list[int] = []
    setpoints: list[tuple[float, float]] = []
    guess = start_guess(sim, tuple(info["pose"]), start_error, seed)
    while True:
        candidates, estimate = real.plan(obs)
        if errors is not None:
            errors.append(np.subtract(estimate, info["pose"]))
        action = candidates[0]  # the controller's own
        if view is not None:
            start = _starter(sim, view, seed, actions, setpoints, info, estimate, guess)
            moves = [real.env.shaft_move_mm(c) for c in candidates]
            pick = lookahead_step(sim, moves, start, futures)
            picks.append(pick)
            action = candidates[pick]
        actions.append(action)
        obs, _, terminated, truncated, info = real.env.step(action)
        setpoints.append(tuple(info["shaft_set_mm"]))
        if terminated or truncated:
            return float(len(actions)), bool(info["success"]), picks


def _starter(sim: Station, view: str, seed: int, actions: list[Action],
             setpoints: list[tuple[float, float]], info: dict[str, Any],
             estimate: tuple[float, ...], guess: tuple[float, ...]) -> Start:
    """How the lookahead's twin reaches the current state, by ``view``; each future draws
    its own vision noise (seeded by the episode, the step and the future)."""
    steps = len(actions)

    def noise_seed(future: int) -> int:
        return 1_000_003 * seed + 1009 * steps + future

    def full_state(future: int) -> tuple[np.ndarray, dict[str, Any], int] | None:
        obs, state = sim.env.reset(seed=seed)
        for action in actions:
            obs, _, _, _, state = sim.env.step(action)
        sim.env.np_random = np.random.default_rng(noise_seed(future))  # noise to come: fresh
        return obs, state, steps

    def reset_at(pose: tuple[float, ...]) -> Start:
        def begin(future: int) -> tuple[np.ndarray, dict[str, Any], int] | None:
            try:
                obs, state = sim.env.reset(seed=noise_seed(future), options={"pose": pose})
            except ValueError:  # an estimate whose shank would cut the wall
                return None
            return obs, state, steps
        return begin

    def from_start(future: int) -> tuple[np.ndarray, dict[str, Any], int] | None:
        obs, state = replay(sim, guess, setpoints, noise_seed(future))
        return obs, state, steps

    if view == "full_state":
        return full_state
    if view == "start_error":
        return from_start
    if view == "true_pose":
        return reset_at(tuple(float(v) for v in info["pose"]))
    return reset_at(estimate)


def run_view(view: str | None, episodes: int, futures: int, base: np.ndarray | None,
             start_error: float = 0.0, vision_scale: float = 1.0) -> dict[str, Any]:
    """The controller (``view`` None) or a lookahead view over the tuning episodes."""
    real, sim = Station(vision_scale), Station(vision_scale)
    start = time.perf_counter()
    moves, success, picks = np.zeros(episodes), np.zeros(episodes, dtype=bool), []
    errors: list[np.ndarray] = []
    for j in range(episodes):
        moves[j], success[j], p = play_episode(real, sim, TUNING_SEED_BASE + j, view, futures,
                                               start_error, errors)
        picks += p
    out: dict[str, Any] = {"mean_moves": float(moves.mean()),
                           "success_rate": float(success.mean()),
                           "wall_s": time.perf_counter() - start}
    if view is None:  # deg, deg, mm, mm
        out["estimate_error_rms"] = np.sqrt(np.mean(np.square(errors), axis=0)).tolist()
    if base is not None:
        diff = moves - base
        out |= {"moves_minus_geometric": float(diff.mean()),
                "paired_se": float(diff.std(ddof=1) / math.sqrt(episodes)),
                "picks": np.bincount(picks, minlength=5 + len(ROTATION_SCALES)).tolist()}
    out["moves"] = moves.tolist()
    return out


def _writable(folder: Path) -> bool:
    """``folder`` exists (made if need be) and is writable."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(folder, os.W_OK)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=150, help="tuning episodes")
    parser.add_argument("--futures", type=int, default=4,
                        help="noise draws each candidate is played with")
    parser.add_argument("--start-errors", type=float, nargs="+", default=[0.0, 0.25, 0.5, 1.0],
                        help="start_error view: the initial pose's error, x the vision noise")
    parser.add_argument("--vision-scale", type=float, default=1.0,
                        help="the scenario's vision noise (mm and deg) x this: another camera")
    parser.add_argument("--views", nargs="+", choices=VIEWS, default=list(DEFAULT_VIEWS),
                        help="what the lookahead's twin starts from")
    parser.add_argument("--out", type=Path, default=OUT,
                        help="result file (default: the committed bench/results/lookahead.json)")
    args = parser.parse_args()
    if args.episodes < 2:
        parser.error(f"--episodes {args.episodes}: expected at least 2 (a paired standard "
                     "error)")
    if args.futures < 1:
        parser.error(f"--futures {args.futures}: expected at least 1")
    for name, values in (("--start-errors", args.start_errors),
                         ("--vision-scale", [args.vision_scale])):
        if not all(math.isfinite(v) and v >= 0 for v in values):
            parser.error(f"{name} {' '.join(f'{v:g}' for v in values)}: expected finite "
                         "numbers >= 0")
    if max(args.start_errors) > MAX_START_ERROR:
        parser.error(f"--start-errors {max(args.start_errors):g}: expected at most "
                     f"{MAX_START_ERROR:g} (x the vision noise)")
    if args.out.is_dir() or not _writable(args.out.parent):
        parser.error(f"--out {args.out}: expected a file path in a writable folder")
    results = {"geometric": run_view(None, args.episodes, args.futures, None,
                                     vision_scale=args.vision_scale)}
    base = np.asarray(results["geometric"]["moves"])
    print(f"{'policy (tuning episodes)':34s} {'success':>8s} {'moves':>6s} {'vs geometric':>15s}")
    print(f"{'geometric':34s} {results['geometric']['success_rate']:8.1%} "
          f"{results['geometric']['mean_moves']:6.2f}", flush=True)
    runs = [(v, 0.0, f"lookahead_{v}") for v in args.views if v != "start_error"]
    if "start_error" in args.views:
        runs += [("start_error", e, f"lookahead_start_error_{e:g}") for e in args.start_errors]
    for view, error, name in runs:
        r = results[name] = run_view(view, args.episodes, args.futures, base, error,
                                     args.vision_scale)
        print(f"{name:34s} {r['success_rate']:8.1%} {r['mean_moves']:6.2f} "
              f"{r['moves_minus_geometric']:+8.2f} +/- {r['paired_se']:.2f}  "
              f"({r['wall_s']:.0f} s; picks {r['picks']})", flush=True)
    out = {"episodes": args.episodes, "futures": args.futures,
           "start_errors": args.start_errors if "start_error" in args.views else None,
           "vision_scale": args.vision_scale,
           "tuning_seed_base": TUNING_SEED_BASE, "candidates": [
               "controller", *(f"rotation x {s}" for s in ROTATION_SCALES), "translation",
               "translation x 1.2", "rotate x, translate y", "translate x, rotate y"],
           "results": results, "command": shlex.join(["python", *sys.argv])}
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
