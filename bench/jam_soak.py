"""Jam soak: random full-scale actions on one joint, counting how the episodes end.

    .venv/bin/python bench/jam_soak.py [--episodes 2000] [--scenario FILE]
        [--action-type shaft|tree] [--out bench/results/jam_soak.json]

Uniform random ``shaft`` actions over the whole action range (up to the full
``max_shaft_move_mm`` per axis and step) on the default scenario, through the FMU
co-simulation, push the bolt into the hole wall again and again. A hard jam must end the
episode as ``jam`` (wall force above ``jam_force_n``), not as a solver give-up
(``plant_error``: the bolt FMU's fmi2Discard).
Writes ``episodes``, ``solver_failures``, ``jams`` and ``env_steps_per_s`` (plus every
other outcome, the largest wall force and penetration seen, and the failure messages).

``--scenario`` soaks another joint; ``--action-type tree`` plays uniform random tree
actions instead (path uniform in 0..3, magnitudes uniform in [-1, 1]: rotations by the
contact-aware joint model, which press the bolt into the wall and onto its bearing).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections import Counter
from pathlib import Path

import numpy as np

import twin  # noqa: F401
from twin.env import BoltPostureEnv
from twin.scenario import ScenarioError

OUT = Path(__file__).resolve().parent / "results" / "jam_soak.json"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--plant", choices=("fmu", "inprocess"), default="fmu")
    parser.add_argument("--scenario", type=Path, default=None,
                        help="scenario file (default: the default scenario)")
    parser.add_argument("--action-type", choices=("shaft", "tree"), default="shaft")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error(f"--episodes {args.episodes}: expected at least 1")
    try:
        env = BoltPostureEnv(None if args.scenario is None else str(args.scenario),
                             action_type=args.action_type, plant=args.plant)
    except ScenarioError as err:
        parser.exit(2, f"error: {err}\n")
    rng = np.random.default_rng(args.seed)

    def random_action() -> object:
        if args.action_type == "tree":
            return {"path": int(rng.integers(4)),
                    "magnitude": rng.uniform(-1.0, 1.0, 2).astype(np.float32)}
        return rng.uniform(-1.0, 1.0, 2).astype(np.float32)

    outcomes: Counter[str] = Counter()
    errors: list[dict[str, object]] = []
    steps, step_s, max_wall, max_pen = 0, 0.0, 0.0, 0.0
    t_start = time.perf_counter()
    for episode in range(args.episodes):
        env.reset(seed=args.seed + episode)
        for _ in range(env.max_steps):
            action = random_action()
            t0 = time.perf_counter()
            _, _, terminated, truncated, info = env.step(action)
            step_s += time.perf_counter() - t0
            steps += 1
            max_wall = max(max_wall, info["wall_force_n"])
            max_pen = max(max_pen, info["wall_penetration_mm"])
            if terminated or truncated:
                break
        outcome = "success" if info["success"] else info["failure"] or "time_limit"
        outcomes[outcome] += 1
        if outcome == "plant_error":
            errors.append({"episode": episode, "step": steps, "error": info.get("error")})
        if (episode + 1) % 200 == 0:
            print(f"{episode + 1:5d} episodes: {dict(outcomes)}", flush=True)
    env.close()
    result = {
        "episodes": args.episodes, "solver_failures": outcomes["plant_error"],
        "jams": outcomes["jam"], "env_steps_per_s": steps / step_s, "env_steps": steps,
        "outcomes": dict(outcomes), "max_wall_force_n": max_wall,
        "max_wall_penetration_mm": max_pen,
        "wall_time_s": time.perf_counter() - t_start, "plant": args.plant,
        "scenario": env.scenario.name, "action_type": args.action_type,
        "failures": errors[:20],
        "machine": {"cpu_count": os.cpu_count(), "python": platform.python_version(),
                    "platform": platform.platform()},
        "command": f"python bench/jam_soak.py --episodes {args.episodes} --seed {args.seed}"
                   + ("" if args.plant == "fmu" else f" --plant {args.plant}")
                   + ("" if args.scenario is None else f" --scenario {args.scenario}")
                   + ("" if args.action_type == "shaft" else " --action-type tree")
                   + ("" if args.out == OUT else f" --out {args.out}"),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"{'episodes':>8} {'solver failures':>16} {'jams':>6} {'steps/s':>8}  outcomes")
    print(f"{args.episodes:8d} {result['solver_failures']:16d} {result['jams']:6d} "
          f"{result['env_steps_per_s']:8.1f}  {dict(outcomes)}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
