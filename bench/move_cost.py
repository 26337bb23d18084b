"""MAPPO's cost per move as a lever: the model-driven MAPPO on the default joint with
``move_cost`` 0, 0.02 and 0.05, all else equal.

    .venv/bin/python bench/move_cost.py [--costs 0 0.02 0.05] [--steps 40000] [--seed 0]
                                        [--eval-episodes 100]

Each variant trains ``--steps`` env steps (8 envs, FMU plant) and its deterministic policy
plays the held-out episodes of ``agent.train`` every 5k steps. Writes
``bench/results/move_cost.json`` (``{"variants": {COST: {"curve": [[step, success,
mean_moves], ...]}}, ...}``) and prints the curves; runs live in ``runs/bench-move-cost/``
and a finished run is read back, not retrained.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "results" / "move_cost.json"
RUNS = ROOT / "runs" / "bench-move-cost"


def variant(cost: float) -> str:
    """Register ``mappo_mc<cost>``: ``mappo`` with that move cost."""
    from agent import mappo

    name = f"mappo_mc{cost:g}"
    mappo.ALGORITHMS.setdefault(name, dataclasses.replace(mappo.ALGORITHMS["mappo"], name=name,
                                                          move_cost=cost))
    return name


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--costs", type=float, nargs="+", default=[0.0, 0.02, 0.05])
    parser.add_argument("--steps", type=int, default=40_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=100)
    args = parser.parse_args()
    from agent.train import train

    out: dict[str, object] = {"steps": args.steps, "seed": args.seed,
                              "eval_episodes": args.eval_episodes, "variants": {},
                              "command": shlex.join(["python", *sys.argv])}
    for cost in args.costs:
        name = variant(cost)
        run_dir = RUNS / f"{name}-s{args.seed}-{args.steps}"
        result = train(ROOT / "scenarios" / "default.yaml", name, args.steps, seed=args.seed,
                       run_dir=run_dir, num_envs=8, eval_every=5000,
                       eval_episodes=args.eval_episodes, progress=False,
                       resume=(run_dir / "checkpoint.pt").exists())
        curve = [[int(e["global_step"]), e["eval/success_rate"], e["eval/mean_steps"]]
                 for e in result.evals]
        out["variants"][f"{cost:g}"] = {"curve": curve}  # type: ignore[index]
        print(f"move_cost {cost:g}: " + ", ".join(f"{s // 1000}k {r:.0%} {m:.2f} mv"
                                                 for s, r, m in curve), flush=True)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
